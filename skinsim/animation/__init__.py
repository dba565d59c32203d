"""The animated target over time: rigs (bones, skinning) and cached mesh sequences.

An :class:`Animation` gives, at any time ``t`` (s), the animated position ``x_anim`` (m) and velocity
``v_anim`` (m/s) of a fixed set of nodes, in scikit-fem's layout ``(3, N)`` (docs/design.md §2.4). The flesh
retargets its rest state toward ``x_anim``, attachments follow it, and skin-only scenes bind to it.
This package only describes the motion; which nodes are kinematic is the model's decision.

Sources of motion:

- :class:`Static` holds the nodes still.
- :class:`Rig` moves bones (:class:`Bone`, keyframed rigid transforms, optionally in a hierarchy) and
  skins the nodes by linear-blend skinning (LBS): ``x = Σ_b w_b (A_b(t) X + c_b(t))`` with the
  skinning transform ``(A_b, c_b) = world_b(t) ∘ world_b(bind)⁻¹``.
- :class:`MeshSequence` interpolates a cache of animated meshes (arrays, meshio files or a USD prim).
- :class:`Procedural` wraps a Python callable ``x(t)``.
- :func:`time_scaled` plays any of them faster or slower; :class:`TimeShifted` starts one later.

Interpolation is C¹ everywhere, so ``v_anim`` is continuous and the integrators never see a velocity
jump at a key. Translations and cached positions use cubic Hermite splines with Catmull-Rom tangents
(non-uniform: ``m_k = (p_{k+1} − p_{k−1}) / (t_{k+1} − t_{k−1})``) and zero tangents at the first
and last key ("clamped"), so the motion eases into the hold before the first and after the last key.
Rotations use the same construction on SO(3): on a segment ``R(t) = R_k exp(φ(t))`` with ``φ`` a
cubic Hermite curve in the rotation vector, ``φ(t_k) = 0``, ``φ(t_{k+1}) = log(R_kᵀ R_{k+1})`` (the
shortest rotation, angle ≤ π: the quaternion sign is chosen for the shortest path), and end slopes
chosen so that the body angular velocity at each key equals the Catmull-Rom average of the two
adjacent geodesic rates. ``R(t)`` is orthonormal with det +1 by construction (an exponential of a
skew matrix), and velocities are analytic: ``Ṙ = R hat(J_r(φ) φ̇)``, ``J_r`` the right Jacobian of
SO(3).

Bad input raises :class:`AnimationError` (a ``ValueError``) naming the bone, node, file, frame or
parameter at fault.

Modules (each imports only the ones listed before it): :mod:`~skinsim.animation.rotations` (SO(3)
helpers), :mod:`~skinsim.animation.base` (the protocol, :class:`Static`, :class:`Procedural`,
:class:`TimeScaled`, :class:`TimeShifted`, the checks and splines they share),
:mod:`~skinsim.animation._lbs` (the compiled linear blend over sparse weights),
:mod:`~skinsim.animation.rig` (:class:`Bone`, :class:`Rig`, :func:`smooth_weights_along_axis`),
:mod:`~skinsim.animation.sequence` (:class:`MeshSequence`), :mod:`~skinsim.animation.harmonic`
(surface weights and surface motion carried to every tet node; also imports
:mod:`skinsim.binding` and :mod:`skinsim.mesh`), :mod:`~skinsim.animation.usdskel` (a UsdSkel
character read with usd-core).
"""

from .base import Animation, AnimationError, Procedural, Static, TimeScaled, TimeShifted, time_scaled
from .rig import Bone, Rig, smooth_weights_along_axis
from .sequence import MeshSequence

__all__ = [
    "AnimationError",
    "Animation",
    "Static",
    "Bone",
    "Rig",
    "smooth_weights_along_axis",
    "MeshSequence",
    "Procedural",
    "TimeScaled",
    "TimeShifted",
    "time_scaled",
]
