"""One rule for one parameter: ``speed`` (the motion's time scale) is refused the same way by every
case that has it, before any build, naming the key (exit 2, no run directory); a bad per-element
value (τ) is named by its parameter and value, not by a list of hundreds of ids.
"""

import dataclasses

import numpy as np
import pytest

from skinsim import cli
from skinsim.cases import list_cases, resolve_case
from skinsim.model import ModelError
from skinsim.params import PARAMETER_RULES, UsageError, apply_overrides, check_speed

BAD_SPEEDS = ["-1", "0", "nan", "inf", "-inf"]


def cases_with_speed() -> list[str]:
    names = []
    for name, _, kind in list_cases():
        if kind == "scene" and "speed" in {f.name for f in dataclasses.fields(resolve_case(name).Params)}:
            names.append(name)
    return names


def test_the_cases_with_a_speed_are_found():
    # the cases whose Params have `speed` today; a new one joins the tests below by itself
    assert {"jiggle_limb", "skin_slide", "flagship"} <= set(cases_with_speed())


@pytest.mark.parametrize("case", cases_with_speed())
@pytest.mark.parametrize("bad", BAD_SPEEDS)
def test_a_bad_speed_is_refused_by_every_case_before_any_build(case, bad, tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["run", case, "--set", f"speed={bad}", "--out", str(out), "--no-render"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert f"--set speed={bad}: must be a finite number > 0" in err[0]
    assert not out.exists()


@pytest.mark.parametrize("case", cases_with_speed())
def test_the_python_api_build_applies_the_same_rule(case):
    module = resolve_case(case)
    with pytest.raises(UsageError, match=r"^speed: must be a finite number > 0 .*got -1\.0"):
        module.build(dataclasses.replace(module.Params(), speed=-1.0))


@pytest.mark.parametrize("case", cases_with_speed())
def test_a_good_speed_passes_the_rule(case):
    assert apply_overrides(resolve_case(case).Params, {"speed": "2.5"}, case).speed == 2.5


def test_the_speed_rule_is_the_shared_one():
    assert PARAMETER_RULES["speed"] is check_speed
    assert check_speed("2") == 2.0
    for bad in (-1.0, 0.0, float("nan"), float("inf"), "fast", None):
        with pytest.raises(UsageError, match="speed: must be a finite number > 0"):
            check_speed(bad)


def test_a_bad_scalar_tau_is_named_with_its_value():
    case = resolve_case("jiggle_limb")
    with pytest.raises(ModelError, match=r"^tau: must be >= 0, got -1$"):
        case.build(dataclasses.replace(case.Params(), tau=-1.0, resolution="coarse"))


def test_a_bad_tau_array_is_named_with_a_few_ids_values_and_the_count():
    from skinsim.model.base import per_item

    with pytest.raises(ModelError, match=r"^tau: must be >= 0, got -1 at 688 of 688 items$"):
        per_item(np.full(688, -1.0), 688, "tau", allow_inf=True)
    values = np.ones(688)
    values[[5, 7, 9, 11]] = [-1.0, -2.0, np.nan, -3.0]
    with pytest.raises(ModelError) as err:
        per_item(values, 688, "tau", allow_inf=True)
    message = str(err.value)
    assert message == "tau: must be >= 0; 4 of 688 items are not ([5] = -1, [7] = -2, [9] = nan, ...)"
    assert len(message) < 120  # never a list of hundreds of ids


def test_tau_on_the_command_line_is_one_line_with_the_value(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["run", "jiggle_limb", "--set", "tau=-1", "--set", "resolution=coarse", "--out", str(out), "--no-render"]
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["skinsim: error: case jiggle_limb: tau: must be >= 0, got -1"]
