"""Fast morphology prediction with a trained surrogate.

>>> from morphnet import Surrogate
>>> sur = Surrogate.load("surrogate.pt", scene="mag3_planar")     # refuses a mismatched actuation layout
>>> pred = sur.predict(u)                                        # u: (B, n_u) raw actuations (SI)
>>> pred.classes["initial"], pred.names["initial"], pred.probabilities["initial"]
>>> pred.in_domain                                               # (B,) False: outside the training data
>>> pred = sur.predict(u, fallback="exact", error_rate=1e-4)     # low confidence → exact solve + label
>>> pred.fallback                                                # (B,) True: labels from the exact solver

Non-finite actuations are refused (a ``ValueError`` naming the sample and the column). Actuations outside
the training domain (:attr:`Surrogate.domain`: the range of the training actuations, recorded in the
checkpoint) are predicted but flagged per sample in :attr:`Prediction.in_domain`: such a prediction is an
extrapolation.

**Prediction that never guesses silently.** With ``fallback="exact"`` and ``error_rate=δ`` the samples
whose calibrated confidence is below the split-conformal threshold (:mod:`morphnet.learning.calibration`),
and every sample outside the training domain, are solved and labelled exactly (the checkpoint's scene,
solver and labeller settings); for fresh samples like the calibration ones the probability that a returned
label is not exact is at most ``δ`` (on average over calibration sets; with ``confidence=1 − α`` the true
rate exceeds ``δ`` with probability at most ``α``), and ``δ = 0`` solves every sample. A checkpoint
without a calibration (written before calibrations were stored, or trained without held-out test data)
refuses ``δ > 0`` with an error saying how to calibrate it; ``δ = 0`` needs none.

Checkpoints are read with ``torch.load(weights_only=True)`` (see :mod:`morphnet.learning.checkpoint`): a
file holding pickled Python objects is refused, nothing in it is executed. Both the exported
``surrogate.pt`` and the Lightning ``.ckpt`` written by ``morphnet-train`` load. Needs torch only (no
Lightning).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from morphnet.learning.calibration import Calibration, logit_margins
from morphnet.learning.checkpoint import CheckpointError, read_checkpoint_tensors, write_checkpoint
from morphnet.learning.domain import Domain
from morphnet.learning.net import MorphNet
from morphnet.physics.scene import Scene, require_finite

if TYPE_CHECKING:
    from morphnet.morphology.morse import MorseResult
    from morphnet.physics.equilibrium import Equilibrium

__all__ = ["Prediction", "SceneMismatchError", "Surrogate"]


class SceneMismatchError(ValueError):
    """A surrogate was requested for a scene whose actuation layout differs from its training data."""


@dataclass
class Prediction:
    """Batched surrogate output.

    Attributes:
        classes: ``{strategy: (B,) long}`` predicted Morse counts (class indices).
        probabilities: ``{strategy: (B, C) float32}`` class probabilities (softmax).
        class_names: ``{strategy: [name of class 0, 1, …]}``.
        regression: ``(B, *shape)`` regression output in physical units (None without a regression head).
        regression_name: the regression target (``projections_initial``, ``theta``) or None.
        in_domain: ``(B,) bool``: the actuation lies in the surrogate's training domain (False: the
            prediction is an extrapolation); None where unknown.
        fallback: ``(B,) bool``: the sample's labels come from the exact solver (``predict(...,
            fallback="exact")``: low confidence or outside the domain; their probabilities are one-hot);
            None without fallback.
    """

    classes: dict[str, Tensor]
    probabilities: dict[str, Tensor]
    class_names: dict[str, list[str]]
    regression: Tensor | None = None
    regression_name: str | None = None
    in_domain: Tensor | None = None
    fallback: Tensor | None = None
    _names: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def strategies(self) -> list[str]:
        return list(self.classes)

    @property
    def names(self) -> dict[str, np.ndarray]:
        """``{strategy: (B,) str array}`` class names of the predictions."""
        from morphnet.morphology.morse import class_name

        for s, c in self.classes.items():
            if s not in self._names:
                table = list(self.class_names[s])
                counts = c.cpu().numpy()
                if counts.size and int(counts.max()) >= len(
                    table
                ):  # an exact count beyond the head's classes
                    table += [class_name(k, s) for k in range(len(table), int(counts.max()) + 1)]
                self._names[s] = np.asarray(table)[counts]
        return dict(self._names)

    def confidence(self, strategy: str) -> Tensor:
        """``(B,)`` probability of the predicted class."""
        return self.probabilities[strategy].max(dim=1).values

    def __len__(self) -> int:
        return len(next(iter(self.classes.values())))

    def numpy(self) -> dict[str, np.ndarray]:
        """Flat dict of numpy arrays: ``<s>`` (class), ``<s>_name``, ``<s>_prob`` (B, C), ``regression``,
        ``in_domain``, ``fallback``."""
        out: dict[str, np.ndarray] = {}
        for s in self.classes:
            out[s] = self.classes[s].cpu().numpy()
            out[f"{s}_name"] = self.names[s]
            out[f"{s}_prob"] = self.probabilities[s].cpu().numpy()
        if self.regression is not None:
            out["regression"] = self.regression.cpu().numpy()
        if self.in_domain is not None:
            out["in_domain"] = self.in_domain.cpu().numpy()
        if self.fallback is not None:
            out["fallback"] = self.fallback.cpu().numpy()
        return out


def _scene_names(scene: Any) -> tuple[str, list[str]]:
    """``(name, actuation names)`` of a Scene, a shipped scene's name or a scene mapping."""
    if hasattr(scene, "actuation_names"):
        return str(getattr(scene, "name", "scene")), [str(n) for n in scene.actuation_names]

    built = Scene.from_config(scene)
    return built.name, [str(n) for n in built.actuation_names]


class Surrogate:
    """A trained surrogate network with its metadata, ready to predict.

    Args:
        net: the network (normalisation inside).
        metadata: surrogate metadata (``spec``, ``scene``, ``actuation_names``, ``strategies``,
            ``class_names``, …; see :mod:`morphnet.learning.checkpoint`).
        device: where to run.
        calibration: the split-conformal calibration (:meth:`calibrate`), if any.
    """

    def __init__(
        self,
        net: MorphNet,
        metadata: Mapping[str, Any],
        device: str | torch.device = "cpu",
        calibration: Calibration | None = None,
    ):
        self.metadata = dict(metadata)
        self.metadata.pop("calibration", None)
        self.calibration = calibration
        self.path: Path | None = None
        self._domain: Domain | None = None
        self.device = torch.device(device)
        self.net = net.to(self.device).eval()
        for p in self.net.parameters():
            p.requires_grad_(False)

    # ------------------------------------------------------------------ loading / saving
    @classmethod
    def load(cls, path: str | Path, scene: Any = None, device: str | torch.device = "cpu") -> Surrogate:
        """Load a ``surrogate.pt`` or a ``morphnet-train`` Lightning ``.ckpt`` without unpickling objects.

        Args:
            path: the checkpoint.
            scene: optional Scene, shipped scene name or scene mapping the surrogate will be used for:
                its actuation names must equal the checkpoint's (else :class:`SceneMismatchError`).
            device: ``"cpu"``, ``"cuda"``, …

        Raises:
            CheckpointError: a file with pickled objects, a corrupt file or a foreign checkpoint.
            SceneMismatchError: actuation layouts differ.
        """
        from morphnet.learning.net import MorphNet as _Net

        state, meta, tensors = read_checkpoint_tensors(path)
        try:
            net = _Net(meta["spec"])
            net.load_state_dict(state, strict=True)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"{path}: weights do not match the stored network spec ({exc})") from None
        calibration = None
        if meta.get("calibration"):
            try:
                calibration = Calibration.from_checkpoint(tensors, meta["calibration"], str(path))
            except ValueError as exc:
                raise CheckpointError(str(exc)) from None
        sur = cls(net, meta, device, calibration)
        sur.path = Path(path)
        if scene is not None:
            sur.check_scene(scene)
        return sur

    def save(self, path: str | Path, extra: Mapping[str, Any] | None = None) -> Path:
        """Write the self-describing ``surrogate.pt`` format (``extra`` is merged into the metadata), with
        the calibration, if any, as plain tensors."""
        meta = {**self.metadata, **(extra or {})}
        tensors = None
        if self.calibration is not None:
            meta["calibration"] = self.calibration.metadata()
            tensors = self.calibration.tensors()
        return write_checkpoint(path, self.net.state_dict(), meta, tensors)

    def to(self, device: str | torch.device) -> Surrogate:
        self.device = torch.device(device)
        self.net.to(self.device)
        return self

    # ------------------------------------------------------------------ metadata
    @property
    def strategies(self) -> list[str]:
        return list(self.metadata["strategies"])

    @property
    def actuation_names(self) -> list[str]:
        return list(self.metadata["actuation_names"])

    @property
    def class_names(self) -> dict[str, list[str]]:
        return {s: list(v) for s, v in self.metadata["class_names"].items()}

    @property
    def scene_name(self) -> str:
        return str(self.metadata["scene"])

    @property
    def regression(self) -> str | None:
        return self.metadata["spec"].get("regression")

    @property
    def domain(self) -> Domain:
        """The training domain: recorded in the checkpoint, or — for a checkpoint written before domains
        were recorded — the actuation bounds of its scene (``domain.source == "scene bounds"``)."""
        if self._domain is None:
            recorded = self.metadata.get("domain")
            self._domain = Domain.from_json(recorded) if recorded else Domain.from_scene(self.scene())
        return self._domain

    def check_scene(self, scene: Any) -> None:
        """Raise :class:`SceneMismatchError` unless ``scene`` has the checkpoint's actuation names."""
        name, names = _scene_names(scene)
        if names != self.actuation_names:
            where = "" if self.path is None else f" {self.path}"
            raise SceneMismatchError(
                f"surrogate checkpoint{where} was trained on scene {self.scene_name!r} with actuation "
                f"{self.actuation_names}, but scene {name!r} has actuation {names}: refusing to predict "
                "for a different actuation layout"
            )

    def scene(self) -> Scene:
        """The training data's scene, rebuilt from the stored scene config (or the shipped scene by name)."""

        cfg = self.metadata.get("scene_config")
        return Scene.from_config(cfg if cfg else self.scene_name)

    def __repr__(self) -> str:
        spec = self.metadata["spec"]
        return (
            f"Surrogate(scene={self.scene_name!r}, actuation={self.actuation_names}, "
            f"strategies={self.strategies}, mlp={spec['depth']}×{spec['hidden']}, "
            f"regression={spec.get('regression')}, device={self.device})"
        )

    # ------------------------------------------------------------------ prediction
    def _as_input(self, u: Tensor | np.ndarray | Sequence[Sequence[float]]) -> Tensor:
        t = u if isinstance(u, Tensor) else torch.as_tensor(np.asarray(u, dtype=np.float32))
        if t.ndim == 1:
            t = t.unsqueeze(0)
        n_u = len(self.actuation_names)
        if t.ndim != 2 or t.shape[1] != n_u:
            raise ValueError(
                f"u must have shape (B, {n_u}) for actuation {self.actuation_names}, got {tuple(t.shape)}"
            )
        require_finite(t, self.actuation_names)
        return t

    def logits(
        self, u: Tensor | np.ndarray, batch_size: int = 65536, differentiable: bool = False
    ) -> tuple[Tensor, Tensor | None]:
        """Raw network output ``(logits (B, ΣC), normalised regression (B, R) or None)`` on the device."""
        with torch.enable_grad() if differentiable else torch.inference_mode():
            return self._logits(self._as_input(u), batch_size)

    def _logits(self, t: Tensor, batch_size: int) -> tuple[Tensor, Tensor | None]:
        outs, regs = [], []
        for start in range(0, t.shape[0], batch_size):
            chunk = t[start : start + batch_size].to(self.device, torch.float32, non_blocking=True)
            lo, re = self.net(chunk)
            outs.append(lo)
            if re is not None:
                regs.append(re)
        if not outs:
            lo, re = self.net(torch.zeros(0, t.shape[1], device=self.device))
            outs.append(lo)
            if re is not None:
                regs.append(re)
        return torch.cat(outs), (torch.cat(regs) if regs else None)

    def predict(
        self,
        u: Tensor | np.ndarray,
        batch_size: int = 65536,
        differentiable: bool = False,
        *,
        fallback: str | None = None,
        error_rate: float | None = None,
        confidence: float | None = None,
    ) -> Prediction:
        """Class indices, names and probabilities per strategy (+ regression) of raw actuations ``u``.

        Args:
            u: ``(B, n_u)`` or ``(n_u,)`` finite actuations in the checkpoint's layout (SI units), numpy or
                torch on any device.
            batch_size: rows per forward pass.
            differentiable: keep the autograd graph, so that probabilities and regression outputs can be
                differentiated with respect to a tensor ``u`` (default: ``torch.inference_mode``, fastest).
            fallback: ``"exact"``: solve and label exactly the samples below the calibrated confidence
                threshold of ``error_rate`` and those outside the training domain (``Prediction.fallback``).
            error_rate: ``δ ∈ [0, 1]`` with ``fallback="exact"``: the returned labels of a sample are all
                exact with probability at least ``1 − δ`` (split-conformal; ``δ = 0``: every sample solved).
            confidence: ``1 − α ∈ (0, 1)``: the threshold holds the error rate below ``δ`` with probability
                ``1 − α`` over the calibration draw, not only on average (more samples fall back).

        Raises:
            ValueError: wrong shape, a non-finite entry (naming the sample and the column), a bad
                ``fallback``/``error_rate``, or ``δ > 0`` without a calibration.
        """
        if fallback is None:
            if error_rate is not None or confidence is not None:
                raise ValueError("error_rate and confidence need fallback='exact'")
            with torch.enable_grad() if differentiable else torch.inference_mode():
                return self._predict(self._as_input(u), batch_size)
        if fallback != "exact":
            raise ValueError(f"fallback must be None or 'exact', got {fallback!r}")
        if differentiable:
            raise ValueError("fallback='exact' is not differentiable (the exact labels are integers)")
        tau = self.threshold(error_rate, confidence)
        with torch.inference_mode():
            t = self._as_input(u)
            logits, _ = self._logits(t, batch_size)
            pred = self._predict(t, batch_size, logits)
            score = torch.stack(list(logit_margins(self.net.split_logits(logits)).values()), 1).amin(1)
        assert pred.in_domain is not None
        use_exact = ~pred.in_domain | ~(score >= tau)
        pred.fallback = use_exact
        rows = use_exact.nonzero()[:, 0]
        if rows.numel():
            _, labels = self.exact(t[rows.cpu()])
            self._replace(pred, rows, labels)
        return pred

    def _replace(self, pred: Prediction, rows: Tensor, labels: Mapping[str, MorseResult]) -> None:
        """Exact labels into the prediction's ``rows`` (one-hot probabilities)."""
        with torch.inference_mode():
            for s in self.strategies:
                count = labels[s].count.to(pred.classes[s].device)
                pred.classes[s][rows] = count
                probs = pred.probabilities[s]
                onehot = torch.zeros(rows.numel(), probs.shape[1], dtype=probs.dtype, device=probs.device)
                inside = count < probs.shape[1]
                onehot[inside.nonzero()[:, 0], count[inside]] = 1.0
                probs[rows] = onehot

    def threshold(self, error_rate: float | None, confidence: float | None = None) -> float:
        """The calibrated score threshold of ``error_rate`` (``inf`` for 0: every sample is solved), with
        ``confidence``: the high-probability rule of :mod:`morphnet.learning.calibration`.

        Raises:
            ValueError: ``error_rate`` missing or outside [0, 1], or ``δ > 0`` without a calibration.
        """
        if error_rate is None or not isinstance(error_rate, (int, float)) or not 0 <= error_rate <= 1:
            raise ValueError(f"fallback='exact' needs error_rate in [0, 1], got {error_rate!r}")
        if confidence is not None and not (isinstance(confidence, (int, float)) and 0 < confidence < 1):
            raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")
        if error_rate == 0:
            return float("inf")
        if self.calibration is None:
            where = f" {self.path}" if self.path is not None else ""
            raise ValueError(
                f"surrogate{where} has no calibration, so no error rate above 0 can be guaranteed: calibrate "
                "it on held-out labelled data (Surrogate.calibrate(u, labels) then save, or morphnet-train "
                "with data.test_path=FILE), or use error_rate=0 (every sample solved exactly)"
            )
        return self.calibration.threshold(float(error_rate), self.strategies, confidence)

    def calibrate(
        self, u: Tensor | np.ndarray, labels: Mapping[str, Any], source: str = "", batch_size: int = 65536
    ) -> Calibration:
        """Record the split-conformal calibration on held-out samples (never used for training).

        Args:
            u: ``(n, n_u)`` actuations.
            labels: ``{strategy: (n,) int}`` exact Morse counts for every strategy of the surrogate
                (negative: unlabelled, left out).
            source: a note for the record (e.g. the file name).

        Returns:
            the :class:`Calibration` (also kept in :attr:`calibration` and written by :meth:`save`);
            samples outside the training domain are left out (they are always solved).
        """
        missing = [s for s in self.strategies if s not in labels]
        if missing:
            raise ValueError(f"labels: no labels for strategy {missing[0]!r}")
        with torch.inference_mode():
            t = self._as_input(u)
            logits, _ = self._logits(t, batch_size)
            heads = self.net.split_logits(logits)
            margins = logit_margins(heads)
            y = {
                s: torch.as_tensor(np.asarray(labels[s]), device=logits.device).long()
                for s in self.strategies
            }
            keep = self.domain.contains(t).to(logits.device)
            for s in self.strategies:
                if y[s].shape != (t.shape[0],):
                    raise ValueError(
                        f"labels[{s!r}] must have shape ({t.shape[0]},), got {tuple(y[s].shape)}"
                    )
                keep &= y[s] >= 0
            scores = torch.stack([margins[s] for s in self.strategies], 1)[keep]
            correct = torch.stack([heads[s].argmax(1) == y[s] for s in self.strategies], 1)[keep]
        self.calibration = Calibration(self.strategies, scores.float().cpu(), correct.cpu(), source)
        return self.calibration

    def exact(
        self, u: Tensor | np.ndarray, scene: Any = None, solver: Mapping[str, Any] | None = None
    ) -> tuple[Equilibrium, dict[str, MorseResult]]:
        """Solve and label ``u (B, n_u)`` exactly with the checkpoint's scene (or ``scene``: a Scene or a
        shipped scene's name), solver (``solver``: overrides) and labeller settings."""
        from morphnet.morphology import morse
        from morphnet.physics.equilibrium import SolverOptions

        if scene is None:
            sc = self._exact_scene()
        else:
            sc = scene if hasattr(scene, "solve") else Scene.from_config(scene)
            self.check_scene(sc)
        meta = self.metadata
        dtype = torch.float64 if meta.get("dtype", "float64") == "float64" else torch.float32
        options = SolverOptions.from_mapping(
            {**(meta.get("solver") or {}), **dict(solver or {})}, dtype, "cpu"
        )
        lab = meta.get("labeller") or {}
        kwargs = {k: lab[k] for k in ("tol", "n_directions") if k in lab}
        uu = u.detach().cpu().double() if isinstance(u, Tensor) else np.asarray(u, dtype=np.float64)
        eq = sc.solve(uu, options=options)
        return eq, morse.label_all(eq.tangents, self.strategies, **kwargs)

    def _exact_scene(self) -> Scene:
        """The scene of :meth:`exact` (built once)."""
        if not hasattr(self, "_scene_cache"):
            self._scene_cache = self.scene()
        return self._scene_cache

    def _predict(self, t: Tensor, batch_size: int, logits: Tensor | None = None) -> Prediction:
        reg = None
        if logits is None:
            logits, reg = self._logits(t, batch_size)
        probs = {s: p.softmax(dim=1) for s, p in self.net.split_logits(logits).items()}
        classes = {s: p.argmax(dim=1) for s, p in probs.items()}
        return Prediction(
            classes=classes,
            probabilities=probs,
            class_names=self.class_names,
            regression=None if reg is None else self.net.denormalise(reg),
            regression_name=self.regression,
            in_domain=self.domain.contains(t).to(logits.device),
        )

    def warm_start(self, u: Tensor | np.ndarray, dtype: torch.dtype = torch.float64) -> Tensor:
        """Predicted joint coordinates ``θ (B, N, d)`` (a warm start for the exact solvers).

        Raises:
            ValueError: no ``theta`` regression head (train with ``model.regression=theta``).
        """
        if self.regression != "theta":
            raise ValueError(
                f"this surrogate predicts {self.regression or 'no regression target'}, not theta: train it "
                "with model.regression=theta for warm starts"
            )
        reg = self.predict(u).regression
        assert reg is not None
        return reg.to(dtype)
