"""The flesh: a tetrahedral mesh that tracks an animation by rest-state retargeting (docs/design.md 2.4).

A :class:`~skinsim.model.base.Layer`: elastic forces through the fused assembler, optional implicit
goal springs toward the animation (its constraint), the kinematic nodes (its attachments), the guarded
retargeting of its rest state. It builds its initial ``State`` and the ``Control`` the animation
prescribes at any time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from skfem import MeshTet1

from .. import retarget as _retarget
from .. import tracking as _tracking
from ..animation import Animation
from ..assembly import ASSEMBLERS, make_assembler
from ..binding import Binding
from ..diagonalize import principal_stretches
from ..mapping import rest_matrices_tet, tet_basis
from ..materials import Material
from ..state import Control, State
from .base import LayerBase, ModelError, Potential, material_index, per_item


@dataclass(eq=False)
class FleshModel(LayerBase):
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
    backend : 'auto' | 'numba' | 'numpy'
        The fused assembler's backend.
    assembly : 'fused' | 'skfem'
        The assembler (``skinsim.assembly.make_assembler``): the fused one (compiled kernels), or
        scikit-fem's assembly of the forms (any material; the same numbers, slower).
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
    assembly: str = "fused"

    def __post_init__(self):
        self.points = np.ascontiguousarray(self.points, dtype=np.float64)
        self.tets = np.ascontiguousarray(self.tets, dtype=np.intp)
        N, E = self.points.shape[1], self.tets.shape[1]
        if self.animation.n_points != N:
            raise ModelError(f"animation: animates {self.animation.n_points} nodes, the flesh mesh has {N}")
        self.materials, self.element_material = material_index(self.materials, self.element_material, E, 3, "materials")
        kin = np.zeros(N, bool) if self.kinematic is None else np.asarray(self.kinematic, bool)
        if kin.shape != (N,):
            raise ModelError(f"kinematic: expected a boolean array of shape ({N},), got {kin.shape}")
        self._check_settings(N, E)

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
        # τ = 0 tets take the animated shape itself as their rest (retarget_tets_from_positions' direct)
        at_once = tau_active == 0
        self._direct = bool(at_once[0]) if np.all(at_once == at_once[0]) else at_once
        # retarget's blend factor: one number when every active tet has the same τ (no per-tet pass)
        self._tau_active = tau_active[0] if np.all(tau_active == tau_active[0]) else tau_active

        self.rest0 = rest_matrices_tet(self.points, self.tets)
        self._tets_active = np.ascontiguousarray(self.tets[:, active])
        self._rest0_active = np.ascontiguousarray(self.rest0[:, :, active])
        self._rest0_active_inv = np.ascontiguousarray(
            np.moveaxis(np.linalg.inv(np.moveaxis(self._rest0_active, -1, 0)), 0, -1)
        )
        # what the all-direct retarget tests first (two numbers per tet instead of Dm0⁻¹'s nine)
        self._direct_bound = _retarget.direct_bounds(self._rest0_active) if self._direct is True else None
        # sort_t=False: the rest matrices refer to the given node order of every tet.
        mesh = MeshTet1(
            np.ascontiguousarray(self.points), np.ascontiguousarray(self.tets[:, active]), sort_t=False, validate=False
        )
        if self.assembly not in ASSEMBLERS:
            raise ModelError(f"assembly: expected one of {ASSEMBLERS}, got {self.assembly!r}")
        self.assembler = make_assembler(
            self.assembly,
            tet_basis(mesh, self.rest0[:, :, active], intorder=1),
            self.materials,
            self.element_material[active],
            Dm=self.rest0[:, :, active],
            backend=self.backend,
        )
        # warm_start=False (make_assembler): a warm-started SVD carries state outside the State (its last
        # V), which would make a resumed run differ from an uninterrupted one at round-off; it gained only 3–8%.
        self.element_density = np.array([m.density for m in self.materials])[self.element_material[active]]
        volumes = np.abs(np.linalg.det(np.moveaxis(self.rest0[:, :, active], -1, 0))) / 6.0
        self.mass = np.bincount(
            self.tets[:, active].ravel(),
            weights=np.repeat((self.element_density * volumes / 4.0)[None, :], 4, axis=0).ravel(),
            minlength=N,
        )
        self.mass = np.where(self.mass > 0, self.mass, 1.0)  # inactive nodes: kinematic, mass unused
        self.element_size = self.assembler.min_heights()

    # -- sizes -----------------------------------------------------------------------------------
    def _check_settings(self, N: int, E: int) -> None:
        """The per-element τ, per-node goal stiffness, damping and step settings of N nodes and E elements,
        checked and broadcast (the P2 flesh checks its own nodes and elements the same way)."""
        self.tau = per_item(self.tau, E, "tau", allow_inf=True)
        self._never_retarget = bool(np.isinf(self.tau).all())
        self.goal_stiffness = per_item(self.goal_stiffness, N, "goal_stiffness")
        self._check_step_settings()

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
    def retarget(self, rest: np.ndarray, control: Control, dt: float | None, x: np.ndarray | None = None) -> np.ndarray:
        """Blend each active tet's rest toward the rotation-free animated shape (docs/design.md 2.4).

        With ``x`` (the positions the new rest will act on) the step is energy-guarded where it is a
        partial blend (0 < τ < ∞): a tet's elastic energy after the step may not exceed the larger of its
        energy before the step and its energy about the fully retargeted rest ``Dm*`` (what the animation
        itself asks for). A step that would overshoot both, which happens where the energy is not convex
        along the blend (near inversion, across the stiff-phase knee), is scaled back per tet by
        bisection (``retarget.limit_retarget_energy``), so retargeting never adds energy by itself. τ = 0
        replaces the rest by ``Dm*`` and needs no guard; it is taken as the animated shape itself,
        ``Ds_anim = R_a Dm*``, which gives the same forces for these isotropic materials without the
        eigen-solve (``retarget.retarget_tets_from_positions``, ``direct``). The energies are the assembler's compiled
        element energies (numpy materials with ``backend='numpy'``); a tet whose blend leaves its rest
        unchanged bit for bit is only evaluated once (for the tolerance's scale): its step adds nothing.
        """
        if dt is not None and self._never_retarget:
            return rest
        # every tet at once (τ = 0, the default): α = 1 whatever dt, without an exp per tet
        alpha = 1.0 if dt is None or self._direct is True else _retarget.alpha_from_tau(dt, self._tau_active)
        guarded = x is not None and dt is not None and bool(self._partial_blend.any())
        # The guard needs the fully retargeted rest Dm* too: the same pass computes it.
        new = _retarget.retarget_tets_from_positions(
            rest,
            self._rest0_active,
            self._rest0_active_inv,
            control.x_anim,
            self._tets_active,
            alpha,
            return_target=guarded,
            direct=self._direct,
            direct_bound=self._direct_bound,
        )
        if not guarded:
            return new
        assert x is not None  # guarded needs it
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

            def sub(a):
                return np.take(a, moving, axis=-1)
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
        limited, _ = _retarget.limit_retarget_energy(energy, sub(rest_idx), sub(pick(new)), budget, energy_old=e_old_m)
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
        _tracking.follow(x, v, self.kinematic_nodes, control.x_anim, control.v_anim)

    def fixed_positions(self, control: Control) -> np.ndarray:
        """The kinematic nodes' positions: the animation's, (3, N) m."""
        return control.x_anim

    def rebind(self, x: np.ndarray, binding: Binding | None, control: Control) -> None:
        """The flesh has no binding: None."""
        return None

    def reference_velocity(self, state: State, control: Control) -> np.ndarray:
        """Damping acts on the velocity relative to the animation's, (3, N) m/s."""
        return control.v_anim

    # -- the goal springs: the flesh's constraint ----------------------------------------------------
    # Potential ½ Σ k_a |x_a − x_anim,a|² with k = goal_stiffness · m (N/m), toward the animation at the
    # end of the substep; zero (and every method below the identity or zero) when goal_stiffness = 0.
    def goal_pass(self, x: np.ndarray, v: np.ndarray, control: Control, dt: float) -> np.ndarray:
        """Implicit per-node goal springs toward the animation (only when ``goal_stiffness`` > 0).

        Backward Euler of the goal force alone, closed form per node:
        ``v⁺ = (m v − dt k (x − x_anim)) / (m + dt² k)`` (the minimizer of :meth:`constraint_potential`
        plus the inertia).
        """
        k = self.goal_stiffness * self.mass
        if not np.any(k > 0):
            return v
        num = self.mass * v - dt * k * (x - control.x_anim)
        return num / (self.mass + dt * dt * k)

    def constraint_pass(self, x: np.ndarray, v: np.ndarray, state: State, control: Control, dt: float) -> np.ndarray:
        """The hybrid's implicit constraint update: :meth:`goal_pass`."""
        return self.goal_pass(x, v, control, dt)

    def constraint_force(self, x: np.ndarray, v: np.ndarray, state: State, control: Control) -> np.ndarray:
        """The goal force ``−k (x − x_anim)`` at x, (3, N) N."""
        return -(self.goal_stiffness * self.mass) * (x - control.x_anim)

    def constraint_potential(self, state: State, control: Control, dt: float) -> Potential:
        """``y ↦ (½ Σ k |y − x_anim|², k (y − x_anim), k I blocks)``: the goal springs in the implicit step."""
        k = self.goal_stiffness * self.mass
        target = control.x_anim
        blocks = k[None, None, :] * np.eye(3)[:, :, None]

        def potential(y: np.ndarray):
            e = y - target
            grad = k * e
            return 0.5 * float(np.sum(e * grad)), grad, blocks

        return potential

    def ballistic_energy(self, state: State, control: Control) -> float:
        """Kinetic energy of the motion relative to the animation plus elastic energy about the rest, J."""
        rel = state.v - control.v_anim
        return self.kinetic_energy(rel) + self.elastic_energy(state.x, state.rest)

    def measures(self, state: State) -> dict:
        """Stretch and inversion measures of a state, for the run report."""
        signed = principal_stretches(self.deformation_gradient(state.x, state.rest))  # the last < 0 inverted
        S, J = np.abs(signed), np.prod(signed, axis=0)
        S0 = self.stretches(state.x, self._rest0_active)
        return {
            "max_stretch": float(S.max()),
            "min_stretch": float(S.min()),
            "max_stretch_from_bind": float(S0.max()),
            "min_J": float(J.min()),
            "inverted_elements": int((J <= 0).sum()),
            "nan": bool(not np.isfinite(state.x).all() or not np.isfinite(state.v).all()),
        }
