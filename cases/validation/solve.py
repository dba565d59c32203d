"""The static solve of the analytic validation cases and its readouts: Newton on the free dofs
through the real forms, load stepping out from the rest state, the load predictor and start
perturbation, and the run of a case's sweep into a checked :class:`skinsim.validation.Result`.

:func:`solve_equilibrium` assembles ``∂E/∂x`` and the exact tangent with
``skinsim.forms.assemble_force`` / ``assemble_tangent`` on the rest-mapped basis of
:mod:`skinsim.mapping`; the readouts are the reaction forces (:meth:`.specimen.Specimen.reaction`)
and the first Piola–Kirchhoff stress at every quadrature point (:func:`point_fields`).

Importing this module runs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse.linalg as spla

from skinsim.forms import assemble_force, assemble_tangent
from skinsim.mapping import from_dofs, to_dofs
from skinsim.validation import Result

__all__ = [
    "Solution",
    "solve_equilibrium",
    "sweep",
    "perturb",
    "stretched_along_e1",
    "per_point",
    "point_fields",
    "run_sweep",
]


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
            raise RuntimeError(
                f"solve_equilibrium: no convergence in {max_iterations} Newton iterations (residual {residual:.3e} N)"
            )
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
            raise RuntimeError(f"solve_equilibrium: the line search failed (residual {residual:.3e} N)")
        u, (F, P, A, gradient), residual = trial, state, trial_residual
    return Solution(x=from_dofs(u, basis), gradient=gradient, F=F, P=P, iterations=iterations, residual=float(residual))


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
    x = (
        specimen.X.copy()
        if previous is None
        else previous.x * np.array([[s / previous.x[0, specimen.faces["x1"]].mean() * Lx], [1.0], [1.0]])
    )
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
    result = Result(
        params=params,
        loads=loads,
        fem=readouts(specimen, solutions),
        stress_scale=params.mu,
        iterations=np.array([u.iterations for u in solutions]),
        tolerance=params.tolerance,
        **labels,
    )
    return check(result)
