"""Shared pieces of the analytic validation cases: specimens, closed forms, the static solve.

The cases (:mod:`.stretch`, :mod:`.confined`, :mod:`.shear`, :mod:`.membrane`) all do the same
thing: put a small P1 specimen (a block of tets or a strip of triangles, nodes jittered so that the
mesh is irregular) under boundary conditions whose exact solution is a homogeneous deformation,
solve the boundary-value problem with Newton through the real forms
(``skinsim.forms.assemble_force`` and ``assemble_tangent`` on the rest-mapped basis of
:mod:`skinsim.mapping`), and read the stress back from the solution: resultant reaction forces on
the loaded faces divided by the rest area, and the first Piola–Kirchhoff stress at every quadrature
point. A P1 mesh reproduces a homogeneous deformation
exactly, so the read-back must agree with the closed form to round-off (docs/design.md 2.7).

This module holds the specimens, and every shared name is importable from it:

- here: :class:`Specimen`, :func:`block`, :func:`strip`: the jittered specimens and their faces;
  :class:`StretchBlockParams` (the block under an imposed stretch) and :func:`block_of` (a case's
  block specimen);
- :mod:`.material`: :class:`MaterialParams`, the material part of every case's ``Params`` and the
  model it builds;
- :mod:`.closed_form`: :func:`principal_stresses`, the closed-form principal stresses
  ``ψi = ∂Ψ/∂σi``, written out again from the energies of docs/design.md 2.2 (deliberately **not**
  calling :mod:`skinsim.materials`, whose code is what is being checked); :func:`lateral_stretch`:
  the root of ``∂Ψ/∂σ2 = 0`` that uniaxial stress needs (bisection, to round-off);
  :func:`threshold_markers`: where the loading crosses ``εc``, ``εc + w``, ``jc``, ``jc + w``;
  :func:`sampled_markers`: the same on a dense sampling of a case's closed form;
- :mod:`.solve`: :func:`solve_equilibrium`: Newton on the free dofs; :func:`sweep`: load stepping
  out from the rest state, in stretch and in compression; :func:`stretched_along_e1` (the load
  predictor of the rollers on ``X1 = 0, Lx``), :func:`point_fields` (the quadrature-point readouts)
  and :func:`run_sweep` (solve, read back and check a sweep).

The symbols are those of :mod:`.closed_form`. Importing this module runs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from skfem import MeshTet1

from skinsim.mapping import rest_matrices_tri, surface_basis, tet_basis
from skinsim.mesh import box_tets, triangle_strip

from .closed_form import (
    hinge_slope,
    lateral_stretch,
    principal_stresses,
    sampled_markers,
    stretch_slope,
    threshold_markers,
    volume_slope,
)
from .material import BIPHASIC, MEMBRANES, STABLE_NEO_HOOKEAN, MaterialParams
from .solve import (
    Solution,
    per_point,
    perturb,
    point_fields,
    run_sweep,
    solve_equilibrium,
    stretched_along_e1,
    sweep,
)

__all__ = [
    "MaterialParams",
    "Specimen",
    "principal_stresses",
    "hinge_slope",
    "stretch_slope",
    "volume_slope",
    "lateral_stretch",
    "jittered_box",
    "jittered_strip",
    "block",
    "strip",
    "rest_frames",
    "solve_equilibrium",
    "Solution",
    "sweep",
    "threshold_markers",
    "nodes_on",
    "face_resultant",
    "perturb",
    "StretchBlockParams",
    "block_of",
    "stretched_along_e1",
    "per_point",
    "point_fields",
    "sampled_markers",
    "run_sweep",
    "BIPHASIC",
    "STABLE_NEO_HOOKEAN",
    "MEMBRANES",
]


@dataclass(frozen=True)
class StretchBlockParams(MaterialParams):
    """A jittered tet block under an imposed stretch ``s`` along ``e1`` (uniaxial stress, confined
    strain); material fields: :class:`MaterialParams`.

    Attributes
    ----------
    stretch_min, stretch_max : float
        Range of the imposed stretch ``s`` (compression below 1, stretch above).
    points : int
        Load steps.
    size : tuple of float
        Block edges ``(Lx, Ly, Lz)``, m.
    divisions : tuple of int
        Cubes per edge (six tets each).
    jitter : float
        Node jitter, as a fraction of the grid spacing.
    seed : int
        Seed of the jitter.
    tolerance : float
        Pass threshold on the maximum relative error.
    """

    stretch_min: float = 0.6
    stretch_max: float = 1.5
    points: int = 25
    size: tuple = (1.0, 0.8, 0.6)
    divisions: tuple = (3, 3, 3)
    jitter: float = 0.2
    seed: int = 0
    tolerance: float = 1e-8


# -------------------------------------------------------------------- specimens
def _jitter(points, lower, upper, spacing, amplitude, seed):
    """Move every node by up to ``amplitude × spacing`` along each axis it is not bounded on.

    A node on the face ``X_k = lower_k`` or ``upper_k`` keeps ``X_k``: the specimen keeps its shape
    (faces stay flat) while the mesh inside and on the faces becomes irregular.
    """
    rng = np.random.default_rng(seed)
    p = np.array(points, dtype=float)
    tol = 1e-9 * max(hi - lo for lo, hi in zip(lower, upper, strict=True))
    for k in range(p.shape[0]):
        if spacing[k] == 0.0:
            continue
        free = (np.abs(p[k] - lower[k]) > tol) & (np.abs(p[k] - upper[k]) > tol)
        p[k, free] += amplitude * spacing[k] * rng.uniform(-1.0, 1.0, free.sum())
    return p


def jittered_box(size=(1.0, 0.8, 0.6), divisions=(3, 3, 3), jitter=0.2, seed=0) -> MeshTet1:
    """A tet block ``[0, size]`` (m) from :func:`skinsim.mesh.box_tets`, nodes jittered.

    Nodes move by up to ``jitter`` times the grid spacing along every axis on which they are not on
    a face of the box (interior nodes in 3D, face nodes in their face, edge nodes along their edge).
    """
    mesh = box_tets(size, divisions)
    spacing = [s / n for s, n in zip(size, divisions, strict=True)]
    p = _jitter(mesh.p, (0.0, 0.0, 0.0), size, spacing, jitter, seed)
    return MeshTet1(np.ascontiguousarray(p), np.ascontiguousarray(mesh.t))


def jittered_strip(length=1.0, width=0.5, nx=4, ny=2, jitter=0.2, seed=0):
    """A flat triangle strip ``[0, length] × [0, width]`` in z = 0 (m), jittered in its plane.

    Returns ``(points (3, N), triangles (3, T))`` from :func:`skinsim.mesh.triangle_strip`.
    """
    strip = triangle_strip(length, width, nx, ny)
    p = _jitter(strip.points, (0.0, 0.0, 0.0), (length, width, 0.0), (length / nx, width / ny, 0.0), jitter, seed)
    return p, strip.triangles


def nodes_on(points, axis, value, tol=1e-9):
    """Ids of the nodes with ``points[axis] == value`` (to ``tol``, m)."""
    return np.flatnonzero(np.abs(points[axis] - value) <= tol)


def face_resultant(basis, gradient, nodes, component):
    """Sum of ``∂E/∂x`` over ``nodes`` in ``component``: the external force they carry (N)."""
    return float(gradient[basis.nodal_dofs[component, nodes]].sum())


@dataclass(frozen=True)
class Specimen:
    """A validation specimen: basis, material and where its faces are.

    Attributes
    ----------
    basis
        Rest-mapped vector P1 basis (one quadrature point: ``F`` is constant per element).
    material
        The :mod:`skinsim.materials` model under test.
    X : ndarray (3, N), m
        Rest positions (jittered nodes).
    size : tuple of float, m
        Edge lengths ``(Lx, Ly, Lz)`` of the block, ``(L, W)`` of the strip.
    faces : dict str -> ndarray of int
        Node ids on ``"x0"``, ``"x1"``, ``"y0"``, ``"y1"`` (and ``"z0"``, ``"z1"`` for blocks): the
        faces (strip edges) ``X_k = 0`` and ``X_k = size_k``.
    spacing : float, m
        Smallest grid spacing (the scale of the Newton start perturbation).
    """

    basis: object
    material: object
    X: np.ndarray
    size: tuple
    faces: dict
    spacing: float

    def fixed(self, *constraints):
        """Boolean dof mask (basis.N,) of ``(face, component)`` pairs (``"all"``: all nodes)."""
        mask = np.zeros(self.basis.N, dtype=bool)
        for face, component in constraints:
            nodes = np.arange(self.X.shape[1]) if face == "all" else self.faces[face]
            mask[self.basis.nodal_dofs[component, nodes]] = True
        return mask

    def reaction(self, solution, face, component):
        """Resultant external force on ``face`` in ``component`` (N): ``Σ ∂E/∂x`` over its nodes."""
        return face_resultant(self.basis, solution.gradient, self.faces[face], component)


def _faces(X, size):
    names = "xyz"
    return {
        f"{names[k]}{end}": nodes_on(X, k, value) for k in range(len(size)) for end, value in ((0, 0.0), (1, size[k]))
    }


def block(material, size=(1.0, 0.8, 0.6), divisions=(3, 3, 3), jitter=0.2, seed=0) -> Specimen:
    """A jittered tet block (:func:`jittered_box`) with the rest-mapped basis of ``tet_basis``."""
    mesh = jittered_box(size, divisions, jitter, seed)
    return Specimen(
        basis=tet_basis(mesh, intorder=1),
        material=material,
        X=mesh.p,
        size=tuple(size),
        faces=_faces(mesh.p, size),
        spacing=min(s / n for s, n in zip(size, divisions, strict=True)),
    )


def block_of(params) -> Specimen:
    """The :func:`block` of a block case's ``params`` (``size``, ``divisions``, ``jitter``,
    ``seed``) with its material under test."""
    return block(params.model(), params.size, params.divisions, params.jitter, params.seed)


def strip(material, length=1.0, width=0.5, nx=4, ny=2, jitter=0.2, seed=0) -> Specimen:
    """A jittered flat triangle strip (:func:`jittered_strip`) with the membrane basis."""
    points, triangles = jittered_strip(length, width, nx, ny, jitter, seed)
    return Specimen(
        basis=surface_basis(points, triangles, intorder=1),
        material=material,
        X=points,
        size=(length, width),
        faces=_faces(points, (length, width)),
        spacing=min(length / nx, width / ny),
    )


def rest_frames(specimen):
    """(2, 2, T): the in-plane (x, y) components of each triangle's rest frame ``[e1 e2]``.

    The membrane ``F = Ds Dm⁻¹`` (3×2) is written in each triangle's own rest frame; with
    ``R = [e1 e2]`` the global ``F_xy = F R⁻¹ = F Rᵀ`` and likewise ``P_xy = P Rᵀ``.
    """
    return rest_matrices_tri(specimen.X, specimen.basis.mesh.t)[1][:2]
