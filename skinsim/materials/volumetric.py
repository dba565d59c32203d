"""Volumetric (tet) models on a 3×3 ``F``: co-rotated, Stable Neo-Hookean, and their biphasic forms.

Each is a frozen dataclass of user parameters (SI units) combining phases of
:mod:`skinsim.materials.phases` with :class:`~skinsim.materials.base.Material`.
"""

from dataclasses import dataclass

from .base import STIFFENING, STRETCH_THRESHOLD, TRANSITION_WIDTH, VOLUME_THRESHOLD, Material
from .phases import _CorotatedPhase, _StableNeoHookeanPhase, _StiffPhase


# -------------------------------------------------------------------- models
@dataclass(frozen=True)
class CorotatedLinear(_CorotatedPhase, Material):
    """Fixed co-rotated elasticity (Stomakhin et al. 2012), single phase: the baseline.

    ``Ψ(σ) = μ Σ (σi − 1)² + λ/2 (J − 1)²``

    Parameters
    ----------
    youngs_modulus : float
        Young's modulus ``E`` (Pa), > 0.
    poisson_ratio : float
        Poisson's ratio ``nu``, in (−1, 0.5). ``μ, λ`` from :func:`lame`.
    density : float
        Mass density (kg/m³), > 0.
    """

    youngs_modulus: float
    poisson_ratio: float
    density: float = 1000.0


@dataclass(frozen=True)
class Biphasic(_StiffPhase, _CorotatedPhase, Material):
    """Biphasic (two stiffness phases) co-rotated flesh, C² in the stretches (docs/design.md 2.2).

    ``Ψ(σ) = μ Σ (σi − 1)² + λ/2 (J − 1)² + μb Σ h(|σi − 1| − εc) + κb h(|J − 1| − jc)``

    with :func:`hinge` ``h`` of width ``w``. Below the thresholds it is :class:`CorotatedLinear`;
    past them the stretch modulus rises from ``2μ`` to ``2(μ + μb)`` across ``εc < |σ − 1| < εc + w``.

    Parameters
    ----------
    youngs_modulus : float
        Soft-phase Young's modulus (Pa), > 0.
    poisson_ratio : float
        Soft-phase Poisson's ratio, in (−1, 0.5).
    density : float
        Mass density (kg/m³), > 0.
    stiffening : float
        ``μb / μ`` (dimensionless), ≥ 0.
    volume_stiffening : float or None
        ``κb / λ`` (dimensionless), ≥ 0; ``None`` uses ``stiffening``.
    stretch_threshold : float
        ``εc``, principal strain where the stiff phase starts, ≥ 0.
    volume_threshold : float
        ``jc``, volume strain ``|J − 1|`` where the volumetric stiff phase starts, ≥ 0.
    transition_width : float
        ``w`` (strain), > 0; ``w → 0`` is the sharp two-phase model.
    """

    youngs_modulus: float
    poisson_ratio: float
    density: float = 1000.0
    stiffening: float = STIFFENING
    volume_stiffening: float | None = None
    stretch_threshold: float = STRETCH_THRESHOLD
    volume_threshold: float = VOLUME_THRESHOLD
    transition_width: float = TRANSITION_WIDTH


@dataclass(frozen=True)
class StableNeoHookean(_StableNeoHookeanPhase, Material):
    """Stable Neo-Hookean (Smith, de Goes, Kim 2018), single phase.

    ``Ψ = μ/2 (I_C − 3) + λ'/2 (J − α)² − λ'/2 (1 − α)²``, ``I_C = Σ σi²``, ``λ' = λ + μ``,
    ``α = 1 + μ/λ'``. The constant ``−λ'/2 (1 − α)²`` only shifts the energy so that ``Ψ(I) = 0``; it
    changes no force. ``μ, λ`` (from ``E, nu``) are the small-strain Lamé parameters: the tangent at
    rest is the linear elasticity tensor with them.

    Parameters
    ----------
    youngs_modulus : float
        Young's modulus (Pa), > 0.
    poisson_ratio : float
        Poisson's ratio, in (−1, 0.5).
    density : float
        Mass density (kg/m³), > 0.
    """

    youngs_modulus: float
    poisson_ratio: float
    density: float = 1000.0


@dataclass(frozen=True)
class BiphasicStableNeoHookean(_StiffPhase, _StableNeoHookeanPhase, Material):
    """Biphasic Stable Neo-Hookean: the SNH soft phase with the stiff phase of :class:`Biphasic`.

    ``Ψ = μ/2 (I_C − 3) + λ'/2 ((J − α)² − (1 − α)²) + μb Σ h(|σi − 1| − εc) + κb h(|J − 1| − jc)``

    ``μb = stiffening μ``, ``κb = volume_stiffening λ`` (the Lamé ``λ``, not ``λ'``). Parameters
    and units as :class:`Biphasic`.
    """

    youngs_modulus: float
    poisson_ratio: float
    density: float = 1000.0
    stiffening: float = STIFFENING
    volume_stiffening: float | None = None
    stretch_threshold: float = STRETCH_THRESHOLD
    volume_threshold: float = VOLUME_THRESHOLD
    transition_width: float = TRANSITION_WIDTH
