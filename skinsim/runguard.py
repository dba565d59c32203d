"""What guards a run: the output folder checked before any work, the run's lock, failed writes
named in one line, and a runaway cost predicted before the first frame.

- :func:`check_out_dir` refuses, in one line naming the folder, an ``--out`` that is a file, is not
  writable, holds anything but a run (a run never deletes or replaces a file it did not write), is
  in use by another run, or is a run's folder without ``--resume`` or ``--overwrite``;
- :class:`_RunLock` holds an exclusive ``flock`` on ``.skinsim.lock`` for a run's lifetime (the
  kernel frees it when the process dies, even by ``kill -9``); the file names the holder's pid and
  command, and a second run is refused naming them;
- :func:`_writing` and :func:`_write_failure` turn a failed write (a full disk, a read-only folder;
  pxr's own errors) into one line naming the target file and what to do;
- :func:`predict_substeps` takes each layer's CFL step at the start state before the first frame:
  beyond :data:`WARN_SUBSTEPS` substeps a frame it says so in one line, beyond
  :data:`MAX_SUBSTEPS` (what the frame loop allows) it refuses, naming the parameters behind it;
- :class:`_Heartbeat` says, every :data:`HEARTBEAT_SECONDS` of a slow frame, that the frame is
  still being computed (a frame between two progress lines can take minutes), and
  :class:`_Progress` shows the frames done (a tqdm bar on a terminal, plain lines otherwise);
- :func:`_build` builds a case's scene, each :class:`~skinsim.mesh.MeshWarning` of the build (a
  file's inverted tets reoriented) said in one line and kept for the report.

Touches only the run directory it is given (and stderr for progress).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .integrators import FIXED_STEP
from .params import UsageError
from .readers import first_line
from .rundir import _TEMP, LAYERS, REPORT, PathLike, _is_run
from .simulate import Frame, SimulationError

__all__ = ["check_out_dir", "predict_substeps", "LOCK", "WARN_SUBSTEPS", "MAX_SUBSTEPS"]

#: The run's lock (held for the run's lifetime; it says the holder's pid and command).
LOCK = ".skinsim.lock"


def _writable(path: Path) -> bool:
    return os.access(path, os.W_OK | os.X_OK)


def check_out_dir(out_dir: PathLike, resume: bool = False, overwrite: bool = False) -> str | None:
    """Refuse an output folder a run must not write into, before any work (one line, naming it):

    - a file, or a folder (or the nearest existing parent of a new one) that is not writable;
    - a folder with content that is not a run (a run never deletes a file it did not write);
    - a run in use by another process (its lock: pid and command);
    - a run's folder, unless ``resume`` (continue it) or ``overwrite`` (replace it).

    Returns ``'new'`` (nothing there yet, or only the lock and temporaries of a run killed before
    its first report: a resume starts it), or ``'run'``.
    """
    out_dir = Path(out_dir)
    where = f"--out {out_dir}"
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"{where}: is a file, not a folder; choose a folder for the run")
    if not out_dir.exists():
        parent = out_dir.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir() or not _writable(parent):
            raise UsageError(f"{where}: cannot create it: {parent} is not a writable folder")
        if resume:
            raise UsageError(f"--resume: {out_dir} does not exist: nothing to resume")
        return "new"
    if not _writable(out_dir):
        raise UsageError(f"{where}: the folder is not writable (permission denied); choose another --out")
    names = [p.name for p in out_dir.iterdir()]
    content = sorted(name for name in names if not _TEMP.match(name) and name != LOCK)
    traces = len(content) < len(names)  # a killed run's lock or temporaries
    holder = _lock_holder(out_dir)
    if holder is not None:
        raise UsageError(f"{where}: in use by another run ({holder}); wait for it to end or choose another --out")
    report = _is_run(out_dir)
    if report is None:
        # no run's report: whatever is here is not a run's (names like ours included), so a run
        # neither deletes nor replaces it; a sweep's spec (written just before its run) is ours
        others = [name for name in content if name != "sweep.json"]
        if others:
            listed = ", ".join(others[:3]) + (", ..." if len(others) > 3 else "")
            raise UsageError(
                f"{where}: the folder holds files that are not a skinsim run ({listed}); "
                f"a run writes only into a new or empty folder"
            )
        if resume and not traces:  # nothing ever ran here
            raise UsageError(f"--resume: {out_dir} has no {REPORT}: nothing to resume")
        return "new"
    if not resume and not overwrite:
        raise UsageError(
            f"{where}: holds a run of {report.get('case')!r} ({report.get('status')}, "
            f"{report.get('frames_completed', 0)} frames); --resume continues it, --overwrite replaces it"
        )
    return "run"


def _lock_holder(out_dir: Path) -> str | None:
    """Who holds the run's lock (``pid N: command``), or None if nobody does."""
    path = out_dir / LOCK
    if not path.exists():
        return None
    try:
        lock = _RunLock(out_dir)
    except UsageError as err:
        return str(err).rpartition("(")[2].rstrip(")") or "unknown"
    lock.release(remove=False)  # a killed run's lock: it stays, the trace a resume starts from
    return None


class _RunLock:
    """An exclusive lock on a run directory for the run's lifetime (``flock`` on :data:`LOCK`, freed
    by the kernel when the process dies, even by ``kill -9``; the file is removed when the run
    ends). The file says the holder's pid and command; a second run is refused, naming them."""

    def __init__(self, out_dir: Path, command: list[str] | None = None):
        import fcntl

        self.path = out_dir / LOCK
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                try:
                    holder = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip() or "unknown"
                finally:
                    os.close(fd)
                raise UsageError(f"{out_dir}: in use by another run ({holder})") from None
            try:  # the holder before may have removed the file between our open and our lock
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self.fd: int | None = fd
        text = f"pid {os.getpid()}: {' '.join(command if command is not None else sys.argv)}\n"
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, text.encode("utf-8"), 0)

    def release(self, remove: bool = True) -> None:
        if self.fd is not None:
            import fcntl

            if remove:  # while still held: nobody locks a file about to go
                self.path.unlink(missing_ok=True)
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None


def _writing(path: Path, write: Callable[..., Any], *args: Any) -> Any:
    """``write()``, a library's failure to write (pxr raises its own errors, never OSError) turned
    into an OSError naming ``path``, saying the disk is full when it is."""
    try:
        return write(*args)
    except OSError:
        raise
    except (ValueError, TypeError, SimulationError):
        raise
    except Exception as err:
        import errno
        import shutil

        try:
            full = shutil.disk_usage(path.parent).free < (16 << 20)
        except OSError:
            full = False
        if full:
            raise OSError(errno.ENOSPC, "no space left on the device", str(path)) from err
        raise OSError(None, first_line(err), str(path)) from err


def _write_failure(err: BaseException, out_dir: Path) -> str:
    """One line for a failed write of the run directory: the file, why, what to do."""
    filename = getattr(err, "filename", None)
    target = Path(filename).name if filename else None
    if target and target.startswith(".") and ".tmp" in target:  # our temporary: name its target
        stem, _, rest = target[1:].partition(".tmp")
        target = stem + rest[8:]
    where = out_dir / target if target else out_dir
    errno = getattr(err, "errno", None)
    why = getattr(err, "strerror", None) or first_line(err)
    import errno as codes

    if errno in (codes.ENOSPC, codes.EDQUOT, codes.EFBIG):
        todo = "free disk space (or raise the quota / file-size limit)"
    elif errno in (codes.EACCES, codes.EPERM, codes.EROFS):
        todo = "make the folder writable"
    else:
        todo = "check the disk and the folder"
    return f"cannot write {where}: {why}; {todo}, then continue with --resume (earlier frames are whole)"


#: Substeps a frame beyond which a run says, before its first frame, that it will be slow.
WARN_SUBSTEPS = 2_000
#: Substeps a frame the frame loop allows (``skinsim.simulate``): a run predicted beyond is refused.
MAX_SUBSTEPS = 200_000
# Parameters of a case that set the CFL step (the wave speed sqrt(modulus / density) over the
# element size), named when the prediction is beyond a budget.
_CFL_PARAMETERS = ("youngs_modulus", "skin_youngs_modulus", "stiffening", "density", "resolution")


def predict_substeps(scene, integrator: str, start: dict | None = None) -> dict[str, int]:
    """``{layer: substeps a frame}`` the adaptive step takes at the start state (the CFL step of the
    stiffest element, ``model.stable_dt``): a lower bound of a frame's substeps, since motion (the
    strain-rate limit) and the stiff phase only shorten steps. The implicit integrator takes
    ``dt_max`` and is not predicted. Raises :class:`UsageError` beyond :data:`MAX_SUBSTEPS`, naming the case's
    parameters that set the step; beyond :data:`WARN_SUBSTEPS` prints one line."""
    import math

    if integrator in FIXED_STEP:
        return {}
    frame_dt = 1.0 / scene.fps
    dt_max = frame_dt if scene.dt_max is None else min(frame_dt, float(scene.dt_max))
    start = start or {}
    t0 = 0.0
    predicted = {}
    states = {}
    if scene.flesh is not None:
        states["flesh"] = start.get("flesh") or scene.flesh.initial_state(t0)
    if scene.skin is not None:
        if "skin" in start:
            states["skin"] = start["skin"]
        elif "flesh" in states:
            states["skin"] = scene.skin.initial_state(states["flesh"].x[:, scene.skin_target_nodes], t0)
    for layer, state in states.items():
        dt, _ = getattr(scene, layer).stable_dt(state.x, state.v, state.rest)
        if math.isfinite(dt) and dt > 0:
            predicted[layer] = int(math.ceil(frame_dt / min(dt, dt_max)))
    worst = max(predicted.items(), key=lambda item: item[1], default=None)
    if worst is None or worst[1] <= WARN_SUBSTEPS:
        return predicted
    layer, count = worst
    params = getattr(scene, "params", None)
    named = [f"{key}={_value(getattr(params, key))}" for key in _CFL_PARAMETERS if hasattr(params, key)]
    why = (
        f"{layer}: the stable step at the start is {frame_dt / count:.3g} s, about {count:,} substeps a frame "
        f"(the wave speed sqrt(modulus / density) over the smallest element"
        + (f"; set by {', '.join(named)}" if named else "")
        + ")"
    )
    if count > MAX_SUBSTEPS:
        raise UsageError(
            f"{why}: beyond the {MAX_SUBSTEPS:,} a frame allows; lower the modulus, raise the density, "
            f"coarsen the mesh, or run --integrator implicit"
        )
    print(f"skinsim: warning: {why}: this run will be slow", file=sys.stderr, flush=True)
    return predicted


def _value(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _build(case, params, name: str) -> tuple[Any, list[dict]]:
    """``case.build(params)`` → ``(scene, mesh_warnings)``: every :class:`~skinsim.mesh.MeshWarning`
    of the build printed as one ``skinsim: warning:`` line and returned as ``{file, count, ids,
    message}`` for ``report.json``; other warnings pass on as they were. A ValueError or TypeError
    of the build is a :class:`UsageError` naming the case."""
    import warnings

    from .mesh import MeshWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MeshWarning)
        try:
            scene = case.build(params)
        except (ValueError, TypeError) as err:
            raise UsageError(f"case {name}: {err}") from None
    found = []
    for w in caught:
        if isinstance(w.message, MeshWarning):
            print(f"skinsim: warning: {w.message}", file=sys.stderr, flush=True)
            found.append(
                {"file": w.message.source, "count": len(w.message.ids), "ids": w.message.ids, "message": str(w.message)}
            )
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return scene, found


#: Seconds of one frame after which (and every such interval) a run says it is still computing it.
HEARTBEAT_SECONDS = 30.0


class _Heartbeat:
    """A daemon thread that prints ``skinsim: frame K: still computing (N s)`` while one frame takes
    longer than :data:`HEARTBEAT_SECONDS` (and every interval after). ``frame(k)`` marks a frame's
    start, ``stop()`` ends it."""

    def __init__(self, stream=None):
        import threading
        import time

        self.stream = stream or sys.stderr
        self.every = HEARTBEAT_SECONDS
        self._clock = time.perf_counter
        self._index: int | None = None
        self._started = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="skinsim-heartbeat", daemon=True)
        self._thread.start()

    def frame(self, index: int) -> None:
        self._index, self._started = index, self._clock()

    def _run(self) -> None:
        said: tuple[int | None, int] = (None, 0)
        while not self._stop.wait(min(self.every, 1.0)):
            index = self._index
            if index is None:
                continue
            elapsed = self._clock() - self._started
            beats = int(elapsed // self.every)
            if beats >= 1 and said != (index, beats):
                said = (index, beats)
                print(f"skinsim: frame {index}: still computing ({elapsed:.0f} s)", file=self.stream, flush=True)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


class _Progress:
    """A tqdm bar on a terminal; plain lines every few frames otherwise."""

    def __init__(self, mode, first: int, total: int, stream=None):
        self.stream = stream or sys.stderr
        if mode == "auto":
            mode = "bar" if getattr(self.stream, "isatty", lambda: False)() else "lines"
        self.mode, self.first, self.total = mode, first, total
        self.every = max(1, total // 12)
        self.bar = None
        if mode == "bar":
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=first, unit="frame", file=self.stream, dynamic_ncols=True)

    def update(self, frame: Frame, wall: float) -> None:
        subs = sum(frame.stats.get(layer, {}).get("substeps", 0) for layer in LAYERS)
        if callable(self.mode):
            self.mode(frame, self.total, wall)
        elif self.bar is not None:
            self.bar.set_postfix_str(f"t={frame.t:.3f} s substeps={subs}", refresh=False)
            self.bar.update(1)
        elif self.mode == "lines":
            done = frame.index + 1
            if done % self.every == 0 or done == self.total or frame.index == self.first:
                print(
                    f"frame {done}/{self.total}  t={frame.t:.3f} s  substeps={subs}  {wall:.1f} s",
                    file=self.stream,
                    flush=True,
                )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
