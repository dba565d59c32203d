"""Pictures of a run directory: snapshots (PNG) and the animation (GIF) of the frames on disk.

:func:`render_run` reads a run directory's frames (its VTU series or its USD stage) and its
``report.json`` (``render``: how the run is framed) and draws them with :mod:`skinsim.render`; the
runner calls it after the last frame, ``skinsim render`` on a finished run. It also holds the names
of a run directory's files that both the runner and the pictures need (the runner imports this
module, so they live here and not there).

This module reads the run directory it is given and writes only into its ``snapshots/`` folder.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from .io import UsdWriter, read_frame, read_series

__all__ = ["render_run", "read_report", "UsageError", "REPORT", "USD_FILE", "SNAPSHOTS", "GIF",
           "LAYERS", "CELL_FIELDS", "GIF_MAX_FRAMES"]

PathLike = Union[str, os.PathLike]

REPORT = "report.json"
USD_FILE = "frames.usdc"
SNAPSHOTS = "snapshots"
GIF = "animation.gif"
LAYERS = ("flesh", "skin")
#: Cell fields (the rest of a layer's fields are per point); USD needs to know which is which.
CELL_FIELDS = ("principal_stretches", "J", "stretch_excess", "active")
#: The longest GIF (frames); longer runs are sampled evenly.
GIF_MAX_FRAMES = 120

# Temporary files of this project's atomic writes (io/mesh ``.name.tmpXXXXXXXX.ext``, and
# ``state.save_checkpoint``'s ``.ckpt.*.npz``): left behind only by a killed process.
_TEMP = re.compile(r"^\..+\.tmp[0-9a-f]{8}(\.[A-Za-z0-9]+)*$|^\.ckpt\..+\.npz$")


class UsageError(ValueError):
    """The user asked for something that cannot run (unknown parameter, bad value, nothing to
    resume); the message names what is wrong. The command line exits with status 2."""


def read_report(run_dir: PathLike) -> dict:
    path = Path(run_dir) / REPORT
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise UsageError(f"{run_dir}: no {REPORT} (not a run directory)") from None
    except json.JSONDecodeError as err:
        raise UsageError(f"{path}: not a run report ({err})") from None


def _remove_temp_files(out_dir: Path) -> list[str]:
    """Delete temporaries a killed process left behind (never a finished file)."""
    removed = []
    for directory in (out_dir, out_dir / SNAPSHOTS):
        if directory.is_dir():
            for path in directory.iterdir():
                if path.is_file() and _TEMP.match(path.name):
                    path.unlink(missing_ok=True)
                    removed.append(path.name)
    return removed


# --------------------------------------------------------------------------------------------
# snapshots of a run on disk


class _RunFrames:
    """The frames of a run directory, read back from its VTU series or its USD stage."""

    def __init__(self, run_dir: Path):
        self.run_dir = run_dir
        self.series: dict[str, dict[int, tuple[float, Path]]] = {}
        self.cells: dict[str, np.ndarray] = {}
        self.usd = None
        for layer in LAYERS:
            pvd = run_dir / f"{layer}.pvd"
            if pvd.exists():
                entries = {}
                for t, path in read_series(pvd):
                    m = re.fullmatch(rf"{layer}\.(\d+)\.vtu", path.name)
                    if m and path.exists():
                        entries[int(m.group(1))] = (t, path)
                if entries:
                    self.series[layer] = entries
        if not self.series and (run_dir / USD_FILE).exists():
            self._open_usd(run_dir / USD_FILE)
        if not self.series:
            raise UsageError(f"{run_dir}: no frames (no flesh.pvd / skin.pvd with frames, "
                             f"no {USD_FILE})")
        self.layers = [layer for layer in LAYERS if layer in self.series]
        common = set.intersection(*(set(self.series[layer]) for layer in self.layers))
        self.indices = sorted(common)

    def _open_usd(self, path: Path) -> None:
        from .io import _open_stage, read_usd_points, read_usd_primvars

        stage = _open_stage(path)
        fps = stage.GetTimeCodesPerSecond()
        self.usd = {}
        for layer in LAYERS:
            prim = stage.GetPrimAtPath(f"{UsdWriter.ROOT}/{layer}")
            if not prim.IsValid():
                continue
            if prim.GetTypeName() == "TetMesh":
                conn = np.asarray(prim.GetAttribute("tetVertexIndices").Get()).reshape(-1, 4).T
            else:
                conn = np.asarray(prim.GetAttribute("faceVertexIndices").Get()).reshape(-1, 3).T
            self.cells[layer] = np.ascontiguousarray(conn, dtype=np.intp)
            points = read_usd_points(path, prim.GetPath().pathString)
            primvars = read_usd_primvars(path, prim.GetPath().pathString)
            self.usd[layer] = (points, primvars)
            self.series[layer] = {int(c) - 1: (c / fps, None) for c in points}

    def time(self, k: int) -> float:
        return self.series[self.layers[0]][k][0]

    def read(self, k: int) -> dict[str, tuple[np.ndarray, np.ndarray, dict, dict]]:
        """``{layer: (x (3, N), cells, point_data, cell_data)}`` of frame ``k``."""
        out = {}
        for layer in self.layers:
            if self.usd is not None:
                points, primvars = self.usd[layer]
                code = float(k + 1)
                fields = {name: v[code] for name, v in primvars.items() if code in v}
                point = {n: v for n, v in fields.items() if n not in CELL_FIELDS}
                cell = {n: v for n, v in fields.items() if n in CELL_FIELDS}
                out[layer] = (points[code], self.cells[layer], point, cell)
                continue
            path = self.series[layer][k][1]
            x, point, cell = read_frame(path)
            if layer not in self.cells:
                import meshio

                mesh = meshio.read(os.fspath(path))
                self.cells[layer] = np.ascontiguousarray(mesh.cells[0].data.T, dtype=np.intp)
            out[layer] = (x, self.cells[layer], point, cell)
        return out


def _face_tets(tets: np.ndarray, triangles_nodes: np.ndarray) -> np.ndarray:
    """The tet each boundary triangle (given by its tet-node ids (3, F)) belongs to."""
    n = int(tets.max()) + 1
    faces = np.concatenate([np.sort(tets[[i for i in range(4) if i != j]], axis=0)
                            for j in range(4)], axis=1)
    owner = np.tile(np.arange(tets.shape[1]), 4)
    keys = (faces[0].astype(np.int64) * n + faces[1]) * n + faces[2]
    order = np.argsort(keys)
    tri = np.sort(triangles_nodes, axis=0).astype(np.int64)
    want = (tri[0] * n + tri[1]) * n + tri[2]
    pos = np.searchsorted(keys[order], want)
    return owner[order[pos]]


_EXCESS, _SLIDING = "stretch excess", "sliding distance (m)"
#: The smallest colour range of a field: below it, the picture shows "nothing happens".
_MIN_RANGE = {_EXCESS: 0.05}


class _Pictures:
    """Layers of a frame: skin by sliding distance, flesh boundary by stretch excess, clipped
    when the run has both layers."""

    def __init__(self, source: _RunFrames, render_info: dict):
        from .render import camera_for

        self.source = source
        first = source.read(source.indices[0])
        self.surface = None
        if "flesh" in first:
            x, tets, _, _ = first["flesh"]
            import skfem

            from .mesh import boundary_surface

            surface = boundary_surface(skfem.MeshTet1(np.ascontiguousarray(x),
                                                      np.ascontiguousarray(tets), validate=False))
            self.surface = (surface.node_map, surface.triangles,
                            _face_tets(tets, surface.node_map[surface.triangles]))
        info = render_info or {}
        view, up, zoom = info.get("view", "iso"), info.get("up", "z"), info.get("zoom", 1.0)
        camera = info.get("camera")
        if camera is None:
            camera = camera_for([first[layer][0] for layer in first], view=view, zoom=zoom, up=up)
        self.camera = tuple(tuple(float(c) for c in vec) for vec in camera)
        position, focal = np.asarray(self.camera[0]), np.asarray(self.camera[1])
        normal = (position - focal) / max(np.linalg.norm(position - focal), 1e-300)
        self.clip = (tuple(focal), tuple(normal)) if len(first) > 1 else None

    def layers(self, k: int):
        from .render import Layer

        data = self.source.read(k)
        out = []
        if "flesh" in data:
            x, tets, _, cell = data["flesh"]
            excess = cell.get("stretch_excess", np.zeros(tets.shape[1]))
            if self.clip is not None:
                out.append(Layer(x, tets, cell_scalars=excess, scalar_name=_EXCESS,
                                 cmap="OrRd", clip=self.clip, show_scalar_bar=False))
            else:
                node_map, triangles, owner = self.surface
                out.append(Layer(x[:, node_map], triangles, cell_scalars=excess[owner],
                                 scalar_name=_EXCESS, cmap="OrRd"))
        if "skin" in data:
            x, triangles, point, _ = data["skin"]
            sliding = point.get("sliding_distance")
            out.append(Layer(x, triangles, scalars=sliding, scalar_name=_SLIDING,
                             cmap="viridis", clip=self.clip))
        return out


def render_run(run_dir: PathLike, frames: Optional[Sequence[int]] = None, gif: bool = False,
               size: tuple[int, int] = (800, 600)) -> list[Path]:
    """Snapshots of a run on disk: ``snapshots/frame.NNNN.png`` of ``frames`` (default: the first,
    middle and last) and, with ``gif``, ``snapshots/animation.gif``. Returns the files written.

    Raises :class:`UsageError` for a directory without frames or a frame it does not hold, and
    :class:`skinsim.render.RenderError` when off-screen rendering is unavailable.
    """
    from .render import animation_gif, render_frame

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UsageError(f"{run_dir}: no such run directory")
    try:
        report = read_report(run_dir)
    except UsageError:
        report = {}
    source = _RunFrames(run_dir)
    if not source.indices:
        raise UsageError(f"{run_dir}: no frame common to every layer")
    if frames is None:
        idx = source.indices
        frames = sorted({idx[0], idx[len(idx) // 2], idx[-1]})
    missing = [k for k in frames if k not in source.indices]
    if missing:
        raise UsageError(f"{run_dir}: no frame {missing[0]} (frames {source.indices[0]}.."
                         f"{source.indices[-1]})")
    pictures = _Pictures(source, report.get("render", {}))
    (run_dir / SNAPSHOTS).mkdir(exist_ok=True)
    _remove_temp_files(run_dir)
    case = report.get("case", run_dir.name)
    written = []
    stride = max(1, math.ceil(len(source.indices) / GIF_MAX_FRAMES))
    gif_frames = source.indices[::stride] if gif else []
    # one colour range per layer over every frame drawn, so pictures compare; both fields are
    # >= 0, so the range starts at 0 (0 is the palest colour) and is never empty
    drawn = {k: pictures.layers(k) for k in sorted(set(frames) | set(gif_frames))}
    ranges: dict[int, tuple[float, float]] = {}
    for layers in drawn.values():
        for i, layer in enumerate(layers):
            values = layer.values
            if values is not None and values.size:
                hi = float(np.nanmax(values))
                ranges[i] = (0.0, max(ranges.get(i, (0.0, 0.0))[1], hi))
    for i, layer in enumerate(next(iter(drawn.values()))):
        if i in ranges:
            ranges[i] = (0.0, max(ranges[i][1], _MIN_RANGE.get(layer.scalar_name, 1e-12)))
    for k, layers in drawn.items():
        drawn[k] = [dataclasses.replace(layer, clim=ranges[i]) if i in ranges else layer
                    for i, layer in enumerate(layers)]
    for k in frames:
        path = run_dir / SNAPSHOTS / f"frame.{k:04d}.png"
        render_frame(path, drawn[k], size=size, camera=pictures.camera,
                     title=f"{case}  frame {k}  t = {source.time(k):.3f} s")
        written.append(path)
    if gif:
        fps = float(report.get("fps", 24.0)) / stride
        path = run_dir / SNAPSHOTS / GIF
        animation_gif(path, [drawn[k] for k in gif_frames], fps=fps, camera=pictures.camera,
                      size=(480, 360), title=case)
        written.append(path)
    return written
