"""Projected Newton for the implicit steps' objectives (backward Euler, implicit midpoint).

Both implicit integrators minimize the same kind of objective over a layer's free dofs,

    Φ(y) = ½ ‖y − x̃‖²_M / h² + E(y) + ½ (y − x_d)ᵀ (α M + β K₀) (y − x_d) / h + C(y) − wᵀ y

(``h`` the step the inertia and the damping see, ``x̃`` the inertial prediction, ``x_d`` the centre
of the damping, ``C`` the constraint potential, ``w`` the weight); :func:`minimize` is its Newton
loop: a backtracking (Armijo) line search, each system ``H d = −∇Φ`` with ``H = M/h² + K_proj(y) + …``
solved with Jacobi-CG, smoothed-aggregation AMG (pyamg, rigid-body modes) or a sparse direct solve
(:class:`NewtonSettings`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..model import Layer

LINEAR_SOLVERS = ("cg", "amg", "direct")


@dataclass
class NewtonSettings:
    """Projected Newton controls.

    A substep has converged when the gradient falls below ``tol`` relative to the larger of its
    initial value and the inertial scale, or when the Newton step is below ``step_tol`` times the
    mesh's size (its bounding-box diagonal), or when the decrease the step predicts is below what
    the objective can resolve in floating point (``roundoff`` relative to its value): past those
    points a line search compares numbers that differ in roundoff only, and further iterations
    would move nothing.

    ``linear_solver`` solves each Newton system: ``'cg'`` (Jacobi-preconditioned CG, ``cg_rtol``,
    ``cg_maxiter``), ``'amg'`` (CG preconditioned by pyamg's smoothed aggregation with the rigid-body
    modes, the same tolerances) or ``'direct'`` (sparse LU); another name is refused here, naming it.
    A scene chooses them with ``Scene.newton``.
    """

    tol: float = 1e-6
    step_tol: float = 1e-9
    roundoff: float = 1e-12
    max_iterations: int = 30
    linear_solver: Literal["cg", "amg", "direct"] = "cg"
    cg_rtol: float = 1e-6  # also the AMG-preconditioned CG's relative tolerance
    cg_maxiter: int = 500

    def __post_init__(self):
        if self.linear_solver not in LINEAR_SOLVERS:
            raise ValueError(
                f"NewtonSettings.linear_solver: expected one of {LINEAR_SOLVERS}, got {self.linear_solver!r}"
            )
        for name, value in (
            ("tol", self.tol),
            ("step_tol", self.step_tol),
            ("roundoff", self.roundoff),
            ("cg_rtol", self.cg_rtol),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"NewtonSettings.{name}: must be finite and > 0, got {value!r}")
        for name, value, least in (("max_iterations", self.max_iterations, 0), ("cg_maxiter", self.cg_maxiter, 1)):
            if int(value) != value or value < least:
                raise ValueError(f"NewtonSettings.{name}: must be an integer >= {least}, got {value!r}")


SETTINGS = NewtonSettings()


def _rigid_modes(x: np.ndarray, asm) -> np.ndarray:
    """Six rigid-body modes (3 translations, 3 rotations) in the assembler's dof order, for AMG."""
    c = x - x.mean(axis=1, keepdims=True)
    modes = []
    for i in range(3):
        t = np.zeros_like(x)
        t[i] = 1.0
        modes.append(asm.to_dofs(t))
    for axis in np.eye(3):
        modes.append(asm.to_dofs(np.cross(axis[:, None], c, axis=0)))
    return np.stack(modes, axis=1)


def _solve(H: sp.csr_matrix, rhs: np.ndarray, settings: NewtonSettings, modes=None) -> tuple[np.ndarray, bool]:
    """``(d, converged)``: ``H d = rhs`` by the chosen solver; ``converged`` is False when the
    iterative solver stopped at its iteration cap above its tolerance (``d`` is then inexact but
    still used: the line search guards the Newton step)."""
    if settings.linear_solver == "direct":
        d = spla.spsolve(H.tocsc(), rhs)
        return d, bool(np.isfinite(d).all())
    if settings.linear_solver == "amg":
        import pyamg

        ml = pyamg.smoothed_aggregation_solver(H, B=modes, coarse_solver="splu")
        residuals: list[float] = []
        d = ml.solve(rhs, tol=settings.cg_rtol, accel="cg", maxiter=settings.cg_maxiter, residuals=residuals)
        r0 = max(float(np.linalg.norm(rhs)), 1e-300)
        return d, bool(residuals and residuals[-1] <= settings.cg_rtol * r0 * (1 + 1e-6))
    diag = H.diagonal()
    precond = spla.LinearOperator(H.shape, matvec=lambda r: r / diag)
    d, info = spla.cg(H, rhs, rtol=settings.cg_rtol, atol=0.0, maxiter=settings.cg_maxiter, M=precond)
    return d, info == 0


@dataclass
class NewtonResult:
    """The minimizer and the Newton statistics (:class:`skinsim.integrators.StepInfo`'s fields)."""

    y: np.ndarray
    newton_iterations: int
    converged: bool
    line_search_halvings: int
    line_search_failed: bool
    linear_failures: int


def minimize(
    model: Layer,
    x: np.ndarray,
    y: np.ndarray,
    x_tilde: np.ndarray,
    x_damp: np.ndarray,
    h: float,
    rest: np.ndarray,
    constraint: Callable,
    damping_matrix=None,
    weight: np.ndarray | None = None,
    settings: NewtonSettings | None = None,
    solve: Callable = _solve,
) -> NewtonResult:
    """Minimize Φ (the module's docstring) from ``y`` (its fixed nodes, ``model.fixed``, already in
    place and held there) by projected Newton; ``x`` (3, N) m is the step's start (the AMG's
    rigid-body modes are built on it).

    ``constraint(y) -> (value, gradient (3, N), 3×3 blocks (3, 3, N))`` is C; ``damping_matrix`` the
    β K₀ part of the damping (None: none); ``weight`` (3, N) N the body force (None: none);
    ``solve(H, rhs, settings, modes) -> (d, converged)`` the linear solver (:func:`_solve`).
    """
    settings = settings or SETTINGS
    asm = model.assembler
    fixed = model.fixed
    m3 = np.broadcast_to(model.mass, y.shape)
    alpha = model.damping_alpha
    free_dofs = asm.to_dofs(np.broadcast_to(~fixed, y.shape).astype(float)) > 0.5

    def nodal_terms(y):
        """Value, gradient (3, N) and 3×3 blocks of the inertia, α-damping and constraint terms."""
        dy = y - x_tilde
        dd = y - x_damp
        value = 0.5 * np.sum(m3 * dy * dy) / h**2 + 0.5 * alpha * np.sum(m3 * dd * dd) / h
        grad = m3 * dy / h**2 + alpha * m3 * dd / h
        scale = model.mass * (1.0 / h**2 + alpha / h)
        blocks = scale[None, None, :] * np.eye(3)[:, :, None]
        c_value, c_grad, c_blocks = constraint(y)
        if weight is not None:
            value -= float(np.sum(weight * y))
            grad = grad - weight
        return value + c_value, grad + c_grad, blocks + c_blocks

    def block_matrix(blocks):
        """Per-node 3×3 blocks (3, 3, N) → a block-diagonal CSR matrix in the dof order 3 n + c."""
        n = blocks.shape[2]
        dof = 3 * np.arange(n)[None, :] + np.arange(3)[:, None]  # dof of (component i, node a)
        rows = np.broadcast_to(dof[:, None, :], (3, 3, n)).ravel()
        cols = np.broadcast_to(dof[None, :, :], (3, 3, n)).ravel()
        return sp.csr_matrix((blocks.ravel(), (rows, cols)), shape=(3 * n, 3 * n))

    def objective(y):
        value, grad, blocks = nodal_terms(y)
        value += model.elastic_energy(y, rest)
        grad = grad - model.elastic_force(y, rest)
        if damping_matrix is not None:
            dd = asm.to_dofs(y - x_damp)
            Dd = damping_matrix @ dd
            value += 0.5 * float(dd @ Dd) / h
            grad = grad + asm.from_dofs(Dd) / h
        return value, grad, blocks

    value, grad, blocks = objective(y)
    g_scale = np.sqrt(np.sum(model.mass)) * 1.0  # normalizes the gradient to an acceleration-like scale
    lo, hi = model.points.min(axis=1), model.points.max(axis=1)
    step_tol = settings.step_tol * max(float(np.linalg.norm(hi - lo)), 1e-300)
    modes = _rigid_modes(x, asm)[free_dofs] if settings.linear_solver == "amg" else None
    iterations = halvings = linear_failures = 0
    converged = line_search_failed = False
    g0 = None
    while True:
        g = asm.to_dofs(grad)[free_dofs]
        gnorm = float(np.linalg.norm(g))
        if g0 is None:
            g0 = max(gnorm, 1e-300)
        if gnorm <= settings.tol * max(g0, g_scale * 1e-3) or gnorm == 0.0:
            converged = True
            break
        if iterations == settings.max_iterations:
            break
        H = model.tangent(y, rest, project=True) + block_matrix(blocks)
        if damping_matrix is not None:
            H = H + damping_matrix / h
        H = H.tocsr()[free_dofs][:, free_dofs]
        d_free, solved = solve(H, -g, settings, modes)
        linear_failures += not solved
        d = np.zeros(free_dofs.size)
        d[free_dofs] = d_free
        d = asm.from_dofs(d)
        slope = float(g @ d_free)
        newton = slope < 0
        if not newton:  # not a descent direction (inexact CG): fall back to steepest descent
            d = -asm.from_dofs(np.where(free_dofs, asm.to_dofs(grad), 0.0))
            slope = -(gnorm**2)
        iterations += 1
        if newton and (float(np.abs(d).max()) <= step_tol or -slope <= settings.roundoff * max(abs(value), 1e-300)):
            # the Newton step is below the mesh's resolution, or its predicted decrease below the
            # objective's roundoff: take it and stop (a line search here would compare noise).
            # Not for the steepest-descent fallback: its length is a force, not a displacement.
            y = y + d
            converged = True
            break
        s = 1.0
        while True:
            y_try = y + s * d
            value_try, grad_try, blocks_try = objective(y_try)
            if np.isfinite(value_try) and value_try <= value + 1e-4 * s * slope:
                break
            s *= 0.5
            halvings += 1
            if s < 1e-8:
                break
        if s < 1e-8:  # no decrease along d: keep the last iterate (never accept a rise)
            line_search_failed = True
            break
        y, value, grad, blocks = y_try, value_try, grad_try, blocks_try
    return NewtonResult(y, iterations, converged, halvings, line_search_failed, linear_failures)
