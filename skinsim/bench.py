"""Benchmarks: speed vs accuracy and the stability map, run through :mod:`skinsim.sweep`.

``skinsim bench [--quick]`` (and ``benchmarks/speed_accuracy.py``, ``benchmarks/stability.py``)
run two studies as sweeps of cases, so the same tables and charts can be made on a cluster:

**Speed vs accuracy** (:func:`speed_accuracy`). Per case, over integrator (hybrid, implicit,
explicit), substep cap ``dt_max``, mesh resolution and material: wall time of the frame loop
against the error of what a user sees, relative to a known answer:

- ``position_rms_mm`` / ``position_max_mm``: skin vertices (flesh-only scenes: the flesh's boundary
  nodes) against the reference, RMS and max over vertices and frames, mm;
- ``offset_mm``: skin: the largest normal tracking offset ``|n·(x − p)|``; flesh: the largest
  follow-through ``|x − x_anim|`` of a boundary node (mm), beside the reference's;
- ``ballistic_retained``: flesh: ballistic energy (kinetic energy relative to the animation plus
  elastic energy about the current rest) at the last frame over the reference's.

The known answers: two cases with a closed form (:class:`PluckedLimb`, :class:`SlidingPlane`:
the exact solution of the semi-discrete equations), and for the tutorial scenes a reference run
(the case's ``reference`` entry in the study: the hybrid at a fraction of its own stable step,
see docs/benchmarks.md for why not the finest implicit run, which is kept as a row of the table).
The chart is log–log, time against RMS position error, one line per method; the table
(``speed_accuracy.json``, ``speed_accuracy.md``) adds the speed-up of the hybrid over the implicit
integrator at equal error (interpolated along the implicit line, or a bound when the hybrid is more
accurate than every implicit run).

**Stability** (:func:`stability`). Exaggerated motion (the cases' ``speed``) × material × integrator
× step cap; every cell classified from its run's report (:func:`outcome`) as

- ``diverged``: a NaN was recorded, or the run stopped with a ``SimulationError`` (NaN, unbounded
  energy, or the adaptive step collapsed past the study's substep budget) before inverting;
- ``inverted``: ``min_J <= 0`` or inverted elements (a run that inverted, then stopped, is here);
- ``over-stretched``: the largest principal stretch above the study's bound;
- ``off target`` (skin): the normal offset above the study's bound (the case's own tolerance);
- ``stable`` otherwise,

drawn as a grid coloured by outcome (``stability.png``) with the table (``stability.json``,
``stability.md``: per cell max stretch, min J, NaN, wall time, substeps).

This module touches only the output directory it is given (and a ``docs`` directory for the
charts when asked).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import shutil
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Mapping, Optional, Sequence, Union

import numpy as np

from .materials import STRETCH_THRESHOLD
from .model import FleshModel

PathLike = Union[str, os.PathLike]

__all__ = ["PluckedLimb", "SlidingPlane", "speed_accuracy", "stability", "run_bench", "outcome",
           "summary_lines",
           "explicit_tracking_limit", "run_errors", "machine", "QUICK", "FULL"]


# ============================================================================================
# known answers


@dataclass(frozen=True)
class PluckedLimbParams:
    frames: int = 12
    fps: float = 24.0
    resolution: Literal["coarse", "default", "fine"] = "coarse"
    radius: float = 0.06
    length: float = 0.5
    bone_radius: float = 0.02
    material: Literal["biphasic", "corotated", "snh", "biphasic_snh"] = "biphasic"
    youngs_modulus: float = 3.0e4
    poisson_ratio: float = 0.4
    density: float = 1000.0
    stiffening: float = 10.0
    stretch_threshold: float = STRETCH_THRESHOLD
    amplitude: float = 1.0e-4
    mode: int = 0
    integrator: Literal["hybrid", "implicit", "explicit"] = "hybrid"


class PluckedLimb:
    """Plucked limb: the jiggling limb's flesh released from its lowest vibration mode (known answer).

    The maths
        The limb of ``jiggle_limb`` with its bones held still (static animation, no retargeting:
        ``tau = inf``) starts displaced by ``a φ`` and at rest, ``φ`` the mode ``mode`` of the
        generalized eigenproblem ``K φ = ω² M φ`` on the free nodes (``K`` the tangent stiffness at
        rest, ``M`` the lumped mass: the model's own; zero-frequency modes, such as the spin of the
        flesh about a bone core whose nodes lie on a line, are skipped). In the soft phase at small amplitude the
        semi-discrete equations ``M ẍ + f(x) = 0`` are linear to ``O(a / h)``, so the exact answer is
        ``x(t) = X + a φ cos(ω t)``, and the ballistic (here: total) energy is conserved,
        ``E = ½ a² ω² φᵀ M φ``. ``amplitude`` is the largest nodal displacement ``a max|φ|`` (m).
        What it measures: the time integration alone (phase and amplitude errors of each
        integrator's step), against the right answer for this mesh.
    """

    Params = PluckedLimbParams

    @staticmethod
    def build(params: PluckedLimbParams = PluckedLimbParams()):
        from skinsim.animation import Static
        from skinsim.cases.tutorial.jiggle_limb import MATERIALS, REFINE
        from skinsim.mesh import capsule_tets
        from skinsim.simulate import Scene

        p = params
        if p.amplitude <= 0:
            raise ValueError(f"amplitude: must be > 0 (m), got {p.amplitude}")
        mesh = capsule_tets(radius=p.radius, length=p.length, axis="x", refine=REFINE[p.resolution])
        X = mesh.p
        kw = dict(youngs_modulus=p.youngs_modulus, poisson_ratio=p.poisson_ratio, density=p.density)
        if p.material in ("biphasic", "biphasic_snh"):
            kw.update(stiffening=p.stiffening, stretch_threshold=p.stretch_threshold)
        material = MATERIALS[p.material](**kw)
        r = np.hypot(X[1], X[2])
        kinematic = (r <= p.bone_radius + 1e-9) & (np.abs(X[0]) <= p.length / 2)
        flesh = _PluckedFlesh(points=X, tets=mesh.t, materials=material, animation=Static(X),
                              kinematic=kinematic, tau=math.inf)
        omega, shape = _lowest_mode(flesh, p.mode)
        shape = shape * (p.amplitude / np.abs(shape).max())
        flesh.offset = shape
        energy = 0.5 * omega ** 2 * float(np.sum(flesh.mass * np.einsum("in,in->n", shape, shape)))
        return Scene(name="plucked_limb", fps=p.fps, frames=p.frames, flesh=flesh,
                     integrator=p.integrator, params=p,
                     meta={"view": "top", "omega": omega, "shape": shape, "energy": energy})

    @staticmethod
    def exact(scene, t: float) -> np.ndarray:
        """Node positions (3, N) at ``t``, m."""
        return scene.flesh.points + scene.meta["shape"] * math.cos(scene.meta["omega"] * t)

    @staticmethod
    def check(scene, frames) -> dict:
        """No NaN; the frames close to the exact answer (max error below the amplitude)."""
        stats = [f.stats["flesh"] for f in frames]
        assert not any(s["nan"] for s in stats), "NaN in the flesh"
        error = max(float(np.abs(f.flesh.x - PluckedLimb.exact(scene, f.t)).max())
                    for f in frames if f.flesh is not None)
        a = scene.params.amplitude
        assert error < 2 * a, f"max error {error:.3g} m above twice the amplitude {a:.3g} m"
        return {"max_error": error, "omega": scene.meta["omega"],
                "energy_exact": scene.meta["energy"],
                "energy_last": stats[-1]["ballistic_energy"]}


def _lowest_mode(flesh, mode: int) -> tuple[float, np.ndarray]:
    """``(ω, φ (3, N))``: vibration mode ``mode`` (0 the lowest) of the free nodes about the rest."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import eigsh

    asm = flesh.assembler
    K = flesh.tangent(flesh.points, flesh.rest0[:, :, flesh.active], project=False).tocsr()
    m = asm.to_dofs(np.broadcast_to(flesh.mass, (3, flesh.n_points)))
    free = asm.to_dofs(np.broadcast_to(flesh.free, (3, flesh.n_points)).astype(float)) > 0.5
    Kf = K[free][:, free]
    Mf = sp.diags(m[free])
    # a few more than asked: a bone core of nodes on a line leaves the spin about it free
    # a fixed start vector and a fixed sign: every process builds the same mode (ARPACK starts
    # from a random vector, and -φ is as good an eigenvector as φ)
    values, vectors = eigsh(Kf.tocsc(), k=mode + 4, M=Mf.tocsc(), sigma=-1.0, which="LM",
                            v0=np.linspace(1.0, 2.0, Kf.shape[0]))
    scale = float(np.max(Kf.diagonal() / m[free]))
    order = [i for i in np.argsort(values) if values[i] > 1e-9 * scale]
    u = np.zeros(free.size)
    phi = vectors[:, order[mode]]
    u[free] = phi * np.sign(phi[np.argmax(np.abs(phi))])
    return float(math.sqrt(values[order[mode]])), asm.from_dofs(u)


class _PluckedFlesh(FleshModel):
    """A flesh whose initial state is displaced by ``offset`` (3, N) m, at rest."""

    offset = None

    def initial_state(self, t0: float = 0.0):
        state = super().initial_state(t0)
        if self.offset is not None:
            state.x = state.x + self.offset
        return state


@dataclass(frozen=True)
class SlidingPlaneParams:
    frames: int = 24
    fps: float = 24.0
    resolution: Literal["coarse", "default", "fine"] = "coarse"
    size: float = 0.1
    youngs_modulus: float = 2.0e4
    poisson_ratio: float = 0.3
    thickness: float = 1.0e-3
    density: float = 1000.0
    k_n: float = 1.0e6
    k_t: float = 30.0
    c_n: float = 2.0e3
    c_t: float = 5.0
    tau: float = 0.3
    slide: float = 0.02
    lift: float = 0.005
    frequency: float = 1.0
    integrator: Literal["hybrid", "implicit", "explicit"] = "hybrid"


#: skin quads per side (the target: a plane three times as wide, 6 quads per side)
_PLANE_RESOLUTION = {"coarse": 12, "default": 24, "fine": 48}


class SlidingPlane:
    """Sliding plane: a flat skin over a flat target that slides and lifts under it (known answer).

    The maths
        The target plane (z = 0, wider than the skin) moves rigidly, ``d(t) = (slide, 0, lift)
        sin(Ω t)``, ``Ω = 2π frequency``; the skin starts at rest on it. Every skin vertex then
        moves the same way, so the membrane is never strained and each vertex's offset from its
        target point ``e = x − X − d`` obeys, per component, the tracking force's own equation (per
        unit mass; normal: ``k_n``, ``c_n``, along z; tangential: ``k_t``, ``c_t``, along x)::

            ë + c ė + k e = −d̈ = A Ω² sin Ω t,    e(0) = 0,  ė(0) = −A Ω

        whose solution is closed form: the particular part ``A Ω² (B sin Ω t + C cos Ω t)``, ``B =
        (k − Ω²)/D``, ``C = −c Ω/D``, ``D = (k − Ω²)² + (c Ω)²``, plus the homogeneous part from
        ``exp(t [[0, 1], [−k, −c]])``. What it measures: how each integrator's step treats the stiff
        normal binding and the soft, lagging slide.
    """

    Params = SlidingPlaneParams

    @staticmethod
    def build(params: SlidingPlaneParams = SlidingPlaneParams()):
        from skinsim.animation import Procedural
        from skinsim.materials import MembraneBiphasic
        from skinsim.mesh import triangle_strip
        from skinsim.model import SkinModel
        from skinsim.simulate import Scene

        p = params
        n = _PLANE_RESOLUTION[p.resolution]
        L = p.size
        skin = triangle_strip(L, L, n, n, origin=(-L / 2, -L / 2, 0.0))
        target = triangle_strip(3 * L, 3 * L, 6, 6, origin=(-1.5 * L, -1.5 * L, 0.0))
        model = SkinModel(points=skin.points, triangles=skin.triangles,
                          materials=MembraneBiphasic(youngs_modulus=p.youngs_modulus,
                                                     poisson_ratio=p.poisson_ratio,
                                                     thickness=p.thickness, density=p.density),
                          target_triangles=target.triangles, target_rest=target.points,
                          normal_stiffness=p.k_n, tangential_stiffness=p.k_t,
                          normal_damping=p.c_n, tangential_damping=p.c_t, tau=p.tau,
                          max_binding_distance=math.inf)
        P0 = target.points
        amplitude = np.array([[p.slide], [0.0], [p.lift]])
        omega = 2 * math.pi * p.frequency
        motion = Procedural(lambda t: P0 + amplitude * math.sin(omega * t), rest_positions=P0,
                            velocity=lambda t: np.broadcast_to(amplitude * omega * math.cos(omega * t),
                                                               P0.shape).copy())
        return Scene(name="sliding_plane", fps=p.fps, frames=p.frames, skin=model,
                     skin_target=motion, integrator=p.integrator, params=p, meta={"view": "iso"})

    @staticmethod
    def exact(scene, t: float) -> np.ndarray:
        """Skin vertex positions (3, N) at ``t``, m."""
        p = scene.params
        omega = 2 * math.pi * p.frequency
        shift = np.zeros(3)
        for axis, A, k, c in ((0, p.slide, p.k_t, p.c_t), (2, p.lift, p.k_n, p.c_n)):
            shift[axis] = A * math.sin(omega * t) + _forced_offset(A, omega, k, c, t)
        return scene.skin.points + shift[:, None]

    @staticmethod
    def check(scene, frames) -> dict:
        """No NaN; the frames close to the exact answer (max error below the slide amplitude)."""
        stats = [f.stats["skin"] for f in frames]
        assert not any(s["nan"] for s in stats), "NaN in the skin"
        error = max(float(np.abs(f.skin.x - SlidingPlane.exact(scene, f.t)).max())
                    for f in frames if f.skin is not None)
        assert error < scene.params.slide, f"max error {error:.3g} m above the slide"
        return {"max_error": error}


def _forced_offset(A: float, omega: float, k: float, c: float, t: float) -> float:
    """``e(t)`` of ``ë + c ė + k e = A Ω² sin Ω t``, ``e(0) = 0``, ``ė(0) = −A Ω`` (closed form)."""
    from scipy.linalg import expm

    D = (k - omega ** 2) ** 2 + (c * omega) ** 2
    B, C = (k - omega ** 2) / D, -c * omega / D
    scale = A * omega ** 2
    particular = scale * (B * math.sin(omega * t) + C * math.cos(omega * t))
    y0 = np.array([-scale * C, -A * omega - scale * B * omega])
    homogeneous = expm(np.array([[0.0, 1.0], [-k, -c]]) * t) @ y0
    return particular + float(homogeneous[0])


def _plucked_offset(scene, times) -> float:
    return float(np.abs(scene.meta["shape"]).max() * max(abs(math.cos(scene.meta["omega"] * t))
                                                         for t in times))


def _plane_offset(scene, times) -> float:
    p = scene.params
    omega = 2 * math.pi * p.frequency
    return max(abs(_forced_offset(p.lift, omega, p.k_n, p.c_n, t)) for t in times)


PluckedLimb.exact_offset = staticmethod(_plucked_offset)
SlidingPlane.exact_offset = staticmethod(_plane_offset)


def explicit_tracking_limit(k: float, c: float = 0.0) -> float:
    """The largest stable step (s) of explicit (symplectic Euler) tracking ``ẍ = −k x − c ẋ``
    (per unit mass): ``(sqrt(c² + 4k) − c) / k`` (``2 / sqrt(k)`` undamped), and ``dt < 2 / c``.

    From the amplification matrix of ``v⁺ = (1 − dt c) v − dt k x``, ``x⁺ = x + dt v⁺``: trace
    ``2 − dt² k − dt c``, determinant ``1 − dt c``; both eigenvalues inside the unit circle iff
    ``0 < dt c < 2`` and ``dt² k + 2 dt c < 4``.
    """
    limit = (math.sqrt(c * c + 4.0 * k) - c) / k
    return min(limit, 2.0 / c) if c > 0 else limit


# ============================================================================================
# the studies' configuration

FRAME = 1.0 / 24.0


@dataclass(frozen=True)
class SpeedStudy:
    """One case of the speed-vs-accuracy study.

    ``variants``: Params overrides per mesh resolution / material (each its own reference);
    ``methods``: ``(integrator, dt_max)`` pairs (dt_max s, None = one frame); ``reference``:
    ``'exact'`` (the case's closed form) or an ``(integrator, dt_max)`` run per variant.
    """

    name: str
    case: str
    layer: str
    frames: int
    variants: tuple
    methods: tuple
    reference: Any = "exact"
    fixed: Mapping = field(default_factory=dict)
    repeats: int = 1
    note: str = ""


@dataclass(frozen=True)
class StabilityStudy:
    """One case of the stability study: the cells are speeds × materials × methods.

    ``speeds``: ``(speed, frames)`` pairs (the frames cover the motion at that speed);
    ``methods``: ``(integrator, dt_max)``; ``layer``: the layer the cells are drawn for
    (``skin_stretch_bound`` also classifies the skin of a two-layer scene: a cell's outcome is its
    worse layer's); ``stretch_bound``: over-stretched above it;
    ``offset_bound`` (m, skin): off target above it; ``max_substeps``: the budget per layer and
    frame (a collapsing step counts as diverged); ``explicit_limit``: the predicted explicit
    tracking step (s), if the study is about it.
    """

    name: str
    case: str
    layer: str
    speeds: tuple
    materials: tuple
    methods: tuple
    stretch_bound: float
    fixed: Mapping = field(default_factory=dict)
    skin_stretch_bound: Optional[float] = None
    offset_bound: Optional[float] = None
    max_substeps: Optional[int] = None
    explicit_limit: Optional[float] = None
    note: str = ""


def _ladder(divisions: Sequence[int]) -> tuple:
    return tuple(("implicit", FRAME / d) for d in divisions)


#: The skin stability case: skin_slide with a soft sheet (its own explicit step, ~5 ms, is above
#: the tracking limit, so the tracking alone decides) and light normal damping.
_SKIN_STAB = dict(youngs_modulus=500.0, k_n=1.0e6, c_n=200.0)
_SKIN_LIMIT = explicit_tracking_limit(_SKIN_STAB["k_n"], _SKIN_STAB["c_n"])


def _skin_caps(ratios: Sequence[float]) -> tuple:
    caps = tuple(r * _SKIN_LIMIT for r in ratios) + (FRAME,)
    return tuple((integrator, cap) for integrator in ("hybrid", "explicit") for cap in caps)


def _limb_frames(speed: float) -> int:
    """Frames that cover the limb's move (1.3 motion_time / speed) and one more."""
    return int(math.ceil(1.3 * 0.35 / speed * 24.0)) + 2


def _skin_stability(speeds: tuple, ratios: Sequence[float]) -> "StabilityStudy":
    """The skin study: skin_slide's soft sheet at ``speeds``, step caps at ``ratios`` of the
    explicit tracking limit (and a whole frame), hybrid against explicit tracking."""
    return StabilityStudy("skin_slide", "skin_slide", "skin", speeds, ("biphasic", "corotated"),
                          _skin_caps(ratios), stretch_bound=1.25,
                          fixed={"resolution": "coarse", **_SKIN_STAB}, max_substeps=1500,
                          explicit_limit=_SKIN_LIMIT,
                          note="over-stretched: above 1 + εc + w + 0.05 = 1.25; diverged includes "
                               "more than 1500 substeps in a frame (the step collapsed)")


#: The flesh study on the jiggling limb (the same in the quick and the full bench).
_LIMB_STABILITY = StabilityStudy(
    "jiggle_limb", "jiggle_limb", "flesh", tuple((s, _limb_frames(s)) for s in (1.0, 2.0, 4.0)),
    ("corotated", "biphasic", "biphasic_snh"),
    (("hybrid", None), ("implicit", FRAME / 16), ("implicit", None)),
    stretch_bound=2.0, fixed={"resolution": "coarse", "stiffening": 50.0}, max_substeps=5000,
    note="over-stretched: a principal stretch above 2 (the flesh twice its animated length); "
         "stiff phase 50× the soft one")


QUICK = {
    "speed": (
        SpeedStudy("plucked_limb", "skinsim.bench:PluckedLimb", "flesh", 12,
                   ({"resolution": "coarse", "material": "biphasic"},),
                   (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64)),
                   note="closed form (linear modes of the mesh)"),
        SpeedStudy("sliding_plane", "skinsim.bench:SlidingPlane", "skin", 12,
                   ({"resolution": "coarse"},),
                   (("hybrid", None), ("explicit", None), ("explicit", FRAME / 128))
                   + _ladder((1, 4, 16, 64)),
                   note="closed form (every vertex a forced oscillator)"),
        SpeedStudy("jiggle_limb", "jiggle_limb", "flesh", 12,
                   ({"resolution": "coarse", "material": "biphasic"},),
                   (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64)),
                   reference=("hybrid", 5.0e-5), note="reference: hybrid at dt_max 0.05 ms"),
        SpeedStudy("skin_slide", "skin_slide", "skin", 12,
                   ({"resolution": "coarse", "material": "biphasic"},),
                   (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64)),
                   reference=("hybrid", 1.0e-4), note="reference: hybrid at dt_max 0.1 ms"),
    ),
    "stability": (
        _skin_stability(((1.0, 6), (4.0, 6)), (0.6, 0.9, 1.4, 2.2)),
        _LIMB_STABILITY,
    ),
}

FULL = {
    "speed": (
        SpeedStudy("plucked_limb", "skinsim.bench:PluckedLimb", "flesh", 12,
                   tuple({"resolution": r, "material": m} for r in ("coarse", "default")
                         for m in ("biphasic", "biphasic_snh")),
                   (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64, 256)),
                   repeats=3, note="closed form (linear modes of the mesh)"),
        SpeedStudy("sliding_plane", "skinsim.bench:SlidingPlane", "skin", 12,
                   tuple({"resolution": r} for r in ("coarse", "default")),
                   (("hybrid", None), ("explicit", None), ("explicit", FRAME / 128))
                   + _ladder((1, 4, 16, 64, 256)),
                   repeats=3, note="closed form (every vertex a forced oscillator)"),
        SpeedStudy("jiggle_limb", "jiggle_limb", "flesh", 12,
                   ({"resolution": "coarse", "material": "biphasic"},),
                   (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64, 256, 1024)),
                   reference=("hybrid", 5.0e-5), repeats=3,
                   note="reference: hybrid at dt_max 0.05 ms; the implicit ladder down to "
                        "frame/1024 (41 µs) shows both converging to it"),
        SpeedStudy("skin_slide", "skin_slide", "skin", 12,
                   ({"resolution": "coarse", "material": "biphasic"},),
                   (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64, 256)),
                   reference=("hybrid", 1.0e-4), repeats=3,
                   note="reference: hybrid at dt_max 0.1 ms"),
        SpeedStudy("flagship", "flagship", "skin", 24,
                   ({"resolution": "coarse", "material": "biphasic"},
                    {"resolution": "coarse", "material": "biphasic_snh"}),
                   (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64, 256)),
                   reference=("hybrid", 1.0e-4), fixed={"start_time": 1.1},
                   repeats=3, note="the landing (from 1.1 s, 1 s); reference: hybrid at dt_max "
                                   "0.1 ms"),
        SpeedStudy("flagship_default", "flagship", "skin", 24,
                   ({"resolution": "default", "material": "biphasic"},),
                   (("hybrid", None),) + _ladder((1, 4, 16, 64, 256)),
                   reference=("hybrid", 5.0e-5), fixed={"start_time": 1.1},
                   note="the landing at the default resolution (one repeat); reference: hybrid "
                        "at dt_max 0.05 ms (its own step is ~0.2 ms here)"),
    ),
    "stability": (
        _skin_stability(((1.0, 6), (2.0, 6), (4.0, 6)), (0.5, 0.7, 0.9, 1.1, 1.4, 2.2)),
        _LIMB_STABILITY,
        StabilityStudy("flagship", "flagship", "flesh",
                       ((1.0, 66), (2.0, 33), (4.0, 17)),
                       ("corotated", "biphasic", "biphasic_snh"),
                       (("hybrid", None), ("explicit", None), ("implicit", FRAME / 4),
                        ("implicit", None)),
                       stretch_bound=2.0, skin_stretch_bound=1.5,
                       fixed={"resolution": "coarse"}, max_substeps=5000,
                       note="over-stretched: a flesh principal stretch above 2, or a skin one "
                            "above 1 + εc + w + 0.3 = 1.5 (the case's own check); the whole "
                            "motion at each speed"),
    ),
}


# ============================================================================================
# errors of a run


def _frames_of(run_dir: Path, layer: str) -> list[tuple[float, np.ndarray, dict]]:
    """``[(t, x (3, N), point data)]`` of a run's VTU series for ``layer`` (the whole frames)."""
    from .io import read_frame, read_series

    pvd = Path(run_dir) / f"{layer}.pvd"
    if not pvd.exists():
        return []
    out = []
    for t, path in read_series(pvd):
        if path.exists():
            x, point, _ = read_frame(path)
            out.append((float(t), x, point))
    return out


def _observed_nodes(scene, layer: str) -> np.ndarray:
    """The vertices a user sees: every skin vertex, or the flesh's boundary nodes."""
    if layer == "skin":
        return np.arange(scene.skin.n_points)
    import skfem

    from .mesh import boundary_surface

    mesh = skfem.MeshTet1(np.ascontiguousarray(scene.flesh.points),
                         np.ascontiguousarray(scene.flesh.tets), validate=False)
    return np.asarray(boundary_surface(mesh).node_map)


def run_errors(run_dir: PathLike, layer: str, nodes: np.ndarray,
               reference: Union[Callable[[float], np.ndarray], PathLike]) -> dict:
    """Position error (mm) of ``layer`` at ``nodes`` over the run's frames against ``reference``:
    a callable ``t -> x (3, N)`` (a closed form) or the run directory of a reference run (frame by
    frame). Returns ``position_rms_mm``, ``position_max_mm`` (RMS and max over vertices and
    frames) and ``frames_compared``; a run with no frame gives ``None`` errors."""
    frames = _frames_of(Path(run_dir), layer)
    if callable(reference):
        ref = [(t, reference(t)) for t, _, _ in frames]
    else:
        ref = [(t, x) for t, x, _ in _frames_of(Path(reference), layer)]
    n = min(len(frames), len(ref))
    if n == 0:
        return {"position_rms_mm": None, "position_max_mm": None, "frames_compared": 0}
    squares, worst = 0.0, 0.0
    for (t, x, _), (t_ref, x_ref) in zip(frames[:n], ref[:n]):
        if abs(t - t_ref) > 1e-9 * max(1.0, t):
            raise ValueError(f"{run_dir}: frame at t = {t} s against a reference at {t_ref} s")
        d = np.linalg.norm(x[:, nodes] - x_ref[:, nodes], axis=0)
        squares += float(np.sum(d * d))
        worst = max(worst, float(d.max()))
    rms = math.sqrt(squares / (n * len(nodes)))
    return {"position_rms_mm": 1e3 * rms, "position_max_mm": 1e3 * worst, "frames_compared": n}


def _follow_through(run_dir: Path, nodes: np.ndarray) -> Optional[float]:
    """Largest ``|x − x_anim|`` of the flesh ``nodes`` over the frames, m."""
    worst = None
    for _, _, point in _frames_of(run_dir, "flesh"):
        d = float(np.linalg.norm(point["displacement"][:, nodes], axis=0).max())
        worst = d if worst is None else max(worst, d)
    return worst


def _last_ballistic(run_dir: Path) -> Optional[float]:
    from .runner import read_report

    try:
        energies = read_report(run_dir).get("energies") or []
    except ValueError:
        return None
    flesh = [e["flesh"]["ballistic"] for e in energies if "ballistic" in e.get("flesh", {})]
    return flesh[-1] if flesh else None


def _offset(run_dir: Path, layer: str, nodes: np.ndarray) -> Optional[float]:
    from .runner import read_report

    if layer == "skin":
        try:
            return (read_report(run_dir).get("tracking_error", {}).get("skin", {})
                    .get("normal_offset_max"))
        except ValueError:
            return None
    return _follow_through(run_dir, nodes)


# ============================================================================================
# running the sweeps


def _label(integrator: str, dt_max: Optional[float]) -> str:
    if dt_max is None or abs(dt_max - FRAME) < 1e-12:
        return f"{integrator}, dt ≤ 1 frame"
    ratio = FRAME / dt_max
    if abs(ratio - round(ratio)) < 1e-6:
        return f"{integrator}, dt ≤ frame/{int(round(ratio))}"
    return f"{integrator}, dt ≤ {dt_max * 1e3:.3g} ms"


def _cap(dt_max: Optional[float]) -> float:
    return FRAME if dt_max is None else float(dt_max)


def _sweep_all(jobs: Mapping[str, Mapping[str, Any]], client, log) -> dict:
    """Run the sweeps ``{label: sweep kwargs}`` concurrently on one client (their tasks share
    the workers); returns ``{label: SweepResult}``."""
    from concurrent.futures import ThreadPoolExecutor

    from .sweep import plan, sweep, warm_workers

    specs = [spec for kw in jobs.values()
             for _, spec in plan(kw["case"], kw["points"], kw.get("fixed"), None,
                                 kw.get("frames"), kw.get("max_substeps"))]
    log(f"warming up the workers ({len(specs)} runs planned)")
    warm_workers(client, specs)

    def progress_for(label):
        def progress(row, done, total):
            skipped = " (done before)" if row.get("skipped") else ""
            log(f"{label} [{done}/{total}] {row['run']}: {row['status']}{skipped}")
        return progress

    with ThreadPoolExecutor(max(1, len(jobs))) as pool:
        futures = {label: pool.submit(sweep, client=client, skip_failed=True,
                                      progress=progress_for(label), **kw)
                   for label, kw in jobs.items()}
        return {label: future.result() for label, future in futures.items()}


# ============================================================================================
# speed vs accuracy


def _speed_points(study: SpeedStudy) -> list[dict]:
    points = []
    for variant in study.variants:
        for integrator, dt in study.methods:
            for r in range(study.repeats):
                points.append({**variant, "integrator": integrator, "dt_max": _cap(dt),
                               "repeat": r})
        if study.reference != "exact":
            integrator, dt = study.reference
            points.append({**variant, "integrator": integrator, "dt_max": _cap(dt), "repeat": 0})
    return points


def _speed_rows(study: SpeedStudy, result, log) -> list[dict]:
    """The table rows of one speed study: per variant and method, the median time over the
    repeats and the errors of the first repeat against the variant's reference."""
    from .runner import apply_overrides
    from .sweep import resolve_case

    case = resolve_case(study.case)
    out = []
    for variant in study.variants:
        rows = [r for r in result.rows if all(r.get(k) == v for k, v in variant.items())]
        scene = case.build(apply_overrides(case.Params(), {**study.fixed, **variant}, study.case))
        nodes = _observed_nodes(scene, study.layer)
        if study.reference == "exact":
            reference = lambda t, scene=scene: case.exact(scene, t)  # noqa: E731
            ref_dir = None
        else:
            integrator, dt = study.reference
            ref_row = next(r for r in rows if r["integrator"] == integrator
                           and r["dt_max"] == _cap(dt))
            ref_dir = result.out_dir / ref_row["run"]
            reference = ref_dir
        ref_frames = [t for t, _, _ in _frames_of(ref_dir, study.layer)] if ref_dir else None
        if ref_dir is None:
            times = [(k + 1) / scene.fps for k in range(study.frames)]
            ref_offset = case.exact_offset(scene, times)
            ref_ballistic = scene.meta.get("energy")
        else:
            ref_offset = _offset(ref_dir, study.layer, nodes)
            ref_ballistic = _last_ballistic(ref_dir)
        methods = list(study.methods)
        if study.reference != "exact":
            methods.append(study.reference)
        for integrator, dt in methods:
            reps = [r for r in rows if r["integrator"] == integrator and r["dt_max"] == _cap(dt)]
            if not reps:
                continue
            is_reference = study.reference != "exact" and (integrator, dt) == tuple(study.reference)
            first = min(reps, key=lambda r: r.get("repeat") or 0)
            run_dir = result.out_dir / first["run"]
            # every frame done (a failed check is still a result; a stopped run is not)
            done = [r for r in reps if r.get("frames") == study.frames]
            seconds = [r["simulate_seconds"] for r in done if r.get("simulate_seconds") is not None]
            errors = run_errors(run_dir, study.layer, nodes, reference)
            offset = _offset(run_dir, study.layer, nodes)
            ballistic = _last_ballistic(run_dir) if scene.flesh is not None else None
            out.append({
                "study": study.name, "case": study.case,
                **{k: v for k, v in variant.items()},
                "method": _label(integrator, dt), "integrator": integrator, "dt_max": _cap(dt),
                "reference": is_reference, "status": first["status"],
                "ran": first.get("frames") == study.frames,
                "message": first.get("message"), "frames": first.get("frames"),
                "seconds_median": statistics.median(seconds) if seconds else None,
                "seconds_all": seconds, "repeats": len(reps),
                "substeps": first.get("substeps"),
                **errors,
                "offset_mm": None if offset is None else 1e3 * offset,
                "offset_ref_mm": None if ref_offset is None else 1e3 * ref_offset,
                "ballistic_retained": (ballistic / ref_ballistic
                                       if ballistic is not None and ref_ballistic else None),
                "run": first["run"],
            })
        if ref_frames is not None and len(ref_frames) < study.frames:
            log(f"{study.name} {variant}: the reference has {len(ref_frames)} of "
                f"{study.frames} frames")
    return out


def _speedups(rows: Sequence[Mapping]) -> list[dict]:
    """Per study and variant: the hybrid (at its own step) against the implicit line at equal
    RMS position error: ``T_implicit(E_hybrid) / T_hybrid``, interpolated log–log between the
    two steps of the implicit ladder whose errors bracket ``E_hybrid`` (going down the ladder
    from the largest step); ``bound`` '>=' when the hybrid is more accurate than every implicit
    run (the implicit run would need a smaller step than the finest tried, whose time is used),
    '<=' when even the largest implicit step is as accurate."""
    groups: dict = {}
    for r in rows:
        key = (r["study"],) + tuple((k, r[k]) for k in ("resolution", "material") if k in r)
        groups.setdefault(key, []).append(r)
    out = []
    for key, group in groups.items():
        hybrid = [r for r in group if r["integrator"] == "hybrid" and not r["reference"]
                  and r["dt_max"] == FRAME and r["ran"]]
        implicit = sorted([r for r in group if r["integrator"] == "implicit" and r["ran"]
                           and r["position_rms_mm"] and r["seconds_median"]],
                          key=lambda r: -r["dt_max"])
        if not hybrid or not implicit or not hybrid[0]["position_rms_mm"]:
            continue
        h = hybrid[0]
        E, T = h["position_rms_mm"], h["seconds_median"]
        errors = [r["position_rms_mm"] for r in implicit]          # from the largest step down
        times = [r["seconds_median"] for r in implicit]
        finest = implicit[-1]
        # the first step of the ladder whose error is at or below the hybrid's
        below = next((i for i, e in enumerate(errors) if e <= E), None)
        if below is None:
            # more accurate than every implicit run: it would need a smaller step than the finest
            t_equal, bound = float(times[-1]), ">="
        elif below == 0:
            t_equal, bound = float(times[0]), "<="
        else:
            i = below - 1
            w = (math.log(E) - math.log(errors[i])) / (math.log(errors[i + 1]) - math.log(errors[i]))
            t_equal = float(math.exp((1 - w) * math.log(times[i]) + w * math.log(times[i + 1])))
            bound = "="
        entry = {"study": key[0], **dict(key[1:]), "hybrid_seconds": T, "hybrid_error_mm": E,
                 "implicit_seconds_at_equal_error": t_equal, "speedup": t_equal / T,
                 "bound": bound,
                 "implicit_finest": finest["method"],
                 "implicit_finest_error_mm": float(errors[-1]),
                 "implicit_finest_seconds": float(times[-1])}
        ballistic = [r.get("ballistic_retained") for r in (h, finest)]
        if all(b is not None for b in ballistic):
            entry["hybrid_ballistic_retained"], entry["implicit_finest_ballistic_retained"] = \
                ballistic
        out.append(entry)
    return out


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if value == 0:
            return "0"
        if abs(value) >= 1e4 or abs(value) < 1e-3:
            return f"{value:.{digits - 1}e}"
        return f"{value:.{digits}g}"
    return str(value)


def _markdown(rows: Sequence[Mapping], columns: Sequence[tuple[str, str]]) -> str:
    head = "| " + " | ".join(title for _, title in columns) + " |"
    rule = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(_fmt(r.get(key)) for key, _ in columns) + " |" for r in rows]
    return "\n".join([head, rule, *body])


_SPEED_COLUMNS = (("study", "case"), ("resolution", "resolution"), ("material", "material"),
                  ("method", "method"), ("status", "status"), ("substeps", "substeps"),
                  ("seconds_median", "time (s, median)"), ("position_rms_mm", "RMS error (mm)"),
                  ("position_max_mm", "max error (mm)"), ("offset_mm", "offset (mm)"),
                  ("offset_ref_mm", "offset, ref. (mm)"),
                  ("ballistic_retained", "ballistic energy / ref."))
_SPEEDUP_COLUMNS = (("study", "case"), ("resolution", "resolution"), ("material", "material"),
                    ("hybrid_error_mm", "hybrid RMS error (mm)"),
                    ("hybrid_seconds", "hybrid time (s)"),
                    ("implicit_seconds_at_equal_error", "implicit time at that error (s)"),
                    ("bound", ""), ("speedup", "speed-up"),
                    ("implicit_finest", "finest implicit"),
                    ("implicit_finest_error_mm", "its error (mm)"))


def _speed_chart(rows: Sequence[Mapping], path: Path) -> Path:
    """Log–log time vs RMS position error, a panel per case and variant, a line per method."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .io import atomic_write

    groups: dict = {}
    for r in rows:
        key = (r["study"],) + tuple(r[k] for k in ("resolution", "material") if r.get(k))
        groups.setdefault(key, []).append(r)
    n = len(groups)
    cols = min(n, 3)
    nrows = int(math.ceil(n / cols))
    fig = Figure(figsize=(5.2 * cols, 4.2 * nrows), dpi=90)
    FigureCanvasAgg(fig)
    colors = {"hybrid": "C0", "implicit": "C3", "explicit": "C2"}
    markers = {"hybrid": "o", "implicit": "s", "explicit": "^"}
    for i, (key, group) in enumerate(groups.items()):
        ax = fig.add_subplot(nrows, cols, i + 1)
        for integrator in ("implicit", "explicit", "hybrid"):
            pts = sorted([(r["seconds_median"], r["position_rms_mm"], r) for r in group
                          if r["integrator"] == integrator and not r["reference"] and r["ran"]
                          and r["seconds_median"] and r["position_rms_mm"]],
                         key=lambda p: -p[2]["dt_max"])
            if not pts:
                continue
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker=markers[integrator],
                    color=colors[integrator], lw=1.5, ms=6, label=integrator)
            for t, e, r in pts:
                if r["status"] != "complete":  # every frame, but its case's check failed
                    ax.plot([t], [e], marker="x", color="k", ms=9, mew=1.2)
                cap = r["dt_max"]
                text = "T" if abs(cap - FRAME) < 1e-12 else (
                    f"T/{int(round(FRAME / cap))}" if abs(FRAME / cap - round(FRAME / cap)) < 1e-6
                    else f"{cap * 1e3:.2g}ms")
                ax.annotate(text, (t, e), textcoords="offset points", xytext=(4, 3), fontsize=7,
                            color=colors[integrator])
        failed = [r for r in group if not r["ran"] and not r["reference"]]
        checks = [r for r in group if r["ran"] and r["status"] != "complete"]
        notes = (["stopped: " + ", ".join(r["method"] for r in failed)] if failed else []) + \
            (["× check failed: " + ", ".join(r["method"] for r in checks)] if checks else [])
        if notes:
            ax.text(0.02, 0.02, "\n".join(notes), transform=ax.transAxes, fontsize=7,
                    color="0.3")
        ax.set_xscale("log")
        ax.set_yscale("log")
        from matplotlib.ticker import NullFormatter

        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("wall time of the frame loop (s)")
        ax.set_ylabel("RMS position error (mm)")
        ax.set_title(" · ".join(str(k) for k in key), fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Speed vs accuracy (T = one frame cap; hybrid/explicit pick their own step "
                 "below it)", fontsize=10)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp))
    return path


def speed_accuracy(studies: Sequence[SpeedStudy], out: PathLike, client, log=print,
                   results: Optional[dict] = None) -> dict:
    """Run the speed-vs-accuracy ``studies`` (sweeps in ``out/<name>``) and write
    ``speed_accuracy.json``, ``speed_accuracy.md`` and ``speed_accuracy.png`` to ``out``."""
    out = Path(out)
    if results is None:
        jobs = {s.name: dict(case=s.case, points=_speed_points(s), fixed=dict(s.fixed),
                             frames=s.frames, out=out / s.name) for s in studies}
        results = _sweep_all(jobs, client, log)
    rows = []
    for s in studies:
        rows += _speed_rows(s, results[s.name], log)
    return _write_speed(studies, rows, out)


def _write_speed(studies, rows, out: Path) -> dict:
    from .io import atomic_write, write_json

    speedups = _speedups(rows)
    table = {"rows": rows, "speedups": speedups,
             "studies": [dataclasses.asdict(s) for s in studies]}
    write_json(out / "speed_accuracy.json", table)
    chart = _speed_chart(rows, out / "speed_accuracy.png")
    text = ["# Speed vs accuracy", "", "Equal-error speed-up of the hybrid over the implicit "
            "integrator (RMS position error of what the user sees):", "",
            _markdown(speedups, _SPEEDUP_COLUMNS), "", "Every run (time: median over the "
            "repeats, measured side by side on the same workers):", "",
            _markdown(rows, _SPEED_COLUMNS), ""]
    atomic_write(out / "speed_accuracy.md",
                 lambda tmp: Path(tmp).write_text("\n".join(text), encoding="utf-8"))
    return {"rows": rows, "speedups": speedups, "chart": chart,
            "table": out / "speed_accuracy.md", "json": out / "speed_accuracy.json"}


# ============================================================================================
# stability

OUTCOMES = ("stable", "off target", "over-stretched", "inverted", "diverged")
_COLORS = {"stable": "#4caf50", "off target": "#ffd54f", "over-stretched": "#fb8c00",
           "inverted": "#e53935", "diverged": "#4a148c"}


def outcome(row: Mapping, layer: str, stretch_bound: float,
            offset_bound: Optional[float] = None) -> tuple[str, str]:
    """``(outcome, reason)`` of a sweep row (its run's report), worst first:

    - ``diverged``: a NaN was recorded, or the run stopped with an error other than a failed
      check (a ``SimulationError``: NaN, unbounded energy, the substep budget) before any element
      inverted;
    - ``inverted``: ``min_J <= 0`` or any inverted element in the frames it completed;
    - ``over-stretched``: ``max_stretch > stretch_bound``;
    - ``off target`` (with ``offset_bound``, skin): normal offset above it (m);
    - ``stable``.
    """
    message = row.get("message") or ""
    if row.get("nan"):
        return "diverged", "NaN"
    stopped = row.get("status") == "error" or (row.get("status") == "failed"
                                               and not message.startswith("check "))
    min_j, inverted = row.get(f"min_J.{layer}"), row.get(f"inverted.{layer}")
    if (min_j is not None and min_j <= 0) or (inverted or 0) > 0:
        reason = f"min J {_fmt(min_j)}, {inverted or 0} inverted elements"
        return "inverted", reason + ("; then stopped: " + message[:120] if stopped else "")
    if stopped:
        return "diverged", message.split(";")[0][:160]
    stretch = row.get(f"max_stretch.{layer}")
    if stretch is not None and stretch > stretch_bound:
        return "over-stretched", f"max stretch {stretch:.3f} > {stretch_bound:g}"
    offset = row.get("normal_offset_max.skin") if layer == "skin" else None
    if offset_bound is not None and offset is not None and offset > offset_bound:
        return "off target", f"normal offset {offset * 1e3:.3g} mm > {offset_bound * 1e3:.3g} mm"
    return "stable", ""


def _stability_points(study: StabilityStudy) -> list[dict]:
    return [{"speed": speed, "frames": frames, "material": material, "integrator": integrator,
             "dt_max": _cap(dt)}
            for speed, frames in study.speeds for material in study.materials
            for integrator, dt in study.methods]


def _stability_rows(study: StabilityStudy, result) -> list[dict]:
    out = []
    for r in result.rows:
        label, reason = outcome(r, study.layer, study.stretch_bound, study.offset_bound)
        if study.skin_stretch_bound is not None and study.layer != "skin":
            skin_label, skin_reason = outcome(r, "skin", study.skin_stretch_bound)
            if OUTCOMES.index(skin_label) > OUTCOMES.index(label):
                label, reason = skin_label, "skin: " + skin_reason
        ballistic = _last_ballistic(result.out_dir / r["run"]) if study.layer == "flesh" else None
        cell = {"study": study.name, "case": study.case, "material": r["material"],
                "speed": r["speed"], "integrator": r["integrator"], "dt_max": r["dt_max"],
                "method": _label(r["integrator"], r["dt_max"]),
                "dt_over_limit": (r["dt_max"] / study.explicit_limit
                                  if study.explicit_limit else None),
                "outcome": label, "reason": reason, "status": r["status"],
                "max_stretch": r.get(f"max_stretch.{study.layer}"),
                "min_J": r.get(f"min_J.{study.layer}"),
                "inverted": r.get(f"inverted.{study.layer}"), "nan": bool(r.get("nan")),
                "offset_mm": (None if r.get("normal_offset_max.skin") is None
                              else 1e3 * r["normal_offset_max.skin"]),
                "skin_max_stretch": r.get("max_stretch.skin"),
                "ballistic_energy": ballistic, "substeps": r.get("substeps"),
                "dt_min": r.get(f"dt_min.{study.layer}"),
                "wall_seconds": r.get("wall_seconds"), "frames": r.get("frames"),
                "run": r["run"]}
        out.append(cell)
    return out


def _first_failures(study: StabilityStudy, cells: Sequence[Mapping]) -> list[dict]:
    """Per material and method: the smallest speed-up at which it fails (None: never)."""
    out = []
    for material in study.materials:
        for integrator, dt in study.methods:
            mine = sorted([c for c in cells if c["material"] == material
                           and c["integrator"] == integrator and c["dt_max"] == _cap(dt)],
                          key=lambda c: c["speed"])
            failed = [c for c in mine if c["outcome"] != "stable"]
            entry = {"study": study.name, "material": material,
                     "method": _label(integrator, dt), "integrator": integrator,
                     "dt_max": _cap(dt),
                     "first_failing_speed": failed[0]["speed"] if failed else None,
                     "outcome": failed[0]["outcome"] if failed else "stable",
                     "reason": failed[0]["reason"] if failed else "",
                     "speeds": [c["speed"] for c in mine]}
            if study.explicit_limit:
                entry["dt_over_limit"] = _cap(dt) / study.explicit_limit
            out.append(entry)
    return out


def _step_limits(study: StabilityStudy, cells: Sequence[Mapping]) -> list[dict]:
    """Skin studies: per material, speed and integrator, the largest stable cap and the smallest
    failing one, against the predicted explicit tracking limit."""
    if not study.explicit_limit:
        return []
    out = []
    for material in study.materials:
        for speed, _ in study.speeds:
            for integrator in sorted({i for i, _ in study.methods}):
                mine = sorted([c for c in cells if c["material"] == material
                               and c["speed"] == speed and c["integrator"] == integrator],
                              key=lambda c: c["dt_max"])
                stable = [c["dt_max"] for c in mine if c["outcome"] == "stable"]
                failing = [c["dt_max"] for c in mine if c["outcome"] != "stable"]
                out.append({"study": study.name, "material": material, "speed": speed,
                            "integrator": integrator,
                            "largest_stable_dt": max(stable) if stable else None,
                            "smallest_failing_dt": min(failing) if failing else None,
                            "predicted_limit": study.explicit_limit,
                            "failures": {f"{c['dt_max'] / study.explicit_limit:.2f}": c["outcome"]
                                         for c in mine if c["outcome"] != "stable"}})
    return out


def _stability_chart(studies: Sequence[StabilityStudy], cells: Sequence[Mapping],
                     path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    from .io import atomic_write

    panels = []
    for study in studies:
        mine = [c for c in cells if c["study"] == study.name]
        columns = [(m, s) for m in study.materials for s, _ in study.speeds]
        methods = [(i, _cap(d)) for i, d in study.methods]
        panels.append((study, mine, columns, methods))
    heights = [max(2.2, 0.36 * len(p[3]) + 1.4) for p in panels]
    width = max(6.0, max(1.05 * len(p[2]) + 3.2 for p in panels))
    fig = Figure(figsize=(width, sum(heights) + 0.6), dpi=90)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(len(panels), 1, height_ratios=heights)
    for k, (study, mine, columns, methods) in enumerate(panels):
        ax = fig.add_subplot(grid[k])
        for j, (material, speed) in enumerate(columns):
            for i, (integrator, cap) in enumerate(methods):
                cell = next((c for c in mine if c["material"] == material and c["speed"] == speed
                             and c["integrator"] == integrator and c["dt_max"] == cap), None)
                if cell is None:
                    continue
                ax.add_patch(__import__("matplotlib.patches", fromlist=["Rectangle"]).Rectangle(
                    (j, i), 1, 1, facecolor=_COLORS[cell["outcome"]], edgecolor="white", lw=1.5))
                text = "NaN" if cell["nan"] else (
                    "" if cell["max_stretch"] is None else f"{cell['max_stretch']:.2f}")
                if cell["outcome"] == "diverged" and not cell["nan"]:
                    text = "×" + (f" {cell['max_stretch']:.2f}" if cell["max_stretch"] else "")
                dark = cell["outcome"] in ("inverted", "diverged")
                ax.text(j + 0.5, i + 0.5, text, ha="center", va="center", fontsize=7,
                        color="white" if dark else "black")
        ax.set_xlim(0, len(columns))
        ax.set_ylim(len(methods), 0)
        ax.set_xticks([j + 0.5 for j in range(len(columns))])
        ax.set_xticklabels([f"{m}\n{s:g}×" for m, s in columns], fontsize=7)
        labels = []
        for integrator, cap in methods:
            label = _label(integrator, cap).replace(", dt ≤ ", " ")
            if study.explicit_limit:
                label += f"  ({cap / study.explicit_limit:.2g} dt*)" if cap != FRAME else ""
            labels.append(label)
        ax.set_yticks([i + 0.5 for i in range(len(methods))])
        ax.set_yticklabels(labels, fontsize=7)
        title = f"{study.name}: outcome per material × speed-up (cells: max stretch)"
        if study.explicit_limit:
            title += f"; dt* = {study.explicit_limit * 1e3:.3g} ms (explicit tracking limit)"
        ax.set_title(title, fontsize=9)
        ax.tick_params(length=0)
    fig.legend(handles=[Patch(color=_COLORS[o], label=o) for o in OUTCOMES], loc="lower center",
               ncol=len(OUTCOMES), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    atomic_write(path, lambda tmp: fig.savefig(tmp))
    return path


_STAB_COLUMNS = (("study", "case"), ("material", "material"), ("speed", "speed-up"),
                 ("method", "method"), ("dt_over_limit", "dt cap / dt*"), ("outcome", "outcome"),
                 ("max_stretch", "max stretch"), ("min_J", "min J"), ("inverted", "inverted"),
                 ("nan", "NaN"), ("skin_max_stretch", "skin max stretch"),
                 ("offset_mm", "skin normal offset (mm)"),
                 ("ballistic_energy", "ballistic energy, last frame (J)"),
                 ("substeps", "substeps"), ("wall_seconds", "wall (s)"), ("reason", "why"))
_FAIL_COLUMNS = (("study", "case"), ("material", "material"), ("method", "method"),
                 ("first_failing_speed", "first failing speed-up"), ("outcome", "outcome"),
                 ("reason", "why"))
_LIMIT_COLUMNS = (("study", "case"), ("material", "material"), ("speed", "speed-up"),
                  ("integrator", "integrator"), ("largest_stable_dt", "largest stable cap (s)"),
                  ("smallest_failing_dt", "smallest failing cap (s)"),
                  ("predicted_limit", "predicted explicit limit dt* (s)"))


def stability(studies: Sequence[StabilityStudy], out: PathLike, client, log=print,
              results: Optional[dict] = None) -> dict:
    """Run the stability ``studies`` (sweeps in ``out/<name>``) and write ``stability.json``,
    ``stability.md`` and ``stability.png`` to ``out``."""
    from .io import atomic_write, write_json

    out = Path(out)
    if results is None:
        jobs = {s.name: dict(case=s.case, points=_stability_points(s), fixed=dict(s.fixed),
                             max_substeps=s.max_substeps, out=out / s.name) for s in studies}
        results = _sweep_all(jobs, client, log)
    cells, failures, limits = [], [], []
    for s in studies:
        mine = _stability_rows(s, results[s.name])
        cells += mine
        failures += _first_failures(s, mine)
        limits += _step_limits(s, mine)
    chart = _stability_chart(studies, cells, out / "stability.png")
    write_json(out / "stability.json", {"cells": cells, "first_failures": failures,
                                        "step_limits": limits,
                                        "studies": [dataclasses.asdict(s) for s in studies]})
    notes = [f"- {s.name}: {s.note}" for s in studies if s.note]
    text = ["# Stability", "", "Bounds:", "", *notes, "",
            "First failing speed-up per material and method (– : none of the speeds tried):", "",
            _markdown(failures, _FAIL_COLUMNS), ""]
    if limits:
        text += ["Step caps (skin): the largest stable and smallest failing cap per integrator, "
                 "against the predicted explicit tracking limit:", "",
                 _markdown(limits, _LIMIT_COLUMNS), ""]
    text += ["Every cell:", "", _markdown(cells, _STAB_COLUMNS), ""]
    atomic_write(out / "stability.md",
                 lambda tmp: Path(tmp).write_text("\n".join(text), encoding="utf-8"))
    return {"cells": cells, "first_failures": failures, "step_limits": limits, "chart": chart,
            "table": out / "stability.md", "json": out / "stability.json"}


# ============================================================================================
# the command


def machine() -> dict:
    """Where the numbers come from: CPUs, CPU model, RAM, load, versions."""
    info: dict[str, Any] = {"nproc": os.cpu_count(), "platform": platform.platform(),
                            "python": sys.version.split()[0], "numpy": np.__version__}
    try:
        info["cpus_usable"] = len(os.sched_getaffinity(0))
    except AttributeError:
        pass
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            models = [line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")]
        info["cpu_model"] = models[0] if models else platform.processor()
    except OSError:
        info["cpu_model"] = platform.processor()
    try:
        with open("/proc/meminfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    info["ram_gib"] = round(int(line.split()[1]) / 2 ** 20, 1)
    except OSError:
        pass
    try:
        info["load_average"] = list(os.getloadavg())
    except OSError:
        pass
    for name in ("dask", "distributed", "numba", "scipy"):
        try:
            info[name] = __import__(name).__version__
        except Exception:
            pass
    return info


@dataclass
class BenchResult:
    out_dir: Path
    speed: Optional[dict]
    stability: Optional[dict]
    seconds: float

    @property
    def ok(self) -> bool:
        return (self.speed is None or bool(self.speed["rows"])) and \
            (self.stability is None or bool(self.stability["cells"]))


def run_bench(quick: bool = False, out: Optional[PathLike] = None, only: Optional[str] = None,
              scheduler: Optional[str] = None, workers: Optional[int] = None,
              docs: Optional[PathLike] = None, client=None, config: Optional[Mapping] = None,
              log: Callable[[str], None] = None) -> BenchResult:
    """``skinsim bench``: the speed-vs-accuracy study and the stability study (``only`` one of
    them) in ``out/speed`` and ``out/stability``, ``out/bench.json`` (machine, command, timings)
    and, with ``docs``, the charts copied there (``speed_accuracy.png``, ``stability.png``)."""
    from .io import write_json
    from .sweep import client_session

    log = log or (lambda text: print(text, file=sys.stderr, flush=True))
    config = config or (QUICK if quick else FULL)
    out = Path(out) if out is not None else Path("runs") / ("bench-quick" if quick else "bench")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    info = {"machine_start": machine(), "quick": quick, "command": list(sys.argv),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    with client_session(client, scheduler, workers) as client:
        info["workers"] = len(client.scheduler_info(n_workers=-1)["workers"])
        jobs, studies = {}, {}
        if only in (None, "speed"):
            for s in config["speed"]:
                jobs[f"speed/{s.name}"] = dict(case=s.case, points=_speed_points(s),
                                               fixed=dict(s.fixed), frames=s.frames,
                                               out=out / "speed" / s.name)
        if only in (None, "stability"):
            for s in config["stability"]:
                jobs[f"stability/{s.name}"] = dict(case=s.case, points=_stability_points(s),
                                                   fixed=dict(s.fixed),
                                                   max_substeps=s.max_substeps,
                                                   out=out / "stability" / s.name)
        results = _sweep_all(jobs, client, log)
        speed = stab = None
        if only in (None, "speed"):
            speed = speed_accuracy(config["speed"], out / "speed", client, log,
                                   {s.name: results[f"speed/{s.name}"] for s in config["speed"]})
        if only in (None, "stability"):
            stab = stability(config["stability"], out / "stability", client, log,
                             {s.name: results[f"stability/{s.name}"]
                              for s in config["stability"]})
    seconds = time.perf_counter() - t0
    info.update(seconds=seconds, machine_end=machine(),
                finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                sweeps={label: {"seconds": r.seconds, "runs": len(r.rows),
                                "skipped": sum(bool(row.get("skipped")) for row in r.rows)}
                        for label, r in results.items()})
    write_json(out / "bench.json", info)
    if docs is not None:
        docs = Path(docs)
        docs.mkdir(parents=True, exist_ok=True)
        suffix = "_quick" if quick else ""
        for part in (speed, stab):
            if part is not None:
                chart = Path(part["chart"])
                shutil.copyfile(chart, docs / f"{chart.stem}{suffix}{chart.suffix}")
    result = BenchResult(out, speed, stab, seconds)
    for line in summary_lines(result):
        log(line)
    log(f"bench: {seconds:.0f} s; tables and charts in {out}")
    return result


def summary_lines(result: BenchResult) -> list[str]:
    """The headline numbers: equal-error speed-ups, first failing speed-ups, step limits."""
    lines = []
    if result.speed is not None:
        for e in result.speed["speedups"]:
            variant = "/".join(str(e[k]) for k in ("resolution", "material") if k in e)
            lines.append(f"speed: {e['study']} ({variant}): hybrid {e['hybrid_seconds']:.3g} s at "
                         f"{e['hybrid_error_mm']:.3g} mm; implicit at that error "
                         f"{e['bound']} {e['implicit_seconds_at_equal_error']:.3g} s: speed-up "
                         f"{e['bound']} {e['speedup']:.3g}")
    if result.stability is not None:
        for e in result.stability["first_failures"]:
            first = "none" if e["first_failing_speed"] is None else \
                f"{e['first_failing_speed']:g}x ({e['outcome']})"
            speeds = ",".join(f"{v:g}" for v in e["speeds"])
            lines.append(f"stability: {e['study']} {e['material']} {e['method']}: first failure "
                         f"at {first} of {speeds}")
        for e in result.stability["step_limits"]:
            lines.append(f"step caps: {e['study']} {e['material']} {e['speed']:g}x "
                         f"{e['integrator']}: stable up to {_fmt(e['largest_stable_dt'])} s, "
                         f"fails from {_fmt(e['smallest_failing_dt'])} s "
                         f"(predicted {e['predicted_limit']:.3g} s)")
    return lines
