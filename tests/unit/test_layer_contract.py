"""The layer contract (skinsim.model.Layer): both models implement it fully, the integrators and the
frame loop use nothing else, the models keep no per-run state (no result depends on call order),
every step returns a StepInfo, and the implicit integrator's Newton settings come from the scene."""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
import pytest

import skinsim
from skinsim import materials as mat
from skinsim.animation import Procedural, Static
from skinsim.integrators import StepInfo, explicit, hybrid, implicit
from skinsim.integrators.implicit import NewtonSettings
from skinsim.mesh import box_tets, sphere_surface
from skinsim.model import FleshModel, Layer, SkinModel
from skinsim.simulate import Scene, simulate

pytestmark = pytest.mark.usefixtures("one_numba_thread")

R = 0.1
SOFT = mat.Biphasic(youngs_modulus=2e4, poisson_ratio=0.3)


def flesh(**kw):
    mesh = box_tets(size=(0.2, 0.05, 0.05), divisions=(4, 1, 1))
    X = mesh.p.copy()
    return FleshModel(points=X, tets=mesh.t.copy(), materials=kw.pop("materials", SOFT), animation=Static(X), **kw)


def waving_flesh(**kw):
    """A bar whose x = 0 end is kinematic and swings: the free end lags and wobbles."""
    mesh = box_tets(size=(0.2, 0.05, 0.05), divisions=(4, 1, 1))
    X = mesh.p.copy()

    def at(t):
        return X + np.array([[0.0], [0.02 * np.sin(20 * t)], [0.0]]) * (X[0] < 1e-9)

    def velocity(t):
        return np.array([[0.0], [0.4 * np.cos(20 * t)], [0.0]]) * (X[0] < 1e-9)

    return FleshModel(
        points=X,
        tets=mesh.t.copy(),
        materials=SOFT,
        kinematic=X[0] < 1e-9,
        animation=Procedural(at, rest_positions=X, velocity=velocity),
        **kw,
    )


def skin(**kw):
    surface, target = sphere_surface(R, 1), sphere_surface(R, 1)
    return SkinModel(
        points=surface.points * 1.01,
        triangles=surface.triangles,
        materials=mat.MembraneBiphasic(youngs_modulus=2e4, poisson_ratio=0.3, thickness=1e-3),
        target_triangles=target.triangles,
        target_rest=target.points,
        **kw,
    ), target


def rotating(points, omega=2.0):
    def rotation(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    spin = omega * np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    return Procedural(
        lambda t: rotation(omega * t) @ points,
        rest_positions=points,
        velocity=lambda t: spin @ rotation(omega * t) @ points,
    )


def skin_control(target, t):
    from skinsim.state import Control

    motion = rotating(target.points)
    P, V = motion.positions(t), motion.velocities(t)
    return Control(t=t, x_anim=P, v_anim=V, target_points=P, target_velocities=V)


def deformed(model, seed=0, scale=0.01):
    rng = np.random.default_rng(seed)
    return model.points + scale * rng.standard_normal(model.points.shape)


# ------------------------------------------------------------------------------------ the contract


def test_both_models_implement_the_layer_contract_with_the_same_signatures():
    model_flesh, (model_skin, _) = flesh(), skin()
    assert isinstance(model_flesh, Layer) and isinstance(model_skin, Layer)
    methods = [name for name, member in vars(Layer).items() if callable(member) and not name.startswith("_")]
    assert {
        "constraint_pass",
        "constraint_force",
        "constraint_potential",
        "reference_velocity",
        "fixed_positions",
        "apply_attachments",
        "retarget",
        "rebind",
    } <= set(methods)
    for name in methods:
        contract = list(inspect.signature(getattr(Layer, name)).parameters)
        for model in (model_flesh, model_skin):
            assert list(inspect.signature(getattr(type(model), name)).parameters) == contract, (type(model), name)
    np.testing.assert_array_equal(model_flesh.fixed, model_flesh.kinematic)
    np.testing.assert_array_equal(model_skin.fixed, model_skin.held)


def test_integrators_and_the_frame_loop_never_ask_what_kind_of_layer_they_hold():
    root = Path(skinsim.__file__).parent
    sources = sorted((root / "integrators").glob("*.py")) + [root / "simulate.py"]
    for path in sources:
        text = path.read_text(encoding="utf-8")
        assert "isinstance(" not in text, path
        assert "getattr(" not in text, path
        if path.parent.name == "integrators":
            assert "FleshModel" not in text and "SkinModel" not in text, path


# ---------------------------------------------------------------------- no hidden per-run state


@pytest.mark.parametrize("kind", ["flesh", "skin"])
def test_results_do_not_depend_on_the_order_of_calls(kind):
    """Energy about rest A, then force, tangent, step size and measures about rest B: each equal, bit for
    bit, to the same call on a fresh model that never saw rest A."""

    def build():
        return flesh() if kind == "flesh" else skin(bending_stiffness=1e-6)[0]

    model, fresh = build(), build()
    x = deformed(model)
    v = 0.1 * deformed(model, seed=1, scale=1.0)
    rest_a = model.initial_state().rest if kind == "flesh" else model.rest0.copy()
    rest_b = 1.05 * rest_a
    model.elastic_energy(x, rest_a)
    np.testing.assert_array_equal(model.elastic_force(x, rest_b), fresh.elastic_force(x, rest_b))
    model.elastic_energy(x, rest_a)
    np.testing.assert_array_equal(model.tangent(x, rest_b).toarray(), fresh.tangent(x, rest_b).toarray())
    model.elastic_force(x, rest_a)
    assert model.elastic_energy(x, rest_b) == fresh.elastic_energy(x, rest_b)
    model.elastic_energy(x, rest_a)
    dt, info = model.stable_dt(x, v, rest_b)
    dt_fresh, info_fresh = fresh.stable_dt(x, v, rest_b)
    assert dt == dt_fresh
    np.testing.assert_array_equal(info["elastic_force"], info_fresh["elastic_force"])
    model.stable_dt(x, v, rest_a)
    np.testing.assert_array_equal(model.stretches(x, rest_b), fresh.stretches(x, rest_b))
    # and the two rests really differ (the test could fail)
    assert not np.array_equal(model.elastic_force(x, rest_a), model.elastic_force(x, rest_b))


@pytest.mark.parametrize("kind", ["flesh", "skin", "skin_bending"])
def test_stable_dt_gives_the_elastic_force_the_substep_uses(kind):
    model = flesh() if kind == "flesh" else skin(bending_stiffness=1e-6 if kind == "skin_bending" else 0.0)[0]
    x = deformed(model)
    rest = model.rest0[:, :, model.active] if kind == "flesh" else model.rest0
    _, info = model.stable_dt(x, 0 * x, rest)
    np.testing.assert_allclose(
        info["elastic_force"], model.elastic_force(x, rest), rtol=0, atol=1e-13 * np.abs(info["elastic_force"]).max()
    )
    assert np.abs(info["elastic_force"]).max() > 0


# ------------------------------------------------------------------------------- StepInfo


@pytest.mark.parametrize("module", [hybrid, explicit, implicit])
def test_every_step_returns_a_step_info(module):
    model = waving_flesh()
    s = model.initial_state()
    out = s.copy()
    info = module.step(model, s, out, model.control(1e-4), 1e-4)
    assert isinstance(info, StepInfo) and info.dt == 1e-4 and info.converged
    assert (info.newton_iterations is None) == (module is not implicit)


# ------------------------------------------------------------- the flesh's goal springs in the implicit


def test_implicit_step_minimizes_with_the_goal_springs():
    """With goal springs the implicit step is stationary for inertia + elastic + goal potential:
    m (y − x̃)/dt² − f_e(y) + k m (y − x_anim) = 0 on the free nodes (α = β = 0); without the goal term
    the residual is not zero (so the check can fail)."""
    k = 400.0
    model = flesh(goal_stiffness=k)
    s = model.initial_state()
    s.x = deformed(model, scale=0.005)
    s.v = 0.05 * deformed(model, seed=3, scale=1.0)
    out = s.copy()
    dt = 0.02
    control = model.control(dt)
    settings = NewtonSettings(tol=1e-12, linear_solver="direct")
    implicit.step(model, s, out, control, dt, settings=settings)
    y, m = out.x, model.mass
    inertia = m * (y - (s.x + dt * s.v)) / dt**2 - model.elastic_force(y, s.rest)
    goal = k * m * (y - control.x_anim)
    scale = np.abs(goal).max()
    assert np.abs(inertia + goal).max() < 1e-6 * scale
    assert np.abs(inertia).max() > 1e-2 * scale


def test_implicit_goal_springs_equal_the_hybrid_goal_pass_on_a_translated_bar():
    """A bar displaced 1 cm off its static animation is pulled back by the goal springs alone (a
    translation has no elastic force), so the hybrid's goal pass and the implicit minimization are the
    same backward-Euler step: over 30 ms in 0.5 ms steps they agree to 1e-6 of the motion. Without the
    goal springs in the implicit it would not move at all."""
    model = flesh(goal_stiffness=2e3, materials=mat.CorotatedLinear(youngs_modulus=2e3, poisson_ratio=0.3))
    start = model.initial_state()
    start.x = model.points + np.array([[0.0], [0.01], [0.0]])
    runs = {}
    for module in (hybrid, implicit):
        s, out = start.copy(), start.copy()
        for i in range(60):
            module.step(model, s, out, model.control((i + 1) * 5e-4), 5e-4)
            s, out = out, s
        runs[module] = s.x
    moved = np.abs(runs[hybrid] - start.x).max()
    assert moved > 5e-3
    assert np.abs(runs[hybrid] - runs[implicit]).max() < 1e-6 * moved


# -------------------------------------------------------------------------- Newton settings


def test_an_unknown_linear_solver_is_refused_naming_it():
    with pytest.raises(ValueError, match="'gmres'"):
        NewtonSettings(linear_solver="gmres")
    with pytest.raises(ValueError, match="max_iterations"):
        NewtonSettings(max_iterations=-1)


def test_the_scene_newton_settings_reach_the_implicit_step():
    model = waving_flesh()
    frame = next(
        iter(
            simulate(
                Scene(
                    name="one-iteration",
                    fps=24,
                    frames=1,
                    flesh=model,
                    integrator="implicit",
                    newton=NewtonSettings(max_iterations=0),
                )
            )
        )
    )
    stats = frame.stats["flesh"]
    assert stats["newton_iterations"] == 0 and stats["newton_unconverged"] == stats["substeps"] == 1
    default = next(iter(simulate(Scene(name="default", fps=24, frames=1, flesh=waving_flesh(), integrator="implicit"))))
    assert default.stats["flesh"]["newton_iterations"] > 0 and default.stats["flesh"]["newton_unconverged"] == 0


def _run_implicit(scene_of, solver):
    frames = list(simulate(scene_of(NewtonSettings(tol=1e-10, linear_solver=solver, cg_rtol=1e-10, cg_maxiter=2000))))
    last = frames[-1]
    assert all(
        f.stats[layer]["newton_unconverged"] == 0 for f in frames for layer in ("flesh", "skin") if layer in f.stats
    )
    return (last.flesh or last.skin).x


@pytest.mark.parametrize("kind", ["flesh", "skin"])
def test_cg_amg_and_direct_linear_solvers_give_the_same_result(kind):
    """Two implicit frames of a small flesh and a small skin scene with each linear solver: the positions
    agree to 1e-7 of the motion (the Newton tolerance, 1e-10 of the gradient, bounds the difference)."""
    pytest.importorskip("pyamg")
    if kind == "flesh":

        def scene_of(newton):
            return Scene(
                name="solvers",
                fps=24,
                frames=2,
                flesh=waving_flesh(),
                integrator="implicit",
                dt_max=1 / 96,
                newton=newton,
            )

        x0 = waving_flesh().points
    else:

        def scene_of(newton):
            model, target = skin()
            return Scene(
                name="solvers",
                fps=24,
                frames=2,
                skin=model,
                skin_target=rotating(target.points),
                integrator="implicit",
                dt_max=1 / 96,
                newton=newton,
            )

        x0 = skin()[0].points
    results = {solver: _run_implicit(scene_of, solver) for solver in ("cg", "amg", "direct")}
    motion = np.abs(results["direct"] - x0).max()
    assert motion > 1e-3
    for solver in ("cg", "amg"):
        assert np.abs(results[solver] - results["direct"]).max() < 1e-7 * motion, solver


def test_each_frame_counts_what_set_its_substeps():
    """The frame stats say, per layer, how many substeps each bound set (CFL, strain rate, frame end, ...)."""
    from skinsim.cases.tutorial import jiggle_limb
    from skinsim.params import apply_overrides
    from skinsim.simulate import simulate

    scene = jiggle_limb.build(apply_overrides(jiggle_limb.Params, {"resolution": "coarse"}))
    for frame in simulate(scene, frames=2):
        limits = frame.stats["flesh"]["step_limits"]
        assert sum(limits.values()) == frame.stats["flesh"]["substeps"]
        assert set(limits) <= {"cfl", "strain_rate", "bending", "dt_max", "frame_end"}
        assert limits.get("frame_end", 0) <= 1  # only the frame's last piece can be cut by its end
    for frame in simulate(scene, frames=1, integrator="implicit"):
        assert frame.stats["flesh"]["step_limits"] == {"frame_end": 1}


def test_the_frame_loops_timed_layer_forwards_the_whole_contract():
    """The frame loop hands the integrators a timing wrapper (``simulate._Timed``): it must forward every
    member of the contract with the contract's signature, or an integrator using a new member fails."""
    from skinsim.simulate import _Timed

    methods = [name for name, member in vars(Layer).items() if callable(member) and not name.startswith("_")]
    for model in (flesh(), skin()[0]):
        timed = _Timed(model, {}, "flesh")
        assert isinstance(timed, Layer)
        for name in methods:
            contract = list(inspect.signature(getattr(Layer, name)).parameters)
            assert list(inspect.signature(getattr(_Timed, name)).parameters) == contract, name
