"""Open targets (skinsim.binding.boundary): a binding that reaches a boundary edge stays on it."""

import numpy as np

from skinsim.binding import (
    OpenBoundary,
    bind_global,
    boundary_edges,
    clamp_normals,
    on_boundary,
    phong_normals,
    rebind_local,
    vertex_normals,
)
from skinsim.mesh import sphere_surface, triangle_strip
from skinsim.tracking import normal_pass


def test_open_edges_of_a_strip_are_its_perimeter_and_a_sphere_has_none():
    strip = triangle_strip(length=0.4, width=0.2, nx=4, ny=2)
    assert boundary_edges(strip.triangles).sum() == 2 * (4 + 2)
    sphere = sphere_surface(1.0, 1)
    assert not boundary_edges(sphere.triangles).any()


def _track(target, x, velocity, clamp, steps=200, dt=1e-3, k_n=1e7, c_n=6e3):
    """A skin vertex pushed with ``velocity`` and tracked by the normal pass; returns its positions."""
    P, T = target.points, target.triangles
    vn = vertex_normals(P, T)
    edges = boundary_edges(T)
    m = np.ones(x.shape[1])
    out = []
    for _ in range(steps):
        b = bind_global(x, P, T)
        p = b.points(P, T)
        n = phong_normals(P, T, b, vertex_normals=vn)
        if clamp:
            n = clamp_normals(x, p, n, on_boundary(b, edges))
        v = normal_pass(x, velocity.copy(), m, p, np.zeros_like(p), n, k_n * m, c_n * m, dt)
        x = x + dt * v
        out.append(x)
    return out


def _beyond(strip, x):
    """How far (m) past the strip's rectangle [0, 0.4] × [0, 0.2] in its plane the points are."""
    return np.maximum.reduce([-x[0], x[0] - 0.4, -x[1], x[1] - 0.2, np.zeros(x.shape[1])])


def test_a_vertex_pushed_past_the_boundary_stays_on_the_edge():
    strip = triangle_strip(length=0.4, width=0.2, nx=8, ny=4)
    edge = 0.05
    x = np.array([[0.39, 0.1, 0.0], [0.2, 0.195, 0.001], [0.2, 0.1, 0.0]]).T  # two near the rim, one inside
    push = np.array([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.05, 0.0, 0.0]]).T  # m/s outward (inside: along x)
    clamped = _track(strip, x, push, clamp=True)
    free = _track(strip, x, push, clamp=False)
    worst = max(_beyond(strip, xs)[:2].max() for xs in clamped)
    assert worst <= 0.01 * edge, f"{worst:.3g} m past the boundary"
    assert _beyond(strip, free[-1])[:2].min() > 0.1 * edge  # without the clamp they leave the edge
    # inside the target the clamp changes nothing: the inner vertex moves the same
    np.testing.assert_allclose(clamped[-1][:, 2], free[-1][:, 2], atol=1e-15)


def test_clamp_normals_keep_the_normal_inside_and_take_the_offset_on_an_edge():
    strip = triangle_strip(length=0.4, width=0.2, nx=4, ny=2)
    q = np.array([[0.45, 0.1, 0.0], [0.2, 0.1, 0.02]]).T  # past the end; above the middle
    b = bind_global(q, strip.points, strip.triangles)
    flags = on_boundary(b, boundary_edges(strip.triangles))
    np.testing.assert_array_equal(flags, [True, False])
    n = phong_normals(strip.points, strip.triangles, b)
    u = clamp_normals(q, b.points(strip.points, strip.triangles), n, flags)
    np.testing.assert_allclose(u[:, 0], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(u[:, 1], n[:, 1])


# ------------------------------------------------------------------ the skin model on an open cylinder

RADIUS, LENGTH, BLEND, BEND_TIME = 0.04, 0.4, 0.12, 0.5  # m, m, m, s
EDGE = 2 * np.pi * RADIUS / 12  # the target's rim edge, m (12 around)


def _bending_cylinder(points):
    """An open cylinder along x whose half x > 0 bends 90° about the z axis through the origin (smooth
    LBS weights over ``BLEND``), easing in over ``BEND_TIME``, then held."""
    from skinsim.animation import Procedural, smooth_weights_along_axis

    w = smooth_weights_along_axis(points, [0.0], 0, blend_width=BLEND)[1]

    def angle(t):
        s = min(max(t / BEND_TIME, 0.0), 1.0)
        return 0.5 * np.pi * (3 * s * s - 2 * s**3), (0.5 * np.pi * 6 * s * (1 - s) / BEND_TIME if t < BEND_TIME else 0)

    def rot(a, d=0):
        c, s = np.cos(a + d * np.pi / 2), np.sin(a + d * np.pi / 2)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0 - d]])

    return Procedural(
        lambda t: (1 - w) * points + w * (rot(angle(t)[0]) @ points),
        rest_positions=points,
        velocity=lambda t: w * (angle(t)[1] * rot(angle(t)[0], 1) @ points),
    )


def _beyond_the_rim(P, triangles, x):
    """How far (m) each point ``x`` (3, n) lies past the target's boundary polyline (``P``, ``triangles``):
    from the closest point of the nearest open edge, along that edge's outward in-plane normal (0 inside)."""
    open_edges = boundary_edges(triangles)
    nearest, beyond = np.full(x.shape[1], np.inf), np.zeros(x.shape[1])
    for k in range(3):
        t = np.flatnonzero(open_edges[k])
        if not t.size:
            continue
        A, B, C = (P[:, triangles[(k + i) % 3, t]] for i in (1, 2, 0))
        d = B - A
        e = (A - C) - (np.sum((A - C) * d, axis=0) / np.sum(d * d, axis=0)) * d
        e /= np.linalg.norm(e, axis=0)
        s = np.clip(np.einsum("inm,im->nm", x[:, :, None] - A[:, None], d) / np.sum(d * d, axis=0), 0.0, 1.0)
        off = x[:, :, None] - (A[:, None] + s[None] * d[:, None])  # (3, n points, m edges)
        dist = np.linalg.norm(off, axis=0)
        j = np.argmin(dist, axis=1)
        rows = np.arange(x.shape[1])
        closer = dist[rows, j] < nearest
        nearest[closer] = dist[rows, j][closer]
        beyond[closer] = np.maximum(np.einsum("in,in->n", off[:, rows, j], e[:, j]), 0.0)[closer]
    return beyond


def _bend_run(clamped: bool, integrator: str = "hybrid", frames: int = 24):
    """The skin (the target's own mesh) on the bending open cylinder; k_t = 1000/s² drags it along and
    its inertia carries the swinging rim past the target's edge. Returns the worst distance past the
    rim polyline and the worst report numbers over the frames."""
    from skinsim.materials import MembraneBiphasic
    from skinsim.mesh import cylinder_surface
    from skinsim.model import SkinModel
    from skinsim.simulate import Scene, simulate

    target = cylinder_surface(RADIUS, LENGTH, n_around=12, n_along=16, axis="x")
    model = SkinModel(
        points=target.points,
        triangles=target.triangles,
        materials=MembraneBiphasic(youngs_modulus=2e3, poisson_ratio=0.3, thickness=1e-3),
        target_triangles=target.triangles,
        target_rest=target.points,
        normal_stiffness=1e6,
        normal_damping=2e3,
        tangential_stiffness=1e3,
        tangential_damping=5.0,
        tau=1.0,
    )
    assert model.open_boundary.is_open
    if not clamped:  # the behaviour before the clamp: a boundary with no open edge
        model.open_boundary = OpenBoundary.of(target.triangles[:, :0], 0)
    scene = Scene(name="bend", frames=frames, skin=model, skin_target=_bending_cylinder(target.points))
    scene.integrator = integrator
    worst = dict(beyond=0.0, target_distance=0.0, normal_offset=0.0, max_stretch=0.0)
    for frame in simulate(scene):
        s = frame.stats["skin"]
        beyond = _beyond_the_rim(scene.skin_target.positions(frame.t), target.triangles, frame.skin.x)
        worst["beyond"] = max(worst["beyond"], float(beyond.max()))
        worst["target_distance"] = max(worst["target_distance"], s["target_distance_max"])
        worst["normal_offset"] = max(worst["normal_offset"], s["normal_offset_max"])
        worst["max_stretch"] = max(worst["max_stretch"], s["max_stretch"])
    return worst


def test_the_skin_does_not_slide_past_an_open_cylinders_rim_as_it_bends_90_degrees():
    """Measured: without the clamp the rim ends 4.4 mm (21% of an edge) past the target's edge, which the
    report's ``target_distance_max`` sees and ``normal_offset_max`` (0.8 mm) does not; with it 1e-14 m."""
    clamped, free = _bend_run(True), _bend_run(False)
    assert clamped["beyond"] <= 0.01 * EDGE, clamped
    assert free["beyond"] >= 0.1 * EDGE, free  # the test fails without the clamp
    assert free["target_distance"] >= free["beyond"] - 1e-12 and free["normal_offset"] < 0.5 * free["beyond"], free
    # the whole distance to the target: what is left with the clamp is the normal tracking's lag
    assert clamped["target_distance"] < 0.3 * free["target_distance"], (clamped, free)


def test_the_implicit_integrator_keeps_the_rim_on_the_edge_too():
    clamped = _bend_run(True, integrator="implicit", frames=12)
    free = _bend_run(False, integrator="implicit", frames=12)
    assert clamped["beyond"] <= 0.01 * EDGE, clamped
    assert free["beyond"] >= 10 * clamped["beyond"], free


# ------------------------------------------------------------------ OpenBoundary: the outward part only


def _strip_binding(q):
    strip = triangle_strip(length=0.4, width=0.2, nx=4, ny=2)
    return strip, bind_global(q, strip.points, strip.triangles), OpenBoundary.of(strip.triangles, strip.n_points)


def test_the_clamp_removes_only_the_outward_part_of_a_step_past_an_edge():
    """On the strip's edge x = 0.4: an outward step ends on the edge's line, a step along the edge, inward
    or along the normal is kept bit for bit, and a vertex inside the strip is untouched."""
    q = np.array([[0.4, 0.07, 0.0], [0.4, 0.12, 0.0], [0.4, 0.13, 0.0], [0.2, 0.1, 0.0]]).T
    strip, binding, boundary = _strip_binding(q)
    v = np.array([[0.3, 0.2, -0.1], [0.0, 0.5, 0.0], [-0.2, 0.1, 0.3], [5.0, 0.0, 0.0]]).T  # m/s
    dt = 1e-3
    out = boundary.clamp_velocities(q, v, binding, strip.points, dt)
    np.testing.assert_allclose((q + dt * out)[0, 0], 0.4, atol=1e-15)  # on the line x = 0.4
    np.testing.assert_array_equal(out[1:, 0], v[1:, 0])  # its slide along the edge and normal kept
    np.testing.assert_array_equal(out[:, 1:], v[:, 1:])  # along, inward: free; inside: untouched


def test_a_closed_target_is_untouched_bit_for_bit():
    sphere = sphere_surface(1.0, 1)
    boundary = OpenBoundary.of(sphere.triangles, sphere.n_points)
    assert not boundary.is_open
    q = 1.01 * sphere.points[:, :5]
    binding = bind_global(q, sphere.points, sphere.triangles)
    v = np.ones_like(q)

    def potential(y):
        return 0.0, np.zeros_like(y), np.zeros((3, 3, y.shape[1]))

    assert boundary.clamp_velocities(q, v, binding, sphere.points, 1e-3) is v
    assert boundary.clamp_potential(potential, binding, sphere.points, 1.0) is potential
    assert boundary.onto_open_triangles(binding) is binding


def test_a_closed_target_skins_constraint_pass_is_the_tracking_passes_bit_for_bit():
    """A skin on a closed (rotating) sphere: the constraint pass is the tracking passes (the model before
    the clamp), bit for bit, and its rebinding the local rebinding's."""
    from skinsim.materials import MembraneBiphasic
    from skinsim.model import SkinModel
    from skinsim.state import Control

    target, skin = sphere_surface(1.0, 1), sphere_surface(1.0, 2)
    model = SkinModel(
        points=skin.points,
        triangles=skin.triangles,
        materials=MembraneBiphasic(youngs_modulus=2e4, poisson_ratio=0.3, thickness=1e-3),
        target_triangles=target.triangles,
        target_rest=target.points,
    )
    state = model.initial_state(target.points)
    c, s = np.cos(0.01), np.sin(0.01)
    P = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ target.points
    V = (P - target.points) / 1e-3
    control = Control(t=1e-3, x_anim=P, v_anim=V, target_points=P, target_velocities=V)
    v = np.random.default_rng(0).normal(size=state.x.shape)
    expected = model.tracking_passes(state.x, v, state.binding, control, 1e-3)
    np.testing.assert_array_equal(model.constraint_pass(state.x, v, state, control, 1e-3), expected)
    x = state.x + 1e-3 * expected
    keep = model.rebind_tolerance * model.target_size
    rebound = rebind_local(x, P, target.triangles, state.binding, model.neighborhoods, keep_within=keep)
    rebound_model = model.rebind(x, state.binding, control)
    np.testing.assert_array_equal(rebound_model.triangle, rebound.triangle)
    np.testing.assert_array_equal(rebound_model.bary, rebound.bary)


def test_a_binding_at_a_rim_vertex_moves_to_a_triangle_with_an_open_edge_through_it():
    from skinsim.binding import Binding
    from skinsim.mesh import cylinder_surface

    cyl = cylinder_surface(1.0, 1.0, n_around=8, n_along=2)
    boundary = OpenBoundary.of(cyl.triangles, cyl.n_points)
    # the first quad's second triangle (a, c, d): rim vertex 0 at its corner 0, no open edge through it
    t = int(np.flatnonzero((cyl.triangles[0] == 0) & ~boundary.open_edges.any(axis=0))[0])
    binding = Binding(np.array([t, t]), np.array([[1.0, 0.2], [0.0, 0.4], [0.0, 0.4]]))
    assert not on_boundary(binding, boundary.open_edges)[0]
    moved = boundary.onto_open_triangles(binding)
    np.testing.assert_allclose(moved.points(cyl.points, cyl.triangles), binding.points(cyl.points, cyl.triangles))
    assert on_boundary(moved, boundary.open_edges)[0] and moved.triangle[1] == t  # the inner point stays


def test_the_clamp_penalty_gradient_and_hessian_match_finite_differences():
    q = np.array([[0.41, 0.07, 0.01], [0.39, 0.12, 0.0], [0.2, 0.1, 0.0]]).T  # past, inside, middle
    strip, binding, boundary = _strip_binding(q)
    k = np.array([3.0, 2.0, 5.0])

    def zero(y):
        return 0.0, np.zeros_like(y), np.zeros((3, 3, y.shape[1]))

    potential = boundary.clamp_potential(zero, binding, strip.points, k)
    value, grad, blocks = potential(q)
    np.testing.assert_allclose(value, 0.5 * 3.0 * 0.01**2, rtol=1e-12)
    h = 1e-7
    for i in range(3):
        for a in range(3):
            dq = np.zeros_like(q)
            dq[i, a] = h
            vp, gp, _ = potential(q + dq)
            vm, gm, _ = potential(q - dq)
            np.testing.assert_allclose((vp - vm) / (2 * h), grad[i, a], atol=1e-9)
            np.testing.assert_allclose((gp[:, a] - gm[:, a]) / (2 * h), blocks[:, i, a], atol=1e-6)
    assert np.abs(grad[:, 1:]).max() == 0.0  # inside: no force


def _onto_open_triangles_by_argmax(boundary, binding, tol=1e-9):
    """The rule of OpenBoundary.onto_open_triangles over every point at once (the original formula)."""
    from skinsim.binding import Binding

    t = np.maximum(binding.triangle, 0)
    corner = np.argmax(binding.bary, axis=0)
    vertex = boundary.triangles[corner, t]
    at_vertex = (np.take_along_axis(binding.bary, corner[None], axis=0)[0] >= 1.0 - tol) & (binding.triangle >= 0)
    through = boundary.open_edges[(corner + 1) % 3, t] | boundary.open_edges[(corner + 2) % 3, t]
    move = np.flatnonzero(at_vertex & ~through & (boundary.vertex_triangle[vertex] >= 0))
    tri, bary = binding.triangle.copy(), binding.bary.copy()
    tri[move] = boundary.vertex_triangle[vertex[move]]
    bary[:, move] = 0.0
    bary[boundary.vertex_corner[vertex[move]], move] = 1.0
    return Binding(tri, bary)


def test_onto_open_triangles_and_the_clamp_equal_their_all_points_formulas():
    """The rim rebinding searched among the points at a vertex only, and the clamp's bound open edges
    found by one gather, give the all-points formulas' bindings and velocities bit for bit (points at rim
    vertices, at inner vertices, on rim edges, inside; one unbound)."""
    from skinsim.binding import Binding
    from skinsim.mesh import cylinder_surface

    cyl = cylinder_surface(1.0, 1.0, n_around=8, n_along=3)
    boundary = OpenBoundary.of(cyl.triangles, cyl.n_points)
    rng = np.random.default_rng(3)
    n, T = 400, cyl.triangles.shape[1]
    tri = rng.integers(0, T, n)
    bary = rng.dirichlet(np.ones(3), n).T
    kind = np.arange(n) % 4
    corner = rng.integers(0, 3, n)
    bary[:, kind == 0] = 0.0
    bary[corner[kind == 0], np.flatnonzero(kind == 0)] = 1.0  # at a vertex
    bary[corner[kind == 1], np.flatnonzero(kind == 1)] = 0.0  # on an edge
    bary[:, kind == 1] /= bary[:, kind == 1].sum(axis=0)
    tri[5], bary[:, 5] = -1, np.nan  # unbound
    binding = Binding(tri, bary)
    expected = _onto_open_triangles_by_argmax(boundary, binding)
    moved = boundary.onto_open_triangles(binding)
    assert np.any(moved.triangle != binding.triangle)  # some rim-vertex bindings move
    np.testing.assert_array_equal(moved.triangle, expected.triangle)
    np.testing.assert_array_equal(moved.bary, expected.bary)

    # the clamp: per open edge k of the bound triangle, the outward part of the step removed
    bound = Binding(np.where(tri < 0, 0, tri), np.where(np.isnan(bary), 1.0 / 3.0, bary))
    x = bound.points(cyl.points, cyl.triangles)
    v = rng.normal(size=x.shape)
    dt = 0.1
    reference = np.array(v)
    rebound = _onto_open_triangles_by_argmax(boundary, bound)
    t = rebound.triangle
    for k in range(3):
        idx = np.flatnonzero(boundary.open_edges[k, t])
        A, B, C = (cyl.points[:, cyl.triangles[(k + i) % 3, t[idx]]] for i in (1, 2, 0))
        d, w = B - A, A - C
        e = w - (np.einsum("in,in->n", w, d) / np.einsum("in,in->n", d, d)) * d
        e = e / np.linalg.norm(e, axis=0)
        s = np.einsum("in,in->n", e, x[:, idx] + dt * reference[:, idx] - A)
        out = s > 0
        reference[:, idx[out]] -= (s[out] / dt) * e[:, out]
    clamped = boundary.clamp_velocities(x, v, bound, cyl.points, dt)
    assert np.any(clamped != v)
    np.testing.assert_array_equal(clamped, reference)
    # the numpy formulas (without numba) and the compiled clamp are the same bits
    np.testing.assert_array_equal(boundary._clamp_velocities_numpy(x, v, bound, cyl.points, dt), reference)
