"""The post-simulation edit: blend each layer's simulated response toward its animated reference,
per region, with no re-simulation (docs/art_direction.md §2).

``x_out = x_ref + w (x_sim − x_ref)`` per layer: :func:`edit_frames` on the frames of
:func:`skinsim.simulate.simulate`, :func:`edit_run` on a finished run directory (rebuilding the scene
from the run's registered case when it is not given). The weights are maps of
:mod:`skinsim.artdirect` (a weight per flesh node, per skin vertex), validated there.

Arrays are in the library's layout (points ``(3, N)``). Bad input raises
:class:`skinsim.artdirect.MapError` naming the map or the run. The module reads the frames and run
directories it is given and writes only into the output directory of :func:`edit_run`.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from .artdirect import MapError, check_map
from .binding import Binding, bind_global, phong_normals
from .cases import CaseError, get_case
from .fields import point_fields
from .io import FrameWriter, read_frame, read_series, write_json
from .params import apply_overrides
from .rundir import _cells, _layers, read_report
from .simulate import Frame, Scene
from .state import Control, State

__all__ = ["edit_frames", "edit_run"]

PathLike = Union[str, os.PathLike]


# --------------------------------------------------------------------------------------------
# the edit of frames


def _lerp(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``a + w (b − a)`` written ``(1 − w) a + w b``: exactly ``a`` at w = 0 and ``b`` at w = 1."""
    return (1.0 - w) * a + w * b


def _rotate(vectors: np.ndarray, n_from: np.ndarray, n_to: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit ``n_from`` to ``n_to``, applied to ``vectors`` (all (3, n)).

    ``R v = v + c × v + c × (c × v) / (1 + n_from·n_to)``, ``c = n_from × n_to``: exactly ``v`` when the
    normals are equal; the identity where they are opposite (no unique rotation).
    """
    c = np.cross(n_from, n_to, axis=0)
    d = 1.0 + np.einsum("in,in->n", n_from, n_to)
    cv = np.cross(c, vectors, axis=0)
    ccv = np.cross(c, cv, axis=0)
    return vectors + cv + ccv / np.where(d > 1e-12, d, np.inf)


@dataclass
class _Weights:
    volume: Optional[np.ndarray]   # (N_flesh,) or None (the simulation)
    slide: Optional[np.ndarray]    # (N_skin,) or None (the simulation)


def _weights(scene: Scene, volume_weights, slide_weights) -> _Weights:
    volume = slide = None
    if volume_weights is not None:
        if scene.flesh is None:
            raise MapError(f"volume_weights: scene {scene.name!r} has no flesh")
        volume = check_map(volume_weights, scene.flesh.n_points, "volume_weights", what="flesh nodes")
    if slide_weights is not None:
        if scene.skin is None:
            raise MapError(f"slide_weights: scene {scene.name!r} has no skin")
        slide = check_map(slide_weights, scene.skin.n_points, "slide_weights", what="skin vertices")
    # All ones is the simulation itself: leave the layer untouched (bit for bit).
    return _Weights(None if volume is None or (volume == 1).all() else volume,
                    None if slide is None or (slide == 1).all() else slide)


def _skin_target(scene: Scene, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    """The target surface the skin tracked at the frame's end: points and velocities (3, M).

    From the frame's skin control when it has one; else the animated surface (skin-only scenes) or the
    simulated flesh surface, with the flesh nodes' velocities.
    """
    c = frame.skin_control
    if c is not None and c.target_points is not None:
        return c.target_points, c.target_velocities
    if scene.flesh is None:
        return scene.skin_target.positions(frame.t), scene.skin_target.velocities(frame.t)
    nodes = scene.skin_target_nodes
    return frame.flesh.x[:, nodes], frame.flesh.v[:, nodes]


def _edit_frame(scene: Scene, frame: Frame, weights: _Weights, binding: Optional[Binding],
                measure: bool) -> Frame:
    flesh = flesh_control = skin = skin_control = None
    stats = copy.deepcopy(frame.stats) if frame.stats else {}
    edited = {}
    if frame.flesh is not None:
        model = scene.flesh
        flesh_control = frame.flesh_control or model.control(frame.t)
        x, v = frame.flesh.x, frame.flesh.v
        if weights.volume is not None:
            w = weights.volume
            x, v = _lerp(flesh_control.x_anim, x, w), _lerp(flesh_control.v_anim, v, w)
            edited["flesh"] = True
        rest = None if frame.flesh.rest is None else frame.flesh.rest.copy()
        flesh = State(t=frame.t, x=x.copy(), v=v.copy(), rest=rest)
        if measure and rest is not None and "flesh" in edited:
            stats.setdefault("flesh", {}).update(model.measures(flesh))
    if frame.skin is not None:
        model = scene.skin
        P_sim, V_sim = _skin_target(scene, frame)
        P, V = P_sim, V_sim
        if flesh is not None and weights.volume is not None:
            # The skin's target is the EDITED flesh surface.
            nodes = scene.skin_target_nodes
            w = weights.volume[nodes]
            P = flesh.x[:, nodes]
            V = _lerp(flesh_control.v_anim[:, nodes], V_sim, w)
        tris = model.target_triangles
        a_sim = model.home_points(P_sim)
        va_sim = model.home_points(V_sim)
        x, v = frame.skin.x, frame.skin.v
        if P is not P_sim:
            a, va = model.home_points(P), model.home_points(V)
            n_sim, n = phong_normals(P_sim, tris, model.home), phong_normals(P, tris, model.home)
            # The sliding offset from the home point rides on the edited surface.
            x = a + _rotate(x - a_sim, n_sim, n)
            v = va + _rotate(v - va_sim, n_sim, n)
            edited["skin"] = True
        else:
            a, va = a_sim, va_sim
        if weights.slide is not None:
            x, v = _lerp(a, x, weights.slide), _lerp(va, v, weights.slide)
            edited["skin"] = True
        skin_control = Control(t=frame.t, x_anim=a, v_anim=va, target_points=P, target_velocities=V)
        start = binding if binding is not None else frame.skin.binding
        if start is None:
            start = bind_global(x, P, tris)
        new_binding = model.rebind(x, start, skin_control)
        rest = None if frame.skin.rest is None else frame.skin.rest.copy()
        skin = State(t=frame.t, x=x.copy(), v=v.copy(), rest=rest, binding=new_binding)
        if measure and rest is not None and "skin" in edited:
            stats.setdefault("skin", {}).update(model.measures(skin, skin_control))
    stats["edit"] = {"flesh": "flesh" in edited, "skin": "skin" in edited}
    return Frame(index=frame.index, t=frame.t, flesh=flesh, skin=skin, flesh_control=flesh_control,
                 skin_control=skin_control, stats=stats)


def edit_frames(scene: Scene, frames: Sequence[Frame], volume_weights=None, slide_weights=None,
                measure: bool = True) -> list[Frame]:
    """The post-simulation edit of simulated frames: new :class:`~skinsim.simulate.Frame` objects.

    Flesh (volumetric response), per flesh node with weight ``w_volume``::

        x_out = x_anim + w_volume (x_sim − x_anim)        (v likewise with v_anim)

    Skin (sliding response), per skin vertex with weight ``w_slide``: the reference is the skin
    stuck to its home point ``a`` (its rest-pose binding, a material point of the target) on the
    EDITED target surface ``P_edit`` (the edited flesh surface; the animated surface in skin-only
    scenes)::

        x_full = a(P_edit) + R (x_sim − a(P_sim))
        x_out  = a(P_edit) + w_slide (x_full − a(P_edit))

    ``R`` is the smallest rotation taking the target's Phong normal at the home point on ``P_sim``
    to the one on ``P_edit`` (the identity when the flesh is not edited, so ``x_full = x_sim``).
    ``w = 1`` keeps the simulation, ``w = 0`` gives the animation (flesh) / no sliding (skin),
    ``w > 1`` exaggerates; weights must be >= 0. ``None`` means 1 everywhere. The edit is linear in
    each weight, per node: regions edit independently, and the flesh never depends on the slide.

    Frames need positions and velocities (``rest`` and the skin's binding are optional): those of
    :func:`~skinsim.simulate.simulate`, or rebuilt from a run directory. The edited skin is rebound
    (k-ring, from its simulated binding) on the edited target; with ``measure`` and a rest state, an
    edited layer's stretch and tracking statistics are measured again. ``stats['edit']`` says which
    layers changed.
    """
    weights = _weights(scene, volume_weights, slide_weights)
    return [_edit_frame(scene, f, weights, None, measure) for f in frames]


# --------------------------------------------------------------------------------------------
# the post edit of a run directory


def _scene_of_report(report: dict, run_dir: Path) -> Scene:
    case = report.get("case")
    try:
        module = get_case(case)
    except CaseError as error:
        raise MapError(f"{run_dir}: the run's case {case!r} is not a registered scene case ({error}); "
                       "pass the scene it ran: edit_run(..., scene=scene)") from None
    fields = {f.name for f in dataclasses.fields(module.Params)}
    params = apply_overrides(module.Params(), {k: v for k, v in report.get("parameters", {}).items()
                                               if k in fields}, case)
    return module.build(params)


def _series(run_dir: Path, layer: str) -> dict[int, tuple[float, Path]]:
    pvd = run_dir / f"{layer}.pvd"
    if not pvd.exists():
        raise MapError(f"{run_dir}: no {layer}.pvd, but the run has a {layer} layer")
    out = {}
    for t, path in read_series(pvd):
        stem, _, rest = path.name.partition(".")
        index = rest[: -len(".vtu")] if rest.endswith(".vtu") else ""
        if stem == layer and index.isdigit():
            out[int(index)] = (t, path)
    return out


def _fields(scene: Scene, frame: Frame, layer: str, source: tuple[dict, dict],
            edited: bool) -> tuple[dict, dict]:
    """The runner's fields of an edited layer: point data recomputed from the edited state
    (:func:`skinsim.fields.point_fields`), cell data reduced to the activity (the stretches need the
    rest state, which the frames do not hold). An unedited layer keeps the source fields (its
    positions are bit-equal)."""
    if not edited:
        return source
    return point_fields(scene, frame, layer), {k: v for k, v in source[1].items() if k == "active"}


def _summary(w: Optional[np.ndarray]) -> Optional[dict]:
    if w is None:
        return None
    return {"min": float(w.min()), "max": float(w.max()), "mean": float(w.mean())}


def edit_run(run_dir: PathLike, out_dir: PathLike, volume_weights=None, slide_weights=None,
             scene: Optional[Scene] = None) -> Path:
    """The post edit of a finished VTU run directory into a new run directory ``out_dir``.

    Reads every frame of the run's ``flesh.pvd`` / ``skin.pvd`` (:func:`skinsim.io.read_series`,
    :func:`skinsim.io.read_frame`), applies :func:`edit_frames` and writes the edited series with the
    runner's fields, plus ``report.json`` (the source run's, with an ``edit`` entry) and
    ``edit_weights.npz`` (the weights, for the record). ``scene`` is the scene that ran; by default it
    is rebuilt from the report's case and parameters (a registered case). The frames hold no rest
    state, so an edited layer's stretch cell fields are not rewritten (an unedited layer keeps them);
    its positions and point fields are exact. The skin's home points and bindings are recomputed from
    the scene (the frames do not store them): each frame is rebound k-ring from the previous one,
    starting from the global binding of frame 0.

    The output is built in a temporary directory beside ``out_dir`` and renamed into place at the
    end, so ``out_dir`` appears whole or not at all; it must not exist or be empty, and must not be
    ``run_dir``. Returns ``out_dir``.
    """
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    if out_dir.resolve() == run_dir.resolve():
        raise MapError(f"{out_dir}: the edit never overwrites the run it edits; choose another out_dir")
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise MapError(f"{out_dir}: exists and is not an empty directory")
    report = read_report(run_dir)
    if report.get("format", "vtu") != "vtu":
        raise MapError(f"{run_dir}: a {report.get('format')!r} run; edit_run reads VTU series "
                       "(run with --format vtu, or edit the frames in memory with edit_frames)")
    if scene is None:
        scene = _scene_of_report(report, run_dir)
    weights = _weights(scene, volume_weights, slide_weights)
    layers = _layers(scene)
    if sorted(layers) != sorted(report.get("layers", layers)):
        raise MapError(f"{run_dir}: the run has layers {report.get('layers')}, the scene {layers}")
    series = {layer: _series(run_dir, layer) for layer in layers}
    indices = sorted(set.intersection(*(set(s) for s in series.values())))
    if not indices:
        raise MapError(f"{run_dir}: no frame common to every layer")

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.edit."))
    try:
        writers = {}
        for layer in layers:
            writers[layer] = FrameWriter(tmp, layer, getattr(scene, layer).points, _cells(scene, layer))
        binding, surface = None, {}
        for k in indices:
            t = series[layers[0]][k][0]
            states, source = {}, {}
            for layer in layers:
                path = series[layer][k][1]
                x, point, cell = read_frame(path)
                model = getattr(scene, layer)
                if x.shape != (3, model.n_points) or "velocity" not in point:
                    raise MapError(f"{path}: {x.shape[1]} points with point data {sorted(point)}; the "
                                   f"scene's {layer} has {model.n_points} points: not this scene's run")
                states[layer] = State(t=t, x=x, v=point["velocity"], rest=None)
                source[layer] = (point, cell)
            flesh_control = scene.flesh.control(t) if "flesh" in states else None
            if flesh_control is not None:
                displacement = source["flesh"][0].get("displacement")
                if displacement is None:
                    raise MapError(f"{series['flesh'][k][1]}: no point data 'displacement': not a "
                                   "skinsim run")
                drift = float(np.abs(states["flesh"].x - displacement - flesh_control.x_anim).max())
                if drift > 1e-6 * max(1.0, float(np.abs(flesh_control.x_anim).max())):
                    raise MapError(f"{run_dir}: frame {k}: x − displacement is {drift:.3g} m off the "
                                   "scene's animation: the scene is not the one that ran")
            skin_control = None
            if "skin" in states and "flesh" in states:
                nodes = scene.skin_target_nodes
                # The frame loop moves the skin's target linearly over a frame: its velocity is the
                # frame's difference of the flesh surface (the first frame starts on the animation).
                P = states["flesh"].x[:, nodes]
                before = scene.flesh.control(0.0).x_anim[:, nodes] if k == 0 else surface.get(k - 1)
                V = (P - before) * scene.fps if before is not None else states["flesh"].v[:, nodes]
                surface = {k: P}
                skin_control = Control(t=t, x_anim=P, v_anim=V, target_points=P, target_velocities=V)
            frame = Frame(index=k, t=t, flesh=states.get("flesh"), skin=states.get("skin"),
                          flesh_control=flesh_control, skin_control=skin_control, stats={})
            if frame.skin is not None and binding is None:
                P0 = _skin_target(scene, frame)[0]
                binding = bind_global(frame.skin.x, P0, scene.skin.target_triangles)
            edited = _edit_frame(scene, frame, weights, binding, measure=False)
            if edited.skin is not None:
                binding = edited.skin.binding  # the next frame rebinds k-ring from here
            for layer in layers:
                point, cell = _fields(scene, edited, layer, source[layer], edited.stats["edit"][layer])
                writers[layer].write(k, t, getattr(edited, layer).x, point, cell)
        for writer in writers.values():
            writer.close()
        given = {"volume_weights": weights.volume, "slide_weights": weights.slide}
        np.savez(tmp / "edit_weights.npz", **{name: w for name, w in given.items() if w is not None})
        report = dict(report)
        report["outputs"] = {layer: f"{layer}.pvd" for layer in layers}
        report["checkpoint"] = None
        report["edit"] = {"source": os.fspath(run_dir.resolve()), "frames": len(indices),
                          "volume_weights": _summary(weights.volume),
                          "slide_weights": _summary(weights.slide),
                          "note": "frame statistics are the simulation's; positions and point fields "
                                  "are edited"}
        write_json(tmp / "report.json", report)
        if out_dir.exists():
            out_dir.rmdir()  # empty (checked above)
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir

