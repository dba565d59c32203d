"""Mesh files: tet meshes and triangle surfaces read and written with meshio (writes atomic).

Loading validates (:mod:`skinsim.mesh.validation`) and names the file in every :class:`MeshError`;
saving goes through :func:`skinsim.atomic.atomic_write`, so a failed write leaves the previous file.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import numpy as np
import skfem

from ..atomic import atomic_write
from ..readers import read_with
from .topology import Surface, _compact, weld_vertices
from .validation import MeshWarning, PathLike, _plain_error, validate_tets

logger = logging.getLogger(__name__)

_TET_CELL_TYPES = ("tetra", "tetra10")
_SURFACE_CELL_TYPES = ("triangle", "quad", "polygon")


# --------------------------------------------------------------------------------------------
# files


def _read(path: PathLike):
    import meshio

    # meshio exits instead of raising on some formats: read_with names the file whatever it does
    return read_with(meshio.read, Path(path), lambda problem: _plain_error(path, f"cannot read mesh: {problem}"))


def _cell_summary(mesh) -> str:
    if not mesh.cells:
        return "no cells"
    counts: dict[str, int] = {}
    for block in mesh.cells:
        counts[block.type] = counts.get(block.type, 0) + len(block.data)
    return ", ".join(f"{k} ({v})" for k, v in counts.items())


def load_tet_mesh(path: PathLike, fix_orientation: bool = True) -> skfem.MeshTet1:
    """Read a tet mesh (``.msh``, ``.vtu``, ``.vtk``, any format meshio reads).

    Takes every ``tetra`` cell block (``tetra10``: its four corner nodes); vertices no tet
    references (other cells' nodes, quadratic mid-edge nodes) are dropped. Named cell sets
    (gmsh physical volumes) become the mesh's subdomains (element ids). Inverted tets are
    reoriented (a :class:`MeshWarning` naming the file, the count and the ids, also logged at INFO)
    unless ``fix_orientation=False``, when they are an error. Returns a validated
    :class:`skfem.MeshTet1`, positions in the file's units (m).

    Raises :class:`MeshError` naming the file: unreadable, no tets (with the cell types found),
    2D points, or any error of :func:`validate_tets`.
    """
    mesh = _read(path)
    blocks = [(i, b) for i, b in enumerate(mesh.cells) if b.type in _TET_CELL_TYPES]
    if not blocks:
        raise _plain_error(path, f"no tetrahedra in the file (found: {_cell_summary(mesh)})")
    points = np.asarray(mesh.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise _plain_error(path, f"tet mesh points must be 3D, got shape {points.shape}")
    read = np.concatenate([np.asarray(b.data)[:, :4] for _, b in blocks], axis=0).T
    tets = validate_tets(points.T, read, source=path, fix_orientation=fix_orientation)
    flipped = np.flatnonzero(np.any(tets != read, axis=0))
    if flipped.size:  # said, not only logged: the user's file is not what runs
        warnings.warn(
            MeshWarning(
                f"{path}: {flipped.size} of {tets.shape[1]} tetrahedra were inverted and are reoriented "
                f"(ids {', '.join(map(str, flipped[:10]))}{', ...' if flipped.size > 10 else ''})",
                source=str(path),
                ids=flipped,
            ),
            stacklevel=2,
        )

    subdomains = {}
    offsets = np.cumsum([0] + [len(b.data) for _, b in blocks])
    for name, per_block in (mesh.cell_sets or {}).items():
        if name.startswith("gmsh:"):
            continue
        ids = [
            offsets[j] + np.asarray(per_block[i], dtype=np.int64)
            for j, (i, _) in enumerate(blocks)
            if i < len(per_block) and per_block[i] is not None and len(per_block[i])
        ]
        if ids:
            subdomains[name] = np.concatenate(ids).astype(np.int32)

    used, inverse = np.unique(tets, return_inverse=True)
    if used.size < points.shape[0]:
        logger.info("%s: dropped %d vertices no tetrahedron references", path, points.shape[0] - used.size)
    return skfem.MeshTet1(
        np.ascontiguousarray(points[used].T), inverse.reshape(tets.shape), _subdomains=subdomains or None
    )


def load_surface(path: PathLike, require_manifold: bool = True, weld: bool = False) -> Surface:
    """Read a triangle surface (``.obj``, ``.ply``, ``.stl``, ``.vtu``, ``.vtk``, ``.msh``, ...).

    Takes the ``triangle`` cells; ``quad`` cells are split into ``(0, 1, 2), (0, 2, 3)`` and
    ``polygon`` cells fanned from their first vertex. When the file also holds other cells (a
    ``.msh`` with tets and boundary triangles), vertices no surface cell references are dropped and
    ``node_map`` records the file's point index of each vertex. ``weld=True`` merges coincident
    vertices (:func:`weld_vertices`) before validating. 2D points get ``z = 0``. Positions in
    the file's units (m).

    Raises :class:`MeshError` naming the file: unreadable, no surface cells (with the cell types
    found), or any error of :func:`validate_surface`.
    """
    mesh = _read(path)
    pieces = []
    for block in mesh.cells:
        data = np.asarray(block.data, dtype=np.intp)
        if block.type == "triangle":
            pieces.append(data)
        elif block.type in ("quad", "polygon"):
            for i in range(1, data.shape[1] - 1):
                pieces.append(data[:, [0, i, i + 1]])
    if not pieces:
        raise _plain_error(path, f"no triangles or quads in the file (found: {_cell_summary(mesh)})")
    points = np.asarray(mesh.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise _plain_error(path, f"surface points must be 2D or 3D, got shape {points.shape}")
    if points.shape[1] == 2:
        points = np.hstack([points, np.zeros((points.shape[0], 1))])
    surface = Surface(points.T, np.concatenate(pieces, axis=0).T)
    if any(b.type not in _SURFACE_CELL_TYPES for b in mesh.cells):
        surface = _compact(Surface(surface.points, surface.triangles, np.arange(surface.n_points)))
    if weld:
        surface = weld_vertices(surface)
    surface.validate(source=path, require_manifold=require_manifold)
    return surface


def save_surface(surface: Surface, path: PathLike, file_format: str | None = None) -> None:
    """Write a surface with meshio (format from the extension, or ``file_format``), atomically.

    Only points (m) and triangles are written; ``node_map`` is not.
    """
    import meshio

    triangles = surface.triangles.T
    if (file_format or Path(path).suffix.lower().lstrip(".")) == "ply":
        triangles = triangles.astype(np.int32)  # PLY has no 64-bit integers
    mesh = meshio.Mesh(surface.points.T, [("triangle", triangles)])
    atomic_write(path, lambda tmp: meshio.write(tmp, mesh, file_format=file_format))


def save_tet_mesh(mesh: skfem.MeshTet1, path: PathLike, file_format: str | None = None) -> None:
    """Write a tet mesh's points (m) and tets with meshio, atomically (subdomains not written)."""
    import meshio

    out = meshio.Mesh(np.asarray(mesh.p).T, [("tetra", np.asarray(mesh.t).T)])
    atomic_write(path, lambda tmp: meshio.write(tmp, out, file_format=file_format))
