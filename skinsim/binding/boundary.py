"""Open targets: a skin vertex that reaches a target's boundary edge does not slide past it.

On an open target (a face, a patch, an open cylinder) a skin vertex that slides past the boundary is
bound to its closest point ``p`` on the boundary edge, and the offset ``x − p`` lies in the span of the
surface normal ``n`` and the edge's outward in-plane normal ``e``: the normal pass, which removes only
``n·(x − p)``, lets the vertex leave the edge in the edge's plane (an open cylinder bending 90° put rim
vertices millimetres past the edge while the normal offset read hundredths of one).

:class:`OpenBoundary` keeps the **outward part only**: a vertex bound in a triangle with an open edge
ends each step with ``e·(x − A) ≤ 0`` (``A`` on the edge), by removing the outward part of its step
(:meth:`OpenBoundary.clamp_velocities`, the hybrid's constraint pass) or by a one-sided penalty
(:meth:`OpenBoundary.clamp_potential`, the implicit integrator's potential); the slide along the edge
and inward stays free (removing the whole offset on the edge, :func:`clamp_normals`, also stopped that
slide and over-stretched the fast-elbow skin). :meth:`OpenBoundary.onto_open_triangles` keeps a binding
at a boundary vertex in a triangle with an open edge through it (the skin model's ``rebind``).
:func:`boundary_edges` marks the open edges of each triangle once; :func:`on_boundary` finds the
bindings on them. On a closed target every method returns its input itself (docs/skin.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .bind import Binding

try:  # the compiled clamp (numba); the numpy formulas below otherwise
    from .. import _tracking_kernels
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _tracking_kernels = None  # type: ignore[assignment]

__all__ = ["boundary_edges", "on_boundary", "clamp_normals", "OpenBoundary"]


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


def _outward(P: np.ndarray, tri: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The edge opposite corner ``k`` of triangles ``tri`` (3, n) on points ``P``: a point on it (3, n) and
    its outward in-plane unit normal (3, n), perpendicular to the edge in the triangle's plane and pointing
    away from the opposite corner."""
    A, B, C = (np.take(P, tri[(k + i) % 3], axis=1) for i in (1, 2, 0))
    d = B - A
    w = A - C
    e = w - (np.einsum("in,in->n", w, d) / np.einsum("in,in->n", d, d)) * d
    return A, e / np.linalg.norm(e, axis=0)


@dataclass(frozen=True, eq=False)
class OpenBoundary:
    """An open target's boundary, for the skin's tracking: its open edges and, for each boundary vertex,
    a triangle with an open edge through it.

    The constraint it keeps: a skin vertex bound in a triangle with an open edge has no positive
    component of its offset from that edge along the edge's outward in-plane direction ``e`` (``e·(x − A)
    ≤ 0``, ``A`` on the edge; for a binding on the edge ``A`` can be the bound point ``p``, so it is the
    outward part of ``x − p``). The slide along the edge and inward stays free, and so does the offset
    along the normal (the normal pass's). Build it with :meth:`of`; on a closed target :attr:`is_open` is
    False and every method returns its input itself (bit for bit the model without it).
    """

    #: (3, M) int: the target's triangles
    triangles: np.ndarray
    #: (3, M) bool: edge ``k`` of each triangle (opposite corner ``k``) is open (:func:`boundary_edges`)
    open_edges: np.ndarray
    #: (P,) int: for a target vertex on the boundary a triangle with an open edge through it, else -1
    vertex_triangle: np.ndarray
    #: (P,) int: that vertex's corner in :attr:`vertex_triangle`
    vertex_corner: np.ndarray

    @classmethod
    def of(cls, triangles, n_points: int) -> OpenBoundary:
        """The boundary of the target with ``triangles`` (3, M) over ``n_points`` vertices."""
        tri = np.ascontiguousarray(triangles, dtype=np.int64)
        open_edges = boundary_edges(tri)
        vertex_triangle = np.full(n_points, -1, dtype=np.int64)
        vertex_corner = np.zeros(n_points, dtype=np.int64)
        for k in range(3):  # the two ends of each open edge opposite corner k: corners k+1, k+2
            for c in ((k + 1) % 3, (k + 2) % 3):
                t = np.flatnonzero(open_edges[k])
                vertex_triangle[tri[c, t]] = t
                vertex_corner[tri[c, t]] = c
        return cls(tri, open_edges, vertex_triangle, vertex_corner)

    @property
    def is_open(self) -> bool:
        """The target has an open edge."""
        return bool(self.vertex_triangle.size) and bool((self.vertex_triangle >= 0).any())

    def onto_open_triangles(self, binding: Binding, tol: float = 1e-9) -> Binding:
        """``binding`` with every point bound at a boundary vertex of the target expressed in a triangle
        with an open edge through that vertex (the same point: barycentric 1 at its corner).

        At a boundary vertex the closest point is shared by every triangle around it, and the search may
        return one whose edges through the vertex are all interior; bound there, the skin vertex would
        escape the clamp (:meth:`clamp_velocities`). Returns ``binding`` itself when nothing changes.
        """
        if not self.is_open:
            return binding
        # Only a point whose largest barycentric is >= 1 - tol sits at a vertex; the few such points are
        # found without an argmax over all of them (the same test: max >= 1 - tol iff any is).
        bary = binding.bary
        rows = np.flatnonzero(
            ((bary[0] >= 1.0 - tol) | (bary[1] >= 1.0 - tol) | (bary[2] >= 1.0 - tol)) & (binding.triangle >= 0)
        )
        if not rows.size:
            return binding
        t = binding.triangle[rows]
        corner = np.argmax(bary[:, rows], axis=0)
        vertex = self.triangles[corner, t]
        at_vertex = bary[corner, rows] >= 1.0 - tol  # its largest one (not a NaN beside it)
        through = self.open_edges[(corner + 1) % 3, t] | self.open_edges[(corner + 2) % 3, t]
        keep = at_vertex & ~through & (self.vertex_triangle[vertex] >= 0)
        move, vertex = rows[keep], vertex[keep]
        if not move.size:
            return binding
        out = binding.copy()
        out.triangle[move] = self.vertex_triangle[vertex]
        out.bary[:, move] = 0.0
        out.bary[self.vertex_corner[vertex], move] = 1.0
        return out

    @cached_property
    def _open_code(self) -> np.ndarray:
        """Per triangle the bits ``1 << k`` of its open edges ``k`` (M,) uint8: one gather finds the
        bindings in a triangle with an open edge."""
        return (self.open_edges * np.array([[1], [2], [4]])).sum(axis=0).astype(np.uint8)

    def _constraints(self, binding: Binding, target_points: np.ndarray):
        """Each (vertex ids, a point on the edge, outward direction) of the open edges of the bound
        triangles, one triple per corner ``k`` that has any."""
        binding = self.onto_open_triangles(binding)
        t = np.maximum(binding.triangle, 0)
        code = np.take(self._open_code, t)
        code[binding.triangle < 0] = 0
        rows = np.flatnonzero(code)  # the few bindings in a triangle with an open edge
        for k in range(3):
            idx = rows[(code[rows] & (1 << k)) != 0]
            if idx.size:
                A, e = _outward(target_points, self.triangles[:, t[idx]], k)
                yield idx, A, e

    def clamp_velocities(self, x, v, binding: Binding, target_points, dt: float) -> np.ndarray:
        """The velocities ``v`` (3, N) with the outward part of the step removed: where a vertex bound in
        a triangle with an open edge would end past that edge's line (``s = e·(x + dt v − A) > 0``, the
        edge on ``target_points``, the target at the end of the step), ``v − (s/dt) e``; so ``x + dt v``
        ends on the line. Returns ``v`` itself on a closed target, a new array otherwise."""
        if not self.is_open:
            return v
        if _tracking_kernels is None:  # pragma: no cover - exercised only where numba is missing
            return self._clamp_velocities_numpy(x, v, binding, target_points, dt)
        binding = self.onto_open_triangles(binding)
        out = np.array(v, dtype=float, order="C")
        P, x = (np.ascontiguousarray(a, dtype=float) for a in (target_points, x))
        _tracking_kernels.clamp_outward(x, P, self.triangles, self._open_code, binding.triangle, float(dt), out)
        return out

    def _clamp_velocities_numpy(self, x, v, binding: Binding, target_points, dt: float) -> np.ndarray:
        """:meth:`clamp_velocities` by the numpy formulas (the compiled clamp's one source)."""
        v = np.array(v, dtype=float)
        for idx, A, e in self._constraints(binding, np.asarray(target_points, dtype=float)):
            y = np.take(x, idx, axis=1) + dt * np.take(v, idx, axis=1)
            s = np.einsum("in,in->n", e, y - A)
            out = s > 0
            v[:, idx[out]] -= (s[out] / dt) * e[:, out]
        return v

    def clamp_potential(self, potential, binding: Binding, target_points, stiffness):
        """``potential`` (``y ↦ (value, gradient (3, N), 3×3 blocks (3, 3, N))``) plus the one-sided
        penalty ``½ Σ k s₊²``, ``s = e·(y − A)`` past each bound open edge (``stiffness`` k (N,) N/m: the
        normal tracking's ``k_n m``), for the implicit integrator; its gradient ``k s₊ e`` and Hessian
        ``k [s > 0] e eᵀ``. Returns ``potential`` itself on a closed target."""
        if not self.is_open:
            return potential
        terms = list(self._constraints(binding, np.asarray(target_points, dtype=float)))
        k_all = np.broadcast_to(np.asarray(stiffness, dtype=float), binding.triangle.shape)

        def clamped(y: np.ndarray):
            value, grad, blocks = potential(y)
            grad = np.array(np.broadcast_to(grad, y.shape), dtype=float)
            blocks = np.array(np.broadcast_to(blocks, (3, 3, y.shape[1])), dtype=float)
            for idx, A, e in terms:
                s = np.einsum("in,in->n", e, np.take(y, idx, axis=1) - A)
                past = s > 0
                if not past.any():
                    continue
                at, s, k, e_past = idx[past], s[past], k_all[idx[past]], e[:, past]  # at: distinct vertices
                value = value + 0.5 * float(np.sum(k * s * s))
                grad[:, at] += k * s * e_past
                blocks[:, :, at] += k[None, None] * e_past[:, None] * e_past[None]
            return value, grad, blocks

        return clamped
