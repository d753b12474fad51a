"""Quasi-static tracing along actuation paths against references written here in numpy/scipy: the tip
magnet in a rotating field (θ = β sin(φ − θ), folds where 1 + β cos(φ − θ) = 0), the anti-parallel
pitchfork, the tip-force elastica and the uniformly magnetised rod under a rotating load (continuum
shooting with the variational equation), and the three-magnet robot's branch map against the default
rule."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import integrate, optimize

from morphnet import references as ref
from morphnet.bench.prb import EI, M_TIP, L, field_for, rod, tip_force_scene, tip_magnet_scene
from morphnet.bench.trace import rotating_paths
from morphnet.physics.equilibrium import Status
from morphnet.physics.loads import UniformField
from morphnet.physics.robot import Magnet
from morphnet.physics.scene import Scene
from morphnet.tracing.hysteresis import hysteresis_map
from morphnet.tracing.paths import field, line, rotated
from morphnet.tracing.trace import Event, Trace, trace


def _tip_angle(tr: Trace) -> np.ndarray:
    t = tr.tangents[..., -1, :].double()
    return torch.atan2(t[..., 0], t[..., 2]).numpy()


def _field_angle(u: np.ndarray) -> np.ndarray:
    return np.arctan2(u[..., 0], u[..., 1])


# ------------------------------------------------------------------------------------- tip magnet
def _tip_magnet_fold_on_chord(ua: np.ndarray, ub: np.ndarray, upward: bool) -> float:
    """Where along the chord ``u(s) = ua + s (ub − ua)`` the branch folds: ``θ = β sin(φ − θ)`` and
    ``1 + β cos(φ − θ) = 0`` give ``θ = ±√(β² − 1)`` and ``φ − θ = atan2(θ, −1)`` (θ > 0 going up)."""

    def residual(s: float) -> float:
        u = ua + s * (ub - ua)
        beta = float(np.linalg.norm(u)) * M_TIP * L / EI
        theta = math.sqrt(beta * beta - 1) * (1 if upward else -1)
        phi = math.atan2(u[0], u[1])
        # the branch's field angle lies within π of its tip angle: compare on that sheet
        return math.remainder(phi - theta - math.atan2(theta, -1.0), 2 * math.pi)

    return optimize.brentq(residual, 0.0, 1.0, xtol=1e-15)


def test_tip_magnet_rotation_snaps_where_the_branch_folds() -> None:
    beta = 2.0
    # 4° steps, 0.25° near the folds (the chord between samples shifts the fold by ~δ²/8 in |B|)
    up = np.union1d(np.arange(0, 361, 4), np.arange(216, 223, 0.25))
    down = np.union1d(np.arange(0, 360, 4), np.arange(137, 144, 0.25))[::-1]
    deg = np.r_[up, down]
    u = np.stack([field_for(beta, math.radians(a)) for a in deg])
    tr = trace(tip_magnet_scene(20), u)
    assert bool(tr.converged.all()) and bool(tr.stable.all())
    # every traced state is an equilibrium of the continuum (the PRB tip angle is exact) and stable
    theta = _tip_angle(tr)[0]
    phi = _field_angle(u)
    assert np.abs(theta - beta * np.sin(phi - theta)).max() < 1e-10
    assert np.all(1 + beta * np.cos(phi - theta) > 0)
    # λ_min of K^-½ H K^-½ is min(1, 1 + β cos(φ − θ)) for this chain
    expected = np.minimum(1.0, 1 + beta * np.cos(phi - theta))
    assert np.abs(tr.min_eigenvalue[0].numpy() - expected).max() < 1e-10
    ev = tr.events
    assert ev.kind.tolist() == [int(Event.FOLD), int(Event.FOLD)]
    assert tr.jumped[0].nonzero()[:, 0].tolist() == ev.step.tolist()
    for i, upward in enumerate((True, False)):
        k = int(ev.step[i])
        s_ref = _tip_magnet_fold_on_chord(u[k - 1], u[k], upward)
        assert abs(float(ev.parameter[i]) - s_ref) < 1e-6  # of a step
        assert float(tr.fold_parameter[0, k]) == float(ev.parameter[i])
        # 219.24° up, 140.76° down
        angle = math.degrees(_field_angle(ev.actuation[i].numpy())) % 360
        assert angle == pytest.approx(219.24 if upward else 140.76, abs=5e-3)
        exact = math.degrees(math.sqrt(3.0) + math.acos(-0.5))  # φ_f = θ_f + arccos(−1/β)
        assert angle == pytest.approx(exact if upward else 360 - exact, abs=1e-3)
        # before: the fold's tip angle √(β² − 1); after: the other stable root at the same field
        before = _tip_angle_of(ev.theta_before[i])
        after = _tip_angle_of(ev.theta_after[i])
        beta_f = float(np.linalg.norm(ev.actuation[i].numpy())) * M_TIP * L / EI
        assert before == pytest.approx(math.sqrt(beta_f**2 - 1) * (1 if upward else -1), abs=1e-8)
        phi_f = math.atan2(float(ev.actuation[i, 0]), float(ev.actuation[i, 1]))
        roots = ref.tip_magnet_tip_angles(beta_f, phi_f)
        stable = [r for r in roots if 1 + beta_f * math.cos(phi_f - r) > 1e-9]
        assert len(stable) == 1 and after == pytest.approx(stable[0], abs=1e-9)
        assert after * before < 0
    # back at 0°: the straight, unique equilibrium
    assert abs(theta[-1]) < 1e-12


def _tip_angle_of(theta: torch.Tensor) -> float:
    return float(theta.sum())  # planar chain: the tip angle is the sum of the joint angles


def test_anti_parallel_pitchfork_is_a_symmetry_breaking_event() -> None:
    scene = tip_magnet_scene(20)
    betas = np.r_[np.linspace(0.05, 2.05, 21), np.linspace(2.05, 0.05, 21)[1:]]
    u = np.stack([field_for(b, math.pi) for b in betas])
    tr = trace(scene, u)
    ev = tr.events
    assert ev.kind.tolist() == [int(Event.PITCHFORK)] * 2  # up: symmetry breaks; down: the branch merges
    assert not bool(tr.jumped.any()) and torch.isnan(tr.fold_parameter).all()
    for i in range(2):
        k = int(ev.step[i])
        at = betas[k - 1] + float(ev.parameter[i]) * (betas[k] - betas[k - 1])
        assert abs(at - 1.0) / abs(betas[k] - betas[k - 1]) < 1e-6
        assert bool(tr.symmetry_breaking[0, k]) and float(tr.bifurcation_parameter[0, k]) == float(
            ev.parameter[i]
        )
    theta = _tip_angle(tr)[0]
    straight = betas < 1
    assert np.abs(theta[straight]).max() < 1e-12
    # beyond β = 1 the buckled root of θ = β sin θ toward +x: the solver's tie-break, also the default rule
    buckled = ~straight
    roots = np.array([max(ref.tip_magnet_tip_angles(b, math.pi)) for b in betas[buckled]])
    assert np.abs(theta[buckled] - roots).max() < 1e-10 and np.all(roots > 0)
    default = scene.solve(u[buckled])
    assert torch.allclose(tr.theta[0, torch.as_tensor(buckled)], default.theta, atol=1e-9)
    assert np.all(tr.status[0].numpy() == int(Status.CONVERGED))


# ------------------------------------------------------------------------ elastica, rotating load
ALPHA = 4.0  # |F| L²/EI, above Euler's π²/4: the rotating load snaps the rod past the anti-parallel


def _shoot(kappa0: float, psi: float) -> tuple[float, float]:
    """Tip curvature ``θ'(1)`` of the continuum ``θ'' = −α sin(ψ − θ)``, ``θ(0) = 0``, ``θ'(0) = κ0``, and
    its derivative in ``κ0`` (variational equation)."""

    def rhs(_s: float, y: np.ndarray) -> list[float]:
        return [y[1], -ALPHA * math.sin(psi - y[0]), y[3], ALPHA * math.cos(psi - y[0]) * y[2]]

    sol = integrate.solve_ivp(
        rhs, (0.0, 1.0), [0.0, kappa0, 0.0, 1.0], method="DOP853", rtol=1e-12, atol=1e-12
    )
    return float(sol.y[1, -1]), float(sol.y[3, -1])


def _continuum_fold() -> float:
    """Force angle (rad) where the branch bent toward +x, continued past the anti-parallel, ends:
    ``θ'(1) = 0`` and ``∂θ'(1)/∂κ0 = 0``."""
    psi = math.pi - 0.3
    kappa = ref.elastica_tip_force(ALPHA, psi)["kappa0"]
    while True:  # natural continuation in ψ until the branch's stability changes or it ends
        try:
            nxt = optimize.newton(lambda k, p=psi + 0.01: _shoot(k, p)[0], kappa, tol=1e-13)
        except RuntimeError:
            break
        if _shoot(nxt, psi + 0.01)[1] * _shoot(kappa, psi)[1] <= 0 or abs(nxt - kappa) > 0.3:
            break
        psi, kappa = psi + 0.01, nxt
    kappa_f, psi_f = optimize.fsolve(lambda z: _shoot(z[0], z[1]), [kappa, psi], xtol=1e-13)
    assert max(abs(v) for v in _shoot(kappa_f, psi_f)) < 1e-9
    return float(psi_f)


def _magnetised_rod(n: int) -> Scene:
    """Uniformly magnetised rod (one magnet per link, moment ∝ link length): a dead tip force ``M A B``."""
    robot = rod(n, split_at_loads=False)  # the magnets sit at the centres of the links of this very chain
    disc = robot.discretise()
    magnets = [
        Magnet(float(s0 + 0.5 * ll), (0.0, 0.0, float(ll / L)))
        for s0, ll in zip(disc.link_start[1:], disc.link_lengths[1:], strict=True)
    ]
    return Scene(robot, magnets, [UniformField()])


def test_elastica_under_a_rotating_load_folds_like_the_continuum() -> None:
    psi_f = math.degrees(_continuum_fold())
    assert 180 < psi_f < 200
    deg = np.r_[np.arange(0, 361, 3), np.arange(357, -1, -3)]
    load = ALPHA * EI / L**2
    errors = {}
    for name, scene, magnitude in (
        ("force 10", tip_force_scene(10), load),
        ("force 20", tip_force_scene(20), load),
        ("magnetised rod 20", _magnetised_rod(20), load * L),  # M A |B| = F with M A = 1/L
    ):
        u = np.stack([magnitude * np.sin(np.radians(deg)), magnitude * np.cos(np.radians(deg))], -1)
        tr = trace(scene, u)
        ev = tr.events
        assert ev.kind.tolist() == [int(Event.FOLD)] * 2, name
        up, down = (math.degrees(_field_angle(ev.actuation[i].numpy())) % 360 for i in range(2))
        errors[name] = abs(up - psi_f)
        assert abs(down - (360 - psi_f)) == pytest.approx(errors[name], abs=1e-6)  # mirror symmetry
        theta = _tip_angle(tr)[0]
        if name.endswith("20"):
            assert errors[name] < 0.06, name  # degrees: O(1/N²) discretisation error
            # below the anti-parallel the trace follows the primary elastica; past the snap its mirror
            for k in range(1, len(deg) // 2, 5):
                if 180 <= deg[k] <= psi_f:
                    continue  # hysteresis: still on the branch bent toward +x
                primary = ref.elastica_tip_force(ALPHA, math.radians(deg[k]))["theta_L"]
                assert theta[k] == pytest.approx(primary, abs=3e-3), (name, deg[k])
    assert errors["force 10"] / errors["force 20"] == pytest.approx(4.0, rel=0.2)  # second order


# ------------------------------------------------------------------------------ three magnets
def test_mag3_traced_branches_agree_with_the_default_rule_outside_the_hysteresis_region() -> None:
    scene = Scene.from_config("mag3_planar")
    mags = np.array([0.01, 0.02, 0.04, 0.08])
    angles = np.radians(np.arange(-180, 181, 10))
    grid = np.stack([[field(scene, m, a) for a in angles] for m in mags])
    hm = hysteresis_map(scene, grid, ("initial",))
    flat = torch.as_tensor(grid.reshape(-1, 2))
    default = scene.solve(flat).theta.reshape(hm.theta_up.shape)
    # the default rule is the quasi-static ramp from rest: where no fold lies on the ramp they agree
    ramp = trace(scene, line(torch.zeros_like(flat), flat, 16))
    no_fold = ~ramp.jumped.any(1)
    assert bool(no_fold.all())
    assert torch.allclose(ramp.theta[:, -1], default.reshape(ramp.theta[:, -1].shape), atol=1e-8)
    # the swept branches differ from the default rule only inside the region of two stable states
    for theta in (hm.theta_up, hm.theta_down):
        differs = (theta - default).abs().amax((-1, -2)) > 1e-6
        assert not bool((differs & ~hm.multistable).any())
        assert bool(differs.any())
    assert not bool(hm.multistable[0].any())  # 10 mT: Σ|m||B|s/EI small, a single equilibrium
    assert bool(hm.multistable[-1].all())
    coexist = hm.coexist["initial"]
    assert bool(coexist.any()) and not bool((coexist & ~hm.multistable).any())
    # the region's boundary: every row with two states at some angle has folds on both passes
    rows = hm.folds[:, 0].long()
    for j in range(len(mags)):
        if bool(hm.multistable[j].any()) and not bool(hm.multistable[j].all()):
            assert {1.0, -1.0} <= set(hm.folds[rows == j, 2].tolist())


# --------------------------------------------------------------------------------- mechanics
def test_batched_chunked_and_single_paths_agree() -> None:
    scene = tip_magnet_scene(8)
    base = np.stack([field_for(b, 0.3) for b in (0.5, 2.0, 3.0)])
    paths = rotated(scene, base, np.radians(np.arange(0, 361, 6)))
    batched = trace(scene, paths)
    chunked = trace(scene, paths, chunk_size=2)
    assert torch.allclose(batched.theta, chunked.theta, atol=1e-12)
    for i in range(3):
        single = scene.trace(paths[i])
        assert torch.allclose(single.theta[0], batched.theta[i], atol=1e-12)
        assert torch.equal(single.jumped[0], batched.jumped[i])
    assert batched.events.path.tolist() == sorted(batched.events.path.tolist())
    labels = batched.labels("initial")
    assert labels.count.shape == (3, paths.shape[1]) and labels.critical.shape == (3, paths.shape[1], 8)
    assert batched.positions.shape == (3, paths.shape[1], 10, 3)


def _assert_same_trace(out: Trace, ref_tr: Trace) -> None:
    """States to 1e-10 rad, the same statuses and flags, the same events (parameters to 1e-9)."""
    assert torch.equal(out.status, ref_tr.status)
    assert float((out.theta - ref_tr.theta).abs().max()) <= 1e-10
    for name in ("jumped", "symmetry_breaking", "stable"):
        assert torch.equal(getattr(out, name), getattr(ref_tr, name)), name
    for name in ("fold_parameter", "bifurcation_parameter"):
        a, b = getattr(out, name), getattr(ref_tr, name)
        assert torch.equal(a.isnan(), b.isnan()) and float(torch.nan_to_num(a - b).abs().max()) <= 1e-9
    ev, ev_ref = out.events, ref_tr.events
    assert ev.kind.tolist() == ev_ref.kind.tolist() and torch.equal(ev.step, ev_ref.step)
    if len(ev):
        assert float((ev.parameter - ev_ref.parameter).abs().max()) <= 1e-9
        assert float((ev.theta_before - ev_ref.theta_before).abs().max()) <= 1e-8
        assert float((ev.theta_after - ev_ref.theta_after).abs().max()) <= 1e-8


@pytest.mark.parametrize(
    ("case", "kinds"),
    [
        ({}, {Event.FOLD}),  # snap-throughs located in the compiled loop
        ({"min_substep": 0.3}, {Event.FOLD, Event.JUMP}),  # unresolved jumps
        ({"max_substeps": 2}, set()),  # steps given up: MAX_ITER
        ("pitchfork", {Event.PITCHFORK}),  # handed back to the torch tracer, the loop goes on after it
    ],
)
def test_compiled_tracer_equals_the_torch_tracer(case: dict | str, kinds: set) -> None:
    if case == "pitchfork":
        scene = tip_magnet_scene(10)
        betas = np.r_[np.linspace(0.05, 2.05, 11), np.linspace(2.05, 0.05, 11)[1:]]
        paths, options = np.stack([field_for(b, math.pi) for b in betas])[None], {}
    else:
        scene = Scene.from_config("mag3_planar")
        paths, options = rotating_paths(scene, 3, 24, 0.08), dict(case)
    out = trace(scene, paths, **options)
    ref_tr = trace(scene, paths, backend="torch", **options)
    assert {Event(int(k)) for k in ref_tr.events.kind} == kinds
    if case == {"max_substeps": 2}:
        assert bool((ref_tr.status == int(Status.MAX_ITER)).any())
    _assert_same_trace(out, ref_tr)
    if case != "pitchfork":  # there a sub-step ends a rounding error short of the step in one backend
        assert torch.equal(out.substeps, ref_tr.substeps)
    # each path is traced alone: the batch does not change a bit of its result
    single = trace(scene, paths[-1:], **options)
    assert torch.equal(single.theta[0], out.theta[-1]) and torch.equal(single.status[0], out.status[-1])


def test_planar_kernel_scenes_trace_in_the_compiled_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    from morphnet.tracing import fused as fused_trace

    calls = []
    advance = fused_trace.advance
    monkeypatch.setattr(fused_trace, "advance", lambda *a, **k: calls.append(1) or advance(*a, **k))
    scene = tip_magnet_scene(5)
    u = np.stack([field_for(2.0, math.radians(a)) for a in range(0, 31, 10)])
    trace(scene, u)
    assert calls
    calls.clear()
    trace(scene, u, backend="torch")
    trace(scene, u, dtype=torch.float32)
    assert not calls
    for name in ("mag3_planar", "mag3_planar_gravity", "epm_planar", "tip_magnet_planar"):
        assert fused_trace.internal_columns(Scene.from_config(name)) is not None, name


def test_theta0_starts_on_a_chosen_branch() -> None:
    scene = tip_magnet_scene(10)
    u = np.stack([field_for(3.0, math.radians(a)) for a in range(90, 131, 5)])
    other = scene.solve(u[0], theta0=torch.full((1, 10, 1), -0.29, dtype=torch.float64))
    assert float(other.theta.sum()) < -2.5  # the second stable arc (≈ −2.94 rad)
    tr = trace(scene, u, theta0=other.theta[0])
    assert bool(tr.converged.all()) and np.all(_tip_angle(tr)[0] < -2.5)


def test_float32_trace_locates_the_fold() -> None:
    u = np.stack([field_for(2.0, math.radians(a)) for a in range(0, 241, 2)])
    tr64 = trace(tip_magnet_scene(10), u)
    tr32 = trace(tip_magnet_scene(10), u, dtype=torch.float32)
    assert tr32.theta.dtype == torch.float32
    assert tr32.events.kind.tolist() == tr64.events.kind.tolist() == [int(Event.FOLD)]
    assert abs(float(tr32.events.parameter[0]) - float(tr64.events.parameter[0])) < 1e-3
    assert (tr32.theta.double() - tr64.theta).abs().max() < 1e-3


def test_bad_input_names_the_field() -> None:
    scene = tip_magnet_scene(5)
    good = np.zeros((2, 4, 2))
    with pytest.raises(ValueError, match="path must have shape"):
        trace(scene, np.zeros((2, 4, 3)))
    bad = good.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match=r"path: actuation B_x is not finite"):
        trace(scene, bad)
    with pytest.raises(ValueError, match="theta0 must have shape"):
        trace(scene, good, theta0=np.zeros((3, 5, 1)))
    with pytest.raises(ValueError, match="max_drop"):
        trace(scene, good, max_drop=1.5)
    with pytest.raises(ValueError, match=r"trace\.foo: unknown key"):
        from morphnet.tracing.trace import TraceOptions

        TraceOptions.from_mapping({"foo": 1})


# ------------------------------------------------------------------------ path-aware inverse
def test_inverse_from_a_start_state_reports_the_snap_on_the_way() -> None:
    from morphnet import inverse
    from morphnet.inverse import InverseStatus

    scene = Scene.from_config("tip_magnet_planar")
    target = inverse.Target(count=0, direction="initial")  # J along the base tangent
    u_star = field_for(3.0, math.radians(60))
    # from rest the straight path is the default rule's ramp: verified without a snap
    rest = inverse.solve(scene, [target], starts=u_star[None], start=(np.zeros(2), np.zeros(20)))
    assert rest.success.tolist() == [True] and not bool(rest.path.jumped[0])
    # from the arc bent toward −x at −170° the straight path folds first and snaps onto the J branch
    u0 = field_for(3.0, math.radians(-170))
    theta0 = scene.solve(u0).theta[0]
    assert float(theta0.sum()) < -1.5
    res = inverse.solve(scene, [target], starts=u_star[None], start=(u0, theta0), path_steps=32)
    assert int(res.status[0]) == int(InverseStatus.JUMP) and not bool(res.success[0])
    assert "snap-through" in res.reasons[0] and bool(res.path.reached[0])
    exact = _tip_magnet_fold_on_chord(u0, res.u[0].numpy(), upward=False)
    assert abs(float(res.path.jump_parameter[0]) - exact) < 1e-6 / 32  # 1e-6 of a step of the path
    with pytest.raises(ValueError, match="start theta0"):
        inverse.solve(scene, [target], starts=u_star[None], start=(u0, np.zeros(3)))
