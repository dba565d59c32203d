"""Open targets (skinsim.binding.boundary): a binding that reaches a boundary edge stays on it."""

import numpy as np

from skinsim.binding import bind_global, boundary_edges, clamp_normals, on_boundary, phong_normals, vertex_normals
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
