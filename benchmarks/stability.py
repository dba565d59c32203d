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
"""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the small version (CI)")
    parser.add_argument("--out", default=None, help="output directory (default runs/bench[-quick])")
    parser.add_argument("--scheduler", default=None, help="a running Dask scheduler")
    parser.add_argument("--workers", type=int, default=None, help="LocalCluster workers")
    parser.add_argument("--docs", default=None, help="also copy the chart here")
    args = parser.parse_args(argv)
    from skinsim.bench import run_bench

    result = run_bench(quick=args.quick, out=args.out, only="stability",
                       scheduler=args.scheduler, workers=args.workers, docs=args.docs)
    return 0 if result.ok else 1


if __name__ == "__main__":  # the guard matters: Dask's worker processes re-import this file
    sys.exit(main())
