"""A run directory nobody can corrupt: one run at a time (a lock for the run's lifetime), never a
file a run did not write, a finished run never silently replaced, the output folder checked before
any work, and a resume that keeps only the frames still as written (size and hash), falls back to
the checkpoint generation before a damaged one, takes its settings from the run and says what it
ignores. Disk errors name the file in one line.

The scene: the jiggling limb at its coarse resolution, a few frames (seconds a run).
"""

import json
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest

from skinsim import cli, rundir, runner
from skinsim.cases.tutorial import jiggle_limb
from skinsim.io import read_frame

FAST = {"resolution": "coarse"}
FRAMES = 3


def run(out, frames=FRAMES, **kwargs):
    kwargs.setdefault("render", False)
    kwargs.setdefault("progress", None)
    return runner.run_case(jiggle_limb, dict(FAST), out, frames=frames, **kwargs)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of FRAMES + 1 frames."""
    out = tmp_path_factory.mktemp("reference") / "run"
    assert run(out, frames=FRAMES + 1).ok
    return out


def same_frames(a, b, frames):
    for k in range(frames):
        xa, pa, ca = read_frame(a / f"flesh.{k:04d}.vtu")
        xb, pb, cb = read_frame(b / f"flesh.{k:04d}.vtu")
        np.testing.assert_array_equal(xa, xb, err_msg=f"frame {k}")
        for name in pa:
            np.testing.assert_array_equal(pa[name], pb[name], err_msg=f"frame {k} {name}")
        for name in ca:
            np.testing.assert_array_equal(ca[name], cb[name], err_msg=f"frame {k} {name}")


def snapshot(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


KILL_AFTER = """
import os, signal, sys
from skinsim import runner
from skinsim.cases.tutorial import jiggle_limb
from skinsim.rundir import read_report

def kill(frame, total, wall):
    if frame.index == int(sys.argv[2]):
        os.kill(os.getpid(), signal.SIGKILL)

runner.run_case(jiggle_limb, {"resolution": "coarse"}, sys.argv[1], frames=int(sys.argv[3]), render=False,
                progress=kill)
"""


def kill_after(out, frame, frames=FRAMES):
    """Run the limb in a child process that kill -9s itself once ``frame`` is done."""
    proc = subprocess.run([sys.executable, "-c", KILL_AFTER, str(out), str(frame), str(frames)], capture_output=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()


class _Stop:
    def __init__(self, after):
        self.after = after

    def __call__(self, frame, total, wall):
        if frame.index == self.after:
            raise KeyboardInterrupt


# --------------------------------------------------------------------------------------------
# 5: one run at a time


def test_a_second_run_on_a_running_folder_is_refused_naming_the_holder(tmp_path):
    out = tmp_path / "run"
    refused = []

    def second_run(frame, total, wall):  # while the first run is between frames
        with pytest.raises(runner.UsageError) as err:
            run(out, overwrite=True)
        refused.append(str(err.value))

    assert run(out, frames=2, progress=second_run, command=["skinsim", "run", "first"]).ok
    assert len(refused) == 2
    assert f"pid {os.getpid()}" in refused[0] and "skinsim run first" in refused[0]
    assert "in use by another run" in refused[0]
    assert not (out / runner.LOCK).exists()  # released (and removed) when the run ends
    report = runner.read_report(out)
    assert [f["frame"] for f in report["frames"]] == [0, 1]


# --------------------------------------------------------------------------------------------
# 6: other people's files; a finished run is not replaced unless asked


def test_a_folder_that_is_not_a_run_is_refused_and_left_untouched(tmp_path):
    out = tmp_path / "mine"
    (out / "snapshots").mkdir(parents=True)
    (out / "report.json").write_text('{"my": "notes"}')
    (out / "checkpoint.npz").write_bytes(b"my checkpoint")
    (out / "flesh.0042.vtu").write_bytes(b"someone's frame")
    (out / "snapshots" / "a.png").write_bytes(b"a picture")
    before = snapshot(out)
    with pytest.raises(runner.UsageError, match=r"not a skinsim run") as err:
        run(out)
    assert str(out) in str(err.value)
    with pytest.raises(runner.UsageError, match=r"not a skinsim run"):
        run(out, overwrite=True)  # --overwrite replaces runs, never other people's files
    assert snapshot(out) == before


def test_rerunning_into_a_finished_run_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    assert run(out, frames=1).ok
    before = snapshot(out)
    status = cli.main(["run", "jiggle_limb", "--set", "resolution=coarse", "--frames", "1", "--out", str(out)])
    stderr = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(stderr) == 1
    assert "--overwrite" in stderr[0] and "--resume" in stderr[0] and str(out) in stderr[0]
    assert snapshot(out) == before
    (out / "notes.txt").write_text("mine")
    assert run(out, frames=1, overwrite=True).ok
    assert (out / "notes.txt").read_text() == "mine"  # a run deletes only what runs write


# --------------------------------------------------------------------------------------------
# 4: the output location, before any work


@pytest.mark.parametrize("kind", ["file", "unwritable"])
def test_a_bad_out_is_refused_before_the_case_is_built(tmp_path, monkeypatch, kind):
    out = tmp_path / "out"
    if kind == "file":
        out.write_text("x")
        expected = "is a file"
    else:
        if os.geteuid() == 0:
            pytest.skip("root writes into any folder")
        out.mkdir()
        out.chmod(0o500)
        expected = "not writable"
    built = []
    monkeypatch.setattr(jiggle_limb, "build", lambda params: built.append(params))
    status = cli.main(["run", "jiggle_limb", "--out", str(out)])
    assert status == 2 and built == []
    with pytest.raises(runner.UsageError, match=expected):
        run(out)


# --------------------------------------------------------------------------------------------
# 7: resume keeps only frames as written


@pytest.mark.parametrize("damage", ["deleted", "changed"])
def test_resume_simulates_again_from_a_frame_that_is_not_as_written(reference, tmp_path, damage, capsys):
    out = tmp_path / "run"
    assert run(out).ok
    frame = out / "flesh.0001.vtu"
    if damage == "deleted":
        frame.unlink()
    else:
        shutil.copyfile(out / "flesh.0000.vtu", frame)  # a whole file, but not the one written
    result = run(out, resume=True)
    assert result.ok
    assert "frame 1 is not as written" in capsys.readouterr().err
    assert result.report["resumed"][-1]["from_frame"] <= 1
    assert [f["frame"] for f in result.report["frames"]] == list(range(FRAMES))
    same_frames(reference, out, FRAMES)


# --------------------------------------------------------------------------------------------
# 8: resume corner cases


def test_the_resume_hint_of_a_usd_run_resumes_it(tmp_path, capsys):
    pytest.importorskip("pxr")
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run(out, fmt="usd", progress=_Stop(0))
    status = cli.main(["run", "jiggle_limb", "--out", str(out), "--resume", "--no-render"])
    assert status == 0, capsys.readouterr().err
    report = runner.read_report(out)
    assert report["format"] == "usd" and report["status"] == "complete"


def test_a_run_killed_before_its_first_report_resumes(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / runner.LOCK).write_text("pid 1: skinsim run jiggle_limb\n")  # the kernel freed its lock
    (out / ".report.tmp0123abcd.json").write_text('{"sche')  # the first report, cut short
    result = run(out, resume=True)
    assert result.ok and result.report["frames_completed"] == FRAMES
    assert "killed before its first write" in capsys.readouterr().err


def test_a_damaged_checkpoint_falls_back_to_the_generation_before(reference, tmp_path, capsys):
    out = tmp_path / "run"
    assert run(out).ok
    checkpoint = out / rundir.CHECKPOINT
    checkpoint.write_bytes(checkpoint.read_bytes()[:100])  # truncated
    result = run(out, frames=FRAMES + 1, resume=True)
    assert result.ok
    err = capsys.readouterr().err
    assert str(checkpoint) in err and "damaged checkpoint" in err
    assert result.report["resumed"][-1]["from_frame"] == FRAMES - 1  # the generation before
    same_frames(reference, out, FRAMES + 1)


def test_a_run_with_no_whole_checkpoint_is_refused_naming_it(tmp_path, capsys):
    out = tmp_path / "run"
    assert run(out).ok
    for name in (rundir.CHECKPOINT, rundir.CHECKPOINT_PREVIOUS):
        (out / name).write_bytes(b"PK\x03\x04 not a zip")
    status = cli.main(["run", "jiggle_limb", "--out", str(out), "--resume", "--no-render"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert str(out / rundir.CHECKPOINT) in lines[-1] and "--overwrite" in lines[-1]
    assert "Traceback" not in "\n".join(lines)


def test_resume_with_fewer_frames_says_it_keeps_them(tmp_path, capsys):
    out = tmp_path / "run"
    assert run(out).ok
    result = run(out, frames=1, resume=True)
    assert result.ok and result.report["frames_completed"] == FRAMES
    assert f"--frames 1: the run in {out} reaches {FRAMES} frames" in capsys.readouterr().err


def test_total_seconds_cover_every_stage_after_a_kill_and_resume(tmp_path):
    out = tmp_path / "run"
    kill_after(out, frame=1)
    result = run(out, resume=True)
    assert result.report["resumed"][-1]["from_frame"] == 2
    seconds = result.report["seconds"]
    assert seconds["total"] >= seconds["simulate"] + seconds["build"]


def test_the_checkpoint_has_the_mode_of_every_other_output(tmp_path):
    out = tmp_path / "run"
    assert run(out, frames=1).ok
    mode = (out / "report.json").stat().st_mode & 0o777
    for name in (rundir.CHECKPOINT, "flesh.0000.vtu", "flesh.pvd"):
        assert (out / name).stat().st_mode & 0o777 == mode, name


# --------------------------------------------------------------------------------------------
# 9: disk errors


def test_a_full_disk_names_the_file_in_one_line_and_keeps_earlier_frames(reference, tmp_path, monkeypatch, capsys):
    from skinsim.io import vtu

    out = tmp_path / "run"
    original = vtu.write_vtu
    calls = []

    def full_disk(path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:  # frame 1
            raise OSError(28, "No space left on device", str(path))
        return original(path, *args, **kwargs)

    monkeypatch.setattr(vtu, "write_vtu", full_disk)
    result = run(out)
    assert result.status == "failed"
    assert "flesh.0001.vtu" in result.message and ".tmp" not in result.message
    assert "free disk space" in result.message and "--resume" in result.message
    assert result.report["frames_completed"] == 1
    read_frame(out / "flesh.0000.vtu")
    monkeypatch.setattr(vtu, "write_vtu", original)
    assert run(out, resume=True).ok
    same_frames(reference, out, FRAMES)


# --------------------------------------------------------------------------------------------
# 10: cost flat over a long shot (the report part)


def test_the_report_rewritten_every_frame_does_not_grow_with_the_shot(tmp_path):
    """report.json is the same size after 2 frames and after 6 (the per-frame records are
    appended to frames.jsonl, one line a frame); read_report gives them back as one report."""
    short, long = tmp_path / "short", tmp_path / "long"
    assert run(short, frames=2).ok and run(long, frames=6).ok
    size_short, size_long = ((d / "report.json").stat().st_size for d in (short, long))
    assert abs(size_long - size_short) < 0.02 * size_short, (size_short, size_long)
    lines = (long / "frames.jsonl").read_text().splitlines()
    assert [json.loads(line)["frame"] for line in lines] == list(range(6))
    report = runner.read_report(long)
    assert [f["frame"] for f in report["frames"]] == list(range(6))
    assert [e["frame"] for e in report["energies"]] == list(range(6))
    assert report["frames"][5]["flesh"]["substeps"] == json.loads(lines[5])["flesh"]["substeps"]


# --------------------------------------------------------------------------------------------
# 10: the report's numbers folded a frame at a time


def test_the_report_folded_frame_by_frame_equals_its_numbers_from_every_frame(tmp_path):
    import copy

    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run(out, frames=FRAMES + 1, progress=_Stop(1))
    assert run(out, frames=FRAMES + 1, resume=True).ok  # folded: the kept frames, then each new one
    on_disk = json.loads((out / rundir.REPORT).read_text())
    recomputed = copy.deepcopy(runner.read_report(out))
    rundir._summaries(recomputed)  # from every frame at once
    keys = ["substeps", "dt", "step_limits", "max_stretch", "max_stretch_from_bind", "min_J", "inverted_elements"]
    keys += ["tracking_error", "active_elements", "nan", "frames_completed", "last_frame"]
    assert {k: on_disk[k] for k in keys} == {k: recomputed[k] for k in keys}
    assert on_disk["frames_completed"] == FRAMES + 1 and on_disk["substeps"]["flesh"] > 0
    # what set the substeps' sizes: every substep counted once, under a known limit
    for layer, total in on_disk["substeps"].items():
        assert sum(on_disk["step_limits"][layer].values()) == total
        assert set(on_disk["step_limits"][layer]) <= {"cfl", "strain_rate", "bending", "dt_max", "frame_end"}
    assert on_disk["max_stretch"]["flesh"] == max(f["flesh"]["max_stretch"] for f in recomputed["frames"])
