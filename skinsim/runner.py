"""Running a scene into a run directory: the frame loop, its report, checkpoints, check and snapshots.

``run_case(case, overrides, ...)`` builds a case (a module or object with ``Params``, ``build`` and
optionally ``check``; the command line resolves a name to it with ``skinsim.cases.resolve_case``)
with ``--set`` style parameter overrides (:mod:`skinsim.params`) and hands the scene to
``run_scene(scene, out_dir, ...)``, which drives :func:`skinsim.simulate.simulate` and, after every
frame, writes the frame, the report and (every ``checkpoint_every`` frames and at the last one) the
checkpoint into the run directory (:mod:`skinsim.rundir`; the fields are
:func:`skinsim.fields.layer_fields`).

After the last frame it runs the case's ``check(scene, frames)`` (recorded in the report; a failed
check fails the run) and renders snapshots (``snapshots/frame.NNNN.png`` of the first, middle and
last frame and ``snapshots/animation.gif``, :func:`skinsim.pictures.render_run`) when
:func:`skinsim.render.probe_rendering` says it can.
``resume=True`` continues from ``checkpoint.npz`` and appends to the series; the frames are those
of an uninterrupted run (bit for bit where the frame loop keeps nothing outside the ``State``; to
round-off, ~1e-16 relative, while the assembler warm-starts its SVD from the last one).

This module never imports a case. It touches only the run directory it is given (and stderr for
progress and notices). The run layer's public names stay importable from here.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .assembly.kernel_api import kernels_cached as _kernels_cached
from .calibrate import write_calibration
from .fields import CELL_FIELDS, layer_fields
from .io import _plain
from .params import (
    UsageError,
    apply_overrides,
    apply_scene_settings,
    case_overrides,
    case_summary,
    parse_set,
    scene_overrides,
)
from .pictures import render_run
from .report_page import write_report_page
from .rundir import (
    CHECKPOINT,
    CHECKPOINT_PREVIOUS,
    FORMATS,
    LAYERS,
    REPORT,
    SNAPSHOTS,
    USD_FILE,
    _append_frame,
    _clear_outputs,
    _earliest_bad_frame,
    _layers,
    _light_copy,
    _notice,
    _now,
    _Output,
    _rebuilt_frames,
    _recorded,
    _remove_temp_files,
    _render_info,
    _resume_point,
    _rewrite_frames,
    _summaries,
    _with_frames,
    _write_report,
    frame_stats,
    read_report,
    report_schema,
)
from .runguard import (
    LOCK,
    _build,
    _Heartbeat,
    _Progress,
    _RunLock,
    _write_failure,
    _writing,
    check_out_dir,
    predict_substeps,
)
from .simulate import INTEGRATORS, Frame, Scene, SimulationError, simulate
from .state import save_checkpoint

__all__ = [
    "UsageError",
    "RunResult",
    "run_case",
    "run_scene",
    "render_run",
    "apply_overrides",
    "parse_set",
    "layer_fields",
    "read_report",
    "report_schema",
    "check_out_dir",
    "REPORT",
    "CHECKPOINT",
    "CHECKPOINT_PREVIOUS",
    "LOCK",
    "USD_FILE",
    "SNAPSHOTS",
    "FORMATS",
    "LAYERS",
    "CELL_FIELDS",
]

PathLike = str | os.PathLike


@dataclass
class RunResult:
    """What a run did.

    Attributes
    ----------
    out_dir : Path
        The run directory.
    status : 'complete' | 'interrupted' | 'failed'
    message : str or None
        Why it failed or stopped.
    report : dict
        The run report as written to ``report.json``.
    frames : list of Frame
        The frames of this invocation, in order (states hold t, x, v and the skin binding; ``rest``
        only on the last frame); after a resume of a case with a check, preceded by the earlier
        frames rebuilt from the run directory (stats from the report; t, x, v from the VTU series,
        no skin control; from a USD cache stats only). Only the last with ``keep_frames=False``.
    pictures : list of Path
        Snapshot files written.
    """

    out_dir: Path
    status: str
    message: str | None
    report: dict
    frames: list = field(default_factory=list)
    pictures: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.status == "complete"


# --------------------------------------------------------------------------------------------
# running


def run_scene(
    scene: Scene,
    out_dir: PathLike,
    frames: int | None = None,
    integrator: str | None = None,
    fmt: str | None = None,
    render: bool = True,
    resume: bool = False,
    progress="auto",
    check: Callable | None = None,
    case: str | None = None,
    summary: str = "",
    overrides: Mapping[str, Any] | None = None,
    checkpoint_every: int = 1,
    build_seconds: float = 0.0,
    command: Sequence[str] | None = None,
    overwrite: bool = False,
    predict: bool = True,
    mesh_warnings: Sequence[dict] = (),
    keep_frames: bool = True,
    kernels_cached: bool | None = None,
) -> RunResult:
    """Run ``scene`` into ``out_dir`` (:mod:`skinsim.rundir` says what is written).

    Parameters
    ----------
    frames : int or None
        Frames the run reaches (indices ``0 .. frames − 1``); default ``scene.frames``. With
        ``resume`` the run continues from its checkpoint up to this count.
    integrator : 'hybrid' | 'implicit' | 'midpoint' | 'explicit' or None (the scene's)
    fmt : 'vtu' | 'usd' or None
        Default: the run's own with ``resume``, else ``'vtu'``.
    render : bool
        Snapshots after the run (when off-screen rendering works).
    progress : 'auto' | 'bar' | 'lines' | None | callable(frame, total, wall_seconds)
    check : callable(scene, frames) or None
        The case's invariants; an ``AssertionError`` (or any exception) fails the run.
    checkpoint_every : int
        Checkpoint every k frames and at the last (a resume redoes the frames after it).
    overwrite : bool
        Replace the run in ``out_dir`` (without it, and without ``resume``, a run's folder is
        refused; a folder with other content always is: :func:`skinsim.rundir.check_out_dir`).

    predict : bool
        Predict the substeps a frame from the CFL before the first frame, warn or refuse beyond a
        budget (:func:`skinsim.runguard.predict_substeps`); a sweep with its own substep budget
        passes False.
    mesh_warnings : what the build changed in its input meshes (``report.json`` ``mesh_warnings``).
    keep_frames : bool
        Keep every frame's states in memory for :attr:`RunResult.frames` (False, without a
        ``check``: only the last frame, so memory stays flat over a long shot).
    kernels_cached : bool or None
        Whether numba's cache held the compiled kernels before ``scene`` was built (a first run then
        says it compiles them); None: asked now (:func:`run_case` asks before it builds, since the
        build compiles some of them).

    The run holds an exclusive lock on ``out_dir`` for its lifetime (a second run is refused). A
    resume keeps only the frames whose files are as written (size and hash), from the newest
    checkpoint generation before the first bad one (or from frame 0 when none is).

    Returns a :class:`RunResult`; a ``SimulationError`` or failed check gives status 'failed'.
    ``KeyboardInterrupt`` is recorded as 'interrupted' and re-raised.
    """
    t_start = time.perf_counter() - build_seconds  # the total counts the build the caller timed
    out_dir = Path(out_dir)
    if fmt is None:
        fmt = _recorded(out_dir, "format", "vtu") if resume else "vtu"
    if fmt not in FORMATS:
        raise UsageError(f"format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    integrator = integrator or scene.integrator
    if integrator not in INTEGRATORS:
        raise UsageError(f"integrator: expected one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    if resume and overwrite:
        raise UsageError("--resume and --overwrite: choose one (continue the run, or replace it)")
    if int(checkpoint_every) < 1:
        raise UsageError(f"checkpoint_every: must be >= 1, got {checkpoint_every}")
    total = scene.frames if frames is None else int(frames)
    if total < 1:
        raise UsageError(f"frames: must be >= 1, got {total}")
    if fmt == "usd":
        try:
            import pxr  # noqa: F401
        except ImportError:
            from .io import USD_INSTALL_HINT

            raise UsageError(f"--format usd needs usd-core, which is not installed: {USD_INSTALL_HINT}") from None
    case = case or scene.name
    # a runaway cost is refused before the run directory is touched; a resume's start is checked
    # by the frame loop itself (its state is the checkpoint's)
    if predict and not resume:
        predict_substeps(scene, integrator)
    if check_out_dir(out_dir, resume=resume, overwrite=overwrite) == "new" and resume:
        _notice(f"{out_dir}: no run report yet (killed before its first write): starting the run at frame 0")
        resume = False
    out_dir.mkdir(parents=True, exist_ok=True)
    lock = _RunLock(out_dir, list(command) if command is not None else None)
    try:
        return _run_locked(
            scene, out_dir, total, integrator, fmt, render, resume, progress, check, case, summary,
            overrides, checkpoint_every, build_seconds, command, t_start, list(mesh_warnings),
            keep_frames or check is not None, kernels_cached,
        )  # fmt: skip
    finally:
        lock.release()


def _run_locked(
    scene, out_dir, total, integrator, fmt, render, resume, progress, check, case, summary,
    overrides, checkpoint_every, build_seconds, command, t_start, mesh_warnings, keep_frames,
    kernels_cached,
) -> RunResult:  # fmt: skip
    params = _plain(scene.params) if scene.params is not None else {}
    layers = _layers(scene)

    previous = None
    start_frame, start = 0, None
    if resume:
        previous = read_report(out_dir)
        for key, mine in (("case", case), ("integrator", integrator), ("format", fmt), ("parameters", params)):
            if previous.get(key) != mine:
                raise UsageError(
                    f"--resume: the run in {out_dir} has {key} {previous.get(key)!r}, "
                    f"this run {mine!r}; resume with the same settings"
                )
        _remove_temp_files(out_dir)
        point = _resume_point(scene, out_dir)
        if point is not None:
            bad = _earliest_bad_frame(out_dir, fmt, layers, previous.get("frames", []), point[0] + 1)
            if bad is not None:  # a frame it would keep is missing or changed: redo from before it
                _notice(f"{out_dir}: frame {bad} is not as written (missing or changed): simulating again from it")
                point = _resume_point(scene, out_dir, latest=bad - 1)
        if point is not None:
            last, start = point
            start_frame = last + 1
        else:  # killed before its first checkpoint (or every kept frame bad): nothing whole to continue from
            _clear_outputs(out_dir)
        if total < int(previous.get("frames_requested") or 0):
            _notice(
                f"--frames {total}: the run in {out_dir} reaches {previous.get('frames_requested')} frames; "
                "a resume never removes frames, so it continues to that count"
            )
            total = int(previous["frames_requested"])
    else:
        _clear_outputs(out_dir)

    report = (
        previous
        if previous is not None
        else {
            "schema": 1,
            "case": case,
            "summary": summary,
            "parameters": params,
            "overrides": dict(overrides or {}),
            "integrator": integrator,
            "format": fmt,
            "fps": scene.fps,
            "layers": layers,
            "resumed": [],
            "frames": [],
            "seconds": {},
            "check": None,
            "rendering": None,
            "render": _render_info(scene),
            "versions": {"skinsim": __version__, "numpy": np.__version__, "python": sys.version.split()[0]},
        }
    )
    report["command"] = list(command) if command is not None else list(sys.argv)
    if not resume or mesh_warnings:
        report["mesh_warnings"] = mesh_warnings
    report["frames_requested"] = max(total, start_frame)
    calibration = (scene.meta or {}).get("calibration")
    report["calibration"] = None
    if calibration is not None:  # thresholds=auto: the chosen values, the histograms and their chart
        files = write_calibration(calibration, out_dir)
        report["calibration"] = {
            **_plain(calibration.to_dict()),
            "files": {k: str(v.relative_to(out_dir)) for k, v in files.items()},
        }
    seconds = report.setdefault("seconds", {})
    stages = seconds.setdefault("simulate_stages", {})

    def add(stage: str, value: float) -> None:
        seconds[stage] = seconds.get(stage, 0.0) + value

    total_before = float(seconds.get("total", 0.0))

    def write_report() -> None:
        # every write counts the wall time so far: a run killed mid-way still adds its share
        seconds["total"] = total_before + (time.perf_counter() - t_start)
        _write_report(out_dir, report)

    add("build", build_seconds)
    kept = [f for f in report["frames"] if f["frame"] < start_frame]
    report["frames"] = kept
    report["outputs"] = {}
    report["check"] = None
    if resume:
        report["resumed"].append({"from_frame": start_frame, "at": _now()})
    if start is not None:
        report["checkpoint"] = {"file": CHECKPOINT, "frame": start_frame - 1}
    else:
        report["checkpoint"] = None
    summary = _summaries(report)  # the frames kept; the loop folds in each new one (no list grows)

    def set_status(status: str, message: str | None, stopped: int | None) -> None:
        report["status"], report["message"], report["stopped_at_frame"] = status, message, stopped

    kept_frames = _rebuilt_frames(scene, out_dir, fmt, kept) if (resume and check) else []
    result_frames: list[Frame] = list(kept_frames)
    pictures: list[Path] = []
    output = None
    todo = total - start_frame
    current = start_frame
    bar = beat = None
    try:
        output = _Output(scene, out_dir, fmt, start_frame - 1 if start is not None else None)
        report["outputs"] = output.outputs()
        _rewrite_frames(out_dir, report["frames"])
        set_status("interrupted", f"running (or killed) before frame {current} finished", current)
        write_report()
        if todo > 0:
            # whether numba's cache held the kernels before the scene was built (building it compiles
            # some of them: asked only now, the first run would not say it compiles)
            cached = _kernels_cached() if kernels_cached is None else kernels_cached
            if progress is not None and not cached:
                _notice(
                    "compiling the numba kernels for this machine (once, about a minute; cached afterwards "
                    "beside the package)"
                )
            bar = _Progress(progress, start_frame, total) if progress is not None else None
            loop = simulate(
                scene,
                integrator=integrator,
                frames=todo,
                start={k: v for k, v in (start or {}).items()},
                start_frame=start_frame,
            )
            last_frame = None
            if progress is not None and not callable(progress):
                beat = _Heartbeat()
            while True:
                t0 = time.perf_counter()
                if beat is not None:
                    beat.frame(current)
                try:
                    frame = next(loop)
                except StopIteration:
                    break
                wall = time.perf_counter() - t0
                add("simulate", wall)
                for key, value in frame.stats.get("seconds", {}).items():
                    stages[key] = stages.get(key, 0.0) + value
                # Order: the frame, then the report that counts it, then the checkpoint. A kill
                # between any two leaves a checkpoint no later than the report's last frame, so a
                # resume redoes at most the frames the report has not yet counted.
                t1 = time.perf_counter()
                files = _writing(out_dir / (USD_FILE if fmt == "usd" else "."), output.write, frame)
                _writing(out_dir / USD_FILE, output.save)
                add("write", time.perf_counter() - t1)
                entry = frame_stats(scene, frame, wall)
                if files:
                    entry["files"] = files
                _append_frame(out_dir, entry)
                summary.add(entry)
                summary.fill(report)
                current = frame.index + 1
                last_frame = frame
                if keep_frames or not result_frames:
                    result_frames.append(
                        dataclasses.replace(frame, flesh=_light_copy(frame.flesh), skin=_light_copy(frame.skin))
                    )
                else:  # a long shot without a check: only the last frame stays in memory
                    result_frames[-1] = frame
                set_status(
                    "interrupted",
                    f"running (or killed) after frame {frame.index}: resume with --resume"
                    if current < total
                    else "every frame done; checking the run",
                    current,
                )
                t1 = time.perf_counter()
                write_report()
                add("report", time.perf_counter() - t1)
                if (current - start_frame) % int(checkpoint_every) == 0 or current == total:
                    t1 = time.perf_counter()
                    save_checkpoint(
                        out_dir / CHECKPOINT,
                        previous=out_dir / CHECKPOINT_PREVIOUS,
                        **{layer: getattr(frame, layer) for layer in layers},
                    )
                    # the report says so from its next write on
                    report["checkpoint"] = {"file": CHECKPOINT, "frame": frame.index}
                    add("checkpoint", time.perf_counter() - t1)
                if bar is not None:
                    bar.update(frame, wall)
            if last_frame is not None and result_frames:
                # the last frame keeps its full states (rest included) for the check
                result_frames[-1] = dataclasses.replace(result_frames[-1], flesh=last_frame.flesh, skin=last_frame.skin)
        if beat is not None:
            beat.stop()
    except SimulationError as err:
        if beat is not None:
            beat.stop()
        if bar is not None:
            bar.close()
        set_status("failed", str(err), current)
        write_report()
        return RunResult(out_dir, "failed", str(err), _with_frames(report, out_dir), result_frames, pictures)
    except BaseException as err:
        if beat is not None:
            beat.stop()
        if bar is not None:
            bar.close()
        if isinstance(err, KeyboardInterrupt):
            set_status("interrupted", f"interrupted during frame {current}", current)
        elif isinstance(err, OSError):  # a full disk, a read-only folder: one line, earlier frames whole
            message = _write_failure(err, out_dir)
            set_status("failed", message, current)
            try:
                write_report()
            except OSError:
                pass  # the report of the last whole frame stays
            return RunResult(out_dir, "failed", message, _with_frames(report, out_dir), result_frames, pictures)
        else:
            set_status("failed", f"{type(err).__name__}: {err}", current)
        write_report()
        raise
    if bar is not None:
        bar.close()

    status, message = "complete", None
    if check is not None:
        t1 = time.perf_counter()
        try:
            values = check(scene, result_frames)
            report["check"] = {"passed": True, "values": _plain(values) if values else {}}
        except AssertionError as err:
            report["check"] = {"passed": False, "message": str(err) or "assertion failed"}
            status, message = "failed", f"check failed: {report['check']['message']}"
        except Exception as err:  # a broken check fails the run, it does not crash it
            report["check"] = {"passed": False, "message": f"{type(err).__name__}: {err}"}
            status, message = "failed", f"check raised {type(err).__name__}: {err}"
        add("check", time.perf_counter() - t1)
    set_status(status, message, None)
    write_report()

    say = _notice if progress is not None else None  # plain lines while pictures and the page are made
    if render:
        t1 = time.perf_counter()
        from .render import probe_rendering

        ok, why = probe_rendering()
        report["rendering"] = {"ok": ok, "message": why}
        if ok:
            try:
                pictures = render_run(out_dir, gif=True, progress=say)
            except Exception as err:  # pictures never fail a run
                report["rendering"] = {"ok": False, "message": f"{type(err).__name__}: {err}"}
                _notice(f"snapshots failed: {type(err).__name__}: {err}")
        else:
            _notice(f"no snapshots: {why}")
        report["outputs"]["snapshots"] = [str(p.relative_to(out_dir)) for p in pictures]
        add("render", time.perf_counter() - t1)
    t1 = time.perf_counter()
    try:  # the page shows what the run directory holds; it never fails a run
        page = write_report_page(out_dir, progress=say)
        report["outputs"]["report_page"] = page.name
    except Exception as err:
        _notice(f"report page failed: {type(err).__name__}: {err}")
    add("report_page", time.perf_counter() - t1)
    write_report()
    return RunResult(out_dir, status, message, _with_frames(report, out_dir), result_frames, pictures)


def run_case(
    case,
    params_overrides: Mapping[str, Any] | None = None,
    out_dir: PathLike | None = None,
    frames: int | None = None,
    integrator: str | None = None,
    fmt: str | None = None,
    render: bool = True,
    resume: bool = False,
    progress="auto",
    checkpoint_every: int = 1,
    command: Sequence[str] | None = None,
    name: str | None = None,
    overwrite: bool = False,
) -> RunResult:
    """Build ``case`` with ``params_overrides`` and run it (:func:`run_scene`).

    ``case`` is a case module or any object with ``Params`` and ``build(params)`` (and optionally
    ``check(scene, frames)``): ``skinsim.cases.resolve_case`` gives it for a registered name or an
    import path. ``name`` is what the report calls it (default: the last part of the module's name).
    ``out_dir`` defaults to ``runs/<name>``. With ``resume`` the parameters, integrator and format
    are those of the run in ``out_dir`` (given ones must agree; ``fmt=None`` takes the run's);
    ``frames`` may extend it. The output folder is checked before the case is built
    (:func:`skinsim.rundir.check_out_dir`; ``overwrite`` replaces a run there).
    Raises :class:`UsageError` (unknown parameter or value; a folder it must not write into; nothing
    to resume).
    """
    if name is None:
        name = str(getattr(case, "__name__", type(case).__name__)).rpartition(".")[2]
    out_dir = Path(out_dir) if out_dir is not None else Path("runs") / name
    base = case.Params()
    overrides = dict(params_overrides or {})
    # before any work; "new" on a resume: killed before its first report (run_scene says so)
    if check_out_dir(out_dir, resume=resume, overwrite=overwrite) == "run" and resume:
        previous = read_report(out_dir)
        if previous.get("case") != name:
            raise UsageError(f"--resume: {out_dir} holds a run of {previous.get('case')!r}, not {name!r}")
        recorded = {
            k: v for k, v in previous.get("parameters", {}).items() if k in {f.name for f in dataclasses.fields(base)}
        }
        base = apply_overrides(base, recorded, name)
        given = apply_overrides(base, case_overrides(overrides), name)
        changed = sorted(k for k in case_overrides(overrides) if getattr(given, k) != getattr(base, k))
        recorded_settings = scene_overrides(previous.get("overrides", {}))
        changed += sorted(
            f"{group}.{key}"
            for group, values in scene_overrides(overrides).items()
            for key, value in values.items()
            if str(recorded_settings.get(group, {}).get(key)) != str(value)
        )
        if changed:
            raise UsageError(
                f"--resume: --set {', '.join(changed)} differ from the run in "
                f"{out_dir}; a resumed run keeps its parameters"
            )
        overrides = previous.get("overrides", {})
        integrator = integrator or previous.get("integrator")
        if fmt is None:
            fmt = previous.get("format")
        if fmt != previous.get("format", fmt):
            raise UsageError(f"--resume: the run in {out_dir} is in format {previous.get('format')!r}, not {fmt!r}")
        if frames is None:
            frames = previous.get("frames_requested")
    params = apply_overrides(base, case_overrides(overrides), name)
    cached = _kernels_cached()  # before the build, which compiles some of the kernels
    t0 = time.perf_counter()
    scene, mesh_warnings = _build(case, params, name)
    apply_scene_settings(scene, overrides, name)
    build_seconds = time.perf_counter() - t0
    return run_scene(
        scene,
        out_dir,
        frames=frames,
        integrator=integrator,
        fmt=fmt,
        render=render,
        resume=resume,
        progress=progress,
        check=getattr(case, "check", None),
        case=name,
        summary=case_summary(case),
        overrides=overrides,
        checkpoint_every=checkpoint_every,
        build_seconds=build_seconds,
        command=command,
        overwrite=overwrite,
        mesh_warnings=mesh_warnings,
        kernels_cached=cached,
    )
