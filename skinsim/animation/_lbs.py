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

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover - exercised only where numba is missing
    njit = None  # type: ignore[assignment]

__all__ = ["sparse_weights", "blend", "blend_dense"]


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
