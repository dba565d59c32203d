"""Art direction: region maps, per-region parameters and activity masks.

The method's promise (docs/design.md §1.3): per region, turn the volumetric (flesh) and the sliding (skin)
response up or down, independently, without re-tuning the rig and, where possible, without
re-simulating. This module provides the maps and their use as simulation parameters
(docs/art_direction.md):

- **maps**: a weight per vertex or per element, built from a named set (:func:`set_map`,
  :func:`named_set_map`), a spatial falloff around a :class:`Sphere`, :class:`Box` or
  :class:`HalfSpace` (:func:`falloff_map`), a mesh file's point data (:func:`point_data_map`), and
  converted between vertices and elements (:func:`vertex_to_element`, :func:`element_to_vertex`);
  :func:`check_map` validates any of them;
- **simulation parameters**: per-region stiffness, τ and activity of the flesh, per-vertex tracking
  stiffness of the skin, as model keyword arguments (:func:`flesh_maps`, :func:`skin_maps`).

The post edit with no re-simulation (``x_out = x_ref + w (x_sim − x_ref)`` per layer,
weights from these maps), is :mod:`skinsim.edit`: it reads run directories and rebuilds cases, which
this module, below the run layer, never does.

Arrays are in the library's layout (points ``(3, N)``, cells ``(k, E)``). Bad input raises
:class:`MapError` naming the map and the offending ids or values. The module reads only the mesh
files it is given (:func:`point_data_map`) and writes nothing.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Mapping, Optional, Sequence, Union

import numpy as np

from .materials import Material

__all__ = [
    "MapError", "check_map", "set_map", "named_set_map", "Sphere", "Box", "HalfSpace",
    "falloff_map", "point_data_map", "centroids", "vertex_to_element", "element_to_vertex",
    "quantize", "scaled_materials", "active_from_nodes", "flesh_maps", "skin_maps",
]

PathLike = Union[str, os.PathLike]

_SHOWN = 10


class MapError(ValueError):
    """A map was given bad values, ids or a wrong length; the message names the map."""


def _ids(ids) -> str:
    ids = np.asarray(ids).ravel()
    more = f", ... ({ids.size} in all)" if ids.size > _SHOWN else ""
    return "[" + ", ".join(str(int(i)) for i in ids[:_SHOWN]) + more + "]"


# --------------------------------------------------------------------------------------------
# maps


def check_map(values, n: int, name: str, what: str = "vertices", minimum: Optional[float] = 0.0,
              positive: bool = False, allow_inf: bool = False) -> np.ndarray:
    """A scalar or an ``(n,)`` array as a validated ``(n,)`` float map.

    ``what`` names the items in messages ("flesh nodes", "tets"). Values must not be NaN, must be
    finite unless ``allow_inf``, ``>= minimum`` (``None``: no bound) and, with ``positive``, ``> 0``.
    Raises :class:`MapError` naming ``name`` and the bad items.
    """
    arr = np.asarray(values)
    if arr.dtype == bool:
        arr = arr.astype(np.float64)
    try:
        arr = np.array(arr, dtype=np.float64)
    except (TypeError, ValueError):
        raise MapError(f"{name}: expected numbers, got {arr.dtype}") from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise MapError(f"{name}: expected a scalar or {n} values, one for each of the {what}; got shape "
                       f"{arr.shape}")
    nan = np.isnan(arr)
    if nan.any():
        raise MapError(f"{name}: NaN at {what} {_ids(np.flatnonzero(nan))}")
    if not allow_inf and not np.isfinite(arr).all():
        raise MapError(f"{name}: infinite values at {what} {_ids(np.flatnonzero(~np.isfinite(arr)))}")
    if minimum is not None:
        low = arr < minimum
        if low.any():
            raise MapError(f"{name}: values below {minimum:g} at {what} {_ids(np.flatnonzero(low))} "
                           f"(smallest {arr[low].min():.4g}); {name} must be >= {minimum:g}")
    if positive and (arr <= 0).any():
        raise MapError(f"{name}: values must be > 0; zero or negative at {what} "
                       f"{_ids(np.flatnonzero(arr <= 0))}")
    return arr


def set_map(n: int, ids, inside: float = 1.0, outside: float = 0.0, name: str = "map",
            what: str = "vertices") -> np.ndarray:
    """``inside`` on the items of a set (int ids or an ``(n,)`` boolean mask), ``outside`` elsewhere."""
    ids = np.asarray(ids)
    out = np.full(n, float(outside))
    if ids.dtype == bool:
        if ids.shape != (n,):
            raise MapError(f"{name}: a boolean set must have shape ({n},), got {ids.shape}")
        out[ids] = inside
        return out
    if ids.size and not np.issubdtype(ids.dtype, np.integer):
        raise MapError(f"{name}: set ids must be integers or a boolean mask, got {ids.dtype}")
    ids = ids.astype(np.int64).ravel()
    bad = (ids < 0) | (ids >= n)
    if bad.any():
        raise MapError(f"{name}: ids out of range [0, {n}) in the set: {_ids(ids[bad])}")
    out[ids] = inside
    return out


def named_set_map(sets: Mapping[str, Sequence[int]], set_name: str, n: int, inside: float = 1.0,
                  outside: float = 0.0, what: str = "vertices") -> np.ndarray:
    """:func:`set_map` of the set ``sets[set_name]`` (e.g. ``mesh.subdomains`` of a gmsh file)."""
    if set_name not in (sets or {}):
        known = ", ".join(sorted(sets or {})) or "none"
        raise MapError(f"{set_name!r}: no such set (sets: {known})")
    return set_map(n, sets[set_name], inside, outside, name=f"set {set_name!r}", what=what)


def _vector(value, name: str, shape=(3,)) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape or not np.isfinite(arr).all():
        raise MapError(f"{name}: expected {shape[0]} finite numbers, got {value!r}")
    return arr


@dataclass(frozen=True)
class Sphere:
    """A ball: ``center`` (3,) m, ``radius`` m; signed distance ``|x − c| − r``."""

    center: Sequence[float]
    radius: float

    def __post_init__(self):
        _vector(self.center, "Sphere.center")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise MapError(f"Sphere.radius: must be finite and > 0 (m), got {self.radius}")

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        c = np.asarray(self.center, dtype=np.float64)[:, None]
        return np.sqrt(np.sum((points - c) ** 2, axis=0)) - self.radius


@dataclass(frozen=True)
class Box:
    """An axis-aligned box from ``lower`` to ``upper`` (3,) m; exact signed distance."""

    lower: Sequence[float]
    upper: Sequence[float]

    def __post_init__(self):
        lo, hi = _vector(self.lower, "Box.lower"), _vector(self.upper, "Box.upper")
        if not (hi > lo).all():
            raise MapError(f"Box: upper must exceed lower on every axis, got {self.lower} .. {self.upper}")

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        lo, hi = np.asarray(self.lower, float)[:, None], np.asarray(self.upper, float)[:, None]
        q = np.abs(points - 0.5 * (lo + hi)) - 0.5 * (hi - lo)
        outside = np.sqrt(np.sum(np.maximum(q, 0.0) ** 2, axis=0))
        return outside + np.minimum(q.max(axis=0), 0.0)


@dataclass(frozen=True)
class HalfSpace:
    """The side of the plane through ``point`` that ``normal`` points to.

    Signed distance ``−n̂·(x − p)``, ``n̂`` the unit normal (negative inside).
    """

    point: Sequence[float]
    normal: Sequence[float]

    def __post_init__(self):
        _vector(self.point, "HalfSpace.point")
        if not np.linalg.norm(_vector(self.normal, "HalfSpace.normal")) > 0:
            raise MapError("HalfSpace.normal: must be nonzero")

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        n = np.asarray(self.normal, dtype=np.float64)
        n = n / np.linalg.norm(n)
        return -(n @ (points - np.asarray(self.point, dtype=np.float64)[:, None]))


def falloff_map(points: np.ndarray, shape, width: float, inside: float = 1.0, outside: float = 0.0,
                name: str = "falloff") -> np.ndarray:
    """``inside`` within ``shape``, ``outside`` beyond ``width`` of it, a smoothstep between.

    ``w(d) = inside + (outside − inside) s(d / width)``, ``s(u) = 3u² − 2u³`` on ``[0, 1]`` (0 below,
    1 above), ``d`` the signed distance (m) of each point from ``shape`` (negative inside): value and
    slope are continuous, so a painted region has no visible seam. ``width = 0`` is a hard edge.
    ``shape`` is a :class:`Sphere`, :class:`Box`, :class:`HalfSpace` or any callable
    ``points (3, n) -> signed distance (n,)``. ``points`` (3, n): vertices, or element
    :func:`centroids` for a per-element map.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[0] != 3:
        raise MapError(f"{name}: points must have shape (3, n), got {points.shape}")
    if not (np.isfinite(width) and width >= 0):
        raise MapError(f"{name}: width must be finite and >= 0 (m), got {width}")
    distance = shape.signed_distance(points) if hasattr(shape, "signed_distance") else shape(points)
    distance = np.asarray(distance, dtype=np.float64)
    if distance.shape != (points.shape[1],) or np.isnan(distance).any():
        raise MapError(f"{name}: the shape's signed distance must be (n,) numbers, got {distance.shape}")
    if width == 0:
        u = (distance > 0).astype(np.float64)
    else:
        u = np.clip(distance / width, 0.0, 1.0)
        u = u * u * (3.0 - 2.0 * u)
    return inside + (outside - inside) * u


def point_data_map(path: PathLike, field: str, n: Optional[int] = None, component: Optional[int] = None,
                   node_map: Optional[np.ndarray] = None, minimum: Optional[float] = 0.0) -> np.ndarray:
    """A per-vertex map from a mesh file's point data (any format meshio reads).

    ``component`` picks a column of a vector field; ``node_map`` (the file's point index of each
    vertex, e.g. ``Surface.node_map`` of :func:`skinsim.mesh.load_surface`) reorders it; ``n`` is the
    expected length. Raises :class:`MapError` naming the file and field: unreadable file, missing
    field (listing those present), a vector field without ``component``, wrong length, NaN, or values
    below ``minimum``.
    """
    import meshio

    where = f"{os.fspath(path)}: point data {field!r}"
    try:
        mesh = meshio.read(os.fspath(path))
    except (Exception, SystemExit) as error:  # meshio exits instead of raising on some formats
        raise MapError(f"{os.fspath(path)}: cannot read mesh ({type(error).__name__}: {error})") from error
    if field not in mesh.point_data:
        known = ", ".join(sorted(mesh.point_data)) or "none"
        raise MapError(f"{where}: no such field (point data: {known})")
    values = np.asarray(mesh.point_data[field])
    if values.ndim == 2 and values.shape[1] == 1:
        values = values[:, 0]
    if values.ndim == 2:
        if component is None:
            raise MapError(f"{where}: a field of {values.shape[1]} components; pick one with component=")
        if not 0 <= component < values.shape[1]:
            raise MapError(f"{where}: component {component} out of range [0, {values.shape[1]})")
        values = values[:, component]
    elif component not in (None, 0):
        raise MapError(f"{where}: a scalar field has no component {component}")
    if node_map is not None:
        node_map = np.asarray(node_map, dtype=np.int64)
        bad = (node_map < 0) | (node_map >= values.shape[0])
        if bad.any():
            raise MapError(f"{where}: node_map ids out of range [0, {values.shape[0]}): "
                           f"{_ids(node_map[bad])}")
        values = values[node_map]
    n = values.shape[0] if n is None else int(n)
    if values.shape[0] != n:
        raise MapError(f"{where}: {values.shape[0]} values for {n} vertices (a file whose unreferenced "
                       "points were dropped on loading needs node_map)")
    return check_map(values, n, where, minimum=minimum)


def centroids(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Element centroids ``(3, E)`` (m), for spatial maps per element."""
    return np.asarray(points, dtype=np.float64)[:, np.asarray(cells)].mean(axis=1)


def vertex_to_element(values, cells: np.ndarray, name: str = "map") -> np.ndarray:
    """Per-element map ``(E,)``: the mean of the element's vertex values (cells ``(k, E)``)."""
    cells = np.asarray(cells)
    n = int(cells.max()) + 1 if cells.size else 0
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or values.shape[0] < n:
        raise MapError(f"{name}: a vertex map needs at least {n} values (the cells' largest vertex id + 1), "
                       f"got shape {values.shape}")
    if np.isnan(values).any():
        raise MapError(f"{name}: NaN at vertices {_ids(np.flatnonzero(np.isnan(values)))}")
    return values[cells].mean(axis=0)


def element_to_vertex(values, cells: np.ndarray, n_points: int, name: str = "map",
                      weights: Optional[np.ndarray] = None, fill: Optional[float] = None) -> np.ndarray:
    """Per-vertex map ``(N,)``: the mean of the values of the elements around each vertex.

    ``weights`` (E,), e.g. element volumes, weight the mean. A vertex in no element gets ``fill``;
    with ``fill=None`` it is an error naming the vertices.
    """
    cells = np.asarray(cells)
    E = cells.shape[1]
    values = check_map(values, E, name, what="elements", minimum=None)
    w = np.ones(E) if weights is None else check_map(weights, E, f"{name} weights", what="elements",
                                                     positive=True)
    k = cells.shape[0]
    total = np.bincount(cells.ravel(), weights=np.tile(w * values, k), minlength=n_points)
    count = np.bincount(cells.ravel(), weights=np.tile(w, k), minlength=n_points)
    if total.shape[0] > n_points:
        raise MapError(f"{name}: cells refer to vertex ids up to {total.shape[0] - 1}, n_points is "
                       f"{n_points}")
    empty = count == 0
    if empty.any() and fill is None:
        raise MapError(f"{name}: vertices {_ids(np.flatnonzero(empty))} belong to no element (pass fill=)")
    out = np.divide(total, count, out=np.zeros(n_points), where=~empty)
    if empty.any():
        out[empty] = fill
    return out


# --------------------------------------------------------------------------------------------
# maps as simulation parameters


def quantize(values, levels: int = 8, name: str = "map") -> tuple[np.ndarray, np.ndarray]:
    """Positive values ``(E,)`` → ``(level values (L,), level index (E,))``, ``L <= levels``.

    Exact when there are at most ``levels`` distinct values (a painted map of a few regions).
    Otherwise the range is cut into ``levels`` equal steps in ``log`` and each value is replaced by
    its step's geometric midpoint: relative error at most ``(max/min)^(1/(2 levels)) − 1``. Empty
    steps are dropped.
    """
    values = check_map(values, np.size(values), name, what="elements", positive=True)
    if int(levels) != levels or levels < 1:
        raise MapError(f"{name}: levels must be an integer >= 1, got {levels}")
    distinct = np.unique(values)
    if distinct.size <= levels:
        return distinct, np.searchsorted(distinct, values)
    lo, hi = np.log(distinct[0]), np.log(distinct[-1])
    step = (hi - lo) / levels
    index = np.minimum(((np.log(values) - lo) / step).astype(np.intp), int(levels) - 1)
    used, index = np.unique(index, return_inverse=True)
    return np.exp(lo + (used + 0.5) * step), index.astype(np.intp)


def scaled_materials(materials, element_material, scale, levels: int = 8, name: str = "stiffness"):
    """Materials with Young's modulus scaled per element: ``(materials, element_material)``.

    ``scale`` (E,) > 0 multiplies the element's ``youngs_modulus`` (both phases of a biphasic
    material scale with it: μb = stiffening · μ). It is quantized (:func:`quantize`) so the model
    keeps a short material list: one material per (base material, level) pair that occurs.
    """
    if isinstance(materials, Material):
        materials = (materials,)
    materials = tuple(materials)
    scale = np.asarray(scale, dtype=np.float64)
    E = scale.shape[0] if scale.ndim == 1 else None
    if E is None:
        raise MapError(f"{name}: expected one scale per element, got shape {scale.shape}")
    base = np.zeros(E, np.intp) if element_material is None else np.asarray(element_material, np.intp)
    if base.shape != (E,):
        raise MapError(f"element_material: expected shape ({E},) like {name}, got {base.shape}")
    bad = (base < 0) | (base >= len(materials))
    if bad.any():
        raise MapError(f"element_material: indices outside [0, {len(materials)}) at elements "
                       f"{_ids(np.flatnonzero(bad))}")
    level_values, level = quantize(scale, levels, name)
    pairs, index = np.unique(base * len(level_values) + level, return_inverse=True)
    out = []
    for key in pairs:
        mat = materials[key // len(level_values)]
        if not hasattr(mat, "youngs_modulus"):
            raise MapError(f"{name}: {type(mat).__name__} has no youngs_modulus to scale")
        scale_of_pair = level_values[key % len(level_values)]
        out.append(dataclasses.replace(mat, youngs_modulus=mat.youngs_modulus * scale_of_pair))
    return out, index.astype(np.intp)


def active_from_nodes(node_active, tets: np.ndarray) -> np.ndarray:
    """Element activity ``(E,)`` from a node mask ``(N,)``: a tet is active if any of its nodes is."""
    tets = np.asarray(tets)
    node_active = np.asarray(node_active)
    n = int(tets.max()) + 1
    if node_active.dtype != bool or node_active.ndim != 1 or node_active.shape[0] < n:
        raise MapError(f"active_nodes: expected a boolean mask of one value per node (>= {n}), got "
                       f"{node_active.dtype} of shape {node_active.shape}")
    return node_active[tets].any(axis=0)


def _bool_mask(mask, n: int, name: str, what: str) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.dtype != bool:
        if not np.isin(mask, (0, 1)).all():
            raise MapError(f"{name}: expected a boolean mask (or 0/1), got other values at {what} "
                           f"{_ids(np.flatnonzero(~np.isin(mask, (0, 1))))}")
        mask = mask.astype(bool)
    if mask.shape != (n,):
        raise MapError(f"{name}: expected {n} values, one for each of the {what}; got shape {mask.shape}")
    return mask


def flesh_maps(tets: np.ndarray, materials, element_material=None, stiffness=None, tau=None,
               active=None, active_nodes=None, kinematic=None, levels: int = 8) -> dict:
    """Region maps as :class:`~skinsim.model.FleshModel` keyword arguments.

    Parameters
    ----------
    tets : (4, E)
    materials, element_material
        The base material(s) and, optionally, the base material of each tet.
    stiffness : (E,) > 0 or None
        Per-tet scale of Young's modulus (both phases), quantized into at most ``levels`` levels
        (:func:`scaled_materials`). A per-vertex map: convert with :func:`vertex_to_element`.
    tau : (E,) s or None
        Per-tet retargeting time constant (0 at once, ``inf`` never).
    active : (E,) bool, or active_nodes : (N,) bool
        Activity: inactive tets follow the animation at no cost. From a node mask, a tet is active
        if any node is, and the nodes not marked active are made kinematic, so every node marked
        inactive follows the animation exactly.
    kinematic : (N,) bool
        The attachments (bone cores), merged with those of ``active_nodes``.

    Returns ``{"materials", "element_material"[, "tau", "active", "kinematic"]}``:
    ``FleshModel(points, tets, animation=..., **flesh_maps(...))``.
    """
    tets = np.asarray(tets)
    if tets.ndim != 2 or tets.shape[0] != 4:
        raise MapError(f"tets: expected shape (4, E), got {tets.shape}")
    E = tets.shape[1]
    out: dict = {}
    if stiffness is not None:
        stiffness = np.asarray(stiffness)
        if stiffness.ndim == 1 and stiffness.shape[0] != E:
            raise MapError(f"stiffness: expected one scale per tet ({E}), got {stiffness.shape[0]} values "
                           "(a per-vertex map? convert it with vertex_to_element(map, tets))")
        scale = check_map(stiffness, E, "stiffness", what="tets", positive=True)
        out["materials"], out["element_material"] = scaled_materials(materials, element_material, scale,
                                                                     levels)
    else:
        out["materials"], out["element_material"] = materials, element_material
    if tau is not None:
        out["tau"] = check_map(tau, E, "tau", what="tets", allow_inf=True)
    if active is not None and active_nodes is not None:
        raise MapError("active, active_nodes: give the activity per tet or per node, not both")
    if active is not None:
        out["active"] = _bool_mask(active, E, "active", "tets")
    n_points = None
    if active_nodes is not None:
        n_points = int(np.shape(active_nodes)[0]) if np.ndim(active_nodes) == 1 else int(tets.max()) + 1
        nodes = _bool_mask(active_nodes, n_points, "active_nodes", "nodes")
        out["active"] = active_from_nodes(nodes, tets)
        out["kinematic"] = ~nodes
    if kinematic is not None:
        n = n_points if n_points is not None else np.asarray(kinematic).shape[0]
        kin = _bool_mask(kinematic, n, "kinematic", "nodes")
        out["kinematic"] = kin | out.get("kinematic", np.zeros(n, bool))
    if "active" in out and not out["active"].any():
        raise MapError("active: no tet is active; leave a flesh with nothing to simulate out of the scene")
    return out


def skin_maps(triangles: np.ndarray, materials, element_material=None, stiffness=None,
              normal_stiffness=None, tangential_stiffness=None, normal_damping=None,
              tangential_damping=None, n_points: Optional[int] = None, levels: int = 8,
              active=None, active_vertices=None) -> dict:
    """Region maps as :class:`~skinsim.model.SkinModel` keyword arguments.

    ``stiffness`` (T,) > 0 scales the membrane's Young's modulus per triangle (quantized as in
    :func:`flesh_maps`); ``normal_stiffness`` / ``tangential_stiffness`` (k_n, k_t, 1/s²) and
    ``normal_damping`` / ``tangential_damping`` (c_n, c_t, 1/s) are per-vertex maps (N,), per unit
    mass: a lower k_t slides more (the sliding response, simulated), a higher k_n holds the profile
    tighter. ``n_points`` defaults to the largest vertex id + 1.

    Activity: ``active`` (T,) bool per triangle, or ``active_vertices`` (N,) bool from a painted vertex
    mask. From vertices a triangle is active when all three of its vertices are
    (``~active_from_nodes(~active_vertices, triangles)``): every vertex marked inactive is then in an
    inactive triangle and follows its home point exactly; the marked vertices on the edge of the region
    are held too (they hold the active region), the ones inside it slide.
    """
    triangles = np.asarray(triangles)
    if triangles.ndim != 2 or triangles.shape[0] != 3:
        raise MapError(f"triangles: expected shape (3, T), got {triangles.shape}")
    T = triangles.shape[1]
    N = int(triangles.max()) + 1 if n_points is None else int(n_points)
    out: dict = {}
    if stiffness is not None:
        scale = check_map(stiffness, T, "stiffness", what="triangles", positive=True)
        out["materials"], out["element_material"] = scaled_materials(materials, element_material, scale,
                                                                     levels)
    else:
        out["materials"], out["element_material"] = materials, element_material
    for key, value, inf in (("normal_stiffness", normal_stiffness, True),
                            ("tangential_stiffness", tangential_stiffness, False),
                            ("normal_damping", normal_damping, False),
                            ("tangential_damping", tangential_damping, False)):
        if value is not None:
            out[key] = check_map(value, N, key, what="skin vertices", allow_inf=inf)
    if active is not None and active_vertices is not None:
        raise MapError("active, active_vertices: give the activity per triangle or per vertex, not both")
    if active is not None:
        out["active"] = _bool_mask(active, T, "active", "skin triangles")
    if active_vertices is not None:
        marks = _bool_mask(active_vertices, N, "active_vertices", "skin vertices")
        out["active"] = ~active_from_nodes(~marks, triangles)
    if "active" in out and not out["active"].any():
        raise MapError("active: no skin triangle is active; leave a skin with nothing to simulate out of "
                       "the scene")
    return out
