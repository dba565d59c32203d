"""The step study: how large the flagship's Courant numbers and strain-rate cap may be (run on demand).

    python benchmarks/substep_study.py [--cfl 0.5 0.7 1.0] [--strain 0.02 0.05 0.2] [--skin-cfl 0.5 0.7 1.0]
                                       [--speeds 1 2 4] [--resolution coarse] [--workers 2]
                                       [--grid] [--base cfl=0.5 skin_cfl=0.5 max_strain_step=0.02]
                                       [--name substep_study] [--out benchmarks/results]
                                       [--figure docs/img/bench/substep_study.png] [--replot]

The adaptive substep of both layers is ``dt = min(cfl · h_e / c_e, ε_max / |ε̇_e|)`` over the
elements (``skinsim.model.base.LayerBase.stable_dt``; the flagship's ``cfl`` for the flesh,
``skin_cfl`` for the skin and ``max_strain_step`` for both: defaults 0.6, 0.5 and 0.02 since this
study; the scans' ``--base`` is the values before it, 0.5, 0.5 and 0.02; every cell passes all three). Without
``--grid``: one scan per parameter and speed-up (1×, 2×, 4×, the whole motion as in the bench's
flagship stability study: 66, 33 and 17 frames), each parameter's values with the others at
``--base``. With ``--grid``: every (cfl, max_strain_step) pair of ``--cfl`` × ``--strain`` at each
speed (``skin_cfl`` at ``--base``). Every cell runs the flagship (``biphasic``, hybrid) through the
run layer into a temporary directory and is classified by the bench's own stability check
(``skinsim.bench.metrics.outcome`` on the cell's summary row, with the bounds of the bench's
``flagship`` stability study: flesh stretch 2, skin stretch 1.5, no inversion, no NaN): ``stable``,
``over-stretched``, ``inverted`` or ``diverged``. Beside each: substeps per frame (flesh, skin), what
limited them (``step_limits``), the simulate seconds (noisy on a shared machine) and per frame the
flesh's max stretch and ballistic energy and the skin's max stretch (is a failure a growing energy,
or one frame's peak?).

Writes ``<name>.json`` to ``--out`` (the cells, and per speed and parameter the largest value tried
that stayed stable with every smaller one) and the chart to ``--figure``.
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

# the bench's FLAGSHIP_SPEEDS, not imported: skinsim loads in the workers, after NUMBA_NUM_THREADS
SPEEDS = {1.0: 66, 2.0: 33, 4.0: 17}
DEFAULTS = {"cfl": 0.5, "skin_cfl": 0.5, "max_strain_step": 0.02}  # the scans' base: the values before the study
PARAMS = ("cfl", "skin_cfl", "max_strain_step")


def _bounds() -> dict:
    """The bounds of the bench's flagship stability study (skinsim.bench.studies.FULL)."""
    from skinsim.bench.studies import FULL

    study = next(s for s in FULL["stability"] if s.name == "flagship")
    return {"stretch_bound": study.stretch_bound, "skin_stretch_bound": study.skin_stretch_bound}


def run_cell(cell: dict) -> dict:
    """One cell: the flagship at ``cell`` (speed, frames, cfl, skin_cfl, max_strain_step, resolution)."""
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from skinsim.bench.metrics import OUTCOMES, outcome
    from skinsim.cases import resolve_case
    from skinsim.rundir import read_report
    from skinsim.runner import run_case
    from skinsim.sweep.summary import summary_row

    bounds = _bounds()
    overrides = {k: cell[k] for k in ("resolution", "speed", "frames", *PARAMS)}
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
        "per_frame": {
            "max_stretch_flesh": [f.get("flesh", {}).get("max_stretch") for f in frames],
            "ballistic_energy_flesh": [f.get("flesh", {}).get("ballistic_energy") for f in frames],
            "max_stretch_skin": [f.get("skin", {}).get("max_stretch") for f in frames],
            "substeps_flesh": [f.get("flesh", {}).get("substeps") for f in frames],
        },
        "simulate_seconds": row.get("simulate_seconds"),
        "wall_seconds": time.perf_counter() - t0,
        "load": list(os.getloadavg()),
    }


def skin_slide_errors(values, resolution: str = "coarse", frames: int = 12, reference_dt: float = 1.0e-4) -> list:
    """The skin_slide case (skin only) at each skin Courant number of ``values``: its skin's largest and
    RMS vertex distance (mm) over ``frames`` frames from its hybrid reference at ``dt_max =
    reference_dt`` (the speed study's reference), the skin substeps per frame and the largest stretch.
    The case has no Courant-number parameter of its own: ``SkinModel.cfl`` is set on the built scene."""
    import numpy as np

    from skinsim.cases.tutorial import skin_slide
    from skinsim.simulate import simulate

    def run(cfl: float, dt_max: float | None):
        scene = skin_slide.build(skin_slide.Params(resolution=resolution, frames=frames))
        scene.skin.cfl = float(cfl)
        out = list(simulate(scene, dt_max=dt_max))
        return [f.skin.x.copy() for f in out], out

    ref, _ = run(0.5, reference_dt)
    rows = []
    for v in values:
        xs, out = run(v, None)
        d = np.array([np.linalg.norm(x - r, axis=0) for x, r in zip(xs, ref, strict=True)])
        rows.append(
            {
                "skin_cfl": float(v),
                "position_max_mm": 1e3 * float(d.max()),
                "position_rms_mm": 1e3 * float(np.sqrt(np.mean(d**2))),
                "substeps_per_frame": float(np.mean([f.stats["skin"]["substeps"] for f in out])),
                "max_stretch": float(max(f.stats["skin"]["max_stretch"] for f in out)),
                "frames": frames,
                "reference_dt_max": reference_dt,
                "resolution": resolution,
                "load": list(os.getloadavg()),
            }
        )
        print(f"skin_slide skin_cfl {v:g}: {rows[-1]}", file=sys.stderr, flush=True)
    return rows


def cells(scans: dict, speeds, resolution: str, base: dict, grid: bool = False) -> list[dict]:
    """The cells: per speed, each parameter of ``scans`` over its values with the others at ``base``;
    with ``grid`` every (cfl, max_strain_step) pair instead."""
    points = []
    if grid:
        points = [{**base, "cfl": c, "max_strain_step": e} for c in scans["cfl"] for e in scans["max_strain_step"]]
    else:
        points = [{**base, param: float(v)} for param, values in scans.items() for v in values]
    out, seen = [], set()
    for speed in speeds:
        for point in points:
            key = (speed, *(point[k] for k in PARAMS))
            if key in seen:
                continue
            seen.add(key)
            out.append({"resolution": resolution, "speed": speed, "frames": SPEEDS[speed], **point})
    return out


def largest_stable(rows: list[dict], speeds, base: dict) -> dict:
    """Per speed and parameter: the largest value tried that stayed stable together with every smaller
    one (the other parameters at ``base``)."""
    out: dict = {}
    for speed in speeds:
        for param in PARAMS:
            others = [k for k in PARAMS if k != param]
            scan = sorted(
                (r for r in rows if r["speed"] == speed and all(r.get(k, DEFAULTS[k]) == base[k] for k in others)),
                key=lambda r: r[param],
            )
            best = None
            for r in scan:
                if r["outcome"] != "stable":
                    break
                best = r[param]
            out.setdefault(str(speed), {})[param] = best
    return out


def _varied(rows: list[dict]) -> list[str]:
    return [k for k in PARAMS if len({r.get(k, DEFAULTS[k]) for r in rows}) > 1]


def write_chart(rows: list[dict], path: Path) -> None:
    """Per varied parameter (columns): the flesh's (or, for ``skin_cfl``, the skin's) max stretch against
    its bound, a line per speed (grid: per speed and cfl) over the cells, coloured by outcome; the last
    column: the flesh's (skin scan: the skin's) max stretch frame by frame of every 4× cell."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"stable": "tab:green", "over-stretched": "tab:orange", "inverted": "tab:red", "diverged": "black"}
    bounds = _bounds()
    varied = _varied(rows) or ["cfl"]
    grid = {"cfl", "max_strain_step"} <= set(varied) and len(rows) >= 4 and "skin_cfl" not in varied
    columns = ["max_strain_step"] if grid else varied
    fig, axes = plt.subplots(1, len(columns) + 1, figsize=(4.2 * (len(columns) + 1), 4.2), squeeze=False)
    for ax, param in zip(axes[0], columns, strict=False):
        layer = "skin" if param == "skin_cfl" else "flesh"
        groups: dict = {}
        for r in rows:
            key = (r["speed"], r["cfl"]) if grid else r["speed"]
            others = [k for k in PARAMS if k != param]
            groups.setdefault((key, tuple(r.get(k, DEFAULTS[k]) for k in others)), []).append(r)
        for (key, _), scan in sorted(groups.items(), key=lambda kv: str(kv[0])):
            if len(scan) < 2 and not grid:
                continue
            scan.sort(key=lambda r: r[param])
            xs, ys = [r[param] for r in scan], [r[f"max_stretch_{layer}"] or float("nan") for r in scan]
            ax.plot(xs, ys, "-", color="grey", lw=0.8)
            ax.scatter(xs, ys, c=[colours.get(r["outcome"], "grey") for r in scan], zorder=3)
            label = f"{key[0]:g}×, cfl {key[1]:g}" if grid else f"{key:g}×"
            ax.annotate(label, (xs[-1], ys[-1]), textcoords="offset points", xytext=(4, 2), fontsize=7)
        ax.axhline(bounds[f"{'skin_' if layer == 'skin' else ''}stretch_bound"], color="tab:red", lw=0.8, ls="--")
        ax.set_xlabel(param)
        ax.set_ylabel(f"{layer} max stretch (bound dashed)")
    ax = axes[0, -1]
    layer = "skin" if columns == ["skin_cfl"] else "flesh"
    for r in sorted((r for r in rows if r["speed"] == 4.0), key=lambda r: tuple(r[k] for k in PARAMS)):
        series = [v if v is not None else float("nan") for v in r.get("per_frame", {}).get(f"max_stretch_{layer}", [])]
        label = " ".join(f"{k} {r[k]:g}" for k in (_varied(rows) or ["cfl"]))
        ax.plot(range(len(series)), series, lw=0.9, label=label)
    ax.axhline(bounds[f"{'skin_' if layer == 'skin' else ''}stretch_bound"], color="tab:red", lw=0.8, ls="--")
    ax.set_xlabel("frame (4×)")
    ax.set_ylabel(f"{layer} max stretch")
    ax.legend(fontsize=6)
    handles = [plt.Line2D([], [], marker="o", ls="", color=c, label=k) for k, c in colours.items()]
    axes[0, 0].legend(handles=handles, fontsize=7)
    fig.suptitle("flagship (coarse): the step against the stability bounds, at 1×, 2×, 4×")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(rows: list[dict]) -> str:
    lines = [
        "| speed | cfl | skin cfl | strain cap | outcome | flesh stretch | skin stretch | min J | "
        "substeps/frame flesh / skin | flesh limits | skin limits |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def shares(lim: dict) -> str:
        total = max(1, sum(lim.values()))
        return ", ".join(f"{k} {100 * n / total:.0f}%" for k, n in sorted(lim.items(), key=lambda kv: -kv[1]))

    fmt = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
    for r in sorted(rows, key=lambda r: (r["speed"], *(r.get(k, DEFAULTS[k]) for k in PARAMS))):
        lines.append(
            f"| {r['speed']:g}× | {r['cfl']:g} | {r.get('skin_cfl', r['cfl']):g} | {r['max_strain_step']:g} | "
            f"{r['outcome']} | {fmt(r['max_stretch_flesh'])} | {fmt(r['max_stretch_skin'])} | "
            f"{fmt(r['min_J_flesh'])} | {r['substeps_per_frame']['flesh']:.0f} / "
            f"{r['substeps_per_frame']['skin']:.0f} | "
            f"{shares(r['step_limits']['flesh'])} | {shares(r['step_limits']['skin'])} |"
        )
    return "\n".join(lines)


def _base(items: list[str]) -> dict:
    base = dict(DEFAULTS)
    for item in items:
        key, _, value = item.partition("=")
        if key not in PARAMS:
            raise SystemExit(f"--base: expected one of {PARAMS}, got {key!r}")
        base[key] = float(value)
    return base


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cfl", nargs="*", type=float, default=[0.5, 0.7, 1.0])
    parser.add_argument("--strain", nargs="*", type=float, default=[0.02, 0.05, 0.2])
    parser.add_argument("--skin-cfl", nargs="*", type=float, default=[])
    parser.add_argument("--speeds", nargs="+", type=float, default=[1.0, 2.0, 4.0], choices=list(SPEEDS))
    parser.add_argument("--resolution", default="coarse")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--grid", action="store_true", help="every (cfl, strain) pair instead of one scan each")
    parser.add_argument("--base", nargs="*", default=[], help="the other parameters' values, e.g. cfl=0.6")
    parser.add_argument("--name", default="substep_study", help="the JSON's name in --out")
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--figure", default="docs/img/bench/substep_study.png")
    parser.add_argument("--replot", action="store_true", help="the chart and the table again from --out's JSON")
    parser.add_argument("--skin-slide", action="store_true", help="skin_slide's error at each --skin-cfl instead")
    args = parser.parse_args(argv)
    base = _base(args.base)
    out = Path(args.out)
    if args.skin_slide:
        rows_ss = skin_slide_errors(args.skin_cfl or [0.5], args.resolution)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_open(out / f"{args.name}.json") as fh:
            fh.write(json.dumps({"what": skin_slide_errors.__doc__.split("\n")[0], "rows": rows_ss}, indent=1))
        return 0
    if args.replot:  # also what a study cut short has: its JSON is written after every cell
        data = json.loads((out / f"{args.name}.json").read_text())
        done = data["cells"]
        write_chart(done, Path(args.figure))
        print(markdown(done))
        print(json.dumps(largest_stable(done, sorted({r["speed"] for r in done}), data.get("base", base))))
        return 0
    scans = {"cfl": args.cfl, "skin_cfl": args.skin_cfl, "max_strain_step": args.strain}
    # The fastest motion first: its runs are the shortest, and a study cut short keeps them.
    todo = cells(scans, sorted(args.speeds, reverse=True), args.resolution, base, grid=args.grid)
    rows: list[dict] = []
    from skinsim.bench.machine import machine

    out.mkdir(parents=True, exist_ok=True)
    started = machine()

    def write() -> dict:  # after every cell: a study cut short keeps what it ran
        data = {
            "what": "the flagship's Courant numbers and strain-rate cap against the bench's stability bounds "
            "(benchmarks/substep_study.py)",
            "command": sys.argv,
            "resolution": args.resolution,
            "defaults": DEFAULTS,
            "base": base,
            "grid": args.grid,
            "bounds": _bounds(),
            "cells_planned": len(todo),
            "largest_stable": largest_stable(rows, args.speeds, base),
            "machine": {"start": started, "end": machine()},
            "cells": rows,
        }
        with atomic_open(out / f"{args.name}.json") as fh:  # whole or not at all
            fh.write(json.dumps(data, indent=1))
        return data

    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        for row in pool.map(run_cell, todo):
            print(
                f"speed {row['speed']:g} cfl {row['cfl']:g} skin_cfl {row['skin_cfl']:g} "
                f"strain {row['max_strain_step']:g}: {row['outcome']} {row['reason']} ({row['wall_seconds']:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
            rows.append(row)
            write()
    write_chart(rows, Path(args.figure))
    print(markdown(rows))
    print(json.dumps(largest_stable(rows, args.speeds, base)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
