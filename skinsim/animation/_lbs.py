"""Linear-blend skinning over sparse weights: ``x_n = Σ_b w_bn (A_b X_n + c_b)``, compiled.

A bone's transform is given as a homogeneous matrix ``M_b = [[A_b, c_b], [0, 1]]`` (n_bones, 4, 4)
(its derivative ``[[Ȧ_b, ċ_b], [0, 0]]`` blends the velocities).

A node has few bones with a nonzero weight (one to three in a limb), so the blend runs over each
node's nonzero weights only, stored by node like a CSR matrix (:func:`sparse_weights`). The compiled
loop (numba, nopython, no fastmath) is what :class:`skinsim.animation.Rig` runs per call; without
numba it runs the dense numpy blend :func:`blend_dense`, which ``tests/unit/test_animation.py``
holds equal to it. Arrays only; touches nothing else.
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover - exercised only where numba is missing
    njit = None  # type: ignore[assignment]

__all__ = ["sparse_weights", "blend", "blend_dense", "skinning"]


def sparse_weights(W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(ptr (N+1,), bone (nnz,), w (nnz,))``: node ``n``'s bones ``bone[ptr[n]:ptr[n+1]]`` (in
    increasing order) with weights ``w[...]``, of the dense weights ``W`` (n_bones, N)."""
    node, bone = (i.astype(np.int64) for i in np.nonzero(W.T != 0))  # by node, then by bone
    ptr = np.zeros(W.shape[1] + 1, dtype=np.int64)
    np.cumsum(np.bincount(node, minlength=W.shape[1]), out=ptr[1:])
    return ptr, bone, np.ascontiguousarray(W[bone, node], dtype=np.float64)


def blend_dense(M: np.ndarray, X: np.ndarray, W: np.ndarray) -> np.ndarray:
    """``Σ_b W_bn (A_b X_n + c_b)``: M (n_bones, 4, 4), X (3, N), W (n_bones, N) -> (3, N)."""
    A, c = M[:, :3, :3], M[:, :3, 3]
    return np.einsum("bij,jn,bn->in", A, X, W, optimize=True) + c.T @ W


def _blend_sparse(M, X, ptr, bone, w, out):  # pragma: no cover - compiled
    for n in range(X.shape[1]):
        x0, x1, x2 = X[0, n], X[1, n], X[2, n]
        y0 = y1 = y2 = 0.0
        for j in range(ptr[n], ptr[n + 1]):
            b, wj = bone[j], w[j]
            y0 += wj * (M[b, 0, 0] * x0 + M[b, 0, 1] * x1 + M[b, 0, 2] * x2 + M[b, 0, 3])
            y1 += wj * (M[b, 1, 0] * x0 + M[b, 1, 1] * x1 + M[b, 1, 2] * x2 + M[b, 1, 3])
            y2 += wj * (M[b, 2, 0] * x0 + M[b, 2, 1] * x1 + M[b, 2, 2] * x2 + M[b, 2, 3])
        out[0, n], out[1, n], out[2, n] = y0, y1, y2
    return out


_blend_compiled = None if njit is None else njit(cache=True, nogil=True)(_blend_sparse)


def blend(M, X, sparse, W) -> np.ndarray:
    """The skinned points (3, N): compiled over the ``sparse`` weights (:func:`sparse_weights` of
    ``W``), or :func:`blend_dense` of ``W`` where numba is missing."""
    if _blend_compiled is None:
        return blend_dense(M, X, W)
    ptr, bone, w = sparse
    out = np.empty((3, X.shape[1]))
    return _blend_compiled(np.ascontiguousarray(M), X, ptr, bone, w, out)


# --------------------------------------------------------------------------------------------------
# The bones' skinning transforms, compiled: the same formulas as rig._segment_transforms (numpy), which
# the rig runs without numba and tests/unit/test_rig_reference.py holds equal to this.
# --------------------------------------------------------------------------------------------------


def _coefficients(theta2):  # pragma: no cover - compiled
    """``sin θ/θ``, ``(1 − cos θ)/θ²``, ``(θ − sin θ)/θ³`` with the series of rotations._angle_coefficients."""
    theta = math.sqrt(theta2)
    if theta < 1e-2:
        t4 = theta2 * theta2
        return (
            1.0 - theta2 / 6.0 + t4 / 120.0,
            0.5 - theta2 / 24.0 + t4 / 720.0,
            1.0 / 6.0 - theta2 / 120.0 + t4 / 5040.0,
        )
    s, c = math.sin(theta), math.cos(theta)
    return s / theta, (1.0 - c) / theta**2, (theta - s) / theta**3


def _skinning_kernel(t, times, key_start, n_keys, seg_start, parents, R_keys, P_keys, m_keys, rot_a, theta_s, rot_b,
                     bind_inverse, T, dT, S, dS):  # fmt: skip  # pragma: no cover - compiled
    nb = parents.size
    K, E, J, L, phi, dphi, w = (np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((4, 4)),
                                np.empty(3), np.empty(3), np.empty(3))  # fmt: skip
    for i in range(nb):
        lo, n = key_start[i], n_keys[i]
        T[i, :, :] = 0.0
        dT[i, :, :] = 0.0
        T[i, 3, 3] = 1.0
        if t <= times[lo] or t >= times[lo + n - 1]:  # clamped: held at the end key, at rest
            k = lo if t <= times[lo] else lo + n - 1
            T[i, :3, :3] = R_keys[k]
            T[i, :3, 3] = P_keys[k]
        else:
            j = np.searchsorted(times[lo : lo + n], t, side="right") - 1
            j = min(max(j, 0), n - 2)
            k, g = lo + j, seg_start[i] + j
            dt = times[k + 1] - times[k]
            s = (t - times[k]) / dt
            s2, s3 = s * s, s * s * s
            h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
            d00, d10, d01, d11 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s
            for c in range(3):
                P0, P1, m0, m1 = P_keys[k, c], P_keys[k + 1, c], m_keys[k, c], m_keys[k + 1, c]
                T[i, c, 3] = h00 * P0 + h10 * dt * m0 + h01 * P1 + h11 * dt * m1
                dT[i, c, 3] = (d00 * P0 + d10 * dt * m0 + d01 * P1 + d11 * dt * m1) / dt
                a, th, b = rot_a[g, c], theta_s[g, c], rot_b[g, c]
                phi[c] = h10 * a + h01 * th + h11 * b
                dphi[c] = (d10 * a + d01 * th + d11 * b) / dt
            ca, cb, cc = _coefficients_compiled(phi[0] ** 2 + phi[1] ** 2 + phi[2] ** 2)
            K[:] = 0.0
            K[0, 1], K[0, 2], K[1, 2] = -phi[2], phi[1], -phi[0]
            K[1, 0], K[2, 0], K[2, 1] = phi[2], -phi[1], phi[0]
            KK = K @ K
            for r in range(3):
                for c in range(3):
                    eye = 1.0 if r == c else 0.0
                    E[r, c] = eye + ca * K[r, c] + cb * KK[r, c]
                    J[r, c] = eye - cb * K[r, c] + cc * KK[r, c]
            Rt = R_keys[k] @ E
            for r in range(3):
                w[r] = J[r, 0] * dphi[0] + J[r, 1] * dphi[1] + J[r, 2] * dphi[2]
            K[:] = 0.0
            K[0, 1], K[0, 2], K[1, 2] = -w[2], w[1], -w[0]
            K[1, 0], K[2, 0], K[2, 1] = w[2], -w[1], w[0]
            T[i, :3, :3] = Rt
            dT[i, :3, :3] = Rt @ K
        p = parents[i]
        if p >= 0:  # parents come first: world = parent_world ∘ local
            L[:, :] = T[i]
            T[i] = T[p] @ L
            dT[i] = dT[p] @ L + T[p] @ dT[i]
    for i in range(nb):
        S[i] = T[i] @ bind_inverse[i]
        dS[i] = dT[i] @ bind_inverse[i]


if njit is not None:
    _coefficients_compiled = njit(cache=True, nogil=True)(_coefficients)
    _skinning_compiled = njit(cache=True, nogil=True)(_skinning_kernel)


def _skinning(t: float, keys: tuple, bind_inverse: np.ndarray):
    """``(T, Ṫ, S, Ṡ)`` (n_bones, 4, 4) of a rig at ``t``: world transforms (local segment Hermite and
    ``R_k exp(φ)`` composed down the hierarchy) and skinning transforms ``S = T T(bind)⁻¹``. ``keys``:
    every bone's key times concatenated, where each bone's keys and segments start, its key count, its
    parent (−1 a root), then the concatenated key rotations, translations, tangents and segment
    slopes and values (``Rig._compiled_keys``)."""
    nb = bind_inverse.shape[0]
    T, dT, S, dS = (np.empty((nb, 4, 4)) for _ in range(4))
    _skinning_compiled(float(t), *keys, bind_inverse, T, dT, S, dS)  # type: ignore[call-arg]
    return T, dT, S, dS


#: None without numba (the rig then runs its numpy path).
skinning = None if njit is None else _skinning
