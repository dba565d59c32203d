"""Seconds per frame of the flagship, two installs side by side (before / after a change; run on demand).

    python benchmarks/frame_cost_paired.py --before /path/to/old/venv/bin/python
                                           [--after python] [--resolutions coarse default fine]
                                           [--frames 2] [--start-time 1.15] [--repeats 3]
                                           [--threads 2] [--before-threads N] [--after-threads N]
                                           [--out benchmarks/results/frame_cost_paired.json]

Each repeat runs ``skinsim run flagship --set resolution=R --set start_time=T --frames N --no-render``
with the ``before`` interpreter and then the ``after`` one (the order alternates between repeats), each
in a fresh temporary run directory, and reads the simulation's seconds from the run's report.json
(``seconds.simulate``: the frame loop alone, not start-up, output or pictures). A warm-up run per
interpreter first loads (or compiles) its numba kernels. The result per resolution: the median
seconds per frame of each side, the median of the per-repeat ratios (before / after), and the load
average (``os.getloadavg``) at each run and the share of CPU time the hypervisor stole during it
(``/proc/stat``, :func:`skinsim.bench.machine.steal_share`): the machines are shared, so only numbers of
one run of this script compare. A resolution one side does not know (e.g. ``production`` before it existed) is left
out for both. Beside the frame loop, each run's output seconds (``seconds.write``, ``report``,
``checkpoint``) give the seconds per frame with its output.

The thread speed-up is the same script with one install on both sides:
``--before python --before-threads 1 --after-threads 2`` (numba's threads; BLAS stays at one).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from skinsim.bench.machine import cpu_ticks, steal_share
from skinsim.io import write_json


def run(python: str, resolution: str, frames: int, start_time: float, threads: int) -> tuple[float, float] | None:
    """Seconds per frame of one run, of the frame loop and with the output (None when that install
    refuses the resolution)."""
    env = {**os.environ, "NUMBA_NUM_THREADS": str(threads), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [python, "-m", "skinsim", "run", "flagship", "--out", str(out), "--frames", str(frames), "--no-render"]
        cmd += ["--set", f"resolution={resolution}", "--set", f"start_time={start_time}"]
        done = subprocess.run(cmd, env=env, cwd=tmp, capture_output=True, text=True)
        if done.returncode == 2:
            return None
        if done.returncode != 0:
            raise SystemExit(f"{python}: flagship at {resolution} failed:\n{done.stderr[-2000:]}")
        seconds = json.loads((out / "report.json").read_text())["seconds"]
        output = sum(float(seconds.get(k, 0.0)) for k in ("write", "report", "checkpoint"))
        return float(seconds["simulate"]) / frames, (float(seconds["simulate"]) + output) / frames


def _share(values: list) -> str:
    """The range of stolen CPU shares, in percent ('?' where unknown)."""
    known = [v for v in values if v is not None]
    return f"{100 * min(known):.0f}–{100 * max(known):.0f}%" if known else "?"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True, help="the python of the install before the change")
    ap.add_argument("--after", default=sys.executable, help="the python of the install after (default: this one)")
    ap.add_argument("--resolutions", nargs="+", default=["coarse", "default", "fine"])
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--start-time", type=float, default=1.15)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--before-threads", type=int, default=None, help="numba threads of the before side (--threads)")
    ap.add_argument("--after-threads", type=int, default=None, help="numba threads of the after side (--threads)")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/frame_cost_paired.json"))
    args = ap.parse_args(argv)
    sides = {"before": args.before, "after": args.after}
    threads = {
        "before": args.threads if args.before_threads is None else args.before_threads,
        "after": args.threads if args.after_threads is None else args.after_threads,
    }
    for name, python in sides.items():  # warm-up: kernels compiled or loaded
        run(python, "coarse", 1, args.start_time, threads[name])
    rows = []
    for resolution in args.resolutions:
        times: dict[str, list[float]] = {"before": [], "after": []}
        with_output: dict[str, list[float]] = {"before": [], "after": []}
        loads: list[float] = []
        steal: list[float | None] = []
        skip = False
        for k in range(args.repeats):
            order = ("before", "after") if k % 2 == 0 else ("after", "before")
            for name in order:
                loads.append(os.getloadavg()[0])
                ticks = cpu_ticks()
                t = run(sides[name], resolution, args.frames, args.start_time, threads[name])
                steal.append(steal_share(ticks, cpu_ticks()))
                if t is None:
                    skip = True
                    break
                times[name].append(t[0])
                with_output[name].append(t[1])
            if skip:
                break
        if skip:
            print(f"{resolution}: not known to one side, left out")
            continue
        ratios = [b / a for b, a in zip(times["before"], times["after"], strict=True)]
        ratios_out = [b / a for b, a in zip(with_output["before"], with_output["after"], strict=True)]
        row = {
            "resolution": resolution,
            "before_s_per_frame": statistics.median(times["before"]),
            "after_s_per_frame": statistics.median(times["after"]),
            "speedup_median_of_ratios": statistics.median(ratios),
            "before_with_output_s_per_frame": statistics.median(with_output["before"]),
            "after_with_output_s_per_frame": statistics.median(with_output["after"]),
            "speedup_with_output_median_of_ratios": statistics.median(ratios_out),
            "runs": times,
            "runs_with_output": with_output,
            "load_average": loads,
            "steal_share": steal,
        }
        rows.append(row)
        print(
            f"{resolution}: before {row['before_s_per_frame']:.2f} s/frame, after {row['after_s_per_frame']:.2f} "
            f"s/frame, ×{row['speedup_median_of_ratios']:.2f}; "
            f"with output {row['before_with_output_s_per_frame']:.2f} → "
            f"{row['after_with_output_s_per_frame']:.2f}, ×{row['speedup_with_output_median_of_ratios']:.2f} "
            f"(load {min(loads):.1f}–{max(loads):.1f}, stolen {_share(steal)})"
        )
    result = {
        "frames": args.frames,
        "start_time": args.start_time,
        "repeats": args.repeats,
        "threads": threads,
        "cpus": os.cpu_count(),
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, result, indent=1)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
