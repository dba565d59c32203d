"""The hybrid's semi-implicit membrane step (skinsim.model.membrane_step, SkinModel.membrane_step).

It is the linearized backward Euler of the elastic force, ``(M + dt² K) Δv = dt (f − dt K v)``, solved
by truncated Jacobi-PCG: checked against a direct solve, against the explicit step as dt → 0, for
stability past the explicit CFL step where the explicit step blows up, and for its step size."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from skinsim.integrators import hybrid
from skinsim.materials import MembraneBiphasic
from skinsim.mesh import sphere_surface
from skinsim.model import ModelError, SkinModel
from skinsim.model.membrane_step import pcg, semi_implicit_velocity
from skinsim.state import Control

pytestmark = pytest.mark.usefixtures("one_numba_thread")

R = 0.1


def sphere(**kw):
    skin, target = sphere_surface(R, 2), sphere_surface(R, 1)
    model = SkinModel(
        points=skin.points,
        triangles=skin.triangles,
        materials=MembraneBiphasic(youngs_modulus=2.0e4, poisson_ratio=0.3, thickness=1e-3),
        target_triangles=target.triangles,
        target_rest=target.points,
        **kw,
    )
    return model, target


def stretched(model, seed=0, amount=0.03):
    rng = np.random.default_rng(seed)
    x = model.points * 1.02 + amount * R * rng.normal(size=model.points.shape)
    v = 0.05 * rng.normal(size=x.shape)
    return x, v


def test_pcg_solves_a_spd_system_and_stops_at_its_iteration_budget():
    rng = np.random.default_rng(1)
    B = sp.random(60, 60, density=0.1, random_state=2)
    A = (B @ B.T + sp.diags(rng.uniform(1, 2, 60))).tocsr()
    b = rng.normal(size=60)
    exact = spla.spsolve(A.tocsc(), b)
    y = pcg(lambda z: A @ z, b, A.diagonal(), 200, rtol=1e-13)
    np.testing.assert_allclose(y, exact, rtol=1e-9, atol=1e-12)
    # two iterations are not the solve, and from zero they undershoot its A-norm
    y2 = pcg(lambda z: A @ z, b, A.diagonal(), 2)
    assert np.linalg.norm(y2 - exact) > 1e-3 * np.linalg.norm(exact)
    assert y2 @ (A @ y2) < exact @ (A @ exact)


@pytest.mark.parametrize("theta", [1.0, 0.5])
@pytest.mark.parametrize("active", [None, "mask"])
def test_semi_implicit_velocity_is_the_linearized_backward_euler_step(active, theta):
    model, _ = sphere(membrane_step="semi-implicit", membrane_cg_iterations=2000)
    if active is not None:
        mask = np.random.default_rng(3).uniform(size=model.n_elements) < 0.8
        model, _ = sphere(membrane_step="semi-implicit", membrane_cg_iterations=2000, active=mask)
    x, v = stretched(model)
    rest = model._rest0_active  # the active triangles' rest (State.rest)
    f = model.elastic_force(x, rest)
    dt = 5e-3
    out = semi_implicit_velocity(model, x, v, rest, f, dt, model.membrane_cg_iterations, theta=theta)
    asm = model.assembler
    K = model.tangent(x, rest).toarray()
    free = asm.to_dofs(np.broadcast_to(model.free, (3, model.n_points))).astype(bool)
    m = asm.to_dofs(np.broadcast_to(model.mass, (3, model.n_points)))
    A = np.diag(m) + theta * dt * dt * K
    b = dt * asm.to_dofs(f) - theta * dt * dt * K @ asm.to_dofs(v)
    dv = np.zeros_like(b)
    dv[free] = np.linalg.solve(A[np.ix_(free, free)], b[free])
    expected = v + asm.from_dofs(dv)
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-7 * np.abs(expected - v).max())
    assert np.abs(out - v).max() > 1e-3 * np.abs(v).max()  # the step did something
    if active is not None:
        np.testing.assert_array_equal(out[:, model.held_vertices], v[:, model.held_vertices])


def test_semi_implicit_step_approaches_the_explicit_step_as_dt_shrinks():
    model, _ = sphere(membrane_step="semi-implicit", membrane_cg_iterations=500)
    x, v = stretched(model, seed=4)
    f = model.elastic_force(x, model.rest0)
    gaps = []
    for dt in (1e-3, 1e-4, 1e-5):
        explicit = v + (dt / model.mass) * f
        gaps.append(
            np.abs(
                semi_implicit_velocity(model, x, v, model.rest0, f, dt, model.membrane_cg_iterations) - explicit
            ).max()
        )
    # the difference is dt² K (v + Δv) / m: second order in dt
    assert gaps[1] < 0.02 * gaps[0] and gaps[2] < 0.02 * gaps[1], gaps


def run_free(model, target, dt, steps, seed=5):
    """The skin on a still target, let go from a stretched, moving state; its largest speed per step."""
    zero = np.zeros_like(target.points)
    control = Control(t=0.0, x_anim=target.points, v_anim=zero, target_points=target.points, target_velocities=zero)
    state = model.initial_state(target.points)
    state.x, state.v = stretched(model, seed=seed, amount=0.01)
    spare = state.copy()
    speeds = []
    for _ in range(steps):
        hybrid.step(model, state, spare, control, dt)
        state, spare = spare, state
        speeds.append(float(np.abs(state.v).max()))
    return np.array(speeds)


def test_semi_implicit_membrane_is_stable_at_eight_cfl_steps_where_explicit_blows_up():
    explicit, target = sphere(tangential_stiffness=0.0, tangential_damping=0.0)
    implicit, _ = sphere(tangential_stiffness=0.0, tangential_damping=0.0, membrane_step="semi-implicit")
    x, v = stretched(explicit, seed=5, amount=0.01)
    dt_cfl, _ = explicit.stable_dt(x, v, explicit.rest0)
    dt = 8 * dt_cfl / explicit.cfl  # eight times past the CFL limit itself
    blown = run_free(explicit, target, dt, 60)
    held = run_free(implicit, target, dt, 60)
    assert not np.isfinite(blown[-1]) or blown[-1] > 1e3 * blown[0]
    assert np.isfinite(held).all() and held.max() < 2.0 * held[0]


def test_semi_implicit_step_size_is_membrane_cfl_times_the_cfl_bound():
    explicit, _ = sphere()
    implicit, _ = sphere(membrane_step="semi-implicit", membrane_cfl=4.0)
    x, v = stretched(explicit, seed=6, amount=0.0)
    v = np.zeros_like(v)  # no strain rate: the CFL sets the step
    dt_e, info_e = explicit.stable_dt(x, v, explicit.rest0)
    dt_i, info_i = implicit.stable_dt(x, v, implicit.rest0)
    assert dt_e == info_e["dt_cfl"]
    assert dt_i == pytest.approx(4.0 * dt_e, rel=1e-15)
    assert info_i["dt_cfl"] == dt_i
    np.testing.assert_array_equal(info_i["elastic_force"], info_e["elastic_force"])


def test_membrane_step_options_are_validated():
    with pytest.raises(ModelError, match="membrane_step"):
        sphere(membrane_step="implicit")
    with pytest.raises(ModelError, match="membrane_cfl"):
        sphere(membrane_step="semi-implicit", membrane_cfl=0.5)
    with pytest.raises(ModelError, match="membrane_cg_iterations"):
        sphere(membrane_step="semi-implicit", membrane_cg_iterations=0)
