"""Soak: a tiny scene run for a long shot (default 2,000 frames) in VTU and in USD, recording memory
and the per-frame cost outside the simulation (run on demand; a shorter soak is a slow test).

    python benchmarks/soak.py [--frames 2000] [--formats vtu usd] [--out benchmarks/results]

The scene is the coarse jiggling limb's flesh with a skin on its boundary (``tests/helpers.py``
``limb_with_skin``) at 240 fps, run by :func:`skinsim.runner.run_scene` into a fresh run directory
per format, with a progress callback that, after every frame, reads the process's resident memory
(``VmRSS`` of ``/proc/self/status``; ``resource.getrusage`` where there is no ``/proc``) and the
wall time since the previous frame's callback minus the frame's simulation time: the overhead of
writing the frame, the report and the checkpoint. Every 100 frames it records the RSS and the
median overhead of those 100 frames.

The bounds (checked and printed; exit status 1 when one fails), after a warm-up of the first
``WARMUP`` frames:

- RSS growth (a least-squares slope over the samples) below ``RSS_SLOPE_MAX`` MiB per 1,000 frames;
- the per-frame overhead flat: the slope of its share of the frame's simulation time (the machine's
  load, shared with others, scales both; a cost growing with the shot raises the share) below
  ``OVERHEAD_SLOPE_MAX`` of the median share per 1,000 frames.

Writes ``soak.json`` (per format: samples, slopes, bounds, verdicts; the machine) and
``soak.png`` (RSS and overhead against the frame, both formats) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from skinsim.atomic import atomic_open

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

EVERY = 100  # frames per sample
WARMUP = 200  # frames before the bounds apply (the kernels, caches and allocator settle)
RSS_SLOPE_MAX = 1.0  # MiB per 1,000 frames
OVERHEAD_SLOPE_MAX = 0.25  # of the median overhead, per 1,000 frames


def rss_mib() -> float:
    """The resident memory of this process, MiB."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # the peak: an upper bound


def tiny_scene(frames: int):
    from helpers import limb_with_skin

    return limb_with_skin(fps=240.0, youngs_modulus=1e5, frames=frames, meta={"view": "iso"})


class _Recorder:
    """The progress callback: RSS and overhead every frame, summarised every ``every`` frames."""

    def __init__(self, every: int = EVERY):
        self.every = every
        self.last = time.perf_counter()
        self.overheads: list[float] = []
        self.walls: list[float] = []
        self.samples: list[dict] = []

    def __call__(self, frame, total, wall) -> None:
        now = time.perf_counter()
        self.overheads.append(max(0.0, now - self.last - wall))
        self.walls.append(wall)
        self.last = now
        done = frame.index + 1
        if done % self.every == 0:
            recent = self.overheads[-self.every :]
            self.samples.append(
                {
                    "frame": done,
                    "rss_mib": rss_mib(),
                    "overhead_s": statistics.median(recent),
                    "overhead_mean_s": float(np.mean(recent)),
                    "simulate_s": statistics.median(self.walls[-self.every :]),
                }
            )


def _slope(frames, values) -> float:
    """Least-squares slope, per 1,000 frames."""
    if len(frames) < 2:
        return 0.0
    return float(np.polyfit(np.asarray(frames, float) / 1000.0, np.asarray(values, float), 1)[0])


def soak(fmt: str, frames: int, directory: Path, every: int = EVERY, warmup: int = WARMUP) -> dict:
    """Run the tiny scene ``frames`` frames in ``fmt`` into ``directory`` (no snapshots; the run keeps
    no frame in memory, ``keep_frames=False``); the samples and verdicts."""
    from skinsim import runner

    recorder = _Recorder(every)
    t0 = time.perf_counter()
    scene = tiny_scene(frames)
    result = runner.run_scene(scene, directory, fmt=fmt, render=False, progress=recorder, keep_frames=False)
    wall = time.perf_counter() - t0
    if not result.ok:
        raise SystemExit(f"soak {fmt}: the run {result.status}: {result.message}")
    return summarise(fmt, frames, recorder.samples, wall, result.report, directory, warmup)


def summarise(fmt, frames, samples: list[dict], wall: float, report: dict, directory: Path, warmup=WARMUP) -> dict:
    kept = [s for s in samples if s["frame"] > warmup] or samples
    at = [s["frame"] for s in kept]
    rss_slope = _slope(at, [s["rss_mib"] for s in kept])
    overhead = statistics.median(s["overhead_s"] for s in kept)
    overhead_slope = _slope(at, [s["overhead_s"] for s in kept])
    # the overhead as a share of the frame's simulation time: a shared machine's load scales both,
    # a cost growing with the shot raises the share
    share = [s["overhead_s"] / s["simulate_s"] for s in kept]
    relative = _slope(at, share) / statistics.median(share) if statistics.median(share) > 0 else 0.0
    sizes = {p.name: p.stat().st_size for p in directory.iterdir() if p.is_file()}
    return {
        "format": fmt,
        "frames": frames,
        "wall_seconds": wall,
        "seconds": {k: v for k, v in report["seconds"].items() if isinstance(v, float)},
        "samples": samples,
        "rss_slope_mib_per_1000_frames": rss_slope,
        "overhead_median_s": overhead,
        "overhead_slope_s_per_1000_frames": overhead_slope,
        "overhead_slope_relative": relative,
        "bytes": {"report.json": sizes.get("report.json"), "frames.usdc": sizes.get("frames.usdc")},
        "ok": {"rss": rss_slope < RSS_SLOPE_MAX, "overhead": abs(relative) < OVERHEAD_SLOPE_MAX},
    }


def write_chart(results: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for res in results:
        at = [s["frame"] for s in res["samples"]]
        top.plot(at, [s["rss_mib"] for s in res["samples"]], marker="o", ms=3, label=res["format"])
        bottom.plot(at, [1e3 * s["overhead_s"] for s in res["samples"]], marker="o", ms=3, label=res["format"])
    for axis in (top, bottom):
        axis.axvline(WARMUP, color="0.7", lw=0.8, ls="--")
        axis.grid(alpha=0.3)
        axis.legend()
    top.set_ylabel("RSS (MiB)")
    bottom.set_ylabel("overhead a frame (ms, median of 100)")
    bottom.set_xlabel("frame")
    top.set_title("soak: memory and per-frame cost outside the simulation (tiny limb with skin, 240 fps)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def line(res: dict) -> str:
    verdict = "ok" if all(res["ok"].values()) else "FAILED"
    return (
        f"{res['format']}: {res['frames']} frames in {res['wall_seconds']:.0f} s; RSS slope "
        f"{res['rss_slope_mib_per_1000_frames']:+.2f} MiB/1000 frames (bound < {RSS_SLOPE_MAX}); overhead "
        f"{1e3 * res['overhead_median_s']:.1f} ms a frame, its share of the simulation "
        f"{100 * res['overhead_slope_relative']:+.1f}% per 1000 frames "
        f"(bound ±{100 * OVERHEAD_SLOPE_MAX:.0f}%): {verdict}"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--formats", nargs="+", default=["vtu", "usd"], choices=["vtu", "usd"])
    parser.add_argument("--out", type=Path, default=HERE / "results")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    for fmt in args.formats:
        directory = Path(tempfile.mkdtemp(prefix=f"soak-{fmt}-")) / "run"
        try:
            results.append(soak(fmt, args.frames, directory))
        finally:
            shutil.rmtree(directory.parent, ignore_errors=True)
        print(line(results[-1]), flush=True)
    import skinsim

    out = {
        "bounds": {
            "warmup_frames": WARMUP,
            "rss_slope_mib_per_1000_frames": RSS_SLOPE_MAX,
            "overhead_slope_relative": OVERHEAD_SLOPE_MAX,
        },
        "results": results,
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "load": os.getloadavg(),
            "numba_threads": os.environ.get("NUMBA_NUM_THREADS"),
        },
        "versions": {"skinsim": skinsim.__version__, "numpy": np.__version__},
    }
    with atomic_open(args.out / "soak.json") as fh:  # whole or not at all
        fh.write(json.dumps(out, indent=1) + "\n")
    write_chart(results, args.out / "soak.png")
    return 0 if all(all(r["ok"].values()) for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
