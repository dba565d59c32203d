"""Class 10: a long shot's cost stays flat. A shorter soak of ``benchmarks/soak.py`` (its tiny limb
with skin, 300 frames, in VTU and in USD): after a warm-up, the resident memory does not grow and
the per-frame overhead outside the simulation (writing the frame, the report and the checkpoint)
does not rise. Before the fix the USD stage was re-exported whole every frame (overhead growing
with the frame count), report.json was rewritten whole, and every frame stayed in memory
(+2.7 MiB per 100 frames in VTU, +5.6 in USD).
"""

import statistics
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

FRAMES, EVERY, WARMUP = 300, 25, 100


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["vtu", "usd"])
def test_memory_and_per_frame_overhead_stay_flat_over_a_soak(fmt, tmp_path):
    if fmt == "usd":
        pytest.importorskip("pxr")
    import soak

    result = soak.soak(fmt, FRAMES, tmp_path / "run", every=EVERY, warmup=WARMUP)
    samples = [s for s in result["samples"] if s["frame"] > WARMUP]
    assert len(samples) == (FRAMES - WARMUP) // EVERY
    rss = [s["rss_mib"] for s in samples]
    # the growth over the 200 frames after the warm-up: under 1 MiB (the bound of the 2,000-frame
    # benchmark is 1 MiB per 1,000 frames; before the fix it was about 5 MiB here)
    assert rss[-1] - rss[0] < 1.0, rss
    # the overhead's share of the frame's simulation time (the load of a shared machine scales both),
    # frames 100-200 against 200-300: a cost growing with the shot (a stage re-exported whole every
    # frame) would be 1.5x or more here
    share = [s["overhead_s"] / s["simulate_s"] for s in samples]
    first, last = statistics.median(share[:4]), statistics.median(share[-4:])
    assert last < 1.5 * first + 0.02, share
