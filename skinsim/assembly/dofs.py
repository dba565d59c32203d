"""What every assembler shares: the dof numbering (component ``c`` of node ``n`` is dof ``3 n + c``)
and one call at a time per assembler."""

from __future__ import annotations

import functools
import inspect
import threading

import numpy as np
from numpy import ndarray

__all__ = ["NodalDofs"]

_making = threading.Lock()


def _lock(obj) -> threading.RLock:
    lock = obj.__dict__.get("_calls")
    if lock is None:
        with _making:
            lock = obj.__dict__.setdefault("_calls", threading.RLock())
    return lock


def _one_at_a_time(method):
    @functools.wraps(method)
    def call(self, *args, **kwargs):
        with _lock(self):
            return method(self, *args, **kwargs)

    return call


class NodalDofs:
    """``to_dofs`` / ``from_dofs`` for an assembler with ``nnodes`` nodes and ``N = 3 nnodes`` dofs.

    An assembler keeps its rest state between calls (a cache of the last ``Dm`` set), so the public
    methods of a subclass take turns: each runs under the assembler's own lock (re-entrant). The
    frame loop's flesh thread and the caller writing the frame before (``skinsim.fields``) may then
    use one model at once; each call names its rest, so its numbers do not depend on the order.
    """

    nnodes: int
    N: int

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        for name, member in list(vars(cls).items()):
            if not name.startswith("_") and inspect.isfunction(member):
                setattr(cls, name, _one_at_a_time(member))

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
