"""Sliding skin: a forearm's skin slides over a surface that twists and bulges under it.

What it shows
    Skin only, tracking an animated surface directly (no flesh simulation). The target is a
    forearm-like cylinder: its wrist end twists relative to the elbow end (pronation), and a muscle
    bulge swells in the middle, then both relax, once per period. The skin is its own, finer triangle
    mesh. It keeps the profile of the target exactly (stiff normal tracking) but slides over it loosely
    (soft tangential tracking toward each vertex's home point), so the twist reaches the skin late and
    softened; a biphasic membrane keeps the stretch of the sliding sheet within its threshold band. The
    rest metric of every skin triangle relaxes toward the pattern of the target (time constant ``tau``).

The maths
    Each skin vertex (mass ``m``, position ``x``, velocity ``v``) is bound to its closest point ``p`` on
    the target (a triangle id and barycentrics; updated every substep among the triangles within
    ``rings`` rings of the current one, so it never jumps across a fold) with the target's Phong normal
    ``n`` there, and keeps a fixed home point ``a`` (its binding in the rest pose). Two independent
    forces act on it:

    - normal, stiff:      ``f_n = −k_n m (n·(x − p)) n − c_n m (n·(v − v_p)) n``
    - tangential, soft:   ``f_t = −k_t m T (x − a) − c_t m T (v − v_a)``,  ``T = I − n nᵀ``

    The target is kinematic within a skin substep, so backward Euler for each force alone,
    ``m (v⁺ − v) = dt f(x + dt v⁺, v⁺)``, involves only that vertex and only the components along
    ``n`` (normal pass) or in ``T`` (tangential pass). It is a scalar equation per component with the
    closed form (per unit mass)::

        n·v⁺ = [n·v − dt k_n n·(x − p⁺) + dt c_n n·v_p] / (1 + dt c_n + dt² k_n)

    and the same with ``T``, ``a⁺``, ``k_t``, ``c_t``. No linear system is assembled or solved: the
    normal pass, then the tangential pass, are two vectorized per-vertex updates, unconditionally
    stable for any stiffness (an explicit update would need ``dt < 2 / sqrt(k_n)``). The membrane
    (explicit elastic forces, adaptive substeps) comes before them; rest retargeting
    ``G ← G + α (G* − G)``, ``α = 1 − exp(−dt/τ)``, with ``G*`` the metric of the home points, and
    rebinding after (docs/skin.md).

    Target motion, for a rest point ``(x, r cos φ, r sin φ)`` with ``s(t) = (1 − cos 2π f t) / 2``,
    ``f = speed`` (1/s): twist ``ψ = twist · s(t) · (x − x₀)/L`` about the axis, bulge
    ``r ← r (1 + bulge · s(t) · exp(−((x − x_c)/σ)²))``.

Symbols
    =====================  ===================================================  ========
    ``radius``             forearm radius                                       m
    ``length``             forearm length (along x)                             m
    ``resolution``         coarse | default | fine (skin twice as fine as target)
    ``material``           ``biphasic`` (MembraneBiphasic) | ``corotated``
    ``youngs_modulus``     soft-phase Young's modulus of the sheet              Pa
    ``poisson_ratio``      soft-phase Poisson ratio                             1
    ``thickness``          sheet thickness                                      m
    ``density``            sheet density (areal density = density·thickness)    kg/m³
    ``stiffening``         μb / μ of the stiff phase                            1
    ``stretch_threshold``  εc: stretch past which the stiff phase starts        1
    ``k_n``, ``k_t``       normal / tangential stiffness per unit mass          1/s²
    ``c_n``, ``c_t``       normal / tangential damping per unit mass            1/s
    ``tau``                rest-metric retargeting time constant                s
    ``rings``              k of the k-ring local rebinding                      1
    ``rebind_tolerance``   lazy rebinding: in-plane drift allowed, per √(2A)    1
    ``twist``              wrist twist amplitude relative to the elbow          rad
    ``bulge``              relative radius increase at the bulge's centre       1
    ``speed``              cycles of twist-and-relax per second                 1/s
    ``bending_stiffness``  flexural rigidity D of the optional hinge bending    N·m
                           (0: off; docs/skin.md, "Bending")
    ``integrator``         hybrid | implicit | explicit
    =====================  ===================================================  ========
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skinsim.animation import Procedural
from skinsim.materials import STRETCH_THRESHOLD, MembraneBiphasic, MembraneCorotatedLinear
from skinsim.mesh import cylinder_surface
from skinsim.model import SkinModel
from skinsim.params import check_speed
from skinsim.simulate import Scene

#: (target rings around, target segments along); the skin has twice as many of each
RESOLUTION = {"coarse": (12, 10), "default": (16, 14), "fine": (24, 20)}
MATERIALS = ("biphasic", "corotated")


@dataclass(frozen=True)
class Params:
    frames: int = 48
    fps: float = 24.0
    resolution: str = "default"  # coarse | default | fine
    radius: float = 0.04
    length: float = 0.3
    material: str = "biphasic"
    youngs_modulus: float = 2.0e4
    poisson_ratio: float = 0.3
    thickness: float = 1.0e-3
    density: float = 1000.0
    stiffening: float = 20.0
    stretch_threshold: float = STRETCH_THRESHOLD
    transition_width: float = 0.05
    k_n: float = 1.0e6
    k_t: float = 30.0
    c_n: float = 2.0e3
    c_t: float = 5.0
    tau: float = 0.3
    rings: int = 2
    rebind_tolerance: float = 0.01
    twist: float = 0.8
    bulge: float = 0.15
    speed: float = 1.0
    bending_stiffness: float = 0.0
    integrator: str = "hybrid"
    assembler: str = "fused"  # fused | skfem


def target_motion(points: np.ndarray, p: Params) -> Procedural:
    """The twisting, bulging forearm surface: positions and exact velocities of the target vertices."""
    x, y, z = points
    x0 = x.min()
    axial = (x - x0) / p.length  # 0 at the elbow, 1 at the wrist
    hump = np.exp(-(((x - (x0 + 0.45 * p.length)) / (0.2 * p.length)) ** 2))
    omega = 2.0 * np.pi * p.speed

    def s(t):
        return 0.5 * (1.0 - np.cos(omega * t)), 0.5 * omega * np.sin(omega * t)

    def positions(t):
        si, _ = s(t)
        psi, scale = p.twist * si * axial, 1.0 + p.bulge * si * hump
        c, sn = np.cos(psi), np.sin(psi)
        return np.vstack([x, scale * (c * y - sn * z), scale * (sn * y + c * z)])

    def velocities(t):
        si, dsi = s(t)
        psi, scale = p.twist * si * axial, 1.0 + p.bulge * si * hump
        dpsi, dscale = p.twist * dsi * axial, p.bulge * dsi * hump
        c, sn = np.cos(psi), np.sin(psi)
        ry, rz = c * y - sn * z, sn * y + c * z
        return np.vstack([np.zeros_like(x), dscale * ry - scale * dpsi * rz, dscale * rz + scale * dpsi * ry])

    return Procedural(positions, rest_positions=points, velocity=velocities)


def material(p: Params):
    if p.material not in MATERIALS:
        raise ValueError(f"material: expected one of {list(MATERIALS)}, got {p.material!r}")
    soft = dict(
        youngs_modulus=p.youngs_modulus, poisson_ratio=p.poisson_ratio, thickness=p.thickness, density=p.density
    )
    if p.material == "corotated":
        return MembraneCorotatedLinear(**soft)
    return MembraneBiphasic(
        **soft,
        stiffening=p.stiffening,
        stretch_threshold=p.stretch_threshold,
        volume_threshold=p.stretch_threshold,
        transition_width=p.transition_width,
    )


def build(params: Params = Params()) -> Scene:
    p = params
    if p.resolution not in RESOLUTION:
        raise ValueError(f"resolution: expected one of {sorted(RESOLUTION)}, got {p.resolution!r}")
    check_speed(p.speed)
    around, along = RESOLUTION[p.resolution]
    target = cylinder_surface(p.radius, p.length, n_around=around, n_along=along, axis="x")
    skin = cylinder_surface(p.radius, p.length, n_around=2 * around, n_along=2 * along, axis="x")
    model = SkinModel(
        points=skin.points,
        triangles=skin.triangles,
        materials=material(p),
        target_triangles=target.triangles,
        target_rest=target.points,
        normal_stiffness=p.k_n,
        tangential_stiffness=p.k_t,
        normal_damping=p.c_n,
        tangential_damping=p.c_t,
        tau=p.tau,
        rings=p.rings,
        rebind_tolerance=p.rebind_tolerance,
        bending_stiffness=p.bending_stiffness,
        assembly=p.assembler,
    )
    edge = min(2.0 * np.pi * p.radius / around, p.length / along)
    return Scene(
        name="skin_slide",
        fps=p.fps,
        frames=p.frames,
        skin=model,
        skin_target=target_motion(target.points, p),
        integrator=p.integrator,
        params=p,
        meta={"view": "front", "target_edge": edge},
    )


def check(scene: Scene, frames) -> dict:
    """Physical invariants of a run: no NaN, no skin triangle flipped against the target, the skin on the
    target (normal offset ≤ 2% of a target edge), stretch bounded (biphasic: within its band)."""
    stats = [f.stats["skin"] for f in frames]
    assert not any(s["nan"] for s in stats), "NaN in the skin"
    inverted = max(s["inverted_elements"] for s in stats)
    assert inverted == 0, f"{inverted} skin triangles flipped against the target normal"
    edge = scene.meta["target_edge"]
    offset = max(s["normal_offset_max"] for s in stats)
    assert offset <= 0.02 * edge, f"skin off the target by {offset:.3g} m (> 2% of the target edge {edge:.3g} m)"
    stretch = max(s["max_stretch"] for s in stats)
    p = scene.params
    limit = (1.0 + p.stretch_threshold + p.transition_width + 0.05) if p.material == "biphasic" else 1.5
    assert stretch <= limit, f"max stretch {stretch:.3f} above {limit:.3f}"
    return {
        "normal_offset_max": offset,
        "normal_offset_relative": offset / edge,
        "sliding_max": max(s["sliding_max"] for s in stats),
        "max_stretch": stretch,
        "min_stretch": min(s["min_stretch"] for s in stats),
        "substeps": sum(s["substeps"] for s in stats),
    }
