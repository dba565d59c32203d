"""What the integrators share: the substep's report (:class:`StepInfo`) and writing its result.

The integrators hold the model through the layer contract (:class:`skinsim.model.Layer`) only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import Layer
from ..state import Control, State


@dataclass
class StepInfo:
    """What one substep reports (every integrator's ``step`` returns one).

    Attributes
    ----------
    dt : float
        The substep taken, s.
    newton_iterations : int or None
        Newton iterations (the implicit integrator); None for the integrators that do not iterate.
    converged : bool
        The Newton stop was reached (always True for the non-iterating integrators).
    line_search_halvings : int
        Step halvings of the backtracking line search, summed over the iterations.
    line_search_failed : bool
        No step along the last direction decreased the objective (the last iterate was kept).
    linear_failures : int
        Newton systems the linear solver did not solve to its tolerance.
    """

    dt: float
    newton_iterations: int | None = None
    converged: bool = True
    line_search_halvings: int = 0
    line_search_failed: bool = False
    linear_failures: int = 0


def finish(model: Layer, state_in: State, state_out: State, control: Control, dt: float,
           x_new: np.ndarray, v_new: np.ndarray) -> None:
    """Attachments, rest retargeting and rebinding, then write the substep into ``state_out``.

    Attachments: the model's fixed nodes onto their prescribed positions (the flesh's kinematic nodes
    onto the animation, the skin's held vertices onto their home points on the target).

    Rest retargeting and rebinding come after the material and tracking updates of the substep
    (docs/design.md 2.6, step 3).
    """
    model.apply_attachments(x_new, v_new, control)
    binding = model.rebind(x_new, state_in.binding, control)
    rest_new = model.retarget(state_in.rest, control, dt, x=x_new)
    state_out.t = float(state_in.t + dt)
    state_out.x = x_new
    state_out.v = v_new
    state_out.rest = rest_new
    state_out.binding = binding
