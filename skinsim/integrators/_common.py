"""What the integrators share: writing a substep's result into ``state_out``."""

from __future__ import annotations

import numpy as np

from ..model import FleshModel, SkinModel
from ..state import Control, State


def finish(model, state_in: State, state_out: State, control: Control, dt: float,
           x_new: np.ndarray, v_new: np.ndarray) -> None:
    """Attachments, rest retargeting and (skin) rebinding, then write the substep into ``state_out``.

    Attachments: the flesh's kinematic nodes onto the animation, the skin's held vertices (those of
    inactive triangles) onto their home points on the target.

    Rest retargeting and rebinding come after the material and tracking updates of the substep
    (DESIGN.md 2.6, step 3).
    """
    model.apply_attachments(x_new, v_new, control)  # skin: held vertices onto their home points
    if isinstance(model, FleshModel):
        binding = None
    else:
        binding = model.rebind(x_new, state_in.binding, control)
    rest_new = model.retarget(state_in.rest, control, dt, x=x_new) if isinstance(model, FleshModel) \
        else model.retarget(state_in.rest, control, dt)
    state_out.t = float(state_in.t + dt)
    state_out.x = x_new
    state_out.v = v_new
    state_out.rest = rest_new
    state_out.binding = binding


def reference_velocity(model, state_in: State, control: Control) -> np.ndarray:
    """The velocity damping is measured against: the animation's (flesh), the binding point's (skin)."""
    if isinstance(model, SkinModel):
        return state_in.binding.velocities(control.target_velocities, model.target_triangles)
    return control.v_anim
