"""Parameter sweeps ("wedges") on Dask: every point of a grid an independent run in its own directory.

``sweep(case, grid, name=...)`` runs the cartesian product of ``grid`` (``{key: [values]}``; or an
explicit list of ``points``) of the case at the import path ``case`` as independent tasks on a
``dask.distributed`` cluster and writes a summary table of every run's report::

    out/
      run-<key=value,...>/     one run directory per point (runner.run_scene: frames, report.json,
                               checkpoint.npz) and sweep.json, the point's full specification
      summary.json             {case, grid, fixed, rows: [...]}: a row per point (grid values and
      summary.csv              the key metrics of its report, see SUMMARY_COLUMNS)

The case travels as its import path (``package.module[:attribute]``; the command line gives
``skinsim.cases.case_path(name)``), which each worker imports (:func:`skinsim.params.load_case`);
``name``, the name the user typed, is what the summary and the run reports call it.

A key of the grid is a field of the case's ``Params`` (type-checked as ``--set`` is) or one the
sweep handles itself (:data:`SWEEP_KEYS`): ``integrator``, ``dt_max`` (the substep cap,
``Scene.dt_max``, s), ``frames`` and ``repeat`` (a label only: repeated runs for timing medians).

The cluster: by default a ``LocalCluster(n_workers=N, threads_per_worker=1, processes=True,
dashboard_address=None)``; ``scheduler='tcp://host:8786'`` connects to a running one (dask-jobqueue
for Slurm/PBS, docs/benchmarks.md). Tasks are submitted with ``pure=False`` and ``retries=2``; a
task whose worker dies is rescheduled by the scheduler (``distributed.scheduler.allowed-failures``),
so a task can run twice, or start over a half-written run directory: every file of a run is written
atomically (the runner's writes), an interrupted run with the same specification resumes from its
checkpoint, and a finished one (report status 'complete' with the same specification) is skipped,
on a re-run of the sweep as on a retried task.

The optional substep budget (``max_substeps``, per layer and frame) stops a run whose adaptive step
has collapsed with a ``SimulationError`` (so its report says 'failed' with the reason) instead of
letting it crawl: the adaptive explicit loop keeps a diverging run bounded by shrinking its step
rather than producing a NaN.

Dask is an optional extra (``pip install "skinsim[dask]"``), imported only when a sweep starts.
This module touches only the output directory it is given (and the cluster it starts or joins).
"""

from __future__ import annotations

import csv
import dataclasses
import io as _io
import itertools
import json
import math
import os
import re
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence, Union

from .io import _plain, atomic_write, write_json
from .params import (SCENE_SETTINGS, UsageError, apply_overrides, apply_scene_settings, case_overrides,
                     case_summary, check_scene_settings, load_case)
from .rundir import read_report
from .runner import run_scene
from .simulate import SimulationError, simulate

__all__ = ["sweep", "SweepResult", "parse_grid", "grid_points", "run_point",
           "plan", "warm_up", "warm_workers",
           "summary_row", "write_summary", "read_summary", "start_client", "client_session",
           "SWEEP_KEYS", "SWEEP_FILE", "SUMMARY_COLUMNS", "DASK_HINT"]

PathLike = Union[str, os.PathLike]

SWEEP_FILE = "sweep.json"
SUMMARY_JSON, SUMMARY_CSV = "summary.json", "summary.csv"
DASK_HINT = 'skinsim sweep needs dask.distributed, which is not installed: pip install "skinsim[dask]"'

#: Grid keys the sweep handles itself (not fields of the case's Params), with their types.
SWEEP_KEYS: dict[str, type] = {"integrator": str, "dt_max": float, "frames": int, "repeat": int}
INTEGRATOR_NAMES = ("hybrid", "implicit", "explicit")

#: The metrics of a summary row (after the run name and the grid values), from the run's report.
SUMMARY_COLUMNS = (
    "status", "message", "skipped", "frames", "wall_seconds", "simulate_seconds",
    "substeps", "substeps.flesh", "substeps.skin", "dt_min.flesh", "dt_min.skin",
    "max_stretch.flesh", "max_stretch.skin", "min_J.flesh", "min_J.skin",
    "inverted.flesh", "inverted.skin", "nan", "attachment_max.flesh", "normal_offset_max.skin",
    "normal_offset_rms.skin", "sliding_max.skin", "check",
)


# --------------------------------------------------------------------------------------------
# the grid


def parse_grid(items: Sequence[str]) -> dict[str, list[str]]:
    """``['key=v1,v2', ...]`` → ``{key: ['v1', 'v2']}`` (values as typed; ``;`` separates them
    instead of ``,`` when a value is itself a comma-separated tuple). A repeated key is an error."""
    grid: dict[str, list[str]] = {}
    for item in items or ():
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--grid {item!r}: expected key=v1,v2,...")
        if key in grid:
            raise UsageError(f"--grid {key}: given twice; list every value in one --grid {key}=...")
        parts = [v.strip() for v in values.split(";" if ";" in values else ",")]
        if not parts or any(not v for v in parts):
            raise UsageError(f"--grid {item!r}: an empty value")
        grid[key] = parts
    return grid


def grid_points(grid: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """The cartesian product of ``grid`` as dicts, the first key varying slowest."""
    keys = list(grid)
    return [dict(zip(keys, values, strict=True)) for values in itertools.product(*(grid[k] for k in keys))]


_UNSAFE = re.compile(r"[^A-Za-z0-9._+=-]")


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def run_name(point: Mapping[str, Any]) -> str:
    """``run-key=value,key=value`` (characters unsafe in a file name replaced by ``_``)."""
    if not point:
        return "run"
    return "run-" + ",".join(_UNSAFE.sub("_", f"{k}={_text(v)}") for k, v in point.items())


# --------------------------------------------------------------------------------------------
# the runs' specifications


def plan(case: str, points: Sequence[Mapping[str, Any]],
         fixed: Optional[Mapping[str, Any]] = None, integrator: Optional[str] = None,
         frames: Optional[int] = None, max_substeps: Optional[int] = None,
         name: Optional[str] = None) -> list[tuple[dict, dict]]:
    """``(point, spec)`` per point of a sweep of the case at the import path ``case``, called
    ``name`` (default: the path) in messages and reports (validated; see :func:`sweep`)."""
    name = name or case
    return _specs(name, case, load_case(case), points, fixed or {}, integrator, frames,
                  max_substeps)


def _specs(case_name: str, case_path: str, case, points: Sequence[Mapping[str, Any]],
           fixed: Mapping[str, Any], integrator: Optional[str], frames: Optional[int],
           max_substeps: Optional[int]) -> list[tuple[dict, dict]]:
    """``(point, spec)`` per point: the point's values coerced, and everything a run depends on.

    ``case`` is the case loaded from ``case_path``; ``case_name`` the name the user gave it. The
    spec is what ``sweep.json`` holds and what a re-run compares: a finished run is skipped only if
    its spec is equal; its ``case`` is the name (the run reports carry it), its ``case_path`` what a
    worker loads. Raises :class:`UsageError` for an unknown key or a bad value.
    """
    fields = {f.name for f in dataclasses.fields(case.Params)}
    base = apply_overrides(case.Params(), case_overrides(fixed), case_name)
    check_scene_settings(fixed, case_name)
    out = []
    for raw in points:
        unknown = [k for k in raw if k not in fields and k not in SWEEP_KEYS
                   and k.partition(".")[0] not in SCENE_SETTINGS]
        if unknown:
            raise UsageError(f"case {case_name}: unknown grid key {unknown[0]!r}; valid keys: "
                             f"{', '.join(sorted(fields | set(SWEEP_KEYS)))}")
        point, overrides = {}, dict(fixed or {})
        run = {"integrator": integrator, "dt_max": None, "frames": frames, "repeat": None}
        for key, value in raw.items():
            if key.partition(".")[0] in SCENE_SETTINGS:  # newton.linear_solver=..., checked now
                check_scene_settings({key: value}, case_name)
                point[key] = value if isinstance(value, str) else _plain(value)
                overrides[key] = point[key]
                continue
            if key in fields:
                params = apply_overrides(base, {key: value}, case_name)
                point[key] = _plain(getattr(params, key))
                overrides[key] = value if isinstance(value, str) else _plain(value)
                if key == "integrator":
                    run["integrator"] = point[key]
                continue
            try:
                coerced = SWEEP_KEYS[key](value) if not isinstance(value, str) else \
                    SWEEP_KEYS[key](value.strip())
            except ValueError:
                expected = {float: "a number", int: "an integer"}.get(SWEEP_KEYS[key], "a string")
                raise UsageError(f"grid {key}={value!r}: expected {expected}") from None
            if key == "integrator" and coerced not in INTEGRATOR_NAMES:
                raise UsageError(f"grid integrator={value!r}: expected one of "
                                 f"{', '.join(INTEGRATOR_NAMES)}")
            if key == "dt_max" and not (coerced > 0 and math.isfinite(coerced)):
                raise UsageError(f"grid dt_max={value!r}: must be finite and > 0 (s)")
            if key in ("frames",) and coerced < 1:
                raise UsageError(f"grid frames={value!r}: must be >= 1")
            point[key] = coerced
            run[key] = coerced
        if run["integrator"] is not None and "integrator" in fields:
            overrides["integrator"] = run["integrator"]  # Params and run agree on what ran
        params = apply_overrides(base, case_overrides(overrides), case_name)
        spec = {"case": case_name, "case_path": case_path,
                "overrides": {k: _plain(v) for k, v in overrides.items()},
                "parameters": _plain(params), "integrator": run["integrator"],
                "dt_max": run["dt_max"], "frames": run["frames"], "repeat": run["repeat"],
                "max_substeps": max_substeps}
        out.append((point, json.loads(json.dumps(spec))))
    return out


# --------------------------------------------------------------------------------------------
# one run (on a worker)


class _SubstepBudget:
    """At most ``per_frame`` adaptive substeps per layer and frame, or a ``SimulationError``.

    It counts the frame loop's ``stable_dt`` calls (one per adaptive substep) through an instance
    attribute on this scene's models, and is reset by the runner's per-frame progress callback.
    """

    def __init__(self, scene, per_frame: int, first_frame: int):
        from .simulate import SimulationError

        self.per_frame, self.frame = int(per_frame), int(first_frame)
        self.counts: dict[str, int] = {}
        self.smallest: dict[str, float] = {}
        for layer in ("flesh", "skin"):
            model = getattr(scene, layer)
            if model is None:
                continue
            original = model.stable_dt

            def counted(x, v, rest, _original=original, _layer=layer):
                n = self.counts.get(_layer, 0) + 1
                self.counts[_layer] = n
                if n > self.per_frame:
                    raise SimulationError(
                        f"frame {self.frame}: step collapsed: more than {self.per_frame} {_layer} "
                        f"substeps in one frame (substep budget; smallest step "
                        f"{self.smallest.get(_layer, float('nan')):.3g} s)")
                dt, info = _original(x, v, rest)
                self.smallest[_layer] = min(self.smallest.get(_layer, math.inf), dt)
                return dt, info

            model.stable_dt = counted

    def frame_done(self, frame, total, wall) -> None:
        self.counts.clear()
        self.smallest.clear()
        self.frame = frame.index + 1


def _finished(run_dir: Path, spec: Mapping, skip_failed: bool = False) -> Optional[dict]:
    """The run's report if ``run_dir`` holds a finished run of ``spec`` (else None)."""
    try:
        with open(run_dir / SWEEP_FILE, encoding="utf-8") as fh:
            recorded = json.load(fh)
        report = read_report(run_dir)
    except (OSError, ValueError):
        return None
    if recorded != spec or report.get("parameters") != spec["parameters"]:
        return None
    if report.get("status") == "complete" or (skip_failed and report.get("status") == "failed"):
        return report
    return None


def _resumable(run_dir: Path, spec: Mapping) -> bool:
    try:
        with open(run_dir / SWEEP_FILE, encoding="utf-8") as fh:
            recorded = json.load(fh)
        report = read_report(run_dir)
    except (OSError, ValueError):
        return False
    return (recorded == spec and report.get("status") == "interrupted"
            and report.get("parameters") == spec["parameters"]
            and (run_dir / "checkpoint.npz").exists())


def _limit_threads(threads: int) -> None:
    try:
        import numba

        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    except Exception:  # numba absent or its threading layer refuses: the default stands
        pass


def warm_up(specs: Sequence[Mapping[str, Any]], threads: int = 1) -> float:
    """Compile and load what the runs of ``specs`` will call (numba kernels, imports), so the
    first run on a worker is timed like the others: each spec's scene is built and run for one
    frame of 0.1 ms. Never raises; returns the seconds it took."""
    import warnings

    t0 = time.perf_counter()
    _limit_threads(threads)
    for spec in specs:
        try:
            case = load_case(spec["case_path"])
            scene = case.build(apply_overrides(case.Params(), case_overrides(spec["overrides"]), spec["case"]))
            apply_scene_settings(scene, spec["overrides"], spec["case"])
            scene.fps, scene.dt_max = 1.0e4, None
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                for _ in simulate(scene, integrator=spec["integrator"], frames=1):
                    pass
        except Exception:  # a point that cannot run says so in its own run
            continue
    return time.perf_counter() - t0


def warm_workers(client, specs: Sequence[Mapping[str, Any]], threads: int = 1) -> None:
    """:func:`warm_up` on every worker of ``client`` with one spec per (case, integrator,
    material) of ``specs``; returns when every worker is done."""
    from dask.distributed import wait

    first: dict = {}
    for spec in specs:  # materials compile their own kernels; resolutions share them
        material = spec["parameters"].get("material") if isinstance(spec["parameters"], dict) \
            else None
        first.setdefault((spec["case_path"], spec["integrator"], material), spec)
    addresses = list(client.scheduler_info(n_workers=-1)["workers"])
    wait([client.submit(warm_up, list(first.values()), threads, workers=[a],
                        allow_other_workers=False, pure=False) for a in addresses])


def run_point(task: Mapping[str, Any]) -> dict:
    """Run one point of a sweep (the task a worker executes); returns its summary row.

    ``task``: ``run_dir``, ``name``, ``point`` (grid values), ``spec`` (see :func:`_specs`),
    ``threads`` (numba threads in this run), ``skip_failed``, ``command``. A finished run is not
    redone; an interrupted one of the same spec resumes from its checkpoint. Simulation failures
    (and usage errors) are the run's result, in its report and row; anything else (an I/O error, a
    lost worker) propagates, so Dask retries the task.
    """
    run_dir = Path(task["run_dir"])
    spec, point = task["spec"], dict(task["point"])
    done = _finished(run_dir, spec, task.get("skip_failed", False))
    if done is not None:
        return summary_row(task["name"], point, done, skipped=True)
    _limit_threads(task.get("threads", 1))
    t0 = time.perf_counter()
    try:
        case = load_case(spec["case_path"])
        params = apply_overrides(case.Params(), case_overrides(spec["overrides"]), spec["case"])
        scene = case.build(params)
        apply_scene_settings(scene, spec["overrides"], spec["case"])
    except (UsageError, ValueError, TypeError) as err:
        return summary_row(task["name"], point, None, error=f"{type(err).__name__}: {err}")
    build_seconds = time.perf_counter() - t0
    if spec["dt_max"] is not None:
        scene.dt_max = float(spec["dt_max"])
    run_dir.mkdir(parents=True, exist_ok=True)
    resume = _resumable(run_dir, spec)
    first = 0
    if resume:
        first = int(read_report(run_dir).get("frames_completed") or 0)
    write_json(run_dir / SWEEP_FILE, spec)
    budget = _SubstepBudget(scene, spec["max_substeps"], first) if spec["max_substeps"] else None
    kwargs = dict(frames=spec["frames"], integrator=spec["integrator"], render=False,
                  progress=budget.frame_done if budget else None,
                  check=getattr(case, "check", None), case=spec["case"],
                  summary=case_summary(case), overrides=spec["overrides"],
                  build_seconds=build_seconds, command=task.get("command"))
    try:
        try:
            result = run_scene(scene, run_dir, resume=resume, **kwargs)
        except UsageError:
            if not resume:
                raise
            # an unusable checkpoint (e.g. killed while the first frames were written): start over
            budget = _SubstepBudget(scene, spec["max_substeps"], 0) if spec["max_substeps"] else None
            kwargs["progress"] = budget.frame_done if budget else None
            result = run_scene(scene, run_dir, resume=False, **kwargs)
    except (UsageError, SimulationError, ArithmeticError, ValueError, RuntimeError) as err:
        # the runner has written a 'failed' report; the failure is this point's result
        try:
            report = read_report(run_dir)
        except UsageError:
            report = None
        return summary_row(task["name"], point, report, error=f"{type(err).__name__}: {err}")
    return summary_row(task["name"], point, result.report)


# --------------------------------------------------------------------------------------------
# summary


def summary_row(name: str, point: Mapping[str, Any], report: Optional[Mapping],
                skipped: bool = False, error: Optional[str] = None) -> dict:
    """A summary row: the run's name, its grid values, then :data:`SUMMARY_COLUMNS` from its
    report (per layer ``metric.layer``; missing values are ``None``)."""
    row: dict[str, Any] = {"run": name, **point}
    row.update({key: None for key in SUMMARY_COLUMNS})
    row["skipped"] = bool(skipped)
    if report is None:
        row["status"], row["message"] = "error", error
        return row
    row["status"] = report.get("status")
    row["message"] = report.get("message") or error
    row["frames"] = report.get("frames_completed")
    seconds = report.get("seconds", {})
    row["wall_seconds"] = seconds.get("total")
    row["simulate_seconds"] = seconds.get("simulate")
    substeps = report.get("substeps", {})
    row["substeps"] = int(sum(substeps.values())) if substeps else None
    for layer in ("flesh", "skin"):
        row[f"substeps.{layer}"] = substeps.get(layer)
        row[f"dt_min.{layer}"] = (report.get("dt", {}).get(layer) or {}).get("min")
        row[f"max_stretch.{layer}"] = report.get("max_stretch", {}).get(layer)
        row[f"min_J.{layer}"] = report.get("min_J", {}).get(layer)
        row[f"inverted.{layer}"] = report.get("inverted_elements", {}).get(layer)
    row["nan"] = report.get("nan")
    errors = report.get("tracking_error", {})
    row["attachment_max.flesh"] = errors.get("flesh", {}).get("attachment_max")
    for key in ("normal_offset_max", "normal_offset_rms", "sliding_max"):
        row[f"{key}.skin"] = errors.get("skin", {}).get(key)
    check = report.get("check")
    row["check"] = None if check is None else bool(check.get("passed"))
    return row


def write_summary(out_dir: PathLike, rows: Sequence[Mapping], meta: Mapping) -> tuple[Path, Path]:
    """``summary.json`` ({**meta, rows}) and ``summary.csv`` (one line per row), atomically."""
    out_dir = Path(out_dir)
    json_path = write_json(out_dir / SUMMARY_JSON, {**meta, "rows": list(rows)})
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    buffer = _io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
    text = buffer.getvalue()
    csv_path = atomic_write(out_dir / SUMMARY_CSV,
                            lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    return json_path, csv_path


def read_summary(out_dir: PathLike) -> dict:
    with open(Path(out_dir) / SUMMARY_JSON, encoding="utf-8") as fh:
        return json.load(fh)


# --------------------------------------------------------------------------------------------
# the cluster


def start_client(scheduler: Optional[str] = None, workers: Optional[int] = None):
    """A ``dask.distributed.Client``: connected to ``scheduler``, or on a new LocalCluster of
    ``workers`` single-threaded worker processes (default: the CPU count). Returns
    ``(client, cluster)``; ``cluster`` is None when joining a scheduler. Raises
    :class:`UsageError` when dask.distributed is not installed."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise UsageError(DASK_HINT) from None
    if scheduler:
        return Client(scheduler), None
    n = int(workers or os.cpu_count() or 1)
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    return Client(cluster), cluster


@contextmanager
def client_session(client=None, scheduler: Optional[str] = None, workers: Optional[int] = None):
    """The ``client`` given, left open; or one from :func:`start_client`, closed (with its
    LocalCluster) on the way out."""
    if client is not None:
        yield client
        return
    client, cluster = start_client(scheduler, workers)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@dataclass
class SweepResult:
    """What a sweep did: a row per point (in grid order) and the summary files."""

    out_dir: Path
    rows: list
    summary_json: Path
    summary_csv: Path
    seconds: float
    meta: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(row["status"] == "complete" for row in self.rows)

    def row(self, **values) -> dict:
        """The one row whose grid values include ``values``."""
        found = [r for r in self.rows if all(r.get(k) == v for k, v in values.items())]
        if len(found) != 1:
            raise KeyError(f"{len(found)} rows match {values}")
        return found[0]


def sweep(case: str, grid: Optional[Mapping[str, Sequence[Any]]] = None,
          points: Optional[Sequence[Mapping[str, Any]]] = None,
          fixed: Optional[Mapping[str, Any]] = None, integrator: Optional[str] = None,
          frames: Optional[int] = None, out: Optional[PathLike] = None,
          scheduler: Optional[str] = None, workers: Optional[int] = None, client=None,
          max_substeps: Optional[int] = None, skip_failed: bool = False, threads: int = 1,
          progress: Optional[Callable[[dict, int, int], None]] = None,
          warm: bool = False, command: Optional[Sequence[str]] = None,
          name: Optional[str] = None) -> SweepResult:
    """Run every point of ``grid`` (or ``points``) of ``case`` as an independent Dask task.

    Parameters
    ----------
    case : the case's import path, ``package.module[:attribute]`` (:func:`skinsim.params.load_case`;
        for a registered name, ``skinsim.cases.case_path(name)`` gives it); the workers import it
    name : what the summary, the run reports and the default ``out`` call the case (default:
        ``case``), e.g. the registered name the user typed
    grid : {key: [values]}; values as strings (typed like ``--set``) or values
    points : explicit points instead of a grid (e.g. a speed paired with its frame count)
    fixed : ``--set`` overrides shared by every point
    integrator, frames : defaults for points that do not set them (None: the case's)
    out : the sweep directory (default ``runs/sweep-<case>``)
    scheduler, workers, client : where to run (see :func:`start_client`); a given ``client`` is
        used as is and left open
    max_substeps : substep budget per layer and frame (None: the frame loop's own limit)
    skip_failed : also skip runs whose report says 'failed' (a simulation failure is a result)
    threads : numba threads per run
    progress : callable(row, done, total) after every finished point
    warm : first run :func:`warm_up` on every worker (one spec per integrator), so that compile
        and import time is not in the first run's wall time (for timing studies)

    Returns a :class:`SweepResult`; ``summary.json``/``.csv`` are rewritten after every finished
    point, so an interrupted sweep leaves the rows it has.
    """
    if (grid is None) == (points is None):
        raise UsageError("sweep: give a grid or a list of points (one of them)")
    if points is None:
        if not grid:
            raise UsageError("sweep: the grid is empty (give at least one --grid key=v1,v2)")
        points = grid_points(grid)
    points = [dict(p) for p in points]
    if max_substeps is not None and int(max_substeps) < 1:
        raise UsageError(f"max_substeps: must be >= 1, got {max_substeps}")
    if integrator is not None and integrator not in INTEGRATOR_NAMES:
        raise UsageError(f"integrator: expected one of {', '.join(INTEGRATOR_NAMES)}")
    case_name = name or case
    specs = _specs(case_name, case, load_case(case), points, fixed or {}, integrator, frames,
                   max_substeps)
    out_dir = Path(out) if out is not None else Path("runs") / f"sweep-{case_name.replace(':', '.')}"
    names = [run_name(point) for point, _ in specs]
    if len(set(names)) != len(names):
        names = [f"{n}#{i}" if names.count(n) > 1 else n for i, n in enumerate(names)]
        names = [_UNSAFE.sub("_", n) for n in names]
    meta = {"case": case_name, "case_path": case, "grid": {k: list(v) for k, v in grid.items()} if grid else None,
            "points": None if grid else points, "fixed": dict(fixed or {}),
            "integrator": integrator, "frames": frames, "max_substeps": max_substeps,
            "scheduler": scheduler or "LocalCluster", "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: list[Optional[dict]] = [None] * len(specs)
    tasks = []
    for i, ((point, spec), name) in enumerate(zip(specs, names, strict=True)):
        run_dir = out_dir / name
        done = _finished(run_dir, spec, skip_failed)
        if done is not None:  # no need to reach the cluster for it
            rows[i] = summary_row(name, point, done, skipped=True)
            continue
        tasks.append((i, {"run_dir": os.fspath(run_dir.resolve()), "name": name, "point": point,
                          "spec": spec, "threads": threads, "skip_failed": skip_failed,
                          "command": list(command) if command else ["skinsim.sweep", case]}))

    t0 = time.perf_counter()

    def save():
        write_summary(out_dir, [r for r in rows if r is not None],
                      {**meta, "seconds": time.perf_counter() - t0})

    save()
    finished = sum(r is not None for r in rows)
    if progress:
        for r in rows:
            if r is not None:
                progress(r, finished, len(rows))
    if tasks:
        with client_session(client, scheduler,
                            workers or min(len(tasks), os.cpu_count() or 1)) as client:
            from dask.distributed import as_completed

            if warm:
                warm_workers(client, [task["spec"] for _, task in tasks], threads)
            futures = {}
            for i, task in tasks:
                future = client.submit(run_point, task, pure=False, retries=2,
                                       key=f"skinsim-run-{task['name']}-{os.urandom(4).hex()}")
                futures[future] = (i, task)
            for future in as_completed(futures):
                i, task = futures[future]
                try:
                    rows[i] = future.result()
                except Exception as err:  # the task failed after its retries (or its worker died)
                    rows[i] = summary_row(task["name"], task["point"], None,
                                          error=f"{type(err).__name__}: {err}")
                finished += 1
                save()
                if progress:
                    progress(rows[i], finished, len(rows))
    seconds = time.perf_counter() - t0
    meta["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    meta["seconds"] = seconds
    json_path, csv_path = write_summary(out_dir, rows, meta)
    return SweepResult(out_dir, list(rows), json_path, csv_path, seconds, meta)


def format_rows(rows: Sequence[Mapping], keys: Sequence[str]) -> str:
    """A plain-text table of ``rows``: the run name, the grid ``keys`` and the key metrics."""
    cols = ["run", *keys, "status", "wall_seconds", "substeps", "max_stretch", "min_J"]
    table = []
    for row in rows:
        layer = "skin" if row.get("max_stretch.skin") is not None and \
            row.get("max_stretch.flesh") is None else "flesh"
        line = {"run": row["run"], **{k: row.get(k) for k in keys}, "status": row["status"]
                + (" (skipped)" if row.get("skipped") else ""),
                "wall_seconds": row.get("wall_seconds"), "substeps": row.get("substeps"),
                "max_stretch": row.get(f"max_stretch.{layer}"), "min_J": row.get(f"min_J.{layer}")}
        table.append({k: ("-" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v))
                      for k, v in line.items()})
    widths = {c: max([len(c)] + [len(t[c]) for t in table]) for c in cols}
    lines = ["  ".join(f"{c:<{widths[c]}}" for c in cols)]
    lines += ["  ".join(f"{t[c]:<{widths[c]}}" for c in cols) for t in table]
    return "\n".join(lines)
