"""The layer contract (:class:`Layer`) and what flesh and skin share: elastic forces, damping, the step size.

The integrators and the frame loop (``skinsim.integrators``, ``skinsim.simulate``) hold a model only
through :class:`Layer`: they never ask which kind of layer it is. A model is fixed for a run and keeps
no per-run state: every method that uses the assembler passes it the rest matrices it means in the same
call, so no result depends on what an earlier call did; what a substep reuses (the elastic force
:meth:`LayerBase.stable_dt` computed) travels in the frame loop's workspace, not in the model.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp

from ..assembly import Assembler, numpy_backend
from ..binding import Binding
from ..diagonalize import principal_stretches
from ..materials import Material
from ..state import Control, State

#: ``y ↦ (value J, gradient (3, N) N, per-node Hessian blocks (3, 3, N) N/m)`` of a step's constraint potential
Potential = Callable[[np.ndarray], tuple[float, np.ndarray, np.ndarray]]


class ModelError(ValueError):
    """A model was given inconsistent input; the message names the parameter."""


@runtime_checkable
class Layer(Protocol):
    """What an integrator may ask of a layer (flesh or skin). Arrays are (3, N) unless noted; SI units.

    ``assembler``, ``mass`` (N,) kg, ``free``/``fixed`` (N,) bool (the simulated nodes and the
    prescribed ones), ``damping_alpha`` 1/s, ``damping_beta`` s, ``points`` (3, N) m.
    """

    assembler: Assembler
    mass: np.ndarray
    free: np.ndarray
    damping_alpha: float
    damping_beta: float
    points: np.ndarray

    @property
    def fixed(self) -> np.ndarray: ...

    def elastic_force(self, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """−∂E/∂x of the layer's whole elastic energy (skin: membrane and hinge bending), N."""

    def elastic_energy(self, x: np.ndarray, rest: np.ndarray) -> float:
        """The layer's whole elastic energy about ``rest``, J."""

    def tangent(self, x: np.ndarray, rest: np.ndarray, project: bool = True) -> sp.csr_matrix:
        """∂²E/∂x² of the whole elastic energy (projected PSD by default), assembler dof order, N/m."""

    def stretches(self, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Principal stretches of every active element about ``rest``, (E, dim)."""

    def stable_dt(self, x: np.ndarray, v: np.ndarray, rest: np.ndarray) -> tuple[float, dict]:
        """``(dt, info)``: the largest stable substep; ``info['elastic_force']`` is the force at x."""

    def material_step(self, x: np.ndarray, v: np.ndarray, rest: np.ndarray, f: np.ndarray, dt: float) -> np.ndarray:
        """The hybrid's elastic velocity update by the force ``f`` at x (explicit: ``v + dt M⁻¹ f``), m/s."""

    def damping_matrix(self, x: np.ndarray, rest: np.ndarray) -> sp.csr_matrix | None:
        """β K of the Rayleigh damping (None when β = 0)."""

    def implicit_damping(
        self, v_star: np.ndarray, v_ref: np.ndarray, dt: float, D_beta=None, warm: np.ndarray | None = None
    ) -> np.ndarray:
        """The velocity after the implicit Rayleigh damping relative to ``v_ref``, m/s."""

    def reference_velocity(self, state: State, control: Control) -> np.ndarray:
        """The velocity damping is measured against (flesh: the animation's; skin: the binding point's)."""

    def constraint_pass(self, x: np.ndarray, v: np.ndarray, state: State, control: Control, dt: float) -> np.ndarray:
        """The per-node implicit constraint update of the velocity (flesh: goal springs; skin: tracking)."""

    def constraint_force(self, x: np.ndarray, v: np.ndarray, state: State, control: Control) -> np.ndarray:
        """The same constraint forces evaluated explicitly at (x, v), N."""

    def constraint_potential(self, state: State, control: Control, dt: float) -> Potential:
        """The backward-Euler potential of the constraint forces over a step of ``dt`` from ``state``."""

    def fixed_positions(self, control: Control) -> np.ndarray:
        """Where the fixed nodes are at the control's time (only the ``fixed`` columns are meaningful), m."""

    def apply_attachments(self, x: np.ndarray, v: np.ndarray, control: Control) -> None:
        """Fixed nodes take their prescribed position and velocity (in place)."""

    def retarget(self, rest: np.ndarray, control: Control, dt: float | None, x: np.ndarray | None = None) -> np.ndarray:
        """The rest matrices after a substep of ``dt`` (``x``: the positions the new rest acts on)."""

    def rebind(self, x: np.ndarray, binding: Binding | None, control: Control) -> Binding | None:
        """The binding after a substep (flesh: None, it has none)."""

    def body_force(self, gravity: np.ndarray) -> np.ndarray:
        """The weight ``m g`` of every node under the acceleration ``gravity`` (3,) m/s², (3, N) N."""


def per_item(value, n: int, name: str, positive: bool = False, allow_inf: bool = False) -> np.ndarray:
    """A scalar or an (n,) array → an (n,) float array, validated.

    A bad value is named with the parameter: a scalar by its value, an array by a few of its bad
    items (ids and values) and their count.
    """
    arr = np.asarray(value, dtype=np.float64)
    scalar = arr.ndim == 0
    if scalar:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ModelError(f"{name}: expected a scalar or an array of shape ({n},), got shape {arr.shape}")
    bad = np.isnan(arr) | (arr < 0) | (~np.isfinite(arr) if not allow_inf else np.zeros(n, bool))
    if positive:
        bad |= arr == 0
    if bad.any():
        rule = ("finite and " if not allow_inf else "") + ("> 0" if positive else ">= 0")
        if scalar:
            raise ModelError(f"{name}: must be {rule}, got {float(arr[0]):g}")
        ids = np.flatnonzero(bad)
        values = np.unique(arr[ids])
        if values.size == 1:  # one bad value (a scalar spread over a region, say)
            raise ModelError(f"{name}: must be {rule}, got {values[0]:g} at {ids.size} of {n} items")
        shown = ", ".join(f"[{i}] = {arr[i]:g}" for i in ids[:3])
        more = ", ..." if ids.size > 3 else ""
        raise ModelError(f"{name}: must be {rule}; {ids.size} of {n} items are not ({shown}{more})")
    return arr


def material_index(materials, element_material, n_elements: int, dim: int, name: str):
    """The materials as a tuple and the (E,) material index of every element, validated."""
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


class LayerBase:
    """The shared part of :class:`Layer`: elastic forces, damping and the adaptive step.

    Subclasses set ``assembler``, ``mass``, ``free``, ``element_density``, ``element_size`` and the
    damping, CFL and strain-step parameters in their constructor.
    """

    assembler: Assembler
    mass: np.ndarray
    free: np.ndarray
    element_density: np.ndarray
    element_size: np.ndarray
    damping_alpha: float
    damping_beta: float
    cfl: float
    max_strain_step: float

    def _check_step_settings(self) -> None:
        """The damping, Courant number and strain cap every layer takes, checked (one clear line naming
        the setting, before the first step instead of a failed one)."""
        for name in ("damping_alpha", "damping_beta"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ModelError(f"{name}: must be finite and >= 0, got {getattr(self, name)}")
        if not 0 < self.cfl <= 1:
            raise ModelError(f"cfl: must be in (0, 1], got {self.cfl}")
        if not self.max_strain_step > 0:
            raise ModelError(f"max_strain_step: must be > 0, got {self.max_strain_step}")

    @property
    def fixed(self) -> np.ndarray:
        """(N,) bool: the prescribed nodes (``~free``); the implicit integrator fixes their dofs."""
        return ~self.free

    # -- elastic part (subclasses add to it: the skin's bending) ------------------------------------
    def elastic_force(self, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Elastic force −∂E/∂x at positions x (3, N) with rest matrices ``rest``: (3, N), N."""
        return self.assembler.force(x, rest)[0]

    def elastic_energy(self, x: np.ndarray, rest: np.ndarray) -> float:
        """Elastic energy about the given rest state, J."""
        return float(self.assembler.energy(x, rest))

    def tangent(self, x: np.ndarray, rest: np.ndarray, project: bool = True) -> sp.csr_matrix:
        """Stiffness ∂²E/∂x² (projected PSD by default), in the assembler's dof order."""
        return self.assembler.tangent(x, rest, project=project)

    def deformation_gradient(self, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """``F`` of every active element about ``rest``, (3, dim, E)."""
        return self.assembler.deformation_gradient(x, rest)

    def stable_dt(self, x: np.ndarray, v: np.ndarray, rest: np.ndarray) -> tuple[float, dict]:
        """The largest stable material substep from the CURRENT stiffness (docs/design.md 2.6).

        ``dt = min(cfl · h_e / c_e, ε_max / |ε̇_e|)`` over elements, with ``c_e = sqrt(M_e / ρ_e)`` the
        tangent P-wave speed of the element's current phase (so an element in its stiff phase drives the
        step down) and ``ε̇`` the Green-strain rate (zero for rigid motion). Returns ``(dt, info)``;
        the same pass gives the elastic force at x (``info['elastic_force']``, (3, N) N, exactly
        :meth:`elastic_force`), which the frame loop hands to the substep that follows.
        """
        args = (self.element_density, self.element_size, self.cfl, self.max_strain_step)
        one_pass = getattr(self.assembler, "force_and_step_bounds", None)
        if one_pass is not None:  # the fused assembler: one element pass, the minima only
            f, bounds = one_pass(x, v, rest, *args)
        else:  # any other assembler: its force pass, then F and Ḟ
            f, bounds = numpy_backend.force_and_step_bounds(self.assembler, x, v, rest, *args)
        dt = float(min(bounds.dt_cfl, bounds.dt_strain_rate))
        info = {
            "dt_cfl": bounds.dt_cfl,
            "dt_strain_rate": bounds.dt_strain_rate,
            "limiting_element": bounds.limiting_element,
            "max_wave_speed": bounds.max_wave_speed,
            "elastic_force": f,
        }
        return dt, info

    def material_step(self, x: np.ndarray, v: np.ndarray, rest: np.ndarray, f: np.ndarray, dt: float) -> np.ndarray:
        """The explicit elastic step ``v + dt M⁻¹ f`` (``f`` the force at x, gravity included), m/s."""
        return v + (dt / self.mass) * f

    def damping_matrix(self, x: np.ndarray, rest: np.ndarray) -> sp.csr_matrix | None:
        """The stiffness-proportional part β K of the Rayleigh damping (None when β = 0).

        ``K`` is the assembled material stiffness (for the skin: the membrane's, not the bending's).
        """
        if self.damping_beta == 0:
            return None
        return self.damping_beta * self.assembler.tangent(x, rest, project=True)

    def implicit_damping(
        self, v_star: np.ndarray, v_ref: np.ndarray, dt: float, D_beta=None, warm: np.ndarray | None = None
    ) -> np.ndarray:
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

    def body_force(self, gravity: np.ndarray) -> np.ndarray:
        """The weight ``m g`` of every node under the acceleration ``gravity`` (3,) m/s², (3, N) N.

        The lumped mass times a uniform acceleration: with per-region densities (one material per
        region) it is the consistent load ``∫ ρ g φ_a dX`` of P1 elements exactly. Its potential is
        ``−Σ (m g)·x``.
        """
        g = np.asarray(gravity, dtype=np.float64)
        if g.shape != (3,):
            raise ModelError(f"gravity: expected a vector of shape (3,), m/s², got shape {g.shape}")
        return g[:, None] * self.mass[None, :]

    def kinetic_energy(self, v: np.ndarray) -> float:
        """½ Σ m |v|², J."""
        return 0.5 * float(np.sum(self.mass * np.einsum("in,in->n", v, v)))

    def stretches(self, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Principal stretches of every active element about ``rest``, (E, dim), sorted descending."""
        return np.abs(principal_stretches(self.assembler.deformation_gradient(x, rest))).T
