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
from .rotations import _exp_so3, _hat, _log_so3, _quat_to_matrix, _right_jacobian, _right_jacobian_inv

_ROTATION_TOL = 1e-6
_WEIGHT_SUM_TOL = 1e-6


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
        for i, (bone, parent) in enumerate(zip(self.bones, self.parents, strict=True)):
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
