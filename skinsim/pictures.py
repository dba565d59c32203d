"""Pictures of a run directory: snapshots (PNG), the flipbook (GIF, MP4) and a contact sheet.

:func:`render_run` reads a run directory's frames back (its VTU series or its USD stage) and its
``report.json`` (``render``: how the run is framed, from ``scene.meta``) and draws them with
:mod:`skinsim.render`: the skin coloured by a chosen field beside the animation it follows, one
camera and one colour range per field for the whole shot (:class:`Shot`, docs/pictures.md). The
runner calls it after the last frame, ``skinsim render`` on a finished run.

This module reads the run directory it is given and writes only into its ``snapshots/`` folder.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .fields import CELL_FIELDS
from .io import UsdWriter, read_frame, read_series, write_json
from .params import UsageError
from .rundir import LAYERS, SNAPSHOTS, USD_FILE, _remove_temp_files, read_report

__all__ = [
    "render_run",
    "Shot",
    "Field",
    "FIELDS",
    "DEFAULT_FIELDS",
    "GIF",
    "GIF_MAX_FRAMES",
    "MP4",
    "CONTACT_SHEET",
    "PICTURES_JSON",
]

PathLike = str | os.PathLike

GIF = "animation.gif"
#: The longest GIF (frames); longer runs are sampled evenly.
GIF_MAX_FRAMES = 120


# --------------------------------------------------------------------------------------------
# snapshots of a run on disk


class _RunFrames:
    """The frames of a run directory, read back from its VTU series or its USD stage."""

    def __init__(self, run_dir: Path):
        self.run_dir = run_dir
        self.series: dict[str, dict[int, tuple[float, Any]]] = {}  # (t, the frame's file or None)
        self.cells: dict[str, np.ndarray] = {}
        self.usd: dict[str, tuple[dict, dict]] | None = None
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
            raise UsageError(f"{run_dir}: no frames (no flesh.pvd / skin.pvd with frames, no {USD_FILE})")
        self.layers = [layer for layer in LAYERS if layer in self.series]
        common = set.intersection(*(set(self.series[layer]) for layer in self.layers))
        self.indices = sorted(common)

    def _open_usd(self, path: Path) -> None:
        from .io import _open_stage, read_usd_points, read_usd_primvars

        stage = _open_stage(path)
        fps = stage.GetTimeCodesPerSecond()
        self.usd = usd = {}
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
            usd[layer] = (points, primvars)
            self.series[layer] = {int(c): ((c + 1) / fps, None) for c in points}  # frame k at code k

    def time(self, k: int) -> float:
        return self.series[self.layers[0]][k][0]

    def read(self, k: int) -> dict[str, tuple[np.ndarray, np.ndarray, dict, dict]]:
        """``{layer: (x (3, N), cells, point_data, cell_data)}`` of frame ``k``."""
        out = {}
        for layer in self.layers:
            if self.usd is not None:
                points, primvars = self.usd[layer]
                code = float(k)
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
    faces = np.concatenate([np.sort(tets[[i for i in range(4) if i != j]], axis=0) for j in range(4)], axis=1)
    owner = np.tile(np.arange(tets.shape[1]), 4)
    keys = (faces[0].astype(np.int64) * n + faces[1]) * n + faces[2]
    order = np.argsort(keys)
    tri = np.sort(triangles_nodes, axis=0).astype(np.int64)
    want = (tri[0] * n + tri[1]) * n + tri[2]
    pos = np.searchsorted(keys[order], want)
    return owner[order[pos]]


@dataclasses.dataclass(frozen=True)
class Field:
    """A colour field drawn on the skin: its colour bar's title (with units), colour map, the
    factor from the stored unit to the drawn one, and the smallest colour range (below it a
    picture would show noise as "something happens")."""

    title: str
    cmap: str
    scale: float
    min_range: float


#: The fields a picture can colour the skin by (``none``: plain skin).
FIELDS = {
    "sliding": Field("skin sliding (mm)", "viridis", 1e3, 1.0),
    "stiff_phase": Field("stretch past threshold", "plasma", 1.0, 0.05),
    "stretch": Field("skin stretch: max abs(s - 1)", "magma", 1.0, 0.05),
    "jiggle": Field("off the animation (mm)", "cool", 1e3, 1.0),
    "none": Field("", "", 1.0, 0.0),
}
#: The simulation panels when none are asked for, by (has flesh, has skin): what each run shows best.
DEFAULT_FIELDS = {
    (True, True): ("sliding", "stiff_phase"),
    (True, False): ("jiggle", "stiff_phase"),
    (False, True): ("sliding", "stretch"),
}
FLESH_MODES = ("hidden", "cutaway")
LAYOUTS = ("side_by_side", "overlay")
SKIN_COLOR = (0.87, 0.72, 0.60)
TARGET_COLOR = (0.72, 0.72, 0.74)
PICTURES_JSON = "pictures.json"
#: The colour range of a field ends at this percentile of a frame's values (the largest over the shot).
RANGE_PERCENTILE = 99.0
MP4 = "animation.mp4"
CONTACT_SHEET = "contact_sheet.png"


class Shot:
    """The pictures of one run directory: one camera and one colour range per field for the
    whole shot, the skin coloured by :data:`FIELDS`, the animation (target) beside it.

    ``fields`` are the simulation panels' colourings (one panel each); ``flesh`` ``"hidden"`` (the
    skin alone: the flesh lies within a millimetre under it and would cover it) or ``"cutaway"``
    (skin and flesh cut by a plane through the focal point that removes the front right, the flesh
    coloured by its stiff phase); ``layout`` ``"side_by_side"`` (the animation in a panel of its own) or
    ``"overlay"`` (the animation drawn translucent over each simulation panel). The flesh's fields
    reach the skin through the boundary triangle nearest each skin vertex in the first frame.
    """

    def __init__(
        self,
        run_dir: PathLike,
        fields: Sequence[str] | None = None,
        flesh: str = "hidden",
        layout: str = "side_by_side",
        render_info: dict | None = None,
    ):
        unknown = [f for f in fields if f not in FIELDS] if fields is not None else []
        if unknown or (fields is not None and not fields):
            raise UsageError(f"fields: expected some of {', '.join(FIELDS)}, got {list(fields or ())}")
        if flesh not in FLESH_MODES:
            raise UsageError(f"flesh: expected one of {', '.join(FLESH_MODES)}, got {flesh!r}")
        if layout not in LAYOUTS:
            raise UsageError(f"layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
        self.run_dir = Path(run_dir)
        self.source = _RunFrames(self.run_dir)
        if not self.source.indices:
            raise UsageError(f"{self.run_dir}: no frame common to every layer")
        self.flesh_mode, self.layout = flesh, layout
        self.info = dict(render_info or {})
        self._cache: dict[int, dict] = {}
        first = self.read(self.source.indices[0])
        self.has_flesh, self.has_skin = "flesh" in first, "skin" in first
        if fields is None:
            fields = DEFAULT_FIELDS[(self.has_flesh, self.has_skin)]
        self.fields = tuple(fields)
        self.surface: Any = None  # (node map, triangles, owner tet of each triangle) of the flesh's boundary
        if self.has_flesh:
            x, tets, _, _ = first["flesh"]
            import skfem

            from .mesh import boundary_surface

            surface = boundary_surface(
                skfem.MeshTet1(np.ascontiguousarray(x), np.ascontiguousarray(tets), validate=False)
            )
            node_map = np.asarray(surface.node_map)
            self.surface = (node_map, surface.triangles, _face_tets(tets, node_map[surface.triangles]))
        self.nearest_face: np.ndarray | None = None
        if self.has_flesh and self.has_skin:
            from scipy.spatial import cKDTree

            node_map, triangles, _ = self.surface
            centroids = first["flesh"][0][:, node_map][:, triangles].mean(axis=1)
            _, self.nearest_face = cKDTree(centroids.T).query(first["skin"][0].T)
        self.camera: Any = None  # (position, focal point, up) once fixed
        self.ranges: dict[str, tuple[float, float]] = {}

    # ---- data

    def read(self, k: int) -> dict:
        if k not in self._cache:
            if len(self._cache) > 256:
                self._cache.clear()
            self._cache[k] = self.source.read(k)
        return self._cache[k]

    def time(self, k: int) -> float:
        return self.source.time(k)

    def target(self, k: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The animated shape ``(points (3, N), triangles (3, T))`` at frame k: the flesh's
        boundary at ``x − displacement``, or (a skin-only run) the skin's binding points."""
        data = self.read(k)
        if self.has_flesh:
            x, _, point, _ = data["flesh"]
            node_map, triangles, _ = self.surface
            anim = x - point.get("displacement", np.zeros_like(x))
            return anim[:, node_map], triangles
        x, triangles, point, _ = data["skin"]
        if "tracking_offset" not in point:
            return None
        return x - point["tracking_offset"], triangles

    def simulated(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The drawn simulated shape: the skin, or (a flesh-only run) the flesh's boundary."""
        data = self.read(k)
        if self.has_skin:
            return data["skin"][0], data["skin"][1]
        node_map, triangles, _ = self.surface
        return data["flesh"][0][:, node_map], triangles

    def values(self, k: int, field: str) -> tuple[np.ndarray | None, bool]:
        """``(values in the drawn unit, per_cell)`` of ``field`` on the simulated shape at frame k
        (None for ``none`` or a field the run did not store)."""
        spec = FIELDS[field]
        data = self.read(k)
        flesh_excess = flesh_jiggle = None
        if self.has_flesh:
            x, tets, point, cell = data["flesh"]
            node_map, triangles, owner = self.surface
            excess = cell.get("stretch_excess")
            flesh_excess = None if excess is None else excess[owner]  # per boundary triangle
            disp = point.get("displacement")
            if disp is not None:
                flesh_jiggle = np.linalg.norm(disp[:, node_map], axis=0)[triangles].mean(axis=0)
        if field == "none":
            return None, False
        if not self.has_skin:  # flesh only: the boundary triangles carry the flesh's fields
            per_face = {"stiff_phase": flesh_excess, "jiggle": flesh_jiggle}.get(field)
            return (None if per_face is None else spec.scale * per_face), True
        _, triangles, point, cell = data["skin"]
        if field == "sliding":
            v = point.get("sliding_distance")
            return (None if v is None else spec.scale * v), False
        if field == "stretch":
            s = cell.get("principal_stretches")
            return (None if s is None else spec.scale * np.abs(np.atleast_2d(s) - 1.0).max(axis=0)), True
        source = flesh_excess if field == "stiff_phase" else flesh_jiggle
        if source is not None and self.nearest_face is not None:
            return spec.scale * source[self.nearest_face], False
        if field == "stiff_phase" and "stretch_excess" in cell:  # a skin-only run: its own phase
            return spec.scale * cell["stretch_excess"], True
        if field == "jiggle" and "tracking_offset" in point:
            return spec.scale * np.linalg.norm(point["tracking_offset"], axis=0), False
        return None, False

    def field_title(self, field: str) -> str:
        """The colour bar's title of ``field`` in this run (the stiff phase is the flesh's when the
        run has flesh, else the skin's own)."""
        title = FIELDS[field].title
        if field == "stiff_phase":
            title = ("flesh " if self.has_flesh else "skin ") + title
        return title

    # ---- one framing and one range per field for the shot

    @property
    def n_panels(self) -> int:
        """Panels a picture has: the animation's (side by side, when the run has one) and one per field."""
        has_target = self.layout == "side_by_side" and self.target(self.source.indices[0]) is not None
        return len(self.fields) + int(has_target)

    def fix(self, frames: Sequence[int], aspect: float = 1.0) -> None:
        """Fix the camera (framing every given frame's target and simulated shape in panels of
        ``aspect`` = width / height) and each
        field's colour range: 0 to the largest over the frames of each frame's 99th percentile
        (a few vertices far above the rest would leave the body in one colour; they are drawn in
        the top colour), never below the field's smallest range."""
        from .render import camera_for

        camera = self.info.get("camera")
        if camera is None:
            points = []
            for k in frames:
                points.append(self.simulated(k)[0])
                target = self.target(k)
                if target is not None:
                    points.append(target[0])
            camera = camera_for(
                points,
                view=self.info.get("view") or "front",
                zoom=float(self.info.get("zoom", 1.0)),
                up=self.info.get("up") or "z",
                aspect=aspect,
            )
        self.camera = tuple(tuple(float(c) for c in vec) for vec in camera)
        fields = set(self.fields) | ({"stiff_phase"} if self.flesh_mode == "cutaway" else set())
        for field in fields - {"none"}:
            hi = 0.0
            for k in frames:
                v, _ = self.values(k, field)
                if v is not None and v.size:
                    hi = max(hi, float(np.nanpercentile(v, RANGE_PERCENTILE)))
            self.ranges[field] = (0.0, max(hi, FIELDS[field].min_range))

    # ---- layers

    def _clip(self):
        """The cut-away plane: through the focal point, removing the half in front of it and to the
        right (seen from the camera), so the skin on the left and the cut flesh both show."""
        position, focal, up = (np.asarray(v, dtype=np.float64) for v in self.camera)
        towards = (position - focal) / max(np.linalg.norm(position - focal), 1e-300)
        right = np.cross(up, towards)
        right /= max(np.linalg.norm(right), 1e-300)
        normal = (towards + right) / np.sqrt(2.0)
        return tuple(focal), tuple(normal)

    def target_layers(self, k: int, opacity: float = 1.0) -> list:
        from .render import Layer

        target = self.target(k)
        if target is None:
            return []
        return [Layer(target[0], target[1], color=TARGET_COLOR, opacity=opacity)]

    def simulation_layers(self, k: int, field: str) -> list:
        from .render import Layer

        if self.camera is None:
            raise RuntimeError("Shot.fix(frames) first")
        points, triangles = self.simulated(k)
        clip = self._clip() if self.flesh_mode == "cutaway" else None
        values, per_cell = self.values(k, field)
        out = []
        if self.flesh_mode == "cutaway" and self.has_flesh:
            x, tets, _, cell = self.read(k)["flesh"]
            excess = cell.get("stretch_excess", np.zeros(tets.shape[1]))
            spec = FIELDS["stiff_phase"]
            out.append(
                Layer(
                    x,
                    tets,
                    cell_scalars=spec.scale * excess,
                    scalar_name=self.field_title("stiff_phase"),
                    cmap=spec.cmap,
                    clim=self.ranges["stiff_phase"],
                    clip=clip,
                    show_scalar_bar=field != "stiff_phase",
                    scalar_bar_slot=1,
                    section=True,
                )
            )
        if values is None:
            out.append(Layer(points, triangles, color=SKIN_COLOR, clip=clip))
        else:
            spec = FIELDS[field]
            out.append(
                Layer(
                    points,
                    triangles,
                    scalars=None if per_cell else values,
                    cell_scalars=values if per_cell else None,
                    scalar_name=self.field_title(field),
                    cmap=spec.cmap,
                    clim=self.ranges[field],
                    clip=clip,
                )
            )
        if self.layout == "overlay":
            out += self.target_layers(k, opacity=0.25)
        return out

    def panels(self, k: int) -> list[tuple[str, list]]:
        """``[(panel title, layers)]`` of frame k: the animation (side by side), then one
        simulation panel per field."""
        out = []
        if self.layout == "side_by_side" and self.target(k) is not None:
            out.append(("animation (target)", self.target_layers(k)))
        for field in self.fields:
            name = "simulation" if field == "none" else f"simulation: {field.replace('_', ' ')}"
            if self.layout == "overlay":
                name += " (grey: animation)"
            out.append((name, self.simulation_layers(k, field)))
        return out

    def title(self, k: int, case: str) -> str:
        idx = self.source.indices
        return f"{case}   frame {k}  ({idx.index(k) + 1} of {len(idx)})   t = {self.time(k):.3f} s"


def _band(size: tuple[int, int]) -> int:
    """Height of a picture's title band (pixels)."""
    return max(16, min(36, round(0.06 * int(size[1]))))


def _panel_aspect(size: tuple[int, int], n: int) -> float:
    return (int(size[0]) / n) / max(1, int(size[1]) - _band(size))


def _panel_sizes(width: int, n: int) -> list[int]:
    return [width // n + (1 if i < width % n else 0) for i in range(n)]


class _Painter:
    """Draws a Shot's frames into images of exactly ``size``: a title band over the panels."""

    def __init__(self, shot: Shot, size: tuple[int, int], case: str):
        from .render import Renderer

        self.shot, self.case = shot, case
        self.size = (int(size[0]), int(size[1]))
        self.band = _band(self.size)
        n = shot.n_panels
        height = self.size[1] - self.band
        if height < 8 or self.size[0] < n:
            raise ValueError(f"picture size {size} too small for {n} panels")
        font = max(6, min(12, round(self.size[0] / n / 36)))
        self.renderers = [
            Renderer((w, height), bar="horizontal", font_size=font) for w in _panel_sizes(self.size[0], n)
        ]

    def image(self, k: int) -> np.ndarray:
        from .render import caption, side_by_side

        images = [
            r.draw(layers, self.shot.camera, title=name)
            for r, (name, layers) in zip(self.renderers, self.shot.panels(k), strict=True)
        ]
        return caption(
            side_by_side(images), self.shot.title(k, self.case), height=self.band, font_size=max(10, self.band - 10)
        )

    def close(self) -> None:
        for r in self.renderers:
            r.close()


def render_run(
    run_dir: PathLike,
    frames: Sequence[int] | None = None,
    gif: bool = False,
    size: tuple[int, int] = (1200, 520),
    fields: Sequence[str] | None = None,
    flesh: str = "hidden",
    layout: str = "side_by_side",
    movie: bool | None = None,
    contact: int = 8,
    flipbook_size: tuple[int, int] = (960, 420),
    progress: Callable[[str], None] | None = None,
) -> list[Path]:
    """Snapshots of a run on disk, in ``snapshots/``: ``frame.NNNN.png`` of ``frames`` (default:
    the first, middle and last) and, with ``gif``, the flipbook ``animation.gif`` (every frame, at
    most :data:`GIF_MAX_FRAMES` sampled evenly), ``animation.mp4`` (``movie``; default: when
    imageio-ffmpeg is installed) and ``contact_sheet.png`` (``contact`` frames in one picture; 0:
    none). ``pictures.json`` records the fields, colour ranges, camera and seconds per picture.

    Each picture is one framing for the whole shot (every frame of the run, at most
    :data:`GIF_MAX_FRAMES` sampled evenly; from ``report.json``'s ``render``: the case's
    view, ``front`` by default), the animation beside the simulation (:class:`Shot`; ``fields``
    default to :data:`DEFAULT_FIELDS` of the run's layers), one colour
    range per field over every frame drawn, a title with the case, frame and time. ``progress``
    gets one plain line per picture. Returns the files written.

    Raises :class:`UsageError` for a directory without frames, a frame it does not hold or an unknown
    field / mode, and :class:`skinsim.render.RenderError` when off-screen rendering is unavailable.
    """
    from .render import can_write_mp4, contact_sheet, write_gif, write_mp4, write_png

    say = progress or (lambda line: None)
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UsageError(f"{run_dir}: no such run directory")
    try:
        report = read_report(run_dir)
    except UsageError:
        report = {}
    shot = Shot(run_dir, fields=fields, flesh=flesh, layout=layout, render_info=report.get("render"))
    idx = shot.source.indices
    if frames is None:
        frames = sorted({idx[0], idx[len(idx) // 2], idx[-1]})
    missing = [k for k in frames if k not in idx]
    if missing:
        raise UsageError(f"{run_dir}: no frame {missing[0]} (frames {idx[0]}..{idx[-1]})")
    stride = max(1, math.ceil(len(idx) / GIF_MAX_FRAMES))
    sampled = idx[::stride]
    book = sampled if gif else []
    t0 = time.perf_counter()
    aspect = min(_panel_aspect(size, shot.n_panels), _panel_aspect(flipbook_size, shot.n_panels) if gif else 1e9)
    # the shot is the whole run: a frame drawn alone is framed and coloured as in the flipbook
    shot.fix(sorted(set(frames) | set(sampled) | {idx[-1]}), aspect=aspect)
    say(
        f"pictures: camera and colour ranges over {len(set(frames) | set(sampled) | {idx[-1]})} frames "
        f"({time.perf_counter() - t0:.1f} s)"
    )
    (run_dir / SNAPSHOTS).mkdir(exist_ok=True)
    _remove_temp_files(run_dir)
    case = report.get("case", run_dir.name)
    written: list[Path] = []
    seconds: dict[str, list[float]] = {"snapshot": [], "flipbook": []}
    painter = _Painter(shot, size, case)
    try:
        for i, k in enumerate(frames):
            t1 = time.perf_counter()
            path = write_png(run_dir / SNAPSHOTS / f"frame.{k:04d}.png", painter.image(k))
            seconds["snapshot"].append(time.perf_counter() - t1)
            written.append(path)
            say(f"pictures: snapshot {i + 1}/{len(frames)} {path.name} ({seconds['snapshot'][-1]:.2f} s)")
    finally:
        painter.close()
    if book:
        fps = float(report.get("fps", 24.0)) / stride
        painter = _Painter(shot, flipbook_size, case)
        images = []
        try:
            for i, k in enumerate(book):
                t1 = time.perf_counter()
                images.append(painter.image(k))
                seconds["flipbook"].append(time.perf_counter() - t1)
                if (i + 1) % 10 == 0 or i + 1 == len(book):
                    say(f"pictures: flipbook frame {i + 1}/{len(book)} ({np.mean(seconds['flipbook']):.2f} s a frame)")
        finally:
            painter.close()
        written.append(write_gif(run_dir / SNAPSHOTS / GIF, images, fps))
        say(f"pictures: {GIF} ({len(images)} frames at {fps:g} fps)")
        if movie if movie is not None else can_write_mp4():
            written.append(write_mp4(run_dir / SNAPSHOTS / MP4, images, fps))
            say(f"pictures: {MP4}")
        if contact > 0:
            picks = sorted({book[round(j)] for j in np.linspace(0, len(book) - 1, min(contact, len(book)))})
            sheet = contact_sheet(
                [images[book.index(k)] for k in picks],
                columns=4,
                labels=[f"frame {k}  t = {shot.time(k):.3f} s" for k in picks],
            )
            written.append(write_png(run_dir / SNAPSHOTS / CONTACT_SHEET, sheet))
            say(f"pictures: {CONTACT_SHEET} ({len(picks)} frames)")
    record = {
        "fields": {
            f: {"title": shot.field_title(f), "cmap": FIELDS[f].cmap, "range": shot.ranges.get(f)} for f in shot.fields
        },
        "flesh": flesh,
        "layout": layout,
        "camera": shot.camera,
        "snapshots": [int(k) for k in frames],
        "flipbook": [int(k) for k in book],
        "seconds": seconds,
        "files": [p.name for p in written],
    }
    write_json(run_dir / SNAPSHOTS / PICTURES_JSON, record)
    return written
