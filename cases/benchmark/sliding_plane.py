"""Sliding plane: a flat skin over a flat target that slides and lifts under it (known answer).

What it shows
    Skin only: a square membrane tracking a wider plane that moves rigidly, so every vertex moves
    the same way and the answer is one damped forced oscillator per direction. What it measures:
    how each integrator's step treats the stiff normal binding and the soft, lagging slide.

The maths
    The target plane (z = 0, wider than the skin) moves rigidly, ``d(t) = (slide, 0, lift)
    sin(Ω t)``, ``Ω = 2π frequency``; the skin starts at rest on it. Every skin vertex then
    moves the same way, so the membrane is never strained and each vertex's offset from its
    target point ``e = x − X − d`` obeys, per component, the tracking force's own equation (per
    unit mass; normal: ``k_n``, ``c_n``, along z; tangential: ``k_t``, ``c_t``, along x)::

        ë + c ė + k e = −d̈ = A Ω² sin Ω t,    e(0) = 0,  ė(0) = −A Ω

    whose solution is closed form (:func:`forced_offset`): the particular part ``A Ω² (B sin Ω t +
    C cos Ω t)``, ``B = (k − Ω²)/D``, ``C = −c Ω/D``, ``D = (k − Ω²)² + (c Ω)²``, plus the
    homogeneous part from ``exp(t [[0, 1], [−k, −c]])``.

Symbols
    ====================  =========================================  ======
    ``size``              side of the square skin                    m
    ``youngs_modulus``    membrane Young's modulus                   Pa
    ``poisson_ratio``     membrane Poisson ratio                     1
    ``thickness``         membrane thickness                         m
    ``k_n``, ``c_n``      normal tracking stiffness, damping         1/s², 1/s
    ``k_t``, ``c_t``      tangential tracking stiffness, damping     1/s², 1/s
    ``tau``               rest retargeting time constant             s
    ``slide``, ``lift``   amplitudes of the target's motion (x, z)   m
    ``frequency``         frequency of the target's motion           1/s
    ====================  =========================================  ======
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from skinsim.animation import Procedural
from skinsim.integrators import IntegratorName
from skinsim.materials import MembraneBiphasic
from skinsim.mesh import triangle_strip
from skinsim.model import SkinModel
from skinsim.simulate import Scene

__all__ = ["Params", "build", "exact", "exact_offset", "check", "forced_offset", "RESOLUTION"]


@dataclass(frozen=True)
class Params:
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
    integrator: IntegratorName = "hybrid"


#: skin quads per side (the target: a plane three times as wide, 6 quads per side)
RESOLUTION = {"coarse": 12, "default": 24, "fine": 48}


def build(params: Params = Params()) -> Scene:
    p = params
    n = RESOLUTION[p.resolution]
    L = p.size
    skin = triangle_strip(L, L, n, n, origin=(-L / 2, -L / 2, 0.0))
    target = triangle_strip(3 * L, 3 * L, 6, 6, origin=(-1.5 * L, -1.5 * L, 0.0))
    model = SkinModel(
        points=skin.points,
        triangles=skin.triangles,
        materials=MembraneBiphasic(
            youngs_modulus=p.youngs_modulus, poisson_ratio=p.poisson_ratio, thickness=p.thickness, density=p.density
        ),
        target_triangles=target.triangles,
        target_rest=target.points,
        normal_stiffness=p.k_n,
        tangential_stiffness=p.k_t,
        normal_damping=p.c_n,
        tangential_damping=p.c_t,
        tau=p.tau,
        max_binding_distance=math.inf,
    )
    P0 = target.points
    amplitude = np.array([[p.slide], [0.0], [p.lift]])
    omega = 2 * math.pi * p.frequency
    motion = Procedural(
        lambda t: P0 + amplitude * math.sin(omega * t),
        rest_positions=P0,
        velocity=lambda t: np.broadcast_to(amplitude * omega * math.cos(omega * t), P0.shape).copy(),
    )
    return Scene(
        name="sliding_plane",
        fps=p.fps,
        frames=p.frames,
        skin=model,
        skin_target=motion,
        integrator=p.integrator,
        params=p,
        meta={"view": "iso"},
    )


def forced_offset(A: float, omega: float, k: float, c: float, t: float) -> float:
    """``e(t)`` of ``ë + c ė + k e = A Ω² sin Ω t``, ``e(0) = 0``, ``ė(0) = −A Ω`` (closed form)."""
    from scipy.linalg import expm

    D = (k - omega**2) ** 2 + (c * omega) ** 2
    B, C = (k - omega**2) / D, -c * omega / D
    scale = A * omega**2
    particular = scale * (B * math.sin(omega * t) + C * math.cos(omega * t))
    y0 = np.array([-scale * C, -A * omega - scale * B * omega])
    homogeneous = expm(np.array([[0.0, 1.0], [-k, -c]]) * t) @ y0
    return particular + float(homogeneous[0])


def exact(scene, t: float) -> np.ndarray:
    """Skin vertex positions (3, N) at ``t``, m: ``X + d(t) + e(t)``."""
    p = scene.params
    omega = 2 * math.pi * p.frequency
    shift = np.zeros(3)
    for axis, A, k, c in ((0, p.slide, p.k_t, p.c_t), (2, p.lift, p.k_n, p.c_n)):
        shift[axis] = A * math.sin(omega * t) + forced_offset(A, omega, k, c, t)
    return scene.skin.points + shift[:, None]


def exact_offset(scene, times) -> float:
    """The largest normal tracking offset ``|e_z|`` over ``times``, m."""
    p = scene.params
    omega = 2 * math.pi * p.frequency
    return max(abs(forced_offset(p.lift, omega, p.k_n, p.c_n, t)) for t in times)


def check(scene, frames) -> dict:
    """No NaN; the frames close to the exact answer (max error below the slide amplitude)."""
    stats = [f.stats["skin"] for f in frames]
    assert not any(s["nan"] for s in stats), "NaN in the skin"
    error = max(float(np.abs(f.skin.x - exact(scene, f.t)).max()) for f in frames if f.skin is not None)
    assert error < scene.params.slide, f"max error {error:.3g} m above the slide"
    return {"max_error": error}
