"""The ``skinsim`` command (also ``python -m skinsim``): the user's entry point (docs/design.md §5).

::

    skinsim cases                                   list the cases with one line each
    skinsim template PATH [--surface FILE]          a commented scene file for your character
    skinsim run CASE | SCENE.toml | my_case.py [--frames N] [--out DIR] [--set key=value ...]
                     [--integrator hybrid|implicit|midpoint|explicit] [--format vtu|usd] [--no-render]
                     [--resume | --overwrite] [--checkpoint-every K]
    skinsim demo [--out DIR] [--overwrite]          the flagship scene with its defaults
    skinsim validate [NAME ...] [--out DIR]         analytic validation; exit 1 on failure
    skinsim render RUN_DIR [--frame N ...] [--gif]  snapshots of a finished (or stopped) run
    skinsim sweep CASE --grid key=v1,v2 ... [--set key=value ...] [--integrator ...] [--frames N]
                  [--scheduler ADDRESS] [--workers N] [--out DIR]   runs of a grid on Dask
    skinsim bench [--quick] [--out DIR] [--only speed|stability]    speed-vs-accuracy, stability
    skinsim calibrate CASE [--set key=value ...] [--out DIR]        biphasic thresholds from the shot

Exit status: 0 done, 1 a simulation, check or validation failed (or rendering is unavailable),
2 a usage error (unknown case or parameter, bad value, nothing to resume), 130 interrupted
(SIGINT or SIGTERM; the run's report says where it stopped and ``--resume`` continues it).
Errors print one line; ``SKINSIM_DEBUG=1`` shows the traceback instead.

This module only parses arguments, resolves case names (``skinsim.cases``) and reports; the work is
in :mod:`skinsim.runner`, :mod:`skinsim.pictures`, :mod:`skinsim.sweep`, :mod:`skinsim.bench` and
:mod:`skinsim.validation`. The run layer never sees a case name it would have to look up: it gets
the case module (``run``) or the case's import path (``sweep``).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from collections.abc import Callable, Sequence

from . import __version__
from .integrators import INTEGRATOR_NAMES
from .params import UsageError, parse_set

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
DEMO_CASE = "flagship"


class _Usage(Exception):
    """Raised inside a command for a usage error found after parsing."""


def _debug() -> bool:
    return os.environ.get("SKINSIM_DEBUG", "").strip().lower() in ("1", "true", "yes", "on")


def _error(message: str) -> None:
    text = " ".join(str(message).split()) or "unknown error"
    print(f"skinsim: error: {text}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# commands


def _cmd_cases(args) -> int:
    from skinsim.cases import list_cases

    rows = list_cases()
    width = max(len(name) for name, _, _ in rows)
    for name, summary, kind in rows:
        print(f"{name:<{width}}  {kind:<10}  {summary}")
    return EXIT_OK


def _cmd_validate(args) -> int:
    from .validate import main as validate

    return int(validate(args.rest))


def _is_file_case(name: str) -> bool:
    """A scene file (``.toml``) or a Python case file (``.py``, optionally ``:attribute``)."""
    return name.endswith(".toml") or name.partition(":")[0].endswith(".py")


def _case(name: str):
    """The case ``name``: a scene file (:func:`skinsim.scene_file.load_scene`), a Python case file
    (:func:`skinsim.params.load_case`) or a registered name or import path
    (:func:`skinsim.cases.resolve_case`); an unknown one is a usage error."""
    from skinsim.cases import CaseError, resolve_case

    if name.endswith(".toml"):
        from .scene_file import load_scene

        return load_scene(name)
    if _is_file_case(name):
        from .params import load_case

        return load_case(name)
    try:
        return resolve_case(name)
    except CaseError as err:
        raise UsageError(str(err)) from None


def _case_path(name: str) -> str:
    """The import path of the case ``name`` (:func:`skinsim.cases.case_path`), for sweep workers."""
    from skinsim.cases import CaseError, case_path

    try:
        return case_path(name)
    except CaseError as err:
        raise UsageError(str(err)) from None


def _run(case: str, args, overrides: dict) -> int:
    from pathlib import Path

    from .runner import run_case

    case_object = _case(case)
    if case.endswith(".toml"):  # the report and the default run directory: the scene's name
        case = case_object.__name__
    elif _is_file_case(case):  # a Python case file: its file name
        case = Path(case.partition(":")[0]).stem
    wanted = args.format or getattr(case_object, "format", None)  # a scene file: also obj | ply
    # --resume without --format: the run's own format (the runner reads it from the run)
    fmt = None if (wanted is None and args.resume) else ("usd" if wanted == "usd" else "vtu")
    result = run_case(
        case_object,
        overrides,
        out_dir=args.out,
        frames=args.frames,
        integrator=args.integrator,
        fmt=fmt,
        render=not args.no_render,
        resume=args.resume,
        checkpoint_every=args.checkpoint_every,
        command=["skinsim"] + list(args.argv),
        name=case,
        overwrite=args.overwrite,
    )
    report, report_path = result.report, result.out_dir / "report.json"
    if result.status == "complete" and callable(getattr(case_object, "export", None)):
        for path in case_object.export(result.out_dir, wanted):  # a scene file's pipeline outputs
            print(path)
    if result.status == "complete":
        print(
            f"{case}: {report['frames_completed']} frames in {result.out_dir} "
            f"({report['seconds'].get('total', 0.0):.1f} s); report {report_path}"
        )
        return EXIT_OK
    _error(f"{case}: run {result.status}: {result.message} (report: {report_path})")
    return EXIT_FAILED


def _cmd_run(args) -> int:

    return _run(args.case, args, parse_set(args.set))


def _cmd_template(args) -> int:
    from .scene_file import write_template

    path = write_template(args.target, surface=args.surface, animation=args.animation)
    print(f"{path}: edit it, then: skinsim run {path}")
    return EXIT_OK


def _cmd_demo(args) -> int:
    from skinsim.cases import CASES

    if DEMO_CASE not in CASES:
        _error(
            f"the demo runs the {DEMO_CASE!r} case, which is not registered yet "
            f"(scene cases: {', '.join(CASES) or 'none'}); try 'skinsim run jiggle_limb'"
        )
        return EXIT_FAILED
    args.frames, args.integrator, args.format, args.no_render = None, None, "vtu", False
    args.resume, args.checkpoint_every = False, 1
    return _run(DEMO_CASE, args, {})


def _cmd_render(args) -> int:
    from .pictures import render_run
    from .render import probe_rendering

    ok, message = probe_rendering()
    if not ok:
        _error(message)
        return EXIT_FAILED
    paths = render_run(
        args.run_dir,
        frames=args.frame,
        gif=args.gif,
        fields=args.field,
        flesh=args.flesh,
        layout=args.layout,
        progress=lambda line: print(line, file=sys.stderr, flush=True),
    )
    for path in paths:
        print(path)
    return EXIT_OK


def _cmd_report(args) -> int:
    from .report_page import write_report_page

    print(write_report_page(args.run_dir, progress=lambda line: print(line, file=sys.stderr, flush=True)))
    return EXIT_OK


def _cmd_sweep(args) -> int:
    from .sweep import format_rows, parse_grid, sweep

    grid = parse_grid(args.grid)

    def progress(row, done, total):
        state = row["status"] + (" (skipped: finished before)" if row.get("skipped") else "")
        print(f"[{done}/{total}] {row['run']}: {state}", flush=True)

    result = sweep(
        _case_path(args.case),
        grid,
        name=args.case,
        fixed=parse_set(args.set),
        integrator=args.integrator,
        frames=args.frames,
        out=args.out,
        scheduler=args.scheduler,
        workers=args.workers,
        max_substeps=args.max_substeps,
        skip_failed=args.skip_failed,
        warm=args.warm_up,
        progress=progress,
        command=["skinsim"] + list(args.argv),
    )
    print(format_rows(result.rows, list(grid)))
    print(f"summary: {result.summary_json} {result.summary_csv} ({result.seconds:.1f} s)")
    failed = [row["run"] for row in result.rows if row["status"] != "complete"]
    if failed:
        _error(f"{len(failed)} of {len(result.rows)} runs did not complete: {', '.join(failed)}")
        return EXIT_FAILED
    return EXIT_OK


def _cmd_calibrate(args) -> int:
    """Build the case with its thresholds ``auto`` (unless ``--set`` says otherwise) and write the
    calibration it chose (:func:`skinsim.calibrate.write_calibration`); no simulation."""
    import dataclasses
    from pathlib import Path

    from .calibrate import write_calibration
    from .params import apply_overrides, case_overrides

    case = _case(args.case)
    overrides = case_overrides(parse_set(args.set))
    fields = {f.name for f in dataclasses.fields(case.Params)}
    auto = {key: "auto" for key in ("thresholds", "skin_thresholds") if key in fields and key not in overrides}
    params = apply_overrides(case.Params, {**auto, **overrides}, args.case)
    try:
        scene = case.build(params)
    except ValueError as err:
        raise UsageError(f"case {args.case}: {err}") from None
    calibration = (scene.meta or {}).get("calibration")
    if calibration is None:
        raise UsageError(f"case {args.case}: nothing to calibrate (no thresholds='auto' in its Params)")
    out = Path(args.out) if args.out else Path("runs") / f"{args.case}-calibration"
    files = write_calibration(calibration, out)
    for region, values in calibration.summary().items():
        print(f"{region}: " + ", ".join(f"{k} {v:.4g}" for k, v in values.items()))
    print(f"{args.case}: calibration {files['json']}, chart {files['chart']}")
    return EXIT_OK


def _cmd_bench(args) -> int:
    from .bench import run_bench

    outcome = run_bench(
        quick=args.quick, out=args.out, only=args.only, scheduler=args.scheduler, workers=args.workers, docs=args.docs
    )
    return EXIT_OK if outcome.ok else EXIT_FAILED


# --------------------------------------------------------------------------------------------
# the parser


class _Formatter(argparse.RawDescriptionHelpFormatter):
    pass


def _int_at_least(minimum: int, what: str, bound: str) -> Callable[[str], int]:
    """An argparse ``type``: an integer ``>= minimum``; errors say "expected {what}" for text that
    is no integer and "expected {bound}" for one below ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected {bound}, got {value}")
        return value

    return parse


_positive_int = _int_at_least(1, "a positive integer", "a positive integer")
_frame_index = _int_at_least(0, "a frame index", "a frame index >= 0")


def _add_out(parser, default_help: str) -> None:
    parser.add_argument("--out", metavar="DIR", default=None, help=default_help)


def build_parser() -> argparse.ArgumentParser:
    from .pictures import FIELDS, FLESH_MODES, LAYOUTS  # names only (the renderer loads when it draws)

    parser = argparse.ArgumentParser(
        prog="skinsim",
        formatter_class=_Formatter,
        description="Art-directable flesh and sliding skin with biphasic materials, on scikit-fem.",
        epilog="exit status: 0 done, 1 failed, 2 usage error, 130 interrupted. SKINSIM_DEBUG=1 shows tracebacks.",
    )
    parser.add_argument("--version", action="version", version=f"skinsim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "cases",
        help="list the cases with one line each",
        description="List the scene and validation cases, one line each: name, kind (scene | validation), summary.",
    )
    p.set_defaults(func=_cmd_cases)

    p = sub.add_parser(
        "run",
        help="simulate a case into a run directory",
        formatter_class=_Formatter,
        description="Simulate a scene case. The run directory gets the frames "
        "(flesh.pvd/skin.pvd + .vtu, or frames.usdc), report.json "
        "(written after every frame), checkpoint.npz and snapshots.",
        epilog="examples:\n"
        "  skinsim run jiggle_limb --set resolution=coarse --frames 12\n"
        "  skinsim run jiggle_limb --out runs/j --resume\n"
        "  skinsim run my_character/scene.toml --frames 12\n"
        "  skinsim run path/to/my_case.py --set resolution=coarse",
    )
    p.add_argument(
        "case",
        metavar="CASE",
        help="case name (see 'skinsim cases'), an import path package.module[:name], "
        "a scene file SCENE.toml or a Python case file path/to/my_case.py",
    )
    p.add_argument("--frames", type=_positive_int, metavar="N", help="frames to reach (default: the case's)")
    _add_out(p, "run directory (default: runs/CASE)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a field of the case's Params (repeatable); values are type-checked",
    )
    p.add_argument(
        "--integrator",
        choices=INTEGRATOR_NAMES,
        help="time integrator (default: the case's; hybrid is the method)",
    )
    p.add_argument(
        "--format",
        choices=("vtu", "usd"),
        default=None,
        help="frame cache: VTU series per layer (default), or one USD stage; a scene file's scene.format, "
        "--resume: the run's",
    )
    p.add_argument("--no-render", action="store_true", help="no snapshots")
    p.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its checkpoint (same parameters)"
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace the run in --out (without it a run's folder is refused)"
    )
    p.add_argument(
        "--checkpoint-every", type=_positive_int, default=1, metavar="K", help="checkpoint every K frames (default 1)"
    )
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser(
        "template",
        help="write a commented template scene file next to your files",
        description="Write a commented scene file (every key at its default, with what it means) for "
        "'skinsim run SCENE.toml'. Paths in it are relative to it.",
        epilog="example:\n  skinsim template my_character/ --surface my_character/character.usda",
        formatter_class=_Formatter,
    )
    p.add_argument("target", metavar="PATH", help="the scene file to write (.toml), or a directory (PATH/scene.toml)")
    p.add_argument("--surface", metavar="FILE", help="your character's surface (OBJ/PLY/STL or USD)")
    p.add_argument(
        "--animation",
        choices=("usdskel", "cache", "static"),
        help="how it moves (default: usdskel for a USD surface, else static)",
    )
    p.set_defaults(func=_cmd_template)

    p = sub.add_parser(
        "demo",
        help=f"run the {DEMO_CASE} scene with its defaults",
        description=f"Run the {DEMO_CASE} scene with its defaults (= skinsim run {DEMO_CASE}); needs no input files.",
    )
    _add_out(p, f"run directory (default: runs/{DEMO_CASE})")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier demo run in --out")
    p.set_defaults(func=_cmd_demo)

    # The validation runner has its own parser (its --help is this command's help).
    p = sub.add_parser("validate", help="analytic validation: table, JSON, charts", add_help=False, prefix_chars="\0")
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser(
        "render",
        help="snapshots of a run",
        description="Draw snapshots of a run from its frames on disk: "
        "RUN_DIR/snapshots/frame.NNNN.png (default: the first, "
        "middle and last frame) and, with --gif, animation.gif.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run directory")
    p.add_argument(
        "--frame",
        type=_frame_index,
        action="append",
        metavar="N",
        help="frame to draw (repeatable; default: first, middle, last)",
    )
    p.add_argument("--gif", action="store_true", help="also the flipbook: GIF (and MP4), contact sheet")
    p.add_argument(
        "--field",
        action="append",
        choices=sorted(FIELDS),
        metavar="FIELD",
        help=f"colour field of a panel (repeatable; one of {', '.join(sorted(FIELDS))}; default: by the run's layers)",
    )
    p.add_argument("--flesh", choices=FLESH_MODES, default="hidden", help="the flesh under the skin (default hidden)")
    p.add_argument(
        "--layout", choices=LAYOUTS, default="side_by_side", help="the animation beside the simulation, or overlaid"
    )
    p.set_defaults(func=_cmd_render)

    p = sub.add_parser(
        "report",
        help="(re)make report.html of a run",
        description="Write RUN_DIR/report.html: parameters, checks, plots over frames, the pictures and a 3D view "
        "of chosen frames, in one self-contained file (a run writes it at its end).",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run directory")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser(
        "sweep",
        help="runs of a parameter grid on Dask",
        formatter_class=_Formatter,
        description="Run the cartesian product of the --grid values of a case as "
        "independent runs on Dask (a LocalCluster, or --scheduler), "
        "each in DIR/run-<key=value,...>; finished runs are skipped on "
        "a re-run. DIR/summary.json and summary.csv hold a row per run. "
        "Grid keys: the case's Params fields and integrator, dt_max "
        "(substep cap, s), frames, repeat. Needs skinsim[dask].",
        epilog="examples:\n"
        "  skinsim sweep jiggle_limb --grid integrator=hybrid,implicit "
        "--grid material=biphasic,corotated --set resolution=coarse\n"
        "  skinsim sweep skin_slide --grid dt_max=0.001,0.002 "
        "--scheduler tcp://head:8786",
    )
    p.add_argument(
        "case", metavar="CASE", help="case name (see 'skinsim cases') or an import path package.module[:name]"
    )
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        required=True,
        metavar="KEY=V1,V2",
        help="a grid axis (repeatable); ';' separates values that contain commas",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a field of the case's Params in every run (repeatable)",
    )
    p.add_argument(
        "--integrator",
        choices=INTEGRATOR_NAMES,
        help="time integrator of every run (default: the case's)",
    )
    p.add_argument("--frames", type=_positive_int, metavar="N", help="frames of every run")
    p.add_argument(
        "--scheduler", metavar="ADDRESS", help="a running Dask scheduler (tcp://host:8786); default: a LocalCluster"
    )
    p.add_argument(
        "--workers", type=_positive_int, metavar="N", help="LocalCluster worker processes (default: min(runs, CPUs))"
    )
    _add_out(p, "sweep directory (default: runs/sweep-CASE)")
    p.add_argument(
        "--max-substeps",
        type=_positive_int,
        metavar="N",
        help="stop a run whose adaptive step collapses (more than N substeps of a layer in one frame) as failed",
    )
    p.add_argument(
        "--skip-failed",
        action="store_true",
        help="on a re-run, also skip runs that failed (a simulation failure is a result)",
    )
    p.add_argument("--warm-up", action="store_true", help="compile on every worker before the runs (for timing)")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser(
        "bench",
        help="speed-vs-accuracy and stability studies",
        description="Speed vs accuracy (wall time vs error against a reference or "
        "a closed form, per integrator, step cap, resolution and "
        "material) and the stability map (material x speed-up x "
        "integrator x step cap), run through 'skinsim sweep': tables "
        "(JSON, Markdown) and charts in DIR. --quick: a small version "
        "in minutes (coarse tutorial cases). Needs skinsim[dask].",
    )
    p.add_argument("--quick", action="store_true", help="the small version (CI)")
    _add_out(p, "output directory (default: runs/bench, runs/bench-quick with --quick)")
    p.add_argument("--only", choices=("speed", "stability"), help="one study only")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler")
    p.add_argument(
        "--workers", type=_positive_int, metavar="N", help="LocalCluster worker processes (default: the CPU count)"
    )
    p.add_argument("--docs", metavar="DIR", help="also copy the charts to DIR (e.g. docs/img/bench)")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser(
        "calibrate",
        help="biphasic thresholds from the shot's own animation (no simulation)",
        formatter_class=_Formatter,
        description="Measure the strains the case's animated target imposes on every element over the shot "
        "and choose the biphasic thresholds, transition width and stiffening from them (the case built with "
        "thresholds=auto and skin_thresholds=auto unless --set says otherwise); writes calibration.json and "
        "the strain histograms calibration.png to DIR. docs/art_direction.md §6.",
        epilog="examples:\n"
        "  skinsim calibrate flagship --set resolution=coarse\n"
        "  skinsim calibrate flagship --set calibration_quantile=0.9 --out runs/cal",
    )
    p.add_argument("case", metavar="CASE", help="case name (see 'skinsim cases') or an import path")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a field of the case's Params"
    )
    _add_out(p, "output directory (default: runs/CASE-calibration)")
    p.set_defaults(func=_cmd_calibrate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse: --help (0) or a usage error (2)
        return int(exit_.code or 0)
    args.argv = argv

    previous = None
    try:
        previous = signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread
        pass
    try:
        return int(args.func(args) or 0)
    except SystemExit as exit_:  # a delegated parser (validate) exits
        return int(exit_.code or 0) if not isinstance(exit_.code, str) else EXIT_USAGE
    except KeyboardInterrupt:
        _error(
            "interrupted"
            + (
                f"; continue with: skinsim run {args.case} --out {args.out or 'runs/' + args.case} --resume"
                if args.command == "run"
                else ""
            )
        )
        return EXIT_INTERRUPTED
    except UsageError as err:
        if _debug():
            raise
        _error(err)
        return EXIT_USAGE
    except Exception as err:
        if _debug():
            raise
        _error(f"{type(err).__name__}: {err}")
        return EXIT_FAILED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _terminate(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
