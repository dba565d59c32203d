"""Rotations for keyframed bones: SO(3) exponential and logarithm, right Jacobians, quaternions.

Pure array functions, vectorized over leading axes (vectors ``(..., 3)``, matrices ``(..., 3, 3)``,
quaternions ``(..., 4)`` as ``(w, x, y, z)``), with series forms near zero angle so they stay accurate
there. :mod:`skinsim.animation.rig` interpolates bone rotations with them.
"""

from __future__ import annotations

import numpy as np

# --------------------------------------------------------------------------------------------------
# SO(3) helpers (vectorized over leading axes; vectors are (..., 3), matrices (..., 3, 3))
# --------------------------------------------------------------------------------------------------


def _hat(v):
    """Skew matrix ``hat(v)`` with ``hat(v) u = v × u``; ``v`` (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    K = np.zeros(v.shape + (3,))
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w, y, -x
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = w, -y, x
    return K


def _angle_coefficients(phi):
    """``θ = |φ|`` and the series-safe ``sin θ/θ``, ``(1 − cos θ)/θ²`` and ``(θ − sin θ)/θ³``."""
    theta = np.linalg.norm(phi, axis=-1)
    small = theta < 1e-2
    t = np.where(small, 1.0, theta)
    t2 = theta**2
    a = np.where(small, 1.0 - t2 / 6.0 + t2**2 / 120.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0 + t2**2 / 720.0, (1.0 - np.cos(t)) / t**2)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2**2 / 5040.0, (t - np.sin(t)) / t**3)
    return theta, a, b, c


def _exp_so3(phi):
    """Rodrigues: rotation matrix ``exp(hat(φ))``; ``φ`` (..., 3) -> (..., 3, 3)."""
    return _exp_and_right_jacobian(phi, jacobian=False)[0]


def _right_jacobian(phi):
    """``J_r(φ)`` with ``exp(φ)ᵀ d/dt exp(φ) = hat(J_r(φ) φ̇)``; (..., 3) -> (..., 3, 3)."""
    return _exp_and_right_jacobian(phi)[1]


def _exp_and_right_jacobian(phi, jacobian: bool = True):
    """``(exp(hat(φ)), J_r(φ))`` from one evaluation of the angle's coefficients (``J_r`` ``None``
    without ``jacobian``): ``exp = I + (sin θ/θ) K + ((1 − cos θ)/θ²) K²``,
    ``J_r = I − ((1 − cos θ)/θ²) K + ((θ − sin θ)/θ³) K²`` with ``K = hat(φ)``."""
    _, a, b, c = _angle_coefficients(phi)
    K = _hat(phi)
    K2 = K @ K
    a, b, c = (np.asarray(x)[..., None, None] for x in (a, b, c))
    R = np.eye(3) + a * K + b * K2
    return R, (np.eye(3) - b * K + c * K2) if jacobian else None


def _right_jacobian_inv(phi):
    """``J_r(φ)⁻¹`` for ``|φ| ≤ π``; (..., 3) -> (..., 3, 3)."""
    theta = np.linalg.norm(phi, axis=-1)
    small = theta < 1e-2
    t = np.where(small, 1.0, theta)
    # (1 + cos θ) / (2 θ sin θ) = cot(θ/2) / (2 θ): finite at θ = π.
    series = 1.0 / 12.0 + theta**2 / 720.0 + theta**4 / 30240.0
    d = np.where(small, series, 1.0 / t**2 - 0.5 / (t * np.tan(0.5 * t)))
    K = _hat(phi)
    return np.eye(3) + 0.5 * K + d[..., None, None] * (K @ K)


def _quat_to_matrix(q):
    """Unit quaternions ``(w, x, y, z)`` (..., 4) -> rotation matrices (..., 3, 3)."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _matrix_to_quat(R):
    """Rotation matrices (..., 3, 3) -> unit quaternions ``(w, x, y, z)``, ``w ≥ 0`` (Shepperd)."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    a, b, c = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    d, e, f = R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1]
    # Four candidate (unnormalized) quaternions; each is well conditioned where its pivot is largest.
    cands = np.stack(
        [
            np.stack([1 + tr, a, b, c], -1),
            np.stack([a, 1 + m00 - m11 - m22, d, e], -1),
            np.stack([b, d, 1 - m00 + m11 - m22, f], -1),
            np.stack([c, e, f, 1 - m00 - m11 + m22], -1),
        ],
        -2,
    )
    pivot = np.argmax(np.stack([tr, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(cands, pivot[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def _log_so3(R):
    """Rotation vector of the shortest rotation (angle in [0, π]); (..., 3, 3) -> (..., 3)."""
    q = _matrix_to_quat(R)
    w, v = q[..., 0], q[..., 1:]
    n = np.linalg.norm(v, axis=-1)
    small = n < 1e-12
    # w ≥ 0, so the angle 2 atan2(n, w) is in [0, π]; for n → 0 the scale tends to 2 / w.
    scale = np.where(small, 2.0 / np.maximum(w, 0.5), 2.0 * np.arctan2(n, w) / np.where(small, 1.0, n))
    return scale[..., None] * v
