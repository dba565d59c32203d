"""Finished pictures as numpy ``(H, W, 3)`` uint8 images: written atomically (PNG, GIF, MP4) and
composed with Pillow (:func:`side_by_side`, :func:`caption`, :func:`contact_sheet`)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..atomic import atomic_write
from .probe import RenderError

PathLike = str | os.PathLike


def write_png(path: PathLike, image: np.ndarray) -> Path:
    """Write an image (H, W, 3) uint8 to ``path`` (PNG), atomically."""
    import imageio.v3 as iio

    return atomic_write(path, lambda tmp: iio.imwrite(tmp, image))


def write_gif(path: PathLike, images: Sequence[np.ndarray], fps: float) -> Path:
    """An endless GIF of ``images`` (each (H, W, 3) uint8, one size) at ``fps``, atomically."""
    import imageio.v3 as iio

    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    stack = np.stack(images)
    return atomic_write(path, lambda tmp: iio.imwrite(tmp, stack, duration=1000.0 / fps, loop=0))


def can_write_mp4() -> bool:
    """True when imageio's ffmpeg writer (the ``imageio-ffmpeg`` package) is installed."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


def write_mp4(path: PathLike, images: Sequence[np.ndarray], fps: float) -> Path:
    """An H.264 MP4 (yuv420p, plays in browsers) of ``images`` at ``fps``, atomically.

    Needs ``imageio-ffmpeg`` (:func:`can_write_mp4`); raises :class:`RenderError` without it. Odd
    sizes are padded by one white row / column (the codec wants even sizes).
    """
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    if not can_write_mp4():
        raise RenderError("MP4 needs the imageio-ffmpeg package (pip install imageio-ffmpeg)")
    import imageio.v2 as iio2

    height, width = images[0].shape[:2]
    pad = ((0, height % 2), (0, width % 2), (0, 0))

    def write(tmp: Path) -> None:
        with iio2.get_writer(
            tmp,
            format="FFMPEG",
            mode="I",
            fps=float(fps),
            codec="libx264",
            pixelformat="yuv420p",
            macro_block_size=1,
            ffmpeg_log_level="error",
        ) as writer:
            for image in images:
                writer.append_data(np.pad(image, pad, constant_values=255))  # type: ignore[attr-defined]

    return atomic_write(path, write)


# --------------------------------------------------------------------------------------------
# composing finished images


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: one fixed bitmap font
        return ImageFont.load_default()


def caption(image: np.ndarray, text: str, height: int = 28, font_size: int = 16, where: str = "top") -> np.ndarray:
    """``image`` with a white band of ``height`` pixels above (``where='top'``) or below it holding
    ``text`` (black, left-aligned)."""
    from PIL import Image, ImageDraw

    band = Image.new("RGB", (image.shape[1], int(height)), "white")
    ImageDraw.Draw(band).text((8, (height - font_size) // 2 - 1), text, fill="black", font=_font(font_size))
    parts = [np.asarray(band), image] if where == "top" else [image, np.asarray(band)]
    return np.ascontiguousarray(np.concatenate(parts, axis=0), dtype=np.uint8)


def side_by_side(images: Sequence[np.ndarray], gap: int = 0) -> np.ndarray:
    """Images of one height next to each other (white ``gap`` pixels between them)."""
    images = [np.asarray(im, dtype=np.uint8) for im in images]
    if not images or len({im.shape[0] for im in images}) != 1:
        raise ValueError("side_by_side: give one or more images of the same height")
    parts = []
    for i, image in enumerate(images):
        if i and gap:
            parts.append(np.full((image.shape[0], gap, 3), 255, np.uint8))
        parts.append(image[..., :3])
    return np.ascontiguousarray(np.concatenate(parts, axis=1))


def contact_sheet(
    images: Sequence[np.ndarray], columns: int = 4, labels: Sequence[str] | None = None, scale: float = 0.5
) -> np.ndarray:
    """One image holding ``images`` (one size) on a grid of ``columns``, each shrunk by ``scale`` and
    labelled below by ``labels`` (e.g. the frame and time)."""
    from PIL import Image

    if not images:
        raise ValueError("contact_sheet: no images")
    if labels is not None and len(labels) != len(images):
        raise ValueError(f"contact_sheet: {len(labels)} labels for {len(images)} images")
    height, width = images[0].shape[:2]
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    tiles = []
    for i, image in enumerate(images):
        tile = np.asarray(Image.fromarray(np.asarray(image, np.uint8)).resize(size, Image.Resampling.LANCZOS))
        tiles.append(caption(tile, labels[i], height=22, font_size=13, where="bottom") if labels is not None else tile)
    columns = max(1, min(int(columns), len(tiles)))
    blank = np.full_like(tiles[0], 255)
    rows = [
        side_by_side((tiles[r : r + columns] + [blank] * columns)[:columns], gap=4)
        for r in range(0, len(tiles), columns)
    ]
    gap_row = np.full((4, rows[0].shape[1], 3), 255, np.uint8)
    out = [rows[0]]
    for row in rows[1:]:
        out += [gap_row, row]
    return np.ascontiguousarray(np.concatenate(out, axis=0))
