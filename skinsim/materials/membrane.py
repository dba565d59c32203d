"""Membrane (skin) models on a 3×2 ``F``: co-rotated and biphasic co-rotated, per unit rest area.

:class:`_Membrane` gives the membrane's dimension, plane-stress Lamé parameters times the thickness
(N/m) and areal density; the models combine it with the phases of :mod:`skinsim.materials.phases`.
"""

from dataclasses import dataclass
from math import isfinite
from typing import ClassVar

from .base import (
    STIFFENING,
    STRETCH_THRESHOLD,
    TRANSITION_WIDTH,
    VOLUME_THRESHOLD,
    Material,
    MaterialError,
    lame_plane_stress,
)
from .phases import _CorotatedPhase, _StiffPhase


class _Membrane:
    """Membrane: 3×2 ``F``, two stretches, plane-stress Lamé parameters times the thickness."""

    dim: ClassVar[int] = 2

    @property
    def mu(self):
        """Membrane shear modulus ``thickness E / (2 (1 + nu))``, N/m."""
        return self.thickness * lame_plane_stress(self.youngs_modulus, self.poisson_ratio)[0]

    @property
    def lam(self):
        """Membrane (plane-stress) first Lamé parameter ``thickness E nu / (1 - nu²)``, N/m."""
        return self.thickness * lame_plane_stress(self.youngs_modulus, self.poisson_ratio)[1]

    @property
    def areal_density(self):
        """Mass per unit rest area ``density thickness``, kg/m²."""
        return self.density * self.thickness

    @classmethod
    def _young_from_lame(cls, mu, lam, kw):
        if "thickness" not in kw:
            raise MaterialError(f"{cls.__name__}.from_lame: thickness [m] is required")
        if not (isfinite(mu) and mu > 0):
            raise MaterialError(f"{cls.__name__}.from_lame: mu [N/m] must be > 0, got {mu!r}")
        if not (isfinite(lam) and -mu < lam < 2.0 * mu):
            raise MaterialError(
                f"{cls.__name__}.from_lame: lam [N/m] must be in (-mu, 2 mu) (plane-stress Poisson "
                f"ratio in (-1, 0.5)), got {lam!r}")
        thickness = float(kw["thickness"])
        if not (isfinite(thickness) and thickness > 0):
            raise MaterialError(f"{cls.__name__}: thickness [m] must be > 0, got {kw['thickness']!r}")
        nu = lam / (2.0 * mu + lam)
        return 2.0 * mu / thickness * (1.0 + nu), nu


@dataclass(frozen=True)
class MembraneCorotatedLinear(_Membrane, _CorotatedPhase, Material):
    """Co-rotated membrane (skin) on a 3×2 ``F``; energy per unit rest area (J/m²).

    ``Ψ(σ1, σ2) = μ Σ (σi − 1)² + λ/2 (J − 1)²``, ``J = σ1 σ2`` (area ratio), with the plane-stress
    ``μ = t E / (2 (1 + nu))``, ``λ = t E nu / (1 − nu²)`` (N/m) of :func:`lame_plane_stress`.

    Parameters
    ----------
    youngs_modulus : float
        Young's modulus of the sheet material (Pa), > 0.
    poisson_ratio : float
        Poisson's ratio, in (−1, 0.5).
    thickness : float
        Sheet thickness ``t`` (m), > 0.
    density : float
        Mass density (kg/m³), > 0; ``areal_density = density thickness`` (kg/m²).
    """

    youngs_modulus: float
    poisson_ratio: float
    thickness: float
    density: float = 1000.0


@dataclass(frozen=True)
class MembraneBiphasic(_Membrane, _StiffPhase, _CorotatedPhase, Material):
    """Biphasic co-rotated membrane (skin that stops over-stretching); per unit rest area (J/m²).

    ``Ψ = μ Σ (σi − 1)² + λ/2 (J − 1)² + μb Σ h(|σi − 1| − εc) + κb h(|J − 1| − jc)``, ``J = σ1 σ2``,
    with the plane-stress ``μ, λ`` times the thickness (N/m), ``μb = stiffening μ``,
    ``κb = volume_stiffening λ``.

    Parameters
    ----------
    youngs_modulus, poisson_ratio, thickness, density
        As :class:`MembraneCorotatedLinear`.
    stiffening, volume_stiffening, stretch_threshold, volume_threshold, transition_width
        As :class:`Biphasic` (``jc`` is a threshold on the area strain ``|J − 1|``).
    """

    youngs_modulus: float
    poisson_ratio: float
    thickness: float
    density: float = 1000.0
    stiffening: float = STIFFENING
    volume_stiffening: float | None = None
    stretch_threshold: float = STRETCH_THRESHOLD
    volume_threshold: float = VOLUME_THRESHOLD
    transition_width: float = TRANSITION_WIDTH
