"""The fully implicit integrator (the reference), docs/design.md 2.6.

Backward Euler as a minimization: with ``x̃ = x + dt v`` the next positions minimize

    Φ(y) = ½ ‖y − x̃‖²_M / dt² + E(y) + ½ (y − x − dt v_ref)ᵀ (α M + β K₀) (y − x − dt v_ref) / dt + C(y)

with ``E`` the layer's whole elastic energy (``model.elastic_energy``: the skin's hinge bending included)
and ``C`` its constraint potential (``model.constraint_potential``: the flesh's goal springs
``½ Σ k m |y − x_anim|²``; the skin's ``½ Σ k_n m (n·(y − p⁺))² + ½ Σ k_t m |T(y − a⁺)|²`` and their
damping, from :mod:`skinsim.tracking`), the model's fixed nodes held at ``model.fixed_positions`` (the
kinematic flesh nodes on the animation, the held skin vertices on their home points), by projected
Newton with a backtracking (Armijo) line search; each Newton system ``H d = −∇Φ`` with
``H = M/dt² + K_proj(y) + …`` is solved with Jacobi-CG, smoothed-aggregation AMG (pyamg, rigid-body
modes) or a sparse direct solve. It is stable at any step
but damps the ballistic motion: that difference is what the stability study shows.
"""

from __future__ import annotations

import numpy as np

from ..model import Layer
from ..state import Control, State
from ._common import StepInfo, finish
from ._newton import LINEAR_SOLVERS, SETTINGS, NewtonSettings, _solve, minimize

__all__ = ["LINEAR_SOLVERS", "SETTINGS", "NewtonSettings", "step"]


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
    """Advance ``state_in`` by ``dt`` into ``state_out`` by backward Euler; returns the Newton statistics.

    ``gravity`` (3,) m/s² adds the potential of the body force, ``−Σ model.body_force(gravity)·y``.
    """
    x, v, rest = state_in.x, state_in.v, state_in.rest
    v_ref = model.reference_velocity(state_in, control)
    y = x + dt * v
    fixed = model.fixed  # flesh: kinematic nodes; skin: vertices of inactive triangles
    if fixed.any():
        y[:, fixed] = model.fixed_positions(control)[:, fixed]
    result = minimize(
        model,
        x,
        y,
        x_tilde=x + dt * v,
        x_damp=x + dt * v_ref,  # the damping potential is centred on moving with the reference velocity
        h=dt,
        rest=rest,
        constraint=model.constraint_potential(state_in, control, dt),
        damping_matrix=damping_matrix,
        weight=None if gravity is None else model.body_force(gravity),
        settings=settings,
        solve=_solve,  # looked up here: a benchmark may time the solves by replacing implicit._solve
    )
    y = result.y
    v_new = (y - x) / dt
    finish(model, state_in, state_out, control, dt, y, v_new)
    return StepInfo(
        dt=dt,
        newton_iterations=result.newton_iterations,
        converged=result.converged,
        line_search_halvings=result.line_search_halvings,
        line_search_failed=result.line_search_failed,
        linear_failures=result.linear_failures,
    )
