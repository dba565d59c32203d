"""The hybrid integrator (the method; the default), DESIGN.md 2.6.

Per substep:

1. material, semi-implicit: explicit elastic forces, implicit Rayleigh damping of the velocity relative
   to the animation: ``(M + dt D)(v⁺ − v_ref) = M (v + dt M⁻¹ f_e(x) − v_ref)``;
2. tracking, fully implicit per vertex: flesh attachments (and optional goal springs); for the skin the
   normal pass then the tangential pass, each the closed-form backward Euler of its force alone;
3. ``x⁺ = x + dt v⁺``, rest retargeting, rebinding (skin).

The substep size comes from the current stiffness (``model.stable_dt``), chosen by the frame loop.
"""

from __future__ import annotations

from ..model import FleshModel
from ..state import Control, State
from ._common import finish, reference_velocity


def step(model, state_in: State, state_out: State, control: Control, dt: float, damping_matrix=None) -> None:
    """Advance ``state_in`` by ``dt`` into ``state_out``; ``control`` is the animation at ``t + dt``.

    ``damping_matrix`` is the β K part of the Rayleigh damping (reused across the substeps of a frame);
    ``None`` when β = 0.
    """
    x, v = state_in.x, state_in.v
    f = model.elastic_force(x, state_in.rest)
    v_star = v + (dt / model.mass) * f
    v_new = model.implicit_damping(v_star, reference_velocity(model, state_in, control), dt,
                                   D_beta=damping_matrix, warm=v_star)
    if isinstance(model, FleshModel):
        v_new = model.goal_pass(x, v_new, control, dt)
    else:
        v_new = model.tracking_passes(x, v_new, state_in.binding, control, dt)
    finish(model, state_in, state_out, control, dt, x + dt * v_new, v_new)
