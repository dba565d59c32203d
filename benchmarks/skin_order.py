"""The flagship's skin in its assembler's order against the subdivision's own order, in one process
(run on demand).

    python benchmarks/skin_order.py [--resolution production] [--frames 3] [--repeats 3]
                                    [--out benchmarks/results/skin_order.json]

Builds the flagship at ``resolution`` twice, once as the case does (the skin's triangles in the fused
assembler's Z-order, its vertices numbered by first use: ``flagship._in_assembler_order``) and once with
the subdivided surface as it comes, and runs ``frames`` frames of each from the landing (1.15 s),
alternating the order between ``repeats``; the first frame of every run (its warm-up) is left out.
The result: per phase of the skin (the frame loop's timers, ``Frame.stats['seconds']``) and for the
whole frame, the median seconds per frame of both, and their ratio. One process, side by side: the
machine's minute-to-minute drift moves both alike (whole-frame runs in separate processes,
``frame_cost_paired.py``, drift by ±15% here and could not resolve this change).
"""

from __future__ import annotations

import argparse
import collections
import os
import statistics
import time
from pathlib import Path

from skinsim.io import write_json


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", default="production")
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/skin_order.json"))
    args = ap.parse_args(argv)
    if args.frames < 2 or args.repeats < 1:
        ap.error("--frames must be >= 2 (the first is a warm-up) and --repeats >= 1")
    from skinsim.cases import resolve_case
    from skinsim.simulate import simulate

    flagship = resolve_case("flagship")
    ordered = flagship._in_assembler_order
    seconds: dict = {
        "subdivision order": collections.defaultdict(list),
        "assembler order": collections.defaultdict(list),
    }

    def run(side: str, keep: bool) -> None:
        flagship._in_assembler_order = ordered if side == "assembler order" else (lambda surface: surface)
        try:
            scene = flagship.build(flagship.Params(resolution=args.resolution, frames=args.frames, start_time=1.15))
        finally:
            flagship._in_assembler_order = ordered
        t0 = time.perf_counter()
        frames = list(simulate(scene))
        wall = time.perf_counter() - t0
        if keep:
            for frame in frames[1:]:
                for key, value in frame.stats["seconds"].items():
                    if key.startswith("skin"):
                        seconds[side][key].append(value)
            seconds[side]["frame (all phases)"].append(wall / len(frames))

    run("subdivision order", False)  # the kernels compiled or loaded
    load = [os.getloadavg()[0]]
    for k in range(args.repeats):
        for side in (
            ("subdivision order", "assembler order") if k % 2 == 0 else ("assembler order", "subdivision order")
        ):
            run(side, True)
            load.append(os.getloadavg()[0])
    rows = []
    for key in sorted(seconds["subdivision order"]):
        a, b = (statistics.median(seconds[s][key]) for s in ("subdivision order", "assembler order"))
        rows.append({"phase": key, "subdivision_order_s": a, "assembler_order_s": b, "speedup": a / b if b else None})
        print(f"{key:28s} {a:.3f} → {b:.3f} s/frame  ×{a / b:.2f}" if b else f"{key:28s} {a:.3f} → {b:.3f}")
    result = {
        "resolution": args.resolution,
        "frames": args.frames,
        "repeats": args.repeats,
        "load_average": load,
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, result, indent=1)
    print(f"wrote {args.out} (load {min(load):.1f}–{max(load):.1f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
