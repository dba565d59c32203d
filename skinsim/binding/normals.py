"""Normals for the tracking passes: area-weighted vertex normals and Phong normals at bindings."""

from __future__ import annotations

import numpy as np

from .closest import _corners, _dot


def vertex_normals(surf_points, triangles):
    """Area-weighted unit vertex normals, ``(3, N)``: sum of incident face cross products, normalized.

    A vertex with no incident triangle of nonzero area gets a zero normal.
    """
    surf_points = np.asarray(surf_points, dtype=float)
    triangles = np.asarray(triangles)
    a, b, c = surf_points[:, triangles[0]], surf_points[:, triangles[1]], surf_points[:, triangles[2]]
    face = np.cross(b - a, c - a, axis=0)                      # |face| = 2 area
    N = surf_points.shape[1]
    normals = np.empty((3, N))
    idx = triangles.ravel()
    for i in range(3):
        normals[i] = np.bincount(idx, weights=np.tile(face[i], 3), minlength=N)
    norm = np.sqrt(_dot(normals, normals))
    return normals / np.where(norm > 0.0, norm, 1.0)


_vertex_normals = vertex_normals


def phong_normals(surf_points, triangles, binding, vertex_normals=None):
    """Unit normals at the bound points, interpolated from vertex normals (Phong) and renormalized.

    Parameters
    ----------
    surf_points : (3, N) float, triangles : (3, T) int
        The target surface.
    binding : Binding
    vertex_normals : (3, N) float, optional
        Precomputed unit vertex normals (e.g. shared by several bindings in one step); by default the
        area-weighted normals of :func:`vertex_normals`.

    Returns
    -------
    (3, n) float
        Unit normals. Where the interpolated normal vanishes (opposite vertex normals, a degenerate
        patch), the bound triangle's face normal is used; where that vanishes too, the normal is zero.
    """
    if vertex_normals is None:
        vertex_normals = _vertex_normals(surf_points, triangles)
    nrm = binding._interpolate(vertex_normals, triangles)
    length = np.sqrt(_dot(nrm, nrm))
    weak = length <= 1e-12
    if np.any(weak):
        idx = np.flatnonzero(weak)
        a, b, c = _corners(np.asarray(surf_points, dtype=float), np.asarray(triangles),
                           binding.triangle[idx])
        face = np.cross(b - a, c - a, axis=0)
        nrm[:, idx] = face
        length[idx] = np.sqrt(_dot(face, face))
    return nrm / np.where(length > 0.0, length, 1.0)
