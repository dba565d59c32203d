"""scikit-fem weak forms of skinsim (importable as ``skinsim.forms``; never as bare ``forms``).

Thin forms fed precomputed material fields (docs/design.md §3), for flesh tets and skin membranes alike,
on bases from :mod:`skinsim.mapping` (the unknown is the current position, ``grad(x) = F``):

- :mod:`.elasticity`: ``internal_force`` (``∂E/∂x``, field ``P``), ``tangent_stiffness``
  (``∂²E/∂x²``, field ``A``) and the array-taking wrappers ``assemble_force``/``assemble_tangent``;
- :mod:`.mass`: ``mass(density)`` (consistent), ``lumped_mass(basis, density)`` (row sums),
  ``hrz_lumped_mass(basis, density)`` (HRZ: positive for P2);
- :mod:`.damping`: ``rayleigh_damping(M, K, alpha, beta)``, ``rayleigh(alpha, beta, density)``;
- :mod:`.tracking`: the nodal tracking energies of :mod:`skinsim.tracking` as dof-vector gradients and
  block-diagonal sparse Hessians (thin wrappers; the formulas live there).
"""

from .damping import rayleigh, rayleigh_damping
from .elasticity import assemble_force, assemble_tangent, internal_force, quadrature_field, tangent_stiffness
from .mass import hrz_lumped_mass, lumped_mass, mass
from .tracking import normal_blocks, tangential_blocks, tracking_energy, tracking_gradient, tracking_hessian

__all__ = [
    "internal_force",
    "tangent_stiffness",
    "assemble_force",
    "assemble_tangent",
    "quadrature_field",
    "mass",
    "lumped_mass",
    "hrz_lumped_mass",
    "rayleigh_damping",
    "rayleigh",
    "normal_blocks",
    "tangential_blocks",
    "tracking_energy",
    "tracking_gradient",
    "tracking_hessian",
]
