"""Compiled per-element kernels of the fused P1 assembler (numba, nopython). Private to
:mod:`skinsim.assembly`; importing this module needs numba.

The physics is that of :mod:`skinsim.materials` (docs/design.md §2.1–2.3) written per element, so that
the time loop never builds per-quadrature-point arrays: the tests hold both equal to round-off.

How the work is laid out, and why:

- Elements are processed in **chunks** of ``CHUNK`` lanes. Per chunk the inputs are gathered into a
  flat structure-of-arrays buffer; then the SVD, the material and the element forces run as
  straight-line lane loops (no inner loops, no calls LLVM cannot inline, branches as selects) that
  compile to AVX2 over four elements at a time. The SVD's square roots are what a force pass costs.
- Invertible 3×3 SVD (Irving, Teran, Fedkiw 2004): exact cyclic Jacobi sweeps on ``(F V₀)ᵀ(F V₀)``
  give ``V`` (a rotation), sweep after sweep until every lane of the chunk is at round-off (three
  or four from ``V₀ = I`` for generic F, two or three from the previous step's ``V`` as warm start
  since ``FᵀF`` does not see rotations); once only a few lanes are left they are swept alone. A
  sweep runs rotation by rotation, one lane loop each (a rotation's square roots and divisions are a
  latency chain the core overlaps across a short loop's iterations, not across a whole sweep's). The columns
  of ``F V``, sorted, orthonormalized (Gram–Schmidt,
  ``u₂ = u₀ × u₁``) give ``U`` (a rotation) and the stretches, the last one ``u₂·(F v₂)`` signed
  like ``det F``; stretches from ``F V`` keep the absolute accuracy ``eps σmax`` (no square root of
  an eigenvalue of ``FᵀF``). Lanes still unconverged, or rank-deficient, are redone by the
  iterative scalar ``svd3`` (Givens QR, which completes ``U``).
- The soft phase without the SVD (the step pass, tets): a chunk whose elements are all certainly in
  the soft phase of the fixed co-rotated family (Gershgorin's bounds of the stretch ``RᵀF``, ``R``
  the polar rotation by Newton's iteration) takes ``P = 2μ (F − R) + g'(J) cof F``; a chunk that may
  hold the smallest CFL step (its wave moduli bounded from above) takes the SVD path, so that step
  is the exact one (docs/design.md, "The soft phase without the SVD"). A chunk with a lane certainly
  outside the soft phase from F alone (:func:`surely_stiff3`: a diagonal of ``FᵀF`` or ``FFᵀ``, or J,
  past the band) goes to the SVD without trying the polar rotation: the same results, ~8% of a pass
  in the landing's stiff frames.
- 3×2 membranes: one exact Jacobi rotation of the 2×2 ``FᵀF``; stretches are the column norms of
  ``F V``; ``U``'s third column is the deformed unit normal.
- Parallelism: the kernels are serial and ``nogil``; :mod:`skinsim.assembly` runs them on Python
  threads over disjoint work. Forces: a slab of elements per thread, each with its own nodal
  accumulator (summed afterwards). Matrices: groups of elements that share no node
  (``skinsim.assembly.tangent_schedule``) write element blocks straight into ``csr.data`` through
  the slot map (no per-element buffer, no COO). numba's ``parallel=True`` would do the same with
  prange, but its parfor lowering costs seconds of compile per kernel and its OpenMP barrier
  waits a scheduler time slice whenever another process holds a core.
- The element stiffness is a sum of rank-one terms ``V0 Σ λk qk qkᵀ`` over the modes of ``∂P/∂F``
  (diagonal block, the pair modes, the membrane normal modes), ``qk = vec(Qk G)``: PSD by
  construction once the ``λk`` are clamped.
- Compile time (~25 s for everything, cached on disk by ``cache=True``) is spent mostly where numba
  inlines: kernels are called from one flat ``element_pass``, and numba-level inlining is kept to
  the SVD helpers that must be inlined for the lane loops to vectorize.

fastmath is off and the error model is numpy's (IEEE division, no Python zero-division checks, which
would stop vectorization). ``fastmath={"contract"}`` (FMA) was measured: 1.08× a production frame, but
which products fuse is the compiler's choice per compiled loop, so the bits then depended on the
thread split and differed between processes, and a killed run no longer resumed to the bits of the
uninterrupted one (``tests/reliability``): not kept.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# --------------------------------------------------------------------------------------------
# material parameter rows (built by skinsim.assembly.material_parameters)
# --------------------------------------------------------------------------------------------
# FAMILY: 0 fixed co-rotated soft phase, 1 stable Neo-Hookean soft phase.
# LAMG, ALPHA: the volumetric soft phase g(J) = LAMG/2 ((J - ALPHA)^2 - (1 - ALPHA)^2)
# (co-rotated: lam and 1; SNH: lam' = lam + mu and 1 + mu/lam').
FAMILY, MU, LAM, MUB, KAPPAB, EPSC, JC, W, LAMG, ALPHA = range(10)
NPARAM = 10

CHUNK = 64
# Jacobi is converged when the off-diagonal of FᵀF is at round-off: sum of squares ≤ TOL · diagonal.
JACOBI_TOL = 1e-30
MAX_SWEEPS = 8
# Same constants as skinsim.materials (_DIFFERENCE_TOL, _DENOMINATOR_MIN).
DIFFERENCE_TOL = 1e-6
DENOMINATOR_MIN = 1e-8

# Entry points (called from Python) and private kernels (called only from kernels: no CPython
# wrapper to compile).
_entry = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)
_opts = dict(no_cpython_wrapper=True, **_entry)
_inline = dict(inline="always", **_opts)

# buffer rows of a 3D chunk: F, U, S, V, P (row-major), energy density, wave modulus, flag, the
# nodal positions X[a, i] (later the element forces), the rest gradients G[J, a], V0
_F3, _U3, _S3, _V3, _P3, _E3, _WM3, _FLAG3 = 0, 9, 18, 21, 30, 39, 40, 41
_X3, _G3, _VOL3 = 42, 54, 66
_C3 = _P3  # Jacobi state of the SVD (6 rows), free until the stress is computed
_R3 = 67  # the Green-strain-rate norm |sym(Fᵀ Ḟ)| (step bounds only)
_VEL3 = 68  # the nodal velocities v[a, i] (12 rows, step bounds only), gathered with the positions
_ROWS3 = 80
# buffer rows of a membrane chunk (X[a, i] 9 rows, G[J, a] 6 rows)
_F2, _U2, _S2, _V2, _P2, _E2, _WM2, _X2, _G2, _VOL2 = 0, 6, 15, 17, 21, 27, 28, 29, 38, 44
_R2 = 45
_VEL2 = 46  # the nodal velocities v[a, i] (9 rows, step bounds only), gathered with the positions
_ROWS2 = 55
# the step bounds of a pass (``bounds`` of element_pass): smallest CFL step, its element (mesh
# numbering), smallest strain-rate step, largest wave speed
_B_CFL, _B_ELEM, _B_RATE, _B_SPEED = range(4)


# --------------------------------------------------------------------------------------------
# SVD building blocks (the inlined scalar ones, and the iterative fallback)
# --------------------------------------------------------------------------------------------


@njit(**_inline)
def _mat3(buf, row, l):
    """Lane ``l``'s 3×3 matrix in rows ``row`` … ``row + 8`` of a chunk buffer, row-major (the F, V, U
    rows of the lane kernels): nine loads, inlined."""
    return (
        buf[row * CHUNK + l],
        buf[(row + 1) * CHUNK + l],
        buf[(row + 2) * CHUNK + l],
        buf[(row + 3) * CHUNK + l],
        buf[(row + 4) * CHUNK + l],
        buf[(row + 5) * CHUNK + l],
        buf[(row + 6) * CHUNK + l],
        buf[(row + 7) * CHUNK + l],
        buf[(row + 8) * CHUNK + l],
    )


@njit(**_inline)
def _rotation(spp, sqq, spq):
    """The exact Jacobi rotation (t, c, s) that zeroes S_pq of the symmetric S, branch-free (selects).

    With d = S_qq − S_pp, h = 2 S_pq, r = √(d² + h²): t = sign(d) h / (|d| + r) (the tangent of the
    smaller angle), c = √((|d| + r) / (2r)) (= 1/√(1+t²)), s = t c: two square roots and two
    divisions, which are what an SVD costs.
    """
    d = sqq - spp
    h = 2.0 * spq
    r = math.sqrt(d * d + h * h)
    den = abs(d) + r
    nz = r > 0.0
    t = ((h if d >= 0.0 else -h) / den) if nz else 0.0
    c = math.sqrt(den / (2.0 * r)) if nz else 1.0
    return t, c, t * c


@njit(**_inline)
def _sweep(s00, s11, s22, s01, s02, s12, v00, v01, v02, v10, v11, v12, v20, v21, v22):
    """One cyclic Jacobi sweep, pairs (0,1), (0,2), (1,2), of the symmetric 3×3 S; V ← V R.

    Each rotation (:func:`_rotation`) is exact, zeroing its pivot (a sweep is ~1.1 ms per 50k tets
    on one Zen core, at the throughput of its square-root unit). Written out (no loop over the
    pairs): numba's inliner is where a kernel's compile time goes.
    """
    # (p, q) = (0, 1)
    t, c, s = _rotation(s00, s11, s01)
    ts = t * s01
    s00, s11, s01 = s00 - ts, s11 + ts, 0.0
    s02, s12 = c * s02 - s * s12, s * s02 + c * s12
    v00, v01 = c * v00 - s * v01, s * v00 + c * v01
    v10, v11 = c * v10 - s * v11, s * v10 + c * v11
    v20, v21 = c * v20 - s * v21, s * v20 + c * v21
    # (p, q) = (0, 2)
    t, c, s = _rotation(s00, s22, s02)
    ts = t * s02
    s00, s22, s02 = s00 - ts, s22 + ts, 0.0
    s01, s12 = c * s01 - s * s12, s * s01 + c * s12
    v00, v02 = c * v00 - s * v02, s * v00 + c * v02
    v10, v12 = c * v10 - s * v12, s * v10 + c * v12
    v20, v22 = c * v20 - s * v22, s * v20 + c * v22
    # (p, q) = (1, 2)
    t, c, s = _rotation(s11, s22, s12)
    ts = t * s12
    s11, s22, s12 = s11 - ts, s22 + ts, 0.0
    s01, s02 = c * s01 - s * s02, s * s01 + c * s02
    v01, v02 = c * v01 - s * v02, s * v01 + c * v02
    v11, v12 = c * v11 - s * v12, s * v11 + c * v12
    v21, v22 = c * v21 - s * v22, s * v21 + c * v22
    return s00, s11, s22, s01, s02, s12, v00, v01, v02, v10, v11, v12, v20, v21, v22


@njit(**_inline)
def _givens(a, b):
    r = math.sqrt(a * a + b * b)
    pos = r > 0.0
    ri = 1.0 / (r if pos else 1.0)
    return (a * ri if pos else 1.0), (b * ri if pos else 0.0)


@njit(**_inline)
def _svd3_finish(f00, f01, f02, f10, f11, f12, f20, f21, f22, l0, l1, l2, v00, v01, v02, v10, v11, v12, v20, v21, v22):
    """Sort the eigenpairs of FᵀF (keeping det V = 1), then U and the signed S from F V."""
    # swap(a, b): V[:, a] ← −V[:, b], V[:, b] ← V[:, a]
    sw = l0 < l1
    n00 = -v01 if sw else v00
    n10 = -v11 if sw else v10
    n20 = -v21 if sw else v20
    v01 = v00 if sw else v01
    v11 = v10 if sw else v11
    v21 = v20 if sw else v21
    v00, v10, v20 = n00, n10, n20
    l0, l1 = (l1, l0) if sw else (l0, l1)
    sw = l0 < l2
    n00 = -v02 if sw else v00
    n10 = -v12 if sw else v10
    n20 = -v22 if sw else v20
    v02 = v00 if sw else v02
    v12 = v10 if sw else v12
    v22 = v20 if sw else v22
    v00, v10, v20 = n00, n10, n20
    l0, l2 = (l2, l0) if sw else (l0, l2)
    sw = l1 < l2
    n01 = -v02 if sw else v01
    n11 = -v12 if sw else v11
    n21 = -v22 if sw else v21
    v02 = v01 if sw else v02
    v12 = v11 if sw else v12
    v22 = v21 if sw else v22
    v01, v11, v21 = n01, n11, n21
    # B = F V
    b00 = f00 * v00 + f01 * v10 + f02 * v20
    b01 = f00 * v01 + f01 * v11 + f02 * v21
    b02 = f00 * v02 + f01 * v12 + f02 * v22
    b10 = f10 * v00 + f11 * v10 + f12 * v20
    b11 = f10 * v01 + f11 * v11 + f12 * v21
    b12 = f10 * v02 + f11 * v12 + f12 * v22
    b20 = f20 * v00 + f21 * v10 + f22 * v20
    b21 = f20 * v01 + f21 * v11 + f22 * v21
    b22 = f20 * v02 + f21 * v12 + f22 * v22
    # U from Gram–Schmidt on the columns of B (orthogonal up to round-off): u0 = b0/|b0|,
    # u1 = the part of b1 normal to u0, normalized, u2 = u0 × u1; then σ = (|b0|, |b1'|, u2·b2),
    # the last signed like det F. A rank-deficient F (|b0| or |b1'| zero) returns ok = False:
    # the caller redoes it with svd3, whose Givens QR completes U.
    q0 = math.sqrt(b00 * b00 + b10 * b10 + b20 * b20)
    r0 = 1.0 / (q0 if q0 > 0.0 else 1.0)
    u00 = b00 * r0
    u10 = b10 * r0
    u20 = b20 * r0
    g = u00 * b01 + u10 * b11 + u20 * b21
    w0 = b01 - g * u00
    w1 = b11 - g * u10
    w2 = b21 - g * u20
    q1 = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    ok = q0 > 0.0 and q1 > 1e-300 * q0
    r1 = 1.0 / (q1 if ok else 1.0)
    u01 = w0 * r1
    u11 = w1 * r1
    u21 = w2 * r1
    u02 = u10 * u21 - u20 * u11
    u12 = u20 * u01 - u00 * u21
    u22 = u00 * u11 - u10 * u01
    q2 = u02 * b02 + u12 * b12 + u22 * b22
    return (u00, u01, u02, u10, u11, u12, u20, u21, u22, q0, q1, q2, v00, v01, v02, v10, v11, v12, v20, v21, v22, ok)


@njit(**_inline)
def _gram3(f00, f01, f02, f10, f11, f12, f20, f21, f22):
    s00 = f00 * f00 + f10 * f10 + f20 * f20
    s11 = f01 * f01 + f11 * f11 + f21 * f21
    s22 = f02 * f02 + f12 * f12 + f22 * f22
    s01 = f00 * f01 + f10 * f11 + f20 * f21
    s02 = f00 * f02 + f10 * f12 + f20 * f22
    s12 = f01 * f02 + f11 * f12 + f21 * f22
    return s00, s11, s22, s01, s02, s12


@njit(**_opts)
def _jacobi3(C, V):
    """Eigen-decompose the symmetric 3×3 C in place (C → diagonal), V ← V·rotations.

    Cyclic Jacobi iterated to round-off; the array form of ``_sweep`` for the rare paths (lanes
    that four sweeps leave unconverged, indefinite Hessians), kept small to compile fast.
    """
    for _ in range(40):
        off = C[0, 1] * C[0, 1] + C[0, 2] * C[0, 2] + C[1, 2] * C[1, 2]
        if off <= JACOBI_TOL * (C[0, 0] * C[0, 0] + C[1, 1] * C[1, 1] + C[2, 2] * C[2, 2]):
            return
        for p, q in ((0, 1), (0, 2), (1, 2)):
            apq = C[p, q]
            if apq == 0.0:
                continue
            theta = (C[q, q] - C[p, p]) / (2.0 * apq)
            t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
            if theta < 0.0:
                t = -t
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            for k in range(3):
                ckp = C[k, p]
                ckq = C[k, q]
                C[k, p] = c * ckp - s * ckq
                C[k, q] = s * ckp + c * ckq
            for k in range(3):
                cpk = C[p, k]
                cqk = C[q, k]
                C[p, k] = c * cpk - s * cqk
                C[q, k] = s * cpk + c * cqk
            C[p, q] = 0.0
            C[q, p] = 0.0
            for k in range(3):
                vkp = V[k, p]
                vkq = V[k, q]
                V[k, p] = c * vkp - s * vkq
                V[k, q] = s * vkp + c * vkq


@njit(**_opts)
def svd3(F, U, S, V, C):
    """Invertible SVD ``F = U diag(S) Vᵀ`` of one 3×3 F, iterated to convergence (C: 3×3 scratch).

    The same algorithm as the lane code, in array form: the fallback for lanes that four sweeps
    leave unconverged, and the scalar reference.
    """
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += F[k, i] * F[k, j]
            C[i, j] = acc
            V[i, j] = 1.0 if i == j else 0.0
    _jacobi3(C, V)
    lam = np.empty(3)
    for a in range(3):
        lam[a] = C[a, a]
    # sort decreasing; a swap negates one column to keep det V = +1
    for a, b in ((0, 1), (0, 2), (1, 2)):
        if lam[a] < lam[b]:
            lam[a], lam[b] = lam[b], lam[a]
            for k in range(3):
                tmp = V[k, a]
                V[k, a] = -V[k, b]
                V[k, b] = tmp
    # B = F V, Givens QR: B = U R, R diagonal up to round-off, R[2, 2] signed
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += F[i, k] * V[k, j]
            C[i, j] = acc
            U[i, j] = 1.0 if i == j else 0.0
    for p, q in ((0, 1), (0, 2), (1, 2)):
        c, s = _givens(C[p, p], C[q, p])
        for k in range(3):
            bp = C[p, k]
            bq = C[q, k]
            C[p, k] = c * bp + s * bq
            C[q, k] = -s * bp + c * bq
        for k in range(3):
            up = U[k, p]
            uq = U[k, q]
            U[k, p] = c * up + s * uq
            U[k, q] = -s * up + c * uq
    for a in range(3):
        S[a] = C[a, a]


@njit(**_inline)
def _svd32(f00, f01, f10, f11, f20, f21):
    """Thin SVD of a 3×2 F: U (3×3 rotation, third column the unit normal), S ≥ 0, V (2×2
    rotation)."""
    c00 = f00 * f00 + f10 * f10 + f20 * f20
    c11 = f01 * f01 + f11 * f11 + f21 * f21
    c01 = f00 * f01 + f10 * f11 + f20 * f21
    nz = c01 != 0.0
    theta = (c11 - c00) / (2.0 * c01 if nz else 1.0)
    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
    t = (-t if theta < 0.0 else t) if nz else 0.0
    c = 1.0 / math.sqrt(t * t + 1.0)
    s = t * c
    l0 = c00 - t * c01
    l1 = c11 + t * c01
    big = l0 >= l1
    v00 = c if big else s
    v10 = -s if big else c
    v01 = s if big else -c
    v11 = c if big else s
    b00 = f00 * v00 + f01 * v10
    b10 = f10 * v00 + f11 * v10
    b20 = f20 * v00 + f21 * v10
    b01 = f00 * v01 + f01 * v11
    b11 = f10 * v01 + f11 * v11
    b21 = f20 * v01 + f21 * v11
    s0 = math.sqrt(b00 * b00 + b10 * b10 + b20 * b20)
    p0 = s0 > 0.0
    r0 = 1.0 / (s0 if p0 else 1.0)
    u00 = b00 * r0 if p0 else 1.0
    u10 = b10 * r0
    u20 = b20 * r0
    # second column: Gram–Schmidt against the first (orthogonal up to round-off)
    g = u00 * b01 + u10 * b11 + u20 * b21
    w0 = b01 - g * u00
    w1 = b11 - g * u10
    w2 = b21 - g * u20
    s1 = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    # rank-deficient: complete with the unit vector orthogonal to u0 in the plane of u0 and the
    # least aligned axis
    ax = abs(u00)
    ay = abs(u10)
    az = abs(u20)
    ex = 1.0 if (ax <= ay and ax <= az) else 0.0
    ey = 1.0 if (ex == 0.0 and ay <= az) else 0.0
    ez = 1.0 - ex - ey
    d = ex * u00 + ey * u10 + ez * u20
    z0 = ex - d * u00
    z1 = ey - d * u10
    z2 = ez - d * u20
    zn = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
    ok = s1 > 1e-300
    q = 1.0 / (s1 if ok else zn)
    u01 = (w0 if ok else z0) * q
    u11 = (w1 if ok else z1) * q
    u21 = (w2 if ok else z2) * q
    s1 = s1 if ok else 0.0
    u02 = u10 * u21 - u20 * u11
    u12 = u20 * u01 - u00 * u21
    u22 = u00 * u11 - u10 * u01
    return (u00, u01, u02, u10, u11, u12, u20, u21, u22, s0, s1, v00, v01, v10, v11)


# --------------------------------------------------------------------------------------------
# material (separable Ψ = Σ f(σi) + g(J); same formulas and fallbacks as skinsim.materials)
# --------------------------------------------------------------------------------------------


@njit(**_opts)
def _sign(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit(**_opts)
def _hinge(d, w):
    """h, h', h'' of the C² hinge of width w (skinsim.materials.hinge)."""
    d = d if d > 0.0 else 0.0
    band = d <= w
    h = d * d * d / (3.0 * w) if band else d * d - w * d + w * w / 3.0
    h1 = d * d / w if band else 2.0 * d - w
    h2 = 2.0 * d / w if band else 2.0
    return h, h1, h2


@njit(**_opts)
def _safe(x):
    return (-DENOMINATOR_MIN if x < 0.0 else DENOMINATOR_MIN) if abs(x) < DENOMINATOR_MIN else x


@njit(**_opts)
def _stiff1(s, mub, epsc, w):
    """Stiff part of f'(σ) and f''(σ)."""
    h, h1, h2 = _hinge(abs(s - 1.0) - epsc, w)
    return mub * h1 * _sign(s - 1.0), mub * h2


@njit(**_opts)
def _f012(s, fam, mu, mub, epsc, w):
    """f, f', f'' of one stretch."""
    snh = fam != 0.0
    h, h1, h2 = _hinge(abs(s - 1.0) - epsc, w)
    f = (0.5 * mu * (s * s - 1.0) if snh else mu * (s - 1.0) * (s - 1.0)) + mub * h
    f1 = (mu * s if snh else 2.0 * mu * (s - 1.0)) + mub * h1 * _sign(s - 1.0)
    f2 = (mu if snh else 2.0 * mu) + mub * h2
    return f, f1, f2


@njit(**_opts)
def _g012(J, lamg, alpha, kappab, jc, w):
    """g, g', g'' of the volume ratio."""
    h, h1, h2 = _hinge(abs(J - 1.0) - jc, w)
    g = 0.5 * lamg * ((J - alpha) * (J - alpha) - (1.0 - alpha) * (1.0 - alpha)) + kappab * h
    g1 = lamg * (J - alpha) + kappab * h1 * _sign(J - 1.0)
    g2 = lamg + kappab * h2
    return g, g1, g2


@njit(**_inline)
def _pair(a, b, sk, fam, mu, mub, epsc, w, g1):
    """Pair moduli (symmetric, rotational) = ((ψa − ψb)/(σa − σb), (ψa + ψb)/(σa + σb))."""
    snh = fam != 0.0
    sa1, sa2 = _stiff1(a, mub, epsc, w)
    sb1, sb2 = _stiff1(b, mub, epsc, w)
    gap = a - b
    close = abs(gap) <= DIFFERENCE_TOL * (1.0 + abs(a) + abs(b))
    m1, m2 = _stiff1(0.5 * (a + b), mub, epsc, w)
    quotient = (sa1 - sb1) / (1.0 if close else gap)
    diff = (mu if snh else 2.0 * mu) + (m2 if close else quotient)
    den = _safe(a + b)
    total = (mu if snh else 2.0 * mu - 4.0 * mu / den) + (sa1 + sb1) / den
    return diff - g1 * sk, total + g1 * sk


@njit(**_opts)
def _params(p):
    return p[FAMILY], p[MU], p[MUB], p[KAPPAB], p[EPSC], p[JC], p[W], p[LAMG], p[ALPHA]


# --------------------------------------------------------------------------------------------
# chunk stages. A chunk buffer is flat, row r of lane l at [r * CHUNK + l]: with a compile-time row
# stride LLVM proves the rows disjoint and vectorizes the lane loops (a 2D buffer's runtime stride
# needs a run-time alias check per pair of rows, and the vectorizer gives up).
# --------------------------------------------------------------------------------------------


@njit(**_inline)
def _rest_cofactors3(a, b, c, p, q, r, u, v, w):
    """Cofactors ``C`` of a rest ``Dm = [[a, b, c], [p, q, r], [u, v, w]]`` (``Dm⁻ᵀ = C / det``) and
    ``det Dm``: the one formula of the rest pass (``_retarget_kernels.rest_pass``), of the element
    pass's rest taken inline and of the element energies."""
    C00 = q * w - r * v
    C01 = r * u - p * w
    C02 = p * v - q * u
    C10 = c * v - b * w
    C11 = a * w - c * u
    C12 = b * u - a * v
    C20 = b * r - c * q
    C21 = c * p - a * r
    C22 = a * q - b * p
    det = a * C00 + b * C01 + c * C02
    return C00, C01, C02, C10, C11, C12, C20, C21, C22, det


@njit(**_inline)
def _rest_gradient3(C00, C01, C02, C10, C11, C12, C20, C21, C22, inv, dphi, m):
    """The rest gradient ``G_m = Dm⁻ᵀ ∇̂φ_m`` of node ``m`` from the cofactors, ``inv = 1 / det``."""
    g0 = (C00 * dphi[0, m] + C01 * dphi[1, m] + C02 * dphi[2, m]) * inv
    g1 = (C10 * dphi[0, m] + C11 * dphi[1, m] + C12 * dphi[2, m]) * inv
    g2 = (C20 * dphi[0, m] + C21 * dphi[1, m] + C22 * dphi[2, m]) * inv
    return g0, g1, g2


@njit(**_opts)
def _rest_inline3(buf, rest, dphi, lo, n, elems, perm, gather):
    """The rest gradients (rows _G3) and V0 (_VOL3) of lanes ``lo:lo + n`` (consecutive elements)
    from their rest ``Dm``, as the rest pass computes them (the same operations: the same bits); the
    element pass with ``rest`` given needs no rest pass. ``rest`` (3, 3, E) is in the internal
    element order (a lane loop over contiguous rows: it vectorizes), or with ``gather`` in the mesh
    order, lane ``l`` reading column ``perm[elems[lo + l]]`` (no reordered copy of the rest per call)."""
    for l in range(n):
        o = perm[elems[lo + l]] if gather else lo + l
        C00, C01, C02, C10, C11, C12, C20, C21, C22, det = _rest_cofactors3(
            rest[0, 0, o],
            rest[0, 1, o],
            rest[0, 2, o],
            rest[1, 0, o],
            rest[1, 1, o],
            rest[1, 2, o],
            rest[2, 0, o],
            rest[2, 1, o],
            rest[2, 2, o],
        )
        inv = 1.0 / det
        buf[_VOL3 * CHUNK + l] = abs(det) / 6.0
        for m in range(4):
            g0, g1, g2 = _rest_gradient3(C00, C01, C02, C10, C11, C12, C20, C21, C22, inv, dphi, m)
            buf[(_G3 + m) * CHUNK + l] = g0
            buf[(_G3 + 4 + m) * CHUNK + l] = g1
            buf[(_G3 + 8 + m) * CHUNK + l] = g2


@njit(**_opts)
def _load3(buf, x, v, want_rate, t, G, V0, Vw, warm, elems, lo, n, rest_inline):
    """Per lane: nodal positions (rows _X3), with ``want_rate`` their velocities (rows _VEL3), rest
    gradients (_G3), V0 (_VOL3) unless ``rest_inline`` (the caller computes them) and, if warm, the
    starting V of the SVD (rows _V3). The only indirect loads of the force pass: each node's index is
    read once for x and v. Where the lanes are consecutive elements (the force pass) the per-element
    rows are vectorizable copies."""
    contiguous = True
    for l in range(n):
        contiguous = contiguous and elems[lo + l] == lo + l
    for l in range(n):
        e = elems[lo + l]
        for a in range(4):
            node = t[a, e]
            for i in range(3):
                buf[(_X3 + 3 * a + i) * CHUNK + l] = x[node, i]
            if want_rate:
                for i in range(3):
                    buf[(_VEL3 + 3 * a + i) * CHUNK + l] = v[node, i]
    if contiguous:
        if not rest_inline:
            for J in range(3):
                for a in range(4):
                    row = (_G3 + 4 * J + a) * CHUNK
                    for l in range(n):
                        buf[row + l] = G[J, a, lo + l]
            for l in range(n):
                buf[_VOL3 * CHUNK + l] = V0[lo + l]
        if warm:
            for k in range(9):
                for l in range(n):
                    buf[(_V3 + k) * CHUNK + l] = Vw[k, lo + l]
        return
    for l in range(n):
        e = elems[lo + l]
        if not rest_inline:
            for J in range(3):
                for a in range(4):
                    buf[(_G3 + 4 * J + a) * CHUNK + l] = G[J, a, e]
            buf[_VOL3 * CHUNK + l] = V0[e]
        if warm:
            for k in range(9):
                buf[(_V3 + k) * CHUNK + l] = Vw[k, e]


@njit(**_opts)
def _F_lanes3(buf, n):
    """F = Σ_a x_a ⊗ G_a (rows _F3), written out so that it vectorizes."""
    for l in range(n):
        x00 = buf[(_X3 + 0) * CHUNK + l]
        x01 = buf[(_X3 + 1) * CHUNK + l]
        x02 = buf[(_X3 + 2) * CHUNK + l]
        x10 = buf[(_X3 + 3) * CHUNK + l]
        x11 = buf[(_X3 + 4) * CHUNK + l]
        x12 = buf[(_X3 + 5) * CHUNK + l]
        x20 = buf[(_X3 + 6) * CHUNK + l]
        x21 = buf[(_X3 + 7) * CHUNK + l]
        x22 = buf[(_X3 + 8) * CHUNK + l]
        x30 = buf[(_X3 + 9) * CHUNK + l]
        x31 = buf[(_X3 + 10) * CHUNK + l]
        x32 = buf[(_X3 + 11) * CHUNK + l]
        g00 = buf[(_G3 + 0) * CHUNK + l]
        g01 = buf[(_G3 + 1) * CHUNK + l]
        g02 = buf[(_G3 + 2) * CHUNK + l]
        g03 = buf[(_G3 + 3) * CHUNK + l]
        g10 = buf[(_G3 + 4) * CHUNK + l]
        g11 = buf[(_G3 + 5) * CHUNK + l]
        g12 = buf[(_G3 + 6) * CHUNK + l]
        g13 = buf[(_G3 + 7) * CHUNK + l]
        g20 = buf[(_G3 + 8) * CHUNK + l]
        g21 = buf[(_G3 + 9) * CHUNK + l]
        g22 = buf[(_G3 + 10) * CHUNK + l]
        g23 = buf[(_G3 + 11) * CHUNK + l]
        buf[(_F3 + 0) * CHUNK + l] = x00 * g00 + x10 * g01 + x20 * g02 + x30 * g03
        buf[(_F3 + 1) * CHUNK + l] = x00 * g10 + x10 * g11 + x20 * g12 + x30 * g13
        buf[(_F3 + 2) * CHUNK + l] = x00 * g20 + x10 * g21 + x20 * g22 + x30 * g23
        buf[(_F3 + 3) * CHUNK + l] = x01 * g00 + x11 * g01 + x21 * g02 + x31 * g03
        buf[(_F3 + 4) * CHUNK + l] = x01 * g10 + x11 * g11 + x21 * g12 + x31 * g13
        buf[(_F3 + 5) * CHUNK + l] = x01 * g20 + x11 * g21 + x21 * g22 + x31 * g23
        buf[(_F3 + 6) * CHUNK + l] = x02 * g00 + x12 * g01 + x22 * g02 + x32 * g03
        buf[(_F3 + 7) * CHUNK + l] = x02 * g10 + x12 * g11 + x22 * g12 + x32 * g13
        buf[(_F3 + 8) * CHUNK + l] = x02 * g20 + x12 * g21 + x22 * g22 + x32 * g23


@njit(**_opts)
def _fe_lanes3(buf, n):
    """Element forces f_a = −V0 P G_a into the position rows _X3 (no longer needed)."""
    for l in range(n):
        v = -buf[_VOL3 * CHUNK + l]
        p00 = buf[(_P3 + 0) * CHUNK + l]
        p01 = buf[(_P3 + 1) * CHUNK + l]
        p02 = buf[(_P3 + 2) * CHUNK + l]
        p10 = buf[(_P3 + 3) * CHUNK + l]
        p11 = buf[(_P3 + 4) * CHUNK + l]
        p12 = buf[(_P3 + 5) * CHUNK + l]
        p20 = buf[(_P3 + 6) * CHUNK + l]
        p21 = buf[(_P3 + 7) * CHUNK + l]
        p22 = buf[(_P3 + 8) * CHUNK + l]
        g00 = buf[(_G3 + 0) * CHUNK + l]
        g01 = buf[(_G3 + 1) * CHUNK + l]
        g02 = buf[(_G3 + 2) * CHUNK + l]
        g03 = buf[(_G3 + 3) * CHUNK + l]
        g10 = buf[(_G3 + 4) * CHUNK + l]
        g11 = buf[(_G3 + 5) * CHUNK + l]
        g12 = buf[(_G3 + 6) * CHUNK + l]
        g13 = buf[(_G3 + 7) * CHUNK + l]
        g20 = buf[(_G3 + 8) * CHUNK + l]
        g21 = buf[(_G3 + 9) * CHUNK + l]
        g22 = buf[(_G3 + 10) * CHUNK + l]
        g23 = buf[(_G3 + 11) * CHUNK + l]
        buf[(_X3 + 0) * CHUNK + l] = v * (p00 * g00 + p01 * g10 + p02 * g20)
        buf[(_X3 + 1) * CHUNK + l] = v * (p10 * g00 + p11 * g10 + p12 * g20)
        buf[(_X3 + 2) * CHUNK + l] = v * (p20 * g00 + p21 * g10 + p22 * g20)
        buf[(_X3 + 3) * CHUNK + l] = v * (p00 * g01 + p01 * g11 + p02 * g21)
        buf[(_X3 + 4) * CHUNK + l] = v * (p10 * g01 + p11 * g11 + p12 * g21)
        buf[(_X3 + 5) * CHUNK + l] = v * (p20 * g01 + p21 * g11 + p22 * g21)
        buf[(_X3 + 6) * CHUNK + l] = v * (p00 * g02 + p01 * g12 + p02 * g22)
        buf[(_X3 + 7) * CHUNK + l] = v * (p10 * g02 + p11 * g12 + p12 * g22)
        buf[(_X3 + 8) * CHUNK + l] = v * (p20 * g02 + p21 * g12 + p22 * g22)
        buf[(_X3 + 9) * CHUNK + l] = v * (p00 * g03 + p01 * g13 + p02 * g23)
        buf[(_X3 + 10) * CHUNK + l] = v * (p10 * g03 + p11 * g13 + p12 * g23)
        buf[(_X3 + 11) * CHUNK + l] = v * (p20 * g03 + p21 * g13 + p22 * g23)


@njit(**_opts)
def _scatter3(buf, f, t, elems, lo, n):
    """Add the element forces (rows _X3) into the nodal forces f (N, 3)."""
    for l in range(n):
        e = elems[lo + l]
        for a in range(4):
            node = t[a, e]
            for i in range(3):
                f[node, i] += buf[(_X3 + 3 * a + i) * CHUNK + l]


@njit(**_opts)
def _store_V3(buf, Vw, elems, lo, n):
    """Keep each lane's V as the next warm start (identity where it is not finite)."""
    # a lane is kept if its V is finite: the flag row is free once the fallback has run
    for l in range(n):
        total = (
            buf[(_V3 + 0) * CHUNK + l]
            + buf[(_V3 + 1) * CHUNK + l]
            + buf[(_V3 + 2) * CHUNK + l]
            + buf[(_V3 + 3) * CHUNK + l]
            + buf[(_V3 + 4) * CHUNK + l]
            + buf[(_V3 + 5) * CHUNK + l]
            + buf[(_V3 + 6) * CHUNK + l]
            + buf[(_V3 + 7) * CHUNK + l]
            + buf[(_V3 + 8) * CHUNK + l]
        )
        buf[_FLAG3 * CHUNK + l] = 1.0 if abs(total) <= 9.0 else 0.0  # False for NaN and inf
    contiguous = True
    for l in range(n):
        contiguous = contiguous and elems[lo + l] == lo + l
    for k in range(9):
        identity = 1.0 if k % 4 == 0 else 0.0
        if contiguous:  # the force pass: a vectorizable copy into Vw[k, lo:lo + n]
            for l in range(n):
                Vw[k, lo + l] = buf[(_V3 + k) * CHUNK + l] if buf[_FLAG3 * CHUNK + l] != 0.0 else identity
        else:
            for l in range(n):
                Vw[k, elems[lo + l]] = buf[(_V3 + k) * CHUNK + l] if buf[_FLAG3 * CHUNK + l] != 0.0 else identity


@njit(**_opts)
def _jacobi_start3(buf, n, warm):
    """Jacobi state C = (F V)ᵀ (F V) (rows _C3) for the warm-start V in rows _V3, or C = FᵀF and
    V = I (written to rows _V3) when not warm."""
    if not warm:
        for l in range(n):
            s00, s11, s22, s01, s02, s12 = _gram3(
                buf[0 * CHUNK + l],
                buf[1 * CHUNK + l],
                buf[2 * CHUNK + l],
                buf[3 * CHUNK + l],
                buf[4 * CHUNK + l],
                buf[5 * CHUNK + l],
                buf[6 * CHUNK + l],
                buf[7 * CHUNK + l],
                buf[8 * CHUNK + l],
            )
            buf[(_C3 + 0) * CHUNK + l] = s00
            buf[(_C3 + 1) * CHUNK + l] = s11
            buf[(_C3 + 2) * CHUNK + l] = s22
            buf[(_C3 + 3) * CHUNK + l] = s01
            buf[(_C3 + 4) * CHUNK + l] = s02
            buf[(_C3 + 5) * CHUNK + l] = s12
            buf[(_V3 + 0) * CHUNK + l] = 1.0
            buf[(_V3 + 1) * CHUNK + l] = 0.0
            buf[(_V3 + 2) * CHUNK + l] = 0.0
            buf[(_V3 + 3) * CHUNK + l] = 0.0
            buf[(_V3 + 4) * CHUNK + l] = 1.0
            buf[(_V3 + 5) * CHUNK + l] = 0.0
            buf[(_V3 + 6) * CHUNK + l] = 0.0
            buf[(_V3 + 7) * CHUNK + l] = 0.0
            buf[(_V3 + 8) * CHUNK + l] = 1.0
        return
    for l in range(n):
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = _mat3(buf, 0, l)
        v00, v01, v02, v10, v11, v12, v20, v21, v22 = _mat3(buf, _V3, l)
        b00 = f00 * v00 + f01 * v10 + f02 * v20
        b01 = f00 * v01 + f01 * v11 + f02 * v21
        b02 = f00 * v02 + f01 * v12 + f02 * v22
        b10 = f10 * v00 + f11 * v10 + f12 * v20
        b11 = f10 * v01 + f11 * v11 + f12 * v21
        b12 = f10 * v02 + f11 * v12 + f12 * v22
        b20 = f20 * v00 + f21 * v10 + f22 * v20
        b21 = f20 * v01 + f21 * v11 + f22 * v21
        b22 = f20 * v02 + f21 * v12 + f22 * v22
        s00, s11, s22, s01, s02, s12 = _gram3(b00, b01, b02, b10, b11, b12, b20, b21, b22)
        buf[(_C3 + 0) * CHUNK + l] = s00
        buf[(_C3 + 1) * CHUNK + l] = s11
        buf[(_C3 + 2) * CHUNK + l] = s22
        buf[(_C3 + 3) * CHUNK + l] = s01
        buf[(_C3 + 4) * CHUNK + l] = s02
        buf[(_C3 + 5) * CHUNK + l] = s12


@njit(**_opts)
def _jacobi_unconverged3(buf, n):
    """Number of lanes whose off-diagonal is not yet at round-off."""
    count = 0
    for l in range(n):
        s00 = buf[(_C3 + 0) * CHUNK + l]
        s11 = buf[(_C3 + 1) * CHUNK + l]
        s22 = buf[(_C3 + 2) * CHUNK + l]
        s01 = buf[(_C3 + 3) * CHUNK + l]
        s02 = buf[(_C3 + 4) * CHUNK + l]
        s12 = buf[(_C3 + 5) * CHUNK + l]
        off = s01 * s01 + s02 * s02 + s12 * s12
        count += 0 if off <= JACOBI_TOL * (s00 * s00 + s11 * s11 + s22 * s22) else 1
    return count


@njit(**_opts)
def _jacobi_sweep3(buf, n):
    """One Jacobi sweep (:func:`_sweep`) on every lane's state (rows _C3, _V3), rotation by rotation.

    The same operations in the same order per lane as :func:`_sweep`, but one lane loop per pair:
    a rotation is a chain of two square roots and two divisions (~60 cycles of latency), and a loop
    body of one rotation is short enough for the core to overlap the chains of several iterations,
    where the body of a whole sweep (three chains in a row) left it waiting on them (~1.35× faster).
    The three pair loops are written out with literal rows on purpose: one loop taking the rows as
    arguments (the offsets loop-invariant) does not vectorize and made the whole pass 0.55× as fast
    (``assembly_bench.py --element-pass``, paired, idle).
    """
    _jacobi_pair01(buf, n)
    _jacobi_pair02(buf, n)
    _jacobi_pair12(buf, n)


@njit(**_opts)
def _jacobi_pair01(buf, n):
    """The (0, 1) rotation of :func:`_sweep` on every lane (rows _C3, _V3)."""
    for l in range(n):
        spp = buf[(_C3 + 0) * CHUNK + l]
        sqq = buf[(_C3 + 1) * CHUNK + l]
        spq = buf[(_C3 + 3) * CHUNK + l]
        spr = buf[(_C3 + 4) * CHUNK + l]
        sqr = buf[(_C3 + 5) * CHUNK + l]
        t, c, s = _rotation(spp, sqq, spq)
        ts = t * spq
        buf[(_C3 + 0) * CHUNK + l] = spp - ts
        buf[(_C3 + 1) * CHUNK + l] = sqq + ts
        buf[(_C3 + 3) * CHUNK + l] = 0.0
        buf[(_C3 + 4) * CHUNK + l] = c * spr - s * sqr
        buf[(_C3 + 5) * CHUNK + l] = s * spr + c * sqr
        vp = buf[(_V3 + 0) * CHUNK + l]
        vq = buf[(_V3 + 1) * CHUNK + l]
        buf[(_V3 + 0) * CHUNK + l] = c * vp - s * vq
        buf[(_V3 + 1) * CHUNK + l] = s * vp + c * vq
        vp = buf[(_V3 + 3) * CHUNK + l]
        vq = buf[(_V3 + 4) * CHUNK + l]
        buf[(_V3 + 3) * CHUNK + l] = c * vp - s * vq
        buf[(_V3 + 4) * CHUNK + l] = s * vp + c * vq
        vp = buf[(_V3 + 6) * CHUNK + l]
        vq = buf[(_V3 + 7) * CHUNK + l]
        buf[(_V3 + 6) * CHUNK + l] = c * vp - s * vq
        buf[(_V3 + 7) * CHUNK + l] = s * vp + c * vq


@njit(**_opts)
def _jacobi_pair02(buf, n):
    """The (0, 2) rotation of :func:`_sweep` on every lane (rows _C3, _V3)."""
    for l in range(n):
        spp = buf[(_C3 + 0) * CHUNK + l]
        sqq = buf[(_C3 + 2) * CHUNK + l]
        spq = buf[(_C3 + 4) * CHUNK + l]
        spr = buf[(_C3 + 3) * CHUNK + l]
        sqr = buf[(_C3 + 5) * CHUNK + l]
        t, c, s = _rotation(spp, sqq, spq)
        ts = t * spq
        buf[(_C3 + 0) * CHUNK + l] = spp - ts
        buf[(_C3 + 2) * CHUNK + l] = sqq + ts
        buf[(_C3 + 4) * CHUNK + l] = 0.0
        buf[(_C3 + 3) * CHUNK + l] = c * spr - s * sqr
        buf[(_C3 + 5) * CHUNK + l] = s * spr + c * sqr
        vp = buf[(_V3 + 0) * CHUNK + l]
        vq = buf[(_V3 + 2) * CHUNK + l]
        buf[(_V3 + 0) * CHUNK + l] = c * vp - s * vq
        buf[(_V3 + 2) * CHUNK + l] = s * vp + c * vq
        vp = buf[(_V3 + 3) * CHUNK + l]
        vq = buf[(_V3 + 5) * CHUNK + l]
        buf[(_V3 + 3) * CHUNK + l] = c * vp - s * vq
        buf[(_V3 + 5) * CHUNK + l] = s * vp + c * vq
        vp = buf[(_V3 + 6) * CHUNK + l]
        vq = buf[(_V3 + 8) * CHUNK + l]
        buf[(_V3 + 6) * CHUNK + l] = c * vp - s * vq
        buf[(_V3 + 8) * CHUNK + l] = s * vp + c * vq


@njit(**_opts)
def _jacobi_pair12(buf, n):
    """The (1, 2) rotation of :func:`_sweep` on every lane (rows _C3, _V3)."""
    for l in range(n):
        spp = buf[(_C3 + 1) * CHUNK + l]
        sqq = buf[(_C3 + 2) * CHUNK + l]
        spq = buf[(_C3 + 5) * CHUNK + l]
        spr = buf[(_C3 + 3) * CHUNK + l]
        sqr = buf[(_C3 + 4) * CHUNK + l]
        t, c, s = _rotation(spp, sqq, spq)
        ts = t * spq
        buf[(_C3 + 1) * CHUNK + l] = spp - ts
        buf[(_C3 + 2) * CHUNK + l] = sqq + ts
        buf[(_C3 + 5) * CHUNK + l] = 0.0
        buf[(_C3 + 3) * CHUNK + l] = c * spr - s * sqr
        buf[(_C3 + 4) * CHUNK + l] = s * spr + c * sqr
        vp = buf[(_V3 + 1) * CHUNK + l]
        vq = buf[(_V3 + 2) * CHUNK + l]
        buf[(_V3 + 1) * CHUNK + l] = c * vp - s * vq
        buf[(_V3 + 2) * CHUNK + l] = s * vp + c * vq
        vp = buf[(_V3 + 4) * CHUNK + l]
        vq = buf[(_V3 + 5) * CHUNK + l]
        buf[(_V3 + 4) * CHUNK + l] = c * vp - s * vq
        buf[(_V3 + 5) * CHUNK + l] = s * vp + c * vq
        vp = buf[(_V3 + 7) * CHUNK + l]
        vq = buf[(_V3 + 8) * CHUNK + l]
        buf[(_V3 + 7) * CHUNK + l] = c * vp - s * vq
        buf[(_V3 + 8) * CHUNK + l] = s * vp + c * vq


@njit(**_opts)
def _jacobi_stragglers3(buf, side, idx, n):
    """Finish the Jacobi iteration of the few lanes not yet converged, alone.

    After three sweeps from V = I about 93 % of generic lanes are at round-off but hardly any chunk
    is entirely; sweeping the whole chunk again would cost a full sweep for a handful of lanes.
    Their state (rows _C3, _V3) is gathered into the same rows of ``side``, swept to convergence
    there, and put back.
    """
    u = 0
    for l in range(n):
        s00 = buf[(_C3 + 0) * CHUNK + l]
        s11 = buf[(_C3 + 1) * CHUNK + l]
        s22 = buf[(_C3 + 2) * CHUNK + l]
        s01 = buf[(_C3 + 3) * CHUNK + l]
        s02 = buf[(_C3 + 4) * CHUNK + l]
        s12 = buf[(_C3 + 5) * CHUNK + l]
        off = s01 * s01 + s02 * s02 + s12 * s12
        if not off <= JACOBI_TOL * (s00 * s00 + s11 * s11 + s22 * s22):
            idx[u] = l
            u += 1
    for k in range(15):
        row = (_C3 + k if k < 6 else _V3 + k - 6) * CHUNK
        for j in range(u):
            side[row + j] = buf[row + idx[j]]
    for _ in range(MAX_SWEEPS):
        if _jacobi_unconverged3(side, u) == 0:
            break
        _jacobi_sweep3(side, u)
    for k in range(15):
        row = (_C3 + k if k < 6 else _V3 + k - 6) * CHUNK
        for j in range(u):
            buf[row + idx[j]] = side[row + j]


@njit(**_opts)
def _svd_finish3(buf, n):
    """Sort and orthonormalize: U, S, V (rows _U3, _S3, _V3); flag the lanes that Jacobi left
    unconverged or whose F is rank deficient, for svd3."""
    for l in range(n):
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = _mat3(buf, 0, l)
        s00 = buf[(_C3 + 0) * CHUNK + l]
        s11 = buf[(_C3 + 1) * CHUNK + l]
        s22 = buf[(_C3 + 2) * CHUNK + l]
        s01 = buf[(_C3 + 3) * CHUNK + l]
        s02 = buf[(_C3 + 4) * CHUNK + l]
        s12 = buf[(_C3 + 5) * CHUNK + l]
        v00, v01, v02, v10, v11, v12, v20, v21, v22 = _mat3(buf, _V3, l)
        off = s01 * s01 + s02 * s02 + s12 * s12
        converged = off <= JACOBI_TOL * (s00 * s00 + s11 * s11 + s22 * s22)
        (u00, u01, u02, u10, u11, u12, u20, u21, u22, q0, q1, q2, v00, v01, v02, v10, v11, v12, v20, v21, v22, ok) = (
            _svd3_finish(
                f00, f01, f02, f10, f11, f12, f20, f21, f22, s00, s11, s22, v00, v01, v02, v10, v11, v12, v20, v21, v22
            )
        )
        buf[_FLAG3 * CHUNK + l] = 0.0 if (converged and ok) else 1.0
        buf[(_U3 + 0) * CHUNK + l] = u00
        buf[(_U3 + 1) * CHUNK + l] = u01
        buf[(_U3 + 2) * CHUNK + l] = u02
        buf[(_U3 + 3) * CHUNK + l] = u10
        buf[(_U3 + 4) * CHUNK + l] = u11
        buf[(_U3 + 5) * CHUNK + l] = u12
        buf[(_U3 + 6) * CHUNK + l] = u20
        buf[(_U3 + 7) * CHUNK + l] = u21
        buf[(_U3 + 8) * CHUNK + l] = u22
        buf[(_S3 + 0) * CHUNK + l] = q0
        buf[(_S3 + 1) * CHUNK + l] = q1
        buf[(_S3 + 2) * CHUNK + l] = q2
        buf[(_V3 + 0) * CHUNK + l] = v00
        buf[(_V3 + 1) * CHUNK + l] = v01
        buf[(_V3 + 2) * CHUNK + l] = v02
        buf[(_V3 + 3) * CHUNK + l] = v10
        buf[(_V3 + 4) * CHUNK + l] = v11
        buf[(_V3 + 5) * CHUNK + l] = v12
        buf[(_V3 + 6) * CHUNK + l] = v20
        buf[(_V3 + 7) * CHUNK + l] = v21
        buf[(_V3 + 8) * CHUNK + l] = v22


@njit(**_opts)
def _svd_fallback3(buf, n):
    """Redo with the iterative svd3 the lanes that _svd_finish3 flagged (rare: near-degenerate
    clusters that need more sweeps, rank-deficient or non-finite F)."""
    flagged = False
    for l in range(n):
        flagged = flagged or buf[_FLAG3 * CHUNK + l] != 0.0
    if not flagged:  # nearly every chunk: no scratch to allocate
        return
    F = np.empty((3, 3))
    U = np.empty((3, 3))
    S = np.empty(3)
    V = np.empty((3, 3))
    C = np.empty((3, 3))
    for l in range(n):
        if buf[_FLAG3 * CHUNK + l] != 0.0:
            for k in range(9):
                F[k // 3, k % 3] = buf[k * CHUNK + l]
            svd3(F, U, S, V, C)
            for k in range(9):
                buf[(_U3 + k) * CHUNK + l] = U[k // 3, k % 3]
                buf[(_V3 + k) * CHUNK + l] = V[k // 3, k % 3]
            for k in range(3):
                buf[(_S3 + k) * CHUNK + l] = S[k]


@njit(**_inline)
def _psi3(s0, s1, s2, fam, mu, mub, epsc, w, lamg, alpha, kappab, jc):
    """What stress and wave modulus share: the cofactors σjσk, J, and f, f', f'' of each stretch,
    g, g', g'' of J."""
    c0 = s1 * s2
    c1 = s0 * s2
    c2 = s0 * s1
    J = s0 * c0
    fa, fa1, fa2 = _f012(s0, fam, mu, mub, epsc, w)
    fb, fb1, fb2 = _f012(s1, fam, mu, mub, epsc, w)
    fc, fc1, fc2 = _f012(s2, fam, mu, mub, epsc, w)
    g, g1, g2 = _g012(J, lamg, alpha, kappab, jc, w)
    return c0, c1, c2, fa, fa1, fa2, fb, fb1, fb2, fc, fc1, fc2, g, g1, g2


@njit(**_inline)
def _stress3(buf, l, c0, c1, c2, fa, fa1, fb, fb1, fc, fc1, g, g1):
    """Lane l: P = U diag(ψ') Vᵀ (rows _P3) and ψ (row _E3), written out (an inner loop would stop
    the lane loop vectorizing)."""
    p0 = fa1 + g1 * c0
    p1 = fb1 + g1 * c1
    p2 = fc1 + g1 * c2
    buf[_E3 * CHUNK + l] = fa + fb + fc + g
    v00, v01, v02, v10, v11, v12, v20, v21, v22 = _mat3(buf, _V3, l)
    a0 = buf[(_U3 + 0) * CHUNK + l] * p0
    a1 = buf[(_U3 + 1) * CHUNK + l] * p1
    a2 = buf[(_U3 + 2) * CHUNK + l] * p2
    buf[(_P3 + 0) * CHUNK + l] = a0 * v00 + a1 * v01 + a2 * v02
    buf[(_P3 + 1) * CHUNK + l] = a0 * v10 + a1 * v11 + a2 * v12
    buf[(_P3 + 2) * CHUNK + l] = a0 * v20 + a1 * v21 + a2 * v22
    a0 = buf[(_U3 + 3) * CHUNK + l] * p0
    a1 = buf[(_U3 + 4) * CHUNK + l] * p1
    a2 = buf[(_U3 + 5) * CHUNK + l] * p2
    buf[(_P3 + 3) * CHUNK + l] = a0 * v00 + a1 * v01 + a2 * v02
    buf[(_P3 + 4) * CHUNK + l] = a0 * v10 + a1 * v11 + a2 * v12
    buf[(_P3 + 5) * CHUNK + l] = a0 * v20 + a1 * v21 + a2 * v22
    a0 = buf[(_U3 + 6) * CHUNK + l] * p0
    a1 = buf[(_U3 + 7) * CHUNK + l] * p1
    a2 = buf[(_U3 + 8) * CHUNK + l] * p2
    buf[(_P3 + 6) * CHUNK + l] = a0 * v00 + a1 * v01 + a2 * v02
    buf[(_P3 + 7) * CHUNK + l] = a0 * v10 + a1 * v11 + a2 * v12
    buf[(_P3 + 8) * CHUNK + l] = a0 * v20 + a1 * v21 + a2 * v22


@njit(**_inline)
def _wave3(s0, s1, s2, c0, c1, c2, fa2, fb2, fc2, g1, g2, fam, mu, mub, epsc, w):
    """The current P-wave modulus (skinsim.materials.Material.wave_modulus) of one lane."""
    m = max(g2 * c0 * c0 + fa2, max(g2 * c1 * c1 + fb2, g2 * c2 * c2 + fc2))
    ps, pr = _pair(s0, s1, s2, fam, mu, mub, epsc, w, g1)
    m = max(m, 0.5 * (max(ps, 0.0) + max(pr, 0.0)))
    ps, pr = _pair(s0, s2, s1, fam, mu, mub, epsc, w, g1)
    m = max(m, 0.5 * (max(ps, 0.0) + max(pr, 0.0)))
    ps, pr = _pair(s1, s2, s0, fam, mu, mub, epsc, w, g1)
    m = max(m, 0.5 * (max(ps, 0.0) + max(pr, 0.0)))
    return max(m, 0.0)


@njit(**_opts)
def _stress_lanes3(buf, p, n):
    """ψ → P (rows _P3) and the energy density (row _E3) of each lane."""
    fam, mu, mub, kappab, epsc, jc, w, lamg, alpha = _params(p)
    for l in range(n):
        s0 = buf[(_S3 + 0) * CHUNK + l]
        s1 = buf[(_S3 + 1) * CHUNK + l]
        s2 = buf[(_S3 + 2) * CHUNK + l]
        c0, c1, c2, fa, fa1, fa2, fb, fb1, fb2, fc, fc1, fc2, g, g1, g2 = _psi3(
            s0, s1, s2, fam, mu, mub, epsc, w, lamg, alpha, kappab, jc
        )
        _stress3(buf, l, c0, c1, c2, fa, fa1, fb, fb1, fc, fc1, g, g1)


@njit(**_opts)
def _wave_lanes3(buf, p, n):
    """Current P-wave modulus (skinsim.materials.Material.wave_modulus), row _WM3."""
    fam, mu, mub, kappab, epsc, jc, w, lamg, alpha = _params(p)
    for l in range(n):
        s0 = buf[(_S3 + 0) * CHUNK + l]
        s1 = buf[(_S3 + 1) * CHUNK + l]
        s2 = buf[(_S3 + 2) * CHUNK + l]
        c0, c1, c2, fa, fa1, fa2, fb, fb1, fb2, fc, fc1, fc2, g, g1, g2 = _psi3(
            s0, s1, s2, fam, mu, mub, epsc, w, lamg, alpha, kappab, jc
        )
        buf[_WM3 * CHUNK + l] = _wave3(s0, s1, s2, c0, c1, c2, fa2, fb2, fc2, g1, g2, fam, mu, mub, epsc, w)


@njit(**_opts)
def _stress_wave_lanes3(buf, p, n):
    """:func:`_stress_lanes3` and :func:`_wave_lanes3` in one loop (the one pass wants both): the
    material's f and g once per lane."""
    fam, mu, mub, kappab, epsc, jc, w, lamg, alpha = _params(p)
    for l in range(n):
        s0 = buf[(_S3 + 0) * CHUNK + l]
        s1 = buf[(_S3 + 1) * CHUNK + l]
        s2 = buf[(_S3 + 2) * CHUNK + l]
        c0, c1, c2, fa, fa1, fa2, fb, fb1, fb2, fc, fc1, fc2, g, g1, g2 = _psi3(
            s0, s1, s2, fam, mu, mub, epsc, w, lamg, alpha, kappab, jc
        )
        _stress3(buf, l, c0, c1, c2, fa, fa1, fb, fb1, fc, fc1, g, g1)
        buf[_WM3 * CHUNK + l] = _wave3(s0, s1, s2, c0, c1, c2, fa2, fb2, fc2, g1, g2, fam, mu, mub, epsc, w)


# --------------------------------------------------------------------------------------------
# the soft phase of the fixed co-rotated family without the SVD (the force pass with step bounds)
# --------------------------------------------------------------------------------------------
#: Newton iterations of the polar factor; from F near a rotation (|σ − 1| ≤ εc ≤ 0.5) the fourth
#: leaves it at round-off (each squares the error), and the last step's size certifies it.
POLAR_ITERATIONS = 4
#: The last Newton step may move X by at most this (max entry): the next would be below round-off.
POLAR_CONVERGED = 1e-8
#: Absolute slack on the bounds of the stretches (their exact values differ from the eigenvalues
#: of the computed XᵀF by the polar factor's round-off, ~1e-14).
SOFT_SLACK = 1e-10


@njit(**_opts)
def _run_end(mat, elems, lo, l0, n):
    """The end of the run of lanes from ``l0`` whose elements share lane ``l0``'s material (a stage
    runs a material's lanes with its parameters loop-invariant, so that the lane loop vectorizes)."""
    m = mat[elems[lo + l0]]
    l1 = l0 + 1
    while l1 < n and mat[elems[lo + l1]] == m:
        l1 += 1
    return l1


@njit(**_entry)
def surely_stiff3(buf, p, n):
    """Whether a lane among ``n`` (one material, parameter row ``p``) is certainly not in the soft
    phase of the fixed co-rotated family, from F alone (rows _F3): then :func:`_soft_lanes3` would
    fail the chunk, and the polar rotation is not worth computing. Certain because the largest
    principal stretch is at least, and the smallest at most, the square root of any diagonal entry of
    ``FᵀF`` and ``FFᵀ`` (Rayleigh quotients of their eigenvalues ``σ²``); ``J`` is the certificate's
    own (the same formula, the same bits). The chunk's results are the same either way: the SVD path
    runs in both."""
    if p[FAMILY] != 0.0:
        return True
    epsc, jc = p[EPSC], p[JC]
    top = (1.0 + epsc) * (1.0 + epsc) * (1.0 + 1e-12)
    bottom = (1.0 - epsc) * (1.0 - epsc) * (1.0 - 1e-12) if epsc < 1.0 else -1.0
    surely = 0
    for l in range(n):
        f00, f01, f02 = buf[0 * CHUNK + l], buf[1 * CHUNK + l], buf[2 * CHUNK + l]
        f10, f11, f12 = buf[3 * CHUNK + l], buf[4 * CHUNK + l], buf[5 * CHUNK + l]
        f20, f21, f22 = buf[6 * CHUNK + l], buf[7 * CHUNK + l], buf[8 * CHUNK + l]
        c0 = f00 * f00 + f10 * f10 + f20 * f20  # column norms²: diag FᵀF
        c1 = f01 * f01 + f11 * f11 + f21 * f21
        c2 = f02 * f02 + f12 * f12 + f22 * f22
        r0 = f00 * f00 + f01 * f01 + f02 * f02  # row norms²: diag FFᵀ
        r1 = f10 * f10 + f11 * f11 + f12 * f12
        r2 = f20 * f20 + f21 * f21 + f22 * f22
        hi = max(max(max(c0, c1), max(c2, r0)), max(r1, r2))
        lo = min(min(min(c0, c1), min(c2, r0)), min(r1, r2))
        J = _rest_cofactors3(f00, f01, f02, f10, f11, f12, f20, f21, f22)[9]
        out = hi > top or lo < bottom or not abs(J - 1.0) <= jc - SOFT_SLACK
        surely += 1 if out else 0
    return surely > 0


@njit(**_opts)
def _polar_lanes3(buf, n):
    """The polar rotation R of F (rows _F3) into rows _U3 by Newton's iteration
    ``X ← (X + X⁻ᵀ) / 2`` from ``X = F`` (Higham), one lane loop per iteration; the largest entry
    of the last step into row _E3 (free until the energy is written), which certifies it."""
    for k in range(9):
        for l in range(n):
            buf[(_U3 + k) * CHUNK + l] = buf[k * CHUNK + l]
    for it in range(POLAR_ITERATIONS):
        last = it == POLAR_ITERATIONS - 1
        for l in range(n):
            a = buf[(_U3 + 0) * CHUNK + l]
            b = buf[(_U3 + 1) * CHUNK + l]
            c = buf[(_U3 + 2) * CHUNK + l]
            p = buf[(_U3 + 3) * CHUNK + l]
            q = buf[(_U3 + 4) * CHUNK + l]
            r = buf[(_U3 + 5) * CHUNK + l]
            u = buf[(_U3 + 6) * CHUNK + l]
            v = buf[(_U3 + 7) * CHUNK + l]
            w = buf[(_U3 + 8) * CHUNK + l]
            C00, C01, C02, C10, C11, C12, C20, C21, C22, det = _rest_cofactors3(a, b, c, p, q, r, u, v, w)
            h = 0.5 / det
            n00 = 0.5 * a + h * C00
            n01 = 0.5 * b + h * C01
            n02 = 0.5 * c + h * C02
            n10 = 0.5 * p + h * C10
            n11 = 0.5 * q + h * C11
            n12 = 0.5 * r + h * C12
            n20 = 0.5 * u + h * C20
            n21 = 0.5 * v + h * C21
            n22 = 0.5 * w + h * C22
            if last:
                step = max(abs(n00 - a), abs(n01 - b), abs(n02 - c), abs(n10 - p), abs(n11 - q))
                step = max(step, abs(n12 - r), abs(n20 - u), abs(n21 - v), abs(n22 - w))
                buf[_E3 * CHUNK + l] = step if step == step else np.inf
            buf[(_U3 + 0) * CHUNK + l] = n00
            buf[(_U3 + 1) * CHUNK + l] = n01
            buf[(_U3 + 2) * CHUNK + l] = n02
            buf[(_U3 + 3) * CHUNK + l] = n10
            buf[(_U3 + 4) * CHUNK + l] = n11
            buf[(_U3 + 5) * CHUNK + l] = n12
            buf[(_U3 + 6) * CHUNK + l] = n20
            buf[(_U3 + 7) * CHUNK + l] = n21
            buf[(_U3 + 8) * CHUNK + l] = n22


@njit(**_opts)
def _soft_lanes3(buf, p, n):
    """The lanes whose element is certainly in the soft phase of the fixed co-rotated family, without
    their SVD; returns how many lanes are not (the caller then runs the SVD path for the chunk).

    With the polar factor R (rows _U3, :func:`_polar_lanes3`) converged, the eigenvalues of the
    stretch ``S = RᵀF`` are the principal stretches σ, so Gershgorin's discs of S bound them:
    ``σ ∈ [σ_lo, σ_up]``. Where ``[σ_lo, σ_up] ⊂ [1 − εc, 1 + εc]`` and ``|J − 1| ≤ jc`` every hinge
    of the biphasic energy is zero, and the SVD path's ``P = U diag(f'(σ) + g' J/σ) Vᵀ`` is
    ``P = 2μ (F − R) + g'(J) cof F`` (``U Σ Vᵀ = F``, ``U Vᵀ = R``, ``U diag(J/σ) Vᵀ = cof F``),
    ``ψ = μ |F − R|² + g(J)``: written to rows _P3 and _E3. Row _WM3 gets an upper bound of the
    wave modulus (:func:`_wave3`'s terms bounded over the σ interval), which the step bounds use
    only to prove an element is not the one that sets the CFL step (:func:`_cfl_critical3`).
    """
    fam, mu, mub, kappab, epsc, jc, w, lamg, alpha = _params(p)
    bad = 0
    for l in range(n):
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = _mat3(buf, 0, l)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = _mat3(buf, _U3, l)
        step = buf[_E3 * CHUNK + l]
        # S = Rᵀ F, symmetrized (its asymmetry is the polar factor's round-off)
        s00 = r00 * f00 + r10 * f10 + r20 * f20
        s11 = r01 * f01 + r11 * f11 + r21 * f21
        s22 = r02 * f02 + r12 * f12 + r22 * f22
        s01 = 0.5 * ((r00 * f01 + r10 * f11 + r20 * f21) + (r01 * f00 + r11 * f10 + r21 * f20))
        s02 = 0.5 * ((r00 * f02 + r10 * f12 + r20 * f22) + (r02 * f00 + r12 * f10 + r22 * f20))
        s12 = 0.5 * ((r01 * f02 + r11 * f12 + r21 * f22) + (r02 * f01 + r12 * f11 + r22 * f21))
        a01, a02, a12 = abs(s01), abs(s02), abs(s12)
        lo = min(s00 - a01 - a02, min(s11 - a01 - a12, s22 - a02 - a12)) - SOFT_SLACK
        hi = max(s00 + a01 + a02, max(s11 + a01 + a12, s22 + a02 + a12)) + SOFT_SLACK
        C00, C01, C02, C10, C11, C12, C20, C21, C22, J = _rest_cofactors3(f00, f01, f02, f10, f11, f12, f20, f21, f22)
        ok = fam == 0.0 and step <= POLAR_CONVERGED and lo > 0.0
        ok = ok and lo >= 1.0 - epsc and hi <= 1.0 + epsc and abs(J - 1.0) <= jc - SOFT_SLACK
        bad += 0 if ok else 1
        g = 0.5 * lamg * ((J - alpha) * (J - alpha) - (1.0 - alpha) * (1.0 - alpha))
        g1 = lamg * (J - alpha)
        m2 = 2.0 * mu
        d00 = f00 - r00
        d01 = f01 - r01
        d02 = f02 - r02
        d10 = f10 - r10
        d11 = f11 - r11
        d12 = f12 - r12
        d20 = f20 - r20
        d21 = f21 - r21
        d22 = f22 - r22
        buf[(_P3 + 0) * CHUNK + l] = m2 * d00 + g1 * C00
        buf[(_P3 + 1) * CHUNK + l] = m2 * d01 + g1 * C01
        buf[(_P3 + 2) * CHUNK + l] = m2 * d02 + g1 * C02
        buf[(_P3 + 3) * CHUNK + l] = m2 * d10 + g1 * C10
        buf[(_P3 + 4) * CHUNK + l] = m2 * d11 + g1 * C11
        buf[(_P3 + 5) * CHUNK + l] = m2 * d12 + g1 * C12
        buf[(_P3 + 6) * CHUNK + l] = m2 * d20 + g1 * C20
        buf[(_P3 + 7) * CHUNK + l] = m2 * d21 + g1 * C21
        buf[(_P3 + 8) * CHUNK + l] = m2 * d22 + g1 * C22
        dd = d00 * d00 + d01 * d01 + d02 * d02 + d10 * d10 + d11 * d11 + d12 * d12
        buf[_E3 * CHUNK + l] = mu * (dd + d20 * d20 + d21 * d21 + d22 * d22) + g
        # the wave modulus' terms (_wave3, every hinge zero) at their largest over σ ∈ [lo, hi]:
        # g'' c² + f'' with c = J/σ, and the pairs 2μ − g' σk, 2μ − 4μ/(σi + σj) + g' σk
        jl, jh = abs(J) / lo, abs(J) / hi
        first = m2 + max(lamg * jl * jl, lamg * jh * jh)
        gs = abs(g1) * hi
        pair = 0.5 * (max(m2 + gs, 0.0) + max(m2 - m2 / hi + gs, 0.0))
        buf[_WM3 * CHUNK + l] = max(first, pair) * (1.0 + 1e-12)
    return bad


@njit(**_opts)
def _cfl_critical3(buf, elems, lo, n, perm, density, size, cfl, bounds):
    """Whether a lane of a soft chunk may set the CFL step: its CFL step at the upper bound of its
    wave modulus (row _WM3, a lower bound of the step) is not above the smallest exact step so far
    (``bounds``). Where none may, the chunk's own steps are provably larger and are not needed."""
    best = bounds[_B_CFL]
    best2 = best * best
    critical = False
    for l in range(n):  # cfl h / sqrt(M / ρ) <= best, squared and without a division
        me = perm[elems[lo + l]]
        step = cfl * size[me]
        critical = critical or step * step * density[me] * (1.0 - 1e-11) <= best2 * buf[_WM3 * CHUNK + l]
    return critical


@njit(**_opts)
def _load2(buf, x, v, want_rate, t, G, V0, elems, lo, n, rest_inline):
    """Per lane: nodal positions (rows _X2), with ``want_rate`` their velocities (rows _VEL2, each
    node's index read once for both), rest gradients (_G2) and V0 (_VOL2) unless ``rest_inline``
    (the caller computes them, ``_rest_inline2``)."""
    for l in range(n):
        e = elems[lo + l]
        for a in range(3):
            node = t[a, e]
            for i in range(3):
                buf[(_X2 + 3 * a + i) * CHUNK + l] = x[node, i]
            if want_rate:
                for i in range(3):
                    buf[(_VEL2 + 3 * a + i) * CHUNK + l] = v[node, i]
            if not rest_inline:
                for J in range(2):
                    buf[(_G2 + 3 * J + a) * CHUNK + l] = G[J, a, e]
        if not rest_inline:
            buf[_VOL2 * CHUNK + l] = V0[e]


@njit(**_inline)
def _rest_gradient2(a, b, p, q, inv, dphi, m):
    """The rest gradient ``G_m = Dm⁻ᵀ ∇̂φ_m`` of node ``m`` of a triangle, ``Dm = [[a, b], [p, q]]``,
    ``inv = 1 / det Dm``: ``Dm⁻ᵀ = [[q, -p], [-b, a]] / det`` (the rest pass's and the inline rest's
    one formula)."""
    g0 = (q * dphi[0, m] - p * dphi[1, m]) * inv
    g1 = (-b * dphi[0, m] + a * dphi[1, m]) * inv
    return g0, g1


@njit(**_opts)
def _rest_inline2(buf, rest, dphi, lo, n, elems, perm, gather):
    """The membrane's ``_rest_inline3``: rows _G2 and _VOL2 of lanes ``lo:lo + n`` from ``rest``
    (2, 2, E, internal order; with ``gather`` mesh order), as the rest pass computes them."""
    for l in range(n):
        o = perm[elems[lo + l]] if gather else lo + l
        a, b = rest[0, 0, o], rest[0, 1, o]
        p, q = rest[1, 0, o], rest[1, 1, o]
        det = a * q - b * p
        inv = 1.0 / det
        buf[_VOL2 * CHUNK + l] = abs(det) / 2.0
        for m in range(3):
            g0, g1 = _rest_gradient2(a, b, p, q, inv, dphi, m)
            buf[(_G2 + m) * CHUNK + l] = g0
            buf[(_G2 + 3 + m) * CHUNK + l] = g1


@njit(**_opts)
def _F_lanes2(buf, n):
    for l in range(n):
        x00 = buf[(_X2 + 0) * CHUNK + l]
        x01 = buf[(_X2 + 1) * CHUNK + l]
        x02 = buf[(_X2 + 2) * CHUNK + l]
        x10 = buf[(_X2 + 3) * CHUNK + l]
        x11 = buf[(_X2 + 4) * CHUNK + l]
        x12 = buf[(_X2 + 5) * CHUNK + l]
        x20 = buf[(_X2 + 6) * CHUNK + l]
        x21 = buf[(_X2 + 7) * CHUNK + l]
        x22 = buf[(_X2 + 8) * CHUNK + l]
        g00 = buf[(_G2 + 0) * CHUNK + l]
        g01 = buf[(_G2 + 1) * CHUNK + l]
        g02 = buf[(_G2 + 2) * CHUNK + l]
        g10 = buf[(_G2 + 3) * CHUNK + l]
        g11 = buf[(_G2 + 4) * CHUNK + l]
        g12 = buf[(_G2 + 5) * CHUNK + l]
        buf[(_F2 + 0) * CHUNK + l] = x00 * g00 + x10 * g01 + x20 * g02
        buf[(_F2 + 1) * CHUNK + l] = x00 * g10 + x10 * g11 + x20 * g12
        buf[(_F2 + 2) * CHUNK + l] = x01 * g00 + x11 * g01 + x21 * g02
        buf[(_F2 + 3) * CHUNK + l] = x01 * g10 + x11 * g11 + x21 * g12
        buf[(_F2 + 4) * CHUNK + l] = x02 * g00 + x12 * g01 + x22 * g02
        buf[(_F2 + 5) * CHUNK + l] = x02 * g10 + x12 * g11 + x22 * g12


@njit(**_opts)
def _fe_lanes2(buf, n):
    for l in range(n):
        v = -buf[_VOL2 * CHUNK + l]
        p00 = buf[(_P2 + 0) * CHUNK + l]
        p01 = buf[(_P2 + 1) * CHUNK + l]
        p10 = buf[(_P2 + 2) * CHUNK + l]
        p11 = buf[(_P2 + 3) * CHUNK + l]
        p20 = buf[(_P2 + 4) * CHUNK + l]
        p21 = buf[(_P2 + 5) * CHUNK + l]
        g00 = buf[(_G2 + 0) * CHUNK + l]
        g01 = buf[(_G2 + 1) * CHUNK + l]
        g02 = buf[(_G2 + 2) * CHUNK + l]
        g10 = buf[(_G2 + 3) * CHUNK + l]
        g11 = buf[(_G2 + 4) * CHUNK + l]
        g12 = buf[(_G2 + 5) * CHUNK + l]
        buf[(_X2 + 0) * CHUNK + l] = v * (p00 * g00 + p01 * g10)
        buf[(_X2 + 1) * CHUNK + l] = v * (p10 * g00 + p11 * g10)
        buf[(_X2 + 2) * CHUNK + l] = v * (p20 * g00 + p21 * g10)
        buf[(_X2 + 3) * CHUNK + l] = v * (p00 * g01 + p01 * g11)
        buf[(_X2 + 4) * CHUNK + l] = v * (p10 * g01 + p11 * g11)
        buf[(_X2 + 5) * CHUNK + l] = v * (p20 * g01 + p21 * g11)
        buf[(_X2 + 6) * CHUNK + l] = v * (p00 * g02 + p01 * g12)
        buf[(_X2 + 7) * CHUNK + l] = v * (p10 * g02 + p11 * g12)
        buf[(_X2 + 8) * CHUNK + l] = v * (p20 * g02 + p21 * g12)


@njit(**_opts)
def _scatter2(buf, f, t, elems, lo, n):
    for l in range(n):
        e = elems[lo + l]
        for a in range(3):
            node = t[a, e]
            for i in range(3):
                f[node, i] += buf[(_X2 + 3 * a + i) * CHUNK + l]


@njit(**_opts)
def _svd_lanes2(buf, n):
    for l in range(n):
        (u00, u01, u02, u10, u11, u12, u20, u21, u22, s0, s1, v00, v01, v10, v11) = _svd32(
            buf[0 * CHUNK + l],
            buf[1 * CHUNK + l],
            buf[2 * CHUNK + l],
            buf[3 * CHUNK + l],
            buf[4 * CHUNK + l],
            buf[5 * CHUNK + l],
        )
        buf[(_U2 + 0) * CHUNK + l] = u00
        buf[(_U2 + 1) * CHUNK + l] = u01
        buf[(_U2 + 2) * CHUNK + l] = u02
        buf[(_U2 + 3) * CHUNK + l] = u10
        buf[(_U2 + 4) * CHUNK + l] = u11
        buf[(_U2 + 5) * CHUNK + l] = u12
        buf[(_U2 + 6) * CHUNK + l] = u20
        buf[(_U2 + 7) * CHUNK + l] = u21
        buf[(_U2 + 8) * CHUNK + l] = u22
        buf[(_S2 + 0) * CHUNK + l] = s0
        buf[(_S2 + 1) * CHUNK + l] = s1
        buf[(_V2 + 0) * CHUNK + l] = v00
        buf[(_V2 + 1) * CHUNK + l] = v01
        buf[(_V2 + 2) * CHUNK + l] = v10
        buf[(_V2 + 3) * CHUNK + l] = v11


@njit(**_inline)
def _psi2(s0, s1, fam, mu, mub, epsc, w, lamg, alpha, kappab, jc):
    """What a membrane's stress and wave modulus share: J, f, f', f'' of each stretch, g, g', g''."""
    J = s0 * s1
    fa, fa1, fa2 = _f012(s0, fam, mu, mub, epsc, w)
    fb, fb1, fb2 = _f012(s1, fam, mu, mub, epsc, w)
    g, g1, g2 = _g012(J, lamg, alpha, kappab, jc, w)
    return fa, fa1, fa2, fb, fb1, fb2, g, g1, g2


@njit(**_inline)
def _stress2(buf, l, s0, s1, fa, fa1, fb, fb1, g, g1):
    """Lane l: P = U diag(ψ') Vᵀ (rows _P2, 3×2) and ψ (row _E2)."""
    p0 = fa1 + g1 * s1
    p1 = fb1 + g1 * s0
    buf[_E2 * CHUNK + l] = fa + fb + g
    v00 = buf[(_V2 + 0) * CHUNK + l]
    v01 = buf[(_V2 + 1) * CHUNK + l]
    v10 = buf[(_V2 + 2) * CHUNK + l]
    v11 = buf[(_V2 + 3) * CHUNK + l]
    a0 = buf[(_U2 + 0) * CHUNK + l] * p0
    a1 = buf[(_U2 + 1) * CHUNK + l] * p1
    buf[(_P2 + 0) * CHUNK + l] = a0 * v00 + a1 * v01
    buf[(_P2 + 1) * CHUNK + l] = a0 * v10 + a1 * v11
    a0 = buf[(_U2 + 3) * CHUNK + l] * p0
    a1 = buf[(_U2 + 4) * CHUNK + l] * p1
    buf[(_P2 + 2) * CHUNK + l] = a0 * v00 + a1 * v01
    buf[(_P2 + 3) * CHUNK + l] = a0 * v10 + a1 * v11
    a0 = buf[(_U2 + 6) * CHUNK + l] * p0
    a1 = buf[(_U2 + 7) * CHUNK + l] * p1
    buf[(_P2 + 4) * CHUNK + l] = a0 * v00 + a1 * v01
    buf[(_P2 + 5) * CHUNK + l] = a0 * v10 + a1 * v11


@njit(**_inline)
def _wave2(s0, s1, fa1, fa2, fb1, fb2, g1, g2, fam, mu, mub, epsc, w):
    """The current P-wave modulus of one membrane lane."""
    m = max(g2 * s1 * s1 + fa2, g2 * s0 * s0 + fb2)
    ps, pr = _pair(s0, s1, 1.0, fam, mu, mub, epsc, w, g1)
    m = max(m, 0.5 * (max(ps, 0.0) + max(pr, 0.0)))
    m = max(m, max((fa1 + g1 * s1) / _safe(s0), (fb1 + g1 * s0) / _safe(s1)))
    return max(m, 0.0)


@njit(**_opts)
def _stress_lanes2(buf, p, n):
    fam, mu, mub, kappab, epsc, jc, w, lamg, alpha = _params(p)
    for l in range(n):
        s0 = buf[(_S2 + 0) * CHUNK + l]
        s1 = buf[(_S2 + 1) * CHUNK + l]
        fa, fa1, fa2, fb, fb1, fb2, g, g1, g2 = _psi2(s0, s1, fam, mu, mub, epsc, w, lamg, alpha, kappab, jc)
        _stress2(buf, l, s0, s1, fa, fa1, fb, fb1, g, g1)


@njit(**_opts)
def _wave_lanes2(buf, p, n):
    fam, mu, mub, kappab, epsc, jc, w, lamg, alpha = _params(p)
    for l in range(n):
        s0 = buf[(_S2 + 0) * CHUNK + l]
        s1 = buf[(_S2 + 1) * CHUNK + l]
        fa, fa1, fa2, fb, fb1, fb2, g, g1, g2 = _psi2(s0, s1, fam, mu, mub, epsc, w, lamg, alpha, kappab, jc)
        buf[_WM2 * CHUNK + l] = _wave2(s0, s1, fa1, fa2, fb1, fb2, g1, g2, fam, mu, mub, epsc, w)


@njit(**_opts)
def _stress_wave_lanes2(buf, p, n):
    """:func:`_stress_lanes2` and :func:`_wave_lanes2` in one loop: f and g once per lane."""
    fam, mu, mub, kappab, epsc, jc, w, lamg, alpha = _params(p)
    for l in range(n):
        s0 = buf[(_S2 + 0) * CHUNK + l]
        s1 = buf[(_S2 + 1) * CHUNK + l]
        fa, fa1, fa2, fb, fb1, fb2, g, g1, g2 = _psi2(s0, s1, fam, mu, mub, epsc, w, lamg, alpha, kappab, jc)
        _stress2(buf, l, s0, s1, fa, fa1, fb, fb1, g, g1)
        buf[_WM2 * CHUNK + l] = _wave2(s0, s1, fa1, fa2, fb1, fb2, g1, g2, fam, mu, mub, epsc, w)


@njit(**_opts)
def _rate_lanes2(buf, n):
    """The Green-strain-rate norm ``|sym(Fᵀ Ḟ)|`` per membrane lane (row _R2), ``Ḟ = Σ_a v_a ⊗ G_a``.

    Reads F (rows _F2), the rest gradients and the nodal velocities (rows _VEL2, gathered by
    :func:`_load2`). The sums run in the order of :func:`skinsim.assembly.numpy_backend.strain_rate`
    on :func:`deformation_gradient_pass`'s F and Ḟ (sequential), written out so that the lane loop
    vectorizes, so the result is the same to the bit (the tets': :func:`_rate_lanes3`).
    """
    for l in range(n):
        v00 = buf[(_VEL2 + 0) * CHUNK + l]
        v01 = buf[(_VEL2 + 1) * CHUNK + l]
        v02 = buf[(_VEL2 + 2) * CHUNK + l]
        v10 = buf[(_VEL2 + 3) * CHUNK + l]
        v11 = buf[(_VEL2 + 4) * CHUNK + l]
        v12 = buf[(_VEL2 + 5) * CHUNK + l]
        v20 = buf[(_VEL2 + 6) * CHUNK + l]
        v21 = buf[(_VEL2 + 7) * CHUNK + l]
        v22 = buf[(_VEL2 + 8) * CHUNK + l]
        g00 = buf[(_G2 + 0) * CHUNK + l]
        g01 = buf[(_G2 + 1) * CHUNK + l]
        g02 = buf[(_G2 + 2) * CHUNK + l]
        g10 = buf[(_G2 + 3) * CHUNK + l]
        g11 = buf[(_G2 + 4) * CHUNK + l]
        g12 = buf[(_G2 + 5) * CHUNK + l]
        f00 = buf[0 * CHUNK + l]
        f01 = buf[1 * CHUNK + l]
        f10 = buf[2 * CHUNK + l]
        f11 = buf[3 * CHUNK + l]
        f20 = buf[4 * CHUNK + l]
        f21 = buf[5 * CHUNK + l]
        # Ḟ[i, J] = Σ_a v[a, i] G[J, a]
        d00 = v00 * g00 + v10 * g01 + v20 * g02
        d01 = v00 * g10 + v10 * g11 + v20 * g12
        d10 = v01 * g00 + v11 * g01 + v21 * g02
        d11 = v01 * g10 + v11 * g11 + v21 * g12
        d20 = v02 * g00 + v12 * g01 + v22 * g02
        d21 = v02 * g10 + v12 * g11 + v22 * g12
        # E[I, J] = Σ_k F[k, I] Ḟ[k, J]
        e00 = f00 * d00 + f10 * d10 + f20 * d20
        e01 = f00 * d01 + f10 * d11 + f20 * d21
        e10 = f01 * d00 + f11 * d10 + f21 * d20
        e11 = f01 * d01 + f11 * d11 + f21 * d21
        s00 = 0.5 * (e00 + e00)
        s01 = 0.5 * (e01 + e10)
        s10 = 0.5 * (e10 + e01)
        s11 = 0.5 * (e11 + e11)
        total = s00 * s00 + s01 * s01 + s10 * s10 + s11 * s11  # left to right, as the loop
        buf[_R2 * CHUNK + l] = math.sqrt(total)


@njit(**_opts)
def _rate_lanes3(buf, n):
    """The tets' rate lanes of :func:`_rate_lanes2` written out (the nodal velocities in rows _VEL3,
    gathered by :func:`_load3`), so that the lane loop vectorizes; the same sums in the same order."""
    for l in range(n):
        v00 = buf[(_VEL3 + 0) * CHUNK + l]
        v01 = buf[(_VEL3 + 1) * CHUNK + l]
        v02 = buf[(_VEL3 + 2) * CHUNK + l]
        v10 = buf[(_VEL3 + 3) * CHUNK + l]
        v11 = buf[(_VEL3 + 4) * CHUNK + l]
        v12 = buf[(_VEL3 + 5) * CHUNK + l]
        v20 = buf[(_VEL3 + 6) * CHUNK + l]
        v21 = buf[(_VEL3 + 7) * CHUNK + l]
        v22 = buf[(_VEL3 + 8) * CHUNK + l]
        v30 = buf[(_VEL3 + 9) * CHUNK + l]
        v31 = buf[(_VEL3 + 10) * CHUNK + l]
        v32 = buf[(_VEL3 + 11) * CHUNK + l]
        g00 = buf[(_G3 + 0) * CHUNK + l]
        g01 = buf[(_G3 + 1) * CHUNK + l]
        g02 = buf[(_G3 + 2) * CHUNK + l]
        g03 = buf[(_G3 + 3) * CHUNK + l]
        g10 = buf[(_G3 + 4) * CHUNK + l]
        g11 = buf[(_G3 + 5) * CHUNK + l]
        g12 = buf[(_G3 + 6) * CHUNK + l]
        g13 = buf[(_G3 + 7) * CHUNK + l]
        g20 = buf[(_G3 + 8) * CHUNK + l]
        g21 = buf[(_G3 + 9) * CHUNK + l]
        g22 = buf[(_G3 + 10) * CHUNK + l]
        g23 = buf[(_G3 + 11) * CHUNK + l]
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = _mat3(buf, 0, l)
        d00 = v00 * g00 + v10 * g01 + v20 * g02 + v30 * g03
        d01 = v00 * g10 + v10 * g11 + v20 * g12 + v30 * g13
        d02 = v00 * g20 + v10 * g21 + v20 * g22 + v30 * g23
        d10 = v01 * g00 + v11 * g01 + v21 * g02 + v31 * g03
        d11 = v01 * g10 + v11 * g11 + v21 * g12 + v31 * g13
        d12 = v01 * g20 + v11 * g21 + v21 * g22 + v31 * g23
        d20 = v02 * g00 + v12 * g01 + v22 * g02 + v32 * g03
        d21 = v02 * g10 + v12 * g11 + v22 * g12 + v32 * g13
        d22 = v02 * g20 + v12 * g21 + v22 * g22 + v32 * g23
        e00 = f00 * d00 + f10 * d10 + f20 * d20
        e01 = f00 * d01 + f10 * d11 + f20 * d21
        e02 = f00 * d02 + f10 * d12 + f20 * d22
        e10 = f01 * d00 + f11 * d10 + f21 * d20
        e11 = f01 * d01 + f11 * d11 + f21 * d21
        e12 = f01 * d02 + f11 * d12 + f21 * d22
        e20 = f02 * d00 + f12 * d10 + f22 * d20
        e21 = f02 * d01 + f12 * d11 + f22 * d21
        e22 = f02 * d02 + f12 * d12 + f22 * d22
        s00 = 0.5 * (e00 + e00)
        s01 = 0.5 * (e01 + e10)
        s02 = 0.5 * (e02 + e20)
        s10 = 0.5 * (e10 + e01)
        s11 = 0.5 * (e11 + e11)
        s12 = 0.5 * (e12 + e21)
        s20 = 0.5 * (e20 + e02)
        s21 = 0.5 * (e21 + e12)
        s22 = 0.5 * (e22 + e22)
        total = s00 * s00 + s01 * s01 + s02 * s02 + s10 * s10 + s11 * s11
        total = total + s12 * s12 + s20 * s20 + s21 * s21 + s22 * s22  # left to right, as the loop
        buf[_R3 * CHUNK + l] = math.sqrt(total)


@njit(**_opts)
def _bound_lanes(buf, elems, lo, n, d, perm, density, size, cfl, max_strain_step, bounds, with_cfl=True):
    """Fold the lanes' CFL and strain-rate steps into ``bounds`` (see element_pass); not the CFL
    step with ``with_cfl`` false (a soft chunk that cannot set it: its wave moduli are upper bounds,
    so its speeds bound the largest speed from above).

    Per element, in the operations of :meth:`skinsim.model.LayerBase.stable_dt`'s formula
    (:func:`skinsim.assembly.numpy_backend.step_bounds`): ``c = sqrt(max(M, 0) / ρ)``,
    ``dt_cfl = cfl h / c`` (∞ where c is not > 0), ``dt_rate = ε_max / |ε̇|`` (∞ where the rate
    is not > 0); ties of the smallest CFL step go to the lowest mesh index (numpy's argmin), a NaN
    speed makes the largest speed NaN (numpy's max). The square root and the three divisions run in
    a vectorized lane loop into the position rows (free after the scatter; the tangent reads only
    U, S, V); the folding, with its ties, in a scalar loop over those rows.
    """
    wo = _WM3 if d == 3 else _WM2
    ro = _R3 if d == 3 else _R2
    xo = _X3 if d == 3 else _X2  # scratch rows: speed, CFL step, strain-rate step
    for l in range(n):
        me = perm[elems[lo + l]]
        m = buf[wo * CHUNK + l]
        speed = math.sqrt((0.0 if m < 0.0 else m) / density[me])
        buf[xo * CHUNK + l] = speed
        buf[(xo + 1) * CHUNK + l] = cfl * size[me] / max(speed, 1e-300) if speed > 0 else np.inf
        rate = buf[ro * CHUNK + l]
        buf[(xo + 2) * CHUNK + l] = max_strain_step / max(rate, 1e-300) if rate > 0 else np.inf
    best = bounds[_B_CFL]
    which = bounds[_B_ELEM]
    best_rate = bounds[_B_RATE]
    fastest = bounds[_B_SPEED]
    for l in range(n):
        speed = buf[xo * CHUNK + l]
        if speed > fastest or speed != speed:
            if fastest == fastest:
                fastest = speed
        dt = buf[(xo + 1) * CHUNK + l]
        if with_cfl and dt <= best:
            me = perm[elems[lo + l]]
            if dt < best or me < which:
                best = dt
                which = me
        dr = buf[(xo + 2) * CHUNK + l]
        if dr < best_rate:
            best_rate = dr
    bounds[_B_CFL] = best
    bounds[_B_ELEM] = which
    bounds[_B_RATE] = best_rate
    bounds[_B_SPEED] = fastest


# --------------------------------------------------------------------------------------------
# element stiffness (scalar; modes of ∂P/∂F)
# --------------------------------------------------------------------------------------------


@njit(**_opts)
def _rank1(K, lam, q, nd):
    """K += lam q qᵀ (full square: the inner loop vectorizes; symmetrized at the end)."""
    if lam != 0.0:
        for r in range(nd):
            a = lam * q[r]
            for s in range(nd):
                K[r, s] += a * q[s]


@njit(**_opts)
def _project_sym(H, Hp, d):
    """Hp = H with negative eigenvalues clamped (Sylvester test first, as skinsim.materials)."""
    if d == 3:
        minor2 = H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0]
        det = (
            H[0, 0] * (H[1, 1] * H[2, 2] - H[1, 2] * H[2, 1])
            - H[0, 1] * (H[1, 0] * H[2, 2] - H[1, 2] * H[2, 0])
            + H[0, 2] * (H[1, 0] * H[2, 1] - H[1, 1] * H[2, 0])
        )
        definite = H[0, 0] > 0.0 and minor2 > 0.0 and det > 0.0
    else:
        definite = H[0, 0] > 0.0 and H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0] > 0.0
    for a in range(d):
        for b in range(d):
            Hp[a, b] = H[a, b]
    if definite:
        return
    if d == 3:
        C = np.empty((3, 3))
        Q = np.zeros((3, 3))
        for a in range(3):
            Q[a, a] = 1.0
            for b in range(3):
                C[a, b] = H[a, b]
        _jacobi3(C, Q)
        l0, l1, l2 = max(C[0, 0], 0.0), max(C[1, 1], 0.0), max(C[2, 2], 0.0)
        for a in range(3):
            for b in range(3):
                Hp[a, b] = Q[a, 0] * l0 * Q[b, 0] + Q[a, 1] * l1 * Q[b, 1] + Q[a, 2] * l2 * Q[b, 2]
    else:
        h00, h11, h01 = H[0, 0], H[1, 1], H[0, 1]
        nz = h01 != 0.0
        theta = (h11 - h00) / (2.0 * h01 if nz else 1.0)
        t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
        t = (-t if theta < 0.0 else t) if nz else 0.0
        cs = 1.0 / math.sqrt(t * t + 1.0)
        sn = t * cs
        l0 = max(h00 - t * h01, 0.0)
        l1 = max(h11 + t * h01, 0.0)
        # eigenvectors (cs, -sn) and (sn, cs)
        Hp[0, 0] = cs * cs * l0 + sn * sn * l1
        Hp[1, 1] = sn * sn * l0 + cs * cs * l1
        Hp[0, 1] = -cs * sn * l0 + sn * cs * l1
        Hp[1, 0] = Hp[0, 1]


@njit(**_opts)
def _element_stiffness(buf, l, d, nn, params, m, G, e, v0, project, K, W, Dq, Y, q, H, Hp):
    """K (3nn × 3nn, local order (node, component)) = V0 Σ λk qk qkᵀ, from the SVD in lane l."""
    nd = 3 * nn
    fam, mu, mub, kappab, epsc, jc, w, lamg, alpha = _params(params[m])
    uo = _U3 if d == 3 else _U2
    so = _S3 if d == 3 else _S2
    vo = _V3 if d == 3 else _V2
    s0 = buf[so * CHUNK + l]
    s1 = buf[(so + 1) * CHUNK + l]
    s2 = buf[(so + 2) * CHUNK + l] if d == 3 else 0.0
    S = (s0, s1, s2)
    if d == 3:
        c0, c1, c2 = s1 * s2, s0 * s2, s0 * s1
        J = s0 * c0
    else:
        c0, c1, c2 = s1, s0, 0.0
        J = s0 * s1
    cc = (c0, c1, c2)
    g, g1, g2 = _g012(J, lamg, alpha, kappab, jc, w)
    # Hessian in the stretches: δab f''(σa) + g'' ca cb + (a ≠ b) g' σk
    for a in range(d):
        fa, fa1, fa2 = _f012(S[a], fam, mu, mub, epsc, w)
        for b in range(d):
            H[a, b] = g2 * cc[a] * cc[b]
        H[a, a] += fa2
    if d == 3:
        H[0, 1] += g1 * s2
        H[1, 0] += g1 * s2
        H[0, 2] += g1 * s1
        H[2, 0] += g1 * s1
        H[1, 2] += g1 * s0
        H[2, 1] += g1 * s0
    else:
        H[0, 1] += g1
        H[1, 0] += g1
    if project:
        _project_sym(H, Hp, d)
    else:
        for a in range(d):
            for b in range(d):
                Hp[a, b] = H[a, b]
    # W[a, node] = V[:, a] · G[:, node]
    for a in range(d):
        for n in range(nn):
            acc = 0.0
            for J_ in range(d):
                acc += buf[(vo + d * J_ + a) * CHUNK + l] * G[J_, n, e]
            W[a, n] = acc
    for r in range(nd):
        for s in range(nd):
            K[r, s] = 0.0
    # diagonal modes Dq[a] = vec(u_a ⊗ W[a]): K += Σ_ab Hp_ab Dq_a Dq_bᵀ
    for a in range(d):
        for n in range(nn):
            for i in range(3):
                Dq[a, 3 * n + i] = buf[(uo + 3 * i + a) * CHUNK + l] * W[a, n]
    for a in range(d):
        for r in range(nd):
            acc = 0.0
            for b in range(d):
                acc += Hp[a, b] * Dq[b, r]
            Y[r] = acc
        for r in range(nd):
            x = Dq[a, r]
            for s in range(nd):
                K[r, s] += x * Y[s]
    # pair modes (u_i ⊗ W_j ± u_j ⊗ W_i)/√2 with the symmetric / rotational moduli
    root_half = math.sqrt(0.5)
    npairs = 3 if d == 3 else 1
    for p in range(npairs):
        if d == 3:
            i = 0 if p < 2 else 1
            j = 1 if p == 0 else 2
            sk = S[2 - p]
        else:
            i, j, sk = 0, 1, 1.0
        ps, pr = _pair(S[i], S[j], sk, fam, mu, mub, epsc, w, g1)
        if project:
            ps = max(ps, 0.0)
            pr = max(pr, 0.0)
        for n in range(nn):
            for k in range(3):
                a_ = buf[(uo + 3 * k + i) * CHUNK + l] * W[j, n]
                b_ = buf[(uo + 3 * k + j) * CHUNK + l] * W[i, n]
                q[3 * n + k] = (a_ + b_) * root_half
                Y[3 * n + k] = (a_ - b_) * root_half
        _rank1(K, ps, q, nd)
        _rank1(K, pr, Y, nd)
    if d == 2:
        # out-of-plane modes n ⊗ V_j with modulus ψj / σj (n = U[:, 2])
        for jj in range(2):
            fa, fa1, fa2 = _f012(S[jj], fam, mu, mub, epsc, w)
            lam_n = (fa1 + g1 * cc[jj]) / _safe(S[jj])
            if project:
                lam_n = max(lam_n, 0.0)
            for n in range(nn):
                for k in range(3):
                    q[3 * n + k] = buf[(uo + 3 * k + 2) * CHUNK + l] * W[jj, n]
            _rank1(K, lam_n, q, nd)
    # exactly symmetric (the rank-one sums are, up to the order of round-off)
    half = 0.5 * v0
    for r in range(nd):
        K[r, r] *= v0
        for s in range(r + 1, nd):
            k = half * (K[r, s] + K[s, r])
            K[r, s] = k
            K[s, r] = k


# --------------------------------------------------------------------------------------------
# passes
# --------------------------------------------------------------------------------------------


@njit(**_entry)
def element_pass(
    x,
    t,
    G,
    V0,
    mat,
    params,
    Vw,
    warm,
    elems,
    lo_g,
    hi_g,
    want_force,
    want_wave,
    f,
    S_out,
    wave_out,
    want_tangent,
    project,
    block_slot,
    row_stride,
    data,
    v,
    perm,
    density,
    size,
    cfl,
    max_strain_step,
    bounds,
    rest,
    dphi,
    rest_gather,
    soft,
):
    """Everything the assembler computes per element, for the elements ``elems[lo_g:hi_g]``.

    Positions ``x`` and forces ``f`` are node-major here, (N, 3): an element then touches one
    cache line per node. Per chunk of CHUNK lanes: load, F, SVD (from the warm-start V in ``Vw``
    (9, E) when ``warm``, which is then updated; pass a (9, 0) array otherwise), then

    - ``want_force``: the elastic forces added into ``f`` (N, 3), the principal stretches into
      ``S_out[:, e]`` (d, E); returns the elastic energy of the elements (J);
    - ``want_wave``: the wave moduli into ``wave_out[e]`` (E,);
    - ``want_tangent``: the element stiffness blocks (projected if ``project``) added into csr
      ``data``; ``block_slot[a, b, e]`` is the data slot of entry (component 0, component 0) of the
      node block (t[a, e], t[b, e]), entry (c, k) is at ``+ row_stride[t[a, e]] c + k``;
    - the step bounds when ``bounds`` has 4 entries (pass ``np.empty(0)`` otherwise): with the
      nodal velocities ``v`` (N, 3), the mesh index ``perm[e]`` of each element and the mesh-order
      (E,) ``density`` and CFL length ``size``, the CFL step ``cfl h / c`` (c from the wave
      modulus) and the strain-rate step ``max_strain_step / |sym(Fᵀ Ḟ)|`` of every element, folded
      into ``bounds`` = (smallest CFL step, its mesh index, smallest strain-rate step, largest
      wave speed), which the caller initializes (inf, inf, inf, -inf) and combines over calls.
      Nothing per element is stored; ``S_out`` may then be empty (no stretches kept).
    - ``rest`` (d, d, E), consecutive ``elems`` (the force pass), not with ``want_tangent``: the
      rest ``Dm`` of every element in the internal order, its gradients and volumes computed here
      from it (``_rest_inline3`` / ``_rest_inline2``, the rest pass's formula) instead of read from
      ``G`` and ``V0``, which are then not used; pass a (d, d, 0) array to read them. ``dphi``
      (d, nn): the reference gradients. ``rest_gather``: ``rest`` is in the mesh order instead, lane
      ``l`` reading ``rest[:, :, perm[elems[lo + l]]]`` (the caller makes no reordered copy).
    - ``soft`` (tets, not ``warm``, no tangent, no stretches kept, no wave moduli out): a chunk whose
      every element is certainly in the soft phase of the fixed co-rotated family
      (:func:`_soft_lanes3`) takes its stress from the polar factor, without the SVD, unless one of
      its elements may set the CFL step (:func:`_cfl_critical3`): then the SVD path runs, so the
      CFL step and its element are the exact ones; the largest speed is then an upper bound.

    Serial and nogil: calls over disjoint elements whose writes cannot collide (separate ``f``, or
    groups that share no node) may run concurrently. One flat function on purpose: numba re-runs
    LLVM on every caller a kernel is inlined into, so each intermediate layer costs compile time.
    """
    nn = t.shape[0]
    d = G.shape[0]
    nd = 3 * nn
    buf = np.empty((_ROWS3 if d == 3 else _ROWS2) * CHUNK)
    side = np.empty(_ROWS3 * CHUNK if d == 3 else 0)
    idx = np.empty(CHUNK, np.int64)
    eo = _E3 if d == 3 else _E2
    so = _S3 if d == 3 else _S2
    wo = _WM3 if d == 3 else _WM2
    vo = _VOL3 if d == 3 else _VOL2
    K = np.empty((nd, nd))
    W = np.empty((3, nn))
    Dq = np.empty((3, nd))
    Y = np.empty(nd)
    q = np.empty(nd)
    H = np.empty((3, 3))
    Hp = np.empty((3, 3))
    energy = 0.0
    want_bounds = bounds.size == 4
    keep_stretches = S_out.shape[1] > 0
    soft = soft and d == 3 and not warm and not want_tangent and not keep_stretches and not want_wave
    for lo in range(lo_g, hi_g, CHUNK):
        n = min(CHUNK, hi_g - lo)
        soft_chunk = False
        # F and its invertible SVD
        if d == 3:
            _load3(buf, x, v, want_bounds, t, G, V0, Vw, warm, elems, lo, n, rest.shape[2] > 0)
            if rest.shape[2] > 0:
                _rest_inline3(buf, rest, dphi, lo, n, elems, perm, rest_gather)
            _F_lanes3(buf, n)
            if want_bounds:
                _rate_lanes3(buf, n)
            stiff = False
            if soft:  # a lane certainly stiff: the chunk takes the SVD, no polar rotation to try
                l0 = 0
                while l0 < n and not stiff:
                    l1 = _run_end(mat, elems, lo, l0, n)
                    stiff = surely_stiff3(buf[l0:], params[mat[elems[lo + l0]]], l1 - l0)
                    l0 = l1
            if soft and not stiff:  # the soft phase without the SVD, where it is certain and the CFL step allows
                _polar_lanes3(buf, n)
                bad = 0
                l0 = 0
                while l0 < n:
                    l1 = _run_end(mat, elems, lo, l0, n)
                    bad += _soft_lanes3(buf[l0:], params[mat[elems[lo + l0]]], l1 - l0)
                    l0 = l1
                soft_chunk = bad == 0
                if soft_chunk and want_bounds:
                    soft_chunk = not _cfl_critical3(buf, elems, lo, n, perm, density, size, cfl, bounds)
            if not soft_chunk:
                _jacobi_start3(buf, n, warm)
                for _ in range(MAX_SWEEPS):
                    unconverged = _jacobi_unconverged3(buf, n)
                    if unconverged == 0:
                        break
                    if 4 * unconverged <= n:
                        _jacobi_stragglers3(buf, side, idx, n)
                        break
                    _jacobi_sweep3(buf, n)
                _svd_finish3(buf, n)
                _svd_fallback3(buf, n)
                if warm:
                    _store_V3(buf, Vw, elems, lo, n)
        else:
            _load2(buf, x, v, want_bounds, t, G, V0, elems, lo, n, rest.shape[2] > 0)
            if rest.shape[2] > 0:
                _rest_inline2(buf, rest, dphi, lo, n, elems, perm, rest_gather)
            _F_lanes2(buf, n)
            if want_bounds:
                _rate_lanes2(buf, n)
            _svd_lanes2(buf, n)
        # stress and wave moduli, run by run of lanes with one material (its parameters are then
        # loop invariants, and the lane loops vectorize)
        if (want_force or want_wave or want_bounds) and not soft_chunk:
            l0 = 0
            while l0 < n:
                l1 = _run_end(mat, elems, lo, l0, n)
                p = params[mat[elems[lo + l0]]]
                if d == 3:
                    if want_force and (want_wave or want_bounds):
                        _stress_wave_lanes3(buf[l0:], p, l1 - l0)
                    elif want_force:
                        _stress_lanes3(buf[l0:], p, l1 - l0)
                    else:
                        _wave_lanes3(buf[l0:], p, l1 - l0)
                else:
                    if want_force and (want_wave or want_bounds):
                        _stress_wave_lanes2(buf[l0:], p, l1 - l0)
                    elif want_force:
                        _stress_lanes2(buf[l0:], p, l1 - l0)
                    else:
                        _wave_lanes2(buf[l0:], p, l1 - l0)
                l0 = l1
        if want_force:
            if d == 3:
                _fe_lanes3(buf, n)
                _scatter3(buf, f, t, elems, lo, n)
            else:
                _fe_lanes2(buf, n)
                _scatter2(buf, f, t, elems, lo, n)
            for l in range(n):
                e = elems[lo + l]
                energy += buf[vo * CHUNK + l] * buf[eo * CHUNK + l]  # V0[e], loaded or computed
                if keep_stretches:
                    for a in range(d):
                        S_out[a, e] = buf[(so + a) * CHUNK + l]
        if want_wave:
            for l in range(n):
                wave_out[elems[lo + l]] = buf[wo * CHUNK + l]
        if want_bounds:
            _bound_lanes(buf, elems, lo, n, d, perm, density, size, cfl, max_strain_step, bounds, not soft_chunk)
        if want_tangent:
            for l in range(n):
                e = elems[lo + l]
                _element_stiffness(buf, l, d, nn, params, mat[e], G, e, V0[e], project, K, W, Dq, Y, q, H, Hp)
                for a in range(nn):
                    rs = row_stride[t[a, e]]
                    for b in range(nn):
                        s0 = block_slot[a, b, e]
                        for ci in range(3):
                            base = s0 + rs * ci
                            for k in range(3):
                                data[base + k] += K[3 * a + ci, 3 * b + k]
    return energy


@njit(**_entry)
def node_major(x, v, xn, vn):
    """``xn = xᵀ`` and ``vn = vᵀ`` ((3, N) → (N, 3), the element pass's node-major layout) in one pass;
    ``v`` and ``vn`` may be empty ((3, 0), (0, 3))."""
    N = x.shape[1]
    with_v = v.shape[1] == N and N > 0
    for n in range(N):
        for i in range(3):
            xn[n, i] = x[i, n]
        if with_v:
            for i in range(3):
                vn[n, i] = v[i, n]


@njit(**_entry)
def summed_forces(acc, f):
    """``f[i, n] = Σ_k acc[k, n, i]`` ((T, N, 3) per-thread forces → (3, N)), the sum in k order from
    ``acc[0]``: the bits of numpy's ``acc.sum(axis=0).T``."""
    T, N = acc.shape[0], acc.shape[1]
    for n in range(N):
        for i in range(3):
            s = acc[0, n, i]
            for k in range(1, T):
                s += acc[k, n, i]
            f[i, n] = s


@njit(**_entry)
def deformation_gradient_pass(x, t, G, out):
    """F (3, d, E) = Σ_a x[:, t[a]] ⊗ G[:, a]."""
    nn, E = t.shape
    d = G.shape[0]
    for e in range(E):
        for i in range(3):
            for J in range(d):
                acc = 0.0
                for a in range(nn):
                    acc += x[i, t[a, e]] * G[J, a, e]
                out[i, J, e] = acc


# --------------------------------------------------------------------------------------------
# element energies from edge matrices (the retarget energy guard)
# --------------------------------------------------------------------------------------------


@njit(**_opts)
def _load_energy3(buf, Ds, Dm, lo, n):
    """Per lane: F = Ds Dm⁻¹ (rows _F3, Dm⁻¹ by cofactors as in _retarget_kernels.rest_pass) and V0 = |det Dm| / 6
    (row _VOL3); the flag row is 1 where F is not finite (the energy is then NaN, as numpy's)."""
    for l in range(n):
        e = lo + l
        a, b, c = Dm[0, 0, e], Dm[0, 1, e], Dm[0, 2, e]
        p, q, r = Dm[1, 0, e], Dm[1, 1, e], Dm[1, 2, e]
        u, v, w = Dm[2, 0, e], Dm[2, 1, e], Dm[2, 2, e]
        # cofactors: inv(Dm)[k, j] = C[j, k] / det
        C00, C01, C02, C10, C11, C12, C20, C21, C22, det = _rest_cofactors3(a, b, c, p, q, r, u, v, w)
        inv = 1.0 / det
        total = 0.0
        for i in range(3):
            d0, d1, d2 = Ds[i, 0, e], Ds[i, 1, e], Ds[i, 2, e]
            f0 = (d0 * C00 + d1 * C01 + d2 * C02) * inv
            f1 = (d0 * C10 + d1 * C11 + d2 * C12) * inv
            f2 = (d0 * C20 + d1 * C21 + d2 * C22) * inv
            buf[(_F3 + 3 * i + 0) * CHUNK + l] = f0
            buf[(_F3 + 3 * i + 1) * CHUNK + l] = f1
            buf[(_F3 + 3 * i + 2) * CHUNK + l] = f2
            total += f0 + f1 + f2
        buf[_VOL3 * CHUNK + l] = abs(det) / 6.0
        buf[_WM3 * CHUNK + l] = 0.0 if abs(total) < math.inf else 1.0  # False for NaN and inf


@njit(**_opts)
def _energy_lanes3(buf, p, n):
    """Energy density ψ = Σ f(σi) + g(J) (row _E3) from the stretches, as _stress_lanes3."""
    fam, mu, mub, kappab, epsc, jc, w, lamg, alpha = _params(p)
    for l in range(n):
        s0 = buf[(_S3 + 0) * CHUNK + l]
        s1 = buf[(_S3 + 1) * CHUNK + l]
        s2 = buf[(_S3 + 2) * CHUNK + l]
        J = s0 * (s1 * s2)
        fa, fa1, fa2 = _f012(s0, fam, mu, mub, epsc, w)
        fb, fb1, fb2 = _f012(s1, fam, mu, mub, epsc, w)
        fc, fc1, fc2 = _f012(s2, fam, mu, mub, epsc, w)
        g, g1, g2 = _g012(J, lamg, alpha, kappab, jc, w)
        buf[_E3 * CHUNK + l] = fa + fb + fc + g


@njit(**_opts)
def _load_energy2(buf, Ds, Dm, lo, n):
    """Membranes: F = Ds Dm⁻¹ (3×2, rows _F2), V0 = |det Dm| / 2 (row _VOL2), the non-finite flag
    in row _WM2."""
    for l in range(n):
        e = lo + l
        a, b = Dm[0, 0, e], Dm[0, 1, e]
        p, q = Dm[1, 0, e], Dm[1, 1, e]
        det = a * q - b * p
        inv = 1.0 / det
        total = 0.0
        for i in range(3):
            d0, d1 = Ds[i, 0, e], Ds[i, 1, e]
            # inv(Dm) = [[q, -b], [-p, a]] / det
            f0 = (d0 * q - d1 * p) * inv
            f1 = (-d0 * b + d1 * a) * inv
            buf[(_F2 + 2 * i + 0) * CHUNK + l] = f0
            buf[(_F2 + 2 * i + 1) * CHUNK + l] = f1
            total += f0 + f1
        buf[_VOL2 * CHUNK + l] = abs(det) / 2.0
        buf[_WM2 * CHUNK + l] = 0.0 if abs(total) < math.inf else 1.0


@njit(**_opts)
def _energy_lanes2(buf, p, n):
    """Membrane energy density ψ = f(σ0) + f(σ1) + g(J) (row _E2), as _stress_lanes2."""
    fam, mu, mub, kappab, epsc, jc, w, lamg, alpha = _params(p)
    for l in range(n):
        s0 = buf[(_S2 + 0) * CHUNK + l]
        s1 = buf[(_S2 + 1) * CHUNK + l]
        J = s0 * s1
        fa, fa1, fa2 = _f012(s0, fam, mu, mub, epsc, w)
        fb, fb1, fb2 = _f012(s1, fam, mu, mub, epsc, w)
        g, g1, g2 = _g012(J, lamg, alpha, kappab, jc, w)
        buf[_E2 * CHUNK + l] = fa + fb + g


@njit(**_entry)
def element_energy_pass(Ds, Dm, mat, params, lo_g, hi_g, out):
    """Elastic energies ``out[e] = V0 Ψ(Ds Dm⁻¹)`` (J) of the elements ``lo_g:hi_g`` of a list.

    ``Ds`` (3, d, m) deformed edge matrices (m), ``Dm`` (d, d, m) rest edge matrices (m), ``mat``
    (m,) the row of ``params`` of each element, ``out`` (m,); ``V0 = |det Dm| / d!``. The same SVD
    (non-warm) and material code as :func:`element_pass`. A non-finite ``F`` (or a singular ``Dm``)
    gives NaN, as the numpy materials do. Serial and nogil: disjoint ranges may run concurrently.
    """
    d = Dm.shape[0]
    buf = np.empty((_ROWS3 if d == 3 else _ROWS2) * CHUNK)
    side = np.empty(_ROWS3 * CHUNK if d == 3 else 0)
    idx = np.empty(CHUNK, np.int64)
    eo = _E3 if d == 3 else _E2
    vo = _VOL3 if d == 3 else _VOL2
    fo = _WM3 if d == 3 else _WM2
    for lo in range(lo_g, hi_g, CHUNK):
        n = min(CHUNK, hi_g - lo)
        if d == 3:
            _load_energy3(buf, Ds, Dm, lo, n)
            _jacobi_start3(buf, n, False)
            for _ in range(MAX_SWEEPS):
                unconverged = _jacobi_unconverged3(buf, n)
                if unconverged == 0:
                    break
                if 4 * unconverged <= n:
                    _jacobi_stragglers3(buf, side, idx, n)
                    break
                _jacobi_sweep3(buf, n)
            # the flag row of _svd_finish3 is _FLAG3; keep the non-finite flag (row _WM3) apart
            _svd_finish3(buf, n)
            _svd_fallback3(buf, n)
        else:
            _load_energy2(buf, Ds, Dm, lo, n)
            _svd_lanes2(buf, n)
        l0 = 0
        while l0 < n:
            m = mat[lo + l0]
            l1 = l0 + 1
            while l1 < n and mat[lo + l1] == m:
                l1 += 1
            if d == 3:
                _energy_lanes3(buf[l0:], params[m], l1 - l0)
            else:
                _energy_lanes2(buf[l0:], params[m], l1 - l0)
            l0 = l1
        for l in range(n):
            out[lo + l] = math.nan if buf[fo * CHUNK + l] != 0.0 else buf[vo * CHUNK + l] * buf[eo * CHUNK + l]
