"""Consistent and lumped mass of flesh (tets) and skin (membrane) as skfem forms.

On a basis from :mod:`skinsim.mapping` the weights ``dx`` are rest measures (volume for tets, area
for triangles), so ``density`` is a volume density (kg/m³) for flesh and an areal density (kg/m²,
density × thickness) for skin.
"""

from __future__ import annotations

import numpy as np
from numpy import ndarray
from skfem import BilinearForm, LinearForm, asm
from skfem.helpers import dot

__all__ = ["mass", "lumped_mass", "hrz_lumped_mass"]


def _density_field(density):
    density = np.asarray(density, dtype=np.float64)
    if density.ndim == 0:
        return float(density)
    if density.ndim == 1:
        return density[:, None]  # per element, broadcast over quadrature points
    raise ValueError(f"density must be a number or a per-element array (nelems,), got shape {density.shape}")


def mass(density=1.0) -> BilinearForm:
    r"""Consistent mass :math:`\int_{\Omega_0} \rho\, u \cdot v \, dX`.

    Parameters
    ----------
    density
        ρ: a number or a per-element array (nelems,); kg/m³ (tets) or kg/m² (membranes).

    Assembled: (ndofs, ndofs), kg. Needs ``intorder >= 2`` to be exact for P1 (scikit-fem's
    default).
    """
    rho = _density_field(density)

    @BilinearForm
    def consistent_mass(u, v, w):
        return rho * dot(u, v)

    return consistent_mass


def lumped_mass(basis, density=1.0) -> ndarray:
    r"""Row-sum lumped mass :math:`m_a = \int_{\Omega_0} \rho\, \phi_a \, dX`, per dof.

    Parameters
    ----------
    basis
        A vector basis (every component of a node gets the node's mass).
    density
        ρ: a number or a per-element array (nelems,); kg/m³ (tets) or kg/m² (membranes).

    Returns
    -------
    (basis.N,), kg: equal to the row sums of :func:`mass` (``Σ_b φ_b = 1``), for P1 ``ρ V0 / 4`` per
    tet node and ``ρ A0 / 3`` per triangle node; exact for any ``intorder >= 1``.
    """
    rho = _density_field(density)

    @LinearForm
    def nodal_mass(v, w):
        return rho * np.sum(v, axis=0)

    return asm(nodal_mass, basis)


def hrz_lumped_mass(basis, density=1.0) -> ndarray:
    r"""HRZ (Hinton–Rock–Zienkiewicz) lumped mass, per node: positive for any element order.

    Per element the diagonal of the consistent mass, :math:`M^e_{aa} = \int_e \rho \phi_a^2 dX`, scaled
    so that it sums to the element's mass :math:`m^e = \int_e \rho\, dX`, then summed into the nodes.
    Row-sum lumping (:func:`lumped_mass`) gives P2 tets negative vertex masses (``∫ φ_a = −V/20``); HRZ
    does not, and for P1 it is row-sum lumping (``ρ V0 / 4`` per tet node).

    Parameters
    ----------
    basis
        A scalar or vector basis; its scalar element and quadrature are used (``intorder >= 2·order``
        integrates ``φ_a²`` exactly).
    density
        ρ: a number or a per-element array (nelems,); kg/m³ (tets) or kg/m² (membranes).

    Returns
    -------
    (nnodes,), kg: one mass per node (scalar dof), the vertices then the edge nodes for P2.
    """
    from skfem import CellBasis, ElementVector

    scalar = basis.elem.elem if isinstance(basis.elem, ElementVector) else basis.elem
    sb = CellBasis(basis.mesh, scalar, mapping=basis.mapping, quadrature=basis.quadrature)
    rho = np.broadcast_to(np.asarray(density, dtype=np.float64).reshape(-1, 1), sb.dx.shape)
    diag = np.stack([np.sum(rho * np.asarray(sb.basis[a][0]) ** 2 * sb.dx, axis=1) for a in range(sb.Nbfun)])
    element_mass = np.sum(rho * sb.dx, axis=1)
    lumped = diag * (element_mass / diag.sum(axis=0))[None, :]
    return np.bincount(sb.element_dofs.ravel(), weights=lumped.ravel(), minlength=sb.N)
