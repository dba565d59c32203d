"""The scikit-fem assembler (:class:`SkfemAssembler`): the forms of :mod:`skinsim.forms` assembled by
``skfem.asm`` over the rest mapping, with the interface of :class:`~skinsim.assembly.FusedAssembler`.

This is the declared physics running the time loop (docs/design.md §3): every call builds the basis
of the rest it is given (:func:`skinsim.mapping.basis_with_rest`), interpolates ``F = grad(x)`` at
the quadrature points, evaluates any :class:`~skinsim.materials.Material` there (a user's material
written in principal stretches through the base class included) and assembles
:data:`~skinsim.forms.internal_force` and :data:`~skinsim.forms.tangent_stiffness` with scikit-fem.
The fused assembler computes the same numbers for the materials it compiles; a test holds the two
equal over whole scenes (``tests/unit/test_skfem_assembler.py``).

Dofs as the fused assembler's: nodal arrays are (3, N) over every point of ``mesh.p``, dof ``3 n + c``
(scikit-fem's interleaved vector dofs); trailing points no element uses get empty rows. Touches only
the basis it is given and the materials; owns no state of a run (the basis of the last rest is kept
as a cache, keyed by the rest's values).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from numpy import ndarray
from skfem import ElementTetP1, ElementTetP2, ElementTriP1, ElementVector

from skinsim import materials as _materials
from skinsim.diagonalize import svd_invertible
from skinsim.forms import assemble_force, assemble_tangent
from skinsim.mapping import basis_with_rest

from . import numpy_backend
from .dofs import NodalDofs
from .fused import ElementFields

__all__ = ["SkfemAssembler"]


class SkfemAssembler(NodalDofs):
    """Elastic energy, force and tangent of P1 or P2 tets or P1 membranes by scikit-fem's assembly of the forms.

    Parameters
    ----------
    basis
        A vector P1 or P2 basis with the rest mapping (:func:`skinsim.mapping.tet_basis` with
        ``order=1`` or ``2``, :func:`skinsim.mapping.surface_basis`); its quadrature is the one
        assembled (``intorder=1`` is exact for P1 force and tangent; P2 needs ``intorder >= 2``, its
        ``F`` varies over the element).
    materials
        One material or a sequence (any :class:`~skinsim.materials.Material` subclass of the basis'
        dimension).
    material_index
        (E,) int, the material of each element; default all 0.
    Dm
        (d, d, E) rest matrices, m; default those of ``basis.mapping``.

    Attributes
    ----------
    dim, t, nnodes, nelems, N, materials, material_index
        As :class:`~skinsim.assembly.FusedAssembler`'s.
    backend : str
        ``'skfem'``.
    """

    backend = "skfem"

    def __init__(self, basis, materials, material_index=None, Dm=None):
        elem = basis.elem
        if not (
            isinstance(elem, ElementVector) and isinstance(elem.elem, (ElementTetP1, ElementTetP2, ElementTriP1))
        ) or not hasattr(basis.mapping, "Dm"):
            raise ValueError(
                "SkfemAssembler needs a vector P1 or P2 basis with the rest mapping (skinsim.mapping.tet_basis "
                f"or surface_basis), got {type(elem).__name__}({type(getattr(elem, 'elem', None)).__name__})"
            )
        mesh = basis.mesh
        self.order = 2 if isinstance(elem.elem, ElementTetP2) else 1
        """1 (P1) or 2 (P2: nodes are the vertices, then the edge midpoints, :func:`skinsim.mapping.p2_nodes`)."""
        self.dim = int(mesh.t.shape[0] - 1)
        self.t = np.ascontiguousarray(mesh.t, dtype=np.int64)
        self.nnodes = int(mesh.p.shape[1]) if self.order == 1 else basis.N // 3
        self.nelems = int(mesh.t.shape[1])
        self.N = 3 * self.nnodes
        P1 = ElementTetP1() if self.dim == 3 else ElementTriP1()  # the vertices' gradients set the heights
        self._dphi = np.stack(
            [P1.lbasis(np.full((self.dim, 1), 1.0 / (self.dim + 1)), a)[1][:, 0] for a in range(self.dim + 1)], axis=1
        )
        self.set_materials(materials, material_index)
        self._basis = basis
        self._Dm = np.array(basis.mapping.Dm if Dm is None else Dm, dtype=np.float64)
        self._basis = basis_with_rest(basis, self._Dm)

    # ------------------------------------------------------------------ state setters
    def set_materials(self, materials, material_index=None):
        """Replace the materials (one or a sequence) and the element → material index (E,)."""
        if isinstance(materials, _materials.Material):
            materials = [materials]
        materials = tuple(materials)
        for k, m in enumerate(materials):
            if not isinstance(m, _materials.Material) or m.dim != self.dim:
                raise ValueError(f"materials[{k}] ({type(m).__name__}) is not a skinsim material of dim {self.dim}")
        index = np.zeros(self.nelems, np.int64) if material_index is None else np.asarray(material_index, np.int64)
        if index.shape != (self.nelems,) or (index.size and (index.min() < 0 or index.max() >= len(materials))):
            raise ValueError(f"material_index must be ({self.nelems},) integers in 0..{len(materials) - 1}")
        self.materials = materials
        self.material_index = index
        self._groups = [np.flatnonzero(index == k) for k in range(len(materials))]

    def set_rest(self, Dm: ndarray) -> None:
        """A new rest state ``Dm`` (d, d, E): the basis of the rest mapping about it."""
        Dm = np.asarray(Dm, dtype=np.float64)
        if Dm.shape != self._Dm.shape:
            raise ValueError(f"Dm must have shape {self._Dm.shape}, got {Dm.shape}")
        if not np.array_equal(Dm, self._Dm):
            self._basis = basis_with_rest(self._basis, Dm)  # checks for singular Dm, naming the elements
            self._Dm = Dm.copy()

    def _at_rest(self, rest):
        if rest is not None:
            self.set_rest(rest)
        return self._basis

    def _dof_vector(self, b: ndarray) -> ndarray:
        """An assembled vector (basis.N,) → nodal vectors (3, N), zero on points without dofs."""
        out = np.zeros(self.N)
        out[: b.size] = b
        return self.from_dofs(out)

    def _interpolate(self, basis, x):
        """F (3, d, E, nqp) of positions x (3, N) on ``basis``."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (3, self.nnodes):
            raise ValueError(f"x must be (3, {self.nnodes}) positions, got shape {x.shape}")
        return np.asarray(basis.interpolate(self.to_dofs(x)[: basis.N]).grad)

    def _per_group(self, F, evaluate, shape):
        """``evaluate(material, F[..., group, :])`` written into an array of ``shape + F.shape[-2:]``."""
        out = np.empty(shape + F.shape[-2:])
        for m, idx in zip(self.materials, self._groups, strict=True):
            if idx.size:
                out[..., idx, :] = evaluate(m, F[..., idx, :])
        return out

    # ------------------------------------------------------------------ kinematics
    def deformation_gradient(self, x: ndarray, rest: ndarray | None = None) -> ndarray:
        """``F`` of positions x (3, N) about ``rest``: (3, dim, E) for P1 (constant per element), (3, dim,
        E, nqp) at the quadrature points for P2."""
        F = self._interpolate(self._at_rest(rest), x)
        return F[..., 0] if self.order == 1 else F

    def min_heights(self) -> ndarray:
        """Smallest rest height of each element (E,), m: ``1 / max_a |∇_X φ_a|`` of the vertices' P1
        functions (for the CFL), halved for P2 (its nodes are half as far apart)."""
        inv = np.linalg.inv(np.moveaxis(self._Dm, -1, 0))
        G = np.einsum("eKJ,Ka->Jae", inv, self._dphi)
        return 1.0 / np.sqrt(np.max(np.sum(G**2, axis=0), axis=0)) / self.order

    # ------------------------------------------------------------------ assembly
    def _energy(self, basis, F) -> float:
        psi = self._per_group(F, lambda m, Fg: m.energy(Fg), ())
        return float(np.sum(psi * basis.dx))

    def force(
        self, x: ndarray, rest: ndarray | None = None, wave_moduli: bool = False
    ) -> tuple[ndarray, ElementFields]:
        """Elastic force ``f = −∂E/∂x`` (3, N), N, and the per-element by-products (as the fused one's)."""
        basis = self._at_rest(rest)
        F = self._interpolate(basis, x)
        P = self._per_group(F, lambda m, Fg: m.stress(Fg), (3, self.dim))
        f = -self._dof_vector(assemble_force(basis, P))
        S = svd_invertible(F[..., 0])[1]  # P2: at each element's first quadrature point
        moduli = self._wave_moduli(F) if wave_moduli else None
        return f, ElementFields(S, self._energy(basis, F), moduli)

    def energy(self, x: ndarray, rest: ndarray | None = None) -> float:
        """Total elastic energy ``∫ Ψ(F) dX``, J, about ``rest`` when given."""
        basis = self._at_rest(rest)
        return self._energy(basis, self._interpolate(basis, x))

    def element_energies(self, Ds: ndarray, Dm: ndarray, elements: ndarray | None = None) -> ndarray:
        """Elastic energy ``V0(Dm) Ψ(Ds Dm⁻¹)`` (J) of each listed element (as the fused one's; P1)."""
        if self.order != 1:
            raise ValueError("element_energies: edge matrices describe P1 elements only")
        Ds, Dm = np.asarray(Ds, dtype=np.float64), np.asarray(Dm, dtype=np.float64)
        index = self.material_index if elements is None else self.material_index[np.asarray(elements)]
        if Dm.shape[:2] != (self.dim, self.dim) or Ds.shape != (3, self.dim, index.size) or Dm.shape[2] != index.size:
            raise ValueError(f"element_energies: Ds (3, d, m), Dm (d, d, m) and {index.size} elements disagree")
        return numpy_backend.element_energies(self.materials, index, Ds, Dm)

    def element_energies_at(self, x: ndarray, Dm: ndarray, elements: ndarray) -> ndarray:
        """Elastic energy ``Σ_q w_q |det Dm_e| Ψ(F_q)`` (J) of each listed element at positions x (3, N)
        about the rest matrices ``Dm`` (d, d, m) given for them (P1 or P2: ``F`` at the basis' quadrature
        points); what a P2 retarget step's energy guard evaluates without rebuilding the basis."""
        elements = np.asarray(elements, dtype=np.intp)
        Dm = np.asarray(Dm, dtype=np.float64)
        if Dm.shape != (self.dim, self.dim, elements.size):
            raise ValueError(
                f"element_energies_at: Dm must be ({self.dim}, {self.dim}, {elements.size}), got {Dm.shape}"
            )
        points, weights = self._basis.quadrature
        scalar = self._basis.elem.elem
        nodes = np.asarray(self._basis.element_dofs)[::3, elements] // 3  # vector dof 3 k + c → node k
        dphi = np.stack([scalar.lbasis(points, a)[1] for a in range(nodes.shape[0])])  # (n, d, nqp) reference
        x = np.asarray(x, dtype=np.float64)
        G = np.einsum("iam,ajq->ijmq", x[:, nodes], dphi)  # grad of x in reference coordinates
        F = np.einsum("ikmq,kjm->ijmq", G, np.linalg.inv(np.moveaxis(Dm, -1, 0)).transpose(1, 2, 0))
        psi = np.empty(F.shape[2:])
        index = self.material_index[elements]
        for k, material in enumerate(self.materials):
            mine = index == k
            if mine.any():
                psi[mine] = material.energy(F[:, :, mine])
        return np.abs(np.linalg.det(np.moveaxis(Dm, -1, 0))) * (psi @ weights)

    def tangent(self, x: ndarray, rest: ndarray | None = None, project: bool = True) -> sp.csr_matrix:
        """Stiffness ``K = ∂²E/∂x²`` (3N, 3N) CSR, N/m (projected PSD when ``project``)."""
        basis = self._at_rest(rest)
        F = self._interpolate(basis, x)
        A = self._per_group(F, lambda m, Fg: m.tangent(Fg, project=project), (3, self.dim, 3, self.dim))
        K = assemble_tangent(basis, A).tocsr()
        if K.shape[0] < self.N:
            indptr = np.pad(K.indptr, (0, self.N - K.shape[0]), mode="edge")  # empty rows of points without dofs
            K = sp.csr_matrix((K.data, K.indices, indptr), shape=(self.N, self.N))
        return K

    def force_and_tangent(
        self, x: ndarray, rest: ndarray | None = None, project: bool = True
    ) -> tuple[ndarray, sp.csr_matrix]:
        """``(f, K)`` as :meth:`force` and :meth:`tangent`."""
        return self.force(x, rest)[0], self.tangent(x, rest, project)

    def _wave_moduli(self, F) -> ndarray:
        return self._per_group(F, lambda m, Fg: m.wave_modulus(Fg), ()).max(axis=-1)

    def wave_moduli(self, x: ndarray, rest: ndarray | None = None) -> ndarray:
        """Current P-wave modulus per element (E,), Pa (N/m for membranes): the largest over its points."""
        return self._wave_moduli(self._interpolate(self._at_rest(rest), x))

    def rest_measures(self) -> ndarray:
        """(E,): rest volumes (m³) or areas (m²), ``|det Dm| / d!``."""
        return np.abs(np.linalg.det(np.moveaxis(self._Dm, -1, 0))) / math.factorial(self.dim)
