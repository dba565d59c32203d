"""Exact closest points of query points on triangles (Ericson's region tests, vectorized).

:func:`closest_point_on_triangles` and the pieces the searches of :mod:`skinsim.binding.bind` reuse:
the per-triangle part of the test (:func:`_triangle_frames`, computed once per triangle) and the
per-pair part (:func:`_closest_core`). Degenerate triangles are also tested against their edges.
"""

from __future__ import annotations

import numpy as np

# A triangle whose squared doubled area |ab x ac|^2 is below this fraction of (longest edge)^4 is
# treated as degenerate: its face-region formula divides by ~0, so the closest point is also taken over
# its three edges (exact for a segment-like triangle; the face result is kept where it is valid and
# closer).
_DEGENERATE_AREA2 = 1e-8


def _dot(u, w):
    return u[0] * w[0] + u[1] * w[1] + u[2] * w[2]


def _closest_on_segments(q, a, b):
    """Closest point of ``q`` on segment ``ab`` (all (3, n)); robust for a zero-length segment."""
    ab = b - a
    ab2 = _dot(ab, ab)
    t = _dot(q - a, ab) / np.where(ab2 > 0.0, ab2, 1.0)
    t = np.clip(t, 0.0, 1.0)
    r = q - (a + t * ab)
    return t, _dot(r, r)


def _triangle_frames(a, b, c):
    """Per-triangle quantities of the closest-point test: edges, their Gram entries, degeneracy."""
    ab = b - a
    ac = c - a
    abab = _dot(ab, ab)
    abac = _dot(ab, ac)
    acac = _dot(ac, ac)
    bc2 = abab - 2.0 * abac + acac
    area2 = abab * acac - abac * abac                           # |ab x ac|^2
    longest2 = np.maximum(np.maximum(abab, acac), bc2)
    degenerate = ~(area2 > _DEGENERATE_AREA2 * longest2 * longest2)
    return ab, ac, abab, abac, acac, degenerate


def _closest_core(ap, ab, ac, abab, abac, acac, degenerate):
    """Barycentrics ``(v, w)`` (weights of b and c) and squared distance of ``a + ap`` to each triangle.

    ``ap = q - a``. Ericson's region tests with masks; the six dot products of the reference algorithm
    reduce to two per query (``d1 = ab.ap``, ``d2 = ac.ap``) plus the triangle's Gram entries.
    """
    d1 = _dot(ab, ap)
    d2 = _dot(ac, ap)
    d3 = d1 - abab          # ab.(q - b)
    d4 = d2 - abac          # ac.(q - b)
    d5 = d1 - abac          # ab.(q - c)
    d6 = d2 - acac          # ac.(q - c)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4

    # Region masks in Ericson's order; each later region applies only where no earlier one did.
    in_a = (d1 <= 0.0) & (d2 <= 0.0)
    in_b = (d3 >= 0.0) & (d4 <= d3)
    in_ab = (vc <= 0.0) & (d1 >= 0.0) & (d3 <= 0.0)
    in_c = (d6 >= 0.0) & (d5 <= d6)
    in_ac = (vb <= 0.0) & (d2 >= 0.0) & (d6 <= 0.0)
    in_bc = (va <= 0.0) & ((d4 - d3) >= 0.0) & ((d5 - d6) >= 0.0)

    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        t_ac = d2 / (d2 - d6)
        t_ab = d1 / (d1 - d3)
    # a zero denominator in an edge region means a zero-length edge: any point of it will do
    t_bc = np.where(np.isfinite(t_bc), t_bc, 0.0)
    t_ac = np.where(np.isfinite(t_ac), t_ac, 0.0)
    t_ab = np.where(np.isfinite(t_ab), t_ab, 0.0)
    # Assign from the last region to the first so that the first matching region wins.
    v = np.where(in_bc, 1.0 - t_bc, v)
    w = np.where(in_bc, t_bc, w)
    v = np.where(in_ac, 0.0, v)
    w = np.where(in_ac, t_ac, w)
    v = np.where(in_c, 0.0, v)
    w = np.where(in_c, 1.0, w)
    v = np.where(in_ab, t_ab, v)
    w = np.where(in_ab, 0.0, w)
    v = np.where(in_b, 1.0, v)
    w = np.where(in_b, 0.0, w)
    v = np.where(in_a, 0.0, v)
    w = np.where(in_a, 0.0, w)
    r = ap - v * ab - w * ac
    dist2 = _dot(r, r)

    # Degenerate triangles: the face formula divided by ~0; take the best of the three edges unless the
    # face result is valid and closer.
    bad = degenerate | ~np.isfinite(dist2)
    if np.any(bad):
        idx = np.flatnonzero(bad)
        api, abi, aci = ap[:, idx], ab[:, idx], ac[:, idx]
        zero = np.zeros_like(api)
        t, best_d2 = _closest_on_segments(api, zero, abi)       # edge ab
        best_v, best_w = t, np.zeros_like(t)
        t, d2s = _closest_on_segments(api, zero, aci)           # edge ac
        better = d2s < best_d2
        best_v, best_w, best_d2 = (np.where(better, 0.0, best_v), np.where(better, t, best_w),
                                   np.where(better, d2s, best_d2))
        t, d2s = _closest_on_segments(api, abi, aci)            # edge bc
        better = d2s < best_d2
        best_v, best_w, best_d2 = (np.where(better, 1.0 - t, best_v), np.where(better, t, best_w),
                                   np.where(better, d2s, best_d2))
        vi, wi, di = v[idx], w[idx], dist2[idx]
        face_ok = (np.isfinite(di) & (vi >= -1e-12) & (wi >= -1e-12) & (vi + wi <= 1.0 + 1e-12)
                   & (di < best_d2))
        take = idx[~face_ok]
        v[take] = best_v[~face_ok]
        w[take] = best_w[~face_ok]
        dist2[take] = best_d2[~face_ok]
    return v, w, dist2


def closest_point_on_triangles(q, a, b, c):
    """Exact closest point of each query point on its triangle.

    Ericson's region tests (Real-Time Collision Detection, 5.1.5), vectorized with masks: the Voronoi
    regions of the vertices, then of the edges, then the face. Degenerate triangles (needles, slivers,
    zero area, coincident corners) are also checked against their three edges, so the result stays exact
    where the face formula would divide by ~0.

    Parameters
    ----------
    q, a, b, c : (3, n) float
        Query points and the three corners of the triangle each is tested against (m).

    Returns
    -------
    cp : (3, n) float
        Closest points (m), ``cp = bary[0] a + bary[1] b + bary[2] c``.
    bary : (3, n) float
        Barycentric coordinates, each in [0, 1], summing to 1.
    dist2 : (n,) float
        Squared distance ``|q - cp|^2`` (m^2).
    """
    q = np.asarray(q, dtype=float)
    a = np.asarray(a, dtype=float)
    ab, ac, abab, abac, acac, degenerate = _triangle_frames(a, np.asarray(b, dtype=float),
                                                          np.asarray(c, dtype=float))
    v, w, dist2 = _closest_core(q - a, ab, ac, abab, abac, acac, degenerate)
    bary = np.stack([1.0 - v - w, v, w])
    cp = a + v * ab + w * ac
    return cp, bary, dist2


def _corners(surf_points, triangles, tri):
    t = triangles[:, tri]
    return surf_points[:, t[0]], surf_points[:, t[1]], surf_points[:, t[2]]
