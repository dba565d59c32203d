"""The rest mapping: scikit-fem's affine mapping with a given rest matrix per element.

This module is skinsim's one extension of scikit-fem (docs/design.md §3). A P1 element is mapped from
scikit-fem's reference simplex by ``X_ref ↦ x0 + Ds X_ref``; scikit-fem differentiates basis
functions through the Jacobian of that map. :class:`MappingRest` keeps the spatial map (the 3D nodal
positions of the mesh) but replaces the Jacobian by a **given** per-element rest matrix ``Dm``:

- tets: ``Dm`` is 3×3 (columns ``X[t[j+1]] − X[t[0]]``, skfem's ``MappingAffine.A`` convention);
- surface triangles in 3D: ``Dm`` is 2×2, the rest edges written in a local orthonormal frame of each
  triangle. scikit-fem has no manifold meshes; this mapping is what makes a triangle mesh in 3D work.

With the unknown field the **current position** ``x`` (a vector P1 field), ``grad(x)`` on a basis
built with this mapping is the deformation gradient ``F = Ds Dm⁻¹``: 3×3 for tets, 3×2 for the
membrane. The integration weights ``dx`` are ``|det Dm|`` times the reference weights, i.e. they sum to
the rest volume ``V0 = |det Dm| / 6`` per tet and the rest area ``A0 = |det Dm| / 2`` per triangle.
Retargeting the rest state is a new mapping (:func:`basis_with_rest`): the mesh, the quadrature and the
dof numbering stay.

Dof ordering: scikit-fem's ``ElementVector`` interleaves the components node by node, dof
``3 n + c`` is component ``c`` of node ``n`` (``basis.nodal_dofs[c, n]``); use :func:`to_dofs` and
:func:`from_dofs` rather than relying on it.

This module touches only scikit-fem's mapping/basis API; it holds no physics.
"""

from __future__ import annotations

import numpy as np
from numpy import ndarray
from skfem import CellBasis, ElementTetP1, ElementTetP2, ElementTriP1, ElementVector, MeshTet1, MeshTri1
from skfem.mapping import MappingAffine

__all__ = [
    "MappingRest",
    "rest_matrices_tet",
    "rest_matrices_tri",
    "surface_mesh",
    "tet_basis",
    "p2_nodes",
    "p1_submesh",
    "surface_basis",
    "basis_with_rest",
    "to_dofs",
    "from_dofs",
    "deformation_gradient",
]


def _as_points(X: ndarray, name: str = "X") -> ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[0] != 3:
        raise ValueError(f"{name} must be (3, N) positions in skfem layout, got shape {X.shape}")
    return X


def _as_connectivity(t: ndarray, nnodes: int, npoints: int, name: str) -> ndarray:
    t = np.asarray(t)
    if t.ndim != 2 or t.shape[0] != nnodes or not np.issubdtype(t.dtype, np.integer):
        raise ValueError(
            f"{name} must be ({nnodes}, E) integer connectivity in skfem layout, got shape "
            f"{t.shape} and dtype {t.dtype}"
        )
    if t.size and (t.min() < 0 or t.max() >= npoints):
        raise ValueError(f"{name} refers to nodes outside 0..{npoints - 1}")
    return t


def rest_matrices_tet(X: ndarray, t: ndarray) -> ndarray:
    """Rest edge matrices of tets.

    Parameters
    ----------
    X
        (3, N) rest positions, m.
    t
        (4, E) tet connectivity.

    Returns
    -------
    Dm
        (3, 3, E), m: column ``j`` is ``X[:, t[j + 1]] − X[:, t[0]]`` (the ``A`` of scikit-fem's
        ``MappingAffine``). The rest volume is ``|det Dm| / 6``.
    """
    X = _as_points(X)
    t = _as_connectivity(t, 4, X.shape[1], "t")
    return np.stack([X[:, t[j + 1]] - X[:, t[0]] for j in range(3)], axis=1)


def rest_matrices_tri(X: ndarray, t: ndarray) -> tuple[ndarray, ndarray]:
    """Rest edge matrices of triangles in 3D, in a local orthonormal frame of each triangle.

    Parameters
    ----------
    X
        (3, N) rest positions, m.
    t
        (3, T) triangle connectivity.

    Returns
    -------
    Dm
        (2, 2, T), m: the rest edges ``X[t[1]] − X[t[0]]``, ``X[t[2]] − X[t[0]]`` in the frame;
        upper triangular with a positive diagonal, ``Dm[0, 0]`` the length of the first edge. The rest
        area is ``det Dm / 2``.
    frame
        (3, 2, T), dimensionless: orthonormal columns ``e1`` (along the first edge) and ``e2`` (in the
        plane, toward the third node), so that ``Ds_rest = frame @ Dm``.

    Raises
    ------
    ValueError
        If a triangle is degenerate (zero area); the message names the first ones.
    """
    X = _as_points(X)
    t = _as_connectivity(t, 3, X.shape[1], "triangles")
    d1 = X[:, t[1]] - X[:, t[0]]
    d2 = X[:, t[2]] - X[:, t[0]]
    l1 = np.linalg.norm(d1, axis=0)
    normal = np.cross(d1, d2, axis=0)
    twice_area = np.linalg.norm(normal, axis=0)
    scale = np.maximum(l1 * np.linalg.norm(d2, axis=0), np.finfo(float).tiny)
    bad = np.nonzero(twice_area <= 1e-14 * scale)[0]
    if bad.size:
        raise ValueError(f"degenerate (zero-area) rest triangles: {bad[:10].tolist()}{' ...' if bad.size > 10 else ''}")
    e1 = d1 / l1
    e2 = np.cross(normal / twice_area, e1, axis=0)
    Dm = np.zeros((2, 2, t.shape[1]))
    Dm[0, 0] = l1
    Dm[0, 1] = np.einsum("it,it->t", e1, d2)
    Dm[1, 1] = np.einsum("it,it->t", e2, d2)
    return Dm, np.stack([e1, e2], axis=1)


class MappingRest(MappingAffine):
    """Affine mapping whose Jacobian is a given per-element rest matrix ``Dm``.

    Parameters
    ----------
    mesh
        ``MeshTet1`` (flesh) or ``MeshTri1`` holding **3D** points (skin; build it with
        :func:`surface_mesh`). ``mesh.p`` (3, N), m, gives the spatial coordinates.
    Dm
        (d, d, E) rest matrices, m, d = 3 for tets and 2 for triangles (any invertible matrices: a
        retargeted rest state need not come from nodal positions).

    What is meaningful, and what scikit-fem's ``CellBasis`` calls:

    - ``A``, ``detA``, ``invA`` and therefore ``DF``, ``detDF``, ``invDF``: the rest chart
      ``Dm`` (d×d). ``invDF`` turns reference gradients into rest gradients, so ``grad`` of a
      vector P1 field is ``Ds Dm⁻¹``; ``|detDF|`` scales the quadrature weights (``basis.dx``).
    - ``b``, ``F(X)``: spatial coordinates, ``x0 + Ds(mesh.p) X`` (3, nelems, nqp), used for
      ``basis.doflocs`` and ``w.x``; they are positions in ``mesh.p``, not in the rest chart.
    - ``invF``: tets only (inverse of the spatial map, for ``probes``/``interpolator``); a triangle
      in 3D has no inverse map, so it raises ``NotImplementedError``.
    - ``G``, ``detDG``, ``normals`` (facet bases) raise ``NotImplementedError``: a rest state is
      per element; build facet integrals on the mesh's own mapping.
    """

    def __init__(self, mesh, Dm: ndarray):
        super().__init__(mesh)
        p = np.asarray(mesh.p, dtype=np.float64)
        if p.shape[0] != 3:
            raise ValueError(
                f"MappingRest needs a mesh with 3D points, got mesh.p of shape "
                f"{p.shape}; build surface meshes with skinsim.mapping.surface_mesh"
            )
        d = mesh.t.shape[0] - 1
        if d not in (2, 3):
            raise ValueError(f"MappingRest supports triangles and tets, got {mesh.t.shape[0]} nodes per element")
        Dm = np.asarray(Dm, dtype=np.float64)
        if Dm.shape != (d, d, mesh.t.shape[1]):
            raise ValueError(f"Dm must have shape {(d, d, mesh.t.shape[1])} for this mesh, got {Dm.shape}")
        self.dim = d
        """Dimension of the reference element and the rest chart (3 tets, 2 triangles)."""
        self._A = Dm
        if d == 3:
            detA = np.linalg.det(np.moveaxis(Dm, -1, 0))
        else:
            detA = Dm[0, 0] * Dm[1, 1] - Dm[0, 1] * Dm[1, 0]
        scale = np.prod(np.linalg.norm(Dm, axis=0), axis=0)
        bad = np.nonzero(~(np.abs(detA) > 1e-14 * scale))[0]
        if bad.size:
            raise ValueError(
                f"singular rest matrices Dm at elements {bad[:10].tolist()}{' ...' if bad.size > 10 else ''}"
            )
        self._detA = detA
        self._invA = np.moveaxis(np.linalg.inv(np.moveaxis(Dm, -1, 0)), 0, -1)
        t = mesh.t
        self._b = p[:, t[0]]
        self.spatial_edges = np.stack([p[:, t[j + 1]] - p[:, t[0]] for j in range(d)], axis=1)
        """(3, d, E), m: edge matrix of ``mesh.p`` (the spatial map ``x0 + spatial_edges X``)."""

    @property
    def Dm(self) -> ndarray:
        """(d, d, E), m: the rest matrices."""
        return self._A

    @property
    def rest_measure(self) -> ndarray:
        """(E,): rest volume (m³, tets) or rest area (m², triangles), ``|det Dm| / d!``."""
        return np.abs(self._detA) / (6.0 if self.dim == 3 else 2.0)

    def with_rest(self, Dm: ndarray) -> MappingRest:
        """The same mesh with another rest state ``Dm`` (d, d, E)."""
        return type(self)(self.mesh, Dm)

    def F(self, X, tind=None):
        S, b = (self.spatial_edges, self._b) if tind is None else (self.spatial_edges[:, :, tind], self._b[:, tind])
        if X.ndim == 2:
            return np.einsum("ijk,jl->ikl", S, X) + b[:, :, None]
        if X.ndim == 3:
            return np.einsum("ijk,jkl->ikl", S, X) + b[:, :, None]
        raise NotImplementedError

    def invF(self, x, tind=None):
        if self.dim != 3:
            raise NotImplementedError(
                "MappingRest.invF: a triangle in 3D has no inverse map (points off the surface "
                "have no reference coordinates); probes/interpolator are not available on "
                "surface bases"
            )
        S, b = (self.spatial_edges, self._b) if tind is None else (self.spatial_edges[:, :, tind], self._b[:, tind])
        invS = np.moveaxis(np.linalg.inv(np.moveaxis(S, -1, 0)), 0, -1)
        return np.einsum("ijk,jkl->ikl", invS, x - b[:, :, None])

    def _no_facets(self, *args, **kwargs):
        raise NotImplementedError(
            "MappingRest has no facet mapping: a rest state is per element; build a FacetBasis "
            "on the mesh's own mapping (tets) instead"
        )

    G = detDG = normals = _no_facets

    def _init_boundary_mapping(self):
        self._no_facets()


def surface_mesh(points: ndarray, triangles: ndarray) -> MeshTri1:
    """A scikit-fem triangle mesh carrying a surface in 3D (topology and 3D points).

    ``MeshTri1`` is built with ``sort_t=False`` (scikit-fem sorts triangle connectivity by default,
    which would reorder the nodes ``Dm`` refers to) and its points stay 3D. Only bases from
    :func:`surface_basis` / :class:`MappingRest` may be built on it: its default mapping assumes
    2D points. Topology (facets, boundary) and coordinate queries (``get_dofs(lambda x: ...)``,
    ``facets_satisfying``) work on the 3D points.

    Parameters
    ----------
    points
        (3, N) positions, m.
    triangles
        (3, T) connectivity.
    """
    points = _as_points(points, "points")
    triangles = _as_connectivity(triangles, 3, points.shape[1], "triangles")
    # validate=False: scikit-fem's validation expects 2D points for a MeshTri1
    return MeshTri1(np.ascontiguousarray(points), np.ascontiguousarray(triangles), sort_t=False, validate=False)


def tet_basis(mesh: MeshTet1, Dm: ndarray | None = None, intorder: int | None = None, order: int = 1) -> CellBasis:
    """Vector P1 (or, with ``order=2``, P2) basis on a tet mesh with the rest mapping.

    Parameters
    ----------
    mesh
        ``MeshTet1``; ``mesh.p`` (3, N), m.
    Dm
        (3, 3, E) rest matrices, m; default :func:`rest_matrices_tet` of ``mesh.p``.
    intorder
        Quadrature order; default scikit-fem's (2: four points, exact for the consistent mass). A P1
        ``F`` is constant per element, so ``intorder=1`` gives the same force and tangent at a quarter
        of the material work.
    order
        1 (``ElementTetP1``) or 2 (``ElementTetP2``: dofs ``3 k + c`` over the vertices, then the edge
        midpoints in ``mesh.edges`` order; :func:`p2_nodes`). The rest mapping stays affine per tet:
        ``Dm`` maps the reference tet onto the rest tet of the vertices, and a P2 field's gradient is
        taken through it (a P2 rest shape with curved edges is not represented).
    """
    if not isinstance(mesh, MeshTet1):
        raise ValueError(f"tet_basis needs a skfem.MeshTet1, got {type(mesh).__name__}")
    if order not in (1, 2):
        raise ValueError(f"tet_basis: order must be 1 or 2, got {order!r}")
    if Dm is None:
        Dm = rest_matrices_tet(mesh.p, mesh.t)
    element = ElementTetP1() if order == 1 else ElementTetP2()
    return CellBasis(mesh, ElementVector(element), mapping=MappingRest(mesh, Dm), intorder=intorder)


def p2_nodes(mesh: MeshTet1) -> ndarray:
    """(3, nv + ne), m: the nodes of a P2 field on ``mesh``, the vertices then the edge midpoints (the
    order of the dofs of :func:`tet_basis` with ``order=2``)."""
    p = np.asarray(mesh.p, dtype=np.float64)
    return np.hstack([p, 0.5 * (p[:, mesh.edges[0]] + p[:, mesh.edges[1]])])


def p1_submesh(mesh: MeshTet1) -> ndarray:
    """(4, 8E) tets of the P1 sub-mesh of a P2 field: each tet split in eight on its vertices and edge
    midpoints, numbered as :func:`p2_nodes`, so a P2 position field (3, nv + ne) is a P1 mesh for VTU/USD
    output as it stands (scikit-fem's ``refined()``, whose new points are the edge midpoints in
    ``mesh.edges`` order)."""
    return np.asarray(mesh.refined().t)


def surface_basis(
    points, triangles: ndarray | None = None, Dm: ndarray | None = None, intorder: int | None = None
) -> CellBasis:
    """Vector (3-component) P1 basis on a triangle surface in 3D with the rest mapping.

    Parameters
    ----------
    points
        (3, N) positions, m; or a mesh from :func:`surface_mesh` (then ``triangles`` is omitted).
    triangles
        (3, T) connectivity.
    Dm
        (2, 2, T) rest matrices in local frames, m; default :func:`rest_matrices_tri` of the points.
    intorder
        Quadrature order; default scikit-fem's (2: three points).

    ``grad`` of the position field is the 3×2 membrane deformation gradient ``F = Ds Dm⁻¹``.
    """
    if isinstance(points, MeshTri1):
        mesh = points
    elif triangles is None:
        raise ValueError("surface_basis: triangles (3, T) are needed with a points array")
    else:
        mesh = surface_mesh(points, triangles)
    if Dm is None:
        Dm = rest_matrices_tri(mesh.p, mesh.t)[0]
    return CellBasis(mesh, ElementVector(ElementTriP1(), dim=3), mapping=MappingRest(mesh, Dm), intorder=intorder)


def basis_with_rest(basis: CellBasis, Dm: ndarray) -> CellBasis:
    """The same basis (mesh, element, quadrature, dofs) with a new rest state ``Dm`` (d, d, E)."""
    return CellBasis(
        basis.mesh, basis.elem, mapping=basis.mapping.with_rest(Dm), quadrature=basis.quadrature, dofs=basis.dofs
    )


def to_dofs(x: ndarray, basis) -> ndarray:
    """Nodal vectors (3, N) → a dof vector (basis.N,) in the basis' numbering."""
    x = np.asarray(x)
    nodal = basis.nodal_dofs
    if x.shape != nodal.shape:
        raise ValueError(f"expected nodal vectors of shape {nodal.shape}, got {x.shape}")
    u = np.zeros(basis.N, dtype=x.dtype)
    u[nodal] = x
    return u


def from_dofs(u: ndarray, basis) -> ndarray:
    """A dof vector (basis.N,) → nodal vectors (3, N); the inverse of :func:`to_dofs`."""
    u = np.asarray(u)
    if u.shape != (basis.N,):
        raise ValueError(f"expected a dof vector of shape ({basis.N},), got {u.shape}")
    return u[basis.nodal_dofs]


def deformation_gradient(basis, x: ndarray) -> ndarray:
    """``F = Ds Dm⁻¹`` at the quadrature points, (3, d, nelems, nqp), from positions x (3, N), m."""
    return np.asarray(basis.interpolate(to_dofs(x, basis)).grad)
