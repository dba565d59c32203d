"""Biphasic thresholds calibrated from the shot (skinsim.calibrate): known strains give the threshold
at quantile + margin, rigid motion measures no strain, the stiffening meets its step fraction
through the material's own wave modulus, and the calibration is deterministic."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from skinsim import materials as mat
from skinsim.calibrate import (
    CalibrationSettings,
    calibrate_layer,
    merge,
    shot_times,
    stiffening_for_step,
    target_strains,
    write_calibration,
)
from skinsim.mesh import box_tets, triangle_strip

STRETCH = 0.2  # the bar is stretched uniformly to 1.2, then released


def bar_positions(X, t):
    """The bar stretched along x by ``1 + 0.2 (1 − |2t − 1|)``: 1.2 at t = 0.5 s, released at 1 s."""
    factor = 1.0 + STRETCH * (1.0 - abs(2.0 * t - 1.0))
    return X * np.array([factor, 1.0, 1.0])[:, None]


def flesh_material(eps, jc, w, s):
    return mat.Biphasic(
        youngs_modulus=6.0e4,
        poisson_ratio=0.4,
        density=1000.0,
        stretch_threshold=eps,
        volume_threshold=jc,
        transition_width=w,
        stiffening=s,
    )


@pytest.fixture(scope="module")
def bar():
    mesh = box_tets(size=(0.4, 0.1, 0.1), divisions=(4, 1, 1))
    X = np.asarray(mesh.p, float)
    times = shot_times(frames=4, fps=4.0, samples_per_frame=2)  # 0, 1/8, ..., 1 s (0.5 s included)
    return X, np.asarray(mesh.t), times


DEFAULT = CalibrationSettings()


def calibrate_bar(bar, settings=DEFAULT):
    X, tets, times = bar
    stretch, volume = target_strains(X, tets, (bar_positions(X, t) for t in times))
    return stretch, volume, calibrate_layer("flesh", stretch, volume, flesh_material, None, settings)


def test_shot_times_cover_the_shot_at_the_given_rate():
    times = shot_times(frames=3, fps=24.0, samples_per_frame=4)
    assert times.size == 13 and times[0] == 0.0
    assert times[-1] == pytest.approx(3 / 24.0, rel=1e-15)
    assert np.allclose(np.diff(times), 1.0 / 96.0)


def test_uniform_stretch_is_measured_as_its_strain(bar):
    stretch, volume, _ = calibrate_bar(bar)
    assert np.allclose(stretch, STRETCH, atol=1e-12)
    assert np.allclose(volume, STRETCH, atol=1e-12)  # J = 1.2: only one direction stretches


@pytest.mark.parametrize("quantile, margin", [(0.95, 0.05), (0.5, 0.0), (1.0, 0.1)])
def test_stretched_bar_puts_the_threshold_at_quantile_plus_margin(bar, quantile, margin):
    settings = CalibrationSettings(quantile=quantile, margin=margin)
    stretch, volume, (region,) = calibrate_bar(bar, settings)
    assert region.stretch_quantile == np.quantile(stretch, quantile)
    assert region.stretch_threshold == region.stretch_quantile + margin
    assert region.volume_threshold == np.quantile(volume, quantile) + margin
    assert region.stretch_threshold == pytest.approx(STRETCH + margin, abs=1e-12)
    assert region.volume_threshold == pytest.approx(STRETCH + margin, abs=1e-12)
    assert region.transition_width == pytest.approx(
        settings.width_ratio * min(region.stretch_threshold, region.volume_threshold), rel=1e-15
    )
    assert region.elements == bar[1].shape[1]


def test_quantile_picks_from_the_elements_peaks():
    peaks = np.linspace(0.0, 0.4, 101)  # 0, 0.004, ..., 0.4: the 90% quantile is 0.36
    (region,) = calibrate_layer(
        "flesh", peaks, peaks, flesh_material, None, CalibrationSettings(quantile=0.9, margin=0.02)
    )
    assert region.stretch_threshold == pytest.approx(0.38, abs=1e-12)
    assert region.peak_stretch == 0.4


def test_regions_are_calibrated_on_their_own_elements():
    peaks = np.r_[np.full(10, 0.1), np.full(10, 0.3)]
    regions = {"soft": np.arange(20) < 10, "firm": np.arange(10, 20)}
    soft, firm = calibrate_layer("flesh", peaks, peaks, flesh_material, regions, CalibrationSettings(margin=0.05))
    assert (soft.region, firm.region) == ("soft", "firm")
    assert soft.stretch_threshold == pytest.approx(0.15, abs=1e-15)
    assert firm.stretch_threshold == pytest.approx(0.35, abs=1e-15)
    with pytest.raises(ValueError, match="region 'none' has no elements"):
        calibrate_layer("flesh", peaks, peaks, flesh_material, {"none": np.zeros(20, bool)})


def test_rigid_motion_imposes_no_strain(bar):
    X, tets, _ = bar
    angle = 0.7
    R = np.array([[math.cos(angle), -math.sin(angle), 0.0], [math.sin(angle), math.cos(angle), 0.0], [0, 0, 1.0]])
    moved = [R @ X + np.array([[0.3], [-1.0], [2.0]]), X]
    stretch, volume = target_strains(X, tets, moved)
    assert stretch.max() < 1e-12 and volume.max() < 1e-12


def test_triangles_measure_the_membrane_strain():
    strip = triangle_strip()
    X = strip.points
    stretched = X * np.array([1.1, 1.3, 1.0])[:, None]  # in plane (z = 0): σ = 1.3, 1.1
    stretch, area = target_strains(X, strip.triangles, [stretched])
    assert np.allclose(stretch, 0.3, atol=1e-12)
    assert np.allclose(area, 1.1 * 1.3 - 1.0, atol=1e-12)


def test_inverted_target_counts_as_a_large_strain(bar):
    X, tets, _ = bar
    mirrored = X * np.array([-1.0, 1.0, 1.0])[:, None]
    stretch, volume = target_strains(X, tets, [mirrored])
    assert np.allclose(stretch, 2.0, atol=1e-12)  # σ = −1 past the invertible SVD
    assert np.allclose(volume, 2.0, atol=1e-12)


def _step_ratio(material):
    """The explicit step in the stiff phase over the soft one at the smallest uniaxial stretch past
    both bands, from the wave modulus (dt ∝ 1/√M)."""
    identity = np.eye(3)[:, :, None]
    F = np.eye(3)[:, :, None].copy()
    F[0, 0, 0] = 1.0 + max(material.stretch_threshold, material.volume_threshold) + material.transition_width + 1e-9
    return math.sqrt(material.wave_modulus(identity)[0] / material.wave_modulus(F)[0])


@pytest.mark.parametrize("fraction", [0.2, 0.25, 0.4])
def test_stiffening_keeps_the_stiff_step_at_the_stated_fraction(fraction):
    def make(s):
        return flesh_material(0.2, 0.15, 0.05, s)

    s, ratio = stiffening_for_step(make, fraction)
    assert ratio == pytest.approx(fraction, rel=1e-9)
    assert _step_ratio(make(s)) == pytest.approx(fraction, rel=1e-9)
    assert _step_ratio(make(1.01 * s)) < fraction  # any stiffer costs more than stated
    assert _step_ratio(make(0.99 * s)) > fraction
    assert stiffening_for_step(make, fraction)[0] == s


def test_hand_tuned_flesh_is_near_a_fifth_of_the_soft_step():
    """The default rig (εc = jc = 0.15, w = 0.05, stiffening 10) keeps 22% of the soft step: the
    calibration's stated fraction (0.25 by default) is of the same cost."""
    assert _step_ratio(flesh_material(0.15, 0.15, 0.05, 10.0)) == pytest.approx(0.221, abs=1e-3)


def test_stiffening_of_a_membrane_meets_its_fraction():
    def make(s):
        return mat.MembraneBiphasic(
            youngs_modulus=4.0e4,
            poisson_ratio=0.3,
            thickness=2.0e-3,
            density=1000.0,
            stretch_threshold=0.3,
            volume_threshold=0.2,
            transition_width=0.07,
            stiffening=s,
        )

    s, ratio = stiffening_for_step(make, 0.3)
    assert s > 0 and ratio == pytest.approx(0.3, rel=1e-9)


def test_calibration_is_deterministic(bar, tmp_path):
    first = merge([calibrate_bar(bar)[2]], bar[2])
    second = merge([calibrate_bar(bar)[2]], bar[2])
    assert first.to_dict() == second.to_dict()
    a = json.loads(write_calibration(first, tmp_path / "a")["json"].read_text())
    b = json.loads(write_calibration(second, tmp_path / "b")["json"].read_text())
    assert a == b


def test_written_calibration_holds_the_values_and_a_chart(bar, tmp_path):
    calibration = merge([calibrate_bar(bar)[2]], bar[2])
    files = write_calibration(calibration, tmp_path)
    data = json.loads(files["json"].read_text())
    (region,) = data["regions"]
    assert region["stretch_threshold"] == calibration.region("flesh").stretch_threshold
    assert sum(region["stretch_histogram"]["counts"]) == bar[1].shape[1]
    # every element's peak (0.2) falls in a bin below the threshold (0.25)
    edges = np.asarray(region["stretch_histogram"]["edges"])
    filled = np.flatnonzero(region["stretch_histogram"]["counts"])
    assert edges[filled.max() + 1] <= region["stretch_threshold"]
    from PIL import Image

    with Image.open(files["chart"]) as image:
        pixels = np.asarray(image.convert("L"))
    assert pixels.shape[0] > 200 and pixels.shape[1] > 400
    assert pixels.std() > 10  # not blank
    with pytest.raises(KeyError, match="skin"):
        calibration.region("skin")


@pytest.mark.parametrize(
    "field, value",
    [("quantile", 1.5), ("margin", -0.1), ("step_fraction", 1.0), ("width_ratio", 0.0), ("samples_per_frame", 0)],
)
def test_bad_settings_are_rejected_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        CalibrationSettings(**{field: value})
