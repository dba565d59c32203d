"""The keys of a scene file (:data:`SCHEMA`) and their reading: every key checked against its type and
bound, one line naming the file and the key (with a did-you-mean) for anything else. The
``[regions.NAME]`` tables are read by :mod:`skinsim.scene_regions`; :mod:`skinsim.scene_file` builds the
scene from the values. A layer's material keys (:data:`MATERIAL_KEYS`: the model and its parameters)
are the same in the layer's table and in a region's ``[regions.NAME.flesh]`` / ``[regions.NAME.skin]``;
:func:`layer_material` makes the material from them, for both."""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from pathlib import Path
from typing import Any, Literal

from .materials import STIFFENING, STRETCH_THRESHOLD
from .params import UsageError

__all__ = [
    "SCHEMA",
    "MATERIAL_KEYS",
    "MATERIAL_MODELS",
    "Key",
    "SceneFileError",
    "read_values",
    "load_toml",
    "layer_material",
]


class SceneFileError(UsageError):
    """A scene file that cannot be used; the message names the file and the key."""


@dataclasses.dataclass(frozen=True)
class Key:
    """One documented key: its type, default, what it means, and the bound a number must respect."""

    type: Any
    default: Any
    doc: str
    minimum: float | None = None
    positive: bool = False


_F, _P = float, dict(positive=True)
#: every key a scene file may hold: ``{section: {key: Key}}``; the template is written from this
SCHEMA: dict[str, dict[str, Key]] = {
    "scene": {
        "name": Key(str, "", "run name (default: the scene file's name)"),
        "layers": Key(Literal["both", "flesh", "skin"], "both", "what to simulate: both | flesh | skin"),
        "frames": Key(int, 0, "frames to simulate (0: as many as the input has)", minimum=0),
        "fps": Key(_F, 0.0, "simulation frames per second (0: the input's)", minimum=0),
        "integrator": Key(Literal["hybrid", "implicit", "explicit"], "hybrid", "hybrid | implicit | explicit"),
        "format": Key(
            Literal["usd", "vtu", "obj", "ply"],
            "usd",
            "output: usd (a layer over the input) | vtu | obj | ply",
        ),
    },
    "input": {
        "surface": Key(str, "", "the character's surface: .obj/.ply/.stl (meshio) or a USD file"),
        "prim": Key(str, "", "USD prim path of the surface ('': the skinned mesh, or the first Mesh)"),
        "animation": Key(Literal["usdskel", "cache", "static"], "usdskel", "usdskel | cache | static"),
        "cache": Key(str, "", "surface cache: a USD file with time-sampled points, or frames 'dir/body.*.obj'"),
        "cache_fps": Key(_F, 24.0, "frames per second of a numbered frame sequence (USD has its own)", **_P),
    },
    "flesh": {
        "tet_mesh": Key(str, "", "a tet mesh file ('': tetrahedralize the surface with fTetWild)"),
        "edge_length": Key(_F, 0.03, "target tet edge length for fTetWild, m", **_P),
        "attach": Key(Literal["bones", "depth"], "bones", "kinematic nodes: near the bones | deeper than depth"),
        "bone_radius": Key(_F, 0.02, "attach=bones: nodes within this distance of a bone follow it, m", **_P),
        "depth": Key(_F, 0.02, "attach=depth: nodes deeper than this below the surface follow the motion, m", **_P),
        "model": Key(
            Literal["biphasic", "corotated", "neo_hookean", "biphasic_neo_hookean"],
            "biphasic",
            "material: biphasic | corotated | neo_hookean | biphasic_neo_hookean",
        ),
        "youngs_modulus": Key(_F, 3.0e4, "Pa", **_P),
        "poisson_ratio": Key(_F, 0.4, "1", minimum=0),
        "density": Key(_F, 1000.0, "kg/m³", **_P),
        "thresholds": Key(Literal["manual", "auto"], "manual", "auto: the biphasic values from the shot's motion"),
        "stiffening": Key(_F, STIFFENING, "biphasic stiff-phase factor, 1", minimum=1),
        "stretch_threshold": Key(_F, STRETCH_THRESHOLD, "stretch beyond 1 where the stiff phase starts, 1", minimum=0),
        "tau": Key(_F, 0.0, "rest-state retargeting time constant, s (0: rest follows the animation)", minimum=0),
        "damping": Key(_F, 1.0, "damping of the motion relative to the animation, 1/s", minimum=0),
    },
    "skin": {
        "mesh": Key(str, "", "the skin's triangle mesh ('': the input surface)"),
        "thresholds": Key(Literal["manual", "auto"], "manual", "auto: the biphasic values from the shot's motion"),
        "model": Key(Literal["biphasic", "corotated"], "biphasic", "membrane material: biphasic | corotated"),
        "youngs_modulus": Key(_F, 3.0e4, "Pa", **_P),
        "poisson_ratio": Key(_F, 0.3, "1", minimum=0),
        "thickness": Key(_F, 1.0e-3, "m", **_P),
        "density": Key(_F, 1000.0, "kg/m³", **_P),
        "k_n": Key(_F, 1.0e7, "normal tracking stiffness per unit mass, 1/s²", minimum=0),
        "k_t": Key(_F, 1000.0, "tangential tracking stiffness per unit mass, 1/s²", minimum=0),
        "c_n": Key(_F, 6.0e3, "normal tracking damping, 1/s", minimum=0),
        "c_t": Key(_F, 40.0, "tangential tracking damping, 1/s", minimum=0),
        "tau": Key(_F, 0.2, "rest-metric retargeting time constant, s", minimum=0),
    },
}
#: a layer's material keys: in its table, and in a region's ``[regions.NAME.<layer>]`` (the same checks)
MATERIAL_KEYS: dict[str, tuple[str, ...]] = {
    "flesh": ("model", "youngs_modulus", "poisson_ratio", "density", "stiffening", "stretch_threshold"),
    "skin": ("model", "youngs_modulus", "poisson_ratio", "thickness", "density"),
}
#: each ``model`` name's material class (in :mod:`skinsim.materials`) and whether it is biphasic
MATERIAL_MODELS: dict[str, dict[str, tuple[str, bool]]] = {
    "flesh": {
        "biphasic": ("Biphasic", True),
        "corotated": ("CorotatedLinear", False),
        "neo_hookean": ("StableNeoHookean", False),
        "biphasic_neo_hookean": ("BiphasicStableNeoHookean", True),
    },
    "skin": {"biphasic": ("MembraneBiphasic", True), "corotated": ("MembraneCorotatedLinear", False)},
}
_PATH_KEYS = {("input", "surface"), ("input", "cache"), ("flesh", "tet_mesh"), ("skin", "mesh")}


def layer_material(layer: str, values: dict[str, Any], thresholds: dict[str, float] | None = None):
    """The ``layer``'s material from its :data:`MATERIAL_KEYS` ``values`` (``{key: value}``, checked);
    ``thresholds`` (the calibrated biphasic values) replace a biphasic model's ``stiffening`` and
    ``stretch_threshold``. A model with no stiff phase ignores the biphasic keys."""
    from . import materials

    name, biphasic = MATERIAL_MODELS[layer][values["model"]]
    params = {k: values[k] for k in MATERIAL_KEYS[layer] if k not in ("model", "stiffening", "stretch_threshold")}
    if biphasic:
        params.update({k: values[k] for k in ("stiffening", "stretch_threshold") if k in values})
        params.update(thresholds or {})
    return getattr(materials, name)(**params)


def _field(section: str, key: str) -> str:
    return f"{section}_{key}"


def _kind(tp) -> str:
    if getattr(tp, "__origin__", None) is Literal:
        return "one of " + " | ".join(map(str, tp.__args__))
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}[tp]


def _value(where: str, key: Key, value):
    """``value`` checked against ``key``; raises :class:`SceneFileError` naming ``where``."""
    tp = key.type
    ok = (
        value in tp.__args__
        if getattr(tp, "__origin__", None) is Literal
        else isinstance(value, (int, float)) and not isinstance(value, bool)
        if tp is float
        else isinstance(value, tp) and not (tp is int and isinstance(value, bool))
    )
    if not ok:
        raise SceneFileError(f"{where}: expected {_kind(tp)}, got {value!r}")
    if tp is float:
        value = float(value)
        if not math.isfinite(value):
            raise SceneFileError(f"{where}: must be finite, got {value!r}")
    if key.positive and not value > 0:
        raise SceneFileError(f"{where}: must be > 0, got {value!r}")
    if key.minimum is not None and value < key.minimum:
        raise SceneFileError(f"{where}: must be >= {key.minimum:g}, got {value!r}")
    return value


def _unknown(file: str, what: str, name: str, known) -> SceneFileError:
    close = difflib.get_close_matches(name, list(known), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return SceneFileError(f"{file}: unknown {what} {name!r}{hint}; known: {', '.join(known)}")


def load_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise SceneFileError(f"{path}: no such scene file") from None
    except IsADirectoryError:
        raise SceneFileError(f"{path}: a directory, not a scene file") from None
    except tomllib.TOMLDecodeError as err:
        raise SceneFileError(f"{path}: not valid TOML ({err})") from None


def read_values(path: Path) -> dict[str, Any]:
    """The file's values as ``{section_key: value}`` (defaults filled in), every key checked.

    The ``[regions.NAME]`` tables are read by :func:`skinsim.scene_regions.read_regions`."""
    data = load_toml(path)
    values = {_field(s, k): key.default for s, keys in SCHEMA.items() for k, key in keys.items()}
    for section, table in data.items():
        if section == "regions":
            continue
        if section not in SCHEMA:
            raise _unknown(str(path), "section", section, [*SCHEMA, "regions"])
        if not isinstance(table, dict):
            raise SceneFileError(f"{path}: {section} must be a table ([{section}])")
        for key, value in table.items():
            if key not in SCHEMA[section]:
                raise _unknown(str(path), "key", f"{section}.{key}", [f"{section}.{k}" for k in SCHEMA[section]])
            values[_field(section, key)] = _value(f"{path}: {section}.{key}", SCHEMA[section][key], value)
    return values
