"""A runaway cost is said before the first frame: the substeps a frame will take are predicted from
the CFL step at the start state; beyond the frame loop's budget the run is refused (naming the
parameters that set the step, leaving no run directory), beyond a lower mark it warns in one line.
"""

import pytest

from skinsim import runguard, runner
from skinsim.cases.tutorial import jiggle_limb

FAST = {"resolution": "coarse"}


def test_a_runaway_stiffness_is_refused_before_the_first_frame_naming_it(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(runner.UsageError) as err:
        runner.run_case(jiggle_limb, {**FAST, "youngs_modulus": "1e15"}, out, frames=1, render=False, progress=None)
    message = str(err.value)
    assert "youngs_modulus=1e+15" in message and "200,000" in message and "implicit" in message
    assert not out.exists()


def test_the_prediction_bounds_the_substeps_the_first_frame_takes(tmp_path):
    """A lower bound (the CFL step at rest; the strain-rate limit and the stiff phase only shorten
    steps once the limb moves), and of the right size."""
    scene = jiggle_limb.build(jiggle_limb.Params(resolution="coarse"))
    predicted = runguard.predict_substeps(scene, "hybrid")
    result = runner.run_scene(scene, tmp_path / "run", frames=1, render=False, progress=None)
    taken = result.report["frames"][0]["flesh"]["substeps"]
    assert predicted["flesh"] <= taken <= 2 * predicted["flesh"]
    assert runguard.predict_substeps(scene, "implicit") == {}  # takes dt_max: nothing to predict


def test_a_slow_run_says_so_in_one_line_and_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(runguard, "WARN_SUBSTEPS", 1)
    result = runner.run_case(jiggle_limb, FAST, tmp_path / "run", frames=1, render=False, progress=None)
    assert result.ok
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "substeps a frame" in warnings[0] and "youngs_modulus=30000" in warnings[0]


def test_a_slow_frame_says_it_is_still_computing(tmp_path, monkeypatch, capsys):
    import time

    from skinsim import simulate

    monkeypatch.setattr(runguard, "HEARTBEAT_SECONDS", 0.05)
    substeps = simulate._substeps

    def slow(*args, **kwargs):  # a frame of the coarse limb takes ~10 ms: make it slow, whatever the machine
        time.sleep(0.3)
        return substeps(*args, **kwargs)

    monkeypatch.setattr(simulate, "_substeps", slow)
    result = runner.run_case(jiggle_limb, FAST, tmp_path / "run", frames=1, render=False, progress="lines")
    assert result.ok
    assert "frame 0: still computing" in capsys.readouterr().err
    result = runner.run_case(jiggle_limb, FAST, tmp_path / "quiet", frames=1, render=False, progress=None)
    assert "still computing" not in capsys.readouterr().err  # no progress asked, none said
