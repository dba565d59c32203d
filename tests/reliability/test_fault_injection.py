"""Kill -9 at seeded random points of a run, then resume: the frames equal an uninterrupted run's,
bit for bit, across the VTU series and the USD stage, flesh only and flesh with skin.

The kill points are the run directory's own write points: a child process counts every rename
(``os.replace``, the last step of every atomic write, and the checkpoint generation's move) and
SIGKILLs itself just before or just after the n-th one, n and the side drawn from a seeded
generator. So each point is a state a real kill can leave: a temporary in flight, a frame without
its index, a report ahead of its checkpoint, a checkpoint moved to its generation before with no
newest, the report page half done.
"""

import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from skinsim import runner

FRAMES = 3
TESTS = Path(__file__).resolve().parents[1]

CHILD = """
import os, signal, sys
sys.path.insert(0, sys.argv[1])
scene_kind, fmt, out, n, before = sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5]), sys.argv[6] == "1"
import test_fault_injection as t

replace, count = os.replace, [0]

def killing_replace(src, dst, *args, **kwargs):
    count[0] += 1
    if count[0] == n and before:
        os.kill(os.getpid(), signal.SIGKILL)
    replace(src, dst, *args, **kwargs)
    if count[0] == n:
        os.kill(os.getpid(), signal.SIGKILL)

os.replace = killing_replace
t.run(scene_kind, fmt, out)
"""


def run(scene_kind: str, fmt: str, out, resume: bool = False):
    kwargs = dict(fmt=fmt, render=False, progress=None, resume=resume)
    if scene_kind == "flesh":
        from skinsim.cases.tutorial import jiggle_limb

        return runner.run_case(jiggle_limb, {"resolution": "coarse"}, out, frames=FRAMES, **kwargs)
    from helpers import limb_with_skin

    scene = limb_with_skin(fps=240.0, youngs_modulus=1e5, frames=FRAMES, meta={"view": "iso"})
    return runner.run_scene(scene, out, **kwargs)


def frames_of(out: Path, scene_kind: str, fmt: str) -> dict:
    """Every number of every frame on disk: {(layer, frame or time code, field): array}."""
    layers = ["flesh"] + (["skin"] if scene_kind == "skin" else [])
    values = {}
    if fmt == "vtu":
        from skinsim.io import read_frame

        for layer in layers:
            for k in range(FRAMES):
                x, point, cell = read_frame(out / f"{layer}.{k:04d}.vtu")
                values[layer, k, "points"] = x
                values.update({(layer, k, name): v for name, v in {**point, **cell}.items()})
        return values
    from skinsim.io import read_usd_points, read_usd_primvars

    stage = out / "frames.usdc"
    for layer in layers:
        values.update({(layer, c, "points"): x for c, x in read_usd_points(stage, f"/skinsim/{layer}").items()})
        for name, samples in read_usd_primvars(stage, f"/skinsim/{layer}").items():
            values.update({(layer, c, name): v for c, v in samples.items()})
    return values


@pytest.fixture(scope="module")
def references(tmp_path_factory):
    cache = {}

    def get(scene_kind, fmt):
        if (scene_kind, fmt) not in cache:
            out = tmp_path_factory.mktemp(f"ref-{scene_kind}-{fmt}") / "run"
            assert run(scene_kind, fmt, out).ok
            cache[scene_kind, fmt] = frames_of(out, scene_kind, fmt)
        return cache[scene_kind, fmt]

    return get


POINTS = [(scene, fmt, seed) for scene in ("flesh", "skin") for fmt in ("vtu", "usd") for seed in range(2)]


@pytest.mark.slow
@pytest.mark.parametrize(("scene_kind", "fmt", "seed"), POINTS)
def test_a_kill_at_a_random_write_point_resumes_to_the_uninterrupted_frames(
    references, tmp_path, scene_kind, fmt, seed
):
    if fmt == "usd":
        pytest.importorskip("pxr")
    rng = random.Random(f"{scene_kind}-{fmt}-{seed}")
    n, before = rng.randint(1, 4 * FRAMES), rng.random() < 0.5  # every run here has more writes
    out = tmp_path / "run"
    argv = [sys.executable, "-c", CHILD, str(TESTS), scene_kind, fmt, str(out), str(n), "1" if before else "0"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS / "reliability"), str(TESTS)])}
    proc = subprocess.run(argv, capture_output=True, env=env, timeout=600)
    if proc.returncode == 0:
        pytest.skip(f"the run has fewer than {n} writes")
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]
    result = run(scene_kind, fmt, out, resume=True)
    assert result.ok, result.message
    expected, got = references(scene_kind, fmt), frames_of(out, scene_kind, fmt)
    assert sorted(got, key=repr) == sorted(expected, key=repr), f"kill at write {n} ({'before' if before else 'after'})"
    for key, value in expected.items():
        np.testing.assert_array_equal(got[key], value, err_msg=f"{key}, kill at write {n}")
    leftovers = [p.name for p in out.iterdir() if ".tmp" in p.name or p.name == runner.LOCK]
    assert leftovers == []
