"""Models: what is fixed for a run (meshes, materials, masses, attachments, maps), one per layer.

``FleshModel`` (:mod:`.flesh`) is the tetrahedral flesh that tracks an animation by rest-state
retargeting (docs/design.md 2.4); ``SkinModel`` (:mod:`.skin`) is the triangle membrane bound to a target
surface (docs/design.md 2.5). Both implement the one contract :class:`Layer` (:mod:`.base`) through which the
integrators in ``skinsim.integrators`` and the frame loop hold them: a model owns the physics of its
layer (elastic forces, its constraint, attachments, retargeting, the stable step); the integrators only
order these pieces in time. A model keeps no per-run state: what changes lives in ``State``.
"""

from .base import Layer, LayerBase, ModelError, Potential
from .flesh import FleshModel
from .skin import SkinModel

__all__ = ["Layer", "LayerBase", "ModelError", "Potential", "FleshModel", "SkinModel"]
