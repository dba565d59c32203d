"""Regions of a scene file: the jiggle and sliding dials reach the models where the region is, and a bad
region is one line naming the file, the region and the key."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pxr")

from test_scene_file import BASES, _toml, world  # noqa: E402, F401  (the fixture and the bases)

from skinsim.scene_file import load_scene, template  # noqa: E402
from skinsim.scene_regions import RegionError, read_regions  # noqa: E402


def _regions_toml(regions):
    """``[regions.NAME]`` tables; a dict value is the region's ``[regions.NAME.<layer>]`` material table."""
    lines = []
    for name, spec in regions.items():
        lines.append(f"[regions.{name}]")
        lines += [f"{k} = {v!r}".replace("'", '"') for k, v in spec.items() if not isinstance(v, dict)]
        for layer, table in spec.items():
            if isinstance(table, dict):
                lines.append(f"[regions.{name}.{layer}]")
                lines += [f"{k} = {v!r}".replace("'", '"') for k, v in table.items()]
    return "\n".join(lines) + "\n"


def _build(directory, base, regions, **sections):
    tables = {s: dict(t) for s, t in BASES[base].items()}
    for section, table in sections.items():
        tables.setdefault(section, {}).update(table)
    text = _toml(tables) + _regions_toml(regions)
    path = directory / "scene.toml"
    path.write_text(text)
    case = load_scene(path)
    return case, case.build()


def _young(model):
    return np.array([m.youngs_modulus for m in model.materials])[model.element_material]


def test_jiggle_softens_the_flesh_inside_the_region_only(world):  # noqa: F811 (the imported fixture)
    directory, _ = world
    _, plain = _build(directory, "obj", {})
    _, dialled = _build(directory, "obj", {"front": {"center": [0.1, 0.0, 0.0], "radius": 0.06, "jiggle": 4.0}})
    flesh = dialled.flesh
    distance = np.linalg.norm(flesh.points - np.array([[0.1], [0.0], [0.0]]), axis=0)[flesh.tets]  # (4, E)
    inside = (distance < 0.06).all(axis=0)  # every corner in the sphere
    far = (distance > 0.06).all(axis=0)  # no corner in it
    base = _young(plain.flesh)
    assert inside.any() and far.any()
    assert np.all(_young(flesh)[inside] < 0.5 * base[inside])  # softer: more jiggle (quantized levels)
    np.testing.assert_array_equal(_young(flesh)[far], base[far])
    assert dialled.meta["regions"][0]["jiggle"] == 4.0 and dialled.meta["regions"][0]["name"] == "front"


def test_sliding_lowers_k_t_inside_the_region_with_a_soft_edge(world):  # noqa: F811
    directory, _ = world
    _, plain = _build(directory, "usd", {})
    box = {"lower": [0.0, -1.0, -1.0], "upper": [1.0, 1.0, 1.0], "sliding": 2.0, "falloff": 0.05}
    _, dialled = _build(directory, "usd", {"side": box})
    k_plain, k = np.broadcast_to(plain.skin.k_t, (plain.skin.n_points,)), dialled.skin.k_t
    x = dialled.skin.points[0]
    np.testing.assert_allclose(k[x > 0.0], 0.5 * k_plain[x > 0.0])  # inside the box: k_t halved
    np.testing.assert_allclose(k[x < -0.05], k_plain[x < -0.05])  # beyond the falloff: unchanged
    edge = (x < 0.0) & (x > -0.05)
    assert edge.any() and np.all((k[edge] > 0.5 * k_plain[edge]) & (k[edge] <= k_plain[edge]))


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"center": [0, 0, 0], "radius": 0.1, "jigle": 2.0}, r"unknown key 'jigle' \(did you mean 'jiggle'\?\)"),
        ({"center": [0, 0, 0]}, r"regions.r.radius: needed for a sphere"),
        ({"center": [0, 0, 0], "radius": 0.1, "lower": [0, 0, 0], "upper": [1, 1, 1]}, r"a sphere .* or a box"),
        ({"center": [0, 0], "radius": 0.1}, r"regions.r.center: expected \[x, y, z\]"),
        ({"center": [0, 0, 0], "radius": 0.1, "sliding": 0}, r"regions.r.sliding: must be > 0"),
        ({"lower": [0, 0, 0], "upper": [1, -1, 1]}, r"regions.r: Box: upper must exceed lower"),
        (
            {"center": [0, 0, 0], "radius": 0.1, "flesh": {"youngs_modulos": 1e4}},
            r"regions.r.flesh: unknown key 'youngs_modulos' \(did you mean 'youngs_modulus'\?\)",
        ),
        (
            {"center": [0, 0, 0], "radius": 0.1, "flesh": {"model": "rubber"}},
            r"regions.r.flesh.model: expected one of biphasic \| corotated \| neo_hookean",
        ),
        ({"center": [0, 0, 0], "radius": 0.1, "skin": {"thickness": -1.0}}, r"regions.r.skin.thickness: must be > 0"),
        (
            {"center": [0, 0, 0], "radius": 0.1, "skin": {"stiffening": 2.0}},
            r"regions.r.skin: unknown key 'stiffening'",
        ),
        ({"center": [0, 0, 0], "radius": 0.1, "flesh": 3.0}, r"regions.r.flesh: must be a table"),
    ],
)
def test_a_bad_region_names_file_region_and_key(spec, message):
    with pytest.raises(RegionError, match=message) as err:
        read_regions("scene.toml", {"r": spec})
    assert str(err.value).startswith("scene.toml: ") and "\n" not in str(err.value)


def test_the_template_documents_regions_and_still_loads(tmp_path):
    text = template()
    assert "[regions.belly]" in text and "jiggle" in text and "sliding" in text
    (tmp_path / "scene.toml").write_text(text)
    assert load_scene(tmp_path / "scene.toml").regions == ()


def test_thresholds_auto_calibrates_each_layer_from_its_targets_motion(world):  # noqa: F811
    """The obj scene's cache moves the ball rigidly: the target imposes no strain, so the flesh's
    threshold is the quantile (0) plus its margin (0.02) exactly, and the run records the calibration."""
    from skinsim.calibrate import Calibration

    directory, _ = world
    tables = {s: dict(t) for s, t in BASES["obj"].items()}
    tables["flesh"]["thresholds"] = "auto"
    tables["skin"] = {"thresholds": "auto"}
    (directory / "auto.toml").write_text(_toml(tables))
    scene = load_scene(directory / "auto.toml").build()
    (flesh_material,) = scene.flesh.materials
    assert flesh_material.stretch_threshold == pytest.approx(0.02, abs=1e-9)
    assert flesh_material.volume_threshold == pytest.approx(0.02, abs=1e-9)
    calibration = scene.meta["calibration"]
    assert isinstance(calibration, Calibration) and {r.layer for r in calibration.regions} == {"flesh", "skin"}
    skin_material = scene.skin.materials[0]
    skin = next(r for r in calibration.regions if r.layer == "skin")
    assert skin_material.stretch_threshold == pytest.approx(skin.stretch_threshold)


# ------------------------------------------------------------------ a material per region

HALVES = {  # the ball's two halves x < 0 and x > 0; an element with its centroid on x = 0 is the later's
    "left": {"lower": [-1.0, -1.0, -1.0], "upper": [0.0, 1.0, 1.0]},
    "right": {"lower": [0.0, -1.0, -1.0], "upper": [1.0, 1.0, 1.0]},
}


def _centroid_x(points, elements):
    return points[0][elements].mean(axis=0)


def test_each_region_gives_its_elements_its_own_flesh_material(world):  # noqa: F811
    """Two halves, E = 1e4 and 4e4 Pa: each tet has its half's modulus, and the assembled elastic
    energy of a uniform 1% stretch (linear in E below the stiff phase) is the volume-weighted modulus
    over the one material's (3e4 Pa) times that material's energy."""
    from skinsim.mesh import tet_volumes

    directory, _ = world
    _, plain = _build(directory, "obj", {})
    regions = {"left": {**HALVES["left"], "flesh": {"youngs_modulus": 1e4}},
               "right": {**HALVES["right"], "flesh": {"youngs_modulus": 4e4}}}  # fmt: skip
    _, scene = _build(directory, "obj", regions)
    flesh = scene.flesh
    cx = _centroid_x(flesh.points, flesh.tets)
    assert (cx < 0).any() and (cx > 0).any()
    np.testing.assert_array_equal(_young(flesh), np.where(cx < 0, 1e4, 4e4))
    assert {type(m).__name__ for m in flesh.materials} == {"Biphasic"}

    def energy(model):
        rest = model.initial_state(0.0).rest
        return model.elastic_energy(1.01 * model.points, rest)

    volume = tet_volumes(flesh.points, flesh.tets)
    expected = float(np.sum(_young(flesh) * volume) / (3e4 * volume.sum()))
    assert energy(flesh) / energy(plain.flesh) == pytest.approx(expected, rel=1e-9)
    assert scene.meta["regions"][1]["materials"] == {"flesh": {"youngs_modulus": 4e4}}


def test_each_region_gives_its_skin_triangles_their_own_material_and_model(world):  # noqa: F811
    directory, _ = world
    regions = {"left": {**HALVES["left"], "skin": {"thickness": 2e-3}},
               "right": {**HALVES["right"], "skin": {"model": "corotated", "youngs_modulus": 1e4}}}  # fmt: skip
    _, scene = _build(directory, "obj", regions)
    skin = scene.skin
    cx = _centroid_x(skin.points, skin.triangles)
    mine = [skin.materials[i] for i in skin.element_material]
    assert (cx < 0).any() and (cx > 0).any()
    names = [type(m).__name__ for m in mine]
    assert names == ["MembraneBiphasic" if x < 0 else "MembraneCorotatedLinear" for x in cx]
    np.testing.assert_array_equal([m.thickness for m in mine], np.where(cx < 0, 2e-3, 1e-3))  # else the layer's
    np.testing.assert_array_equal([m.youngs_modulus for m in mine], np.where(cx < 0, 3e4, 1e4))


# (layer, key) -> the changed value: a region's every material key must reach its elements
REGION_MATERIAL_PROBES = {
    ("flesh", "model"): "corotated",
    ("flesh", "youngs_modulus"): 5e4,
    ("flesh", "poisson_ratio"): 0.3,
    ("flesh", "density"): 1100.0,
    ("flesh", "stiffening"): 5.0,
    ("flesh", "stretch_threshold"): 0.2,
    ("skin", "model"): "corotated",
    ("skin", "youngs_modulus"): 5e4,
    ("skin", "poisson_ratio"): 0.2,
    ("skin", "thickness"): 2e-3,
    ("skin", "density"): 1100.0,
}


def test_every_region_material_key_has_a_probe():
    from skinsim.scene_schema import MATERIAL_KEYS

    assert set(REGION_MATERIAL_PROBES) == {(layer, k) for layer, keys in MATERIAL_KEYS.items() for k in keys}


@pytest.mark.parametrize(
    "layer,key", sorted(REGION_MATERIAL_PROBES), ids=[f"{a}.{b}" for a, b in sorted(REGION_MATERIAL_PROBES)]
)
def test_every_region_material_key_is_read(world, layer, key):  # noqa: F811
    directory, _ = world
    region = dict(HALVES["right"])

    def materials(table):
        _, scene = _build(directory, "obj", {"right": {**region, layer: table}})
        model = getattr(scene, layer)
        return [repr(model.materials[i]) for i in model.element_material]

    before, after = materials({}), materials({key: REGION_MATERIAL_PROBES[(layer, key)]})
    assert before != after, f"regions.right.{layer}.{key} changed nothing"


def test_auto_thresholds_need_a_biphasic_model(world):  # noqa: F811
    from skinsim.scene_schema import SceneFileError

    directory, _ = world
    with pytest.raises(SceneFileError, match=r"flesh.thresholds = 'auto' needs a biphasic flesh.model") as err:
        _build(directory, "obj", {}, flesh={"thresholds": "auto", "model": "corotated"})
    assert "\n" not in str(err.value)


def test_the_templates_region_example_reads_its_materials(tmp_path):
    """The template's commented region, uncommented, loads with the materials it shows."""
    body = []
    for line in template().split("# Regions")[1].splitlines():
        if line.startswith("# [regions.") or (line.startswith("# ") and " = " in line):
            body.append(line[2:].split("#")[0].strip())
    (tmp_path / "scene.toml").write_text("\n".join(body) + "\n")
    (region,) = load_scene(tmp_path / "scene.toml").regions
    assert region.jiggle == 2.0 and region.sliding == 1.5
    assert region.materials == {"flesh": {"model": "neo_hookean", "youngs_modulus": 1.5e4}, "skin": {"thickness": 2e-3}}


def test_the_jiggle_dial_scales_each_regions_own_material(world):  # noqa: F811
    directory, _ = world
    everywhere = {"center": [0.0, 0.0, 0.0], "radius": 1.0, "jiggle": 2.0}  # the whole ball, twice as soft
    left = {**HALVES["left"], "flesh": {"youngs_modulus": 1e4}}
    _, scene = _build(directory, "obj", {"left": left, "all": everywhere})
    cx = _centroid_x(scene.flesh.points, scene.flesh.tets)
    np.testing.assert_allclose(_young(scene.flesh), np.where(cx <= 0, 0.5e4, 1.5e4), rtol=1e-12)
