"""The run directory: its files, the run report, temporaries, the frame cache, resume, notices.

A run directory (written by :func:`skinsim.runner.run_scene`, each file atomically, so a killed run
leaves only whole files) holds

- the frame: ``flesh.NNNN.vtu`` / ``skin.NNNN.vtu`` with their ``flesh.pvd`` / ``skin.pvd`` index
  (``fmt='vtu'``; only the layers the scene has; ``NNNN`` the frame index k, the state at
  ``t = (k + 1) / fps``), or the stage ``frames.usdc`` (``fmt='usd'``: prims ``/skinsim/flesh``,
  ``/skinsim/skin`` with the same fields as primvars, frame k at time code k), assembled with value
  clips from ``frames/chunk.NNNN.usdc`` (``USD_CHUNK_FRAMES`` frames each, so a frame's write does
  not grow with the shot), ``frames/topology.usdc`` and ``frames/manifest.usda``
  (:class:`skinsim.io.UsdWriter`); the fields are :func:`skinsim.fields.layer_fields`;
- ``checkpoint.npz``: the states of every layer (``state.save_checkpoint``), and
  ``checkpoint.1.npz`` the generation before it (a resume falls back to it);
- ``.skinsim.lock``: while a run is writing (its pid and command; :mod:`skinsim.runguard`);
- ``report.json``: what ran, where it stands, and the numbers (see :func:`report_schema`), and
  ``frames.jsonl`` its per-frame records, one JSON line a frame, appended (:func:`read_report`
  gives both as one report);
- ``snapshots/``: pictures (:mod:`skinsim.pictures`).

This module reads and writes only the run directory it is given (and stderr for progress and
notices).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .fields import layer_fields
from .io import FrameWriter, UsdWriter, _chunk_records, _plain, atomic_write, read_frame, read_series, write_json
from .params import UsageError
from .readers import first_line
from .run_summary import Summary
from .simulate import Frame, Scene, phase_seconds
from .state import State, load_checkpoint

__all__ = [
    "report_schema",
    "read_report",
    "FRAMES_FILE",
    "file_record",
    "REPORT",
    "CHECKPOINT",
    "CHECKPOINT_PREVIOUS",
    "USD_FILE",
    "USD_DIR",
    "USD_CHUNK_FRAMES",
    "SNAPSHOTS",
    "FORMATS",
    "LAYERS",
]

PathLike = str | os.PathLike

REPORT = "report.json"
#: The per-frame records of a run, one JSON line a frame (``report.json`` holds the summary).
FRAMES_FILE = "frames.jsonl"
CHECKPOINT = "checkpoint.npz"
USD_FILE = "frames.usdc"
#: The folder of the stage's layers (its chunks, topology and clip manifest).
USD_DIR = "frames"
#: Frames per chunk layer of a USD run.
USD_CHUNK_FRAMES = 50
SNAPSHOTS = "snapshots"
FORMATS = ("vtu", "usd")
LAYERS = ("flesh", "skin")

# Temporary files of this project's atomic writes (io/mesh ``.name.tmpXXXXXXXX.ext``, and
# ``state.save_checkpoint``'s ``.ckpt.*.npz``): left behind only by a killed process.
_TEMP = re.compile(r"^\..+\.tmp[0-9a-f]{8}(\.[A-Za-z0-9]+)*$|^\.ckpt\..+\.npz$")
_OUTPUT = re.compile(
    r"^(flesh|skin)\.(\d+\.vtu|pvd)$"
    r"|^(report\.json|frames\.jsonl|checkpoint\.npz|frames\.usdc)$"
)
_USD_LAYER = re.compile(r"^chunk\.\d+\.usdc$|^topology\.usdc$|^manifest\.usda$")


def _layers(scene: Scene) -> list[str]:
    return [name for name in LAYERS if getattr(scene, name) is not None]


def _cells(scene: Scene, layer: str) -> dict:
    model = getattr(scene, layer)
    return {"tetra": model.tets} if layer == "flesh" else {"triangle": model.triangles}


# --------------------------------------------------------------------------------------------
# the report


def report_schema() -> dict:
    """The keys of ``report.json`` and what they hold (also the reference for docs)."""
    return {
        "schema": "report format version (1)",
        "case": "case name (or the scene's name for run_scene without a case)",
        "summary": "the case's one-line summary",
        "parameters": "every field of the case's Params, as run",
        "overrides": "the --set values given (strings as typed)",
        "integrator": "hybrid | implicit | explicit",
        "format": "vtu | usd",
        "fps": "frames per second",
        "frames_requested": "frames the run is to reach (indices 0 .. frames_requested - 1)",
        "frames_completed": "frames whole on disk (from frame 0)",
        "last_frame": "index of the last whole frame (null if none)",
        "status": "complete | interrupted | failed (a run in progress, or killed, reads "
        "'interrupted' with the frame it is on)",
        "message": "why it stopped or failed (null when complete)",
        "stopped_at_frame": "the frame being computed when it stopped (null when complete)",
        "layers": "the layers the scene has: flesh, skin",
        "outputs": "files: flesh/skin series (.pvd), usd stage, checkpoint, snapshots, gif",
        "checkpoint": "{file, frame}: the frame the checkpoint holds",
        "resumed": "list of {from_frame, at}: every resume",
        "seconds": "wall seconds per stage (build, simulate, write, checkpoint, report, check, "
        "render, total) summed over every invocation; simulate_stages: the frame "
        "loop's own timers (step_size, integrate, damping, measure, skin)",
        "substeps": "{layer: total substeps}",
        "dt": "{layer: {min, max}} substep sizes, s",
        "step_limits": "{layer: {limit: substeps}}: what set each substep's size (cfl, strain_rate, bending, "
        "dt_max, frame_end)",
        "max_stretch": "{layer: largest principal stretch about the current rest}",
        "max_stretch_from_bind": "{layer: largest principal stretch about the bind pose}",
        "min_J": "{layer: smallest volume (area) ratio}",
        "inverted_elements": "{flesh: largest count in a frame}",
        "nan": "true if any frame had a NaN",
        "tracking_error": "flesh: attachment_max (m, kinematic nodes vs the animation); "
        "skin: normal_offset_max / normal_offset_rms / sliding_max (m)",
        "energies": "per frame: {frame, t, flesh: {kinetic, elastic, ballistic}, skin: {kinetic, elastic}} (J)",
        "active_elements": "{layer: elements simulated}",
        "mesh_warnings": "what the build changed in its input meshes: [{file, count, ids, message}] "
        "(inverted tets reoriented; each also one warning line on the console)",
        "frames_file": "frames.jsonl: the per-frame lists (frames, energies) one JSON line a frame; "
        "read_report puts them back",
        "frames": "per frame: the frame loop's statistics plus wall_seconds and files ({name: {bytes, "
        "sha256}} of the VTU files written; for USD {frames/chunk.NNNN.usdc: {code, bytes, sha256}} of "
        "the frame's samples in its chunk: what a resume checks)",
        "check": "{passed, values | message} of the case's check, or null",
        "rendering": "{ok, message}: whether snapshots could be drawn",
        "render": "{view, up, zoom, camera}: how snapshots are framed (from scene.meta)",
        "calibration": "null, or with thresholds=auto: {settings, times, regions: [{layer, region, stretch_threshold, "
        "volume_threshold, transition_width, stiffening, ..., histograms}], files} (skinsim.calibrate)",
        "versions": "skinsim, numpy, python",
        "command": "the command line",
        "updated": "time of the last write (ISO 8601)",
    }


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def _render_info(scene: Scene) -> dict:
    meta = scene.meta or {}
    camera = meta.get("camera")
    if camera is not None:
        camera = [[float(c) for c in vec] for vec in camera]
    return {
        "view": meta.get("view", "iso"),
        "up": meta.get("up", "z"),
        "zoom": float(meta.get("zoom", 1.0)),
        "camera": camera,
    }


def _summaries(report: dict) -> Summary:
    """Fill the run-wide numbers of the report from its per-frame entries; returns the fold, to
    which a run adds its next frames (:class:`~skinsim.run_summary.Summary`)."""
    summary = Summary(report["layers"])
    for f in report["frames"]:
        summary.add(f)
    summary.fill(report)
    report["energies"] = _energies(report)
    return summary


# The per-frame lists, kept in FRAMES_FILE (one JSON line a frame, appended) rather than in
# report.json, so the report rewritten after every frame stays the same small size all shot long.
_PER_FRAME = ("frames", "energies")


def _energies(report: dict) -> list[dict]:
    out = []
    for f in report["frames"]:
        entry = {"frame": f["frame"], "t": f["t"]}
        for layer in report["layers"]:
            if layer in f:
                s = f[layer]
                energies = {k: s[k] for k in ("kinetic_energy", "elastic_energy", "ballistic_energy") if k in s}
                entry[layer] = {k.replace("_energy", ""): v for k, v in energies.items()}
        out.append(entry)
    return out


def _write_report(out_dir: Path, report: dict) -> None:
    report["updated"] = _now()
    summary = {key: value for key, value in report.items() if key not in _PER_FRAME}
    summary["frames_file"] = FRAMES_FILE
    write_json(out_dir / REPORT, summary)


def _append_frame(out_dir: Path, entry: dict) -> None:
    """Append a frame's record to FRAMES_FILE (before the report that counts it: a kill mid-line
    leaves a last line the reader skips, and a line past ``frames_completed`` is not read)."""
    with open(out_dir / FRAMES_FILE, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(entry) + "\n")


def _rewrite_frames(out_dir: Path, frames: list[dict]) -> None:
    """FRAMES_FILE holding exactly ``frames`` (a run's start: none, or those a resume keeps)."""
    text = "".join(json.dumps(entry) + "\n" for entry in frames)
    atomic_write(out_dir / FRAMES_FILE, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def read_report(run_dir: PathLike) -> dict:
    """The run report with its per-frame lists (``frames``, ``energies``) read back from
    FRAMES_FILE (or from ``report.json`` itself, as runs before it and edited runs hold them)."""
    path = Path(run_dir) / REPORT
    try:
        with open(path, encoding="utf-8") as fh:
            report = json.load(fh)
    except FileNotFoundError:
        raise UsageError(f"{run_dir}: no {REPORT} (not a run directory)") from None
    except json.JSONDecodeError as err:
        raise UsageError(f"{path}: not a run report ({err})") from None
    if isinstance(report, dict) and "frames" not in report and "frames_file" in report:
        entries: dict[int, dict] = {}
        lines = Path(run_dir) / report["frames_file"]
        if lines.exists():
            for line in lines.read_text(encoding="utf-8").splitlines():
                try:
                    entry = json.loads(line)
                    entries[int(entry["frame"])] = entry  # a frame written again (resume) replaces
                except (ValueError, KeyError, TypeError):
                    continue  # the last line of a killed append
        done = int(report.get("frames_completed") or 0)
        report["frames"] = [entries[k] for k in sorted(entries) if k < done]
        report["energies"] = _energies(report)
    return report


def _recorded(out_dir: Path, key: str, default: Any) -> Any:
    try:
        return read_report(out_dir).get(key, default)
    except UsageError:
        return default


def _light_copy(state: State | None) -> State | None:
    if state is None:
        return None
    from .binding import Binding

    binding = None if state.binding is None else Binding(state.binding.triangle.copy(), state.binding.bary.copy())
    return State(t=float(state.t), x=state.x.copy(), v=state.v.copy(), rest=None, binding=binding)


def _with_frames(report: dict, out_dir: Path) -> dict:
    """The report with its per-frame lists as :func:`read_report` gives them (a run keeps them on
    disk, in FRAMES_FILE, not in memory)."""
    try:
        on_disk = read_report(out_dir)
    except UsageError:
        return report
    report["frames"], report["energies"] = on_disk["frames"], on_disk["energies"]
    return report


# --------------------------------------------------------------------------------------------
# the run directory


#: The previous checkpoint generation (resume falls back to it when checkpoint.npz is damaged).
CHECKPOINT_PREVIOUS = "checkpoint.1.npz"


def _is_run(out_dir: Path) -> dict | None:
    """The report of the run in ``out_dir`` (None if it holds no readable run report)."""
    try:
        with open(out_dir / REPORT, encoding="utf-8") as fh:
            report = json.load(fh)
    except (OSError, ValueError):
        return None
    return report if isinstance(report, dict) and "case" in report and "schema" in report else None


def _remove_temp_files(out_dir: Path) -> list[str]:
    """Delete temporaries a killed process left behind (never a finished file)."""
    removed = []
    for directory in (out_dir, out_dir / SNAPSHOTS, out_dir / USD_DIR):
        if directory.is_dir():
            for path in directory.iterdir():
                if path.is_file() and _TEMP.match(path.name):
                    path.unlink(missing_ok=True)
                    removed.append(path.name)
    return removed


def _clear_outputs(out_dir: Path) -> None:
    """A fresh run over a run's directory (``--overwrite``, checked by :func:`check_out_dir`):
    remove that run's outputs (and nothing else: never a file a run does not write)."""
    _remove_temp_files(out_dir)
    if not out_dir.is_dir() or _is_run(out_dir) is None:
        return
    for path in out_dir.iterdir():
        if path.is_file() and (_OUTPUT.match(path.name) or path.name in (CHECKPOINT_PREVIOUS, "report.html")):
            path.unlink()
    snapshots = out_dir / SNAPSHOTS
    if snapshots.is_dir():
        for path in snapshots.iterdir():
            if path.is_file() and (path.suffix in (".png", ".gif")):
                path.unlink()
    layers = out_dir / USD_DIR
    if layers.is_dir():
        for path in layers.iterdir():
            if path.is_file() and _USD_LAYER.match(path.name):
                path.unlink()
        if not any(layers.iterdir()):
            layers.rmdir()


def _truncate_series(out_dir: Path, layer: str, last: int) -> None:
    """Drop frames after ``last`` from a layer's series (files and index): a resume redoes them."""
    pvd = out_dir / f"{layer}.pvd"
    for path in out_dir.glob(f"{layer}.*.vtu"):
        m = re.fullmatch(rf"{layer}\.(\d+)\.vtu", path.name)
        if m and int(m.group(1)) > last:
            path.unlink()
    if pvd.exists():
        keep = [(t, p) for t, p in read_series(pvd) if p.exists()]
        # The index format is FrameWriter's (io); rewritten here only to drop entries.
        lines = [
            '<?xml version="1.0"?>',
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
            "  <Collection>",
        ]
        lines += [f'    <DataSet timestep="{t!r}" group="" part="0" file="{p.name}" />' for t, p in keep]
        lines += ["  </Collection>", "</VTKFile>", ""]
        text = "\n".join(lines)
        atomic_write(pvd, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


class _Output:
    """The frame cache of a run: VTU series per layer, or one USD stage."""

    def __init__(self, scene: Scene, out_dir: Path, fmt: str, resume_last: int | None):
        self.scene, self.out_dir, self.fmt = scene, out_dir, fmt
        self.layers = _layers(scene)
        self.writers: dict[str, FrameWriter] = {}
        self.usd: UsdWriter | None = None
        if fmt == "vtu":
            for layer in self.layers:
                if resume_last is not None:
                    _truncate_series(out_dir, layer, resume_last)
                model = getattr(scene, layer)
                self.writers[layer] = FrameWriter(
                    out_dir, layer, model.points, _cells(scene, layer), append=resume_last is not None
                )
        else:
            up = str((scene.meta or {}).get("up", "z")).upper()
            self.usd = UsdWriter(out_dir / USD_FILE, fps=scene.fps, up_axis=up, chunk_frames=USD_CHUNK_FRAMES)
            from pxr import UsdGeom

            self._tet_prims = hasattr(UsdGeom, "TetMesh")
            for layer in self.layers:
                model = getattr(scene, layer)
                self.usd.add_mesh(layer, model.points, _cells(scene, layer))
            if resume_last is not None:  # the frames kept are checked (_earliest_bad_frame)
                try:
                    self.usd.resume(range(resume_last + 1))
                except ValueError as err:
                    raise UsageError(f"{err}") from None

    def write(self, frame: Frame) -> dict:
        """Write the frame; returns ``{file name: file_record}`` of the VTU files written, for USD
        ``{chunk file: {code, bytes, sha256}}`` of the frame's samples (what a resume checks)."""
        fields = {layer: layer_fields(self.scene, frame, layer) for layer in self.layers}
        if self.fmt == "vtu":
            records = {}
            for layer in self.layers:
                point, cell = fields[layer]
                state = getattr(frame, layer)
                path = self.writers[layer].write(frame.index, frame.t, state.x, point, cell)
                records[path.name] = self.writers[layer].last_record  # of the bytes written
            return records
        x = {layer: getattr(frame, layer).x for layer in self.layers}
        point = {layer: fields[layer][0] for layer in self.layers}
        cell = {layer: fields[layer][1] for layer in self.layers if layer != "flesh" or self._tet_prims}
        usd = self.usd
        assert usd is not None  # fmt == "usd"
        usd.write(frame.index, x, point, cell)  # time code = frame index
        name, record = usd.frame_record(frame.index)
        return {name: record}

    def save(self) -> None:
        """Put the frames written on disk: the USD chunk being written and the small top-level stage
        (every frame: a killed run keeps every frame its report counts); VTU frames already are."""
        if self.usd is not None:
            self.usd.save()

    def outputs(self) -> dict:
        if self.fmt == "vtu":
            return {layer: f"{layer}.pvd" for layer in self.layers}
        return {"usd": USD_FILE}


# --------------------------------------------------------------------------------------------
# notices


def _notice(message: str) -> None:
    print(f"skinsim: {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# resume


def _rebuilt_frames(scene: Scene, out_dir: Path, fmt: str, entries: list[dict]) -> list[Frame]:
    """Frames simulated before a resume, for the check: stats from the report, states (t, x, v)
    from the VTU series (float64, exact); from a USD stage only the stats."""
    frames = []
    for entry in entries:
        k, t = int(entry["frame"]), float(entry["t"])
        states = {}
        for layer in _layers(scene):
            path = out_dir / f"{layer}.{k:04d}.vtu"
            if fmt == "vtu" and path.exists():
                x, point, _ = read_frame(path)
                states[layer] = State(t=t, x=x, v=point["velocity"], rest=None)
        flesh_control = scene.flesh.control(t) if "flesh" in states else None
        frames.append(
            Frame(
                index=k,
                t=t,
                flesh=states.get("flesh"),
                skin=states.get("skin"),
                flesh_control=flesh_control,
                skin_control=None,
                stats=entry,
            )
        )
    return frames


def file_record(path: Path) -> dict:
    """``{bytes, sha256}`` of a file just written (what a resume checks before keeping it)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return {"bytes": path.stat().st_size, "sha256": digest.hexdigest()}


def _earliest_bad_frame(out_dir: Path, fmt: str, layers: list[str], entries: list[dict], upto: int) -> int | None:
    """The first frame in ``0 .. upto − 1`` that is not whole on disk as written (a missing or
    changed file, a hole in the report, a missing time sample of the stage), or None."""
    by_frame = {int(e["frame"]): e for e in entries}
    chunks: dict[str, dict[int, dict]] = {}  # a USD run's chunk files as on disk: {code: record}
    for k in range(upto):
        entry = by_frame.get(k)
        if entry is None:
            return k
        recorded = entry.get("files", {})
        if fmt == "usd":
            if len(recorded) != 1:  # no record of its chunk (a run before chunked stages)
                return k
            ((name, record),) = recorded.items()
            if name not in chunks:
                chunks[name] = _chunk_records(out_dir / name)  # {} when missing or damaged
            on_disk = chunks[name].get(int(record.get("code", -1)))
            if on_disk is None or on_disk != {"bytes": record.get("bytes"), "sha256": record.get("sha256")}:
                return k
            continue
        for layer in layers:
            path = out_dir / f"{layer}.{k:04d}.vtu"
            if not path.is_file() or path.stat().st_size == 0:
                return k
            if path.name in recorded and file_record(path) != recorded[path.name]:
                return k
    return None


def _load_generation(scene: Scene, path: Path) -> tuple[int, dict]:
    """The frame a checkpoint holds and its states; UsageError naming the file when it is damaged
    or another scene's."""
    try:
        states = load_checkpoint(path)
    except Exception as err:  # a truncated or damaged npz: zipfile, pickle, numpy errors
        raise UsageError(f"{path}: damaged checkpoint ({type(err).__name__}: {first_line(err)})") from None
    layers = _layers(scene)
    if sorted(states) != sorted(layers):
        raise UsageError(f"{path}: holds layers {sorted(states)}, the scene has {layers}")
    for layer in layers:
        n = getattr(scene, layer).n_points
        if states[layer].x.shape != (3, n):
            raise UsageError(
                f"{path}: {layer} has {states[layer].x.shape[1]} nodes, the scene {n}: not this scene's checkpoint"
            )
    t = states[layers[0]].t
    k = int(round(t * scene.fps)) - 1
    if k < 0 or abs(t - (k + 1) / scene.fps) > 1e-9 * max(1.0, t):
        raise UsageError(f"{path}: time {t} s is not at the end of a frame at {scene.fps} fps")
    return k, states


def _resume_point(scene: Scene, out_dir: Path, latest: int | None = None) -> tuple[int, dict] | None:
    """The newest checkpoint generation holding a frame ``<= latest`` (every frame when None):
    ``(frame, states)``, or None when no generation does. A damaged newest generation is named in a
    notice and the one before is used; when every generation present is damaged, UsageError naming
    the newest."""
    errors: list[UsageError] = []
    for name in (CHECKPOINT, CHECKPOINT_PREVIOUS):
        path = out_dir / name
        if not path.exists():
            continue
        try:
            k, states = _load_generation(scene, path)
        except UsageError as err:
            errors.append(err)
            _notice(f"{err}; falling back to the generation before")
            continue
        if latest is None or k <= latest:
            return k, states
    if errors:
        raise UsageError(f"{errors[0]}; no earlier generation to fall back to: --overwrite starts the run again")
    return None


def frame_stats(scene: Scene, frame: Frame, wall: float) -> dict:
    """A frame's record for the report: its statistics (plain JSON), its wall time, its phases per
    layer (:func:`skinsim.simulate.phase_seconds`), and the attachment error of the flesh's kinematic nodes."""
    stats = json.loads(json.dumps(_plain(frame.stats)))
    stats["wall_seconds"] = wall
    stats["phases"] = phase_seconds(stats.get("seconds", {}))
    if frame.flesh is not None and "flesh" in stats:
        nodes = scene.flesh.kinematic_nodes
        err = np.abs(frame.flesh.x[:, nodes] - frame.flesh_control.x_anim[:, nodes])
        stats["flesh"]["attachment_error"] = float(err.max(initial=0.0))
    if frame.skin is not None and "skin" in stats:
        stats["skin"].setdefault("active_elements", scene.skin.n_active_elements)
    return stats
