"""Gravity and the static solve.

A free body falls with g in every integrator (per step, to round-off) and conserves its momentum
otherwise; a hanging column settles to the stretch of a uniaxial bar under its own weight (the 1-D
equation integrated numerically here); settling converges on the flagship's coarse mesh and is
idempotent.
"""

import warnings

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from skinsim import materials as mat
from skinsim.animation import Static
from skinsim.assembly import COMPILED_MATERIALS, FallbackNotice
from skinsim.cases.tutorial import flagship
from skinsim.cases.tutorial.your_material import FungType
from skinsim.integrators import explicit, hybrid, implicit
from skinsim.integrators.implicit import NewtonSettings
from skinsim.mesh import box_tets
from skinsim.model import FleshModel, ModelError
from skinsim.settle import SettleError, SettleSettings, settle
from skinsim.simulate import Scene, simulate

G = np.array([0.0, 0.0, -9.81])


def _free_box(deformed=False, **kw):
    mesh = box_tets((0.2, 0.1, 0.1), (2, 1, 1))
    X = mesh.p
    model = FleshModel(
        points=X, tets=mesh.t, materials=mat.CorotatedLinear(1e4, 0.3), animation=Static(X), tau=np.inf, **kw
    )
    state = model.initial_state(0.0)
    if deformed:  # a stretched, spinning body: internal forces and a velocity field
        rng = np.random.default_rng(3)
        state.x = X * np.array([[1.2], [0.9], [1.0]]) + 0.005 * rng.standard_normal(X.shape)
        state.v = np.cross([0.0, 0.0, 2.0], X - X.mean(axis=1, keepdims=True), axis=0)
    return model, state


STEPS = {
    "hybrid": lambda m, s, o, c, dt, g: hybrid.step(m, s, o, c, dt, gravity=g),
    "explicit": lambda m, s, o, c, dt, g: explicit.step(m, s, o, c, dt, gravity=g),
    "implicit": lambda m, s, o, c, dt, g: implicit.step(
        m, s, o, c, dt, settings=NewtonSettings(linear_solver="direct", tol=1e-12), gravity=g
    ),
}


@pytest.mark.parametrize("name", sorted(STEPS))
def test_a_free_body_falls_with_g_per_step(name):
    model, state = _free_box()
    dt = 1e-3
    for n in range(1, 6):
        out = state.copy()
        STEPS[name](model, state, out, model.control(n * dt), dt, G)
        state = out
        np.testing.assert_allclose(state.v, np.broadcast_to(n * dt * G[:, None], state.v.shape), rtol=0, atol=1e-12)
    # the positions of the step rule: symplectic / backward Euler, x_n = X + dt² g n(n+1)/2
    fall = model.points + dt * dt * G[:, None] * 15
    np.testing.assert_allclose(state.x, fall, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(STEPS))
@pytest.mark.parametrize("gravity", [None, G], ids=["no gravity", "gravity"])
def test_momentum_changes_by_the_weight_only(name, gravity):
    """Internal (elastic) forces sum to zero: the momentum changes by ``dt M g`` per step exactly."""
    model, state = _free_box(deformed=True)
    dt = 2e-4
    total = model.mass.sum()
    for n in range(1, 4):
        p0 = (model.mass * state.v).sum(axis=1)
        out = state.copy()
        STEPS[name](model, state, out, model.control(n * dt), dt, gravity)
        state = out
        change = (model.mass * state.v).sum(axis=1) - p0
        expected = np.zeros(3) if gravity is None else dt * total * gravity
        scale = total * np.abs(state.v).max()
        tol = 1e-6 if name == "implicit" else 1e-12  # the Newton stop leaves a residual force
        np.testing.assert_allclose(change, expected, rtol=0, atol=tol * scale)


def test_body_force_is_the_lumped_weight_and_checks_its_shape():
    model, _ = _free_box()
    f = model.body_force(G)
    assert f.sum(axis=1) == pytest.approx(G * 1000.0 * 0.2 * 0.1 * 0.1, rel=1e-12)
    with pytest.raises(ModelError, match="gravity"):
        model.body_force(np.zeros(2))
    with pytest.raises(ValueError, match="gravity"):
        Scene(name="x", flesh=model, gravity=(0.0, 1.0))


# -------------------------------------------------------------------- the hanging column
def _column(layers, material, length=1.0, width=0.1):
    mesh = box_tets((width, width, length), (1, 1, layers))
    X = mesh.p
    top = np.isclose(X[2], length)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FallbackNotice)
        return FleshModel(points=X, tets=mesh.t, materials=material, animation=Static(X), kinematic=top, tau=np.inf)


def _hanging_extension(material, length):
    """The 1-D bar under self-weight: ``P(λ(Z)) = ρ g Z`` (Z up from the free end), extension ``∫ (λ − 1) dZ``.

    With ν = 0 the lateral stress of ``F = diag(1, 1, λ)`` vanishes (``f'(1) = 0``, ``λ_Lamé = 0``), so a
    3-D column is exactly the bar: ``P = f'(λ)`` from the material's own ``dpsi``.
    """
    g = -G[2]

    def stretch(Z):
        load = material.density * g * Z
        return brentq(lambda s: material.dpsi(np.array([1.0, 1.0, s]))[2] - load, 1.0, 3.0, xtol=1e-15)

    return quad(lambda Z: stretch(Z) - 1.0, 0.0, length, epsabs=1e-13, epsrel=1e-12)[0]


def test_hanging_column_stretches_as_a_bar_under_its_own_weight():
    material = FungType(youngs_modulus=3.0e4, poisson_ratio=0.0, exponent=2.0)
    assert type(material) not in COMPILED_MATERIALS  # a user's material: the fused path's numpy backend
    exact = _hanging_extension(material, 1.0)
    assert exact > 0.1  # a large, nonlinear stretch (the linear bar would give ρgL²/2E = 0.16 m)
    errors, lateral = [], []
    for layers in (4, 8, 16):
        model = _column(layers, material)
        state = model.initial_state()
        result = settle(model, state.x, state.rest, model.control(0.0), G, SettleSettings(tol=1e-10))
        bottom = np.isclose(model.points[2], 0.0)
        sag = float(np.mean(model.points[2, bottom] - result.x[2, bottom]))
        errors.append(abs(sag - exact) / exact)
        # the lumped weights of a column of skewed tets are not uniform across a layer: a small lateral
        # wobble, vanishing with h, that the continuum does not have
        lateral.append(float(np.abs(result.x[:2] - model.points[:2]).max()))
    assert errors[-1] < 1e-4
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert (rates > 1.8).all(), f"P1 should converge at second order at least, got rates {rates}"
    assert lateral[0] < 0.1 * exact and lateral[2] < 0.6 * lateral[1] and lateral[1] < lateral[0]


def test_settle_refuses_a_body_nothing_holds():
    model, state = _free_box()
    with pytest.raises(SettleError, match="fixed node|equilibrium"):
        settle(model, state.x, state.rest, model.control(0.0), G)


# -------------------------------------------------------------------- settling scenes
def test_settling_the_flagship_converges_and_is_idempotent():
    scene = flagship.build(flagship.Params(resolution="coarse"))
    scene.gravity = G
    flesh = scene.flesh
    settled = scene.settle()
    start = flesh.initial_state(0.0)
    sag = np.abs(settled.x - start.x).max()
    assert sag > 1e-3  # the belly sags under its weight
    np.testing.assert_array_equal(settled.x[:, flesh.kinematic], start.x[:, flesh.kinematic])
    again = settle(flesh, settled.x, settled.rest, flesh.control(0.0), G)
    assert again.iterations == 0 and again.gradient_norm <= again.tolerance  # settled already
    np.testing.assert_array_equal(again.x, settled.x)
    # and the residual it stopped at is a force the stiffness turns into a sub-micrometre move
    assert again.gradient_norm / flesh.tangent(settled.x, settled.rest).diagonal().max() < 1e-6


def test_preroll_starts_the_run_settled_and_the_frame_loop_holds_it():
    """A column settled before frame 0 stays where it settled (gravity reaches every substep); without
    the preroll it starts unsagged and falls toward it."""
    model = _column(6, mat.StableNeoHookean(3.0e4, 0.45))
    runs = {}
    for preroll in (True, False):
        scene = Scene(name="column", fps=24.0, frames=2, flesh=model, gravity=G, preroll=preroll, integrator="implicit")
        scene.newton = NewtonSettings(linear_solver="direct", tol=1e-10)
        runs[preroll] = list(simulate(scene))
    settled = scene.settle()
    sag = float(np.abs(settled.x - model.points).max())
    assert sag > 0.05
    for frame in runs[True]:
        assert np.abs(frame.flesh.x - settled.x).max() < 1e-6 * sag
    assert np.abs(runs[False][0].flesh.x - settled.x).max() > 0.1 * sag
