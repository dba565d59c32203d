"""What the bench draws and writes: the speed-vs-accuracy chart (log–log time against error, one line
per method), the stability grid (a cell per material × speed-up and method, coloured by outcome),
and the markdown tables and JSON beside them.

Matplotlib is used through its Agg canvas directly (no global backend is switched); every file is
written atomically. Touches only the output directory it is given.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from ..io import atomic_write, write_json
from .metrics import FRAME, OUTCOMES, failing_runs, fmt, method_label, step_cap

__all__ = ["markdown", "speed_chart", "stability_chart", "write_speed", "write_stability", "COLORS"]

#: the colour of each outcome in the stability grid
COLORS = {
    "stable": "#4caf50",
    "off target": "#ffd54f",
    "over-stretched": "#fb8c00",
    "inverted": "#e53935",
    "diverged": "#4a148c",
}


def markdown(rows: Sequence[Mapping], columns: Sequence[tuple[str, str]]) -> str:
    """A markdown table of ``rows`` with ``columns`` ``(key, title)``, cells by :func:`fmt`."""
    head = "| " + " | ".join(title for _, title in columns) + " |"
    rule = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(fmt(r.get(key)) for key, _ in columns) + " |" for r in rows]
    return "\n".join([head, rule, *body])


# ============================================================================================
# speed vs accuracy

SPEED_COLUMNS = (
    ("study", "case"),
    ("resolution", "resolution"),
    ("material", "material"),
    ("method", "method"),
    ("status", "status"),
    ("substeps", "substeps"),
    ("seconds_median", "time (s, median)"),
    ("position_rms_mm", "RMS error (mm)"),
    ("position_max_mm", "max error (mm)"),
    ("offset_mm", "offset (mm)"),
    ("offset_ref_mm", "offset, ref. (mm)"),
    ("ballistic_retained", "ballistic energy / ref."),
)
SPEEDUP_COLUMNS = (
    ("study", "case"),
    ("resolution", "resolution"),
    ("material", "material"),
    ("peer", "implicit peer"),
    ("best", "best peer"),
    ("hybrid_error_mm", "hybrid RMS error (mm)"),
    ("hybrid_seconds", "hybrid time (s)"),
    ("implicit_seconds_at_equal_error", "peer's time at that error (s)"),
    ("bound", ""),
    ("speedup", "speed-up"),
    ("implicit_finest", "peer's finest"),
    ("implicit_finest_error_mm", "its error (mm)"),
)


#: The integrators' names in the chart's legend.
LABELS = {"implicit": "implicit (backward Euler)", "midpoint": "implicit midpoint"}


def speed_chart(rows: Sequence[Mapping], path: Path) -> Path:
    """Log–log time vs RMS position error, a panel per case and variant, a line per method."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    groups: dict = {}
    for r in rows:
        key = (r["study"],) + tuple(r[k] for k in ("resolution", "material") if r.get(k))
        groups.setdefault(key, []).append(r)
    n = len(groups)
    cols = min(n, 3)
    nrows = int(math.ceil(n / cols))
    fig = Figure(figsize=(5.2 * cols, 4.2 * nrows), dpi=90)
    FigureCanvasAgg(fig)
    colors = {"hybrid": "C0", "implicit": "C3", "midpoint": "C1", "explicit": "C2"}
    markers = {"hybrid": "o", "implicit": "s", "midpoint": "D", "explicit": "^"}
    for i, (key, group) in enumerate(groups.items()):
        ax = fig.add_subplot(nrows, cols, i + 1)
        for integrator in ("implicit", "midpoint", "explicit", "hybrid"):
            pts = sorted(
                [
                    (r["seconds_median"], r["position_rms_mm"], r)
                    for r in group
                    if r["integrator"] == integrator
                    and not r["reference"]
                    and r["ran"]
                    and r["seconds_median"]
                    and r["position_rms_mm"]
                ],
                key=lambda p: -p[2]["dt_max"],
            )
            if not pts:
                continue
            ax.plot(
                [p[0] for p in pts],
                [p[1] for p in pts],
                marker=markers[integrator],
                color=colors[integrator],
                lw=1.5,
                ms=6,
                label=LABELS.get(integrator, integrator),
            )
            for t, e, r in pts:
                if r["status"] != "complete":  # every frame, but its case's check failed
                    ax.plot([t], [e], marker="x", color="k", ms=9, mew=1.2)
                cap = r["dt_max"]
                text = (
                    "T"
                    if abs(cap - FRAME) < 1e-12
                    else (
                        f"T/{int(round(FRAME / cap))}"
                        if abs(FRAME / cap - round(FRAME / cap)) < 1e-6
                        else f"{cap * 1e3:.2g}ms"
                    )
                )
                ax.annotate(
                    text, (t, e), textcoords="offset points", xytext=(4, 3), fontsize=7, color=colors[integrator]
                )
        failed = [r for r in group if not r["ran"] and not r["reference"]]
        checks = [r for r in group if r["ran"] and r["status"] != "complete"]
        notes = (["stopped: " + ", ".join(r["method"] for r in failed)] if failed else []) + (
            ["× check failed: " + ", ".join(r["method"] for r in checks)] if checks else []
        )
        if notes:
            ax.text(0.02, 0.02, "\n".join(notes), transform=ax.transAxes, fontsize=7, color="0.3")
        ax.set_xscale("log")
        ax.set_yscale("log")
        from matplotlib.ticker import NullFormatter

        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("wall time of the frame loop (s)")
        ax.set_ylabel("RMS position error (mm)")
        ax.set_title(" · ".join(str(k) for k in key), fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Speed vs accuracy (T = one frame cap; hybrid/explicit pick their own step below it)", fontsize=10)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp))
    return path


def write_speed(studies: Sequence, rows: Sequence[Mapping], speedups: Sequence[Mapping], out: Path) -> dict:
    """``speed_accuracy.json``, ``speed_accuracy.md`` and ``speed_accuracy.png`` in ``out`` from a
    speed study's rows and equal-error speed-ups (:mod:`skinsim.bench.metrics`)."""
    table = {"rows": rows, "speedups": speedups, "studies": [dataclasses.asdict(s) for s in studies]}
    write_json(out / "speed_accuracy.json", table)
    chart = speed_chart(rows, out / "speed_accuracy.png")
    text = [
        "# Speed vs accuracy",
        "",
        "Equal-error speed-up of the hybrid over each implicit peer, backward Euler (`implicit`) and implicit "
        "midpoint (`midpoint`), RMS position error of what the user sees; `best peer`: the one that reaches the "
        "hybrid's error soonest (the headline):",
        "",
        markdown(speedups, SPEEDUP_COLUMNS),
        "",
        "Every run (time: median over the repeats, measured side by side on the same workers):",
        "",
        markdown(rows, SPEED_COLUMNS),
        "",
    ]
    atomic_write(out / "speed_accuracy.md", lambda tmp: Path(tmp).write_text("\n".join(text), encoding="utf-8"))
    return {
        "rows": rows,
        "speedups": speedups,
        "chart": chart,
        "table": out / "speed_accuracy.md",
        "json": out / "speed_accuracy.json",
    }


# ============================================================================================
# stability

STABILITY_COLUMNS = (
    ("study", "case"),
    ("material", "material"),
    ("speed", "speed-up"),
    ("method", "method"),
    ("dt_over_limit", "dt cap / dt*"),
    ("outcome", "outcome"),
    ("max_stretch", "max stretch"),
    ("min_J", "min J"),
    ("inverted", "inverted"),
    ("nan", "NaN"),
    ("skin_max_stretch", "skin max stretch"),
    ("offset_mm", "skin normal offset (mm)"),
    ("ballistic_energy", "ballistic energy, last frame (J)"),
    ("substeps", "substeps"),
    ("wall_seconds", "wall (s)"),
    ("reason", "why"),
)
FAILURE_COLUMNS = (
    ("study", "case"),
    ("material", "material"),
    ("method", "method"),
    ("first_failing_speed", "first failing speed-up"),
    ("outcome", "outcome"),
    ("reason", "why"),
)
LIMIT_COLUMNS = (
    ("study", "case"),
    ("material", "material"),
    ("speed", "speed-up"),
    ("integrator", "integrator"),
    ("largest_stable_dt", "largest stable cap (s)"),
    ("smallest_failing_dt", "smallest failing cap (s)"),
    ("predicted_limit", "predicted explicit limit dt* (s)"),
)


def stability_chart(studies: Sequence, cells: Sequence[Mapping], path: Path) -> Path:
    """The stability grid: a panel per study, a cell per (material, speed-up) × method coloured by
    its outcome and labelled with its max stretch."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch, Rectangle

    panels = []
    for study in studies:
        mine = [c for c in cells if c["study"] == study.name]
        columns = [(m, s) for m in study.materials for s, _ in study.speeds]
        methods = [(i, step_cap(d)) for i, d in study.methods]
        panels.append((study, mine, columns, methods))
    heights = [max(2.2, 0.36 * len(p[3]) + 1.4) for p in panels]
    width = max(6.0, max(1.05 * len(p[2]) + 3.2 for p in panels))
    fig = Figure(figsize=(width, sum(heights) + 0.6), dpi=90)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(len(panels), 1, height_ratios=heights)
    for k, (study, mine, columns, methods) in enumerate(panels):
        ax = fig.add_subplot(grid[k])
        for j, (material, speed) in enumerate(columns):
            for i, (integrator, cap) in enumerate(methods):
                cell = next(
                    (
                        c
                        for c in mine
                        if c["material"] == material
                        and c["speed"] == speed
                        and c["integrator"] == integrator
                        and c["dt_max"] == cap
                    ),
                    None,
                )
                if cell is None:
                    continue
                ax.add_patch(Rectangle((j, i), 1, 1, facecolor=COLORS[cell["outcome"]], edgecolor="white", lw=1.5))
                text = "NaN" if cell["nan"] else ("" if cell["max_stretch"] is None else f"{cell['max_stretch']:.2f}")
                if cell["outcome"] == "diverged" and not cell["nan"]:
                    text = "×" + (f" {cell['max_stretch']:.2f}" if cell["max_stretch"] else "")
                failing, runs = failing_runs(cell)
                if 0 < failing < runs:  # decided by round-off: how many of its runs fail
                    text += f"\n{failing}/{runs} runs fail"
                dark = cell["outcome"] in ("inverted", "diverged")
                ax.text(
                    j + 0.5, i + 0.5, text, ha="center", va="center", fontsize=7, color="white" if dark else "black"
                )
        ax.set_xlim(0, len(columns))
        ax.set_ylim(len(methods), 0)
        ax.set_xticks([j + 0.5 for j in range(len(columns))])
        ax.set_xticklabels([f"{m}\n{s:g}×" for m, s in columns], fontsize=7)
        labels = []
        for integrator, cap in methods:
            label = method_label(integrator, cap).replace(", dt ≤ ", " ")
            if study.explicit_limit:
                label += f"  ({cap / study.explicit_limit:.2g} dt*)" if cap != FRAME else ""
            labels.append(label)
        ax.set_yticks([i + 0.5 for i in range(len(methods))])
        ax.set_yticklabels(labels, fontsize=7)
        title = f"{study.name}: outcome per material × speed-up (cells: max stretch)"
        if study.roundoff:
            eps = ", ".join(f"{e:+.0e}" for e in study.roundoff)
            title += f"; each cell {1 + len(study.roundoff)} runs: {study.roundoff_param} × (1 + ε), ε = 0, {eps}"
        if study.explicit_limit:
            title += f"; dt* = {study.explicit_limit * 1e3:.3g} ms (explicit tracking limit)"
        ax.set_title(title, fontsize=9)
        ax.tick_params(length=0)
    fig.legend(
        handles=[Patch(color=COLORS[o], label=o) for o in OUTCOMES],
        loc="lower center",
        ncol=len(OUTCOMES),
        fontsize=8,
        frameon=False,
    )
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    atomic_write(path, lambda tmp: fig.savefig(tmp))
    return path


def write_stability(
    studies: Sequence, cells: Sequence[Mapping], failures: Sequence[Mapping], limits: Sequence[Mapping], out: Path
) -> dict:
    """``stability.json``, ``stability.md`` and ``stability.png`` in ``out`` from a stability
    study's cells, first failures and step limits (:mod:`skinsim.bench.metrics`)."""
    chart = stability_chart(studies, cells, out / "stability.png")
    write_json(
        out / "stability.json",
        {
            "cells": cells,
            "first_failures": failures,
            "step_limits": limits,
            "studies": [dataclasses.asdict(s) for s in studies],
        },
    )
    notes = [f"- {s.name}: {s.note}" for s in studies if s.note]
    roundoff = [
        f"- {s.name}: every cell also run with {s.roundoff_param} × (1 + ε), ε = "
        f"{', '.join(f'{e:+.0e}' for e in s.roundoff)}; stable only if every run is (the numbers shown "
        "are the unperturbed run's)"
        for s in studies
        if s.roundoff
    ]
    decided = sum(1 for c in cells if 0 < failing_runs(c)[0] < failing_runs(c)[1])
    text = [
        "# Stability",
        "",
        "Bounds:",
        "",
        *notes,
        "",
    ]
    if roundoff:
        text += [
            "Round-off (a cell whose outcome a change of 1e-12 in one material constant flips is decided "
            f"by round-off, not by its method; {decided} such cells):",
            "",
            *roundoff,
            "",
        ]
    text += [
        "First failing speed-up per material and method (– : none of the speeds tried):",
        "",
        markdown(failures, FAILURE_COLUMNS),
        "",
    ]
    if limits:
        text += [
            "Step caps (skin): the largest stable and smallest failing cap per integrator, "
            "against the predicted explicit tracking limit:",
            "",
            markdown(limits, LIMIT_COLUMNS),
            "",
        ]
    text += ["Every cell:", "", markdown(cells, STABILITY_COLUMNS), ""]
    atomic_write(out / "stability.md", lambda tmp: Path(tmp).write_text("\n".join(text), encoding="utf-8"))
    return {
        "cells": cells,
        "first_failures": failures,
        "step_limits": limits,
        "chart": chart,
        "table": out / "stability.md",
        "json": out / "stability.json",
    }
