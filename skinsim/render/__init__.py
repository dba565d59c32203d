"""Off-screen pictures: PyVista snapshots (PNG), turntables, animations (GIF, MP4), contact sheets.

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

Every picture is lit by the same rig of camera lights (a key light above and left of the camera, a
fill from the right, a dim rim from behind), so the shading does not depend on where the camera is
and works off-screen. :class:`Renderer` keeps one off-screen window for many pictures of the same
size (a flipbook); :func:`side_by_side`, :func:`caption` and :func:`contact_sheet` compose finished
images (numpy ``(H, W, 3)`` uint8) with Pillow.
"""

from __future__ import annotations

from .images import can_write_mp4, caption, contact_sheet, side_by_side, write_gif, write_mp4, write_png
from .probe import INSTALL_HINT, RenderError, probe_rendering
from .scene import Camera, Layer, Renderer, animation_gif, camera_for, render_frame, turntable

__all__ = [
    "RenderError",
    "Layer",
    "Renderer",
    "Camera",
    "probe_rendering",
    "camera_for",
    "render_frame",
    "turntable",
    "animation_gif",
    "side_by_side",
    "caption",
    "contact_sheet",
    "write_png",
    "write_gif",
    "write_mp4",
    "can_write_mp4",
    "INSTALL_HINT",
]
