"""Models: what is fixed for a run (meshes, materials, masses, attachments, maps), per layer.

``FleshModel`` is the tetrahedral flesh that tracks an animation by rest-state retargeting (DESIGN.md
2.4); ``SkinModel`` is the triangle membrane bound to a target surface (DESIGN.md 2.5). A model owns the
physics of its layer (elastic forces through the fused assembler, the tracking passes, retargeting, the
stable step); the integrators in ``skinsim.integrators`` only order these pieces in time. A model builds
its initial ``State`` and, at any time, the ``Control`` the animation prescribes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp

from . import retarget as _retarget
from . import tracking as _tracking
from .animation import Animation
from .assembly import FusedAssembler
from .binding import Binding, BindingError, bind_global, phong_normals, rebind_local, vertex_normals
from .materials import Material
from .mesh import MeshError, Surface, k_ring_triangles, validate_surface
from .state import Control, State


class ModelError(ValueError):
    """A model was given inconsistent input; the message names the parameter."""


def _per_item(value, n: int, name: str, positive: bool = False, allow_inf: bool = False) -> np.ndarray:
    """A scalar or an (n,) array → an (n,) float array, validated."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ModelError(f"{name}: expected a scalar or an array of shape ({n},), got shape {arr.shape}")
    bad = np.isnan(arr) | (arr < 0) | (~np.isfinite(arr) if not allow_inf else np.zeros(n, bool))
    if positive:
        bad |= arr == 0
    if bad.any():
        ids = np.flatnonzero(bad)[:10].tolist()
        rule = "> 0" if positive else ">= 0"
        raise ModelError(f"{name}: values must be finite and {rule}; bad at items {ids} ({bad.sum()} in all)")
    return arr


def _material_index(materials, element_material, n_elements: int, dim: int, name: str):
    if isinstance(materials, Material):
        materials = (materials,)
    materials = tuple(materials)
    for i, mat in enumerate(materials):
        if not isinstance(mat, Material):
            raise ModelError(f"{name}[{i}]: expected a skinsim material, got {type(mat).__name__}")
        if mat.dim != dim:
            raise ModelError(f"{name}[{i}]: {type(mat).__name__} has dim {mat.dim}, this layer needs dim {dim}")
    if element_material is None:
        element_material = np.zeros(n_elements, dtype=np.intp)
    element_material = np.asarray(element_material, dtype=np.intp)
    if element_material.shape != (n_elements,):
        raise ModelError(f"element_material: expected shape ({n_elements},), got {element_material.shape}")
    bad = (element_material < 0) | (element_material >= len(materials))
    if bad.any():
        raise ModelError(
            f"element_material: indices must be in [0, {len(materials)}); bad at elements "
            f"{np.flatnonzero(bad)[:10].tolist()}"
        )
    return materials, element_material


def _strain_rate(F: np.ndarray, Fdot: np.ndarray) -> np.ndarray:
    """Frobenius norm of the Green-strain rate sym(Fᵀ Ḟ) per element: zero for rigid motion."""
    E_dot = np.einsum("kie,kje->ije", F, Fdot)
    E_dot = 0.5 * (E_dot + E_dot.transpose(1, 0, 2))
    return np.sqrt(np.einsum("ije,ije->e", E_dot, E_dot))


class _Layer:
    """What flesh and skin share: elastic forces, damping, the adaptive step."""

    assembler: FusedAssembler
    mass: np.ndarray
    free: np.ndarray
    element_density: np.ndarray
    element_size: np.ndarray
    damping_alpha: float
    damping_beta: float
    cfl: float
    max_strain_step: float

    # -- elastic part ---------------------------------------------------------------------------
    def elastic_force(self, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Elastic force −∂E/∂x at positions x (3, N) with rest matrices ``rest``: (3, N), N."""
        cached = getattr(self, "_force_cache", None)
        if cached is not None and cached[0] is x and cached[1] is rest:
            return cached[2]  # computed with the wave moduli by stable_dt for this very substep
        self.assembler.set_rest(rest)
        return self.assembler.force(x)[0]

    def elastic_energy(self, x: np.ndarray, rest: np.ndarray) -> float:
        """Elastic energy about the given rest state, J."""
        self.assembler.set_rest(rest)
        return float(self.assembler.energy(x))

    def tangent(self, x: np.ndarray, rest: np.ndarray, project: bool = True) -> sp.csr_matrix:
        """Stiffness ∂²E/∂x² (projected PSD by default), in the assembler's dof order."""
        self.assembler.set_rest(rest)
        return self.assembler.tangent(x, project=project)

    def stable_dt(self, x: np.ndarray, v: np.ndarray, rest: np.ndarray) -> tuple[float, dict]:
        """The largest stable material substep from the CURRENT stiffness (DESIGN.md 2.6).

        ``dt = min(cfl · h_e / c_e, ε_max / |ε̇_e|)`` over elements, with ``c_e = sqrt(M_e / ρ_e)`` the
        tangent P-wave speed of the element's current phase (so an element in its stiff phase drives the
        step down) and ``ε̇`` the Green-strain rate (zero for rigid motion). Returns ``(dt, info)``.
        """
        self.assembler.set_rest(rest)
        # One pass gives the force too; the substep that follows reuses it (same x and rest objects).
        f, fields = self.assembler.force(x, wave_moduli=True)
        self._force_cache = (x, rest, f)
        modulus = fields.wave_moduli
        speed = np.sqrt(np.maximum(modulus, 0.0) / self.element_density)
        with np.errstate(divide="ignore"):
            dt_cfl = np.where(speed > 0, self.cfl * self.element_size / np.maximum(speed, 1e-300), np.inf)
        F = self.assembler.deformation_gradient(x)
        Fdot = self.assembler.deformation_gradient(v)  # F is linear in the nodal values
        rate = _strain_rate(F, Fdot)
        with np.errstate(divide="ignore"):
            dt_rate = np.where(rate > 0, self.max_strain_step / np.maximum(rate, 1e-300), np.inf)
        i_cfl = int(np.argmin(dt_cfl))
        dt = float(min(dt_cfl[i_cfl], dt_rate.min()))
        info = {"dt_cfl": float(dt_cfl[i_cfl]), "dt_strain_rate": float(dt_rate.min()), "limiting_element": i_cfl,
                "max_wave_speed": float(speed.max())}
        return dt, info

    def damping_matrix(self, x: np.ndarray, rest: np.ndarray) -> sp.csr_matrix | None:
        """The stiffness-proportional part β K of the Rayleigh damping (None when β = 0)."""
        if self.damping_beta == 0:
            return None
        return self.damping_beta * self.tangent(x, rest, project=True)

    def implicit_damping(self, v_star: np.ndarray, v_ref: np.ndarray, dt: float, D_beta=None,
                         warm: np.ndarray | None = None) -> np.ndarray:
        """Solve ``(M + dt D)(v⁺ − v_ref) = M (v* − v_ref)`` with ``D = α M + β K`` on the free nodes.

        Damping acts on the velocity relative to the animation (``v_ref``), so the gross animated motion
        is not damped. With β = 0 this is closed form per node; otherwise warm-started Jacobi-CG.
        """
        rel = v_star - v_ref
        if D_beta is None:
            return v_ref + rel / (1.0 + dt * self.damping_alpha)
        from scipy.sparse.linalg import cg

        asm = self.assembler
        m = asm.to_dofs(np.broadcast_to(self.mass, (3, self.mass.size)))
        free = asm.to_dofs(np.broadcast_to(self.free, (3, self.free.size)).astype(float)) > 0.5
        A = dt * D_beta
        A = (A[free][:, free] + sp.diags((1.0 + dt * self.damping_alpha) * m[free])).tocsr()
        b = m[free] * asm.to_dofs(rel)[free]
        x0 = None
        if warm is not None:
            x0 = asm.to_dofs(warm - v_ref)[free]
        diag = A.diagonal()
        precond = sp.linalg.LinearOperator(A.shape, matvec=lambda r: r / diag)
        y, _ = cg(A, b, x0=x0, rtol=1e-8, atol=0.0, maxiter=200, M=precond)
        out = asm.to_dofs(rel)
        out[:] = 0.0
        out[free] = y
        return v_ref + asm.from_dofs(out)

    def kinetic_energy(self, v: np.ndarray) -> float:
        """½ Σ m |v|², J."""
        return 0.5 * float(np.sum(self.mass * np.einsum("in,in->n", v, v)))


@dataclass(eq=False)
class FleshModel(_Layer):
    """The flesh: a tet mesh that tracks an animation by retargeting its rest state.

    Parameters (all SI)
    -------------------
    points : (3, N) m
        Rest (bind-pose) node positions.
    tets : (4, E)
        Tet connectivity, positively oriented.
    materials : Material or sequence of Material
        Volumetric materials; ``element_material`` (E,) picks one per tet (a material per region).
    animation : Animation
        The animated target of every flesh node (a rig or a cached sequence).
    kinematic : (N,) bool
        Nodes that follow the animation exactly (inside bones, or marked by a map).
    tau : float or (E,) s
        Retargeting time constant per tet: 0 retargets at once, ``inf`` never (a fixed rest state).
    damping_alpha : 1/s
        Mass-proportional damping of the velocity relative to the animation.
    damping_beta : s
        Stiffness-proportional damping (needs a CG solve per substep).
    goal_stiffness : N/m per kg (1/s²)
        Optional goal springs toward the animated positions (the baseline the method improves on);
        applied implicitly per node. 0 (default) disables them.
    cfl, max_strain_step
        The adaptive step: Courant number and the largest strain increment per substep.
    active : (E,) bool or None
        Activity mask; inactive tets and their nodes follow the animation at no cost (only active tets
        are assembled). A node an active tet shares with an inactive one is an attachment, so an
        active region is held by the animated region around it.
    """

    points: np.ndarray
    tets: np.ndarray
    materials: Sequence[Material] | Material
    animation: Animation
    kinematic: np.ndarray | None = None
    element_material: np.ndarray | None = None
    tau: float | np.ndarray = 0.05
    damping_alpha: float = 0.0
    damping_beta: float = 0.0
    goal_stiffness: float | np.ndarray = 0.0
    cfl: float = 0.5
    max_strain_step: float = 0.02
    active: np.ndarray | None = None
    backend: str = "auto"

    def __post_init__(self):
        self.points = np.ascontiguousarray(self.points, dtype=np.float64)
        self.tets = np.ascontiguousarray(self.tets, dtype=np.intp)
        N, E = self.points.shape[1], self.tets.shape[1]
        if self.animation.n_points != N:
            raise ModelError(f"animation: animates {self.animation.n_points} nodes, the flesh mesh has {N}")
        self.materials, self.element_material = _material_index(
            self.materials, self.element_material, E, 3, "materials")
        kin = np.zeros(N, bool) if self.kinematic is None else np.asarray(self.kinematic, bool)
        if kin.shape != (N,):
            raise ModelError(f"kinematic: expected a boolean array of shape ({N},), got {kin.shape}")
        self.tau = _per_item(self.tau, E, "tau", allow_inf=True)
        self._never_retarget = bool(np.isinf(self.tau).all())
        self.goal_stiffness = _per_item(self.goal_stiffness, N, "goal_stiffness")
        for name in ("damping_alpha", "damping_beta"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ModelError(f"{name}: must be finite and >= 0, got {getattr(self, name)}")
        if not 0 < self.cfl <= 1:
            raise ModelError(f"cfl: must be in (0, 1], got {self.cfl}")
        if not self.max_strain_step > 0:
            raise ModelError(f"max_strain_step: must be > 0, got {self.max_strain_step}")

        active = np.ones(E, bool) if self.active is None else np.asarray(self.active, bool)
        if active.shape != (E,):
            raise ModelError(f"active: expected a boolean array of shape ({E},), got {active.shape}")
        if not active.any():
            raise ModelError("active: no tet is active; leave a flesh with nothing to simulate out of the scene")
        self.active = active
        # Every node of an inactive tet follows the animation: where an active tet shares it, it holds
        # the active region (retargeting fixes no position, so an unattached island would drift off).
        node_free = np.zeros(N, bool)
        node_free[self.tets[:, active].ravel()] = True
        node_free[self.tets[:, ~active].ravel()] = False
        self.kinematic = kin | ~node_free
        self.free = ~self.kinematic
        self.kinematic_nodes = np.flatnonzero(self.kinematic)
        self.n_active_elements = int(active.sum())
        tau_active = self.tau[active]
        self._partial_blend = (tau_active > 0) & np.isfinite(tau_active)

        from .mapping import rest_matrices_tet

        self.rest0 = rest_matrices_tet(self.points, self.tets)
        self._tets_active = np.ascontiguousarray(self.tets[:, active])
        self._rest0_active = np.ascontiguousarray(self.rest0[:, :, active])
        self._rest0_active_inv = np.ascontiguousarray(np.moveaxis(np.linalg.inv(np.moveaxis(self._rest0_active, -1, 0)), 0, -1))
        from skfem import MeshTet1

        from .mapping import tet_basis

        # sort_t=False: the rest matrices refer to the given node order of every tet.
        mesh = MeshTet1(np.ascontiguousarray(self.points), np.ascontiguousarray(self.tets[:, active]),
                        sort_t=False, validate=False)
        self.assembler = FusedAssembler(tet_basis(mesh, self.rest0[:, :, active], intorder=1), self.materials,
                                        self.element_material[active], Dm=self.rest0[:, :, active],
                                        backend=self.backend, warm_start=False)
        # warm_start=False: a warm-started SVD carries state outside the State (its last V), which would
        # make a resumed run differ from an uninterrupted one at round-off; it gained only 3–8%.
        self.element_density = np.array([m.density for m in self.materials])[self.element_material[active]]
        volumes = np.abs(np.linalg.det(np.moveaxis(self.rest0[:, :, active], -1, 0))) / 6.0
        self.mass = np.bincount(self.tets[:, active].ravel(), weights=np.repeat(
            (self.element_density * volumes / 4.0)[None, :], 4, axis=0).ravel(), minlength=N)
        self.mass = np.where(self.mass > 0, self.mass, 1.0)  # inactive nodes: kinematic, mass unused
        self.element_size = self.assembler.min_heights()

    # -- sizes -----------------------------------------------------------------------------------
    @property
    def n_points(self) -> int:
        return self.points.shape[1]

    @property
    def n_elements(self) -> int:
        return self.tets.shape[1]

    # -- the animation ---------------------------------------------------------------------------
    def control(self, t: float) -> Control:
        """The animated positions and velocities of every flesh node at ``t``."""
        return Control(t=float(t), x_anim=self.animation.positions(t), v_anim=self.animation.velocities(t))

    def initial_state(self, t0: float = 0.0) -> State:
        """The sim starts on the animation, at rest relative to it, with its rest retargeted at once."""
        c = self.control(t0)
        rest = self.retarget(self.rest0[:, :, self.active].copy(), c, dt=None)
        return State(t=float(t0), x=c.x_anim.copy(), v=c.v_anim.copy(), rest=rest)

    # -- pieces of a substep ---------------------------------------------------------------------
    def retarget(self, rest: np.ndarray, control: Control, dt: float, x: np.ndarray | None = None) -> np.ndarray:
        """Blend each active tet's rest toward the rotation-free animated shape (DESIGN.md 2.4).

        With ``x`` (the positions the new rest will act on) the step is energy-guarded where it is a
        partial blend (0 < τ < ∞): a tet's elastic energy after the step may not exceed the larger of its
        energy before the step and its energy about the fully retargeted rest ``Dm*`` (what the animation
        itself asks for). A step that would overshoot both, which happens where the energy is not convex
        along the blend (near inversion, across the stiff-phase knee), is scaled back per tet by
        bisection (``retarget.limit_retarget_energy``), so retargeting never adds energy by itself. τ = 0
        replaces the rest by ``Dm*`` and needs no guard. The energies are the assembler's compiled
        element energies (numpy materials with ``backend='numpy'``); a tet whose blend leaves its rest
        unchanged bit for bit is only evaluated once (for the tolerance's scale): its step adds nothing.
        """
        if dt is not None and self._never_retarget:
            return rest
        alpha = 1.0 if dt is None else _retarget.alpha_from_tau(dt, self.tau[self.active])
        guarded = x is not None and dt is not None and bool(self._partial_blend.any())
        # The guard needs the fully retargeted rest Dm* too: the same pass computes it.
        new = _retarget.retarget_tets_from_positions(rest, self._rest0_active, self._rest0_active_inv,
                                                     control.x_anim, self._tets_active, alpha,
                                                     return_target=guarded)
        if not guarded:
            return new
        new, target = new
        idx = np.flatnonzero(self._partial_blend)
        whole = idx.size == self.n_active_elements  # every active tet blends partially (the default τ)
        pick = (lambda a: a) if whole else (lambda a: np.take(a, idx, axis=-1))
        rest_idx = pick(rest)
        target = pick(target)
        Ds = np.take(x, pick(self._tets_active)[1:], axis=1) - np.take(x, pick(self._tets_active)[:1], axis=1)
        e_old = self._element_energies(Ds, rest_idx, idx)
        slack = 1e-12 * max(float(np.abs(e_old).max()), 1e-300)
        # A tet whose blend leaves its rest bit for bit unchanged (its rest has converged to the target to
        # round-off, e.g. while the animation holds still) keeps it whatever its energies: its step adds
        # exactly nothing. Only the others are guarded (the slack still scales with every partial tet).
        moving = np.flatnonzero(np.any(pick(new) != rest_idx, axis=(0, 1)))
        if moving.size == 0 and not np.isnan(slack):
            return new
        if moving.size < idx.size and not np.isnan(slack):
            sub = lambda a: np.take(a, moving, axis=-1)
        else:  # all moving (or a NaN energy, which the limiter reports): no gathers
            moving, sub = np.arange(idx.size), (lambda a: a)
        Ds_m, e_old_m, elements_m = sub(Ds), sub(e_old), idx[moving]
        m = moving.size

        def energy(Dm, elements):
            if elements.size == m:  # the limiter's full passes list every element, in order
                return self._element_energies(Ds_m, Dm, elements_m)
            return self._element_energies(Ds_m[:, :, elements], Dm, elements_m[elements])

        every = np.arange(m)
        budget = np.maximum(energy(sub(target), every) - e_old_m, 0.0) + slack
        limited, _ = _retarget.limit_retarget_energy(energy, sub(rest_idx), sub(pick(new)), budget,
                                                     energy_old=e_old_m)
        new[:, :, idx[moving]] = limited
        return new

    def _element_energies(self, Ds: np.ndarray, Dm: np.ndarray, elements: np.ndarray) -> np.ndarray:
        """Elastic energy (J) of the listed active tets with edge matrices Ds and rest matrices Dm (3, 3, m).

        The assembler's :meth:`~skinsim.assembly.FusedAssembler.element_energies`: compiled with the
        'numba' backend, the vectorized materials with 'numpy'.
        """
        return self.assembler.element_energies(Ds, Dm, elements)

    def apply_attachments(self, x: np.ndarray, v: np.ndarray, control: Control) -> None:
        """Kinematic nodes take the animated position and velocity exactly (in place)."""
        nodes = self.kinematic_nodes
        _tracking.apply_attachments(x, v, nodes, control.x_anim[:, nodes], control.v_anim[:, nodes])

    def goal_pass(self, x: np.ndarray, v: np.ndarray, control: Control, dt: float) -> np.ndarray:
        """Implicit per-node goal springs toward the animation (only when ``goal_stiffness`` > 0)."""
        k = self.goal_stiffness * self.mass
        if not np.any(k > 0):
            return v
        num = self.mass * v - dt * k * (x - control.x_anim)
        return num / (self.mass + dt * dt * k)

    def ballistic_energy(self, state: State, control: Control) -> float:
        """Kinetic energy of the motion relative to the animation plus elastic energy about the rest, J."""
        rel = state.v - control.v_anim
        return self.kinetic_energy(rel) + self.elastic_energy(state.x, state.rest)

    def measures(self, state: State) -> dict:
        """Stretch and inversion measures of a state, for the run report."""
        self.assembler.set_rest(state.rest)
        F = self.assembler.deformation_gradient(state.x)
        S = np.linalg.svd(np.moveaxis(F, -1, 0), compute_uv=False)
        J = np.linalg.det(np.moveaxis(F, -1, 0))
        self.assembler.set_rest(self.rest0[:, :, self.active])
        F0 = self.assembler.deformation_gradient(state.x)
        S0 = np.linalg.svd(np.moveaxis(F0, -1, 0), compute_uv=False)
        return {
            "max_stretch": float(S.max()), "min_stretch": float(S.min()),
            "max_stretch_from_bind": float(S0.max()),
            "min_J": float(J.min()), "inverted_elements": int((J <= 0).sum()),
            "nan": bool(not np.isfinite(state.x).all() or not np.isfinite(state.v).all()),
        }


def _at_corners(values: np.ndarray, corners: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of a per-vertex field (k, M) at bound points with corner ids (3, n)."""
    out = np.take(values, corners[0], axis=1) * bary[0]
    out += np.take(values, corners[1], axis=1) * bary[1]
    out += np.take(values, corners[2], axis=1) * bary[2]
    return out


@dataclass(eq=False)
class SkinModel(_Layer):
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
        :meth:`elastic_force` (hybrid and explicit) and ``stable_dt`` adds its explicit bound
        ``cfl · 2 / sqrt(λ)`` (``cfl · sqrt(2/27) h² sqrt(ρt / D)`` on an equilateral mesh of height h); the implicit
        integrator adds its energy, gradient and projected Hessian.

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

    def __post_init__(self):
        self.points = np.ascontiguousarray(self.points, dtype=np.float64)
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.intp)
        self.target_triangles = np.ascontiguousarray(self.target_triangles, dtype=np.intp)
        self.target_rest = np.ascontiguousarray(self.target_rest, dtype=np.float64)
        self._validate_meshes()
        N, T = self.points.shape[1], self.triangles.shape[1]
        self.materials, self.element_material = _material_index(
            self.materials, self.element_material, T, 2, "materials")
        self.k_n = _per_item(self.normal_stiffness, N, "normal_stiffness", allow_inf=True)
        self.k_t = _per_item(self.tangential_stiffness, N, "tangential_stiffness")
        self.c_n = _per_item(self.normal_damping, N, "normal_damping")
        self.c_t = _per_item(self.tangential_damping, N, "tangential_damping")
        if not self.tau >= 0:
            raise ModelError(f"tau: must be >= 0 (s), got {self.tau}")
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

        from .mapping import rest_matrices_tri

        self.rest0, _ = rest_matrices_tri(self.points, self.triangles)
        from .mapping import surface_basis

        if self._masked:
            self._tris_active = np.ascontiguousarray(self.triangles[:, self.active])
            self._rest0_active = np.ascontiguousarray(self.rest0[:, :, self.active])
            material_active = self.element_material[self.active]
        else:  # the arrays themselves, so that no mask is bit for bit the model it always was
            self._tris_active, self._rest0_active, material_active = self.triangles, self.rest0, self.element_material
        self.assembler = FusedAssembler(surface_basis(self.points, self._tris_active, self._rest0_active, intorder=1),
                                        self.materials, material_active, Dm=self._rest0_active, backend=self.backend,
                                        warm_start=False)
        areal = np.array([m.areal_density for m in self.materials])[self.element_material]
        self.element_density = areal[self.active] if self._masked else areal
        areas = 0.5 * np.abs(self.rest0[0, 0] * self.rest0[1, 1] - self.rest0[0, 1] * self.rest0[1, 0])
        # The lumped mass of the whole sheet: a free vertex's triangles are all active, so its mass is
        # the active set's; a held vertex's mass only weighs its (prescribed) motion in the reports.
        self.mass = np.bincount(self.triangles.ravel(), weights=np.repeat(
            (areal * areas / 3.0)[None, :], 3, axis=0).ravel(), minlength=N)
        if (self.mass <= 0).any():
            raise ModelError(f"points: vertices {np.flatnonzero(self.mass <= 0)[:10].tolist()} belong to no triangle")
        self.element_size = self.assembler.min_heights()
        self.neighborhoods = k_ring_triangles(self.target_triangles, int(self.rings), self.target_rest.shape[1])
        a, b, c = (self.target_rest[:, self.target_triangles[i]] for i in range(3))
        #: rest size ``sqrt(2 A)`` of each target triangle (M,), m: the scale of the lazy rebinding test
        self.target_size = np.sqrt(np.linalg.norm(np.cross(b - a, c - a, axis=0), axis=0))
        # The home (corresponding) point of each vertex: its binding in the rest pose, fixed for the run.
        self.home = self._bind(self.target_rest, "on the target's rest surface")
        self._home_corners = np.take(self.target_triangles, self.home.triangle, axis=1)
        held = self.held_vertices
        self._held_corners = np.ascontiguousarray(self._home_corners[:, held])
        self._held_bary = np.ascontiguousarray(self.home.bary[:, held])
        self._free_corners = np.ascontiguousarray(self._home_corners[:, self.free_vertices])
        self._free_bary = np.ascontiguousarray(self.home.bary[:, self.free_vertices])
        # retargeting reads the home points of the active triangles' vertices only
        used, local = np.unique(self._tris_active, return_inverse=True)
        self._active_tri_corners = np.ascontiguousarray(self._home_corners[:, used])
        self._active_tri_bary = np.ascontiguousarray(self.home.bary[:, used])
        self._tris_active_local = np.ascontiguousarray(local.reshape(self._tris_active.shape))
        if not (np.isfinite(self.bending_stiffness) and self.bending_stiffness >= 0):
            raise ModelError(f"bending_stiffness: must be finite and >= 0 (N·m), got {self.bending_stiffness}")
        #: the hinge bending energy (:class:`~skinsim.bending.HingeBending`), None when bending_stiffness = 0
        self.bending = None
        if self.bending_stiffness > 0:
            from .bending import HingeBending

            self.bending = HingeBending(self.points, self._tris_active, float(self.bending_stiffness))
        self._bending_cache = None

    # -- bending (only when bending_stiffness > 0) -------------------------------------------------
    def _bending_force_dt(self, x: np.ndarray):
        """The bending force and its explicit bound at x, once per substep (stable_dt, then the step)."""
        cached = self._bending_cache
        if cached is not None and cached[0] is x:
            return cached[1]
        out = self.bending.force_and_dt(x, self.element_density)
        self._bending_cache = (x, out)
        return out

    def elastic_force(self, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Membrane force (and, with ``bending_stiffness`` > 0, the bending force) at x, (3, N) N."""
        f = _Layer.elastic_force(self, x, rest)
        if self.bending is None:
            return f
        return f + self._bending_force_dt(x)[0]

    def elastic_energy(self, x: np.ndarray, rest: np.ndarray) -> float:
        """Membrane energy about ``rest`` (plus the bending energy when on), J."""
        e = _Layer.elastic_energy(self, x, rest)
        if self.bending is None:
            return e
        return e + self.bending.energy(x)

    def stable_dt(self, x: np.ndarray, v: np.ndarray, rest: np.ndarray) -> tuple[float, dict]:
        """The membrane's step (:meth:`_Layer.stable_dt`), and with bending its bound ``cfl · 2/sqrt(λ)``."""
        dt, info = _Layer.stable_dt(self, x, v, rest)
        if self.bending is None:
            return dt, info
        dt_bend = self.cfl * self._bending_force_dt(x)[1]
        info["dt_bending"] = float(dt_bend)
        return float(min(dt, dt_bend)), info

    def _set_active(self, N: int, T: int) -> None:
        """Validate the activity mask; the free and the held vertices (see the class docstring)."""
        if self.active is None:
            active = np.ones(T, bool)
        else:
            active = np.asarray(self.active)
            if active.dtype != bool:
                raise ModelError(f"active: expected a boolean array of shape ({T},) (one value per skin "
                                 f"triangle), got dtype {active.dtype}")
            if active.shape != (T,):
                raise ModelError(f"active: expected a boolean array of shape ({T},) (one value per skin "
                                 f"triangle), got shape {active.shape}")
            if not active.any():
                raise ModelError("active: no skin triangle is active; leave a skin with nothing to simulate "
                                 "out of the scene")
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
                    raise MeshError(f"{error}; they are used by skin triangles [{shown}{more}]",
                                    source="skin", ids=ids) from error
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
            raise ModelError(f"target_triangles: vertex ids out of range [0, {P.shape[1]}) in target "
                             f"triangles {bad[:10].tolist()}")

    def _bind(self, target_points: np.ndarray, where: str) -> Binding:
        """Global binding of the rest skin vertices, every vertex within ``max_binding_distance``."""
        reach = self.max_binding_distance
        try:
            return bind_global(self.points, target_points, self.target_triangles,
                               max_distance=None if np.isinf(reach) else reach)
        except BindingError as error:
            ids = error.vertices
            shown = ", ".join(str(int(i)) for i in ids[:20]) + (" ..." if ids.size > 20 else "")
            raise BindingError(
                f"SkinModel: {ids.size} skin vertices have no target triangle within max_binding_distance = "
                f"{reach:.4g} m {where}: vertex ids [{shown}]; move the skin onto the target or raise "
                "max_binding_distance", ids) from error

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
        return State(t=float(t0), x=x, v=np.zeros_like(self.points), rest=self._rest0_active.copy(),
                     binding=binding)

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
        return _at_corners(target_points, self._home_corners, self.home.bary)

    def tracking_passes(self, x, v, binding: Binding, control: Control, dt: float) -> np.ndarray:
        """The implicit normal pass, then the implicit tangential pass (DESIGN.md 2.5): no linear system.

        With an activity mask only the free vertices are passed (the held ones keep ``v``; the substep's
        end puts them on their home points).
        """
        if self._masked:
            return self._tracking_passes_free(x, v, binding, control, dt)
        p, vp, n, a, va = self.tracking_targets(binding, control)
        m = self.mass
        v = _tracking.normal_pass(x, v, m, p, vp, n, self.k_n * m, self.c_n * m, dt)
        v = _tracking.tangential_pass(x, v, m, a, va, n, self.k_t * m, self.c_t * m, dt)
        return v

    def _tracking_passes_free(self, x, v, binding: Binding, control: Control, dt: float) -> np.ndarray:
        """The two passes on the free vertices only (the same per-vertex arithmetic)."""
        idx = self.free_vertices
        P, V, tris = control.target_points, control.target_velocities, self.target_triangles
        vn = vertex_normals(P, tris)
        sub = Binding(np.take(binding.triangle, idx), np.take(binding.bary, idx, axis=1))
        both = np.concatenate([P, V])
        p, vp = np.split(_at_corners(both, np.take(tris, sub.triangle, axis=1), sub.bary), 2)
        n = phong_normals(P, tris, sub, vertex_normals=vn)
        a, va = np.split(_at_corners(both, self._free_corners, self._free_bary), 2)
        m = self.mass[idx]
        xs, vs = np.take(x, idx, axis=1), np.take(v, idx, axis=1)
        vs = _tracking.normal_pass(xs, vs, m, p, vp, n, self.k_n[idx] * m, self.c_n[idx] * m, dt)
        vs = _tracking.tangential_pass(xs, vs, m, a, va, n, self.k_t[idx] * m, self.c_t[idx] * m, dt)
        out = v.copy()
        out[:, idx] = vs
        return out

    def tracking_forces(self, x, v, binding: Binding, control: Control) -> np.ndarray:
        """The two tracking forces evaluated explicitly (the explicit integrator, for comparison)."""
        p, vp, n, a, va = self.tracking_targets(binding, control)
        m = self.mass
        dn = np.einsum("in,in->n", n, x - p)
        dvn = np.einsum("in,in->n", n, v - vp)
        f = -(self.k_n * m * dn + self.c_n * m * dvn) * n
        da, dva = x - a, v - va
        Ta = da - np.einsum("in,in->n", n, da) * n
        Tva = dva - np.einsum("in,in->n", n, dva) * n
        return f - self.k_t * m * Ta - self.c_t * m * Tva

    def rebind(self, x, binding: Binding, control: Control) -> Binding:
        """Closest point among the triangles within k rings of the current binding (fold-safe).

        Lazy (``rebind_tolerance`` > 0): a vertex whose offset from its bound point, in the plane of the
        bound triangle, is within ``rebind_tolerance · sqrt(2 A_rest)`` of that triangle keeps its
        binding (a material point of the target) unsearched. Returns a new :class:`Binding`.
        """
        keep = self.rebind_tolerance * self.target_size if self.rebind_tolerance > 0 else None
        if not self._masked:
            return rebind_local(x, control.target_points, self.target_triangles, binding, self.neighborhoods,
                                keep_within=keep)
        # Only the free vertices are searched; the held ones sit on their home points, bound there.
        idx = self.free_vertices
        new = self._hold_binding(binding)
        if idx.size:
            sub = rebind_local(np.take(x, idx, axis=1), control.target_points, self.target_triangles,
                               Binding(np.take(binding.triangle, idx), np.take(binding.bary, idx, axis=1)),
                               self.neighborhoods, keep_within=keep)
            new.triangle[idx] = sub.triangle
            new.bary[:, idx] = sub.bary
        return new

    def retarget(self, rest: np.ndarray, control: Control, dt: float) -> np.ndarray:
        """Blend each triangle's rest metric toward the metric of its vertices' home points on the target.

        The home points (each vertex's correspondence on the target) carry the animated pattern; the
        rest is rebuilt from the blended metric by Cholesky, rotation-free (DESIGN.md 2.5).
        """
        alpha = _retarget.alpha_from_tau(dt, self.tau)
        if alpha == 0.0:  # tau = inf: a fixed rest state
            return rest.copy()
        G = _retarget.metric(rest)
        if self._masked:
            a = _at_corners(control.target_points, self._active_tri_corners, self._active_tri_bary)
            G_target = _retarget.target_metric(np.take(a, self._tris_active_local, axis=1))
        else:
            a = self.home_points(control.target_points)
            G_target = _retarget.target_metric(np.take(a, self.triangles, axis=1))
        return _retarget.dm_from_metric(_retarget.retarget_metric(G, G_target, alpha))

    def measures(self, state: State, control: Control | None = None) -> dict:
        """Stretch (vs the current rest and vs the bind pose), tracking errors and inversions, for the report.

        With a ``control``: ``normal_offset_max``/``_rms`` (m, ``|n·(x − p)|``), ``sliding_max`` (m,
        ``|T (x − a)|``), ``inverted_elements`` (skin triangles whose normal points against the target's
        Phong normal at their vertices' bindings) and ``min_J`` (area ratio vs the rest, negative where
        inverted). Stretches and inversions are over the active triangles; the tracking errors over every
        vertex (a held vertex, on its home point, counts 0).
        """
        self.assembler.set_rest(state.rest)
        F = self.assembler.deformation_gradient(state.x)
        S = np.linalg.svd(np.moveaxis(F, -1, 0), compute_uv=False)
        self.assembler.set_rest(self._rest0_active)
        F0 = self.assembler.deformation_gradient(state.x)
        S0 = np.linalg.svd(np.moveaxis(F0, -1, 0), compute_uv=False)
        out = {"max_stretch": float(S.max()), "min_stretch": float(S.min()),
               "max_stretch_from_bind": float(S0.max()), "min_stretch_from_bind": float(S0.min()),
               "nan": bool(not np.isfinite(state.x).all() or not np.isfinite(state.v).all())}
        if control is not None and state.binding is not None:
            p, _, n, a, _ = self.tracking_targets(state.binding, control)
            off = np.einsum("in,in->n", n, state.x - p)
            slide = state.x - a
            slide -= np.einsum("in,in->n", n, slide) * n
            out["normal_offset_max"] = float(np.abs(off).max())
            out["normal_offset_rms"] = float(np.sqrt(np.mean(off ** 2)))
            out["sliding_max"] = float(np.sqrt(np.einsum("in,in->n", slide, slide)).max())
            tris = self._tris_active
            x0, x1, x2 = (state.x[:, tris[i]] for i in range(3))
            skin_normal = np.cross(x1 - x0, x2 - x0, axis=0)
            target_normal = n[:, tris[0]] + n[:, tris[1]] + n[:, tris[2]]
            orientation = np.sign(np.einsum("in,in->n", skin_normal, target_normal))
            out["inverted_elements"] = int((orientation <= 0).sum())
            out["min_J"] = float((S[:, 0] * S[:, 1] * np.where(orientation > 0, 1.0, -1.0)).min())
        return out
