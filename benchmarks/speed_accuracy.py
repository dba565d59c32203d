"""Speed vs accuracy of the integrators (run on demand; the same study as ``skinsim bench``).

    python benchmarks/speed_accuracy.py [--quick] [--out DIR] [--scheduler ADDRESS] [--workers N]
                                        [--docs DIR]

Per case (the closed-form cases ``plucked_limb`` and ``sliding_plane`` of
:mod:`skinsim.cases.benchmark`, then ``jiggle_limb`` and ``skin_slide`` with ``--quick``, or the
``flagship`` landing), over integrator (hybrid, implicit, explicit), step cap ``dt_max``, mesh
resolution and material: wall time of the frame loop against the RMS position error of the skin
(flesh-only cases: the flesh's boundary nodes) relative to the closed form or a reference run, the
tracking offset and the ballistic energy retained. Every run is a point of a ``skinsim sweep`` on
Dask (``--scheduler`` for a cluster); writes ``DIR/speed/speed_accuracy.{json,md,png}`` and
``DIR/bench.json`` (the machine). The configuration is ``skinsim.bench.studies.QUICK["speed"]`` /
``FULL["speed"]``.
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

    result = run_bench(quick=args.quick, out=args.out, only="speed", scheduler=args.scheduler,
                       workers=args.workers, docs=args.docs)
    return 0 if result.ok else 1


if __name__ == "__main__":  # the guard matters: Dask's worker processes re-import this file
    sys.exit(main())
