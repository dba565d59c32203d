"""The material of an analytic validation case: :class:`MaterialParams` (the material part of every
case's ``Params``) and the :mod:`skinsim.materials` model it builds, with the model families the
closed forms tell apart.

Importing this module runs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

from skinsim import materials

__all__ = ["MaterialParams", "BIPHASIC", "STABLE_NEO_HOOKEAN", "MEMBRANES"]

#: Models with a stiff phase (their ``Params`` thresholds are meaningful).
BIPHASIC = ("Biphasic", "BiphasicStableNeoHookean", "MembraneBiphasic")
#: Models whose soft phase is Stable Neo-Hookean.
STABLE_NEO_HOOKEAN = ("StableNeoHookean", "BiphasicStableNeoHookean")
#: Membrane (3×2 ``F``) models.
MEMBRANES = ("MembraneBiphasic", "MembraneCorotatedLinear")


@dataclass(frozen=True)
class MaterialParams:
    """The material of a validation case, in the units of ``mat.mu`` (Pa; N/m for membranes).

    Attributes
    ----------
    material : str
        Class name in :mod:`skinsim.materials` (``"Biphasic"``, ``"StableNeoHookean"``, ...).
    mu, lam : float
        Soft-phase Lamé parameters, Pa (N/m for membranes: per unit rest area, thickness included).
    stiffening : float
        ``μb / μ`` (biphasic models only).
    volume_stiffening : float or None
        ``κb / λ``; ``None`` uses ``stiffening`` (the materials' default).
    stretch_threshold, volume_threshold, transition_width : float
        ``εc``, ``jc``, ``w`` (strains).
    thickness : float
        Sheet thickness, m (membranes only; the moduli above already include it).
    """

    material: str = "Biphasic"
    mu: float = 1000.0
    lam: float = 0.0
    stiffening: float = 10.0
    volume_stiffening: float | None = None
    stretch_threshold: float = materials.STRETCH_THRESHOLD
    volume_threshold: float = materials.VOLUME_THRESHOLD
    transition_width: float = 0.1
    thickness: float = 1e-3

    @property
    def is_biphasic(self) -> bool:
        """True when the model has a stiff phase."""
        return self.material in BIPHASIC

    @property
    def dim(self) -> int:
        """3 for tets, 2 for membranes."""
        return 2 if self.material in MEMBRANES else 3

    @property
    def mu_b(self) -> float:
        """Stiff-phase shear modulus ``μb = stiffening μ`` (0 without a stiff phase)."""
        return self.stiffening * self.mu if self.is_biphasic else 0.0

    @property
    def kappa_b(self) -> float:
        """Stiff-phase volumetric modulus ``κb = volume_stiffening λ`` (0 without a stiff phase)."""
        if not self.is_biphasic:
            return 0.0
        ratio = self.stiffening if self.volume_stiffening is None else self.volume_stiffening
        return ratio * self.lam

    def model(self) -> materials.Material:
        """The :mod:`skinsim.materials` model, built with ``from_lame(mu, lam, ...)``."""
        cls = getattr(materials, self.material)
        kw = {}
        if self.is_biphasic:
            kw = dict(
                stiffening=self.stiffening,
                volume_stiffening=self.volume_stiffening,
                stretch_threshold=self.stretch_threshold,
                volume_threshold=self.volume_threshold,
                transition_width=self.transition_width,
            )
        if self.material in MEMBRANES:
            kw["thickness"] = self.thickness
        return cls.from_lame(self.mu, self.lam, **kw)
