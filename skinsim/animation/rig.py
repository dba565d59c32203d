"""Rigs: keyframed bones (:class:`Bone`), their hierarchy and linear-blend skinning (:class:`Rig`).

Bone rotations are interpolated on SO(3) (:mod:`skinsim.animation.rotations`), translations by the
cubic Hermite splines of :mod:`skinsim.animation.base`; :func:`smooth_weights_along_axis` builds LBS
weights for a chain of bones along an axis.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import _lbs
from .base import (
    Animation,
    AnimationError,
    _catmull_rom_tangents,
    _check_positions,
    _check_time,
    _check_times,
    _hermite,
    _list,
    _readonly,
    _segment,
)
from .rotations import _exp_and_right_jacobian, _hat, _log_so3, _quat_to_matrix, _right_jacobian_inv

_ROTATION_TOL = 1e-6
_WEIGHT_SUM_TOL = 1e-6


def _apply(M, v):
    """``M_b v_b`` of stacks of matrices (n, 3, 3) and vectors (n, 3)."""
    return np.einsum("bij,bj->bi", M, v)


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
                raise AnimationError(f"bone {name!r}: translations must have shape ({K}, 3), got {P.shape}")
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
        assert R is not None and P is not None  # __post_init__ fills both
        if t <= times[0] or t >= times[-1]:
            k = 0 if t <= times[0] else -1
            return R[k].copy(), P[k].copy(), np.zeros((3, 3)), np.zeros(3)
        k, s, dt = _segment(times, t)
        one = slice(k, k + 1)
        seg = (R[one], P[one], P[k + 1 : k + 2], self._trans_m[one], self._trans_m[k + 1 : k + 2])
        out = _segment_transforms(*seg, self._rot_a[one], self._theta[one], self._rot_b[one], s, dt)
        return tuple(a[0] for a in out)


def _segment_transforms(R0, P0, P1, m0, m1, a, theta, b, s, dt):
    """Local transforms ``(R, p, dR, dp)`` of ``n`` bones inside a key segment, vectorized over them.

    Per bone: the segment's start rotation ``R0`` (n, 3, 3), end-point translations ``P0``, ``P1``
    and their tangents ``m0``, ``m1`` (n, 3), the rotation vector's end slopes ``a``, ``b`` and its
    end value ``theta`` (n, 3), the local parameter ``s`` ∈ [0, 1) and the segment's length ``dt``
    (s), scalars (one for all) or (n, 1). Translation: cubic Hermite; rotation ``R0 exp(φ(s))``, ``Ṙ = R hat(J_r φ̇)``.
    """
    (h00, h10, h01, h11), (d00, d10, d01, d11) = _hermite(s)
    p = h00 * P0 + h10 * dt * m0 + h01 * P1 + h11 * dt * m1
    dp = (d00 * P0 + d10 * dt * m0 + d01 * P1 + d11 * dt * m1) / dt
    phi = h10 * a + h01 * theta + h11 * b
    dphi = (d10 * a + d01 * theta + d11 * b) / dt
    E, Jr = _exp_and_right_jacobian(phi)
    Rt = R0 @ E
    dR = Rt @ _hat((Jr @ dphi[..., None])[..., 0])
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
            raise AnimationError(f"Rig: weights must have shape (n_bones, N) = ({nb}, {X.shape[1]}), got {W.shape}")
        for j in range(nb):
            bad = np.flatnonzero(~(W[j] >= 0))  # also catches NaN
            if bad.size:
                raise AnimationError(
                    f"Rig: negative or NaN weight of bone {self.bone_names[j]!r} at node(s) {_list(bad)}"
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
        self._sparse = _lbs.sparse_weights(W)
        self._pack_bones()

        self.bind_time = float(min(b.times[0] for b in self.bones) if bind_time is None else bind_time)
        self._bind_inverse = np.broadcast_to(np.eye(4), (nb, 4, 4)).copy()  # until the bind pose is known
        bind_R, bind_p, _, _ = self.world_transforms(self.bind_time)
        for i, bone in enumerate(self.bones):
            if bone.bind_rotation is not None:  # Bone sets both or neither
                bind_R[i], bind_p[i] = bone.bind_rotation, bone.bind_translation
        self.bind_rotations = _readonly(bind_R)
        self.bind_translations = _readonly(bind_p)
        inverse = np.zeros((len(self.bones), 4, 4))  # world(bind)⁻¹ = [[Rᵀ, −Rᵀ p], [0, 1]]
        inverse[:, :3, :3] = np.swapaxes(bind_R, -1, -2)
        inverse[:, :3, 3] = -_apply(inverse[:, :3, :3], bind_p)
        inverse[:, 3, 3] = 1.0
        self._bind_inverse = inverse
        self._transforms_cache: tuple | None = None  # what was cached is about the identity

    def _pack_bones(self):
        """What :meth:`world_transforms` reads, fixed for the rig: every bone's keys and segments
        concatenated (one fancy index per array gathers all bones at a time), bones sharing their key
        times grouped (one segment look-up per group), and the hierarchy by depth (one batched
        product per level)."""
        bones = self.bones
        n_keys = np.array([b.times.size for b in bones])
        key_start = np.r_[0, np.cumsum(n_keys)[:-1]]
        seg_start = np.r_[0, np.cumsum(np.maximum(n_keys - 1, 0))[:-1]]
        keys = ("rotations", "translations", "_trans_m")
        self._keys = tuple(np.concatenate([getattr(b, a) for b in bones]) for a in keys)
        segments = ("_rot_a", "_theta", "_rot_b")  # a bone with one key has none; it is always clamped
        self._segments = tuple(np.concatenate([getattr(b, a).reshape(-1, 3) for b in bones]) for a in segments)
        groups: list[tuple[np.ndarray, list[int]]] = []
        for i, b in enumerate(bones):
            for times, members in groups:
                if times.size == b.times.size and np.array_equal(times, b.times):
                    members.append(i)
                    break
            else:
                groups.append((b.times, [i]))
        self._time_groups = [(times, np.array(m), key_start[m], seg_start[m]) for times, m in groups]
        self._compiled_keys = (  # what the compiled kernel reads (_lbs.skinning): per bone where its keys are
            np.concatenate([b.times for b in bones]),
            key_start.astype(np.int64),
            n_keys.astype(np.int64),
            seg_start.astype(np.int64),
            np.array([-1 if p is None else p for p in self.parents], dtype=np.int64),
            *(np.ascontiguousarray(a) for a in self._keys + self._segments),
        )
        depth = [0] * len(bones)
        for i, p in enumerate(self.parents):
            depth[i] = 0 if p is None else depth[p] + 1
        levels = [np.flatnonzero(np.array(depth) == d) for d in range(max(depth) + 1)]
        self._levels = [(lv, np.array([self.parents[i] for i in lv])) for lv in levels[1:]]

    def _local_transforms(self, t: float):
        """Every bone's local transform at ``t`` and its time derivative as homogeneous matrices
        ``T = [[R, p], [0, 1]]``, ``Ṫ = [[Ṙ, ṗ], [0, 0]]`` (n_bones, 4, 4), batched over the bones."""
        R_keys, P_keys, m_keys = self._keys
        T, dT = np.zeros((len(self.bones), 4, 4)), np.zeros((len(self.bones), 4, 4))
        T[:, 3, 3] = 1.0
        moving, key, seg, s_all, dt_all = [], [], [], [], []
        for times, members, key_start, seg_start in self._time_groups:
            if t <= times[0] or t >= times[-1]:  # clamped: held at the end key, at rest
                k = 0 if t <= times[0] else times.size - 1
                T[members, :3, :3], T[members, :3, 3] = R_keys[key_start + k], P_keys[key_start + k]
                continue
            k, s, dt = _segment(times, t)
            moving.append(members)
            key.append(key_start + k)
            seg.append(seg_start + k)
            s_all.append(np.full((members.size, 1), s))
            dt_all.append(np.full((members.size, 1), dt))
        if len(moving) == 1:  # bones sharing their keys (the common rig): one s and dt for all
            i, k, g, s, dt = moving[0], key[0], seg[0], s, dt
        elif moving:
            i, k, g, s, dt = (np.concatenate(a) for a in (moving, key, seg, s_all, dt_all))
        if moving:
            a, theta, b = (x[g] for x in self._segments)
            ends = (R_keys[k], P_keys[k], P_keys[k + 1], m_keys[k], m_keys[k + 1])
            R, p, dR, dp = _segment_transforms(*ends, a, theta, b, s, dt)
            T[i, :3, :3], T[i, :3, 3], dT[i, :3, :3], dT[i, :3, 3] = R, p, dR, dp
        return T, dT

    def _world(self, t: float):
        """World transforms ``T`` and ``Ṫ`` (n_bones, 4, 4) at ``t``: ``T = T_parent T_local``."""
        return self._transforms(t)[:2]

    def _transforms(self, t: float):
        """``(T, Ṫ, S, Ṡ)`` at ``t``: world and skinning transforms (``S = T T(bind)⁻¹``), each
        (n_bones, 4, 4); compiled (``_lbs.skinning``) or, without numba, batched numpy."""
        t = _check_time(t)
        cached = getattr(self, "_transforms_cache", None)
        if cached is not None and cached[0] == t:  # positions(t) then velocities(t): evaluate the bones once
            return cached[1]
        if _lbs.skinning is not None:
            out = _lbs.skinning(t, self._compiled_keys, self._bind_inverse)
        else:
            T, dT = self._local_transforms(t)
            for i, parent in self._levels:  # one batched product per depth, parents before children
                Tp, dTp, Tl = T[parent], dT[parent], T[i]
                T[i], dT[i] = Tp @ Tl, dTp @ Tl + Tp @ dT[i]
            out = (T, dT, T @ self._bind_inverse, dT @ self._bind_inverse)
        self._transforms_cache = (t, out)
        return out

    def world_transforms(self, t: float):
        """World transforms of all bones at ``t`` (s) and their time derivatives.

        Returns ``(R, p, dR, dp)``: (n_bones, 3, 3), (n_bones, 3) m, (n_bones, 3, 3) 1/s,
        (n_bones, 3) m/s.
        """
        T, dT = self._world(t)
        return T[:, :3, :3].copy(), T[:, :3, 3].copy(), dT[:, :3, :3].copy(), dT[:, :3, 3].copy()

    def _skinning(self, t: float):
        """``(S, Ṡ)`` (n_bones, 4, 4): ``S = T(t) T(bind)⁻¹ = [[A, c], [0, 1]]``, ``Ṡ = [[Ȧ, ċ], [0, 0]]``."""
        return self._transforms(t)[2:]

    def skinning_transforms(self, t: float):
        """Skinning transforms ``world(t) ∘ world(bind)⁻¹`` and their time derivatives.

        Returns ``(A, c, dA, dc)``: (n_bones, 3, 3), (n_bones, 3) m, (n_bones, 3, 3) 1/s,
        (n_bones, 3) m/s, with a bound point moving as ``x = A X + c``.
        """
        S, dS = self._skinning(t)
        return S[:, :3, :3].copy(), S[:, :3, 3].copy(), dS[:, :3, :3].copy(), dS[:, :3, 3].copy()

    def positions(self, t):
        return _lbs.blend(self._skinning(t)[0], self._X, self._sparse, self.weights)

    def velocities(self, t):
        return _lbs.blend(self._skinning(t)[1], self._X, self._sparse, self.weights)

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
