"""Rayleigh damping ``D = α M + β K`` for the implicit damping solve (docs/design.md §2.6).

``K`` is the (projected) tangent stiffness at the current or the rest state, ``M`` the consistent or
lumped mass. The damping force is ``f_d = −D v``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from skfem import BilinearForm
from skfem.helpers import dot, grad

__all__ = ["rayleigh_damping", "rayleigh"]


def rayleigh_damping(M, K, alpha: float, beta: float):
    """``D = α M + β K`` (ndofs, ndofs) CSR, kg/s.

    Parameters
    ----------
    M
        Mass, kg: a sparse/dense (ndofs, ndofs) matrix or a lumped (ndofs,) vector.
    K
        Stiffness, N/m: (ndofs, ndofs); the projected tangent keeps ``D`` positive semidefinite.
    alpha
        Mass-proportional coefficient, 1/s (≥ 0).
    beta
        Stiffness-proportional coefficient, s (≥ 0).
    """
    if alpha < 0 or beta < 0:
        raise ValueError(f"Rayleigh coefficients must be >= 0, got alpha={alpha}, beta={beta}")
    M = np.asarray(M) if not sp.issparse(M) else M
    if not sp.issparse(M) and M.ndim == 1:
        M = sp.diags(M)
    return (alpha * sp.csr_matrix(M) + beta * sp.csr_matrix(K)).tocsr()


def rayleigh(alpha: float, beta: float, density=1.0) -> BilinearForm:
    r"""Rayleigh damping as one form: :math:`\int_{\Omega_0} \alpha\rho\, u\cdot v
    + \beta\, \nabla v : \mathbb{A} : \nabla u \, dX`.

    Parameters
    ----------
    alpha
        1/s; beta: s.
    density
        ρ, a number; kg/m³ (tets) or kg/m² (membranes).

    Fields
    ------
    w['A']
        (3, d, 3, d, nelems, nqp) tangent modulus, Pa (membranes: N/m), as for
        :data:`~skinsim.forms.elasticity.tangent_stiffness`.

    Assembled: (ndofs, ndofs), kg/s; equals ``rayleigh_damping(asm(mass(ρ)), asm(tangent), α, β)``.
    """
    if alpha < 0 or beta < 0:
        raise ValueError(f"Rayleigh coefficients must be >= 0, got alpha={alpha}, beta={beta}")

    @BilinearForm
    def rayleigh_damping_form(u, v, w):
        return (alpha * density * dot(u, v)
                + beta * np.einsum('ij...,ijkl...,kl...->...', grad(v), w['A'], grad(u)))

    return rayleigh_damping_form
