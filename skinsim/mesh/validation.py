"""Mesh validation: the errors every mesh loader raises, and the checks behind them.

The one place that decides whether arrays make a usable flesh (positively oriented, non-degenerate,
distinct tets) or skin (a consistently oriented manifold surface with no zero-area, duplicate,
unreferenced or coincident elements), and that names the offending ids in a :class:`MeshError`. It
knows nothing of files, generators or adjacency beyond the edge numbering its checks need.
"""

from __future__ import annotations

import logging
import os

import numpy as np
from scipy.spatial import cKDTree

logger = logging.getLogger(__name__)

PathLike = str | os.PathLike

#: Default relative tolerance for degenerate elements: ``|6V| <= rtol·L³`` (tets),
#: ``2A <= rtol·L²`` (triangles), ``L`` the element's longest edge.
DEGENERATE_RTOL = 1e-10

_MAX_IDS_SHOWN = 10


# --------------------------------------------------------------------------------------------
# errors


class MeshWarning(UserWarning):
    """A mesh read from a file was changed to be usable (inverted tets reoriented): the message
    names the file, the count and the ids; ``source`` and ``ids`` hold them (a run records them)."""

    def __init__(self, message: str, source: str | None = None, ids=()):
        super().__init__(message)
        self.source = source
        self.ids = [int(i) for i in ids]


class MeshError(ValueError):
    """Invalid mesh input: the message names the file (if any) and the offending ids.

    Attributes
    ----------
    source : str or None
        The file (or generator) the mesh came from.
    ids : ndarray or None
        All offending element or vertex ids (the message shows the first ten and the count).
    """

    def __init__(self, message: str, *, source: str | None = None, ids: np.ndarray | None = None):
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


def _fail(source: PathLike | None, count_what: str, kind: str, ids: np.ndarray, hint: str = "") -> MeshError:
    """Build the error ``"<file>: <n> <what>: <kind> ids [..]<hint>"``."""
    ids = np.unique(np.asarray(ids, dtype=np.int64).ravel())
    prefix = f"{source}: " if source is not None else ""
    message = f"{prefix}{ids.size} {count_what}: {kind} ids {_ids_text(ids)}{hint}"
    return MeshError(message, source=None if source is None else str(source), ids=ids)


def _plain_error(source: PathLike | None, message: str) -> MeshError:
    prefix = f"{source}: " if source is not None else ""
    return MeshError(prefix + message, source=None if source is None else str(source))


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


def _check_cells(cells: np.ndarray, n_points: int, n_nodes: int, name: str, source) -> np.ndarray:
    cells = np.asarray(cells)
    if cells.ndim != 2 or cells.shape[0] != n_nodes:
        raise _plain_error(source, f"{name} must have shape ({n_nodes}, M), got {cells.shape}")
    if cells.shape[1] == 0:
        raise _plain_error(source, f"no {name}")
    if not np.issubdtype(cells.dtype, np.integer):
        as_int = cells.astype(np.int64)
        if not np.array_equal(as_int, cells):
            raise _plain_error(source, f"{name} must hold integer vertex ids, got dtype {cells.dtype}")
        cells = as_int
    cells = cells.astype(np.intp, copy=False)
    bad = np.flatnonzero(np.any((cells < 0) | (cells >= n_points), axis=0))
    if bad.size:
        raise _fail(source, f"{name} with vertex ids out of range [0, {n_points})", "element", bad)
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
    _, first, counts = np.unique(np.sort(cells, axis=0), axis=1, return_index=True, return_counts=True)
    if np.any(counts > 1):
        raise _fail(source, what, kind, np.setdiff1d(np.arange(cells.shape[1]), first))


def validate_tets(
    points: np.ndarray,
    tets: np.ndarray,
    source: PathLike | None = None,
    fix_orientation: bool = False,
    rtol: float = DEGENERATE_RTOL,
) -> np.ndarray:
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
        raise _fail(source, f"degenerate tetrahedra (|6V| <= {rtol:g}·L³, L the longest edge)", "element", degenerate)
    _check_no_duplicates(tets, source, "duplicate tetrahedra (same four vertices as an earlier one)", "element")
    inverted = np.flatnonzero(six_v < 0.0)
    if inverted.size:
        if not fix_orientation:
            raise _fail(
                source,
                "inverted tetrahedra (det < 0)",
                "element",
                inverted,
                "; pass fix_orientation=True to reorient them",
            )
        tets = tets.copy()
        tets[2, inverted], tets[3, inverted] = tets[3, inverted], tets[2, inverted].copy()
        prefix = f"{source}: " if source is not None else ""
        logger.info(
            "%sreoriented %d of %d inverted tetrahedra (swapped local nodes 2 and 3): ids %s",
            prefix,
            inverted.size,
            tets.shape[1],
            _ids_text(inverted),
        )
    return tets


def validate_surface(
    points: np.ndarray,
    triangles: np.ndarray,
    source: PathLike | None = None,
    require_manifold: bool = True,
    rtol: float = DEGENERATE_RTOL,
) -> None:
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
        raise _fail(source, f"zero-area triangles (2A <= {rtol:g}·L², L the longest edge)", "triangle", zero)
    _check_no_duplicates(triangles, source, "duplicate triangles (same three vertices as an earlier one)", "triangle")
    referenced = np.zeros(points.shape[1], dtype=bool)
    referenced[triangles.ravel()] = True
    if not referenced.all():
        raise _fail(source, "unreferenced vertices (in no triangle)", "vertex", np.flatnonzero(~referenced))
    coincident = _coincident_pairs(points)
    if coincident.size:
        raise _fail(
            source,
            "coincident vertices (same position, different ids; weld them, "
            "e.g. weld_vertices or load_surface(weld=True))",
            "vertex",
            coincident.ravel(),
        )
    edge_ids, _ = _edge_ids(triangles)
    counts = np.bincount(edge_ids.ravel())
    if require_manifold and np.any(counts > 2):
        bad_edges = np.flatnonzero(counts > 2)
        on_bad = np.flatnonzero(np.any(np.isin(edge_ids, bad_edges), axis=0))
        raise _fail(
            source,
            f"triangles on {bad_edges.size} non-manifold edges (shared by more than two triangles)",
            "triangle",
            on_bad,
        )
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
        raise _fail(
            source,
            f"triangles inconsistently oriented across {bad_edges.size} edges "
            "(both traverse the shared edge the same way)",
            "triangle",
            on_bad,
        )


def _coincident_pairs(points: np.ndarray) -> np.ndarray:
    """Pairs (K, 2) of distinct vertices closer than 1e-12 of the bounding-box diagonal."""
    if points.shape[1] < 2:
        return np.zeros((0, 2), dtype=np.intp)
    diagonal = float(np.linalg.norm(np.ptp(points, axis=1)))
    tree = cKDTree(points.T)
    return tree.query_pairs(r=1e-12 * diagonal, output_type="ndarray")


# The edge numbering (edge k opposite vertex k) shared by the manifold and orientation checks above and
# the adjacency of :mod:`skinsim.mesh.topology`.
def _edge_ids(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge id of each (edge k, triangle) (3, T) and the unique keys ``lo·N + hi``."""
    triangles = np.asarray(triangles, dtype=np.int64)
    a = triangles[[1, 2, 0]]
    b = triangles[[2, 0, 1]]
    n = int(triangles.max()) + 1 if triangles.size else 1
    keys = np.minimum(a, b) * n + np.maximum(a, b)
    unique_keys, inverse = np.unique(keys.ravel(), return_inverse=True)
    return inverse.reshape(triangles.shape).astype(np.intp), unique_keys
