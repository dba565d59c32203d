"""The flagship with ``thresholds=auto``: set from the command line, calibrated per region from its
own animation (deterministically, and the same rig at every speed), recorded in the run directory,
and — the whole motion at coarse size, slow — passing the case's check at 1× and 4×."""

from __future__ import annotations

import json

import numpy as np
import pytest

from skinsim import runner
from skinsim.calibrate import CALIBRATION_CHART, CALIBRATION_JSON
from skinsim.cases.tutorial import flagship
from skinsim.params import UsageError, apply_overrides

AUTO = {"resolution": "coarse", "thresholds": "auto", "skin_thresholds": "auto"}


def build(**overrides):
    return flagship.build(apply_overrides(flagship.Params, {**AUTO, **overrides}, "flagship"))


@pytest.fixture(scope="module")
def auto_scene():
    return build()


def test_auto_is_set_from_the_command_line_per_layer_and_per_value():
    p = apply_overrides(flagship.Params, {"thresholds": "auto", "stiffening": "auto", "skin_stiffening": "12"})
    assert (p.thresholds, p.stiffening, p.skin_thresholds, p.skin_stiffening) == ("auto", "auto", "manual", 12.0)
    with pytest.raises(UsageError, match="thresholds"):
        apply_overrides(flagship.Params, {"thresholds": "automatic"})


def test_manual_rig_is_the_hand_tuned_one_and_has_no_calibration():
    scene = flagship.build(flagship.Params(resolution="coarse"))
    assert "calibration" not in scene.meta
    (material,) = scene.flesh.materials
    assert (material.stretch_threshold, material.volume_threshold, material.stiffening) == (0.15, 0.15, 10.0)
    assert not scene.flesh.element_material.any()


def test_auto_rig_takes_every_value_from_its_region(auto_scene):
    calibration = auto_scene.meta["calibration"]
    torso, arm = auto_scene.flesh.materials
    for material, region in ((torso, "torso"), (arm, "arm")):
        values = calibration.region("flesh", region).values()
        assert {k: getattr(material, k) for k in values} == values
    skin_values = calibration.region("skin").values()
    (skin,) = auto_scene.skin.materials
    assert {k: getattr(skin, k) for k in skin_values} == skin_values
    # the arm hangs rigidly on its bone: its animation does not deform it, so only the margin is left
    arm_cal = calibration.region("flesh", "arm")
    assert arm_cal.peak_stretch < 1e-10
    assert arm_cal.stretch_threshold == pytest.approx(arm_cal.stretch_quantile + 0.02, abs=1e-15)
    # the torso deforms: its median peak strain, plus the margin
    torso_cal = calibration.region("flesh", "torso")
    assert 0.05 < torso_cal.stretch_quantile < torso_cal.peak_stretch
    # the arm's tets: those on its nodes, whose ids follow the torso's (the tets are in the assembler's order)
    n_torso = flagship.torso_mesh(flagship.RESOLUTION["coarse"][0])[0].shape[1]
    arm_elements = auto_scene.flesh.tets.min(axis=0) >= n_torso
    assert arm_elements.any() and not arm_elements.all()
    assert np.array_equal(auto_scene.flesh.element_material == 1, arm_elements)


def test_calibration_is_deterministic_and_the_same_rig_at_every_speed(auto_scene):
    first = auto_scene.meta["calibration"]
    assert build().meta["calibration"].to_dict() == first.to_dict()
    fast = build(speed="4", frames="17").meta["calibration"]
    for a, b in zip(first.regions, fast.regions, strict=True):
        for key, value in a.values().items():
            assert b.values()[key] == pytest.approx(value, rel=1e-9, abs=1e-12)


def test_a_value_given_beside_thresholds_auto_is_an_error_not_ignored():
    with pytest.raises(ValueError, match="stiffening=20.0 would be ignored"):
        build(stiffening="20")


def test_one_value_auto_keeps_the_others():
    scene = flagship.build(flagship.Params(resolution="coarse", stretch_threshold="auto", stiffening=20.0))
    calibration = scene.meta["calibration"]
    torso, arm = scene.flesh.materials
    assert torso.stretch_threshold == calibration.region("flesh", "torso").stretch_threshold
    assert arm.stretch_threshold == calibration.region("flesh", "arm").stretch_threshold
    assert (torso.stiffening, torso.volume_threshold, torso.transition_width) == (20.0, 0.15, 0.05)
    (skin,) = scene.skin.materials
    assert (skin.stretch_threshold, skin.stiffening) == (0.15, 5.0)


def test_auto_run_writes_its_calibration_into_the_run_directory(tmp_path):
    window = {"start_time": "1.15", "frames": "1"}
    runner.run_case(flagship, {**AUTO, **window}, tmp_path, render=False, progress=None)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["calibration"]["files"] == {"json": CALIBRATION_JSON, "chart": CALIBRATION_CHART}
    assert (tmp_path / CALIBRATION_CHART).stat().st_size > 10_000
    on_disk = json.loads((tmp_path / CALIBRATION_JSON).read_text())
    assert on_disk["regions"] == report["calibration"]["regions"]
    torso = next(r for r in on_disk["regions"] if r["region"] == "torso")
    assert torso["stretch_threshold"] == build(**window).flesh.materials[0].stretch_threshold


@pytest.mark.slow
@pytest.mark.parametrize("speed, frames", [(1.0, 66), (4.0, 17)])
def test_auto_rig_passes_the_check_over_the_whole_motion(tmp_path, speed, frames):
    overrides = {**AUTO, "speed": str(speed), "frames": str(frames)}
    result = runner.run_case(flagship, overrides, tmp_path, render=False, progress=None)
    assert result.status == "complete", result.message
    assert result.report["check"]["passed"]
    assert result.report["max_stretch"]["flesh"] < 2.0
    assert result.report["min_J"]["flesh"] > 0


def test_calibrate_command_writes_the_values_without_a_simulation(tmp_path, capsys):
    from skinsim.cli import main

    assert main(["calibrate", "flagship", "--set", "resolution=coarse", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "flesh/torso: stretch_threshold" in printed and "skin/all" in printed
    data = json.loads((tmp_path / CALIBRATION_JSON).read_text())
    assert [r["region"] for r in data["regions"]] == ["torso", "arm", "all"]
    assert (tmp_path / CALIBRATION_CHART).exists()
    assert not (tmp_path / "report.json").exists()  # nothing was simulated
    assert main(["calibrate", "flagship", "--set", "resolution=coarse", "--set", "stiffening=20"]) == 2
    assert "would be ignored" in capsys.readouterr().err
    assert main(["calibrate", "jiggle_limb", "--set", "resolution=coarse", "--out", str(tmp_path / "j")]) == 2
    assert "nothing to calibrate" in capsys.readouterr().err
