"""Stability map: where each material and integrator fails under exaggerated motion (run on demand;
the same study as ``skinsim bench``).

    python benchmarks/stability.py [--quick] [--out DIR] [--scheduler ADDRESS] [--workers N]
                                   [--docs DIR]

Cells: the motion at 1×, 2×, 4× speed (the cases' ``speed``) × material (single-phase
``corotated``, ``biphasic``, ``biphasic_snh``; the skin: ``biphasic``, ``corotated`` membranes) ×
integrator (hybrid, explicit, implicit) × step cap (up to a whole frame; for the skin around the
explicit tracking limit ``dt* = (sqrt(c_n² + 4 k_n) − c_n) / k_n``). Each cell's run report is
classified (:func:`skinsim.bench.metrics.outcome`: stable / off target / over-stretched / inverted /
diverged); writes ``DIR/stability/stability.{json,md,png}`` (the map, the first failing speed-up of
every method, the step caps against the prediction, every cell's max stretch, min J, NaN, wall
time). The configuration is ``skinsim.bench.studies.QUICK["stability"]`` /
``FULL["stability"]``.

    python benchmarks/stability.py --compare OLD.json NEW.json

prints the cells that changed between two ``stability.json`` (outcome, max stretch or skin stretch
to 3 decimals, min J to 3 decimals, substeps) as a markdown table, and exits 1 when a cell stable in
OLD is not in NEW: "turned into a failure" when NEW fails in every run of the cell, "now decided by
round-off" when NEW's round-off runs disagree (a cell that fails in about half of its runs comes out
stable in all three with a chance of 1/8; ``benchmarks/explicit_roundoff.py`` with more ``--eps``
gives a cell's failure rate on both trees).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

_KEY = ("study", "material", "speed", "method")


def changed_cells(old: dict, new: dict) -> list[dict]:
    """The cells of two stability.json whose outcome or shown numbers differ (a cell in one only too)."""
    before = {tuple(c[k] for k in _KEY): c for c in old["cells"]}
    after = {tuple(c[k] for k in _KEY): c for c in new["cells"]}
    shown = lambda c: (  # noqa: E731
        c.get("outcome"),
        *(None if c.get(k) is None else round(c[k], 3) for k in ("max_stretch", "skin_max_stretch", "min_J")),
        c.get("substeps"),
    )
    out = []
    for key in sorted(set(before) | set(after), key=str):
        a, b = before.get(key), after.get(key)
        if a is None or b is None or shown(a) != shown(b):
            out.append({"key": key, "old": a, "new": b})
    return out


def compare_markdown(changes: list[dict]) -> str:
    lines = [
        "| case | material | speed | method | outcome (main → new) | flesh stretch | skin stretch | min J | substeps |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    fmt = lambda c, k: "–" if c is None or c.get(k) is None else f"{c[k]:.3f}"  # noqa: E731
    for ch in changes:
        a, b = ch["old"], ch["new"]
        study, material, speed, method = ch["key"]
        lines.append(
            f"| {study} | {material} | {speed:g}× | {method} | {(a or {}).get('outcome', '–')} → "
            f"{(b or {}).get('outcome', '–')} | {fmt(a, 'max_stretch')} → {fmt(b, 'max_stretch')} | "
            f"{fmt(a, 'skin_max_stretch')} → {fmt(b, 'skin_max_stretch')} | {fmt(a, 'min_J')} → {fmt(b, 'min_J')} | "
            f"{(a or {}).get('substeps', '–')} → {(b or {}).get('substeps', '–')} |"
        )
    return "\n".join(lines)


def compare(old_path: str, new_path: str) -> int:
    changes = changed_cells(json.loads(Path(old_path).read_text()), json.loads(Path(new_path).read_text()))
    print(compare_markdown(changes))
    outcome = lambda c, side: (c[side] or {}).get("outcome")  # noqa: E731
    worse = [c for c in changes if outcome(c, "old") == "stable" and outcome(c, "new") != "stable"]
    for c in worse:
        print(f"{_turned(c['new'] or {})}: {c['key']}: {(c['new'] or {}).get('outcome')}", file=sys.stderr)
    return 1 if worse else 0


def _turned(cell: dict) -> str:
    """How a cell stable before is not now: failing in every run, or in some of its round-off runs."""
    from skinsim.bench.metrics import failing_runs

    failing, runs = failing_runs(cell)
    if 0 < failing < runs:
        return f"now decided by round-off (fails in {failing} of its {runs} runs)"
    return "turned into a failure"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the small version (CI)")
    parser.add_argument("--out", default=None, help="output directory (default runs/bench[-quick])")
    parser.add_argument("--scheduler", default=None, help="a running Dask scheduler")
    parser.add_argument("--workers", type=int, default=None, help="LocalCluster workers")
    parser.add_argument("--docs", default=None, help="also copy the chart here")
    parser.add_argument("--compare", nargs=2, metavar=("OLD", "NEW"), help="the cells changed between two JSONs")
    args = parser.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    from skinsim.bench import run_bench

    result = run_bench(
        quick=args.quick, out=args.out, only="stability", scheduler=args.scheduler, workers=args.workers, docs=args.docs
    )
    return 0 if result.ok else 1


if __name__ == "__main__":  # the guard matters: Dask's worker processes re-import this file
    sys.exit(main())
