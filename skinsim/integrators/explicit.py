"""The explicit integrator, for comparison only (docs/design.md 2.6).

Everything explicit (symplectic Euler): elastic forces, damping and the constraint forces (the flesh's
goal springs, the skin's tracking forces). With stiff tracking it needs ``dt < 2 sqrt(m / k_n)``; the
frame loop still picks the material step, so it is shown failing where the hybrid is stable.
"""

from __future__ import annotations

import numpy as np

from ..model import Layer
from ..state import Control, State
from ._common import StepInfo, finish


def step(
    model: Layer,
    state_in: State,
    state_out: State,
    control: Control,
    dt: float,
    damping_matrix=None,
    elastic_force: np.ndarray | None = None,
    gravity: np.ndarray | None = None,
) -> StepInfo:
    """Advance ``state_in`` by ``dt`` into ``state_out`` with every force explicit (arguments as hybrid.step)."""
    x, v = state_in.x, state_in.v
    v_ref = model.reference_velocity(state_in, control)
    f = model.elastic_force(x, state_in.rest) if elastic_force is None else elastic_force
    f = f - model.damping_alpha * model.mass * (v - v_ref)
    if damping_matrix is not None:
        asm = model.assembler
        f = f - asm.from_dofs(damping_matrix @ asm.to_dofs(v - v_ref))
    f = f + model.constraint_force(x, v, state_in, control)
    if gravity is not None:
        f = f + model.body_force(gravity)
    v_new = v + (dt / model.mass) * f
    finish(model, state_in, state_out, control, dt, x + dt * v_new, v_new)
    return StepInfo(dt=dt)
