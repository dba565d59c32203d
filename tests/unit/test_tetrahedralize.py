"""The flesh's tet mesh from a closed surface (skinsim.mesh.tetrahedralize): volume, quality, cache, holes."""

import math

import numpy as np
import pytest

from skinsim.mesh import MeshError, ball_tets, boundary_surface, sphere_surface
from skinsim.mesh.tetrahedralize import tet_quality, tetrahedralize


def test_quality_of_a_regular_tet_is_one_and_its_dihedral_angle_exact():
    points = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float).T
    dihedral, ratio = tet_quality(points, np.array([[0], [1], [2], [3]]))
    np.testing.assert_allclose(dihedral, math.degrees(math.acos(1 / 3)), atol=1e-10)
    np.testing.assert_allclose(ratio, 1.0, atol=1e-12)
    flat = points.copy()
    flat[:, 3] = 0.98 * points[:, :3].mean(axis=1) + 0.02 * points[:, 3]  # nearly flat: both fall
    d2, r2 = tet_quality(flat, np.array([[0], [1], [2], [3]]))
    assert d2[0] < 5.0 and r2[0] < 0.1


class _Counting:
    """A mesher that returns a fixed ball and counts its calls (the cache test needs no fTetWild)."""

    def __init__(self):
        self.calls = 0

    def __call__(self, vertices, faces, edge_length, epsilon):
        self.calls += 1
        mesh = ball_tets(radius=1.0, refine=1)
        return mesh.p.T, mesh.t.T


def test_cache_is_reused_on_rerun(tmp_path):
    surface = sphere_surface(1.0, 2)
    mesher = _Counting()
    mesh1, q1 = tetrahedralize(surface.points, surface.triangles, 0.3, cache_dir=tmp_path, mesher=mesher)
    mesh2, q2 = tetrahedralize(surface.points, surface.triangles, 0.3, cache_dir=tmp_path, mesher=mesher)
    assert mesher.calls == 1
    assert not q1.cached and q2.cached
    np.testing.assert_array_equal(mesh1.p, mesh2.p)
    np.testing.assert_array_equal(mesh1.t, mesh2.t)
    tetrahedralize(surface.points, surface.triangles, 0.2, cache_dir=tmp_path, mesher=mesher)
    assert mesher.calls == 2  # another edge length is another mesh
    assert len(list(tmp_path.glob("tets-*.npz"))) == 2


def test_a_surface_with_a_large_hole_is_refused_before_meshing():
    surface = sphere_surface(1.0, 2)
    keep = surface.points[2, :][surface.triangles].mean(axis=0) < 0.6  # cut the cap off
    mesher = _Counting()
    with pytest.raises(MeshError, match=r"open.*no inside"):
        tetrahedralize(surface.points, surface.triangles[:, keep], 0.3, mesher=mesher, name="cup.obj")
    assert mesher.calls == 0


def test_one_missing_triangle_counts_as_nearly_closed():
    surface = sphere_surface(1.0, 3)
    mesher = _Counting()
    tetrahedralize(surface.points, surface.triangles[:, 1:], 0.3, mesher=mesher)
    assert mesher.calls == 1


def test_quality_report_of_a_given_mesh():
    mesh = ball_tets(radius=1.0, refine=2)
    boundary = boundary_surface(mesh)
    _, q = tetrahedralize(boundary.points, boundary.triangles, 0.3, mesher=lambda *a: (mesh.p.T, mesh.t.T))
    assert q.tets == mesh.t.shape[1] and q.nodes == mesh.p.shape[1]
    assert q.surface_distance < 1e-12  # its own boundary
    assert 0 < q.min_radius_ratio <= q.mean_radius_ratio <= 1


def test_missing_pytetwild_gives_the_install_hint(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_pytetwild(name, *args, **kwargs):
        if name == "pytetwild":
            raise ImportError("No module named 'pytetwild'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pytetwild)
    surface = sphere_surface(1.0, 1)
    with pytest.raises(ImportError, match=r"skinsim\[mesh\]"):
        tetrahedralize(surface.points, surface.triangles, 0.3)


def test_ftetwild_sphere_volume_and_angles(tmp_path, monkeypatch):
    pytest.importorskip("pytetwild", reason="needs pytetwild (pip install 'skinsim[mesh]')")
    monkeypatch.chdir(tmp_path)
    surface = sphere_surface(1.0, 3)
    mesh, q = tetrahedralize(surface.points, surface.triangles, 0.15)
    assert abs(q.volume / (4 / 3 * math.pi) - 1) < 0.01
    assert q.min_dihedral > 10.0
    assert q.surface_distance < 2e-3
    assert not list(tmp_path.iterdir())  # fTetWild's scratch file went elsewhere
