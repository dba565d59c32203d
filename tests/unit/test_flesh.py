"""Flesh dynamics: invariants of the integrators, the adaptive step, retargeting and ballistic energy.

Scenes are small (a bar of a few hundred tets) so each test runs in seconds; the properties are the
ones a physicist checks: momentum, energy, inversion recovery, wave-speed ratios, equality with the
animation in the quasi-static limit, and how much ballistic (secondary) energy survives.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from skinsim import materials as mat
from skinsim.animation import Procedural, Static
from skinsim.integrators import hybrid, implicit
from skinsim.mesh import box_tets
from skinsim.model import FleshModel, ModelError
from skinsim.simulate import Scene, simulate

ALL_MATERIALS = {
    "corotated": mat.CorotatedLinear(youngs_modulus=2e4, poisson_ratio=0.3),
    "biphasic": mat.Biphasic(youngs_modulus=2e4, poisson_ratio=0.3),
    "snh": mat.StableNeoHookean(youngs_modulus=2e4, poisson_ratio=0.3),
    "biphasic_snh": mat.BiphasicStableNeoHookean(youngs_modulus=2e4, poisson_ratio=0.3),
}


def bar(divisions=(6, 2, 2), size=(0.3, 0.05, 0.05)):
    mesh = box_tets(size=size, divisions=divisions)
    return mesh.p.copy(), mesh.t.copy()


def free_body(material, **kw):
    X, t = bar()
    return FleshModel(points=X, tets=t, materials=material, animation=Static(X), **kw)


def momenta(model, state):
    m = model.mass
    P = (m * state.v).sum(axis=1)
    L = (m * np.cross(state.x, state.v, axis=0)).sum(axis=1)
    return P, L


def run_steps(model, module, state, n, dt):
    out = state.copy()
    for _ in range(n):
        control = model.control(state.t + dt)
        module.step(model, state, out, control, dt)
        state, out = out, state
    return state


def spinning_deformed_state(model, seed=0):
    rng = np.random.default_rng(seed)
    s = model.initial_state()
    c = s.x.mean(axis=1, keepdims=True)
    s.x = c + np.diag([1.1, 0.95, 1.05]) @ (s.x - c) + 1e-3 * rng.standard_normal(s.x.shape)
    omega = np.array([0.3, -1.0, 2.0])
    s.v = np.cross(omega[:, None], s.x - c, axis=0) + np.array([[0.1], [0.2], [-0.05]])
    s.v += 0.05 * rng.standard_normal(s.v.shape)
    return s


def test_semi_implicit_conserves_linear_and_angular_momentum():
    model = free_body(ALL_MATERIALS["biphasic"], tau=np.inf)
    s = spinning_deformed_state(model)
    P0, L0 = momenta(model, s)
    dt, _ = model.stable_dt(s.x, s.v, s.rest)
    s = run_steps(model, hybrid, s, 200, dt)
    P1, L1 = momenta(model, s)
    scale_p = np.abs(model.mass[None] * s.v).sum()
    scale_l = np.abs(model.mass * np.cross(s.x, s.v, axis=0)).sum()
    assert np.abs(P1 - P0).max() <= 1e-12 * scale_p
    assert np.abs(L1 - L0).max() <= 1e-12 * scale_l


def test_backward_euler_conserves_linear_momentum_and_angular_momentum_to_first_order():
    """Backward Euler conserves P (to the Newton tolerance) but changes L by −dt² Σ v⁺×f⁺ per step (it
    is not symplectic): over a fixed time the drift falls linearly with dt, which this test measures."""
    model = free_body(ALL_MATERIALS["biphasic"], tau=np.inf)
    drifts = []
    for dt in (4e-3, 2e-3):
        s = spinning_deformed_state(model)
        P0, L0 = momenta(model, s)
        s = run_steps(model, implicit, s, int(round(0.016 / dt)), dt)
        P1, L1 = momenta(model, s)
        scale_p = np.abs(model.mass[None] * s.v).sum()
        assert np.abs(P1 - P0).max() <= 1e-8 * scale_p
        drifts.append(np.abs(L1 - L0).max() / np.linalg.norm(L0))
    assert drifts[1] < drifts[0] / 1.6  # ~2× for a first-order drift
    assert drifts[1] < 5e-3


def test_backward_euler_newton_stops_at_roundoff_and_never_accepts_a_rise():
    """Small free vibrations are linear: projected Newton converges in a few iterations per step.
    Before the roundoff stop, Newton kept iterating on a gradient it could no longer reduce (the
    line search compared energies that differ in their last digits): ~20 iterations a step, 40×
    the time, and the last line-search try was accepted even when the objective rose."""
    from skinsim.bench import PluckedLimb

    scene = PluckedLimb.build(
        PluckedLimb.Params(resolution="coarse", material="biphasic_snh", frames=1, integrator="implicit")
    )
    frame = next(iter(simulate(scene, dt_max=1.0 / 24 / 16)))
    stats = frame.stats["flesh"]
    assert stats["substeps"] == 16
    assert stats["newton_unconverged"] == 0
    assert stats["newton_iterations"] <= 3 * 16

    # a direction along which no step down to the line search's floor decreases the objective
    # (a descent direction 1e12 times too long) is refused: the iterate stays where it was
    model = free_body(ALL_MATERIALS["biphasic"], tau=np.inf)
    s = spinning_deformed_state(model)
    out = s.copy()
    dt = 4e-3
    original = implicit._solve
    try:
        implicit._solve = lambda H, rhs, settings, modes=None: (1e12 * rhs / H.diagonal(), True)
        info = implicit.step(model, s, out, model.control(s.t + dt), dt)
    finally:
        implicit._solve = original
    assert info.line_search_failed and not info.converged
    assert info.newton_iterations == 1
    np.testing.assert_allclose(out.x, s.x + dt * s.v, rtol=0, atol=1e-15)


def free_oscillation(model, integrator, periods, dt=None):
    """A bar stretched along its axis and released; returns (times, total energies, period)."""
    s = model.initial_state()
    c = s.x.mean(axis=1, keepdims=True)
    s.x = c + np.diag([1.05, 1.0, 1.0]) @ (s.x - c)
    K = model.tangent(model.initial_state().x, s.rest, project=True)
    w2 = spla.eigsh(K, k=8, M=sp.diags(np.repeat(model.mass, 3)), sigma=-1.0, which="LM")[0]
    omega = np.sqrt(np.sort(w2)[6])  # first non-rigid mode
    period = 2 * np.pi / omega
    if dt is None:
        dt, _ = model.stable_dt(model.initial_state().x, s.v, s.rest)
    out = s.copy()
    times, energies = [], []
    n = int(np.ceil(periods * period / dt))
    for _ in range(n):
        integrator.step(model, s, out, model.control(s.t + dt), dt)
        s, out = out, s
        times.append(s.t)
        energies.append(model.kinetic_energy(s.v) + model.elastic_energy(s.x, s.rest))
    return np.array(times), np.array(energies), period


def test_semi_implicit_free_oscillation_energy_is_bounded_without_drift_over_100_periods():
    """Symplectic Euler: the measured energy oscillates in a band of O(ω dt) (it conserves a nearby
    shadow energy) with no secular drift; halving dt halves the band."""
    model = free_body(ALL_MATERIALS["biphasic"], tau=np.inf)
    _, E, _ = free_oscillation(model, hybrid, periods=100)
    assert np.isfinite(E).all()
    band = (E.max() - E.min()) / E[0]
    k = E.size // 10
    drift = abs(E[-k:].mean() - E[:k].mean()) / E[0]
    assert band < 0.3, f"energy band {band:.1%} over 100 periods"
    assert drift < 2e-3, f"energy drift {drift:.2e} over 100 periods"
    s0 = model.initial_state()
    dt, _ = model.stable_dt(s0.x, s0.v, s0.rest)
    _, E_half, _ = free_oscillation(model, hybrid, periods=10, dt=dt / 2)
    band_half = (E_half.max() - E_half.min()) / E_half[0]
    assert band_half == pytest.approx(band / 2, rel=0.25)


def test_backward_euler_energy_decays_monotonically():
    model = free_body(ALL_MATERIALS["biphasic"], tau=np.inf)
    _, E, period = free_oscillation(model, implicit, periods=3, dt=1.0 / 24)
    assert (np.diff(E) <= 1e-9 * E[0]).all()
    assert E[-1] < 0.5 * E[0]


@pytest.mark.parametrize("name", sorted(ALL_MATERIALS))
def test_crushed_inverted_block_recovers_its_rest_shape(name):
    X, t = bar(divisions=(3, 3, 3), size=(0.1, 0.1, 0.1))
    model = FleshModel(
        points=X, tets=t, materials=ALL_MATERIALS[name], animation=Static(X), tau=np.inf, damping_alpha=20.0
    )
    s = model.initial_state()
    c = s.x.mean(axis=1, keepdims=True)
    s.x = c + np.diag([1.0, 1.0, -0.05]) @ (s.x - c)  # flattened through itself: every tet inverted
    model.assembler.set_rest(s.rest)
    J0 = np.linalg.det(np.moveaxis(model.assembler.deformation_gradient(s.x), -1, 0))
    assert (J0 < 0).all()
    out = s.copy()
    while s.t < 1.0:  # the stiff phase drives the first substeps down to ~2e-5 s
        dt, _ = model.stable_dt(s.x, s.v, s.rest)
        hybrid.step(model, s, out, model.control(s.t + dt), dt)
        s, out = out, s
    m = model.measures(s)
    assert m["min_J"] > 0
    assert m["inverted_elements"] == 0
    assert abs(m["max_stretch"] - 1) < 1e-2 and abs(m["min_stretch"] - 1) < 1e-2


def test_stiff_phase_lowers_the_step_by_the_ratio_of_wave_speeds():
    material = mat.Biphasic(
        youngs_modulus=2e4,
        poisson_ratio=0.3,
        stiffening=10.0,
        stretch_threshold=0.1,
        volume_threshold=0.1,
        transition_width=0.02,
    )
    model = free_body(material, tau=np.inf)
    s = model.initial_state()
    dt_rest, _ = model.stable_dt(s.x, s.v, s.rest)
    c = s.x.mean(axis=1, keepdims=True)
    stretch = 1.3  # far past εc + w and jc + w
    x = c + np.diag([stretch, 1.0, 1.0]) @ (s.x - c)
    dt_stiff, _ = model.stable_dt(x, s.v, s.rest)
    mu, lam, mub, kb = material.mu, material.lam, material.mu_b, material.kappa_b
    # diagonal-space moduli ∂²Ψ/∂σi² at σ = (s, 1, 1), J = s, both hinges past their band (h'' = 2):
    along = 2 * mu + 2 * mub + (lam + 2 * kb)  # σ1: stretched axis (cofactor σ2σ3 = 1)
    across = 2 * mu + (lam + 2 * kb) * stretch**2  # σ2, σ3: cofactor σ1σ3 = s
    expected = np.sqrt((lam + 2 * mu) / max(along, across))
    assert dt_stiff / dt_rest == pytest.approx(expected, rel=1e-9)
    assert dt_stiff < 0.5 * dt_rest


def test_step_grows_to_the_frame_length_when_the_scene_comes_to_rest():
    """A soft coarse bar whose soft-phase CFL step exceeds a frame: while it is strained into the stiff
    phase and moving fast the substeps are small; once it settles the step is the whole frame."""
    X, t = bar(divisions=(2, 1, 1), size=(2.0, 1.0, 1.0))
    material = mat.Biphasic(
        youngs_modulus=20.0,
        poisson_ratio=0.3,
        density=100.0,
        stiffening=400.0,
        stretch_threshold=0.05,
        transition_width=0.02,
    )
    model = FleshModel(points=X, tets=t, materials=material, animation=Static(X), tau=np.inf, damping_alpha=8.0)
    s = model.initial_state()
    c = s.x.mean(axis=1, keepdims=True)
    s.x = c + np.diag([1.4, 1.0, 1.0]) @ (s.x - c)
    scene = Scene(name="settle", fps=24, frames=60, flesh=model)
    frames = list(simulate(scene, start={"flesh": s}))
    first, last = frames[0].stats["flesh"], frames[-1].stats["flesh"]
    assert first["substeps"] > 4
    assert last["substeps"] == 1 and last["dt_max"] == pytest.approx(1 / 24)


def test_invalid_model_parameters_name_the_parameter():
    X, t = bar()
    with pytest.raises(ModelError, match="tau"):
        FleshModel(points=X, tets=t, materials=ALL_MATERIALS["biphasic"], animation=Static(X), tau=-1.0)
    with pytest.raises(ModelError, match="kinematic"):
        FleshModel(
            points=X, tets=t, materials=ALL_MATERIALS["biphasic"], animation=Static(X), kinematic=np.zeros(3, bool)
        )
    with pytest.raises(ModelError, match="animation"):
        FleshModel(points=X, tets=t, materials=ALL_MATERIALS["biphasic"], animation=Static(X[:, :5]))
    with pytest.raises(ModelError, match="materials"):
        FleshModel(
            points=X,
            tets=t,
            materials=mat.MembraneBiphasic(youngs_modulus=1e4, poisson_ratio=0.3, thickness=1e-3),
            animation=Static(X),
        )


# -- tracking the animation -------------------------------------------------------------------------


def swinging_bar(duration, angle, hold=True, **kw):
    """A cantilever bar whose root face is attached to a bone that swings it about the z axis by
    ``angle`` over ``duration`` (smoothstep), then holds still."""
    X, t = bar()
    root = X[0] <= X[0].min() + 1e-9
    return _driven(X, t, root, _rotation_about_z(X, duration, angle), duration, **kw)


def wobbling_block(duration, shift, **kw):
    """A block of jelly (a belly) on a plate that slides it by ``shift`` (m) along x over ``duration``
    (smoothstep), then holds still: a wobble whose lowest mode is a shear mode."""
    X, t = bar(divisions=(3, 3, 3), size=(0.1, 0.1, 0.1))
    base = X[2] <= X[2].min() + 1e-9

    def s(time):
        return np.clip(time / duration, 0.0, 1.0)

    def positions(time):
        x = X.copy()
        x[0] += shift * (3 * s(time) ** 2 - 2 * s(time) ** 3)
        return x

    def velocities(time):
        v = np.zeros_like(X)
        if 0 < time < duration:
            v[0] = shift * (6 * s(time) - 6 * s(time) ** 2) / duration
        return v

    return _driven(X, t, base, (positions, velocities), duration, **kw)


def _rotation_about_z(X, duration, angle):
    def theta(time):
        s = np.clip(time / duration, 0.0, 1.0)
        return angle * (3 * s * s - 2 * s**3)

    def dtheta(time):
        s = np.clip(time / duration, 0.0, 1.0)
        return angle * (6 * s - 6 * s * s) / duration if 0 < time < duration else 0.0

    def positions(time):
        c, s = np.cos(theta(time)), np.sin(theta(time))
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ X

    def velocities(time):
        a, w = theta(time), dtheta(time)
        return w * np.array([[-np.sin(a), -np.cos(a), 0], [np.cos(a), -np.sin(a), 0], [0, 0, 0.0]]) @ X

    return positions, velocities


def _driven(X, t, kinematic, motion, duration, **kw):
    positions, velocities = motion
    anim = Procedural(positions, rest_positions=X, velocity=velocities, duration=duration)
    return FleshModel(
        points=X,
        tets=t,
        materials=kw.pop("material", ALL_MATERIALS["biphasic"]),
        animation=anim,
        kinematic=kinematic,
        **kw,
    )


def lowest_frequency(model, state):
    K = model.tangent(state.x, state.rest, project=True)
    free = np.repeat(model.free, 3)
    w2 = spla.eigsh(K[free][:, free], k=1, M=sp.diags(np.repeat(model.mass, 3)[free]), sigma=0, which="LM")[0]
    return float(np.sqrt(w2[0]))


def test_attachments_follow_the_animation_exactly():
    model = swinging_bar(0.3, 1.0, tau=0.0)
    frames = list(simulate(Scene(name="swing", fps=24, frames=10, flesh=model)))
    nodes = model.kinematic_nodes
    for fr in frames:
        assert np.array_equal(fr.flesh.x[:, nodes], fr.flesh_control.x_anim[:, nodes])
        assert np.array_equal(fr.flesh.v[:, nodes], fr.flesh_control.v_anim[:, nodes])


def test_slow_animation_with_instant_retargeting_equals_the_animation():
    """τ = 0 and a slow move: the animated shape is an equilibrium of the retargeted rest state, so the
    simulation follows the animation with no secondary motion."""
    from skinsim.cases.tutorial import jiggle_limb

    params = jiggle_limb.Params(
        resolution="coarse", motion_time=3.0, swing=0.3, flex=0.4, frames=8, fps=2.0, damping_alpha=5.0, tau=0.0
    )
    scene = jiggle_limb.build(params)
    frames = list(simulate(scene))
    deviation = max(np.abs(fr.flesh.x - fr.flesh_control.x_anim).max() for fr in frames)
    moved = max(np.abs(fr.flesh_control.x_anim - scene.flesh.points).max() for fr in frames)
    assert moved > 0.1  # the limb really moved (m)
    assert deviation < 2e-3 * moved, f"max deviation {deviation:.2e} m for a motion of {moved:.2f} m"


def ballistic_run(integrator, model, frames, goal=0.0):
    out = []
    for fr in simulate(Scene(name="jiggle", fps=24, frames=frames, flesh=model), integrator=integrator):
        e = fr.stats["flesh"]["ballistic_energy"]
        if goal:
            d = fr.flesh.x - fr.flesh_control.x_anim
            e += 0.5 * np.sum(goal * model.mass * d * d)  # the goal springs' own potential counts too
        out.append((fr.t, e))
    return np.array(out)


def test_ballistic_energy_survives_under_hybrid_but_not_implicit_or_goal_springs(capsys):
    """A fast move, then the plate holds still. With zero material damping the wobble about the
    retargeted rest is a free oscillation: the hybrid keeps ≥ 90% of its ballistic energy after 10
    periods. Backward Euler at the frame rate, and goal springs as stiff as the wobble mode (applied
    implicitly per node, with no retargeting), lose most of it at the same frame rate."""
    duration, shift = 0.05, 0.02
    model = wobbling_block(duration, shift, tau=0.0)
    omega = lowest_frequency(model, model.initial_state(duration + 1))
    period = 2 * np.pi / omega
    t_hold = duration + 1.0 / 24
    frames = int(np.ceil((t_hold + 10 * period) * 24))

    def retained(E):
        i = np.searchsorted(E[:, 0], t_hold - 1e-9)
        return E[-1, 1] / E[i, 1]

    hyb = retained(ballistic_run("hybrid", model, frames))
    imp = retained(ballistic_run("implicit", wobbling_block(duration, shift, tau=0.0), frames))
    goal_model = wobbling_block(duration, shift, tau=np.inf, goal_stiffness=omega**2)
    goal = retained(ballistic_run("hybrid", goal_model, frames, goal=omega**2))
    with capsys.disabled():
        print(
            f"\nwobble period {period:.3f} s; ballistic energy retained after 10 periods: hybrid {hyb:.3f}, "
            f"implicit {imp:.2e}, goal springs {goal:.3f}"
        )
    assert hyb >= 0.90
    assert imp < 0.05
    assert goal < 0.5


def test_partial_retargeting_never_adds_energy_beyond_the_animated_target():
    """0 < τ < ∞: every guarded retarget step leaves each tet's energy at most at the larger of its
    energy before the step and its energy about the fully retargeted rest."""
    model = wobbling_block(0.05, 0.03, tau=0.02)
    scene = Scene(name="guard", fps=24, frames=6, flesh=model)

    checked = []
    original = model.retarget

    def spy(rest, control, dt, x=None):
        new = original(rest, control, dt, x=x)
        if x is not None and dt is not None:
            idx = np.arange(model.n_active_elements)
            target = original(rest, control, None)
            Ds = np.take(x, model._tets_active[1:], axis=1) - np.take(x, model._tets_active[:1], axis=1)
            e_old = model._element_energies(Ds, rest, idx)
            e_new = model._element_energies(Ds, new, idx)
            e_target = model._element_energies(Ds, target, idx)
            checked.append(float(np.max(e_new - np.maximum(e_old, e_target))))
        return new

    model.retarget = spy
    frames = list(simulate(scene))
    assert frames and len(checked) > 10
    assert max(checked) <= 1e-9 * max(1.0, frames[-1].stats["flesh"]["elastic_energy"])


def test_retarget_guard_scales_back_a_step_that_would_overshoot():
    """Wiring of the guard: with an element energy that has a bump between the old and the target rest
    (as the real energy can near inversion), the unguarded blend lands on the bump and the guarded one is
    scaled back below max(E_old, E_target)."""
    model = wobbling_block(0.05, 0.03, tau=0.02)
    s = model.initial_state(0.0)
    control = model.control(0.04)
    rng = np.random.default_rng(1)
    stretch = np.eye(3)[:, :, None] + 0.1 * rng.uniform(-1, 1, (3, 3, s.rest.shape[2]))
    old = np.einsum("ije,jke->ike", 0.5 * (stretch + stretch.transpose(1, 0, 2)), s.rest)  # a lagging rest
    target = model.retarget(old, control, None)
    plain = model.retarget(old, control, 0.01)  # unguarded (no x)
    # a synthetic energy: zero at both ends of each tet's blend, a bump of height 1 at the plain step
    span = np.einsum("ije,ije->e", target - old, target - old) + 1e-300

    def bumpy(Ds, Dm, elements):
        a = (
            np.einsum("ije,ije->e", Dm - old[:, :, elements], target[:, :, elements] - old[:, :, elements])
            / span[elements]
        )
        a_plain = (
            np.einsum(
                "ije,ije->e", plain[:, :, elements] - old[:, :, elements], target[:, :, elements] - old[:, :, elements]
            )
            / span[elements]
        )
        return np.exp(-(((a - a_plain) / 0.05) ** 2)) * a * (1 - a) * 4

    model._element_energies = bumpy
    guarded = model.retarget(old, control, 0.01, x=s.x)
    idx = np.arange(model.n_active_elements)
    moved = span > 1e-20
    assert moved.sum() > 10
    e_plain = bumpy(None, plain, idx)[moved]
    e_guarded = bumpy(None, guarded, idx)[moved]
    assert e_plain.max() > 0.1  # the plain step sits on the bump
    assert e_guarded.max() <= 1e-9  # the guarded step stays below both ends (0)


# -- the energy guard with the real energies ------------------------------------------------------------

GUARD_MATERIALS = [
    cls(youngs_modulus=2e4, poisson_ratio=0.45)
    for cls in (mat.CorotatedLinear, mat.Biphasic, mat.StableNeoHookean, mat.BiphasicStableNeoHookean)
]


def overshooting_retarget(backend, seed=7):
    """A guarded retarget whose real energy overshoots on many tets: ``(model, rest, control, dt, x)``.

    The tets sit at their bind shape; the rest before the step is a random SPD stretch of it (principal
    stretches 0.1–3) and the animated target another (random node offsets of one mesh spacing). Along
    such a blend the energy ``V0(Dm) Ψ(Ds Dm⁻¹)`` is not convex: it has a hump past either end on about
    one tet in seven, for every material: those steps are scaled back. The four kernel materials
    take turns along the tets.
    """
    X, t = bar(divisions=(4, 4, 4), size=(0.1, 0.1, 0.1))
    E = t.shape[1]
    rng = np.random.default_rng(seed)
    animated = X + 0.025 * rng.standard_normal(X.shape)
    model = FleshModel(
        points=X,
        tets=t,
        materials=GUARD_MATERIALS,
        element_material=np.arange(E) % 4,
        animation=Static(animated),
        tau=0.05,
        backend=backend,
    )
    q, _ = np.linalg.qr(rng.standard_normal((E, 3, 3)))
    stretch = np.einsum("eij,ej,ekj->ike", q, rng.uniform(0.1, 3.0, (E, 3)), q)
    rest = np.einsum("ije,jke->ike", stretch, model.rest0)
    return model, rest, model.control(0.0), 0.02, X.copy()


def guard_reference(model, rest, control, dt, x):
    """The guard evaluated on every partially blended tet, each energy about all of them (the
    implementation before the compiled energies and the skip of tets that do not move)."""
    from skinsim import retarget as rt

    new = model.retarget(rest, control, dt)
    idx = np.flatnonzero(model._partial_blend)
    target = model.retarget(rest, control, None)[:, :, idx]
    tets = model._tets_active[:, idx]
    Ds = np.take(x, tets[1:], axis=1) - np.take(x, tets[:1], axis=1)

    def energy(Dm, elements):
        return model._element_energies(Ds[:, :, elements], Dm, idx[elements])

    every = np.arange(idx.size)
    e_old = energy(rest[:, :, idx], every)
    budget = np.maximum(energy(target, every) - e_old, 0.0) + 1e-12 * max(float(np.abs(e_old).max()), 1e-300)
    new[:, :, idx] = rt.limit_retarget_energy(energy, rest[:, :, idx], new[:, :, idx], budget, energy_old=e_old)[0]
    return new


@pytest.mark.skipif(not __import__("skinsim.assembly").assembly.numba_available(), reason="numba is not installed")
def test_guarded_retarget_with_compiled_energies_equals_the_numpy_guard():
    """The guard on the real energies, where it binds on many tets: the compiled element energies
    (backend 'numba') give the same limited rests as the numpy materials (backend 'numpy')."""
    guarded = {}
    for backend in ("numba", "numpy"):
        model, rest, control, dt, x = overshooting_retarget(backend)
        assert model.assembler.backend == backend
        plain = model.retarget(rest, control, dt)
        guarded[backend] = model.retarget(rest, control, dt, x=x)
        scaled = np.any(guarded[backend] != plain, axis=(0, 1))
        assert scaled.sum() >= 40  # the bisection really runs
        for k in range(4):  # on every material
            assert scaled[model.element_material == k].sum() >= 8
        idx = np.arange(model.n_active_elements)
        Ds = np.take(x, model._tets_active[1:], axis=1) - np.take(x, model._tets_active[:1], axis=1)

        def e(Dm, model=model, Ds=Ds, idx=idx):
            return model._element_energies(Ds, Dm, idx)

        ceiling = np.maximum(e(rest), e(model.retarget(rest, control, None)))
        assert np.max(e(plain) - ceiling) > 0.01  # the plain step overshoots
        assert np.max(e(guarded[backend]) - ceiling) <= 1e-12 * ceiling.max()
    scale = np.abs(guarded["numpy"]).max()
    np.testing.assert_allclose(guarded["numba"], guarded["numpy"], rtol=0, atol=1e-13 * scale)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_retarget_guard_skips_tets_whose_rest_does_not_move_and_equals_the_full_guard(backend):
    """A tet whose blend leaves its rest bit for bit unchanged (its rest converged to the target) is not
    guarded (no energy of it is evaluated after the first pass); the result equals the guard evaluated
    on every tet, exactly, with and without such tets, and on a partial set of partial blends."""
    if backend == "numba" and not __import__("skinsim.assembly").assembly.numba_available():
        pytest.skip("numba is not installed")
    model, rest, control, dt, x = overshooting_retarget(backend)
    E = model.n_active_elements
    converged = model.retarget(model.retarget(rest, control, None), control, None)  # Dm* exactly
    still = np.arange(E) % 3 == 0
    rest[:, :, still] = converged[:, :, still]
    assert np.all(model.retarget(rest, control, dt)[:, :, still] == rest[:, :, still])
    listed = []
    energies = model._element_energies

    def spy(Ds, Dm, elements):
        listed.append(np.array(elements))
        return energies(Ds, Dm, elements)

    model._element_energies = spy
    guarded = model.retarget(rest, control, dt, x=x)
    assert listed[0].size == E  # the energies before the step
    assert all(not np.isin(np.flatnonzero(still), e).any() for e in listed[1:])
    assert len(listed) > 3  # and the bisection ran
    model._element_energies = energies
    np.testing.assert_array_equal(guarded, guard_reference(model, rest, control, dt, x))
    np.testing.assert_array_equal(guarded[:, :, still], rest[:, :, still])
    # nothing moves: one energy pass, the plain blend returned
    listed.clear()
    model._element_energies = spy
    np.testing.assert_array_equal(model.retarget(converged, control, dt, x=x), converged)
    assert len(listed) == 1
    model._element_energies = energies
    # a partial set of partial blends (τ = 0 and τ = ∞ tets are not guarded)
    tau = np.full(E, 0.05)
    tau[1::5], tau[2::5] = 0.0, np.inf
    model = FleshModel(
        points=model.points,
        tets=model.tets,
        materials=GUARD_MATERIALS,
        element_material=np.arange(E) % 4,
        animation=model.animation,
        tau=tau,
        backend=backend,
    )
    np.testing.assert_array_equal(model.retarget(rest, control, dt, x=x), guard_reference(model, rest, control, dt, x))


def test_guarded_retarget_runs_without_numba_and_equals_the_compiled_one(tmp_path):
    """Without numba the guard (the numpy retarget and materials) gives what the compiled one gives."""
    import os
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(f"""
        import sys
        sys.modules["numba"] = None  # import numba now raises ImportError
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        import numpy as np
        from skinsim.assembly import numba_available
        from test_flesh import overshooting_retarget
        model, rest, control, dt, x = overshooting_retarget("auto")
        assert not numba_available() and model.assembler.backend == "numpy"
        np.save({str(tmp_path / "guarded.npy")!r}, model.retarget(rest, control, dt, x=x))
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    model, rest, control, dt, x = overshooting_retarget("auto")
    guarded = model.retarget(rest, control, dt, x=x)
    without = np.load(tmp_path / "guarded.npy")
    assert np.any(guarded != model.retarget(rest, control, dt))
    np.testing.assert_allclose(without, guarded, rtol=0, atol=1e-12 * np.abs(guarded).max())
