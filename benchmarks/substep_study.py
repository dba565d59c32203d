"""The step study: how large the flagship's Courant number and strain-rate cap may be (run on demand).

    python benchmarks/substep_study.py [--cfl 0.5 0.7 1.0] [--strain 0.02 0.05 0.2]
                                       [--speeds 1 2 4] [--resolution coarse] [--workers 2]
                                       [--out benchmarks/results] [--figure docs/img/bench/substep_study.png]
                                       [--replot]

The adaptive substep of both layers is ``dt = min(cfl · h_e / c_e, ε_max / |ε̇_e|)`` over the
elements (``skinsim.model.base.LayerBase.stable_dt``; the flagship's ``cfl`` and ``max_strain_step``
parameters, defaults 0.5 and 0.02). Two scans per speed-up (1×, 2×, 4×, the whole motion as in the
bench's flagship stability study: 66, 33 and 17 frames): the Courant number at the default strain cap,
and the strain cap at the default Courant number. Every cell runs the flagship (``biphasic``,
hybrid) through the run layer into a temporary directory and is classified by the bench's own
stability check (``skinsim.bench.metrics.outcome`` on the cell's summary row, with the bounds of
the bench's ``flagship`` stability study: flesh stretch 2, skin stretch 1.5, no inversion, no NaN):
``stable``, ``over-stretched``, ``inverted`` or ``diverged``. Beside each: substeps per frame (flesh,
skin), what limited them (``step_limits``) and the simulate seconds (noisy on a shared machine).

Writes ``substep_study.json`` to ``--out`` (the cells, and per speed and parameter the largest value
tried that stayed stable with every smaller one) and the chart to ``--figure``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from skinsim.atomic import atomic_open

SPEEDS = {1.0: 66, 2.0: 33, 4.0: 17}  # the bench's _FLAGSHIP_SPEEDS: the whole motion at each speed
DEFAULTS = {"cfl": 0.5, "max_strain_step": 0.02}


def _bounds() -> dict:
    """The bounds of the bench's flagship stability study (skinsim.bench.studies.FULL)."""
    from skinsim.bench.studies import FULL

    study = next(s for s in FULL["stability"] if s.name == "flagship")
    return {"stretch_bound": study.stretch_bound, "skin_stretch_bound": study.skin_stretch_bound}


def run_cell(cell: dict) -> dict:
    """One cell: the flagship at ``cell`` (speed, frames, cfl, max_strain_step, resolution)."""
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from skinsim.bench.metrics import OUTCOMES, outcome
    from skinsim.cases import resolve_case
    from skinsim.rundir import read_report
    from skinsim.runner import run_case
    from skinsim.sweep.summary import summary_row

    bounds = _bounds()
    overrides = {k: cell[k] for k in ("resolution", "speed", "frames", "cfl", "max_strain_step")}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="substep_study_") as tmp:
        run_dir = Path(tmp) / "run"
        try:
            run_case(resolve_case("flagship"), overrides, out_dir=run_dir, render=False, progress=None, name="flagship")
            report = read_report(run_dir)
            error = None
        except Exception as err:  # a cell that cannot even run is a diverged cell
            report, error = None, f"{type(err).__name__}: {err}"
        row = summary_row("cell", overrides, report, error=error)
        frames = (report or {}).get("frames", [])
    label, reason = outcome(row, "flesh", bounds["stretch_bound"])
    skin_label, skin_reason = outcome(row, "skin", bounds["skin_stretch_bound"])
    if OUTCOMES.index(skin_label) > OUTCOMES.index(label):
        label, reason = skin_label, "skin: " + skin_reason
    limits: dict = {"flesh": {}, "skin": {}}
    for f in frames:
        for layer in limits:
            for k, n in f.get(layer, {}).get("step_limits", {}).items():
                limits[layer][k] = limits[layer].get(k, 0) + n
    done = max(1, len(frames))
    return {
        **cell,
        "outcome": label,
        "reason": reason,
        "max_stretch_flesh": row.get("max_stretch.flesh"),
        "max_stretch_skin": row.get("max_stretch.skin"),
        "min_J_flesh": row.get("min_J.flesh"),
        "frames_completed": len(frames),
        "substeps_per_frame": {layer: (row.get(f"substeps.{layer}") or 0) / done for layer in ("flesh", "skin")},
        "step_limits": limits,
        "simulate_seconds": row.get("simulate_seconds"),
        "wall_seconds": time.perf_counter() - t0,
        "load": list(os.getloadavg()),
    }


def cells(cfls, strains, speeds, resolution: str) -> list[dict]:
    out, seen = [], set()
    for speed in speeds:
        for param, values in (("cfl", cfls), ("max_strain_step", strains)):
            for v in values:
                point = {**DEFAULTS, param: float(v)}
                key = (speed, point["cfl"], point["max_strain_step"])
                if key in seen:
                    continue
                seen.add(key)
                out.append({"resolution": resolution, "speed": speed, "frames": SPEEDS[speed], **point})
    return out


def largest_stable(rows: list[dict], speeds) -> dict:
    """Per speed and parameter: the largest value tried that stayed stable together with every smaller
    one (the other parameter at its default)."""
    out: dict = {}
    for speed in speeds:
        for param, other in (("cfl", "max_strain_step"), ("max_strain_step", "cfl")):
            scan = sorted(
                (r for r in rows if r["speed"] == speed and r[other] == DEFAULTS[other]), key=lambda r: r[param]
            )
            best = None
            for r in scan:
                if r["outcome"] != "stable":
                    break
                best = r[param]
            out.setdefault(str(speed), {})[param] = best
    return out


def write_chart(rows: list[dict], path: Path) -> None:
    """Per scan (columns): flesh substeps per frame (top) and flesh max stretch against its bound
    (bottom), a line per speed, each cell coloured by its outcome."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"stable": "tab:green", "over-stretched": "tab:orange", "inverted": "tab:red", "diverged": "black"}
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex="col")
    scans = (
        ("cfl", "max_strain_step", "Courant number (strain cap 0.02)"),
        ("max_strain_step", "cfl", "strain cap (cfl 0.5)"),
    )
    measures = (
        (lambda r: r["substeps_per_frame"]["flesh"], "flesh substeps per frame"),
        (lambda r: r["max_stretch_flesh"] or float("nan"), "flesh max stretch (bound dashed)"),
    )
    for col, (param, other, label) in enumerate(scans):
        for row_i, (value, ylabel) in enumerate(measures):
            ax = axes[row_i, col]
            for speed in sorted({r["speed"] for r in rows}):
                scan = sorted(
                    (r for r in rows if r["speed"] == speed and r[other] == DEFAULTS[other]), key=lambda r: r[param]
                )
                xs, ys = [r[param] for r in scan], [value(r) for r in scan]
                ax.plot(xs, ys, "-", color="grey", lw=0.8)
                ax.scatter(xs, ys, c=[colours.get(r["outcome"], "grey") for r in scan], zorder=3)
                if xs:
                    ax.annotate(f"{speed:g}×", (xs[-1], ys[-1]), textcoords="offset points", xytext=(4, 2), fontsize=8)
            ax.set_ylabel(ylabel)
            if row_i == 0:
                ax.set_yscale("log")
            else:
                ax.axhline(_bounds()["stretch_bound"], color="tab:red", lw=0.8, ls="--")
                ax.set_xlabel(label)
    handles = [plt.Line2D([], [], marker="o", ls="", color=c, label=k) for k, c in colours.items()]
    axes[0, 1].legend(handles=handles, fontsize=8)
    fig.suptitle("flagship (coarse): the step against the stability bounds, at 1×, 2×, 4×")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(rows: list[dict]) -> str:
    lines = [
        "| speed | cfl | strain cap | outcome | flesh stretch | skin stretch | min J | substeps/frame flesh / skin | "
        "flesh limits |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: (r["speed"], r["cfl"], r["max_strain_step"])):
        lim = r["step_limits"]["flesh"]
        total = max(1, sum(lim.values()))
        limits = ", ".join(f"{k} {100 * n / total:.0f}%" for k, n in sorted(lim.items(), key=lambda kv: -kv[1]))
        fmt = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
        lines.append(
            f"| {r['speed']:g}× | {r['cfl']:g} | {r['max_strain_step']:g} | {r['outcome']} | "
            f"{fmt(r['max_stretch_flesh'])} | {fmt(r['max_stretch_skin'])} | {fmt(r['min_J_flesh'])} | "
            f"{r['substeps_per_frame']['flesh']:.0f} / {r['substeps_per_frame']['skin']:.0f} | {limits} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cfl", nargs="+", type=float, default=[0.5, 0.7, 1.0])
    parser.add_argument("--strain", nargs="+", type=float, default=[0.02, 0.05, 0.2])
    parser.add_argument("--speeds", nargs="+", type=float, default=[1.0, 2.0, 4.0], choices=list(SPEEDS))
    parser.add_argument("--resolution", default="coarse")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--figure", default="docs/img/bench/substep_study.png")
    parser.add_argument("--replot", action="store_true", help="the chart and the table again from --out's JSON")
    args = parser.parse_args(argv)
    if args.replot:  # also what a study cut short has: its JSON is written after every cell
        done = json.loads((Path(args.out) / "substep_study.json").read_text())["cells"]
        write_chart(done, Path(args.figure))
        print(markdown(done))
        print(json.dumps(largest_stable(done, sorted({r["speed"] for r in done}))))
        return 0
    # The fastest motion first: its runs are the shortest, and a study cut short keeps them.
    todo = cells(args.cfl, args.strain, sorted(args.speeds, reverse=True), args.resolution)
    rows: list[dict] = []
    from skinsim.bench.machine import machine

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = machine()

    def write() -> dict:  # after every cell: a study cut short keeps what it ran
        data = {
            "what": "the flagship's Courant number and strain-rate cap against the bench's stability bounds "
            "(benchmarks/substep_study.py)",
            "resolution": args.resolution,
            "defaults": DEFAULTS,
            "bounds": _bounds(),
            "cells_planned": len(todo),
            "largest_stable": largest_stable(rows, args.speeds),
            "machine": {"start": started, "end": machine()},
            "cells": rows,
        }
        with atomic_open(out / "substep_study.json") as fh:  # whole or not at all
            fh.write(json.dumps(data, indent=1))
        return data

    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        for row in pool.map(run_cell, todo):
            print(
                f"speed {row['speed']:g} cfl {row['cfl']:g} strain {row['max_strain_step']:g}: {row['outcome']} "
                f"{row['reason']} ({row['wall_seconds']:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
            rows.append(row)
            write()
    write_chart(rows, Path(args.figure))
    print(markdown(rows))
    print(json.dumps(largest_stable(rows, args.speeds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
