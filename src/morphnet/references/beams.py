"""Small-amplitude vibration of a clamped-free Euler–Bernoulli beam (pure numpy + scipy).

Modes ``φ_n(x) = cosh βx − cos βx − σ_n (sinh βx − sin βx)``, ``σ_n = (cosh β + cos β)/(sinh β + sin β)``,
with ``β = β_n / L`` and ``β_n`` the roots of ``1 + cos β cosh β = 0`` (1.87510, 4.69409, 7.85476, …);
``ω_n = β_n² √(EI / (ρA L⁴))``; normalised so that ``∫₀ᴸ φ_n² dx = L``, hence ``φ_n(L) = ±2``. A tip force
``P`` switched on at ``t = 0`` on the beam at rest drives every mode like a step-loaded oscillator: with
modal damping ratios ``ζ_n`` the tip deflection is

    w(L, t) = Σ_n P L³ φ_n(L)² / (EI β_n⁴) · [1 − e^{−ζ_n ω_n t} (cos ω_dn t + ζ_n/√(1 − ζ_n²) sin ω_dn t)],

which sums to the static ``P L³ / (3 EI)`` as ``t → ∞`` (standard beam-vibration texts, e.g. Meirovitch,
*Fundamentals of Vibrations*, and Rao, *Vibration of Continuous Systems*).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.optimize import brentq

__all__ = ["cantilever_roots", "cantilever_step_tip", "mode_slope"]


def cantilever_roots(n: int) -> np.ndarray:
    """The first ``n`` roots ``β_n L`` of ``1 + cos β cosh β = 0`` ``(n,)``."""

    def f(b: float) -> float:
        return math.cos(b) + 1.0 / math.cosh(b)  # (1 + cos β cosh β) / cosh β, well scaled

    return np.array(
        [brentq(f, (k - 0.5) * math.pi - 1.0, (k - 0.5) * math.pi + 1.0, xtol=1e-15) for k in range(1, n + 1)]
    )


def mode_slope(beta: float, length: float) -> Callable[[np.ndarray], np.ndarray]:
    """The slope ``φ'(s)`` of the mode with root ``beta = β_n L`` on a beam of ``length``."""
    sigma = (math.cosh(beta) + math.cos(beta)) / (math.sinh(beta) + math.sin(beta))

    def slope(s: np.ndarray) -> np.ndarray:
        x = beta * np.asarray(s, dtype=float) / length
        return (beta / length) * (np.sinh(x) + np.sin(x) - sigma * (np.cosh(x) - np.cos(x)))

    return slope


def cantilever_step_tip(
    t: np.ndarray, omega1: float, modes: int = 12, zeta: Callable[[np.ndarray], np.ndarray] | None = None
) -> np.ndarray:
    """Tip deflection after a tip-force step, in units of the static ``P L³/(3 EI)``, at times ``t`` (s) for
    a beam whose first natural frequency is ``omega1`` (rad/s); ``zeta(ω_n)`` the modal damping ratios
    (default none). Sums ``modes`` modes (the n-th contributes ``12/β_n⁴``)."""
    b = cantilever_roots(modes)
    w = omega1 * (b / b[0]) ** 2
    z = np.zeros_like(w) if zeta is None else np.asarray(zeta(w), dtype=float)
    t = np.asarray(t, dtype=float)[..., None]
    wd = w * np.sqrt(np.clip(1 - z * z, 0.0, None))
    response = 1 - np.exp(-z * w * t) * (
        np.cos(wd * t) + z / np.sqrt(np.clip(1 - z * z, 1e-300, None)) * np.sin(wd * t)
    )
    return (12.0 / b**4 * response).sum(-1)
