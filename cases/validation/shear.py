"""Simple shear of a tet block: Stable Neo-Hookean's exact shear law and the co-rotated family.

What it checks
--------------
A jittered P1 tet block with every boundary node prescribed to the simple shear
``x = F X``, ``F = I + γ e1⊗e2``; the interior nodes are free and found by Newton through the real
forms (:func:`.specimen.solve_equilibrium`). Readouts:

- ``P11``, ``P12``, ``P21``, ``P22``: the average stress from the reactions,
  ``P̄_iJ = (1/V) Σ_a r_a,i X_a,J`` over all nodes (``r_a = ∂E/∂x_a``: the reaction on the boundary,
  zero inside). For P1 elements ``Σ_a X_a ⊗ ∇N_a = I`` on every element, so this equals
  ``(1/V) ∫ P dV``; it is the virtual work of the reactions and needs no face bookkeeping (with
  every boundary node prescribed, a node on an edge carries traction from two faces);
- ``F``, ``P`` at every quadrature point against the closed form.

The maths
---------
``F = [[1, γ, 0], [0, 1, 0], [0, 0, 1]]``: ``J = 1``, ``σ3 = 1``, and the in-plane 2×2 SVD
``F = U diag(σ1, σ2) Vᵀ`` has ``σ1 = √(1 + γ²/4) + γ/2`` (the positive root of ``σ² − γσ − 1 = 0``)
and ``σ2 = 1/σ1``, with the proper rotations (``c = 1/√(1 + σ1²)``)

    U = c [[σ1, −1], [1, σ1]],        V = c [[1, −σ1], [σ1, 1]]

(``F v1 = σ1 u1``, ``F v2 = σ2 u2``; valid for either sign of ``γ``). With
``P = U diag(ψ1, ψ2) Vᵀ``:

    P11 = P22 = σ1 (ψ1 + ψ2) / (1 + σ1²),   P12 = (σ1² ψ1 − ψ2) / (1 + σ1²),
    P21 = (ψ1 − σ1² ψ2) / (1 + σ1²),        P33 = ψ3,   the rest 0,

``ψi = f'(σi) + g'(1) σj σk``. Stable Neo-Hookean (with the constant shift of ``Ψ(I) = 0``, which
moves no stress): ``P = μ F + λ'(J − α) cof F = μ F − μ F⁻ᵀ`` at ``J = 1`` (``λ'(1 − α) = −μ``), and
``F⁻ᵀ = I − γ e2⊗e1``, so ``P = μγ (e1⊗e2 + e2⊗e1)`` exactly: ``P12 = P21 = μγ``,
``P11 = P22 = P33 = 0`` for every ``γ`` (docs/design.md 2.7; used as is for ``StableNeoHookean``). The
co-rotated family has ``ψ1 + ψ2 = 2μ(σ1 + σ2 − 2) ≠ 0``: simple shear there also needs normal
stresses ``P11 = P22 > 0`` (a Poynting-type effect), and its shear stress is not linear in ``γ``.
The stiff phase switches on where ``σ1 − 1`` or ``1 − σ2`` passes ``εc`` (``J = 1``: ``jc`` never
does).

Symbols
-------
==========  ===========================================================  ======
``γ``       amount of shear (the load), ``x1 = X1 + γ X2``                1
``σ1, σ2``  in-plane principal stretches, ``σ1 σ2 = 1``                   1
``ψi``      principal stresses ``∂Ψ/∂σi``                                 Pa
``μ, λ``    soft-phase Lamé parameters; ``λ' = λ + μ``, ``α = 1 + μ/λ'``  Pa
``μb``      stiff-phase modulus; ``εc``, ``w`` threshold and width        Pa, 1
``P_iJ``    first Piola–Kirchhoff stress (force / rest area)              Pa
==========  ===========================================================  ======

Importing this module runs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skinsim.validation import Result, evaluate

from .specimen import (MaterialParams, block_of, perturb, point_fields, principal_stresses,
                       run_sweep, sampled_markers, solve_equilibrium)

__all__ = ["Params", "build", "exact", "run", "check"]


@dataclass(frozen=True)
class Params(MaterialParams):
    """Simple shear of a jittered tet block (material fields: :class:`.specimen.MaterialParams`).

    Attributes
    ----------
    shear_min, shear_max : float
        Range of the amount of shear ``γ``.
    points, size, divisions, jitter, seed, tolerance
        As :class:`.specimen.StretchBlockParams`: load steps, the block and its mesh, the pass
        threshold.
    """

    material: str = "StableNeoHookean"
    lam: float = 1500.0
    shear_min: float = -1.0
    shear_max: float = 1.0
    points: int = 25
    size: tuple = (1.0, 0.8, 0.6)
    divisions: tuple = (3, 3, 3)
    jitter: float = 0.2
    seed: int = 0
    tolerance: float = 1e-8


def build(params: Params):
    """The specimen: a jittered block with the material under test (:func:`.specimen.block`)."""
    return block_of(params)


def shear_gradient(gamma):
    """``F = I + γ e1⊗e2`` as (n, 3, 3)."""
    gamma = np.atleast_1d(np.asarray(gamma, dtype=float))
    F = np.repeat(np.eye(3)[None], gamma.size, axis=0)
    F[:, 0, 1] = gamma
    return F


def exact(params: Params, gamma) -> dict:
    """Closed form at the shears ``gamma`` (n,): ``P11, P12, P21, P22``, ``F`` and ``P`` (n, 3, 3),
    ``J``, the principal stretches ``sigma`` (3, n)."""
    gamma = np.atleast_1d(np.asarray(gamma, dtype=float))
    n = gamma.size
    s1 = np.sqrt(1.0 + 0.25 * gamma**2) + 0.5 * gamma
    s2 = 1.0 / s1
    s3 = np.ones_like(gamma)
    P = np.zeros((n, 3, 3))
    if params.material == "StableNeoHookean":
        P[:, 0, 1] = P[:, 1, 0] = params.mu * gamma
    else:
        psi1, psi2, psi3 = principal_stresses(params, s1, s2, s3)
        d = 1.0 + s1 * s1
        P[:, 0, 0] = P[:, 1, 1] = s1 * (psi1 + psi2) / d
        P[:, 0, 1] = (s1 * s1 * psi1 - psi2) / d
        P[:, 1, 0] = (psi1 - s1 * s1 * psi2) / d
        P[:, 2, 2] = psi3
    return {"P11": P[:, 0, 0], "P12": P[:, 0, 1], "P21": P[:, 1, 0], "P22": P[:, 1, 1],
            "F": shear_gradient(gamma), "P": P, "J": s1 * s2 * s3,
            "sigma": np.stack([s1, s2, s3])}


def _solve(specimen, gamma, previous):
    fixed = specimen.fixed(*[(face, c) for face in specimen.faces for c in range(3)])
    boundary = np.unique(np.concatenate(list(specimen.faces.values())))
    x = specimen.X.copy() if previous is None else previous.x.copy()
    x[:, boundary] = shear_gradient(gamma)[0] @ specimen.X[:, boundary]
    x = perturb(x, fixed, specimen, gamma)
    Lx, Ly, Lz = specimen.size
    return solve_equilibrium(specimen.basis, specimen.material, x, fixed,
                             specimen.material.mu * Ly * Lz)


def _readouts(specimen, solutions):
    volume = float(np.prod(specimen.size))
    d = specimen.basis.nodal_dofs
    # P̄_iJ = (1/V) Σ_a r_a,i X_a,J : the average stress from the nodal reactions
    mean = np.stack([np.einsum("in,Jn->iJ", u.gradient[d], specimen.X) / volume for u in solutions])
    return {
        "P11": mean[:, 0, 0], "P12": mean[:, 0, 1], "P21": mean[:, 1, 0], "P22": mean[:, 1, 1],
        **point_fields(solutions),
    }


def markers(params: Params):
    """Loads ``γ`` where ``σ1 − 1`` or ``1 − σ2`` crosses ``εc`` and ``εc + w``."""
    return sampled_markers(params, exact, params.shear_min, params.shear_max)


def run(params: Params = Params(), name: str = "simple_shear", title: str = "") -> Result:
    """Solve the shear sweep through the forms, read the stresses back, and :func:`check` them."""
    return run_sweep(
        params, build(params), np.linspace(params.shear_min, params.shear_max, params.points),
        0.0, _solve, _readouts, check, name=name,
        title=title or f"simple shear, {params.material}",
        load_label="amount of shear γ (x1 = X1 + γ X2)", plot=("P12", "P11"), stress_unit="Pa",
        markers=markers(params))


def check(result: Result) -> Result:
    """The FEM readouts against :func:`exact` at ``result.params``: errors and verdict set."""
    return evaluate(result, exact(result.params, result.loads))
