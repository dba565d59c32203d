"""Class 10 (USD cost flat over long shots) and issue 12 item 5 (time codes): a USD run writes its
samples per chunk (``frames/chunk.NNNN.usdc``) assembled with value clips in ``frames.usdc``; the
composed stage gives the frames written at every time code, frame k at code k; the cost of a
frame's write does not grow with the shot; a resume checks every kept frame's samples (size and
hash) and continues inside a chunk bit for bit, after an interrupt or a kill -9.
"""

import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pxr")

from skinsim import rundir, runner  # noqa: E402
from skinsim.io import UsdWriter, read_usd_points, read_usd_primvars  # noqa: E402

TESTS = Path(__file__).resolve().parents[1]
CHUNK = 2  # frames per chunk in the runs here: 5 frames span three chunks, the last one partial
FRAMES = 5


def _surface():
    points = np.array([[0.0, 1, 0, 0, 1], [0, 0, 1, 0, 1], [0, 0, 0, 1, 1]])
    return points, np.array([[0, 1, 2], [0, 1, 3], [1, 2, 4]]).T


def test_a_stage_composed_from_chunks_gives_the_points_written_at_every_time_code(tmp_path):
    X, triangles = _surface()
    rng = np.random.default_rng(0)
    written = {k: X + rng.normal(size=X.shape) for k in range(11)}
    with UsdWriter(tmp_path / "frames.usdc", fps=30.0, chunk_frames=4) as usd:
        usd.add_mesh("skin", X, {"triangle": triangles})
        for k, x in written.items():
            usd.write(k, {"skin": x}, {"skin": {"offset": x[0], "frame": np.full(5, k)}})
            usd.save()
    chunks = sorted(p.name for p in (tmp_path / "frames").glob("chunk.*.usdc"))
    assert chunks == ["chunk.0000.usdc", "chunk.0001.usdc", "chunk.0002.usdc"]
    points = read_usd_points(tmp_path / "frames.usdc", "/skinsim/skin")
    primvars = read_usd_primvars(tmp_path / "frames.usdc", "/skinsim/skin")
    assert sorted(points) == [float(k) for k in written]
    for k, x in written.items():
        np.testing.assert_array_equal(points[float(k)], x.astype(np.float32).astype(np.float64))
        np.testing.assert_array_equal(primvars["offset"][float(k)], x[0].astype(np.float32))
        np.testing.assert_array_equal(primvars["frame"][float(k)], np.full(5, k))
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(tmp_path / "frames.usdc"))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode(), stage.GetTimeCodesPerSecond()) == (0.0, 10.0, 30.0)
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/skinsim/skin"))
    np.testing.assert_array_equal(np.asarray(mesh.GetPointsAttr().Get()).T, X.astype(np.float32))  # rest, un-timed
    assert list(mesh.GetFaceVertexIndicesAttr().Get()) == triangles.T.reshape(-1).tolist()
    extent = np.asarray(mesh.GetExtentAttr().Get(7))
    x7 = written[7].astype(np.float32)
    np.testing.assert_array_equal(extent, [x7.min(axis=1), x7.max(axis=1)])
    assert UsdGeom.PrimvarsAPI(mesh).GetPrimvar("offset").GetInterpolation() == "vertex"


def test_a_chunked_frame_writes_no_more_as_the_shot_grows(tmp_path):
    rng = np.random.default_rng(1)
    X = rng.normal(size=(3, 300))
    triangles = np.arange(300).reshape(100, 3).T
    sizes = []
    with UsdWriter(tmp_path / "frames.usdc", fps=24.0, chunk_frames=5) as usd:
        usd.add_mesh("skin", X, {"triangle": triangles})
        for k in range(40):
            usd.write(k, {"skin": X + rng.normal(size=X.shape)})
            usd.save()
            sizes.append((tmp_path / "frames.usdc").stat().st_size + usd.chunk_path(k // 5).stat().st_size)
    one_frame = 300 * 3 * 4  # the float32 points of a frame
    # the bytes a frame writes (its chunk, at most 5 frames, and the top-level stage) at the same place
    # of its chunk: the top-level's clip list grows by one entry a chunk (tens of bytes), never by frames
    same_place = [sizes[k] for k in range(40) if k % 5 == 4]
    assert max(same_place) < 6 * one_frame
    assert max(same_place) - min(same_place) < 0.2 * one_frame, same_place
    samples = read_usd_points(tmp_path / "frames.usdc", "/skinsim/skin")
    assert sorted(samples) == [float(k) for k in range(40)]


def test_a_chunk_goes_back_neither_in_writing_nor_without_chunks(tmp_path):
    X, triangles = _surface()
    usd = UsdWriter(tmp_path / "frames.usdc", chunk_frames=2)
    usd.add_mesh("skin", X, {"triangle": triangles})
    usd.write(0, X)
    usd.write(2, X)
    with pytest.raises(ValueError, match="frame 1 belongs to a chunk already written"):
        usd.write(1, X)
    with pytest.raises(ValueError, match="chunk_frames must be >= 1"):
        UsdWriter(tmp_path / "other.usdc", chunk_frames=0)


# --------------------------------------------------------------------------------------------
# the runner's stage


def scene():
    from helpers import limb_with_skin

    return limb_with_skin(fps=240.0, youngs_modulus=1e5, frames=FRAMES, meta={"view": "iso"})


def stage_values(out: Path) -> dict:
    values = {}
    for layer in ("flesh", "skin"):
        values.update(
            {(layer, c, "points"): x for c, x in read_usd_points(out / "frames.usdc", f"/skinsim/{layer}").items()}
        )
        for name, samples in read_usd_primvars(out / "frames.usdc", f"/skinsim/{layer}").items():
            values.update({(layer, c, name): v for c, v in samples.items()})
    return values


def assert_same(got: dict, expected: dict, what: str) -> None:
    assert sorted(got, key=repr) == sorted(expected, key=repr), what
    for key, value in expected.items():
        np.testing.assert_array_equal(got[key], value, err_msg=f"{key}: {what}")


@pytest.fixture
def small_chunks(monkeypatch):
    monkeypatch.setattr(rundir, "USD_CHUNK_FRAMES", CHUNK)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted USD run of FRAMES frames in chunks of CHUNK, and its VTU twin."""
    mp = pytest.MonkeyPatch()
    mp.setattr(rundir, "USD_CHUNK_FRAMES", CHUNK)
    try:
        base = tmp_path_factory.mktemp("reference")
        assert runner.run_scene(scene(), base / "usd", fmt="usd", render=False, progress=None).ok
    finally:
        mp.undo()
    assert runner.run_scene(scene(), base / "vtu", fmt="vtu", render=False, progress=None).ok
    return base


def test_the_runner_writes_frame_k_at_time_code_k_in_chunks(reference):
    from skinsim.io import read_frame
    from skinsim.pictures import _RunFrames

    out = reference / "usd"
    assert sorted(p.name for p in (out / "frames").iterdir()) == [
        "chunk.0000.usdc", "chunk.0001.usdc", "chunk.0002.usdc", "manifest.usda", "topology.usdc"
    ]  # fmt: skip
    for layer in ("flesh", "skin"):
        points = read_usd_points(out / "frames.usdc", f"/skinsim/{layer}")
        assert sorted(points) == [float(k) for k in range(FRAMES)]  # the codes are the frame indices
        for k in range(FRAMES):
            x, _, _ = read_frame(reference / "vtu" / f"{layer}.{k:04d}.vtu")
            np.testing.assert_array_equal(points[float(k)], x.astype(np.float32).astype(np.float64))
    frames = _RunFrames(out)  # what pictures, the report page and `skinsim render` read
    assert frames.indices == list(range(FRAMES))
    assert [frames.time(k) for k in range(FRAMES)] == pytest.approx([(k + 1) / 240.0 for k in range(FRAMES)])
    np.testing.assert_array_equal(frames.read(3)["skin"][0], read_usd_points(out / "frames.usdc", "/skinsim/skin")[3.0])
    report = runner.read_report(out)
    records = [f["files"] for f in report["frames"]]
    assert [list(r) for r in records] == [[f"frames/chunk.{k // CHUNK:04d}.usdc"] for k in range(FRAMES)]
    assert [r[f"frames/chunk.{k // CHUNK:04d}.usdc"]["code"] for k, r in enumerate(records)] == list(range(FRAMES))


class _Stop:
    def __init__(self, after):
        self.after = after

    def __call__(self, frame, total, wall):
        if frame.index == self.after:
            raise KeyboardInterrupt


@pytest.mark.parametrize("stop", [0, 2, 3])
def test_a_run_interrupted_inside_a_chunk_resumes_bit_for_bit(reference, small_chunks, tmp_path, stop):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        runner.run_scene(scene(), out, fmt="usd", render=False, progress=_Stop(stop))
    assert runner.run_scene(scene(), out, fmt="usd", render=False, resume=True, progress=None).ok
    assert_same(stage_values(out), stage_values(reference / "usd"), f"stopped after frame {stop}")


def test_a_changed_or_missing_chunk_is_simulated_again(reference, small_chunks, tmp_path, capsys):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(reference / "usd", out)
    (out / "frames" / "chunk.0001.usdc").unlink()  # frames 2 and 3
    runner.run_scene(scene(), out, frames=FRAMES + 1, fmt="usd", render=False, resume=True, progress=None)
    assert "frame 2 is not as written" in capsys.readouterr().err
    values = stage_values(out)
    assert sorted({c for _, c, _ in values}) == [float(k) for k in range(FRAMES + 1)]
    assert_same({k: v for k, v in values.items() if k[1] < FRAMES}, stage_values(reference / "usd"), "chunk deleted")

    chunk = out / "frames" / "chunk.0000.usdc"  # frame 1 changed in place (its bytes, not its size)
    from pxr import Sdf, Vt

    layer = Sdf.Layer.FindOrOpen(str(chunk))
    path = Sdf.Path("/skinsim/skin.points")
    x = np.asarray(layer.QueryTimeSample(path, 1.0)).copy()
    x[0, 0] += 1e-3
    layer.SetTimeSample(path, 1.0, Vt.Vec3fArray.FromNumpy(x))
    layer.Save()
    runner.run_scene(scene(), out, frames=FRAMES + 1, fmt="usd", render=False, resume=True, progress=None)
    assert "frame 1 is not as written" in capsys.readouterr().err
    values = stage_values(out)
    assert_same({k: v for k, v in values.items() if k[1] < FRAMES}, stage_values(reference / "usd"), "frame changed")


CHILD = """
import os, signal, sys
sys.path.insert(0, sys.argv[1])
out, n, before = sys.argv[2], int(sys.argv[3]), sys.argv[4] == "1"
from skinsim import rundir, runner
import test_usd_chunks as t

rundir.USD_CHUNK_FRAMES = t.CHUNK
replace, count = os.replace, [0]

def killing_replace(src, dst, *args, **kwargs):
    count[0] += 1
    if count[0] == n and before:
        os.kill(os.getpid(), signal.SIGKILL)
    replace(src, dst, *args, **kwargs)
    if count[0] == n:
        os.kill(os.getpid(), signal.SIGKILL)

os.replace = killing_replace
runner.run_scene(t.scene(), out, fmt="usd", render=False, progress=None)
"""


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(4))
def test_a_kill_inside_a_chunk_resumes_bit_for_bit(reference, small_chunks, tmp_path, seed):
    rng = random.Random(f"usd-chunks-{seed}")
    # every frame renames its chunk, the top-level stage, the report (and the checkpoint and its
    # generation): kill points spread over the frames inside and between chunks
    n, before = rng.randint(3, 6 * FRAMES), rng.random() < 0.5
    out = tmp_path / "run"
    argv = [sys.executable, "-c", CHILD, str(TESTS), str(out), str(n), "1" if before else "0"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS / "reliability"), str(TESTS)])}
    proc = subprocess.run(argv, capture_output=True, env=env, timeout=600)
    if proc.returncode == 0:
        pytest.skip(f"the run has fewer than {n} writes")
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]
    assert runner.run_scene(scene(), out, fmt="usd", render=False, resume=True, progress=None).ok
    assert_same(stage_values(out), stage_values(reference / "usd"), f"kill at write {n} ({before=})")
    leftovers = [p.name for d in (out, out / "frames") for p in d.iterdir() if ".tmp" in p.name]
    assert leftovers == [] and not (out / runner.LOCK).exists()
