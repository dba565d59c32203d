"""Time integrators: one interface, ``step(model, state_in, state_out, control, dt, ...) -> StepInfo``.

``model`` is any :class:`skinsim.model.Layer`: the integrators never ask which kind of layer it is.
"""

from ._common import StepInfo

__all__ = ["StepInfo"]
