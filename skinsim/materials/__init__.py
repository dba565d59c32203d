"""Constitutive models: energy density, first Piola–Kirchhoff stress, (projected) tangent, wave modulus.

Every model here is isotropic and *separable* in the principal stretches ``σ`` of the deformation
gradient (docs/design.md 2.2–2.3)::

    Ψ(σ) = Σ_i f(σ_i) + g(J),        J = Π_i σ_i

so the base class :class:`Material` does the diagonal-space algebra once (gradient, Hessian, the pair
blocks of the tangent, the rotation back to ``F`` space, the definiteness projection) and a model only
gives ``f, f', f''`` and ``g, g', g''``. The stretches come from the invertible SVD of
:mod:`skinsim.diagonalize` (the last one negative for an inverted tet), so every model is defined for
inverted elements without clamping.

"Biphasic" here means **two stiffness phases**: a soft phase for natural secondary motion and a stiff
phase that switches on, smoothly (C²), once a principal stretch or the volume ratio moves past a
threshold, in tension and in compression (Kautzman, Chong, Coleman, SIGGRAPH 2012). It does *not* mean
the solid–fluid mixture theory that the word denotes in biomechanics.

Layout (docs/architecture.md): ``F`` is ``(3, dim, ...)`` with the matrix indices leading (as
``skfem.helpers.grad`` gives it), ``dim = 3`` for tets and ``dim = 2`` for membranes (a 3×2 ``F``
from a triangle's rest frame). Outputs keep the batch shape ``...``. Nothing loops over elements in
Python. Units are SI; membrane moduli are per unit rest area (thickness included, N/m).

Modules (each imports only the ones listed before it): :mod:`~skinsim.materials.base` (:class:`Material`,
:class:`MaterialError`, :func:`lame`, :func:`lame_plane_stress`, :func:`hinge`, the biphasic defaults
``STRETCH_THRESHOLD``, ``VOLUME_THRESHOLD``, ``STIFFENING``, ``TRANSITION_WIDTH``),
:mod:`~skinsim.materials.phases` (the soft and stiff phases), :mod:`~skinsim.materials.volumetric` (the
tet models), :mod:`~skinsim.materials.membrane` (the skin models).

Tangent (Teran et al. 2005; Kim and Eberle, Dynamic Deformables): with ``F = U Σ Vᵀ``, ``∂P/∂F`` in
the frame ``Uᵀ dF V`` splits into the ``dim × dim`` block ``∂²Ψ/∂σ²`` on the diagonal entries and, for
each pair ``(i, j)``, a 2×2 block on the entries ``(i, j), (j, i)`` with eigenvalues
``(ψi − ψj)/(σi − σj)`` on the symmetric mode ``(e_ij + e_ji)/√2`` and ``(ψi + ψj)/(σi + σj)`` on the
antisymmetric (rotational) mode ``(e_ij − e_ji)/√2``. The separable form gives both without
cancellation. A membrane also has two out-of-plane modes ``n ⊗ V_j`` (``n`` the deformed normal) with
eigenvalue ``ψj/σj`` (the 3D pair formula with ``σ3 = ψ3 = 0``): a membrane in tension resists
transverse motion like a string, one in compression does not, and the projection clamps it to zero.
"""

from .base import (
    STIFFENING,
    STRETCH_THRESHOLD,
    TRANSITION_WIDTH,
    VOLUME_THRESHOLD,
    Material,
    MaterialError,
    hinge,
    lame,
    lame_plane_stress,
)
from .membrane import MembraneBiphasic, MembraneCorotatedLinear
from .phases import _StiffPhase as _StiffPhase  # the assembler asks whether a material has a stiff phase
from .volumetric import Biphasic, BiphasicStableNeoHookean, CorotatedLinear, StableNeoHookean

__all__ = [
    "MaterialError",
    "Material",
    "CorotatedLinear",
    "Biphasic",
    "StableNeoHookean",
    "BiphasicStableNeoHookean",
    "MembraneCorotatedLinear",
    "MembraneBiphasic",
    "hinge",
    "lame",
    "lame_plane_stress",
    "STRETCH_THRESHOLD",
    "VOLUME_THRESHOLD",
    "STIFFENING",
    "TRANSITION_WIDTH",
]
