"""Invertible diagonalization of deformation gradients: SVD and polar decomposition.

This is the only module that deals with inverted and degenerate elements (docs/design.md 2.1). Everything
else works with the principal stretches it returns and never calls an SVD of its own.

Layout follows scikit-fem: the matrix indices of ``F`` lead and any batch shape trails, exactly as
``skfem.helpers.grad`` gives it (``(3, 3, nelems, nqp)`` for a tet field, ``(3, 2, ...)`` for a
membrane). All work is vectorized over the batch (one batched LAPACK call, no Python loop over
elements).

Conventions
-----------
Square ``F`` (3×3 or 2×2), Irving, Teran and Fedkiw 2004: ``F = U diag(S) Vᵀ`` with ``U`` and ``V``
proper rotations (det +1). The stretches are ordered by decreasing magnitude, all are ≥ 0 except the
last, which is negative exactly when ``det F < 0`` (an inverted element).

Thin ``F`` (3×2, a membrane): ``U`` is 3×2 with orthonormal columns, ``V`` a proper 2×2 rotation and
both stretches are ≥ 0 (so ``J = S[0] S[1]`` is the area ratio). Where numpy's ``V`` is a reflection
we negate the last column of both ``U`` and ``V``, which keeps ``S`` unchanged. With this choice
``n = U[:, 0] × U[:, 1]`` is the unit normal of the deformed triangle, oriented like
``F[:, 0] × F[:, 1]``.

Degenerate input (repeated stretches, a zero stretch, ``F = 0``) gives finite output: ``U`` and ``V``
are then some valid choice (not unique) and the reconstruction ``F = U diag(S) Vᵀ`` still holds to
round-off. Batch entries whose ``F`` is not finite come back as NaN (instead of LAPACK raising for
the whole batch), so a caller's NaN check sees them.
"""

import math

import numpy as np

try:
    from numba import njit

    from ._kernels import JACOBI_TOL, MAX_SWEEPS, _gram3, _svd3_finish, _svd32, _sweep, svd3
except ImportError:  # pragma: no cover - exercised only where numba is missing
    njit = None  # type: ignore[assignment]

__all__ = ["svd_invertible", "principal_stretches", "polar"]


def _det3(M):
    """Determinants of a stack of 3×3 matrices ``(N, 3, 3)`` (triple product: faster than LAPACK)."""
    a, b, c = M[:, :, 0], M[:, :, 1], M[:, :, 2]
    return np.einsum("ni,ni->n", a, np.cross(b, c))


def _det2(M):
    """Determinants of a stack of 2×2 matrices ``(N, 2, 2)``."""
    return M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]


def _check_shape(F):
    F = np.asarray(F, dtype=float)
    if F.ndim < 2 or F.shape[:2] not in ((3, 3), (2, 2), (3, 2)):
        raise ValueError(
            "F must have leading matrix shape (3, 3), (2, 2) or (3, 2) followed by any batch "
            f"shape, got shape {F.shape}"
        )
    return F


def svd_invertible(F):
    """Invertible singular value decomposition ``F = U diag(S) Vᵀ``.

    Parameters
    ----------
    F : array (d, k, ...)
        Deformation gradients, matrix indices leading: ``(3, 3, ...)``, ``(2, 2, ...)`` or thin
        ``(3, 2, ...)``. Dimensionless.

    Returns
    -------
    U : array (d, k, ...)
        Square case: proper rotations. Thin case: orthonormal columns.
    S : array (k, ...)
        Principal stretches, decreasing in magnitude. Square case: the last is negative when
        ``det F < 0``. Thin case: all ≥ 0.
    V : array (k, k, ...)
        Proper rotations (det +1).
    """
    F = _check_shape(F)
    d, k = F.shape[:2]
    batch = F.shape[2:]
    Fb = np.moveaxis(F.reshape(d, k, -1), -1, 0)  # (N, d, k): LAPACK wants the batch first
    finite = np.isfinite(Fb).all(axis=(1, 2))
    all_finite = bool(finite.all())
    if not all_finite:
        Fb = np.where(finite[:, None, None], Fb, 0.0)

    U, S, Vt = np.linalg.svd(Fb, full_matrices=False)
    V = np.swapaxes(Vt, -1, -2)

    det = _det3 if k == 3 else _det2
    flip_v = np.where(det(V) < 0, -1.0, 1.0)
    V[:, :, -1] *= flip_v[:, None]
    if d == k:
        flip_u = np.where(det(U) < 0, -1.0, 1.0)
        U[:, :, -1] *= flip_u[:, None]
        S[:, -1] *= flip_u * flip_v
    else:
        # Thin case: flip U's column with V's so that S stays ≥ 0 (J = area ratio).
        U[:, :, -1] *= flip_v[:, None]

    if not all_finite:
        U[~finite] = np.nan
        S[~finite] = np.nan
        V[~finite] = np.nan

    def back(A, lead):
        return np.ascontiguousarray(np.moveaxis(A, 0, -1)).reshape(lead + batch)

    return back(U, (d, k)), back(S, (k,)), back(V, (k, k))


def principal_stretches(F):
    """The stretches ``S`` of :func:`svd_invertible` alone (its order and sign rule), compiled.

    Parameters
    ----------
    F : array (d, k, ...)
        Deformation gradients as in :func:`svd_invertible`.

    Returns
    -------
    S : array (k, ...)
        Decreasing in magnitude; square case: the last negative where ``det F < 0``; thin case: ≥ 0.
        NaN where ``F`` is not finite. Equal to ``svd_invertible(F)[1]`` to round-off
        (``tests/unit/test_diagonalize.py``).

    The singular values come from the SVD of the compiled element kernels in scalar form (cyclic
    Jacobi sweeps on ``FᵀF`` to round-off, then the columns of ``F V``: absolute accuracy
    ``eps σmax``, no square root of an eigenvalue; an unconverged or rank-deficient element redone by
    their iterated ``svd3``), one element at a time with no per-element arrays, instead of a batched
    LAPACK SVD whose vectors would be thrown away; without numba it is ``svd_invertible(F)[1]``.
    """
    F = _check_shape(F)
    d, k = F.shape[:2]
    batch = F.shape[2:]
    if njit is None:
        return svd_invertible(F)[1]
    Fb = F.reshape(d, k, -1)
    S = np.empty((k, Fb.shape[2]))
    (_stretches3 if d == k == 3 else _stretches2)(Fb, S)
    return S.reshape((k,) + batch)


def _stretches3_loop(F, S):  # pragma: no cover - compiled
    Fe, U, V, C, s = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    for e in range(F.shape[2]):
        f00, f01, f02 = F[0, 0, e], F[0, 1, e], F[0, 2, e]
        f10, f11, f12 = F[1, 0, e], F[1, 1, e], F[1, 2, e]
        f20, f21, f22 = F[2, 0, e], F[2, 1, e], F[2, 2, e]
        finite = math.isfinite(f00) and math.isfinite(f01) and math.isfinite(f02) and math.isfinite(f10)
        finite = finite and math.isfinite(f11) and math.isfinite(f12) and math.isfinite(f20)
        if not (finite and math.isfinite(f21) and math.isfinite(f22)):
            S[0, e] = S[1, e] = S[2, e] = np.nan
            continue
        # the lane code's SVD in scalar form: Jacobi sweeps on FᵀF to round-off, then U and the
        # signed stretches from the columns of F V
        s00, s11, s22, s01, s02, s12 = _gram3(f00, f01, f02, f10, f11, f12, f20, f21, f22)
        v00, v01, v02, v10, v11, v12, v20, v21, v22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        converged = False
        for sweep in range(MAX_SWEEPS + 1):
            if s01 * s01 + s02 * s02 + s12 * s12 <= JACOBI_TOL * (s00 * s00 + s11 * s11 + s22 * s22):
                converged = True
                break
            if sweep < MAX_SWEEPS:
                (s00, s11, s22, s01, s02, s12, v00, v01, v02, v10, v11, v12, v20, v21, v22) = _sweep(
                    s00, s11, s22, s01, s02, s12, v00, v01, v02, v10, v11, v12, v20, v21, v22
                )
        if converged:
            out = _svd3_finish(
                f00, f01, f02, f10, f11, f12, f20, f21, f22, s00, s11, s22, v00, v01, v02, v10, v11, v12, v20, v21, v22
            )
            if out[21]:
                S[0, e], S[1, e], S[2, e] = out[9], out[10], out[11]
                continue
        # unconverged or rank deficient: the iterated scalar SVD, whose Givens QR completes U
        Fe[0, 0], Fe[0, 1], Fe[0, 2], Fe[1, 0], Fe[1, 1], Fe[1, 2] = f00, f01, f02, f10, f11, f12
        Fe[2, 0], Fe[2, 1], Fe[2, 2] = f20, f21, f22
        svd3(Fe, U, s, V, C)
        S[0, e], S[1, e], S[2, e] = s[0], s[1], s[2]


def _stretches2_loop(F, S):  # pragma: no cover - compiled
    square = F.shape[0] == 2
    for e in range(F.shape[2]):
        f00, f01, f10, f11 = F[0, 0, e], F[0, 1, e], F[1, 0, e], F[1, 1, e]
        f20 = 0.0 if square else F[2, 0, e]
        f21 = 0.0 if square else F[2, 1, e]
        finite = math.isfinite(f00) and math.isfinite(f01) and math.isfinite(f10) and math.isfinite(f11)
        if not (finite and math.isfinite(f20) and math.isfinite(f21)):
            S[0, e] = S[1, e] = np.nan
            continue
        out = _svd32(f00, f01, f10, f11, f20, f21)
        s0, s1 = out[9], out[10]
        if square and f00 * f11 - f01 * f10 < 0.0:  # a 2×2 F keeps its orientation in the last
            s1 = -s1
        S[0, e], S[1, e] = s0, s1


if njit is not None:
    _stretches3 = njit(cache=True, nogil=True)(_stretches3_loop)
    _stretches2 = njit(cache=True, nogil=True)(_stretches2_loop)


def polar(F):
    """Polar decomposition ``F = R S`` from the invertible SVD (``R = U Vᵀ``, ``S = V diag(σ) Vᵀ``).

    Parameters
    ----------
    F : array (d, k, ...)
        Deformation gradients as in :func:`svd_invertible`.

    Returns
    -------
    R : array (d, k, ...)
        Square case: a proper rotation (det +1), also for inverted ``F``. Thin case (3×2):
        orthonormal columns (the rotation from the rest plane to the deformed tangent plane).
    S : array (k, k, ...)
        Symmetric stretch. Positive semidefinite unless ``det F < 0``; for an inverted ``F`` it has
        exactly one negative eigenvalue (the inversion is kept in ``S`` so that ``R`` stays proper).
    """
    U, sig, V = svd_invertible(F)
    R = np.einsum("ia...,ja...->ij...", U, V)
    S = np.einsum("ia...,a...,ja...->ij...", V, sig, V)
    S = 0.5 * (S + np.swapaxes(S, 0, 1))
    return R, S
