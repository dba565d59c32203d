"""The analytic validation (docs/design.md 2.7) through the real forms and assembly.

Every registered case solves its boundary-value problem with Newton on a small jittered mesh and
reads the stress back (reactions over rest areas, quadrature-point P); the read-back must match the
closed form to 1e-8 at every load step. The checks must also be able to fail: a closed form with a
perturbed μ or threshold is rejected, and ``skinsim validate`` then exits with code 1. The runner's
files (``validation.json``, one chart per case) are written atomically.
"""

import json
import types
from dataclasses import replace

import numpy as np
import pytest
from matplotlib.image import imread

from skinsim.cases.validation import CASES, Case, shear, specimen, stretch
from skinsim.validate import main, run_validation
from skinsim.validation import Result, evaluate

NAMES = list(CASES)


@pytest.fixture(scope="module")
def validation_run(tmp_path_factory):
    """All cases, once (the slow part), with their files in a temporary directory."""
    out = tmp_path_factory.mktemp("validation")
    results = run_validation(out=out, echo=None)
    return out, {r.name: r for r in results}


@pytest.mark.parametrize("name", NAMES)
def test_fem_matches_closed_form_to_1e_8(validation_run, name):
    result = validation_run[1][name]
    assert result.max_error <= 1e-8, {k: float(v.max()) for k, v in result.errors.items()}
    assert result.passed
    # every readout was compared at every load: reactions, quadrature-point F and P
    assert set(result.errors) == set(result.fem)
    assert {"F", "P"} <= set(result.errors)
    assert any(k.startswith("P") and k != "P" for k in result.errors)
    assert all(np.shape(e) == result.loads.shape for e in result.errors.values())


@pytest.mark.parametrize("name", NAMES)
def test_sweep_crosses_thresholds_in_stretch_and_compression(validation_run, name):
    result = validation_run[1][name]
    params = result.params
    reference = 0.0 if CASES[name].module is shear else 1.0
    assert result.loads.min() < reference < result.loads.max()
    assert len(result.loads) >= 20
    if not params.is_biphasic:
        return
    marks = {}
    for label, x in result.markers:
        marks.setdefault(label, []).append(x)
    for label in ("εc", "εc + w"):
        assert min(marks[label]) < reference < max(marks[label]), label
    if params.kappa_b > 0 and CASES[name].module is not shear:  # simple shear keeps J = 1
        assert min(marks["jc"]) < reference < max(marks["jc"])
    # the load steps sample every phase, not only the ends
    for xs in marks.values():
        for x in xs:
            assert result.loads.min() < x < result.loads.max()


@pytest.mark.parametrize("name", NAMES)
def test_newton_starts_away_from_the_answer(validation_run, name):
    # the predictor is perturbed, so every load step needs real Newton iterations
    assert np.all(validation_run[1][name].iterations >= 2)


@pytest.mark.parametrize("name", NAMES)
def test_wrong_closed_form_fails(validation_run, name):
    result = validation_run[1][name]
    module = CASES[name].module
    wrong_mu = module.check(replace(result, params=replace(result.params,
                                                           mu=result.params.mu * (1 + 1e-6))))
    assert not wrong_mu.passed
    assert 1e-7 < wrong_mu.max_error < 1e-4
    if result.params.is_biphasic:
        eps = result.params.stretch_threshold
        wrong_eps = module.check(replace(result, params=replace(result.params,
                                                                stretch_threshold=eps + 1e-4)))
        assert not wrong_eps.passed


def test_nan_readout_fails():
    result = Result(name="nan", title="", params=None, load_label="s", loads=np.array([1.0, 2.0]),
                    fem={"P11": np.array([0.0, np.nan])}, stress_scale=1.0)
    checked = evaluate(result, {"P11": np.array([0.0, 1.0])})
    assert not checked.passed and checked.max_error == np.inf
    assert not evaluate(replace(result, fem={"P11": np.zeros(2)}), {}).passed  # no closed form


def test_report_and_charts_are_written(validation_run):
    out, results = validation_run
    report = json.loads((out / "validation.json").read_text(encoding="utf-8"))
    assert report["passed"] is True
    assert [r["name"] for r in report["results"]] == NAMES
    for record in report["results"]:
        assert record["max_relative_error"] <= 1e-8
        assert len(record["load"]["values"]) == len(record["newton_iterations"])
        assert record["readouts"]["P11"]["fem"] and record["readouts"]["P11"]["exact"]
        image = imread(out / record["chart"])
        assert image.shape[:2] == (400, 600)
        assert image[..., :3].std() > 0.05  # not blank
    assert not list(out.glob(".*.tmp")) and not list(out.glob("*.tmp"))


def test_lateral_stretch_is_solved_to_round_off():
    params = stretch.Params(material="BiphasicStableNeoHookean", lam=1500.0)
    s = np.linspace(0.6, 1.5, 31)
    t = specimen.lateral_stretch(lambda s, t: specimen.principal_stresses(params, s, t, t)[1], s)
    residual = specimen.principal_stresses(params, s, t, t)[1]
    assert np.abs(residual).max() <= 1e-12 * params.mu * params.stiffening


def test_stable_neo_hookean_without_lambda_is_not_laterally_rigid():
    # λ = 0 still has λ' = μ, α = 2: the lateral stretch is √(2s − 1)/s, not 1
    params = stretch.Params(material="StableNeoHookean", lam=0.0)
    s = np.linspace(0.6, 1.5, 31)
    t = specimen.lateral_stretch(lambda s, t: specimen.principal_stresses(params, s, t, t)[1], s)
    assert np.allclose(t, np.sqrt(2 * s - 1) / s, rtol=1e-14)
    assert np.abs(t - 1).max() > 0.2


def test_main_exit_codes(validation_run, tmp_path, monkeypatch, capsys):
    good = validation_run[1]["uniaxial_biphasic"]
    bad = stretch.check(replace(good, params=replace(good.params, mu=1.01 * good.params.mu)))

    def run(params, name, title):
        return replace(good if name == "good" else bad, name=name)

    fake = types.SimpleNamespace(run=run, exact=stretch.exact)
    registry = {"good": Case(fake, good.params, "passes"), "bad": Case(fake, bad.params, "fails")}
    monkeypatch.setattr("skinsim.validate._registry", lambda: registry)
    assert main(["good", "--out", str(tmp_path / "good")]) == 0
    assert main(["good", "bad", "--out", str(tmp_path / "bad")]) == 1
    table = capsys.readouterr().out
    assert "bad" in table and "NO" in table and "1/2 passed" in table
    assert (tmp_path / "bad" / "bad.png").is_file()
    with pytest.raises(SystemExit) as exit_info:
        main(["no_such_test"])
    assert exit_info.value.code == 2
