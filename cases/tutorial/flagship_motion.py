"""The flagship's motion: its skeleton and the keyframed crouch, jump, hard landing and twist.

Moved out of :mod:`skinsim.cases.tutorial.flagship` (which re-exports these names); the maths is in
that module's docstring ("Motion"). Touches nothing.
"""

from __future__ import annotations

import numpy as np

from skinsim.animation import Animation, Bone, Rig, smooth_weights_along_axis

# Skeleton (m): the spine joints and the shoulder, in the bind pose (z up).
SPINE_JOINTS = (0.30, 0.55)  # pelvis|belly and belly|chest joints, z
SPINE_BLEND = 0.35  # smoothstep width of the LBS blends across each joint
PELVIS_ORIGIN = (0.0, 0.0, 0.15)
SHOULDER = (0.25, 0.0, 0.62)  # shoulder pivot; the arm's inner cap is buried in the torso

# Motion (s, m, rad), before ``speed``.
G = 9.81
TAKEOFF_SPEED = 2.2
TAKEOFF_TIME = 0.75
FLIGHT_TIME = 2.0 * TAKEOFF_SPEED / G
LANDING_TIME = TAKEOFF_TIME + FLIGHT_TIME  # 1.20 s
STOP_TIME = 0.08  # the hard landing: 2.2 m/s → 0 in 80 ms
SQUASH = 0.12
TWIST_START, TWIST_END, TWIST = 1.95, 2.25, 0.6
KEY_RATE = 120.0  # bone keys per second (sampled from the curves)


def _hermite_curve(knots):
    """A C² piecewise quintic through ``knots`` = [(t, value, slope, curvature), ...] (curvature = the
    second derivative; 0 if left out), held constant outside. A quintic Hermite piece reproduces any
    polynomial up to degree 5, so a piece with matching end data is an exact parabola."""
    knots = [tuple(k) + (0.0,) * (4 - len(k)) for k in knots]
    T, V, M, A = (np.array([k[i] for k in knots], float) for i in range(4))

    def curve(t):
        t = np.asarray(t, float)
        k = np.clip(np.searchsorted(T, t, side="right") - 1, 0, len(T) - 2)
        h = T[k + 1] - T[k]
        s = np.clip((t - T[k]) / h, 0.0, 1.0)
        s3, s4, s5 = s**3, s**4, s**5
        return (
            (1 - 10 * s3 + 15 * s4 - 6 * s5) * V[k]
            + (s - 6 * s3 + 8 * s4 - 3 * s5) * h * M[k]
            + (0.5 * s * s - 1.5 * s3 + 1.5 * s4 - 0.5 * s5) * h * h * A[k]
            + (0.5 * s3 - s4 + 0.5 * s5) * h * h * A[k + 1]
            + (-4 * s3 + 7 * s4 - 3 * s5) * h * M[k + 1]
            + (10 * s3 - 15 * s4 + 6 * s5) * V[k + 1]
        )

    return curve


def motion_curves(end: float):
    """The animation's channels as functions of time (s): pelvis height (m), belly lean, arm swing
    and chest twist (rad). C² quintic pieces: the push-off eases into the flight (its
    acceleration reaches −g at take-off), the flight is an exact parabola, and the landing stops the
    fall within ``STOP_TIME``: the one abrupt event, by design."""
    tl, ts = LANDING_TIME, LANDING_TIME + STOP_TIME
    v0 = TAKEOFF_SPEED
    end = max(end, TWIST_END + 0.1)
    height = _hermite_curve(
        [
            (0.0, 0.0),
            (0.2, 0.0),
            (0.6, -SQUASH),
            (TAKEOFF_TIME, 0.0, v0, -G),
            (tl, 0.0, -v0, -G),
            (ts, -SQUASH),
            (tl + 0.55, 0.0),
            (end, 0.0),
        ]
    )
    lean = _hermite_curve(
        [
            (0.0, 0.0),
            (0.2, 0.0),
            (0.6, 0.25),
            (TAKEOFF_TIME + 0.05, -0.1),
            (1.05, 0.0),
            (tl, 0.0),
            (tl + 0.15, 0.2),
            (tl + 0.6, 0.0),
            (end, 0.0),
        ]
    )
    swing = _hermite_curve(
        [
            (0.0, 0.0),
            (0.2, 0.0),
            (0.6, 0.35),
            (TAKEOFF_TIME + 0.15, -0.35),
            (1.1, -0.3),
            (tl + 0.12, 0.35),
            (tl + 0.6, 0.5),
            (end, 0.5),
        ]
    )
    twist = _hermite_curve([(0.0, 0.0), (1.75, 0.0), (TWIST_START, -0.15), (TWIST_END, TWIST), (end, TWIST)])
    return {"height": height, "lean": lean, "swing": swing, "twist": twist}


def _rot(axis: int, angles):
    c, s = np.cos(angles), np.sin(angles)
    R = np.zeros(np.shape(angles) + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., i, j], R[..., j, i], R[..., j, j] = c, -s, s, c
    return R


def rig(points: np.ndarray, n_torso: int, duration: float) -> Rig:
    """Pelvis (root: height) → belly (lean about x) → chest (twist about z) → arm (swing about y).

    Bone keys are the curves of :func:`motion_curves` sampled at ``KEY_RATE``; the rig's C¹
    Catmull-Rom interpolation of these dense keys follows the curves closely.
    """
    curves = motion_curves(duration)
    end = max(duration, TWIST_END + 0.1)
    times = np.arange(0.0, end + 0.5 / KEY_RATE, 1.0 / KEY_RATE)
    n = times.size
    j1, j2 = SPINE_JOINTS
    pelvis_origin = np.asarray(PELVIS_ORIGIN)
    pelvis = Bone(
        "pelvis",
        times,
        translations=pelvis_origin + np.stack([np.zeros(n), np.zeros(n), curves["height"](times)], axis=1),
    )
    belly = Bone(
        "belly",
        times,
        rotations=_rot(0, curves["lean"](times)),
        translations=np.tile([0.0, 0.0, j1 - pelvis_origin[2]], (n, 1)),
        parent="pelvis",
    )
    chest = Bone(
        "chest",
        times,
        rotations=_rot(2, curves["twist"](times)),
        translations=np.tile([0.0, 0.0, j2 - j1], (n, 1)),
        parent="belly",
    )
    arm = Bone(
        "arm",
        times,
        rotations=_rot(1, curves["swing"](times)),
        translations=np.tile([SHOULDER[0], SHOULDER[1], SHOULDER[2] - j2], (n, 1)),
        parent="chest",
    )
    N = points.shape[1]
    weights = np.zeros((4, N))
    weights[:3, :n_torso] = smooth_weights_along_axis(
        points[:, :n_torso], list(SPINE_JOINTS), 2, blend_width=SPINE_BLEND
    )
    weights[3, n_torso:] = 1.0
    return Rig([pelvis, belly, chest, arm], weights, points, bind_time=0.0)


class _Shifted(Animation):
    """``animation`` started at ``t0``: ``x(t) = x_a(t0 + t)`` (a window of a longer motion)."""

    def __init__(self, animation: Animation, t0: float):
        self.animation, self.t0 = animation, float(t0)

    def positions(self, t):
        return self.animation.positions(self.t0 + t)

    def velocities(self, t):
        return self.animation.velocities(self.t0 + t)

    @property
    def rest_positions(self):
        return self.animation.rest_positions

    @property
    def duration(self):
        return max(self.animation.duration - self.t0, 0.0)
