"""Tracking energies of the skin (normal binding, tangential home springs) for a fully implicit solve.

These are **nodal**, not integrals: one quadratic potential per skin vertex (docs/design.md §2.5),

    E = Σ_n ½ (x_n − y_n)ᵀ B_n (x_n − y_n),

with ``y_n`` the vertex's target (its binding point ``p`` for the normal term, its home point ``a``
for the tangential one) and a 3×3 block ``B_n`` = ``k_n n nᵀ`` (normal) or ``k_t (I − n nᵀ)``
(tangential). So they are given here as plain helpers building the energy, its gradient as a dof
vector and its Hessian as a scipy sparse block-diagonal matrix, in the dof numbering of a skinsim
basis (:func:`skinsim.mapping.to_dofs`). Targets, normals and stiffnesses are held fixed during a
solve (the target is kinematic in the skin update; rebinding happens between steps), so the Hessian
is exact and constant. A damping term ``f = −c B̂ (v − v_y)`` has the matrix
``tracking_hessian(normal_blocks(n, c_n), basis)`` (likewise tangential).

The formulas live in ``skinsim.tracking`` (with the per-vertex closed-form passes of the hybrid
integrator and the potential the fully implicit integrator minimizes); this module only wraps them as
dof vectors and sparse matrices for scikit-fem style use and for tests.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy import ndarray

from skinsim import tracking as _tracking
from skinsim.mapping import to_dofs

__all__ = ["normal_blocks", "tangential_blocks", "tracking_energy", "tracking_gradient",
           "tracking_hessian"]


def _unit_normals(n: ndarray) -> ndarray:
    n = np.asarray(n, dtype=np.float64)
    if n.ndim != 2 or n.shape[0] != 3:
        raise ValueError(f"normals must be (3, N), got shape {n.shape}")
    length = np.linalg.norm(n, axis=0)
    if np.any(length == 0):
        raise ValueError(f"zero normals at vertices {np.nonzero(length == 0)[0][:10].tolist()}")
    return n / length


def _stiffness(k, N: int, name: str) -> ndarray:
    k = np.broadcast_to(np.asarray(k, dtype=np.float64), (N,))
    if np.any(k < 0):
        raise ValueError(f"{name} must be >= 0")
    return k


def normal_blocks(normals: ndarray, stiffness) -> ndarray:
    """Blocks ``k n nᵀ`` (3, 3, N), N/m.

    Parameters
    ----------
    normals
        (3, N) target normals at the bindings (normalized here).
    stiffness
        ``k_n``: a number or (N,), N/m (0 for vertices that are not tracked). A damping coefficient
        (N s/m) gives the damping blocks.
    """
    n = _unit_normals(normals)
    return _tracking.normal_blocks(n, _stiffness(stiffness, n.shape[1], "normal stiffness"))


def tangential_blocks(normals: ndarray, stiffness) -> ndarray:
    """Blocks ``k (I − n nᵀ)`` (3, 3, N), N/m; arguments as :func:`normal_blocks`."""
    n = _unit_normals(normals)
    return _tracking.tangential_blocks(n, _stiffness(stiffness, n.shape[1], "tangential stiffness"))


def tracking_energy(x: ndarray, target: ndarray, blocks: ndarray) -> float:
    """``E = Σ ½ (x − y)ᵀ B (x − y)``, J; x, target (3, N), m; blocks (3, 3, N), N/m."""
    return float(np.sum(_tracking.block_quadratic(x, target, blocks)[0]))


def tracking_gradient(x: ndarray, target: ndarray, blocks: ndarray, basis) -> ndarray:
    """``∂E/∂x = B (x − y)`` as a dof vector (basis.N,), N; the tracking force is its negative."""
    return to_dofs(_tracking.block_quadratic(x, target, blocks)[1], basis)


def tracking_hessian(blocks: ndarray, basis):
    """``∂²E/∂x²``: the blocks as a block-diagonal (basis.N, basis.N) CSR matrix, N/m."""
    blocks = np.asarray(blocks)
    nodal = basis.nodal_dofs  # (3, N): dof of component c of node n
    if blocks.shape != (3, 3, nodal.shape[1]):
        raise ValueError(f"blocks must be (3, 3, {nodal.shape[1]}), got {blocks.shape}")
    rows = np.broadcast_to(nodal[:, None, :], blocks.shape)
    cols = np.broadcast_to(nodal[None, :, :], blocks.shape)
    return sp.csr_matrix((blocks.ravel(), (rows.ravel(), cols.ravel())),
                         shape=(basis.N, basis.N))
