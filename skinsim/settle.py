"""The static solve: a layer settled under gravity with its attachments held (docs/theory.md, "Settling").

:func:`settle` minimizes the total potential of a layer at a fixed rest state,

    Π(y) = E(y; rest) − λ Σ_a (m_a g)·y_a,   y_a = x_a(control) on the fixed nodes,

by Newton's method with a backtracking (Armijo) line search, over a load parameter λ stepped from 0 to
1 adaptively (an increment that does not converge is halved and retried from the last converged
state; one that converges lets the next one double). The Newton matrix is the projected (PSD)
Hessian plus a Levenberg–Marquardt shift ``ν M`` (falling by 10 after a full step, rising by 10 after
a cut one), solved directly: the exact Hessian of the co-rotated family has near-zero and negative
twist moduli near the rest state, and a character can hold a mechanism (the flagship's arm flesh
spins freely about the line of its kinematic bone nodes) that leaves the projected one singular. Such a
free spin (:func:`spins`: a piece of free nodes whose fixed neighbours are collinear) is turned exactly
to the angle that minimizes the load's potential before each Newton step (the elastic energy is
invariant along it, and the projected Hessian overstates its stiffness by orders). A state is settled when
the gradient on the free dofs is below ``tol`` times the whole weight of the free nodes (at every load
step: the ones before the last are only a path to it) (or,
without gravity, below ``tol`` times the larger of the initial elastic force and ``1e-12`` N), or
when a full Newton step is below ``step_tol`` times the mesh's size (what is left is round-off). The
default ``tol = 1e-5`` is what a mechanism allows: along the flagship arm's free spin the residual
torque of the sagged flesh falls only slowly (a settle to 1e-6 of the weight stalls there); a
well-held body (``tests/unit/test_gravity.py``'s hanging column) settles to 1e-10.

What it touches: the model's elastic energy, force, tangent, mass and fixed nodes (the layer contract),
nothing of a run. The frame loop uses it for ``Scene.settle()`` and a scene's ``preroll``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .model import Layer
from .state import Control

__all__ = ["SettleSettings", "SettleResult", "SettleError", "Spin", "settle", "spins"]


class SettleError(RuntimeError):
    """The static solve could not reach equilibrium; the message says at which load."""


@dataclass(frozen=True)
class SettleSettings:
    """Controls of :func:`settle`.

    ``tol``: the gradient tolerance, relative to the whole weight of the free nodes; ``step_tol``: the
    Newton step below which the force left is round-off, relative to the mesh's bounding-box diagonal;
    ``shift``: the first Levenberg–Marquardt shift, relative to the mean of diag(H)/m;
    ``max_iterations``: Newton iterations per load step; ``first_increment``, ``min_increment``: the
    first load increment and the smallest one before giving up.
    """

    tol: float = 1e-5
    step_tol: float = 1e-12
    shift: float = 1e-8
    max_iterations: int = 40
    first_increment: float = 1.0
    min_increment: float = 1.0 / 1024


@dataclass
class SettleResult:
    """What :func:`settle` found: positions ``x`` (3, N) m, the load steps and Newton iterations it took,
    the final gradient norm on the free dofs (N) and the tolerance it met."""

    x: np.ndarray
    load_steps: int
    iterations: int
    gradient_norm: float
    tolerance: float


@dataclass(frozen=True)
class Spin:
    """A free rigid rotation of the layer: the free ``nodes`` of a connected piece whose fixed
    neighbours all lie on the line through ``origin`` (3,) along the unit ``axis`` (3,).

    Turning the piece about that line moves every element it touches rigidly (their fixed nodes are on
    the line), so the elastic energy is invariant: a zero-energy mode only the load's torque holds.
    """

    nodes: np.ndarray
    origin: np.ndarray
    axis: np.ndarray


def spins(model: Layer, y: np.ndarray, rest: np.ndarray, line_tol: float = 1e-9) -> list[Spin]:
    """The layer's free spins (:class:`Spin`) at positions y (3, N): per connected piece of free nodes
    (connected through the tangent's pattern), when its fixed neighbours are two or more and collinear
    (their second principal extent below ``line_tol`` times the first)."""
    from scipy.sparse.csgraph import connected_components

    n = y.shape[1]
    K = model.tangent(y, rest, project=True).tocoo()
    graph = sp.coo_matrix((np.ones(K.nnz), (K.row // 3, K.col // 3)), shape=(n, n)).tocsr()
    fixed = model.fixed
    inner = graph[~fixed][:, ~fixed]
    count, label = connected_components(inner, directed=False)
    free_ids = np.flatnonzero(~fixed)
    out = []
    for piece in range(count):
        nodes = free_ids[label == piece]
        held = np.unique(graph[nodes].indices)
        held = held[fixed[held]]
        if held.size < 2:
            continue
        p = y[:, held]
        origin = p.mean(axis=1)
        U, sv, _ = np.linalg.svd(p - origin[:, None], full_matrices=False)
        if sv[0] > 0 and sv[1] <= line_tol * sv[0]:
            out.append(Spin(nodes, origin, U[:, 0]))
    return out


def _turn(y: np.ndarray, weight: np.ndarray, spin: Spin) -> np.ndarray:
    """y with the spin's piece turned about its line by the angle that minimizes the load's potential.

    With ``r`` the nodes' offsets from the line, ``Σ w·R(θ) r = c + P cos θ + Q sin θ`` (Rodrigues,
    ``P = Σ w·r⊥``, ``Q = Σ w·(a × r)``), largest at ``θ = atan2(Q, P)``: the exact minimum along the
    spin, since the elastic energy does not change along it.
    """
    a, nodes = spin.axis, spin.nodes
    r = y[:, nodes] - spin.origin[:, None]
    along = a @ r
    perp = r - np.outer(a, along)
    cross = np.cross(a, r, axis=0)
    w = weight[:, nodes]
    theta = float(np.arctan2(np.sum(w * cross), np.sum(w * perp)))
    out = y.copy()
    out[:, nodes] = spin.origin[:, None] + np.outer(a, along) + np.cos(theta) * perp + np.sin(theta) * cross
    return out


def _newton(model: Layer, y, rest, weight, free, tol, step_tol, settings, free_spins=()):
    """Newton with a line search on Π at one load; ``(y, iterations, gradient norm, converged)``."""
    asm = model.assembler

    def objective(y):
        return model.elastic_energy(y, rest) - float(np.sum(weight * y)), -model.elastic_force(y, rest) - weight

    value, grad = objective(y)
    mass = asm.to_dofs(np.broadcast_to(model.mass, y.shape))[free]
    shift = settings.shift
    for iteration in range(settings.max_iterations + 1):
        g = asm.to_dofs(grad)[free]
        gnorm = float(np.linalg.norm(g))
        if gnorm <= tol:
            return y, iteration, gnorm, True
        if iteration == settings.max_iterations:
            break
        if free_spins:  # the zero-energy turns first, exactly: Newton's projected Hessian overstates them
            for spin in free_spins:
                y = _turn(y, weight, spin)
            value, grad = objective(y)
            g = asm.to_dofs(grad)[free]
        H = model.tangent(y, rest, project=True).tocsc()[free][:, free]
        scale = float(np.mean(H.diagonal() / mass))
        d = spla.spsolve((H + sp.diags(shift * scale * mass)).tocsc(), -g)
        if not (np.isfinite(d).all() and float(g @ d) < 0):
            raise SettleError("settle: no descent direction")
        slope = float(g @ d)
        full = np.zeros(free.size)
        full[free] = d
        direction = asm.from_dofs(full)
        s = 1.0
        # a predicted decrease below the potential's roundoff: the line search would compare noise, so
        # the full Newton step is taken and the gradient test decides
        resolvable = -slope > 1e-12 * max(abs(value), 1e-300)
        while s >= 1e-10:
            y_try = y + s * direction
            value_try, grad_try = objective(y_try)
            if np.isfinite(value_try) and (value_try <= value + 1e-4 * s * slope or not resolvable):
                break
            s *= 0.5
        else:
            return y, iteration, gnorm, False
        # Levenberg–Marquardt: a full step lets the shift fall toward pure Newton, a cut step raises it
        shift = max(shift / 10.0, 1e-14) if s == 1.0 else min(shift * 10.0, 1e2)
        y, value, grad = y_try, value_try, grad_try
        if s == 1.0 and float(np.abs(d).max()) <= step_tol:
            # a full Newton step below the mesh's resolution: the gradient left is the force's round-off
            g = asm.to_dofs(grad)[free]
            return y, iteration + 1, float(np.linalg.norm(g)), True
    return y, settings.max_iterations, gnorm, False


def settle(
    model: Layer,
    x: np.ndarray,
    rest: np.ndarray,
    control: Control,
    gravity=(0.0, 0.0, 0.0),
    settings: SettleSettings | None = None,
) -> SettleResult:
    """The static equilibrium of ``model`` under ``gravity`` (3,) m/s² from the positions ``x`` (3, N).

    The rest state ``rest`` is held fixed, the fixed nodes sit at ``model.fixed_positions(control)``.
    Raises :class:`SettleError` when a load increment below ``settings.min_increment`` fails.
    """
    settings = settings or SettleSettings()
    asm = model.assembler
    fixed = model.fixed
    y = np.array(x, dtype=np.float64)
    if fixed.any():
        y[:, fixed] = model.fixed_positions(control)[:, fixed]
    free = asm.to_dofs(np.broadcast_to(~fixed, y.shape).astype(float)) > 0.5
    weight = model.body_force(np.asarray(gravity, dtype=np.float64))
    if not fixed.any() and np.any(weight):
        raise SettleError("settle: no fixed node holds the layer: it has no equilibrium under gravity")
    weight_norm = float(np.linalg.norm(asm.to_dofs(weight)[free]))
    f0 = float(np.linalg.norm(asm.to_dofs(model.elastic_force(y, rest))[free]))
    tol = settings.tol * (weight_norm if weight_norm > 0 else max(f0, 1e-12))
    step_tol = settings.step_tol * float(np.linalg.norm(np.ptp(model.points, axis=1)))
    free_spins = spins(model, y, rest) if weight_norm > 0 else []
    load, increment = 0.0, min(1.0, settings.first_increment) if weight_norm > 0 else 1.0
    steps = iterations = 0
    gnorm = f0
    while True:
        trial = min(1.0, load + increment)
        y_new, its, gnorm, ok = _newton(model, y, rest, trial * weight, free, tol, step_tol, settings, free_spins)
        iterations += its
        if ok:
            y, load, steps = y_new, trial, steps + 1
            if load >= 1.0:
                return SettleResult(y, steps, iterations, gnorm, tol)
            increment *= 2.0
            continue
        increment *= 0.5
        if increment < settings.min_increment:
            raise SettleError(
                f"settle: no equilibrium at load {trial:.4g} of the weight (|gradient| {gnorm:.3g} N > {tol:.3g} N) "
                f"after {steps} load steps; the last converged load was {load:.4g}"
            )
