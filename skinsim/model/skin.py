"""The skin: a triangle membrane bound to a target surface by two implicit tracking forces (docs/design.md 2.5).

A :class:`~skinsim.model.base.Layer`: membrane forces through the fused assembler (with the optional
hinge bending inside its elastic energy, force and tangent), the normal and tangential tracking
potentials of :mod:`skinsim.tracking` (its constraint), the held vertices of inactive triangles (its
attachments), lazy k-ring rebinding and the retargeting of its rest metric toward the target's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .. import retarget as _retarget
from .. import tracking as _tracking

try:  # the compiled tracking pass (numba); the numpy formulas of skinsim.tracking otherwise
    from .. import _tracking_kernels
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _tracking_kernels = None  # type: ignore[assignment]
from ..assembly import ASSEMBLERS, make_assembler
from ..assembly import parallel as _parallel
from ..bending import HingeBending
from ..binding import Binding, BindingError, OpenBoundary, bind_global, phong_normals, rebind_local, vertex_normals
from ..mapping import rest_matrices_tri, surface_basis
from ..materials import Material
from ..mesh import MeshError, k_ring_triangles, validate_surface
from ..state import Control, State
from . import membrane_step as _membrane_step
from .base import LayerBase, ModelError, Potential, material_index, per_item


def _at_corners(values: np.ndarray, corners: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of a per-vertex field (k, M) at bound points with corner ids (3, n)."""
    out = np.take(values, corners[0], axis=1) * bary[0]
    out += np.take(values, corners[1], axis=1) * bary[1]
    out += np.take(values, corners[2], axis=1) * bary[2]
    return out


@dataclass(eq=False)
class SkinModel(LayerBase):
    """The skin: a triangle membrane bound to a target surface by two implicit tracking forces.

    Parameters (all SI)
    -------------------
    points : (3, N) m
        Rest skin vertex positions (on or near the target at rest).
    triangles : (3, T)
    materials : membrane Material or sequence; ``element_material`` (T,) picks one per triangle.
    target_triangles : (3, M)
        Triangles of the target surface (the flesh boundary, or an animated surface).
    target_rest : (3, M_points) m
        The target's rest positions (for the first, global binding and the home points).
    normal_stiffness, tangential_stiffness : 1/s² (per unit mass) or (N,)
        ``k_n`` (stiff) and ``k_t`` (soft, the sliding response), scaled by each vertex's mass.
    normal_damping, tangential_damping : 1/s (per unit mass) or (N,)
    tau : s
        Time constant of the rest-metric retargeting toward the target's pattern.
    rings : int
        k of the k-ring local rebinding (fold safety).
    max_binding_distance : m or None
        Reach of the binding: a skin vertex with no target triangle this close (in the rest pose, or on
        the target at the start of a run) is reported (:class:`~skinsim.binding.BindingError` naming the
        vertices), not silently bound. ``None``: 10% of the target's rest bounding-box diagonal; ``inf``
        binds any vertex however far.
    rebind_tolerance : 1
        Lazy rebinding: a vertex is searched again (k-ring) only when its offset from its bound point,
        measured in the plane of the bound triangle, exceeds this fraction of that triangle's rest size
        ``sqrt(2 A)``; otherwise its binding (a material point of the target) is kept. ``0`` rebinds every
        vertex every substep. The binding then stays within ``rebind_tolerance · sqrt(2 A)`` of the
        closest point of its triangle's plane, which moves the skin off the target by at most that times
        ``sin θ``, θ the tilt between the target's Phong and face normals (docs/skin.md).
    active : (T,) bool or None
        Activity mask over the skin triangles. Only active triangles are assembled (membrane forces,
        step size, rest retargeting and stretch measures act on them; ``State.rest`` holds the active
        triangles' rest matrices only, in their order). Every vertex of an inactive triangle is
        *held*: it sits on its home point on the target (the skin with no sliding) with the home
        point's velocity, at no other cost; a vertex an active triangle shares with an inactive one is
        held too, so it holds the active region like a flesh attachment. ``None``: all active.
    bending_stiffness : N·m
        Flexural rigidity ``D = E t³ / (12 (1 − ν²))`` of an optional discrete-shell hinge bending energy
        over the interior edges of the active triangles (:mod:`skinsim.bending`; rest angles from the bind
        pose). ``0`` (default): no bending, and nothing else changes. When > 0 the bending force joins
        :meth:`elastic_force`, :meth:`elastic_energy` and :meth:`tangent` (every integrator sees it
        through them) and ``stable_dt`` adds its explicit bound ``cfl · 2 / sqrt(λ)``
        (``cfl · sqrt(2/27) h² sqrt(ρt / D)`` on an equilateral mesh of height h).
    backend : 'auto' | 'numba' | 'numpy'
        The fused assembler's backend, and the tracking pass's ('numpy': the formulas of
        :mod:`skinsim.tracking`; otherwise their compiled copy in :mod:`skinsim._tracking_kernels`).
    assembly : 'fused' | 'skfem'
        The assembler (``skinsim.assembly.make_assembler``): fused kernels or scikit-fem's assembly of
        the forms (any material; the same numbers).
    membrane_step : 'explicit' | 'semi-implicit'
        The hybrid's elastic step: explicit (``v + dt M⁻¹ f``, bound by the CFL), or the linearized
        backward Euler of the membrane (and bending) force by ``membrane_cg_iterations`` Jacobi-PCG
        iterations (:mod:`skinsim.model.membrane_step`) at ``membrane_cfl`` times the CFL step (the
        strain-rate bound kept); the rest of the substep is the same (docs/design.md 2.6).

    Bad input raises :class:`~skinsim.mesh.MeshError` (skin mesh: zero-area, duplicate or non-manifold
    triangles, unreferenced or coincident vertices, named by id) or :class:`ModelError`.
    """

    points: np.ndarray
    triangles: np.ndarray
    materials: Sequence[Material] | Material
    target_triangles: np.ndarray
    target_rest: np.ndarray
    element_material: np.ndarray | None = None
    normal_stiffness: float | np.ndarray = 1.0e5
    tangential_stiffness: float | np.ndarray = 50.0
    normal_damping: float | np.ndarray = 50.0
    tangential_damping: float | np.ndarray = 5.0
    tau: float = 0.2
    rings: int = 2
    damping_alpha: float = 0.0
    damping_beta: float = 0.0
    cfl: float = 0.5
    max_strain_step: float = 0.02
    max_binding_distance: float | None = None
    rebind_tolerance: float = 0.01
    active: np.ndarray | None = None
    backend: str = "auto"
    bending_stiffness: float = 0.0
    assembly: str = "fused"
    membrane_step: str = "explicit"
    membrane_cfl: float = 4.0
    membrane_cg_iterations: int = 10

    def __post_init__(self):
        self.points = np.ascontiguousarray(self.points, dtype=np.float64)
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.intp)
        self.target_triangles = np.ascontiguousarray(self.target_triangles, dtype=np.intp)
        self.target_rest = np.ascontiguousarray(self.target_rest, dtype=np.float64)
        self._validate_meshes()
        N, T = self.points.shape[1], self.triangles.shape[1]
        self.materials, self.element_material = material_index(self.materials, self.element_material, T, 2, "materials")
        self.k_n = per_item(self.normal_stiffness, N, "normal_stiffness", allow_inf=True)
        self.k_t = per_item(self.tangential_stiffness, N, "tangential_stiffness")
        self.c_n = per_item(self.normal_damping, N, "normal_damping")
        self.c_t = per_item(self.tangential_damping, N, "tangential_damping")
        if not self.tau >= 0:
            raise ModelError(f"tau: must be >= 0 (s), got {self.tau}")
        self._check_step_settings()
        if int(self.rings) != self.rings or self.rings < 1:
            raise ModelError(f"rings: must be an integer >= 1, got {self.rings}")
        if not (np.isfinite(self.rebind_tolerance) and self.rebind_tolerance >= 0):
            raise ModelError(f"rebind_tolerance: must be finite and >= 0, got {self.rebind_tolerance}")
        if self.max_binding_distance is None:
            self.max_binding_distance = 0.1 * float(np.linalg.norm(np.ptp(self.target_rest, axis=1)))
        if not self.max_binding_distance > 0:
            raise ModelError(f"max_binding_distance: must be > 0 (m), got {self.max_binding_distance}")
        self.max_binding_distance = float(self.max_binding_distance)

        self._set_active(N, T)

        self.rest0, _ = rest_matrices_tri(self.points, self.triangles)
        if self._masked:
            self._tris_active = np.ascontiguousarray(self.triangles[:, self.active])
            self._rest0_active = np.ascontiguousarray(self.rest0[:, :, self.active])
            material_active = self.element_material[self.active]
        else:  # the arrays themselves, so that no mask is bit for bit the model it always was
            self._tris_active, self._rest0_active, material_active = self.triangles, self.rest0, self.element_material
        if self.assembly not in ASSEMBLERS:
            raise ModelError(f"assembly: expected one of {ASSEMBLERS}, got {self.assembly!r}")
        self.assembler = make_assembler(
            self.assembly,
            surface_basis(self.points, self._tris_active, self._rest0_active, intorder=1),
            self.materials,
            material_active,
            Dm=self._rest0_active,
            backend=self.backend,
        )
        areal = np.array([m.areal_density for m in self.materials])[self.element_material]
        self.element_density = areal[self.active] if self._masked else areal
        areas = 0.5 * np.abs(self.rest0[0, 0] * self.rest0[1, 1] - self.rest0[0, 1] * self.rest0[1, 0])
        # The lumped mass of the whole sheet: a free vertex's triangles are all active, so its mass is
        # the active set's; a held vertex's mass only weighs its (prescribed) motion in the reports.
        self.mass = np.bincount(
            self.triangles.ravel(), weights=np.repeat((areal * areas / 3.0)[None, :], 3, axis=0).ravel(), minlength=N
        )
        if (self.mass <= 0).any():
            raise ModelError(f"points: vertices {np.flatnonzero(self.mass <= 0)[:10].tolist()} belong to no triangle")
        self.element_size = self.assembler.min_heights()
        self.neighborhoods = k_ring_triangles(self.target_triangles, int(self.rings), self.target_rest.shape[1])
        #: the target's open edges (:class:`~skinsim.binding.OpenBoundary`): no skin vertex slides past them
        self.open_boundary = OpenBoundary.of(self.target_triangles, self.target_rest.shape[1])
        a, b, c = (self.target_rest[:, self.target_triangles[i]] for i in range(3))
        #: rest size ``sqrt(2 A)`` of each target triangle (M,), m: the scale of the lazy rebinding test
        self.target_size = np.sqrt(np.linalg.norm(np.cross(b - a, c - a, axis=0), axis=0))
        # The home (corresponding) point of each vertex: its binding in the rest pose, fixed for the run.
        self.home = self._bind(self.target_rest, "on the target's rest surface")
        self._home_corners = np.take(self.target_triangles, self.home.triangle, axis=1)
        self._home_bary = np.ascontiguousarray(self.home.bary)
        #: the tracking pass runs compiled (skinsim._tracking_kernels) unless backend = 'numpy'
        self._compiled_tracking = self.backend != "numpy" and _tracking_kernels is not None
        held = self.held_vertices
        self._held_corners = np.ascontiguousarray(self._home_corners[:, held])
        self._held_bary = np.ascontiguousarray(self.home.bary[:, held])
        # retargeting reads the home points of the active triangles' vertices only
        used, local = np.unique(self._tris_active, return_inverse=True)
        self._active_tri_corners = np.ascontiguousarray(self._home_corners[:, used])
        self._active_tri_bary = np.ascontiguousarray(self.home.bary[:, used])
        self._tris_active_local = np.ascontiguousarray(local.reshape(self._tris_active.shape))
        if not (np.isfinite(self.bending_stiffness) and self.bending_stiffness >= 0):
            raise ModelError(f"bending_stiffness: must be finite and >= 0 (N·m), got {self.bending_stiffness}")
        _membrane_step.check_options(self.membrane_step, self.membrane_cfl, self.membrane_cg_iterations)
        #: the hinge bending energy (:class:`~skinsim.bending.HingeBending`), None when bending_stiffness = 0
        self.bending = None
        if self.bending_stiffness > 0:
            self.bending = HingeBending(self.points, self._tris_active, float(self.bending_stiffness))

    # -- the elastic energy: the membrane, and the hinge bending when bending_stiffness > 0 ----------
    def elastic_force(self, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Membrane force (and, with ``bending_stiffness`` > 0, the bending force) at x, (3, N) N."""
        f = LayerBase.elastic_force(self, x, rest)
        if self.bending is None:
            return f
        return f + self.bending.force_and_dt(x, self.element_density)[0]

    def elastic_energy(self, x: np.ndarray, rest: np.ndarray) -> float:
        """Membrane energy about ``rest`` (plus the bending energy when on), J."""
        e = LayerBase.elastic_energy(self, x, rest)
        if self.bending is None:
            return e
        return e + self.bending.energy(x)

    def tangent(self, x: np.ndarray, rest: np.ndarray, project: bool = True) -> sp.csr_matrix:
        """Membrane stiffness (plus the bending Hessian when on), projected PSD by default, N/m."""
        K = LayerBase.tangent(self, x, rest, project)
        if self.bending is None:
            return K
        return (K + self.bending.hessian(x, project=project)).tocsr()

    def stable_dt(self, x: np.ndarray, v: np.ndarray, rest: np.ndarray) -> tuple[float, dict]:
        """The membrane's step (:meth:`LayerBase.stable_dt`), and with bending its bound ``cfl · 2/sqrt(λ)``.

        ``info['elastic_force']`` includes the bending force (from the same pass over the hinges). With
        ``membrane_step = "semi-implicit"`` the CFL and bending bounds are ``membrane_cfl`` times theirs
        (``info['dt_cfl']``, ``info['dt_bending']``; the strain-rate bound is unchanged).
        """
        dt, info = LayerBase.stable_dt(self, x, v, rest)
        if self.bending is not None:
            f_bend, dt_bend = self.bending.force_and_dt(x, self.element_density)
            info["elastic_force"] = info["elastic_force"] + f_bend
            info["dt_bending"] = float(self.cfl * dt_bend)
            dt = float(min(dt, info["dt_bending"]))
        if self.membrane_step == "semi-implicit":
            for name in ("dt_cfl", "dt_bending"):
                if name in info:
                    info[name] *= self.membrane_cfl
            dt = float(min(info["dt_cfl"], info["dt_strain_rate"], info.get("dt_bending", np.inf)))
        return dt, info

    def material_step(self, x: np.ndarray, v: np.ndarray, rest: np.ndarray, f: np.ndarray, dt: float) -> np.ndarray:
        """The elastic step: explicit (:meth:`LayerBase.material_step`) or semi-implicit (``membrane_step``)."""
        if self.membrane_step == "explicit":
            return LayerBase.material_step(self, x, v, rest, f, dt)
        return _membrane_step.semi_implicit_velocity(self, x, v, rest, f, dt, int(self.membrane_cg_iterations))

    def _set_active(self, N: int, T: int) -> None:
        """Validate the activity mask; the free and the held vertices (see the class docstring)."""
        if self.active is None:
            active = np.ones(T, bool)
        else:
            active = np.asarray(self.active)
            if active.dtype != bool:
                raise ModelError(
                    f"active: expected a boolean array of shape ({T},) (one value per skin "
                    f"triangle), got dtype {active.dtype}"
                )
            if active.shape != (T,):
                raise ModelError(
                    f"active: expected a boolean array of shape ({T},) (one value per skin "
                    f"triangle), got shape {active.shape}"
                )
            if not active.any():
                raise ModelError(
                    "active: no skin triangle is active; leave a skin with nothing to simulate out of the scene"
                )
            active = active.copy()
        self.active = active
        self._masked = not bool(active.all())
        self.n_active_elements = int(active.sum())
        # Every vertex of an inactive triangle is held on its home point; where an active triangle
        # shares it, it holds the active region (a boundary condition, as flesh attachments are).
        free = np.zeros(N, bool)
        free[self.triangles[:, active].ravel()] = True
        free[self.triangles[:, ~active].ravel()] = False
        #: (N,) bool: vertices simulated (in active triangles only)
        self.free = free
        #: (N,) bool: vertices held on their home points (in an inactive triangle)
        self.held = ~free
        self.free_vertices = np.flatnonzero(free)
        self.held_vertices = np.flatnonzero(~free)

    def _validate_meshes(self) -> None:
        """Reject a skin mesh the membrane cannot use, and a target that would fail later (ids named)."""
        try:
            validate_surface(self.points, self.triangles, source="skin")
        except MeshError as error:
            ids = error.ids
            if ids is not None and "vertex ids" in str(error):
                users = np.flatnonzero(np.isin(self.triangles, ids).any(axis=0))
                if users.size:  # coincident vertices: name the triangles that use them too
                    shown = ", ".join(str(int(t)) for t in users[:10])
                    more = f", ... ({users.size - 10} more)" if users.size > 10 else ""
                    raise MeshError(
                        f"{error}; they are used by skin triangles [{shown}{more}]", source="skin", ids=ids
                    ) from error
            raise
        P, tris = self.target_rest, self.target_triangles
        if P.ndim != 2 or P.shape[0] != 3 or P.shape[1] == 0:
            raise ModelError(f"target_rest: expected shape (3, M_points), got {P.shape}")
        if tris.ndim != 2 or tris.shape[0] != 3 or tris.shape[1] == 0:
            raise ModelError(f"target_triangles: expected shape (3, M) with M > 0, got {tris.shape}")
        bad = np.flatnonzero(~np.isfinite(P).all(axis=0))
        if bad.size:
            raise ModelError(f"target_rest: non-finite coordinates at target vertices {bad[:10].tolist()}")
        bad = np.flatnonzero(((tris < 0) | (tris >= P.shape[1])).any(axis=0))
        if bad.size:
            raise ModelError(
                f"target_triangles: vertex ids out of range [0, {P.shape[1]}) in target triangles {bad[:10].tolist()}"
            )

    def _bind(self, target_points: np.ndarray, where: str) -> Binding:
        """Global binding of the rest skin vertices, every vertex within ``max_binding_distance``."""
        reach = self.max_binding_distance
        assert reach is not None  # __post_init__ gives the default
        try:
            return bind_global(
                self.points, target_points, self.target_triangles, max_distance=None if np.isinf(reach) else reach
            )
        except BindingError as error:
            ids = error.vertices
            shown = ", ".join(str(int(i)) for i in ids[:20]) + (" ..." if ids.size > 20 else "")
            raise BindingError(
                f"SkinModel: {ids.size} skin vertices have no target triangle within max_binding_distance = "
                f"{reach:.4g} m {where}: vertex ids [{shown}]; move the skin onto the target or raise "
                "max_binding_distance",
                ids,
            ) from error

    @property
    def n_points(self) -> int:
        return self.points.shape[1]

    @property
    def n_elements(self) -> int:
        return self.triangles.shape[1]

    def initial_state(self, target_points: np.ndarray, t0: float = 0.0) -> State:
        """The skin starts at its rest positions, bound globally to the target's closest points.

        With an activity mask the held vertices start on their home points, bound there, and ``rest``
        holds the active triangles' rest matrices only.
        """
        target_points = np.asarray(target_points, dtype=np.float64)
        binding = self._bind(target_points, f"on the target at t = {t0:g} s")
        x = self.points.copy()
        if self._masked:  # held vertices start on their home points, bound there
            x[:, self.held_vertices] = _at_corners(target_points, self._held_corners, self._held_bary)
            binding = self._hold_binding(binding)
        return State(t=float(t0), x=x, v=np.zeros_like(self.points), rest=self._rest0_active.copy(), binding=binding)

    def _hold_binding(self, binding: Binding) -> Binding:
        """``binding`` with every held vertex bound to its home point (where it is)."""
        tri, bary = binding.triangle.copy(), binding.bary.copy()
        held = self.held_vertices
        tri[held] = self.home.triangle[held]
        bary[:, held] = self._held_bary
        return Binding(tri, bary)

    def apply_attachments(self, x: np.ndarray, v: np.ndarray, control: Control) -> None:
        """Held vertices (those of inactive triangles) take their home point's position and velocity (in place).

        Nothing to do without an activity mask.
        """
        if not self._masked:
            return
        P, V = control.target_points, control.target_velocities
        both = _at_corners(np.concatenate([P, V]), self._held_corners, self._held_bary)
        a, va = np.split(both, 2)
        _tracking.apply_attachments(x, v, self.held_vertices, a, va)

    # -- tracking ----------------------------------------------------------------------------------
    def tracking_targets(self, binding: Binding, control: Control):
        """Binding point p, its velocity, the Phong normal there, home point a and its velocity (3, N) each."""
        P, V, tris = control.target_points, control.target_velocities, self.target_triangles
        vn = vertex_normals(P, tris)
        # positions and velocities interpolated together: one gather per corner for both
        both = np.concatenate([P, V])
        p, vp = np.split(_at_corners(both, np.take(tris, binding.triangle, axis=1), binding.bary), 2)
        n = phong_normals(P, tris, binding, vertex_normals=vn)
        a, va = np.split(_at_corners(both, self._home_corners, self.home.bary), 2)
        return p, vp, n, a, va

    def home_points(self, target_points: np.ndarray) -> np.ndarray:
        """The home point of every vertex on the target at ``target_points`` (3, N), m."""
        if self._compiled_tracking:  # the same sums, compiled (no temporaries)
            assert _tracking_kernels is not None
            out = np.empty((3, self.n_points))
            values = np.ascontiguousarray(target_points, dtype=np.float64)
            _tracking_kernels.at_corners(values, self._home_corners, self._home_bary, out)
            return out
        return _at_corners(target_points, self._home_corners, self.home.bary)

    def tracking_passes(self, x, v, binding: Binding, control: Control, dt: float) -> np.ndarray:
        """The implicit normal pass, then the implicit tangential pass (docs/design.md 2.5): no linear system.

        Only the free vertices are passed (with an activity mask the held ones keep ``v``; the substep's
        end puts them on their home points). With the compiled backend (``backend`` 'auto' or 'numba'
        where numba is installed) targets, normals and both passes run as one loop
        (:mod:`skinsim._tracking_kernels`, held equal to the numpy formulas by
        ``tests/unit/test_tracking_kernels.py``); with 'numpy', :func:`skinsim.tracking.normal_pass` and
        :func:`skinsim.tracking.tangential_pass`.
        """
        if self._compiled_tracking:
            return self._tracking_passes_compiled(x, v, binding, control, dt)
        idx = self.free_vertices
        p, vp, n, a, va = (np.take(q, idx, axis=1) for q in self.tracking_targets(binding, control))
        m = self.mass[idx]
        xs, vs = np.take(x, idx, axis=1), np.take(v, idx, axis=1)
        vs = _tracking.normal_pass(xs, vs, m, p, vp, n, self.k_n[idx] * m, self.c_n[idx] * m, dt)
        vs = _tracking.tangential_pass(xs, vs, m, a, va, n, self.k_t[idx] * m, self.c_t[idx] * m, dt)
        out = np.array(v, dtype=np.float64)  # the held vertices keep v
        out[:, idx] = vs
        return out

    def _tracking_passes_compiled(self, x, v, binding: Binding, control: Control, dt: float) -> np.ndarray:
        """:meth:`tracking_passes` by the compiled loop of :mod:`skinsim._tracking_kernels`."""
        if not (np.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be positive and finite, got {dt}")
        assert _tracking_kernels is not None  # _compiled_tracking says so
        P, V, x = (np.ascontiguousarray(a, dtype=float) for a in (control.target_points, control.target_velocities, x))
        tris = self.target_triangles
        normals = np.empty_like(P)
        _tracking_kernels.vertex_normals(P, tris, normals)
        target = np.empty((P.shape[1], 9))  # a row per target vertex: its corner reads stay in cache
        _tracking_kernels.pack_target(P, V, normals, target)
        out = np.array(v, dtype=np.float64, order="C")  # the held vertices keep v
        per_vertex = (self._home_corners, self._home_bary, self.k_n, self.c_n, self.k_t, self.c_t)
        args = (x, out, self.mass, target, tris, binding.triangle, binding.bary, *per_vertex, float(dt))
        idx = self.free_vertices
        # a vertex writes its own column only: slabs of vertices on threads give the same numbers
        _parallel.run_slabs(lambda lo, hi: _tracking_kernels.tracking_passes(*args, idx[lo:hi], out), idx.size)
        return out

    def tracking_forces(self, x, v, binding: Binding, control: Control) -> np.ndarray:
        """The two tracking forces and their damping at (x, v), (3, N) N (:func:`skinsim.tracking.tracking_forces`)."""
        p, vp, n, a, va = self.tracking_targets(binding, control)
        m = self.mass
        return _tracking.tracking_forces(x, v, p, vp, a, va, n, self.k_n * m, self.c_n * m, self.k_t * m, self.c_t * m)

    # -- the layer contract ---------------------------------------------------------------------------
    @staticmethod
    def _binding(binding: Binding | None) -> Binding:
        """A skin state's binding (every skin state has one: :meth:`initial_state` makes it)."""
        if binding is None:
            raise ModelError(
                "SkinModel: the state has no binding (State.binding is None); start from SkinModel.initial_state"
            )
        return binding

    def reference_velocity(self, state: State, control: Control) -> np.ndarray:
        """Damping acts on the velocity relative to each vertex's binding point, (3, N) m/s."""
        binding = self._binding(state.binding)
        if self._compiled_tracking:  # Binding.velocities' sums, compiled (no temporaries)
            assert _tracking_kernels is not None
            out = np.empty((3, self.n_points))
            V = np.ascontiguousarray(control.target_velocities, dtype=np.float64)
            bary = np.ascontiguousarray(binding.bary)
            _tracking_kernels.at_binding(V, self.target_triangles, binding.triangle, bary, out)
            return out
        return binding.velocities(control.target_velocities, self.target_triangles)

    def constraint_pass(self, x: np.ndarray, v: np.ndarray, state: State, control: Control, dt: float) -> np.ndarray:
        """The hybrid's implicit constraint update: :meth:`tracking_passes` (normal, then tangential), then
        on an open target the outward part of the step past a boundary edge removed (:class:`OpenBoundary`)."""
        binding = self._binding(state.binding)
        v = self.tracking_passes(x, v, binding, control, dt)
        return self.open_boundary.clamp_velocities(x, v, binding, control.target_points, dt)

    def constraint_force(self, x: np.ndarray, v: np.ndarray, state: State, control: Control) -> np.ndarray:
        """The tracking forces evaluated explicitly: :meth:`tracking_forces`."""
        return self.tracking_forces(x, v, self._binding(state.binding), control)

    def constraint_potential(self, state: State, control: Control, dt: float) -> Potential:
        """The tracking potentials and their damping over a step from ``state`` (n, p, a frozen in it).

        :func:`skinsim.tracking.tracking_potential` with the targets at the control's time.
        """
        p, vp, n, a, va = self.tracking_targets(self._binding(state.binding), control)
        m, x = self.mass, state.x
        k_n, c_n, k_t, c_t = self.k_n * m, self.c_n * m, self.k_t * m, self.c_t * m

        def potential(y: np.ndarray):
            return _tracking.tracking_potential(y, x, dt, p, vp, a, va, n, k_n, c_n, k_t, c_t)

        # an open target: a one-sided penalty (stiffness k_n m) on the outward offset past a boundary edge
        return self.open_boundary.clamp_potential(potential, self._binding(state.binding), control.target_points, k_n)

    @staticmethod
    def _target(control: Control) -> tuple[np.ndarray, np.ndarray]:
        """The target surface's points and velocities in a skin control (the frame loop sets both)."""
        P, V = control.target_points, control.target_velocities
        if P is None or V is None:
            raise ModelError("SkinModel: the control has no target surface (target_points/target_velocities)")
        return P, V

    def fixed_positions(self, control: Control) -> np.ndarray:
        """The held vertices' positions: every vertex's home point on the target, (3, N) m."""
        return self.home_points(self._target(control)[0])

    def rebind(self, x: np.ndarray, binding: Binding | None, control: Control) -> Binding:
        """Closest point among the triangles within k rings of the current binding (fold-safe).

        Lazy (``rebind_tolerance`` > 0): a vertex whose offset from its bound point, in the plane of the
        bound triangle, is within ``rebind_tolerance · sqrt(2 A_rest)`` of that triangle keeps its
        binding (a material point of the target) unsearched. Returns a new :class:`Binding`.
        """
        binding = self._binding(binding)
        keep = self.rebind_tolerance * self.target_size if self.rebind_tolerance > 0 else None
        P, tris = control.target_points, self.target_triangles
        search = dict(keep_within=keep, on_threads=_parallel.run_slabs)
        if not self._masked:  # at a boundary vertex, bound in a triangle with an open edge through it
            new = rebind_local(x, P, tris, binding, self.neighborhoods, **search)
            return self.open_boundary.onto_open_triangles(new)
        # Only the free vertices are searched; the held ones sit on their home points, bound there.
        idx = self.free_vertices
        new = self._hold_binding(binding)
        if idx.size:
            bound = Binding(np.take(binding.triangle, idx), np.take(binding.bary, idx, axis=1))
            sub = rebind_local(np.take(x, idx, axis=1), P, tris, bound, self.neighborhoods, **search)
            new.triangle[idx] = sub.triangle
            new.bary[:, idx] = sub.bary
        return self.open_boundary.onto_open_triangles(new)

    def retarget(self, rest: np.ndarray, control: Control, dt: float | None, x: np.ndarray | None = None) -> np.ndarray:
        """Blend each triangle's rest metric toward the metric of its vertices' home points on the target.

        The home points (each vertex's correspondence on the target) carry the animated pattern; the
        rest is rebuilt from the blended metric by Cholesky, rotation-free (docs/design.md 2.5), in one
        compiled pass per triangle (``retarget.retarget_metric_from_points``). ``x`` is
        not used (the contract's signature: the flesh guards its step with it). ``dt=None`` retargets
        at once (as the flesh's initial state does).
        """
        alpha = 1.0 if dt is None else _retarget.alpha_from_tau(dt, self.tau)
        if alpha == 0.0:  # tau = inf: a fixed rest state
            return rest.copy()
        P = self._target(control)[0]
        if self._masked:
            a = _at_corners(P, self._active_tri_corners, self._active_tri_bary)
            return _retarget.retarget_metric_from_points(rest, a, self._tris_active_local, alpha)
        return _retarget.retarget_metric_from_points(rest, self.home_points(P), self.triangles, alpha)

    def measures(self, state: State, control: Control | None = None) -> dict:
        """Stretch (vs the current rest and vs the bind pose), tracking errors and inversions, for the report.

        With a ``control``: ``normal_offset_max``/``_rms`` (m, ``|n·(x − p)|``), ``target_distance_max`` (m,
        ``|x − p|``: the whole distance to the bound point), ``sliding_max`` (m,
        ``|T (x − a)|``), ``inverted_elements`` (skin triangles whose normal points against the target's
        Phong normal at their vertices' bindings) and ``min_J`` (area ratio vs the rest, negative where
        inverted). Stretches and inversions are over the active triangles; the tracking errors over every
        vertex (a held vertex, on its home point, counts 0).
        """
        S = self.stretches(state.x, state.rest)
        S0 = self.stretches(state.x, self._rest0_active)
        out = {
            "max_stretch": float(S.max()),
            "min_stretch": float(S.min()),
            "max_stretch_from_bind": float(S0.max()),
            "min_stretch_from_bind": float(S0.min()),
            "nan": bool(not np.isfinite(state.x).all() or not np.isfinite(state.v).all()),
        }
        if control is not None and state.binding is not None:
            p, _, n, a, _ = self.tracking_targets(state.binding, control)
            off = np.einsum("in,in->n", n, state.x - p)
            slide = state.x - a
            slide -= np.einsum("in,in->n", n, slide) * n
            out["normal_offset_max"] = float(np.abs(off).max())
            out["normal_offset_rms"] = float(np.sqrt(np.mean(off**2)))
            out["sliding_max"] = float(np.sqrt(np.einsum("in,in->n", slide, slide)).max())
            # the whole distance to the bound point: past an open target's edge the offset lies in the
            # edge's plane, where its normal component reads nothing
            out["target_distance_max"] = float(np.linalg.norm(state.x - p, axis=0).max())
            tris = self._tris_active
            x0, x1, x2 = (state.x[:, tris[i]] for i in range(3))
            skin_normal = np.cross(x1 - x0, x2 - x0, axis=0)
            target_normal = n[:, tris[0]] + n[:, tris[1]] + n[:, tris[2]]
            orientation = np.sign(np.einsum("in,in->n", skin_normal, target_normal))
            out["inverted_elements"] = int((orientation <= 0).sum())
            out["min_J"] = float((S[:, 0] * S[:, 1] * np.where(orientation > 0, 1.0, -1.0)).min())
        return out
