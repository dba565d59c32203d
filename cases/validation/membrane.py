"""Membrane (skin) on a triangle strip in 3D: uniaxial and equibiaxial stretch and compression.

What it checks
--------------
A flat strip ``[0, L] × [0, W]`` of P1 triangles in the plane ``z = 0`` (nodes jittered in the
plane; each triangle has its own rest frame, so ``F`` is 3×2 in that frame), the membrane basis of
:func:`skinsim.mapping.surface_basis`, solved with Newton through the real forms
(:func:`.specimen.solve_equilibrium`). Every ``z`` is held at 0: the flat state is an equilibrium by
symmetry, and a membrane has no bending stiffness, so in compression its out-of-plane tangent is
negative (the sheet would wrinkle) and the in-plane problem is the one with a closed form.

- ``loading="uniaxial"``: rollers ``x1 = 0`` on ``X1 = 0``, ``x1 = s L`` on ``X1 = L``,
  ``x2 = 0`` on ``X2 = 0``; the edge ``X2 = W`` is free. Readouts ``P11`` (reaction on ``X1 = L``
  over the rest width ``W``, N/m), ``t`` (mean ``x2 / W`` on ``X2 = W``), ``F`` and ``P``.
- ``loading="equibiaxial"``: also ``x2 = s W`` on ``X2 = W``. Readouts ``P11``, ``P22`` (reaction on
  ``X2 = W`` over ``L``), ``F``, ``P``.

``F`` and ``P`` at the quadrature points are rotated from each triangle's rest frame ``R = [e1 e2]``
to the global axes (``F Rᵀ``, ``P Rᵀ``) before the comparison.

The maths
---------
Two stretches, ``J = σ1 σ2`` (area ratio), ``ψ1 = f'(σ1) + g'(J) σ2``, ``ψ2 = f'(σ2) + g'(J) σ1``,
with the co-rotated ``f'(σ) = 2μ(σ − 1) + μb sign(σ − 1) h'(|σ − 1| − εc)`` and
``g'(J) = λ(J − 1) + κb sign(J − 1) h'(|J − 1| − jc)`` (plane-stress ``μ, λ`` times the thickness).

- Uniaxial: ``σ = (s, t)``, ``t`` the root of ``ψ2(s, t) = 0``; with ``λ = κb = 0`` that is
  ``t = 1`` and ``P11 = 2μ e + μb sign(e) h'(|e| − εc)``. In general ``P11 = ψ1(s, t)``, and
  ``P = diag(P11, 0)``.
- Equibiaxial: ``σ = (s, s)``, ``J = s²``: ``P11 = P22 = f'(s) + s g'(s²)``.

Symbols
-------
==========  ============================================================  =====
``s``       imposed stretch (the load); ``e = s − 1``                       1
``t``       lateral stretch (uniaxial)                                      1
``J``       area ratio ``σ1 σ2``                                            1
``μ, λ``    membrane Lamé parameters (plane stress × thickness)             N/m
``μb, κb``  stiff-phase moduli                                              N/m
``εc, jc``  stretch and area thresholds; ``w`` the transition width         1
``P11``     first Piola–Kirchhoff membrane stress (force / rest length)     N/m
==========  ============================================================  =====

Importing this module runs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from skinsim.validation import Result, evaluate

from .specimen import (
    MaterialParams,
    lateral_stretch,
    perturb,
    point_fields,
    principal_stresses,
    rest_frames,
    run_sweep,
    sampled_markers,
    solve_equilibrium,
    stretch_slope,
    strip,
)

__all__ = ["Params", "build", "exact", "run", "check"]

LOADINGS = ("uniaxial", "equibiaxial")


@dataclass(frozen=True)
class Params(MaterialParams):
    """Membrane strip under uniaxial or equibiaxial stretch (material fields in N/m).

    Attributes
    ----------
    loading : str
        ``"uniaxial"`` or ``"equibiaxial"``.
    stretch_min, stretch_max : float
        Range of the imposed stretch ``s``.
    points : int
        Load steps.
    length, width : float
        Strip size ``L × W``, m.
    nx, ny : int
        Rectangles along and across (two triangles each).
    jitter : float
        In-plane node jitter, fraction of the grid spacing.
    seed : int
        Seed of the jitter.
    tolerance : float
        Pass threshold on the maximum relative error.
    """

    material: str = "MembraneBiphasic"
    mu: float = 10.0
    loading: str = "uniaxial"
    stretch_min: float = 0.6
    stretch_max: float = 1.5
    points: int = 25
    length: float = 1.0
    width: float = 0.5
    nx: int = 4
    ny: int = 2
    jitter: float = 0.2
    seed: int = 0
    tolerance: float = 1e-8

    def __post_init__(self):
        if self.loading not in LOADINGS:
            raise ValueError(f"membrane.Params: loading must be one of {LOADINGS}, got {self.loading!r}")


def build(params: Params):
    """The specimen: a jittered strip with the membrane material (:func:`.specimen.strip`)."""
    return strip(params.model(), params.length, params.width, params.nx, params.ny, params.jitter, params.seed)


def exact(params: Params, s) -> dict:
    """Closed form at the stretches ``s`` (n,): ``P11`` (and ``t`` or ``P22``), ``F`` and ``P``
    (n, 3, 2), ``J``, the principal stretches ``sigma`` (2, n)."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    n = s.size
    out = {}
    if params.loading == "uniaxial":
        if params.lam == 0.0 and params.kappa_b == 0.0:
            t = np.ones_like(s)
            P11 = stretch_slope(params, s)  # 2μ e + μb sign(e) h'(|e| − εc)
        else:
            t = lateral_stretch(lambda s, t: principal_stresses(params, s, t)[1], s)
            P11 = principal_stresses(params, s, t)[0]
        P22 = np.zeros_like(s)
        out["t"] = t
    else:
        t = s
        P11 = P22 = principal_stresses(params, s, s)[0]
        out["P22"] = P22
    F = np.zeros((n, 3, 2))
    F[:, 0, 0], F[:, 1, 1] = s, t
    P = np.zeros((n, 3, 2))
    P[:, 0, 0], P[:, 1, 1] = P11, P22
    out.update({"P11": P11, "F": F, "P": P, "J": s * t, "sigma": np.stack([s, t])})
    return out


def _solve(specimen, s, previous, loading):
    L, W = specimen.size
    constraints = [("all", 2), ("x0", 0), ("x1", 0), ("y0", 1)]
    if loading == "equibiaxial":
        constraints.append(("y1", 1))
    fixed = specimen.fixed(*constraints)
    # predictor: the previous state stretched to the new load, then perturbed
    if previous is None:
        x = specimen.X.copy()
    else:
        ratio = s * L / previous.x[0, specimen.faces["x1"]].mean()
        x = previous.x * np.array([[ratio], [ratio if loading == "equibiaxial" else 1.0], [1.0]])
    x[2] = 0.0
    x[0, specimen.faces["x0"]] = 0.0
    x[0, specimen.faces["x1"]] = s * L
    x[1, specimen.faces["y0"]] = 0.0
    if loading == "equibiaxial":
        x[1, specimen.faces["y1"]] = s * W
    x = perturb(x, fixed, specimen, s)
    return solve_equilibrium(specimen.basis, specimen.material, x, fixed, specimen.material.mu * W)


def _readouts(specimen, solutions, loading):
    L, W = specimen.size
    R = rest_frames(specimen)  # (2, 2, T)

    def global_axes(a):  # (3, 2, T, nqp) -> (3, 2, T·nqp)
        return np.einsum("iKtq,JKt->iJtq", a, R).reshape(3, 2, -1)

    out = {
        "P11": np.array([specimen.reaction(u, "x1", 0) / W for u in solutions]),
        **point_fields(solutions, global_axes),
    }
    if loading == "uniaxial":
        out["t"] = np.array([u.x[1, specimen.faces["y1"]].mean() / W for u in solutions])
    else:
        out["P22"] = np.array([specimen.reaction(u, "y1", 1) / L for u in solutions])
    return out


def markers(params: Params):
    """Loads ``s`` where a stretch crosses ``εc, εc + w`` and the area ratio ``jc, jc + w``."""
    return sampled_markers(params, exact, params.stretch_min, params.stretch_max)


def run(params: Params = Params(), name: str = "membrane", title: str = "") -> Result:
    """Solve the stretch sweep through the membrane forms, read the stress back, check it."""
    loading = params.loading
    return run_sweep(
        params,
        build(params),
        np.linspace(params.stretch_min, params.stretch_max, params.points),
        1.0,
        partial(_solve, loading=loading),
        partial(_readouts, loading=loading),
        check,
        name=name,
        title=title or f"membrane {loading} stretch, {params.material}",
        load_label=f"imposed stretch s ({loading})",
        plot=("P11",) if loading == "uniaxial" else ("P11", "P22"),
        stress_unit="N/m",
        markers=markers(params),
    )


def check(result: Result) -> Result:
    """The FEM readouts against :func:`exact` at ``result.params``: errors and verdict set."""
    return evaluate(result, exact(result.params, result.loads))
