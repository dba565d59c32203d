"""Meshes: validation errors name the file and ids, files round-trip, generators and surfaces are
well formed, adjacency matches brute force, saves are atomic."""

import contextlib
import logging
import os
import pickle
import time
from pathlib import Path

import meshio
import numpy as np
import pytest

from skinsim import mesh as sm
from skinsim.mesh import (
    MeshError,
    Surface,
    ball_tets,
    boundary_surface,
    box_tets,
    capsule_tets,
    cylinder_surface,
    edge_triangles,
    edges,
    k_ring_triangles,
    load_surface,
    load_tet_mesh,
    orient_tets,
    save_surface,
    save_tet_mesh,
    sphere_surface,
    tet_volumes,
    triangle_neighbors,
    triangle_strip,
    validate_surface,
    validate_tets,
    vertex_triangles,
    weld_vertices,
)


def unit_tet():
    p = np.array([[0.0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    return p, np.array([[0], [1], [2], [3]])


def two_triangles():
    """A unit square split into two counter-clockwise triangles (normal +z)."""
    p = np.array([[0.0, 1, 1, 0], [0, 0, 1, 1], [0, 0, 0, 0]])
    return p, np.array([[0, 0], [1, 2], [2, 3]])


def write_tets(path, points, tets):
    meshio.Mesh(np.asarray(points).T, [("tetra", np.asarray(tets).T)]).write(path)
    return str(path)


def write_triangles(path, points, triangles):
    meshio.Mesh(np.asarray(points).T, [("triangle", np.asarray(triangles).T)]).write(path)
    return str(path)


@contextlib.contextmanager
def raises_naming(*fragments):
    """A MeshError whose message contains every fragment (the file, the ids)."""
    with pytest.raises(MeshError) as info:
        yield info
    for fragment in fragments:
        assert str(fragment) in str(info.value), f"{fragment!r} not in {str(info.value)!r}"


# ------------------------------------------------------------------------------------------
# tet validation


def test_nan_vertex_is_named_with_the_file(tmp_path):
    m = box_tets(divisions=2)
    p = m.p.copy()
    p[1, 5] = np.nan
    path = write_tets(tmp_path / "nan.vtu", p, m.t)
    with raises_naming("nan.vtu", "NaN", "vertex ids [5]") as info:
        load_tet_mesh(path)
    assert list(info.value.ids) == [5]


def test_infinite_vertex_is_named():
    p, t = unit_tet()
    p[0, 2] = np.inf
    with raises_naming("vertex ids [2]"):
        validate_tets(p, t)


@pytest.mark.parametrize("bad", [4, -1])
def test_out_of_range_index_names_element(tmp_path, bad):
    m = box_tets(divisions=2)
    t = m.t.astype(np.int64)
    t[2, 7] = m.p.shape[1] + 3 if bad == 4 else -1
    with raises_naming("grid.vtk", "out of range", "element ids [7]"):
        validate_tets(m.p, t, source="grid.vtk")


def test_degenerate_tet_names_element(tmp_path):
    m = box_tets(divisions=2)
    p = np.hstack([m.p, [[0.2, 0.4, 0.6, 0.8], [0.2] * 4, [0.2] * 4]])  # four collinear points
    n = m.p.shape[1]
    t = np.hstack([m.t, [[n], [n + 1], [n + 2], [n + 3]]])
    path = write_tets(tmp_path / "flat.vtu", p, t)
    with raises_naming("flat.vtu", "degenerate", f"element ids [{m.t.shape[1]}]"):
        load_tet_mesh(path)


def test_degenerate_tolerance_is_relative_to_the_element():
    p, t = unit_tet()
    for scale in (1e-6, 1.0, 1e6):
        validate_tets(p * scale, t)  # a well-shaped tet passes at any size
    p[2, 3] = 1e-12  # flattened: height 1e-12 of its size
    with raises_naming("degenerate", "element ids [0]"):
        validate_tets(p, t)


def test_duplicate_tet_names_element():
    p, t = unit_tet()
    with raises_naming("duplicate tetrahedra", "element ids [1]"):
        validate_tets(p, np.hstack([t, t[[1, 0, 3, 2]]]))


def test_inverted_tets_are_reoriented_and_counted(tmp_path, caplog):
    m = box_tets(divisions=2)
    t = m.t.copy()
    flip = np.array([0, 3, 11, 40])
    t[0, flip], t[1, flip] = m.t[1, flip], m.t[0, flip]
    path = write_tets(tmp_path / "mixed.msh", m.p, t)
    with caplog.at_level(logging.INFO, logger="skinsim.mesh"):
        loaded = load_tet_mesh(path)
    assert np.all(tet_volumes(loaded.p, loaded.t) > 0)
    assert "mixed.msh" in caplog.text and "reoriented 4 of 48" in caplog.text
    np.testing.assert_allclose(tet_volumes(loaded.p, loaded.t).sum(), 1.0, rtol=1e-12)


def test_inverted_tets_are_errors_when_not_fixed(tmp_path):
    m = box_tets(divisions=2)
    t = m.t.copy()
    t[[2, 3], 9] = t[[3, 2], 9]
    path = write_tets(tmp_path / "inv.vtu", m.p, t)
    with raises_naming("inv.vtu", "inverted", "element ids [9]", "fix_orientation=True"):
        load_tet_mesh(path, fix_orientation=False)


def test_orient_tets_reports_the_flipped_ids():
    m = box_tets(divisions=1)
    t = m.t.copy()
    t[[2, 3], 1] = t[[3, 2], 1]
    fixed, flipped = orient_tets(m.p, t)
    assert list(flipped) == [1] and np.all(tet_volumes(m.p, fixed) > 0)


def test_error_messages_cap_the_ids_shown_and_give_the_count():
    m = box_tets(divisions=2)
    p = m.p.copy()
    p[0, :] = np.nan
    with pytest.raises(MeshError) as info:
        validate_tets(p, m.t, source="big.msh")
    message = str(info.value)
    assert message.startswith("big.msh: 27 vertices") and "(17 more)" in message
    assert info.value.ids.size == 27 and info.value.source == "big.msh"


def test_mesh_error_is_a_value_error_and_pickles():
    error = MeshError("a.msh: 1 bad", source="a.msh", ids=np.array([3]))
    assert isinstance(error, ValueError)
    again = pickle.loads(pickle.dumps(error))
    assert str(again) == str(error) and again.source == "a.msh" and list(again.ids) == [3]


# ------------------------------------------------------------------------------------------
# files: unreadable, wrong content, round trips


def test_missing_file_is_named(tmp_path):
    with raises_naming("nowhere.msh", "no such file"):
        load_tet_mesh(tmp_path / "nowhere.msh")


@pytest.mark.parametrize("name", ["garbage.msh", "garbage.vtu", "garbage.ply", "garbage.xyz"])
def test_unreadable_file_is_named_not_a_meshio_traceback(tmp_path, name):
    path = tmp_path / name
    path.write_text("this is not a mesh\n\x00\x01")
    with raises_naming(name, "cannot read mesh"):
        load_tet_mesh(path)
    with raises_naming(name, "cannot read mesh"):
        load_surface(path)


def test_text_with_no_mesh_in_it_names_the_file(tmp_path):
    path = tmp_path / "empty.obj"
    path.write_text("# nothing here\n")  # meshio reads an OBJ with no faces as an empty mesh
    with raises_naming("empty.obj", "no triangles", "no cells"):
        load_surface(path)


def test_file_with_no_tets_names_the_cell_types_found(tmp_path):
    p, t = two_triangles()
    path = write_triangles(tmp_path / "flat.vtu", p, t)
    with raises_naming("flat.vtu", "no tetrahedra", "triangle (2)"):
        load_tet_mesh(path)


def test_file_with_no_triangles_names_the_cell_types_found(tmp_path):
    m = box_tets(divisions=1)
    path = write_tets(tmp_path / "solid.vtu", m.p, m.t)
    with raises_naming("solid.vtu", "no triangles", "tetra (6)"):
        load_surface(path)


@pytest.mark.parametrize("suffix", [".msh", ".vtu", ".vtk"])
def test_tet_mesh_round_trip_preserves_points_and_tets(tmp_path, suffix):
    m = capsule_tets(0.3, 0.5, refine=1)
    path = tmp_path / f"capsule{suffix}"
    save_tet_mesh(m, path)
    loaded = load_tet_mesh(path)
    np.testing.assert_allclose(loaded.p, m.p, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(loaded.t, m.t)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # meshio's STL probe
@pytest.mark.parametrize("suffix", [".msh", ".vtu", ".obj", ".ply", ".stl", ".vtk"])
def test_surface_round_trip_preserves_points_and_triangles(tmp_path, suffix):
    s = sphere_surface(0.7, 2)
    path = tmp_path / f"sphere{suffix}"
    save_surface(s, path)
    loaded = load_surface(path)
    if suffix == ".stl":  # STL stores triangles of float32 corners; meshio merges them again
        assert loaded.n_triangles == s.n_triangles
        np.testing.assert_allclose(loaded.enclosed_volume(), s.enclosed_volume(), rtol=1e-6)
        return
    np.testing.assert_allclose(loaded.points, s.points, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(loaded.triangles, s.triangles)


def test_quads_are_split_into_two_triangles(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nf 1 2 3 4\nf 2 5 3\n")
    s = load_surface(path)
    assert s.n_triangles == 3
    np.testing.assert_allclose(s.areas().sum(), 1.5)
    np.testing.assert_allclose(s.face_normals()[2], 1.0)


def test_surface_from_a_file_with_tets_is_compacted_with_its_file_ids(tmp_path):
    m = box_tets(divisions=2)
    b = boundary_surface(m)
    path = tmp_path / "both.vtu"
    meshio.Mesh(m.p.T, [("tetra", m.t.T), ("triangle", b.node_map[b.triangles].T)]).write(path)
    s = load_surface(path)
    np.testing.assert_array_equal(s.node_map, b.node_map)
    np.testing.assert_array_equal(s.triangles, b.triangles)


def test_subdomains_come_from_named_cell_sets(tmp_path, monkeypatch):
    m = box_tets(divisions=1)
    fake = meshio.Mesh(
        m.p.T,
        [("triangle", np.array([[0, 1, 2]])), ("tetra", m.t.T)],
        cell_sets={
            "soft": [None, np.array([0, 2])],
            "hard": [None, np.array([1, 3, 4, 5])],
            "gmsh:bounding_entities": [np.array([0]), None],
        },
    )
    monkeypatch.setattr(meshio, "read", lambda path: fake)
    (tmp_path / "regions.msh").write_text("stub")
    loaded = load_tet_mesh(tmp_path / "regions.msh")
    assert set(loaded.subdomains) == {"soft", "hard"}
    np.testing.assert_array_equal(loaded.subdomains["soft"], [0, 2])


def test_tetra10_files_keep_the_corner_nodes(tmp_path):
    m = box_tets(divisions=1)
    pairs = [(0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3)]  # VTK / gmsh mid-edge order
    mid = np.hstack([0.5 * (m.p[:, m.t[a]] + m.p[:, m.t[b]]) for a, b in pairs])
    n, e = m.p.shape[1], m.t.shape[1]
    mid_ids = n + np.arange(6 * e).reshape(6, e)
    path = tmp_path / "quadratic.vtu"
    meshio.Mesh(np.hstack([m.p, mid]).T, [("tetra10", np.vstack([m.t, mid_ids]).T)]).write(path)
    loaded = load_tet_mesh(path)
    np.testing.assert_allclose(loaded.p, m.p)
    np.testing.assert_array_equal(loaded.t, m.t)


# ------------------------------------------------------------------------------------------
# surface validation


def test_zero_area_triangle_names_triangle(tmp_path):
    p = np.array([[0.0, 1, 1, 0, 0.5], [0, 0, 1, 1, 0], [0, 0, 0, 0, 0]])
    t = np.array([[0, 0, 0], [1, 2, 4], [2, 3, 1]])  # triangle 2: (0, 0.5, 1) on the x axis
    path = write_triangles(tmp_path / "sliver.obj", p, t)
    with raises_naming("sliver.obj", "zero-area", "triangle ids [2]"):
        load_surface(path)


def test_out_of_range_triangle_index_names_triangle():
    p, t = two_triangles()
    t = t.copy()
    t[1, 1] = 9
    with raises_naming("skin.ply", "out of range", "element ids [1]"):
        validate_surface(p, t, source="skin.ply")


def test_duplicate_triangle_names_triangle():
    p, t = two_triangles()
    with raises_naming("duplicate triangles", "triangle ids [2]"):
        validate_surface(p, np.hstack([t, t[[1, 2, 0], :1]]))


def test_unreferenced_vertices_are_named(tmp_path):
    p, t = two_triangles()
    p = np.hstack([p, [[5.0, 6.0], [5.0, 6.0], [0.0, 0.0]]])
    path = write_triangles(tmp_path / "extra.ply", p, t.astype(np.int32))
    with raises_naming("extra.ply", "unreferenced", "vertex ids [4, 5]"):
        load_surface(path)


def test_coincident_vertices_are_named_and_weld_fixes_them(tmp_path):
    p, t = two_triangles()
    p = np.hstack([p, p[:, [2]]])  # vertex 4 sits on vertex 2
    t = t.copy()
    t[2, 0] = 4  # triangle 0 uses the copy
    path = write_triangles(tmp_path / "seam.vtu", p, t)
    with raises_naming("seam.vtu", "coincident", "vertex ids [2, 4]"):
        load_surface(path)
    welded = load_surface(path, weld=True)
    assert welded.n_points == 4 and welded.n_triangles == 2


def test_non_manifold_edge_names_the_triangles(tmp_path):
    p = np.array([[0.0, 1, 0.5, 0.5, 0.5], [0, 0, 1, -1, 0], [0, 0, 0, 0, 1]])
    t = np.array([[0, 1, 0], [1, 0, 1], [2, 3, 4]])  # three triangles on edge (0, 1)
    path = write_triangles(tmp_path / "fin.vtu", p, t)
    with raises_naming("fin.vtu", "non-manifold", "triangle ids [0, 1, 2]"):
        load_surface(path)
    s = load_surface(path, require_manifold=False)
    assert s.n_triangles == 3
    with raises_naming("non-manifold", "triangle ids [0, 1, 2]"):
        triangle_neighbors(t)


def test_inconsistent_orientation_names_the_triangles():
    p, t = two_triangles()
    t = t.copy()
    t[[1, 2], 1] = t[[2, 1], 1]
    with raises_naming("inconsistently oriented", "triangle ids [0, 1]"):
        validate_surface(p, t)


# ------------------------------------------------------------------------------------------
# generators


def test_box_volume_is_exact_and_positive():
    m = box_tets(size=(1.0, 2.0, 0.5), divisions=(3, 4, 2), origin=(-1.0, 0.0, 2.0))
    v = tet_volumes(m.p, m.t)
    assert np.all(v > 0)
    np.testing.assert_allclose(v.sum(), 1.0, rtol=1e-13)
    np.testing.assert_allclose(m.p.min(axis=1), [-1.0, 0.0, 2.0])
    np.testing.assert_allclose(m.p.max(axis=1), [0.0, 2.0, 2.5])


def test_ball_volume_converges_from_below():
    exact = 4.0 / 3.0 * np.pi * 0.5**3
    errors = []
    for refine in (1, 2, 3):
        m = ball_tets(0.5, refine, center=(1.0, 0.0, 0.0))
        v = tet_volumes(m.p, m.t)
        assert np.all(v > 0)
        errors.append(exact - v.sum())
    assert errors[0] > errors[1] > errors[2] > 0
    assert errors[2] / exact < 0.03
    rate = np.log2(errors[1] / errors[2])  # ~2: the polyhedral volume error is O(h²)
    assert 1.5 < rate < 2.5


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_capsule_volume_converges_and_lies_along_the_axis(axis):
    radius, length = 0.25, 1.0
    exact = np.pi * radius**2 * length + 4.0 / 3.0 * np.pi * radius**3
    errors = []
    for refine in (1, 2, 3):
        m = capsule_tets(radius, length, axis=axis, refine=refine)
        v = tet_volumes(m.p, m.t)
        assert np.all(v > 0)
        errors.append(exact - v.sum())
    assert errors[0] > errors[1] > errors[2] > 0 and errors[2] / exact < 0.03
    k = "xyz".index(axis)
    extent = m.p.max(axis=1) - m.p.min(axis=1)
    np.testing.assert_allclose(extent[k], length + 2 * radius, rtol=1e-12)
    np.testing.assert_allclose(np.delete(extent, k), 2 * radius, rtol=1e-12)
    r = np.linalg.norm(np.delete(m.p, k, axis=0), axis=0)
    assert r.max() <= radius * (1 + 1e-12)
    s = boundary_surface(m).validate()  # closed, manifold, consistently oriented
    # conforming: no interior facet shows up as boundary, every boundary node is on the capsule
    a = np.delete(s.points, k, axis=0)
    along = np.clip(np.abs(s.points[k]) - 0.5 * length, 0.0, None)
    np.testing.assert_allclose(np.hypot(np.linalg.norm(a, axis=0), along), radius, rtol=1e-12)


def test_capsule_of_zero_length_is_the_ball():
    m = capsule_tets(1.0, 0.0, refine=2)
    np.testing.assert_allclose(tet_volumes(m.p, m.t).sum(), tet_volumes(ball_tets(1.0, 2).p, ball_tets(1.0, 2).t).sum())


def test_bad_generator_arguments_are_mesh_errors():
    for call in (
        lambda: box_tets(size=(1, -1, 1)),
        lambda: box_tets(divisions=0),
        lambda: ball_tets(-1.0),
        lambda: capsule_tets(axis="w"),
        lambda: sphere_surface(subdivisions=-1),
        lambda: triangle_strip(nx=0),
        lambda: cylinder_surface(n_around=2),
    ):
        with pytest.raises(MeshError):
            call()


def test_triangle_strip_is_flat_with_normal_up():
    s = triangle_strip(2.0, 0.5, nx=8, ny=3, origin=(0.0, 0.0, 1.0))
    assert s.n_points == 9 * 4 and s.n_triangles == 2 * 8 * 3
    np.testing.assert_allclose(s.areas().sum(), 1.0)
    np.testing.assert_allclose(s.face_normals(), np.tile([[0.0], [0.0], [1.0]], s.n_triangles))
    np.testing.assert_allclose(s.points[2], 1.0)


def test_sphere_surface_is_closed_outward_and_converges():
    errors = []
    for n in (1, 2, 3):
        s = sphere_surface(2.0, n)
        assert s.n_triangles == 20 * 4**n
        np.testing.assert_allclose(np.linalg.norm(s.points, axis=0), 2.0)
        np.testing.assert_allclose(s.vertex_normals(), s.points / 2.0, atol=0.05)
        errors.append(4.0 / 3.0 * np.pi * 8.0 - s.enclosed_volume())
    assert errors[0] > errors[1] > errors[2] > 0


def test_capped_cylinder_is_closed_and_outward():
    s = cylinder_surface(0.5, 2.0, n_around=64, n_along=4, capped=True, axis="x")
    _, e2t = edge_triangles(s.triangles)
    assert np.all(e2t[1] >= 0)  # closed: every edge has two triangles
    polygon = 0.5 * 64 * 0.25 * np.sin(2 * np.pi / 64)
    np.testing.assert_allclose(s.enclosed_volume(), polygon * 2.0, rtol=1e-12)
    np.testing.assert_allclose(s.points[0].min(), -1.0)


def test_open_cylinder_has_two_boundary_loops():
    s = cylinder_surface(1.0, 1.0, n_around=12, n_along=3)
    assert s.n_points == 48 and s.n_triangles == 72
    _, e2t = edge_triangles(s.triangles)
    assert np.sum(e2t[1] < 0) == 24
    outward = np.einsum("ij,ij->j", s.face_normals(), s.points[:, s.triangles].mean(axis=1) * [[1.0], [1.0], [0.0]])
    assert np.all(outward > 0)


# ------------------------------------------------------------------------------------------
# boundary surface


def test_boundary_surface_of_box_is_closed_manifold_and_outward():
    m = box_tets(size=(1.0, 2.0, 3.0), divisions=(2, 3, 4))
    s = boundary_surface(m)
    s.validate()  # manifold, consistently oriented, no stray vertices
    _, e2t = edge_triangles(s.triangles)
    assert np.all(e2t[1] >= 0)  # closed
    area_vectors = s.face_normals() * s.areas()
    np.testing.assert_allclose(area_vectors.sum(axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(s.enclosed_volume(), tet_volumes(m.p, m.t).sum(), rtol=1e-12)
    np.testing.assert_allclose(s.areas().sum(), 2 * (2 + 3 + 6))
    assert s.n_triangles == 4 * (2 * 3 + 3 * 4 + 2 * 4)


def test_boundary_surface_node_map_points_at_the_tet_boundary_nodes():
    m = box_tets(divisions=3)
    s = boundary_surface(m)
    np.testing.assert_array_equal(s.points, m.p[:, s.node_map])
    np.testing.assert_array_equal(s.node_map, np.sort(m.boundary_nodes()))
    on_face = np.any(np.isclose(m.p, 0.0) | np.isclose(m.p, 1.0), axis=0)
    np.testing.assert_array_equal(s.node_map, np.flatnonzero(on_face))


def test_boundary_normals_point_away_from_their_tet():
    m = ball_tets(1.0, 2)
    s = boundary_surface(m)
    centroids = s.points[:, s.triangles].mean(axis=1)
    assert np.all(np.einsum("ij,ij->j", s.face_normals(), centroids) > 0)


def test_surface_geometry_is_evaluated_at_given_points():
    s = triangle_strip(1.0, 1.0, nx=2, ny=2)
    moved = s.points * [[2.0], [3.0], [1.0]]
    np.testing.assert_allclose(s.areas(moved).sum(), 6.0)
    np.testing.assert_allclose(s.areas().sum(), 1.0)
    rotated = s.points[[0, 2, 1]] * [[1.0], [-1.0], [1.0]]  # +90° about x: normal +z -> -y
    np.testing.assert_allclose(s.face_normals(rotated)[1], -1.0)
    np.testing.assert_allclose(s.vertex_normals(rotated)[1], -1.0)
    with pytest.raises(MeshError):
        s.areas(s.points[:, :3])


# ------------------------------------------------------------------------------------------
# adjacency


def brute_force_k_ring(triangles, k):
    sets = [set(tri) for tri in triangles.T]
    rings = []
    for t in range(triangles.shape[1]):
        ring = {t}
        for _ in range(k):
            vertices = set().union(*(sets[r] for r in ring))
            ring = {u for u in range(len(sets)) if sets[u] & vertices}
        rings.append(sorted(ring))
    return rings


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_k_ring_of_a_regular_grid_matches_brute_force(k):
    s = triangle_strip(1.0, 1.0, nx=7, ny=6)
    indptr, indices = k_ring_triangles(s.triangles, k)
    expected = brute_force_k_ring(s.triangles, k)
    for t, ring in enumerate(expected):
        assert list(indices[indptr[t] : indptr[t + 1]]) == ring
    if k == 1:
        # an interior triangle of this grid shares a vertex with 12 others
        assert np.diff(indptr).max() == 13


def test_k_ring_is_fast_for_100k_triangles():
    s = sphere_surface(1.0, 6)  # 81920 triangles
    k_ring_triangles(s.triangles[:, :100], 2)  # warm up scipy
    start = time.perf_counter()
    indptr, indices = k_ring_triangles(s.triangles, 2, n_points=s.n_points)
    elapsed = time.perf_counter() - start
    assert elapsed < 1.5, elapsed
    sizes = np.diff(indptr)
    assert indptr[-1] == indices.size and sizes.min() >= 30  # ~37 around a valence-6 vertex


def test_triangle_neighbors_are_across_the_opposite_edge():
    s = triangle_strip(1.0, 1.0, nx=4, ny=3)
    t = s.triangles
    nb = triangle_neighbors(t)
    own = np.arange(t.shape[1])
    for k in range(3):
        inside = nb[k] >= 0
        a, b = t[(k + 1) % 3, inside], t[(k + 2) % 3, inside]
        other = t[:, nb[k, inside]]
        assert np.all((other == a).any(axis=0) & (other == b).any(axis=0))
        assert np.all(nb[k, inside] != own[inside])
        assert not np.any(nb[k, inside] == -1)
    # every boundary edge of the 4×3 grid once
    assert np.sum(nb < 0) == 2 * (4 + 3)
    # symmetry: if u is across from t, t is across from u
    for k in range(3):
        inside = np.flatnonzero(nb[k] >= 0)
        assert np.all((nb[:, nb[k, inside]] == inside).any(axis=0))


def test_edges_and_edge_triangles_are_consistent():
    s = sphere_surface(1.0, 1)
    edge_list, t2e = edges(s.triangles)
    assert edge_list.shape[1] == 3 * s.n_triangles // 2  # closed: E = 3T/2
    assert np.all(edge_list[0] < edge_list[1])
    for k in range(3):
        ends = np.sort(s.triangles[[(k + 1) % 3, (k + 2) % 3]], axis=0)
        np.testing.assert_array_equal(edge_list[:, t2e[k]], ends)
    _, e2t = edge_triangles(s.triangles)
    assert np.all(e2t[0] < e2t[1])


def test_vertex_triangles_matches_brute_force():
    s = sphere_surface(1.0, 1)
    indptr, indices = vertex_triangles(s.triangles, s.n_points)
    for v in range(s.n_points):
        expected = np.flatnonzero((s.triangles == v).any(axis=0))
        np.testing.assert_array_equal(indices[indptr[v] : indptr[v + 1]], expected)


def test_weld_vertices_merges_and_drops_collapsed_triangles():
    p, t = two_triangles()
    p = np.hstack([p, p[:, [0]] + 1e-15])
    t = np.hstack([t, [[4], [0], [1]]])  # collapses once 4 merges into 0
    welded = weld_vertices(Surface(p, t))
    assert welded.n_points == 4 and welded.n_triangles == 2


# ------------------------------------------------------------------------------------------
# atomic saves


def test_atomic_save_leaves_no_temporary_file(tmp_path):
    save_surface(sphere_surface(1.0, 1), tmp_path / "skin.0001.obj")
    save_tet_mesh(box_tets(divisions=1), tmp_path / "flesh.vtu")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flesh.vtu", "skin.0001.obj"]
    umask = os.umask(0o022)
    os.umask(umask)
    assert (tmp_path / "flesh.vtu").stat().st_mode & 0o777 == 0o666 & ~umask
    assert load_surface(tmp_path / "skin.0001.obj").n_triangles == 80


def test_failed_save_leaves_no_partial_target_and_no_temporary(tmp_path, monkeypatch):
    seen = []

    def failing_write(path, mesh, file_format=None):
        seen.append(Path(path))
        Path(path).write_text("half a mesh")
        raise RuntimeError("disk full")

    monkeypatch.setattr(meshio, "write", failing_write)
    with pytest.raises(RuntimeError, match="disk full"):
        save_surface(sphere_surface(1.0, 1), tmp_path / "skin.vtu")
    assert list(tmp_path.iterdir()) == []
    # the temporary keeps the suffix (meshio picks the format by extension) and sits beside it
    assert seen[0].parent == tmp_path and seen[0].name.startswith(".skin.tmp")
    assert seen[0].name.endswith(".vtu")


def test_failed_save_keeps_the_previous_file(tmp_path, monkeypatch):
    target = tmp_path / "flesh.vtu"
    save_tet_mesh(box_tets(divisions=1), target)
    before = target.read_bytes()

    def failing_write(path, mesh, file_format=None):
        raise OSError("no space")

    monkeypatch.setattr(meshio, "write", failing_write)
    with pytest.raises(OSError):
        save_tet_mesh(box_tets(divisions=2), target)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["flesh.vtu"]


def test_module_names_are_public():
    for name in (
        "MeshError",
        "Surface",
        "load_tet_mesh",
        "load_surface",
        "box_tets",
        "ball_tets",
        "capsule_tets",
        "boundary_surface",
        "triangle_neighbors",
        "k_ring_triangles",
    ):
        assert hasattr(sm, name)
