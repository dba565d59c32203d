"""The ``skinsim`` command: every command runs, usage errors exit 2 with one line naming the fault,
failures exit 1, help everywhere; the case registry imports nothing until a case runs.

Runs are the jiggling limb at its coarse resolution: a run of a few frames takes seconds.
"""

import contextlib
import io
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from skinsim import cli, runner
from skinsim.cases import CASES, CaseError, case_path, get_case, list_cases, resolve_case
from skinsim.rundir import read_report

FAST = ["--set", "resolution=coarse"]


def run_cli(*argv):
    """``skinsim argv`` in this process → (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main([str(a) for a in argv])
    return status, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """``skinsim run jiggle_limb ... --frames 3`` with snapshots (where GL works)."""
    out = tmp_path_factory.mktemp("cli") / "run"
    status, stdout, stderr = run_cli("run", "jiggle_limb", *FAST, "--frames", 3, "--out", out)
    return out, status, stdout, stderr


# --------------------------------------------------------------------------------------------
# help and listing


@pytest.mark.parametrize("command", [[], ["cases"], ["run"], ["demo"], ["validate"], ["render"]])
def test_every_command_has_help(command):
    status, stdout, _ = run_cli(*command, "--help")
    assert status == 0
    assert stdout.startswith("usage: skinsim" + (" " + command[0] if command else ""))


def test_python_dash_m_is_the_same_command():
    done = subprocess.run([sys.executable, "-m", "skinsim", "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "usage: skinsim" in done.stdout


def test_cases_lists_one_line_each():
    status, stdout, _ = run_cli("cases")
    assert status == 0
    lines = stdout.strip().splitlines()
    assert len(lines) == len(list_cases())
    by_name = {line.split()[0]: line.split()[1] for line in lines}
    assert by_name["jiggle_limb"] == "scene"
    assert by_name["membrane_uniaxial"] == "validation"
    assert "two-bone arm" in next(line for line in lines if line.startswith("jiggle_limb"))


def test_importing_the_registry_imports_no_case():
    code = (
        "import sys, skinsim.cases as c\n"
        "loaded = [m for m in sys.modules if m.startswith('skinsim.cases.')]\n"
        "assert not loaded, loaded\n"
        "c.list_cases()\n"
        "assert not any(m in sys.modules for m in c.CASES.values()), 'imported a case'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_unknown_case_lists_the_known_ones():
    with pytest.raises(CaseError, match="jiggle_limb"):
        get_case("no_such_case")
    with pytest.raises(CaseError, match="skinsim validate membrane_uniaxial"):
        get_case("membrane_uniaxial")
    assert get_case("jiggle_limb").__name__ == CASES["jiggle_limb"]


def test_a_case_is_a_registered_name_or_an_import_path():
    assert resolve_case("jiggle_limb") is get_case("jiggle_limb")
    assert resolve_case("skinsim.cases.tutorial.jiggle_limb") is get_case("jiggle_limb")
    with pytest.raises(CaseError, match=r"cannot import 'skinsim\.cases\.tutorial\.nope'"):
        resolve_case("skinsim.cases.tutorial.nope")
    with pytest.raises(CaseError, match="has no 'nothing'"):
        resolve_case("skinsim.cases.tutorial.jiggle_limb:nothing")
    with pytest.raises(CaseError, match=r"not a case \(needs Params and build"):
        resolve_case("skinsim.mesh")
    # what a sweep carries to its workers: the module path of a name, an import path as given
    assert case_path("jiggle_limb") == CASES["jiggle_limb"]
    assert case_path("pkg.module:attribute") == "pkg.module:attribute"
    with pytest.raises(CaseError, match="unknown case 'nope'"):
        case_path("nope")


# --------------------------------------------------------------------------------------------
# validate


def test_validate_runs_one_case(tmp_path):
    status, stdout, _ = run_cli("validate", "membrane_uniaxial", "--out", tmp_path)
    assert status == 0
    assert "1/1 passed" in stdout
    report = json.loads((tmp_path / "validation.json").read_text())
    assert "membrane_uniaxial" in json.dumps(report)


def test_validate_unknown_name_is_a_usage_error(tmp_path):
    status, _, stderr = run_cli("validate", "no_such_test", "--out", tmp_path)
    assert status == 2
    assert "no_such_test" in stderr


# --------------------------------------------------------------------------------------------
# usage errors


def one_line_error(stderr: str) -> str:
    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


def test_set_unknown_key_exits_2_listing_valid_keys(tmp_path):
    status, _, stderr = run_cli("run", "jiggle_limb", "--set", "youngs_modulu=1e4", "--out", tmp_path / "r")
    assert status == 2
    line = one_line_error(stderr)
    assert "'youngs_modulu'" in line and "valid keys" in line and "youngs_modulus" in line
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "item, expected",
    [
        ("frames=abc", "an integer"),
        ("youngs_modulus=soft", "a number"),
        ("resolution=huge", "one of 'coarse', 'default', 'fine'"),
        ("material=rubber", "one of 'biphasic'"),
    ],
)
def test_set_bad_value_exits_2_naming_key_value_and_type(tmp_path, item, expected):
    key, value = item.split("=")
    status, _, stderr = run_cli("run", "jiggle_limb", "--set", item, "--out", tmp_path / "r")
    assert status == 2
    line = one_line_error(stderr)
    assert f"'{key}'" in line and repr(value) in line and expected in line


def test_set_without_equals_and_unknown_case_exit_2(tmp_path):
    status, _, stderr = run_cli("run", "jiggle_limb", "--set", "resolution", "--out", tmp_path)
    assert status == 2 and "key=value" in one_line_error(stderr)
    status, _, stderr = run_cli("run", "no_such_case", "--out", tmp_path)
    assert status == 2 and "jiggle_limb" in one_line_error(stderr)


def test_sweep_of_an_unknown_case_exits_2_listing_the_known_ones(tmp_path):
    # the command line resolves the name (the sweep itself only takes import paths)
    status, _, stderr = run_cli("sweep", "no_such_case", "--grid", "repeat=0,1", "--out", tmp_path)
    assert status == 2 and "unknown case 'no_such_case'" in one_line_error(stderr)
    assert "jiggle_limb" in stderr and not list(tmp_path.iterdir())
    status, _, stderr = run_cli("sweep", "membrane_uniaxial", "--grid", "repeat=0", "--out", tmp_path)
    assert status == 2 and "skinsim validate membrane_uniaxial" in one_line_error(stderr)


def test_argparse_errors_exit_2(tmp_path):
    assert run_cli("run", "jiggle_limb", "--frames", "0")[0] == 2
    assert run_cli("run", "jiggle_limb", "--integrator", "rk4")[0] == 2
    assert run_cli("no_such_command")[0] == 2


def test_resume_without_a_run_exits_2(tmp_path):
    status, _, stderr = run_cli("run", "jiggle_limb", "--out", tmp_path, "--resume")
    assert status == 2 and "report.json" in one_line_error(stderr)


def test_debug_shows_the_traceback(tmp_path, monkeypatch):
    monkeypatch.setenv("SKINSIM_DEBUG", "1")
    with pytest.raises(runner.UsageError, match="youngs_modulu"):
        cli.main(["run", "jiggle_limb", "--set", "youngs_modulu=1", "--out", str(tmp_path)])


def test_a_failed_simulation_exits_1_with_one_line(tmp_path, monkeypatch):
    def failing(scene, **kwargs):
        raise runner.SimulationError("frame 0, substep 3: NaN or infinite positions")
        yield  # a generator, like simulate

    monkeypatch.setattr(runner, "simulate", failing)
    # the kernels already compiled, as on any but a machine's first run (that one first says it compiles)
    monkeypatch.setattr(runner, "_kernels_cached", lambda: True)
    status, _, stderr = run_cli("run", "jiggle_limb", *FAST, "--frames", 2, "--no-render", "--out", tmp_path)
    assert status == 1
    line = one_line_error(stderr)
    assert "failed" in line and "frame 0, substep 3" in line
    report = read_report(tmp_path)
    assert report["status"] == "failed" and report["stopped_at_frame"] == 0


# --------------------------------------------------------------------------------------------
# run, render, demo


def test_run_writes_a_run_directory_and_progress_lines(cli_run):
    out, status, stdout, stderr = cli_run
    assert status == 0, stderr
    assert "3 frames" in stdout
    vtu = sorted(p.name for p in out.glob("flesh.*.vtu"))
    assert vtu == [f"flesh.{k:04d}.vtu" for k in range(3)]
    for name in ("flesh.pvd", "report.json", "checkpoint.npz"):
        assert (out / name).is_file()
    # stderr is not a terminal here: plain progress lines
    lines = [line for line in stderr.splitlines() if line.startswith("frame ")]
    assert lines and all(
        re.fullmatch(r"frame \d+/3  t=\d+\.\d{3} s  substeps=\d+  \d+\.\d s", line) for line in lines
    ), stderr
    assert lines[-1].startswith("frame 3/3")
    report = read_report(out)
    assert report["status"] == "complete" and report["check"]["passed"]
    assert report["overrides"] == {"resolution": "coarse"}


def test_run_snapshots_when_rendering_works(cli_run):
    from skinsim.render import can_write_mp4, probe_rendering

    out = cli_run[0]
    report = read_report(out)
    ok, message = probe_rendering()
    assert report["rendering"]["ok"] == ok
    if not ok:
        assert "snapshots" not in [p.name for p in out.iterdir()] or not list((out / "snapshots").glob("*.png"))
        pytest.skip(message)
    pngs = sorted(p.name for p in (out / "snapshots").glob("frame.*.png"))
    assert pngs == ["frame.0000.png", "frame.0001.png", "frame.0002.png"]
    assert (out / "snapshots" / "animation.gif").is_file()
    flipbook = ["animation.gif", "contact_sheet.png"] + (["animation.mp4"] if can_write_mp4() else [])
    assert sorted(report["outputs"]["snapshots"]) == sorted([f"snapshots/{p}" for p in pngs + flipbook])


@pytest.mark.render
def test_render_command_draws_a_frame_and_a_gif(cli_run):
    from skinsim.render import probe_rendering

    ok, message = probe_rendering()
    if not ok:
        pytest.skip(message)
    import imageio.v3 as iio

    out = cli_run[0]
    png = out / "snapshots" / "frame.0001.png"
    png.unlink(missing_ok=True)
    status, stdout, stderr = run_cli("render", out, "--frame", 1, "--gif")
    assert status == 0, stderr
    assert png.is_file() and str(png) in stdout
    image = iio.imread(png)
    assert image.shape[:2] == (520, 1200)  # render_run's default size
    assert np.mean(np.any(image[..., :3] != 255, axis=-1)) > 0.02  # something is drawn
    assert len(iio.imread(out / "snapshots" / "animation.gif", index=None)) == 3


def test_render_of_a_missing_frame_or_directory_exits_2(cli_run, tmp_path):
    from skinsim.render import probe_rendering

    if not probe_rendering()[0]:
        pytest.skip(probe_rendering()[1])
    status, _, stderr = run_cli("render", cli_run[0], "--frame", 99)
    assert status == 2 and "no frame 99" in one_line_error(stderr)
    status, _, stderr = run_cli("render", tmp_path / "nothing")
    assert status == 2


def test_demo_without_the_flagship_says_so(monkeypatch, tmp_path):
    monkeypatch.delitem(CASES, cli.DEMO_CASE, raising=False)
    status, _, stderr = run_cli("demo", "--out", tmp_path)
    assert status == 1
    assert "flagship" in one_line_error(stderr) and "not registered" in stderr


@pytest.mark.slow
def test_demo_runs_the_flagship(tmp_path):
    if cli.DEMO_CASE not in CASES:
        pytest.skip("the flagship case is not registered yet")
    status, _, stderr = run_cli("demo", "--out", tmp_path)
    assert status == 0, stderr
    report = read_report(tmp_path)
    assert report["case"] == cli.DEMO_CASE and report["status"] == "complete"


def test_a_run_writes_report_html_and_the_report_command_remakes_it(cli_run, tmp_path):
    out = cli_run[0]
    page = out / "report.html"
    assert page.is_file() and "report.html" in read_report(out)["outputs"].values()
    page.unlink()
    status, stdout, _ = run_cli("report", out)
    assert status == 0 and stdout.strip().endswith("report.html")
    text = page.read_text()
    assert "<html" in text.lower() and "jiggle_limb" in text
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text)  # self-contained: nothing fetched
    status, _, stderr = run_cli("report", tmp_path / "nothing")
    assert status == 2 and "not a run directory" in one_line_error(stderr)
