"""Meshes in and out of memory: loading, saving, generating, validating, surfaces and adjacency.

This module is the only place that turns a user's mesh (a file, or arrays) into the two kinds of
mesh the simulator uses:

- the **flesh**: a :class:`skfem.MeshTet1` with every tetrahedron positively oriented
  (``det [x1-x0, x2-x0, x3-x0] > 0``) and none degenerate;
- the **skin** (or a target surface): a :class:`Surface`, a triangle membrane in 3D, consistently
  oriented, manifold, with no duplicate, unreferenced or coincident vertices.

Bad input raises :class:`MeshError` (a ``ValueError``) naming the file, when there is one, and the
offending element or vertex ids. The module may read and write mesh files (through meshio, writes
atomic); it knows nothing of materials, states or time.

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

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .atomic import atomic_write

import skfem

logger = logging.getLogger(__name__)

PathLike = Union[str, os.PathLike]

#: Default relative tolerance for degenerate elements: ``|6V| <= rtol·L³`` (tets),
#: ``2A <= rtol·L²`` (triangles), ``L`` the element's longest edge.
DEGENERATE_RTOL = 1e-10

_TET_CELL_TYPES = ("tetra", "tetra10")
_SURFACE_CELL_TYPES = ("triangle", "quad", "polygon")
_MAX_IDS_SHOWN = 10


# --------------------------------------------------------------------------------------------
# errors


class MeshError(ValueError):
    """Invalid mesh input: the message names the file (if any) and the offending ids.

    Attributes
    ----------
    source : str or None
        The file (or generator) the mesh came from.
    ids : ndarray or None
        All offending element or vertex ids (the message shows the first ten and the count).
    """

    def __init__(self, message: str, *, source: Optional[str] = None,
                 ids: Optional[np.ndarray] = None):
        super().__init__(message)
        self.source = source
        self.ids = None if ids is None else np.asarray(ids)

    def __reduce__(self):
        # keyword-only arguments do not survive the default exception pickling (Dask workers)
        return (_rebuild_mesh_error, (str(self), self.source, self.ids))


def _rebuild_mesh_error(message, source, ids):
    return MeshError(message, source=source, ids=ids)


def _ids_text(ids: np.ndarray) -> str:
    ids = np.asarray(ids).ravel()
    shown = ", ".join(str(int(i)) for i in ids[:_MAX_IDS_SHOWN])
    more = f", ... ({ids.size - _MAX_IDS_SHOWN} more)" if ids.size > _MAX_IDS_SHOWN else ""
    return f"[{shown}{more}]"


def _fail(source: Optional[PathLike], count_what: str, kind: str, ids: np.ndarray,
          hint: str = "") -> MeshError:
    """Build the error ``"<file>: <n> <what>: <kind> ids [..]<hint>"``."""
    ids = np.unique(np.asarray(ids, dtype=np.int64).ravel())
    prefix = f"{source}: " if source is not None else ""
    message = f"{prefix}{ids.size} {count_what}: {kind} ids {_ids_text(ids)}{hint}"
    return MeshError(message, source=None if source is None else str(source), ids=ids)


def _plain_error(source: Optional[PathLike], message: str) -> MeshError:
    prefix = f"{source}: " if source is not None else ""
    return MeshError(prefix + message, source=None if source is None else str(source))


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


# --------------------------------------------------------------------------------------------
# validation


def tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed tet volumes ``det[x1-x0, x2-x0, x3-x0] / 6``, shape (E,), m³.

    ``points`` (3, N) m, ``tets`` (4, E). Positive for a positively oriented tet.
    """
    x0, x1, x2, x3 = (points[:, tets[i]] for i in range(4))
    return np.einsum("ij,ij->j", np.cross(x1 - x0, x2 - x0, axis=0), x3 - x0) / 6.0


def orient_tets(points: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reorder inverted tets (``det < 0``) by swapping local nodes 2 and 3.

    Returns ``(tets, flipped)``: a reoriented copy (4, E) and the ids of the tets that were
    flipped. Degenerate tets are left as they are (see :func:`validate_tets`).
    """
    tets = np.array(tets, copy=True)
    flipped = np.flatnonzero(tet_volumes(points, tets) < 0.0)
    tets[2, flipped], tets[3, flipped] = tets[3, flipped], tets[2, flipped].copy()
    return tets, flipped


def _check_points(points: np.ndarray, source) -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[0] != 3:
        raise _plain_error(source, f"points must have shape (3, N), got {points.shape}")
    if not np.issubdtype(points.dtype, np.number):
        raise _plain_error(source, f"points must be numeric, got dtype {points.dtype}")
    points = points.astype(np.float64, copy=False)
    bad = np.flatnonzero(~np.all(np.isfinite(points), axis=0))
    if bad.size:
        raise _fail(source, "vertices with NaN or infinite coordinates", "vertex", bad)
    return points


def _check_cells(cells: np.ndarray, n_points: int, n_nodes: int, name: str,
                 source) -> np.ndarray:
    cells = np.asarray(cells)
    if cells.ndim != 2 or cells.shape[0] != n_nodes:
        raise _plain_error(source, f"{name} must have shape ({n_nodes}, M), got {cells.shape}")
    if cells.shape[1] == 0:
        raise _plain_error(source, f"no {name}")
    if not np.issubdtype(cells.dtype, np.integer):
        as_int = cells.astype(np.int64)
        if not np.array_equal(as_int, cells):
            raise _plain_error(source, f"{name} must hold integer vertex ids, "
                                       f"got dtype {cells.dtype}")
        cells = as_int
    cells = cells.astype(np.intp, copy=False)
    bad = np.flatnonzero(np.any((cells < 0) | (cells >= n_points), axis=0))
    if bad.size:
        raise _fail(source, f"{name} with vertex ids out of range [0, {n_points})",
                    "element", bad)
    return cells


def _longest_edge(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    n = cells.shape[0]
    longest = np.zeros(cells.shape[1])
    for a in range(n):
        for b in range(a + 1, n):
            d = np.linalg.norm(points[:, cells[a]] - points[:, cells[b]], axis=0)
            np.maximum(longest, d, out=longest)
    return longest


def _check_no_duplicates(cells: np.ndarray, source, what: str, kind: str) -> None:
    """Raise ``_fail(source, what, kind, ids)`` when cells repeat the vertex set of an earlier cell
    (``ids``: the later copies)."""
    _, first, counts = np.unique(np.sort(cells, axis=0), axis=1, return_index=True,
                                 return_counts=True)
    if np.any(counts > 1):
        raise _fail(source, what, kind, np.setdiff1d(np.arange(cells.shape[1]), first))


def validate_tets(points: np.ndarray, tets: np.ndarray, source: Optional[PathLike] = None,
                  fix_orientation: bool = False, rtol: float = DEGENERATE_RTOL) -> np.ndarray:
    """Check a tet mesh and return its connectivity, inverted tets reoriented if asked.

    Parameters
    ----------
    points : (3, N) float, m
    tets : (4, E) int
    source : the file (or generator) name for messages
    fix_orientation : reorient inverted tets (swap local nodes 2 and 3) and log how many,
        instead of raising
    rtol : a tet is degenerate when ``|6V| <= rtol·L³``, ``L`` its longest edge

    Returns
    -------
    tets : (4, E) intp, every tet positively oriented

    Raises
    ------
    MeshError
        Non-finite coordinates (vertex ids), ids out of range or negative (element ids), degenerate
        tets (element ids), duplicate tets (element ids), inverted tets when not fixing them
        (element ids). Vertices no tet references are allowed (:func:`load_tet_mesh` drops them).
    """
    points = _check_points(points, source)
    tets = _check_cells(tets, points.shape[1], 4, "tetrahedra", source)
    six_v = 6.0 * tet_volumes(points, tets)
    degenerate = np.flatnonzero(np.abs(six_v) <= rtol * _longest_edge(points, tets) ** 3)
    if degenerate.size:
        raise _fail(source, f"degenerate tetrahedra (|6V| <= {rtol:g}·L³, L the longest edge)",
                    "element", degenerate)
    _check_no_duplicates(tets, source, "duplicate tetrahedra (same four vertices as an earlier one)",
                         "element")
    inverted = np.flatnonzero(six_v < 0.0)
    if inverted.size:
        if not fix_orientation:
            raise _fail(source, "inverted tetrahedra (det < 0)", "element", inverted,
                        "; pass fix_orientation=True to reorient them")
        tets = tets.copy()
        tets[2, inverted], tets[3, inverted] = tets[3, inverted], tets[2, inverted].copy()
        prefix = f"{source}: " if source is not None else ""
        logger.info("%sreoriented %d of %d inverted tetrahedra (swapped local nodes 2 and 3): "
                    "ids %s", prefix, inverted.size, tets.shape[1], _ids_text(inverted))
    return tets


def validate_surface(points: np.ndarray, triangles: np.ndarray,
                     source: Optional[PathLike] = None, require_manifold: bool = True,
                     rtol: float = DEGENERATE_RTOL) -> None:
    """Check a triangle surface; raise :class:`MeshError` on the first problem found.

    Parameters
    ----------
    points : (3, N) float, m
    triangles : (3, T) int
    source : the file name for messages
    require_manifold : reject edges shared by more than two triangles
    rtol : a triangle has zero area when ``2A <= rtol·L²``, ``L`` its longest edge

    Checks, in order (the ids named in the message): non-finite coordinates (vertices), ids out of
    range or negative (triangles), zero-area triangles (triangles), duplicate triangles
    (triangles), unreferenced vertices (vertices), coincident vertices referenced by different
    triangles (vertices), non-manifold edges (the triangles on them), inconsistent orientation
    across a manifold edge (the triangle pairs).
    """
    points = _check_points(points, source)
    triangles = _check_cells(triangles, points.shape[1], 3, "triangles", source)
    x0, x1, x2 = (points[:, triangles[i]] for i in range(3))
    twice_area = np.linalg.norm(np.cross(x1 - x0, x2 - x0, axis=0), axis=0)
    zero = np.flatnonzero(twice_area <= rtol * _longest_edge(points, triangles) ** 2)
    if zero.size:
        raise _fail(source, f"zero-area triangles (2A <= {rtol:g}·L², L the longest edge)",
                    "triangle", zero)
    _check_no_duplicates(triangles, source,
                         "duplicate triangles (same three vertices as an earlier one)", "triangle")
    referenced = np.zeros(points.shape[1], dtype=bool)
    referenced[triangles.ravel()] = True
    if not referenced.all():
        raise _fail(source, "unreferenced vertices (in no triangle)", "vertex",
                    np.flatnonzero(~referenced))
    coincident = _coincident_pairs(points)
    if coincident.size:
        raise _fail(source, "coincident vertices (same position, different ids; weld them, "
                            "e.g. weld_vertices or load_surface(weld=True))", "vertex",
                    coincident.ravel())
    edge_ids, _ = _edge_ids(triangles)
    counts = np.bincount(edge_ids.ravel())
    if require_manifold and np.any(counts > 2):
        bad_edges = np.flatnonzero(counts > 2)
        on_bad = np.flatnonzero(np.any(np.isin(edge_ids, bad_edges), axis=0))
        raise _fail(source, f"triangles on {bad_edges.size} non-manifold edges "
                            "(shared by more than two triangles)", "triangle", on_bad)
    # On a consistently oriented manifold edge the two triangles traverse it in opposite
    # directions; the same direction twice means one of them is flipped.
    first_v = triangles[[1, 2, 0]].ravel()
    second_v = triangles[[2, 0, 1]].ravel()
    forward = first_v < second_v
    eid = edge_ids.ravel()
    manifold = counts[eid] == 2
    n_forward = np.bincount(eid[manifold], weights=forward[manifold], minlength=counts.size)
    bad_edges = np.flatnonzero((counts == 2) & (n_forward != 1))
    if bad_edges.size:
        on_bad = np.flatnonzero(np.any(np.isin(edge_ids, bad_edges), axis=0))
        raise _fail(source, f"triangles inconsistently oriented across {bad_edges.size} edges "
                            "(both traverse the shared edge the same way)", "triangle", on_bad)


def _coincident_pairs(points: np.ndarray) -> np.ndarray:
    """Pairs (K, 2) of distinct vertices closer than 1e-12 of the bounding-box diagonal."""
    if points.shape[1] < 2:
        return np.zeros((0, 2), dtype=np.intp)
    diagonal = float(np.linalg.norm(np.ptp(points, axis=1)))
    tree = cKDTree(points.T)
    return tree.query_pairs(r=1e-12 * diagonal, output_type="ndarray")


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
# files


def _read(path: PathLike):
    import meshio

    path = Path(path)
    if not path.is_file():
        raise _plain_error(path, "cannot read mesh: no such file")
    try:
        return meshio.read(path)
    except (Exception, SystemExit) as error:  # meshio exits instead of raising on some formats
        detail = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
        raise _plain_error(path, f"cannot read mesh ({detail})") from error


def _cell_summary(mesh) -> str:
    if not mesh.cells:
        return "no cells"
    counts: dict[str, int] = {}
    for block in mesh.cells:
        counts[block.type] = counts.get(block.type, 0) + len(block.data)
    return ", ".join(f"{k} ({v})" for k, v in counts.items())


def load_tet_mesh(path: PathLike, fix_orientation: bool = True) -> skfem.MeshTet1:
    """Read a tet mesh (``.msh``, ``.vtu``, ``.vtk``, any format meshio reads).

    Takes every ``tetra`` cell block (``tetra10``: its four corner nodes); vertices no tet
    references (other cells' nodes, quadratic mid-edge nodes) are dropped. Named cell sets
    (gmsh physical volumes) become the mesh's subdomains (element ids). Inverted tets are
    reoriented (logged at INFO with their count) unless ``fix_orientation=False``, when they are
    an error. Returns a validated :class:`skfem.MeshTet1`, positions in the file's units (m).

    Raises :class:`MeshError` naming the file: unreadable, no tets (with the cell types found),
    2D points, or any error of :func:`validate_tets`.
    """
    mesh = _read(path)
    blocks = [(i, b) for i, b in enumerate(mesh.cells) if b.type in _TET_CELL_TYPES]
    if not blocks:
        raise _plain_error(path, f"no tetrahedra in the file (found: {_cell_summary(mesh)})")
    points = np.asarray(mesh.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise _plain_error(path, f"tet mesh points must be 3D, got shape {points.shape}")
    tets = np.concatenate([np.asarray(b.data)[:, :4] for _, b in blocks], axis=0).T
    tets = validate_tets(points.T, tets, source=path, fix_orientation=fix_orientation)

    subdomains = {}
    offsets = np.cumsum([0] + [len(b.data) for _, b in blocks])
    for name, per_block in (mesh.cell_sets or {}).items():
        if name.startswith("gmsh:"):
            continue
        ids = [offsets[j] + np.asarray(per_block[i], dtype=np.int64)
               for j, (i, _) in enumerate(blocks)
               if i < len(per_block) and per_block[i] is not None and len(per_block[i])]
        if ids:
            subdomains[name] = np.concatenate(ids).astype(np.int32)

    used, inverse = np.unique(tets, return_inverse=True)
    if used.size < points.shape[0]:
        logger.info("%s: dropped %d vertices no tetrahedron references", path,
                    points.shape[0] - used.size)
    return skfem.MeshTet1(np.ascontiguousarray(points[used].T), inverse.reshape(tets.shape),
                          _subdomains=subdomains or None)


def load_surface(path: PathLike, require_manifold: bool = True, weld: bool = False) -> Surface:
    """Read a triangle surface (``.obj``, ``.ply``, ``.stl``, ``.vtu``, ``.vtk``, ``.msh``, ...).

    Takes the ``triangle`` cells; ``quad`` cells are split into ``(0, 1, 2), (0, 2, 3)`` and
    ``polygon`` cells fanned from their first vertex. When the file also holds other cells (a
    ``.msh`` with tets and boundary triangles), vertices no surface cell references are dropped and
    ``node_map`` records the file's point index of each vertex. ``weld=True`` merges coincident
    vertices (:func:`weld_vertices`) before validating. 2D points get ``z = 0``. Positions in
    the file's units (m).

    Raises :class:`MeshError` naming the file: unreadable, no surface cells (with the cell types
    found), or any error of :func:`validate_surface`.
    """
    mesh = _read(path)
    pieces = []
    for block in mesh.cells:
        data = np.asarray(block.data, dtype=np.intp)
        if block.type == "triangle":
            pieces.append(data)
        elif block.type in ("quad", "polygon"):
            for i in range(1, data.shape[1] - 1):
                pieces.append(data[:, [0, i, i + 1]])
    if not pieces:
        raise _plain_error(path, f"no triangles or quads in the file "
                                 f"(found: {_cell_summary(mesh)})")
    points = np.asarray(mesh.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise _plain_error(path, f"surface points must be 2D or 3D, got shape {points.shape}")
    if points.shape[1] == 2:
        points = np.hstack([points, np.zeros((points.shape[0], 1))])
    surface = Surface(points.T, np.concatenate(pieces, axis=0).T)
    if any(b.type not in _SURFACE_CELL_TYPES for b in mesh.cells):
        surface = _compact(Surface(surface.points, surface.triangles,
                                   np.arange(surface.n_points)))
    if weld:
        surface = weld_vertices(surface)
    surface.validate(source=path, require_manifold=require_manifold)
    return surface


def save_surface(surface: Surface, path: PathLike, file_format: Optional[str] = None) -> None:
    """Write a surface with meshio (format from the extension, or ``file_format``), atomically.

    Only points (m) and triangles are written; ``node_map`` is not.
    """
    import meshio

    triangles = surface.triangles.T
    if (file_format or Path(path).suffix.lower().lstrip(".")) == "ply":
        triangles = triangles.astype(np.int32)  # PLY has no 64-bit integers
    mesh = meshio.Mesh(surface.points.T, [("triangle", triangles)])
    atomic_write(path, lambda tmp: meshio.write(tmp, mesh, file_format=file_format))


def save_tet_mesh(mesh: skfem.MeshTet1, path: PathLike,
                  file_format: Optional[str] = None) -> None:
    """Write a tet mesh's points (m) and tets with meshio, atomically (subdomains not written)."""
    import meshio

    out = meshio.Mesh(np.asarray(mesh.p).T, [("tetra", np.asarray(mesh.t).T)])
    atomic_write(path, lambda tmp: meshio.write(tmp, out, file_format=file_format))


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
    axes = [o + np.linspace(0.0, s, int(n) + 1) for o, s, n in zip(origin, size, divisions)]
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


def _edge_ids(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge id of each (edge k, triangle) (3, T) and the unique keys ``lo·N + hi``."""
    triangles = np.asarray(triangles, dtype=np.int64)
    a = triangles[[1, 2, 0]]
    b = triangles[[2, 0, 1]]
    n = int(triangles.max()) + 1 if triangles.size else 1
    keys = np.minimum(a, b) * n + np.maximum(a, b)
    unique_keys, inverse = np.unique(keys.ravel(), return_inverse=True)
    return inverse.reshape(triangles.shape).astype(np.intp), unique_keys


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
