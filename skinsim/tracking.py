"""Tracking of a kinematic target: per-vertex implicit passes, attachments, tracking energies.

docs/design.md 2.5 and 2.6 (step 2 of the hybrid integrator). Two independent forces bind each skin vertex to
its target, with a unit normal ``n`` at the binding (``binding.phong_normals``):

- normal, stiff, toward the binding point ``p``:
  ``f_n = -k_n (n.(x - p)) n - c_n (n.(v - v_p)) n``;
- tangential, soft, toward the home point ``a``:
  ``f_t = -k_t T (x - a) - c_t T (v - v_a)``, ``T = I - n n^T``.

The target is kinematic during the update, so backward Euler for each force alone,
``m (v+ - v) = dt f(x + dt v+, v+)``, decouples per vertex and along/across ``n``: a closed form, no linear
system. With ``p+``, ``v_p`` the binding point and its velocity at the end of the substep::

    n.v+ = [m n.v - dt k_n n.(x - p+) + dt c_n n.v_p] / (m + dt c_n + dt^2 k_n)

and the same for the tangential components with ``T``, ``a+``, ``v_a``, ``k_t``, ``c_t``. Each pass changes
only its own components of ``v``. ``x`` is the position at the *start* of the substep in every pass and the
caller sets ``x+ = x + dt v+`` once, after all velocity passes: then each pass is the exact backward-Euler
step of its force alone, and the normal pass followed by the tangential one is exact for the sum (the two
act on complementary subspaces with ``n`` frozen). As ``k_n -> inf`` the normal pass becomes an exact
projection onto the target's tangent plane at ``p+``: ``n.(x+ - p+) = 0``.

The stiffness and damping coefficients may be per-vertex arrays: a per-vertex ``k_t`` map is the
art-direction knob for the sliding response.

This module is the one place of the tracking formulas. :func:`tracking_energy_normal` and
:func:`tracking_energy_tangential` give the value, gradient and per-vertex Hessian blocks
(:func:`normal_blocks`, :func:`tangential_blocks`) of the two potentials, with ``n``, ``p``, ``a``
frozen within the step. Their damping is the same potential of the velocity: with ``v = (y − x)/dt``,
``c n nᵀ (v − v_p)`` is the gradient in ``y`` of ``E_n(y; x + dt v_p, c / dt)``. So
:func:`tracking_potential` (the fully implicit mode, the whole model as one minimization, docs/design.md
2.6) and :func:`tracking_forces` (the explicit integrator) are sums of these two functions, and the
closed-form passes above are the exact backward-Euler minimizers of the inertia plus
:func:`tracking_potential` (``tests/unit/test_tracking.py`` holds them equal).

Units: positions m, velocities m/s, masses kg, stiffness N/m, damping N s/m, time s. Layout ``(3, n)``.
Functions of arrays only: this module touches no model, state or mesh (the integrators call it).
"""

from __future__ import annotations

import numpy as np

try:  # the compiled copy of follow (a loop over the nodes: no gathered temporaries)
    from . import _tracking_kernels
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _tracking_kernels = None  # type: ignore[assignment]

__all__ = [
    "normal_pass",
    "tangential_pass",
    "apply_attachments",
    "follow",
    "tracking_energy_normal",
    "tracking_energy_tangential",
    "normal_blocks",
    "tangential_blocks",
    "tracking_potential",
    "tracking_forces",
    "block_quadratic",
]


def _dot(u, w):
    return u[0] * w[0] + u[1] * w[1] + u[2] * w[2]


def _coefficient(value, n, name, allow_inf=False):
    value = np.asarray(value, dtype=float)
    if value.ndim not in (0, 1) or (value.ndim == 1 and value.shape[0] != n):
        raise ValueError(f"{name} must be a scalar or a per-vertex array ({n},), got shape {value.shape}")
    bad = np.isnan(value) | (value < 0.0)
    if not allow_inf:
        bad = bad | np.isinf(value)
    if np.any(bad):
        allowed = "[0, inf]" if allow_inf else "[0, inf)"
        where = np.flatnonzero(np.atleast_1d(bad))[:20].tolist()
        raise ValueError(f"{name} must be in {allowed}; bad values at vertices {where}")
    return value


def _check(x, v, mass, dt):
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    if x.ndim != 2 or x.shape[0] != 3 or v.shape != x.shape:
        raise ValueError(f"x and v must be (3, n) of equal shape, got {x.shape} and {v.shape}")
    mass = np.asarray(mass, dtype=float)
    if mass.shape not in ((), (x.shape[1],)) or not np.all(mass > 0.0) or not np.all(np.isfinite(mass)):
        raise ValueError("mass must be positive and finite, a scalar or (n,) (kg)")
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be positive and finite, got {dt}")
    return x, v, mass


def _implicit_rate(m, s, offset, target_rate, k, c, dt):
    """Backward-Euler rate of one component: ``[m s - dt k offset + dt c target_rate] / (m + dt c + dt^2 k)``.

    ``k = inf`` is the exact projection ``-offset / dt``.
    """
    stiff = np.isinf(k)
    k_finite = np.where(stiff, 0.0, k)
    rate = (m * s - dt * k_finite * offset + dt * c * target_rate) / (m + dt * c + dt * dt * k_finite)
    if np.any(stiff):
        rate = np.where(stiff, -offset / dt, rate)
    return rate


def normal_pass(x, v, mass, p, v_p, n, k_n, c_n, dt):
    """Backward-Euler velocity update for the normal tracking force alone (closed form per vertex).

    ``n.v+ = [m n.v - dt k_n n.(x - p) + dt c_n n.v_p] / (m + dt c_n + dt^2 k_n)``; the tangential
    components of ``v`` are returned unchanged.

    Parameters
    ----------
    x : (3, n) float
        Positions at the start of the substep (m). Not updated: the caller sets ``x+ = x + dt v+`` after
        all velocity passes.
    v : (3, n) float
        Velocities (m/s), e.g. after the material step and any earlier pass.
    mass : (n,) or scalar float
        Lumped masses (kg), positive.
    p, v_p : (3, n) float
        Binding points at the end of the substep ``p+`` (m) and their velocities (m/s).
    n : (3, n) float
        Unit normals at the bindings (frozen within the substep).
    k_n : scalar or (n,) float in [0, inf]
        Normal stiffness (N/m); ``inf`` is an exact projection, ``n.v+ = n.(p+ - x) / dt``.
    c_n : scalar or (n,) float in [0, inf)
        Normal damping (N s/m).
    dt : float
        Substep (s).

    Returns
    -------
    (3, n) float
        New velocities (a new array; the inputs are not modified).
    """
    x, v, mass = _check(x, v, mass, dt)
    count = x.shape[1]
    k_n = _coefficient(k_n, count, "k_n", allow_inf=True)
    c_n = _coefficient(c_n, count, "c_n")
    s = _dot(n, v)
    rate = _implicit_rate(mass, s, _dot(n, x - p), _dot(n, v_p), k_n, c_n, dt)
    return v + (rate - s) * n


def tangential_pass(x, v, mass, a, v_a, n, k_t, c_t, dt):
    """Backward-Euler velocity update for the tangential tracking force alone (closed form per vertex).

    With ``T = I - n n^T``: ``T v+ = [m T v - dt k_t T (x - a) + dt c_t T v_a] / (m + dt c_t + dt^2 k_t)``;
    the normal component of ``v`` is returned unchanged.

    Parameters
    ----------
    x : (3, n) float
        Positions at the start of the substep (m); the caller sets ``x+ = x + dt v+`` after all passes.
    v : (3, n) float
        Velocities (m/s), e.g. after :func:`normal_pass`.
    mass : (n,) or scalar float
        Lumped masses (kg), positive.
    a, v_a : (3, n) float
        Home points on the target at the end of the substep ``a+`` (m) and their velocities (m/s).
    n : (3, n) float
        Unit normals at the bindings (the same as the normal pass used).
    k_t : scalar or (n,) float in [0, inf]
        Tangential stiffness (N/m), the per-vertex "sliding response"; ``inf`` snaps to the home point.
    c_t : scalar or (n,) float in [0, inf)
        Tangential damping (N s/m).
    dt : float
        Substep (s).

    Returns
    -------
    (3, n) float
        New velocities (a new array).
    """
    x, v, mass = _check(x, v, mass, dt)
    count = x.shape[1]
    k_t = _coefficient(k_t, count, "k_t", allow_inf=True)
    c_t = _coefficient(c_t, count, "c_t")
    s = _dot(n, v)
    u = v - s * n  # tangential part of v
    offset = x - a
    offset = offset - _dot(n, offset) * n
    target_rate = v_a - _dot(n, v_a) * n
    # the closed form is the same scalar formula for each tangential component
    u_new = _implicit_rate(mass, u, offset, target_rate, k_t, c_t, dt)
    return u_new + s * n


def apply_attachments(x, v, nodes, x_target, v_target):
    """Kinematic nodes follow the animation exactly: ``x[:, nodes] = x_target``, ``v[:, nodes] = v_target``.

    Modifies ``x`` and ``v`` **in place** (no allocation in the time loop) and returns them.

    Parameters
    ----------
    x, v : (3, N) float
        Positions (m) and velocities (m/s) of all nodes.
    nodes : (m,) int
        The kinematic nodes.
    x_target, v_target : (3, m) float
        Their animated positions (m) and velocities (m/s), in the order of ``nodes``.
    """
    nodes = np.asarray(nodes)
    x_target = np.asarray(x_target)
    v_target = np.asarray(v_target)
    if x_target.shape != (3, nodes.shape[0]) or v_target.shape != (3, nodes.shape[0]):
        raise ValueError(
            f"apply_attachments: targets must be (3, {nodes.shape[0]}) for {nodes.shape[0]} nodes, got "
            f"{x_target.shape} and {v_target.shape}"
        )
    x[:, nodes] = x_target
    v[:, nodes] = v_target
    return x, v


def follow(x, v, nodes, x_all, v_all):
    """:func:`apply_attachments` from the whole animated arrays: ``x[:, nodes] = x_all[:, nodes]``,
    ``v[:, nodes] = v_all[:, nodes]`` (in place; ``x_all``, ``v_all`` (3, N) like ``x``). Compiled when
    numba is there (a copy: the same numbers either way)."""
    if x_all.shape != x.shape or v_all.shape != v.shape:
        raise ValueError(f"follow: the animated arrays must be {x.shape}, got {x_all.shape} and {v_all.shape}")
    if _tracking_kernels is None:
        return apply_attachments(x, v, nodes, x_all[:, nodes], v_all[:, nodes])
    _tracking_kernels.attach(x, v, np.asarray(nodes, dtype=np.int64), x_all, v_all)
    return x, v


def tracking_energy_normal(x, p, n, k_n):
    """Normal tracking potential ``E = 1/2 k_n (n.(x - p))^2`` per vertex, with its derivatives.

    ``n`` and ``p`` are frozen within the step, so the potential is quadratic in ``x``.

    Parameters
    ----------
    x, p : (3, n) float
        Positions and binding points (m).
    n : (3, n) float
        Unit normals.
    k_n : scalar or (n,) float, finite, >= 0
        Normal stiffness (N/m).

    Returns
    -------
    energy : (n,) float
        Per-vertex energy (J).
    gradient : (3, n) float
        ``dE/dx = k_n (n.(x - p)) n`` (N).
    hessian : (3, 3, n) float
        Per-vertex block ``k_n n n^T`` (N/m), positive semidefinite.
    """
    count = np.shape(x)[1]
    k_n = _coefficient(k_n, count, "k_n")
    d = _dot(n, np.asarray(x) - p)
    energy = 0.5 * k_n * d * d
    gradient = k_n * d * n
    return energy, gradient, normal_blocks(n, k_n)


def tracking_energy_tangential(x, a, n, k_t):
    """Tangential tracking potential ``E = 1/2 k_t |T (x - a)|^2``, ``T = I - n n^T``, with derivatives.

    Parameters
    ----------
    x, a : (3, n) float
        Positions and home points (m).
    n : (3, n) float
        Unit normals (frozen within the step).
    k_t : scalar or (n,) float, finite, >= 0
        Tangential stiffness (N/m).

    Returns
    -------
    energy : (n,) float
        Per-vertex energy (J).
    gradient : (3, n) float
        ``dE/dx = k_t T (x - a)`` (N) (``T`` is a symmetric projector).
    hessian : (3, 3, n) float
        Per-vertex block ``k_t T`` (N/m), positive semidefinite.
    """
    count = np.shape(x)[1]
    k_t = _coefficient(k_t, count, "k_t")
    r = np.asarray(x) - a
    r = r - _dot(n, r) * n
    energy = 0.5 * k_t * _dot(r, r)
    gradient = k_t * r
    return energy, gradient, tangential_blocks(n, k_t)


def normal_blocks(n, k):
    """Per-vertex Hessian blocks ``k n nᵀ`` (3, 3, n) of the normal potential, N/m (``k`` scalar or (n,))."""
    return k * (n[:, None, :] * n[None, :, :])  # k (n nᵀ): exactly symmetric


def tangential_blocks(n, k):
    """Per-vertex Hessian blocks ``k (I − n nᵀ)`` (3, 3, n) of the tangential potential, N/m."""
    return k * (np.eye(3)[:, :, None] - n[:, None, :] * n[None, :, :])


def block_quadratic(x, target, blocks):
    """``½ (x − y)ᵀ B (x − y)`` per vertex (n,) J and its gradient ``B (x − y)`` (3, n) N, any blocks (3, 3, n)."""
    d = np.asarray(x) - np.asarray(target)
    Bd = np.einsum("ijn,jn->in", blocks, d)
    return 0.5 * _dot(d, Bd), Bd


def tracking_potential(y, x, dt, p, v_p, a, v_a, n, k_n, c_n, k_t, c_t):
    """The backward-Euler potential of both tracking forces and their damping over a substep.

    ``Φ(y) = E_n(y; p, k_n) + E_n(y; x + dt v_p, c_n/dt) + E_t(y; a, k_t) + E_t(y; x + dt v_a, c_t/dt)``
    (:func:`tracking_energy_normal`, :func:`tracking_energy_tangential`): its gradient at the end-of-step
    positions ``y`` is minus the tracking force at ``(y, (y − x)/dt)``.

    Parameters
    ----------
    y : (3, n) float
        Positions at the end of the substep (the unknowns), m.
    x : (3, n) float
        Positions at its start, m.
    dt : float
        Substep, s.
    p, v_p, a, v_a, n
        Binding points and their velocities, home points and theirs, unit normals (3, n), frozen.
    k_n, c_n, k_t, c_t : scalar or (n,) float, finite, >= 0
        Stiffnesses (N/m) and damping coefficients (N s/m).

    Returns
    -------
    value : float, J
    gradient : (3, n) float, N
    blocks : (3, 3, n) float, N/m — the exact per-vertex Hessian (constant: the potential is quadratic).
    """
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be positive and finite, got {dt}")
    value, grad, blocks = 0.0, 0.0, 0.0
    for energy, target, k in (
        (tracking_energy_normal, p, k_n),
        (tracking_energy_normal, x + dt * v_p, c_n / dt),
        (tracking_energy_tangential, a, k_t),
        (tracking_energy_tangential, x + dt * v_a, c_t / dt),
    ):
        e, g, h = energy(y, target, n, k)
        value += float(np.sum(e))
        grad = grad + g
        blocks = blocks + h
    return value, grad, blocks


def tracking_forces(x, v, p, v_p, a, v_a, n, k_n, c_n, k_t, c_t):
    """Both tracking forces with their damping at (x, v), explicitly, (3, n) N.

    ``f = −k_n (n.(x − p)) n − c_n (n.(v − v_p)) n − k_t T (x − a) − c_t T (v − v_a)``: minus the
    gradients of :func:`tracking_energy_normal` and :func:`tracking_energy_tangential` in x (stiffness)
    and in v (damping). Arguments as :func:`tracking_potential`.
    """
    f = -tracking_energy_normal(x, p, n, k_n)[1]
    f = f - tracking_energy_normal(v, v_p, n, c_n)[1]
    f = f - tracking_energy_tangential(x, a, n, k_t)[1]
    return f - tracking_energy_tangential(v, v_a, n, c_t)[1]
