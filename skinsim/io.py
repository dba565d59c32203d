"""Caches on disk: VTU frame series (meshio), USD stages (usd-core), JSON reports; atomic writes.

Everything this module writes goes to a temporary file beside its target, which is then renamed over
it (``os.replace``), so a reader, a second run of a distributed task or a crash never sees a half
written file: a failed write leaves the old target as it was and no temporary file behind.

Arrays come in in the library's layout, positions ``(3, N)`` (m), per-point fields ``(N,)`` or
``(k, N)``, per-cell fields ``(E,)`` or ``(k, E)``, connectivity ``(4, E)`` / ``(3, T)``; they are
turned into the file formats' ``(N, k)`` layout here, and back on reading. The module knows nothing of
materials, integrators or time stepping, and touches only the files it is asked to write or read.

``usd-core`` is an optional extra (``pip install "skinsim[usd]"``): ``pxr`` is imported only when a
USD function is called.
"""

from __future__ import annotations

import dataclasses
import json
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_open, atomic_write
from .mesh import boundary_surface

PathLike = str | os.PathLike

__all__ = [
    "atomic_write",
    "atomic_open",
    "FrameWriter",
    "read_frame",
    "read_series",
    "UsdWriter",
    "read_usd_points",
    "read_usd_primvars",
    "write_json",
    "USD_INSTALL_HINT",
]

#: What to tell a user whose Python has no ``pxr``.
USD_INSTALL_HINT = 'pip install "skinsim[usd]"  (or: pip install usd-core)'

_CELL_NODES = {"tetra": 4, "triangle": 3}


# --------------------------------------------------------------------------------------------
# JSON


def _plain(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays, paths, dataclasses and sets turned into plain Python."""
    if isinstance(obj, Mapping):
        return {_plain_key(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _plain(dataclasses.asdict(obj))
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return [_plain(v) for v in sorted(obj, key=repr)]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def _plain_key(key: Any) -> Any:
    if isinstance(key, np.generic):
        key = key.item()
    if isinstance(key, os.PathLike):
        key = os.fspath(key)
    return key


def write_json(path: PathLike, obj: Any, indent: int = 2) -> Path:
    """Write ``obj`` as JSON, atomically (used for ``report.json``).

    Numpy scalars and arrays (also as dict keys), paths, dataclasses and sets become plain Python
    values. Non-finite floats are written as ``NaN`` / ``Infinity``, as :mod:`json` reads them back.
    """
    text = json.dumps(_plain(obj), indent=indent) + "\n"
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


# --------------------------------------------------------------------------------------------
# VTU series


def _check_cells(cells: Mapping[str, np.ndarray], n_points: int, where: str) -> tuple[str, np.ndarray]:
    if len(cells) != 1:
        raise ValueError(f"{where}: cells must hold exactly one of {sorted(_CELL_NODES)}, got {sorted(cells)}")
    ((kind, conn),) = cells.items()
    if kind not in _CELL_NODES:
        raise ValueError(f"{where}: cell type {kind!r} is not one of {sorted(_CELL_NODES)}")
    conn = np.asarray(conn)
    k = _CELL_NODES[kind]
    if conn.ndim != 2 or conn.shape[0] != k or not np.issubdtype(conn.dtype, np.integer):
        raise ValueError(
            f"{where}: {kind} connectivity must be an integer array ({k}, E), got {conn.dtype} {conn.shape}"
        )
    if conn.size and (conn.min() < 0 or conn.max() >= n_points):
        raise ValueError(f"{where}: {kind} connectivity refers to nodes outside 0..{n_points - 1}")
    return kind, conn


def _check_points(x: np.ndarray, n_points: int | None, where: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] != 3 or (n_points is not None and x.shape[1] != n_points):
        want = "(3, N)" if n_points is None else f"(3, {n_points})"
        raise ValueError(f"{where}: positions must have shape {want}, got {x.shape}")
    return x


def _to_file_layout(values: np.ndarray, n: int, what: str) -> np.ndarray:
    """``(n,)`` stays; ``(k, n)`` becomes ``(n, k)``."""
    values = np.asarray(values)
    if values.ndim == 1 and values.shape[0] == n:
        return values
    if values.ndim == 2 and values.shape[1] == n:
        return np.ascontiguousarray(values.T)
    raise ValueError(f"{what} must have shape ({n},) or (k, {n}), got {values.shape}")


def _from_file_layout(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values)
    return values if values.ndim == 1 else np.ascontiguousarray(values.T)


class FrameWriter:
    """A VTU frame series with a ParaView ``.pvd`` index, one per layer (flesh and skin apart).

    ``FrameWriter(out_dir, "skin", surface.points, {"triangle": surface.triangles})`` then
    ``write(frame, t, x, point_data={"velocity": v}, cell_data={"stretch": s})`` writes
    ``out_dir/skin.0007.vtu`` (meshio, zlib-compressed binary) and rewrites ``out_dir/skin.pvd``,
    each atomically, so after every frame the series on disk is complete and readable.

    Parameters
    ----------
    out_dir : path
        Directory of the series (created if missing).
    name : str
        File stem: frames are ``name.{frame:04d}.vtu``, the index ``name.pvd``.
    points_rest : ndarray (3, N), m
        Rest positions; fix the node count N.
    cells : {"tetra": (4, E)} or {"triangle": (3, T)}
        The connectivity, the same for every frame.
    append : bool
        Keep the entries of an existing ``name.pvd`` (resuming a run); a frame written again
        replaces its entry. Otherwise the index starts empty.
    """

    def __init__(
        self,
        out_dir: PathLike,
        name: str,
        points_rest: np.ndarray,
        cells: Mapping[str, np.ndarray],
        append: bool = False,
    ):
        if not name or os.sep in name or (os.altsep and os.altsep in name):
            raise ValueError(f"FrameWriter: name must be a plain file stem, got {name!r}")
        self.out_dir = Path(out_dir)
        self.name = name
        #: Rest positions (3, N), m.
        self.points_rest = _check_points(points_rest, None, f"FrameWriter {name!r}")
        n = self.points_rest.shape[1]
        self.cell_type, conn = _check_cells(cells, n, f"FrameWriter {name!r}")
        self._cells_file = [(self.cell_type, np.ascontiguousarray(conn.T, dtype=np.int64))]
        self.out_dir.mkdir(parents=True, exist_ok=True)
        #: Path of the ``.pvd`` index.
        self.pvd_path = self.out_dir / f"{name}.pvd"
        self._entries: dict[int, tuple[float, str]] = {}
        if append and self.pvd_path.exists():
            for t, path in read_series(self.pvd_path):
                frame = _frame_of(path.name, name)
                if frame is not None:
                    self._entries[frame] = (t, path.name)
        self._closed = False

    @property
    def n_points(self) -> int:
        return self.points_rest.shape[1]

    def frame_path(self, frame_index: int) -> Path:
        """``out_dir/name.{frame:04d}.vtu``."""
        return self.out_dir / f"{self.name}.{int(frame_index):04d}.vtu"

    def write(
        self,
        frame_index: int,
        t: float,
        x: np.ndarray,
        point_data: Mapping[str, np.ndarray] | None = None,
        cell_data: Mapping[str, np.ndarray] | None = None,
    ) -> Path:
        """Write frame ``frame_index`` at time ``t`` (s) with positions ``x`` (3, N), m.

        ``point_data`` values are ``(N,)`` or ``(k, N)`` (velocity ``(3, N)`` is stored as an
        ``(N, 3)`` vector field); ``cell_data`` values ``(E,)`` or ``(k, E)``. Returns the VTU path.
        """
        import meshio

        if self._closed:
            raise ValueError(f"FrameWriter {self.name!r} is closed")
        where = f"FrameWriter {self.name!r} frame {frame_index}"
        x = _check_points(x, self.n_points, where)
        n_cells = self._cells_file[0][1].shape[0]
        pdata = {
            key: _to_file_layout(val, self.n_points, f"{where}: point_data[{key!r}]")
            for key, val in (point_data or {}).items()
        }
        cdata = {
            key: [_to_file_layout(val, n_cells, f"{where}: cell_data[{key!r}]")]
            for key, val in (cell_data or {}).items()
        }
        mesh = meshio.Mesh(np.ascontiguousarray(x.T), self._cells_file, point_data=pdata, cell_data=cdata)
        path = self.frame_path(frame_index)
        atomic_write(path, lambda tmp: meshio.write(tmp, mesh, file_format="vtu"))
        self._entries[int(frame_index)] = (float(t), path.name)
        self._write_index()
        return path

    def _write_index(self) -> None:
        root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
        collection = ET.SubElement(root, "Collection")
        for frame in sorted(self._entries):
            t, file = self._entries[frame]
            ET.SubElement(collection, "DataSet", timestep=repr(t), group="", part="0", file=file)
        ET.indent(root)
        text = '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
        atomic_write(self.pvd_path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))

    def close(self) -> None:
        """Finish the series (the index is already current after every frame)."""
        if not self._closed:
            self._write_index()
            self._closed = True

    def __enter__(self) -> FrameWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _frame_of(file_name: str, stem: str) -> int | None:
    prefix, suffix = stem + ".", ".vtu"
    middle = file_name[len(prefix) : -len(suffix)]
    if file_name.startswith(prefix) and file_name.endswith(suffix) and middle.isdigit():
        return int(middle)
    return None


def read_series(pvd_path: PathLike) -> list[tuple[float, Path]]:
    """The ``(time s, file path)`` entries of a ``.pvd`` index, in file order.

    Paths are resolved against the index's directory.
    """
    pvd_path = Path(pvd_path)
    try:
        root = ET.parse(pvd_path).getroot()
    except ET.ParseError as err:
        raise ValueError(f"{pvd_path}: not a ParaView collection: {err}") from err
    out = []
    for item in root.iter("DataSet"):
        if "file" not in item.attrib:
            raise ValueError(f"{pvd_path}: a DataSet has no 'file' attribute")
        out.append((float(item.get("timestep", "0")), pvd_path.parent / item.get("file")))
    return out


def read_frame(path: PathLike) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Read one frame written by :class:`FrameWriter` (or any single-cell-type mesh file).

    Returns ``(x (3, N) m, point_data, cell_data)`` in the library's layout: fields ``(N,)`` /
    ``(k, N)`` and ``(E,)`` / ``(k, E)`` (cell blocks of one field are concatenated).
    """
    import meshio

    mesh = meshio.read(os.fspath(path))
    x = np.ascontiguousarray(np.asarray(mesh.points, dtype=np.float64).T)
    point_data = {key: _from_file_layout(val) for key, val in mesh.point_data.items()}
    cell_data = {
        key: _from_file_layout(np.concatenate([np.asarray(b) for b in blocks], axis=0))
        for key, blocks in mesh.cell_data.items()
    }
    return x, point_data, cell_data


# --------------------------------------------------------------------------------------------
# USD


def _pxr():
    try:
        from pxr import Gf, Sdf, Tf, Usd, UsdGeom, Vt
    except ImportError as err:
        raise ImportError(f"USD output needs usd-core, which is not installed: {USD_INSTALL_HINT}") from err
    return Gf, Sdf, Tf, Usd, UsdGeom, Vt


class _UsdPrim:
    """One prim of a :class:`UsdWriter`: its schema object and how library arrays map onto it."""

    def __init__(self, geom, kind: str, n_points: int, n_cells: int, node_map: np.ndarray | None):
        self.geom = geom
        self.kind = kind  # "TetMesh" or "Mesh"
        self.n_points = n_points  # library nodes
        self.n_cells = n_cells
        self.node_map = node_map  # nodes written (boundary surface of a tet mesh), or None
        self.primvars: dict[str, tuple[Any, tuple]] = {}

    def select(self, values: np.ndarray) -> np.ndarray:
        return values if self.node_map is None else values[..., self.node_map]


class UsdWriter:
    """One binary ``.usdc`` stage holding time-sampled meshes (skin and flesh), saved atomically.

    ::

        with UsdWriter(run_dir / "cache.usdc", fps=24) as usd:
            usd.add_mesh("skin", skin.points, {"triangle": skin.triangles})
            usd.add_mesh("flesh", mesh.p, {"tetra": mesh.t})
            for frame, ...:
                usd.write(frame, {"skin": xs, "flesh": xf},
                          {"skin": {"tracking_offset": d, "stretch_excess": e}})

    Prims are ``/skinsim/<name>``: a ``UsdGeom.Mesh`` (triangles, no subdivision, right handed,
    normals outward) for a surface; for tets a ``UsdGeom.TetMesh`` with its
    ``surfaceFaceVertexIndices`` authored, or, when this ``pxr`` has no ``TetMesh`` (or
    ``as_surface=True``), a ``UsdGeom.Mesh`` of the boundary surface (its vertices a subset of the
    nodes). The un-timed ``points`` are the rest positions; every :meth:`write` adds a time sample at
    time code = frame index of ``points``, ``extent`` and the primvars. The stage has
    ``timeCodesPerSecond = framesPerSecond = fps``, start/end time codes the first/last frame written,
    ``metersPerUnit = 1`` (SI) and ``upAxis`` = ``up_axis``.

    The stage lives in memory; :meth:`save` (and :meth:`close`, and leaving a ``with`` block without
    an exception) exports it to a temporary ``.usdc`` beside ``path`` and renames it over ``path``.
    Needs usd-core (``pip install "skinsim[usd]"``).

    Parameters
    ----------
    path : path
        The ``.usdc`` file.
    fps : float
        Frames per second of the time codes.
    up_axis : "Y" or "Z"
        The stage's up axis (the library is axis-agnostic; our procedural scenes use z).
    """

    ROOT = "/skinsim"

    def __init__(self, path: PathLike, fps: float = 24.0, up_axis: str = "Z"):
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
        self.path = Path(path)
        if self.path.suffix.lower() != ".usdc":
            raise ValueError(f"UsdWriter: {self.path} must end in .usdc (binary crate)")
        if not fps > 0:
            raise ValueError(f"UsdWriter: fps must be > 0, got {fps}")
        if up_axis not in ("Y", "Z"):
            raise ValueError(f"UsdWriter: up_axis must be 'Y' or 'Z', got {up_axis!r}")
        self.fps = float(fps)
        self.stage = Usd.Stage.CreateInMemory()
        self.stage.SetTimeCodesPerSecond(self.fps)
        self.stage.SetFramesPerSecond(self.fps)
        UsdGeom.SetStageMetersPerUnit(self.stage, 1.0)
        UsdGeom.SetStageUpAxis(self.stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
        root = UsdGeom.Xform.Define(self.stage, self.ROOT)
        self.stage.SetDefaultPrim(root.GetPrim())
        self._prims: dict[str, _UsdPrim] = {}
        self._frames: list[int] = []
        self._closed = False

    # -- topology ------------------------------------------------------------------------------
    def add_mesh(
        self, name: str, points_rest: np.ndarray, cells: Mapping[str, np.ndarray], as_surface: bool = False
    ) -> str:
        """Add the prim ``/skinsim/<name>`` with rest positions (3, N) m and fixed connectivity.

        ``cells`` is ``{"triangle": (3, T)}`` or ``{"tetra": (4, E)}`` (positively oriented tets).
        Returns the prim path.
        """
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
        where = f"UsdWriter.add_mesh {name!r}"
        if self._frames:
            raise ValueError(f"{where}: add every mesh before the first write()")
        if not Tf.IsValidIdentifier(name):
            raise ValueError(f"{where}: the name must be a valid USD identifier")
        if name in self._prims:
            raise ValueError(f"{where}: a mesh of that name exists")
        X = _check_points(points_rest, None, where)
        kind, conn = _check_cells(cells, X.shape[1], where)
        prim_path = f"{self.ROOT}/{name}"
        tet_schema = hasattr(UsdGeom, "TetMesh") and not as_surface
        if kind == "tetra" and tet_schema:
            geom = UsdGeom.TetMesh.Define(self.stage, prim_path)
            geom.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
            geom.CreateTetVertexIndicesAttr(Vt.Vec4iArray.FromNumpy(np.ascontiguousarray(conn.T, dtype=np.int32)))
            surface = boundary_surface(_tet_mesh(X, conn))
            faces = surface.node_map[surface.triangles]
            geom.CreateSurfaceFaceVertexIndicesAttr(
                Vt.Vec3iArray.FromNumpy(np.ascontiguousarray(faces.T, dtype=np.int32))
            )
            entry = _UsdPrim(geom, "TetMesh", X.shape[1], conn.shape[1], None)
        else:
            node_map = None
            if kind == "tetra":
                surface = boundary_surface(_tet_mesh(X, conn))
                node_map, conn = surface.node_map, surface.triangles
            geom = UsdGeom.Mesh.Define(self.stage, prim_path)
            geom.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
            geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(conn.shape[1], 3, dtype=np.int32)))
            geom.CreateFaceVertexIndicesAttr(
                Vt.IntArray.FromNumpy(np.ascontiguousarray(conn.T, dtype=np.int32).reshape(-1))
            )
            entry = _UsdPrim(geom, "Mesh", X.shape[1], conn.shape[1] if kind == "triangle" else -1, node_map)
        points = entry.select(X)
        geom.CreatePointsAttr(_vec3f(points))
        geom.CreateExtentAttr(_extent(points))
        self._prims[name] = entry
        return prim_path

    # -- frames --------------------------------------------------------------------------------
    def write(
        self,
        frame: int,
        x: np.ndarray | Mapping[str, np.ndarray],
        primvars: Mapping[str, Any] | None = None,
        cell_primvars: Mapping[str, Any] | None = None,
    ) -> None:
        """Add time samples at time code ``frame``.

        ``x`` maps mesh names to positions (3, N) m (a bare array is allowed when the stage holds a
        single mesh). ``primvars`` maps mesh names to ``{primvar: (N,) or (k, N)}`` per-node values
        (``vertex`` interpolation; a flat ``{primvar: array}`` with a bare ``x``); ``cell_primvars``
        the same with ``(E,)`` / ``(k, E)`` per-cell values (``uniform``). Values are stored as
        32-bit floats (``float[]``, ``float2[]``, ``vector3f[]``), ints as ``int[]``.
        """
        if self._closed:
            raise ValueError("UsdWriter is closed")
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
        if isinstance(x, np.ndarray):
            if len(self._prims) != 1:
                raise ValueError("UsdWriter.write: with several meshes, pass x as {name: (3, N)}")
            (only,) = self._prims
            x = {only: x}
            primvars = None if primvars is None else {only: primvars}
            cell_primvars = None if cell_primvars is None else {only: cell_primvars}
        unknown = set(x) - set(self._prims)
        for group in (primvars, cell_primvars):
            unknown |= set(group or {}) - set(self._prims)
        if unknown:
            raise ValueError(f"UsdWriter.write: no mesh named {sorted(unknown)}; meshes are {sorted(self._prims)}")
        code = Usd.TimeCode(int(frame))
        for name, positions in x.items():
            entry = self._prims[name]
            where = f"UsdWriter.write frame {frame} mesh {name!r}"
            points = entry.select(_check_points(positions, entry.n_points, where))
            entry.geom.GetPointsAttr().Set(_vec3f(points), code)
            entry.geom.GetExtentAttr().Set(_extent(points), code)
        for group, interpolation in ((primvars, "vertex"), (cell_primvars, "uniform")):
            for name, fields in (group or {}).items():
                entry = self._prims[name]
                for key, values in fields.items():
                    self._set_primvar(entry, name, key, values, interpolation, code, frame)
        if int(frame) not in self._frames:
            self._frames.append(int(frame))
        self.stage.SetStartTimeCode(min(self._frames))
        self.stage.SetEndTimeCode(max(self._frames))

    def _set_primvar(self, entry: _UsdPrim, mesh: str, key: str, values, interpolation: str, code, frame: int) -> None:
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
        where = f"UsdWriter.write frame {frame} mesh {mesh!r} primvar {key!r}"
        if not Tf.IsValidIdentifier(key):
            raise ValueError(f"{where}: not a valid USD identifier")
        if interpolation == "vertex":
            values = entry.select(_to_file_layout(values, entry.n_points, where).T).T
        else:
            if entry.n_cells < 0:
                raise ValueError(
                    f"{where}: per-tet values need a TetMesh prim (this mesh is written as its boundary surface)"
                )
            values = _to_file_layout(values, entry.n_cells, where)
        integer = np.issubdtype(values.dtype, np.integer) or values.dtype == bool
        width = 1 if values.ndim == 1 else values.shape[1]
        types = {1: ("IntArray", Vt.IntArray, np.int32) if integer else ("FloatArray", Vt.FloatArray, np.float32)}
        if not integer:
            types[2] = ("Float2Array", Vt.Vec2fArray, np.float32)
            types[3] = ("Vector3fArray", Vt.Vec3fArray, np.float32)
        if width not in types:
            raise ValueError(
                f"{where}: {'integer' if integer else 'float'} values with {width} "
                f"components are not supported (use {sorted(types)})"
            )
        type_name, array_type, dtype = types[width]
        signature = (type_name, interpolation)
        if key not in entry.primvars:
            api = UsdGeom.PrimvarsAPI(entry.geom.GetPrim())
            primvar = api.CreatePrimvar(
                key, getattr(Sdf.ValueTypeNames, type_name), getattr(UsdGeom.Tokens, interpolation)
            )
            entry.primvars[key] = (primvar, signature)
        primvar, first = entry.primvars[key]
        if first != signature:
            raise ValueError(f"{where}: was {first}, now {signature}")
        primvar.Set(array_type.FromNumpy(np.ascontiguousarray(values, dtype=dtype)), code)

    # -- output --------------------------------------------------------------------------------
    def save(self) -> Path:
        """Export the stage as it is now to ``path`` (temporary ``.usdc``, then rename)."""
        layer = self.stage.GetRootLayer()

        def export(tmp: Path) -> None:
            if not layer.Export(os.fspath(tmp)):
                raise OSError(f"UsdWriter: exporting the stage to {tmp} failed")

        return atomic_write(self.path, export)

    def close(self) -> None:
        """Save the stage and stop accepting frames."""
        if not self._closed:
            self.save()
            self._closed = True

    def __enter__(self) -> UsdWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self._closed = True  # keep the last saved file rather than a partly written frame


def _tet_mesh(X: np.ndarray, tets: np.ndarray):
    import skfem

    return skfem.MeshTet1(np.ascontiguousarray(X), np.ascontiguousarray(tets))


def _vec3f(points: np.ndarray):
    Vt = _pxr()[5]
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points.T, dtype=np.float32))


def _extent(points: np.ndarray):
    Vt = _pxr()[5]
    lo, hi = (points.min(axis=1), points.max(axis=1)) if points.size else (np.zeros(3),) * 2
    return Vt.Vec3fArray.FromNumpy(np.array([lo, hi], dtype=np.float32))


def _open_stage(path: PathLike):
    Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such USD file")
    stage = Usd.Stage.Open(path)
    stage.GetRootLayer().Reload()  # the layer registry may hold an older version of this file
    return stage


def _prim(stage, path, prim_path: str):
    prim = stage.GetPrimAtPath(prim_path)
    if not prim.IsValid():
        raise ValueError(f"{path}: no prim {prim_path!r}")
    return prim


def read_usd_points(path: PathLike, prim_path: str) -> dict[float, np.ndarray]:
    """The time samples of a prim's ``points``: ``{time code: (3, N) m}`` (float64 of float32 data).

    Time codes are frame indices for stages written by :class:`UsdWriter` (seconds = code / fps).
    """
    Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
    stage = _open_stage(path)
    attr = UsdGeom.PointBased(_prim(stage, path, prim_path)).GetPointsAttr()
    return {
        float(code): np.asarray(attr.Get(code), dtype=np.float64).reshape(-1, 3).T.copy()
        for code in attr.GetTimeSamples()
    }


def read_usd_primvars(path: PathLike, prim_path: str) -> dict[str, dict[float, np.ndarray]]:
    """A prim's time-sampled primvars: ``{name: {time code: (N,) or (k, N)}}``."""
    Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
    stage = _open_stage(path)
    api = UsdGeom.PrimvarsAPI(_prim(stage, path, prim_path))
    out = {}
    for primvar in api.GetPrimvars():
        if not primvar.HasAuthoredValue():
            continue  # schema fallbacks such as displayColor
        attr = primvar.GetAttr()
        out[primvar.GetPrimvarName()] = {
            float(code): _from_file_layout(np.asarray(attr.Get(code))) for code in attr.GetTimeSamples()
        }
    return out
