"""The assembler a layer runs on: the contract both assemblers meet (:class:`Assembler`) and the choice
``assembler = "fused" | "skfem"`` (:func:`make_assembler`).

``'fused'`` is :class:`~skinsim.assembly.FusedAssembler` (compiled kernels for the materials it
compiles, its numpy backend with a one-line :class:`~skinsim.assembly.FallbackNotice` for the others);
``'skfem'`` is :class:`~skinsim.assembly.SkfemAssembler` (the forms of :mod:`skinsim.forms` assembled by
scikit-fem, any material).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import scipy.sparse as sp

from .fused import ElementFields, FusedAssembler
from .skfem_assembler import SkfemAssembler

__all__ = ["ASSEMBLERS", "Assembler", "make_assembler"]

ASSEMBLERS = ("fused", "skfem")


class Assembler(Protocol):
    """What a layer asks of its assembler; every assembling method takes the rest it is about."""

    dim: int
    nnodes: int
    nelems: int
    N: int
    backend: str

    def to_dofs(self, x: np.ndarray) -> np.ndarray: ...
    def from_dofs(self, u: np.ndarray) -> np.ndarray: ...
    def deformation_gradient(self, x: np.ndarray, rest: np.ndarray | None = None) -> np.ndarray: ...
    def min_heights(self) -> np.ndarray: ...
    def force(
        self, x: np.ndarray, rest: np.ndarray | None = None, wave_moduli: bool = False
    ) -> tuple[np.ndarray, ElementFields]: ...
    def energy(self, x: np.ndarray, rest: np.ndarray | None = None) -> float: ...
    def element_energies(self, Ds: np.ndarray, Dm: np.ndarray, elements: np.ndarray | None = None) -> np.ndarray: ...
    def tangent(self, x: np.ndarray, rest: np.ndarray | None = None, project: bool = True) -> sp.csr_matrix: ...


def make_assembler(
    kind: str, basis, materials, material_index=None, Dm=None, backend: str = "auto"
) -> FusedAssembler | SkfemAssembler:
    """The assembler ``kind`` (``'fused'`` or ``'skfem'``) on ``basis``; ``backend`` is the fused one's."""
    if kind == "fused":
        return FusedAssembler(basis, materials, material_index, Dm=Dm, backend=backend, warm_start=False)
    if kind == "skfem":
        return SkfemAssembler(basis, materials, material_index, Dm=Dm)
    raise ValueError(f"assembler: expected one of {ASSEMBLERS}, got {kind!r}")
