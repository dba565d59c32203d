"""Caches: VTU series and USD stages read back what was written, writes are atomic, JSON takes numpy."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from skinsim import io as sio
from skinsim.mesh import box_tets, sphere_surface

try:
    import pxr  # noqa: F401

    HAVE_USD = True
except ImportError:
    HAVE_USD = False

needs_usd = pytest.mark.skipif(not HAVE_USD, reason="usd-core not installed: " + sio.USD_INSTALL_HINT)


def leftovers(directory: Path) -> list[str]:
    """Temporary files left beside the targets (they start with a dot)."""
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("."))


@pytest.fixture
def flesh():
    mesh = box_tets(size=(1.0, 0.5, 0.25), divisions=(3, 2, 2))
    return np.asarray(mesh.p), np.asarray(mesh.t)


def frames_of(X, n_frames, n_cells, seed=0):
    rng = np.random.default_rng(seed)
    for frame in range(n_frames):
        x = X + 0.01 * frame * rng.standard_normal(X.shape)
        point_data = {
            "velocity": rng.standard_normal(X.shape),
            "stretch_phase": rng.integers(0, 3, X.shape[1]).astype(np.int32),
            "offset": rng.standard_normal(X.shape[1]),
        }
        cell_data = {"J": rng.standard_normal(n_cells), "F_diag": rng.standard_normal((3, n_cells))}
        yield frame, frame / 24.0, x, point_data, cell_data


# --------------------------------------------------------------------------------------------
# VTU series


def test_vtu_series_reads_back_points_point_and_cell_data(tmp_path, flesh):
    X, tets = flesh
    written = list(frames_of(X, 3, tets.shape[1]))
    with sio.FrameWriter(tmp_path, "flesh", X, {"tetra": tets}) as writer:
        for frame, t, x, point_data, cell_data in written:
            path = writer.write(frame, t, x, point_data, cell_data)
            assert path == tmp_path / f"flesh.{frame:04d}.vtu"
    for frame, _t, x, point_data, cell_data in written:
        x_read, pd_read, cd_read = sio.read_frame(tmp_path / f"flesh.{frame:04d}.vtu")
        np.testing.assert_array_equal(x_read, x)
        assert set(pd_read) == set(point_data) and set(cd_read) == set(cell_data)
        for key, values in point_data.items():
            assert pd_read[key].shape == values.shape
            np.testing.assert_array_equal(pd_read[key], values)
        for key, values in cell_data.items():
            np.testing.assert_array_equal(cd_read[key], values)
    assert leftovers(tmp_path) == []


def test_vector_point_data_is_stored_as_n_by_3(tmp_path, flesh):
    import meshio

    X, tets = flesh
    writer = sio.FrameWriter(tmp_path, "flesh", X, {"tetra": tets})
    writer.write(0, 0.0, X, {"velocity": np.vstack([X[0], 2 * X[1], 3 * X[2]])})
    stored = meshio.read(tmp_path / "flesh.0000.vtu").point_data["velocity"]
    assert stored.shape == (X.shape[1], 3)
    np.testing.assert_array_equal(stored[:, 1], 2 * X[1])


def test_pvd_lists_every_frame_with_its_time(tmp_path):
    skin = sphere_surface(subdivisions=1)
    writer = sio.FrameWriter(tmp_path, "skin", skin.points, {"triangle": skin.triangles})
    times = [0.0, 1 / 24, 2 / 24, 0.1 + 0.2]  # 0.30000000000000004 must survive exactly
    for frame, t in enumerate(times):
        writer.write(frame, t, skin.points * (1 + t))
        # the index is current after every frame, not only after close()
        assert [e[0] for e in sio.read_series(tmp_path / "skin.pvd")] == times[: frame + 1]
    writer.close()
    entries = sio.read_series(tmp_path / "skin.pvd")
    assert entries == [(t, tmp_path / f"skin.{i:04d}.vtu") for i, t in enumerate(times)]
    assert all(path.exists() for _, path in entries)


def test_appending_to_a_series_keeps_earlier_frames_and_replaces_rewritten_ones(tmp_path):
    skin = sphere_surface(subdivisions=0)
    first = sio.FrameWriter(tmp_path, "skin", skin.points, {"triangle": skin.triangles})
    for frame in range(3):
        first.write(frame, 0.1 * frame, skin.points)
    resumed = sio.FrameWriter(tmp_path, "skin", skin.points, {"triangle": skin.triangles}, append=True)
    resumed.write(2, 0.25, skin.points)
    resumed.write(3, 0.3, skin.points)
    assert [t for t, _ in sio.read_series(tmp_path / "skin.pvd")] == [0.0, 0.1, 0.25, 0.3]
    fresh = sio.FrameWriter(tmp_path, "skin", skin.points, {"triangle": skin.triangles})
    fresh.write(0, 0.0, skin.points)
    assert len(sio.read_series(tmp_path / "skin.pvd")) == 1


def _pvd_by_elementtree(entries):
    """The ``.pvd`` text as ElementTree writes it (the index's reference rendering)."""
    import xml.etree.ElementTree as ET

    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    collection = ET.SubElement(root, "Collection")
    for t, file in entries:
        ET.SubElement(collection, "DataSet", timestep=repr(t), group="", part="0", file=file)
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def test_the_pvd_index_is_elementtrees_text_in_frame_order_after_out_of_order_writes(tmp_path):
    """The index is rewritten whole after every frame from lines rendered once (not an XML tree of every
    frame so far, which made the per-frame cost grow with the shot): the text is ElementTree's, in frame
    order, also after a frame written again and a resumed series; a name needing escapes survives."""
    skin = sphere_surface(subdivisions=0)
    writer = sio.FrameWriter(tmp_path, 'a&b"c', skin.points, {"triangle": skin.triangles})
    for frame, t in [(0, 0.0), (1, 0.1), (3, 0.3), (2, 0.1 + 0.2 - 0.1), (1, 0.15)]:
        writer.write(frame, t, skin.points)
    expected = [(0.0, 'a&b"c.0000.vtu'), (0.15, 'a&b"c.0001.vtu'), (0.1 + 0.2 - 0.1, 'a&b"c.0002.vtu')]
    expected.append((0.3, 'a&b"c.0003.vtu'))
    text = (tmp_path / 'a&b"c.pvd').read_text(encoding="utf-8")
    assert text == _pvd_by_elementtree(expected)
    resumed = sio.FrameWriter(tmp_path, 'a&b"c', skin.points, {"triangle": skin.triangles}, append=True)
    resumed.write(4, 0.4, skin.points)
    expected.append((0.4, 'a&b"c.0004.vtu'))
    assert (tmp_path / 'a&b"c.pvd').read_text(encoding="utf-8") == _pvd_by_elementtree(expected)
    assert [t for t, _ in sio.read_series(tmp_path / 'a&b"c.pvd')] == [t for t, _ in expected]


@pytest.mark.parametrize(
    "bad, named",
    [
        (dict(x=np.zeros((5, 3))), "positions"),
        (dict(point_data={"velocity": np.zeros((3, 2))}), "velocity"),
        (dict(cell_data={"J": np.zeros(7)}), "J"),
    ],
)
def test_wrong_shapes_are_value_errors_that_name_the_field(tmp_path, bad, named):
    skin = sphere_surface(subdivisions=0)
    writer = sio.FrameWriter(tmp_path, "skin", skin.points, {"triangle": skin.triangles})
    args = dict(x=skin.points, point_data=None, cell_data=None) | bad
    with pytest.raises(ValueError) as err:
        writer.write(4, 0.0, **args)
    assert named in str(err.value) and "frame 4" in str(err.value)
    assert not (tmp_path / "skin.0004.vtu").exists()


# --------------------------------------------------------------------------------------------
# atomic writes


def test_failed_write_leaves_no_partial_file_and_no_temp(tmp_path):
    target = tmp_path / "frame.0001.vtu"

    def fails(tmp):
        Path(tmp).write_text("half a frame")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        sio.atomic_write(target, fails)
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_the_existing_target(tmp_path):
    target = tmp_path / "report.json"
    target.write_text("old")

    def fails(tmp):
        Path(tmp).write_text("new but broken")
        raise KeyboardInterrupt  # also on a non-Exception

    with pytest.raises(KeyboardInterrupt):
        sio.atomic_write(target, fails)
    assert target.read_text() == "old"
    assert leftovers(tmp_path) == []


def test_temp_file_keeps_the_extension_and_the_directory(tmp_path):
    seen = []
    sio.atomic_write(tmp_path / "skin.0003.vtu", lambda tmp: (seen.append(Path(tmp)), Path(tmp).write_text("x")))
    assert seen[0].parent == tmp_path and seen[0].name.endswith(".0003.vtu")
    assert (tmp_path / "skin.0003.vtu").read_text() == "x"


def test_atomic_open_commits_only_a_finished_block(tmp_path):
    target = tmp_path / "notes.txt"
    with sio.atomic_open(target) as fh:
        fh.write("first")
        assert not target.exists()  # nothing visible until the block ends
    assert target.read_text() == "first"
    with pytest.raises(ValueError):
        with sio.atomic_open(target) as fh:
            fh.write("second")
            raise ValueError("interrupted")
    assert target.read_text() == "first"
    with sio.atomic_open(tmp_path / "blob.bin", "wb") as fh:
        fh.write(b"\x00\x01")
    assert (tmp_path / "blob.bin").read_bytes() == b"\x00\x01"
    assert leftovers(tmp_path) == []


def test_failed_vtu_write_keeps_the_previous_frame_file(tmp_path, monkeypatch):
    from skinsim.io import vtu

    skin = sphere_surface(subdivisions=0)
    writer = sio.FrameWriter(tmp_path, "skin", skin.points, {"triangle": skin.triangles})
    writer.write(0, 0.0, skin.points)
    before = (tmp_path / "skin.0000.vtu").read_bytes()

    def broken(path, *args, **kwargs):
        Path(path).write_bytes(b"<VTKFile")
        raise OSError("no space left on device")

    monkeypatch.setattr(vtu, "write_vtu", broken)
    with pytest.raises(OSError):
        writer.write(0, 0.0, 2 * skin.points)
    assert (tmp_path / "skin.0000.vtu").read_bytes() == before
    assert leftovers(tmp_path) == []


# --------------------------------------------------------------------------------------------
# JSON


def test_write_json_turns_numpy_values_into_python(tmp_path):
    report = {
        "frames": np.int64(12),
        "dt_min": np.float32(0.25),
        "nan": np.bool_(False),
        "energies": np.linspace(0.0, 1.0, 3),
        "substeps": np.arange(3, dtype=np.int32),
        np.int64(7): "numpy key",
        "dir": tmp_path,
        "stretch": np.array([[1.0, 2.0]]),
        "diverged_at": float("nan"),
    }
    sio.write_json(tmp_path / "report.json", report)
    back = json.loads((tmp_path / "report.json").read_text())
    assert back["frames"] == 12 and back["dt_min"] == 0.25 and back["nan"] is False
    assert back["energies"] == [0.0, 0.5, 1.0] and back["substeps"] == [0, 1, 2]
    assert back["7"] == "numpy key" and back["dir"] == os.fspath(tmp_path)
    assert back["stretch"] == [[1.0, 2.0]] and np.isnan(back["diverged_at"])


def test_write_json_failure_keeps_the_old_report(tmp_path):
    target = tmp_path / "report.json"
    sio.write_json(target, {"ok": True})
    with pytest.raises(TypeError):
        sio.write_json(target, {"bad": object()})
    assert json.loads(target.read_text()) == {"ok": True}
    assert leftovers(tmp_path) == []


# --------------------------------------------------------------------------------------------
# USD


@needs_usd
def test_usd_points_round_trip_at_every_time_sample(tmp_path, flesh):
    from pxr import Usd, UsdGeom

    X, tets = flesh
    skin = sphere_surface(subdivisions=2)
    rng = np.random.default_rng(1)
    skin_frames = {f: skin.points + 0.1 * f * rng.standard_normal(skin.points.shape) for f in range(1, 5)}
    flesh_frames = {f: X + 0.05 * f * rng.standard_normal(X.shape) for f in range(1, 5)}
    path = tmp_path / "cache.usdc"
    with sio.UsdWriter(path, fps=30.0) as usd:
        assert usd.add_mesh("skin", skin.points, {"triangle": skin.triangles}) == "/skinsim/skin"
        usd.add_mesh("flesh", X, {"tetra": tets})
        for f in skin_frames:
            usd.write(
                f,
                {"skin": skin_frames[f], "flesh": flesh_frames[f]},
                {"skin": {"tracking_offset": skin_frames[f] - skin.points, "stretch_excess": skin_frames[f][0]}},
            )
    assert leftovers(tmp_path) == []
    for prim, frames in (("/skinsim/skin", skin_frames), ("/skinsim/flesh", flesh_frames)):
        read = sio.read_usd_points(path, prim)
        assert sorted(read) == sorted(float(f) for f in frames)
        for f, x in frames.items():
            # USD points are float32: equal to the input rounded to float32
            np.testing.assert_array_equal(read[float(f)], x.astype(np.float32))
    primvars = sio.read_usd_primvars(path, "/skinsim/skin")
    np.testing.assert_array_equal(primvars["tracking_offset"][3.0], (skin_frames[3] - skin.points).astype(np.float32))
    np.testing.assert_array_equal(primvars["stretch_excess"][4.0], skin_frames[4][0].astype(np.float32))

    stage = Usd.Stage.Open(os.fspath(path))
    assert stage.GetTimeCodesPerSecond() == 30.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 4.0)
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetPrimAtPath("/skinsim/flesh").IsA(UsdGeom.TetMesh)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/skinsim/skin"))
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    np.testing.assert_array_equal(
        np.asarray(mesh.GetPointsAttr().Get()), skin.points.T.astype(np.float32)
    )  # default value: rest pose


@needs_usd
def test_usd_tet_mesh_surface_faces_match_the_boundary_surface(tmp_path, flesh):
    import skfem
    from pxr import Usd, UsdGeom

    from skinsim.mesh import boundary_surface

    X, tets = flesh
    path = tmp_path / "flesh.usdc"
    with sio.UsdWriter(path) as usd:
        usd.add_mesh("flesh", X, {"tetra": tets})
        usd.write(0, X)
    stage = Usd.Stage.Open(os.fspath(path))
    tet_mesh = UsdGeom.TetMesh(stage.GetPrimAtPath("/skinsim/flesh"))
    computed = np.asarray(UsdGeom.TetMesh.ComputeSurfaceFaces(tet_mesh, Usd.TimeCode(0)))
    authored = np.asarray(tet_mesh.GetSurfaceFaceVertexIndicesAttr().Get())
    surface = boundary_surface(skfem.MeshTet1(X, tets))

    def cyclic(faces):  # the same triangle, the same orientation, any starting vertex
        return {tuple(np.roll(f, -int(np.argmin(f)))) for f in faces}

    assert cyclic(computed) == cyclic(authored) == cyclic(surface.node_map[surface.triangles].T)


@needs_usd
def test_usd_flesh_as_surface_writes_the_boundary_nodes(tmp_path, flesh):
    import skfem

    from skinsim.mesh import boundary_surface

    X, tets = flesh
    path = tmp_path / "flesh.usdc"
    with sio.UsdWriter(path) as usd:
        usd.add_mesh("flesh", X, {"tetra": tets}, as_surface=True)
        usd.write(2, 2 * X, {"displacement": X})
        with pytest.raises(ValueError, match="TetMesh"):
            usd.write(2, 2 * X, cell_primvars={"J": np.ones(tets.shape[1])})
    node_map = boundary_surface(skfem.MeshTet1(X, tets)).node_map
    np.testing.assert_array_equal(
        sio.read_usd_points(path, "/skinsim/flesh")[2.0], (2 * X[:, node_map]).astype(np.float32)
    )


@needs_usd
def test_usd_save_is_atomic_and_rereads_the_new_file(tmp_path):
    skin = sphere_surface(subdivisions=0)
    path = tmp_path / "skin.usdc"
    for scale in (1.0, 2.0):  # the second file replaces the first, and reading sees it
        with sio.UsdWriter(path) as usd:
            usd.add_mesh("skin", skin.points, {"triangle": skin.triangles})
            usd.write(0, scale * skin.points)
        np.testing.assert_allclose(sio.read_usd_points(path, "/skinsim/skin")[0.0], scale * skin.points, rtol=1e-6)
    with pytest.raises(RuntimeError):
        with sio.UsdWriter(path) as usd:
            usd.add_mesh("skin", skin.points, {"triangle": skin.triangles})
            usd.write(0, 3 * skin.points)
            raise RuntimeError("simulation failed")
    np.testing.assert_allclose(sio.read_usd_points(path, "/skinsim/skin")[0.0], 2 * skin.points, rtol=1e-6)
    assert leftovers(tmp_path) == []


def test_usd_without_pxr_says_what_to_install(monkeypatch, tmp_path):
    import builtins

    real_import = builtins.__import__

    def no_pxr(name, *args, **kwargs):
        if name == "pxr" or name.startswith("pxr."):
            raise ImportError("No module named 'pxr'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pxr)
    with pytest.raises(ImportError) as err:
        sio.UsdWriter(tmp_path / "cache.usdc")
    assert 'pip install "skinsim[usd]"' in str(err.value) and "usd-core" in str(err.value)


def test_frame_file_holds_what_meshio_would_write_and_vtk_reads_it(tmp_path, flesh):
    """The VTU written without meshio has meshio's arrays, names and dtypes, float64 to the bit,
    more than one zlib block per array (the block header is exercised), and VTK itself reads it."""
    import meshio

    from skinsim.rundir import file_record

    X, tets = flesh
    rng = np.random.default_rng(5)
    X = X + 1e-3 * rng.standard_normal(X.shape)
    big = rng.standard_normal((3, 15000))  # 360 kB of float64: eleven zlib blocks, on two threads
    points = np.hstack([X, big])
    n = points.shape[1]
    point = {"velocity": rng.standard_normal((3, n)), "normal_offset": rng.standard_normal(n)}
    cell = {"J": rng.standard_normal(tets.shape[1]), "active": np.arange(tets.shape[1], dtype=np.int32) % 2}
    writer = sio.FrameWriter(tmp_path, "flesh", points, {"tetra": tets})
    path = writer.write(3, 0.1, points, point, cell)
    assert writer.last_record == file_record(path)  # the record of the bytes written is the file's
    ours = meshio.read(path)
    theirs_path = tmp_path / "meshio.vtu"
    meshio.write(
        theirs_path,
        meshio.Mesh(
            points.T,
            [("tetra", tets.T.astype(np.int64))],
            point_data={"velocity": point["velocity"].T, "normal_offset": point["normal_offset"]},
            cell_data={key: [value] for key, value in cell.items()},
        ),
    )
    theirs = meshio.read(theirs_path)
    np.testing.assert_array_equal(ours.points, theirs.points)
    np.testing.assert_array_equal(ours.cells[0].data, theirs.cells[0].data)
    assert ours.cells[0].type == "tetra"
    for key in point:
        assert ours.point_data[key].dtype == theirs.point_data[key].dtype
        np.testing.assert_array_equal(ours.point_data[key], theirs.point_data[key])
    for key in cell:
        assert ours.cell_data[key][0].dtype == theirs.cell_data[key][0].dtype
        np.testing.assert_array_equal(ours.cell_data[key][0], theirs.cell_data[key][0])
    pyvista = pytest.importorskip("pyvista")
    grid = pyvista.read(path)
    assert grid.n_points == n and grid.n_cells == tets.shape[1]
    np.testing.assert_array_equal(np.asarray(grid.points), points.T)
    np.testing.assert_array_equal(np.asarray(grid.point_data["velocity"]), point["velocity"].T)
    np.testing.assert_array_equal(np.asarray(grid.cell_data["J"]), cell["J"])
