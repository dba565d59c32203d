"""Running a sweep: every point's task submitted to the cluster, the rows gathered as they finish
and the summary rewritten after each (:func:`sweep`, :class:`SweepResult`).

Touches only the sweep directory it is given (and the cluster it starts or joins).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from ..atomic import PathLike
from ..params import UsageError, load_case
from .cluster import client_session
from .grid import _UNSAFE, INTEGRATOR_NAMES, _specs, check_points, grid_points, run_name
from .summary import summary_row, write_summary
from .worker import _finished, run_point, warm_workers

__all__ = ["sweep", "SweepResult"]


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


def sweep(
    case: str,
    grid: Mapping[str, Sequence[Any]] | None = None,
    points: Sequence[Mapping[str, Any]] | None = None,
    fixed: Mapping[str, Any] | None = None,
    integrator: str | None = None,
    frames: int | None = None,
    out: PathLike | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    client=None,
    max_substeps: int | None = None,
    skip_failed: bool = False,
    threads: int = 1,
    progress: Callable[[dict, int, int], None] | None = None,
    warm: bool = False,
    command: Sequence[str] | None = None,
    name: str | None = None,
) -> SweepResult:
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
    loaded = load_case(case)
    specs = _specs(case_name, case, loaded, points, fixed or {}, integrator, frames, max_substeps)
    out_dir = Path(out) if out is not None else Path("runs") / f"sweep-{case_name.replace(':', '.')}"
    names = [run_name(point) for point, _ in specs]
    if len(set(names)) != len(names):
        names = [f"{n}#{i}" if names.count(n) > 1 else n for i, n in enumerate(names)]
        names = [_UNSAFE.sub("_", n) for n in names]
    meta: dict[str, Any] = {
        "case": case_name,
        "case_path": case,
        "grid": {k: list(v) for k, v in grid.items()} if grid else None,
        "points": None if grid else points,
        "fixed": dict(fixed or {}),
        "integrator": integrator,
        "frames": frames,
        "max_substeps": max_substeps,
        "scheduler": scheduler or "LocalCluster",
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    rows: list[dict | None] = [None] * len(specs)
    tasks: list[tuple[int, dict[str, Any]]] = []
    for i, ((point, spec), name) in enumerate(zip(specs, names, strict=True)):
        run_dir = out_dir / name
        done = _finished(run_dir, spec, skip_failed)
        if done is not None:  # no need to reach the cluster for it
            rows[i] = summary_row(name, point, done, skipped=True)
            continue
        tasks.append(
            (
                i,
                {
                    "run_dir": os.fspath(run_dir.resolve()),
                    "name": name,
                    "point": point,
                    "spec": spec,
                    "threads": threads,
                    "skip_failed": skip_failed,
                    "command": list(command) if command else ["skinsim.sweep", case],
                },
            )
        )

    # every point that will run is built now (no simulation): a value that fails only at build
    # time (a NaN, a negative modulus, no frames) is one line before any worker starts
    check_points(case_name, loaded, [(task["point"], task["spec"]) for _, task in tasks])
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def save():
        write_summary(out_dir, [r for r in rows if r is not None], {**meta, "seconds": time.perf_counter() - t0})

    save()
    finished = sum(r is not None for r in rows)
    if progress:
        for r in rows:
            if r is not None:
                progress(r, finished, len(rows))
    if tasks:
        with client_session(client, scheduler, workers or min(len(tasks), os.cpu_count() or 1)) as client:
            from dask.distributed import as_completed

            if warm:
                warm_workers(client, [task["spec"] for _, task in tasks], threads)
            futures = {}
            for i, task in tasks:
                future = client.submit(
                    run_point, task, pure=False, retries=2, key=f"skinsim-run-{task['name']}-{os.urandom(4).hex()}"
                )
                futures[future] = (i, task)
            for future in as_completed(futures):
                i, task = futures[future]
                try:
                    row = future.result()
                except Exception as err:  # the task failed after its retries (or its worker died)
                    row = summary_row(task["name"], task["point"], None, error=f"{type(err).__name__}: {err}")
                rows[i] = row
                finished += 1
                save()
                if progress:
                    progress(row, finished, len(rows))
    seconds = time.perf_counter() - t0
    meta["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    meta["seconds"] = seconds
    complete = cast(list[dict], rows)  # every point has its row now
    json_path, csv_path = write_summary(out_dir, complete, meta)
    return SweepResult(out_dir, list(complete), json_path, csv_path, seconds, meta)
