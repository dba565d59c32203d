"""The implicit midpoint integrator (the energy-conserving implicit peer), docs/design.md 2.6.

Implicit midpoint, ``x⁺ = x + dt (v + v⁺)/2``, ``M (v⁺ − v) = dt f((x + x⁺)/2)``, written as a
minimization over the midpoint ``z = (x + x⁺)/2``: the step is ``M (z − x − h v) / h² = f(z)`` with
``h = dt/2``, backward Euler over half the step to ``z``, so ``z`` minimizes

    Φ(z) = ½ ‖z − x − h v‖²_M / h² + E(z) + ½ (z − x − h v_ref)ᵀ (α M + β K₀) (z − x − h v_ref) / h
           + ½ C(2z − x) − wᵀ z,        h = dt/2,

the backward-Euler objective of :mod:`skinsim.integrators.implicit` at ``h`` (the same projected
Newton, :func:`skinsim.integrators._newton.minimize`, the same :class:`NewtonSettings`), then
``x⁺ = 2z − x`` and ``v⁺ = 2 (x⁺ − x)/dt − v``. The elastic force and the Rayleigh damping act at the
midpoint; the constraint forces (the flesh's goal springs, the skin's tracking and its damping:
``model.constraint_potential`` over ``dt``, as backward Euler uses it) act at the end point with the
whole step's impulse, ``∇_z ½ C(2z − x) = ∇C(x⁺)``, so the tracking is the same backward-Euler
tracking as the other integrators'. Without damping and constraints the step conserves the energy of a
linear system exactly (a quadratic invariant) and the linear and angular momentum of a free body; it
is second order, A-stable but not L-stable: a mode far stiffer than ``1/dt²`` keeps its energy rather
than losing it (docs/design.md 2.6). Attachments, rest retargeting and rebinding: :func:`finish`.
"""

from __future__ import annotations

import numpy as np

from ..model import Layer
from ..state import Control, State
from ._common import StepInfo, finish
from ._newton import NewtonSettings, minimize

__all__ = ["step"]


def step(
    model: Layer,
    state_in: State,
    state_out: State,
    control: Control,
    dt: float,
    damping_matrix=None,
    settings: NewtonSettings | None = None,
    gravity: np.ndarray | None = None,
) -> StepInfo:
    """Advance ``state_in`` by ``dt`` into ``state_out`` by implicit midpoint (arguments as implicit.step).

    ``gravity`` (3,) m/s² adds the potential of the body force at the midpoint, ``−Σ model.body_force(gravity)·z``.
    """
    x, v, rest = state_in.x, state_in.v, state_in.rest
    v_ref = model.reference_velocity(state_in, control)
    h = 0.5 * dt
    z = x + h * v
    fixed = model.fixed
    if fixed.any():  # the fixed nodes' midpoint: halfway to their prescribed end positions
        z[:, fixed] = 0.5 * (x[:, fixed] + model.fixed_positions(control)[:, fixed])
    end_constraint = model.constraint_potential(state_in, control, dt)

    def constraint(z):
        """``½ C(2z − x)``: its gradient is the constraint force at the end point, its blocks twice C's."""
        value, grad, blocks = end_constraint(2.0 * z - x)
        return 0.5 * value, grad, 2.0 * blocks

    result = minimize(
        model,
        x,
        z,
        x_tilde=x + h * v,
        x_damp=x + h * v_ref,
        h=h,
        rest=rest,
        constraint=constraint,
        damping_matrix=damping_matrix,
        weight=None if gravity is None else model.body_force(gravity),
        settings=settings,
    )
    x_new = 2.0 * result.y - x
    v_new = 2.0 * (x_new - x) / dt - v
    finish(model, state_in, state_out, control, dt, x_new, v_new)
    return StepInfo(
        dt=dt,
        newton_iterations=result.newton_iterations,
        converged=result.converged,
        line_search_halvings=result.line_search_halvings,
        line_search_failed=result.line_search_failed,
        linear_failures=result.linear_failures,
    )
