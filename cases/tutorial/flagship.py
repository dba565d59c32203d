"""Flagship: a round character's belly and arm crouch, jump, land hard and twist; flesh jiggles, skin slides.

What it shows
    The whole method on one procedural character part, with the exaggerated, fast motion it was made
    for (Kautzman, Chong, Coleman 2012). A torso (an egg-shaped body with a bulging belly, 0.8 m tall,
    0.3 m in radius) hangs on a spine of three bones, pelvis → belly → chest, skinned smoothly along
    the spine; an arm (a capsule 0.6 m long, a second, separate tet body in the same flesh model)
    hangs on a bone parented to the chest. The body core (an ellipsoid standing in for the spine,
    pelvis, rib cage and organs) and the arm bone are kinematic: they follow the animation exactly;
    the soft flesh around them (about 0.18 m thick at the belly) is simulated. The animation is an
    anticipation crouch, a jump, a **hard landing** (the fall stops from 2.2 m/s in 80 ms), a
    recovery, then a **fast twist** of the chest against the pelvis, then a hold. The belly and the
    arm keep moving after each sudden stop (follow-through, jiggle) and ring down during the hold;
    the biphasic stiff phase keeps them from over-stretching. The skin is its own, finer triangle mesh
    (each boundary triangle of the flesh split 1→4, or 1→16 at ``fine``; its vertices lie on the flesh
    surface): it tracks the flesh's *simulated* surface with a stiff normal binding and slides over it
    with a softer tangential one.

    Everything is built in memory: ``skinsim demo`` runs this case with its defaults, at the
    ``production`` resolution (48,830 active tets, 19,456 skin triangles). ``start_time`` runs a window
    of the motion (the tests simulate the landing only, at ``coarse``).

The maths
    Rig (linear-blend skinning): ``x_anim(t) = Σ_b w_b (A_b(t) X + c_b(t))``, with the torso's weights
    smoothstep blends across the two spine joints (:func:`~skinsim.animation.smooth_weights_along_axis`)
    and the arm weighted wholly to its bone. Flesh (docs/design.md 2.4): kinematic nodes ``x = x_anim``;
    every tet's rest retargeted toward the rotation-free animated shape, ``F_a = Ds(x_anim) Dm0⁻¹ =
    R_a S_a``, ``Dm ← Dm + α (S_a Dm0 − Dm)``, ``α = 1 − exp(−dt/τ)``; biphasic energy (docs/design.md 2.2)

        Ψ(σ) = μ Σ (σi − 1)² + λ/2 (J − 1)² + μb Σ h(|σi − 1| − εc) + κb h(|J − 1| − jc),

    ``μb = stiffening μ``, ``κb = stiffening λ``; damping ``α_d`` of the velocity relative to the
    animation. Skin (docs/design.md 2.5): per vertex a normal force ``−k_n m (n·(x − p)) n − c_n m (n·(v −
    v_p)) n`` toward its binding point ``p`` on the flesh surface and a tangential one ``−k_t m T (x −
    a) − c_t m T (v − v_a)`` toward its home point ``a``, each integrated by closed-form backward
    Euler; biphasic membrane; rest metrics relaxed toward the flesh surface's pattern with time
    constant ``skin_tau``. A membrane has no bending stiffness: compressed on the normal spring it
    wrinkles at the scale of its edge ``h`` once its stress per areal mass exceeds ``k_n h²``, i.e.
    for ``k_n < E_skin ε / (ρ h²)`` (≈ 1.4e6 1/s² at 20% strain on the ``fine`` skin, whose normal
    offsets grew to 30% of an edge at ``k_n`` = 1e6); hence the stiff default ``k_n`` = 1e7 (the
    normal pass is implicit, so it costs nothing) with ``c_n`` near critical. Time (docs/design.md 2.6):
    hybrid substeps, ``dt ≤ cfl · h / c`` with ``c = sqrt((λ_t + 2μ_t)/ρ)`` of each element's current
    phase (about 11 m/s in the soft phase at the defaults, so ~0.5 ms at rest with the default mesh;
    the stiff phase and the strain-rate limit take it down to ~0.1–0.2 ms after the landing); the
    skin's membrane at its own ``skin_cfl``. The step study (docs/benchmarks.md): the linearized
    update's own limit is at ``cfl`` ≈ 1.4 for the flesh and ≈ 1.07 for the skin with these ``h``;
    at 4× the flagship sits at its stretch bound, and the stability map's explicit cells keep both
    Courant numbers at 0.5.

    Motion (before ``speed``; C² quintic pieces, bone keys sampled at 120 Hz): pelvis height 0 →
    −0.12 m (crouch, 0.2–0.6 s) → 0 at take-off (0.75 s, 2.2 m/s up, the acceleration easing to −g) →
    the parabola ``v0 τ − g τ²/2`` (apex 0.25 m) → landing at 1.20 s at −2.2 m/s → squash to −0.12 m
    with zero velocity 80 ms later (peak deceleration ~6 g) → back to 0 by 1.75 s. Belly lean (about
    the belly joint): 0.25 rad forward in the crouch, −0.1 rad at take-off, 0.2 rad on landing. Arm
    swing (about the shoulder): down 0.35 rad in the crouch, up 0.35 rad after take-off, down again
    on landing, 0.5 rad at rest. Chest twist about the spine: −0.15 rad (anticipation, 1.75–1.95 s),
    then +0.6 rad at 2.25 s. Hold to the end (2.75 s at the default 66 frames).

Sizes
    ==========  =========================  ===========================
    resolution  flesh tets (active)        skin triangles (flesh surface)
    ==========  =========================  ===========================
    coarse      1056 (993)                 1280 (1→4 of 320)
    default     8064 (6715)                4864 (1→4 of 1216)
    fine        36736 (27526)              44032 (1→16 of 2752)
    production  64512 (48830)              19456 (1→4 of 4864)
    ==========  =========================  ===========================

    Tets wholly inside a bone core are inactive (they follow it at no cost). ``production`` is the
    default (``Params.resolution``).

Symbols
    ==========================  ================================================================  ======
    ``resolution``              coarse | default | fine | production (flesh, skin refinement)
    ``frames``, ``fps``         frames to simulate, frames per second                             1, 1/s
    ``start_time``              time of the (played) motion at the scene's t = 0                  s
    ``material``                biphasic | biphasic_snh | snh | corotated (flesh)
    ``youngs_modulus``          flesh soft-phase Young's modulus ``E``                            Pa
    ``poisson_ratio``           flesh soft-phase Poisson ratio ``ν``                              1
    ``density``                 flesh (and skin) density ``ρ``                                    kg/m³
    ``thresholds``              manual | auto: the flesh's four biphasic values below calibrated
                                from the character's own motion, per region (torso, arm)
    ``stiffening``              μb / μ and κb / λ of the stiff phase (or ``auto``)                1
    ``stretch_threshold``       ``εc``: principal strain where the stiff phase starts             1
    ``volume_threshold``        ``jc``: volume strain where it starts                             1
    ``transition_width``        ``w``: width of the phase transition                              1
    ``tau``                     flesh rest-retargeting time constant                              s
    ``damping``                 ``α_d``, damping of the flesh's motion relative to the animation  1/s
    ``skin_youngs_modulus``     skin sheet Young's modulus                                        Pa
    ``skin_poisson_ratio``      skin sheet Poisson ratio                                          1
    ``skin_thickness``          skin sheet thickness                                              m
    ``skin_thresholds``         manual | auto: the skin's threshold(s), width and stiffening
    ``skin_stiffening``         skin μb / μ (or ``auto``)                                         1
    ``skin_stretch_threshold``  skin εc (and its area-strain threshold)                           1
    ``k_n``, ``k_t``            normal / tangential tracking stiffness per unit mass              1/s²
    ``c_n``, ``c_t``            normal / tangential tracking damping per unit mass                1/s
    ``skin_tau``                skin rest-metric retargeting time constant                        s
    ``speed``                   time scaling of the motion (2 = twice as fast)                    1
    ``integrator``              hybrid | implicit | explicit
    ``calibration_quantile``    flesh: the quantile of the elements' peak target strain (0.5)     1
    ``calibration_margin``      flesh: added to it (0.02)                                         1
    ``calibration_step_fraction`` flesh: stiff-phase explicit step ≥ this × the soft one (0.15)  1
    ``skin_calibration_*``      the same for the skin (0.95, 0.05, 0.25)                          1
    ``cfl``                     the flesh's Courant number (0.5; benchmarks/substep_study.py)     1
    ``skin_cfl``                the skin membrane's Courant number (0.5)                          1
    ``max_strain_step``         the flesh: the largest strain increment per substep (0.02)        1
    ``skin_max_strain_step``    the skin's (0.05; docs/benchmarks.md "Re-run at stop 21")         1
    ``sleep``                   off | on: flesh regions still relative to the animation sleep
    ==========================  ================================================================  ======

    ``thresholds=auto`` (docs/art_direction.md §6, :mod:`skinsim.calibrate`): each tet's peak
    principal and volume strain of the animated target against the bind pose over the whole motion
    (``MOTION_FRAMES`` at ``MOTION_FPS``, at speed 1: the same rig at every ``speed`` and window),
    ``εc``/``jc`` at the region's quantile plus the margin, ``w = εc/3`` (of the smaller), the
    stiffening from the step fraction. The flesh's rest follows its animated shape at once (``tau``
    = 0), so its material never sees the motion's own strain, only the excursion beyond it: its
    quantile is the median (the excursion allowed before stiffening is a typical element's own
    deformation). The skin's rest lags the flesh surface (``skin_tau``), so it does see the motion's
    strain: its threshold sits above nearly all of it (95% + 0.05). A value given as a number with
    its layer's thresholds ``auto`` is an error (it would be ignored); ``stretch_threshold=auto``
    (any one value) calibrates that value alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from skinsim import materials as mat
from skinsim.animation import Animation, time_scaled
from skinsim.assembly import element_order
from skinsim.calibrate import (
    FLESH_SETTINGS,
    SKIN_SETTINGS,
    Calibration,
    CalibrationSettings,
    calibrate_layer,
    merge,
    shot_times,
    target_strains,
)
from skinsim.integrators import IntegratorName
from skinsim.mesh import Surface, ball_tets, boundary_surface, capsule_tets, edges
from skinsim.model import FleshModel, ModelError, SkinModel
from skinsim.params import check_speed
from skinsim.simulate import Scene
from skinsim.sleep import SleepSettings

from .flagship_motion import (  # noqa: F401  (re-exported: the motion is part of the case)
    KEY_RATE,
    LANDING_TIME,
    PELVIS_ORIGIN,
    SHOULDER,
    SPINE_BLEND,
    SPINE_JOINTS,
    SQUASH,
    STOP_TIME,
    TAKEOFF_SPEED,
    TAKEOFF_TIME,
    TWIST,
    TWIST_END,
    TWIST_START,
    G,
    _Shifted,
    motion_curves,
    rig,
)

MATERIALS = {
    "biphasic": mat.Biphasic,
    "biphasic_snh": mat.BiphasicStableNeoHookean,
    "snh": mat.StableNeoHookean,
    "corotated": mat.CorotatedLinear,
}

#: resolution → (torso ball refinement, arm capsule refinement, skin subdivisions of the flesh surface)
#: The arm is refined one level less than the torso so that both have about the same edge length
#: (the CFL step is set by the smallest element of either).
#: ``production`` (≈ 50k tets, ≈ 20k skin triangles) refines the arm once more than ``fine``: it sets the step.
#: It is the case's own resolution (``Params.resolution``): the finest, and what a newcomer's first
#: ``skinsim demo`` affords on 2 cores (the whole shot in about 1.5 min of simulation, issue 15);
#: ``default`` is the name of the 8k-tet size, which the tests' and studies' cells ask for by name.
RESOLUTION = {"coarse": (2, 1, 1), "default": (3, 2, 1), "fine": (4, 2, 2), "production": (4, 3, 1)}

# Geometry (m). z up, the character faces −y (the front view looks from −y).
TORSO_RADII = (0.30, 0.27, 0.40)  # semi-axes of the egg before the belly profile
TORSO_CENTER_Z = 0.40  # the torso stands on z = 0
BELLY_BULGE = 0.15  # relative widening of the lower belly
BELLY_FORWARD = 0.04  # forward (−y) push of the lower belly
#: The kinematic body core (spine, pelvis, rib cage and organs), an ellipsoid in the torso's unit-ball
#: coordinates (centre, semi-axes), set back from the belly: the soft flesh outside it is about 0.18 m
#: thick at the belly, 0.15 m at the sides, 0.12 m at the back.
BODY_CORE = ((0.0, 0.1, 0.0), (0.5, 0.45, 0.8))
ARM_RADIUS = 0.075
ARM_LENGTH = 0.45  # cylinder part; the arm is ARM_LENGTH + 2 ARM_RADIUS = 0.6 m long
ARM_BONE_RADIUS = 0.035
ARM_BONE_END = ARM_LENGTH / 2 + 0.6 * ARM_RADIUS  # the bone reaches into the hand's cap (from the centre)

MOTION_FRAMES, MOTION_FPS = 66, 24.0  # the whole motion at speed 1: what thresholds=auto calibrates on


@dataclass(frozen=True)
class Params:
    resolution: Literal["coarse", "default", "fine", "production"] = "production"
    frames: int = 66
    fps: float = 24.0
    start_time: float = 0.0
    material: Literal["biphasic", "biphasic_snh", "snh", "corotated"] = "biphasic"
    youngs_modulus: float = 6.0e4
    poisson_ratio: float = 0.4
    density: float = 1000.0
    thresholds: Literal["manual", "auto"] = "manual"
    stiffening: float | Literal["auto"] = 10.0
    stretch_threshold: float | Literal["auto"] = mat.STRETCH_THRESHOLD
    volume_threshold: float | Literal["auto"] = mat.VOLUME_THRESHOLD
    transition_width: float | Literal["auto"] = mat.TRANSITION_WIDTH
    tau: float = 0.0
    damping: float = 2.0
    skin_youngs_modulus: float = 4.0e4
    skin_poisson_ratio: float = 0.3
    skin_thickness: float = 2.0e-3
    skin_thresholds: Literal["manual", "auto"] = "manual"
    skin_stiffening: float | Literal["auto"] = 5.0
    skin_stretch_threshold: float | Literal["auto"] = mat.STRETCH_THRESHOLD
    k_n: float = 1.0e7
    k_t: float = 3000.0
    c_n: float = 6.0e3
    c_t: float = 100.0
    skin_tau: float = 0.3
    speed: float = 1.0
    integrator: IntegratorName = "hybrid"
    assembler: Literal["fused", "skfem"] = "fused"  # skfem: the forms in forms/ assembled by scikit-fem
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s²; the motion is tracked by retargeting
    preroll: bool = False  # settle the flesh under gravity before frame 0 (Scene.settle)
    calibration_quantile: float = FLESH_SETTINGS.quantile
    calibration_margin: float = FLESH_SETTINGS.margin
    calibration_step_fraction: float = FLESH_SETTINGS.step_fraction
    skin_calibration_quantile: float = SKIN_SETTINGS.quantile
    skin_calibration_margin: float = SKIN_SETTINGS.margin
    skin_calibration_step_fraction: float = SKIN_SETTINGS.step_fraction
    # the step study (docs/benchmarks.md "The step study", "The defaults"): the map's cells allow cfl 0.6
    # (the linear limits are 1.36-1.42 and 1.07-1.08), but at 4× it takes the case's own check past its
    # skin-offset bound (1.90 mm > 1.83) and flagship_auto to 1.999 against 2: 0.5 stays, a rig for every shot
    cfl: float = 0.5  # the flesh's adaptive step: Courant number (FleshModel.cfl)
    skin_cfl: float = 0.5  # the skin membrane's Courant number (SkinModel.cfl)
    max_strain_step: float = 0.02  # the flesh: the largest strain increment per substep (FleshModel)
    # the skin's (SkinModel.max_strain_step): 0.05, not the flesh's 0.02 — on the map every cell keeps or
    # improves its outcome, the speed study's skin error is unchanged (+0.1-0.2%), 7-9% fewer skin substeps
    skin_max_strain_step: float = 0.05
    sleep: Literal["off", "on"] = "off"  # on: flesh regions still relative to the animation sleep (skinsim.sleep)


# --------------------------------------------------------------------------------------------------
# geometry


def torso_mesh(refine: int):
    """The torso: a unit ball's tets mapped to an egg with a bulging, forward-pushed lower belly.

    Returns the points (3, N) m, the tets (4, E) and the points' unit-ball coordinates (3, N).

    The map ``(x, y, u) ↦ (a s(u) x, b s(u) y − f(u), z0 + c u)`` has a triangular Jacobian with
    determinant ``a b c s(u)² > 0``, so every tet stays positively oriented.
    """
    ball = ball_tets(radius=1.0, refine=refine)
    x, y, u = ball.p
    a, b, c = TORSO_RADII
    bump = np.exp(-(((u + 0.25) / 0.45) ** 2))
    s = 1.0 + BELLY_BULGE * bump
    points = np.vstack([a * s * x, b * s * y - BELLY_FORWARD * bump, TORSO_CENTER_Z + c * u])
    return points, ball.t, ball.p


def arm_mesh(refine: int):
    """The arm: a capsule along +x whose inner cap is buried in the torso's shoulder."""
    center = (SHOULDER[0] - 0.05 + ARM_RADIUS + ARM_LENGTH / 2, SHOULDER[1], SHOULDER[2])
    arm = capsule_tets(radius=ARM_RADIUS, length=ARM_LENGTH, axis="x", refine=refine, center=center)
    return arm.p, arm.t, center


def subdivide(surface: Surface, levels: int) -> Surface:
    """Split every triangle 1→4 at its edge midpoints, ``levels`` times (the midpoints stay flat,
    so every skin vertex lies on the flesh surface it was made from)."""
    points, triangles = surface.points, surface.triangles
    for _ in range(int(levels)):
        edge_list, t2e = edges(triangles)
        mid = 0.5 * (points[:, edge_list[0]] + points[:, edge_list[1]])
        m = points.shape[1] + t2e  # midpoint id of edge k (opposite vertex k)
        a, b, c = triangles
        triangles = np.hstack(
            [
                np.vstack([a, m[2], m[1]]),
                np.vstack([b, m[0], m[2]]),
                np.vstack([c, m[1], m[0]]),
                np.vstack([m[0], m[1], m[2]]),
            ]
        )
        points = np.hstack([points, mid])
    return Surface(points, triangles)


def _in_ellipsoid(X, center, radii):
    d = (X - np.asarray(center)[:, None]) / np.asarray(radii)[:, None]
    return np.einsum("in,in->n", d, d) <= 1.0


# --------------------------------------------------------------------------------------------------
# the scene


#: The biphasic values a layer's ``thresholds="auto"`` calibrates: Params field → material keyword.
FLESH_VALUES = {
    "stretch_threshold": "stretch_threshold",
    "volume_threshold": "volume_threshold",
    "transition_width": "transition_width",
    "stiffening": "stiffening",
}
SKIN_VALUES = {
    "skin_stretch_threshold": "stretch_threshold",
    "transition_width": "transition_width",
    "skin_stiffening": "stiffening",
}


def _auto_values(p: Params, layer_auto: bool, fields: dict) -> set:
    """The Params fields of ``fields`` to calibrate: every one when the layer's thresholds are
    ``auto`` (a field then set to a number other than its default is an error: it would be
    ignored), else those set to ``"auto"`` one by one."""
    values = {name: getattr(p, name) for name in fields}
    if not layer_auto:
        return {name for name, v in values.items() if v == "auto"}
    defaults = Params()
    pinned = [n for n, v in values.items() if v != "auto" and v != getattr(defaults, n)]
    if pinned:
        raise ValueError(
            f"thresholds=auto calibrates {', '.join(fields)}, so {', '.join(f'{n}={values[n]}' for n in pinned)} "
            f"would be ignored: to keep a value, set the others to auto one by one instead "
            f"(docs/art_direction.md §6)"
        )
    return set(fields)


def _flesh(p: Params, **values):
    kw = dict(youngs_modulus=p.youngs_modulus, poisson_ratio=p.poisson_ratio, density=p.density)
    if p.material in ("biphasic", "biphasic_snh"):
        kw.update(values)
    return MATERIALS[p.material](**kw)


def _skin(p: Params, **values):
    return mat.MembraneBiphasic(
        youngs_modulus=p.skin_youngs_modulus,
        poisson_ratio=p.skin_poisson_ratio,
        thickness=p.skin_thickness,
        density=p.density,
        **values,
    )


def flesh_material(p: Params, calibrated: dict | None = None):
    """The flesh material; ``calibrated``: the values of its region (:mod:`skinsim.calibrate`) for
    the fields that are ``auto``."""
    if p.material not in MATERIALS:
        raise ValueError(f"material: expected one of {sorted(MATERIALS)}, got {p.material!r}")
    values = {key: getattr(p, name) for name, key in FLESH_VALUES.items()}
    values.update({key: v for key, v in (calibrated or {}).items() if key in values})
    return _flesh(p, **values)


def skin_material(p: Params, calibrated: dict | None = None):
    """The skin's membrane; manual: one threshold for the principal and the area strain."""
    values = {
        "stiffening": p.skin_stiffening,
        "stretch_threshold": p.skin_stretch_threshold,
        "volume_threshold": p.skin_stretch_threshold,
        "transition_width": p.transition_width,
    }
    values.update(calibrated or {})
    return _skin(p, **values)


def _calibrated(region, auto: set, fields: dict) -> dict:
    """The material keywords of the ``auto`` fields, from a region's calibration."""
    values = region.values()
    out = {fields[name]: values[fields[name]] for name in auto}
    if fields is SKIN_VALUES and "skin_stretch_threshold" in auto:
        out["volume_threshold"] = values["volume_threshold"]  # the area strain's own threshold
    return out


def calibration(p: Params, X, tets, regions: dict, motion: Animation, boundary) -> Calibration:
    """Calibrate the flesh (per region) and the skin from the character's own motion: ``motion``,
    the rig at its own pace (speed 1, from t = 0), sampled over the whole motion (``MOTION_FRAMES``
    at ``MOTION_FPS``, 2 samples a frame) whatever the shot's ``speed``, ``start_time`` and
    ``frames``: the rig calibrated once, then run unchanged on every shot. The flesh's animated
    target is measured against the bind pose ``X``, the skin's (the flesh surface) against the
    rig's pose at t = 0."""
    settings = CalibrationSettings(
        quantile=p.calibration_quantile, margin=p.calibration_margin, step_fraction=p.calibration_step_fraction
    )
    skin_settings = CalibrationSettings(
        quantile=p.skin_calibration_quantile,
        margin=p.skin_calibration_margin,
        step_fraction=p.skin_calibration_step_fraction,
    )
    times = shot_times(MOTION_FRAMES, MOTION_FPS, settings.samples_per_frame)
    frames = [motion.positions(t) for t in times]
    flesh_stretch, flesh_volume = target_strains(X, tets, frames)

    def flesh_make(eps, jc, w, s):
        return _flesh(p, stretch_threshold=eps, volume_threshold=jc, transition_width=w, stiffening=s)

    def skin_make(eps, jc, w, s):
        return _skin(p, stretch_threshold=eps, volume_threshold=jc, transition_width=w, stiffening=s)

    pose = frames[0][:, boundary.node_map]
    skin_stretch, skin_volume = target_strains(pose, boundary.triangles, (x[:, boundary.node_map] for x in frames))
    flesh = calibrate_layer("flesh", flesh_stretch, flesh_volume, flesh_make, regions, settings)
    skin = calibrate_layer("skin", skin_stretch, skin_volume, skin_make, None, skin_settings)
    return merge([flesh, skin], times)


def _in_assembler_order(surface: Surface) -> Surface:
    """The skin with its triangles in the fused assembler's own order (a Z-order curve of their
    centroids, :func:`skinsim.assembly.element_order`) and its vertices numbered in the order those
    triangles first use them. The assembler's permutation is then the identity (the per-triangle
    arrays a substep hands it, the rest and its retargeting, map in without a gather), and a chunk
    of triangles reads and sums into nearby vertices (its gathers stay in cache). The flesh's tets
    are ordered so in :func:`build`; its nodes keep the mesh's numbering (renumbered so, the flesh's
    passes ran no faster: docs/benchmarks.md, "Where production stands (stop 23)")."""
    triangles = surface.triangles[:, element_order(surface.points, surface.triangles)]
    uses = triangles.T.ravel()
    _, first = np.unique(uses, return_index=True)
    vertices = uses[np.sort(first)]  # new vertex k is old vertex vertices[k]
    vertices = np.concatenate([vertices, np.setdiff1d(np.arange(surface.n_points), vertices)])
    new = np.empty_like(vertices)
    new[vertices] = np.arange(vertices.size)
    return Surface(surface.points[:, vertices], new[triangles])


def build(params: Params = Params()) -> Scene:
    p = params
    if p.resolution not in RESOLUTION:
        raise ValueError(f"resolution: expected one of {sorted(RESOLUTION)}, got {p.resolution!r}")
    check_speed(p.speed)
    if not (p.start_time >= 0 and math.isfinite(p.start_time)):
        raise ValueError(f"start_time: must be finite and >= 0 (s), got {p.start_time}")
    if p.sleep not in ("off", "on"):
        raise ValueError(f"sleep: expected 'off' or 'on', got {p.sleep!r}")
    if int(p.frames) < 1:
        raise ValueError(f"frames: must be >= 1, got {p.frames}")
    torso_refine, arm_refine, skin_levels = RESOLUTION[p.resolution]

    # Flesh: two disconnected tet bodies in one model (the arm's node ids follow the torso's).
    torso_points, torso_tets, torso_unit = torso_mesh(torso_refine)
    arm_points, arm_tets, arm_center = arm_mesh(arm_refine)
    n_torso = torso_points.shape[1]
    X = np.hstack([torso_points, arm_points])
    tets = np.hstack([torso_tets, arm_tets + n_torso])
    in_torso = np.arange(tets.shape[1]) < torso_tets.shape[1]

    # Kinematic: the torso's body core and the arm bone.
    torso = np.arange(X.shape[1]) < n_torso
    kinematic = np.zeros(X.shape[1], bool)
    kinematic[:n_torso] = _in_ellipsoid(torso_unit, *BODY_CORE)
    arm_bone = (np.hypot(X[1] - arm_center[1], X[2] - arm_center[2]) <= ARM_BONE_RADIUS + 1e-9) & (
        np.abs(X[0] - arm_center[0]) <= ARM_BONE_END + 1e-9
    )
    kinematic |= ~torso & arm_bone

    duration = p.speed * (p.start_time + p.frames / p.fps)  # rig time at the last frame
    animation = rig(X, n_torso, duration)
    if p.speed != 1.0:
        animation = time_scaled(animation, p.speed)
    if p.start_time > 0:
        animation = _Shifted(animation, p.start_time)
    # Tets wholly inside a bone core only follow it: inactive, they cost nothing (nor limit the step).
    active = ~kinematic[tets].all(axis=0)
    # The active tets in the fused assembler's own order (a Z-order curve of their centroids), the
    # inactive ones after them: the assembler's permutation is then the identity, so the per-tet
    # arrays a substep hands it (the rest, its retargeting) map in without a gather, and they stream.
    on = np.flatnonzero(active)
    order = np.concatenate([on[element_order(X, tets[:, on])], np.flatnonzero(~active)])
    tets, in_torso, active = tets[:, order], in_torso[order], active[order]
    from skfem import MeshTet1

    mesh = MeshTet1(np.ascontiguousarray(X), np.ascontiguousarray(tets), sort_t=False, validate=False)
    # The skin is bound (and at rest) in the pose the run starts in, on the flesh's boundary surface.
    boundary = boundary_surface(mesh)
    pose = animation.positions(0.0)[:, boundary.node_map]

    flesh_auto = _auto_values(p, p.thresholds == "auto", FLESH_VALUES)
    skin_auto = _auto_values(p, p.skin_thresholds == "auto", SKIN_VALUES)
    element_material, calibrated, skin_values = None, None, None
    if not (flesh_auto or skin_auto):
        flesh_materials = flesh_material(p)
    else:
        if p.material not in ("biphasic", "biphasic_snh"):
            raise ValueError(f"thresholds=auto: the material must be biphasic or biphasic_snh, got {p.material!r}")
        regions = {"torso": active & in_torso, "arm": active & ~in_torso}
        calibrated = calibration(p, X, tets, regions, rig(X, n_torso, MOTION_FRAMES / MOTION_FPS), boundary)
        flesh_materials = [
            flesh_material(p, _calibrated(calibrated.region("flesh", name), flesh_auto, FLESH_VALUES))
            for name in regions
        ]
        element_material = np.where(in_torso, 0, 1)
        skin_values = _calibrated(calibrated.region("skin"), skin_auto, SKIN_VALUES)
    flesh = FleshModel(
        points=X,
        tets=tets,
        materials=flesh_materials,
        element_material=element_material,
        animation=animation,
        kinematic=kinematic,
        tau=p.tau,
        damping_alpha=p.damping,
        active=active,
        assembly=p.assembler,
        cfl=p.cfl,
        max_strain_step=p.max_strain_step,
    )

    # Skin: the flesh's boundary surface, subdivided.
    target = Surface(pose, boundary.triangles)
    skin_mesh = _in_assembler_order(subdivide(target, skin_levels))
    try:
        skin = SkinModel(
            points=skin_mesh.points,
            triangles=skin_mesh.triangles,
            materials=skin_material(p, skin_values),
            target_triangles=boundary.triangles,
            target_rest=pose,
            normal_stiffness=p.k_n,
            tangential_stiffness=p.k_t,
            normal_damping=p.c_n,
            tangential_damping=p.c_t,
            tau=p.skin_tau,
            assembly=p.assembler,
            cfl=p.skin_cfl,
            max_strain_step=p.skin_max_strain_step,
        )
    except ModelError as err:  # its settings are the case's skin_* parameters: say which layer
        raise ModelError(f"skin: {err} (the case's skin_* parameter)") from None
    edge_list, _ = edges(skin_mesh.triangles)
    skin_edge = float(
        np.median(np.linalg.norm(skin_mesh.points[:, edge_list[0]] - skin_mesh.points[:, edge_list[1]], axis=0))
    )
    belly = torso & ~kinematic & (X[1] < -0.1) & (X[2] > 0.2) & (X[2] < 0.5)
    meta = {
        "view": "front",
        "zoom": 0.9,
        "skin_edge": skin_edge,
        "belly_nodes": np.flatnonzero(belly),
        "landing_time": (LANDING_TIME / p.speed) - p.start_time,
        "stop_time": ((LANDING_TIME + STOP_TIME) / p.speed) - p.start_time,
    }
    if calibrated is not None:
        meta["calibration"] = calibrated
    return Scene(
        name="flagship",
        fps=p.fps,
        frames=int(p.frames),
        flesh=flesh,
        skin=skin,
        skin_target_nodes=boundary.node_map,
        integrator=p.integrator,
        gravity=p.gravity,
        preroll=p.preroll,
        sleep=SleepSettings() if p.sleep == "on" else None,
        params=p,
        meta=meta,
    )


def check(scene: Scene, frames) -> dict:
    """Physical invariants of a run (raises ``AssertionError``):

    - no NaN in flesh or skin, no inverted tet (``min J > 0``), no skin triangle flipped;
    - bounded stretch: the flesh's principal stretches about its rest below 2, the skin's below its
      stiff band plus 0.3 (``1 + εc + w + 0.3``);
    - the skin on the flesh: normal offset at most 5% of the skin's median edge;
    - if the frames reach past the landing's stop: visible secondary motion after it, the belly more
      than 1 cm off the animation at some frame and the ballistic energy (kinetic energy relative to
      the animation plus elastic energy about the rest) above 1% of the animation's largest kinetic
      energy.

    ``frames`` are the run's frames in order (a frame rebuilt without its states is checked on its
    statistics only).
    """
    flesh_stats = [f.stats["flesh"] for f in frames]
    skin_stats = [f.stats["skin"] for f in frames]
    assert not any(s["nan"] for s in flesh_stats), "NaN in the flesh"
    assert not any(s["nan"] for s in skin_stats), "NaN in the skin"
    min_J = min(s["min_J"] for s in flesh_stats)
    assert min_J > 0, f"a flesh tet inverted (min J = {min_J:.3g})"
    flipped = max(s["inverted_elements"] for s in skin_stats)
    assert flipped == 0, f"{flipped} skin triangles flipped against the flesh surface"
    stretch = max(s["max_stretch"] for s in flesh_stats)
    stretch_limit = 2.0
    assert stretch < stretch_limit, f"flesh max stretch {stretch:.3f} >= {stretch_limit}"
    skin_stretch = max(s["max_stretch"] for s in skin_stats)
    skin_material = scene.skin.materials[0]
    skin_limit = 1.0 + skin_material.stretch_threshold + skin_material.transition_width + 0.3
    assert skin_stretch < skin_limit, f"skin max stretch {skin_stretch:.3f} >= {skin_limit:.3f}"
    edge = scene.meta["skin_edge"]
    offset = max(s["normal_offset_max"] for s in skin_stats)
    assert offset <= 0.05 * edge, f"skin off the flesh surface by {offset:.3g} m (> 5% of the skin edge {edge:.3g} m)"

    out = {
        "min_J": min_J,
        "max_stretch": stretch,
        "skin_max_stretch": skin_stretch,
        "normal_offset_max": offset,
        "normal_offset_relative": offset / edge,
        "sliding_max": max(s["sliding_max"] for s in skin_stats),
        "flesh_substeps": sum(s["substeps"] for s in flesh_stats),
        "skin_substeps": sum(s["substeps"] for s in skin_stats),
    }
    after = [i for i, f in enumerate(frames) if f.t > scene.meta["stop_time"]]
    if after:  # the window includes the landing: secondary motion must show
        belly = scene.meta["belly_nodes"]
        deviation = 0.0
        for f in (frames[i] for i in after):
            if f.flesh is None:
                continue
            x_anim = f.flesh_control.x_anim if f.flesh_control is not None else scene.flesh.animation.positions(f.t)
            d = np.linalg.norm(f.flesh.x[:, belly] - x_anim[:, belly], axis=0)
            deviation = max(deviation, float(d.max(initial=0.0)))
        anim_ke = max(scene.flesh.kinetic_energy(scene.flesh.animation.velocities(f.t)) for f in frames)
        ballistic = max(flesh_stats[i]["ballistic_energy"] for i in after)
        out.update(
            belly_deviation_after_landing=deviation,
            ballistic_energy_after_landing=ballistic,
            animation_kinetic_energy_max=anim_ke,
        )
        assert deviation > 1e-2, (
            f"the belly follows the animation within {deviation * 1e3:.2f} mm after "
            f"the landing: no visible secondary motion"
        )
        assert ballistic > 1e-2 * anim_ke, (
            f"ballistic energy after the landing {ballistic:.3g} J <= 1% of the animation's largest "
            f"kinetic energy {anim_ke:.3g} J"
        )
    return out
