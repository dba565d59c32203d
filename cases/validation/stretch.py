"""Uniaxial stress of a tet block: stretch and compression across the stiff-phase thresholds.

What it checks
--------------
A block ``[0, Lx] × [0, Ly] × [0, Lz]`` of P1 tets (nodes jittered, so the mesh is irregular) is
pulled or pushed along ``e1`` by rollers: ``x1 = 0`` on the face ``X1 = 0``, ``x1 = s Lx`` on
``X1 = Lx``, ``x2 = 0`` on ``X2 = 0`` and ``x3 = 0`` on ``X3 = 0`` (which also removes the rigid
motions). The faces ``X2 = Ly`` and ``X3 = Lz`` and the in-plane motion of every face are free:
traction-free lateral faces. The static equilibrium ``∂E/∂x = 0`` of the free dofs is solved with
Newton (:func:`.specimen.solve_equilibrium`: the real ``assemble_force`` / ``assemble_tangent``
on the rest-mapped basis), stepping out from the rest state. The exact solution is the homogeneous
``F = diag(s, t, t)``; the readouts are

- ``P11``: the resultant reaction on ``X1 = Lx`` over its rest area ``Ly Lz``; ``P11_x0`` the same
  on the opposite face (minus its reaction: the block is in equilibrium);
- ``t``: the lateral stretch, mean of ``x2/Ly`` over the face ``X2 = Ly`` and ``x3/Lz`` over
  ``X3 = Lz``;
- ``F``, ``P``: the deformation gradient and first Piola–Kirchhoff stress at every quadrature point,
  against ``diag(s, t, t)`` and ``diag(P11, 0, 0)`` (zero lateral traction inside as well).

The maths
---------
For a separable energy ``Ψ(σ) = Σ f(σi) + g(J)`` the principal stresses are
``ψi = f'(σi) + g'(J) Π_{j≠i} σj``. Uniaxial stress: ``σ = (s, t, t)`` with ``t`` the root of the
lateral equation ``ψ2(s, t, t) = f'(t) + g'(s t²) s t = 0``, then
``P11 = ψ1 = f'(s) + g'(s t²) t²``.

- Co-rotated family (``Biphasic``) with ``λ = κb = 0``: ``g ≡ 0``, so ``t = 1`` (since
  ``f'(1) = 0``) and ``P11 = 2μ e + μb sign(e) h'(|e| − εc)``, ``e = s − 1``: the slope rises from
  ``2μ`` to ``2(μ + μb)`` across ``εc < |e| < εc + w``.
- Otherwise ``t`` is found numerically to round-off (:func:`.specimen.lateral_stretch`).
- Stable Neo-Hookean with ``λ = 0`` is *not* laterally rigid: ``λ' = λ + μ = μ`` and ``α = 2``, so
  ``g'(J) = μ (J − 2)`` and the lateral equation ``μ t + μ (s t² − 2) s t = 0`` gives
  ``t = √(2s − 1) / s`` (defined for ``s > 1/2``; ``t = 1 − e²/2 + O(e³)``: Poisson 0 only at small
  strain). That closed form is used for ``StableNeoHookean`` with ``λ = 0``.

Symbols
-------
===========  ==============================================================  ======
``s``        imposed stretch ``x1 / X1`` (the load)                          1
``t``        lateral stretch ``σ2 = σ3``                                     1
``e``        ``s − 1``                                                        1
``J``        ``s t²``                                                        1
``μ, λ``     soft-phase Lamé parameters                                      Pa
``μb, κb``   stiff-phase moduli (``stiffening μ``, ``volume_stiffening λ``)   Pa
``εc, jc``   stretch and volume thresholds                                   1
``w``        transition width of the hinge ``h``, ``h'(d) = 0 | d²/w | 2d − w``  1
``P11``      first Piola–Kirchhoff stress along ``e1`` (force / rest area)   Pa
===========  ==============================================================  ======

Importing this module runs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skinsim.validation import Result, evaluate

from .specimen import (
    STABLE_NEO_HOOKEAN,
    StretchBlockParams,
    block_of,
    lateral_stretch,
    perturb,
    point_fields,
    principal_stresses,
    run_sweep,
    sampled_markers,
    solve_equilibrium,
    stretch_slope,
    stretched_along_e1,
)

__all__ = ["Params", "build", "exact", "run", "check"]


@dataclass(frozen=True)
class Params(StretchBlockParams):
    """Uniaxial stress of a jittered tet block (fields: :class:`.specimen.StretchBlockParams`)."""


def build(params: Params):
    """The specimen: a jittered block with the material under test (:func:`.specimen.block`)."""
    return block_of(params)


def exact(params: Params, s) -> dict:
    """Closed form at the stretches ``s`` (n,): ``t``, ``P11``, ``F`` and ``P`` (n, 3, 3), ``J``,
    the principal stretches ``sigma`` (3, n)."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    corotated = params.material not in STABLE_NEO_HOOKEAN
    if corotated and params.lam == 0.0 and params.kappa_b == 0.0:
        t = np.ones_like(s)
        P11 = stretch_slope(params, s)  # 2μ e + μb sign(e) h'(|e| − εc)
    else:
        if params.material == "StableNeoHookean" and params.lam == 0.0:
            t = np.sqrt(2.0 * s - 1.0) / s
        else:
            t = lateral_stretch(lambda s, t: principal_stresses(params, s, t, t)[1], s)
        P11 = principal_stresses(params, s, t, t)[0]
    n = s.size
    F = np.zeros((n, 3, 3))
    F[:, 0, 0], F[:, 1, 1], F[:, 2, 2] = s, t, t
    P = np.zeros((n, 3, 3))
    P[:, 0, 0] = P11
    return {"t": t, "P11": P11, "P11_x0": P11, "F": F, "P": P, "J": s * t * t, "sigma": np.stack([s, t, t])}


def _solve(specimen, s, previous):
    Lx, Ly, Lz = specimen.size
    fixed = specimen.fixed(("x0", 0), ("x1", 0), ("y0", 1), ("z0", 2))
    # predictor: the previous state stretched along e1 to the new load, randomly perturbed on the
    # free dofs (the lateral stretch and the homogeneity are left to Newton)
    x = stretched_along_e1(specimen, s, previous)
    x[1, specimen.faces["y0"]] = 0.0
    x[2, specimen.faces["z0"]] = 0.0
    x = perturb(x, fixed, specimen, s)
    mu = specimen.material.mu
    return solve_equilibrium(specimen.basis, specimen.material, x, fixed, mu * Ly * Lz)


def _readouts(specimen, solutions):
    Lx, Ly, Lz = specimen.size
    area = Ly * Lz
    return {
        "P11": np.array([specimen.reaction(u, "x1", 0) / area for u in solutions]),
        "P11_x0": np.array([-specimen.reaction(u, "x0", 0) / area for u in solutions]),
        "t": np.array(
            [
                0.5 * (u.x[1, specimen.faces["y1"]].mean() / Ly + u.x[2, specimen.faces["z1"]].mean() / Lz)
                for u in solutions
            ]
        ),
        **point_fields(solutions),
    }


def markers(params: Params):
    """Loads ``s`` where ``εc, εc + w`` (by ``s`` or ``t``) and ``jc, jc + w`` are crossed."""
    return sampled_markers(params, exact, params.stretch_min, params.stretch_max)


def run(params: Params = Params(), name: str = "uniaxial_stress", title: str = "") -> Result:
    """Solve the stretch sweep through the forms, read the stress back, and :func:`check` it."""
    return run_sweep(
        params,
        build(params),
        np.linspace(params.stretch_min, params.stretch_max, params.points),
        1.0,
        _solve,
        _readouts,
        check,
        name=name,
        title=title or f"uniaxial stress, {params.material}",
        load_label="imposed stretch s = x1 / X1",
        plot=("P11",),
        stress_unit="Pa",
        markers=markers(params),
    )


def check(result: Result) -> Result:
    """The FEM readouts against :func:`exact` at ``result.params``: errors and verdict set."""
    return evaluate(result, exact(result.params, result.loads))
