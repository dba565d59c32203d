"""Off-screen pictures of a run: PyVista snapshots (PNG), turntables and animations (GIF).

A picture is a list of :class:`Layer` objects (points, triangles or tets, an optional scalar field
and a few style settings): the skin coloured by its sliding offset or stretch phase, the flesh
clipped by a plane to show the inside, a translucent flesh under the skin. Every file is written
atomically (temporary file beside the target, then rename).

Rendering must never crash a simulation: a machine without GL libraries segfaults at the first
render instead of raising, so :func:`probe_rendering` tries a tiny render in a subprocess first
(with VTK's EGL window, ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow``, unless that variable is
set) and caches the answer. Callers check it and carry on without pictures when it fails; the
render functions check it too and raise :class:`RenderError` instead of segfaulting.

Positions come in the library's layout ``(3, N)`` (m), connectivity ``(3, T)`` / ``(4, E)``; the
conversion to VTK's ``(N, 3)`` happens here. Nothing here knows about simulation state or time.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .io import atomic_write
from .mesh import Surface

PathLike = str | os.PathLike
Camera = tuple[Sequence[float], Sequence[float], Sequence[float]]

__all__ = [
    "RenderError",
    "Layer",
    "probe_rendering",
    "camera_for",
    "render_frame",
    "turntable",
    "animation_gif",
    "INSTALL_HINT",
]

#: What to install when off-screen rendering does not work.
INSTALL_HINT = (
    "install EGL and Mesa's OpenGL drivers (Debian/Ubuntu: "
    "apt-get install libegl1 libgl1-mesa-dri) and set "
    "VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow"
)

_EGL = "vtkEGLRenderWindow"
_PROBE: tuple[bool, str] | None = None
_PROBE_ENV: dict[str, str | None] = {}

_PROBE_SCRIPT = r"""
import numpy as np, pyvista as pv
pl = pv.Plotter(off_screen=True, window_size=(64, 48))
pl.add_mesh(pv.Sphere(), color="orange")
img = pl.screenshot(return_img=True)
window = pl.ren_win.GetClassName()
pl.close()
assert img.shape[:2] == (48, 64), img.shape
assert float(np.std(img)) > 1.0, "blank image"
print("OK", window)
"""


class RenderError(RuntimeError):
    """Off-screen rendering is unavailable here (the message says what to install)."""


# --------------------------------------------------------------------------------------------
# probing


def _run_probe(env_value: str | None, timeout: float) -> tuple[bool, str]:
    env = dict(os.environ)
    if env_value is None:
        env.pop("VTK_DEFAULT_OPENGL_WINDOW", None)
    else:
        env["VTK_DEFAULT_OPENGL_WINDOW"] = env_value
    try:
        done = subprocess.run(
            [sys.executable, "-c", _PROBE_SCRIPT], env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return False, f"a test render did not finish in {timeout:g} s"
    if done.returncode == 0 and "OK" in done.stdout:
        window = done.stdout.split("OK", 1)[1].strip()
        return True, f"off-screen rendering works ({window})"
    if done.returncode < 0:
        reason = f"a test render died of signal {-done.returncode} (no usable OpenGL library?)"
    else:
        reason = f"a test render failed (exit {done.returncode})"
    tail = [line for line in (done.stderr or "").strip().splitlines() if line.strip()][-3:]
    return False, reason + (": " + " | ".join(tail) if tail else "")


def probe_rendering(timeout: float = 60.0) -> tuple[bool, str]:
    """Can this process render off-screen? ``(ok, message)``, cached per process.

    Runs a tiny PyVista render in a subprocess with ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow``
    (unless the variable is already set; if EGL fails, once more with VTK's own choice). On success
    this process's environment is set to the window that worked, so later renders use it. On failure
    the message says why and what to install (Debian: ``libegl1 libgl1-mesa-dri``).
    """
    global _PROBE
    if _PROBE is not None:
        return _PROBE
    user_value = os.environ.get("VTK_DEFAULT_OPENGL_WINDOW")
    attempts = [user_value] if user_value else [_EGL, None]
    reasons = []
    for value in attempts:
        ok, message = _run_probe(value, timeout)
        if ok:
            if value is not None:
                os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = value
            _PROBE = (True, message)
            return _PROBE
        label = f"VTK_DEFAULT_OPENGL_WINDOW={value}" if value else "VTK's default window"
        reasons.append(f"{label}: {message}")
    _PROBE = (False, "off-screen rendering is unavailable (" + "; ".join(reasons) + "); " + INSTALL_HINT)
    return _PROBE


def _require_rendering() -> None:
    ok, message = probe_rendering()
    if not ok:
        raise RenderError(message)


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

_VIEWS = {  # (direction from the focal point to the camera, for up = z; the same for up = y)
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


def camera_for(points, view: str = "iso", zoom: float = 1.0, up: str = "z") -> Camera:
    """A camera ``(position, focal point, up)`` that frames ``points`` from ``view``.

    ``points`` is one array (3, N) or a list of them (m). ``view`` is ``"front"``, ``"back"``,
    ``"side"``, ``"top"`` or ``"iso"``, relative to the ``up`` axis (``"z"`` or ``"y"``): with z up
    the front view looks from −y, the side view from +x; with y up from +z and +x. The focal
    point is the bounding box's centre; the distance fits the sphere about it through the farthest
    point in a 30° view with a small margin, divided by ``zoom``.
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
    distance = _MARGIN * radius / np.sin(np.radians(0.5 * _VIEW_ANGLE)) / zoom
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
    plotter = pv.Plotter(off_screen=True, window_size=(width, height))
    plotter.set_background(background)
    return plotter


def _add_layers(plotter, layers: list[Layer], cmap, clim, title) -> None:
    for layer in layers:
        data = layer.dataset()
        smooth = layer.smooth_shading and data.n_cells > 0
        # split_sharp_edges: smooth shading of a limb, crisp edges of a cut or a box
        kwargs = dict(
            opacity=layer.opacity, show_edges=layer.show_edges, smooth_shading=smooth, split_sharp_edges=smooth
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
                    "vertical": True,
                    "position_x": 0.8,
                    "position_y": 0.1,
                    "width": 0.06,
                    "height": 0.8,
                    "n_labels": 5,
                    "fmt": "%.3g",
                },
            )
        else:
            kwargs.update(color=layer.color)
        if data.n_points:
            plotter.add_mesh(data, **kwargs)
    if title:
        plotter.add_text(title, font_size=12, color="black")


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

        image = np.asarray(Image.fromarray(image).resize((width, height), Image.LANCZOS))
    return np.ascontiguousarray(image, dtype=np.uint8)


def _write_image(path: PathLike, image: np.ndarray) -> Path:
    import imageio.v3 as iio

    return atomic_write(path, lambda tmp: iio.imwrite(tmp, image))


def _write_gif(path: PathLike, images: list[np.ndarray], fps: float) -> Path:
    import imageio.v3 as iio

    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    stack = np.stack(images)
    return atomic_write(path, lambda tmp: iio.imwrite(tmp, stack, duration=1000.0 / fps, loop=0))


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
        _write_image(path, image)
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
    position, focal, up_vector = camera_for([layer.points for layer in layers], view, zoom, up)
    position, focal = np.asarray(position), np.asarray(focal)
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
    return _write_gif(path_gif, images, fps)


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
            plotter.clear_actors()  # also the scalar bars and the title
            layers = [replace(layer, clim=shared[i]) if i in shared else layer for i, layer in enumerate(layers)]
            _add_layers(plotter, layers, cmap, clim, title)
            _set_camera(plotter, camera)
            images.append(_shot(plotter, size))
    finally:
        plotter.close()
    return _write_gif(path_gif, images, fps)
