"""The implicit midpoint integrator: energy, order, momentum, tracking, retargeting.

A linear spring network (a :class:`~skinsim.model.Layer` with a quadratic energy, so the closed form is
its normal modes) conserves the discrete energy to the Newton tolerance where backward Euler loses
most of it, and its trajectory converges at second order (backward Euler: first); a free, spinning flesh
body keeps its linear and angular momentum; the skin tracking path runs on skin_slide; every integrator's
rest is ``model.retarget`` of its own end positions.
"""

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp

from skinsim import materials as mat
from skinsim.animation import Static
from skinsim.cases import get_case
from skinsim.integrators import implicit, midpoint
from skinsim.integrators.implicit import NewtonSettings
from skinsim.mesh import box_tets
from skinsim.model import FleshModel
from skinsim.simulate import INTEGRATORS, simulate
from skinsim.state import State

DIRECT = NewtonSettings(linear_solver="direct", tol=1e-10)
STEPPERS = {"implicit": implicit, "midpoint": midpoint}


class _Dofs:
    """The dof order ``3 n + c`` of the assemblers."""

    @staticmethod
    def to_dofs(u):
        return np.ascontiguousarray(u.T).ravel()

    @staticmethod
    def from_dofs(d):
        return d.reshape(-1, 3).T.copy()


class Springs:
    """Linear springs between nodes, ``E = ½ Σ k_e |u_i − u_j|²`` (``u = x − X``): a quadratic,
    translation-invariant energy with no damping, no constraints, nothing fixed and no retargeting."""

    damping_alpha = 0.0

    def __init__(self, n=6, seed=0):
        rng = np.random.default_rng(seed)
        self.points = rng.uniform(-0.1, 0.1, (3, n))
        self.mass = rng.uniform(0.5, 1.5, n)
        edges = [(i, i + 1) for i in range(n - 1)] + [(0, n - 1), (0, n // 2)]
        L = np.zeros((n, n))
        for i, j in edges:
            k = rng.uniform(50.0, 150.0)
            L[i, i] += k
            L[j, j] += k
            L[i, j] -= k
            L[j, i] -= k
        self.K = np.kron(L, np.eye(3))  # dof order 3 n + c
        self.assembler = _Dofs()
        self.fixed = np.zeros(n, bool)

    def elastic_energy(self, x, rest):
        u = _Dofs.to_dofs(x - self.points)
        return 0.5 * float(u @ self.K @ u)

    def elastic_force(self, x, rest):
        return -_Dofs.from_dofs(self.K @ _Dofs.to_dofs(x - self.points))

    def tangent(self, x, rest, project=True):
        return sp.csr_matrix(self.K)

    def control(self, t):
        return None

    def reference_velocity(self, state, control):
        return np.zeros_like(state.v)

    def fixed_positions(self, control):
        return self.points

    def constraint_potential(self, state, control, dt):
        zeros = np.zeros((3, self.points.shape[1]))
        return lambda y: (0.0, zeros, np.zeros((3, 3, zeros.shape[1])))

    def body_force(self, gravity):
        return self.mass * np.asarray(gravity, float)[:, None]

    def apply_attachments(self, x, v, control):
        pass

    def rebind(self, x, binding, control):
        return None

    def retarget(self, rest, control, dt, x=None):
        return rest

    def energy(self, state):
        return 0.5 * float(np.sum(self.mass * state.v**2)) + self.elastic_energy(state.x, None)

    def exact(self, x0, v0, t):
        """The closed form at ``t``: the normal modes ``K φ = ω² M φ`` (the three translations move freely)."""
        m = np.repeat(self.mass, 3)
        w2, phi = scipy.linalg.eigh(self.K, np.diag(m))  # phiᵀ M phi = I
        w = np.sqrt(np.clip(w2, 0.0, None))
        a = phi.T @ (m * _Dofs.to_dofs(x0 - self.points))
        b = phi.T @ (m * _Dofs.to_dofs(v0))
        free = w < 1e-6 * w.max()
        sin_w = np.where(free, t, np.sin(w * t) / np.where(free, 1.0, w))
        return self.points + _Dofs.from_dofs(phi @ (a * np.cos(w * t) + b * sin_w))


def _springs_state(model):
    rng = np.random.default_rng(1)
    x = model.points + 0.01 * rng.standard_normal(model.points.shape)
    v = 0.3 * rng.standard_normal(model.points.shape)
    v -= (model.mass * v).sum(axis=1, keepdims=True) / model.mass.sum()  # at rest as a whole: vibration only
    return State(t=0.0, x=x, v=v, rest=np.zeros((3, 3, 0)))


def _run(module, model, state, dt, steps, settings=DIRECT):
    for _ in range(steps):
        out = state.copy()
        info = module.step(model, state, out, model.control(state.t + dt), dt, settings=settings)
        assert info.converged
        state = out
    return state


@pytest.mark.parametrize("solver", ["direct", "cg"])
def test_midpoint_conserves_the_energy_of_a_linear_system_where_backward_euler_loses_it(solver):
    model = Springs()
    state = _springs_state(model)
    w_max = float(np.sqrt(scipy.linalg.eigh(model.K, np.diag(np.repeat(model.mass, 3)), eigvals_only=True).max()))
    dt = 0.5 / w_max  # half a radian of the fastest mode per step
    e0 = model.energy(state)
    settings = NewtonSettings(linear_solver=solver, tol=1e-10, cg_rtol=1e-10)
    mid = _run(midpoint, model, state, dt, 1000, settings)
    euler = _run(implicit, model, state, dt, 1000, settings)
    # the Newton tolerance (relative gradient 1e-12) over 1,000 steps
    assert abs(model.energy(mid) - e0) <= 1e-9 * e0  # measured: 1e-14 (direct), 2e-11 (cg)
    # backward Euler keeps 1/(1 + (ω dt)²) per step of each mode: after 1,000 steps nothing (measured 1e-16)
    assert model.energy(euler) < 1e-12 * e0


def test_midpoint_is_second_order_and_backward_euler_first():
    model = Springs()
    state = _springs_state(model)
    T = 0.2
    exact = model.exact(state.x, state.v, T)
    steps = np.array([40, 80, 160, 320])
    orders = {}
    for name, module in STEPPERS.items():
        errors = [float(np.abs(_run(module, model, state, T / n, n).x - exact).max()) for n in steps]
        orders[name] = np.polyfit(np.log(T / steps), np.log(errors), 1)[0]
    assert 1.9 < orders["midpoint"] < 2.1, orders
    assert 0.85 < orders["implicit"] < 1.15, orders


def _spinning_box():
    mesh = box_tets((0.2, 0.1, 0.1), (2, 1, 1))
    X = mesh.p
    model = FleshModel(points=X, tets=mesh.t, materials=mat.CorotatedLinear(1e4, 0.3), animation=Static(X), tau=np.inf)
    state = model.initial_state(0.0)
    rng = np.random.default_rng(3)
    state.x = X * np.array([[1.2], [0.9], [1.0]]) + 0.005 * rng.standard_normal(X.shape)
    state.v = np.cross([0.0, 0.0, 20.0], X - X.mean(axis=1, keepdims=True), axis=0) + 0.1
    return model, state


def _momenta(model, state):
    p = model.mass * state.v
    return p.sum(axis=1), np.cross(state.x, p, axis=0).sum(axis=1)


def test_midpoint_conserves_linear_and_angular_momentum_of_a_free_body():
    """Elastic forces sum to zero and have no moment; implicit midpoint conserves both quadratic
    invariants (backward Euler damps the spin's deformation and so changes the angular momentum)."""
    model, state = _spinning_box()
    dt = 2e-3
    p0, L0 = _momenta(model, state)
    end = {name: _run(module, model, state, dt, 20) for name, module in STEPPERS.items()}
    scale_p = model.mass.sum() * np.abs(state.v).max()
    scale_L = scale_p * np.abs(state.x).max()
    p, L = _momenta(model, end["midpoint"])
    np.testing.assert_allclose(p, p0, rtol=0, atol=1e-9 * scale_p)
    np.testing.assert_allclose(L, L0, rtol=0, atol=1e-9 * scale_L)
    _, L_euler = _momenta(model, end["implicit"])
    assert np.abs(L_euler - L0).max() > 1e3 * np.abs(L - L0).max()  # the test can tell the two apart


def test_midpoint_skin_tracking_runs_on_skin_slide():
    """The tracking potentials through the midpoint step: at a whole frame per step the skin stays on
    the target as backward Euler's does; at a quarter frame the case's own check passes."""
    case = get_case("skin_slide")
    scene = case.build(case.Params(resolution="coarse"))
    offsets = {}
    for integrator, dt_max in (("midpoint", None), ("implicit", None), ("midpoint", 1 / 96)):
        frames = list(simulate(scene, integrator=integrator, frames=3, dt_max=dt_max))
        for frame in frames:
            s = frame.stats["skin"]
            assert not s["nan"] and s["newton_unconverged"] == 0, (integrator, dt_max, s)
            assert np.isfinite(frame.skin.x).all() and np.isfinite(frame.skin.v).all()
        offsets[integrator, dt_max] = max(f.stats["skin"]["normal_offset_max"] for f in frames)
    assert offsets["midpoint", None] <= 1.25 * offsets["implicit", None], offsets
    case.check(scene, frames)  # on the target (normal offset ≤ 2% of an edge), nothing flipped, stretch bounded


@pytest.mark.parametrize("name", sorted(INTEGRATORS))
def test_every_integrators_rest_is_the_models_retargeting_of_its_own_end_positions(name):
    """The rest retargeting is the same call in every integrator (the common finish): given the end
    positions a step produced, ``model.retarget`` from the step's start rest gives its rest bit for bit."""
    case = get_case("jiggle_limb")
    scene = case.build(case.Params(resolution="coarse"))
    model = scene.flesh
    assert np.isfinite(model.tau).all()  # retargeting is on
    frames = list(simulate(scene, integrator="hybrid", frames=2))
    state, control = frames[-1].flesh, frames[-1].flesh_control
    dt = 1e-3
    control = model.control(state.t + dt)
    out = state.copy()
    INTEGRATORS[name].step(model, state, out, control, dt)
    expected = model.retarget(state.rest, control, dt, x=out.x)
    assert np.array_equal(out.rest, expected)
    assert not np.array_equal(out.rest, state.rest)  # it retargeted something


def test_midpoint_step_is_the_midpoint_rule_with_the_goal_springs_at_the_end_point():
    """The discrete equations the step solves: ``M (v⁺ − v)/dt = f((x + x⁺)/2) − k M (x⁺ − x_anim)``
    and ``x⁺ = x + dt (v + v⁺)/2`` (elastic force at the midpoint, the constraint at the end point)."""
    mesh = box_tets((0.2, 0.1, 0.1), (2, 1, 1))
    X = mesh.p
    k = 2e3
    model = FleshModel(
        points=X,
        tets=mesh.t,
        materials=mat.CorotatedLinear(1e4, 0.3),
        animation=Static(X),
        tau=np.inf,
        goal_stiffness=k,
    )
    s = model.initial_state(0.0)
    rng = np.random.default_rng(5)
    s.x = X * np.array([[1.1], [0.95], [1.0]]) + 0.003 * rng.standard_normal(X.shape)
    s.v = 0.2 * rng.standard_normal(X.shape)
    out = s.copy()
    dt = 0.01
    control = model.control(dt)
    midpoint.step(model, s, out, control, dt, settings=DIRECT)
    m = model.mass
    np.testing.assert_allclose(out.x, s.x + 0.5 * dt * (s.v + out.v), rtol=0, atol=1e-12)
    inertia = m * (out.v - s.v) / dt
    elastic = model.elastic_force(0.5 * (s.x + out.x), s.rest)
    goal = k * m * (out.x - control.x_anim)
    scale = np.abs(goal).max() + np.abs(elastic).max()
    assert np.abs(inertia - elastic + goal).max() < 1e-8 * scale
    # the same residual with the elastic force at the end point instead is far from zero
    end = model.elastic_force(out.x, s.rest)
    assert np.abs(inertia - end + goal).max() > 1e-3 * scale
