"""The fused P1 assembler itself (:class:`FusedAssembler`); the package docstring
(:mod:`skinsim.assembly`) describes what it computes. Its parallel schedule and element ordering are
in :mod:`.parallel`, the numpy backend's vectorized pieces in :mod:`.numpy_backend`.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import scipy.sparse as sp
from numpy import ndarray

from skinsim import materials as _materials

from . import numpy_backend, parallel
from .dofs import NodalDofs
from .kernel_api import (
    _KERNEL_FAMILIES,
    BACKENDS,
    COMPILED_MATERIALS,
    ElementFields,
    FallbackNotice,
    StepBounds,
    _check_reference_element,
    material_parameters,
    numba_available,
)
from .parallel import element_order, tangent_schedule

try:  # the approved accelerator; everything works without it (backend='numpy')
    import numba

    from skinsim import _kernels, _retarget_kernels
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = _kernels = _retarget_kernels = None  # type: ignore[assignment]

__all__ = [
    "FusedAssembler",
    "ElementFields",
    "material_parameters",
    "BACKENDS",
    "COMPILED_MATERIALS",
    "FallbackNotice",
    "numba_available",
]


class FusedAssembler(NodalDofs):
    """Elastic energy, force and tangent of P1 tets or 3D membrane triangles, fused per element.

    Built once per topology; the rest state (``Dm``) and the materials can be changed cheaply.

    Parameters
    ----------
    basis
        The skfem basis of the position field: ``ElementVector(ElementTetP1())`` on a ``MeshTet1``
        or ``ElementVector(ElementTriP1(), dim=3)`` on a surface mesh (see :mod:`skinsim.mapping`).
        Read once: the mesh connectivity, the dofs, the reference shape gradients (from the skfem
        element) and, when ``Dm`` is not given, the rest matrices of its mapping.
    materials
        One material or a sequence of them (:mod:`skinsim.materials`), all of the basis' dimension
        (3D models for tets, membrane models for triangles).
    material_index
        (E,) int, the material of each element (an index into ``materials``); default all 0.
    Dm
        (d, d, E) rest matrices, m; default ``basis.mapping.Dm`` (a
        :class:`~skinsim.mapping.MappingRest`) or the rest matrices of ``basis.mesh.p``.
    backend
        ``'numba'`` (compiled kernels), ``'numpy'`` (vectorized materials) or ``'auto'`` (numba when
        it is installed and knows every material).
    nthreads
        Threads for the compiled kernels (default ``NUMBA_NUM_THREADS``, i.e. the cores).
    warm_start
        Start each tet's SVD (compiled kernels) from its ``V`` of the previous call: ``FᵀF`` does
        not see rotations and changes little per step, so Jacobi converges in two or three sweeps
        instead of four. The result is the same SVD to round-off either way. It makes the
        assembler stateful: do not call one instance from two threads at once.
    soft_path
        :meth:`force_and_step_bounds` on tets (compiled, cold SVD): a chunk of elements all certainly
        in the soft phase of the fixed co-rotated family takes its stress from the polar rotation
        (Newton's iteration) instead of the SVD (``_kernels._soft_lanes3``), the same stress to
        round-off, unless one of them may set the CFL step; the CFL step stays the exact one, the
        largest wave speed becomes an upper bound. ``False``: the SVD everywhere.

    Attributes
    ----------
    dim : int
        3 (tets) or 2 (membranes): columns of ``F``.
    t : ndarray (nn, E)
        Element connectivity (nn = 4 tets, 3 triangles).
    N : int
        Number of dofs, ``3 × nnodes``.
    G : ndarray (dim, nn, E)
        Rest gradients of the shape functions, 1/m: ``G[:, a, e] = ∇_X φ_a`` (a copy).
    V0 : ndarray (E,)
        Rest measures: volume (m³) of tets, area (m²) of triangles (a copy).
    indptr, indices : ndarray
        The fixed CSR pattern of :meth:`tangent` (int32 where it fits).
    backend : str
        The backend in use, ``'numba'`` or ``'numpy'``.
    nthreads : int
        Threads the compiled kernels run on (may be changed between calls).
    warm_start : bool
        Whether the compiled SVD starts from the previous call's ``V`` (may be changed).
    soft_path : bool
        Whether the step pass takes certain soft-phase chunks without the SVD (may be changed).
    """

    def __init__(
        self,
        basis,
        materials,
        material_index=None,
        Dm=None,
        backend="auto",
        nthreads=None,
        warm_start=True,
        soft_path=True,
    ):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        elem = _check_reference_element(basis)
        mesh = basis.mesh
        self.dim = elem.dim
        self.t = np.ascontiguousarray(mesh.t, dtype=np.int64)
        self.nnodes = int(mesh.p.shape[1])
        nn, E = self.t.shape
        self.nelems = E
        self.N = 3 * self.nnodes
        self._requested_backend = backend
        self.nthreads = parallel.default_threads() if nthreads is None else max(1, int(nthreads))
        self.warm_start = bool(warm_start)
        self.soft_path = bool(soft_path)

        # reference gradients ∇̂φ_a (d, nn): P1 gradients are constant, evaluate at the centroid
        X = np.full((self.dim, 1), 1.0 / (self.dim + 1))
        self._dphi = np.ascontiguousarray(
            np.stack([elem.lbasis(X, a)[1][:, 0] for a in range(nn)], axis=1), dtype=np.float64
        )
        self._check_dofs(basis)

        # Internally the elements are renumbered along a space-filling curve of their rest
        # centroids (element k is mesh element _perm[k]): element loops then stream the element
        # arrays and find the nodal data in cache. Per-element inputs and outputs are mapped at the
        # boundary; the slabs of the parallel tangent are cut along the longest axis of the mesh.
        centroids = np.asarray(mesh.p, dtype=np.float64)[:, self.t].mean(axis=1)
        self._perm = np.ascontiguousarray(element_order(mesh.p, self.t), dtype=np.int64)
        self._identity = bool(np.array_equal(self._perm, np.arange(E)))
        self._t = np.ascontiguousarray(self.t[:, self._perm])
        extent = np.ptp(centroids, axis=1) if E else np.zeros(3)
        self._slab_key = centroids[int(np.argmax(extent)), self._perm] if E else np.zeros(0)
        self._elements = np.arange(E, dtype=np.int64)
        self._build_pattern()
        self._emap = None  # flat slot map for the numpy backend, built on first use
        self._schedule_cache = None
        self._Vw = None
        self._no_warm = np.zeros((9, 0))
        self._no_data = np.zeros(0)
        self._no_nodes = np.zeros((0, 3))
        self._no_nodes_t = np.zeros((3, 0))
        self._no_rest = np.zeros((3, 3, 0))
        self._inline_rest: ndarray | None = None  # the rest the last step-bounds pass took inline
        self._rest = None  # a copy of the rest last set (set_rest skips an equal one)

        self.set_materials(materials, material_index)
        if Dm is None:
            Dm = getattr(basis.mapping, "Dm", None)
        if Dm is None:
            from skinsim.mapping import rest_matrices_tet, rest_matrices_tri

            p = np.asarray(mesh.p, dtype=np.float64)
            Dm = rest_matrices_tet(p, mesh.t) if self.dim == 3 else rest_matrices_tri(p, mesh.t)[0]
        self._G = np.empty((self.dim, nn, E))
        self._V0 = np.empty(E)
        self._hmin = np.empty(E)
        self.set_rest(Dm)

    # ------------------------------------------------------------------ element numbering
    def _to_mesh_order(self, a):
        """A per-element array (..., E) in the internal order → mesh order."""
        if self._identity:  # the mesh is in the internal order already (parallel.element_order)
            return a.copy()
        out = np.empty_like(a)
        out[..., self._perm] = a
        return out

    @property
    def G(self) -> ndarray:
        """(dim, nn, E), 1/m: rest gradients of the shape functions, ``G[:, a, e] = ∇_X φ_a``."""
        return self._to_mesh_order(self._G)

    @property
    def V0(self) -> ndarray:
        """(E,): rest volumes (m³, tets) or areas (m², triangles), ``|det Dm| / d!``."""
        return self._to_mesh_order(self._V0)

    # ------------------------------------------------------------------ topology
    def _check_dofs(self, basis):
        # scikit-fem numbers the vertices 0..max(t): trailing points of mesh.p that no element
        # uses have no dofs there; here they keep theirs (empty rows), so x is always (3, N)
        nodal = np.asarray(basis.nodal_dofs)
        nv = nodal.shape[1] if nodal.ndim == 2 else -1
        interleaved = 3 * np.arange(max(nv, 0))[None, :] + np.arange(3)[:, None]
        if (
            nodal.shape[0] != 3
            or not 0 <= nv <= self.nnodes
            or basis.N != 3 * nv
            or not np.array_equal(nodal, interleaved)
        ):
            raise ValueError(
                "FusedAssembler expects scikit-fem's interleaved vector dofs "
                "(dof 3 n + c is component c of node n) and no other dofs"
            )
        expected = np.transpose(nodal[:, self.t], (1, 0, 2)).reshape(-1, self.nelems)
        if not np.array_equal(np.asarray(basis.element_dofs), expected):
            raise ValueError(
                "basis.element_dofs does not list (node, component) pairs in the "
                "order of mesh.t; FusedAssembler cannot map element blocks"
            )

    def _build_pattern(self):
        """CSR pattern of the dof matrix and the slot of every element node block, once."""
        self.indptr, self.indices, self.nnz, self._block_slot, self._row_stride = parallel.csr_pattern(
            self._t, self.nnodes
        )
        """The fixed CSR pattern of :meth:`tangent`: (3N + 1,) row pointers, (nnz,) column indices
        (sorted within rows; int32 where it fits), ``nnz`` stored entries (9 per pair of nodes
        sharing an element)."""

    def _warm_start(self):
        """(Vw, warm): each tet's last SVD V, the start of the next Jacobi iteration."""
        if self.dim != 3 or not self.warm_start:
            return self._no_warm, False
        if self._Vw is None:
            self._Vw = np.zeros((9, self.nelems))
            self._Vw[[0, 4, 8]] = 1.0
        return self._Vw, True

    def _threads(self):
        return max(1, min(self.nthreads, self.nelems // parallel.MIN_ELEMENTS_PER_THREAD))

    def _element_pass(
        self, xn, Vw, warm, elems, lo, hi, f, S, wave=None, tangent=None, bounds=None, rest=None, soft=False
    ):
        """The compiled element pass over ``elems[lo:hi]`` (``_kernels.element_pass``); the energy, J.

        Forces into ``f`` (N, 3) / stretches into ``S`` (d, E) / wave moduli into ``wave`` (E,) when
        not empty; ``tangent = (project, data)``: element blocks into csr ``data``; ``bounds = (v,
        density, size, cfl, max_strain_step, out)``: the step bounds folded into ``out`` (4,).
        """
        wave = self._no_data if wave is None else wave
        project, data = (False, self._no_data) if tangent is None else tangent
        v, density, size, cfl, max_strain_step, out = (
            (self._no_nodes, self._no_data, self._no_data, 0.0, 0.0, self._no_data) if bounds is None else bounds
        )
        return _kernels.element_pass(
            xn,
            self._t,
            self._G,
            self._V0,
            self._mat,
            self._params,
            Vw,
            warm,
            elems,
            lo,
            hi,
            f.shape[0] > 0,
            wave.size > 0,
            f,
            S,
            wave,
            tangent is not None,
            bool(project),
            self._block_slot,
            self._row_stride,
            data,
            v,
            self._perm,
            density,
            size,
            float(cfl),
            float(max_strain_step),
            out,
            self._no_rest if rest is None else rest,
            self._dphi,
            rest is not None and not self._identity,  # a given rest is in the mesh order
            bool(soft),
        )

    def _schedule(self):
        """The race-free parallel schedule of the tangent kernel for the current thread count."""
        T = self._threads()
        if self._schedule_cache is None or self._schedule_cache[0] != T:
            self._schedule_cache = (T, tangent_schedule(self._t, self.nnodes, T, self._slab_key, self._elements))
        return self._schedule_cache[1]

    # ------------------------------------------------------------------ state setters
    def set_materials(self, materials, material_index=None):
        """Replace the materials (one or a sequence) and the element → material index (E,)."""
        if isinstance(materials, _materials.Material):
            materials = [materials]
        materials = list(materials)
        if not materials:
            raise ValueError("at least one material is needed")
        for k, m in enumerate(materials):
            if not isinstance(m, _materials.Material):
                raise ValueError(f"materials[{k}] is a {type(m).__name__}, not a skinsim material")
            if m.dim != self.dim:
                raise ValueError(
                    f"materials[{k}] ({type(m).__name__}) is for dim {m.dim}, the "
                    f"basis has dim {self.dim} (use membrane models for triangles)"
                )
        if material_index is None:
            index = np.zeros(self.nelems, np.int64)
        else:
            index = np.asarray(material_index)
            if index.shape != (self.nelems,) or not np.issubdtype(index.dtype, np.integer):
                raise ValueError(
                    f"material_index must be ({self.nelems},) integers, got shape {index.shape} and dtype {index.dtype}"
                )
            if index.size and (index.min() < 0 or index.max() >= len(materials)):
                raise ValueError(f"material_index must be in 0..{len(materials) - 1}")
            index = np.ascontiguousarray(index, dtype=np.int64)
        known = _kernels is not None
        params = None
        if known:
            try:
                params = np.stack([material_parameters(m) for m in materials])
            except ValueError:
                known = False
        if self._requested_backend == "numba" and not known:
            raise ValueError(
                "backend='numba' needs numba and models the kernels implement ("
                + ", ".join(c.__name__ for c in _KERNEL_FAMILIES)
                + ")"
                + ("" if _kernels is not None else "; numba is not installed")
            )
        self.backend = "numba" if (self._requested_backend != "numpy" and known) else "numpy"
        if self._requested_backend == "auto" and _kernels is not None and not known:
            others = sorted({type(m).__name__ for m in materials if type(m) not in _KERNEL_FAMILIES})
            warnings.warn(
                f"skinsim: the compiled kernels do not implement {', '.join(others)}; "
                "the fused assembler runs them on its numpy backend",
                FallbackNotice,
                stacklevel=2,
            )
        self.materials = tuple(materials)
        """The materials, indexed by :attr:`material_index`."""
        self.material_index = index
        """(E,) int: the material of each element."""
        self._mat = np.ascontiguousarray(index[self._perm])
        self._params = params
        self._groups = [np.flatnonzero(self._mat == k) for k in range(len(materials))]

    def set_rest(self, Dm: ndarray):
        """A new rest state: ``G``, ``V0`` and the minimum heights from ``Dm`` (d, d, E).

        A ``Dm`` equal bit for bit to the rest last set (kept as a copy: a rest changed in place is a
        new rest) recomputes nothing; telling a new rest apart costs nothing (the compiled comparison
        stops at its first difference), an equal one ~3% of the rest pass.
        Raises ``ValueError`` naming the elements whose ``Dm`` is singular.
        """
        Dm = np.asarray(Dm, dtype=np.float64)
        d = self.dim
        if Dm.shape != (d, d, self.nelems):
            raise ValueError(f"Dm must have shape {(d, d, self.nelems)}, got {Dm.shape}")
        same = np.array_equal if _retarget_kernels is None else _retarget_kernels.same_bits  # the latter stops early
        if self._rest is not None and same(Dm.view(np.int64), self._rest.view(np.int64)):
            return  # bit for bit the rest set (a NaN never is: it raised)
        self._rest = None  # nothing valid is set until the measures are
        if self.backend == "numba":
            Dm, E, T = np.ascontiguousarray(Dm), self.nelems, self._threads()
            args = (Dm, self._perm, self._dphi, self._G, self._V0, self._hmin)

            def slab(k):
                return lambda: _retarget_kernels.rest_pass(*args, (E * k) // T, (E * (k + 1)) // T)

            bad = sum(parallel.run_tasks([slab(k) for k in range(T)]))
        else:
            bad = numpy_backend.rest_measures(self, Dm)
        if bad:
            which = numpy_backend.singular_rests(Dm)
            raise ValueError(
                f"singular rest matrices Dm at elements {which[:10].tolist()}{' ...' if which.size > 10 else ''}"
            )
        self._rest = Dm.copy()

    def _positions(self, x):
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.shape != (3, self.nnodes):
            raise ValueError(f"x must be (3, {self.nnodes}) positions, got shape {x.shape}")
        return x

    def _matrix(self, data):
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.N, self.N), copy=False)

    # ------------------------------------------------------------------ kinematics
    def _deformation_gradient(self, x):
        """F (3, dim, E) in the internal element order."""
        if self.backend == "numba":
            F = np.empty((3, self.dim, self.nelems))
            _kernels.deformation_gradient_pass(x, self._t, self._G, F)
            return F
        return np.einsum("iae,Jae->iJe", x[:, self._t], self._G)

    def _at_rest(self, rest):
        """Set the rest state the caller means (``None``: the one last set, e.g. at construction, or
        the one the last step-bounds pass took inline)."""
        if rest is None:
            rest, self._inline_rest = self._inline_rest, None
        else:
            self._inline_rest = None
        if rest is not None:
            self.set_rest(rest)

    def deformation_gradient(self, x: ndarray, rest: ndarray | None = None) -> ndarray:
        """``F = Ds Dm⁻¹`` per element, (3, dim, E), from positions x (3, N), m, about ``rest``
        (d, d, E) when given (see :meth:`force`)."""
        self._at_rest(rest)
        return self._to_mesh_order(self._deformation_gradient(self._positions(x)))

    def min_heights(self) -> ndarray:
        """Smallest rest height of each element (E,), m: ``1 / max_a |∇_X φ_a|`` (for the CFL)."""
        return self._to_mesh_order(self._hmin)

    # ------------------------------------------------------------------ assembly
    def force(
        self, x: ndarray, rest: ndarray | None = None, wave_moduli: bool = False
    ) -> tuple[ndarray, ElementFields]:
        """Elastic force ``f = −∂E/∂x`` (3, N), N, and the per-element by-products.

        Parameters
        ----------
        x
            (3, N) current positions, m.
        rest
            (d, d, E) rest matrices ``Dm`` the force is about, m: set in the same call
            (:meth:`set_rest`), so the result does not depend on what an earlier call set. ``None``
            keeps the rest last set. Every assembling method takes it alike.
        wave_moduli
            Also return the per-element wave moduli (as :meth:`wave_moduli`), from the same SVD.
        """
        self._at_rest(rest)
        x = self._positions(x)
        if self.backend == "numba":
            E, T = self.nelems, self._threads()
            xn = np.empty((self.nnodes, 3))  # node-major for the kernel
            _kernels.node_major(x, self._no_nodes_t, xn, self._no_nodes)
            acc = np.zeros((T, self.nnodes, 3))
            S = np.empty((self.dim, E))
            wave = np.empty(E if wave_moduli else 0)
            Vw, warm = self._warm_start()

            def slab(k):
                lo, hi = (E * k) // T, (E * (k + 1)) // T
                return lambda: self._element_pass(xn, Vw, warm, self._elements, lo, hi, acc[k], S, wave)

            energies = parallel.run_tasks([slab(k) for k in range(T)])
            f = np.empty((3, self.nnodes))
            _kernels.summed_forces(acc, f)
            return f, ElementFields(
                self._to_mesh_order(S), float(sum(energies)), self._to_mesh_order(wave) if wave_moduli else None
            )
        F = self._deformation_gradient(x)
        P, S, energy = numpy_backend.force(self, F)
        moduli = self._to_mesh_order(numpy_backend.wave_moduli(self, F)) if wave_moduli else None
        return numpy_backend.scatter_force(self, P), ElementFields(self._to_mesh_order(S), energy, moduli)

    def force_and_step_bounds(
        self,
        x: ndarray,
        v: ndarray,
        rest: ndarray | None,
        density: ndarray,
        size: ndarray,
        cfl: float,
        max_strain_step: float,
    ) -> tuple[ndarray, StepBounds]:
        """The elastic force (3, N), N, at x and the step bounds at (x, v) (``v`` (3, N) m/s), one pass.

        ``density`` (E,) kg/m³ (kg/m² for membranes), ``size`` (E,) m: CFL lengths (mesh order). The
        force is :meth:`force`'s and the bounds ``numpy_backend.step_bounds`` of the wave moduli and
        the strain rate of :meth:`deformation_gradient` of x and v, to the bit (same operations in
        the same order) where the SVD runs; with :attr:`soft_path`, chunks certainly in the soft
        phase take the polar rotation instead: their force is the same to round-off, the CFL step and
        its element still the same bits (a chunk that may set it takes the SVD), the largest wave
        speed an upper bound. ``'numba'``: the kernels keep only the minima, in their own element
        order (nothing per element returns to Python or is re-ordered); ``'numpy'``: the slow way.

        A given rest is taken inline (``'numba'``): the element pass computes each element's
        gradients and volume from its ``Dm`` by the rest pass's formula (the same bits), so a rest that
        changes every substep (the retargeting's) costs no rest pass and stores nothing; the
        assembler's own rest measures are brought up to date only when a later call needs them. A
        pass that ends with a NaN element checks the rest as :meth:`set_rest` does (a singular ``Dm``
        raises ``ValueError`` naming its elements); a nearly singular one that still gives finite
        numbers is checked only by :meth:`set_rest`.
        """
        if self.backend != "numba":
            return numpy_backend.force_and_step_bounds(self, x, v, rest, density, size, cfl, max_strain_step)
        inline = None
        if rest is not None:
            # the rest taken inline: its gradients and volumes computed in the element pass from Dm
            # (the rest pass's formula, the same bits) instead of a rest pass storing them
            given, d = np.ascontiguousarray(rest, dtype=np.float64), self.dim
            if given.shape != (d, d, self.nelems):
                raise ValueError(f"Dm must have shape {(d, d, self.nelems)}, got {given.shape}")
            inline = given  # mesh order: the kernel reads each element's column (no reordered copy)
        else:
            self._at_rest(rest)
        x, v = self._positions(x), self._positions(v)
        density = np.ascontiguousarray(density, dtype=np.float64)
        size = np.ascontiguousarray(size, dtype=np.float64)
        if density.shape != (self.nelems,) or size.shape != (self.nelems,):
            raise ValueError(f"density and size must be ({self.nelems},), got {density.shape} and {size.shape}")
        E, T = self.nelems, self._threads()
        xn, vn = np.empty((self.nnodes, 3)), np.empty((self.nnodes, 3))
        _kernels.node_major(x, v, xn, vn)  # both transposes in one compiled pass
        acc = np.zeros((T, self.nnodes, 3))
        no_stretches = np.empty((self.dim, 0))
        out = np.empty((T, 4))
        out[:, :3], out[:, 3] = np.inf, -np.inf
        Vw, warm = self._warm_start()

        def slab(k):
            lo, hi = (E * k) // T, (E * (k + 1)) // T
            bounds = (vn, density, size, cfl, max_strain_step, out[k])
            return lambda: self._element_pass(
                xn,
                Vw,
                warm,
                self._elements,
                lo,
                hi,
                acc[k],
                no_stretches,
                bounds=bounds,
                rest=inline,
                soft=self.soft_path,
            )

        parallel.run_tasks([slab(k) for k in range(T)])
        if inline is not None:
            if any(math.isnan(s) for s in out[:, 3].tolist()):  # a NaN element: a singular rest? say which
                self.set_rest(given)  # raises naming them
            self._inline_rest = given  # what a later call without a rest means
        f = np.empty((3, self.nnodes))
        _kernels.summed_forces(acc, f)  # the per-thread forces summed in thread order, transposed
        k = int(np.lexsort((out[:, 1], out[:, 0]))[0])  # the smallest CFL step, the lowest index among ties
        speed = out[:, 3]
        return f, StepBounds(
            float(out[k, 0]),
            float(out[:, 2].min()),
            int(out[k, 1]) if math.isfinite(out[k, 1]) else 0,
            float(speed.max()),
        )

    def energy(self, x: ndarray, rest: ndarray | None = None) -> float:
        """Total elastic energy ``Σ V0 Ψ(F)``, J, about ``rest`` when given (see :meth:`force`)."""
        self._at_rest(rest)
        x = self._positions(x)
        if self.backend == "numba":
            return self.force(x)[1].energy  # the SVD is the cost; one kernel for both
        F = self._deformation_gradient(x)
        psi = np.empty(self.nelems)
        for m, idx in zip(self.materials, self._groups, strict=True):
            if idx.size:
                psi[idx] = m.energy(F[..., idx])
        return float(np.dot(self._V0, psi))

    def element_energies(self, Ds: ndarray, Dm: ndarray, elements: ndarray | None = None) -> ndarray:
        """Elastic energy ``V0(Dm) Ψ(Ds Dm⁻¹)`` (J) of each listed element, for rest matrices of its own.

        What a rest-state guard needs: the energy of elements at their current shape about trial rest
        states, without :meth:`set_rest` (this touches no state of the assembler).

        Parameters
        ----------
        Ds
            (3, dim, m) deformed edge matrices ``[x1 − x0, x2 − x0(, x3 − x0)]`` of the listed
            elements, m.
        Dm
            (dim, dim, m) rest edge matrices, m; ``V0 = |det Dm| / dim!``.
        elements
            (m,) the listed elements' indices (mesh order), which pick their materials; default all
            elements (m = E).

        Returns
        -------
        (m,) float, J. ``'numba'``: one compiled pass (the force pass's SVD and material code),
        split over threads; ``'numpy'``: ``material.energy(Ds Dm⁻¹) V0``. Non-finite ``F`` gives
        NaN (numpy's ``inv`` raises for an exactly singular ``Dm``, the kernel gives NaN).
        """
        d = self.dim
        Dm = np.asarray(Dm, dtype=np.float64)
        Ds = np.asarray(Ds, dtype=np.float64)
        m = Dm.shape[2] if Dm.ndim == 3 else -1
        if Dm.shape[:2] != (d, d) or Ds.shape != (3, d, m):
            raise ValueError(
                f"element_energies: Ds must be (3, {d}, m) and Dm ({d}, {d}, m), got {Ds.shape} and {Dm.shape}"
            )
        index = self.material_index if elements is None else self.material_index[np.asarray(elements)]
        if index.shape != (m,):
            raise ValueError(f"element_energies: {index.size} elements listed for {m} matrices")
        if self.backend == "numba":
            Ds = np.ascontiguousarray(Ds)
            Dm = np.ascontiguousarray(Dm)
            mat = np.ascontiguousarray(index, dtype=np.int64)
            out = np.empty(m)
            T = max(1, min(self.nthreads, m // parallel.MIN_ELEMENTS_PER_THREAD))

            def slab(k):
                return lambda: _kernels.element_energy_pass(
                    Ds, Dm, mat, self._params, (m * k) // T, (m * (k + 1)) // T, out
                )

            parallel.run_tasks([slab(k) for k in range(T)])
            return out
        return numpy_backend.element_energies(self.materials, index, Ds, Dm)

    def tangent(self, x: ndarray, rest: ndarray | None = None, project: bool = True) -> sp.csr_matrix:
        """Stiffness ``K = ∂²E/∂x²`` (3N, 3N) CSR, N/m, about ``rest`` when given (see :meth:`force`).

        ``project=True`` clamps every diagonal-space block to PSD (symmetric positive semidefinite
        ``K``, for implicit solves); ``project=False`` is the exact Hessian. The returned matrices
        share ``indices``/``indptr`` with each other (the fixed pattern): do not change their
        structure in place.
        """
        self._at_rest(rest)
        return self._tangent(x, project, want_force=False)[1]

    def force_and_tangent(
        self, x: ndarray, rest: ndarray | None = None, project: bool = True
    ) -> tuple[ndarray, sp.csr_matrix]:
        """``(f, K)`` as :meth:`force` and :meth:`tangent`, from one SVD per element."""
        self._at_rest(rest)
        return self._tangent(x, project, want_force=True)

    def _tangent(self, x, project, want_force):
        x = self._positions(x)
        if self.backend == "numba":
            phase_ptr, group_ptr, order = self._schedule()
            data = np.zeros(self.nnz)
            xn = np.ascontiguousarray(x.T)  # node-major for the kernel
            f = np.zeros((self.nnodes, 3) if want_force else (0, 3))
            S = np.empty((self.dim, self.nelems) if want_force else (self.dim, 0))
            Vw, warm = self._warm_start()

            def group(g):
                lo, hi = group_ptr[g], group_ptr[g + 1]
                return lambda: self._element_pass(xn, Vw, warm, order, lo, hi, f, S, tangent=(bool(project), data))

            for p in range(phase_ptr.size - 1):
                parallel.run_tasks([group(g) for g in range(phase_ptr[p], phase_ptr[p + 1])])
            return (np.ascontiguousarray(f.T) if want_force else None), self._matrix(data)
        f, data = numpy_backend.tangent(self, self._deformation_gradient(x), project, want_force)
        return f, self._matrix(data)

    def wave_moduli(self, x: ndarray, rest: ndarray | None = None) -> ndarray:
        """Current P-wave modulus per element (E,), Pa (N/m for membranes), for the adaptive CFL.

        As :meth:`skinsim.materials.Material.wave_modulus`: the largest diagonal-space modulus of
        the element's current phase; ``c = sqrt(modulus / density)`` with :meth:`min_heights` gives
        ``dt ≤ C h / c``. ``force(x, wave_moduli=True)`` gives them with the force, from one SVD.
        """
        self._at_rest(rest)
        x = self._positions(x)
        if self.backend == "numba":
            moduli = self.force(x, wave_moduli=True)[1].wave_moduli
            assert moduli is not None  # asked for
            return moduli
        return self._to_mesh_order(numpy_backend.wave_moduli(self, self._deformation_gradient(x)))
