"""The dof numbering every assembler shares: component ``c`` of node ``n`` is dof ``3 n + c``."""

from __future__ import annotations

import numpy as np
from numpy import ndarray

__all__ = ["NodalDofs"]


class NodalDofs:
    """``to_dofs`` / ``from_dofs`` for an assembler with ``nnodes`` nodes and ``N = 3 nnodes`` dofs."""

    nnodes: int
    N: int

    def to_dofs(self, x: ndarray) -> ndarray:
        """Nodal vectors (3, N) → a dof vector (3N,) (dof ``3 n + c``)."""
        x = np.asarray(x)
        if x.shape != (3, self.nnodes):
            raise ValueError(f"expected nodal vectors of shape {(3, self.nnodes)}, got {x.shape}")
        return np.ascontiguousarray(x.T).reshape(-1)

    def from_dofs(self, u: ndarray) -> ndarray:
        """A dof vector (3N,) → nodal vectors (3, N); the inverse of :meth:`to_dofs`."""
        u = np.asarray(u)
        if u.shape != (self.N,):
            raise ValueError(f"expected a dof vector of shape ({self.N},), got {u.shape}")
        return np.ascontiguousarray(u.reshape(self.nnodes, 3).T)
