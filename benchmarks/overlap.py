"""The overlapped frame loop against the sequential one, in one process (run on demand).

    python benchmarks/overlap.py [--resolutions default fine production] [--frames 8] [--repeats 3]
                                 [--out benchmarks/results/overlap.json]

Runs the flagship through the run layer (VTU frames and report, no pictures) from the landing (1.15
s) for ``frames`` frames at each resolution, with ``skinsim.simulate.PIPELINE`` on (the flesh's frame
k + 1 on a thread of its own while the skin takes frame k and the run layer writes it) and off (the
layers in turn), alternating which goes first between repeats; the first frame of every run (the
overlap has nothing to overlap it with yet) is left out. Per run: the frame loop's seconds per frame
(the time the run layer waits for a frame) and with the output (its writing); medians over the
repeats, their ratio (and the same over every frame, the first included: ``frame_cost.py``'s
window), the load average before every run, and whether the two runs' last states are
equal bit for bit (they must be: the overlap changes no number). One process, side by side: the
machine's minute-to-minute drift moves both alike.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from skinsim.io import write_json

SIDES = ("sequential", "overlapped")
RESOLUTIONS = ("default", "fine", "production")  # where the loop overlaps the layers (coarse: it does not)


def run_once(resolution: str, frames: int, overlapped: bool) -> dict:
    """One run through the run layer; per frame (after the first) its wait and its output."""
    import skinsim.simulate as simulate_module
    from skinsim.cases import resolve_case
    from skinsim.rundir import read_report
    from skinsim.runner import run_case

    case = resolve_case("flagship")
    kept = simulate_module.PIPELINE
    simulate_module.PIPELINE = overlapped
    load = os.getloadavg()[0]
    try:
        with tempfile.TemporaryDirectory(prefix="overlap_") as tmp:
            t0 = time.perf_counter()
            result = run_case(
                case,
                {"resolution": resolution, "start_time": 1.15, "frames": frames},
                out_dir=Path(tmp) / "run",
                render=False,
                progress=None,
                name="flagship",
            )
            total = time.perf_counter() - t0
            report = read_report(Path(tmp) / "run")
    finally:
        simulate_module.PIPELINE = kept
    if result.status != "complete" and not (result.message or "").startswith("check "):
        raise SystemExit(f"{resolution}: the run ended {result.status}: {result.message}")
    seconds = report.get("seconds", {})
    done = max(1, len(report["frames"]))
    output = sum(seconds.get(k, 0.0) for k in ("write", "report", "checkpoint")) / done
    walls = [f["wall_seconds"] for f in report["frames"]]
    last = result.frames[-1]
    return {
        "load_before": load,
        "frame_loop_s": statistics.fmean(walls[1:]),
        "with_output_s": statistics.fmean(walls[1:]) + output,
        # every frame, the first included: frame_cost.py's window and mean
        "frame_loop_all_s": statistics.fmean(walls),
        "with_output_all_s": statistics.fmean(walls) + output,
        "run_s": total,
        "last": {layer: getattr(last, layer).x.copy() for layer in ("flesh", "skin")},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolutions", nargs="+", default=["default", "fine", "production"], choices=RESOLUTIONS)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/overlap.json"))
    args = ap.parse_args(argv)
    if args.frames < 2 or args.repeats < 1:
        ap.error("--frames must be >= 2 (the first is left out) and --repeats >= 1")
    from skinsim.bench.machine import machine

    args.out.parent.mkdir(parents=True, exist_ok=True)  # before minutes of runs, not after them
    run_once("coarse", 2, True)  # the kernels compiled or loaded
    rows = []
    for resolution in args.resolutions:
        runs: dict = {side: [] for side in SIDES}
        same = True
        for k in range(args.repeats):
            order = SIDES if k % 2 == 0 else SIDES[::-1]
            pair = {}
            for side in order:
                pair[side] = run_once(resolution, args.frames, side == "overlapped")
                runs[side].append({key: v for key, v in pair[side].items() if key != "last"})
            same = same and all(
                np.array_equal(pair["sequential"]["last"][layer], pair["overlapped"]["last"][layer])
                for layer in ("flesh", "skin")
            )
        row = {"resolution": resolution, "bit_identical": bool(same), "runs": runs}
        for key in ("frame_loop_s", "with_output_s", "frame_loop_all_s", "with_output_all_s"):
            a, b = (statistics.median(r[key] for r in runs[side]) for side in SIDES)
            row[key] = {"sequential": a, "overlapped": b, "speedup": a / b}
        row["load"] = [r["load_before"] for side in SIDES for r in runs[side]]
        rows.append(row)
        f, o, fa, oa = (row[k] for k in ("frame_loop_s", "with_output_s", "frame_loop_all_s", "with_output_all_s"))
        print(
            f"{resolution:10s} after the first frame: frame loop {f['sequential']:.3f} → {f['overlapped']:.3f} s/frame "
            f"(×{f['speedup']:.2f}), with output {o['sequential']:.3f} → {o['overlapped']:.3f} (×{o['speedup']:.2f}); "
            f"every frame: {fa['sequential']:.3f} → {fa['overlapped']:.3f} (×{fa['speedup']:.2f}), with output "
            f"{oa['sequential']:.3f} → {oa['overlapped']:.3f} (×{oa['speedup']:.2f}); bit-identical {same}, "
            f"load {min(row['load']):.1f}–{max(row['load']):.1f}",
            flush=True,
        )
    write_json(
        args.out,
        {
            "what": "the overlapped frame loop against the sequential one (benchmarks/overlap.py)",
            "frames": args.frames,
            "repeats": args.repeats,
            "machine": machine(),
            "rows": rows,
        },
    )
    print(f"wrote {args.out}")
    return 0 if all(r["bit_identical"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
