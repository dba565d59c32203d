"""Plucked limb: the jiggling limb's flesh released from its lowest vibration mode (known answer).

What it shows
    Flesh only: the limb of ``jiggle_limb`` with its bones held still vibrating freely in one mode,
    so each integrator's phase and amplitude errors can be read against the right answer for this
    mesh. What it measures is the time integration alone.

The maths
    The limb of ``jiggle_limb`` with its bones held still (static animation, no retargeting:
    ``tau = inf``) starts displaced by ``a φ`` and at rest, ``φ`` the mode ``mode`` of the
    generalized eigenproblem ``K φ = ω² M φ`` on the free nodes (``K`` the tangent stiffness at
    rest, ``M`` the lumped mass: the model's own; zero-frequency modes, such as the spin of the
    flesh about a bone core whose nodes lie on a line, are skipped). In the soft phase at small
    amplitude the semi-discrete equations ``M ẍ + f(x) = 0`` are linear to ``O(a / h)``, so the
    exact answer is ``x(t) = X + a φ cos(ω t)``, and the ballistic (here: total) energy is
    conserved, ``E = ½ a² ω² φᵀ M φ``.

Symbols
    ====================  =========================================  ======
    ``radius``            flesh radius                               m
    ``length``            limb length                                m
    ``bone_radius``       radius of the kinematic bone core          m
    ``youngs_modulus``    soft-phase Young's modulus                 Pa
    ``poisson_ratio``     soft-phase Poisson ratio                   1
    ``stiffening``        μb / μ and κb / λ of the stiff phase       1
    ``amplitude``         largest nodal displacement ``a max|φ|``    m
    ``mode``              which mode (0 the lowest non-zero one)     1
    ====================  =========================================  ======
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from skinsim.animation import Static
from skinsim.cases.tutorial import jiggle_limb
from skinsim.integrators import IntegratorName
from skinsim.materials import STRETCH_THRESHOLD
from skinsim.mesh import capsule_tets
from skinsim.model import FleshModel
from skinsim.simulate import Scene

__all__ = ["Params", "build", "exact", "exact_offset", "check", "lowest_mode", "PluckedFlesh"]


@dataclass(frozen=True)
class Params:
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
    integrator: IntegratorName = "hybrid"


class PluckedFlesh(FleshModel):
    """A flesh whose initial state is displaced by ``offset`` (3, N) m, at rest."""

    offset = None

    def initial_state(self, t0: float = 0.0):
        state = super().initial_state(t0)
        if self.offset is not None:
            state.x = state.x + self.offset
        return state


def build(params: Params = Params()) -> Scene:
    p = params
    if p.amplitude <= 0:
        raise ValueError(f"amplitude: must be > 0 (m), got {p.amplitude}")
    mesh = capsule_tets(radius=p.radius, length=p.length, axis="x", refine=jiggle_limb.REFINE[p.resolution])
    X = mesh.p
    kw = dict(youngs_modulus=p.youngs_modulus, poisson_ratio=p.poisson_ratio, density=p.density)
    if p.material in ("biphasic", "biphasic_snh"):
        kw.update(stiffening=p.stiffening, stretch_threshold=p.stretch_threshold)
    material = jiggle_limb.MATERIALS[p.material](**kw)
    r = np.hypot(X[1], X[2])
    kinematic = (r <= p.bone_radius + 1e-9) & (np.abs(X[0]) <= p.length / 2)
    flesh = PluckedFlesh(
        points=X, tets=mesh.t, materials=material, animation=Static(X), kinematic=kinematic, tau=math.inf
    )
    omega, shape = lowest_mode(flesh, p.mode)
    shape = shape * (p.amplitude / np.abs(shape).max())
    flesh.offset = shape
    energy = 0.5 * omega**2 * float(np.sum(flesh.mass * np.einsum("in,in->n", shape, shape)))
    return Scene(
        name="plucked_limb",
        fps=p.fps,
        frames=p.frames,
        flesh=flesh,
        integrator=p.integrator,
        params=p,
        meta={"view": "top", "omega": omega, "shape": shape, "energy": energy},
    )


def lowest_mode(flesh, mode: int) -> tuple[float, np.ndarray]:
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
    values, vectors = eigsh(
        Kf.tocsc(), k=mode + 4, M=Mf.tocsc(), sigma=-1.0, which="LM", v0=np.linspace(1.0, 2.0, Kf.shape[0])
    )
    scale = float(np.max(Kf.diagonal() / m[free]))
    order = [i for i in np.argsort(values) if values[i] > 1e-9 * scale]
    u = np.zeros(free.size)
    phi = vectors[:, order[mode]]
    u[free] = phi * np.sign(phi[np.argmax(np.abs(phi))])
    return float(math.sqrt(values[order[mode]])), asm.from_dofs(u)


def exact(scene, t: float) -> np.ndarray:
    """Node positions (3, N) at ``t``, m: ``X + a φ cos(ω t)``."""
    return scene.flesh.points + scene.meta["shape"] * math.cos(scene.meta["omega"] * t)


def exact_offset(scene, times) -> float:
    """The largest displacement from the (still) animation over ``times``, m: ``max|a φ| max|cos ω t|``."""
    return float(np.abs(scene.meta["shape"]).max() * max(abs(math.cos(scene.meta["omega"] * t)) for t in times))


def check(scene, frames) -> dict:
    """No NaN; the frames close to the exact answer (max error below twice the amplitude)."""
    stats = [f.stats["flesh"] for f in frames]
    assert not any(s["nan"] for s in stats), "NaN in the flesh"
    error = max(float(np.abs(f.flesh.x - exact(scene, f.t)).max()) for f in frames if f.flesh is not None)
    a = scene.params.amplitude
    assert error < 2 * a, f"max error {error:.3g} m above twice the amplitude {a:.3g} m"
    return {
        "max_error": error,
        "omega": scene.meta["omega"],
        "energy_exact": scene.meta["energy"],
        "energy_last": stats[-1]["ballistic_energy"],
    }
