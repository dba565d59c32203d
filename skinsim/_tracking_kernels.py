"""Compiled tracking pass of the skin (numba, nopython): targets, normals and both implicit passes in one loop.

The hybrid's skin constraint update (docs/design.md 2.5) per substep: the target's area-weighted vertex
normals (one scatter over the target triangles), then per skin vertex its bound point ``p`` and velocity
``v_p``, the Phong normal ``n`` there, its home point ``a`` and velocity ``v_a``, the closed-form normal pass
and the closed-form tangential pass, without one temporary (3, N) array. The formulas are those of
:mod:`skinsim.tracking` (the passes) and :mod:`skinsim.binding` (bound points, vertex and Phong normals),
which stay their one source: this is their compiled copy, written in the same order of operations, and
``tests/unit/test_tracking_kernels.py`` holds it equal to them (to the last bit on the machines we test;
the test asks round-off).

Beside it, the compiled copies of the barycentric sums the skin runs per substep (its home points, the
binding points' velocities: :func:`at_corners`, :func:`at_binding`) and of the open-boundary clamp
(:func:`clamp_outward`, ``skinsim.binding.OpenBoundary.clamp_velocities``), held equal to their numpy
formulas bit for bit by ``tests/unit/test_tracking_kernels.py`` and ``test_boundary_clamp.py``.

Arrays only, no model, state or mesh (layer 0); importing this module needs numba. fastmath is off (no
contraction into FMA, no reassociation), so the arithmetic is numpy's; ``error_model="numpy"`` drops
the division-by-zero checks (no divisor is zero on a valid mesh at a positive step), which changes no
result.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["vertex_normals", "at_corners", "at_binding", "pack_target", "tracking_passes", "clamp_outward", "attach"]

# The Phong normal falls back to the face normal below this length (skinsim.binding.phong_normals).
WEAK_NORMAL = 1e-12


@njit(cache=True, nogil=True, error_model="numpy")
def vertex_normals(P, tris, out):  # pragma: no cover - compiled
    """Area-weighted unit vertex normals of the surface (P (3, M), tris (3, T)) into ``out`` (3, M).

    The order of the sums is that of ``skinsim.binding.vertex_normals`` (a bincount over
    ``tris.ravel()``: every triangle's first corner, then the second, then the third).
    """
    T = tris.shape[1]
    face = np.empty((3, T))
    for t in range(T):
        i0, i1, i2 = tris[0, t], tris[1, t], tris[2, t]
        e0 = P[0, i1] - P[0, i0]
        e1 = P[1, i1] - P[1, i0]
        e2 = P[2, i1] - P[2, i0]
        g0 = P[0, i2] - P[0, i0]
        g1 = P[1, i2] - P[1, i0]
        g2 = P[2, i2] - P[2, i0]
        face[0, t] = e1 * g2 - e2 * g1
        face[1, t] = e2 * g0 - e0 * g2
        face[2, t] = e0 * g1 - e1 * g0
    out[:, :] = 0.0
    for k in range(3):
        for t in range(T):
            j = tris[k, t]
            out[0, j] += face[0, t]
            out[1, j] += face[1, t]
            out[2, j] += face[2, t]
    for j in range(out.shape[1]):
        norm = math.sqrt(out[0, j] * out[0, j] + out[1, j] * out[1, j] + out[2, j] * out[2, j])
        if not norm > 0.0:
            norm = 1.0
        out[0, j] /= norm
        out[1, j] /= norm
        out[2, j] /= norm


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _rate(m, s, offset, target_rate, k, c, dt):  # pragma: no cover - compiled
    """``skinsim.tracking._implicit_rate`` for one component (``k = inf``: the projection ``-offset/dt``)."""
    if math.isinf(k):
        return -offset / dt
    return (m * s - dt * k * offset + dt * c * target_rate) / (m + dt * c + dt * dt * k)


@njit(cache=True, nogil=True, error_model="numpy")
def at_corners(values, corners, bary, out):  # pragma: no cover - compiled
    """Barycentric interpolation of a per-vertex field ``values`` (k, M) at points with corner ids
    ``corners`` (3, n) and barycentrics ``bary`` (3, n) into ``out`` (k, n); the order of the sums is
    ``skinsim.model.skin._at_corners``' and ``Binding.points``' (corner 0, then 1, then 2)."""
    for i in range(corners.shape[1]):
        c0, c1, c2 = corners[0, i], corners[1, i], corners[2, i]
        b0, b1, b2 = bary[0, i], bary[1, i], bary[2, i]
        for k in range(values.shape[0]):
            out[k, i] = values[k, c0] * b0 + values[k, c1] * b1 + values[k, c2] * b2


@njit(cache=True, nogil=True, error_model="numpy")
def at_binding(values, tris, triangle, bary, out):  # pragma: no cover - compiled
    """:func:`at_corners` at bound points given by triangle ids ``triangle`` (n,) of ``tris`` (3, T)
    (``Binding.points`` / ``Binding.velocities``)."""
    for i in range(triangle.shape[0]):
        t = triangle[i]
        c0, c1, c2 = tris[0, t], tris[1, t], tris[2, t]
        b0, b1, b2 = bary[0, i], bary[1, i], bary[2, i]
        for k in range(values.shape[0]):
            out[k, i] = values[k, c0] * b0 + values[k, c1] * b1 + values[k, c2] * b2


@njit(cache=True, nogil=True, error_model="numpy")
def pack_target(P, V, normals, out):  # pragma: no cover - compiled
    """The target's rows for :func:`tracking_passes`: ``out[j] = (P[:, j], V[:, j], normals[:, j])``, (M, 9)."""
    for j in range(P.shape[1]):
        for k in range(3):
            out[j, k] = P[k, j]
            out[j, 3 + k] = V[k, j]
            out[j, 6 + k] = normals[k, j]


@njit(cache=True, nogil=True, error_model="numpy")
def tracking_passes(
    x, v, mass, target, tris, bind_tri, bind_bary, home_tri, home_bary, k_n, c_n, k_t, c_t, dt, idx, out
):  # pragma: no cover - compiled
    """The normal pass, then the tangential pass, of the vertices ``idx``, into ``out`` (3, N).

    x, v : (3, N) positions at the substep's start and velocities after the material step; mass (N,)
    target : (M, 9) per target vertex its point, velocity (at the substep's end) and unit vertex normal
        (:func:`pack_target`: one row per vertex, so a corner is one or two cache lines, not nine);
        tris (3, T_target)
    bind_tri (N,), bind_bary (3, N) : the current binding (its bound point p, the Phong normal there)
    home_tri (3, N), home_bary (3, N) : the corners and barycentrics of each vertex's home point a
    k_n, c_n, k_t, c_t : (N,) per unit mass (1/s², 1/s); the forces' coefficients are these times m
    idx : the vertices passed; ``out`` is written there only (the caller fills the rest)
    """
    for r in range(idx.shape[0]):
        i = idx[r]
        t = bind_tri[i]
        c0, c1, c2 = tris[0, t], tris[1, t], tris[2, t]
        b0, b1, b2 = bind_bary[0, i], bind_bary[1, i], bind_bary[2, i]
        p0 = target[c0, 0] * b0 + target[c1, 0] * b1 + target[c2, 0] * b2
        p1 = target[c0, 1] * b0 + target[c1, 1] * b1 + target[c2, 1] * b2
        p2 = target[c0, 2] * b0 + target[c1, 2] * b1 + target[c2, 2] * b2
        q0 = target[c0, 3] * b0 + target[c1, 3] * b1 + target[c2, 3] * b2
        q1 = target[c0, 4] * b0 + target[c1, 4] * b1 + target[c2, 4] * b2
        q2 = target[c0, 5] * b0 + target[c1, 5] * b1 + target[c2, 5] * b2
        n0 = target[c0, 6] * b0 + target[c1, 6] * b1 + target[c2, 6] * b2
        n1 = target[c0, 7] * b0 + target[c1, 7] * b1 + target[c2, 7] * b2
        n2 = target[c0, 8] * b0 + target[c1, 8] * b1 + target[c2, 8] * b2
        length = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if length <= WEAK_NORMAL:  # the bound triangle's face normal
            e0 = target[c1, 0] - target[c0, 0]
            e1 = target[c1, 1] - target[c0, 1]
            e2 = target[c1, 2] - target[c0, 2]
            g0 = target[c2, 0] - target[c0, 0]
            g1 = target[c2, 1] - target[c0, 1]
            g2 = target[c2, 2] - target[c0, 2]
            n0 = e1 * g2 - e2 * g1
            n1 = e2 * g0 - e0 * g2
            n2 = e0 * g1 - e1 * g0
            length = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if not length > 0.0:
            length = 1.0
        n0 /= length
        n1 /= length
        n2 /= length
        x0, x1, x2 = x[0, i], x[1, i], x[2, i]
        h0, h1, h2 = home_tri[0, i], home_tri[1, i], home_tri[2, i]
        w0, w1, w2 = home_bary[0, i], home_bary[1, i], home_bary[2, i]
        a0 = target[h0, 0] * w0 + target[h1, 0] * w1 + target[h2, 0] * w2
        a1 = target[h0, 1] * w0 + target[h1, 1] * w1 + target[h2, 1] * w2
        a2 = target[h0, 2] * w0 + target[h1, 2] * w1 + target[h2, 2] * w2
        u0 = target[h0, 3] * w0 + target[h1, 3] * w1 + target[h2, 3] * w2
        u1 = target[h0, 4] * w0 + target[h1, 4] * w1 + target[h2, 4] * w2
        u2 = target[h0, 5] * w0 + target[h1, 5] * w1 + target[h2, 5] * w2
        m = mass[i]

        # normal pass (skinsim.tracking.normal_pass)
        v0, v1, v2 = v[0, i], v[1, i], v[2, i]
        s = n0 * v0 + n1 * v1 + n2 * v2
        offset = n0 * (x0 - p0) + n1 * (x1 - p1) + n2 * (x2 - p2)
        rate = _rate(m, s, offset, n0 * q0 + n1 * q1 + n2 * q2, k_n[i] * m, c_n[i] * m, dt)
        v0 = v0 + (rate - s) * n0
        v1 = v1 + (rate - s) * n1
        v2 = v2 + (rate - s) * n2

        # tangential pass (skinsim.tracking.tangential_pass)
        s = n0 * v0 + n1 * v1 + n2 * v2
        o0, o1, o2 = x0 - a0, x1 - a1, x2 - a2
        along = n0 * o0 + n1 * o1 + n2 * o2
        o0, o1, o2 = o0 - along * n0, o1 - along * n1, o2 - along * n2
        along = n0 * u0 + n1 * u1 + n2 * u2
        kt, ct = k_t[i] * m, c_t[i] * m
        out[0, i] = _rate(m, v0 - s * n0, o0, u0 - along * n0, kt, ct, dt) + s * n0
        out[1, i] = _rate(m, v1 - s * n1, o1, u1 - along * n1, kt, ct, dt) + s * n1
        out[2, i] = _rate(m, v2 - s * n2, o2, u2 - along * n2, kt, ct, dt) + s * n2


@njit(cache=True, nogil=True, error_model="numpy")
def clamp_outward(x, P, tris, open_code, bind_tri, dt, out):  # pragma: no cover - compiled
    """The open-boundary clamp (``skinsim.binding.OpenBoundary.clamp_velocities``) in place on ``out``
    (3, N), the velocities: for each vertex bound in a triangle with open edges (bit ``1 << k`` of
    ``open_code`` (T,) for the edge opposite corner ``k``), edge by edge in ``k`` order, the edge's
    outward in-plane unit normal ``e`` (``boundary._outward``) and ``s = e·(x + dt v − A)``; where
    ``s > 0``, ``v −= (s/dt) e``. The same operations in the same order as the numpy formulas."""
    for i in range(bind_tri.shape[0]):
        t = bind_tri[i]
        if t < 0:
            continue
        code = open_code[t]
        if code == 0:
            continue
        for k in range(3):
            if (code >> k) & 1 == 0:
                continue
            ia, ib, ic = tris[(k + 1) % 3, t], tris[(k + 2) % 3, t], tris[k, t]
            A0, A1, A2 = P[0, ia], P[1, ia], P[2, ia]
            d0, d1, d2 = P[0, ib] - A0, P[1, ib] - A1, P[2, ib] - A2
            w0, w1, w2 = A0 - P[0, ic], A1 - P[1, ic], A2 - P[2, ic]
            f = (w0 * d0 + w1 * d1 + w2 * d2) / (d0 * d0 + d1 * d1 + d2 * d2)
            e0, e1, e2 = w0 - f * d0, w1 - f * d1, w2 - f * d2
            length = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            e0, e1, e2 = e0 / length, e1 / length, e2 / length
            y0 = x[0, i] + dt * out[0, i]
            y1 = x[1, i] + dt * out[1, i]
            y2 = x[2, i] + dt * out[2, i]
            s = e0 * (y0 - A0) + e1 * (y1 - A1) + e2 * (y2 - A2)
            if s > 0:
                r = s / dt
                out[0, i] -= r * e0
                out[1, i] -= r * e1
                out[2, i] -= r * e2


@njit(cache=True, nogil=True, error_model="numpy")
def attach(x, v, nodes, x_all, v_all):  # pragma: no cover - compiled
    """``x[:, nodes] = x_all[:, nodes]`` and ``v[:, nodes] = v_all[:, nodes]`` in place, without the
    gathered (3, m) temporaries (``skinsim.tracking.follow``)."""
    for k in range(nodes.shape[0]):
        n = nodes[k]
        for i in range(3):
            x[i, n] = x_all[i, n]
            v[i, n] = v_all[i, n]
