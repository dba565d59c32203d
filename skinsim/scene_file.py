"""Scene files: a user's character from a TOML file to a case object the runner runs (docs/tutorials/your_character.md).

``skinsim run SCENE.toml`` reads the file with :mod:`tomllib`, checks every key against :data:`SCHEMA`
(an unknown key or a bad value is one line naming the file and the key, with a did-you-mean) and
returns a :class:`SceneFile`: an object with ``Params`` (a frozen dataclass whose fields are the
file's keys, ``section_key``, with the file's values as defaults, so ``--set flesh_tau=0.1`` overrides
one and the report records them all), ``build(params) -> Scene`` and ``check``. The run layer runs it
as it runs any case. Paths are relative to the scene file.

What ``build`` does with the files (the front door of docs/design.md §2.4 for a TD's hand-off):

- the input surface (OBJ, PLY, STL through meshio, or a ``UsdGeom.Mesh``) and its motion: a UsdSkel
  skeleton with weights (:func:`~skinsim.animation.usdskel.read_usdskel`), a surface cache (USD time
  samples, or a numbered frame sequence) or none;
- the flesh (``layers = "flesh"`` or ``"both"``): the tet mesh given, or the surface tetrahedralized
  by fTetWild (:func:`~skinsim.mesh.tetrahedralize.tetrahedralize`, cached beside the scene file in
  ``.skinsim_cache/``); its motion from the surface by harmonic extension
  (:mod:`skinsim.animation.harmonic`: LBS with harmonic weights, or the extended cache displacement);
  kinematic nodes near the bones (``attach = "bones"``) or deeper than ``depth`` (``"depth"``);
- the skin (``"skin"`` or ``"both"``): the skin mesh (default the input surface) bound to the flesh's
  simulated surface, or in a skin-only scene to the animated input surface itself.
- the materials: each layer's from its table's ``model`` and parameters
  (:func:`~skinsim.scene_schema.layer_material`), and a region's own ``[regions.NAME.<layer>]`` material
  on the elements whose centroid it holds (:func:`~skinsim.scene_regions.element_materials`), as a list
  of materials and each element's index; the jiggle dials scale them.

:func:`template` writes the commented template (``skinsim template``), generated from :data:`SCHEMA`,
so a key documented there is a key read here.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from .artdirect import flesh_maps
from .calibrate import FLESH_SETTINGS, SKIN_SETTINGS, calibrate_from_motion, merge, shot_times
from .scene_regions import REGION_TEMPLATE, element_materials, flesh_stiffness_scale, read_regions, skin_sliding_scale
from .scene_schema import (
    _PATH_KEYS,
    MATERIAL_KEYS,
    MATERIAL_MODELS,
    SCHEMA,
    SceneFileError,
    _field,
    _value,
    layer_material,
    load_toml,
    read_values,
)

__all__ = ["SCHEMA", "SceneFile", "SceneFileError", "load_scene", "template", "write_template"]

_USD = (".usd", ".usda", ".usdc", ".usdz")


class SceneFile:
    """A scene file as a case: ``Params``, ``build(params) -> Scene``, ``check(scene, frames)``.

    Attributes:
        path: the scene file (absolute).
        directory: where its relative paths start.
        Params: frozen dataclass, one field ``section_key`` per key of :data:`SCHEMA`, defaults from the file.
        __name__: the run's name (``scene.name``, or the file's stem).
    """

    def __init__(self, path):
        self.path = Path(path).resolve()
        self.directory = self.path.parent
        values = read_values(self.path)
        fields = []
        for section, keys in SCHEMA.items():
            for key, spec in keys.items():
                name = _field(section, key)
                fields.append((name, spec.type, dataclasses.field(default=values[name])))
        self.Params = dataclasses.make_dataclass("Params", fields, frozen=True)
        self.__name__ = values["scene_name"] or self.path.stem
        self.__doc__ = f"Scene file {self.path.name}: {values['input_surface'] or 'no surface'}"
        self.regions = read_regions(self.path, load_toml(self.path).get("regions"))
        self.format = values["scene_format"]  # usd: the runner writes a stage; otherwise VTU series
        self.scene = None  # the last scene built (export reads its models and input info)

    # ----------------------------------------------------------------------------------------------
    # inputs

    def _path(self, params, section: str, key: str, required: bool = True) -> Path | None:
        text = getattr(params, _field(section, key))
        if not text:
            if required:
                raise SceneFileError(f"{self.path}: {section}.{key}: needed here, but empty")
            return None
        path = self.directory / text
        if "*" not in text and not path.is_file():
            raise SceneFileError(f"{self.path}: {section}.{key}: no file {str(path)!r}")
        return path

    def _check(self, params) -> None:
        for section, key in _PATH_KEYS:  # every path is checked before anything is read
            self._path(params, section, key, required=False)
        for section, keys in SCHEMA.items():
            for key, spec in keys.items():
                _value(f"{self.path}: {section}.{key}", spec, getattr(params, _field(section, key)))

    def _surface_and_motion(self, params):
        """(points (3, S), triangles (3, T), Animation of the surface or None, SkelCharacter or None, time info)."""
        from .animation import MeshSequence, Static
        from .animation.usdskel import read_usdskel

        surface_path = self._path(params, "input", "surface")
        assert surface_path is not None
        kind = params.input_animation
        is_usd = surface_path.suffix.lower() in _USD
        prim = params.input_prim or None
        codes_per_second, start_code = 24.0, 0.0
        character = None
        if kind == "usdskel":
            if not is_usd:
                raise SceneFileError(f"{self.path}: input.animation = 'usdskel' needs a USD input.surface")
            character = read_usdskel(surface_path, prim)
            points, triangles = character.points, character.triangles
            motion = character.rig()
            prim, codes_per_second = character.mesh_path, character.time_codes_per_second
            start_code, count = float(character.time_codes[0]), len(character.time_codes)
        elif kind == "cache":
            cache = self._path(params, "input", "cache", required=not is_usd) or surface_path
            if cache.suffix.lower() in _USD:
                prim = prim or _first_mesh(cache)
                motion = MeshSequence.from_usd(cache, prim)
                codes_per_second = _codes_per_second(cache)
            else:
                from .cases.tutorial.from_files import frame_paths

                frames = frame_paths(cache.parent, cache.name)
                motion = MeshSequence.from_files(
                    frames, fps=params.input_cache_fps, rest_mesh=surface_path, cell_types=("triangle",)
                )
                codes_per_second = params.input_cache_fps
            if "triangle" not in motion.cells:
                raise SceneFileError(f"{self.path}: input.cache: the cached surface has no triangles")
            points, triangles = motion.rest_positions, motion.cells["triangle"]
            start_code, count = float(motion.times[0] * codes_per_second), len(motion.times)
        else:
            points, triangles = _read_surface(surface_path, prim)
            motion, count = Static(points), 1
        if start_code != 0.0 and motion is not None:  # the first input frame plays at the simulation's t = 0
            from .animation import TimeShifted

            motion = TimeShifted(motion, start_code / codes_per_second)
        info = {
            "prim": prim or "/Body",
            "input": str(surface_path),
            "time_codes_per_second": codes_per_second,
            "start_code": start_code,
            "input_frames": count,
        }
        return points, triangles, motion, character, info

    # ----------------------------------------------------------------------------------------------
    # the scene

    def build(self, params=None):
        """The :class:`~skinsim.simulate.Scene` of the file with ``params`` (default the file's values)."""
        from . import materials as mat
        from .animation.harmonic import (
            HarmonicExtension,
            HarmonicSequence,
            SurfaceTransfer,
            depth_below_surface,
            harmonic_weights,
        )
        from .mesh import boundary_surface, edges, load_surface, load_tet_mesh
        from .mesh.tetrahedralize import tetrahedralize
        from .model import FleshModel, SkinModel
        from .simulate import Scene

        p = self.Params() if params is None else params
        self._check(p)
        points, triangles, motion, character, info = self._surface_and_motion(p)
        layers = p.scene_layers
        fps = p.scene_fps or info["time_codes_per_second"]
        duration = motion.duration if math.isfinite(motion.duration) else 0.0
        frames = p.scene_frames or max(1, int(round(duration * fps)))
        meta: dict[str, Any] = dict(info, up="z", view="front", zoom=0.9, scene_file=str(self.path))
        meta["regions"] = [region.as_dict() for region in self.regions]
        times, calibrated = shot_times(int(frames), fps), []  # thresholds = "auto" samples the shot
        flesh = target_nodes = skin_target = None
        target_points, target_triangles = points, triangles
        tet_path = self._path(p, "flesh", "tet_mesh", required=False)
        if layers in ("flesh", "both"):
            if tet_path is not None:
                mesh = load_tet_mesh(tet_path)
                meta["tetrahedralization"] = {"file": str(tet_path), "tets": int(mesh.t.shape[1])}
            else:
                mesh, quality = tetrahedralize(
                    points,
                    triangles,
                    p.flesh_edge_length,
                    cache_dir=self.directory / ".skinsim_cache",
                    name=f"{self.path}: input.surface",
                )
                meta["tetrahedralization"] = quality.as_dict()
            t0 = time.perf_counter()
            extension = HarmonicExtension(mesh.p, mesh.t)
            if character is not None:
                transfer = SurfaceTransfer(points, triangles, mesh.p[:, extension.boundary_nodes])
                weights = harmonic_weights(extension, transfer(character.weights))
                animation = character.rig(mesh.p, weights)
                if info["start_code"] != 0.0:
                    from .animation import TimeShifted

                    animation = TimeShifted(animation, info["start_code"] / info["time_codes_per_second"])
            elif p.input_animation == "cache":
                animation = HarmonicSequence(motion, triangles, mesh.p, mesh.t, extension=extension)
            else:
                from .animation import Static

                animation = Static(mesh.p)
            meta["weight_transfer_seconds"] = time.perf_counter() - t0
            if p.flesh_attach == "bones":
                if character is None:
                    raise SceneFileError(f"{self.path}: flesh.attach = 'bones' needs input.animation = 'usdskel'")
                kinematic = character.bone_distance(mesh.p) <= p.flesh_bone_radius
                what = f"within flesh.bone_radius = {p.flesh_bone_radius} m of a bone"
            else:
                kinematic = depth_below_surface(mesh.p, mesh.t) > p.flesh_depth
                what = f"deeper than flesh.depth = {p.flesh_depth} m"
            if not kinematic.any():
                raise SceneFileError(f"{self.path}: no tet node lies {what}; the flesh needs attachments")
            soft = dict(
                youngs_modulus=p.flesh_youngs_modulus, poisson_ratio=p.flesh_poisson_ratio, density=p.flesh_density
            )
            thresholds: dict[str, float] = {}
            if p.flesh_thresholds == "auto":  # docs/art_direction.md §6: the rig from its own motion
                positions = (animation.positions(t) for t in times)
                model_class = self._biphasic(mat, "flesh", p.flesh_model)
                thresholds = _auto(calibrated, "flesh", mesh.p, mesh.t, positions, model_class, soft)
            material, element_material = self._materials(p, "flesh", mesh.p, mesh.t, thresholds)
            jiggle = flesh_stiffness_scale(self.regions, mesh.p, mesh.t)  # the regions' jiggle dials
            materials = {"materials": material, "element_material": element_material}
            if jiggle is not None:
                materials = flesh_maps(mesh.t, material, element_material=element_material, stiffness=jiggle)
            flesh = FleshModel(
                points=mesh.p,
                tets=mesh.t,
                materials=materials.get("materials", material),
                element_material=materials.get("element_material"),
                animation=animation,
                kinematic=kinematic,
                tau=p.flesh_tau,
                damping_alpha=p.flesh_damping,
                active=~kinematic[mesh.t].all(axis=0),
            )
            meta["kinematic_nodes"] = int(kinematic.sum())
            boundary = boundary_surface(mesh)
            target_points, target_triangles, target_nodes = boundary.points, boundary.triangles, boundary.node_map
        skin = None
        skin_path = self._path(p, "skin", "mesh", required=False)
        if layers in ("skin", "both"):
            if skin_path is not None:
                loaded = load_surface(skin_path)
                skin_points, skin_triangles = loaded.points, loaded.triangles
            else:
                skin_points, skin_triangles = points, triangles
            sliding = skin_sliding_scale(self.regions, skin_points)  # the regions' sliding dials
            membrane = dict(
                youngs_modulus=p.skin_youngs_modulus,
                poisson_ratio=p.skin_poisson_ratio,
                thickness=p.skin_thickness,
                density=p.skin_density,
            )
            values: dict[str, float] = {}
            if p.skin_thresholds == "auto":  # from the target's motion: the flesh's animated surface, or the input
                if flesh is None:
                    positions = (motion.positions(t) for t in times)
                else:
                    positions = (flesh.animation.positions(t)[:, target_nodes] for t in times)
                target_rest = target_points if flesh is None else flesh.points[:, target_nodes]
                values = _auto(calibrated, "skin", target_rest, target_triangles, positions,
                               self._biphasic(mat, "skin", p.skin_model), membrane)  # fmt: skip
            skin_materials, skin_element_material = self._materials(p, "skin", skin_points, skin_triangles, values)
            skin = SkinModel(
                points=skin_points,
                triangles=skin_triangles,
                materials=skin_materials,
                element_material=skin_element_material,
                target_triangles=target_triangles,
                target_rest=target_points,
                normal_stiffness=p.skin_k_n,
                tangential_stiffness=p.skin_k_t if sliding is None else p.skin_k_t / sliding,
                normal_damping=p.skin_c_n,
                tangential_damping=p.skin_c_t,
                tau=p.skin_tau,
            )
            if flesh is None:
                skin_target = motion
            edge_list, _ = edges(skin_triangles)
            lengths = np.linalg.norm(skin_points[:, edge_list[0]] - skin_points[:, edge_list[1]], axis=0)
            meta["skin_edge"] = float(np.median(lengths))
        if calibrated:
            meta["calibration"] = merge(calibrated, times)  # the run writes calibration.json and its chart
        self.scene = Scene(
            name=self.__name__,
            fps=fps,
            frames=int(frames),
            flesh=flesh,
            skin=skin,
            skin_target=skin_target,
            skin_target_nodes=target_nodes if skin is not None else None,
            integrator=p.scene_integrator,
            params=p,
            meta=meta,
        )
        return self.scene

    def _biphasic(self, materials, layer: str, model: str):
        """The class of a biphasic ``model`` (``thresholds = 'auto'`` calibrates its stiff phase)."""
        name, biphasic = MATERIAL_MODELS[layer][model]
        if not biphasic:
            raise SceneFileError(
                f"{self.path}: {layer}.thresholds = 'auto' needs a biphasic {layer}.model, got {model!r}"
            )
        return getattr(materials, name)

    def _materials(self, params, layer: str, points, elements, thresholds: dict[str, float]):
        """The ``layer``'s material (from its table; ``thresholds`` the calibrated values) and, with regions
        of their own material, the list of materials and each element's index (E,); else ``None``."""
        keys = {key: getattr(params, _field(layer, key)) for key in MATERIAL_KEYS[layer]}
        material = layer_material(layer, keys, thresholds)
        regional = element_materials(self.regions, layer, points[:, elements].mean(axis=1))
        if not regional:
            return material, None
        materials, index = [material], np.zeros(elements.shape[1], dtype=np.intp)
        for i, (own, inside) in enumerate(regional, start=1):  # the layer's values for the keys left out
            calibrated = {k: v for k, v in thresholds.items() if k not in own}
            materials.append(layer_material(layer, {**keys, **own}, calibrated))
            index[inside] = i
        return materials, index

    def check(self, scene, frames) -> dict:
        """Physical invariants (no NaN, no inverted tet) and the build's numbers (tet quality, timings)."""
        out: dict[str, Any] = {}
        for layer in ("flesh", "skin"):
            stats = [f.stats[layer] for f in frames if layer in f.stats]
            if stats:
                assert not any(s["nan"] for s in stats), f"NaN in the {layer}"
        flesh_stats = [f.stats["flesh"] for f in frames if "flesh" in f.stats]
        if flesh_stats:
            out["min_J"] = min(s["min_J"] for s in flesh_stats)
            assert out["min_J"] > 0, f"a flesh tet inverted (min J = {out['min_J']:.3g})"
        for key in ("tetrahedralization", "weight_transfer_seconds", "kinematic_nodes"):
            if key in scene.meta:
                out[key] = scene.meta[key]
        return out

    # ----------------------------------------------------------------------------------------------
    # outputs

    def export(self, run_dir, fmt: str | None = None) -> list[Path]:
        """The pipeline's files from a finished run in ``run_dir``: a USD layer over the input
        (``fmt = 'usd'``, read from the run's ``frames.usdc``) or an OBJ/PLY sequence (read from its
        VTU series); ``'vtu'``: nothing more. Returns the paths written.

        Every sample sits at the input's time code: the initial state at the first code, frame ``k``
        (ending at ``t = (k + 1) / fps``) at ``start + t · timeCodesPerSecond``.
        """
        from .io import LayerMesh, read_frame, read_series, read_usd_points, write_mesh_sequence, write_over_layer
        from .mesh import boundary_surface

        fmt = fmt or self.format
        if fmt == "vtu":
            return []
        scene = self.scene
        if scene is None:
            raise SceneFileError(f"{self.path}: export needs the scene built first")
        run_dir = Path(run_dir)
        meta = scene.meta
        start, tcps = meta["start_code"], meta["time_codes_per_second"]
        layers: dict[str, tuple] = {}  # layer -> (triangles, node map or None, initial positions)
        if scene.skin is not None:
            P0 = None
            if scene.flesh is not None:
                P0 = scene.flesh.initial_state(0.0).x[:, scene.skin_target_nodes]
            else:
                P0 = scene.skin_target.positions(0.0)
            layers["skin"] = (scene.skin.triangles, None, scene.skin.initial_state(P0, 0.0).x)
        if scene.flesh is not None:
            import skfem

            boundary = boundary_surface(skfem.MeshTet(scene.flesh.points, scene.flesh.tets))
            layers["flesh"] = (boundary.triangles, boundary.node_map, scene.flesh.initial_state(0.0).x)
        samples: dict[str, dict[float, np.ndarray]] = {}
        for layer, (_, node_map, x0) in layers.items():
            if fmt == "usd":
                by_code = read_usd_points(run_dir / "frames.usdc", f"/skinsim/{layer}")
                timed = {(code + 1) / scene.fps: x for code, x in by_code.items()}  # frame k at code k
            else:
                timed = {t: read_frame(p)[0] for t, p in read_series(run_dir / f"{layer}.pvd")}
            timed[0.0] = x0
            nodes = slice(None) if node_map is None else node_map
            samples[layer] = {round(start + t * tcps, 6): x[:, nodes] for t, x in timed.items()}
        if fmt in ("obj", "ply"):
            paths = []
            for layer, (triangles, _, _) in layers.items():
                paths += write_mesh_sequence(run_dir / "sequence", layer, triangles, samples[layer], fmt)
            return paths
        if fmt != "usd":
            return []
        prim = meta["prim"]
        input_usd = Path(meta["input"]) if Path(meta["input"]).suffix.lower() in _USD else None
        over_skin = input_usd is not None and self._skin_is_input(scene)
        meshes = []
        if "skin" in layers:
            path = prim if over_skin else f"{prim}_skin"
            meshes.append(LayerMesh(path, layers["skin"][0], samples["skin"], define=not over_skin))
        if "flesh" in layers:
            meshes.append(LayerMesh(f"{prim}_flesh", layers["flesh"][0], samples["flesh"], define=True))
        out = run_dir / f"{self.__name__}_sim.usda"
        return [write_over_layer(out, input_usd, meshes, time_codes_per_second=tcps)]

    def _skin_is_input(self, scene) -> bool:
        return not scene.params.skin_mesh


def _auto(parts: list, layer: str, bind, elements, positions, material, fixed: dict) -> dict[str, float]:
    """A layer's four biphasic values calibrated from its target's motion (one region; the flagship's
    settings, docs/art_direction.md §6), the region appended to ``parts``."""
    keys = ("stretch_threshold", "volume_threshold", "transition_width", "stiffening")

    def make(*values):
        return material(**fixed, **dict(zip(keys, values, strict=True)))

    region = calibrate_from_motion(
        layer, bind, elements, positions, make, FLESH_SETTINGS if layer == "flesh" else SKIN_SETTINGS
    )
    parts.append(region)
    return {key: float(getattr(region[0], key)) for key in keys}


def _codes_per_second(path: Path) -> float:
    from pxr import Usd

    return float(Usd.Stage.Open(str(path)).GetTimeCodesPerSecond())


def _first_mesh(path: Path) -> str:
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))  # held: a prim range outlives no stage
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            return str(prim.GetPath())
    raise SceneFileError(f"{path}: no UsdGeom.Mesh prim")


def _read_surface(path: Path, prim: str | None):
    """A static surface: points (3, S), triangles (3, T) from a mesh file or a USD prim."""
    if path.suffix.lower() in _USD:
        from .animation import MeshSequence

        sequence = MeshSequence.from_usd(path, prim or _first_mesh(path))
        return sequence.rest_positions, sequence.cells["triangle"]
    from .mesh import load_surface

    surface = load_surface(path)
    return surface.points, surface.triangles


def load_scene(path) -> SceneFile:
    """The scene file at ``path`` as a case object; raises :class:`SceneFileError` naming file and key."""
    return SceneFile(path)


# --------------------------------------------------------------------------------------------------
# the template


def _toml(value) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


def template(surface: str = "character.usda", animation: str = "usdskel") -> str:
    """The commented template scene (every key of :data:`SCHEMA`, at its default)."""
    lines = [
        "# skinsim scene: your character from the files you have (docs/tutorials/your_character.md).",
        "# Paths are relative to this file. Run it with: skinsim run THIS_FILE.toml",
        "# Any key may be left out (its default is shown); --set section_key=value overrides one.",
    ]
    given = {("input", "surface"): surface, ("input", "animation"): animation}
    if animation != "usdskel":
        given[("flesh", "attach")] = "depth"
    for section, keys in SCHEMA.items():
        lines += ["", f"[{section}]"]
        width = max(len(k) + 3 + len(_toml(given.get((section, k), spec.default))) for k, spec in keys.items())
        for key, spec in keys.items():
            text = f"{key} = {_toml(given.get((section, key), spec.default))}"
            lines.append(f"{text:<{width}}  # {spec.doc}")
    return "\n".join(lines) + "\n" + REGION_TEMPLATE


def write_template(target, surface: str | None = None, animation: str | None = None) -> Path:
    """Write the template to ``target`` (a ``.toml`` file, or a directory: ``scene.toml`` in it).

    ``surface`` is written relative to the template; ``animation`` defaults to ``usdskel`` for a USD
    surface and ``static`` otherwise. Refuses to overwrite a file (:class:`SceneFileError`).
    """
    target = Path(target)
    if target.suffix != ".toml":
        target = target / "scene.toml"
    if target.exists():
        raise SceneFileError(f"{target}: exists; not overwritten")
    name = "character.usda"
    if surface is not None:
        surface_path = Path(surface).resolve()
        try:
            name = str(surface_path.relative_to(target.parent.resolve()))
        except ValueError:
            name = str(surface_path)
    if animation is None:
        animation = "usdskel" if Path(name).suffix.lower() in _USD else "static"
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(template(name, animation), encoding="utf-8")
    return target
