"""Compiled per-element kernels of rest-state retargeting and of the rest measures (numba, nopython).

Private to :mod:`skinsim.retarget` (the blend) and :mod:`skinsim.assembly` (``rest_pass``, which
:meth:`~skinsim.assembly.FusedAssembler.set_rest` runs); importing this module needs numba.

- :func:`retarget_pass`: one pass per tet, in chunks of ``CHUNK`` lanes: the animated edge matrix from
  the node positions, ``F_a = Ds_anim Dm0⁻¹``, the eigen-decomposition of ``F_aᵀ F_a`` by the element
  kernels' exact cyclic Jacobi sweeps (``skinsim._kernels._sweep``, inlined in a lane loop that
  vectorizes, iterated to the same round-off test ``JACOBI_TOL``; the iterative array form
  ``_jacobi3`` takes the rare matrix that ``MAX_SWEEPS`` sweeps leave unconverged), the target stretch
  ``S* = V diag(max(λ, m²)^½) Vᵀ``, the target rest ``Dm* = S* Dm0`` and the blend
  ``Dm + α (Dm* − Dm)`` (docs/design.md 2.4). The Jacobi on 3×3 arrays it replaces cost more than the
  force pass (issue 15).
- :func:`direct_pass`: the retarget of a flesh whose every tet retargets at once (τ = 0): each rest
  is the animated edge matrix itself (the same forces as its rotation-free form for an isotropic
  material, ``retarget.retarget_tets_from_positions``), a gather; it flags the inverted or collapsed
  animated tets, which keep the eigen-solve.
- :func:`rest_pass`: from each rest ``Dm`` the assembler's rest gradients ``G = Dm⁻ᵀ ∇̂φ``, volumes
  and minimum heights (cofactors, no library inverse; the formula is ``_kernels._rest_cofactors3``,
  which the element pass also uses when it takes a rest inline).
- :func:`metric_retarget_pass`: the skin's step in one pass per triangle: the target metric of the
  bound points, the blend of the metric, its closed-form Cholesky factor (docs/design.md 2.5).
- :func:`same_bits`: whether a rest equals the one the assembler holds, bit for bit, stopping at the
  first difference (``set_rest``).

Serial and ``nogil``: callers split elements into disjoint ranges and run them on threads
(:func:`skinsim.assembly.parallel.run_tasks`). fastmath off, numpy's error model, as in
:mod:`skinsim._kernels`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._kernels import JACOBI_TOL, MAX_SWEEPS, _jacobi3, _rest_cofactors3, _rest_gradient2, _rest_gradient3, _sweep

#: tets per chunk of the retarget pass's lane loops (a 15 × CHUNK buffer stays in L1)
CHUNK = 64


_inline = dict(cache=True, fastmath=False, error_model="numpy", nogil=True, inline="always", no_cpython_wrapper=True)


@njit(**_inline)
def _edges(x, tets, e):
    """Tet ``e``'s animated edge matrix ``Ds_anim`` (row-major, 9) from the positions ``x`` (3, N)."""
    n0, n1, n2, n3 = tets[0, e], tets[1, e], tets[2, e], tets[3, e]
    d00, d01, d02 = x[0, n1] - x[0, n0], x[0, n2] - x[0, n0], x[0, n3] - x[0, n0]
    d10, d11, d12 = x[1, n1] - x[1, n0], x[1, n2] - x[1, n0], x[1, n3] - x[1, n0]
    d20, d21, d22 = x[2, n1] - x[2, n0], x[2, n2] - x[2, n0], x[2, n3] - x[2, n0]
    return d00, d01, d02, d10, d11, d12, d20, d21, d22


@njit(**_inline)
def _animated(x, tets, Dm0_inv, e):
    """Tet ``e``'s animated edge matrix ``Ds_anim`` (row-major, 9) and ``F_a = Ds_anim Dm0⁻¹`` (9)."""
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = _edges(x, tets, e)
    i00, i01, i02 = Dm0_inv[0, 0, e], Dm0_inv[0, 1, e], Dm0_inv[0, 2, e]
    i10, i11, i12 = Dm0_inv[1, 0, e], Dm0_inv[1, 1, e], Dm0_inv[1, 2, e]
    i20, i21, i22 = Dm0_inv[2, 0, e], Dm0_inv[2, 1, e], Dm0_inv[2, 2, e]
    f00 = d00 * i00 + d01 * i10 + d02 * i20
    f01 = d00 * i01 + d01 * i11 + d02 * i21
    f02 = d00 * i02 + d01 * i12 + d02 * i22
    f10 = d10 * i00 + d11 * i10 + d12 * i20
    f11 = d10 * i01 + d11 * i11 + d12 * i21
    f12 = d10 * i02 + d11 * i12 + d12 * i22
    f20 = d20 * i00 + d21 * i10 + d22 * i20
    f21 = d20 * i01 + d21 * i11 + d22 * i21
    f22 = d20 * i02 + d21 * i12 + d22 * i22
    return d00, d01, d02, d10, d11, d12, d20, d21, d22, f00, f01, f02, f10, f11, f12, f20, f21, f22


@njit(**_inline)
def _may_be_direct(f00, f01, f02, f10, f11, f12, f20, f21, f22, min_stretch):
    """Whether the animated edge matrix may be the rest: ``F_a`` not inverted and ``2 det F_a / |F_a|²``
    (a lower bound of its smallest principal stretch) at least ``min_stretch``."""
    det_f = f00 * (f11 * f22 - f12 * f21) - f01 * (f10 * f22 - f12 * f20) + f02 * (f10 * f21 - f11 * f20)
    norm2 = f00 * f00 + f01 * f01 + f02 * f02 + f10 * f10 + f11 * f11 + f12 * f12
    norm2 += f20 * f20 + f21 * f21 + f22 * f22
    return det_f > 0.0 and 2.0 * det_f >= min_stretch * norm2


@njit(cache=True, fastmath=False, error_model="numpy", nogil=True)
def retarget_pass(Dm, Dm0, Dm0_inv, x, tets, alpha, direct, min_stretch, out, bad, target, want_target, lo, hi):
    """Tets ``lo:hi`` of one retarget step; ``bad[e]`` where the blend's ``det <= 0``.

    ``Dm``, ``Dm0``, ``Dm0_inv`` (3, 3, E), ``x`` (3, N) animated positions, ``tets`` (4, E), ``alpha``
    (1,) or (E,), ``out`` (3, 3, E) the blended rests, ``target`` (3, 3, E) ``Dm*`` when ``want_target``.
    In chunks of ``CHUNK`` tets: their ``F_aᵀ F_a`` and ``V = I`` into a structure-of-arrays buffer, the
    sweeps over every lane of the chunk until all are at round-off (a lane loop of the inlined, branch-free
    ``_sweep``: it vectorizes), then each tet's target and blend.

    ``direct`` (1,) or (E,) bool: tets (with ``alpha = 1``) whose new rest may be the animated edge matrix
    ``Ds_anim = R_a S_a Dm0`` itself instead of ``S_a Dm0`` (the same rest up to a rotation: equal forces
    for an isotropic material, :func:`skinsim.retarget.retarget_tets_from_positions`). It is taken
    where the animated tet is not inverted and no principal stretch can be under ``min_stretch``
    (``2 det F_a / |F_a|² >= min_stretch``, a lower bound of the smallest one); such a lane skips the
    eigen-solve. The others are retargeted as above.
    """
    floor2 = min_stretch * min_stretch
    W = np.empty((15, CHUNK))
    taken = np.zeros(CHUNK, dtype=np.bool_)
    C = np.empty((3, 3))
    V = np.empty((3, 3))
    for c0 in range(lo, hi, CHUNK):
        n = min(CHUNK, hi - c0)
        for l in range(n):
            e = c0 + l
            ds_fa = _animated(x, tets, Dm0_inv, e)
            d00, d01, d02, d10, d11, d12, d20, d21, d22 = ds_fa[:9]
            f00, f01, f02, f10, f11, f12, f20, f21, f22 = ds_fa[9:]
            if direct[e] if direct.shape[0] > 1 else direct[0]:
                taken[l] = _may_be_direct(f00, f01, f02, f10, f11, f12, f20, f21, f22, min_stretch)
            else:
                taken[l] = False
            if taken[l]:  # the animated shape is the rest: a converged identity lane, written below
                out[0, 0, e], out[0, 1, e], out[0, 2, e] = d00, d01, d02
                out[1, 0, e], out[1, 1, e], out[1, 2, e] = d10, d11, d12
                out[2, 0, e], out[2, 1, e], out[2, 2, e] = d20, d21, d22
                if want_target:
                    target[0, 0, e], target[0, 1, e], target[0, 2, e] = d00, d01, d02
                    target[1, 0, e], target[1, 1, e], target[1, 2, e] = d10, d11, d12
                    target[2, 0, e], target[2, 1, e], target[2, 2, e] = d20, d21, d22
                bad[e] = False
                f00, f01, f02, f10, f11, f12, f20, f21, f22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
            W[0, l] = f00 * f00 + f10 * f10 + f20 * f20
            W[1, l] = f01 * f01 + f11 * f11 + f21 * f21
            W[2, l] = f02 * f02 + f12 * f12 + f22 * f22
            W[3, l] = f00 * f01 + f10 * f11 + f20 * f21
            W[4, l] = f00 * f02 + f10 * f12 + f20 * f22
            W[5, l] = f01 * f02 + f11 * f12 + f21 * f22
            W[6, l] = 1.0
            W[7, l] = 0.0
            W[8, l] = 0.0
            W[9, l] = 0.0
            W[10, l] = 1.0
            W[11, l] = 0.0
            W[12, l] = 0.0
            W[13, l] = 0.0
            W[14, l] = 1.0
        for _ in range(MAX_SWEEPS):
            done = True
            for l in range(n):
                if W[3, l] * W[3, l] + W[4, l] * W[4, l] + W[5, l] * W[5, l] > JACOBI_TOL * (
                    W[0, l] * W[0, l] + W[1, l] * W[1, l] + W[2, l] * W[2, l]
                ):
                    done = False
            if done:
                break
            for l in range(n):
                (
                    W[0, l],
                    W[1, l],
                    W[2, l],
                    W[3, l],
                    W[4, l],
                    W[5, l],
                    W[6, l],
                    W[7, l],
                    W[8, l],
                    W[9, l],
                    W[10, l],
                    W[11, l],
                    W[12, l],
                    W[13, l],
                    W[14, l],
                ) = _sweep(
                    W[0, l],
                    W[1, l],
                    W[2, l],
                    W[3, l],
                    W[4, l],
                    W[5, l],
                    W[6, l],
                    W[7, l],
                    W[8, l],
                    W[9, l],
                    W[10, l],
                    W[11, l],
                    W[12, l],
                    W[13, l],
                    W[14, l],
                )
        for l in range(n):
            if taken[l]:
                continue
            e = c0 + l
            a = alpha[e] if alpha.shape[0] > 1 else alpha[0]
            s00, s11, s22 = W[0, l], W[1, l], W[2, l]
            v00, v01, v02, v10, v11, v12, v20, v21, v22 = (
                W[6, l],
                W[7, l],
                W[8, l],
                W[9, l],
                W[10, l],
                W[11, l],
                W[12, l],
                W[13, l],
                W[14, l],
            )
            if W[3, l] * W[3, l] + W[4, l] * W[4, l] + W[5, l] * W[5, l] > JACOBI_TOL * (
                s00 * s00 + s11 * s11 + s22 * s22
            ):
                C[0, 0], C[1, 1], C[2, 2] = s00, s11, s22
                C[0, 1], C[0, 2], C[1, 2] = W[3, l], W[4, l], W[5, l]
                C[1, 0], C[2, 0], C[2, 1] = W[3, l], W[4, l], W[5, l]
                V[0, 0], V[0, 1], V[0, 2] = v00, v01, v02
                V[1, 0], V[1, 1], V[1, 2] = v10, v11, v12
                V[2, 0], V[2, 1], V[2, 2] = v20, v21, v22
                _jacobi3(C, V)
                s00, s11, s22 = C[0, 0], C[1, 1], C[2, 2]
                v00, v01, v02 = V[0, 0], V[0, 1], V[0, 2]
                v10, v11, v12 = V[1, 0], V[1, 1], V[1, 2]
                v20, v21, v22 = V[2, 0], V[2, 1], V[2, 2]
            l0 = math.sqrt(max(s00, floor2))
            l1 = math.sqrt(max(s11, floor2))
            l2 = math.sqrt(max(s22, floor2))
            t00 = v00 * l0 * v00 + v01 * l1 * v01 + v02 * l2 * v02
            t11 = v10 * l0 * v10 + v11 * l1 * v11 + v12 * l2 * v12
            t22 = v20 * l0 * v20 + v21 * l1 * v21 + v22 * l2 * v22
            t01 = v00 * l0 * v10 + v01 * l1 * v11 + v02 * l2 * v12
            t02 = v00 * l0 * v20 + v01 * l1 * v21 + v02 * l2 * v22
            t12 = v10 * l0 * v20 + v11 * l1 * v21 + v12 * l2 * v22
            for j in range(3):
                m0, m1, m2 = Dm0[0, j, e], Dm0[1, j, e], Dm0[2, j, e]
                g0 = t00 * m0 + t01 * m1 + t02 * m2
                g1 = t01 * m0 + t11 * m1 + t12 * m2
                g2 = t02 * m0 + t12 * m1 + t22 * m2
                out[0, j, e] = Dm[0, j, e] + a * (g0 - Dm[0, j, e])
                out[1, j, e] = Dm[1, j, e] + a * (g1 - Dm[1, j, e])
                out[2, j, e] = Dm[2, j, e] + a * (g2 - Dm[2, j, e])
                if want_target:
                    target[0, j, e] = g0
                    target[1, j, e] = g1
                    target[2, j, e] = g2
            det = (
                out[0, 0, e] * (out[1, 1, e] * out[2, 2, e] - out[1, 2, e] * out[2, 1, e])
                - out[0, 1, e] * (out[1, 0, e] * out[2, 2, e] - out[1, 2, e] * out[2, 0, e])
                + out[0, 2, e] * (out[1, 0, e] * out[2, 1, e] - out[1, 1, e] * out[2, 0, e])
            )
            bad[e] = not det > 0.0


@njit(cache=True, fastmath=False, error_model="numpy", nogil=True)
def direct_pass(x, tets, Dm0_inv, bound, min_stretch, out, taken, lo, hi):
    """Tets ``lo:hi`` of a retarget where every tet retargets at once and may take the animated shape
    itself (``retarget_pass`` with ``direct`` true everywhere): ``out[:, :, e]`` the animated edge
    matrix, ``taken[e]`` whether it may be the rest (the animated tet not inverted and
    ``2 det F_a / |F_a|² >= min_stretch``); where not, the caller retargets the tet the rotation-free
    way. A gather and a few products per tet.

    ``bound`` (2, E), when not empty: ``1 / det Dm0`` and ``|Dm0⁻¹|₂² (1 + margin)`` per tet
    (:func:`skinsim.retarget.direct_bounds`, which holds the margin). Since ``det F_a = det Ds / det Dm0``
    and ``|F_a|² ≤ |Ds|² |Dm0⁻¹|₂²``, ``2 det Ds / det Dm0 ≥ min_stretch |Ds|² |Dm0⁻¹|₂² (1 + margin)``
    implies the test, from two numbers per tet instead of the nine of ``Dm0⁻¹`` (the pass is bound by
    its loads and stores: 0.6× its time); only where it fails is ``F_a`` formed for the exact test, so
    ``taken`` is the same either way (a test holds it)."""
    with_bound = bound.shape[1] > 0
    for e in range(lo, hi):
        d00, d01, d02, d10, d11, d12, d20, d21, d22 = _edges(x, tets, e)
        sure = False
        if with_bound:
            det_d = d00 * (d11 * d22 - d12 * d21) - d01 * (d10 * d22 - d12 * d20) + d02 * (d10 * d21 - d11 * d20)
            norm2_d = d00 * d00 + d01 * d01 + d02 * d02 + d10 * d10 + d11 * d11 + d12 * d12
            norm2_d += d20 * d20 + d21 * d21 + d22 * d22
            sure = 2.0 * det_d * bound[0, e] >= min_stretch * norm2_d * bound[1, e]
        if sure:
            taken[e] = True
        else:
            f = _animated(x, tets, Dm0_inv, e)[9:]
            taken[e] = _may_be_direct(f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8], min_stretch)
        out[0, 0, e], out[0, 1, e], out[0, 2, e] = d00, d01, d02
        out[1, 0, e], out[1, 1, e], out[1, 2, e] = d10, d11, d12
        out[2, 0, e], out[2, 1, e], out[2, 2, e] = d20, d21, d22


@njit(cache=True, fastmath=False, error_model="numpy", nogil=True)
def rest_pass(Dm, perm, dphi, G, V0, hmin, lo, hi):
    """Elements ``lo:hi`` of G = Dm⁻ᵀ ∇̂φ (d, nn, E), V0 = |det Dm| / d!, hmin = 1 / max_a |G_a| from
    Dm[:, :, perm[e]]; returns the number of singular Dm among them.

    Tets in chunks of ``CHUNK``: the chunk's ``Dm`` gathered through ``perm`` first (the pass is bound
    by those loads), then the cofactors per tet; 0.72× the time of gathering inside the arithmetic.
    """
    if Dm.shape[0] == 3:
        return _rest_pass3(Dm, perm, dphi, G, V0, hmin, lo, hi)
    nn = dphi.shape[1]
    bad = 0
    for e in range(lo, hi):
        o = perm[e]
        a, b = Dm[0, 0, o], Dm[0, 1, o]
        p, q = Dm[1, 0, o], Dm[1, 1, o]
        det = a * q - b * p
        scale = math.sqrt(a * a + p * p) * math.sqrt(b * b + q * q)
        if not abs(det) > 1e-14 * scale:
            bad += 1
        inv = 1.0 / det
        V0[e] = abs(det) / 2.0
        h = 0.0
        # inv(Dm)ᵀ = [[q, -p], [-b, a]] / det (the formula the element pass's inline rest uses too)
        for n in range(nn):
            g0, g1 = _rest_gradient2(a, b, p, q, inv, dphi, n)
            G[0, n, e] = g0
            G[1, n, e] = g1
            h = max(h, g0 * g0 + g1 * g1)
        hmin[e] = 1.0 / math.sqrt(h)
    return bad


@njit(cache=True, fastmath=False, error_model="numpy", nogil=True)
def _rest_pass3(Dm, perm, dphi, G, V0, hmin, lo, hi):
    nn = dphi.shape[1]
    B = np.empty((9, CHUNK))
    bad = 0
    for c0 in range(lo, hi, CHUNK):
        n = min(CHUNK, hi - c0)
        for l in range(n):
            o = perm[c0 + l]
            for i in range(3):
                for j in range(3):
                    B[3 * i + j, l] = Dm[i, j, o]
        for l in range(n):
            e = c0 + l
            a, b, c = B[0, l], B[1, l], B[2, l]
            p, q, r = B[3, l], B[4, l], B[5, l]
            u, v, w = B[6, l], B[7, l], B[8, l]
            # cofactors: inv(Dm)ᵀ = C / det (the formula the element pass's inline rest uses too)
            C00, C01, C02, C10, C11, C12, C20, C21, C22, det = _rest_cofactors3(a, b, c, p, q, r, u, v, w)
            scale = (
                math.sqrt(a * a + p * p + u * u) * math.sqrt(b * b + q * q + v * v) * math.sqrt(c * c + r * r + w * w)
            )
            bad += 0 if abs(det) > 1e-14 * scale else 1
            inv = 1.0 / det
            V0[e] = abs(det) / 6.0
            h = 0.0
            for m in range(nn):
                g0, g1, g2 = _rest_gradient3(C00, C01, C02, C10, C11, C12, C20, C21, C22, inv, dphi, m)
                G[0, m, e] = g0
                G[1, m, e] = g1
                G[2, m, e] = g2
                h = max(h, g0 * g0 + g1 * g1 + g2 * g2)
            hmin[e] = 1.0 / math.sqrt(h)
    return bad


@njit(cache=True, fastmath=False, error_model="numpy", nogil=True)
def metric_retarget_pass(Dm, points, triangles, alpha, floor, out, lo, hi):
    """Triangles ``lo:hi`` of one skin retarget step; returns how many metrics are zero or not finite.

    ``Dm`` (2, 2, T) current rests, ``points`` (3, n) the target points the triangles' corners are
    bound to, ``triangles`` (3, T) indices into ``points``, ``alpha`` (1,) or (T,) the blend factor, ``floor`` the
    pivots' floor relative to the rms edge length (:func:`skinsim.retarget.dm_from_metric`), ``out``
    (2, 2, T) the new upper-triangular rests.
    """
    bad = 0
    for e in range(lo, hi):
        a = alpha[e] if alpha.shape[0] > 1 else alpha[0]
        # the rest's metric G = Dmᵀ Dm
        a00, a01, a10, a11 = Dm[0, 0, e], Dm[0, 1, e], Dm[1, 0, e], Dm[1, 1, e]
        g11 = a00 * a00 + a10 * a10
        g12 = a00 * a01 + a10 * a11
        g22 = a01 * a01 + a11 * a11
        # the target's metric Eᵀ E, E = [p1 − p0, p2 − p0]
        i0, i1, i2 = triangles[0, e], triangles[1, e], triangles[2, e]
        u0, v0 = points[0, i1] - points[0, i0], points[0, i2] - points[0, i0]
        u1, v1 = points[1, i1] - points[1, i0], points[1, i2] - points[1, i0]
        u2, v2 = points[2, i1] - points[2, i0], points[2, i2] - points[2, i0]
        h11 = u0 * u0 + u1 * u1 + u2 * u2
        h12 = u0 * v0 + u1 * v1 + u2 * v2
        h22 = v0 * v0 + v1 * v1 + v2 * v2
        g11 = g11 + a * (h11 - g11)
        g12 = g12 + a * (h12 - g12)
        g22 = g22 + a * (h22 - g22)
        # upper-triangular Cholesky factor, pivots floored
        scale2 = 0.5 * (g11 + g22)
        if not (math.isfinite(scale2) and scale2 > 0.0):
            bad += 1
        min2 = floor * floor * scale2
        g11 = max(g11, min2)
        d11 = math.sqrt(g11)
        d12 = g12 / d11
        out[0, 0, e] = d11
        out[0, 1, e] = d12
        out[1, 0, e] = 0.0
        out[1, 1, e] = math.sqrt(max(g22 - d12 * d12, min2))
    return bad


@njit(cache=True, fastmath=False, error_model="numpy", nogil=True)
def same_bits(a, b):
    """Whether the int64 arrays ``a`` and ``b`` (float64 arrays viewed as their bits, of one shape) are
    equal element by element; the scan stops at the first difference.

    ``FusedAssembler.set_rest``'s test of a rest against the one it holds: a new rest (every substep at
    τ = 0) differs in its first entries and costs nothing to tell apart, where ``np.array_equal`` compares
    every entry first (0.2–0.5 ms at 50k tets).
    """
    af, bf = a.ravel(), b.ravel()
    for i in range(af.size):
        if af[i] != bf[i]:
            return False
    return True
