"""The animation protocol and the motions that need no data: :class:`Animation`, :class:`Static`,
:class:`Procedural`, :class:`TimeScaled`; plus what every source shares.

Shared here: :class:`AnimationError`, the input checks (positions, key times, a time), and the cubic
Hermite interpolation with Catmull-Rom tangents that rigs and mesh sequences both use.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable

import numpy as np

_MAX_LISTED = 10


class AnimationError(ValueError):
    """Invalid animation input; the message names the bone, node, file, frame or parameter."""


# --------------------------------------------------------------------------------------------------
# Cubic Hermite interpolation (C¹; clamped ends)
# --------------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------------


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
        raise AnimationError(f"{name}: times must be strictly increasing; not at key(s) {(bad + 1).tolist()}")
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
            raise AnimationError(f"Procedural: callable returned shape {x.shape} at t={t}, expected {self._X.shape}")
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


class TimeShifted(Animation):
    """``animation`` started ``offset`` s later in its own time: ``x(t) = x_a(t + offset)``.

    A cache whose first frame is at time code 1001 plays from the simulation's ``t = 0`` with
    ``offset = 1001 / timeCodesPerSecond``.
    """

    def __init__(self, animation: Animation, offset: float):
        offset = float(offset)
        if not math.isfinite(offset):
            raise AnimationError(f"TimeShifted: offset must be finite (s), got {offset}")
        if not isinstance(animation, Animation):
            raise AnimationError(f"TimeShifted: expected an Animation, got {type(animation).__name__}")
        self.animation, self.offset = animation, offset

    def positions(self, t):
        return self.animation.positions(_check_time(t) + self.offset)

    def velocities(self, t):
        return self.animation.velocities(_check_time(t) + self.offset)

    @property
    def rest_positions(self):
        return self.animation.rest_positions

    @property
    def duration(self):
        return max(self.animation.duration - self.offset, 0.0)


def time_scaled(animation: Animation, speed: float) -> TimeScaled:
    """``animation`` played ``speed``× faster (``speed`` > 0); see :class:`TimeScaled`."""
    return TimeScaled(animation, speed)
