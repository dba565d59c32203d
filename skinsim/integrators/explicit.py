"""The explicit integrator, for comparison only (DESIGN.md 2.6).

Everything explicit (symplectic Euler): elastic forces, damping and, for the skin, the tracking forces.
With stiff tracking it needs ``dt < 2 sqrt(m / k_n)``; the frame loop still picks the material step, so
it is shown failing where the hybrid is stable.
"""

from __future__ import annotations

import numpy as np

from ..model import FleshModel
from ..state import Control, State
from ._common import finish, reference_velocity


def step(model, state_in: State, state_out: State, control: Control, dt: float, damping_matrix=None) -> None:
    """Advance ``state_in`` by ``dt`` into ``state_out`` with every force explicit."""
    x, v = state_in.x, state_in.v
    v_ref = reference_velocity(model, state_in, control)
    f = model.elastic_force(x, state_in.rest) - model.damping_alpha * model.mass * (v - v_ref)
    if damping_matrix is not None:
        asm = model.assembler
        f = f - asm.from_dofs(damping_matrix @ asm.to_dofs(v - v_ref))
    if isinstance(model, FleshModel):
        k = model.goal_stiffness * model.mass
        f = f - k * (x - control.x_anim)
    else:
        f = f + model.tracking_forces(x, v, state_in.binding, control)
    v_new = v + (dt / model.mass) * f
    finish(model, state_in, state_out, control, dt, x + dt * v_new, v_new)
