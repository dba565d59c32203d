"""The fused P1 assembler: elastic energy, force and (projected) tangent of flesh tets and skin
membranes at time-loop speed (docs/design.md §3).

The scikit-fem forms of :mod:`skinsim.forms` are the declared physics and the reference;
:class:`FusedAssembler` computes the same quantities for P1 elements without per-quadrature-point
arrays: it reads the skfem basis once (reference shape gradients from the skfem element, the
dofs, the rest matrices ``Dm``), precomputes per-element rest gradients ``G = Dm⁻ᵀ ∇̂φ`` and rest
measures, a fixed CSR sparsity pattern and the map from element blocks to CSR data slots, and then
assembles by writing element blocks straight into ``csr.data``. Tests hold it equal to
``skfem.asm`` of ``internal_force`` / ``tangent_stiffness`` fed with :mod:`skinsim.materials` to
~1e-12.

Two backends compute the same numbers:

- ``'numba'``: compiled per-element kernels (:mod:`skinsim._kernels`): SVD, material, element
  stiffness and scatter fused per element, parallel over elements.
- ``'numpy'``: the vectorized :mod:`skinsim.materials` (one batched SVD per material group) and an
  ``np.bincount`` scatter through the same slot map; used when numba is not installed or for a
  material the kernels do not know.

Dof ordering (scikit-fem's ``ElementVector``, checked at construction): dof ``3 n + c`` is component
``c`` of node ``n``, for every point of ``mesh.p`` (scikit-fem stops at the highest node an element
uses; trailing unused points get empty rows here). Nodal arrays are ``(3, N)``;
:meth:`FusedAssembler.to_dofs` / :meth:`FusedAssembler.from_dofs` convert. Signs (as
:mod:`skinsim.forms.elasticity`): the force is the elastic force ``f = −∂E/∂x``, the tangent is the
stiffness ``K = ∂²E/∂x² = −∂f/∂x``.

The scikit-fem path, :class:`SkfemAssembler` (:mod:`.skfem_assembler`), assembles the forms
themselves with ``skfem.asm`` for any material; a layer picks one with ``assembler = "fused" | "skfem"``
(:func:`make_assembler`, :mod:`.choice`). The fused assembler lists what it compiles
(:data:`COMPILED_MATERIALS`) and runs any other material on its numpy backend with a
:class:`FallbackNotice`.

Modules: :mod:`.fused` (:class:`FusedAssembler`, the material parameter rows of the kernels),
:mod:`.parallel` (the thread pool, the race-free tangent schedule, the Morton element order).
This package touches only the basis it is given and the materials; it owns no state of a run.
"""

from .choice import ASSEMBLERS, Assembler, make_assembler
from .fused import (
    BACKENDS,
    COMPILED_MATERIALS,
    ElementFields,
    FallbackNotice,
    FusedAssembler,
    material_parameters,
    numba_available,
)
from .parallel import element_order, morton_order, tangent_schedule
from .skfem_assembler import SkfemAssembler

__all__ = [
    "FusedAssembler",
    "SkfemAssembler",
    "Assembler",
    "ASSEMBLERS",
    "make_assembler",
    "COMPILED_MATERIALS",
    "FallbackNotice",
    "ElementFields",
    "material_parameters",
    "tangent_schedule",
    "morton_order",
    "element_order",
    "BACKENDS",
    "numba_available",
]
