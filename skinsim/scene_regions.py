"""Regions of a scene file: where an animator dials the flesh's jiggle and the skin's sliding.

A scene file may hold any number of ``[regions.NAME]`` tables, each a sphere (``center``, ``radius``)
or a box (``lower``, ``upper``) with a soft edge ``falloff`` (m) and two dials:

- ``jiggle``: the flesh's volumetric response there. Its stiffness (both biphasic phases) is divided
  by ``jiggle``: 2 is twice as soft (more follow-through), 0.5 twice as stiff; 1 leaves it alone.
- ``sliding``: the skin's sliding there. Its tangential tracking stiffness ``k_t`` is divided by
  ``sliding``: 2 slides more freely, 0.5 holds it closer to its home point.

Each dial is blended from its value inside to 1 outside across ``falloff`` by the smoothstep of
:func:`skinsim.artdirect.falloff_map`, so a region has no visible seam; where regions overlap their
dials multiply. The maps reach the models through :func:`skinsim.artdirect.flesh_maps` (per-tet
stiffness, quantized into a few materials) and per-vertex ``k_t``. Regions are read from the file
(not ``--set``); the run's report records them (``meta['regions']``).

A region may also carry its own material for a layer: a ``[regions.NAME.flesh]`` or
``[regions.NAME.skin]`` sub-table with the layer's material keys
(:data:`skinsim.scene_schema.MATERIAL_KEYS`: ``model``, ``youngs_modulus``, ``poisson_ratio``,
``density``, and the flesh's ``stiffening``, ``stretch_threshold``, the skin's ``thickness``), checked as
the layer's own are; a key left out takes the layer's value. Every element (tet, skin triangle) whose
centroid lies inside the region's shape (a hard edge: a material has no blend) gets it; where regions
overlap the later one in the file wins (:func:`element_materials`). The jiggle dial then scales
whichever material an element has.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from pathlib import Path
from typing import Any

import numpy as np

from .artdirect import Box, MapError, Sphere, falloff_map, vertex_to_element
from .params import UsageError
from .scene_schema import MATERIAL_KEYS, SCHEMA, SceneFileError, _value

__all__ = [
    "REGION_KEYS",
    "Region",
    "read_regions",
    "flesh_stiffness_scale",
    "skin_sliding_scale",
    "element_materials",
    "REGION_TEMPLATE",
]

#: Every key a ``[regions.NAME]`` table may hold, with what it means.
REGION_KEYS = {
    "center": "sphere: its center [x, y, z], m",
    "radius": "sphere: its radius, m",
    "lower": "box: its lower corner [x, y, z], m",
    "upper": "box: its upper corner [x, y, z], m",
    "falloff": "width of the region's soft edge, m (0: a hard edge; default 0)",
    "jiggle": "the flesh's stiffness is divided by this here (2: twice as soft, more jiggle; default 1)",
    "sliding": "the skin's tangential tracking stiffness k_t is divided by this here (2: slides more; default 1)",
    "flesh": "a sub-table [regions.NAME.flesh]: the flesh's material here (the [flesh] material keys)",
    "skin": "a sub-table [regions.NAME.skin]: the skin's material here (the [skin] material keys)",
}

#: The commented example the template ends with.
REGION_TEMPLATE = """
# Regions (as many as you like): dial the flesh's jiggle and the skin's sliding up or down in a sphere
# (center, radius) or a box (lower, upper), blended to nothing across falloff; overlapping dials multiply.
# [regions.belly]
# center = [0.0, -0.05, 0.9]   # {center}
# radius = 0.15                # {radius}
# falloff = 0.05               # {falloff}
# jiggle = 2.0                 # {jiggle}
# sliding = 1.5                # {sliding}
# [regions.belly.flesh]        # {flesh}: {flesh_keys}
# model = "neo_hookean"
# youngs_modulus = 1.5e4
# [regions.belly.skin]         # {skin}: {skin_keys}
# thickness = 2.0e-3
""".format(**REGION_KEYS, **{f"{layer}_keys": ", ".join(keys) for layer, keys in MATERIAL_KEYS.items()})


class RegionError(UsageError):
    """A region of a scene file that cannot be used; the message names the file, region and key."""


@dataclasses.dataclass(frozen=True)
class Region:
    """One region: its ``shape`` (a :class:`~skinsim.artdirect.Sphere` or :class:`~skinsim.artdirect.Box`),
    ``falloff`` (m), the ``jiggle`` and ``sliding`` dials (> 0, 1 = unchanged) and its own material keys
    per layer (``materials``: ``{"flesh": {key: value}, "skin": {...}}``, only the keys the file gives)."""

    name: str
    shape: Sphere | Box
    falloff: float = 0.0
    jiggle: float = 1.0
    sliding: float = 1.0
    materials: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, **dataclasses.asdict(self.shape), "falloff": self.falloff,
                "jiggle": self.jiggle, "sliding": self.sliding, "materials": self.materials}  # fmt: skip


def _number(where: str, value, positive: bool = False, minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise RegionError(f"{where}: expected a finite number, got {value!r}")
    if positive and not value > 0:
        raise RegionError(f"{where}: must be > 0, got {value!r}")
    if minimum is not None and value < minimum:
        raise RegionError(f"{where}: must be >= {minimum:g}, got {value!r}")
    return float(value)


def _vector(where: str, value) -> tuple[float, float, float]:
    if not (isinstance(value, list) and len(value) == 3):
        raise RegionError(f"{where}: expected [x, y, z] (three numbers, m), got {value!r}")
    x, y, z = (_number(where, v) for v in value)
    return (x, y, z)


def read_regions(path: Path | str, table: Any) -> tuple[Region, ...]:
    """The ``[regions]`` table of the scene file ``path`` as :class:`Region` objects, every key checked.

    Raises :class:`RegionError` (one line naming the file, the region and the key, with a did-you-mean).
    """
    if not table:
        return ()
    if not isinstance(table, dict):
        raise RegionError(f"{path}: regions must be tables ([regions.NAME])")
    out = []
    for name, spec in table.items():
        where = f"{path}: regions.{name}"
        if not isinstance(spec, dict):
            raise RegionError(f"{where}: must be a table ([regions.{name}]) of {', '.join(REGION_KEYS)}")
        for key in spec:
            if key not in REGION_KEYS:
                close = difflib.get_close_matches(key, list(REGION_KEYS), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise RegionError(f"{where}: unknown key {key!r}{hint}; known: {', '.join(REGION_KEYS)}")
        sphere, box = {"center", "radius"} & set(spec), {"lower", "upper"} & set(spec)
        if bool(sphere) == bool(box):
            raise RegionError(f"{where}: give a sphere (center, radius) or a box (lower, upper), not {sorted(spec)}")
        shape: Sphere | Box
        try:
            if sphere:
                for key in ("center", "radius"):
                    if key not in spec:
                        raise RegionError(f"{where}.{key}: needed for a sphere")
                shape = Sphere(_vector(f"{where}.center", spec["center"]),
                               _number(f"{where}.radius", spec["radius"], positive=True))  # fmt: skip
            else:
                for key in ("lower", "upper"):
                    if key not in spec:
                        raise RegionError(f"{where}.{key}: needed for a box")
                shape = Box(_vector(f"{where}.lower", spec["lower"]), _vector(f"{where}.upper", spec["upper"]))
        except MapError as err:
            raise RegionError(f"{where}: {err}") from None
        out.append(
            Region(
                materials=_materials(where, spec),
                name=str(name),
                shape=shape,
                falloff=_number(f"{where}.falloff", spec.get("falloff", 0.0), minimum=0.0),
                jiggle=_number(f"{where}.jiggle", spec.get("jiggle", 1.0), positive=True),
                sliding=_number(f"{where}.sliding", spec.get("sliding", 1.0), positive=True),
            )
        )
    return tuple(out)


def _materials(where: str, spec: dict) -> dict[str, dict[str, Any]]:
    """A region's ``flesh`` / ``skin`` sub-tables, each key checked as the layer's own (:data:`SCHEMA`)."""
    out = {}
    for layer in MATERIAL_KEYS:
        if layer not in spec:
            continue
        table, keys = spec[layer], MATERIAL_KEYS[layer]
        if not isinstance(table, dict):
            raise RegionError(f"{where}.{layer}: must be a table ([regions.NAME.{layer}]) of {', '.join(keys)}")
        checked = {}
        for key, value in table.items():
            if key not in keys:
                close = difflib.get_close_matches(key, list(keys), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise RegionError(f"{where}.{layer}: unknown key {key!r}{hint}; known: {', '.join(keys)}")
            try:
                checked[key] = _value(f"{where}.{layer}.{key}", SCHEMA[layer][key], value)
            except SceneFileError as err:
                raise RegionError(str(err)) from None
        out[layer] = checked
    return out


def element_materials(regions: tuple[Region, ...], layer: str, centroids: np.ndarray) -> list[tuple[dict, np.ndarray]]:
    """The regions with their own ``layer`` material: ``[(keys, elements inside (E,) bool)]`` in file order,
    an element taken by a later region removed from the earlier ones (the later wins where they overlap).
    ``centroids`` (3, E): the elements' centroids."""
    out: list[tuple[dict, np.ndarray]] = []
    for region in regions:
        if layer in region.materials:
            inside = region.shape.signed_distance(np.asarray(centroids, dtype=np.float64)) <= 0.0
            for _, earlier in out:
                earlier &= ~inside
            out.append((region.materials[layer], inside))
    return out


def _dial(regions: tuple[Region, ...], points: np.ndarray, attribute: str) -> np.ndarray | None:
    """The product over the regions of ``attribute`` blended from its value inside to 1 outside, (n,)."""
    used = [r for r in regions if getattr(r, attribute) != 1.0]
    if not used:
        return None
    out = np.ones(points.shape[1])
    for region in used:
        out *= falloff_map(points, region.shape, region.falloff, inside=getattr(region, attribute), outside=1.0,
                           name=f"regions.{region.name}.{attribute}")  # fmt: skip
    return out


def flesh_stiffness_scale(regions: tuple[Region, ...], points: np.ndarray, tets: np.ndarray) -> np.ndarray | None:
    """Per-tet scale of the flesh's stiffness (E,), ``1 / jiggle`` blended; None when no region dials it."""
    jiggle = _dial(regions, points, "jiggle")
    return None if jiggle is None else vertex_to_element(1.0 / jiggle, tets, name="regions jiggle")


def skin_sliding_scale(regions: tuple[Region, ...], points: np.ndarray) -> np.ndarray | None:
    """Per-vertex divisor of the skin's ``k_t`` (N,), ``sliding`` blended; None when no region dials it."""
    return _dial(regions, points, "sliding")
