"""The runner: a run directory holds every promised file and field; a killed run leaves only whole
files and a report that says where it stopped; a resumed run's frames equal an uninterrupted run's
(bit for bit); the USD cache holds the same points as the VTU series; parameter overrides are typed.

Scenes: the jiggling limb (flesh only) at its coarse resolution, and a two-layer scene made here
from it at 240 fps (the limb with a skin membrane on its boundary), so the skin paths run too.
"""

import dataclasses
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Literal

import numpy as np
import pytest
from helpers import limb_with_skin

from skinsim import cli, runguard, runner
from skinsim.cases.tutorial import jiggle_limb
from skinsim.io import read_frame, read_series
from skinsim.rundir import read_report
from skinsim.state import load_checkpoint

FAST = {"resolution": "coarse"}
FPS = 24.0
FRAMES = 3
TEMP = re.compile(r"^\..*\.tmp[0-9a-f]{8}.*$|^\.ckpt\..*\.npz$")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of the limb: FRAMES frames, VTU, no pictures."""
    out = tmp_path_factory.mktemp("reference") / "run"
    result = runner.run_case(jiggle_limb, FAST, out, frames=FRAMES, render=False, progress=None)
    assert result.status == "complete", result.message
    return out


def two_layer_scene(frames=3):
    """The limb's flesh with a skin membrane on its boundary surface (flesh then skin)."""
    return limb_with_skin(fps=240.0, youngs_modulus=1e5, frames=frames, meta={"view": "iso"})


@pytest.fixture(scope="module")
def two_layer(tmp_path_factory):
    out = tmp_path_factory.mktemp("two_layer") / "run"
    result = runner.run_scene(two_layer_scene(), out, render=False, progress=None)
    assert result.status == "complete", result.message
    return out


def assert_same_frames(a: Path, b: Path, layer: str, frames: int) -> None:
    """Positions and every field of frames 0..frames-1 equal bit for bit (everything a restart needs
    is in the saved State; the models' assemblers carry no warm start)."""
    for k in range(frames):
        xa, pa, ca = read_frame(a / f"{layer}.{k:04d}.vtu")
        xb, pb, cb = read_frame(b / f"{layer}.{k:04d}.vtu")
        assert sorted(pa) == sorted(pb) and sorted(ca) == sorted(cb)
        for name, u, w in [("positions", xa, xb), *((n, pa[n], pb[n]) for n in pa), *((n, ca[n], cb[n]) for n in ca)]:
            np.testing.assert_array_equal(w, u, err_msg=f"{layer} frame {k} {name}")


def temp_files(directory: Path) -> list[str]:
    return [p.name for p in directory.rglob("*") if p.is_file() and TEMP.match(p.name)]


# --------------------------------------------------------------------------------------------
# the run directory


def test_run_directory_holds_frames_report_and_checkpoint(reference):
    names = sorted(p.name for p in reference.iterdir())
    assert names == [
        "checkpoint.1.npz",  # the generation before, to fall back to
        "checkpoint.npz",
        *[f"flesh.{k:04d}.vtu" for k in range(FRAMES)],
        "flesh.pvd",
        "frames.jsonl",  # the per-frame records, one line a frame
        "report.html",
        "report.json",
    ]
    series = read_series(reference / "flesh.pvd")
    assert [p.name for _, p in series] == [f"flesh.{k:04d}.vtu" for k in range(FRAMES)]
    fps = FPS
    np.testing.assert_allclose([t for t, _ in series], (np.arange(FRAMES) + 1) / fps, rtol=1e-12)

    report = read_report(reference)
    assert set(runner.report_schema()) <= set(report)
    assert report["case"] == "jiggle_limb" and report["status"] == "complete"
    assert report["message"] is None and report["stopped_at_frame"] is None
    assert report["frames_completed"] == FRAMES and report["last_frame"] == FRAMES - 1
    assert report["parameters"]["resolution"] == "coarse" and report["parameters"]["fps"] == fps
    assert set(report["parameters"]) == {f.name for f in dataclasses.fields(jiggle_limb.Params)}
    assert report["integrator"] == "hybrid" and report["format"] == "vtu"
    assert report["layers"] == ["flesh"]
    assert len(report["frames"]) == len(report["energies"]) == FRAMES
    assert report["substeps"]["flesh"] == sum(f["flesh"]["substeps"] for f in report["frames"])
    assert 0 < report["dt"]["flesh"]["min"] <= report["dt"]["flesh"]["max"] <= 1 / fps
    assert report["max_stretch"]["flesh"] > 1 and report["min_J"]["flesh"] > 0
    assert report["inverted_elements"]["flesh"] == 0 and report["nan"] is False
    assert report["tracking_error"]["flesh"]["attachment_max"] <= 1e-12
    assert report["active_elements"]["flesh"] > 0
    assert {"kinetic", "elastic", "ballistic"} <= set(report["energies"][-1]["flesh"])
    for stage in ("build", "simulate", "write", "checkpoint", "report", "total"):
        assert report["seconds"][stage] >= 0
    assert report["check"]["passed"] is True
    assert report["checkpoint"] == {"file": "checkpoint.npz", "frame": FRAMES - 1}

    states = load_checkpoint(reference / "checkpoint.npz")
    assert list(states) == ["flesh"]
    x_last, _, _ = read_frame(reference / f"flesh.{FRAMES - 1:04d}.vtu")
    np.testing.assert_array_equal(states["flesh"].x, x_last)
    assert states["flesh"].t == pytest.approx(FRAMES / fps, rel=1e-12)


def test_frame_fields_have_their_shapes_and_meaning(reference):
    scene = jiggle_limb.build(runner.apply_overrides(jiggle_limb.Params, FAST))
    N, E = scene.flesh.n_points, scene.flesh.n_elements
    x, point, cell = read_frame(reference / f"flesh.{FRAMES - 1:04d}.vtu")
    assert point["velocity"].shape == point["displacement"].shape == (3, N)
    assert cell["principal_stretches"].shape == (3, E)
    for name in ("J", "stretch_excess", "active"):
        assert cell[name].shape == (E,)
    t = FRAMES / FPS
    x_anim = scene.flesh.animation.positions(t)
    np.testing.assert_allclose(point["displacement"], x - x_anim, atol=1e-15)
    assert np.abs(point["displacement"][:, scene.flesh.kinematic_nodes]).max() <= 1e-12
    S = cell["principal_stretches"]
    np.testing.assert_allclose(cell["J"], np.prod(S, axis=0), rtol=1e-12)
    eps = scene.flesh.materials[0].stretch_threshold
    np.testing.assert_allclose(cell["stretch_excess"], np.maximum(np.abs(S - 1) - eps, 0).max(axis=0), atol=1e-15)
    assert np.abs(S - 1).max() > 1e-3  # the limb moves


def test_skin_layer_has_its_own_series_and_fields(two_layer):
    names = {p.name for p in two_layer.iterdir()}
    assert {"flesh.pvd", "skin.pvd", "skin.0000.vtu", "skin.0002.vtu", "flesh.0002.vtu"} <= names
    x, point, cell = read_frame(two_layer / "skin.0002.vtu")
    n, T = x.shape[1], cell["J"].shape[0]
    assert point["tracking_offset"].shape == (3, n)
    assert point["normal_offset"].shape == point["sliding_distance"].shape == (n,)
    assert cell["principal_stretches"].shape == (2, T)
    assert (point["sliding_distance"] >= 0).all()
    report = read_report(two_layer)
    assert report["layers"] == ["flesh", "skin"]
    errors = report["tracking_error"]["skin"]
    assert errors["normal_offset_max"] == pytest.approx(max(f["skin"]["normal_offset_max"] for f in report["frames"]))
    assert errors["normal_offset_max"] >= np.abs(point["normal_offset"]).max() - 1e-15
    assert set(load_checkpoint(two_layer / "checkpoint.npz")) == {"flesh", "skin"}


@pytest.mark.render
def test_two_layer_snapshots_are_drawn_clipped(two_layer):
    from skinsim.render import probe_rendering

    ok, message = probe_rendering()
    if not ok:
        pytest.skip(message)
    import imageio.v3 as iio

    paths = runner.render_run(two_layer, frames=[2], size=(320, 240))
    image = iio.imread(paths[0])
    assert image.shape[:2] == (240, 320)
    assert np.mean(np.any(image[..., :3] != 255, axis=-1)) > 0.02


# --------------------------------------------------------------------------------------------
# interruption and resume


def test_sigkill_leaves_whole_files_and_resume_equals_an_uninterrupted_run(reference, tmp_path):
    out = tmp_path / "killed"
    argv = [
        sys.executable,
        "-m",
        "skinsim",
        "run",
        "jiggle_limb",
        "--frames",
        str(FRAMES),
        "--out",
        str(out),
        "--no-render",
    ]
    for key, value in FAST.items():
        argv += ["--set", f"{key}={value}"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    while not (out / "flesh.0000.vtu").exists():
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "no frame within 300 s"
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    proc.stderr.close()
    if proc.returncode == 0:  # a machine so fast (or this test so slow) that it missed
        pytest.skip("the run finished before the kill landed")
    assert proc.returncode == -signal.SIGKILL

    # only whole files: everything but a temporary of the write in flight reads back
    report = read_report(out)
    assert report["status"] == "interrupted"
    # the kill can land before the first frame's report: then it says so, and frame 0 is redone
    last = report["last_frame"]
    done = 0 if last is None else last + 1
    assert done < FRAMES
    assert report["frames_completed"] == done and report["stopped_at_frame"] == done
    assert (f"after frame {last}" if last is not None else "before frame 0") in report["message"]
    for path in out.iterdir():
        if TEMP.match(path.name):
            continue
        # (the killed run's lock stays: the kernel freed it, the file says who held it)
        whole = r"flesh\.\d{4}\.vtu|flesh\.pvd|report\.json|frames\.jsonl|checkpoint(\.1)?\.npz|\.skinsim\.lock"
        assert re.fullmatch(whole, path.name), path.name
        if path.suffix == ".vtu":
            read_frame(path)
    if (out / "flesh.pvd").exists():  # (the kill may land before the first index is written)
        for _, path in read_series(out / "flesh.pvd"):
            assert path.exists()
    # the checkpoint is written after the report that counts its frame: a kill between the two
    # leaves it one frame behind the report, never ahead, and the resume starts from it
    held = 0
    if (out / "checkpoint.npz").exists():
        checkpoint = load_checkpoint(out / "checkpoint.npz")["flesh"]
        held = round(checkpoint.t * FPS)
    assert done - 1 <= held <= done

    status = cli.main(["run", "jiggle_limb", "--out", str(out), "--resume", "--no-render"])
    assert status == 0
    assert temp_files(out) == []
    assert_same_frames(reference, out, "flesh", FRAMES)
    assert [p.name for _, p in read_series(out / "flesh.pvd")] == [f"flesh.{k:04d}.vtu" for k in range(FRAMES)]
    resumed = read_report(out)
    assert resumed["status"] == "complete" and resumed["frames_completed"] == FRAMES
    assert [f["frame"] for f in resumed["frames"]] == list(range(FRAMES))
    assert len(resumed["resumed"]) == 1 and resumed["resumed"][0]["from_frame"] == held
    assert resumed["check"]["passed"] is True
    original = read_report(reference)
    for a, b in zip(original["frames"], resumed["frames"], strict=True):
        assert a["flesh"]["substeps"] == b["flesh"]["substeps"]
        assert a["flesh"]["ballistic_energy"] == pytest.approx(b["flesh"]["ballistic_energy"], rel=1e-12)


class _Stop:
    """A progress callback that interrupts the run after frame ``after`` (as Ctrl-C would)."""

    def __init__(self, after: int):
        self.after = after

    def __call__(self, frame, total, wall):
        if frame.index == self.after:
            raise KeyboardInterrupt


def test_interrupted_two_layer_run_resumes_to_the_same_frames(two_layer, tmp_path):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        runner.run_scene(two_layer_scene(), out, render=False, progress=_Stop(0))
    report = read_report(out)
    assert report["status"] == "interrupted" and report["last_frame"] == 0
    assert report["stopped_at_frame"] == 1 and "interrupted" in report["message"]
    result = runner.run_scene(two_layer_scene(), out, render=False, resume=True, progress=None)
    assert result.status == "complete"
    for layer in ("flesh", "skin"):
        assert_same_frames(two_layer, out, layer, 3)
    a = load_checkpoint(two_layer / "checkpoint.npz")["skin"]
    b = load_checkpoint(out / "checkpoint.npz")["skin"]
    np.testing.assert_array_equal(a.binding.triangle, b.binding.triangle)
    np.testing.assert_allclose(a.binding.bary, b.binding.bary, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.rest, b.rest, rtol=0, atol=1e-12 * np.abs(a.rest).max())


def test_resume_refuses_other_parameters(reference, tmp_path):
    with pytest.raises(runner.UsageError, match="youngs_modulus"):
        runner.run_case(jiggle_limb, {"youngs_modulus": "1e4"}, reference, resume=True, render=False, progress=None)
    with pytest.raises(runner.UsageError, match="format"):
        runner.run_case(jiggle_limb, {}, reference, resume=True, fmt="usd", render=False, progress=None)


def test_resume_of_a_complete_run_extends_it(reference, tmp_path):
    import shutil

    out = tmp_path / "extended"
    shutil.copytree(reference, out)
    result = runner.run_case(jiggle_limb, {}, out, frames=FRAMES + 1, resume=True, render=False, progress=None)
    assert result.status == "complete"
    assert result.report["frames_completed"] == FRAMES + 1
    assert (out / f"flesh.{FRAMES:04d}.vtu").exists()
    assert len(result.frames) == FRAMES + 1  # the check saw the whole run


def test_a_failing_check_fails_the_run(tmp_path):
    scene = jiggle_limb.build(runner.apply_overrides(jiggle_limb.Params, FAST))

    def check(scene, frames):
        assert len(frames) == 2 and frames[-1].flesh.rest is not None
        raise AssertionError("the limb fell off")

    result = runner.run_scene(scene, tmp_path, frames=2, render=False, progress=None, check=check)
    assert result.status == "failed" and "the limb fell off" in result.message
    report = read_report(tmp_path)
    assert report["status"] == "failed"
    assert report["check"]["passed"] is False
    assert report["check"]["message"].startswith("the limb fell off")


# --------------------------------------------------------------------------------------------
# USD


def test_usd_stage_points_equal_the_vtu_run(reference, tmp_path):
    pytest.importorskip("pxr")
    from skinsim.io import read_usd_points, read_usd_primvars

    out = tmp_path / "usd"
    result = runner.run_case(jiggle_limb, FAST, out, frames=FRAMES, fmt="usd", render=False, progress=None)
    assert result.status == "complete"
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "checkpoint.1.npz", "checkpoint.npz", "frames", "frames.jsonl", "frames.usdc", "report.html", "report.json"
    ]  # fmt: skip
    points = read_usd_points(out / "frames.usdc", "/skinsim/flesh")
    primvars = read_usd_primvars(out / "frames.usdc", "/skinsim/flesh")
    assert sorted(points) == [float(k) for k in range(FRAMES)]  # time code = frame index
    for k in range(FRAMES):
        x, point, cell = read_frame(reference / f"flesh.{k:04d}.vtu")
        np.testing.assert_array_equal(points[float(k)], x.astype(np.float32))
        np.testing.assert_array_equal(primvars["velocity"][float(k)], point["velocity"].astype(np.float32))
        np.testing.assert_array_equal(primvars["stretch_excess"][float(k)], cell["stretch_excess"].astype(np.float32))
    report = read_report(out)
    assert report["format"] == "usd" and report["outputs"]["usd"] == "frames.usdc"


def test_interrupted_usd_run_resumes_to_the_same_stage(two_layer, tmp_path):
    pytest.importorskip("pxr")
    from skinsim.io import read_usd_points

    out = tmp_path / "usd"
    with pytest.raises(KeyboardInterrupt):
        runner.run_scene(two_layer_scene(), out, fmt="usd", render=False, progress=_Stop(1))
    assert sorted(read_usd_points(out / "frames.usdc", "/skinsim/skin")) == [0.0, 1.0]
    runner.run_scene(two_layer_scene(), out, fmt="usd", render=False, resume=True, progress=None)
    for layer in ("flesh", "skin"):
        points = read_usd_points(out / "frames.usdc", f"/skinsim/{layer}")
        assert sorted(points) == [0.0, 1.0, 2.0]
        for k in range(3):
            x, _, _ = read_frame(two_layer / f"{layer}.{k:04d}.vtu")
            x32 = x.astype(np.float32)  # a round-off apart may round to a neighbouring float32
            np.testing.assert_allclose(points[float(k)], x32, rtol=0, atol=float(np.spacing(np.abs(x32).max())))


# --------------------------------------------------------------------------------------------
# parameters and progress


@dataclasses.dataclass(frozen=True)
class _Params:
    count: int = 3
    scale: float = 1.0
    flag: bool = False
    name: str = "a"
    mode: Literal["fast", "slow"] = "fast"
    limit: float | None = None
    size: tuple[float, float] = (1.0, 2.0)


@pytest.mark.parametrize(
    "key, text, value",
    [
        ("count", "12", 12),
        ("scale", "3e4", 3.0e4),
        ("scale", "inf", float("inf")),
        ("flag", "yes", True),
        ("flag", "False", False),
        ("name", "x=y", "x=y"),
        ("mode", "slow", "slow"),
        ("limit", "none", None),
        ("limit", "0.5", 0.5),
        ("size", "3, 4", (3.0, 4.0)),
    ],
)
def test_overrides_are_parsed_by_the_annotation(key, text, value):
    params = runner.apply_overrides(_Params, runner.parse_set([f"{key}={text}"]))
    assert getattr(params, key) == value
    assert type(getattr(params, key)) is type(value)


@pytest.mark.parametrize(
    "key, text, expected",
    [
        ("count", "1.5", "an integer"),
        ("scale", "big", "a number"),
        ("flag", "maybe", "boolean"),
        ("mode", "medium", "one of 'fast', 'slow'"),
        ("size", "1,2,3", "comma-separated"),
    ],
)
def test_bad_override_names_key_value_and_type(key, text, expected):
    with pytest.raises(runner.UsageError) as err:
        runner.apply_overrides(_Params, {key: text}, case="demo")
    message = str(err.value)
    assert f"{key!r}" in message and repr(text) in message and expected in message


def test_unknown_override_lists_the_valid_keys():
    with pytest.raises(
        runner.UsageError,
        match=r"'cont' \(did you mean 'count'\?\); valid keys: "
        r"count, scale, flag",
    ):
        runner.apply_overrides(_Params, {"cont": "1"})


def test_progress_is_a_bar_on_a_terminal_and_lines_otherwise():
    import io

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    bar = runguard._Progress("auto", 0, 48, stream=Terminal())
    assert bar.mode == "bar" and bar.bar is not None
    bar.close()
    lines = runguard._Progress("auto", 0, 48, stream=io.StringIO())
    assert lines.mode == "lines" and lines.every == 4


def test_the_run_layer_imports_no_case_and_runs_the_case_it_is_given(tmp_path):
    code = (
        "import sys\n"
        "import skinsim.runner, skinsim.sweep, skinsim.pictures, skinsim.params, skinsim.fields\n"
        "loaded = [m for m in sys.modules if m.startswith('skinsim.cases')]\n"
        "assert not loaded, loaded\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    # a case is any object with Params and build: the report calls it by the name it is given
    case = type(
        "Limb",
        (),
        {
            "Params": jiggle_limb.Params,
            "build": staticmethod(jiggle_limb.build),
            "__doc__": "A limb under another name.\n\nMore.",
        },
    )()
    result = runner.run_case(case, FAST, tmp_path / "r", frames=1, render=False, progress=None, name="my_limb")
    assert result.status == "complete", result.message
    assert result.report["case"] == "my_limb" and result.report["summary"] == "A limb under another name."
    assert result.report["check"] is None  # no check given, none run
    with pytest.raises(runner.UsageError, match="holds a run of 'my_limb', not 'jiggle_limb'"):
        runner.run_case(jiggle_limb, FAST, tmp_path / "r", resume=True, render=False, progress=None)


def test_newton_settings_are_set_from_the_command_line_and_recorded(tmp_path, monkeypatch):
    """``--set newton.KEY=VALUE`` reaches the implicit step's NewtonSettings and the report keeps it."""
    from skinsim.integrators import implicit

    seen = []
    real_step = implicit.step

    def spy(*args, settings=None, **kwargs):
        seen.append(settings)
        return real_step(*args, settings=settings, **kwargs)

    monkeypatch.setattr(implicit, "step", spy)
    overrides = {**FAST, "newton.linear_solver": "direct", "newton.tol": "1e-7"}
    result = runner.run_case(
        jiggle_limb, overrides, tmp_path / "r", frames=1, integrator="implicit", render=False, progress=None
    )
    assert result.status == "complete", result.message
    assert seen and all(s.linear_solver == "direct" and s.tol == 1e-7 for s in seen)
    report = runner.read_report(tmp_path / "r")
    assert report["overrides"]["newton.linear_solver"] == "direct"
    with pytest.raises(runner.UsageError, match=r"--set newton.tol.*differ"):
        runner.run_case(
            jiggle_limb, {**overrides, "newton.tol": "1e-9"}, tmp_path / "r", resume=True, render=False, progress=None
        )


@pytest.mark.parametrize(
    "key, value, message",
    [
        (
            "newton.linear_solvr",
            "amg",
            r"unknown setting 'newton.linear_solvr' \(did you mean 'newton.linear_solver'\?\)",
        ),
        ("newton.linear_solver", "lu", r"newton.*linear_solver.*'lu'"),
        ("newton.tol", "fast", r"--set newton.tol=fast: bad value"),
    ],
)
def test_bad_newton_setting_names_the_key(tmp_path, key, value, message):
    with pytest.raises(runner.UsageError, match=message):
        runner.run_case(jiggle_limb, {**FAST, key: value}, tmp_path / "r", frames=1, render=False, progress=None)


def test_a_first_run_says_the_kernels_are_compiling_and_the_pictures_report_progress(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(runner, "_kernels_cached", lambda: False)
    result = runner.run_case(jiggle_limb, FAST, tmp_path / "r", frames=1, render=False, progress="lines")
    assert result.status == "complete"
    err = capsys.readouterr().err
    assert "compiling the numba kernels" in err and "cached afterwards" in err
    monkeypatch.setattr(runner, "_kernels_cached", lambda: True)
    runner.run_case(jiggle_limb, FAST, tmp_path / "s", frames=1, render=False, progress="lines")
    assert "compiling" not in capsys.readouterr().err


def test_a_first_run_whose_build_compiles_kernels_still_says_so(tmp_path, monkeypatch, capsys):
    """Building a scene compiles some kernels (the rest pass, the heights), so the cache is asked
    before the build: a fresh machine's first ``skinsim demo`` announces the compilation."""
    built = []
    build = runner._build

    def building(*args):  # the build fills the cache
        built.append(True)
        return build(*args)

    monkeypatch.setattr(runner, "_build", building)
    monkeypatch.setattr(runner, "_kernels_cached", lambda: bool(built))
    result = runner.run_case(jiggle_limb, FAST, tmp_path / "r", frames=1, render=False, progress="lines")
    assert result.status == "complete"
    assert "compiling the numba kernels" in capsys.readouterr().err
