"""Running a case into a run directory: frame caches, run report, checkpoints, snapshots, resume.

``run_case(name, ...)`` builds a registered case (with ``--set`` style parameter overrides) and
hands the scene to ``run_scene(scene, out_dir, ...)``, which drives
:func:`skinsim.simulate.simulate` and, after every frame, writes (each file atomically, so a killed
run leaves only whole files)

- the frame: ``flesh.NNNN.vtu`` / ``skin.NNNN.vtu`` with their ``flesh.pvd`` / ``skin.pvd`` index
  (``fmt='vtu'``; only the layers the scene has; ``NNNN`` the frame index k, the state at
  ``t = (k + 1) / fps``), or the stage ``frames.usdc`` (``fmt='usd'``: prims ``/skinsim/flesh``,
  ``/skinsim/skin`` with the same fields as primvars, frame k at time code ``t · fps = k + 1``, so
  the cache lines up with an animation authored in the same time codes);
- ``checkpoint.npz``: the states of every layer (``state.save_checkpoint``), every
  ``checkpoint_every`` frames and at the last one;
- ``report.json``: what ran, where it stands, and the numbers (see :func:`report_schema`).

After the last frame it runs the case's ``check(scene, frames)`` (recorded in the report; a failed
check fails the run) and renders snapshots (``snapshots/frame.NNNN.png`` of the first, middle and
last frame and ``snapshots/animation.gif``) when :func:`skinsim.render.probe_rendering` says it can.
``resume=True`` continues from ``checkpoint.npz`` and appends to the series; the frames are those
of an uninterrupted run (bit for bit where the frame loop keeps nothing outside the ``State``; to
round-off, ~1e-16 relative, while the assembler warm-starts its SVD from the last one).

Per-frame fields (library layout; the files store them as ``(N, k)``):

=====================  ========  =================================================================
flesh point data                  ``velocity`` (3, N) m/s; ``displacement`` = x − x_anim (3, N) m
flesh cell data                   ``principal_stretches`` (3, E) (signed: the last is negative for
                                  an inverted tet); ``J`` (E,); ``stretch_excess`` (E,) =
                                  maxᵢ max(|σᵢ − 1| − εc, 0) (the biphasic stiff-phase reach; 0 for
                                  materials without a threshold); ``active`` (E,) 0/1. Inactive tets
                                  follow the animation: stretches 1, J 1, excess 0.
skin point data                   ``velocity`` (3, N) m/s; ``tracking_offset`` = x − p (3, N) m (p
                                  the binding point); ``normal_offset`` = n·(x − p) (N,) m;
                                  ``sliding_distance`` = |T(x − a)| (N,) m (a the home point)
skin cell data                    ``principal_stretches`` (2, T); ``J`` (T,) (area ratio);
                                  ``stretch_excess`` (T,). Inactive triangles (``SkinModel(active=)``)
                                  are held on the target: stretches 1, J 1, excess 0.
=====================  ========  =================================================================

Snapshots are framed by ``scene.meta``: ``camera`` = (position, focal point, up) in m, or
``view`` ('front', 'side', 'top', 'iso'), ``up`` ('z' or 'y') and ``zoom`` for
:func:`skinsim.render.camera_for` of the first frame (recorded in the report, so ``skinsim render`` frames a run the same way).

This module touches only the run directory it is given (and stderr for progress and notices).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
import time
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np

from . import __version__
from .io import FrameWriter, UsdWriter, read_frame, read_series, write_json, atomic_write
from .pictures import (CELL_FIELDS, LAYERS, REPORT, SNAPSHOTS, USD_FILE,
                       UsageError, _remove_temp_files, read_report, render_run)
from .simulate import INTEGRATORS, Frame, Scene, SimulationError, simulate
from .state import State, load_checkpoint, save_checkpoint

__all__ = ["UsageError", "RunResult", "run_case", "run_scene", "render_run", "apply_overrides",
           "parse_set", "layer_fields", "REPORT", "CHECKPOINT", "USD_FILE", "FORMATS"]

PathLike = Union[str, os.PathLike]

CHECKPOINT = "checkpoint.npz"
FORMATS = ("vtu", "usd")

_OUTPUT = re.compile(r"^(flesh|skin)\.(\d+\.vtu|pvd)$"
                     r"|^(report\.json|checkpoint\.npz|frames\.usdc)$")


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
        no skin control; from a USD cache stats only).
    pictures : list of Path
        Snapshot files written.
    """

    out_dir: Path
    status: str
    message: Optional[str]
    report: dict
    frames: list = field(default_factory=list)
    pictures: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.status == "complete"


# --------------------------------------------------------------------------------------------
# parameters


def _describe(tp) -> str:
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return " or ".join(_describe(a) for a in args) + " or none"
    if origin is tuple:
        return "comma-separated " + "/".join(_describe(a) for a in typing.get_args(tp)
                                             if a is not Ellipsis)
    names = {int: "an integer", float: "a number", bool: "a boolean (true/false)", str: "a string"}
    return names.get(tp, getattr(tp, "__name__", str(tp)))


_TRUE = {"1", "true", "yes", "on", "y", "t"}
_FALSE = {"0", "false", "no", "off", "n", "f"}


def _coerce(value: Any, tp) -> Any:
    """``value`` (a string from the command line, or already a value) as type ``tp``; ValueError."""
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        choices = typing.get_args(tp)
        for choice in choices:
            if value == choice:
                return choice
            if isinstance(value, str) and not isinstance(choice, str):
                try:
                    if _coerce(value, type(choice)) == choice:
                        return choice
                except ValueError:
                    pass
        raise ValueError
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = typing.get_args(tp)
        if type(None) in args and (value is None or (isinstance(value, str)
                                                     and value.lower() in ("none", "null"))):
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg)
            except ValueError:
                continue
        raise ValueError
    if origin is tuple:
        args = typing.get_args(tp)
        items = value.split(",") if isinstance(value, str) else list(value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v.strip() if isinstance(v, str) else v, args[0]) for v in items)
        if len(items) != len(args):
            raise ValueError
        return tuple(_coerce(v.strip() if isinstance(v, str) else v, a)
                     for v, a in zip(items, args))
    if tp is bool:
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        if isinstance(value, str) and value.strip().lower() in _TRUE | _FALSE:
            return value.strip().lower() in _TRUE
        raise ValueError
    if tp is int:
        if isinstance(value, (bool, np.bool_)):
            raise ValueError
        if isinstance(value, (int, np.integer)):
            return int(value)
        if isinstance(value, str):
            return int(value.strip().replace("_", ""), 10)
        raise ValueError
    if tp is float:
        if isinstance(value, (bool, np.bool_)):
            raise ValueError
        if isinstance(value, (int, float, np.integer, np.floating)):
            return float(value)
        if isinstance(value, str):
            return float(value.strip())
        raise ValueError
    if tp is str:
        if isinstance(value, str):
            return value
        raise ValueError
    raise TypeError(f"a parameter of type {_describe(tp)} cannot be set from the command line")


def _field_types(params_cls) -> dict[str, Any]:
    hints = typing.get_type_hints(params_cls)
    return {f.name: hints.get(f.name, type(f.default)) for f in dataclasses.fields(params_cls)}


def apply_overrides(params, overrides: Optional[Mapping[str, Any]], case: str = "") -> Any:
    """``params`` (a frozen dataclass instance or class) with ``overrides`` applied, type-checked.

    Values may be strings (from ``--set key=value``: parsed by the field's annotation: int, float,
    bool, str, ``Literal[...]`` choices, ``X | None``, tuples as ``a,b,c``) or values. Raises
    :class:`UsageError` for an unknown key (listing the valid ones) or a bad value (naming the key,
    the value and the type expected).
    """
    if isinstance(params, type):
        params = params()
    if not overrides:
        return params
    types = _field_types(type(params))
    where = f"case {case}: " if case else ""
    changes = {}
    for key, value in overrides.items():
        if key not in types:
            import difflib

            close = difflib.get_close_matches(key, list(types), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise UsageError(f"{where}unknown parameter {key!r}{hint}; valid keys: "
                             f"{', '.join(types)}")
        try:
            changes[key] = _coerce(value, types[key])
        except TypeError as err:
            raise UsageError(f"{where}--set {key}: {err}") from None
        except ValueError:
            raise UsageError(f"{where}--set {key}={value}: bad value {value!r} for {key!r}: "
                             f"expected {_describe(types[key])}") from None
    return dataclasses.replace(params, **changes)


def parse_set(items: Sequence[str]) -> dict[str, str]:
    """``['key=value', ...]`` → ``{key: value}`` (the last of a repeated key wins)."""
    out = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set {item!r}: expected key=value")
        out[key] = value
    return out


# --------------------------------------------------------------------------------------------
# per-frame fields


def _thresholds(model) -> np.ndarray:
    """εc of each element (inf where the material has no stiff phase)."""
    eps = np.array([float(getattr(m, "stretch_threshold", np.inf)) for m in model.materials])
    return eps[model.element_material]


def _excess(S: np.ndarray, eps: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.maximum(np.abs(S - 1.0) - eps, 0.0).max(axis=0)


def _stretches(x: np.ndarray, cells: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """Principal stretches (k, E) of F = Ds Dm⁻¹ (signed for tets: invertible SVD)."""
    from .diagonalize import svd_invertible

    Ds = np.stack([x[:, cells[i]] - x[:, cells[0]] for i in range(1, cells.shape[0])], axis=1)
    Dm_inv = np.linalg.inv(np.moveaxis(rest, -1, 0))          # (E, k, k)
    F = np.einsum("ike,ekj->ije", Ds, Dm_inv)                  # (3, k, E)
    return svd_invertible(F)[1]


def layer_fields(scene: Scene, frame: Frame, layer: str) -> tuple[dict, dict]:
    """``(point_data, cell_data)`` of one layer at a frame (the table in the module docstring)."""
    if layer == "flesh":
        model, state, control = scene.flesh, frame.flesh, frame.flesh_control
        E = model.n_elements
        S = np.ones((3, E))
        S[:, model.active] = _stretches(state.x, model.tets[:, model.active], state.rest)
        excess = np.zeros(E)
        excess[model.active] = _excess(S[:, model.active], _thresholds(model)[model.active])
        point = {"velocity": state.v, "displacement": state.x - control.x_anim}
        cell = {"principal_stretches": S, "J": np.prod(S, axis=0), "stretch_excess": excess,
                "active": model.active.astype(np.int32)}
        return point, cell
    model, state, control = scene.skin, frame.skin, frame.skin_control
    p, _, n, a, _ = model.tracking_targets(state.binding, control)
    offset = state.x - p
    slide = state.x - a
    slide = slide - np.einsum("in,in->n", n, slide) * n
    if model.n_active_elements == model.n_elements:
        S = _stretches(state.x, model.triangles, state.rest)
        excess = _excess(S, _thresholds(model))
    else:  # the rest state holds the active triangles only; inactive ones are on the target
        S = np.ones((2, model.n_elements))
        S[:, model.active] = _stretches(state.x, model.triangles[:, model.active], state.rest)
        excess = np.zeros(model.n_elements)
        excess[model.active] = _excess(S[:, model.active], _thresholds(model)[model.active])
    point = {"velocity": state.v, "tracking_offset": offset,
             "normal_offset": np.einsum("in,in->n", n, offset),
             "sliding_distance": np.sqrt(np.einsum("in,in->n", slide, slide))}
    cell = {"principal_stretches": S, "J": np.prod(S, axis=0), "stretch_excess": excess}
    return point, cell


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
        "max_stretch": "{layer: largest principal stretch about the current rest}",
        "max_stretch_from_bind": "{layer: largest principal stretch about the bind pose}",
        "min_J": "{layer: smallest volume (area) ratio}",
        "inverted_elements": "{flesh: largest count in a frame}",
        "nan": "true if any frame had a NaN",
        "tracking_error": "flesh: attachment_max (m, kinematic nodes vs the animation); "
                          "skin: normal_offset_max / normal_offset_rms / sliding_max (m)",
        "energies": "per frame: {frame, t, flesh: {kinetic, elastic, ballistic}, "
                    "skin: {kinetic, elastic}} (J)",
        "active_elements": "{layer: elements simulated}",
        "frames": "per frame: the frame loop's statistics plus wall_seconds",
        "check": "{passed, values | message} of the case's check, or null",
        "rendering": "{ok, message}: whether snapshots could be drawn",
        "render": "{view, up, zoom, camera}: how snapshots are framed (from scene.meta)",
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
    return {"view": meta.get("view", "iso"), "up": meta.get("up", "z"),
            "zoom": float(meta.get("zoom", 1.0)), "camera": camera}


def _summaries(report: dict) -> None:
    """Fill the run-wide numbers of the report from its per-frame entries."""
    frames = report["frames"]
    report["substeps"], report["dt"], report["max_stretch"] = {}, {}, {}
    report["max_stretch_from_bind"], report["min_J"], report["active_elements"] = {}, {}, {}
    report["inverted_elements"], report["tracking_error"], report["energies"] = {}, {}, []
    report["nan"] = False
    for layer in report["layers"]:
        st = [f[layer] for f in frames if layer in f]
        if not st:
            continue
        report["substeps"][layer] = int(sum(s.get("substeps", 0) for s in st))
        dts = [s for s in st if s.get("substeps")]
        report["dt"][layer] = {"min": min((s["dt_min"] for s in dts), default=None),
                               "max": max((s["dt_max"] for s in dts), default=None)}
        report["max_stretch"][layer] = max(s["max_stretch"] for s in st)
        if all("max_stretch_from_bind" in s for s in st):
            report["max_stretch_from_bind"][layer] = max(s["max_stretch_from_bind"] for s in st)
        if all("min_J" in s for s in st):
            report["min_J"][layer] = min(s["min_J"] for s in st)
        if all("inverted_elements" in s for s in st):
            report["inverted_elements"][layer] = max(s["inverted_elements"] for s in st)
        report["nan"] = report["nan"] or any(s.get("nan", False) for s in st)
        errors = {}
        for key in ("attachment_error", "normal_offset_max", "normal_offset_rms", "sliding_max"):
            if all(key in s for s in st):
                errors["attachment_max" if key == "attachment_error" else key] = \
                    max(s[key] for s in st)
        report["tracking_error"][layer] = errors
        if "active_elements" in st[-1]:
            report["active_elements"][layer] = st[-1]["active_elements"]
    for f in frames:
        entry = {"frame": f["frame"], "t": f["t"]}
        for layer in report["layers"]:
            if layer in f:
                s = f[layer]
                entry[layer] = {k: s[k] for k in ("kinetic_energy", "elastic_energy",
                                                  "ballistic_energy") if k in s}
                entry[layer] = {k.replace("_energy", ""): v for k, v in entry[layer].items()}
        report["energies"].append(entry)
    done = len(frames)
    report["frames_completed"] = done
    report["last_frame"] = frames[-1]["frame"] if frames else None


def _write_report(out_dir: Path, report: dict) -> None:
    report["updated"] = _now()
    write_json(out_dir / REPORT, report)


# --------------------------------------------------------------------------------------------
# the run directory


def _clear_outputs(out_dir: Path) -> None:
    """A fresh run: remove this project's outputs of an earlier run (and nothing else)."""
    _remove_temp_files(out_dir)
    if not out_dir.is_dir():
        return
    for path in out_dir.iterdir():
        if path.is_file() and _OUTPUT.match(path.name):
            path.unlink()
    snapshots = out_dir / SNAPSHOTS
    if snapshots.is_dir():
        for path in snapshots.iterdir():
            if path.is_file() and (path.suffix in (".png", ".gif")):
                path.unlink()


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
        lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1" '
                 'byte_order="LittleEndian">', "  <Collection>"]
        lines += [f'    <DataSet timestep="{t!r}" group="" part="0" file="{p.name}" />'
                  for t, p in keep]
        lines += ["  </Collection>", "</VTKFile>", ""]
        text = "\n".join(lines)
        atomic_write(pvd, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


class _Output:
    """The frame cache of a run: VTU series per layer, or one USD stage."""

    def __init__(self, scene: Scene, out_dir: Path, fmt: str, resume_last: Optional[int]):
        self.scene, self.out_dir, self.fmt = scene, out_dir, fmt
        self.layers = _layers(scene)
        self.writers: dict[str, FrameWriter] = {}
        self.usd: Optional[UsdWriter] = None
        if fmt == "vtu":
            for layer in self.layers:
                if resume_last is not None:
                    _truncate_series(out_dir, layer, resume_last)
                model = getattr(scene, layer)
                self.writers[layer] = FrameWriter(out_dir, layer, model.points,
                                                  _cells(scene, layer),
                                                  append=resume_last is not None)
        else:
            up = str((scene.meta or {}).get("up", "z")).upper()
            self.usd = UsdWriter(out_dir / USD_FILE, fps=scene.fps, up_axis=up)
            from pxr import UsdGeom

            self._tet_prims = hasattr(UsdGeom, "TetMesh")
            for layer in self.layers:
                model = getattr(scene, layer)
                self.usd.add_mesh(layer, model.points, _cells(scene, layer))
            if resume_last is not None:
                self._reload_usd(resume_last)

    def _reload_usd(self, last: int) -> None:
        """Put the time samples of frames 0..last of the existing stage back (float32 exactly)."""
        from .io import read_usd_points, read_usd_primvars

        path = self.out_dir / USD_FILE
        if not path.exists():
            raise UsageError(f"{path}: missing, cannot resume a USD run without its stage")
        points = {layer: read_usd_points(path, f"{UsdWriter.ROOT}/{layer}")
                  for layer in self.layers}
        primvars = {layer: read_usd_primvars(path, f"{UsdWriter.ROOT}/{layer}")
                    for layer in self.layers}
        codes = sorted({c for layer in self.layers for c in points[layer] if c <= last + 1})
        for code in codes:
            x = {layer: points[layer][code] for layer in self.layers}
            pv, cv = {}, {}
            for layer in self.layers:
                pv[layer] = {k: v[code] for k, v in primvars[layer].items()
                             if code in v and k not in CELL_FIELDS}
                cv[layer] = {k: v[code] for k, v in primvars[layer].items()
                             if code in v and k in CELL_FIELDS}
            self.usd.write(int(code), x, pv, cv)

    def write(self, frame: Frame) -> None:
        fields = {layer: layer_fields(self.scene, frame, layer) for layer in self.layers}
        if self.fmt == "vtu":
            for layer in self.layers:
                point, cell = fields[layer]
                state = getattr(frame, layer)
                self.writers[layer].write(frame.index, frame.t, state.x, point, cell)
            return
        x = {layer: getattr(frame, layer).x for layer in self.layers}
        point = {layer: fields[layer][0] for layer in self.layers}
        cell = {layer: fields[layer][1] for layer in self.layers
                if layer != "flesh" or self._tet_prims}
        self.usd.write(frame.index + 1, x, point, cell)  # time code = t · fps

    def save(self) -> None:
        """Put the frames written on disk: the USD stage is saved whole (every frame: a killed run
        keeps every frame its report counts); VTU frames already are."""
        if self.usd is not None:
            self.usd.save()

    def outputs(self) -> dict:
        if self.fmt == "vtu":
            return {layer: f"{layer}.pvd" for layer in self.layers}
        return {"usd": USD_FILE}


# --------------------------------------------------------------------------------------------
# progress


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

            self.bar = tqdm(total=total, initial=first, unit="frame", file=self.stream,
                            dynamic_ncols=True)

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
                print(f"frame {done}/{self.total}  t={frame.t:.3f} s  substeps={subs}  "
                      f"{wall:.1f} s", file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _notice(message: str) -> None:
    print(f"skinsim: {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# running


def _light_copy(state: Optional[State]) -> Optional[State]:
    if state is None:
        return None
    from .binding import Binding

    binding = None if state.binding is None else Binding(state.binding.triangle.copy(),
                                                         state.binding.bary.copy())
    return State(t=float(state.t), x=state.x.copy(), v=state.v.copy(), rest=None, binding=binding)


def _frame_stats(scene: Scene, frame: Frame, wall: float) -> dict:
    stats = json.loads(json.dumps(_plain(frame.stats)))
    stats["wall_seconds"] = wall
    if frame.flesh is not None and "flesh" in stats:
        nodes = scene.flesh.kinematic_nodes
        err = np.abs(frame.flesh.x[:, nodes] - frame.flesh_control.x_anim[:, nodes])
        stats["flesh"]["attachment_error"] = float(err.max(initial=0.0))
    if frame.skin is not None and "skin" in stats:
        stats["skin"].setdefault("active_elements", scene.skin.n_active_elements)
    return stats


def _plain(obj):
    from .io import _plain as plain

    return plain(obj)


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
        frames.append(Frame(index=k, t=t, flesh=states.get("flesh"), skin=states.get("skin"),
                            flesh_control=flesh_control, skin_control=None, stats=entry))
    return frames


def _resume_point(scene: Scene, out_dir: Path) -> tuple[int, dict]:
    path = out_dir / CHECKPOINT
    if not path.exists():
        raise UsageError(f"{out_dir}: no {CHECKPOINT} to resume from")
    states = load_checkpoint(path)
    layers = _layers(scene)
    if sorted(states) != sorted(layers):
        raise UsageError(f"{path}: holds layers {sorted(states)}, the scene has {layers}")
    for layer in layers:
        n = getattr(scene, layer).n_points
        if states[layer].x.shape != (3, n):
            raise UsageError(f"{path}: {layer} has {states[layer].x.shape[1]} nodes, the scene "
                             f"{n}: not this scene's checkpoint")
    t = states[layers[0]].t
    k = int(round(t * scene.fps)) - 1
    if k < 0 or abs(t - (k + 1) / scene.fps) > 1e-9 * max(1.0, t):
        raise UsageError(f"{path}: time {t} s is not at the end of a frame at {scene.fps} fps")
    return k, states


def run_scene(scene: Scene, out_dir: PathLike, frames: Optional[int] = None,
              integrator: Optional[str] = None, fmt: str = "vtu", render: bool = True,
              resume: bool = False, progress="auto", check: Optional[Callable] = None,
              case: Optional[str] = None, summary: str = "",
              overrides: Optional[Mapping[str, Any]] = None, checkpoint_every: int = 1,
              build_seconds: float = 0.0, command: Optional[Sequence[str]] = None) -> RunResult:
    """Run ``scene`` into ``out_dir`` (see the module docstring for what is written).

    Parameters
    ----------
    frames : int or None
        Frames the run reaches (indices ``0 .. frames − 1``); default ``scene.frames``. With
        ``resume`` the run continues from its checkpoint up to this count.
    integrator : 'hybrid' | 'implicit' | 'explicit' or None (the scene's)
    fmt : 'vtu' | 'usd'
    render : bool
        Snapshots after the run (when off-screen rendering works).
    progress : 'auto' | 'bar' | 'lines' | None | callable(frame, total, wall_seconds)
    check : callable(scene, frames) or None
        The case's invariants; an ``AssertionError`` (or any exception) fails the run.
    checkpoint_every : int
        Checkpoint every k frames and at the last (a resume redoes the frames after it).

    Returns a :class:`RunResult`; a ``SimulationError`` or failed check gives status 'failed'.
    ``KeyboardInterrupt`` is recorded as 'interrupted' and re-raised.
    """
    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    if fmt not in FORMATS:
        raise UsageError(f"format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    integrator = integrator or scene.integrator
    if integrator not in INTEGRATORS:
        raise UsageError(f"integrator: expected one of {', '.join(INTEGRATORS)}, "
                         f"got {integrator!r}")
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

            raise UsageError(f"--format usd needs usd-core, which is not installed: "
                             f"{USD_INSTALL_HINT}") from None
    case = case or scene.name
    params = _plain(scene.params) if scene.params is not None else {}
    layers = _layers(scene)

    previous = None
    start_frame, start = 0, None
    if resume:
        previous = read_report(out_dir)
        for key, mine in (("case", case), ("integrator", integrator), ("format", fmt),
                          ("parameters", params)):
            if previous.get(key) != mine:
                raise UsageError(f"--resume: the run in {out_dir} has {key} {previous.get(key)!r}, "
                                 f"this run {mine!r}; resume with the same settings")
        _remove_temp_files(out_dir)
        if (out_dir / CHECKPOINT).exists():
            last, start = _resume_point(scene, out_dir)
            start_frame = last + 1
        else:  # killed before its first checkpoint: nothing whole to continue from
            _clear_outputs(out_dir)
    else:
        _clear_outputs(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    report = previous if previous is not None else {
        "schema": 1, "case": case, "summary": summary, "parameters": params,
        "overrides": dict(overrides or {}), "integrator": integrator, "format": fmt,
        "fps": scene.fps, "layers": layers, "resumed": [], "frames": [],
        "seconds": {}, "check": None, "rendering": None, "render": _render_info(scene),
        "versions": {"skinsim": __version__, "numpy": np.__version__,
                     "python": sys.version.split()[0]},
    }
    report["command"] = list(command) if command is not None else list(sys.argv)
    report["frames_requested"] = max(total, start_frame)
    seconds = report.setdefault("seconds", {})
    stages = seconds.setdefault("simulate_stages", {})

    def add(stage: str, value: float) -> None:
        seconds[stage] = seconds.get(stage, 0.0) + value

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
    _summaries(report)

    def set_status(status: str, message: Optional[str], stopped: Optional[int]) -> None:
        report["status"], report["message"], report["stopped_at_frame"] = status, message, stopped

    kept_frames = _rebuilt_frames(scene, out_dir, fmt, kept) if (resume and check) else []
    result_frames: list[Frame] = list(kept_frames)
    pictures: list[Path] = []
    output = None
    todo = total - start_frame
    current = start_frame
    bar = None
    try:
        output = _Output(scene, out_dir, fmt, start_frame - 1 if start is not None else None)
        report["outputs"] = output.outputs()
        set_status("interrupted", f"running (or killed) before frame {current} finished",
                   current)
        _write_report(out_dir, report)
        if todo > 0:
            bar = _Progress(progress, start_frame, total) if progress is not None else None
            loop = simulate(scene, integrator=integrator, frames=todo,
                            start={k: v for k, v in (start or {}).items()}, start_frame=start_frame)
            last_frame = None
            while True:
                t0 = time.perf_counter()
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
                output.write(frame)
                output.save()
                add("write", time.perf_counter() - t1)
                report["frames"].append(_frame_stats(scene, frame, wall))
                _summaries(report)
                current = frame.index + 1
                last_frame = frame
                result_frames.append(dataclasses.replace(
                    frame, flesh=_light_copy(frame.flesh), skin=_light_copy(frame.skin)))
                set_status("interrupted", f"running (or killed) after frame {frame.index}: "
                           f"resume with --resume" if current < total else
                           "every frame done; checking the run", current)
                t1 = time.perf_counter()
                _write_report(out_dir, report)
                add("report", time.perf_counter() - t1)
                if (current - start_frame) % int(checkpoint_every) == 0 or current == total:
                    t1 = time.perf_counter()
                    save_checkpoint(out_dir / CHECKPOINT, **{layer: getattr(frame, layer)
                                                             for layer in layers})
                    # the report says so from its next write on
                    report["checkpoint"] = {"file": CHECKPOINT, "frame": frame.index}
                    add("checkpoint", time.perf_counter() - t1)
                if bar is not None:
                    bar.update(frame, wall)
            if last_frame is not None and result_frames:
                # the last frame keeps its full states (rest included) for the check
                result_frames[-1] = dataclasses.replace(
                    result_frames[-1], flesh=last_frame.flesh, skin=last_frame.skin)
    except SimulationError as err:
        if bar is not None:
            bar.close()
        set_status("failed", str(err), current)
        add("total", time.perf_counter() - t_start)
        _write_report(out_dir, report)
        return RunResult(out_dir, "failed", str(err), report, result_frames, pictures)
    except BaseException as err:
        if bar is not None:
            bar.close()
        if isinstance(err, KeyboardInterrupt):
            set_status("interrupted", f"interrupted during frame {current}", current)
        else:
            set_status("failed", f"{type(err).__name__}: {err}", current)
        add("total", time.perf_counter() - t_start)
        _write_report(out_dir, report)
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
    _write_report(out_dir, report)

    if render:
        t1 = time.perf_counter()
        from .render import probe_rendering

        ok, why = probe_rendering()
        report["rendering"] = {"ok": ok, "message": why}
        if ok:
            try:
                pictures = render_run(out_dir, gif=True)
            except Exception as err:  # pictures never fail a run
                report["rendering"] = {"ok": False, "message": f"{type(err).__name__}: {err}"}
                _notice(f"snapshots failed: {type(err).__name__}: {err}")
        else:
            _notice(f"no snapshots: {why}")
        report["outputs"]["snapshots"] = [str(p.relative_to(out_dir)) for p in pictures]
        add("render", time.perf_counter() - t1)
    add("total", time.perf_counter() - t_start)
    _write_report(out_dir, report)
    return RunResult(out_dir, status, message, report, result_frames, pictures)


def run_case(name: str, params_overrides: Optional[Mapping[str, Any]] = None,
             out_dir: Optional[PathLike] = None, frames: Optional[int] = None,
             integrator: Optional[str] = None, fmt: str = "vtu", render: bool = True,
             resume: bool = False, progress="auto", checkpoint_every: int = 1,
             command: Optional[Sequence[str]] = None) -> RunResult:
    """Build the registered case ``name`` with ``params_overrides`` and run it (:func:`run_scene`).

    ``out_dir`` defaults to ``runs/<name>``. With ``resume`` the parameters, integrator and format
    are those of the run in ``out_dir`` (given ones must agree); ``frames`` may extend it.
    Raises :class:`UsageError` (unknown case, parameter or value; nothing to resume).
    """
    from skinsim.cases import CaseError, _summary, CASES, get_case

    try:
        module = get_case(name)
    except CaseError as err:
        raise UsageError(str(err)) from None
    out_dir = Path(out_dir) if out_dir is not None else Path("runs") / name
    base = module.Params()
    overrides = dict(params_overrides or {})
    if resume:
        previous = read_report(out_dir)
        if previous.get("case") != name:
            raise UsageError(f"--resume: {out_dir} holds a run of {previous.get('case')!r}, "
                             f"not {name!r}")
        recorded = {k: v for k, v in previous.get("parameters", {}).items()
                    if k in {f.name for f in dataclasses.fields(base)}}
        base = apply_overrides(base, recorded, name)
        given = apply_overrides(base, overrides, name)
        if given != base:
            changed = sorted(k for k in overrides if getattr(given, k) != getattr(base, k))
            raise UsageError(f"--resume: --set {', '.join(changed)} differ from the run in "
                             f"{out_dir}; a resumed run keeps its parameters")
        overrides = previous.get("overrides", {})
        integrator = integrator or previous.get("integrator")
        if fmt != previous.get("format", fmt):
            raise UsageError(f"--resume: the run in {out_dir} is in format "
                             f"{previous.get('format')!r}, not {fmt!r}")
        if frames is None:
            frames = previous.get("frames_requested")
    params = apply_overrides(base, overrides, name)
    t0 = time.perf_counter()
    try:
        scene = module.build(params)
    except (ValueError, TypeError) as err:
        raise UsageError(f"case {name}: {err}") from None
    build_seconds = time.perf_counter() - t0
    return run_scene(scene, out_dir, frames=frames, integrator=integrator, fmt=fmt, render=render,
                     resume=resume, progress=progress, check=getattr(module, "check", None),
                     case=name, summary=_summary(CASES[name]), overrides=overrides,
                     checkpoint_every=checkpoint_every, build_seconds=build_seconds,
                     command=command)
