"""Procedural meshes: tet boxes, balls and capsules; triangle strips, spheres, cylinders, a fold.

Every generator returns a validated mesh (tets positively oriented, surfaces outward or +z) and
raises :class:`~skinsim.mesh.validation.MeshError` naming the generator on bad parameters. Tests,
cases and benchmarks build their meshes here.
"""

from __future__ import annotations

from typing import Sequence, Union

import numpy as np
import skfem

from .topology import Surface, edges
from .validation import MeshError, validate_tets

# --------------------------------------------------------------------------------------------
# procedural tet meshes


def _finish_tets(points: np.ndarray, tets: np.ndarray, source: str) -> skfem.MeshTet1:
    tets = validate_tets(points, tets, source=source, fix_orientation=True)
    return skfem.MeshTet1(np.ascontiguousarray(points), tets)


def _triple(value) -> tuple:
    return tuple(np.broadcast_to(np.asarray(value), (3,)).tolist())


def box_tets(size: Sequence[float] = (1.0, 1.0, 1.0),
             divisions: Union[int, Sequence[int]] = (4, 4, 4),
             origin: Sequence[float] = (0.0, 0.0, 0.0)) -> skfem.MeshTet1:
    """A box ``[origin, origin + size]`` (m) split into ``divisions`` cubes, six tets each.

    ``skfem.MeshTet.init_tensor``, reoriented positively. ``divisions`` an int or three ints.
    """
    size = _triple(size)
    divisions = _triple(divisions)
    origin = _triple(origin)
    if min(size) <= 0:
        raise MeshError(f"box_tets: size must be positive, got {size}")
    if min(divisions) < 1 or any(int(n) != n for n in divisions):
        raise MeshError(f"box_tets: divisions must be positive integers, got {divisions}")
    axes = [o + np.linspace(0.0, s, int(n) + 1) for o, s, n in zip(origin, size, divisions, strict=True)]
    m = skfem.MeshTet.init_tensor(*axes)
    return _finish_tets(m.p, m.t, "box_tets")


def _unit_ball(refine: int):
    if int(refine) != refine or refine < 0:
        raise MeshError(f"refine must be a non-negative integer, got {refine}")
    return skfem.MeshTet.init_ball(int(refine))


def ball_tets(radius: float = 1.0, refine: int = 3,
              center: Sequence[float] = (0.0, 0.0, 0.0)) -> skfem.MeshTet1:
    """A ball of ``radius`` (m): ``skfem.MeshTet.init_ball(refine)`` scaled and reoriented.

    ``8·8^refine`` tets; the boundary nodes lie on the sphere, so the volume converges to
    ``4/3 π r³`` from below as ``refine`` grows.
    """
    if radius <= 0:
        raise MeshError(f"ball_tets: radius must be positive, got {radius}")
    m = _unit_ball(refine)
    points = radius * m.p + np.asarray(center, dtype=np.float64).reshape(3, 1)
    return _finish_tets(points, m.t, "ball_tets")


_AXIS_ROWS = {"x": [2, 0, 1], "y": [1, 2, 0], "z": [0, 1, 2]}  # cyclic: orientation preserved


def _axis_rows(axis: str) -> list:
    if axis not in _AXIS_ROWS:
        raise MeshError(f"axis must be one of 'x', 'y', 'z', got {axis!r}")
    return _AXIS_ROWS[axis]


def capsule_tets(radius: float = 0.5, length: float = 1.0, axis: str = "z", refine: int = 2,
                 center: Sequence[float] = (0.0, 0.0, 0.0)) -> skfem.MeshTet1:
    """A capsule: a cylinder of ``radius`` and ``length`` (m) along ``axis``, hemispherical caps.

    Total extent along the axis is ``length + 2·radius``; analytic volume
    ``π r² length + 4/3 π r³``.

    Construction: the ball of :func:`ball_tets` (``refine``) is made of faces on its equatorial
    plane, so it splits there into two hemispheres; they are moved apart by ``length`` and the gap
    is filled by extruding the equatorial disk triangulation in layers about as thick as its
    edges, each prism split into three tets by the lowest-vertex-id rule (conforming between
    neighbours). The nodes on the equator stay on the cylinder, so the volume converges as
    ``refine`` grows.
    """
    if radius <= 0 or length < 0:
        raise MeshError(f"capsule_tets: need radius > 0 and length >= 0, got {radius}, {length}")
    rows = _axis_rows(axis)
    m = _unit_ball(refine)
    p, t = m.p, m.t
    tol = 1e-12
    on_plane = np.abs(p[2]) <= tol
    half = length / (2.0 * radius)  # half gap in unit-ball units
    if half == 0.0:
        points, tets = p, t
    else:
        facets = m.facets
        disk = facets[:, np.all(on_plane[facets], axis=0)]
        edge_lengths = [np.linalg.norm(p[:, disk[a]] - p[:, disk[(a + 1) % 3]], axis=0)
                        for a in range(3)]
        n_layers = max(1, int(np.ceil(2.0 * half / np.mean(edge_lengths))))

        n = p.shape[1]
        plane_nodes = np.flatnonzero(on_plane)
        lower_nodes = np.flatnonzero(p[2] < -tol)
        upper_nodes = np.flatnonzero(p[2] > tol)
        n_plane = plane_nodes.size
        plane_slot = np.full(n, -1)
        plane_slot[plane_nodes] = np.arange(n_plane)

        # new numbering: lower half, then layers 0..n_layers of the disk, then upper half
        lower_id = np.full(n, -1)
        lower_id[lower_nodes] = np.arange(lower_nodes.size)
        layer0 = lower_nodes.size
        upper_id = np.full(n, -1)
        upper_id[upper_nodes] = layer0 + (n_layers + 1) * n_plane + np.arange(upper_nodes.size)

        def layer_id(layer, nodes):
            return layer0 + layer * n_plane + plane_slot[nodes]

        lower_id[plane_nodes] = layer_id(0, plane_nodes)
        upper_id[plane_nodes] = layer_id(n_layers, plane_nodes)

        z_layers = np.linspace(-half, half, n_layers + 1)
        disk_points = np.concatenate(
            [np.vstack([p[:2, plane_nodes], np.full(n_plane, z)]) for z in z_layers], axis=1)
        points = np.hstack([p[:, lower_nodes] - [[0.0], [0.0], [half]], disk_points,
                            p[:, upper_nodes] + [[0.0], [0.0], [half]]])

        is_upper = p[2, t].sum(axis=0) > 0.0
        tets_lower = lower_id[t[:, ~is_upper]]
        tets_upper = upper_id[t[:, is_upper]]
        i, j, k = np.sort(disk, axis=0)
        prisms = []
        for layer in range(n_layers):
            b = [layer_id(layer, v) for v in (i, j, k)]
            u = [layer_id(layer + 1, v) for v in (i, j, k)]
            # quad (i,j): diagonal i-j'; (j,k): j-k'; (i,k): i-k'  (lowest id to the top)
            prisms += [np.vstack([b[0], b[1], b[2], u[2]]),
                       np.vstack([b[0], b[1], u[1], u[2]]),
                       np.vstack([b[0], u[0], u[1], u[2]])]
        tets = np.hstack([tets_lower, tets_upper] + prisms)
    points = radius * points[rows] + np.asarray(center, dtype=np.float64).reshape(3, 1)
    return _finish_tets(points, tets, "capsule_tets")


# --------------------------------------------------------------------------------------------
# procedural surfaces


def _finish_surface(points: np.ndarray, triangles: np.ndarray, source: str) -> Surface:
    return Surface(points, triangles).validate(source=source)


def triangle_strip(length: float = 1.0, width: float = 0.1, nx: int = 10, ny: int = 1,
                   origin: Sequence[float] = (0.0, 0.0, 0.0)) -> Surface:
    """A flat membrane ``[0, length] × [0, width]`` (m) in the plane z = origin_z, normal +z.

    ``nx × ny`` rectangles, each split into two triangles along the same diagonal:
    ``(nx + 1)(ny + 1)`` vertices, vertex ``(a, b)`` (a along x) has id ``b (nx + 1) + a``.
    """
    if length <= 0 or width <= 0 or nx < 1 or ny < 1:
        raise MeshError(f"triangle_strip: need positive length, width, nx, ny; "
                        f"got {length}, {width}, {nx}, {ny}")
    x = np.linspace(0.0, length, nx + 1)
    y = np.linspace(0.0, width, ny + 1)
    X, Y = np.meshgrid(x, y)  # (ny + 1, nx + 1): id = b (nx + 1) + a
    points = np.vstack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    points += np.asarray(origin, dtype=np.float64).reshape(3, 1)
    ids = np.arange(X.size).reshape(ny + 1, nx + 1)
    v00, v10 = ids[:-1, :-1].ravel(), ids[:-1, 1:].ravel()
    v01, v11 = ids[1:, :-1].ravel(), ids[1:, 1:].ravel()
    triangles = np.hstack([np.vstack([v00, v10, v11]), np.vstack([v00, v11, v01])])
    return _finish_surface(points, triangles, "triangle_strip")


def _subdivide_sphere(points: np.ndarray, triangles: np.ndarray):
    edge_list, t2e = edges(triangles)
    mid = points[:, edge_list[0]] + points[:, edge_list[1]]
    mid /= np.linalg.norm(mid, axis=0)
    m = points.shape[1] + t2e  # midpoint id of edge k (opposite vertex k)
    a, b, c = triangles
    triangles = np.hstack([np.vstack([a, m[2], m[1]]), np.vstack([b, m[0], m[2]]),
                           np.vstack([c, m[1], m[0]]), np.vstack([m[0], m[1], m[2]])])
    return np.hstack([points, mid]), triangles


def sphere_surface(radius: float = 1.0, subdivisions: int = 2,
                   center: Sequence[float] = (0.0, 0.0, 0.0)) -> Surface:
    """An icosphere of ``radius`` (m): ``20·4^subdivisions`` triangles, normals outward.

    Each subdivision splits every triangle into four at its edge midpoints, projected to the
    sphere.
    """
    if radius <= 0 or subdivisions < 0 or int(subdivisions) != subdivisions:
        raise MeshError(f"sphere_surface: need radius > 0 and integer subdivisions >= 0, "
                        f"got {radius}, {subdivisions}")
    g = (1.0 + np.sqrt(5.0)) / 2.0
    points = np.array([[-1, g, 0], [1, g, 0], [-1, -g, 0], [1, -g, 0],
                       [0, -1, g], [0, 1, g], [0, -1, -g], [0, 1, -g],
                       [g, 0, -1], [g, 0, 1], [-g, 0, -1], [-g, 0, 1]], dtype=np.float64).T
    points /= np.linalg.norm(points, axis=0)
    triangles = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
                          [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
                          [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                          [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]).T
    for _ in range(int(subdivisions)):
        points, triangles = _subdivide_sphere(points, triangles)
    points = radius * points + np.asarray(center, dtype=np.float64).reshape(3, 1)
    return _finish_surface(points, triangles, "sphere_surface")


def cylinder_surface(radius: float = 0.5, length: float = 1.0, n_around: int = 16,
                     n_along: int = 8, capped: bool = False, axis: str = "z",
                     center: Sequence[float] = (0.0, 0.0, 0.0)) -> Surface:
    """A cylinder of ``radius`` and ``length`` (m) along ``axis``, centred on ``center``.

    ``n_around`` vertices per ring, ``n_along`` segments along the axis (``n_along + 1`` rings;
    ring ``j`` vertex ``i`` has id ``j·n_around + i``), normals outward. ``capped=True`` closes both
    ends with a fan around a centre vertex (ids ``(n_along + 1)·n_around`` bottom, then top).
    """
    if radius <= 0 or length <= 0 or n_around < 3 or n_along < 1:
        raise MeshError(f"cylinder_surface: need radius, length > 0, n_around >= 3, "
                        f"n_along >= 1; got {radius}, {length}, {n_around}, {n_along}")
    rows = _axis_rows(axis)
    theta = 2.0 * np.pi * np.arange(n_around) / n_around
    z = np.linspace(-0.5 * length, 0.5 * length, n_along + 1)
    points = np.vstack([np.tile(radius * np.cos(theta), n_along + 1),
                        np.tile(radius * np.sin(theta), n_along + 1),
                        np.repeat(z, n_around)])
    ring = np.arange(n_around)
    nxt = (ring + 1) % n_around
    quads = []
    for j in range(n_along):
        a, b = j * n_around + ring, j * n_around + nxt
        c, d = (j + 1) * n_around + nxt, (j + 1) * n_around + ring
        quads += [np.vstack([a, b, c]), np.vstack([a, c, d])]
    triangles = np.hstack(quads)
    if capped:
        bottom, top = points.shape[1], points.shape[1] + 1
        points = np.hstack([points, [[0.0, 0.0], [0.0, 0.0], [z[0], z[-1]]]])
        top_ring = n_along * n_around
        triangles = np.hstack([triangles,
                               np.vstack([np.full(n_around, bottom), nxt, ring]),
                               np.vstack([np.full(n_around, top), top_ring + ring,
                                          top_ring + nxt])])
    points = points[rows] + np.asarray(center, dtype=np.float64).reshape(3, 1)
    return _finish_surface(points, triangles, "cylinder_surface")


def folded_strip(length: float = 1.0, width: float = 0.4, gap: float = 0.02, h: float = 0.04,
                 bend_points: int = 5) -> Surface:
    """A thin U: a lower sheet z = 0 and an upper sheet z = ``gap`` over x in [0, ``length``] (m),
    joined at x = 0 by a half cylinder of radius ``gap / 2``, as one connected strip of width
    ``width`` along y (so the sheets are close in space but far apart *along* the surface).

    The strip is sampled about every ``h`` (m) along and across, and at ``bend_points`` points
    over the bend (its ends included). Vertex ``j`` of row ``i`` has id ``i·n + j`` (rows run along
    the strip from the lower sheet's end at x = ``length``; ``n`` vertices across). Normals point
    out of the U (−z on the lower sheet, +z on the upper). The surface of the fold-safe rebinding
    test.
    """
    if length <= 0 or width <= 0 or gap <= 0 or h <= 0 or bend_points < 2:
        raise MeshError(f"folded_strip: need positive length, width, gap, h and bend_points >= 2; "
                        f"got {length}, {width}, {gap}, {h}, {bend_points}")
    r = gap / 2
    arc = np.pi * r
    total = 2 * length + arc
    s = np.unique(np.concatenate([np.linspace(0, total, int(np.ceil(total / h)) + 1),
                                  np.linspace(length, length + arc, bend_points)]))
    y = np.linspace(0, width, int(np.ceil(width / h)) + 1)
    S, Y = (a.ravel() for a in np.meshgrid(s, y, indexing="ij"))
    lower, bend = S <= length, (S > length) & (S < length + arc)
    theta = (S - length) / r
    x = np.where(lower, length - S, np.where(bend, -r * np.sin(theta), S - length - arc))
    z = np.where(lower, 0.0, np.where(bend, r - r * np.cos(theta), gap))
    idx = np.arange(S.size).reshape(s.size, y.size)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    triangles = np.hstack([np.stack([a, b, c]), np.stack([a, c, d])])
    return _finish_surface(np.stack([x, Y, z]), triangles, "folded_strip")
