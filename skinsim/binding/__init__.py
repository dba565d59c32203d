"""Binding of skin vertices to a target surface: closest points, local rebinding, normals.

The skin tracks a target triangle surface (docs/design.md 2.5). Each skin vertex is *bound* to a point on the
target, stored as a triangle id and barycentric coordinates (:class:`Binding`), so the bound point and its
velocity follow the target as it deforms.

- :func:`bind_global` makes the first binding: the exact closest point over the whole target (a KD-tree of
  triangle centroids proposes candidates; a distance bound certifies that none was missed).
- :func:`rebind_local` updates a binding every step, searching only the triangles within the k-ring of the
  currently bound triangle (a precomputed CSR neighbourhood), so a binding never jumps across a fold even
  where the globally closest point lies across it.
- :func:`phong_normals` gives the normal at a binding: area-weighted vertex normals interpolated with the
  barycentric coordinates and renormalized (smooth across edges, unlike face normals).

Correspondence (home point): each skin vertex also keeps a fixed *home point* ``a`` on the target, its
binding in the rest pose. It is just a second :class:`Binding`, made once with
``home = bind_global(skin_rest_points, target_rest_points, target_triangles)`` and never rebound; every step
``home.points(target_points, target_triangles)`` carries it along with the deformed target and
``home.velocities(target_velocities, target_triangles)`` gives its velocity ``v_a``.

Arrays follow scikit-fem's layout: points ``(3, N)``, triangles ``(3, T)`` int. Everything that runs per time
step is vectorized over vertices (no Python loop per vertex or triangle). This package touches no mesh
object: neighbourhoods come in as plain CSR arrays (``skinsim.mesh.k_ring_triangles`` builds them).

Modules (each imports only the ones listed before it): :mod:`~skinsim.binding.closest` (exact closest
points on triangles), :mod:`~skinsim.binding.bind` (:class:`Binding`, :func:`bind_global`,
:func:`rebind_local`), :mod:`~skinsim.binding.normals` (:func:`vertex_normals`, :func:`phong_normals`),
:mod:`~skinsim.binding.boundary` (open targets: :class:`OpenBoundary` keeps a skin vertex that reaches a
boundary edge from sliding past it; :func:`boundary_edges`, :func:`on_boundary`, :func:`clamp_normals`).
"""

from .bind import Binding, BindingError, bind_global, rebind_local
from .boundary import OpenBoundary, boundary_edges, clamp_normals, on_boundary
from .closest import closest_point_on_triangles
from .normals import phong_normals, vertex_normals

__all__ = [
    "BindingError",
    "Binding",
    "closest_point_on_triangles",
    "bind_global",
    "rebind_local",
    "vertex_normals",
    "phong_normals",
    "boundary_edges",
    "on_boundary",
    "clamp_normals",
    "OpenBoundary",
]
