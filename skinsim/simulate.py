"""The frame loop: adaptive substeps, flesh then skin, and the run report.

``simulate(scene)`` is a generator of ``Frame`` results, one per animation frame. Within a frame each
layer takes as many substeps as its integrator needs: the hybrid and explicit integrators size each
substep from the current stiffness (``model.stable_dt``), the implicit one takes the largest step allowed
(``dt_max``, a whole frame by default). The flesh advances first; the skin then advances over the same
frame on the flesh's simulated surface (interpolated linearly in time), or on an animated surface in
skin-only scenes; where it pays, the flesh's next frames run on a thread of their own meanwhile (the
same numbers, ``simulate(pipeline=...)``). The loop holds each model through the layer contract
(:class:`skinsim.model.Layer`) and keeps what a substep reuses in a per-layer workspace
(:class:`_LayerRun`): the model keeps no per-run state. A NaN, an unbounded energy or a runaway
substep count stops the run with a ``SimulationError`` that names the frame, substep and worst
elements; frames already yielded are whole.
"""

from __future__ import annotations

import collections
import math
import os
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from .animation import Animation
from .assembly.parallel import MIN_ELEMENTS_PER_THREAD, keep_to_this_thread, start_helpers
from .assembly.parallel import default_threads as _threads
from .integrators import FIXED_STEP, StepInfo, explicit, hybrid, implicit, midpoint
from .integrators.implicit import NewtonSettings
from .model import FleshModel, Layer, SkinModel
from .settle import SettleSettings, settle
from .sleep import Sleep, SleepSettings
from .state import Control, State

INTEGRATORS = {"hybrid": hybrid, "implicit": implicit, "explicit": explicit, "midpoint": midpoint}

#: Whether :func:`simulate` may overlap the flesh's next frame with the skin's frame where it pays
#: (``pipeline=None``); the numbers are the same either way.
PIPELINE = True
#: How many frames the overlapped loop's flesh may run ahead of the skin's (each a copy of its state):
#: it keeps stepping while the skin and the caller catch up.
LOOKAHEAD = 2
#: The overlapped skin thread's nice value (a lower priority than the flesh's, where allowed).
NICE = 10


class SimulationError(RuntimeError):
    """The simulation blew up or could not proceed; the message names the frame and substep."""


class _Stopped(Exception):
    """A frame abandoned because the frame loop's consumer left (raised on the flesh's thread only)."""


@dataclass(eq=False)
class Scene:
    """A scene: what a case builds and the frame loop runs.

    Attributes
    ----------
    name : str
    fps : float, frames per second (1/s)
    frames : int, frames to simulate
    flesh : FleshModel or None
    skin : SkinModel or None
    skin_target : Animation or None
        Skin-only scenes: the animated positions of the target surface's vertices (triangles in
        ``skin.target_triangles``). With a flesh, the target is the flesh's simulated boundary surface.
    skin_target_nodes : (M,) int or None
        With a flesh: the flesh node of each target-surface vertex (``boundary_surface(...).node_map``).
    integrator : 'hybrid' | 'implicit' | 'midpoint' | 'explicit'
    dt_max : float or None, s — cap on a substep (the implicit step size); default one frame
    newton : NewtonSettings — the implicit integrator's Newton and linear-solver controls
        (``linear_solver`` 'cg', 'amg' or 'direct'); unused by the other integrators
    gravity : (3,) m/s² — the acceleration of gravity on every layer (its body force ``m g``); zero by
        default (the tutorials rely on retargeting alone)
    preroll : bool — settle the flesh under gravity (:meth:`Scene.settle`) before frame 0
    sleep : SleepSettings or None — the flesh's regions that hold still relative to the animation
        sleep (follow it, cost nothing) until it or a neighbour wakes them (:mod:`skinsim.sleep`,
        decided at frame boundaries); None (default): every active tet simulated every substep
    params : the case's Params (for the report)
    meta : dict, anything a case wants to pass to its check() or renderer (camera, fields)
    """

    name: str
    fps: float = 24.0
    frames: int = 24
    flesh: FleshModel | None = None
    skin: SkinModel | None = None
    skin_target: Animation | None = None
    skin_target_nodes: np.ndarray | None = None
    integrator: str = "hybrid"
    dt_max: float | None = None
    newton: NewtonSettings = field(default_factory=NewtonSettings)
    gravity: Any = (0.0, 0.0, 0.0)
    preroll: bool = False
    sleep: SleepSettings | None = None
    params: Any = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.flesh is None and self.skin is None:
            raise ValueError(f"scene {self.name!r}: needs a flesh, a skin or both")
        if self.skin is not None and self.flesh is None and self.skin_target is None:
            raise ValueError(f"scene {self.name!r}: a skin-only scene needs skin_target (an Animation)")
        if self.skin is not None and self.flesh is not None and self.skin_target_nodes is None:
            raise ValueError(f"scene {self.name!r}: flesh then skin needs skin_target_nodes")
        if not (self.fps > 0 and math.isfinite(self.fps)):
            raise ValueError(f"fps: must be finite and > 0, got {self.fps}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator: expected one of {sorted(INTEGRATORS)}, got {self.integrator!r}")
        gravity = np.asarray(self.gravity, dtype=np.float64)
        if gravity.shape != (3,) or not np.isfinite(gravity).all():
            raise ValueError(f"gravity: expected a finite vector of 3 components (m/s²), got {self.gravity!r}")
        self.gravity = gravity

    @property
    def body_acceleration(self) -> np.ndarray | None:
        """``gravity`` (3,) m/s², or None when it is zero (the integrators then add nothing)."""
        return self.gravity if np.any(self.gravity) else None

    def settle(self, t0: float = 0.0, settings: SettleSettings | None = None) -> State:
        """The flesh's initial state at ``t0`` settled under ``gravity`` (:func:`skinsim.settle.settle`).

        The rest stays the initial (retargeted) one, the kinematic nodes on the animation and the
        velocity the animation's: the character at equilibrium before its shot. A skin starts on the
        settled flesh as on any flesh. Raises ``ValueError`` for a scene without a flesh.
        """
        if self.flesh is None:
            raise ValueError(f"scene {self.name!r}: settle() needs a flesh")
        state = self.flesh.initial_state(t0)
        result = settle(self.flesh, state.x, state.rest, self.flesh.control(t0), self.gravity, settings)
        state.x = result.x
        return state


@dataclass
class Frame:
    """One simulated frame: the states at its end and its statistics."""

    index: int
    t: float
    flesh: State | None
    skin: State | None
    flesh_control: Control | None
    skin_control: Control | None
    stats: dict


@dataclass
class _LayerRun:
    """One layer's workspace in the frame loop: its two states (swapped every substep) and what the
    substeps reuse, so that the model itself keeps no per-run state.

    ``damping_matrix`` is the β K of the current frame (None when β = 0); ``elastic_force`` (3, N), N,
    is the force ``model.stable_dt`` computed at ``current`` for the substep that follows it (None
    once that substep is taken, or for the implicit integrator).
    """

    model: Layer
    current: State
    spare: State
    substeps: int = 0
    damping_matrix: sp.csr_matrix | None = None
    elastic_force: np.ndarray | None = None

    def swap(self):
        self.current, self.spare = self.spare, self.current


class _Timed:
    """A layer as an integrator sees it (the :class:`~skinsim.model.Layer` contract, member by member,
    forwarded to the model), with the calls that make up a substep's phases timed: ``perf_counter``
    around each, into ``timers['<layer>_<phase>']`` (phases ``elastic_force``, ``damping``,
    ``constraint``, ``attachments``, ``rebind``, ``retarget``). Timing changes no number; the
    integrators hold it as they hold any layer."""

    def __init__(self, model: Layer, timers: dict, layer: str):
        self._model, self._timers, self._layer = model, timers, layer
        self.assembler, self.mass, self.free = model.assembler, model.mass, model.free
        self.damping_alpha, self.damping_beta, self.points = model.damping_alpha, model.damping_beta, model.points

    def _timed(self, phase: str, call, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return call(*args, **kwargs)
        finally:
            key = f"{self._layer}_{phase}"
            self._timers[key] = self._timers.get(key, 0.0) + time.perf_counter() - t0

    @property
    def fixed(self) -> np.ndarray:
        return self._model.fixed

    def elastic_force(self, x, rest):
        return self._timed("elastic_force", self._model.elastic_force, x, rest)

    def elastic_energy(self, x, rest):
        return self._model.elastic_energy(x, rest)

    def tangent(self, x, rest, project=True):
        return self._model.tangent(x, rest, project=project)

    def stretches(self, x, rest):
        return self._model.stretches(x, rest)

    def stable_dt(self, x, v, rest):
        return self._model.stable_dt(x, v, rest)

    def material_step(self, x, v, rest, f, dt):
        return self._timed("elastic_force", self._model.material_step, x, v, rest, f, dt)

    def damping_matrix(self, x, rest):
        return self._model.damping_matrix(x, rest)

    def implicit_damping(self, v_star, v_ref, dt, D_beta=None, warm=None):
        return self._timed("damping", self._model.implicit_damping, v_star, v_ref, dt, D_beta=D_beta, warm=warm)

    def reference_velocity(self, state, control):
        return self._model.reference_velocity(state, control)

    def constraint_pass(self, x, v, state, control, dt):
        return self._timed("constraint", self._model.constraint_pass, x, v, state, control, dt)

    def constraint_force(self, x, v, state, control):
        return self._timed("constraint", self._model.constraint_force, x, v, state, control)

    def constraint_potential(self, state, control, dt):
        return self._model.constraint_potential(state, control, dt)

    def fixed_positions(self, control):
        return self._model.fixed_positions(control)

    def apply_attachments(self, x, v, control):
        return self._timed("attachments", self._model.apply_attachments, x, v, control)

    def retarget(self, rest, control, dt, x=None):
        return self._timed("retarget", self._model.retarget, rest, control, dt, x=x)

    def rebind(self, x, binding, control):
        return self._timed("rebind", self._model.rebind, x, binding, control)

    def body_force(self, gravity):
        return self._model.body_force(gravity)


#: A frame's phases (:func:`phase_seconds`): what each is, for the report and the benchmark.
PHASES = {
    "force_and_step": "elastic force, wave modulus and strain rate, and the step size: one element pass",
    "control": "the animation at each substep's time: the rig (flesh), the target surface (skin)",
    "retarget": "rest retargeting",
    "damping_update": "damping (its β K matrix and the implicit solve), goal springs, the update, attachments",
    "tracking": "the skin's tracking passes (normal, tangential)",
    "rebind": "the skin's lazy rebinding",
    "measure": "the frame's measures (stretch, J, energies) for the report",
    "sleep": "the flesh's sleeping regions: deciding, the models of the awake set, the sleepers' rest",
}


def phase_seconds(seconds: dict) -> dict:
    """A frame's timers (``Frame.stats['seconds']``) as its phases per layer, ``{layer: {phase: s}}``
    (:data:`PHASES`); damping and update is what the integrator's call took beyond the timed calls."""
    out: dict[str, dict[str, float]] = {}
    for layer in ("flesh", "skin"):
        get = {k[len(layer) + 1 :]: v for k, v in seconds.items() if k.startswith(layer + "_")}.get
        if not any(k.startswith(layer + "_") for k in seconds):
            continue
        passes = get("constraint", 0.0)  # the skin's tracking passes; the flesh's goal springs (update)
        inner = sum(get(k, 0.0) for k in ("retarget", "rebind", "elastic_force")) + (passes if layer == "skin" else 0.0)
        out[layer] = {
            "force_and_step": get("step_size", 0.0) + get("elastic_force", 0.0),
            "control": get("control", 0.0),
            "retarget": get("retarget", 0.0),
            "damping_update": get("damping", 0.0) + get("integrate", 0.0) - inner,
            "tracking": passes if layer == "skin" else 0.0,
            "rebind": get("rebind", 0.0),
            "measure": get("measure", 0.0),
            "sleep": get("sleep", 0.0),
        }
    return out


def _limit(info: dict, dt_stable: float, dt_max: float, remaining: float) -> str:
    """What set an adaptive substep's size: ``cfl``, ``strain_rate``, ``bending``, ``dt_max`` or ``frame_end``."""
    if remaining <= min(dt_stable, dt_max):
        return "frame_end"
    if dt_max < dt_stable:
        return "dt_max"
    bounds = {name: info.get(f"dt_{name}", math.inf) for name in ("cfl", "strain_rate", "bending")}
    return min(bounds, key=lambda name: bounds[name])


def _substeps(
    integrator: str,
    layer: _LayerRun,
    t_end: float,
    dt_max: float,
    control_at,
    frame: int,
    stats: dict,
    timers: dict,
    newton: NewtonSettings | None = None,
    gravity: np.ndarray | None = None,
    name: str = "layer",
    stop: threading.Event | None = None,
) -> None:
    """Advance one layer to ``t_end`` in adaptive substeps; ``stats`` aggregates their :class:`StepInfo`.

    ``timers`` gets the layer's phases as ``<name>_<phase>`` besides the totals over both layers
    (``damping``, ``step_size``, ``integrate``). ``stop``: once set, the next substep raises
    ``_Stopped`` instead (the frame loop's consumer has left).
    """
    model = layer.model
    timed = _Timed(model, timers, name)
    module = INTEGRATORS[integrator]
    adaptive = integrator not in FIXED_STEP  # the implicit integrators take the largest step allowed
    t0 = time.perf_counter()
    layer.damping_matrix = (
        model.damping_matrix(layer.current.x, layer.current.rest)
        if integrator != "explicit" or model.damping_beta
        else None
    )
    _add(timers, "damping", name, time.perf_counter() - t0)
    infos: list[StepInfo] = []
    limits: dict[str, int] = {}  # what set each substep's size
    substep = 0
    max_substeps = 200000
    while t_end - layer.current.t > 1e-12 * max(1.0, t_end):
        if stop is not None and stop.is_set():
            raise _Stopped(f"frame {frame}")
        s = layer.current
        remaining = t_end - s.t
        if adaptive:
            t1 = time.perf_counter()
            dt_stable, step_info = model.stable_dt(s.x, s.v, s.rest)
            layer.elastic_force = step_info["elastic_force"]
            _add(timers, "step_size", name, time.perf_counter() - t1)
            dt = min(dt_stable, dt_max, remaining)
            if not dt > 0 or not math.isfinite(dt):
                raise SimulationError(f"frame {frame}, substep {substep}: no stable step (dt = {dt})")
            extra: dict[str, Any] = {"elastic_force": layer.elastic_force}
            limit = _limit(step_info, dt_stable, dt_max, remaining)
        else:
            dt = min(dt_max, remaining)
            extra = {"settings": newton}
            limit = "dt_max" if dt_max < remaining else "frame_end"
        limits[limit] = limits.get(limit, 0) + 1
        if gravity is not None:
            extra["gravity"] = gravity
        # Split what remains of the frame evenly rather than ending on a sliver.
        n = math.ceil(remaining / dt - 1e-9)
        dt = remaining / n
        t1 = time.perf_counter()
        control = control_at(s.t + dt)
        _add(timers, "control", name, time.perf_counter() - t1)
        t1 = time.perf_counter()
        infos.append(module.step(timed, s, layer.spare, control, dt, damping_matrix=layer.damping_matrix, **extra))
        layer.elastic_force = None  # it was the force at the state just left
        _add(timers, "integrate", name, time.perf_counter() - t1)
        layer.swap()
        substep += 1
        new = layer.current
        if not (np.isfinite(new.x).all() and np.isfinite(new.v).all()):
            bad = np.flatnonzero(~np.isfinite(new.x).all(axis=0) | ~np.isfinite(new.v).all(axis=0))
            raise SimulationError(
                f"frame {frame}, substep {substep}: NaN or infinite positions at {type(model).__name__} nodes "
                f"{bad[:10].tolist()} ({bad.size} in all)"
            )
        if substep >= max_substeps:
            raise SimulationError(f"frame {frame}: more than {max_substeps} substeps (dt = {dt:.3g} s)")
    layer.substeps += substep
    dts = [info.dt for info in infos]
    stats["substeps"] = substep
    stats["step_limits"] = limits
    stats["dt_min"] = float(min(dts)) if dts else 0.0
    stats["dt_max"] = float(max(dts)) if dts else 0.0
    newton_infos = [info for info in infos if info.newton_iterations is not None]
    if newton_infos:
        stats["newton_iterations"] = int(sum(info.newton_iterations or 0 for info in newton_infos))
        stats["newton_unconverged"] = int(sum(not info.converged for info in newton_infos))
        stats["newton_line_search_failures"] = int(sum(info.line_search_failed for info in newton_infos))
        stats["newton_linear_failures"] = int(sum(info.linear_failures for info in newton_infos))


def _large(model: FleshModel) -> bool:
    """Whether a flesh is large enough for the overlapped loop to pay (``pipeline=None``): its element
    passes run on more than one thread (``MIN_ELEMENTS_PER_THREAD`` tets each), so its time is in the
    compiled kernels, which release the GIL; a smaller scene's time is mostly Python, which the two
    threads would only take turns at (the coarse flagship: 0.053 → 0.062 s a frame overlapped)."""
    return model.n_active_elements >= 2 * MIN_ELEMENTS_PER_THREAD


def _background(flesh_stepping) -> None:
    """The skin's thread in the overlapped loop: a lower priority (nice +10, where the system lets a
    thread lower its own), and no helper threads while the flesh steps (``flesh_stepping()``), so
    that the flesh, the longer layer, keeps both cores when it can use them and the skin takes what
    it leaves; while the flesh waits for it (its frames ahead done, or the shot's last ones) the skin
    takes the helpers."""
    keep_to_this_thread(flesh_stepping)
    start_helpers(_threads() - 1)  # before the priority drops: a thread starts with its creator's
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), NICE)
    except (AttributeError, OSError):  # pragma: no cover - not Linux, or not allowed: the same numbers
        pass


def _add(timers: dict, phase: str, layer: str, seconds: float) -> None:
    """``seconds`` into the total over both layers (``phase``) and into the layer's own (``<layer>_<phase>``)."""
    timers[phase] = timers.get(phase, 0.0) + seconds
    key = f"{layer}_{phase}"
    timers[key] = timers.get(key, 0.0) + seconds


def _blowup_check(model, state: State, control: Control, frame: int, energy: float, bound: float) -> None:
    if not math.isfinite(energy) or energy > bound:
        S = model.stretches(state.x, state.rest)
        worst = np.argsort(-np.abs(S - 1).max(axis=1))[:10]
        raise SimulationError(
            f"frame {frame}: unbounded energy in the {type(model).__name__} ({energy:.3g} J > {bound:.3g} J); "
            f"worst elements {worst.tolist()} (max stretch {S.max():.3g})"
        )


def simulate(
    scene: Scene,
    integrator: str | None = None,
    frames: int | None = None,
    dt_max: float | None = None,
    start: dict | None = None,
    start_frame: int = 0,
    pipeline: bool | None = None,
) -> Iterator[Frame]:
    """Run ``scene`` frame by frame; yields a :class:`Frame` at the end of every frame.

    ``start`` ({'flesh': State, 'skin': State}) and ``start_frame`` resume from a checkpoint.
    ``pipeline``: with a flesh and a skin, ``True`` runs the flesh's frames k + 1 … k + ``LOOKAHEAD``
    on a thread of their own while the skin takes frame k (on another, at a lower priority) and the
    caller uses the frame yielded; ``False`` runs them in turn; ``None`` (default) overlaps them where it pays
    (:data:`PIPELINE`, more than one thread, a flesh whose passes are split over threads). Every
    number is the same either way. A consumer that stops early stops the flesh at its next substep
    (closing the generator waits for that).
    """
    integrator = integrator or scene.integrator
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator: expected one of {sorted(INTEGRATORS)}, got {integrator!r}")
    frames = scene.frames if frames is None else int(frames)
    frame_dt = 1.0 / scene.fps
    cap = dt_max or scene.dt_max
    dt_max = frame_dt if cap is None else float(cap)
    t0 = start_frame * frame_dt
    start = start or {}

    flesh_model, skin_model, skin_target = scene.flesh, scene.skin, scene.skin_target
    flesh = skin = None
    if flesh_model is not None:
        s = start.get("flesh") or (scene.settle(t0) if scene.preroll else flesh_model.initial_state(t0))
        flesh = _LayerRun(flesh_model, s, s.copy())

    def skin_target_at(t, p0=None, p1=None, ta=None, tb=None):
        if flesh is None:
            assert skin_target is not None  # Scene checks: a skin-only scene has its target
            return skin_target.positions(t), skin_target.velocities(t)
        w = (t - ta) / (tb - ta)
        return (1 - w) * p0 + w * p1, (p1 - p0) / (tb - ta)

    if skin_model is not None:
        if "skin" in start:
            s = start["skin"]
        else:
            if flesh is not None:
                P = flesh.current.x[:, scene.skin_target_nodes]
            else:
                assert skin_target is not None
                P = skin_target.positions(t0)
            s = skin_model.initial_state(P, t0)
        skin = _LayerRun(skin_model, s, s.copy())

    gravity = scene.body_acceleration
    sleep = None if scene.sleep is None or flesh_model is None else Sleep(flesh_model, scene.sleep, frame_dt)
    energy_bound = {}
    stop = threading.Event()  # set when the consumer leaves early: the flesh's thread stops at its next substep
    stepping = threading.Event()  # set while the flesh steps a frame (the overlapped skin then keeps to its thread)

    def flesh_frame(k: int) -> dict:
        """The flesh's frame ``k``: its stats, its timers, its end state (a copy) and control, and the
        skin's target at the frame's ends."""
        stepping.set()
        try:
            return _flesh_frame(k)
        finally:
            stepping.clear()

    def _flesh_frame(k: int) -> dict:
        assert flesh is not None and flesh_model is not None
        t_end = (k + 1) * frame_dt
        timers: dict = {}
        fstats: dict = {}
        t_a = flesh.current.t
        p_start = flesh.current.x[:, scene.skin_target_nodes].copy() if skin is not None else None
        stepped: FleshModel | None = flesh_model
        if sleep is not None:
            t1 = time.perf_counter()
            stepped = sleep.enter(flesh.current, flesh.spare)
            timers["flesh_sleep"] = time.perf_counter() - t1
        if stepped is None:  # every region asleep: the flesh follows the animation
            assert sleep is not None
            sleep.follow(flesh.current, t_end)
            fstats.update(substeps=0, step_limits={}, dt_min=0.0, dt_max=0.0)
        else:
            flesh.model = stepped
            at = flesh_model.control
            _substeps(integrator, flesh, t_end, dt_max, at, k, fstats, timers, scene.newton, gravity, "flesh", stop)
            flesh.model = flesh_model
        flesh_control = flesh_model.control(t_end)
        if sleep is not None:
            t1 = time.perf_counter()
            fstats["sleep"] = sleep.leave(flesh.current, flesh.spare, flesh_control)
            timers["flesh_sleep"] += time.perf_counter() - t1
        s = flesh.current
        t1 = time.perf_counter()
        fstats.update(flesh_model.measures(s))
        ke = flesh_model.kinetic_energy(s.v)
        ee = flesh_model.elastic_energy(s.x, s.rest)
        be = flesh_model.kinetic_energy(s.v - flesh_control.v_anim) + ee
        fstats.update(
            kinetic_energy=ke, elastic_energy=ee, ballistic_energy=be, active_elements=flesh_model.n_active_elements
        )
        _add(timers, "measure", "flesh", time.perf_counter() - t1)
        if "flesh" not in energy_bound:
            energy_bound["flesh"] = 1e6 * max(1.0, ke + ee, flesh_model.kinetic_energy(flesh_control.v_anim))
        _blowup_check(flesh_model, s, flesh_control, k, ke + ee, energy_bound["flesh"])
        p_end = flesh.current.x[:, scene.skin_target_nodes].copy() if skin is not None else None
        # a copy: the layer's two states are reused by the next substeps (on this thread, while the
        # skin's frame and the run layer use this one)
        return dict(stats=fstats, timers=timers, state=s.copy(), control=flesh_control, t_a=t_a, p=(p_start, p_end))

    def skin_frame(k: int, rec: dict | None, timers: dict) -> tuple[dict, Control]:
        """The skin's frame ``k`` on the flesh's frame ``rec`` (None: the animated target)."""
        assert skin is not None and skin_model is not None
        t_end = (k + 1) * frame_dt
        kstats: dict = {}
        if rec is not None:

            def target(t, p0=rec["p"][0], p1=rec["p"][1], ta=rec["t_a"], tb=t_end):
                return skin_target_at(t, p0, p1, ta, tb)
        else:
            target = skin_target_at

        def skin_control_at(t, target=target):
            P, V = target(t)
            return Control(t=float(t), x_anim=P, v_anim=V, target_points=P, target_velocities=V)

        t_skin = time.perf_counter()
        _substeps(
            integrator, skin, t_end, dt_max, skin_control_at, k, kstats, timers, scene.newton, gravity, "skin", stop
        )
        t1 = time.perf_counter()
        skin_control = skin_control_at(t_end)
        kstats.update(skin_model.measures(skin.current, skin_control))
        ke = skin_model.kinetic_energy(skin.current.v)
        ee = skin_model.elastic_energy(skin.current.x, skin.current.rest)
        kstats.update(kinetic_energy=ke, elastic_energy=ee, active_elements=skin_model.n_active_elements)
        timers["skin_measure"] = time.perf_counter() - t1
        timers["skin"] = time.perf_counter() - t_skin
        if "skin" not in energy_bound:
            energy_bound["skin"] = 1e6 * max(1.0, ke + ee)
        _blowup_check(skin_model, skin.current, skin_control, k, ke + ee, energy_bound["skin"])
        return kstats, skin_control

    # The skin's frame k needs only the flesh's frame k (its surface at the frame's two ends), so the
    # flesh's next frames run on a thread of their own meanwhile (and while the caller writes frame k):
    # the two layers share the two cores instead of taking turns. Each layer's numbers are those of
    # the sequential loop, bit for bit (its element passes keep their split; docs/design.md 2.6).
    overlap = flesh is not None and skin is not None and frames > 1
    if pipeline is None:
        overlap = overlap and PIPELINE and _threads() > 1 and flesh_model is not None and _large(flesh_model)
    else:
        overlap = overlap and bool(pipeline)
    flesh_worker = skin_worker = None
    if overlap:
        flesh_worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="skinsim-flesh")
        skin_worker = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="skinsim-skin", initializer=_background, initargs=(stepping.is_set,)
        )
    ahead: collections.deque[Future] = collections.deque()  # the flesh's frames submitted, in order
    last = start_frame + frames - 1
    try:
        for k in range(start_frame, start_frame + frames):
            t_end = (k + 1) * frame_dt
            stats: dict = {"frame": k, "t": t_end}
            timers: dict = {}
            rec = None
            if flesh is not None:
                if flesh_worker is not None:
                    while len(ahead) <= LOOKAHEAD and k + len(ahead) <= last:
                        ahead.append(flesh_worker.submit(flesh_frame, k + len(ahead)))
                    rec = ahead.popleft().result()
                else:
                    rec = flesh_frame(k)
                for key, value in rec["timers"].items():
                    timers[key] = timers.get(key, 0.0) + value
                stats["flesh"] = rec["stats"]
            skin_control = None
            if skin is not None:
                if skin_worker is not None:
                    stats["skin"], skin_control = skin_worker.submit(skin_frame, k, rec, timers).result()
                else:
                    stats["skin"], skin_control = skin_frame(k, rec, timers)
            stats["seconds"] = timers
            yield Frame(
                index=k,
                t=t_end,
                flesh=None if rec is None else rec["state"],
                skin=None if skin is None else skin.current.copy(),
                flesh_control=None if rec is None else rec["control"],
                skin_control=skin_control,
                stats=stats,
            )
    finally:
        stop.set()  # a flesh frame still running ends at its next substep (what it computed is dropped)
        for worker in (flesh_worker, skin_worker):
            if worker is not None:
                worker.shutdown(wait=True, cancel_futures=True)
