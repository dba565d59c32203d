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

This module holds what they share:

- :class:`MaterialParams`: the material part of every case's ``Params`` and the model it builds;
- :func:`principal_stresses`: the closed-form principal stresses ``ψi = ∂Ψ/∂σi``, written out again
  from the energies of docs/design.md 2.2 (deliberately **not** calling :mod:`skinsim.materials`, whose
  code is what is being checked);
- :func:`lateral_stretch`: the root of ``∂Ψ/∂σ2 = 0`` that uniaxial stress needs (bisection, to
  round-off);
- :class:`Specimen`, :func:`block`, :func:`strip`: the jittered specimens and their faces;
- :func:`solve_equilibrium`: Newton on the free dofs; :func:`sweep`: load stepping out from the rest
  state, in stretch and in compression;
- :func:`threshold_markers`: where the loading crosses ``εc``, ``εc + w``, ``jc``, ``jc + w``;
  :func:`sampled_markers`: the same on a dense sampling of a case's closed form;
- the case scaffolding: :class:`StretchBlockParams` (the block under an imposed stretch),
  :func:`block_of` (a case's block specimen), :func:`stretched_along_e1` (the load predictor of
  the rollers on ``X1 = 0, Lx``), :func:`point_fields` (the quadrature-point readouts) and
  :func:`run_sweep` (solve, read back and check a sweep).

Symbols
-------
==========  =====================================================================  ==============
``σi``      principal stretches                                                    1
``J``       ``Π σi`` (volume ratio; area ratio for membranes)                      1
``μ, λ``    soft-phase Lamé parameters                                             Pa (N/m)
``μb, κb``  stiff-phase moduli, ``stiffening μ`` and ``volume_stiffening λ``       Pa (N/m)
``εc, jc``  stretch and volume thresholds of the stiff phase                       1
``w``       transition width of the hinge ``h``                                    1
``ψi``      principal stress ``∂Ψ/∂σi`` (first Piola–Kirchhoff, principal frame)   Pa (N/m)
==========  =====================================================================  ==============

Importing this module runs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse.linalg as spla
from skfem import MeshTet1

from skinsim import materials
from skinsim.forms import assemble_force, assemble_tangent
from skinsim.mapping import from_dofs, rest_matrices_tri, surface_basis, tet_basis, to_dofs
from skinsim.mesh import box_tets, triangle_strip
from skinsim.validation import Result

__all__ = [
    "MaterialParams", "Specimen", "principal_stresses", "hinge_slope", "stretch_slope",
    "volume_slope", "lateral_stretch", "jittered_box",
    "jittered_strip", "block", "strip", "rest_frames", "solve_equilibrium", "Solution", "sweep",
    "threshold_markers", "nodes_on", "face_resultant", "perturb", "StretchBlockParams", "block_of",
    "stretched_along_e1", "per_point", "point_fields", "sampled_markers", "run_sweep",
]

#: Models with a stiff phase (their ``Params`` thresholds are meaningful).
BIPHASIC = ("Biphasic", "BiphasicStableNeoHookean", "MembraneBiphasic")
#: Models whose soft phase is Stable Neo-Hookean.
STABLE_NEO_HOOKEAN = ("StableNeoHookean", "BiphasicStableNeoHookean")
#: Membrane (3×2 ``F``) models.
MEMBRANES = ("MembraneBiphasic", "MembraneCorotatedLinear")


@dataclass(frozen=True)
class MaterialParams:
    """The material of a validation case, in the units of ``mat.mu`` (Pa; N/m for membranes).

    Attributes
    ----------
    material : str
        Class name in :mod:`skinsim.materials` (``"Biphasic"``, ``"StableNeoHookean"``, ...).
    mu, lam : float
        Soft-phase Lamé parameters, Pa (N/m for membranes: per unit rest area, thickness included).
    stiffening : float
        ``μb / μ`` (biphasic models only).
    volume_stiffening : float or None
        ``κb / λ``; ``None`` uses ``stiffening`` (the materials' default).
    stretch_threshold, volume_threshold, transition_width : float
        ``εc``, ``jc``, ``w`` (strains).
    thickness : float
        Sheet thickness, m (membranes only; the moduli above already include it).
    """

    material: str = "Biphasic"
    mu: float = 1000.0
    lam: float = 0.0
    stiffening: float = 10.0
    volume_stiffening: float | None = None
    stretch_threshold: float = materials.STRETCH_THRESHOLD
    volume_threshold: float = materials.VOLUME_THRESHOLD
    transition_width: float = 0.1
    thickness: float = 1e-3

    @property
    def is_biphasic(self) -> bool:
        """True when the model has a stiff phase."""
        return self.material in BIPHASIC

    @property
    def dim(self) -> int:
        """3 for tets, 2 for membranes."""
        return 2 if self.material in MEMBRANES else 3

    @property
    def mu_b(self) -> float:
        """Stiff-phase shear modulus ``μb = stiffening μ`` (0 without a stiff phase)."""
        return self.stiffening * self.mu if self.is_biphasic else 0.0

    @property
    def kappa_b(self) -> float:
        """Stiff-phase volumetric modulus ``κb = volume_stiffening λ`` (0 without a stiff phase)."""
        if not self.is_biphasic:
            return 0.0
        ratio = self.stiffening if self.volume_stiffening is None else self.volume_stiffening
        return ratio * self.lam

    def model(self) -> materials.Material:
        """The :mod:`skinsim.materials` model, built with ``from_lame(mu, lam, ...)``."""
        cls = getattr(materials, self.material)
        kw = {}
        if self.is_biphasic:
            kw = dict(stiffening=self.stiffening, volume_stiffening=self.volume_stiffening,
                      stretch_threshold=self.stretch_threshold,
                      volume_threshold=self.volume_threshold,
                      transition_width=self.transition_width)
        if self.material in MEMBRANES:
            kw["thickness"] = self.thickness
        return cls.from_lame(self.mu, self.lam, **kw)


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


# -------------------------------------------------------------------- closed forms
def hinge_slope(d, w):
    """``h'(d) = 0 | d²/w | 2d − w`` on ``d ≤ 0 | 0 < d ≤ w | d > w`` (docs/design.md 2.2)."""
    d = np.maximum(np.asarray(d, dtype=float), 0.0)
    return np.where(d <= w, d * d / w, 2.0 * d - w)


def stretch_slope(p: MaterialParams, s):
    """``f'(σ)``: soft phase plus stiff phase of one principal stretch."""
    s = np.asarray(s, dtype=float)
    if p.material in STABLE_NEO_HOOKEAN:
        soft = p.mu * s                                   # d/dσ  μ/2 (σ² − 1)
    else:
        soft = 2.0 * p.mu * (s - 1.0)                     # d/dσ  μ (σ − 1)²
    e = s - 1.0
    return soft + p.mu_b * np.sign(e) * hinge_slope(np.abs(e) - p.stretch_threshold,
                                                    p.transition_width)


def volume_slope(p: MaterialParams, J):
    """``g'(J)``: soft phase plus stiff phase of the volume (area) ratio."""
    J = np.asarray(J, dtype=float)
    if p.material in STABLE_NEO_HOOKEAN:
        # λ'(J − α), λ' = λ + μ, α = 1 + μ/λ': λ'(J − 1) − μ
        soft = (p.lam + p.mu) * (J - 1.0) - p.mu
    else:
        soft = p.lam * (J - 1.0)
    e = J - 1.0
    return soft + p.kappa_b * np.sign(e) * hinge_slope(np.abs(e) - p.volume_threshold,
                                                       p.transition_width)


def principal_stresses(p: MaterialParams, *sigma):
    """Closed-form ``ψi = f'(σi) + g'(J) Π_{j≠i} σj`` for the stretches ``sigma`` (2 or 3 arrays).

    Soft phases: co-rotated ``f' = 2μ(σ − 1)``, ``g' = λ(J − 1)``; Stable Neo-Hookean ``f' = μσ``,
    ``g' = λ'(J − α) = (λ + μ)(J − 1) − μ``. Stiff phase: ``+ μb sign(σ − 1) h'(|σ − 1| − εc)`` and
    ``+ κb sign(J − 1) h'(|J − 1| − jc)``.
    """
    sigma = [np.asarray(s, dtype=float) for s in sigma]
    J = np.prod(np.broadcast_arrays(*sigma), axis=0)
    dg = volume_slope(p, J)
    out = []
    for i, s in enumerate(sigma):
        others = np.ones_like(J)
        for j, t in enumerate(sigma):
            if j != i:
                others = others * t
        out.append(stretch_slope(p, s) + dg * others)
    return out


def lateral_stretch(residual, s):
    """The lateral stretch ``t(s)`` solving ``residual(s, t) = 0`` for each ``s``, to round-off.

    ``residual(s, t)`` is ``∂Ψ/∂σ2`` at the loading stretch ``s`` and lateral stretch(es) ``t``,
    vectorized over arrays. The root is bracketed by walking away from ``t = 1`` on the side where
    the residual changes sign, then bisected until the bracket is two adjacent floats (vectorized
    bisection instead of a scalar Brent call per point: the charts evaluate thousands of points).
    """
    s = np.atleast_1d(np.asarray(s, dtype=float))
    at_one = residual(s, np.ones_like(s))
    step = np.where(at_one > 0, -0.05, 0.05)
    a = np.ones_like(s)
    b = a + step
    for _ in range(200):
        same = residual(s, b) * at_one > 0
        if not same.any():
            break
        a = np.where(same, b, a)
        b = np.where(same, b + step, b)
        if np.any((b <= 0.0) | (b >= 10.0)):
            raise RuntimeError("lateral_stretch: no root of dPsi/dsigma2 = 0 in (0, 10)")
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    f_lo = residual(s, lo)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if not np.any((mid > lo) & (mid < hi)):
            break
        f_mid = residual(s, mid)
        left = np.sign(f_mid) == np.sign(f_lo)
        lo, f_lo = np.where(left, mid, lo), np.where(left, f_mid, f_lo)
        hi = np.where(left, hi, mid)
    t = 0.5 * (lo + hi)
    return np.where(at_one == 0.0, 1.0, t)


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
    p = _jitter(strip.points, (0.0, 0.0, 0.0), (length, width, 0.0),
                (length / nx, width / ny, 0.0), jitter, seed)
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
    return {f"{names[k]}{end}": nodes_on(X, k, value)
            for k in range(len(size)) for end, value in ((0, 0.0), (1, size[k]))}


def block(material, size=(1.0, 0.8, 0.6), divisions=(3, 3, 3), jitter=0.2, seed=0) -> Specimen:
    """A jittered tet block (:func:`jittered_box`) with the rest-mapped basis of ``tet_basis``."""
    mesh = jittered_box(size, divisions, jitter, seed)
    return Specimen(basis=tet_basis(mesh, intorder=1), material=material, X=mesh.p,
                    size=tuple(size), faces=_faces(mesh.p, size),
                    spacing=min(s / n for s, n in zip(size, divisions, strict=True)))


def block_of(params) -> Specimen:
    """The :func:`block` of a block case's ``params`` (``size``, ``divisions``, ``jitter``,
    ``seed``) with its material under test."""
    return block(params.model(), params.size, params.divisions, params.jitter, params.seed)


def strip(material, length=1.0, width=0.5, nx=4, ny=2, jitter=0.2, seed=0) -> Specimen:
    """A jittered flat triangle strip (:func:`jittered_strip`) with the membrane basis."""
    points, triangles = jittered_strip(length, width, nx, ny, jitter, seed)
    return Specimen(basis=surface_basis(points, triangles, intorder=1), material=material,
                    X=points, size=(length, width), faces=_faces(points, (length, width)),
                    spacing=min(length / nx, width / ny))


def rest_frames(specimen):
    """(2, 2, T): the in-plane (x, y) components of each triangle's rest frame ``[e1 e2]``.

    The membrane ``F = Ds Dm⁻¹`` (3×2) is written in each triangle's own rest frame; with
    ``R = [e1 e2]`` the global ``F_xy = F R⁻¹ = F Rᵀ`` and likewise ``P_xy = P Rᵀ``.
    """
    return rest_matrices_tri(specimen.X, specimen.basis.mesh.t)[1][:2]


# -------------------------------------------------------------------- static solve
@dataclass(frozen=True)
class Solution:
    """A converged static state of a specimen.

    Attributes
    ----------
    x : ndarray (3, N), m
        Nodal positions.
    gradient : ndarray (basis.N,), N
        ``∂E/∂x`` at ``x``: zero on the free dofs, the reaction (external force) on the fixed ones.
    F : ndarray (3, d, nelems, nqp)
        Deformation gradient at the quadrature points.
    P : ndarray (3, d, nelems, nqp), Pa (N/m)
        First Piola–Kirchhoff stress at the quadrature points.
    iterations : int
        Newton iterations taken.
    residual : float
        Final ``max |∂E/∂x|`` over the free dofs, N.
    """

    x: np.ndarray
    gradient: np.ndarray
    F: np.ndarray
    P: np.ndarray
    iterations: int
    residual: float


def solve_equilibrium(basis, material, x, fixed, force_scale, rtol=1e-13, max_iterations=40):
    """Static equilibrium ``∂E/∂x = 0`` on the free dofs by Newton's method.

    Parameters
    ----------
    basis
        Rest-mapped vector P1 basis (:func:`skinsim.mapping.tet_basis` / ``surface_basis``).
    material
        A :mod:`skinsim.materials` model.
    x : ndarray (3, N), m
        Initial guess; its values on the ``fixed`` dofs are the prescribed positions.
    fixed : ndarray (basis.N,), bool
        Dirichlet (prescribed) dofs.
    force_scale : float, N
        Converged when ``max |∂E/∂x|`` on the free dofs is below ``rtol × force_scale``.

    Each iteration assembles ``∂E/∂x`` (:func:`skinsim.forms.assemble_force`) and the
    **unprojected** Hessian (:func:`skinsim.forms.assemble_tangent` of the material tangent with
    ``project=False``: the exact tangent, so the convergence is quadratic), solves for the free
    dofs, and halves the step while the residual grows. Stops early when the residual stops
    decreasing at round-off level.
    """
    u = to_dofs(np.asarray(x, dtype=float), basis)
    free = ~np.asarray(fixed, dtype=bool)

    def evaluate(u):
        F = np.asarray(basis.interpolate(u).grad)
        P, A = material.stress_and_tangent(F, project=False)
        return F, P, A, assemble_force(basis, P)

    F, P, A, gradient = evaluate(u)
    residual = np.abs(gradient[free]).max(initial=0.0)
    iterations = 0
    while residual > rtol * force_scale:
        if iterations == max_iterations:
            raise RuntimeError(f"solve_equilibrium: no convergence in {max_iterations} Newton "
                               f"iterations (residual {residual:.3e} N)")
        K = assemble_tangent(basis, A)
        du = spla.spsolve(K[free][:, free].tocsc(), -gradient[free])
        step = 1.0
        while True:
            trial = u.copy()
            trial[free] += step * du
            state = evaluate(trial)
            trial_residual = np.abs(state[3][free]).max(initial=0.0)
            if trial_residual < residual or step < 1e-3:
                break
            step *= 0.5
        iterations += 1
        if not trial_residual < residual:
            if residual <= 1e3 * rtol * force_scale:
                break  # round-off floor reached
            raise RuntimeError(f"solve_equilibrium: the line search failed (residual "
                               f"{residual:.3e} N)")
        u, (F, P, A, gradient), residual = trial, state, trial_residual
    return Solution(x=from_dofs(u, basis), gradient=gradient, F=F, P=P, iterations=iterations,
                    residual=float(residual))


def sweep(loads, reference, solve):
    """Solve at every load, stepping out from the rest state in both directions.

    ``solve(load, previous)`` returns a :class:`Solution`; ``previous`` is the solution at the
    neighbouring load nearer to ``reference`` (``None`` for the first step of each branch), for the
    predictor. Returns the solutions in the order of ``loads``.
    """
    loads = np.asarray(loads, dtype=float)
    out = [None] * loads.size
    up = [n for n in np.argsort(loads) if loads[n] >= reference]
    down = [n for n in np.argsort(loads)[::-1] if loads[n] < reference]
    for branch in (up, down):
        previous = None
        for n in branch:
            previous = out[n] = solve(loads[n], previous)
    return out


def perturb(x, fixed, specimen, load, amplitude=0.02):
    """``x`` (3, N) with its free dofs moved at random by up to ``amplitude × specimen.spacing`` (m)
    (seeded by the load).

    Added to the load predictor so that Newton always starts away from the answer (the predictor
    alone can be exact, e.g. a stretch with a laterally rigid material).
    """
    rng = np.random.default_rng(int(round(1e6 * abs(load))))
    u = to_dofs(x, specimen.basis)
    free = ~np.asarray(fixed, dtype=bool)
    u[free] += amplitude * specimen.spacing * rng.uniform(-1.0, 1.0, int(free.sum()))
    return from_dofs(u, specimen.basis)


def stretched_along_e1(specimen, s, previous):
    """Load predictor of the rollers ``x1 = 0`` on ``X1 = 0`` and ``x1 = s Lx`` on ``X1 = Lx`` (m).

    The previous solution (the rest state for the first step of a branch) stretched along ``e1``
    to the new load ``s``, with ``x1`` set on both faces; the lateral constraints are the case's.
    """
    Lx = specimen.size[0]
    x = specimen.X.copy() if previous is None else previous.x * np.array(
        [[s / previous.x[0, specimen.faces["x1"]].mean() * Lx], [1.0], [1.0]])
    x[0, specimen.faces["x0"]] = 0.0
    x[0, specimen.faces["x1"]] = s * Lx
    return x


# -------------------------------------------------------------------- readouts and the run
def per_point(a):
    """``a`` (3, d, nelems, nqp) as (3, d, nelems·nqp): one column per quadrature point."""
    return a.reshape(a.shape[0], a.shape[1], -1)


def point_fields(solutions, transform=per_point):
    """The readouts ``"F"`` and ``"P"``: ``transform`` of each solution's quadrature-point fields,
    stacked over the loads (n, 3, d, points)."""
    return {
        "F": np.stack([transform(u.F) for u in solutions]),
        "P": np.stack([transform(u.P) for u in solutions]),
    }


def run_sweep(params, specimen, loads, reference, solve, readouts, check, **labels) -> Result:
    """Solve a case's sweep through the forms, read the stresses back and check them.

    ``solve(specimen, load, previous)`` returns the :class:`Solution` at each of ``loads``, stepping
    out from ``reference`` (:func:`sweep`); ``readouts(specimen, solutions)`` the FEM readouts. The
    :class:`skinsim.validation.Result` (``labels``: ``name``, ``title``, ``load_label``, ``plot``,
    ``stress_unit``, ``markers``; stress scale ``params.mu``, tolerance ``params.tolerance``, the
    Newton iterations of every load) is returned through the case's ``check``.
    """
    solutions = sweep(loads, reference, lambda load, previous: solve(specimen, load, previous))
    result = Result(params=params, loads=loads, fem=readouts(specimen, solutions),
                    stress_scale=params.mu, iterations=np.array([u.iterations for u in solutions]),
                    tolerance=params.tolerance, **labels)
    return check(result)


# -------------------------------------------------------------------- chart markers
def _crossings(loads, values, level):
    """Loads where ``values(load) = level`` (linear interpolation on a dense sampling)."""
    d = np.asarray(values, dtype=float) - level
    sign = np.sign(d)
    idx = np.flatnonzero(sign[:-1] * sign[1:] < 0)
    out = [float(loads[i] - d[i] * (loads[i + 1] - loads[i]) / (d[i + 1] - d[i])) for i in idx]
    return sorted(out + [float(x) for x in loads[sign == 0]])  # exact hits on a sample


def threshold_markers(p: MaterialParams, loads, stretches, J):
    """Chart markers: where a principal stretch crosses ``|σ − 1| = εc, εc + w`` and ``J`` crosses
    ``|J − 1| = jc, jc + w``, on a dense sampling ``loads`` (n,), ``stretches`` (k, n), ``J`` (n,).

    Returns a list of ``(label, load)``; empty without a stiff phase (and no ``jc`` marks where
    ``κb = 0``).
    """
    if not p.is_biphasic:
        return []
    loads = np.asarray(loads, dtype=float)
    marks = []
    eps, jc, w = p.stretch_threshold, p.volume_threshold, p.transition_width
    strain = np.abs(np.asarray(stretches, dtype=float) - 1.0)
    for label, level in (("εc", eps), ("εc + w", eps + w)):
        if p.mu_b > 0:
            for row in strain:
                marks += [(label, x) for x in _crossings(loads, row, level)]
    if p.kappa_b > 0:
        vol = np.abs(np.asarray(J, dtype=float) - 1.0)
        for label, level in (("jc", jc), ("jc + w", jc + w)):
            marks += [(label, x) for x in _crossings(loads, vol, level)]
    # the same crossing found from two equal stretches (σ2 = σ3) once
    unique = []
    order = {"εc": 0, "εc + w": 1, "jc": 2, "jc + w": 3}
    for label, x in sorted(marks, key=lambda m: (order[m[0]], m[1])):
        if not any(label == u and abs(x - y) < 1e-9 for u, y in unique):
            unique.append((label, x))
    return unique


def sampled_markers(params: MaterialParams, exact, lo, hi, samples=2001):
    """:func:`threshold_markers` of a case on ``samples`` loads from ``lo`` to ``hi``: its closed form
    ``exact(params, loads)`` gives the principal stretches ``"sigma"`` and ``"J"``. A tuple."""
    dense = np.linspace(lo, hi, samples)
    ex = exact(params, dense)
    return tuple(threshold_markers(params, dense, ex["sigma"], ex["J"]))
