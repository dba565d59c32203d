"""Binding: exact closest points, certified global binding, local rebinding that respects folds, normals."""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import minimize

from skinsim.binding import (
    Binding,
    BindingError,
    bind_global,
    closest_point_on_triangles,
    phong_normals,
    rebind_local,
    vertex_normals,
)

# ---------------------------------------------------------------------------------------------- helpers


def k_ring(triangles, k, n_points):
    """CSR of the triangles within k vertex-rings of each triangle, itself included (test-local copy)."""
    T = triangles.shape[1]
    A = sp.csr_matrix((np.ones(3 * T), (np.repeat(np.arange(T), 3), triangles.T.ravel())), shape=(T, n_points))
    B = (A @ A.T).astype(bool).astype(np.int32)
    R = B
    for _ in range(k - 1):
        R = (R @ B).astype(bool).astype(np.int32)
    R = R.tocsr()
    R.sort_indices()
    return R.indptr, R.indices


def grid_surface(nx, ny, height=lambda x, y: 0.0 * x, jitter=0.0, seed=0):
    """A height-field triangle surface over [0, 1]^2: points (3, N), triangles (3, T)."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 1, nx + 1), np.linspace(0, 1, ny + 1), indexing="ij")
    x, y = x.ravel(), y.ravel()
    inner = (x > 0) & (x < 1) & (y > 0) & (y < 1)
    x = x + inner * jitter * rng.uniform(-1, 1, x.size) / nx
    y = y + inner * jitter * rng.uniform(-1, 1, y.size) / ny
    pts = np.stack([x, y, height(x, y)])
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return pts, np.hstack([np.stack([a, b, c]), np.stack([a, c, d])])


def brute_force_closest(q, pts, tris):
    """Closest point over all triangles by testing every (point, triangle) pair."""
    n, T = q.shape[1], tris.shape[1]
    rows, cand = np.repeat(np.arange(n), T), np.tile(np.arange(T), n)
    cp, _, d2 = closest_point_on_triangles(
        q[:, rows], pts[:, tris[0, cand]], pts[:, tris[1, cand]], pts[:, tris[2, cand]]
    )
    j = np.argmin(d2.reshape(n, T), axis=1)
    return d2.reshape(n, T)[np.arange(n), j], cp.reshape(3, n, T)[:, np.arange(n), j]


def dense_minimum(q, a, b, c, m=120):
    """min over the triangle of |q - x|^2: a barycentric grid, then SLSQP polished from its best node."""
    i, j = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
    keep = i + j <= m
    v, w = i[keep] / m, j[keep] / m
    pts = a[:, None] + v * (b - a)[:, None] + w * (c - a)[:, None]
    d2 = np.sum((pts - q[:, None]) ** 2, axis=0)
    k = np.argmin(d2)

    def f(z):
        r = a + z[0] * (b - a) + z[1] * (c - a) - q
        return r @ r

    res = minimize(
        f,
        [v[k], w[k]],
        method="SLSQP",
        bounds=[(0, 1), (0, 1)],
        constraints=[{"type": "ineq", "fun": lambda z: 1 - z[0] - z[1]}],
        options={"ftol": 1e-16, "maxiter": 200},
    )
    return min(d2[k], res.fun) if res.x.sum() <= 1 + 1e-12 and np.all(res.x >= -1e-12) else d2[k]


def random_triangles(rng, count):
    """Triangles of every kind: regular, needles, slivers, collinear, zero-length edge, a single point."""
    a, b, c = rng.normal(size=(3, 3, count))
    kinds = np.arange(count) % 6
    eps = rng.normal(size=(3, count))
    c = np.where(kinds == 1, a + 1e-7 * eps, c)  # needle: a and c almost coincide
    c = np.where(kinds == 2, 0.5 * (a + b) + 1e-9 * eps, c)  # sliver: c almost on ab
    c = np.where(kinds == 3, a + 0.3 * (b - a), c)  # exactly collinear
    b = np.where(kinds == 4, a, b)  # zero-length edge
    b = np.where(kinds == 5, a, b)  # a single point
    c = np.where(kinds == 5, a, c)
    return a, b, c


# ------------------------------------------------------------------------------------- closest point


def test_closest_point_equals_dense_minimisation_including_degenerate_triangles():
    rng = np.random.default_rng(0)
    count = 120
    a, b, c = random_triangles(rng, count)
    q = rng.normal(size=(3, count)) * rng.choice([0.1, 1.0, 5.0], size=count)
    cp, bary, d2 = closest_point_on_triangles(q, a, b, c)
    assert np.all(np.isfinite(cp)) and np.all(np.isfinite(d2))
    # the answer is a point of the triangle ...
    assert np.all(bary >= -1e-12) and np.allclose(bary.sum(axis=0), 1.0)
    np.testing.assert_allclose(cp, bary[0] * a + bary[1] * b + bary[2] * c, atol=1e-12)
    np.testing.assert_allclose(d2, np.sum((q - cp) ** 2, axis=0), rtol=1e-12, atol=1e-14)
    # ... and no point of the triangle is closer
    reference = np.array([dense_minimum(q[:, i], a[:, i], b[:, i], c[:, i]) for i in range(count)])
    scale = 1.0 + reference
    assert np.all(d2 <= reference + 1e-12 * scale)
    np.testing.assert_allclose(d2, reference, atol=1e-9 * scale.max())


def test_closest_point_in_each_voronoi_region():
    a, b, c = np.array([0.0, 0, 0]), np.array([1.0, 0, 0]), np.array([0.0, 1, 0])
    cases = {  # query -> expected closest point
        (0.2, 0.2, 0.7): (0.2, 0.2, 0.0),  # face
        (-1.0, -1.0, 0.3): (0.0, 0.0, 0.0),  # vertex a
        (2.0, -0.5, -0.1): (1.0, 0.0, 0.0),  # vertex b
        (-0.3, 3.0, 0.0): (0.0, 1.0, 0.0),  # vertex c
        (0.5, -2.0, 1.0): (0.5, 0.0, 0.0),  # edge ab
        (-2.0, 0.5, 1.0): (0.0, 0.5, 0.0),  # edge ac
        (1.0, 1.0, 0.0): (0.5, 0.5, 0.0),  # edge bc
    }
    q = np.array(list(cases)).T
    n = q.shape[1]
    cp, _, _ = closest_point_on_triangles(q, *(np.repeat(p[:, None], n, axis=1) for p in (a, b, c)))
    np.testing.assert_allclose(cp, np.array(list(cases.values())).T, atol=1e-15)


# ------------------------------------------------------------------------------------- global binding


def test_bind_global_equals_brute_force_over_all_triangles():
    rng = np.random.default_rng(1)
    pts, tris = grid_surface(14, 11, lambda x, y: 0.2 * np.sin(5 * x) * np.cos(4 * y), jitter=0.4)
    # near the surface, far above it, outside its border
    q = np.hstack(
        [
            np.vstack([rng.random((2, 300)), 0.2 * rng.normal(size=300)]),
            np.vstack([rng.random((2, 30)), 3.0 + rng.random(30)]),
            rng.uniform(-1, 2, (3, 30)),
        ]
    )
    binding = bind_global(q, pts, tris, candidates=2)
    d2_ref, cp_ref = brute_force_closest(q, pts, tris)
    cp = binding.points(pts, tris)
    np.testing.assert_allclose(np.sum((q - cp) ** 2, axis=0), d2_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(cp, cp_ref, atol=1e-9)  # the closest point is unique here


def test_bind_global_is_exact_with_a_few_huge_triangles():
    # A fine patch plus two huge triangles: the centroid bound must widen the search, not miss them.
    rng = np.random.default_rng(2)
    pts, tris = grid_surface(8, 8)
    big = np.array([[-10.0, -10, 1], [10, -10, 1], [0, 10, 1], [5.0, 5, -0.5], [6, 5, -0.5], [5, 6, -0.5]]).T
    pts = np.hstack([pts, big])
    N = pts.shape[1]
    tris = np.hstack([tris, np.array([[N - 6, N - 5, N - 4], [N - 3, N - 2, N - 1]]).T])
    q = rng.uniform(-3, 6, (3, 200))
    d2_ref, _ = brute_force_closest(q, pts, tris)
    cp = bind_global(q, pts, tris).points(pts, tris)
    np.testing.assert_allclose(np.sum((q - cp) ** 2, axis=0), d2_ref, rtol=1e-12, atol=1e-15)


def test_bind_global_reports_vertices_beyond_max_distance():
    pts, tris = grid_surface(4, 4)
    q = np.array([[0.5, 0.5, 0.01], [0.5, 0.5, 2.0], [0.2, 0.3, -0.05], [9.0, 0.0, 0.0]]).T
    with pytest.raises(BindingError) as info:
        bind_global(q, pts, tris, max_distance=0.1)
    assert info.value.vertices.tolist() == [1, 3]
    assert "1, 3" in str(info.value)
    binding, missing = bind_global(q, pts, tris, max_distance=0.1, on_missing="return")
    assert missing.tolist() == [1, 3]
    assert binding.triangle[1] == -1 and binding.triangle[3] == -1
    assert np.all(np.isnan(binding.bary[:, [1, 3]]))
    assert np.all(binding.triangle[[0, 2]] >= 0)


def test_home_point_is_the_rest_binding_carried_with_the_target():
    rng = np.random.default_rng(3)
    pts, tris = grid_surface(6, 6, lambda x, y: 0.1 * x * y)
    skin_rest = np.vstack([rng.random((2, 40)), 0.1 * rng.random(40)])
    home = bind_global(skin_rest, pts, tris)
    # a rigid motion of the target carries the home points rigidly
    angle = 0.7
    Rz = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    moved = Rz @ pts + np.array([[1.0], [2.0], [3.0]])
    np.testing.assert_allclose(
        home.points(moved, tris), Rz @ home.points(pts, tris) + np.array([[1.0], [2.0], [3.0]]), atol=1e-14
    )
    # and a uniform target velocity is the home point's velocity
    vel = np.repeat(np.array([[0.3], [-1.0], [2.0]]), pts.shape[1], axis=1)
    np.testing.assert_allclose(home.velocities(vel, tris), vel[:, :40], atol=1e-15)


# ------------------------------------------------------------------------------------- local rebinding


def test_rebind_local_is_exact_over_the_ring():
    rng = np.random.default_rng(4)
    pts, tris = grid_surface(10, 10, lambda x, y: 0.3 * np.sin(4 * x + 2 * y), jitter=0.3)
    rings = k_ring(tris, 2, pts.shape[1])
    q = np.vstack([rng.random((2, 200)), 0.1 * rng.normal(size=200)])
    binding = bind_global(q, pts, tris)
    q_new = q + 0.15 * rng.normal(size=q.shape)
    new = rebind_local(q_new, pts, tris, binding, rings)
    d2 = np.sum((q_new - new.points(pts, tris)) ** 2, axis=0)
    indptr, indices = rings
    for i in range(q.shape[1]):
        ring = indices[indptr[binding.triangle[i]] : indptr[binding.triangle[i] + 1]]
        assert new.triangle[i] in ring
        d2_ring, _ = brute_force_closest(q_new[:, i : i + 1], pts, tris[:, ring])
        assert d2[i] == pytest.approx(d2_ring[0], rel=1e-12, abs=1e-15)


def test_rebind_local_agrees_with_global_for_small_motions_on_a_smooth_surface():
    rng = np.random.default_rng(5)
    pts, tris = grid_surface(20, 20, lambda x, y: 0.1 * np.sin(3 * x) * np.cos(2 * y))
    rings = k_ring(tris, 2, pts.shape[1])
    q = np.vstack([rng.uniform(0.1, 0.9, (2, 300)), 0.1 + 0.01 * rng.normal(size=300)])
    binding = bind_global(q, pts, tris)
    q_new = q + 0.01 * rng.normal(size=q.shape)
    local = rebind_local(q_new, pts, tris, binding, rings)
    np.testing.assert_allclose(local.points(pts, tris), bind_global(q_new, pts, tris).points(pts, tris), atol=1e-12)


def test_rebind_local_keeps_the_binding_on_a_tie():
    pts, tris = grid_surface(4, 4)
    rings = k_ring(tris, 1, pts.shape[1])
    vertex = 12  # an interior vertex shared by six triangles
    q = pts[:, [vertex]] + np.array([[0.0], [0.0], [0.3]])
    incident = np.flatnonzero(np.any(tris == vertex, axis=0))
    for t in incident:
        corner = int(np.flatnonzero(tris[:, t] == vertex)[0])
        bary = np.zeros((3, 1))
        bary[corner] = 1.0
        new = rebind_local(q, pts, tris, Binding([t], bary), rings)
        assert new.triangle[0] == t


def u_fold(length=1.0, width=0.4, gap=0.02, h=0.04):
    """A thin U: a lower sheet z = 0 and an upper sheet z = gap over x in [0, length], joined by a
    half-cylinder bend at x = 0. One connected strip, parametrized by arc length s and y."""
    r = gap / 2
    arc = np.pi * r
    total = 2 * length + arc
    ns = int(np.ceil(total / h))
    s = np.linspace(0, total, ns + 1)
    # keep nodes at the two ends of the bend so the sheets are exactly flat
    s = np.unique(np.concatenate([s, np.linspace(length, length + arc, 5)]))
    y = np.linspace(0, width, int(np.ceil(width / h)) + 1)
    S, Y = np.meshgrid(s, y, indexing="ij")
    S, Y = S.ravel(), Y.ravel()
    lower, bend = S <= length, (S > length) & (S < length + arc)
    theta = (S - length) / r
    x = np.where(lower, length - S, np.where(bend, -r * np.sin(theta), S - length - arc))
    z = np.where(lower, 0.0, np.where(bend, r - r * np.cos(theta), gap))
    pts = np.stack([x, Y, z])
    idx = np.arange(S.size).reshape(s.size, y.size)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return pts, np.hstack([np.stack([a, b, c]), np.stack([a, c, d])])


def test_binding_does_not_cross_fold():
    gap = 0.02
    pts, tris = u_fold(gap=gap)
    rings = k_ring(tris, 2, pts.shape[1])
    q = np.array([[0.5], [0.2], [0.001]])
    binding = bind_global(q, pts, tris)
    assert binding.points(pts, tris)[2, 0] == pytest.approx(0.0, abs=1e-12)
    start_triangle = binding.triangle[0]
    # push the vertex up toward the upper sheet, drifting along the sheet, rebinding every step
    for _step in range(15):
        q = q + np.array([[0.01], [0.0], [0.001]])
        binding = rebind_local(q, pts, tris, binding, rings)
    assert q[2, 0] > 0.75 * gap  # now much closer to the upper sheet
    local_point = binding.points(pts, tris)
    assert local_point[2, 0] == pytest.approx(0.0, abs=1e-12)  # still on the lower sheet ...
    np.testing.assert_allclose(local_point[:2, 0], q[:2, 0], atol=1e-12)  # ... right below the vertex
    assert binding.triangle[0] != start_triangle  # the binding did slide along with the vertex
    global_point = bind_global(q, pts, tris).points(pts, tris)
    assert global_point[2, 0] == pytest.approx(gap, abs=1e-12)  # the global closest point jumps


# ------------------------------------------------------------------------------------------- normals


def test_phong_normals_are_unit():
    rng = np.random.default_rng(6)
    pts, tris = grid_surface(12, 12, lambda x, y: 0.3 * np.sin(5 * x) * np.cos(3 * y), jitter=0.4)
    q = np.vstack([rng.random((2, 500)), 0.3 * rng.normal(size=500)])
    nrm = phong_normals(pts, tris, bind_global(q, pts, tris))
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=0), 1.0, atol=1e-14)


def test_phong_normal_equals_face_normal_on_a_flat_patch():
    rng = np.random.default_rng(7)
    pts, tris = grid_surface(6, 6, jitter=0.4)
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(0.9) * K + (1 - np.cos(0.9)) * K @ K
    pts = R @ pts
    q = R @ np.vstack([rng.random((2, 100)), 0.2 * rng.normal(size=100)])
    nrm = phong_normals(pts, tris, bind_global(q, pts, tris))
    np.testing.assert_allclose(nrm, np.repeat((R @ [0.0, 0, 1])[:, None], 100, axis=1), atol=1e-13)


def test_phong_normals_vary_continuously_across_edges():
    pts, tris = grid_surface(10, 10, lambda x, y: 0.15 * np.sin(4 * x) * np.cos(3 * y))
    t = np.linspace(0.1, 0.9, 2001)

    flat = pts * np.array([[1.0], [1.0], [0.0]])

    def path_normals(stride):
        # a straight path in the parameter plane, bound on the flat copy: a continuous path on the mesh
        x, y = t[::stride], 0.3 + 0.4 * t[::stride]
        binding = bind_global(np.stack([x, y, 0 * x]), flat, tris)
        a, b, c = (pts[:, tris[i, binding.triangle]] for i in range(3))
        face = np.cross(b - a, c - a, axis=0)
        face /= np.linalg.norm(face, axis=0)
        jump = lambda nrm: np.max(np.linalg.norm(np.diff(nrm, axis=1), axis=0))  # noqa: E731
        return jump(phong_normals(pts, tris, binding)), jump(face)

    phong_coarse, face_coarse = path_normals(2)
    phong_fine, face_fine = path_normals(1)
    # Phong: the largest change between samples halves with the sample spacing (Lipschitz) ...
    assert 1.6 < phong_coarse / phong_fine < 2.4
    # ... while face normals jump by the same amount at every edge, however fine the sampling
    assert face_fine > 0.9 * face_coarse and face_fine > 20 * phong_fine


def test_vertex_normals_of_a_sphere_point_outward():
    # an octahedron refined three times and pushed to the unit sphere
    pts = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]).T
    tris = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]).T
    for _ in range(3):
        edges = np.sort(np.hstack([tris[[0, 1]], tris[[1, 2]], tris[[2, 0]]]), axis=0)
        uniq, inv = np.unique(edges, axis=1, return_inverse=True)
        mids = pts.shape[1] + inv.reshape(3, -1)
        pts = np.hstack([pts, 0.5 * (pts[:, uniq[0]] + pts[:, uniq[1]])])
        m01, m12, m20 = mids
        a, b, c = tris
        tris = np.hstack(
            [np.stack([a, m01, m20]), np.stack([m01, b, m12]), np.stack([m20, m12, c]), np.stack([m01, m12, m20])]
        )
        pts = pts / np.linalg.norm(pts, axis=0)
    nrm = vertex_normals(pts, tris)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=0), 1.0, atol=1e-14)
    assert np.min(np.sum(nrm * pts, axis=0)) > 0.998  # within ~3.5 degrees of the radius


# -------------------------------------------------------------------------------------- the two k-rings


def test_local_k_ring_helper_matches_mesh_k_ring_triangles():
    mesh = pytest.importorskip("skinsim.mesh")
    if not hasattr(mesh, "k_ring_triangles"):
        pytest.skip("skinsim.mesh.k_ring_triangles not available yet")
    pts, tris = grid_surface(7, 5, jitter=0.2)
    for k in (1, 2, 3):
        mine = k_ring(tris, k, pts.shape[1])
        theirs = mesh.k_ring_triangles(tris, k, pts.shape[1])
        np.testing.assert_array_equal(mine[0], theirs[0])
        np.testing.assert_array_equal(mine[1], theirs[1])


def test_compiled_rebind_frames_are_the_numpy_frames_bit_for_bit():
    """The per-triangle rows the compiled rebind packs in one pass (centroid, radius, corner, edges, Gram
    entries, degeneracy) are the numpy formulas' to the last bit, degenerate triangles included."""
    from skinsim.binding import bind as bind_module
    from skinsim.binding.closest import _dot, _triangle_frames

    if bind_module._pack_jit is None:
        pytest.skip("numba is not installed: no compiled rebind")
    a, b, c = random_triangles(np.random.default_rng(8), 60)
    pts = np.hstack([a, b, c])
    tris = np.arange(180).reshape(3, 60)
    packed = np.empty((60, bind_module._PACK_WIDTH))
    bind_module._pack_jit(pts, tris, packed)
    ab, ac, abab, abac, acac, degenerate = _triangle_frames(a, b, c)
    centroid = (a + b + c) / 3.0
    da, db, dc = (_dot(p - centroid, p - centroid) for p in (a, b, c))
    radius = np.sqrt(np.maximum(np.maximum(da, db), dc))
    expected = np.vstack([centroid, radius, a, ab, ac, abab, abac, acac, degenerate]).T
    assert degenerate.sum() >= 30  # the needles, slivers, segments and points are tested
    np.testing.assert_array_equal(packed, expected)


@pytest.mark.parametrize("lazy", [False, True])
def test_compiled_rebind_equals_the_numpy_rebind_bit_for_bit(lazy):
    """The compiled rebind_local (frames packed in the loop) returns the numpy path's bindings exactly,
    on a jittered surface with a few degenerate triangles, with and without lazy rebinding."""
    from skinsim.binding import bind as bind_module

    if bind_module._rebind_jit is None:
        pytest.skip("numba is not installed: no compiled rebind")
    rng = np.random.default_rng(9)
    pts, tris = grid_surface(12, 12, lambda x, y: 0.2 * np.sin(5 * x + y), jitter=0.3)
    pts[:, 30] = pts[:, 31]  # a zero-length edge: degenerate triangles around it
    rings = k_ring(tris, 2, pts.shape[1])
    q = np.vstack([rng.random((2, 400)), 0.05 * rng.normal(size=400)])
    binding = bind_global(q, pts, tris)
    q_new = q + 0.03 * rng.normal(size=q.shape)
    keep = np.full(tris.shape[1], 0.02) if lazy else None
    compiled = rebind_local(q_new, pts, tris, binding, rings, keep_within=keep)
    vectorized = rebind_local(q_new, pts, tris, binding, rings, keep_within=keep, backend="numpy")
    assert np.any(compiled.triangle != binding.triangle)  # the motion moves bindings
    np.testing.assert_array_equal(compiled.triangle, vectorized.triangle)
    np.testing.assert_array_equal(compiled.bary, vectorized.bary)


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_rebind_names_unbound_points_and_empty_neighbourhoods_on_both_paths(backend):
    """The compiled loop tests each point and hands a failure to the numpy checks: the same errors,
    naming the same ids, as the numpy path."""
    pts, tris = grid_surface(4, 4)
    rings = k_ring(tris, 1, pts.shape[1])
    q = np.vstack([np.random.default_rng(3).random((2, 20)), np.zeros(20)])
    binding = bind_global(q, pts, tris)
    unbound = binding.copy()
    unbound.triangle[[5, 17]] = -1
    with pytest.raises(BindingError, match="unbound vertices") as error:
        rebind_local(q, pts, tris, unbound, rings, backend=backend)
    np.testing.assert_array_equal(error.value.vertices, [5, 17])
    indptr, indices = rings
    t = int(binding.triangle[11])
    sizes = np.diff(indptr)
    sizes[t] = 0  # triangle t's neighbourhood emptied
    holed = (np.concatenate([[0], np.cumsum(sizes)]), np.delete(indices, np.arange(indptr[t], indptr[t + 1])))
    with pytest.raises(ValueError, match=rf"empty for triangles \[{t}\]"):
        rebind_local(q, pts, tris, binding, holed, backend=backend)


def test_compiled_rebind_over_ranges_equals_one_range_bit_for_bit():
    """``on_threads`` splits the points into ranges (here uneven, run one after the other): the same
    bindings as one range, lazy or not."""
    from skinsim.binding import bind as bind_module

    if bind_module._rebind_jit is None:
        pytest.skip("numba is not installed: no compiled rebind")
    rng = np.random.default_rng(4)
    pts, tris = grid_surface(10, 10, lambda x, y: 0.1 * np.sin(4 * x + 2 * y), jitter=0.2)
    rings = k_ring(tris, 2, pts.shape[1])
    q = np.vstack([rng.random((2, 300)), 0.05 * rng.normal(size=300)])
    binding = bind_global(q, pts, tris)
    q_new = q + 0.04 * rng.normal(size=q.shape)
    ranges = []

    def three_ranges(pass_over, n):
        bounds = [0, n // 5, n // 2, n]
        ranges.append(bounds)
        return [pass_over(lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)]

    for keep in (None, np.full(tris.shape[1], 0.02)):
        one = rebind_local(q_new, pts, tris, binding, rings, keep_within=keep)
        split = rebind_local(q_new, pts, tris, binding, rings, keep_within=keep, on_threads=three_ranges)
        assert np.any(one.triangle != binding.triangle)
        np.testing.assert_array_equal(split.triangle, one.triangle)
        np.testing.assert_array_equal(split.bary, one.bary)
    assert len(ranges) == 2  # the split was used
