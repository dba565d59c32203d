"""The flesh on quadratic (P2) tets: :class:`FleshP2Model`, a :class:`~skinsim.model.base.Layer` the
integrators and the frame loop run unchanged (docs/theory.md, "Quadratic flesh").

The mesh is given as for :class:`~skinsim.model.FleshModel` (its vertices, P1 tets, an animation of
the vertices, kinematic vertices); the model's nodes are the vertices then the edge midpoints
(:func:`skinsim.mapping.p2_nodes`). Its pieces:

- elastic forces and tangent: :class:`~skinsim.assembly.SkfemAssembler` on a P2 basis with the rest
  mapping (any material), mass: the HRZ lumped mass (positive; ``forms.hrz_lumped_mass``), the CFL
  from the P2 element size (the assembler's ``min_heights``, halved);
- the animation of the edge nodes: the midpoint of their vertices' targets (:class:`MidpointAnimation`),
  so the animated shape is affine per element and an edge node is kinematic when both its vertices are;
- retargeting: per element on its P1 vertices' rest shape (``retarget.retarget_tets_from_positions``),
  which makes that animated shape exactly stress free (the rest mapping stays affine per element);
- output on the P1 sub-mesh: ``points`` are the P2 nodes and ``tets`` each P2 tet split in eight
  (:func:`skinsim.mapping.p1_submesh`), with ``active``, ``element_material`` and :meth:`output_rest`
  per sub-tet, so the writers, the fields, the pictures and the report read it as a P1 flesh.

The goal springs, attachments, damping and the constraint pieces are :class:`FleshModel`'s. Not
supported here: activity masks (``active``). Touches only what it is given: no per-run state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from skfem import MeshTet1

from .. import retarget as _retarget
from ..animation import Animation
from ..assembly import SkfemAssembler
from ..forms import hrz_lumped_mass
from ..mapping import p1_submesh, p2_nodes, rest_matrices_tet, tet_basis
from ..state import Control, State
from .base import ModelError, material_index
from .flesh import FleshModel

__all__ = ["FleshP2Model", "MidpointAnimation"]


class MidpointAnimation(Animation):
    """The animation of a P2 mesh's nodes from an animation of its vertices: the vertices' own, each
    edge node at the midpoint of its edge's two vertices (``edges`` (2, ne), the order of
    :func:`skinsim.mapping.p2_nodes`). Affine per element, like the P1 interpolant of the vertices."""

    def __init__(self, vertices: Animation, edges: np.ndarray):
        self.vertices = vertices
        self.edges = np.asarray(edges, dtype=np.intp)

    def _nodes(self, p: np.ndarray) -> np.ndarray:
        return np.hstack([p, 0.5 * (p[:, self.edges[0]] + p[:, self.edges[1]])])

    def positions(self, t: float) -> np.ndarray:
        return self._nodes(self.vertices.positions(t))

    def velocities(self, t: float) -> np.ndarray:
        return self._nodes(self.vertices.velocities(t))

    @property
    def rest_positions(self) -> np.ndarray:
        out = self._nodes(self.vertices.rest_positions)
        out.flags.writeable = False
        return out

    @property
    def duration(self) -> float:
        return self.vertices.duration


@dataclass(eq=False)
class FleshP2Model(FleshModel):
    """The flesh on P2 tets; the parameters are :class:`~skinsim.model.FleshModel`'s, on its vertices.

    ``points`` (3, nv) and ``tets`` (4, E) are the P1 mesh given; after construction ``points`` is
    (3, nv + ne), the P2 nodes, ``tets`` (4, 8E) the P1 sub-mesh, ``animation`` the nodes'
    (:class:`MidpointAnimation`). ``kinematic`` may be given per vertex (nv,) or per node; an edge node
    of two kinematic vertices is kinematic. ``goal_stiffness`` is per node (or a scalar), ``tau`` per
    P2 element. ``intorder``: the quadrature of force and tangent (2: four points, exact for linear
    elasticity on P2). ``assembly`` must be ``'skfem'`` and ``active`` None.

    Attributes beyond :class:`FleshModel`'s: ``vertices`` (3, nv) m, ``p2_tets`` (4, E) vertex
    connectivity, ``edges`` (2, ne), ``parent`` (8E,) the P2 element of each sub-tet.
    """

    intorder: int = 2
    assembly: str = "skfem"

    def __post_init__(self):
        if self.assembly != "skfem":
            raise ModelError(f"assembly: the P2 flesh runs on the skfem assembler only, got {self.assembly!r}")
        if self.active is not None:
            raise ModelError("active: a P2 flesh simulates every element (activity masks are P1 only)")
        vertices = np.ascontiguousarray(self.points, dtype=np.float64)
        p2_tets = np.ascontiguousarray(self.tets, dtype=np.intp)
        nv, E = vertices.shape[1], p2_tets.shape[1]
        if self.animation.n_points != nv:
            raise ModelError(f"animation: animates {self.animation.n_points} nodes, the flesh mesh has {nv} vertices")
        mesh = MeshTet1(vertices, p2_tets, sort_t=False, validate=False)  # rest matrices follow the node order
        self.vertices, self.p2_tets, self.edges = vertices, p2_tets, np.asarray(mesh.edges, dtype=np.intp)
        nodes = p2_nodes(mesh)
        N = nodes.shape[1]
        self.materials, p2_material = material_index(self.materials, self.element_material, E, 3, "materials")
        kin = np.zeros(nv, bool) if self.kinematic is None else np.asarray(self.kinematic, bool)
        if kin.shape == (nv,):
            kin = np.concatenate([kin, kin[self.edges[0]] & kin[self.edges[1]]])
        if kin.shape != (N,):
            raise ModelError(f"kinematic: expected a boolean array of shape ({nv},) or ({N},), got {kin.shape}")
        self._check_settings(N, E)
        if self.intorder < 2:
            raise ModelError(f"intorder: P2 needs a quadrature of order >= 2, got {self.intorder}")

        self.kinematic = kin
        self.free = ~kin
        self.kinematic_nodes = np.flatnonzero(kin)
        self.n_active_elements = E
        self.rest0 = rest_matrices_tet(vertices, p2_tets)
        self._rest0_inv = np.ascontiguousarray(np.moveaxis(np.linalg.inv(np.moveaxis(self.rest0, -1, 0)), 0, -1))
        self.assembler = SkfemAssembler(
            tet_basis(mesh, self.rest0, intorder=self.intorder, order=2), self.materials, p2_material, Dm=self.rest0
        )
        density = np.array([m.density for m in self.materials])[p2_material]
        self.element_density = density
        self.mass = hrz_lumped_mass(tet_basis(mesh, self.rest0, intorder=4, order=2), density)
        self.element_size = self.assembler.min_heights()
        self.p2_element_material = p2_material

        # the P1 sub-mesh the writers and fields read, and the element each sub-tet lies in (all 4 of its
        # nodes among the element's 10)
        sub = p1_submesh(mesh)
        element_nodes = np.vstack([p2_tets, nv + np.asarray(mesh.t2e)])
        A = sp.csr_matrix((np.ones(element_nodes.size), (element_nodes.ravel(), np.tile(np.arange(E), 10))), (N, E))
        S = sp.csr_matrix((np.ones(sub.size), (np.tile(np.arange(sub.shape[1]), 4), sub.ravel())), (sub.shape[1], N))
        shared = (S @ A).tocsr()
        self.parent = np.asarray(shared.argmax(axis=1)).ravel()
        if not np.all(shared.max(axis=1).toarray().ravel() == 4):
            raise ModelError("tets: the P1 sub-mesh does not refine the P2 elements (a degenerate mesh)")
        # a sub-tet's rest is its element's rest mapping applied to its reference shape: Dm_e Dm0_e⁻¹ Dm0_s
        self._sub_shape = np.einsum("ijs,jks->iks", self._rest0_inv[:, :, self.parent], rest_matrices_tet(nodes, sub))
        self.points, self.tets = nodes, np.ascontiguousarray(sub)
        self.animation = MidpointAnimation(self.animation, self.edges)
        self.element_material = p2_material[self.parent]
        self.active = np.ones(sub.shape[1], bool)
        self._partial_blend = (self.tau > 0) & np.isfinite(self.tau)

    # -- the rest state ----------------------------------------------------------------------------
    def initial_state(self, t0: float = 0.0) -> State:
        """The sim starts on the animation, at rest relative to it, with its rest retargeted at once."""
        c = self.control(t0)
        return State(t=float(t0), x=c.x_anim.copy(), v=c.v_anim.copy(), rest=self.retarget(self.rest0.copy(), c, None))

    def retarget(self, rest: np.ndarray, control: Control, dt: float | None, x: np.ndarray | None = None) -> np.ndarray:
        """Blend each element's rest (3, 3, E) toward the rotation-free shape of its animated vertices.

        ``Dm ← Dm + α (S_a Dm0 − Dm)`` with ``F_a = Ds(x_anim) Dm0⁻¹ = R_a S_a`` on the element's
        vertices (docs/design.md 2.4; docs/theory.md, "Quadratic flesh"). With ``x`` (the positions the
        new rest acts on) a partial blend (0 < τ < ∞) is energy-guarded as :class:`FleshModel`'s: an
        element's energy after the step may not exceed the larger of its energy before and its energy
        about the full target, scaled back by bisection (``retarget.limit_retarget_energy``), with the
        element energies summed over the quadrature points (``SkfemAssembler.element_energies_at``).
        """
        if dt is not None and self._never_retarget:
            return rest
        alpha = 1.0 if dt is None else _retarget.alpha_from_tau(dt, self.tau)
        guarded = x is not None and dt is not None and bool(self._partial_blend.any())
        new = _retarget.retarget_tets_from_positions(
            rest, self.rest0, self._rest0_inv, control.x_anim, self.p2_tets, alpha, return_target=guarded
        )
        if not guarded:
            return new
        new, target = new
        idx = np.flatnonzero(self._partial_blend)

        def energy(Dm, elements):
            return self.assembler.element_energies_at(x, Dm, idx[elements])

        every = np.arange(idx.size)
        e_old = energy(rest[:, :, idx], every)
        slack = 1e-12 * max(float(np.abs(e_old).max()), 1e-300)
        budget = np.maximum(energy(target[:, :, idx], every) - e_old, 0.0) + slack
        limited, _ = _retarget.limit_retarget_energy(energy, rest[:, :, idx], new[:, :, idx], budget, energy_old=e_old)
        new[:, :, idx] = limited
        return new

    def output_rest(self, rest: np.ndarray) -> np.ndarray:
        """The rest matrices (3, 3, 8E) of the P1 sub-mesh's tets under the elements' rest ``rest`` (3, 3, E)."""
        return np.einsum("ijs,jks->iks", rest[:, :, self.parent], self._sub_shape)

    # -- kinematics at the quadrature points -------------------------------------------------------
    def deformation_gradient(self, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """``F`` (3, 3, E·nqp) at every quadrature point of every element (element-major)."""
        F = self.assembler.deformation_gradient(x, rest)
        return F.reshape(3, 3, -1)

    def stretches(self, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Principal stretches at every quadrature point, (E·nqp, 3), sorted descending."""
        F = self.deformation_gradient(x, rest)
        return np.linalg.svd(np.moveaxis(F, -1, 0), compute_uv=False)

    def measures(self, state: State) -> dict:
        """Stretch and inversion measures of a state at the quadrature points, for the run report."""
        F = np.moveaxis(self.deformation_gradient(state.x, state.rest), -1, 0)
        S = np.linalg.svd(F, compute_uv=False)
        J = np.linalg.det(F)
        S0 = self.stretches(state.x, self.rest0)
        return {
            "max_stretch": float(S.max()),
            "min_stretch": float(S.min()),
            "max_stretch_from_bind": float(S0.max()),
            "min_J": float(J.min()),
            "inverted_elements": int((J.reshape(self.n_active_elements, -1) <= 0).any(axis=1).sum()),
            "nan": bool(not np.isfinite(state.x).all() or not np.isfinite(state.v).all()),
        }
