"""Elastic internal force and tangent stiffness of flesh (tets) and skin (membrane) as skfem forms.

The forms are thin: the material work (SVD, ``P``, projected ``A``) is done once per assembly by
``skinsim.materials``, vectorized over elements and quadrature points, and enters as precomputed
fields (docs/design.md §3). The same integrands serve tets (``F`` 3×3) and membranes (``F`` 3×2): on a
basis from :mod:`skinsim.mapping` the unknown is the current position ``x`` and ``grad(x) = F``.

Sign convention: :data:`internal_force` assembles the **energy gradient** ``∂E/∂x``; the elastic
force on the nodes is its negative, ``f = −∂E/∂x``. :data:`tangent_stiffness` assembles the energy
Hessian ``K = ∂²E/∂x²`` (so ``∂f/∂x = −K``).

How fields enter: scikit-fem turns any keyword array of two or more dimensions passed to
``asm(form, basis, name=array)`` into a ``DiscreteField`` and hands it to the form as ``w['name']``
(a one-dimensional array would instead be taken as a dof vector and interpolated). The arrays must
carry the element and quadrature axes last, ``(..., nelems, nqp)``. :func:`assemble_force` and
:func:`assemble_tangent` check the shapes, broadcast per-element arrays ``(..., nelems)`` over the
quadrature points, and call ``asm``.
"""

from __future__ import annotations

import numpy as np
from numpy import ndarray
from skfem import BilinearForm, LinearForm, asm
from skfem.helpers import ddot, grad

__all__ = ["internal_force", "tangent_stiffness", "assemble_force", "assemble_tangent",
           "quadrature_field"]


@LinearForm
def internal_force(v, w):
    r"""Energy gradient (minus the elastic force): :math:`\int_{\Omega_0} P : \nabla v \, dX`.

    Fields
    ------
    w['P']
        (3, d, nelems, nqp) first Piola–Kirchhoff stress, Pa (membranes: N/m), d = 3 tets, 2
        membranes.

    Assembled: (ndofs,) ``∂E/∂x`` in N; the elastic force is its negative. Per tet with one
    quadrature value this is ``[g1 g2 g3] = V0 P Dm⁻ᵀ``, ``g0 = −(g1 + g2 + g3)``.
    """
    return ddot(w['P'], grad(v))


@BilinearForm
def tangent_stiffness(u, v, w):
    r"""Energy Hessian: :math:`\int_{\Omega_0} \nabla v : \mathbb{A} : \nabla u \, dX`.

    Fields
    ------
    w['A']
        (3, d, 3, d, nelems, nqp) tangent modulus ``A[i,J,k,L] = ∂P_iJ/∂F_kL``, Pa (membranes: N/m);
        the projected (positive semidefinite) one for implicit solves.

    Assembled: (ndofs, ndofs) ``K = ∂²E/∂x²`` in N/m; symmetric when ``A`` has the major symmetry.
    """
    return np.einsum('ij...,ijkl...,kl...->...', grad(v), w['A'], grad(u))


def quadrature_field(basis, value: ndarray, ndim: int, name: str = "field") -> ndarray:
    """A per-element or per-quadrature-point array as a (..., nelems, nqp) field for ``asm``.

    ``value`` has ``ndim`` leading tensor axes followed by (nelems,) or (nelems, nqp); a per-element
    array is broadcast over the quadrature points (no copy).
    """
    value = np.asarray(value)
    nelems, nqp = basis.nelems, basis.X.shape[-1]
    tensor = value.shape[:ndim]
    if value.shape[ndim:] == (nelems,):
        return np.broadcast_to(value[..., None], tensor + (nelems, nqp))
    if value.shape[ndim:] != (nelems, nqp):
        raise ValueError(f"{name} must have shape {tensor} + ({nelems},) or + ({nelems}, {nqp}) "
                         f"for this basis, got {value.shape}")
    return value


def _check_tensor(value, expected, name):
    if tuple(np.shape(value)[:len(expected)]) != expected:
        raise ValueError(f"{name} must lead with axes {expected}, got shape {np.shape(value)}")


def assemble_force(basis, P: ndarray) -> ndarray:
    """``∂E/∂x`` (basis.N,), N, from the stress ``P`` (3, d, nelems[, nqp]); force = minus this."""
    d = basis.mesh.dim()
    _check_tensor(P, (3, d), "P")
    return asm(internal_force, basis, P=quadrature_field(basis, P, 2, "P"))


def assemble_tangent(basis, A: ndarray):
    """``K = ∂²E/∂x²`` (basis.N, basis.N) CSR, N/m, from ``A`` (3, d, 3, d, nelems[, nqp])."""
    d = basis.mesh.dim()
    _check_tensor(A, (3, d, 3, d), "A")
    return asm(tangent_stiffness, basis, A=quadrature_field(basis, A, 4, "A"))
