"""Open targets: keep a skin vertex bound to a target's boundary edge on that edge.

On an open target (a face, a patch, an open cylinder) a skin vertex that slides past the boundary
is bound to its closest point ``p`` on the boundary edge, and the offset ``x − p`` lies in the span of
the surface normal ``n`` and the edge's outward in-plane normal: the normal pass, which removes only
``n·(x − p)``, lets the vertex leave the edge in the edge's plane (an open cylinder bending 90° put rim
vertices 4.6 mm past the edge while the normal offset read 0.014 mm). For such a binding the normal
pass is given the direction of the whole offset instead, ``u = (x − p) / |x − p|`` (:func:`clamp_normals`):
it then removes the whole offset, so a binding that reaches a boundary edge stays on it, and inside
the target nothing changes. :func:`boundary_edges` marks the open edges of each triangle once;
:func:`on_boundary` finds the bindings on them.

The model's tracking passes use it as ``n = clamp_normals(x, p, phong_normals(...), on_boundary(binding,
edges))`` (docs/skin.md).
"""

from __future__ import annotations

import numpy as np

from .bind import Binding

__all__ = ["boundary_edges", "on_boundary", "clamp_normals"]


def boundary_edges(triangles) -> np.ndarray:
    """Which edges of each triangle are open (used by no other triangle): ``(3, T)`` bool, row ``k`` the
    edge opposite corner ``k`` (where barycentric ``k`` is 0)."""
    tri = np.asarray(triangles, dtype=np.int64)
    if tri.ndim != 2 or tri.shape[0] != 3:
        raise ValueError(f"boundary_edges: triangles must be (3, T), got {tri.shape}")
    opposite = np.stack([tri[[1, 2]], tri[[2, 0]], tri[[0, 1]]])  # (3 edges, 2 ends, T)
    keys = np.sort(opposite, axis=1).transpose(0, 2, 1).reshape(-1, 2)  # edge k of triangle t at k·T + t
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    return (counts[inverse.reshape(-1)] == 1).reshape(3, tri.shape[1])


def on_boundary(binding: Binding, open_edges: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """The bindings that lie on an open edge: ``(n,)`` bool (a barycentric coordinate ≤ ``tol`` whose
    opposite edge is open; ``open_edges`` from :func:`boundary_edges`)."""
    tri = np.maximum(binding.triangle, 0)
    on_edge = (binding.bary <= tol) & open_edges[:, tri]
    return on_edge.any(axis=0) & (binding.triangle >= 0)


def clamp_normals(x, p, n, on_edge) -> np.ndarray:
    """The tracking directions: ``n`` (3, n) where ``on_edge`` is False, the unit offset
    ``(x − p)/|x − p|`` where it is True (``n`` where the offset is zero). Returns a new array."""
    x, p, n = (np.asarray(a, dtype=float) for a in (x, p, n))
    out = n.copy()
    offset = x - p
    length = np.linalg.norm(offset, axis=0)
    use = np.asarray(on_edge, dtype=bool) & (length > 0)
    out[:, use] = offset[:, use] / length[use]
    return out
