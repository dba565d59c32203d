"""The flagship skin's error against its small-step reference at other skin step settings (issue 15).

The speed-vs-accuracy study's flagship cells (``skinsim.bench.studies``: the landing from 1.1 s, 24
frames, the hybrid at its own step, errors on the skin against the hybrid at ``dt_max`` 0.1 ms at
``coarse`` and 0.05 ms at ``default``), run at each ``--variant`` of the skin's step parameters
(``skin_cfl``, ``skin_max_strain_step``), every variant with its own reference (the reference's step
is far below every CFL and strain-cap step, so the references agree), by the bench's own sweep and
metrics. What it answers: does a skin step setting change the hybrid's error beyond the study's noise?

    python benchmarks/skin_cfl_accuracy.py --variant skin_cfl=0.5 --variant skin_cfl=0.7 \
        --variant skin_cfl=0.7,skin_max_strain_step=0.05 --resolutions coarse default --workers 2

Writes ``benchmarks/results/skin_cfl_accuracy.json`` (the rows, the load before and after) and prints
the table.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

from skinsim.bench.studies import SpeedStudy, speed_accuracy
from skinsim.io import write_json
from skinsim.sweep import client_session

REFERENCE_STEP = {"coarse": 1.0e-4, "default": 5.0e-5}  # as the bench's flagship studies


SETTINGS = ("skin_cfl", "skin_max_strain_step")


def _variant(ap: argparse.ArgumentParser, spec: str) -> dict:
    """``skin_cfl=0.7,skin_max_strain_step=0.05`` → a dict; a bad one is a usage error naming it."""
    out = {}
    for item in spec.split(","):
        key, sep, value = item.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = None
        if not sep or key not in SETTINGS or number is None:
            ap.error(f"--variant {spec!r}: expected k=v[,k=v] with k one of {', '.join(SETTINGS)} and v a number")
        out[key] = number
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", action="append", default=None, help="k=v[,k=v]: the skin's step parameters")
    ap.add_argument("--resolutions", nargs="+", default=["coarse"], choices=sorted(REFERENCE_STEP))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/skin_cfl_accuracy.json"))
    args = ap.parse_args(argv)
    variants = [_variant(ap, spec) for spec in (args.variant or ["skin_cfl=0.5", "skin_cfl=0.7"])]
    for v in variants:  # both named in every variant: the flagship's defaults may change
        v.setdefault("skin_cfl", 0.5)
        v.setdefault("skin_max_strain_step", 0.02)
    studies = [
        SpeedStudy(
            f"flagship_{res}",
            "flagship",
            "skin",
            24,
            tuple({"resolution": res, "material": "biphasic", **v} for v in variants),
            (("hybrid", None),),
            reference=("hybrid", REFERENCE_STEP[res]),
            fixed={"start_time": 1.1},
        )
        for res in args.resolutions
    ]
    load = [os.getloadavg()]
    with tempfile.TemporaryDirectory() as tmp, client_session(None, None, args.workers) as client:
        result = speed_accuracy(studies, Path(tmp), client, log=lambda *a: print(*a, file=sys.stderr))
    load.append(os.getloadavg())
    keep = ("resolution", "skin_cfl", "skin_max_strain_step", "method", "substeps", "seconds_median", "offset_mm")
    table = [
        {k: r.get(k) for k in keep} | {k: r.get(k) for k in ("position_rms_mm", "position_max_mm", "frames_compared")}
        for r in result["rows"]
        if not r["reference"]
    ]
    write_json(args.out, {"rows": table, "load": load})  # atomically
    for r in table:
        print(r)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
