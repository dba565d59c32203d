"""One point of a sweep, as a worker runs it: the substep budget, skipping a finished run, resuming
an interrupted one, and warming a worker up (numba kernels, imports) before a timed run.

Touches only the run directory of its task (``runner.run_scene`` writes every file atomically).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..io import write_json
from ..params import UsageError, apply_overrides, apply_scene_settings, case_overrides, case_summary, load_case
from ..rundir import read_report
from ..runner import run_scene
from ..simulate import SimulationError, simulate
from .summary import summary_row

__all__ = ["run_point", "warm_up", "warm_workers", "SWEEP_FILE"]

SWEEP_FILE = "sweep.json"


class _SubstepBudget:
    """At most ``per_frame`` adaptive substeps per layer and frame, or a ``SimulationError``.

    It counts the frame loop's ``stable_dt`` calls (one per adaptive substep) through an instance
    attribute on this scene's models, and is reset by the runner's per-frame progress callback.
    """

    def __init__(self, scene, per_frame: int, first_frame: int):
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
                        f"{self.smallest.get(_layer, float('nan')):.3g} s)"
                    )
                dt, info = _original(x, v, rest)
                self.smallest[_layer] = min(self.smallest.get(_layer, math.inf), dt)
                return dt, info

            model.stable_dt = counted

    def frame_done(self, frame, total, wall) -> None:
        self.counts.clear()
        self.smallest.clear()
        self.frame = frame.index + 1


def _finished(run_dir: Path, spec: Mapping, skip_failed: bool = False) -> dict | None:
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
    return (
        recorded == spec
        and report.get("status") == "interrupted"
        and report.get("parameters") == spec["parameters"]
        and (run_dir / "checkpoint.npz").exists()
    )


def _limit_threads(threads: int) -> None:
    try:
        import numba

        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))  # type: ignore[attr-defined]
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
        material = spec["parameters"].get("material") if isinstance(spec["parameters"], dict) else None
        first.setdefault((spec["case_path"], spec["integrator"], material), spec)
    addresses = list(client.scheduler_info(n_workers=-1)["workers"])
    wait(
        [
            client.submit(warm_up, list(first.values()), threads, workers=[a], allow_other_workers=False, pure=False)
            for a in addresses
        ]
    )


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
    kwargs = dict(
        frames=spec["frames"],
        integrator=spec["integrator"],
        render=False,
        progress=budget.frame_done if budget else None,
        check=getattr(case, "check", None),
        case=spec["case"],
        summary=case_summary(case),
        overrides=spec["overrides"],
        build_seconds=build_seconds,
        command=task.get("command"),
        predict=not spec["max_substeps"],  # a sweep's own substep budget stops a runaway point
    )
    try:
        try:
            result = run_scene(scene, run_dir, resume=resume, overwrite=not resume, **kwargs)
        except UsageError:
            if not resume:
                raise
            # an unusable checkpoint (e.g. killed while the first frames were written): start over
            budget = _SubstepBudget(scene, spec["max_substeps"], 0) if spec["max_substeps"] else None
            kwargs["progress"] = budget.frame_done if budget else None
            result = run_scene(scene, run_dir, resume=False, overwrite=True, **kwargs)
    except (UsageError, SimulationError, ArithmeticError, ValueError, RuntimeError) as err:
        # the runner has written a 'failed' report; the failure is this point's result
        try:
            report = read_report(run_dir)
        except UsageError:
            report = None
        return summary_row(task["name"], point, report, error=f"{type(err).__name__}: {err}")
    return summary_row(task["name"], point, result.report)
