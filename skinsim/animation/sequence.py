"""Cached mesh sequences: :class:`MeshSequence`, node positions over time from arrays, files or USD.

A cache is interpolated by the cubic Hermite splines of :mod:`skinsim.animation.base`. It reads one
mesh file per frame with meshio (:meth:`MeshSequence.from_files`) or the time-sampled points of a USD
prim with ``pxr`` directly (:meth:`MeshSequence.from_usd`), so the animation layer needs nothing from
the cache writers of :mod:`skinsim.io`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np

from ..readers import read_with
from .base import (
    Animation,
    AnimationError,
    _check_positions,
    _check_time,
    _check_times,
    _hermite,
    _list,
    _readonly,
    _segment,
)


def triangulate_polygons(counts, indices, where: str) -> np.ndarray:
    """USD polygons (``faceVertexCounts``, ``faceVertexIndices``) as triangles (3, T), fan-triangulated."""
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    if counts.size == 0 or counts.min() < 3 or counts.sum() != indices.size:
        raise AnimationError(f"{where}: bad faceVertexCounts / faceVertexIndices")
    if np.all(counts == 3):
        return indices.reshape(-1, 3).T
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = [
        (indices[s], indices[s + k], indices[s + k + 1])
        for s, n in zip(starts, counts, strict=True)
        for k in range(1, n - 1)
    ]
    return np.array(tris, dtype=np.int64).T


# --------------------------------------------------------------------------------------------------
# Cached mesh sequences
# --------------------------------------------------------------------------------------------------


class MeshSequence(Animation):
    """A cache of animated node positions, interpolated by C¹ cubic Hermite (Catmull-Rom) splines.

    Args:
        frames: (F, 3, N), m.
        times: (F,) s, strictly increasing.
        rest_positions: (3, N), m; default ``frames[0]``.
        cells: optional connectivity, ``{cell_type: (n_vertices, n_cells) int}`` (skfem layout), e.g.
            ``{"tetra": (4, E)}`` or ``{"triangle": (3, T)}``; carried along for the scene.

    Attributes:
        frames: (F, 3, N) float64, m, read-only.
        times: (F,) float64, s, read-only.
        cells: dict of (n_vertices, n_cells) int arrays.

    Positions hit every frame exactly, velocities are the spline's derivative (zero at the first and
    last frame), and the sequence holds still before the first and after the last frame.
    """

    def __init__(self, frames, times, rest_positions=None, cells=None):
        frames = np.asarray(frames, dtype=float)
        if frames.ndim != 3 or frames.shape[1] != 3 or frames.shape[0] == 0:
            raise AnimationError(f"MeshSequence: frames must have shape (F, 3, N), got {frames.shape}")
        times = _check_times("MeshSequence", times)
        if times.size != frames.shape[0]:
            raise AnimationError(f"MeshSequence: {frames.shape[0]} frames but {times.size} times")
        for f in range(frames.shape[0]):
            bad = np.flatnonzero(~np.all(np.isfinite(frames[f]), axis=0))
            if bad.size:
                raise AnimationError(f"MeshSequence: frame {f} has NaN or inf coordinates at node(s) {_list(bad)}")
        if rest_positions is None:
            X = frames[0]
        else:
            X = _check_positions("MeshSequence: rest_positions", rest_positions)
        if X.shape != frames.shape[1:]:
            raise AnimationError(f"MeshSequence: rest_positions has shape {X.shape}, frames have {frames.shape[1:]}")
        self.frames = _readonly(frames)
        self.times = _readonly(times)
        self._X = _readonly(X)
        self.cells = {k: np.asarray(v, dtype=np.int64) for k, v in (cells or {}).items()}

    def _tangent(self, k):
        """Catmull-Rom tangent at frame ``k`` (3, N), m/s; zero at the ends."""
        if k == 0 or k == len(self.times) - 1:
            return np.zeros(self.frames.shape[1:])
        return (self.frames[k + 1] - self.frames[k - 1]) / (self.times[k + 1] - self.times[k - 1])

    def _evaluate(self, t, derivative):
        t = _check_time(t)
        times, P = self.times, self.frames
        if t <= times[0] or t >= times[-1]:
            return np.zeros(P.shape[1:]) if derivative else P[0 if t <= times[0] else -1].copy()
        k, s, dt = _segment(times, t)
        h, dh = _hermite(s)
        c00, c10, c01, c11 = [d / dt for d in dh] if derivative else h
        m0, m1 = self._tangent(k), self._tangent(k + 1)
        return c00 * P[k] + c10 * dt * m0 + c01 * P[k + 1] + c11 * dt * m1

    def positions(self, t):
        return self._evaluate(t, derivative=False)

    def velocities(self, t):
        return self._evaluate(t, derivative=True)

    @property
    def rest_positions(self):
        return self._X

    @property
    def duration(self):
        return float(self.times[-1])

    @classmethod
    def from_files(
        cls,
        paths: Sequence[str | os.PathLike],
        fps: float,
        start_time: float = 0.0,
        rest_mesh=None,
        cell_types: Sequence[str] = ("tetra", "triangle"),
    ) -> MeshSequence:
        """Read one mesh per frame with meshio; frame ``i`` is at ``start_time + i / fps`` (s).

        Args:
            paths: one file per frame, in order.
            fps: frames per second (1/s), finite and > 0.
            start_time: time of frame 0, s.
            rest_mesh: the bind pose, a path or a ``meshio.Mesh``; default frame 0. Every frame must
                have its node count and its connectivity.
            cell_types: the cell types whose connectivity must be the same in every frame (those
                present in the reference mesh are compared).

        Raises:
            AnimationError naming the file and the frame index: missing or unreadable file, node count
            or connectivity different from the reference, NaN coordinates; or naming ``fps``.
        """
        import meshio

        fps = float(fps)
        if not (math.isfinite(fps) and fps > 0):
            raise AnimationError(f"MeshSequence.from_files: fps must be finite and > 0 (1/s), got {fps}")
        start_time = _check_time(start_time)
        paths = [os.fspath(p) for p in paths]
        if not paths:
            raise AnimationError("MeshSequence.from_files: no files given")

        def read(path, what):
            # meshio raises many types, and calls sys.exit on some files: name the file and frame
            mesh = read_with(meshio.read, path, lambda problem: AnimationError(f"{what}: {path!r}: {problem}"))
            pts = np.asarray(mesh.points, dtype=float)
            if pts.ndim != 2 or pts.shape[1] != 3:
                raise AnimationError(f"{what}: {path!r} points must be 3-D, got shape {pts.shape}")
            bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
            if bad.size:
                raise AnimationError(f"{what}: {path!r} has NaN or inf coordinates at node(s) {_list(bad)}")
            cells = {k: np.asarray(v) for k, v in mesh.cells_dict.items() if k in cell_types}
            return pts, cells

        if rest_mesh is None:
            ref_name = "frame 0"
            ref_pts, ref_cells = read(paths[0], "frame 0")
        elif isinstance(rest_mesh, meshio.Mesh):
            ref_name = "the rest mesh"
            ref_pts = np.asarray(rest_mesh.points, dtype=float)
            if ref_pts.ndim != 2 or ref_pts.shape[1] != 3 or not np.all(np.isfinite(ref_pts)):
                raise AnimationError("MeshSequence.from_files: rest_mesh points must be finite and 3-D")
            ref_cells = {k: np.asarray(v) for k, v in rest_mesh.cells_dict.items() if k in cell_types}
        else:
            ref_name = f"the rest mesh {os.fspath(rest_mesh)!r}"
            ref_pts, ref_cells = read(os.fspath(rest_mesh), "rest mesh")

        frames = np.empty((len(paths), 3, ref_pts.shape[0]))
        for i, path in enumerate(paths):
            if i == 0 and rest_mesh is None:
                pts, cells = ref_pts, ref_cells
            else:
                pts, cells = read(path, f"frame {i}")
            if pts.shape[0] != ref_pts.shape[0]:
                raise AnimationError(f"frame {i}: {path!r} has {pts.shape[0]} nodes, {ref_name} has {ref_pts.shape[0]}")
            for kind, ref in ref_cells.items():
                if kind not in cells or not np.array_equal(cells[kind], ref):
                    raise AnimationError(f"frame {i}: {path!r} has a {kind!r} connectivity different from {ref_name}")
            frames[i] = pts.T
        times = start_time + np.arange(len(paths)) / fps
        cells = {k: v.T for k, v in ref_cells.items()}
        return cls(frames, times, rest_positions=ref_pts.T, cells=cells)

    @classmethod
    def from_usd(cls, path: str | os.PathLike, prim_path: str, rest_time: float | None = None) -> MeshSequence:
        """Read the time-sampled ``points`` of a ``UsdGeom.Mesh`` or ``UsdGeom.TetMesh`` prim.

        Times (s) are the time codes divided by the stage's time codes per second. The rest pose is the
        default (un-timed) value of ``points`` if authored, else the sample at time code ``rest_time``
        (default the first). The topology (``faceVertexIndices`` / ``tetVertexIndices``) must not change
        over the samples. Needs ``usd-core`` (``pip install usd-core``).

        Raises:
            AnimationError naming the file and the time sample: missing file or prim, no points, a
            sample with a different node count, NaN, or changed topology.
        """
        try:
            from pxr import Usd, UsdGeom
        except ImportError as err:
            raise ImportError("MeshSequence.from_usd needs usd-core: pip install usd-core") from err
        path = os.fspath(path)
        stage = read_with(
            lambda p: Usd.Stage.Open(str(p)),
            path,
            lambda problem: AnimationError(f"MeshSequence.from_usd: {path!r}: {problem}"),
        )
        prim = stage.GetPrimAtPath(prim_path)
        if not prim.IsValid():
            raise AnimationError(f"MeshSequence.from_usd: {path!r} has no prim {prim_path!r}")
        if prim.IsA(UsdGeom.TetMesh):
            geom, kind = UsdGeom.TetMesh(prim), "tetra"
            topo_attr = geom.GetTetVertexIndicesAttr()
        elif prim.IsA(UsdGeom.Mesh):
            geom, kind = UsdGeom.Mesh(prim), "triangle"
            topo_attr = geom.GetFaceVertexIndicesAttr()
        else:
            raise AnimationError(
                f"MeshSequence.from_usd: {path!r} prim {prim_path!r} is a {prim.GetTypeName()!r}, not a Mesh or TetMesh"
            )
        points_attr = geom.GetPointsAttr()
        codes = list(points_attr.GetTimeSamples())
        default = points_attr.Get(Usd.TimeCode.Default())
        if not codes and default is None:
            raise AnimationError(f"MeshSequence.from_usd: {path!r} prim {prim_path!r} has no points")
        per_second = stage.GetTimeCodesPerSecond()

        def points_at(code, what):
            value = points_attr.Get(Usd.TimeCode.Default() if code is None else code)
            pts = np.zeros((0, 3)) if value is None else np.asarray(value, dtype=float).reshape(-1, 3)
            bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
            if bad.size:
                raise AnimationError(f"{path!r} {prim_path}: {what} has NaN or inf points at node(s) {_list(bad)}")
            return pts

        def topology_at(code):
            value = topo_attr.Get(Usd.TimeCode.Default() if code is None else code)
            return None if value is None else np.asarray(value, dtype=np.int64).reshape(-1)

        codes_or_default = codes if codes else [None]
        ref_topo = topology_at(codes_or_default[0])
        if default is not None:
            rest = points_at(None, "the default (rest) value")
        else:
            rest_code = codes[0] if rest_time is None else float(rest_time)
            rest = points_at(rest_code, f"time sample {rest_code:g}")
        frames = np.empty((len(codes_or_default), 3, rest.shape[0]))
        for i, code in enumerate(codes_or_default):
            what = "the default value" if code is None else f"time sample {code:g} (frame {i})"
            pts = points_at(code, what)
            if pts.shape[0] != rest.shape[0]:
                raise AnimationError(
                    f"{path!r} {prim_path}: {what} has {pts.shape[0]} points, the rest pose has {rest.shape[0]}"
                )
            topo = topology_at(code)
            if (topo is None) != (ref_topo is None) or not np.array_equal(topo, ref_topo):
                raise AnimationError(f"{path!r} {prim_path}: {what} has a topology different from the first sample")
            frames[i] = pts.T
        times = np.array([0.0 if c is None else c / per_second for c in codes_or_default])
        cells = {}
        if ref_topo is not None:
            if kind == "tetra":
                cells["tetra"] = ref_topo.reshape(-1, 4).T
            else:
                counts = geom.GetFaceVertexCountsAttr().Get()
                if counts is not None:
                    cells["triangle"] = triangulate_polygons(counts, ref_topo, f"{path!r} {prim_path}")
        return cls(frames, times, rest_positions=rest.T, cells=cells)
