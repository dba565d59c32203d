"""The compiled tracking pass (skinsim._tracking_kernels) equals the numpy formulas it copies.

skinsim.tracking (the passes) and skinsim.binding (bound points, vertex and Phong normals, the open-edge
direction) are the one source of the formulas; the kernel is their compiled copy, held equal here to
round-off on a skin with per-vertex maps, an infinite normal stiffness, an activity mask, a degenerate
Phong normal and bindings on an open edge."""

import numpy as np
import pytest

from skinsim import tracking
from skinsim.binding import Binding, phong_normals, vertex_normals
from skinsim.materials import MembraneBiphasic
from skinsim.mesh import sphere_surface
from skinsim.model import SkinModel
from skinsim.state import Control

_tracking_kernels = pytest.importorskip("skinsim._tracking_kernels")

pytestmark = pytest.mark.usefixtures("one_numba_thread")

R = 0.1


def membrane():
    return MembraneBiphasic(youngs_modulus=2.0e4, poisson_ratio=0.3, thickness=1e-3)


def sphere_models(**kw):
    """The same skin icosphere on a coarser one, with the compiled and with the numpy tracking pass."""
    skin, target = sphere_surface(R, 2), sphere_surface(R, 1)
    args = dict(
        points=skin.points,
        triangles=skin.triangles,
        materials=membrane(),
        target_triangles=target.triangles,
        target_rest=target.points,
        **kw,
    )
    return SkinModel(**args), SkinModel(**args, backend="numpy"), target


def moved(target, seed):
    rng = np.random.default_rng(seed)
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    P = rot @ target.points + rng.normal(scale=2e-3, size=target.points.shape)
    V = 0.1 * rng.normal(size=P.shape)
    return Control(t=0.01, x_anim=P, v_anim=V, target_points=P, target_velocities=V), rot


def skin_state(model, rot, seed):
    rng = np.random.default_rng(seed)
    x = rot @ model.points + 2e-3 * rng.normal(size=model.points.shape)
    v = 0.2 * rng.normal(size=x.shape)
    return x, v


def assert_round_off(a, b):
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-14 * max(np.abs(b).max(), 1.0))


def test_vertex_normals_kernel_equals_binding_vertex_normals():
    target = sphere_surface(R, 2)
    control, _ = moved(target, 0)
    P = control.target_points
    out = np.empty_like(P)
    _tracking_kernels.vertex_normals(P, target.triangles, out)
    assert_round_off(out, vertex_normals(P, target.triangles))
    # a vertex with no triangle of nonzero area gets a zero normal, in both
    tris = np.array([[0, 0], [1, 1], [2, 2]])  # two copies of one triangle, vertex 3 unused
    P4 = np.array([[0.0, 1.0, 0.0, 5.0], [0.0, 0.0, 1.0, 5.0], [0.0, 0.0, 0.0, 5.0]])
    out = np.empty_like(P4)
    _tracking_kernels.vertex_normals(P4, tris, out)
    np.testing.assert_array_equal(out, vertex_normals(P4, tris))
    assert np.all(out[:, 3] == 0.0)


@pytest.mark.parametrize("masked", [False, True], ids=["all active", "activity mask"])
def test_compiled_tracking_passes_equal_numpy_passes_with_per_vertex_maps(masked):
    rng = np.random.default_rng(1)
    skin = sphere_surface(R, 2)
    N, T = skin.points.shape[1], skin.triangles.shape[1]
    k_n = 10 ** rng.uniform(3, 6, N)
    k_n[::7] = np.inf  # exact projections among finite springs
    maps = dict(
        normal_stiffness=k_n,
        tangential_stiffness=10 ** rng.uniform(0, 3, N),
        normal_damping=rng.uniform(0, 100, N),
        tangential_damping=rng.uniform(0, 10, N),
    )
    if masked:
        maps["active"] = rng.uniform(size=T) < 0.7
    compiled, numpy_model, target = sphere_models(**maps)
    assert compiled._compiled_tracking and not numpy_model._compiled_tracking
    control, rot = moved(target, 2)
    binding = compiled.initial_state(target.points).binding
    x, v = skin_state(compiled, rot, 3)
    for dt in (1e-4, 2e-3):
        fast = compiled.tracking_passes(x, v, binding, control, dt)
        slow = numpy_model.tracking_passes(x, v, binding, control, dt)
        assert_round_off(fast, slow)
        if masked:  # held vertices keep v
            np.testing.assert_array_equal(fast[:, compiled.held_vertices], v[:, compiled.held_vertices])
    # the passes do change the velocities (the comparison is not of two copies of v)
    assert np.abs(fast - v).max() > 1e-2 * np.abs(v).max()


def test_compiled_pass_falls_back_to_the_face_normal_where_the_phong_normal_vanishes():
    # a book closed flat: triangle 1 is triangle 0 folded over their shared edge 0–1, so the vertex
    # normals of 0 and 1 cancel and a point bound on that edge has no Phong normal
    P = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    tris = np.array([[0, 1], [1, 0], [2, 3]])
    bary = np.array([[0.5, 0.3, 0.2], [0.5, 0.7, 0.3], [0.0, 0.0, 0.5]])
    binding = Binding(np.zeros(3, dtype=np.int64), bary)
    nrm = phong_normals(P, tris, binding)
    np.testing.assert_array_equal(nrm[:, :2], [[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])  # face 0's normal
    p = binding.points(P, tris)
    x = p + np.array([[1e-3], [0.0], [2e-3]])
    v = np.tile([[0.1], [0.2], [-0.3]], 3)
    V = np.zeros_like(P)
    ones = np.ones(3)
    out = _run_kernel(x, v, ones, P, V, tris, binding, binding, 1e4 * ones, ones, 10 * ones, ones)
    zero = np.zeros_like(p)
    ref = tracking.normal_pass(x, v, ones, p, zero, nrm, 1e4 * ones, ones, 1e-3)
    ref = tracking.tangential_pass(x, ref, ones, p, zero, nrm, 10 * ones, ones, 1e-3)
    assert_round_off(out, ref)


def test_compiled_pass_rejects_a_bad_step():
    compiled, _, target = sphere_models()
    control, rot = moved(target, 5)
    binding = compiled.initial_state(target.points).binding
    x, v = skin_state(compiled, rot, 6)
    for dt in (0.0, -1e-3, np.nan, np.inf):
        with pytest.raises(ValueError, match="dt must be positive"):
            compiled.tracking_passes(x, v, binding, control, dt)


def _run_kernel(x, v, m, P, V, tris, binding, home, k_n, c_n, k_t, c_t, dt=1e-3):
    normals = np.empty_like(P)
    _tracking_kernels.vertex_normals(P, tris, normals)
    target = np.empty((P.shape[1], 9))
    _tracking_kernels.pack_target(P, V, normals, target)
    np.testing.assert_array_equal(target, np.vstack([P, V, normals]).T)  # one row per target vertex
    out = np.zeros_like(v)
    _tracking_kernels.tracking_passes(
        np.ascontiguousarray(x),
        np.ascontiguousarray(v),
        np.ascontiguousarray(m),
        target,
        tris,
        binding.triangle,
        np.ascontiguousarray(binding.bary),
        np.ascontiguousarray(np.take(tris, home.triangle, axis=1)),
        np.ascontiguousarray(home.bary),
        k_n,
        c_n,
        k_t,
        c_t,
        dt,
        np.arange(x.shape[1]),
        out,
    )
    return out


def test_compiled_home_points_and_reference_velocity_equal_the_numpy_interpolation_bit_for_bit():
    """The home points (retargeting's) and the binding points' velocities (damping's reference) by the
    compiled interpolation are the numpy sums to the last bit (the same order of operations)."""
    from skinsim.state import State

    compiled, numpy_model, target = sphere_models()
    control, rot = moved(target, 7)
    state = compiled.initial_state(target.points)
    x, v = skin_state(compiled, rot, 8)
    binding = compiled.rebind(x, state.binding, control)
    assert np.any(binding.bary != state.binding.bary)  # a binding that is not the rest one
    moved_state = State(t=0.0, x=x, v=v, rest=state.rest, binding=binding)
    np.testing.assert_array_equal(
        compiled.home_points(control.target_points), numpy_model.home_points(control.target_points)
    )
    expected = binding.velocities(control.target_velocities, target.triangles)
    np.testing.assert_array_equal(compiled.reference_velocity(moved_state, control), expected)
    np.testing.assert_array_equal(
        compiled.reference_velocity(moved_state, control), numpy_model.reference_velocity(moved_state, control)
    )


@pytest.mark.parametrize("masked", [False, True])
def test_tracking_pass_and_rebinding_on_threads_equal_one_thread_bit_for_bit(masked, monkeypatch):
    """The skin runs its compiled tracking pass and rebinding loop over slabs of vertices on the
    assembler's threads; each vertex writes only its own column, so three concurrent slabs give the
    numbers of one, to the last bit."""
    from skinsim.model import skin as skin_module

    rng = np.random.default_rng(5)
    skin = sphere_surface(R, 2)
    active = rng.uniform(size=skin.triangles.shape[1]) < 0.7 if masked else None
    compiled, _, target = sphere_models(active=active, rebind_tolerance=0.0)
    control, rot = moved(target, 9)
    binding = compiled.initial_state(target.points).binding
    x, v = skin_state(compiled, rot, 10)
    dt = 1e-3
    one_v = compiled.tracking_passes(x, v, binding, control, dt)
    one_b = compiled.rebind(x, binding, control)
    slabs = []
    real = skin_module._parallel.run_tasks

    def counted(tasks):
        slabs.append(len(tasks))
        return real(tasks)

    monkeypatch.setattr(skin_module._parallel, "default_threads", lambda: 3)
    monkeypatch.setattr(skin_module._parallel, "MIN_ELEMENTS_PER_THREAD", 8)
    monkeypatch.setattr(skin_module._parallel, "run_tasks", counted)
    np.testing.assert_array_equal(compiled.tracking_passes(x, v, binding, control, dt), one_v)
    threaded = compiled.rebind(x, binding, control)
    np.testing.assert_array_equal(threaded.triangle, one_b.triangle)
    np.testing.assert_array_equal(threaded.bary, one_b.bary)
    assert len(slabs) == 2 and min(slabs) >= 2  # both ran on several slabs
    assert np.any(one_b.triangle != binding.triangle)  # the rebinding moved bindings


def test_follow_copies_the_animated_nodes_as_apply_attachments_does_and_nothing_else():
    """The compiled attachments (``tracking.follow``) set exactly the kinematic nodes to the animated
    positions and velocities, the numbers of ``apply_attachments`` on the gathered targets."""
    rng = np.random.default_rng(7)
    N = 500
    x, v, xa, va = (rng.standard_normal((3, N)) for _ in range(4))
    nodes = np.sort(rng.choice(N, 120, replace=False))
    x1, v1 = x.copy(), v.copy()
    tracking.follow(x1, v1, nodes, xa, va)
    x2, v2 = x.copy(), v.copy()
    tracking.apply_attachments(x2, v2, nodes, xa[:, nodes], va[:, nodes])
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(v1, v2)
    free = np.setdiff1d(np.arange(N), nodes)
    np.testing.assert_array_equal(x1[:, free], x[:, free])  # the others untouched
    np.testing.assert_array_equal(x1[:, nodes], xa[:, nodes])
    with pytest.raises(ValueError, match="follow"):
        tracking.follow(x1, v1, nodes, xa[:, :-1], va)
