"""Surfaces and their topology: the :class:`Surface` type, a tet mesh's boundary, edges, adjacency.

:class:`Surface` is the skin (or a target surface) in memory; :func:`weld_vertices` repairs a surface
with coincident vertices, :func:`boundary_surface` extracts the outward-oriented surface of a tet mesh,
and the adjacency functions (:func:`edges`, :func:`edge_triangles`, :func:`triangle_neighbors`,
:func:`vertex_triangles`, :func:`k_ring_triangles`) give the neighbourhoods the skin's rebinding and
bending use, as plain arrays (CSR for the rings).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import scipy.sparse as sp
import skfem
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .validation import MeshError, PathLike, _edge_ids, _fail, validate_surface

# --------------------------------------------------------------------------------------------
# surfaces


@dataclass(eq=False)
class Surface:
    """A triangle surface in 3D (the skin, or a target the skin tracks).

    The topology is fixed; the same surface is evaluated at other positions by passing
    ``points`` to the geometric methods.

    Attributes
    ----------
    points : ndarray (3, N), float64, m
        Vertex positions.
    triangles : ndarray (3, T), intp
        Vertex ids of each triangle, counter-clockwise around its normal.
    node_map : ndarray (N,), intp, or None
        For a surface extracted from a tet mesh (:func:`boundary_surface`): the tet node id of each
        surface vertex, so ``surface_points = x[:, node_map]``. For a surface loaded from a file
        that also holds other cells: the vertex's index among the file's points.
    """

    points: np.ndarray
    triangles: np.ndarray
    node_map: Optional[np.ndarray] = None

    def __post_init__(self):
        self.points = np.ascontiguousarray(self.points, dtype=np.float64)
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.intp)
        if self.points.ndim != 2 or self.points.shape[0] != 3:
            raise MeshError(f"Surface.points must have shape (3, N), got {self.points.shape}")
        if self.triangles.ndim != 2 or self.triangles.shape[0] != 3:
            raise MeshError(
                f"Surface.triangles must have shape (3, T), got {self.triangles.shape}")
        if self.node_map is not None:
            self.node_map = np.ascontiguousarray(self.node_map, dtype=np.intp)
            if self.node_map.shape != (self.points.shape[1],):
                raise MeshError(f"Surface.node_map must have shape ({self.points.shape[1]},), "
                                f"got {self.node_map.shape}")

    @property
    def n_points(self) -> int:
        """Number of vertices N."""
        return self.points.shape[1]

    @property
    def n_triangles(self) -> int:
        """Number of triangles T."""
        return self.triangles.shape[1]

    def _points(self, points: Optional[np.ndarray]) -> np.ndarray:
        if points is None:
            return self.points
        points = np.asarray(points, dtype=np.float64)
        if points.shape != self.points.shape:
            raise MeshError(f"points must have shape {self.points.shape}, got {points.shape}")
        return points

    def _area_vectors(self, points: Optional[np.ndarray]) -> np.ndarray:
        """(x1 - x0) × (x2 - x0), shape (3, T): twice the area times the unit normal (m²)."""
        x = self._points(points)
        x0, x1, x2 = (x[:, self.triangles[i]] for i in range(3))
        return np.cross(x1 - x0, x2 - x0, axis=0)

    def areas(self, points: Optional[np.ndarray] = None) -> np.ndarray:
        """Triangle areas, shape (T,), m², at ``points`` (3, N) or the stored points."""
        return 0.5 * np.linalg.norm(self._area_vectors(points), axis=0)

    def face_normals(self, points: Optional[np.ndarray] = None) -> np.ndarray:
        """Unit triangle normals, shape (3, T); zero for a zero-area triangle."""
        n = self._area_vectors(points)
        length = np.linalg.norm(n, axis=0)
        return n / np.where(length > 0.0, length, 1.0)

    def vertex_normals(self, points: Optional[np.ndarray] = None) -> np.ndarray:
        """Area-weighted unit vertex normals, shape (3, N); zero at a vertex with no area."""
        n = self._area_vectors(points)
        out = np.zeros((3, self.n_points))
        for corner in range(3):
            for axis in range(3):
                out[axis] += np.bincount(self.triangles[corner], weights=n[axis],
                                         minlength=self.n_points)
        length = np.linalg.norm(out, axis=0)
        return out / np.where(length > 0.0, length, 1.0)

    def enclosed_volume(self, points: Optional[np.ndarray] = None) -> float:
        """Signed volume enclosed by a closed surface (m³), positive when oriented outward.

        Divergence theorem: ``V = Σ x0 · ((x1 - x0) × (x2 - x0)) / 6`` over the triangles.
        """
        x = self._points(points)
        x0 = x[:, self.triangles[0]]
        return float(np.einsum("ij,ij->", x0, self._area_vectors(points)) / 6.0)

    def validate(self, source: Optional[PathLike] = None,
                 require_manifold: bool = True) -> "Surface":
        """Run :func:`validate_surface` on this surface; return it."""
        validate_surface(self.points, self.triangles, source=source,
                         require_manifold=require_manifold)
        return self


def weld_vertices(surface: Surface, tolerance: Optional[float] = None) -> Surface:
    """Merge vertices closer than ``tolerance`` (m; default 1e-9 of the bounding-box diagonal).

    Returns a new :class:`Surface`; triangles that collapse (two corners merged) are dropped and
    vertices left unreferenced are removed. ``node_map`` is carried (the first vertex's entry).
    """
    points = surface.points
    if tolerance is None:
        tolerance = 1e-9 * float(np.linalg.norm(np.ptp(points, axis=1)))
    pairs = cKDTree(points.T).query_pairs(r=tolerance, output_type="ndarray")
    n = surface.n_points
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    # representative of each cluster: its lowest vertex id
    representative = np.full(label.max() + 1, n, dtype=np.intp)
    np.minimum.at(representative, label, np.arange(n))
    triangles = representative[label][surface.triangles]
    keep = ((triangles[0] != triangles[1]) & (triangles[1] != triangles[2])
            & (triangles[2] != triangles[0]))
    return _compact(Surface(points, triangles[:, keep], surface.node_map))


def _compact(surface: Surface) -> Surface:
    """Drop vertices no triangle references; ``node_map`` follows (or records the old ids)."""
    used, inverse = np.unique(surface.triangles, return_inverse=True)
    node_map = None if surface.node_map is None else surface.node_map[used]
    return Surface(surface.points[:, used], inverse.reshape(surface.triangles.shape), node_map)


# --------------------------------------------------------------------------------------------
# surface of a tet mesh


def boundary_surface(mesh: skfem.MeshTet1) -> Surface:
    """The boundary triangles of a tet mesh, oriented outward, on a compact vertex set.

    Each boundary facet is oriented so its normal points away from the fourth node of the tet it
    bounds. Returns a :class:`Surface` whose ``points`` (3, N_s) are ``mesh.p[:, node_map]`` and
    whose ``node_map`` (N_s,) gives the tet node of each surface vertex (ascending).
    """
    facet_ids = mesh.boundary_facets()
    facets = np.asarray(mesh.facets[:, facet_ids], dtype=np.intp)
    tets = np.asarray(mesh.t[:, mesh.f2t[0, facet_ids]], dtype=np.intp)
    opposite = tets.sum(axis=0) - facets.sum(axis=0)
    p = mesh.p
    x0, x1, x2 = (p[:, facets[i]] for i in range(3))
    normal = np.cross(x1 - x0, x2 - x0, axis=0)
    inward = np.einsum("ij,ij->j", normal, p[:, opposite] - x0) > 0.0
    facets[1, inward], facets[2, inward] = facets[2, inward], facets[1, inward].copy()
    node_map, inverse = np.unique(facets, return_inverse=True)
    return Surface(p[:, node_map], inverse.reshape(facets.shape), node_map)


# --------------------------------------------------------------------------------------------
# adjacency


def edges(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges of a triangle mesh.

    ``triangles`` (3, T). Returns ``(edges, t2e)``: ``edges`` (2, E) intp with
    ``edges[0] < edges[1]``, sorted; ``t2e`` (3, T) the id of edge k (opposite vertex k) of each
    triangle.
    """
    t2e, keys = _edge_ids(triangles)
    n = int(np.max(triangles)) + 1 if np.size(triangles) else 1
    return np.vstack([keys // n, keys % n]).astype(np.intp), t2e


def _edge_triangles(triangles: np.ndarray):
    edge_list, t2e = edges(triangles)
    n_tri = t2e.shape[1]
    eid = t2e.ravel()
    tri = np.tile(np.arange(n_tri), 3)
    counts = np.bincount(eid, minlength=edge_list.shape[1])
    if np.any(counts > 2):
        bad = np.flatnonzero(np.any(np.isin(t2e, np.flatnonzero(counts > 2)), axis=0))
        raise _fail(None, "triangles on non-manifold edges (shared by more than two triangles)",
                    "triangle", bad)
    order = np.lexsort((tri, eid))
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    e2t = np.full((2, edge_list.shape[1]), -1, dtype=np.intp)
    e2t[0] = tri[order[start]]
    two = counts == 2
    e2t[1, two] = tri[order[start[two] + 1]]
    return edge_list, t2e, e2t


def edge_triangles(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The triangles on each edge of a manifold triangle mesh.

    Returns ``(edges, e2t)``: ``edges`` (2, E) as :func:`edges`; ``e2t`` (2, E) intp, the two
    triangles on each edge, lower id first, ``e2t[1] = -1`` on a boundary edge. Raises
    :class:`MeshError` naming the triangles on edges shared by more than two.
    """
    edge_list, _, e2t = _edge_triangles(triangles)
    return edge_list, e2t


def triangle_neighbors(triangles: np.ndarray) -> np.ndarray:
    """The triangle across each edge: (3, T) intp, ``[k, t]`` across edge k (opposite vertex k).

    ``-1`` on a boundary edge. Raises :class:`MeshError` on a non-manifold edge.
    """
    _, t2e, e2t = _edge_triangles(triangles)
    own = np.arange(t2e.shape[1])[None, :]
    first, second = e2t[0][t2e], e2t[1][t2e]
    return np.where(first == own, second, first)


def _incidence(triangles: np.ndarray, n_points: Optional[int]) -> sp.csr_matrix:
    """Triangle–vertex incidence (T, N), ones (int32)."""
    triangles = np.asarray(triangles)
    n_tri = triangles.shape[1]
    if n_points is None:
        n_points = int(triangles.max()) + 1 if triangles.size else 0
    rows = np.repeat(np.arange(n_tri), 3)
    cols = triangles.T.ravel()
    A = sp.csr_matrix((np.ones(rows.size, dtype=np.int32), (rows, cols)),
                      shape=(n_tri, n_points))
    A.data[:] = 1  # a repeated vertex sums; keep the pattern
    return A


def _csr_arrays(M: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray]:
    M.sort_indices()
    return M.indptr.astype(np.intp), M.indices.astype(np.intp)


def vertex_triangles(triangles: np.ndarray,
                     n_points: Optional[int] = None) -> tuple[np.ndarray, np.ndarray]:
    """Triangles around each vertex, CSR: ``indices[indptr[v]:indptr[v + 1]]`` (ascending).

    ``triangles`` (3, T); ``n_points`` N (default ``max id + 1``). ``indptr`` (N + 1,),
    ``indices`` intp.
    """
    return _csr_arrays(_incidence(triangles, n_points).T.tocsr())


def k_ring_triangles(triangles: np.ndarray, k: int,
                     n_points: Optional[int] = None) -> tuple[np.ndarray, np.ndarray]:
    """For every triangle, all triangles within ``k`` vertex-adjacency rings, itself included.

    Ring 1 of a triangle is every triangle sharing a vertex with it; ring k the triangles sharing a
    vertex with ring k - 1. Returned as CSR: the ring of triangle ``t`` is
    ``indices[indptr[t]:indptr[t + 1]]`` (ascending). ``indptr`` (T + 1,), ``indices`` intp.

    With the incidence ``A`` (T, N) it is the pattern of ``A (AᵀA)^(k-1) Aᵀ``, computed with
    sparse products (100k triangles, k = 2: well under a second).
    """
    if int(k) != k or k < 0:
        raise MeshError(f"k must be a non-negative integer, got {k}")
    n_tri = np.shape(triangles)[1]
    if k == 0:
        return np.arange(n_tri + 1, dtype=np.intp), np.arange(n_tri, dtype=np.intp)
    A = _incidence(triangles, n_points)
    At = A.T.tocsr()
    W = A
    if k > 1:
        S = (At @ A).tocsr()
        S.data[:] = 1
        for _ in range(int(k) - 1):
            W = W @ S
            W.data[:] = 1  # a pattern: keep the counts from growing
    R = (W @ At).tocsr()
    return _csr_arrays(R)
