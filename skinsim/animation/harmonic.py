"""Motion of every tet node from a motion of the surface: harmonic extension with one factorisation.

A character TD hands over a surface (skinning weights on its vertices, or its animated positions), not
the motion of every tet node. :class:`HarmonicExtension` assembles the P1 Laplacian of the tet mesh with
scikit-fem and factorises its interior block once; the surface values (Dirichlet data on the tet
boundary nodes) then give the interior values of any number of fields in one solve each,

    K_II u_I = −K_IB u_B.

Two uses share it: :func:`harmonic_weights` carries per-vertex skinning weights inside (one column
per joint, the same factorisation), and :class:`HarmonicSequence` moves the tet nodes with an
animated surface (each frame's displacement extended inside). P1 harmonic extension reproduces an
affine field exactly (the Laplacian of a linear function vanishes elementwise), so a rigid or affine
surface motion moves every node by that motion, and weights that sum to 1 on the surface sum to 1
inside (rows of ``K`` sum to zero).

The input surface need not share the tet mesh's vertices (a tet mesh built from the surface by
fTetWild lies within its envelope, not on its vertices): :class:`SurfaceTransfer` binds each tet
boundary node to its closest point on the input surface and interpolates per-vertex values there
(barycentrically). Where the tet surface lies on the input (a tet mesh made from it, or its own
boundary) an affine field passes exactly; a node off the input by ``d`` gets the value at its
closest point, so an affine motion ``A`` is off by at most ``|A − I| d`` there (fTetWild keeps ``d``
within its envelope, reported as ``surface_distance``). :func:`depth_below_surface` gives each node's
distance to the tet mesh's own boundary, for the "kinematic deeper than d" attachments of a cache.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse.linalg as spla

from ..binding import bind_global
from ..mesh import boundary_surface
from .base import Animation, AnimationError, _check_positions, _check_time, _readonly

__all__ = ["HarmonicExtension", "SurfaceTransfer", "HarmonicSequence", "harmonic_weights", "depth_below_surface"]


def _tet_mesh(points, tets):
    import skfem

    X = _check_positions("harmonic: points", points)
    T = np.asarray(tets, dtype=np.int64)
    if T.ndim != 2 or T.shape[0] != 4:
        raise AnimationError(f"harmonic: tets must have shape (4, E), got {T.shape}")
    return skfem.MeshTet(X, T)


class HarmonicExtension:
    """The P1 Laplacian of a tet mesh, its interior block factorised once.

    Args:
        points: tet node positions (3, N), m.
        tets: connectivity (4, E).
        boundary_nodes: the Dirichlet nodes (M,) int; default the boundary nodes of the tet mesh.

    Attributes:
        boundary_nodes: (M,) int, ascending.
        interior_nodes: (N − M,) int, ascending.
        boundary: the tet mesh's boundary :class:`~skinsim.mesh.Surface` (``node_map`` = tet nodes).
    """

    def __init__(self, points, tets, boundary_nodes=None):
        import skfem
        from skfem.models.poisson import laplace

        mesh = _tet_mesh(points, tets)
        self.n_points = mesh.p.shape[1]
        self.boundary = boundary_surface(mesh)
        nodes = self.boundary.node_map if boundary_nodes is None else np.asarray(boundary_nodes, dtype=np.int64)
        nodes = np.unique(nodes)
        if nodes.size == 0 or nodes.min() < 0 or nodes.max() >= self.n_points:
            raise AnimationError(f"harmonic: boundary nodes must be ids in [0, {self.n_points}), got {nodes.size} ids")
        K = skfem.asm(laplace, skfem.Basis(mesh, skfem.ElementTetP1())).tocsr()
        interior = np.setdiff1d(np.arange(self.n_points), nodes)
        nodes.setflags(write=False)
        interior.setflags(write=False)
        self.boundary_nodes, self.interior_nodes = nodes, interior
        self._K_IB = K[interior][:, nodes].tocsc()
        self._solve = spla.splu(K[interior][:, interior].tocsc()).solve if interior.size else None

    def extend(self, values) -> np.ndarray:
        """Harmonic fields from their boundary values ``(k, M)`` (or ``(M,)``): ``(k, N)`` (or ``(N,)``)."""
        u_b = np.asarray(values, dtype=float)
        flat = u_b.ndim == 1
        u_b = np.atleast_2d(u_b)
        if u_b.shape[1] != self.boundary_nodes.size:
            raise AnimationError(
                f"harmonic: {u_b.shape[1]} boundary values per field, the mesh has {self.boundary_nodes.size} "
                "boundary nodes"
            )
        out = np.empty((u_b.shape[0], self.n_points))
        out[:, self.boundary_nodes] = u_b
        if self._solve is not None:
            out[:, self.interior_nodes] = -self._solve(np.asarray(self._K_IB @ u_b.T)).T
        return out[0] if flat else out


class SurfaceTransfer:
    """Per-vertex values of an input surface at the tet boundary nodes, by closest-point interpolation.

    Args:
        surface_points: the input surface at rest (3, S), m.
        surface_triangles: (3, T) int.
        targets: the points that receive values (3, M), m (the tet boundary nodes at rest).
        max_distance: a target farther than this (m) from the surface is an error (default: none).

    Attributes:
        distance: each target's distance to the input surface at rest, (M,) m.
    """

    def __init__(self, surface_points, surface_triangles, targets, max_distance=None):
        P = _check_positions("SurfaceTransfer: surface_points", surface_points)
        Q = _check_positions("SurfaceTransfer: targets", targets)
        self.triangles = np.asarray(surface_triangles, dtype=np.int64)
        self.binding = bind_global(Q, P, self.triangles, max_distance=max_distance)
        self.distance = np.linalg.norm(self.binding.points(P, self.triangles) - Q, axis=0)
        self.n_surface = P.shape[1]

    def __call__(self, values) -> np.ndarray:
        """Values at the targets, ``(..., M)``, from values at the surface vertices ``(..., S)``."""
        values = np.asarray(values, dtype=float)
        if values.shape[-1] != self.n_surface:
            raise AnimationError(
                f"SurfaceTransfer: {values.shape[-1]} values per field, the surface has {self.n_surface}"
            )
        return self.binding.points(values, self.triangles)


def harmonic_weights(extension: HarmonicExtension, boundary_weights) -> np.ndarray:
    """Skinning weights at every tet node from weights at the boundary nodes, ``(J, M) -> (J, N)``.

    One solve per joint with the one factorisation. The discrete extension keeps the sum (1 where the
    data sums to 1) but not the bounds on a mesh with obtuse angles, so the result is clipped to
    [0, 1] and renormalised; boundary values already in [0, 1] with sum 1 are kept exactly.
    """
    W = np.clip(extension.extend(boundary_weights), 0.0, 1.0)
    sums = W.sum(axis=0)
    if np.any(sums <= 0):
        raise AnimationError("harmonic_weights: a node has no joint with positive weight")
    return W / sums


class HarmonicSequence(Animation):
    """Tet nodes moved by an animated surface: each instant's surface displacement extended inside.

    ``x(t) = X + E(T(s(t) − s_rest))`` and ``v(t) = E(T(ṡ(t)))``, with ``s`` the surface animation,
    ``T`` the :class:`SurfaceTransfer` to the tet boundary nodes and ``E`` the
    :class:`HarmonicExtension` (both linear, so the velocity is the exact derivative).

    Args:
        surface: the animated input surface (an :class:`Animation` of its S vertices).
        surface_triangles: its triangles (3, T) int.
        points: tet node positions at rest (3, N), m.
        tets: (4, E) int.
        extension: a :class:`HarmonicExtension` of this tet mesh to reuse (default: built here).
    """

    def __init__(self, surface: Animation, surface_triangles, points, tets, extension=None):
        self.surface = surface
        self.extension = HarmonicExtension(points, tets) if extension is None else extension
        X = _check_positions("HarmonicSequence: points", points)
        self._X = _readonly(X)
        self.transfer = SurfaceTransfer(surface.rest_positions, surface_triangles, X[:, self.extension.boundary_nodes])
        self._surface_rest = surface.rest_positions

    def _extend(self, surface_field):
        return self.extension.extend(self.transfer(surface_field))

    def positions(self, t):
        t = _check_time(t)
        return self._X + self._extend(self.surface.positions(t) - self._surface_rest)

    def velocities(self, t):
        return self._extend(self.surface.velocities(_check_time(t)))

    @property
    def rest_positions(self):
        return self._X

    @property
    def duration(self):
        return self.surface.duration


def depth_below_surface(points, tets) -> np.ndarray:
    """Each tet node's distance (m) to the mesh's boundary surface, (N,); 0 on the boundary."""
    mesh = _tet_mesh(points, tets)
    boundary = boundary_surface(mesh)
    binding = bind_global(mesh.p, boundary.points, boundary.triangles)
    depth = np.linalg.norm(binding.points(boundary.points, boundary.triangles) - mesh.p, axis=0)
    depth[boundary.node_map] = 0.0
    return depth
