"""The hybrid integrator (the method; the default), docs/design.md 2.6.

Per substep:

1. material, semi-implicit: explicit elastic forces, implicit Rayleigh damping of the velocity relative
   to the animation: ``(M + dt D)(v⁺ − v_ref) = M (v* − v_ref)``, ``v* = model.material_step(...)``
   = ``v + dt M⁻¹ f_e(x)`` (a skin with ``membrane_step = "semi-implicit"``: the linearized backward
   Euler of its elastic force, :mod:`skinsim.model.membrane_step`, to step past the membrane's CFL);
2. constraints, fully implicit per node (``model.constraint_pass``): the flesh's optional goal springs;
   for the skin the normal pass then the tangential pass, each the closed-form backward Euler of its
   force alone;
3. ``x⁺ = x + dt v⁺``, attachments, rest retargeting, rebinding (skin).

The substep size comes from the current stiffness (``model.stable_dt``), chosen by the frame loop.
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
    """Advance ``state_in`` by ``dt`` into ``state_out``; ``control`` is the animation at ``t + dt``.

    ``damping_matrix`` is the β K part of the Rayleigh damping (reused across the substeps of a frame);
    ``None`` when β = 0. ``elastic_force`` is ``model.elastic_force(state_in.x, state_in.rest)`` when
    the caller has it already (``model.stable_dt`` computes it); computed here otherwise. ``gravity``
    (3,) m/s² adds the body force ``model.body_force(gravity)`` to the explicit force (None: none).
    """
    x, v = state_in.x, state_in.v
    f = model.elastic_force(x, state_in.rest) if elastic_force is None else elastic_force
    if gravity is not None:
        f = f + model.body_force(gravity)
    v_star = model.material_step(x, v, state_in.rest, f, dt)
    v_new = model.implicit_damping(
        v_star, model.reference_velocity(state_in, control), dt, D_beta=damping_matrix, warm=v_star
    )
    v_new = model.constraint_pass(x, v_new, state_in, control, dt)
    finish(model, state_in, state_out, control, dt, x + dt * v_new, v_new)
    return StepInfo(dt=dt)
