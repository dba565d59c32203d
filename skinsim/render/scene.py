"""Layers, camera and the off-screen plotter: :class:`Layer`, :func:`camera_for`, :class:`Renderer`,
:func:`render_frame`, :func:`turntable`, :func:`animation_gif`."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..mesh import Surface
from .images import write_gif, write_png
from .probe import _require_rendering

PathLike = str | os.PathLike
Vector = Sequence[float] | np.ndarray
Camera = tuple[Vector, Vector, Vector]

# --------------------------------------------------------------------------------------------
# layers


@dataclass
class Layer:
    """One mesh in a picture, with its colouring.

    Attributes
    ----------
    points : ndarray (3, N), m
        Vertex positions.
    cells : ndarray (3, T) triangles or (4, E) tets, int
        Connectivity. Tets are drawn by their outer surface (or, with ``clip``, the cut solid).
    scalars : ndarray (N,) or None
        A point field to colour by (sliding offset, stretch phase, ...); ``cell_scalars`` (T,) or
        (E,) a per-cell one. At most one of the two.
    scalar_name : str
        The scalar bar's title.
    color : str or RGB tuple
        Colour when there are no scalars.
    opacity : float
        0 (invisible) to 1; a translucent flesh under the skin is ~0.3.
    cmap, clim : str, (float, float) or None
        Colour map and range for the scalars (None: the picture's default, then the data range).
    clip : ((3,), (3,)) or None
        ``(origin, normal)`` of a plane, m; the part on the side the normal points to is removed.
    show_edges, smooth_shading, show_scalar_bar : bool
        Style.
    section : bool
        With ``clip``: draw only the cut face (the plane's section of the tets), not the solid's
        outer surface, which would fight a skin lying on it.
    scalar_bar_slot : int
        Where the bar goes when a picture has several: 0 the default place, 1, 2, ... stacked above
        a horizontal one (left of a vertical one).
    """

    points: np.ndarray
    cells: np.ndarray
    scalars: np.ndarray | None = None
    cell_scalars: np.ndarray | None = None
    scalar_name: str = "value"
    color: str | tuple = "lightgray"
    opacity: float = 1.0
    cmap: str | None = None
    clim: tuple[float, float] | None = None
    clip: tuple[Sequence[float], Sequence[float]] | None = None
    show_edges: bool = False
    smooth_shading: bool = True
    show_scalar_bar: bool = True
    scalar_bar_slot: int = 0
    section: bool = False

    def __post_init__(self):
        self.points = np.asarray(self.points, dtype=np.float64)
        self.cells = np.asarray(self.cells)
        if self.points.ndim != 2 or self.points.shape[0] != 3:
            raise ValueError(f"Layer.points must have shape (3, N), got {self.points.shape}")
        if self.cells.ndim != 2 or self.cells.shape[0] not in (3, 4) or not np.issubdtype(self.cells.dtype, np.integer):
            raise ValueError(
                f"Layer.cells must be integer (3, T) triangles or (4, E) tets, got "
                f"{self.cells.dtype} {self.cells.shape}"
            )
        if self.scalars is not None and self.cell_scalars is not None:
            raise ValueError("Layer: give scalars (per point) or cell_scalars, not both")
        if self.scalars is not None:
            self.scalars = np.asarray(self.scalars, dtype=np.float64)
            if self.scalars.shape != (self.points.shape[1],):
                raise ValueError(f"Layer.scalars must have shape ({self.points.shape[1]},), got {self.scalars.shape}")
        if self.cell_scalars is not None:
            self.cell_scalars = np.asarray(self.cell_scalars, dtype=np.float64)
            if self.cell_scalars.shape != (self.cells.shape[1],):
                raise ValueError(
                    f"Layer.cell_scalars must have shape ({self.cells.shape[1]},), got {self.cell_scalars.shape}"
                )
        if not 0.0 <= self.opacity <= 1.0:
            raise ValueError(f"Layer.opacity must be in [0, 1], got {self.opacity}")

    @classmethod
    def from_surface(cls, surface: Surface, points: np.ndarray | None = None, **style) -> Layer:
        """A layer of a :class:`~skinsim.mesh.Surface`, at ``points`` (3, N) or its own."""
        return cls(surface.points if points is None else points, surface.triangles, **style)

    @property
    def values(self) -> np.ndarray | None:
        """The scalar field, point or cell, or None."""
        return self.scalars if self.scalars is not None else self.cell_scalars

    def dataset(self):
        """The PyVista dataset of this layer (clipped if asked), with the scalars attached."""
        import pyvista as pv

        pts = np.ascontiguousarray(self.points.T)
        k = self.cells.shape[0]
        flat = np.hstack([np.full((self.cells.shape[1], 1), k), self.cells.T]).astype(np.int64)
        if k == 3:
            data = pv.PolyData(pts, faces=flat.ravel())
        else:
            data = pv.UnstructuredGrid(flat.ravel(), np.full(self.cells.shape[1], pv.CellType.TETRA, np.uint8), pts)
        if self.scalars is not None:
            data.point_data[self.scalar_name] = self.scalars
        elif self.cell_scalars is not None:
            data.cell_data[self.scalar_name] = self.cell_scalars
        if self.clip is not None and self.section:
            origin, normal = self.clip
            return data.slice(normal=tuple(normal), origin=tuple(origin))
        if self.clip is not None:
            origin, normal = self.clip
            data = data.clip(normal=tuple(normal), origin=tuple(origin), invert=True)
        return _surface_of(data) if k == 4 or self.clip is not None else data


def _surface_of(data):
    try:  # pyvista >= 0.47 asks for the algorithm explicitly
        return data.extract_surface(pass_pointid=False, pass_cellid=False, algorithm="dataset_surface")
    except TypeError:
        return data.extract_surface(pass_pointid=False, pass_cellid=False)


def _as_layers(layers) -> list[Layer]:
    if isinstance(layers, (Layer, Surface)):
        layers = [layers]
    out = []
    for item in layers:
        if isinstance(item, Surface):
            item = Layer.from_surface(item)
        if not isinstance(item, Layer):
            raise TypeError(f"expected a Layer or a Surface, got {type(item).__name__}")
        out.append(item)
    if not out:
        raise ValueError("nothing to render: no layers")
    return out


# --------------------------------------------------------------------------------------------
# cameras

# direction from the focal point to the camera, for up = z and for up = y
_VIEWS: dict[str, dict[str, tuple[float, float, float]]] = {
    "z": {"front": (0, -1, 0), "back": (0, 1, 0), "side": (1, 0, 0), "top": (0, 0, 1), "iso": (1, -1, 0.8)},
    "y": {"front": (0, 0, 1), "back": (0, 0, -1), "side": (1, 0, 0), "top": (0, 1, 0), "iso": (1, 0.8, 1)},
}
_VIEW_ANGLE = 30.0  # degrees, VTK's default
_MARGIN = 1.15  # room around the framed sphere


def _point_arrays(points) -> list[np.ndarray]:
    arrays = [points] if isinstance(points, np.ndarray) else list(points)
    arrays = [np.asarray(a, dtype=np.float64) for a in arrays]
    arrays = [a for a in arrays if a.size]
    if not arrays or any(a.ndim != 2 or a.shape[0] != 3 for a in arrays):
        raise ValueError("camera_for: points must be non-empty (3, N) arrays")
    return arrays


def camera_for(points, view: str = "iso", zoom: float = 1.0, up: str = "z", aspect: float = 1.0) -> Camera:
    """A camera ``(position, focal point, up)`` that frames ``points`` from ``view``.

    ``points`` is one array (3, N) or a list of them (m). ``view`` is ``"front"``, ``"back"``,
    ``"side"``, ``"top"`` or ``"iso"``, relative to the ``up`` axis (``"z"`` or ``"y"``): with z up
    the front view looks from −y, the side view from +x; with y up from +z and +x. The focal
    point is the bounding box's centre; the distance fits the sphere about it through the farthest
    point in a 30° view (vertical; narrower across a picture of ``aspect`` = width / height < 1)
    with a small margin, divided by ``zoom``.
    """
    if up not in _VIEWS:
        raise ValueError(f"camera_for: up must be 'z' or 'y', got {up!r}")
    if view not in _VIEWS[up]:
        raise ValueError(f"camera_for: view must be one of {sorted(_VIEWS[up])}, got {view!r}")
    if not zoom > 0:
        raise ValueError(f"camera_for: zoom must be > 0, got {zoom}")
    arrays = _point_arrays(points)
    lo = np.min([a.min(axis=1) for a in arrays], axis=0)
    hi = np.max([a.max(axis=1) for a in arrays], axis=0)
    center = 0.5 * (lo + hi)
    radius = max(max(float(np.linalg.norm(a - center[:, None], axis=0).max()) for a in arrays), 1e-12)
    direction = np.asarray(_VIEWS[up][view], dtype=np.float64)
    direction /= np.linalg.norm(direction)
    if not aspect > 0:
        raise ValueError(f"camera_for: aspect must be > 0, got {aspect}")
    half = np.radians(0.5 * _VIEW_ANGLE)
    half = min(half, np.arctan(np.tan(half) * aspect))  # the narrower of the two
    distance = _MARGIN * radius / np.sin(half) / zoom
    up_vector = (0.0, 0.0, 1.0) if up == "z" else (0.0, 1.0, 0.0)
    if view == "top":
        up_vector = (0.0, 1.0, 0.0) if up == "z" else (0.0, 0.0, -1.0)
    return tuple(center + distance * direction), tuple(center), up_vector


# --------------------------------------------------------------------------------------------
# plotting


def _plotter(size: tuple[int, int], background):
    _require_rendering()
    import pyvista as pv

    pv.OFF_SCREEN = True
    width, height = (int(s) for s in size)
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive (width, height), got {size}")
    plotter = pv.Plotter(off_screen=True, window_size=[width, height])
    plotter.set_background(background)
    return plotter


#: (elevation, azimuth in degrees relative to the camera, intensity): key, fill, rim.
_LIGHT_RIG = ((30.0, -30.0, 0.9), (0.0, 45.0, 0.45), (-20.0, 180.0, 0.3))

_BAR = {  # scalar bar placement in the viewport (0..1)
    "vertical": {"vertical": True, "position_x": 0.8, "position_y": 0.1, "width": 0.06, "height": 0.8},
    "horizontal": {"vertical": False, "position_x": 0.1, "position_y": 0.06, "width": 0.8, "height": 0.07},
}


def _bar_place(bar: str, slot: int) -> dict:
    place = dict(_BAR[bar])
    if bar == "horizontal":
        place["position_y"] += 0.13 * slot
    else:
        place["position_x"] -= 0.14 * slot
    return place


def _light_rig(plotter) -> None:
    """Camera lights: they move with the camera, so every view is lit the same way."""
    import pyvista as pv

    plotter.remove_all_lights()
    for elevation, azimuth, intensity in _LIGHT_RIG:
        light = pv.Light(light_type="camera light", intensity=intensity)
        light.set_direction_angle(elevation, azimuth)
        plotter.add_light(light)


def _add_layers(plotter, layers: list[Layer], cmap, clim, title, bar: str = "vertical", font_size: int = 12) -> None:
    _light_rig(plotter)
    for layer in layers:
        data = layer.dataset()
        smooth = layer.smooth_shading and data.n_cells > 0
        # split_sharp_edges: smooth shading of a limb, crisp edges of a cut or a box
        kwargs = dict(
            opacity=layer.opacity,
            show_edges=layer.show_edges,
            smooth_shading=smooth,
            split_sharp_edges=smooth,
            specular=0.2,
            specular_power=20.0,
            diffuse=0.8,
            ambient=0.3,
        )
        if layer.values is not None and layer.scalar_name in data.array_names:
            kwargs.update(
                scalars=layer.scalar_name,
                cmap=layer.cmap or cmap or "viridis",
                clim=layer.clim if layer.clim is not None else clim,
                show_scalar_bar=layer.show_scalar_bar,
                scalar_bar_args={
                    "title": layer.scalar_name,
                    "color": "black",
                    "n_labels": 5 if bar == "vertical" else 3,
                    "fmt": "%.3g",
                    "title_font_size": font_size + 2,
                    "label_font_size": font_size,
                    **_bar_place(bar, layer.scalar_bar_slot),
                },
            )
        else:
            kwargs.update(color=layer.color)
        if data.n_points:
            plotter.add_mesh(data, **kwargs)
            if bar == "horizontal" and kwargs.get("show_scalar_bar") and layer.scalar_name in plotter.scalar_bars:
                # labels below the bar, the title above it (by default both go above and overlap)
                plotter.scalar_bars[layer.scalar_name].SetTextPositionToPrecedeScalarBar()
    if title:
        plotter.add_text(title, font_size=font_size, color="black")


def _clear(plotter) -> None:
    """An empty scene for the next picture: no actors, no text, no scalar bars (a bar left in the
    plotter's registry would stop the next layer of the same name from drawing its own)."""
    for name in list(plotter.scalar_bars.keys()):
        plotter.remove_scalar_bar(name)
    plotter.clear_actors()


def _set_camera(plotter, camera: Camera) -> None:
    position, focal, up = camera
    plotter.camera.position = tuple(float(c) for c in position)
    plotter.camera.focal_point = tuple(float(c) for c in focal)
    plotter.camera.up = tuple(float(c) for c in up)
    plotter.camera.view_angle = _VIEW_ANGLE
    plotter.reset_camera_clipping_range()


def _shot(plotter, size: tuple[int, int]) -> np.ndarray:
    plotter.render()
    image = np.asarray(plotter.screenshot(return_img=True))[..., :3]
    width, height = (int(s) for s in size)
    if image.shape[:2] != (height, width):  # e.g. a display scaling factor: resample exactly
        from PIL import Image

        image = np.asarray(Image.fromarray(image).resize((width, height), Image.Resampling.LANCZOS))
    return np.ascontiguousarray(image, dtype=np.uint8)


# --------------------------------------------------------------------------------------------
# one window, many pictures


class Renderer:
    """An off-screen window of ``size`` = (width, height) that draws many pictures in turn.

    ``with Renderer((640, 480)) as r: image = r.draw(layers, camera, title)``. Each :meth:`draw`
    starts from an empty scene (layers, scalar bars and text of the last one are removed), so a
    flipbook costs one window, not one per frame. ``bar`` places scalar bars (``"vertical"`` on the
    right, ``"horizontal"`` along the bottom). Raises :class:`RenderError` where off-screen
    rendering is unavailable.
    """

    def __init__(
        self, size: tuple[int, int] = (800, 600), background="white", bar: str = "vertical", font_size: int = 12
    ):
        if bar not in _BAR:
            raise ValueError(f"Renderer: bar must be one of {sorted(_BAR)}, got {bar!r}")
        self.size = (int(size[0]), int(size[1]))
        self.bar, self.font_size = bar, int(font_size)
        self._plotter = _plotter(self.size, background)

    def draw(
        self,
        layers,
        camera: Camera,
        title: str | None = None,
        cmap: str | None = None,
        clim: tuple[float, float] | None = None,
    ) -> np.ndarray:
        """The picture (H, W, 3) uint8 of ``layers`` seen from ``camera``."""
        layers = _as_layers(layers)
        _clear(self._plotter)
        _add_layers(self._plotter, layers, cmap, clim, title, bar=self.bar, font_size=self.font_size)
        _set_camera(self._plotter, camera)
        return _shot(self._plotter, self.size)

    def close(self) -> None:
        self._plotter.close()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def render_frame(
    path: PathLike | None,
    layers,
    size: tuple[int, int] = (800, 600),
    camera: Camera | None = None,
    title: str | None = None,
    cmap: str | None = None,
    clim: tuple[float, float] | None = None,
    view: str = "iso",
    zoom: float = 1.0,
    up: str = "z",
    background="white",
) -> np.ndarray:
    """Render ``layers`` (Layer or Surface objects) to a PNG of exactly ``size`` = (width, height).

    ``camera`` is ``(position, focal point, up)`` (m), or None for :func:`camera_for` of all layers'
    points with ``view``, ``zoom``, ``up``. ``cmap`` / ``clim`` apply to layers with scalars that do
    not set their own. ``path`` None renders without writing. Returns the image (H, W, 3) uint8.
    Raises :class:`RenderError` when off-screen rendering is unavailable.
    """
    layers = _as_layers(layers)
    if camera is None:
        camera = camera_for([layer.points for layer in layers], view=view, zoom=zoom, up=up)
    plotter = _plotter(size, background)
    try:
        _add_layers(plotter, layers, cmap, clim, title)
        _set_camera(plotter, camera)
        image = _shot(plotter, size)
    finally:
        plotter.close()
    if path is not None:
        write_png(path, image)
    return image


def turntable(
    path_gif: PathLike,
    layers,
    n_views: int = 24,
    size: tuple[int, int] = (480, 360),
    fps: float = 12.0,
    view: str = "iso",
    zoom: float = 1.0,
    up: str = "z",
    title: str | None = None,
    cmap: str | None = None,
    clim: tuple[float, float] | None = None,
    background="white",
) -> Path:
    """A GIF of ``n_views`` views on a full turn about the ``up`` axis through the layers' centre.

    The first view is :func:`camera_for` ``(view, zoom, up)``; the others rotate it by ``360°/n_views``.
    (A GIF encoder merges identical consecutive frames, e.g. of a body of revolution.)
    """
    layers = _as_layers(layers)
    if int(n_views) < 1:
        raise ValueError(f"turntable: n_views must be >= 1, got {n_views}")
    start, target, up_vector = camera_for([layer.points for layer in layers], view, zoom, up)
    position, focal = np.asarray(start, dtype=np.float64), np.asarray(target, dtype=np.float64)
    axis = np.array([0.0, 0.0, 1.0]) if up == "z" else np.array([0.0, 1.0, 0.0])
    offset = position - focal
    plotter = _plotter(size, background)
    images = []
    try:
        _add_layers(plotter, layers, cmap, clim, title)
        for angle in 2.0 * np.pi * np.arange(int(n_views)) / int(n_views):
            rotated = (
                offset * np.cos(angle)
                + np.cross(axis, offset) * np.sin(angle)
                + axis * (axis @ offset) * (1.0 - np.cos(angle))
            )
            _set_camera(plotter, (focal + rotated, focal, up_vector))
            images.append(_shot(plotter, size))
    finally:
        plotter.close()
    return write_gif(path_gif, images, fps)


def animation_gif(
    path_gif: PathLike,
    frames: Sequence,
    fps: float = 24.0,
    size: tuple[int, int] = (480, 360),
    camera: Camera | None = None,
    view: str = "iso",
    zoom: float = 1.0,
    up: str = "z",
    title: str | None = None,
    cmap: str | None = None,
    clim: tuple[float, float] | None = None,
    background="white",
) -> Path:
    """A GIF with one picture per entry of ``frames`` (each a list of layers), at ``fps``.

    The camera is fixed (given, or framing every frame's points), and a layer with scalars but no
    ``clim`` gets one colour range over all frames (per layer position), so colours compare across
    frames.
    """
    frames = [_as_layers(layers) for layers in frames]
    if not frames:
        raise ValueError("animation_gif: no frames")
    if camera is None:
        camera = camera_for([layer.points for layers in frames for layer in layers], view, zoom, up)
    shared: dict[int, tuple[float, float]] = {}
    for layers in frames:
        for i, layer in enumerate(layers):
            if layer.values is not None and layer.clim is None and clim is None and layer.values.size:
                lo, hi = float(np.min(layer.values)), float(np.max(layer.values))
                old = shared.get(i, (lo, hi))
                shared[i] = (min(old[0], lo), max(old[1], hi))
    plotter = _plotter(size, background)
    images = []
    try:
        for layers in frames:
            _clear(plotter)
            layers = [replace(layer, clim=shared[i]) if i in shared else layer for i, layer in enumerate(layers)]
            _add_layers(plotter, layers, cmap, clim, title)
            _set_camera(plotter, camera)
            images.append(_shot(plotter, size))
    finally:
        plotter.close()
    return write_gif(path_gif, images, fps)
