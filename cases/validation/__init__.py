"""Analytic validation cases (docs/design.md 2.7): homogeneous deformations solved through the forms.

Each case module (:mod:`.stretch` uniaxial stress, :mod:`.confined` confined uniaxial strain,
:mod:`.shear` simple shear, :mod:`.membrane` membrane uniaxial/equibiaxial) has a docstring with the
maths and a symbol table, a frozen ``Params`` dataclass, ``build(params)`` (the specimen),
``exact(params, loads)`` (the closed form), ``run(params)`` (the FEM sweep, returning a checked
:class:`skinsim.validation.Result`) and ``check(result)``. :mod:`.specimen` holds what they share.

:data:`CASES` is the registry that ``skinsim validate`` runs: name → :class:`Case`. Every sweep
crosses the stiff-phase thresholds ``εc``, ``εc + w`` (and ``jc``, ``jc + w`` where ``κb > 0``) in
stretch and in compression. Importing this package runs nothing.

:data:`STUDIES` are the convergence studies against a converged reference (:mod:`.cantilever`: a
nonlinear cantilever under its own weight, P1 and P2, Richardson and GCI): minutes, not seconds, so
``skinsim validate`` runs them by name (``skinsim validate cantilever``) or with ``--all``, and each
module draws its own chart (``write_chart(result, path)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType

from . import cantilever, confined, membrane, shear, stretch

__all__ = ["Case", "CASES", "STUDIES"]


@dataclass(frozen=True)
class Case:
    """A registered validation test: a case module with its parameters.

    Attributes
    ----------
    module : module
        The case module (``Params``, ``build``, ``exact``, ``run``, ``check``).
    params : dataclass
        Its frozen ``Params``.
    summary : str
        One line for ``skinsim validate --list`` and the report.
    """

    module: ModuleType
    params: object
    summary: str

    def run(self, name: str):
        """Run the case; a checked :class:`skinsim.validation.Result` named ``name``."""
        return self.module.run(self.params, name=name, title=self.summary)


# Soft-phase moduli: μ = 1 kPa, λ = 1.5 kPa (Poisson 0.3) where λ > 0; membranes μ = 10 N/m.
_MU, _LAM = 1000.0, 1500.0

CASES: dict[str, Case] = {
    "uniaxial_biphasic": Case(
        stretch,
        stretch.Params(material="Biphasic", lam=0.0),
        "uniaxial stress, Biphasic, λ = κb = 0: t = 1, P11 = 2μe + μb sign(e) h'(|e| − εc)",
    ),
    "uniaxial_biphasic_poisson": Case(
        stretch,
        stretch.Params(material="Biphasic", lam=_LAM, volume_stiffening=1.0, volume_threshold=0.03),
        "uniaxial stress, Biphasic, λ > 0: t from ∂Ψ/∂σ2 = 0, P11 = ∂Ψ/∂σ1",
    ),
    "uniaxial_snh": Case(
        stretch,
        stretch.Params(material="StableNeoHookean", lam=_LAM),
        "uniaxial stress, StableNeoHookean, λ > 0: t from ∂Ψ/∂σ2 = 0",
    ),
    "uniaxial_snh_lambda0": Case(
        stretch,
        stretch.Params(material="StableNeoHookean", lam=0.0),
        "uniaxial stress, StableNeoHookean, λ = 0: t = √(2s − 1)/s (not 1)",
    ),
    "uniaxial_biphasic_snh": Case(
        stretch,
        stretch.Params(material="BiphasicStableNeoHookean", lam=_LAM, volume_stiffening=1.0, volume_threshold=0.03),
        "uniaxial stress, BiphasicStableNeoHookean, λ > 0: t from ∂Ψ/∂σ2 = 0",
    ),
    "confined_biphasic": Case(
        confined,
        confined.Params(material="Biphasic", lam=_LAM, volume_threshold=0.2),
        "confined uniaxial strain, Biphasic: P11 = f'(s) + g'(s), P22 = P33 = s g'(s)",
    ),
    "confined_biphasic_snh": Case(
        confined,
        confined.Params(material="BiphasicStableNeoHookean", lam=_LAM, volume_threshold=0.2),
        "confined uniaxial strain, BiphasicStableNeoHookean: P22 = P33 = μ + s g'(s)",
    ),
    "shear_snh": Case(
        shear,
        shear.Params(material="StableNeoHookean", lam=_LAM),
        "simple shear, StableNeoHookean: P12 = P21 = μγ, P11 = P22 = 0",
    ),
    "shear_biphasic": Case(
        shear, shear.Params(material="Biphasic", lam=_LAM), "simple shear, Biphasic: P from the 2×2 SVD of the shear"
    ),
    "shear_biphasic_snh": Case(
        shear,
        shear.Params(material="BiphasicStableNeoHookean", lam=_LAM),
        "simple shear, BiphasicStableNeoHookean: P from the 2×2 SVD of the shear",
    ),
    "membrane_uniaxial": Case(
        membrane, membrane.Params(loading="uniaxial", lam=0.0), "membrane uniaxial, MembraneBiphasic, λ = κb = 0: t = 1"
    ),
    "membrane_uniaxial_poisson": Case(
        membrane,
        membrane.Params(loading="uniaxial", lam=5.0, volume_threshold=0.05),
        "membrane uniaxial, MembraneBiphasic, λ > 0: t from ∂Ψ/∂σ2 = 0",
    ),
    "membrane_equibiaxial": Case(
        membrane,
        membrane.Params(loading="equibiaxial", lam=5.0, volume_threshold=0.2),
        "membrane equibiaxial, MembraneBiphasic: σ1 = σ2 = s, J = s²",
    ),
}


STUDIES: dict[str, Case] = {
    "cantilever": Case(
        cantilever,
        cantilever.Params(),
        "nonlinear cantilever (SNH, ν = 0.45) under its own weight, P1 and P2: Richardson tip deflection, GCI",
    ),
}
