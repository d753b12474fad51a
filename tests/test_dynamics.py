"""Dynamics of the PRB chain against continuum and analytic references (docs/physics.md §8).

References: clamped-free Euler–Bernoulli natural frequencies ``ω_n = (β_n L)² √(EI/(ρ A L⁴))``; the damping
ratio of a stiffness-proportional (Kelvin–Voigt) damper ``ζ = τ ω / 2`` through the logarithmic decrement
``δ = 2πζ/√(1 − ζ²)``; the dynamic amplification 2 of a step load on an undamped oscillator; the large-
deflection elastica (Bisshopp–Drucker) for the settled state; Rayleigh's quotient for a tip mass.
"""

from __future__ import annotations

import itertools
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from morphnet.dynamics.actuation import RotatingField, Schedule, ramp, step
from morphnet.dynamics.simulate import Damping, MotionStatus, SimulationOptions, simulate
from morphnet.physics.loads import TipForce, UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene
from morphnet.references.beams import cantilever_roots, mode_slope

L, E, RHO = 0.05, 1.0e6, 1100.0
BETA_L = tuple(cantilever_roots(3))  # 1.87510, 4.69409, 7.85476


def cantilever(
    n: int = 20, d: float = 0.5e-3, planar: bool = True, magnets: tuple[Magnet, ...] = ()
) -> Scene:
    return Scene(
        Robot(L, n, youngs_modulus=E, outer_diameter=d, density=RHO, planar=planar), magnets, [TipForce()]
    )


def omega(scene: Scene, mode: int = 0) -> float:
    r = scene.robot
    return BETA_L[mode] ** 2 * math.sqrt(r.nominal_EI / (RHO * r.area * L**4))


def crossings(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Times of the zero crossings of ``x(t)`` (linear interpolation)."""
    i = np.nonzero(np.sign(x[1:]) != np.sign(x[:-1]))[0]
    return t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])


def period(t: np.ndarray, x: np.ndarray) -> float:
    z = crossings(t, x)
    return 2 * float(np.polyfit(np.arange(z.size), z, 1)[0])


def hold(scene: Scene, u: list[float] | None = None) -> Schedule:
    return Schedule(torch.tensor([[u or [0.0] * scene.actuation_dim]], dtype=torch.float64), [0.0])


def mode_shape(scene: Scene, mode: int, amplitude: float) -> torch.Tensor:
    """Joint angles ``(1, N, 1)`` of the continuum mode ``mode`` (slope increments over the joint spans)."""
    slope = mode_slope(BETA_L[mode], L)
    spans = scene.discretisation.joint_spans
    th = slope(spans[:, 1]) - slope(spans[:, 0])
    return torch.as_tensor(amplitude * th / np.abs(th).max())[None, :, None]


# ------------------------------------------------------------------------------------------ frequencies
def test_first_frequency_within_half_a_percent_and_energy_conserved() -> None:
    sc = cantilever(20)
    w1 = omega(sc)
    dt = 2 * math.pi / w1 / 100
    th0 = sc.solve([1e-3 * sc.robot.nominal_EI / L**2, 0.0]).theta
    mo = simulate(sc, hold(sc), SimulationOptions(dt=dt, duration=400 * dt), theta0=th0)
    f = 2 * math.pi / period(mo.times.numpy(), mo.positions[0, :, -1, 0].numpy())
    assert abs(f / w1 - 1) < 5e-3
    e = mo.energy[0]
    assert float((e - e[0]).abs().max() / e[0]) < 1e-8  # undamped midpoint, linear regime
    assert (mo.status == MotionStatus.OK).all()
    assert mo.summary()["mean_iterations_per_step"] <= 3


@pytest.mark.slow
def test_three_frequencies_converge_second_order_in_n() -> None:
    errors = {}
    for n in (10, 20, 40):
        sc = cantilever(n)
        for mode in range(3):
            w = omega(sc, mode)
            dt = 2 * math.pi / w / 200
            mo = simulate(
                sc, hold(sc), SimulationOptions(dt=dt, duration=1200 * dt), theta0=mode_shape(sc, mode, 1e-4)
            )
            x = mo.theta[0, :, :, 0].numpy() @ mode_shape(sc, mode, 1.0)[0, :, 0].numpy()
            errors[n, mode] = abs(2 * math.pi / period(mo.times.numpy(), x) / w - 1)
    print({k: f"{v:.2e}" for k, v in errors.items()})
    for mode in range(3):
        # from N = 10 to 20 (at N = 40 the first mode's 5e-5 meets the time step's and the section's rotary
        # inertia's own shifts of the same size, which the Euler–Bernoulli reference leaves out)
        order = math.log2(errors[10, mode] / errors[20, mode])
        assert 1.7 < order < 2.6, (mode, errors)
        assert errors[40, mode] < errors[20, mode]
    assert errors[20, 0] < 5e-3


def test_tip_mass_shifts_frequency_as_rayleigh_and_the_frequency_equation_say() -> None:
    """A point tip mass ``μ ρAL``: the exact first root of ``1 + cos β cosh β + μβ (cos β sinh β −
    sin β cosh β) = 0`` (Euler–Bernoulli) within 0.5 %, and Rayleigh's estimate with the static shape,
    ``ω² = 3EI / (L³ (m_tip + 33/140 ρAL))``, within its own ~1.5 % error."""
    from scipy.optimize import brentq

    mu = 1.0
    bare = cantilever(20)
    rod = RHO * bare.robot.area * L
    sc = cantilever(20, magnets=(Magnet(L, (0.0, 0.0, 0.0), mass=mu * rod),))
    ei = sc.robot.nominal_EI

    def equation(b: float) -> float:
        return (
            1
            + math.cos(b) * math.cosh(b)
            + mu * b * (math.cos(b) * math.sinh(b) - math.sin(b) * math.cosh(b))
        )

    beta = brentq(equation, 0.5, BETA_L[0])
    w_exact = beta**2 * math.sqrt(ei / (RHO * sc.robot.area * L**4))
    w_rayleigh = math.sqrt(3 * ei / (L**3 * (mu + 33 / 140) * rod))
    dt = 2 * math.pi / w_exact / 100
    th0 = sc.solve([1e-3 * ei / L**2, 0.0]).theta
    mo = simulate(sc, hold(sc), SimulationOptions(dt=dt, duration=300 * dt), theta0=th0)
    w = 2 * math.pi / period(mo.times.numpy(), mo.positions[0, :, -1, 0].numpy())
    assert abs(w / w_exact - 1) < 5e-3
    assert abs(w / w_rayleigh - 1) < 2e-2
    assert w < 0.7 * omega(bare)  # the shift itself


# ------------------------------------------------------------------------------------------ damping
def test_free_decay_log_decrement_equals_modal_damping_ratio() -> None:
    sc = cantilever(20)
    w1 = omega(sc)
    zeta = 0.03
    damping = Damping.from_ratio(zeta, w1 / (2 * math.pi))
    dt = 2 * math.pi / w1 / 100
    th0 = sc.solve([1e-3 * sc.robot.nominal_EI / L**2, 0.0]).theta
    mo = simulate(sc, hold(sc), SimulationOptions(dt=dt, duration=600 * dt), damping, theta0=th0)
    x = mo.positions[0, :, -1, 0].numpy()
    t = mo.times.numpy()
    w_prb = 2 * math.pi / period(t, x)
    zeta_prb = damping.retardation * w_prb / 2  # the PRB's first mode has ζ = τ ω₁ / 2
    peaks = [i for i in range(1, x.size - 1) if x[i] > x[i - 1] and x[i] >= x[i + 1]][1:]
    delta = np.polyfit(np.arange(len(peaks)), np.log(x[peaks]), 1)[0]
    assert abs(-delta / (2 * math.pi * zeta_prb / math.sqrt(1 - zeta_prb**2)) - 1) < 2e-2


# ------------------------------------------------------------------------------------------ step loads
def test_step_tip_force_overshoots_twice_the_static_deflection() -> None:
    sc = cantilever(20)
    w1 = omega(sc)
    p = 1e-3 * sc.robot.nominal_EI / L**2
    static = float(sc.solve([p, 0.0]).positions[0, -1, 0])
    dt = 2 * math.pi / w1 / 100
    rest = torch.zeros(1, 20, 1, dtype=torch.float64)
    mo = simulate(
        sc, step([0.0, 0.0], [p, 0.0], 0.0), SimulationOptions(dt=dt, duration=100 * dt), theta0=rest
    )
    peak = float(mo.positions[0, :, -1, 0].max())
    assert 1.95 < peak / static < 2.1


def test_damped_step_settles_on_the_elastica() -> None:
    sc = cantilever(20, d=2e-3)
    ei = sc.robot.nominal_EI
    w1 = omega(sc)
    dt = 2 * math.pi / w1 / 40
    loads = torch.tensor([[2.0, 0.0], [5.0, 0.0]], dtype=torch.float64) * ei / L**2
    # the force is switched on after the first step: the motion starts straight, at rest
    mo = simulate(
        sc,
        step(torch.zeros_like(loads), loads, 0.5 * dt),
        SimulationOptions(dt=dt, duration=240 * dt, save_every=240),
        Damping.from_ratio(0.7, w1 / (2 * math.pi)),
    )
    assert float(mo.positions[:, 0, -1, 0].abs().max()) < 1e-12  # the first kept state: straight
    t_end = mo.tangents[:, -1, -1]
    angle = torch.rad2deg(torch.atan2(t_end[:, 0], t_end[:, 2]))
    deflection = mo.positions[:, -1, -1, 0] / L
    # continuum elastica; the PRB at N = 20 is within 0.02° and 1e-3 L of it
    assert torch.allclose(angle, torch.tensor([44.79, 69.63], dtype=angle.dtype), atol=0.1)
    assert torch.allclose(deflection, torch.tensor([0.4935, 0.7138], dtype=angle.dtype), atol=1.5e-3)
    # settled: the midpoint rule is not L-stable, its stiffest (overdamped) modes decay slowly at the step
    # frequency, so some kinetic energy is left after six periods
    assert float(mo.kinetic[:, -1].max()) < 1e-6 * float(mo.elastic[:, -1].min())


# ------------------------------------------------------------------------------------------ time step
def test_time_step_convergence_is_second_order_and_independent_of_n() -> None:
    errors = {}
    for n in (10, 20):
        sc = cantilever(n)
        w1 = omega(sc)
        th0 = mode_shape(sc, 0, 1e-3)
        t_end = 1.25 * 2 * math.pi / w1  # near a zero crossing: the phase error shows at first order
        tips = {}
        for k in (10, 20, 40, 160):
            mo = simulate(
                sc, hold(sc), SimulationOptions(dt=t_end / k, duration=t_end, save_every=k), theta0=th0
            )
            tips[k] = float(mo.positions[0, -1, -1, 0])
            amplitude = float(mo.positions[0, 0, -1, 0])
        errors[n] = [abs(tips[k] - tips[160]) / amplitude for k in (10, 20, 40)]
        assert 3.3 < errors[n][0] / errors[n][1] < 4.7 and 3.3 < errors[n][1] / errors[n][2] < 4.7
    # the relative error at a given step does not grow with N (no CFL limit): the same within 10 %
    assert abs(errors[20][1] / errors[10][1] - 1) < 0.1


# ------------------------------------------------------------------------------------------ batches, spatial
def test_spatial_chain_moves_like_the_planar_one() -> None:
    planar, spatial = cantilever(8, d=2e-3), cantilever(8, d=2e-3, planar=False)
    ei = planar.robot.nominal_EI
    dt = 2 * math.pi / omega(planar) / 40
    opts = SimulationOptions(dt=dt, duration=30 * dt, save_every=10)
    a = simulate(planar, step([0.0, 0.0], [2 * ei / L**2, 0.0], 0.0), opts)
    b = simulate(spatial, step([0.0, 0.0, 0.0], [2 * ei / L**2, 0.0, 0.0], 0.0), opts)
    assert torch.allclose(a.positions, b.positions, atol=1e-9)
    assert torch.allclose(a.kinetic, b.kinetic, rtol=1e-8, atol=1e-15)


def test_batch_equals_one_sample_at_a_time() -> None:
    sc = cantilever(10, d=2e-3)
    ei = sc.robot.nominal_EI
    dt = 2 * math.pi / omega(sc) / 20
    loads = torch.tensor([[0.0, 0.0], [3.0, 0.0], [1.0, 0.0]], dtype=torch.float64) * ei / L**2
    opts = SimulationOptions(dt=dt, duration=6 * dt)
    mo = simulate(sc, step(torch.zeros_like(loads), loads, 0.0), opts)
    one = simulate(sc, step([0.0, 0.0], loads[1], 0.0), opts)
    assert torch.allclose(mo.theta[1], one.theta[0], rtol=0, atol=1e-12)


def test_a_failed_step_is_flagged_for_its_sample_while_the_others_go_on() -> None:
    """One Newton iteration allowed: the sample at rest converges (zero correction), the loaded one cannot,
    even halved: it is flagged FAILED and frozen at its last good state, finite."""
    sc = cantilever(10, d=2e-3)
    loads = torch.tensor([[0.0, 0.0], [3.0, 0.0]], dtype=torch.float64) * sc.robot.nominal_EI / L**2
    rest = torch.zeros(2, 10, 1, dtype=torch.float64)
    mo = simulate(
        sc,
        step(torch.zeros_like(loads), loads, 0.0),
        SimulationOptions(dt=1e-3, duration=3e-3, max_iter=1),
        theta0=rest,
    )
    assert mo.status[0].tolist() == [MotionStatus.OK] * 4
    assert int(mo.status[1, -1]) == MotionStatus.FAILED
    assert torch.equal(mo.theta[1, -1], rest[1])
    assert torch.isfinite(mo.theta).all() and torch.isfinite(mo.energy).all()


def test_rotating_field_and_morse_counts_over_time() -> None:
    """A tip magnet (β = 3) in a field turned slowly through half a turn (damped): the tip angle follows the
    static arc solution θ_L = β sin(φ − θ_L); the count along the base tangent changes once the tip has
    turned past 90° (J → C)."""
    m = 1e-3
    sc = Scene(
        Robot(L, 10, youngs_modulus=E, outer_diameter=2e-3, density=RHO),
        [Magnet(L, (0.0, 0.0, m), mass=1e-4)],
        [UniformField()],
    )
    beta = 3.0
    b = beta * sc.robot.nominal_EI / (m * L)
    w1 = omega(sc)
    dt = 2 * math.pi / w1 / 10
    prof = RotatingField(sc, [0.0, b], frequency=w1 / (2 * math.pi) / 100)
    opts = SimulationOptions(dt=dt, duration=500 * dt, save_every=10)
    mo = simulate(sc, prof, opts, Damping.from_ratio(1.0, w1 / (2 * math.pi)))
    phi = prof.angle(mo.times, torch.zeros_like(mo.times, dtype=torch.int64))
    t = mo.tangents[0, :, -1]
    tip = torch.atan2(t[:, 0], t[:, 2])
    tip = tip + 2 * math.pi * (tip < -0.5)
    assert torch.allclose(tip - beta * torch.sin(phi - tip), torch.zeros_like(tip), atol=2e-2)
    counts = mo.counts["initial"][0]
    assert int(counts[0]) == 0 and int(counts.max()) >= 1
    assert len(mo.change_times("initial")[0]) >= 1


# ------------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: SimulationOptions(dt=0.0), "dt"),
        (lambda: SimulationOptions(dt=-1e-3), "dt"),
        (lambda: SimulationOptions(dt=3e-3, duration=1e-2), "duration"),
        (lambda: Damping(retardation=-1.0), "damping.retardation"),
        (lambda: Damping(viscosity=float("nan")), "damping.viscosity"),
        (lambda: Robot(L, 5, EI=1e-6, outer_diameter=1e-3, density=-1.0), "Robot.density"),
        (lambda: Magnet(L, (0, 0, 1), inertia=-1.0), "Magnet.inertia"),
        (lambda: Schedule(torch.tensor([[[float("nan"), 0.0]]]), [0.0]), "actuation path"),
        (lambda: RotatingField(cantilever(4), [0.0, 0.0], frequency=float("inf")), "frequency"),
        (lambda: ramp([0.0, 0.0], [1.0, 0.0], 1.0, 0.5), "t1"),
    ],
)
def test_bad_input_names_the_field(make, field) -> None:
    with pytest.raises(ValueError, match=re.escape(field)):
        make()


def test_bad_states_and_massless_robot() -> None:
    sc = cantilever(4)
    opts = SimulationOptions(dt=1e-3, duration=2e-3)
    bad = torch.zeros(1, 4, 1, dtype=torch.float64)
    bad[0, 1] = float("nan")
    with pytest.raises(ValueError, match="theta0"):
        simulate(sc, hold(sc), opts, theta0=bad)
    with pytest.raises(ValueError, match="rate0"):
        simulate(sc, hold(sc), opts, rate0=torch.zeros(1, 3, 1))
    massless = Scene(Robot(L, 4, EI=1e-6), loads=[TipForce()])
    with pytest.raises(ValueError, match=r"Robot\.density"):
        simulate(massless, hold(massless), opts)


@pytest.mark.slow
def test_slowly_rotated_damped_field_follows_the_trace_and_lags_at_the_fold_as_rate_to_two_thirds() -> None:
    """Tip magnet, β = 2, a field turned from 200° (the rotation's branch, from Scene.trace) past the fold the
    trace finds (219.24°, where θ_L = √(β² − 1)): before it the motion stays on the traced branch; it snaps
    after the fold with a lag that shrinks with the rate as the slow passage through a saddle-node predicts
    (lag ∝ rate^(2/3)); after settling it is on the trace's new branch."""
    m, n, beta = 1.8e-3, 10, 2.0
    sc = Scene(
        Robot(L, n, youngs_modulus=E, outer_diameter=2e-3, density=RHO),
        [Magnet(L, (0.0, 0.0, m), mass=1.2e-5)],
        [UniformField()],
    )
    b = beta * sc.robot.nominal_EI / (m * L)
    w1 = omega(sc)
    from morphnet.tracing.paths import rotated

    tr = sc.trace(rotated(sc, [0.0, b], np.radians(np.linspace(0.0, 260.0, 261))))
    k_fold = int(torch.nonzero(tr.jumped[0])[0, 0])
    fold = (k_fold - 1) + float(tr.fold_parameter[0, k_fold])  # deg: on the step k_fold − 1 → k_fold
    assert abs(fold - 219.24) < 0.01
    rates = torch.tensor([2e-3, 8e-3, 3.2e-2], dtype=torch.float64) * w1  # rad/s
    dt = 2 * math.pi / w1 / 20
    steps = math.ceil(math.radians(40.0) / float(rates[0]) / dt)
    prof = RotatingField(sc, [0.0, b], rates / (2 * math.pi), phase=math.radians(200.0))
    mo = simulate(
        sc, prof, SimulationOptions(dt=dt, duration=steps * dt, save_every=2),
        Damping.from_ratio(1.0, w1 / (2 * math.pi)), theta0=tr.theta[:, 200].expand(3, n, 1),
    )  # fmt: skip
    t = mo.tangents[:, :, -1]
    tip = torch.rad2deg(torch.atan2(t[..., 0], t[..., 2]))  # (3, T), in (−180°, 180°]
    index = torch.arange(3).repeat_interleave(mo.times.numel())
    phi = torch.rad2deg(prof.angle(mo.times.repeat(3), index)).reshape(3, -1)
    traced = torch.rad2deg(torch.atan2(tr.tangents[0, :, -1, 0], tr.tangents[0, :, -1, 2]))
    lags = []
    for k in range(3):
        before = phi[k] < fold - 2
        static = np.interp(phi[k][before].numpy(), np.arange(261.0), traced.numpy())
        assert np.abs(tip[k][before].numpy() - static).max() < 2.0 * (k + 1)
        snapped = torch.nonzero(tip[k] < 10.0)[0, 0]  # halfway between 99° and the landing near −80°
        lags.append(float(phi[k, snapped]) - fold)
    print(f"fold {fold:.4f}°, lags {lags} (deg) at rates {rates.tolist()} rad/s")
    assert all(x > 0 for x in lags) and lags[0] < lags[1] < lags[2]
    for slow, fast in itertools.pairwise(lags):
        assert 4 ** (2 / 3) * 0.75 < fast / slow < 4 ** (2 / 3) * 1.3, lags
    # the slowest sample has settled on the traced branch after the snap
    end = float(phi[0, -1])
    assert abs(float(tip[0, -1]) - float(np.interp(end, np.arange(261.0), traced.numpy()))) < 1.0


# ---------------------------------------------------------------------------------------- dynamic morphology
def tip_magnet_scene(n: int = 8) -> tuple[Scene, float]:
    """A 50 mm rod with a Ø1×2 mm tip magnet; returns the scene and β per tesla."""
    m = 1.8e-3
    sc = Scene(
        Robot(L, n, youngs_modulus=E, outer_diameter=2e-3, density=RHO),
        [Magnet(L, (0.0, 0.0, m), mass=1.2e-5)],
        [UniformField()],
    )
    return sc, m * L / sc.robot.nominal_EI


def test_a_field_step_lands_where_the_quasi_static_ramp_does_not() -> None:
    """β = 1.5: at 170° (bistable between the folds at 164.1° and 195.9°) the step from rest overshoots onto
    the other branch (C) while the slow ramp stays on the J branch; at 120° (one stable state) both agree.
    The landing state is a stable static equilibrium; transient classes exclude start and landing."""
    from morphnet.dynamics.snap import step_dataset, visited_counts
    from morphnet.tracing.paths import field

    sc, per_tesla = tip_magnet_scene()
    w1 = omega(sc)
    period = 2 * math.pi / w1
    after = np.stack([field(sc, 1.5 / per_tesla, math.radians(a)) for a in (170.0, 120.0)])
    opts = SimulationOptions(dt=period / 30, duration=period / 30 * 150, strategies=("initial", "distal"))
    data = step_dataset(sc, [0.0, 0.0], after, opts, Damping.from_ratio(0.05, w1 / (2 * math.pi)))
    assert data["labels/initial"].tolist() == [1, 0] and data["quasi_static/initial"].tolist() == [0, 0]
    assert data["start/initial"].tolist() == [0, 0] and not data["failed"].any()
    for k in range(2):
        seen = visited_counts(data["transient/initial"][k])
        assert data["labels/initial"][k] not in seen and data["start/initial"][k] not in seen
    assert np.isfinite(data["settling_time"]).all() and (data["settling_time"] < 5 * period).all()
    np.testing.assert_allclose(data["actuation"], after, atol=0)


def test_landing_settling_time_against_the_damped_envelope() -> None:
    """Free decay at ζ = 0.2: the 2 % band is entered once the envelope e^{−ζωt} of the tip's
    excursion falls below it, t ≈ ln(amplitude/band)/(ζ ω)."""
    from morphnet.dynamics.snap import landing

    sc = cantilever(10, d=2e-3)
    w1 = omega(sc)
    dt = 2 * math.pi / w1 / 40
    th0 = sc.solve([0.5 * sc.robot.nominal_EI / L**2, 0.0]).theta
    mo = simulate(
        sc,
        hold(sc),
        SimulationOptions(dt=dt, duration=200 * dt),
        Damping.from_ratio(0.2, w1 / (2 * math.pi)),
        theta0=th0,
    )
    land = landing(mo, band=0.02, length=L)
    amplitude = float((mo.positions[0, 0] - mo.positions[0, -1]).norm(dim=-1).max()) / L
    expected = math.log(amplitude / 0.02) / (0.2 * w1)
    assert abs(float(land.settling_time[0]) / expected - 1) < 0.25, (float(land.settling_time[0]), expected)


@pytest.mark.slow
def test_rotation_map_against_the_trace() -> None:
    """β = 2 turned from 200° to 240° (through the fold at 219.24°): slowly, the landing class is the
    trace's; the map's arrays have the (rate, |B|) shape and the settling is measured from the end of the
    rotation."""
    from morphnet.dynamics.snap import rotation_map

    sc, per_tesla = tip_magnet_scene(6)
    w1 = omega(sc)
    period = 2 * math.pi / w1
    rates = [40.0 / (20 * period), 40.0 / (2 * period)]  # deg/s: the turn in 20 and in 2 periods
    out = rotation_map(
        sc, [2.0 / per_tesla], rates, 200.0, 240.0,
        SimulationOptions(dt=period / 10, duration=period, save_every=2, strategies=("initial", "distal")),
        Damping.from_ratio(1.0, w1 / (2 * math.pi)), settle=3 * period,
    )  # fmt: skip
    assert out["final/initial"].shape == (2, 1) and out["transient/distal"].shape == (2, 1)
    assert out["final/initial"][0, 0] == out["quasi_static/initial"][0, 0]
    assert not out["changed/initial"][0, 0] and (out["status"] == 0).all()
    assert np.isfinite(out["settling_time"]).all()


def test_beam_reference_roots_and_static_limit() -> None:
    """The roots solve 1 + cos β cosh β = 0, the modal step response settles on the static deflection
    PL³/(3EI) (Σ 12/β_n⁴ = 1) and starts at rest."""
    from morphnet.references.beams import cantilever_step_tip

    b = cantilever_roots(6)
    assert np.abs(1 + np.cos(b) * np.cosh(b)).max() < 1e-8 * np.cosh(b).max()
    settled = cantilever_step_tip(np.array([0.0, 1e4]), 1.0, 60, zeta=lambda w: np.full_like(w, 0.5))
    assert abs(settled[0]) < 1e-15 and abs(settled[1] - 1) < 1e-5


@pytest.mark.parametrize(
    "name",
    ["mag3_planar", "mag3_planar_gravity", "mag3_spatial", "epm_planar", "tendon_spatial", "tdcr_2seg"],
)
def test_every_shipped_scene_moves_under_an_actuation_ramp(name: str) -> None:
    """Every load (uniform and dipole fields, gravity, tendons; planar and spatial; the structured Newton
    forms of each): from the static equilibrium at a start actuation (zero field; the middle of the box of an
    EPM or of tendon tensions), a ramp over four steps to half the field bound (three quarters of the box),
    damped, converges at every step with finite energies."""
    from morphnet.cli.simulate import InertiaConfig, with_inertia

    sc = Scene.from_config(with_inertia(name, InertiaConfig()))
    sc = sc.with_robot(n_joints=max(sc.fewest_joints, 8))
    lower, upper = sc.bounds
    if sc.field_max is not None:
        start, target = np.zeros(sc.actuation_dim), 0.5 * sc.field_max * upper / np.linalg.norm(upper)
    else:
        start, target = 0.5 * (lower + upper), 0.25 * lower + 0.75 * upper
    r = sc.robot
    w1 = 3.516 * math.sqrt(r.nominal_EI / (r.density * r.area * r.length**4))
    dt = 2 * math.pi / w1 / 20
    mo = simulate(
        sc, ramp(start, target, 0.0, 4 * dt), SimulationOptions(dt=dt, duration=5 * dt),
        Damping.from_ratio(0.5, w1 / (2 * math.pi)),
    )  # fmt: skip
    assert (mo.status == MotionStatus.OK).all(), mo.status
    assert torch.isfinite(mo.energy).all() and torch.isfinite(mo.positions).all()
    assert float(mo.kinetic[0, -1]) > 0


def test_rotation_map_figure(tmp_path: Path) -> None:
    """The map figure of a (rate, |B|) grid: written, one marker per landing that differs from the trace."""
    from morphnet.viz.dynamics import rotation_map_figure

    final = np.array([[0, 1, 1], [0, 2, 1]])
    quasi = np.array([[0, 1, 1], [0, 1, 1]])
    data = {
        "rate": np.array([10.0, 100.0]),
        "magnitude": np.array([0.01, 0.02, 0.03]),
        "final/initial": final,
        "quasi_static/initial": quasi,
        "changed/initial": final != quasi,
        "transient/initial": np.array([[0, 0, 4], [2, 0, 0]]),
    }
    path = rotation_map_figure(data, tmp_path / "map.png")
    assert path.exists() and path.stat().st_size > 1000
