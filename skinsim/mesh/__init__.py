"""Meshes in and out of memory: loading, saving, generating, validating, surfaces and adjacency.

This package is the only place that turns a user's mesh (a file, or arrays) into the two kinds of
mesh the simulator uses:

- the **flesh**: a :class:`skfem.MeshTet1` with every tetrahedron positively oriented
  (``det [x1-x0, x2-x0, x3-x0] > 0``) and none degenerate;
- the **skin** (or a target surface): a :class:`Surface`, a triangle membrane in 3D, consistently
  oriented, manifold, with no duplicate, unreferenced or coincident vertices.

Bad input raises :class:`MeshError` (a ``ValueError``) naming the file, when there is one, and the
offending element or vertex ids. The package may read and write mesh files (through meshio, writes
atomic); it knows nothing of materials, states or time.

Modules (each imports only the ones listed before it):

- :mod:`~skinsim.mesh.validation`: :class:`MeshError`, :func:`validate_tets`, :func:`validate_surface`,
  :func:`tet_volumes`, :func:`orient_tets`;
- :mod:`~skinsim.mesh.topology`: :class:`Surface`, :func:`weld_vertices`, :func:`boundary_surface`,
  :func:`edges`, :func:`edge_triangles`, :func:`triangle_neighbors`, :func:`vertex_triangles`,
  :func:`k_ring_triangles`;
- :mod:`~skinsim.mesh.io`: :func:`load_tet_mesh`, :func:`load_surface`, :func:`save_tet_mesh`,
  :func:`save_surface`;
- :mod:`~skinsim.mesh.shapes`: :func:`box_tets`, :func:`ball_tets`, :func:`capsule_tets`,
  :func:`triangle_strip`, :func:`sphere_surface`, :func:`cylinder_surface`, :func:`folded_strip`.

Conventions
-----------
- Arrays in scikit-fem's layout: points ``(3, N)`` float64 (m), tets ``(4, E)``, triangles
  ``(3, T)`` integer.
- Edge ``k`` of a triangle ``(v0, v1, v2)`` is the edge **opposite vertex k**:
  edge 0 = ``(v1, v2)``, edge 1 = ``(v2, v0)``, edge 2 = ``(v0, v1)``. :func:`triangle_neighbors`
  and the ``t2e`` array of :func:`edges` use it.
- A triangle's normal is ``(x1 - x0) × (x2 - x0)`` normalized (counter-clockwise seen from the
  side it points to); closed surfaces point outward.
- Inverted tets are repaired by swapping local nodes 2 and 3; degenerate ones (``|6V|`` at or below
  ``rtol`` times the cube of the element's longest edge) are always errors.
"""

from .io import load_surface, load_tet_mesh, save_surface, save_tet_mesh
from .shapes import ball_tets, box_tets, capsule_tets, cylinder_surface, folded_strip, sphere_surface, triangle_strip
from .topology import (
    Surface,
    boundary_surface,
    edge_triangles,
    edges,
    k_ring_triangles,
    triangle_neighbors,
    vertex_triangles,
    weld_vertices,
)
from .validation import (
    DEGENERATE_RTOL,
    MeshError,
    MeshWarning,
    PathLike,
    orient_tets,
    tet_volumes,
    validate_surface,
    validate_tets,
)

__all__ = [
    "DEGENERATE_RTOL",
    "MeshError",
    "MeshWarning",
    "PathLike",
    "Surface",
    "ball_tets",
    "boundary_surface",
    "box_tets",
    "capsule_tets",
    "cylinder_surface",
    "edge_triangles",
    "edges",
    "folded_strip",
    "k_ring_triangles",
    "load_surface",
    "load_tet_mesh",
    "orient_tets",
    "save_surface",
    "save_tet_mesh",
    "sphere_surface",
    "tet_volumes",
    "triangle_neighbors",
    "triangle_strip",
    "validate_surface",
    "validate_tets",
    "vertex_triangles",
    "weld_vertices",
]
