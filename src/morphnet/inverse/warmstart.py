"""Starting points: warm starts ranked by a surrogate (or any ranker) and cold starts.

Ranker protocol
---------------
Any object with ``predict(u)`` (``u`` an ``(M, n_u)`` tensor or array, SI) can rank candidates. The
return value may be a mapping or an object; :func:`as_prediction` looks for

* ``probabilities``: ``{strategy: (M, C)}`` class probabilities (class index = Morse count), also
  accepted as ``probs`` or per strategy ``pred[strategy]["probabilities"]``;
* ``projections`` (or ``regression``): ``{"initial": (M, N+1)}`` predicted ``v·t_k`` per link, or a
  bare ``(M, N+1)`` tensor meaning ``"initial"``;
* ``theta``: ``(M, N, d)`` predicted joint coordinates (any direction can then be scored exactly);
* :class:`morphnet.learning.surrogate.Prediction` (``probabilities``, ``regression`` with ``regression_name``
  ``"theta"`` or ``"projections_<strategy>"``) is read directly.

Scores (higher is better) of a candidate for a target: from ``theta`` or ``projections`` the signed
local margin at the target joints (positive: already critical, larger: more centred) — for count
targets ``−|count − n|`` plus the margin when the count matches; from probabilities alone
``P(count = n)`` or, for a joint target, ``1 − P(count = 0)``. A differentiable prediction (tensors
with a graph) is optionally refined by projected gradient descent of the predicted objective.

:class:`PoolRanker` is the documented stand-in: Nadaraya–Watson (Gaussian kernel) or nearest-neighbour
interpolation of exact equilibria on a coarse Sobol pool of the scene (differentiable in ``u``).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor

from morphnet.inverse.target import ObjectiveSpec, Target, objective_terms, projections
from morphnet.morphology import morse
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.feasible import FeasibleSet
from morphnet.physics.scene import Scene

__all__ = [
    "PoolRanker",
    "Ranker",
    "RankerPrediction",
    "Starts",
    "as_prediction",
    "cold_starts",
    "exact_shortlist",
    "score",
    "warm_starts",
]


class Ranker(Protocol):
    def predict(self, u: Any) -> Any: ...


@dataclass
class RankerPrediction:
    probabilities: dict[str, Tensor] = field(default_factory=dict)
    projections: dict[str, Tensor] = field(default_factory=dict)
    theta: Tensor | None = None


def _get(obj: Any, *names: str) -> Any:
    for name in names:
        if isinstance(obj, Mapping) and name in obj:
            return obj[name]
        if not isinstance(obj, Mapping) and hasattr(obj, name):
            return getattr(obj, name)
    return None


def _tensor(x: Any) -> Tensor:
    if isinstance(x, Tensor):
        return x
    return torch.as_tensor(np.asarray(x, dtype=float))


def as_prediction(raw: Any) -> RankerPrediction:
    """Normalise a ranker's output (see the module docstring)."""
    if isinstance(raw, RankerPrediction):
        return raw
    pred = RankerPrediction()
    probs = _get(raw, "probabilities", "probs", "proba")
    if isinstance(probs, Mapping):
        pred.probabilities = {str(k): _tensor(v) for k, v in probs.items()}
    for strategy in morse.STRATEGIES:
        sub = _get(raw, strategy)
        if sub is not None and strategy not in pred.probabilities:
            p = _get(sub, "probabilities", "probs", "proba")
            if p is not None:
                pred.probabilities[strategy] = _tensor(p)
    reg_name = _get(raw, "regression_name")
    if isinstance(reg_name, str) and _get(raw, "regression") is not None:
        reg = _tensor(_get(raw, "regression"))
        if reg_name == "theta":
            pred.theta = reg
        elif reg_name.startswith("projections_"):
            pred.projections = {reg_name[len("projections_") :]: reg}
        return pred
    proj = _get(raw, "projections", "regression")
    if isinstance(proj, Mapping):
        inner = _get(proj, "projections")
        if inner is not None and not isinstance(inner, Mapping):
            pred.projections = {"initial": _tensor(inner)}
        else:
            pred.projections = {str(k): _tensor(v) for k, v in proj.items() if _is_array(v)}
    elif proj is not None and _is_array(proj):
        pred.projections = {"initial": _tensor(proj)}
    theta = _get(raw, "theta")
    if theta is not None:
        pred.theta = _tensor(theta)
    return pred


def _is_array(x: Any) -> bool:
    return isinstance(x, Tensor | np.ndarray) or (isinstance(x, list | tuple) and len(x) > 0)


# ---------------------------------------------------------------------------------------- scoring
def _count_from_s(s: Tensor) -> Tensor:
    return ((s[:, :-1] * s[:, 1:]) < 0).sum(-1)


def _tangents(scene: Scene, pred: RankerPrediction) -> Tensor | None:
    if pred.theta is None:
        return None
    th = pred.theta
    if th.ndim == 2:
        th = th[..., None] if scene.dof == 1 else th.reshape(th.shape[0], -1, 3)
    return scene.pose(th.to(torch.float64)).tangents


def score(
    scene: Scene,
    pred: RankerPrediction,
    target: Target,
    spec_row: ObjectiveSpec,
    tangents: Tensor | None = None,
    cache: dict[Any, Tensor] | None = None,
    centre: float | None = None,
) -> Tensor:
    """Scores ``(M,)`` of the predicted candidates for one target (``spec_row`` holds one row).

    ``tangents`` are the predicted link tangents (computed from ``pred.theta`` when not given);
    ``cache`` keeps the projections per direction across the targets of one pool. With ``centre``, a
    joint's score is also capped by its slack ``centre·|c|/2 − |a|`` in the centring test of the solver
    (``a``, ``c``: mean and difference of ``v·t`` on the joint's two links), so that the best scores are
    the candidates that meet the target with the most room on both tests.
    """
    t = tangents if tangents is not None else _tangents(scene, pred)
    s = None
    if t is not None:
        key = target.direction if isinstance(target.direction, str) else tuple(spec_row.v[0].tolist())
        if cache is not None and key in cache:
            s = cache[key]
        else:
            s = projections(t, spec_row.expand(t.shape[0]))[1]
            if cache is not None:
                cache[key] = s
    elif target.direction == "initial" and "initial" in pred.projections:
        s = pred.projections["initial"].to(torch.float64)
    if s is not None:
        if target.joint is not None:
            j = torch.as_tensor(target.joints, dtype=torch.long)
            prev, nxt = s[:, j - 1], s[:, j]
            near = torch.minimum(prev.abs(), nxt.abs())
            sc = torch.where(prev * nxt < 0, near, -near)  # sine of the local margin
            if centre is not None:
                sc = torch.minimum(sc, centre * (nxt - prev).abs() / 2 - (prev + nxt).abs() / 2)
            return sc.amin(-1)
        n = int(target.count)  # type: ignore[arg-type]
        cnt = _count_from_s(s)
        margin = torch.asin(s.abs()[:, : -1 if target.direction == "distal" else None].amin(-1).clamp(max=1))
        return -(cnt - n).abs().to(s.dtype) + torch.where(cnt == n, margin, torch.zeros_like(margin))
    strategy = target.direction if isinstance(target.direction, str) else None
    if strategy is not None and strategy in pred.probabilities:
        p = pred.probabilities[strategy].to(torch.float64)
        if target.joint is not None:
            return 1.0 - p[:, 0]
        n = int(target.count)  # type: ignore[arg-type]
        return p[:, n] if n < p.shape[1] else torch.zeros(p.shape[0], dtype=torch.float64)
    first = next(iter(pred.probabilities.values()), None)
    size = first.shape[0] if first is not None else 0
    return torch.zeros(size, dtype=torch.float64)


def _pick(scores: Tensor, x: Tensor, k: int, separation: float) -> Tensor:
    """Indices of the best ``k`` candidates at least ``separation`` apart (scaled ∞-norm), greedily
    among the best ``16 k`` (filled up with the next best when too few are separated)."""
    m = scores.shape[0]
    top = torch.topk(scores, min(m, 16 * k)).indices
    chosen: list[int] = []
    if separation > 0:
        xs = x[top]
        taken = torch.zeros(top.shape[0], dtype=torch.bool)
        for j in range(top.shape[0]):
            if len(chosen) == k:
                break
            if chosen:
                dist = (xs[taken] - xs[j]).abs().amax(-1)
                if bool((dist < separation).any()):
                    continue
            taken[j] = True
            chosen.append(int(top[j]))
    for i in top.tolist():
        if len(chosen) == k:
            break
        if i not in chosen:
            chosen.append(i)
    return torch.as_tensor(chosen, dtype=torch.long)


def _refine(
    scene: Scene, ranker: Ranker, x: Tensor, fs: FeasibleSet, spec_row: ObjectiveSpec, steps: int, lr: float
) -> Tensor:
    """Projected gradient descent of the predicted objective (only when the prediction has a graph)."""
    x = x.clone()
    rows = spec_row.select(torch.zeros(x.shape[0], dtype=torch.long))
    fsr = fs.select(torch.zeros(x.shape[0], dtype=torch.long))
    for _ in range(steps):
        xr = x.clone().requires_grad_(True)
        with torch.enable_grad():
            pred = as_prediction(ranker.predict(fsr.to_u(xr)))
            if pred.theta is not None and pred.theta.requires_grad:
                th = pred.theta.to(torch.float64)
                th = th[..., None] if th.ndim == 2 and scene.dof == 1 else th
                j = objective_terms(scene.pose(th).tangents, rows)["J"]
            elif "initial" in pred.projections and pred.projections["initial"].requires_grad:
                s = pred.projections["initial"].to(torch.float64)
                a = 0.5 * (s[:, :-1] + s[:, 1:])
                c = s[:, 1:] - s[:, :-1]
                roles = (rows.roles > 0).to(s.dtype)
                j = (roles * (a * a + rows.alpha[:, None] / (c * c + rows.epsilon[:, None]))).sum(-1)
            else:
                return x
            (g,) = torch.autograd.grad(j.sum(), xr)
        size = g.abs().amax(-1, keepdim=True).clamp_min(1e-300)
        x = fsr.project(x - lr * g / size)
    return x


@dataclass
class Starts:
    """Per-target starting points (SI) and optional θ warm starts."""

    u: list[Tensor]  # T × (k, n_u)
    theta: list[Tensor | None]  # T × (k, N, d) or None
    labels: list[list[str]]
    setup_time: float = 0.0
    solved: list[list[Any]] | None = None  # T × k default-rule Equilibrium rows (None: not solved yet)
    solve_counts: list[int] | None = None  # default-rule solves spent per target on the shortlist
    first_accepted: list[bool] | None = None  # a first-stage (best-ranked) candidate met the target


def exact_shortlist(
    scene: Scene,
    starts: Starts,
    targets: list[Target],
    specs: list[ObjectiveSpec],
    keep: int,
    options: SolverOptions | None = None,
    accept: Any = None,
    stage_limit: int = 64,
    first: int = 1,
) -> Starts:
    """Solve the candidates by the default rule, re-rank by the exact score and keep the best ``keep``
    per target, with their equilibria (which double as their verification).

    Args:
        accept: ``(tangents (m, K, 3), target index) -> (m,) bool``, candidates that already meet their
            target. A target with an accepted candidate among its first ``first`` (best-ranked) ones
            keeps the accepted ones first (best exact score first); otherwise its candidates are ordered
            by the exact score. With more than ``stage_limit`` candidates in all, the first ``first``
            candidates of every target are solved first (one batched call) and the others only where
            none of them is accepted (a second call) — the same result as solving all at once, fewer
            solves, and for a single target one solve of a few candidates when the ranker is right.
    """
    from morphnet.physics.equilibrium import Equilibrium

    sizes = [u.shape[0] for u in starts.u]
    rows: list[list[Equilibrium | None]] = [[None] * n for n in sizes]
    k1 = max(1, int(first))

    def run(which: list[tuple[int, int]]) -> None:
        if not which:
            return
        u = torch.stack([starts.u[i][k] for i, k in which]).to(torch.float64)
        eq = scene.solve(u, options=options)
        for r, (i, k) in enumerate(which):
            rows[i][k] = eq[r : r + 1]

    accepted: list[list[int]] = [[] for _ in sizes]

    def judge() -> None:
        for i, n in enumerate(sizes):
            for k in range(min(k1, n)):
                e = rows[i][k]
                if e is not None and bool(e.converged[0] & e.stable[0]) and bool(accept(e.tangents, i)[0]):
                    accepted[i].append(k)

    staged = accept is not None and sum(sizes) > stage_limit
    run([(i, k) for i, n in enumerate(sizes) for k in range(min(k1, n) if staged else n)])
    if accept is not None:
        judge()
    if staged:
        run([(i, k) for i, n in enumerate(sizes) if not accepted[i] for k in range(k1, n)])
    done = [bool(a) for a in accepted]
    out_u, labels, solved = [], [], []
    for i in range(len(sizes)):
        have = [k for k in range(sizes[i]) if rows[i][k] is not None]
        eqs = Equilibrium.concatenate([rows[i][k] for k in have])  # type: ignore[misc]
        sc = score(scene, RankerPrediction(), targets[i], specs[i], eqs.tangents)
        sc = torch.where(eqs.converged & eqs.stable, sc, torch.full_like(sc, -math.inf))
        order = torch.argsort(sc, descending=True, stable=True).tolist()
        if done[i]:  # accepted first-stage candidates come first (best exact score first)
            first_ok = [j for j in order if have[j] in accepted[i]]
            order = first_ok + [j for j in order if j not in first_ok]
        order = order[:keep]
        out_u.append(starts.u[i][[have[j] for j in order]])
        solved.append([rows[i][have[j]] for j in order])
        labels.append([f"{starts.labels[i][have[j]]} → exact {float(sc[j]):.3g}" for j in order])
    counts = [sum(e is not None for e in r) for r in rows]
    return Starts(out_u, [None] * len(sizes), labels, starts.setup_time, solved, counts, done)


def warm_starts(
    scene: Scene,
    targets: list[Target],
    specs: list[ObjectiveSpec],
    sets: list[FeasibleSet],
    ranker: Ranker,
    n_starts: int,
    pool_size: int,
    seed: int,
    separation: float = 0.05,
    refine_steps: int = 0,
    refine_lr: float = 0.02,
    n_weak: int | None = None,
    low_load: float = 0.0,
    centre: float | None = None,
    slack: float = 0.0,
) -> Starts:
    """Rank a Sobol pool of each admissible set with ``ranker`` and keep the best ``n_starts`` per target
    (``n_weak`` where the prediction carries no joint-level information — class probabilities only —
    for a joint target, or no information at all).

    ``low_load`` ∈ [0, 1) makes the ranking cost-aware where the prediction scores joints (θ or
    projections): the candidates scoring at least ``low_load`` × the best (positive) score come first,
    in increasing order of the scene's dimensionless load level (:meth:`Scene.intensity`), which sets the
    number of continuation increments of their default-rule solve (a start's solve is also its
    verification). 0 ranks by score alone. ``slack`` > 0 replaces that relative threshold by an
    absolute one (a score of at least ``slack``, where the best reaches it). ``centre``: see
    :func:`score`."""
    groups: dict[bytes, list[int]] = {}
    for i, fs in enumerate(sets):
        key = torch.cat([fs.lower[0], fs.upper[0], fs.radius[:1]]).numpy().tobytes()
        groups.setdefault(key, []).append(i)
    out_u: list[Tensor | None] = [None] * len(targets)
    out_th: list[Tensor | None] = [None] * len(targets)
    labels: list[list[str]] = [[] for _ in targets]
    for members in groups.values():
        fs = sets[members[0]]
        pool = fs.sample(pool_size, seed)
        with torch.no_grad():
            pred = as_prediction(ranker.predict(fs.to_u(pool)))
            tangents = _tangents(scene, pred)
        level = scene.intensity(fs.to_u(pool)) if low_load > 0 else None
        cache: dict[Any, Tensor] = {}
        for i in members:
            sc = score(scene, pred, targets[i], specs[i], tangents, cache, centre).detach()
            weak = (
                tangents is None
                and not (targets[i].direction == "initial" and "initial" in pred.projections)
                and (
                    targets[i].joint is not None
                    or not isinstance(targets[i].direction, str)
                    or targets[i].direction not in pred.probabilities
                )
            )
            k = n_weak if (weak and n_weak is not None) else n_starts
            rank = sc
            best = float(sc.max()) if sc.numel() else 0.0
            if level is not None and not weak and best > 0:
                thr = low_load * best if not (0 < slack <= best) else slack
                good = sc >= thr
                rank = torch.where(good, 2.0 + 1.0 / (1.0 + level), sc)  # scores are sines: ≤ 1 < rank
            idx = _pick(rank, pool, k, separation)
            x = pool[idx]
            if refine_steps > 0:
                x = _refine(scene, ranker, x, sets[i], specs[i], refine_steps, refine_lr)
            out_u[i] = sets[i].to_u(x)
            if pred.theta is not None and refine_steps == 0:
                th = pred.theta[idx].detach().to(torch.float64)
                out_th[i] = th[..., None] if th.ndim == 2 and scene.dof == 1 else th
            labels[i] = [f"warm#{r} (score {float(sc[j]):.3g})" for r, j in enumerate(idx.tolist())]
    return Starts([u for u in out_u if u is not None], out_th, labels)  # every target is in a group


def _target_seed(seed: int, target: Target) -> int:
    """A seed of the target itself (not of its position in a batch), so results are batch-independent."""
    key = repr((target.joints, target.count, target.direction, target.lower, target.upper, target.field_max))
    return (int(seed) * 1_000_003 + zlib.crc32(key.encode())) % (2**31 - 1)


def cold_starts(
    scene: Scene,
    targets: list[Target],
    sets: list[FeasibleSet],
    n_starts: int,
    seed: int,
    nudge: float = 0.05,
) -> Starts:
    """``u = 0`` (nudged: ``u = 0`` is a stationary point of J by symmetry for ``v = t_0``) plus random
    uniform starts in the admissible set."""
    us, labels = [], []
    for i, fs in enumerate(sets):
        rows = []
        lab = []
        zero = fs.project(torch.zeros(1, fs.lower.shape[1], dtype=fs.lower.dtype))[0]
        free = (fs.upper[0] - fs.lower[0]) > 0
        if bool(free.any()):
            j = int(free.nonzero()[0, 0])
            zero = zero.clone()
            zero[j] = zero[j] + nudge * (1 if float(fs.upper[0, j]) > float(zero[j]) else -1)
        rows.append(fs.project(zero[None])[0])
        lab.append("zero (nudged)")
        if n_starts > 1:
            rnd = fs.sample(n_starts - 1, _target_seed(seed, targets[i]), sobol=False)
            rows.extend(list(rnd))
            lab.extend(f"random#{r}" for r in range(n_starts - 1))
        us.append(fs.to_u(torch.stack(rows[:n_starts])))
        labels.append(lab[:n_starts])
    return Starts(us, [None] * len(targets), labels)


class PoolRanker:
    """Stand-in surrogate from exact equilibria on a coarse Sobol pool (differentiable in ``u``).

    ``predict(u)`` returns ``{"theta", "projections": {"initial"}, "probabilities": {strategy}}`` by
    Nadaraya–Watson interpolation with a Gaussian kernel of bandwidth ``bandwidth × pool spacing`` in the
    scaled actuation (``kind="kernel"``) or by the nearest pool point (``kind="nearest"``).

    Args:
        scene: the scene.
        n: pool size (solved exactly by the default rule once, the setup cost).
        seed: Sobol scramble seed (use a different one from the candidate pool).
        strategies: strategies whose exact classes feed the probabilities.
        kind: ``"kernel"`` or ``"nearest"``.
        bandwidth: kernel width in units of the mean pool spacing.
        options: solver options of the exact solves.
    """

    def __init__(
        self,
        scene: Scene,
        n: int = 1024,
        seed: int = 12345,
        strategies: tuple[str, ...] = ("initial",),
        kind: str = "kernel",
        bandwidth: float = 0.7,
        options: SolverOptions | None = None,
    ) -> None:
        if kind not in ("kernel", "nearest"):
            raise ValueError(f"PoolRanker.kind must be 'kernel' or 'nearest', got {kind!r}")
        lo, hi = scene.bounds
        fmax = scene.field_max
        self.scene = scene
        self.fs = FeasibleSet.build(
            scene, lo[None], hi[None], np.array([fmax if fmax is not None else np.inf])
        )
        x = self.fs.sample(n, seed)
        u = self.fs.to_u(x)
        eq = scene.solve(u, options=options)
        keep = eq.converged & eq.stable
        self.x = x[keep]
        self.theta = eq.theta[keep]
        self.kind = kind
        dim = max(1, x.shape[1])
        volume = float(torch.prod((x.amax(0) - x.amin(0)).clamp_min(1e-12)))
        self.h = bandwidth * (volume / max(1, self.x.shape[0])) ** (1.0 / dim)
        labels = morse.label_all(eq.tangents[keep], strategies)
        self.counts = {k: r.count for k, r in labels.items()}
        self.n_classes = {k: int(r.count.max()) + 1 if r.count.numel() else 1 for k, r in labels.items()}

    def predict(self, u: Tensor | np.ndarray) -> dict[str, Any]:
        ut = u if isinstance(u, Tensor) else torch.as_tensor(np.asarray(u, dtype=float))
        x = ut.to(torch.float64) / self.fs.scale
        d2 = torch.cdist(x, self.x) ** 2
        if self.kind == "nearest":
            w = torch.nn.functional.one_hot(d2.argmin(-1), self.x.shape[0]).to(x.dtype)
        else:
            w = torch.softmax(-d2 / (2 * self.h**2), dim=-1)
        theta = torch.einsum("mp,pnd->mnd", w, self.theta)
        tangents = self.scene.pose(theta).tangents
        projections = {"initial": tangents @ tangents.new_tensor([0.0, 0.0, 1.0])}
        probabilities = {}
        for k, cnt in self.counts.items():
            onehot = torch.nn.functional.one_hot(cnt, self.n_classes[k]).to(x.dtype)
            probabilities[k] = w @ onehot
        return {"theta": theta, "projections": projections, "probabilities": probabilities}
