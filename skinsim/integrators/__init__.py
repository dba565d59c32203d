"""Time integrators: one interface, ``step(model, state_in, state_out, control, dt, ...) -> StepInfo``.

``model`` is any :class:`skinsim.model.Layer`: the integrators never ask which kind of layer it is.
"""

from typing import Literal, get_args

from ._common import StepInfo

#: An integrator's name (the cases' ``Params.integrator``, the scene file's key, the command line's
#: choices): the hybrid (the method), the two implicit ones (backward Euler, implicit midpoint), explicit.
IntegratorName = Literal["hybrid", "implicit", "midpoint", "explicit"]
INTEGRATOR_NAMES: tuple[str, ...] = get_args(IntegratorName)
#: The integrators that step ``dt_max`` (a frame by default) instead of the model's stable step.
FIXED_STEP = frozenset({"implicit", "midpoint"})

__all__ = ["StepInfo", "IntegratorName", "INTEGRATOR_NAMES", "FIXED_STEP"]
