"""What the compiled kernels take and give: the materials they implement (:data:`COMPILED_MATERIALS`)
and their parameter rows (:func:`material_parameters`), the per-element fields a force pass returns
(:class:`ElementFields`), the backends, and the notice when a material falls back to numpy."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy import ndarray
from skfem import ElementTetP1, ElementTriP1, ElementVector

from skinsim import materials as _materials

try:  # the approved accelerator; everything works without it (backend='numpy')
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None  # type: ignore[assignment]

__all__ = [
    "ElementFields",
    "StepBounds",
    "material_parameters",
    "BACKENDS",
    "COMPILED_MATERIALS",
    "FallbackNotice",
    "numba_available",
    "kernels_cached",
]

BACKENDS = ("auto", "numba", "numpy")


def kernels_cached() -> bool:
    """Whether numba's on-disk cache holds the compiled kernels (a machine's first run compiles them,
    about a minute; a run says so). True without numba: the numpy path compiles nothing."""
    if numba is None:
        return True
    from skinsim import _kernels

    cache = Path(os.environ.get("NUMBA_CACHE_DIR") or Path(_kernels.__file__).parent / "__pycache__")
    return any(cache.rglob("_kernels.*.nbi"))


def numba_available() -> bool:
    """Whether the compiled kernels can be used (numba importable)."""
    return numba is not None


@dataclass(frozen=True)
class ElementFields:
    """Per-element by-products of a force pass (element order of the mesh).

    Attributes
    ----------
    stretches : ndarray (dim, E)
        Principal stretches (dimensionless), decreasing in magnitude; for tets the last is negative
        where the element is inverted; for membranes both are ≥ 0.
    energy : float
        Total elastic energy ``Σ V0 Ψ`` (J).
    wave_moduli : ndarray (E,) or None
        Current P-wave modulus per element (Pa; N/m for membranes), when asked for.
    """

    stretches: ndarray
    energy: float
    wave_moduli: ndarray | None = None


@dataclass(frozen=True)
class StepBounds:
    """The element pass's step bounds, reduced over the elements (docs/design.md 2.6).

    Attributes
    ----------
    dt_cfl : float
        Smallest CFL step ``cfl h_e / c_e`` (s); ∞ when no element has a positive wave speed.
    dt_strain_rate : float
        Smallest strain-rate step ``ε_max / |ε̇_e|`` (s); ∞ when nothing deforms.
    limiting_element : int
        The element (mesh numbering) with the smallest CFL step, the lowest index among ties.
    max_wave_speed : float
        Largest ``c_e = sqrt(max(M_e, 0) / ρ_e)``, m/s; an upper bound of it where the fused step pass
        took chunks by its soft path (``FusedAssembler.soft_path``), which bounds their ``M_e``. A
        report: no step is chosen by it.
    """

    dt_cfl: float
    dt_strain_rate: float
    limiting_element: int
    max_wave_speed: float


# The models the compiled kernels implement, by exact type (a subclass may change the physics):
# family 0 = fixed co-rotated soft phase, 1 = stable Neo-Hookean soft phase.
_KERNEL_FAMILIES: dict[type, float] = {
    _materials.CorotatedLinear: 0.0,
    _materials.Biphasic: 0.0,
    _materials.StableNeoHookean: 1.0,
    _materials.BiphasicStableNeoHookean: 1.0,
    _materials.MembraneCorotatedLinear: 0.0,
    _materials.MembraneBiphasic: 0.0,
}


#: The materials the compiled kernels implement (by exact type); any other runs on the numpy backend.
COMPILED_MATERIALS: tuple[type, ...] = tuple(_KERNEL_FAMILIES)


class FallbackNotice(UserWarning):
    """The fused assembler runs a material the kernels do not compile on its numpy backend (one line)."""


def material_parameters(material) -> ndarray:
    """The parameter row of a material for the compiled kernels, ``(10,)`` float64.

    Layout (``skinsim._kernels``): family (0 fixed co-rotated soft phase, 1 stable Neo-Hookean), μ,
    λ, μb, κb, εc, jc, w, and the volumetric soft phase ``λg, α`` of
    ``g(J) = λg/2 ((J − α)² − (1 − α)²)`` (co-rotated: λ and 1; SNH: λ' = λ + μ and 1 + μ/λ').
    Moduli in Pa (N/m for membranes), read from the material's own attributes. Raises
    ``ValueError`` for a model the kernels do not implement (use ``backend='numpy'``).
    """
    family = _KERNEL_FAMILIES.get(type(material))
    if family is None:
        raise ValueError(f"the compiled kernels do not implement {type(material).__name__}; use backend='numpy'")
    if family == 1.0:
        lamg, alpha = material._lam_snh, material._alpha
    else:
        lamg, alpha = material.lam, 1.0
    if isinstance(material, _materials._StiffPhase):
        stiff = (
            material.mu_b,
            material.kappa_b,
            material.stretch_threshold,
            material.volume_threshold,
            material.transition_width,
        )
    else:
        stiff = (0.0, 0.0, 0.0, 0.0, 1.0)  # no stiff phase (any w > 0)
    return np.array((family, material.mu, material.lam) + tuple(stiff) + (lamg, alpha), dtype=np.float64)


def _check_reference_element(basis):
    elem = basis.elem
    if not (isinstance(elem, ElementVector) and isinstance(elem.elem, (ElementTetP1, ElementTriP1))):
        raise ValueError(
            "FusedAssembler needs a vector P1 basis (ElementVector(ElementTetP1()) or "
            f"ElementVector(ElementTriP1(), dim=3)), got {type(elem).__name__}"
            f"({type(getattr(elem, 'elem', None)).__name__})"
        )
    if elem.dim != 3:
        raise ValueError(f"FusedAssembler needs 3 components per node, got {elem.dim}")
    return elem.elem
