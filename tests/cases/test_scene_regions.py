"""Regions of a scene file: the jiggle and sliding dials reach the models where the region is, and a bad
region is one line naming the file, the region and the key."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pxr")

from test_scene_file import BASES, _toml, world  # noqa: E402, F401  (the fixture and the bases)

from skinsim.scene_file import load_scene, template  # noqa: E402
from skinsim.scene_regions import RegionError, read_regions  # noqa: E402


def _build(directory, base, regions):
    tables = {s: dict(t) for s, t in BASES[base].items()}
    text = _toml(tables) + "".join(
        f"[regions.{name}]\n" + "".join(f"{k} = {v!r}\n".replace("'", '"') for k, v in spec.items())
        for name, spec in regions.items()
    )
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
