"""Seconds per frame of the flagship at each resolution, and where they go (run on demand).

    python benchmarks/frame_cost.py [--resolutions coarse default fine production] [--frames 3]
                                    [--start-time 1.15] [--threads 1] [--repeats 1]
                                    [--out benchmarks/results] [--figure docs/img/bench/frame_cost.png]
                                    [--replot] [--sleep]

Each resolution runs the flagship (its defaults, the hybrid integrator) through the run layer
(``skinsim.runner.run_case``, VTU frames, no pictures) into a temporary run directory for
``--frames`` frames from ``--start-time`` (s of the motion; the default 1.15 s is the landing, the
window the tests simulate, where the stiff phase and the strain-rate cap shorten the step), after a
one-frame warm-up at ``coarse`` that compiles (or loads) the kernels. Per frame it reads the frame's
record (``frames.jsonl``): its wall time, its phases per layer (``skinsim.simulate.phase_seconds``:
force and step size, which are one element pass; retarget; damping and update; the skin's tracking
passes; rebinding; the measures), its substeps and what limited them (``step_limits``: ``cfl``,
``strain_rate``, ``bending``, ``dt_max``, ``frame_end``), and from the report the output (frames
written, report, checkpoint) per frame. The phases are means over the frames (so they add up to the
mean seconds per frame; ``other`` is what no timer covers) where the layers take turns; where the
frame loop overlaps them (``skinsim.simulate``'s ``pipeline``: the flesh's next frame beside the
skin's frame and the output, from ``default`` up) the phases add up to more than the frame, by
``overlapped`` (the chart then shows each phase's share of their sum); the JSON has the median too. With
``--repeats`` > 1 the resolutions are interleaved (a, b, a, b, ...), each repeat's median beside
its load average (``os.getloadavg``):
the machine is shared, so compare numbers of one run of this script only.

``--sleep`` instead runs each resolution with the flagship's ``sleep`` off and on (interleaved, in
this process) and writes ``frame_cost_sleep.json``: per frame the share of the active tets asleep,
the largest node distance between the two runs and the seconds of each.

Writes ``frame_cost.json`` to ``--out`` and a chart (stacked phases per resolution, seconds per
frame) to ``--figure``. Issue 15's target: ``production`` at ≤ 2 s per frame on 2 cores (goal 0.5 s).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from skinsim.atomic import atomic_open

RESOLUTIONS = ("coarse", "default", "fine", "production")
#: The chart's phases, flesh then skin, and the run layer's output.
PHASES = (
    ("flesh", "force_and_step", "flesh: force + step size"),
    ("flesh", "control", "flesh: the rig at each substep"),
    ("flesh", "retarget", "flesh: retarget"),
    ("flesh", "damping_update", "flesh: damping + update"),
    ("flesh", "measure", "flesh: measures"),
    ("flesh", "sleep", "flesh: sleeping regions"),
    ("skin", "force_and_step", "skin: force + step size"),
    ("skin", "control", "skin: its target at each substep"),
    ("skin", "retarget", "skin: retarget"),
    ("skin", "damping_update", "skin: damping + update"),
    ("skin", "tracking", "skin: tracking passes"),
    ("skin", "rebind", "skin: rebinding"),
    ("skin", "measure", "skin: measures"),
    (None, "output", "output (frames, report, checkpoint)"),
    (None, "other", "other (the loop, untimed)"),
)


def run_once(resolution: str, frames: int, start_time: float, overrides: dict | None = None) -> dict:
    """One run of the flagship at ``resolution``: per frame its wall time, phases, substeps and limits."""
    from skinsim.bench.machine import cpu_ticks, steal_share
    from skinsim.cases import resolve_case
    from skinsim.rundir import read_report
    from skinsim.runner import run_case

    case = resolve_case("flagship")
    load_before = os.getloadavg()
    ticks = cpu_ticks()
    with tempfile.TemporaryDirectory(prefix="frame_cost_") as tmp:
        result = run_case(
            case,
            {"resolution": resolution, "start_time": start_time, "frames": frames, **(overrides or {})},
            out_dir=Path(tmp) / "run",
            render=False,
            progress=None,
            name="flagship",
        )
        report = read_report(Path(tmp) / "run")
    if result.status != "complete" and not (result.message or "").startswith("check "):
        raise SystemExit(f"{resolution}: the run ended {result.status}: {result.message}")
    seconds = report.get("seconds", {})
    done = max(1, len(report["frames"]))
    output = sum(seconds.get(k, 0.0) for k in ("write", "report", "checkpoint")) / done
    rows = []
    for f in report["frames"]:
        phases = f.get("phases", {})
        row = {
            "frame": f["frame"],
            "wall_seconds": f["wall_seconds"],
            "phases": phases,
            "output": output,
        }
        for layer in ("flesh", "skin"):
            if layer in f:
                row[f"{layer}_substeps"] = f[layer].get("substeps", 0)
                row[f"{layer}_step_limits"] = f[layer].get("step_limits", {})
        rows.append(row)
    return {
        "status": result.status,
        "frames": rows,
        "load_before": list(load_before),
        "load_after": list(os.getloadavg()),
        "steal_share": steal_share(ticks, cpu_ticks()),
        "elements": report.get("active_elements", {}),
    }


def _summary(resolution: str, runs: list[dict], sizes: dict) -> dict:
    """Over the frames of every repeat: seconds per frame (mean and median), the phases' means (they
    add up to the mean; ``other`` is what no timer covers), substeps, step limits."""
    frames = [f for r in runs for f in r["frames"]]
    phase = {}
    for layer, key, _ in PHASES:
        if key == "other":
            continue
        values = [f["output"] if layer is None else f["phases"].get(layer, {}).get(key, 0.0) for f in frames]
        phase[key if layer is None else f"{layer}.{key}"] = statistics.fmean(values)
    mean = statistics.fmean(f["wall_seconds"] + f["output"] for f in frames)
    timed = sum(phase.values())
    phase["other"] = max(0.0, mean - timed)
    overlapped = max(0.0, timed - mean)  # the layers' time at once (the overlapped frame loop)
    limits: dict = {}
    for layer in ("flesh", "skin"):
        total: dict = {}
        for f in frames:
            for k, n in f.get(f"{layer}_step_limits", {}).items():
                total[k] = total.get(k, 0) + n
        limits[layer] = total
    return {
        "resolution": resolution,
        **sizes,
        "seconds_per_frame": mean,
        "seconds_per_frame_median": statistics.median(f["wall_seconds"] + f["output"] for f in frames),
        "simulate_seconds_per_frame": statistics.median(f["wall_seconds"] for f in frames),
        "repeats": [statistics.median(f["wall_seconds"] for f in r["frames"]) for r in runs],
        "load": [r["load_before"] for r in runs],
        "steal_share": [r["steal_share"] for r in runs],
        "phases": phase,
        "overlapped": overlapped,
        "substeps_per_frame": {
            layer: statistics.median(f.get(f"{layer}_substeps", 0) for f in frames) for layer in ("flesh", "skin")
        },
        "step_limits": limits,
        "frames": len(frames) // max(1, len(runs)),
    }


def sleep_study(resolution: str, frames: int, start_time: float, repeats: int = 1) -> dict:
    """The flagship with ``sleep`` off and on (interleaved, ``repeats`` pairs, in this process): per
    frame the share of the active tets asleep, the largest node distance between the two runs (m),
    and the seconds of each (medians over the pairs)."""
    import numpy as np

    from skinsim.cases.tutorial import flagship
    from skinsim.simulate import simulate

    seconds: dict[str, list] = {"off": [], "on": []}
    positions: dict[str, list] = {}
    share: list = []
    for _ in range(repeats):
        for sleep in ("off", "on"):
            scene = flagship.build(
                flagship.Params(resolution=resolution, start_time=start_time, frames=frames, sleep=sleep)
            )
            walls, xs, shares = [], [], []
            t0 = time.perf_counter()
            for frame in simulate(scene):
                walls.append(time.perf_counter() - t0)
                xs.append(frame.flesh.x.copy())
                shares.append(frame.stats["flesh"].get("sleep", {}).get("asleep_share", 0.0))
                t0 = time.perf_counter()
            seconds[sleep].append(walls)
            positions[sleep], share = xs, (shares if sleep == "on" else share)
    distance = [
        float(np.linalg.norm(a - b, axis=0).max()) for a, b in zip(positions["off"], positions["on"], strict=True)
    ]
    per_frame = {k: [statistics.median(r[i] for r in v) for i in range(frames)] for k, v in seconds.items()}
    return {
        "resolution": resolution,
        "start_time": start_time,
        "frames": frames,
        "asleep_share": share,
        "max_node_distance": distance,
        "seconds_per_frame": per_frame,
        "seconds": {k: sum(v) for k, v in per_frame.items()},
        "load": list(os.getloadavg()),
    }


def sizes_of(resolution: str) -> dict:
    from skinsim.cases.tutorial import flagship

    scene = flagship.build(flagship.Params(resolution=resolution, frames=1))
    return {
        "flesh_tets": int(scene.flesh.tets.shape[1]),
        "flesh_active": int(scene.flesh.n_active_elements),
        "skin_triangles": int(scene.skin.triangles.shape[1]),
    }


def write_chart(rows: list[dict], path: Path) -> None:
    """Two panels: seconds per frame (log scale, one bar per resolution) and where they go (each phase's
    share of the frame, stacked to 100%: a stacked bar on a log axis would hide the small phases)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_total, ax) = plt.subplots(1, 2, figsize=(11, 4.8), gridspec_kw={"width_ratios": [1, 2.2]})
    names = [r["resolution"] for r in rows]
    totals = [r["seconds_per_frame"] for r in rows]
    ax_total.bar(names, totals, color="0.45")
    for i, t in enumerate(totals):
        ax_total.text(i, t, f"{t:.2f} s", ha="center", va="bottom", fontsize=9)
    ax_total.axhline(2.0, color="tab:red", lw=1, ls="--")
    # the target's label on the left, clear of the tallest bars' value labels
    ax_total.text(-0.4, 2.0 * 1.04, "target 2 s", color="tab:red", fontsize=8, ha="left", va="bottom")
    ax_total.set_yscale("log")
    ax_total.set_ylim(min(totals, default=1.0) / 2.0, max(max(totals, default=2.0), 2.0) * 1.6)
    ax_total.set_ylabel("seconds per frame (mean over the frames)")
    ax_total.set_title("seconds per frame")
    bottom = [0.0] * len(rows)
    cmap = plt.get_cmap("tab20")
    for i, (layer, key, label) in enumerate(PHASES):
        name = key if layer is None else f"{layer}.{key}"
        # shares of the phases' sum: the frame itself where the layers take turns, more where they overlap
        values = [100.0 * r["phases"].get(name, 0.0) / sum(r["phases"].values()) for r in rows]
        ax.bar(names, values, bottom=bottom, label=label, color=cmap(i))
        bottom = [b + v for b, v in zip(bottom, values, strict=True)]
    ax.set_ylim(0, 100)
    ax.set_ylabel("share of the phases' time, %")
    ax.set_title("where a frame goes (overlapped layers: of their sum)")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.suptitle("flagship: seconds per frame and their phases")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(rows: list[dict]) -> str:
    """The table of docs/benchmarks.md: seconds per frame and its phases (s/frame), substeps, limits."""
    cols = [
        ("flesh force+step", "flesh.force_and_step"),
        ("flesh rig", "flesh.control"),
        ("flesh retarget", "flesh.retarget"),
        ("flesh damping+update", "flesh.damping_update"),
        ("skin force+step", "skin.force_and_step"),
        ("skin tracking", "skin.tracking"),
        ("skin rebind", "skin.rebind"),
        ("skin retarget", "skin.retarget"),
        ("skin damping+update", "skin.damping_update"),
        ("measures", None),
        ("output", "output"),
        ("other", "other"),
        ("overlapped", "overlapped"),
    ]
    names = ["resolution", "tets (active)", "skin triangles", "s/frame", *(c for c, _ in cols)]
    names += ["substeps flesh / skin", "flesh limits", "skin limits"]
    lines = ["| " + " | ".join(names) + " |", "|" + "---|" * len(names)]

    def limits(lim: dict) -> str:
        total = max(1, sum(lim.values()))
        return ", ".join(f"{k} {100 * n / total:.0f}%" for k, n in sorted(lim.items(), key=lambda kv: -kv[1]))

    for r in rows:
        p = r["phases"]
        values = [
            p.get("flesh.measure", 0.0) + p.get("skin.measure", 0.0)
            if key is None
            else r.get("overlapped", 0.0)
            if key == "overlapped"
            else p.get(key, 0.0)
            for _, key in cols
        ]
        cells = [r["resolution"], f"{r['flesh_tets']:,} ({r['flesh_active']:,})", f"{r['skin_triangles']:,}"]
        cells += [f"{r['seconds_per_frame']:.2f}", *(f"{v:.2f}" for v in values)]
        cells += [f"{r['substeps_per_frame']['flesh']:.0f} / {r['substeps_per_frame']['skin']:.0f}"]
        cells += [limits(r["step_limits"]["flesh"]), limits(r["step_limits"]["skin"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--resolutions", nargs="+", default=list(RESOLUTIONS), choices=RESOLUTIONS)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--start-time", type=float, default=1.15)
    parser.add_argument(
        "--threads", type=int, default=None, help="the element passes' threads (NUMBA_NUM_THREADS; default: the cores)"
    )
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--figure", default="docs/img/bench/frame_cost.png")
    parser.add_argument("--replot", action="store_true", help="summary, chart and table again from --out's JSON")
    parser.add_argument(
        "--sleep", action="store_true", help="instead: sleep off against on per resolution (into frame_cost_sleep.json)"
    )
    args = parser.parse_args(argv)
    if args.replot:
        data = json.loads((Path(args.out) / "frame_cost.json").read_text())
        keys = ("flesh_tets", "flesh_active", "skin_triangles")
        sizes = {r["resolution"]: {k: r[k] for k in keys} for r in data["rows"]}
        data["rows"] = [_summary(r, data["runs"][r], sizes[r]) for r in data["runs"]]
        with atomic_open(Path(args.out) / "frame_cost.json") as fh:  # whole or not at all
            fh.write(json.dumps(data, indent=1))
        write_chart(data["rows"], Path(args.figure))
        print(markdown(data["rows"]))
        return 0
    if args.threads is not None and args.threads < 1:
        parser.error(f"--threads: must be >= 1, got {args.threads}")
    if args.threads is not None:
        # the assemblers' thread pools size themselves from NUMBA_NUM_THREADS when numba loads
        # (skinsim.assembly.parallel.default_threads): numba.set_num_threads would not reach them
        if "numba" in sys.modules:
            parser.error("--threads: numba is already imported; run this script as a program")
        os.environ["NUMBA_NUM_THREADS"] = str(args.threads)
    if args.sleep:
        rows = [sleep_study(r, args.frames, args.start_time, args.repeats) for r in args.resolutions]
        Path(args.out).mkdir(parents=True, exist_ok=True)
        with atomic_open(Path(args.out) / "frame_cost_sleep.json") as fh:  # whole or not at all
            fh.write(json.dumps({"rows": rows}, indent=1))
        for r in rows:
            print(json.dumps({k: r[k] for k in ("resolution", "seconds", "load")}))
        return 0
    from skinsim.bench.machine import machine

    run_once("coarse", 1, args.start_time)  # warm-up: the kernels compiled or loaded
    sizes = {r: sizes_of(r) for r in args.resolutions}
    runs: dict[str, list] = {r: [] for r in args.resolutions}
    started = machine()
    for _ in range(args.repeats):  # interleaved: each repeat runs every resolution once
        for r in args.resolutions:
            t0 = time.perf_counter()
            runs[r].append(run_once(r, args.frames, args.start_time))
            print(f"{r}: {time.perf_counter() - t0:.1f} s for {args.frames} frames", file=sys.stderr)
    rows = [_summary(r, runs[r], sizes[r]) for r in args.resolutions]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from skinsim.assembly.parallel import default_threads

    threads = default_threads()  # what the passes ran on
    data = {
        "what": "the flagship's seconds per frame and their phases (benchmarks/frame_cost.py)",
        "frames": args.frames,
        "start_time": args.start_time,
        "threads": threads,
        "machine": {"start": started, "end": machine()},
        "rows": rows,
        "runs": runs,
    }
    with atomic_open(out / "frame_cost.json") as fh:  # whole or not at all
        fh.write(json.dumps(data, indent=1))
    write_chart(rows, Path(args.figure))
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
