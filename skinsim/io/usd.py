"""USD stages (usd-core): time-sampled skin and flesh meshes with their primvars, saved atomically,
and read back; for long shots, one stage assembled from per-chunk layers with USD value clips.

``usd-core`` is an optional extra (``pip install "skinsim[usd]"``): ``pxr`` is imported only when a
function of this module is called. Touches only the files it is asked to write or read.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np

from ..atomic import PathLike, atomic_write
from ..mesh import boundary_surface
from ..readers import read_with
from .layout import _check_cells, _check_points, _from_file_layout, _to_file_layout

__all__ = ["UsdWriter", "read_usd_points", "read_usd_primvars", "USD_INSTALL_HINT"]

#: What to tell a user whose Python has no ``pxr``.
USD_INSTALL_HINT = 'pip install "skinsim[usd]"  (or: pip install usd-core)'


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

    With ``chunk_frames = C`` (a long shot) the time samples of codes ``[iC, (i+1)C)`` go to their own
    layer ``<stem>/chunk.NNNN.usdc`` (NNNN = i) and ``path`` is a small stage that sublayers
    ``<stem>/topology.usdc`` (the prims, their topology, the rest ``points`` and the primvars'
    declarations) and assembles the chunks with value clips (``Usd.ClipsAPI`` on ``/skinsim``: asset
    paths, active clip per chunk, identity clip times, the manifest ``<stem>/manifest.usda``), so a
    reader (usdview, Houdini, :func:`read_usd_points`) sees one animated stage. Only the chunk being
    written lives in memory and is saved by :meth:`save`, so the cost of a frame and the memory do
    not grow with the shot. Frames then come in chunk order (a later chunk never goes back);
    :meth:`resume` continues a stage on disk.

    Parameters
    ----------
    path : path
        The ``.usdc`` file.
    fps : float
        Frames per second of the time codes.
    up_axis : "Y" or "Z"
        The stage's up axis (the library is axis-agnostic; our procedural scenes use z).
    chunk_frames : int or None
        Frames per chunk layer (None: one stage holding every sample).
    """

    ROOT = "/skinsim"

    def __init__(self, path: PathLike, fps: float = 24.0, up_axis: str = "Z", chunk_frames: int | None = None):
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
        self.path = Path(path)
        if self.path.suffix.lower() != ".usdc":
            raise ValueError(f"UsdWriter: {self.path} must end in .usdc (binary crate)")
        if not fps > 0:
            raise ValueError(f"UsdWriter: fps must be > 0, got {fps}")
        if up_axis not in ("Y", "Z"):
            raise ValueError(f"UsdWriter: up_axis must be 'Y' or 'Z', got {up_axis!r}")
        if chunk_frames is not None and int(chunk_frames) < 1:
            raise ValueError(f"UsdWriter: chunk_frames must be >= 1, got {chunk_frames}")
        self.fps = float(fps)
        self.up_axis = up_axis
        self.chunk_frames = None if chunk_frames is None else int(chunk_frames)
        self.chunk_dir = self.path.with_suffix("")  # frames.usdc -> frames/
        self.stage = Usd.Stage.CreateInMemory()
        self.stage.SetTimeCodesPerSecond(self.fps)
        self.stage.SetFramesPerSecond(self.fps)
        UsdGeom.SetStageMetersPerUnit(self.stage, 1.0)
        UsdGeom.SetStageUpAxis(self.stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
        root = UsdGeom.Xform.Define(self.stage, self.ROOT)
        self.stage.SetDefaultPrim(root.GetPrim())
        self._prims: dict[str, _UsdPrim] = {}
        self._codes: set[int] = set()
        self._closed = False
        self._chunk: tuple[int, Any] | None = None  # (chunk index, its Sdf layer in memory)
        self._declared = False  # topology and manifest on disk are those of the prims in memory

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
        if self._codes:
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
            faces = cast(np.ndarray, surface.node_map)[surface.triangles]  # a boundary surface maps its nodes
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
        code = int(frame)
        if self._chunk is not None and code // cast(int, self.chunk_frames) < self._chunk[0]:
            raise ValueError(f"UsdWriter.write: frame {frame} belongs to a chunk already written")
        for name, positions in x.items():
            entry = self._prims[name]
            where = f"UsdWriter.write frame {frame} mesh {name!r}"
            points = entry.select(_check_points(positions, entry.n_points, where))
            self._sample(name, "points", "Point3fArray", _vec3f(points), code)
            self._sample(name, "extent", "Float3Array", _extent(points), code)
        for group, interpolation in ((primvars, "vertex"), (cell_primvars, "uniform")):
            for name, fields in (group or {}).items():
                entry = self._prims[name]
                for key, values in fields.items():
                    self._set_primvar(entry, name, key, values, interpolation, code, frame)
        self._codes.add(code)
        self.stage.SetStartTimeCode(min(self._codes))
        self.stage.SetEndTimeCode(max(self._codes))

    def _sample(self, mesh: str, attr: str, type_name: str, value, code: int) -> None:
        """One time sample of ``/skinsim/<mesh>.<attr>``: on the stage, or in the chunk's layer."""
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
        path = Sdf.Path(f"{self.ROOT}/{mesh}.{attr}")
        if self.chunk_frames is None:
            self.stage.GetAttributeAtPath(path).Set(value, Usd.TimeCode(code))
            return
        index = code // self.chunk_frames
        if self._chunk is None or self._chunk[0] != index:
            self._chunk = (index, Sdf.Layer.CreateAnonymous(".usdc"))
        layer = self._chunk[1]
        if not layer.GetAttributeAtPath(path):
            prim = Sdf.CreatePrimInLayer(layer, path.GetPrimPath())
            Sdf.AttributeSpec(prim, attr, getattr(Sdf.ValueTypeNames, type_name))
        layer.SetTimeSample(path, float(code), value)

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
            self._declared = False
        primvar, first = entry.primvars[key]
        if first != signature:
            raise ValueError(f"{where}: was {first}, now {signature}")
        value = array_type.FromNumpy(np.ascontiguousarray(values, dtype=dtype))
        self._sample(mesh, primvar.GetAttr().GetName(), type_name, value, code)

    # -- output --------------------------------------------------------------------------------
    def save(self) -> Path:
        """Export the stage as it is now to ``path`` (temporary ``.usdc``, then rename); chunked:
        the chunk being written, the topology and manifest when they changed, then ``path``."""
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
        if self.chunk_frames is None:
            return _export(self.stage.GetRootLayer(), self.path)
        self.chunk_dir.mkdir(exist_ok=True)
        if not self._declared:
            _export(self.stage.GetRootLayer(), self.chunk_dir / "topology.usdc")
        if self._chunk is not None:
            index, layer = self._chunk
            _export(layer, self.chunk_path(index))
            if not self._declared:
                manifest = Usd.ClipsAPI.GenerateClipManifestFromLayers([layer], Sdf.Path(self.ROOT))
                _export(manifest, self.chunk_dir / "manifest.usda")
                self._declared = True
        return _export(self._clip_stage(), self.path)

    def chunk_path(self, index: int) -> Path:
        """The layer of chunk ``index`` (time codes ``[index · C, (index + 1) · C)``)."""
        return self.chunk_dir / f"chunk.{index:04d}.usdc"

    def _clip_stage(self):
        """The top-level layer: stage metadata, the topology sublayer, the chunks as value clips."""
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
        C, folder = cast(int, self.chunk_frames), self.chunk_dir.name
        layer = Sdf.Layer.CreateAnonymous(".usdc")
        layer.timeCodesPerSecond = layer.framesPerSecond = self.fps
        layer.pseudoRoot.SetInfo("metersPerUnit", 1.0)
        layer.pseudoRoot.SetInfo("upAxis", self.up_axis)
        layer.defaultPrim = self.ROOT.lstrip("/")
        layer.subLayerPaths.append(f"./{folder}/topology.usdc")
        spans: dict[int, list[int]] = {}  # chunk index -> [first, last] code written
        for code in self._codes:
            span = spans.setdefault(code // C, [code, code])
            span[0], span[1] = min(span[0], code), max(span[1], code)
        chunks = sorted(spans)
        # identity clip times at each chunk's first and last frame (one entry for a one-frame chunk:
        # two entries at one stage time would mean a jump, which USD marks with an extra sample)
        times = [(code, code) for i in chunks for code in sorted(set(spans[i]))]
        clips = {
            "assetPaths": Sdf.AssetPathArray([f"./{folder}/{self.chunk_path(i).name}" for i in chunks]),
            "primPath": self.ROOT,
            "active": Vt.Vec2dArray([(float(spans[i][0]), float(n)) for n, i in enumerate(chunks)]),
            "times": Vt.Vec2dArray([(float(a), float(b)) for a, b in times]),
            "manifestAssetPath": Sdf.AssetPath(f"./{folder}/manifest.usda"),
        }
        spec = Sdf.PrimSpec(layer, self.ROOT.lstrip("/"), Sdf.SpecifierOver)
        spec.SetInfo("clips", {"default": clips})
        if self._codes:
            layer.startTimeCode, layer.endTimeCode = float(min(self._codes)), float(max(self._codes))
        return layer

    def frame_record(self, frame: int) -> tuple[str, dict]:
        """``(chunk file relative to path's folder, {code, bytes, sha256})`` of a chunked frame's
        samples as they are in memory (what :func:`_chunk_records` reads back from the file)."""
        if self._chunk is None or self._chunk[0] != int(frame) // cast(int, self.chunk_frames):
            raise ValueError(f"UsdWriter.frame_record: frame {frame} is not in the chunk being written")
        record = _sample_digest(self._chunk[1], int(frame))
        if record is None:
            raise ValueError(f"UsdWriter.frame_record: no samples of frame {frame}")
        index = self._chunk[0]
        return f"{self.chunk_dir.name}/{self.chunk_path(index).name}", {"code": int(frame), **record}

    def resume(self, codes: Iterable[int]) -> None:
        """Continue the chunked stage on disk keeping the frames ``codes`` (already checked by the
        caller): the samples after the last of them are dropped from its chunk, which becomes the
        chunk being written, and every later chunk file is removed."""
        Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
        if self.chunk_frames is None:
            raise ValueError("UsdWriter.resume: only a chunked stage (chunk_frames) resumes")
        self._codes = {int(c) for c in codes}
        last = max(self._codes) if self._codes else None
        keep = -1 if last is None else last // self.chunk_frames
        if last is not None:
            layer = Sdf.Layer.OpenAsAnonymous(os.fspath(self.chunk_path(keep)))
            if layer is None:
                raise ValueError(f"{self.chunk_path(keep)}: missing, cannot resume the USD stage")
            for path in _attribute_paths(layer):
                for t in layer.ListTimeSamplesForPath(path):
                    if t > last:
                        layer.EraseTimeSample(path, t)
            self._chunk = (keep, layer)
        if self.chunk_dir.is_dir():
            for path in self.chunk_dir.glob("chunk.*.usdc"):
                index = path.name.split(".")[1]
                if index.isdigit() and int(index) > keep:
                    path.unlink()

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


def _export(layer, path: Path) -> Path:
    def export(tmp: Path) -> None:
        if not layer.Export(os.fspath(tmp)):
            raise OSError(f"UsdWriter: exporting the stage to {tmp} failed")

    return atomic_write(path, export)


def _attribute_paths(layer) -> list:
    paths: list = []
    layer.Traverse(layer.pseudoRoot.path, lambda p: paths.append(p) if p.IsPropertyPath() else None)
    return sorted(paths, key=str)


def _sample_digest(layer, code: int) -> dict | None:
    """``{bytes, sha256}`` of every sample a layer holds at ``code`` (attribute paths in order), or None."""
    digest, size = hashlib.sha256(), 0
    for path in _attribute_paths(layer):
        if float(code) not in layer.ListTimeSamplesForPath(path):
            continue
        data = np.ascontiguousarray(np.asarray(layer.QueryTimeSample(path, float(code))))
        digest.update(str(path).encode())
        digest.update(data.tobytes())
        size += data.nbytes
    return {"bytes": size, "sha256": digest.hexdigest()} if size else None


def _chunk_records(path: PathLike) -> dict[int, dict]:
    """``{code: {bytes, sha256}}`` of every frame in a chunk layer on disk ({} if it is missing or
    unreadable): what a resume compares with the records written with the frames."""
    Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
    try:
        layer = Sdf.Layer.OpenAsAnonymous(os.fspath(path))
    except Exception:  # a truncated or damaged crate file
        return {}
    if layer is None:
        return {}
    codes = {int(t) for p in _attribute_paths(layer) for t in layer.ListTimeSamplesForPath(p)}
    return {code: record for code in sorted(codes) if (record := _sample_digest(layer, code)) is not None}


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

    def open_(p):
        stage = Usd.Stage.Open(str(p))
        stage.Reload()  # the layer registry may hold older versions of its files (clips included)
        for prim in stage.Traverse():
            if not prim.HasAuthoredMetadata("clips"):
                continue
            for asset in Usd.ClipsAPI(prim).ComputeClipAssetPaths():
                layer = Sdf.Layer.Find(asset.resolvedPath)
                if layer is not None:
                    layer.Reload()
        return stage

    return read_with(open_, path, lambda problem: ValueError(f"{path}: {problem} (a USD stage)"))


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
