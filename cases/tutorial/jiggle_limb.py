"""Jiggling limb: a two-bone arm swings and stops; its flesh follows through and jiggles.

What it shows
    Flesh only. A capsule of soft tissue around a two-bone chain (upper arm, forearm). The bones
    swing the limb and flex the elbow fast, then hold still. The bone cores are kinematic
    attachments (they carry the gross motion); every tet's rest state is retargeted toward the
    rotation-free animated shape (docs/design.md 2.4), so the flesh tracks the animation, while the
    ballistic motion (follow-through, jiggle) survives as a free oscillation about the moving rest.

The maths
    Rig: ``x_anim(t) = Σ_b w_b (A_b(t) X + c_b(t))`` (linear-blend skinning, smoothstep weights
    across the elbow). Retargeting: ``F_a = Ds(x_anim) Dm0⁻¹ = R_a S_a``, ``Dm* = S_a Dm0``,
    ``Dm ← Dm + α (Dm* − Dm)``, ``α = 1 − exp(−dt/τ)``. Material: biphasic (docs/design.md 2.2).

Symbols
    ====================  =========================================  ======
    ``radius``            flesh radius                               m
    ``length``            limb length (two bones, joint in the middle) m
    ``bone_radius``       radius of the kinematic bone core          m
    ``youngs_modulus``    soft-phase Young's modulus                 Pa
    ``poisson_ratio``     soft-phase Poisson ratio                   1
    ``stiffening``        μb / μ and κb / λ of the stiff phase       1
    ``tau``               retargeting time constant                  s
    ``swing``             shoulder swing amplitude                   rad
    ``flex``              elbow flex amplitude                       rad
    ``motion_time``       duration of the fast move                  s
    ``speed``             time scaling of the whole motion           1
    ``element``           ``p1`` (linear tets) or ``p2`` (quadratic:   —
                          ``FleshP2Model``, skfem assembly, output
                          on the P1 sub-mesh)
    ====================  =========================================  ======
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from skinsim import materials as mat
from skinsim.animation import Bone, Rig, smooth_weights_along_axis, time_scaled
from skinsim.integrators import IntegratorName
from skinsim.mesh import capsule_tets
from skinsim.model import FleshModel
from skinsim.model.flesh_p2 import FleshP2Model
from skinsim.params import check_speed
from skinsim.simulate import Scene

MATERIALS = {
    "biphasic": mat.Biphasic,
    "corotated": mat.CorotatedLinear,
    "snh": mat.StableNeoHookean,
    "biphasic_snh": mat.BiphasicStableNeoHookean,
}


@dataclass(frozen=True)
class Params:
    frames: int = 36
    fps: float = 24.0
    resolution: Literal["coarse", "default", "fine"] = "default"
    radius: float = 0.06
    length: float = 0.5
    bone_radius: float = 0.02
    material: Literal["biphasic", "corotated", "snh", "biphasic_snh"] = "biphasic"
    youngs_modulus: float = 3.0e4
    poisson_ratio: float = 0.4
    density: float = 1000.0
    stiffening: float = 10.0
    stretch_threshold: float = mat.STRETCH_THRESHOLD
    tau: float = 0.0
    damping_alpha: float = 0.0
    damping_beta: float = 0.0
    swing: float = 0.8
    flex: float = 1.2
    motion_time: float = 0.35
    speed: float = 1.0
    integrator: IntegratorName = "hybrid"
    assembler: Literal["fused", "skfem"] = "fused"
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    element: Literal["p1", "p2"] = "p1"


REFINE = {"coarse": 1, "default": 2, "fine": 3}


def _rotz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rig(points: np.ndarray, p: Params) -> Rig:
    """Two bones along x: the upper arm swings about the shoulder, the forearm flexes at the elbow."""
    half = p.length / 2
    T = p.motion_time
    times = np.array([0.0, 0.15 * T, T, 1.3 * T])
    shoulder = [0.0, 0.0, p.swing, p.swing]
    elbow = [0.0, 0.0, p.flex, p.flex]
    upper = Bone(
        "upper",
        times,
        rotations=np.stack([_rotz(a) for a in shoulder]),
        translations=np.tile([-half, 0.0, 0.0], (4, 1)),
    )
    lower = Bone(
        "lower",
        times,
        rotations=np.stack([_rotz(a) for a in elbow]),
        translations=np.tile([half, 0.0, 0.0], (4, 1)),
        parent="upper",
    )
    weights = smooth_weights_along_axis(points, [0.0], 0, blend_width=0.3 * p.length)
    return Rig([upper, lower], weights, points)


def build(params: Params = Params(), material: mat.Material | None = None) -> Scene:
    """The scene; ``material`` replaces the one ``params.material`` names (a user's model, say)."""
    p = params
    if p.material not in MATERIALS:
        raise ValueError(f"material: expected one of {sorted(MATERIALS)}, got {p.material!r}")
    if p.resolution not in REFINE:
        raise ValueError(f"resolution: expected one of {sorted(REFINE)}, got {p.resolution!r}")
    check_speed(p.speed)
    mesh = capsule_tets(radius=p.radius, length=p.length, axis="x", refine=REFINE[p.resolution])
    X = mesh.p
    kw = dict(youngs_modulus=p.youngs_modulus, poisson_ratio=p.poisson_ratio, density=p.density)
    if p.material in ("biphasic", "biphasic_snh"):
        kw.update(stiffening=p.stiffening, stretch_threshold=p.stretch_threshold)
    if material is None:
        material = MATERIALS[p.material](**kw)
    r = np.hypot(X[1], X[2])
    kinematic = (r <= p.bone_radius + 1e-9) & (np.abs(X[0]) <= p.length / 2)
    animation = rig(X, p)
    if p.speed != 1.0:
        animation = time_scaled(animation, p.speed)
    if p.element not in ("p1", "p2"):
        raise ValueError(f"element: expected 'p1' or 'p2', got {p.element!r}")
    flesh_kw = dict(
        points=X,
        tets=mesh.t,
        materials=material,
        animation=animation,
        kinematic=kinematic,
        tau=p.tau,
        damping_alpha=p.damping_alpha,
        damping_beta=p.damping_beta,
    )
    # P2 (kinematic edge nodes: those between two bone vertices) runs on scikit-fem's assembly only
    flesh = FleshP2Model(**flesh_kw) if p.element == "p2" else FleshModel(**flesh_kw, assembly=p.assembler)
    return Scene(
        name="jiggle_limb",
        fps=p.fps,
        frames=p.frames,
        flesh=flesh,
        integrator=p.integrator,
        gravity=p.gravity,
        params=p,
        meta={"view": "top", "zoom": 0.65},
    )  # the swing is about z


def check(scene, frames) -> dict:
    """Physical invariants: no NaN, no inverted tet, the bone cores follow the animation exactly.

    ``frames`` are the run's frames in order (a frame rebuilt without its states, after a resume
    from a USD cache, is checked on its statistics only).
    """
    stats = [f.stats["flesh"] for f in frames]
    assert not any(s["nan"] for s in stats), "NaN in the flesh"
    assert min(s["min_J"] for s in stats) > 0, "an element inverted"
    nodes = scene.flesh.kinematic_nodes
    assert nodes.size, "no kinematic nodes: the bones carry nothing"
    error = 0.0
    for f in frames:
        if f.flesh is None:
            continue
        x_anim = f.flesh_control.x_anim if f.flesh_control is not None else scene.flesh.animation.positions(f.t)
        error = max(error, float(np.abs(f.flesh.x[:, nodes] - x_anim[:, nodes]).max()))
    # "exactly": the attachment sets x = x_anim; allow only round-off of the substep times.
    tolerance = 1e-12 * scene.params.length
    assert error <= tolerance, f"kinematic nodes are {error:.3g} m off the animation (> {tolerance:.3g} m)"
    return {"max_ballistic_energy": max(s["ballistic_energy"] for s in stats), "attachment_error": error}
