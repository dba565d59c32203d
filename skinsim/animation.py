"""The animated target over time: rigs (bones, skinning) and cached mesh sequences.

An :class:`Animation` gives, at any time ``t`` (s), the animated position ``x_anim`` (m) and velocity
``v_anim`` (m/s) of a fixed set of nodes, in scikit-fem's layout ``(3, N)`` (DESIGN.md §2.4). The flesh
retargets its rest state toward ``x_anim``, attachments follow it, and skin-only scenes bind to it.
This module only describes the motion; which nodes are kinematic is the model's decision.

Sources of motion:

- :class:`Static` holds the nodes still.
- :class:`Rig` moves bones (:class:`Bone`, keyframed rigid transforms, optionally in a hierarchy) and
  skins the nodes by linear-blend skinning (LBS): ``x = Σ_b w_b (A_b(t) X + c_b(t))`` with the
  skinning transform ``(A_b, c_b) = world_b(t) ∘ world_b(bind)⁻¹``.
- :class:`MeshSequence` interpolates a cache of animated meshes (arrays, meshio files or a USD prim).
- :class:`Procedural` wraps a Python callable ``x(t)``.
- :func:`time_scaled` plays any of them faster or slower.

Interpolation is C¹ everywhere, so ``v_anim`` is continuous and the integrators never see a velocity
jump at a key. Translations and cached positions use cubic Hermite splines with Catmull-Rom tangents
(non-uniform: ``m_k = (p_{k+1} − p_{k−1}) / (t_{k+1} − t_{k−1})``) and zero tangents at the first
and last key ("clamped"), so the motion eases into the hold before the first and after the last key.
Rotations use the same construction on SO(3): on a segment ``R(t) = R_k exp(φ(t))`` with ``φ`` a
cubic Hermite curve in the rotation vector, ``φ(t_k) = 0``, ``φ(t_{k+1}) = log(R_kᵀ R_{k+1})`` (the
shortest rotation, angle ≤ π: the quaternion sign is chosen for the shortest path), and end slopes
chosen so that the body angular velocity at each key equals the Catmull-Rom average of the two
adjacent geodesic rates. ``R(t)`` is orthonormal with det +1 by construction (an exponential of a
skew matrix), and velocities are analytic: ``Ṙ = R hat(J_r(φ) φ̇)``, ``J_r`` the right Jacobian of
SO(3).

Bad input raises :class:`AnimationError` (a ``ValueError``) naming the bone, node, file, frame or
parameter at fault.
"""

from __future__ import annotations

import abc
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "AnimationError",
    "Animation",
    "Static",
    "Bone",
    "Rig",
    "smooth_weights_along_axis",
    "MeshSequence",
    "Procedural",
    "TimeScaled",
    "time_scaled",
]

_ROTATION_TOL = 1e-6
_WEIGHT_SUM_TOL = 1e-6
_MAX_LISTED = 10


class AnimationError(ValueError):
    """Invalid animation input; the message names the bone, node, file, frame or parameter."""


# --------------------------------------------------------------------------------------------------
# SO(3) helpers (vectorized over leading axes; vectors are (..., 3), matrices (..., 3, 3))
# --------------------------------------------------------------------------------------------------


def _hat(v):
    """Skew matrix ``hat(v)`` with ``hat(v) u = v × u``; ``v`` (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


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
    _, a, b, _ = _angle_coefficients(phi)
    K = _hat(phi)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def _right_jacobian(phi):
    """``J_r(φ)`` with ``exp(φ)ᵀ d/dt exp(φ) = hat(J_r(φ) φ̇)``; (..., 3) -> (..., 3, 3)."""
    _, _, b, c = _angle_coefficients(phi)
    K = _hat(phi)
    return np.eye(3) - b[..., None, None] * K + c[..., None, None] * (K @ K)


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


def _hermite(s):
    """Cubic Hermite basis ``(h00, h10, h01, h11)`` at ``s ∈ [0, 1]`` and its derivatives in ``s``."""
    s2, s3 = s * s, s * s * s
    h = (2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2)
    dh = (6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s)
    return h, dh


def _catmull_rom_tangents(times, values):
    """Non-uniform Catmull-Rom tangents with zero end tangents; ``values`` (K, ...) -> (K, ...)."""
    m = np.zeros_like(values)
    if len(times) > 2:
        span = (times[2:] - times[:-2]).reshape((-1,) + (1,) * (values.ndim - 1))
        m[1:-1] = (values[2:] - values[:-2]) / span
    return m


def _as_rotation_keys(name, rotations, n_keys):
    """Keys as matrices (K, 3, 3) from matrices or ``wxyz`` quaternions (K, 4); validated."""
    if rotations is None:
        return np.broadcast_to(np.eye(3), (n_keys, 3, 3)).copy()
    r = np.asarray(rotations, dtype=float)
    if r.shape == (n_keys, 4):
        if not np.all(np.isfinite(r)):
            raise AnimationError(f"bone {name!r}: quaternion keys contain NaN or inf")
        norm = np.linalg.norm(r, axis=-1)
        bad = np.flatnonzero(norm < 1e-12)
        if bad.size:
            raise AnimationError(f"bone {name!r}: zero quaternion at key(s) {bad.tolist()}")
        return _quat_to_matrix(r / norm[:, None])
    if r.shape != (n_keys, 3, 3):
        raise AnimationError(
            f"bone {name!r}: rotations must have shape ({n_keys}, 3, 3) or quaternions ({n_keys}, 4) "
            f"(w, x, y, z), got {r.shape}"
        )
    if not np.all(np.isfinite(r)):
        raise AnimationError(f"bone {name!r}: rotation keys contain NaN or inf")
    ortho = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max(axis=(-1, -2))
    bad = np.flatnonzero((ortho > _ROTATION_TOL) | (np.linalg.det(r) <= 0))
    if bad.size:
        raise AnimationError(
            f"bone {name!r}: rotation key(s) {bad.tolist()} are not proper rotations "
            f"(RᵀR = I within {_ROTATION_TOL:g} and det R = +1 required)"
        )
    return r


def _readonly(a):
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _check_positions(name, X):
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] != 3:
        raise AnimationError(f"{name} must have shape (3, N), got {X.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(X), axis=0))
    if bad.size:
        raise AnimationError(f"{name}: NaN or inf coordinates at node(s) {_list(bad)}")
    return X


def _check_times(name, times):
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise AnimationError(f"{name}: times must be a non-empty 1-D array (s), got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise AnimationError(f"{name}: times contain NaN or inf")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise AnimationError(
            f"{name}: times must be strictly increasing; not at key(s) {(bad + 1).tolist()}"
        )
    return t


def _check_time(t):
    t = float(t)
    if not math.isfinite(t):
        raise AnimationError(f"time t must be finite, got {t}")
    return t


def _list(ids):
    ids = np.asarray(ids).tolist()
    more = f" (and {len(ids) - _MAX_LISTED} more)" if len(ids) > _MAX_LISTED else ""
    return f"{ids[:_MAX_LISTED]}{more}"


def _segment(times, t):
    """Segment index ``k`` and local parameter ``s ∈ [0, 1)`` for ``times[0] ≤ t < times[-1]``."""
    k = int(np.searchsorted(times, t, side="right")) - 1
    k = min(max(k, 0), len(times) - 2)
    dt = times[k + 1] - times[k]
    return k, (t - times[k]) / dt, dt


# --------------------------------------------------------------------------------------------------
# The protocol
# --------------------------------------------------------------------------------------------------


class Animation(abc.ABC):
    """The animated target of ``N`` nodes over time.

    Subclasses give :meth:`positions` and :meth:`velocities` (consistent: ``velocities`` is the time
    derivative of ``positions``), :attr:`rest_positions` and :attr:`duration`. Both methods return new
    arrays the caller may modify.
    """

    @abc.abstractmethod
    def positions(self, t: float) -> np.ndarray:
        """Animated positions at time ``t`` (s): (3, N) float64, m."""

    @abc.abstractmethod
    def velocities(self, t: float) -> np.ndarray:
        """Animated velocities ``d/dt positions(t)`` at time ``t`` (s): (3, N) float64, m/s."""

    @property
    @abc.abstractmethod
    def rest_positions(self) -> np.ndarray:
        """Positions at the bind (rest) pose: (3, N) float64, m, read-only."""

    @property
    @abc.abstractmethod
    def duration(self) -> float:
        """Time (s) after which the animation holds still; ``inf`` if it never does."""

    @property
    def n_points(self) -> int:
        """Number of animated nodes ``N``."""
        return self.rest_positions.shape[1]


class Static(Animation):
    """Nodes held still at ``X`` (3, N), m: positions ``X`` and zero velocity at every time."""

    def __init__(self, X):
        self._X = _readonly(_check_positions("Static: X", X))

    def positions(self, t):
        _check_time(t)
        return self._X.copy()

    def velocities(self, t):
        _check_time(t)
        return np.zeros_like(self._X)

    @property
    def rest_positions(self):
        return self._X

    @property
    def duration(self):
        return math.inf


# --------------------------------------------------------------------------------------------------
# Rigs: bones and linear-blend skinning
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Bone:
    """A bone: a keyframed rigid transform, local to its parent (world if it has none).

    Attributes (as stored after validation):
        name: the bone's name (str), used in error messages and :attr:`Rig.bone_names`.
        times: key times, (K,) float64, s, strictly increasing; ``K ≥ 1``.
        rotations: key rotations relative to the parent frame, (K, 3, 3) float64 (proper rotations).
            Given as matrices (K, 3, 3) or unit quaternions (K, 4) ``(w, x, y, z)``; ``None``: identity.
        translations: key translations relative to the parent frame, (K, 3) float64, m; ``None`` = 0.
        parent: index (int) or name (str) of the parent bone in the rig, which must come earlier in
            the rig's list; ``None`` for a root. The world transform is ``parent_world ∘ local``.
        bind_rotation, bind_translation: the bone's WORLD transform at the bind pose, (3, 3) (or a
            ``wxyz`` quaternion (4,)) and (3,) m. If both are ``None`` the rig takes the bone's world
            transform at :attr:`Rig.bind_time`; if only one is given the other is identity / zero.

    The transform maps bone-frame points to parent-frame points: ``y = R x + p``.
    """

    name: str
    times: np.ndarray
    rotations: np.ndarray | None = None
    translations: np.ndarray | None = None
    parent: int | str | None = None
    bind_rotation: np.ndarray | None = None
    bind_translation: np.ndarray | None = None
    _theta: np.ndarray = field(init=False, repr=False)
    _rot_a: np.ndarray = field(init=False, repr=False)
    _rot_b: np.ndarray = field(init=False, repr=False)
    _trans_m: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        name = str(self.name)
        times = _check_times(f"bone {name!r}", self.times)
        K = times.size
        R = _as_rotation_keys(name, self.rotations, K)
        if self.translations is None:
            P = np.zeros((K, 3))
        else:
            P = np.asarray(self.translations, dtype=float)
            if P.shape != (K, 3):
                raise AnimationError(
                    f"bone {name!r}: translations must have shape ({K}, 3), got {P.shape}"
                )
            if not np.all(np.isfinite(P)):
                raise AnimationError(f"bone {name!r}: translation keys contain NaN or inf")
        bind_R = bind_p = None
        if self.bind_rotation is not None or self.bind_translation is not None:
            bind_R, bind_p = np.eye(3), np.zeros(3)
            if self.bind_rotation is not None:
                given = np.asarray(self.bind_rotation, dtype=float)[None]
                bind_R = _as_rotation_keys(f"{name} (bind)", given, 1)[0]
            if self.bind_translation is not None:
                bind_p = np.asarray(self.bind_translation, dtype=float)
                if bind_p.shape != (3,) or not np.all(np.isfinite(bind_p)):
                    raise AnimationError(f"bone {name!r}: bind_translation must be 3 finite numbers")
            bind_R, bind_p = _readonly(bind_R), _readonly(bind_p)
        if K >= 2:
            dt = np.diff(times)
            theta = _log_so3(np.swapaxes(R[:-1], -1, -2) @ R[1:])  # (K-1, 3), |θ| ≤ π
            omega = np.zeros((K, 3))  # body angular velocity at each key, rad/s
            if K > 2:
                omega[1:-1] = (theta[:-1] + theta[1:]) / (times[2:] - times[:-2])[:, None]
            rot_a = dt[:, None] * omega[:-1]
            rot_b = dt[:, None] * np.einsum("kij,kj->ki", _right_jacobian_inv(theta), omega[1:])
        else:
            theta = rot_a = rot_b = np.zeros((0, 3))
        validated = {
            "name": name,
            "times": _readonly(times),
            "rotations": _readonly(R),
            "translations": _readonly(P),
            "bind_rotation": bind_R,
            "bind_translation": bind_p,
            "_theta": theta,  # segment rotation vectors log(R_kᵀ R_{k+1}), (K-1, 3), rad
            "_rot_a": rot_a,  # dφ/ds at the segment starts, (K-1, 3), rad
            "_rot_b": rot_b,  # dφ/ds at the segment ends, (K-1, 3), rad
            "_trans_m": _catmull_rom_tangents(times, P),  # (K, 3), m/s
        }
        for attr, value in validated.items():  # the dataclass is frozen
            object.__setattr__(self, attr, value)

    def evaluate(self, t: float):
        """Local transform and its time derivative at ``t`` (s), clamped outside the keys.

        Returns ``(R, p, dR, dp)``: rotation (3, 3), translation (3,) m, ``dR/dt`` (3, 3) 1/s and
        ``dp/dt`` (3,) m/s.
        """
        t = _check_time(t)
        times, R, P = self.times, self.rotations, self.translations
        if t <= times[0] or t >= times[-1]:
            k = 0 if t <= times[0] else -1
            return R[k].copy(), P[k].copy(), np.zeros((3, 3)), np.zeros(3)
        k, s, dt = _segment(times, t)
        (h00, h10, h01, h11), (d00, d10, d01, d11) = _hermite(s)
        m = self._trans_m
        p = h00 * P[k] + h10 * dt * m[k] + h01 * P[k + 1] + h11 * dt * m[k + 1]
        dp = (d00 * P[k] + d10 * dt * m[k] + d01 * P[k + 1] + d11 * dt * m[k + 1]) / dt
        a, theta, b = self._rot_a[k], self._theta[k], self._rot_b[k]
        phi = h10 * a + h01 * theta + h11 * b
        dphi = (d10 * a + d01 * theta + d11 * b) / dt
        Rt = R[k] @ _exp_so3(phi)
        dR = Rt @ _hat(_right_jacobian(phi) @ dphi)
        return Rt, p, dR, dp


class Rig(Animation):
    """Bones moving over time and linear-blend skinning of ``N`` nodes.

    ``x(t) = Σ_b w_b (A_b(t) X + c_b(t))`` with the skinning transform of bone ``b``
    ``A_b = R_b(t) R_b,bindᵀ``, ``c_b = p_b(t) − A_b p_b,bind`` (world transforms), and
    ``v(t) = Σ_b w_b (Ȧ_b X + ċ_b)`` analytically.

    Args:
        bones: the bones (:class:`Bone`), parents before children.
        weights: LBS weights, (n_bones, N), non-negative, each column summing to 1 within 1e-6.
        rest_positions: node positions at the bind pose, (3, N), m.
        bind_time: time (s) whose pose is the bind pose of bones without an explicit bind transform;
            default the earliest key time of all bones.

    Attributes:
        bones: tuple of :class:`Bone`.
        bone_names: tuple of str.
        parents: tuple of parent indices (int or ``None``), one per bone.
        weights: (n_bones, N) float64, read-only.
        bind_time: s.
        bind_rotations: world rotations at the bind pose, (n_bones, 3, 3), read-only.
        bind_translations: world translations at the bind pose, (n_bones, 3), m, read-only.
    """

    def __init__(self, bones: Sequence[Bone], weights, rest_positions, bind_time: float | None = None):
        self.bones = tuple(bones)
        if not self.bones or not all(isinstance(b, Bone) for b in self.bones):
            raise AnimationError("Rig: bones must be a non-empty sequence of Bone")
        self.bone_names = tuple(b.name for b in self.bones)
        if len(set(self.bone_names)) != len(self.bone_names):
            raise AnimationError(f"Rig: bone names must be unique, got {list(self.bone_names)}")
        index = {n: i for i, n in enumerate(self.bone_names)}
        parents = []
        for i, b in enumerate(self.bones):
            p = b.parent
            if isinstance(p, str):
                if p not in index:
                    raise AnimationError(f"Rig: bone {b.name!r} has unknown parent {p!r}")
                p = index[p]
            if p is not None and not (0 <= int(p) < i):
                raise AnimationError(
                    f"Rig: bone {b.name!r} (index {i}) has parent {b.parent!r}; a parent must be an "
                    "earlier bone in the list"
                )
            parents.append(None if p is None else int(p))
        self.parents = tuple(parents)

        X = _check_positions("Rig: rest_positions", rest_positions)
        W = np.asarray(weights, dtype=float)
        nb = len(self.bones)
        if W.shape != (nb, X.shape[1]):
            raise AnimationError(
                f"Rig: weights must have shape (n_bones, N) = ({nb}, {X.shape[1]}), got {W.shape}"
            )
        for b in range(nb):
            bad = np.flatnonzero(~(W[b] >= 0))  # also catches NaN
            if bad.size:
                raise AnimationError(
                    f"Rig: negative or NaN weight of bone {self.bone_names[b]!r} "
                    f"at node(s) {_list(bad)}"
                )
        sums = W.sum(axis=0)
        bad = np.flatnonzero(np.abs(sums - 1.0) > _WEIGHT_SUM_TOL)
        if bad.size:
            raise AnimationError(
                f"Rig: weights must sum to 1 (within {_WEIGHT_SUM_TOL:g}) at every node; node(s) "
                f"{_list(bad)} have sums {_list(np.round(sums[bad], 9))}"
            )
        self._X = _readonly(X)
        self.weights = _readonly(W)

        self.bind_time = float(min(b.times[0] for b in self.bones) if bind_time is None else bind_time)
        bind_R, bind_p, _, _ = self.world_transforms(self.bind_time)
        for i, bone in enumerate(self.bones):
            if bone.bind_rotation is not None:  # Bone sets both or neither
                bind_R[i], bind_p[i] = bone.bind_rotation, bone.bind_translation
        self.bind_rotations = _readonly(bind_R)
        self.bind_translations = _readonly(bind_p)

    def world_transforms(self, t: float):
        """World transforms of all bones at ``t`` (s) and their time derivatives.

        Returns ``(R, p, dR, dp)``: (n_bones, 3, 3), (n_bones, 3) m, (n_bones, 3, 3) 1/s,
        (n_bones, 3) m/s.
        """
        nb = len(self.bones)
        R, p = np.empty((nb, 3, 3)), np.empty((nb, 3))
        dR, dp = np.empty((nb, 3, 3)), np.empty((nb, 3))
        for i, (bone, parent) in enumerate(zip(self.bones, self.parents)):
            Rl, pl, dRl, dpl = bone.evaluate(t)
            if parent is None:
                R[i], p[i], dR[i], dp[i] = Rl, pl, dRl, dpl
            else:
                Rp, pp, dRp, dpp = R[parent], p[parent], dR[parent], dp[parent]
                R[i], p[i] = Rp @ Rl, Rp @ pl + pp
                dR[i], dp[i] = dRp @ Rl + Rp @ dRl, dRp @ pl + Rp @ dpl + dpp
        return R, p, dR, dp

    def skinning_transforms(self, t: float):
        """Skinning transforms ``world(t) ∘ world(bind)⁻¹`` and their time derivatives.

        Returns ``(A, c, dA, dc)``: (n_bones, 3, 3), (n_bones, 3) m, (n_bones, 3, 3) 1/s,
        (n_bones, 3) m/s, with a bound point moving as ``x = A X + c``.
        """
        cached = getattr(self, "_skinning_cache", None)
        if cached is not None and cached[0] == t:  # positions(t) then velocities(t): evaluate the bones once
            return cached[1]
        R, p, dR, dp = self.world_transforms(t)
        BT = np.swapaxes(self.bind_rotations, -1, -2)
        A, dA = R @ BT, dR @ BT
        c = p - np.einsum("bij,bj->bi", A, self.bind_translations)
        dc = dp - np.einsum("bij,bj->bi", dA, self.bind_translations)
        self._skinning_cache = (t, (A, c, dA, dc))
        return A, c, dA, dc

    def _blend(self, A, c):
        return np.einsum("bij,jn,bn->in", A, self._X, self.weights, optimize=True) + c.T @ self.weights

    def positions(self, t):
        A, c, _, _ = self.skinning_transforms(t)
        return self._blend(A, c)

    def velocities(self, t):
        _, _, dA, dc = self.skinning_transforms(t)
        return self._blend(dA, dc)

    @property
    def rest_positions(self):
        return self._X

    @property
    def duration(self):
        return float(max(b.times[-1] for b in self.bones))

    def bone_of_node(self) -> np.ndarray:
        """Index of the bone with the largest weight at each node: (N,) int."""
        return np.argmax(self.weights, axis=0)


def smooth_weights_along_axis(points, joints, axis, blend_width: float) -> np.ndarray:
    """LBS weights for a chain of bones along an axis, blended smoothly around each joint.

    With ``u = axis · x`` (m) the coordinate of a point along the unit ``axis`` and joints at
    ``u = joints[0] < joints[1] < ...``, bone 0 lies below joint 0, bone ``j`` between joints ``j−1``
    and ``j``, bone ``J`` above the last joint. Across each joint the weight passes from one bone to
    the next by a smoothstep ``3s² − 2s³`` over ``[joint − blend_width/2, joint + blend_width/2]``
    (``blend_width = 0`` gives a hard step). The weights are non-negative and sum to 1.

    Args:
        points: (3, N), m.
        joints: (J,) joint coordinates along the axis, m, strictly increasing.
        axis: 0, 1, 2 (a coordinate axis) or a direction (3,), normalized here.
        blend_width: m, ≥ 0; blend regions of neighbouring joints may overlap.

    Returns:
        weights (J + 1, N) float64.
    """
    where = "smooth_weights_along_axis"
    X = _check_positions(f"{where}: points", points)
    if isinstance(axis, (int, np.integer)):
        if axis not in (0, 1, 2):
            raise AnimationError(f"{where}: axis must be 0, 1, 2 or a vector, got {axis}")
        direction = np.eye(3)[axis]
    else:
        direction = np.asarray(axis, dtype=float)
        norm = np.linalg.norm(direction) if direction.shape == (3,) else 0.0
        if not np.isfinite(norm) or norm == 0:
            raise AnimationError(f"{where}: axis must be a non-zero 3-vector, got {axis}")
        direction = direction / norm
    joints = np.atleast_1d(np.asarray(joints, dtype=float))
    if joints.ndim != 1 or not np.all(np.isfinite(joints)) or np.any(np.diff(joints) <= 0):
        raise AnimationError(f"{where}: joints must be finite and strictly increasing, got {joints}")
    if not (math.isfinite(blend_width) and blend_width >= 0):
        raise AnimationError(f"{where}: blend_width must be finite and ≥ 0 (m), got {blend_width}")
    u = direction @ X
    d = u[None, :] - joints[:, None]  # (J, N)
    if blend_width > 0:
        s = np.clip(d / blend_width + 0.5, 0.0, 1.0)
        s = s * s * (3.0 - 2.0 * s)
    else:
        s = (d >= 0).astype(float)
    # s[j] = "beyond joint j"; s is non-increasing in j, so the differences are non-negative.
    upper = np.vstack([np.ones((1, u.size)), s])
    lower = np.vstack([s, np.zeros((1, u.size))])
    return np.maximum(upper - lower, 0.0)


# --------------------------------------------------------------------------------------------------
# Cached mesh sequences
# --------------------------------------------------------------------------------------------------


class MeshSequence(Animation):
    """A cache of animated node positions, interpolated by C¹ cubic Hermite (Catmull-Rom) splines.

    Args:
        frames: (F, 3, N), m.
        times: (F,) s, strictly increasing.
        rest_positions: (3, N), m; default ``frames[0]``.
        cells: optional connectivity, ``{cell_type: (n_vertices, n_cells) int}`` (skfem layout), e.g.
            ``{"tetra": (4, E)}`` or ``{"triangle": (3, T)}``; carried along for the scene.

    Attributes:
        frames: (F, 3, N) float64, m, read-only.
        times: (F,) float64, s, read-only.
        cells: dict of (n_vertices, n_cells) int arrays.

    Positions hit every frame exactly, velocities are the spline's derivative (zero at the first and
    last frame), and the sequence holds still before the first and after the last frame.
    """

    def __init__(self, frames, times, rest_positions=None, cells=None):
        frames = np.asarray(frames, dtype=float)
        if frames.ndim != 3 or frames.shape[1] != 3 or frames.shape[0] == 0:
            raise AnimationError(f"MeshSequence: frames must have shape (F, 3, N), got {frames.shape}")
        times = _check_times("MeshSequence", times)
        if times.size != frames.shape[0]:
            raise AnimationError(f"MeshSequence: {frames.shape[0]} frames but {times.size} times")
        for f in range(frames.shape[0]):
            bad = np.flatnonzero(~np.all(np.isfinite(frames[f]), axis=0))
            if bad.size:
                raise AnimationError(
                    f"MeshSequence: frame {f} has NaN or inf coordinates at node(s) {_list(bad)}"
                )
        if rest_positions is None:
            X = frames[0]
        else:
            X = _check_positions("MeshSequence: rest_positions", rest_positions)
        if X.shape != frames.shape[1:]:
            raise AnimationError(
                f"MeshSequence: rest_positions has shape {X.shape}, frames have {frames.shape[1:]}"
            )
        self.frames = _readonly(frames)
        self.times = _readonly(times)
        self._X = _readonly(X)
        self.cells = {k: np.asarray(v, dtype=np.int64) for k, v in (cells or {}).items()}

    def _tangent(self, k):
        """Catmull-Rom tangent at frame ``k`` (3, N), m/s; zero at the ends."""
        if k == 0 or k == len(self.times) - 1:
            return np.zeros(self.frames.shape[1:])
        return (self.frames[k + 1] - self.frames[k - 1]) / (self.times[k + 1] - self.times[k - 1])

    def _evaluate(self, t, derivative):
        t = _check_time(t)
        times, P = self.times, self.frames
        if t <= times[0] or t >= times[-1]:
            return np.zeros(P.shape[1:]) if derivative else P[0 if t <= times[0] else -1].copy()
        k, s, dt = _segment(times, t)
        h, dh = _hermite(s)
        c00, c10, c01, c11 = [d / dt for d in dh] if derivative else h
        m0, m1 = self._tangent(k), self._tangent(k + 1)
        return c00 * P[k] + c10 * dt * m0 + c01 * P[k + 1] + c11 * dt * m1

    def positions(self, t):
        return self._evaluate(t, derivative=False)

    def velocities(self, t):
        return self._evaluate(t, derivative=True)

    @property
    def rest_positions(self):
        return self._X

    @property
    def duration(self):
        return float(self.times[-1])

    @classmethod
    def from_files(
        cls,
        paths: Sequence[str | os.PathLike],
        fps: float,
        start_time: float = 0.0,
        rest_mesh=None,
        cell_types: Sequence[str] = ("tetra", "triangle"),
    ) -> MeshSequence:
        """Read one mesh per frame with meshio; frame ``i`` is at ``start_time + i / fps`` (s).

        Args:
            paths: one file per frame, in order.
            fps: frames per second (1/s), finite and > 0.
            start_time: time of frame 0, s.
            rest_mesh: the bind pose, a path or a ``meshio.Mesh``; default frame 0. Every frame must
                have its node count and its connectivity.
            cell_types: the cell types whose connectivity must be the same in every frame (those
                present in the reference mesh are compared).

        Raises:
            AnimationError naming the file and the frame index: missing or unreadable file, node count
            or connectivity different from the reference, NaN coordinates; or naming ``fps``.
        """
        import meshio

        fps = float(fps)
        if not (math.isfinite(fps) and fps > 0):
            raise AnimationError(
                f"MeshSequence.from_files: fps must be finite and > 0 (1/s), got {fps}"
            )
        start_time = _check_time(start_time)
        paths = [os.fspath(p) for p in paths]
        if not paths:
            raise AnimationError("MeshSequence.from_files: no files given")

        def read(path, what):
            if not os.path.isfile(path):
                raise AnimationError(f"{what}: file {path!r} does not exist")
            try:
                mesh = meshio.read(path)
            except Exception as err:  # meshio raises many types; name the file whatever it is
                raise AnimationError(f"{what}: cannot read {path!r}: {err}") from err
            pts = np.asarray(mesh.points, dtype=float)
            if pts.ndim != 2 or pts.shape[1] != 3:
                raise AnimationError(f"{what}: {path!r} points must be 3-D, got shape {pts.shape}")
            bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
            if bad.size:
                raise AnimationError(
                    f"{what}: {path!r} has NaN or inf coordinates at node(s) {_list(bad)}"
                )
            cells = {k: np.asarray(v) for k, v in mesh.cells_dict.items() if k in cell_types}
            return pts, cells

        if rest_mesh is None:
            ref_name = "frame 0"
            ref_pts, ref_cells = read(paths[0], "frame 0")
        elif isinstance(rest_mesh, meshio.Mesh):
            ref_name = "the rest mesh"
            ref_pts = np.asarray(rest_mesh.points, dtype=float)
            if ref_pts.ndim != 2 or ref_pts.shape[1] != 3 or not np.all(np.isfinite(ref_pts)):
                raise AnimationError("MeshSequence.from_files: rest_mesh points must be finite and 3-D")
            ref_cells = {k: np.asarray(v) for k, v in rest_mesh.cells_dict.items() if k in cell_types}
        else:
            ref_name = f"the rest mesh {os.fspath(rest_mesh)!r}"
            ref_pts, ref_cells = read(os.fspath(rest_mesh), "rest mesh")

        frames = np.empty((len(paths), 3, ref_pts.shape[0]))
        for i, path in enumerate(paths):
            if i == 0 and rest_mesh is None:
                pts, cells = ref_pts, ref_cells
            else:
                pts, cells = read(path, f"frame {i}")
            if pts.shape[0] != ref_pts.shape[0]:
                raise AnimationError(
                    f"frame {i}: {path!r} has {pts.shape[0]} nodes, {ref_name} has {ref_pts.shape[0]}"
                )
            for kind, ref in ref_cells.items():
                if kind not in cells or not np.array_equal(cells[kind], ref):
                    raise AnimationError(
                        f"frame {i}: {path!r} has a {kind!r} connectivity different from {ref_name}"
                    )
            frames[i] = pts.T
        times = start_time + np.arange(len(paths)) / fps
        cells = {k: v.T for k, v in ref_cells.items()}
        return cls(frames, times, rest_positions=ref_pts.T, cells=cells)

    @classmethod
    def from_usd(
        cls, path: str | os.PathLike, prim_path: str, rest_time: float | None = None
    ) -> MeshSequence:
        """Read the time-sampled ``points`` of a ``UsdGeom.Mesh`` or ``UsdGeom.TetMesh`` prim.

        Times (s) are the time codes divided by the stage's time codes per second. The rest pose is the
        default (un-timed) value of ``points`` if authored, else the sample at time code ``rest_time``
        (default the first). The topology (``faceVertexIndices`` / ``tetVertexIndices``) must not change
        over the samples. Needs ``usd-core`` (``pip install usd-core``).

        Raises:
            AnimationError naming the file and the time sample: missing file or prim, no points, a
            sample with a different node count, NaN, or changed topology.
        """
        try:
            from pxr import Usd, UsdGeom
        except ImportError as err:
            raise ImportError("MeshSequence.from_usd needs usd-core: pip install usd-core") from err
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise AnimationError(f"MeshSequence.from_usd: file {path!r} does not exist")
        try:
            stage = Usd.Stage.Open(path)
        except Exception as err:
            raise AnimationError(f"MeshSequence.from_usd: cannot open {path!r}: {err}") from err
        prim = stage.GetPrimAtPath(prim_path)
        if not prim.IsValid():
            raise AnimationError(f"MeshSequence.from_usd: {path!r} has no prim {prim_path!r}")
        if prim.IsA(UsdGeom.TetMesh):
            geom, kind = UsdGeom.TetMesh(prim), "tetra"
            topo_attr = geom.GetTetVertexIndicesAttr()
        elif prim.IsA(UsdGeom.Mesh):
            geom, kind = UsdGeom.Mesh(prim), "triangle"
            topo_attr = geom.GetFaceVertexIndicesAttr()
        else:
            raise AnimationError(
                f"MeshSequence.from_usd: {path!r} prim {prim_path!r} is a "
                f"{prim.GetTypeName()!r}, not a Mesh or TetMesh"
            )
        points_attr = geom.GetPointsAttr()
        codes = list(points_attr.GetTimeSamples())
        default = points_attr.Get(Usd.TimeCode.Default())
        if not codes and default is None:
            raise AnimationError(f"MeshSequence.from_usd: {path!r} prim {prim_path!r} has no points")
        per_second = stage.GetTimeCodesPerSecond()

        def points_at(code, what):
            value = points_attr.Get(Usd.TimeCode.Default() if code is None else code)
            pts = np.zeros((0, 3)) if value is None else np.asarray(value, dtype=float).reshape(-1, 3)
            bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
            if bad.size:
                raise AnimationError(
                    f"{path!r} {prim_path}: {what} has NaN or inf points at node(s) {_list(bad)}"
                )
            return pts

        def topology_at(code):
            value = topo_attr.Get(Usd.TimeCode.Default() if code is None else code)
            return None if value is None else np.asarray(value, dtype=np.int64).reshape(-1)

        codes_or_default = codes if codes else [None]
        ref_topo = topology_at(codes_or_default[0])
        if default is not None:
            rest = points_at(None, "the default (rest) value")
        else:
            rest_code = codes[0] if rest_time is None else float(rest_time)
            rest = points_at(rest_code, f"time sample {rest_code:g}")
        frames = np.empty((len(codes_or_default), 3, rest.shape[0]))
        for i, code in enumerate(codes_or_default):
            what = "the default value" if code is None else f"time sample {code:g} (frame {i})"
            pts = points_at(code, what)
            if pts.shape[0] != rest.shape[0]:
                raise AnimationError(
                    f"{path!r} {prim_path}: {what} has {pts.shape[0]} points, "
                    f"the rest pose has {rest.shape[0]}"
                )
            topo = topology_at(code)
            if (topo is None) != (ref_topo is None) or not np.array_equal(topo, ref_topo):
                raise AnimationError(
                    f"{path!r} {prim_path}: {what} has a topology different from the first sample"
                )
            frames[i] = pts.T
        times = np.array([0.0 if c is None else c / per_second for c in codes_or_default])
        cells = {}
        if ref_topo is not None:
            if kind == "tetra":
                cells["tetra"] = ref_topo.reshape(-1, 4).T
            else:
                counts = geom.GetFaceVertexCountsAttr().Get()
                if counts is not None and np.all(np.asarray(counts) == 3):
                    cells["triangle"] = ref_topo.reshape(-1, 3).T
        return cls(frames, times, rest_positions=rest.T, cells=cells)


# --------------------------------------------------------------------------------------------------
# Procedural motion and time scaling
# --------------------------------------------------------------------------------------------------


class Procedural(Animation):
    """An animation from a Python callable ``func(t) -> (3, N)`` positions (m) at time ``t`` (s).

    Velocities come from ``velocity(t)`` if given, else from a central difference with step
    ``h`` (s) (error O(h²)). ``rest_positions`` defaults to ``func(0.0)``; ``duration`` (s) is
    declared by the caller (default ``inf``).
    """

    def __init__(
        self,
        func: Callable[[float], np.ndarray],
        rest_positions=None,
        duration: float = math.inf,
        velocity: Callable[[float], np.ndarray] | None = None,
        h: float = 1e-5,
    ):
        if not (math.isfinite(h) and h > 0):
            raise AnimationError(f"Procedural: h must be finite and > 0 (s), got {h}")
        self._func, self._velocity, self._h = func, velocity, float(h)
        X = func(0.0) if rest_positions is None else rest_positions
        self._X = _readonly(_check_positions("Procedural: rest_positions", X))
        self._duration = float(duration)

    def _call(self, f, t):
        x = np.array(f(t), dtype=float)
        if x.shape != self._X.shape:
            raise AnimationError(
                f"Procedural: callable returned shape {x.shape} at t={t}, expected {self._X.shape}"
            )
        return x

    def positions(self, t):
        return self._call(self._func, _check_time(t))

    def velocities(self, t):
        t = _check_time(t)
        if self._velocity is not None:
            return self._call(self._velocity, t)
        h = self._h
        return (self._call(self._func, t + h) - self._call(self._func, t - h)) / (2 * h)

    @property
    def rest_positions(self):
        return self._X

    @property
    def duration(self):
        return self._duration


class TimeScaled(Animation):
    """``animation`` played ``speed``× faster: ``x(t) = x_a(speed t)``, ``v(t) = speed v_a(speed t)``.

    Attributes:
        animation: the wrapped :class:`Animation`.
        speed: dimensionless, finite and > 0.
    """

    def __init__(self, animation: Animation, speed: float):
        speed = float(speed)
        if not (math.isfinite(speed) and speed > 0):
            raise AnimationError(f"time_scaled: speed must be finite and > 0, got {speed}")
        if not isinstance(animation, Animation):
            raise AnimationError(f"time_scaled: expected an Animation, got {type(animation).__name__}")
        self.animation, self.speed = animation, speed

    def positions(self, t):
        return self.animation.positions(self.speed * _check_time(t))

    def velocities(self, t):
        return self.speed * self.animation.velocities(self.speed * _check_time(t))

    @property
    def rest_positions(self):
        return self.animation.rest_positions

    @property
    def duration(self):
        return self.animation.duration / self.speed


def time_scaled(animation: Animation, speed: float) -> TimeScaled:
    """``animation`` played ``speed``× faster (``speed`` > 0); see :class:`TimeScaled`."""
    return TimeScaled(animation, speed)
