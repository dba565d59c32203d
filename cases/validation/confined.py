"""Confined uniaxial strain of a tet block: the volumetric stiff phase, in stretch and compression.

What it checks
--------------
A jittered P1 tet block ``[0, Lx] × [0, Ly] × [0, Lz]`` with rollers on all six faces: the normal
motion of every face is prescribed (``x1 = 0`` and ``s Lx`` on the faces ``X1 = 0, Lx``; ``x2 = X2``
on ``X2 = 0, Ly``; ``x3 = X3`` on ``X3 = 0, Lz``), the in-plane motion of the faces and the interior
nodes are free. Newton on the free dofs through the real forms (:func:`.specimen.solve_equilibrium`)
must find the homogeneous ``F = diag(s, 1, 1)``, ``J = s``. Readouts:

- ``P11``, ``P22``, ``P33``: the resultant reactions on the faces ``X1 = Lx``, ``X2 = Ly``,
  ``X3 = Lz`` over their rest areas ``Ly Lz``, ``Lx Lz``, ``Lx Ly`` (the lateral stress comes from
  the lateral rollers);
- ``F``, ``P`` at every quadrature point, against ``diag(s, 1, 1)`` and ``diag(P11, P22, P22)``.

The maths
---------
With ``σ = (s, 1, 1)`` and ``J = s`` the separable energy ``Ψ = Σ f(σi) + g(J)`` gives

    P11 = ψ1 = f'(s) + g'(s),        P22 = P33 = ψ2 = f'(1) + s g'(s).

- Co-rotated family (``Biphasic``): ``f'(σ) = 2μ(σ − 1) + μb sign(σ − 1) h'(|σ − 1| − εc)``, so
  ``f'(1) = 0``, and ``g'(J) = λ(J − 1) + κb sign(J − 1) h'(|J − 1| − jc)``:
  ``P11 = 2μ e + μb sign(e) h'(|e| − εc) + g'(s)``, ``P22 = P33 = s g'(s)`` (docs/design.md 2.7).
- Stable Neo-Hookean soft phase (``BiphasicStableNeoHookean``): ``f'(σ) = μσ + (stiff)``, so
  ``f'(1) = μ`` and ``g'(J) = λ'(J − α) + (stiff) = (λ + μ)(J − 1) − μ + κb sign(J − 1) h'(...)``:
  ``P11 = μ s + g'(s) + μb sign(e) h'(|e| − εc)``, ``P22 = P33 = μ + s g'(s)`` — **not**
  ``s g'(s)``: the ``μ`` of ``f'(1)`` and the ``−μ`` inside ``g'`` cancel only at ``s = 1``.

Symbols
-------
===========  ==============================================================  ======
``s``        imposed stretch (the load); ``e = s − 1``; ``J = s``            1
``μ, λ``     soft-phase Lamé parameters; ``λ' = λ + μ``, ``α = 1 + μ/λ'``     Pa
``μb, κb``   stiff-phase moduli                                              Pa
``εc, jc``   stretch and volume thresholds; ``w`` the transition width       1
``f, g``     per-stretch and volumetric parts of the energy                  Pa
``P11, P22`` first Piola–Kirchhoff stresses (force / rest area)              Pa
===========  ==============================================================  ======

Importing this module runs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skinsim.validation import Result, evaluate

from .specimen import (StretchBlockParams, block_of, perturb, point_fields, run_sweep,
                       sampled_markers, solve_equilibrium, stretch_slope, stretched_along_e1,
                       volume_slope)

__all__ = ["Params", "build", "exact", "run", "check"]


@dataclass(frozen=True)
class Params(StretchBlockParams):
    """Confined uniaxial strain of a tet block (fields: :class:`.specimen.StretchBlockParams`)."""


def build(params: Params):
    """The specimen: a jittered block with the material under test (:func:`.specimen.block`)."""
    return block_of(params)


def exact(params: Params, s) -> dict:
    """Closed form at the stretches ``s`` (n,): ``P11``, ``P22 = P33``, ``F`` and ``P`` (n, 3, 3),
    ``J``, the principal stretches ``sigma`` (3, n)."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    ones = np.ones_like(s)
    dg = volume_slope(params, s)                       # g'(J), J = s
    P11 = stretch_slope(params, s) + dg                # f'(s) + g'(s)
    P22 = stretch_slope(params, ones) + s * dg         # f'(1) + s g'(s)
    n = s.size
    F = np.zeros((n, 3, 3))
    F[:, 0, 0], F[:, 1, 1], F[:, 2, 2] = s, 1.0, 1.0
    P = np.zeros((n, 3, 3))
    P[:, 0, 0], P[:, 1, 1], P[:, 2, 2] = P11, P22, P22
    return {"P11": P11, "P22": P22, "P33": P22, "F": F, "P": P, "J": s,
            "sigma": np.stack([s, ones, ones])}


def _solve(specimen, s, previous):
    Lx, Ly, Lz = specimen.size
    fixed = specimen.fixed(("x0", 0), ("x1", 0), ("y0", 1), ("y1", 1), ("z0", 2), ("z1", 2))
    # predictor: the previous state stretched along e1 to the new load, then perturbed
    x = stretched_along_e1(specimen, s, previous)
    for axis, face in ((1, "y0"), (1, "y1"), (2, "z0"), (2, "z1")):
        x[axis, specimen.faces[face]] = specimen.X[axis, specimen.faces[face]]
    x = perturb(x, fixed, specimen, s)
    scale = max(specimen.material.mu, specimen.material.lam)
    return solve_equilibrium(specimen.basis, specimen.material, x, fixed, scale * Ly * Lz)


def _readouts(specimen, solutions):
    Lx, Ly, Lz = specimen.size
    return {
        "P11": np.array([specimen.reaction(u, "x1", 0) / (Ly * Lz) for u in solutions]),
        "P22": np.array([specimen.reaction(u, "y1", 1) / (Lx * Lz) for u in solutions]),
        "P33": np.array([specimen.reaction(u, "z1", 2) / (Lx * Ly) for u in solutions]),
        **point_fields(solutions),
    }


def markers(params: Params):
    """Loads ``s`` where ``εc, εc + w`` (of ``s``) and ``jc, jc + w`` (of ``J = s``) are crossed."""
    return sampled_markers(params, exact, params.stretch_min, params.stretch_max)


def run(params: Params = Params(), name: str = "confined_strain", title: str = "") -> Result:
    """Solve the stretch sweep through the forms, read the stresses back, and :func:`check` them."""
    return run_sweep(
        params, build(params), np.linspace(params.stretch_min, params.stretch_max, params.points),
        1.0, _solve, _readouts, check, name=name,
        title=title or f"confined uniaxial strain, {params.material}",
        load_label="imposed stretch s = x1 / X1 = J", plot=("P11", "P22"), stress_unit="Pa",
        markers=markers(params))


def check(result: Result) -> Result:
    """The FEM readouts against :func:`exact` at ``result.params``: errors and verdict set."""
    return evaluate(result, exact(result.params, result.loads))
