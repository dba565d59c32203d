"""Your own material: an exponential (Fung-type) flesh written in principal stretches, run on the skfem path.

What it shows
    A new hyperelastic model is a frozen dataclass that gives the per-stretch energy ``f`` and the
    volumetric energy ``g`` with their first two derivatives; :class:`~skinsim.materials.Material`
    turns them into ``Ψ(F)``, ``P``, the (projected) tangent and the wave modulus. The fused
    assembler does not compile it (it says so in one line and runs it on its numpy backend); the
    scikit-fem assembler (``assembler="skfem"``) assembles the forms of :mod:`skinsim.forms` for it
    as for any material. The scene is the jiggle limb with this flesh (docs/tutorials/your_material.md).

The maths
    ``Ψ(σ) = Σ μ/b (exp(b (σi − 1)²) − 1) + λ/2 (J − 1)²``: the co-rotated model at small strain
    (``f'' = 2μ`` at σ = 1), stiffening exponentially with the strain at a rate set by ``b``.

Symbols
    ====================  ==============================================  ======
    ``youngs_modulus``    small-strain Young's modulus                    Pa
    ``poisson_ratio``     small-strain Poisson ratio                      1
    ``exponent``          ``b``, the exponential stiffening rate           1
    ====================  ==============================================  ======
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from skinsim.integrators import IntegratorName
from skinsim.materials import Material, MaterialError
from skinsim.simulate import Scene

from . import jiggle_limb


@dataclass(frozen=True)
class FungType(Material):
    """``Ψ(σ) = Σ μ/b (exp(b (σi − 1)²) − 1) + λ/2 (J − 1)²`` (Pa), ``μ, λ`` from ``(E, ν)``."""

    youngs_modulus: float
    poisson_ratio: float
    density: float = 1000.0
    exponent: float = 5.0

    def _check_parameters(self):
        if not (np.isfinite(self.exponent) and self.exponent > 0):
            raise MaterialError(f"FungType: exponent must be > 0, got {self.exponent!r}")

    def _f(self, s):
        return self.mu / self.exponent * np.expm1(self.exponent * (s - 1.0) ** 2)

    def _df(self, s):
        return 2.0 * self.mu * (s - 1.0) * np.exp(self.exponent * (s - 1.0) ** 2)

    def _d2f(self, s):
        e = self.exponent * (s - 1.0) ** 2
        return 2.0 * self.mu * np.exp(e) * (1.0 + 2.0 * e)

    def _g(self, J):
        return 0.5 * self.lam * (J - 1.0) ** 2

    def _dg(self, J):
        return self.lam * (J - 1.0)

    def _d2g(self, J):
        return np.full_like(J, self.lam)


@dataclass(frozen=True)
class Params:
    frames: int = 24
    fps: float = 24.0
    resolution: Literal["coarse", "default", "fine"] = "coarse"
    youngs_modulus: float = 3.0e4
    poisson_ratio: float = 0.4
    exponent: float = 5.0
    length: float = 0.5
    integrator: IntegratorName = "hybrid"
    assembler: Literal["fused", "skfem"] = "skfem"


def build(params: Params = Params()) -> Scene:
    """The jiggle limb (``cases/tutorial/jiggle_limb.py``) with a :class:`FungType` flesh."""
    p = params
    limb = jiggle_limb.Params(
        frames=p.frames,
        fps=p.fps,
        resolution=p.resolution,
        length=p.length,
        integrator=p.integrator,
        assembler=p.assembler,
    )
    material = FungType(youngs_modulus=p.youngs_modulus, poisson_ratio=p.poisson_ratio, exponent=p.exponent)
    scene = jiggle_limb.build(limb, material=material)
    scene.name, scene.params = "your_material", p
    return scene


check = jiggle_limb.check  # the limb's invariants (no NaN, no inversion, the bones on the animation)
