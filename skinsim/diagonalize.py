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

import numpy as np

__all__ = ["svd_invertible", "polar"]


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
            f"shape, got shape {F.shape}")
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
