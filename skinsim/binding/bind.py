"""Bindings of points to a triangle surface, made once over the whole surface and updated locally.

:class:`Binding` (a triangle id and barycentric coordinates per point), :func:`bind_global` (the exact
closest point over the whole target) and :func:`rebind_local` (the closest point among the k-ring of the
bound triangle, with a compiled loop when numba is available), all on the closest-point test of
:mod:`skinsim.binding.closest`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .closest import _DEGENERATE_AREA2, _closest_core, _corners, _dot, _triangle_frames, closest_point_on_triangles

try:  # the approved accelerator (a compiled rebind_local); everything works without it
    from numba import njit
except ImportError:  # pragma: no cover - exercised only where numba is missing
    njit = None  # type: ignore[assignment]

# Points per block in rebind_local; (point, candidate) pairs per batch in bind_global's wide search.
_REBIND_BLOCK = 8192
_PAIRS_PER_BATCH = 1 << 21


class BindingError(ValueError):
    """A skin vertex could not be bound (no target triangle within ``max_distance``)."""

    def __init__(self, message, vertices=None):
        super().__init__(message)
        #: ids of the vertices that could not be bound, ``(m,)`` int
        self.vertices = np.asarray([] if vertices is None else vertices, dtype=np.int64)


@dataclass
class Binding:
    """Points bound to a triangle surface: a triangle id and barycentric coordinates per point.

    A binding is independent of where the surface is: evaluate it on any positions of the same triangle
    mesh (the rest pose, the deformed target) with :meth:`points` and :meth:`velocities`.
    """

    #: bound triangle of each point, ``(n,)`` int; ``-1`` marks a point that could not be bound
    #: (only produced by ``bind_global(..., on_missing='return')``, with NaN barycentrics)
    triangle: np.ndarray
    #: barycentric coordinates in the bound triangle, ``(3, n)`` float, dimensionless, summing to 1
    bary: np.ndarray

    def __post_init__(self):
        self.triangle = np.asarray(self.triangle, dtype=np.int64)
        self.bary = np.asarray(self.bary, dtype=float)
        if self.triangle.ndim != 1 or self.bary.shape != (3, self.triangle.shape[0]):
            raise ValueError(
                f"Binding: triangle must be (n,) and bary (3, n); got {self.triangle.shape} and {self.bary.shape}"
            )

    def __len__(self):
        return self.triangle.shape[0]

    def copy(self):
        return Binding(self.triangle.copy(), self.bary.copy())

    def _interpolate(self, values, triangles):
        # np.take along the last axis is several times faster than fancy indexing on axis 1
        corners = np.take(np.asarray(triangles), self.triangle, axis=1)  # (3 corners, n)
        values = np.asarray(values)
        out = np.take(values, corners[0], axis=-1) * self.bary[0]
        out += np.take(values, corners[1], axis=-1) * self.bary[1]
        out += np.take(values, corners[2], axis=-1) * self.bary[2]
        return out

    def points(self, surface_points, triangles):
        """Bound points ``(3, n)`` (m) on the surface given by ``(3, N)`` points and ``(3, T)`` triangles."""
        return self._interpolate(surface_points, triangles)

    def velocities(self, surface_velocities, triangles):
        """Velocities of the bound material points, ``(3, n)`` (m/s), the same interpolation.

        This is the velocity of the surface point the binding holds (fixed triangle and barycentrics), not
        including any sliding of the binding itself, which is what a kinematic target velocity needs.
        """
        return self._interpolate(surface_velocities, triangles)


def bind_global(q, surf_points, triangles, max_distance=None, candidates=8, on_missing="raise"):
    """Bind each query point to its exact closest point on the whole surface.

    Candidates come from a KD-tree over triangle centroids. The ``candidates`` nearest centroids are
    tested exactly, which bounds the distance ``d_best`` from above. Every triangle lies within
    ``R = max_t max_corner |corner - centroid_t|`` of its centroid, so only a triangle whose centroid is
    within ``d_best + R`` can be closer; every such triangle not yet tested is tested too. The result is
    therefore the true closest point (ties between triangles that share the closest point are broken
    arbitrarily). The cost grows with the number of centroids in that ball: points far from a finely
    tessellated surface, or a surface with a few huge triangles (large ``R``), cost more.

    Parameters
    ----------
    q : (3, n) float
        Points to bind (m).
    surf_points : (3, N) float, triangles : (3, T) int
        The target surface.
    max_distance : float, optional
        A point with no triangle within this distance (m) is not bound: it is reported.
    candidates : int
        Initial number of centroid candidates per point (only a speed knob: the result is exact).
    on_missing : {'raise', 'return'}
        ``'raise'``: raise :class:`BindingError` naming the unbound vertex ids. ``'return'``: return
        ``(binding, missing_ids)``, with ``triangle = -1`` and NaN barycentrics for those vertices.

    Returns
    -------
    Binding, or ``(Binding, missing (m,) int)`` with ``on_missing='return'``.
    """
    if on_missing not in ("raise", "return"):
        raise ValueError(f"bind_global: on_missing must be 'raise' or 'return', got {on_missing!r}")
    q = np.asarray(q, dtype=float)
    surf_points = np.asarray(surf_points, dtype=float)
    triangles = np.asarray(triangles)
    if q.ndim != 2 or q.shape[0] != 3:
        raise ValueError(f"bind_global: q must be (3, n), got {q.shape}")
    if triangles.ndim != 2 or triangles.shape[0] != 3 or triangles.shape[1] == 0:
        raise ValueError(f"bind_global: triangles must be (3, T) with T > 0, got {triangles.shape}")
    n = q.shape[1]
    T = triangles.shape[1]
    corners = surf_points[:, triangles]  # (3, 3 corners, T)
    centroids = corners.mean(axis=1)
    radius = np.sqrt(np.max(np.sum((corners - centroids[:, None, :]) ** 2, axis=0)))
    tree = cKDTree(centroids.T)

    best_tri = np.zeros(n, dtype=np.int64)
    best_bary = np.zeros((3, n))
    best_d2 = np.full(n, np.inf)

    def test(rows, tri):
        """Exact distances of pairs (rows, tri); keep the best per row (rows sorted, tri valid)."""
        if rows.size == 0:
            return
        a, b, c = _corners(surf_points, triangles, tri)
        _, bary, d2 = closest_point_on_triangles(q[:, rows], a, b, c)
        starts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
        seg_min = np.minimum.reduceat(d2, starts)
        owner = np.repeat(np.arange(starts.size), np.diff(np.r_[starts, rows.size]))
        hit = np.flatnonzero(d2 <= seg_min[owner])
        first = hit[np.r_[True, owner[hit[1:]] != owner[hit[:-1]]]]
        r = rows[first]
        better = d2[first] < best_d2[r]
        r, first = r[better], first[better]
        best_d2[r] = d2[first]
        best_tri[r] = tri[first]
        best_bary[:, r] = bary[:, first]

    # Phase 1: the k nearest centroids give an upper bound on each distance.
    k = max(1, min(int(candidates), T))
    cd, ci = tree.query(q.T, k=k)
    cd = cd.reshape(n, k)
    ci = ci.reshape(n, k)
    test(np.repeat(np.arange(n), k), ci.ravel())
    # Phase 2: a triangle can only beat d_best if its centroid is within d_best + R; test every such
    # triangle not tested yet. Rows whose k-th centroid is already beyond that bound are certified.
    reach = np.sqrt(best_d2) + radius
    if max_distance is not None:
        # beyond max_distance only "is anything within max_distance?" matters
        reach = np.minimum(reach, float(max_distance) + radius)
    todo = np.flatnonzero(cd[:, -1] < reach) if k < T else np.empty(0, dtype=np.int64)
    if todo.size:
        counts = tree.query_ball_point(q[:, todo].T, reach[todo], return_length=True)
        # group rows by a power-of-two k >= their ball count: one padded k-NN query per group
        bucket = np.ceil(np.log2(np.maximum(counts, 1))).astype(np.int64)
        for e in np.unique(bucket):
            kk = int(min(2**e, T))
            if kk <= k:
                continue  # these balls hold no more centroids than phase 1 tested
            group = todo[bucket == e]
            per_batch = max(1, _PAIRS_PER_BATCH // kk)  # bounds the memory of far-away points
            for lo in range(0, group.size, per_batch):
                rows = group[lo : lo + per_batch]
                dj, cj = tree.query(q[:, rows].T, k=kk)
                dj = dj.reshape(rows.size, kk)[:, k:]  # the first k were tested in phase 1
                cj = cj.reshape(rows.size, kk)[:, k:]
                valid = dj <= reach[rows, None]
                test(np.repeat(rows, valid.sum(axis=1)), cj[valid])

    missing = np.empty(0, dtype=np.int64)
    if max_distance is not None:
        missing = np.flatnonzero(best_d2 > float(max_distance) ** 2)
    if missing.size:
        if on_missing == "raise":
            shown = ", ".join(str(i) for i in missing[:20]) + (" ..." if missing.size > 20 else "")
            raise BindingError(
                f"bind_global: {missing.size} vertices have no target triangle within max_distance="
                f"{max_distance}: vertex ids {shown}",
                missing,
            )
        best_tri[missing] = -1
        best_bary[:, missing] = np.nan
    binding = Binding(best_tri, best_bary)
    if on_missing == "return":
        return binding, missing
    return binding


def rebind_local(q, surf_points, triangles, binding, neighborhoods, keep_within=None, backend="auto", on_threads=None):
    """Rebind each point to its closest point among the triangles near its current triangle.

    Only the triangles in the precomputed neighbourhood of the currently bound triangle are searched
    (``neighborhoods[t]`` = the triangles within k vertex-rings of ``t``, itself included), so the
    binding moves continuously over the surface and never jumps across a fold to a sheet that is close in
    space but far along the surface. The current triangle is the incumbent and keeps the binding on a tie
    (no flicker between triangles sharing the closest point).

    Vectorized over points (in blocks of points, to stay in cache): one flat array of (point, ring
    triangle) pairs; a bounding-sphere cull (``|q - centroid_t| - radius_t`` against the smaller of the
    incumbent's exact distance and the nearest ring centroid's distance) drops the triangles that cannot
    win, the survivors get the exact test, and a segmented minimum picks the winner. The result is the
    exact closest point over the ring. With numba installed a compiled per-point loop does the same
    (same cull, same region tests, same tie rule) without the flat pair arrays; ``backend='numpy'``
    forces the vectorized path (tests hold the two equal).

    Lazy rebinding (``keep_within``): a point whose offset from its bound point, projected on the plane
    of the bound triangle, is at most ``keep_within[t]`` of its bound triangle ``t`` keeps its binding
    unsearched: the closest point of that plane is still within that distance of the binding. Points
    sliding slowly over the target are then searched only every few steps.

    Parameters
    ----------
    q : (3, n) float
        Current positions of the bound points (m).
    surf_points : (3, N) float, triangles : (3, T) int
        The target surface now.
    binding : Binding
        Current binding (every ``triangle >= 0``).
    neighborhoods : (indptr (T + 1,), indices) int
        CSR neighbourhood of each triangle (``skinsim.mesh.k_ring_triangles``); each row non-empty.
    keep_within : (T,) float, optional
        Per target triangle, the in-plane offset (m) below which a point bound to it is not searched
        again; ``None`` searches every point.
    backend : {'auto', 'numpy'}
        ``'auto'``: the compiled loop when numba is available.
    on_threads : callable, optional
        ``on_threads(pass_over, n)`` runs ``pass_over(lo, hi)`` over disjoint ranges covering the ``n``
        points (each concurrently, say on the caller's thread pool) and returns their results in a list;
        the compiled loop then runs on those ranges (the same bindings for any split). ``None``: one range.

    Returns
    -------
    Binding
        A new binding (the input is not modified).
    """
    if backend not in ("auto", "numpy"):
        raise ValueError(f"rebind_local: backend must be 'auto' or 'numpy', got {backend!r}")
    indptr, indices = neighborhoods
    indptr = np.asarray(indptr)
    indices = np.asarray(indices)
    q = np.asarray(q, dtype=float)
    tri = binding.triangle
    n = tri.shape[0]
    compiled = _rebind_jit is not None and backend != "numpy"
    if not compiled or np.any(tri < 0) or np.any(tri >= indptr.shape[0] - 1) or np.any(indptr[1:] <= indptr[:-1]):
        # the per-point checks (an unbound point, an empty neighbourhood) where the cheap tests over the
        # ids and the neighbourhoods say one may fail: a gather per point the compiled path need not pay
        start, sizes = _check_rebind_input(tri, indptr)
    if n == 0:
        return binding.copy()
    surf_points = np.asarray(surf_points, dtype=float)
    triangles = np.asarray(triangles)
    if keep_within is not None:
        keep_within = np.ascontiguousarray(keep_within, dtype=float)
        if keep_within.shape != (triangles.shape[1],):
            raise ValueError(f"rebind_local: keep_within must be ({triangles.shape[1]},), got {keep_within.shape}")
    if compiled:
        # the per-triangle part of the test once per triangle, packed by one compiled pass (the same
        # formulas and order of operations as _triangle_frames and the centroid/radius below)
        packed = np.empty((triangles.shape[1], _PACK_WIDTH))
        _pack_jit(np.ascontiguousarray(surf_points), np.ascontiguousarray(triangles, dtype=np.int64), packed)
        best_tri = np.empty(n, dtype=np.int64)
        bary = np.empty((3, n))
        args = (
            np.ascontiguousarray(q),
            np.ascontiguousarray(tri, dtype=np.int64),
            np.ascontiguousarray(indptr, dtype=np.int64),
            np.ascontiguousarray(indices, dtype=np.int64),
            packed,
            np.ascontiguousarray(binding.bary),
            np.empty(0) if keep_within is None else keep_within,
            best_tri,
            bary,
        )
        if on_threads is None:
            _rebind_jit(*args, 0, n)
        else:  # each point writes only its own outputs: any split gives the same numbers
            on_threads(lambda lo, hi: _rebind_jit(*args, lo, hi), n)
        return Binding(best_tri, bary)
    # the per-triangle part of the test once per triangle, then gathered per pair
    a0, b0, c0 = (surf_points[:, triangles[0]], surf_points[:, triangles[1]], surf_points[:, triangles[2]])
    ab, ac, abab, abac, acac, degenerate = _triangle_frames(a0, b0, c0)
    centroid = (a0 + b0 + c0) / 3.0
    radius = np.sqrt(
        np.maximum(
            np.maximum(_dot(a0 - centroid, a0 - centroid), _dot(b0 - centroid, b0 - centroid)),
            _dot(c0 - centroid, c0 - centroid),
        )
    )
    frames = (a0, ab, ac, abab, abac, acac, degenerate, centroid, radius)
    best_tri = tri.astype(np.int64, copy=True)
    bary = np.array(binding.bary, dtype=float, copy=True)
    search = np.arange(n)
    if keep_within is not None:
        # in-plane offset of each point from its bound point (the same formula as the compiled loop)
        v0, w0 = bary[1], bary[2]
        r = q - np.take(a0, tri, axis=1) - v0 * np.take(ab, tri, axis=1) - w0 * np.take(ac, tri, axis=1)
        normal = np.cross(np.take(ab, tri, axis=1), np.take(ac, tri, axis=1), axis=0)
        n2 = _dot(normal, normal)
        along = _dot(normal, r)
        with np.errstate(divide="ignore", invalid="ignore"):
            tangential2 = _dot(r, r) - np.where(n2 > 0.0, along * along / n2, 0.0)
        limit = np.take(keep_within, tri)
        search = np.flatnonzero(~(tangential2 <= limit * limit))
    # Blocks of points keep the flat pair arrays in cache (the work is the same for any block size).
    for lo in range(0, search.size, _REBIND_BLOCK):
        rows = search[lo : lo + _REBIND_BLOCK]
        best_tri[rows], v, w = _rebind_block(
            np.take(q, rows, axis=1), tri[rows], start[rows], sizes[rows], indices, frames
        )
        bary[0, rows] = 1.0 - v - w
        bary[1, rows] = v
        bary[2, rows] = w
    return Binding(best_tri, bary)


def _check_rebind_input(tri, indptr):
    """Each point's ring ``(start, sizes)`` in ``indptr``; raise for an unbound point or an empty ring.

    :class:`BindingError` naming the unbound points (triangle ``-1``), ``ValueError`` naming the
    triangles with an empty neighbourhood. The compiled path runs it only when a test over the ids and
    the neighbourhoods (no gather per point) says one may fail, so both paths raise the same errors.
    """
    if np.any(tri < 0):
        raise BindingError("rebind_local: the binding has unbound vertices (triangle -1)", np.flatnonzero(tri < 0))
    start = indptr[tri]
    sizes = indptr[tri + 1] - start
    if np.any(sizes <= 0):
        raise ValueError(
            "rebind_local: a neighbourhood must contain its own triangle; empty for "
            f"triangles {np.unique(tri[sizes <= 0])[:20].tolist()}"
        )
    return start, sizes


def _rebind_block(q, tri, start, sizes, indices, frames):
    """rebind_local for one block of points: (triangle, v, w) of the best pair of each point."""
    a0, ab, ac, abab, abac, acac, degenerate, centroid, radius = frames
    n = tri.shape[0]

    def take(values, index):  # np.take is several times faster than fancy indexing on axis 1
        return np.take(values, index, axis=-1)

    # The current triangle is the incumbent: exact distance first.
    v, w, d2 = _closest_core(
        q - take(a0, tri),
        take(ab, tri),
        take(ac, tri),
        take(abab, tri),
        take(abac, tri),
        take(acac, tri),
        take(degenerate, tri),
    )
    best_tri = tri.copy()

    # All (point, ring triangle) pairs, flat: pair j belongs to point rows[j].
    seg_start = np.cumsum(sizes) - sizes
    total = int(seg_start[-1] + sizes[-1])
    rows = np.repeat(np.arange(n), sizes)
    cand = take(indices, np.arange(total) + np.repeat(start - seg_start, sizes))
    # Cull: a triangle lies within radius_t of its centroid, so it cannot beat a distance bound d if
    # |q - centroid_t| - radius_t > d. Bounds: the incumbent's distance, and the nearest centroid of the
    # ring (a centroid is a point of its triangle). Only the survivors get the exact test.
    dq = np.repeat(q, sizes, axis=1) - take(centroid, cand)
    dc2 = _dot(dq, dq)
    upper = np.sqrt(np.minimum(d2, np.minimum.reduceat(dc2, seg_start))) * (1.0 + 1e-9) + 1e-300
    reach = np.repeat(upper, sizes) + take(radius, cand)
    keep = np.flatnonzero(dc2 <= reach * reach)
    rows, cand = take(rows, keep), take(cand, keep)

    cv, cw, cd2 = _closest_core(
        take(q, rows) - take(a0, cand),
        take(ab, cand),
        take(ac, cand),
        take(abab, cand),
        take(abac, cand),
        take(acac, cand),
        take(degenerate, cand),
    )
    starts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
    seg_min = np.minimum.reduceat(cd2, starts)
    hit = np.flatnonzero(cd2 <= np.repeat(seg_min, np.diff(np.r_[starts, rows.size])))
    first = hit[np.r_[True, rows[hit[1:]] != rows[hit[:-1]]]]  # first minimiser of each point
    r = rows[first]
    # strictly better only: on a tie the binding stays where it is
    better = cd2[first] < d2[r]
    r, first = r[better], first[better]
    best_tri[r] = cand[first]
    v[r] = cv[first]
    w[r] = cw[first]
    return best_tri, v, w


# Packed per-triangle rows of the compiled rebind loop: the cull needs the first four (one cache line).
_PACK_CENTROID, _PACK_RADIUS, _PACK_A, _PACK_AB, _PACK_AC, _PACK_GRAM, _PACK_DEGENERATE = 0, 3, 4, 7, 10, 13, 16
_PACK_WIDTH = 17

if njit is not None:
    _jit = njit(cache=True, fastmath=False, error_model="numpy", nogil=True)
    _jit_inline = njit(cache=True, fastmath=False, error_model="numpy", nogil=True, inline="always")

    @_jit_inline
    def _segment_jit(q0, q1, q2, a0, a1, a2, b0, b1, b2):
        e0, e1, e2 = b0 - a0, b1 - a1, b2 - a2
        ab2 = e0 * e0 + e1 * e1 + e2 * e2
        t = ((q0 - a0) * e0 + (q1 - a1) * e1 + (q2 - a2) * e2) / (ab2 if ab2 > 0.0 else 1.0)
        t = min(max(t, 0.0), 1.0)
        r0, r1, r2 = q0 - (a0 + t * e0), q1 - (a1 + t * e1), q2 - (a2 + t * e2)
        return t, r0 * r0 + r1 * r1 + r2 * r2

    @_jit
    def _pack_jit(P, triangles, packed):
        """The packed per-triangle rows of :func:`_rebind_jit` (centroid, radius, a, ab, ac, Gram entries,
        degeneracy), by the formulas of :func:`_triangle_frames` and ``rebind_local``'s numpy path in
        their order of operations (fastmath off: the same bits)."""
        for s in range(triangles.shape[1]):
            i, j, k = triangles[0, s], triangles[1, s], triangles[2, s]
            a0, a1, a2 = P[0, i], P[1, i], P[2, i]
            b0, b1, b2 = P[0, j], P[1, j], P[2, j]
            c0, c1, c2 = P[0, k], P[1, k], P[2, k]
            m0, m1, m2 = (a0 + b0 + c0) / 3.0, (a1 + b1 + c1) / 3.0, (a2 + b2 + c2) / 3.0
            da = (a0 - m0) * (a0 - m0) + (a1 - m1) * (a1 - m1) + (a2 - m2) * (a2 - m2)
            db = (b0 - m0) * (b0 - m0) + (b1 - m1) * (b1 - m1) + (b2 - m2) * (b2 - m2)
            dc = (c0 - m0) * (c0 - m0) + (c1 - m1) * (c1 - m1) + (c2 - m2) * (c2 - m2)
            e0, e1, e2 = b0 - a0, b1 - a1, b2 - a2
            g0, g1, g2 = c0 - a0, c1 - a1, c2 - a2
            abab = e0 * e0 + e1 * e1 + e2 * e2
            abac = e0 * g0 + e1 * g1 + e2 * g2
            acac = g0 * g0 + g1 * g1 + g2 * g2
            bc2 = abab - 2.0 * abac + acac
            area2 = abab * acac - abac * abac
            longest2 = max(max(abab, acac), bc2)
            packed[s, 0], packed[s, 1], packed[s, 2] = m0, m1, m2
            packed[s, 3] = math.sqrt(max(max(da, db), dc))
            packed[s, 4], packed[s, 5], packed[s, 6] = a0, a1, a2
            packed[s, 7], packed[s, 8], packed[s, 9] = e0, e1, e2
            packed[s, 10], packed[s, 11], packed[s, 12] = g0, g1, g2
            packed[s, 13], packed[s, 14], packed[s, 15] = abab, abac, acac
            packed[s, 16] = 0.0 if area2 > _DEGENERATE_AREA2 * longest2 * longest2 else 1.0

    @_jit_inline
    def _closest_jit(q0, q1, q2, packed, s):
        """(v, w, dist2) of the point q on packed triangle ``s``; :func:`_closest_core` per point."""
        p0, p1, p2 = q0 - packed[s, 4], q1 - packed[s, 5], q2 - packed[s, 6]
        b0, b1, b2 = packed[s, 7], packed[s, 8], packed[s, 9]
        c0, c1, c2 = packed[s, 10], packed[s, 11], packed[s, 12]
        abab, abac, acac = packed[s, 13], packed[s, 14], packed[s, 15]
        d1 = b0 * p0 + b1 * p1 + b2 * p2
        d2 = c0 * p0 + c1 * p1 + c2 * p2
        d3 = d1 - abab
        d4 = d2 - abac
        d5 = d1 - abac
        d6 = d2 - acac
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d1 <= 0.0 and d2 <= 0.0:
            v, w = 0.0, 0.0
        elif d3 >= 0.0 and d4 <= d3:
            v, w = 1.0, 0.0
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            t = d1 / (d1 - d3)
            v, w = (t if math.isfinite(t) else 0.0), 0.0
        elif d6 >= 0.0 and d5 <= d6:
            v, w = 0.0, 1.0
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            t = d2 / (d2 - d6)
            v, w = 0.0, (t if math.isfinite(t) else 0.0)
        elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
            t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            t = t if math.isfinite(t) else 0.0
            v, w = 1.0 - t, t
        else:
            denom = va + vb + vc
            v, w = vb / denom, vc / denom
        r0 = p0 - v * b0 - w * c0
        r1 = p1 - v * b1 - w * c1
        r2 = p2 - v * b2 - w * c2
        dist2 = r0 * r0 + r1 * r1 + r2 * r2
        if packed[s, 16] != 0.0 or not math.isfinite(dist2):
            # best of the three edges unless the face result is valid and closer (as _closest_core)
            t, best = _segment_jit(p0, p1, p2, 0.0, 0.0, 0.0, b0, b1, b2)
            bv, bw = t, 0.0
            t, e = _segment_jit(p0, p1, p2, 0.0, 0.0, 0.0, c0, c1, c2)
            if e < best:
                bv, bw, best = 0.0, t, e
            t, e = _segment_jit(p0, p1, p2, b0, b1, b2, c0, c1, c2)
            if e < best:
                bv, bw, best = 1.0 - t, t, e
            face_ok = math.isfinite(dist2) and v >= -1e-12 and w >= -1e-12 and v + w <= 1.0 + 1e-12 and dist2 < best
            if not face_ok:
                v, w, dist2 = bv, bw, best
        return v, w, dist2

    @_jit
    def _rebind_jit(q, tri, indptr, indices, packed, bary, keep, out_tri, out_bary, lo, hi):
        """The compiled rebind_local: per point the incumbent, then the culled ring, exact tests.

        Same region tests and rounding as :func:`_closest_core`, same tie rule as :func:`_rebind_block`
        (a ring triangle replaces the best so far only if strictly closer, in ring order: the first
        minimiser wins and the incumbent keeps the binding on a tie). The cull bound is the best exact
        distance so far, so a culled triangle cannot be strictly closer. With a non-empty ``keep``
        (per triangle), a point whose in-plane offset from its bound point is at most ``keep[t]`` keeps
        its binding unsearched. Only the points ``lo:hi`` are passed (their outputs written); every
        ``tri`` is a valid id with a non-empty neighbourhood (``rebind_local`` checks).
        """
        lazy = keep.shape[0] > 0
        for i in range(lo, hi):
            q0, q1, q2 = q[0, i], q[1, i], q[2, i]
            t = tri[i]
            if lazy:
                v0, w0 = bary[1, i], bary[2, i]
                r0 = q0 - packed[t, 4] - v0 * packed[t, 7] - w0 * packed[t, 10]
                r1 = q1 - packed[t, 5] - v0 * packed[t, 8] - w0 * packed[t, 11]
                r2 = q2 - packed[t, 6] - v0 * packed[t, 9] - w0 * packed[t, 12]
                b0, b1, b2 = packed[t, 7], packed[t, 8], packed[t, 9]
                c0, c1, c2 = packed[t, 10], packed[t, 11], packed[t, 12]
                m0, m1, m2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
                n2 = m0 * m0 + m1 * m1 + m2 * m2
                along = m0 * r0 + m1 * r1 + m2 * r2
                tangential2 = r0 * r0 + r1 * r1 + r2 * r2 - (along * along / n2 if n2 > 0.0 else 0.0)
                if tangential2 <= keep[t] * keep[t]:
                    out_tri[i] = t
                    out_bary[0, i] = bary[0, i]
                    out_bary[1, i] = v0
                    out_bary[2, i] = w0
                    continue
            v, w, best = _closest_jit(q0, q1, q2, packed, t)
            best_t = t
            bound = math.sqrt(best) * (1.0 + 1e-9) + 1e-300
            for j in range(indptr[t], indptr[t + 1]):
                s = indices[j]
                if s == t:
                    continue
                e0, e1, e2 = q0 - packed[s, 0], q1 - packed[s, 1], q2 - packed[s, 2]
                reach = bound + packed[s, 3]
                if e0 * e0 + e1 * e1 + e2 * e2 > reach * reach:
                    continue
                sv, sw, d = _closest_jit(q0, q1, q2, packed, s)
                if d < best:
                    v, w, best, best_t = sv, sw, d, s
                    bound = math.sqrt(best) * (1.0 + 1e-9) + 1e-300
            out_tri[i] = best_t
            out_bary[0, i] = 1.0 - v - w
            out_bary[1, i] = v
            out_bary[2, i] = w
else:  # pragma: no cover
    _rebind_jit = None
    _pack_jit = None
