"""``skinsim validate``: run the registered analytic validation cases, print, report and chart them.

The registry is ``skinsim.cases.validation.CASES`` (name → case); the judging and the files are the
validation core's (:mod:`skinsim.validation`: :class:`~skinsim.validation.Result`, the table,
``validation.json``, one stress–stretch chart per case). This module sits above the cases (layer 8)
and is what the command line calls:

- :func:`run_validation`: run the chosen cases, print the table, write ``validation.json`` and one
  chart per case;
- :func:`main`: the ``skinsim validate [NAME ...] [--out DIR] [--list] [--all]`` entry point (exit 1
  on failure). The convergence studies (``skinsim.cases.validation.STUDIES``, the cantilever) run by
  name or with ``--all``. Touches only the output directory it is given.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from .cases.validation import CASES, STUDIES
from .validation import Result, format_table, write_chart, write_report

__all__ = ["run_validation", "main"]


def _registry():
    """The registry to run by default (a function, so a test can run a registry of its own)."""
    return CASES


def _studies():
    """The convergence studies, run by name or with ``--all`` (minutes each)."""
    return STUDIES


def run_validation(names: Sequence[str] | None = None, out=None, echo=print) -> list[Result]:
    """Run validation cases, print the table, and (with ``out``) write the JSON report and charts.

    Parameters
    ----------
    names
        Registry names (``skinsim.cases.validation.CASES``); ``None`` or empty runs them all.
    out
        Directory for ``validation.json`` and ``<name>.png`` (created if missing); ``None`` writes
        nothing.
    echo
        Where the table goes (``print``; ``None`` for silence).

    Raises
    ------
    KeyError
        For an unknown name (the message lists the known ones).
    """
    cases = {**_registry(), **_studies()}
    names = list(names) if names else list(_registry())
    unknown = [n for n in names if n not in cases]
    if unknown:
        raise KeyError(f"unknown validation case(s) {', '.join(unknown)}; known: {', '.join(cases)}")
    results = []
    for name in names:
        start = time.perf_counter()
        result = cases[name].run(name)
        results.append(replace(result, seconds=time.perf_counter() - start))
    if echo is not None:
        echo(format_table(results))
    if out is not None:
        out = Path(out)
        charts = {}
        for result in results:
            module = cases[result.name].module
            if hasattr(module, "write_chart"):  # a study draws its own chart (accuracy against cost)
                module.write_chart(result, out / f"{result.name}.png")
            else:
                write_chart(result, module.exact, out / f"{result.name}.png")
            charts[result.name] = f"{result.name}.png"
        write_report(results, out / "validation.json", charts)
        if echo is not None:
            echo(f"wrote {out / 'validation.json'} and {len(charts)} charts")
    return results


def main(argv: Sequence[str] | None = None) -> int:
    """``skinsim validate [NAME ...] [--out DIR] [--list]``; 0 if every case passes, else 1."""
    cases = {**_registry(), **_studies()}
    parser = argparse.ArgumentParser(
        prog="skinsim validate",
        description="Analytic validation through the real forms and assembly: homogeneous stretch, "
        "compression and shear of small jittered meshes against closed forms "
        "(docs/design.md 2.7). Prints a table, writes validation.json and one chart per "
        "test.",
    )
    parser.add_argument("names", nargs="*", metavar="NAME", help="tests to run (default: all; see --list)")
    parser.add_argument(
        "--out",
        default="validation",
        metavar="DIR",
        help="output directory for validation.json and the charts (default: ./validation)",
    )
    parser.add_argument("--list", action="store_true", help="list the tests and exit")
    parser.add_argument("--all", action="store_true", help="also run the convergence studies (the cantilever: minutes)")
    args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.list:
        width = max(len(n) for n in cases)
        for name, case in cases.items():
            print(f"{name:<{width}}  {case.summary}")
        return 0
    unknown = [n for n in args.names if n not in cases]
    if unknown:
        parser.error(f"unknown test(s) {', '.join(unknown)}; known: {', '.join(cases)}")
    names = args.names or (list(cases) if args.all else None)
    results = run_validation(names, out=args.out)
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
