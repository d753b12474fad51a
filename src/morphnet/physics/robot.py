"""Robot description (geometry, material, magnets) and its pseudo-rigid-body discretisation.

A robot of length ``L`` with ``N`` elastic joints becomes a chain of ``N + 1`` rigid links: link 0 is
clamped at the base (identity orientation), joint ``i`` (1..N) sits between links ``i - 1`` and ``i``.

* ``layout="hencky"`` (default): joints at ``s_k = (k - ½) l``, links ``[l/2, l, …, l, l/2]``,
  ``l = L/N`` — tip position error O(1/N²).
* ``layout="uniform"``: joints at ``s_k = (k - 1) l`` (joint 1 at the clamp), links ``[0, l, …, l]`` —
  error O(1/N).
* ``layout="gauss"``: the links are the nodes of a Gauss–Legendre rule — pieces of two nodes (one of
  three for an odd count), each link as long as its node's weight, the joint between two links
  representing the arc between their nodes (stiffness ``EI`` over that distance) — with a joint at each
  end of an elastic section and zero-length links at the clamp, at point loads and at a loaded tip. On an arc
  the joint angles are exact and the chain's points at piece ends are a Gauss quadrature of the tangent:
  tip error O(1/N⁴) under point torques (magnets in a uniform field, tendons). Under forces and
  distributed loads both layouts are second order (Gauss with a 1.2–3× smaller tip error), and the Gauss
  link tangents err 2–3× more: a section's end joints sit at the edge of the arc they represent, so the
  bending moment they see is off by the shear over half of it.

Rigid magnet segments (``Magnet(length > 0)``) remove the joints they cover, and point loads (point
magnets, tendon terminations and disks, any ``split_at`` point a load asks for) split the elastic robot
into sections: each elastic section is discretised on its own with the chosen layout ("extended" PRB),
with the joints shared among sections in proportion to their lengths. A point load then sits where two
sections meet — in the Hencky layout in the middle of the rigid link formed by their two half-links, in the
uniform layout at the first joint of the distal section, in the Gauss layout on its own zero-length link
between the two sections' end joints — which keeps the layout's order of accuracy
(docs/physics.md §1): placed on whichever link of a uniform grid happens to contain it, a point magnet inside
the robot makes the error first order (1.4e-2 L at N = 20 for three magnets, against 3.1e-3 L split —
1.7e-3 L median over `mag3_planar`'s fields — and 9.4e-6 L split in the Gauss layout; README, PRB accuracy).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["MU0", "Discretisation", "Magnet", "Robot", "magnet_moment"]

LAYOUTS = ("hencky", "uniform", "gauss")
"""PRB layouts (see the module docstring)."""

MU0 = 4e-7 * math.pi
"""Vacuum permeability (T·m/A)."""

StiffnessLike = float | Sequence[float] | np.ndarray | Callable[[np.ndarray], np.ndarray]


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return value


def magnet_moment(remanence: float, diameter: float, length: float) -> float:
    """Dipole moment ``|m| = B_r V / μ0`` (A·m²) of a cylindrical magnet.

    Example: N52 (``B_r = 1.44 T``), Ø1×2 mm gives 1.8e-3 A·m².
    """
    volume = math.pi * _positive("diameter", diameter) ** 2 / 4 * _positive("length", length)
    return _positive("remanence", remanence) * volume / MU0


@dataclass(frozen=True)
class Magnet:
    """A permanent magnet embedded in the robot.

    Args:
        s: arc length (m) of the magnet's centre, in ``(0, L]`` (a point magnet at ``s = L`` is a tip
            magnet).
        moment: body-frame dipole moment ``(x, y, tangent)`` in A·m² (planar scenes use x and tangent).
        length: length (m) of a rigid magnet segment centred at ``s``; 0 for a point magnet.
        mass: mass (kg), used by gravity and by the dynamics (:mod:`morphnet.dynamics`).
        inertia: rotary inertia (kg·m²) about a transverse axis through its centre, used by the dynamics;
            None = ``mass · length² / 12`` (a slender segment; 0 for a point magnet). Its inertia about its
            own axis is neglected (the rod's polar inertia carries the torsion).
    """

    s: float
    moment: tuple[float, float, float]
    length: float = 0.0
    mass: float = 0.0
    inertia: float | None = None

    def __post_init__(self) -> None:
        moment = tuple(float(m) for m in np.asarray(self.moment, dtype=float).reshape(-1))
        if len(moment) != 3 or not all(math.isfinite(m) for m in moment):
            raise ValueError(f"Magnet.moment must be 3 finite numbers (x, y, tangent), got {self.moment!r}")
        object.__setattr__(self, "moment", moment)
        for name in ("s", "length", "mass"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"Magnet.{name} must be finite and non-negative, got {v!r}")
            object.__setattr__(self, name, v)
        if self.inertia is not None:
            v = float(self.inertia)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"Magnet.inertia must be finite and non-negative, got {v!r}")
            object.__setattr__(self, "inertia", v)

    @property
    def transverse_inertia(self) -> float:
        """Rotary inertia (kg·m²) about a transverse axis through the centre (``inertia`` or its default)."""
        return self.mass * self.length**2 / 12 if self.inertia is None else float(self.inertia)


@dataclass(frozen=True)
class Discretisation:
    """The PRB chain of a robot (SI units, numpy arrays).

    Attributes:
        joint_s: arc length of each joint, ``(N,)``.
        link_lengths: rigid link lengths, ``(N + 1,)`` (they sum to ``L``).
        link_start: arc length where each link begins, ``(N + 1,)``.
        joint_spans: the arc-length interval ``[start, end)`` of the rod each joint represents ``(N, 2)``
            (Hencky: centred on the joint; uniform: starting at it); they tile the elastic sections.
        stiffness: joint stiffness ``(N, d)`` in N·m/rad (``EI/h`` bending, ``GJ/h`` torsion, ``h`` the
            span's length).
        rest_angles: pre-curvature joint angles ``θ̄`` ``(N, d)``.
        link_mass: mass of each link (kg), ``(N + 1,)``.
        sections: the elastic sections ``(S, 2)`` (arc-length intervals, base to tip), each discretised on
            its own with the layout; the joint spans of a section tile it. Sections meet at point loads and
            end at rigid segments, where the continuum curvature may jump.
    """

    joint_s: np.ndarray
    link_lengths: np.ndarray
    link_start: np.ndarray
    joint_spans: np.ndarray
    stiffness: np.ndarray
    rest_angles: np.ndarray
    link_mass: np.ndarray
    sections: np.ndarray

    @property
    def n_joints(self) -> int:
        return int(self.joint_s.shape[0])

    def link_of(self, s: float) -> int:
        """Index of the link that holds arc length ``s``: a zero-length link at ``s`` (the Gauss layout's
        load links) if there is one, else the link containing it (a point on a joint belongs to the
        proximal link)."""
        k = int(np.searchsorted(self.joint_s, s, side="left"))
        tol = 1e-12 * float(self.link_lengths.sum())
        if (
            k + 1 < self.link_lengths.size
            and self.link_lengths[k + 1] <= tol
            and abs(self.joint_s[k] - s) <= tol
        ):
            return k + 1
        return k


_GAUSS_RULES = {
    1: (np.array([0.5]), np.array([1.0])),
    2: (0.5 + np.array([-0.5, 0.5]) / math.sqrt(3.0), np.array([0.5, 0.5])),
    3: (0.5 + np.array([-0.5, 0.0, 0.5]) * math.sqrt(0.6), np.array([5.0, 8.0, 5.0]) / 18.0),
}
"""Gauss–Legendre nodes and weights on [0, 1] by number of points."""


def _section_joints(
    a: float, b: float, n: int, layout: str, end_joint: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint positions and the arc-length interval ``[lo, hi)`` each joint represents for one elastic
    section ``[a, b]`` with ``n`` joints (``gauss``: see :func:`_gauss_section`)."""
    if layout == "gauss":
        return _gauss_section(a, b, n - int(end_joint), end_joint)
    h = (b - a) / n
    k = np.arange(n, dtype=float)
    s = a + (k + 0.5) * h if layout == "hencky" else a + k * h
    lo = s - h / 2 if layout == "hencky" else s
    return s, lo, lo + h


def _gauss_section(
    a: float, b: float, points: int, end_joint: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Gauss layout of ``[a, b]`` with ``points`` links: pieces of two Gauss points (one of three when
    ``points`` is odd), each link as long as its node's weight and pointing along the tangent at the node,
    a joint between consecutive links representing the arc between their nodes, and a joint at each end
    of the section (the links beyond them are zero-length load links, the clamp or a rigid segment). A
    free tip (``end_joint`` False) has no end joint: the last joint represents the arc up to the tip (a
    joint on the free end would see no moment under forces and leave the last two links parallel)."""
    sizes = [2] * (points // 2) if points > 1 else [1]
    if points > 1 and points % 2:
        sizes[-1] = 3
    piece = (b - a) * np.asarray(sizes, dtype=float) / sum(sizes)
    starts = a + np.r_[0.0, np.cumsum(piece)[:-1]]
    nodes = np.concatenate(
        [c + ln * _GAUSS_RULES[p][0] for c, ln, p in zip(starts, piece, sizes, strict=True)]
    )
    widths = np.concatenate([ln * _GAUSS_RULES[p][1] for ln, p in zip(piece, sizes, strict=True)])
    inner = a + np.cumsum(widths)[:-1]
    if end_joint:
        return np.r_[a, inner, b], np.r_[a, nodes], np.r_[nodes, b]
    return np.r_[a, inner], np.r_[a, nodes[:-1]], np.r_[nodes[:-1], b]


SPLIT_DIGITS = 9
"""Decimals to which the joints' quotas per section are rounded before they are shared (see
:func:`_share_joints`)."""


def _split_sections(
    elastic: list[tuple[float, float]], points: Sequence[float], tol: float
) -> list[tuple[float, float]]:
    """Split the elastic intervals at the interior ``points`` (points closer than ``tol`` to an end or to
    each other are merged)."""
    out: list[tuple[float, float]] = []
    for a, b in elastic:
        cuts = sorted(p for p in points if a + tol < p < b - tol)
        edges = [a]
        for p in cuts:
            if p - edges[-1] > tol:
                edges.append(p)
        edges.append(b)
        out.extend(itertools.pairwise(edges))
    return out


def _share_joints(lengths: list[float], n: int) -> list[int]:
    """Split ``n ≥ len(lengths)`` joints among sections in proportion to length (largest remainder, ≥ 1
    each).

    The quotas ``n·ℓ_i/Σℓ`` are rounded to ``SPLIT_DIGITS`` decimals first, so the split is a function of the
    section ratios alone (a robot scaled by any factor gets the same split; equal sections have exactly
    equal remainders), and equal remainders are served from the ends inwards (last, first, second-to-last,
    …), so a symmetric robot gets a symmetric split whenever one exists."""
    total = sum(lengths)
    raw = [round(n * x / total, SPLIT_DIGITS) for x in lengths]
    counts = [max(1, math.floor(r)) for r in raw]
    k = len(raw)
    outside_in = sorted(range(k), key=lambda i: min(i, k - 1 - i) * 2 + (i < k - 1 - i))  # last, first, …
    order = sorted(outside_in, key=lambda i: raw[i] - math.floor(raw[i]), reverse=True)  # stable: ties keep
    i = 0
    while sum(counts) < n:
        counts[order[i % len(order)]] += 1
        i += 1
    while sum(counts) > n:
        j = max(range(len(counts)), key=lambda q: counts[q] - raw[q])
        counts[j] -= 1
    return counts


@dataclass(frozen=True)
class Robot:
    """A slender elastic robot clamped at its base, undeformed along +z.

    Stiffness is given either directly (``EI``, ``GJ``; scalars, per-joint arrays of length
    ``n_joints`` or callables of arc length) or from material and section (``youngs_modulus``,
    ``poisson``, ``outer_diameter``, ``inner_diameter``).

    Args:
        length: robot length ``L`` (m).
        n_joints: number of elastic joints ``N`` (≥ 1).
        EI: bending stiffness (N·m²).
        GJ: torsional stiffness (N·m²); default ``EI / (1 + ν)`` (circular section, ``J = 2I``).
        youngs_modulus, poisson, outer_diameter, inner_diameter: material and section, used when
            ``EI`` is not given.
        density: mass density (kg/m³) for gravity and the dynamics (link masses ``ρ A l`` and rotary
            inertia ``ρ I`` per length); 0 disables link masses.
        precurvature: rest curvature (1/m): a scalar (planar, about +y) or ``(κ_x, κ_y, τ)``,
            or a callable of arc length returning such values; joint rest angles are curvature × the
            length each joint represents.
        planar: one DoF per joint (bending in the x–z plane) instead of three (exp map with torsion).
        layout: ``"hencky"``, ``"uniform"`` or ``"gauss"``.
        split_at_loads: split the elastic sections at point loads (point magnets inside the robot, tendon
            terminations and disks) so that each load sits at a section boundary (default); False puts
            them on whichever link contains them (first order; kept for comparison).
    """

    length: float
    n_joints: int
    EI: StiffnessLike | None = None
    GJ: StiffnessLike | None = None
    youngs_modulus: float | None = None
    poisson: float = 0.5
    outer_diameter: float | None = None
    inner_diameter: float = 0.0
    density: float = 0.0
    precurvature: float | Sequence[float] | Callable[[np.ndarray], np.ndarray] = 0.0
    planar: bool = True
    layout: str = "hencky"
    split_at_loads: bool = True

    def __post_init__(self) -> None:
        _positive("Robot.length", self.length)
        if (
            isinstance(self.n_joints, bool)
            or not isinstance(self.n_joints, int | np.integer)
            or self.n_joints < 1
        ):
            raise ValueError(f"Robot.n_joints must be an integer >= 1, got {self.n_joints!r}")
        if self.layout not in LAYOUTS:
            raise ValueError(f"Robot.layout must be one of {', '.join(LAYOUTS)}, got {self.layout!r}")
        if not isinstance(self.planar, bool | np.bool_):
            raise ValueError(f"Robot.planar must be True or False, got {self.planar!r}")
        for name in ("youngs_modulus", "outer_diameter"):
            if getattr(self, name) is not None:
                _positive(f"Robot.{name}", getattr(self, name))
        if self.EI is None and (self.youngs_modulus is None or self.outer_diameter is None):
            raise ValueError("Robot needs EI or (youngs_modulus and outer_diameter)")
        outer = math.inf if self.outer_diameter is None else self.outer_diameter
        if not 0 <= self.inner_diameter < outer:
            raise ValueError(
                f"Robot.inner_diameter must lie in [0, outer_diameter), got {self.inner_diameter!r}"
            )
        if not -1 < self.poisson <= 0.5:
            raise ValueError(f"Robot.poisson must lie in (-1, 0.5], got {self.poisson!r}")
        if not math.isfinite(self.density) or self.density < 0:
            raise ValueError(f"Robot.density must be finite and non-negative, got {self.density!r}")
        if self.density > 0 and self.outer_diameter is None:
            raise ValueError("Robot.density needs outer_diameter (the section area gives the link masses)")
        for name in ("EI", "GJ"):
            if getattr(self, name) is not None:
                self._check_stiffness(name, getattr(self, name))
        self._check_precurvature()

    def _profile_points(self) -> np.ndarray:
        """Arc lengths ``(101,)`` at which functions of arc length are checked and averaged."""
        return np.linspace(0, self.length, 101)

    def _evaluate(self, name: str, fn: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """``fn`` at :meth:`_profile_points`, as floats; an exception names the field."""
        try:
            return np.asarray(fn(self._profile_points()), dtype=float)
        except Exception as exc:
            raise ValueError(f"Robot.{name}(s) failed at s in [0, L]: {type(exc).__name__}: {exc}") from None

    def _check_stiffness(self, name: str, value: StiffnessLike) -> None:
        """A scalar, ``n_joints`` values or a function of arc length; positive and finite."""
        if callable(value):
            out = self._evaluate(name, value)
            if out.size not in (1, 101):
                raise ValueError(
                    f"Robot.{name}(s) must return one value per arc length (shape (P,) for s of shape (P,)), "
                    f"got shape {out.shape}"
                )
        else:
            try:
                out = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(
                    f"Robot.{name} must be numbers or a function of arc length, got {value!r}"
                ) from None
            if out.size not in (1, self.n_joints):
                raise ValueError(
                    f"Robot.{name} must be a scalar, a callable or have n_joints={self.n_joints} entries, "
                    f"got shape {out.shape}"
                )
        if not np.all(np.isfinite(out)) or np.any(out <= 0):
            raise ValueError(f"Robot.{name} must be positive and finite everywhere, got min {np.min(out)!r}")

    def _check_precurvature(self) -> None:
        """A scalar, ``(κx, κy, τ)``, per joint ``(N,)`` (planar) or ``(N, 3)``, or a function of arc length
        returning such values per point; finite; a planar robot bends about +y only."""
        value = self.precurvature
        if callable(value):
            kappa, n = self._evaluate("precurvature", value), self._profile_points().size
        else:
            try:
                kappa, n = np.asarray(value, dtype=float), self.n_joints
            except (TypeError, ValueError):
                raise ValueError(f"Robot.precurvature must be numbers or a function, got {value!r}") from None
        per_joint = self.planar and kappa.shape == (n,)
        vector = kappa.shape in ((3,), (n, 3))
        if not (kappa.size == 1 or per_joint or vector):
            raise ValueError(
                "Robot.precurvature must be a scalar, (κx, κy, τ), one value per joint (planar) or per joint "
                f"(κx, κy, τ) — or a function of arc length returning such values; got shape {kappa.shape}"
            )
        if not np.all(np.isfinite(kappa)):
            raise ValueError("Robot.precurvature must be finite")
        if self.planar and vector and not per_joint and np.any(kappa.reshape(-1, 3)[:, [0, 2]] != 0):
            raise ValueError(
                "Robot.precurvature: a planar robot bends about +y only, so κx and τ must be 0 "
                f"(got {value!r}); use planar=False"
            )

    @property
    def joints_per_section(self) -> int:
        """Fewest joints of an elastic section: 2 in the Gauss layout (one at each end), else 1."""
        return 2 if self.layout == "gauss" else 1

    @property
    def dof_per_joint(self) -> int:
        return 1 if self.planar else 3

    @property
    def area(self) -> float:
        if self.outer_diameter is None:
            return 0.0
        return math.pi * (self.outer_diameter**2 - self.inner_diameter**2) / 4

    @property
    def nominal_EI(self) -> float:
        """Reference bending stiffness (N·m²): the mean over the robot, used for non-dimensionalisation."""
        return float(np.mean(self._ei_samples()))

    @property
    def compliant_EI(self) -> float:
        """Harmonic-mean bending stiffness L / ∫ds/EI (N·m²): the stiffness that governs how far loads bend
        the robot (a short stiff segment barely changes it); it sizes the continuation's load levels."""
        ei = self._ei_samples()
        return float(ei[0]) if np.all(ei == ei[0]) else float(1.0 / np.mean(1.0 / ei))

    def _ei_samples(self) -> np.ndarray:
        """EI at :meth:`_profile_points`, or the joints' values when it is given per joint."""
        value = self._ei_default()
        if not callable(value) and np.size(value) == self.n_joints > 1:
            return np.asarray(value, dtype=float).reshape(-1)
        return self._field("EI", value, self._profile_points())

    def _ei_default(self) -> StiffnessLike:
        if self.EI is not None:
            return self.EI
        assert self.youngs_modulus is not None and self.outer_diameter is not None
        inertia = math.pi * (self.outer_diameter**4 - self.inner_diameter**4) / 64
        return self.youngs_modulus * inertia

    def _field(self, name: str, value: StiffnessLike, s: np.ndarray) -> np.ndarray:
        """Evaluate a scalar/per-joint/callable stiffness at arc lengths ``s``."""
        out: np.ndarray
        if callable(value):
            out = np.asarray(value(s), dtype=float).reshape(-1)
            if out.shape != s.shape:
                out = np.broadcast_to(out, s.shape).copy()
        else:
            arr = np.asarray(value, dtype=float).reshape(-1)
            if arr.size == 1:
                out = np.full(s.shape, float(arr[0]))
            elif arr.size == s.size:
                out = arr.copy()
            else:
                raise ValueError(
                    f"Robot.{name} must be a scalar, a callable or have n_joints={s.size} entries"
                )
        if not np.all(np.isfinite(out)) or np.any(out <= 0):
            raise ValueError(f"Robot.{name} must be positive and finite everywhere, got min {out.min()!r}")
        return out

    def discretise(self, magnets: Sequence[Magnet] = (), split_at: Sequence[float] = ()) -> Discretisation:
        """Build the PRB chain: rigid segments for magnets of finite length, and (``split_at_loads``) the
        elastic sections split at point magnets and at the arc lengths ``split_at`` (m) of other point loads.
        """
        L = self.length
        for j, mag in enumerate(magnets):
            if not 0 < mag.s <= L:
                raise ValueError(f"magnets[{j}].s = {mag.s!r} lies outside the robot (0, L={L}]")
            if mag.length > 0 and (mag.s - mag.length / 2 < 0 or mag.s + mag.length / 2 > L + 1e-12 * L):
                raise ValueError(
                    f"magnets[{j}] segment [{mag.s - mag.length / 2}, {mag.s + mag.length / 2}] "
                    f"leaves the robot [0, {L}]"
                )
        for s_k in split_at:
            if not (math.isfinite(s_k) and 0 < s_k <= L * (1 + 1e-12)):
                raise ValueError(f"split point s = {s_k!r} lies outside the robot (0, L={L}]")
        rigid = sorted((m.s - m.length / 2, min(m.s + m.length / 2, L)) for m in magnets if m.length > 0)
        elastic: list[tuple[float, float]] = []
        cursor = 0.0
        for a, b in rigid:
            if a < cursor - 1e-12 * L:
                raise ValueError("rigid magnet segments overlap")
            if a > cursor:
                elastic.append((cursor, a))
            cursor = max(cursor, b)
        if cursor < L:
            elastic.append((cursor, L))
        if not elastic:
            raise ValueError("rigid magnet segments cover the whole robot: no elastic joint left")
        points = [m.s for m in magnets if m.length == 0] + [float(x) for x in split_at]
        sections = _split_sections(elastic, points if self.split_at_loads else [], 1e-9 * L)
        per_section = self.joints_per_section
        if self.n_joints < per_section * len(sections):
            raise ValueError(
                f"Robot.n_joints={self.n_joints} is smaller than the number of elastic sections "
                f"({len(sections)}: split at rigid segments and point loads)"
                + (
                    f" times the {self.layout} layout's {per_section} joints per section"
                    if per_section > 1
                    else ""
                )
                + f"; use n_joints >= {per_section * len(sections)}"
                + (" or split_at_loads=False" if self.split_at_loads and points else "")
            )
        lengths = [b - a for a, b in sections]
        # Gauss: an end joint on every section but a free tip's (one with no point load at L)
        tip_loaded = any(p >= L * (1 - 1e-9) for p in points)
        ends = [per_section > 1 and (b < L * (1 - 1e-9) or tip_loaded) for _, b in sections]
        counts = [
            c + e for c, e in zip(_share_joints(lengths, int(self.n_joints) - sum(ends)), ends, strict=True)
        ]
        joint_s, span_lo, span_hi = (
            np.concatenate(x)
            for x in zip(
                *(
                    _section_joints(a, b, n, self.layout, e)
                    for (a, b), n, e in zip(sections, counts, ends, strict=True)
                ),
                strict=True,
            )
        )
        s, h = joint_s, span_hi - span_lo
        edges = np.concatenate(([0.0], s, [L]))
        link_lengths = np.diff(edges)
        at = (span_lo + span_hi) / 2 if self.layout == "gauss" else s  # where a joint's stiffness is taken
        ei = self._field("EI", self._ei_default(), at)
        gj = self._field("GJ", self.GJ, at) if self.GJ is not None else ei / (1 + self.poisson)
        if self.planar:
            stiffness = (ei / h)[:, None]
        else:
            stiffness = np.stack((ei / h, ei / h, gj / h), axis=1)
        kappa = self.precurvature(at) if callable(self.precurvature) else self.precurvature
        kappa = np.asarray(kappa, dtype=float)
        d = self.dof_per_joint
        if kappa.size == 1 or (self.planar and kappa.shape == s.shape):
            kappa3 = np.zeros((s.size, 3))
            kappa3[:, 1] = kappa.reshape(-1)
        elif kappa.shape[-1:] == (3,) and kappa.size in (3, 3 * s.size):
            kappa3 = np.broadcast_to(kappa.reshape(-1, 3), (s.size, 3))
        else:
            raise ValueError(
                f"Robot.precurvature must be a scalar, (κx, κy, τ) or per joint; got {kappa.shape}"
            )
        if not np.all(np.isfinite(kappa3)):
            raise ValueError("Robot.precurvature must be finite")
        rest = (kappa3 * h[:, None])[:, 1:2] if d == 1 else kappa3 * h[:, None]
        link_mass = self.density * self.area * link_lengths
        return Discretisation(
            joint_s=s,
            link_lengths=link_lengths,
            link_start=edges[:-1],
            joint_spans=np.stack((span_lo, span_hi), axis=1),
            stiffness=stiffness,
            rest_angles=np.ascontiguousarray(rest, dtype=float),
            link_mass=link_mass,
            sections=np.asarray(sections, dtype=float).reshape(-1, 2),
        )
