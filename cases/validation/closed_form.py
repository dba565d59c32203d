"""The closed forms of the analytic validation cases: principal stresses, the lateral stretch of
uniaxial stress, and where a loading crosses the stiff-phase thresholds (the charts' markers).

:func:`principal_stresses` gives ``ψi = ∂Ψ/∂σi`` written out again from the energies of
docs/design.md 2.2 (deliberately **not** calling :mod:`skinsim.materials`, whose code is what is
being checked); :func:`lateral_stretch` the root of ``∂Ψ/∂σ2 = 0`` that uniaxial stress needs
(bisection, to round-off); :func:`threshold_markers` where the loading crosses ``εc``, ``εc + w``,
``jc``, ``jc + w``, and :func:`sampled_markers` the same on a dense sampling of a case's closed form.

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

import numpy as np

from .material import STABLE_NEO_HOOKEAN, MaterialParams

__all__ = [
    "hinge_slope",
    "stretch_slope",
    "volume_slope",
    "principal_stresses",
    "lateral_stretch",
    "threshold_markers",
    "sampled_markers",
]


def hinge_slope(d, w):
    """``h'(d) = 0 | d²/w | 2d − w`` on ``d ≤ 0 | 0 < d ≤ w | d > w`` (docs/design.md 2.2)."""
    d = np.maximum(np.asarray(d, dtype=float), 0.0)
    return np.where(d <= w, d * d / w, 2.0 * d - w)


def stretch_slope(p: MaterialParams, s):
    """``f'(σ)``: soft phase plus stiff phase of one principal stretch."""
    s = np.asarray(s, dtype=float)
    if p.material in STABLE_NEO_HOOKEAN:
        soft = p.mu * s  # d/dσ  μ/2 (σ² − 1)
    else:
        soft = 2.0 * p.mu * (s - 1.0)  # d/dσ  μ (σ − 1)²
    e = s - 1.0
    return soft + p.mu_b * np.sign(e) * hinge_slope(np.abs(e) - p.stretch_threshold, p.transition_width)


def volume_slope(p: MaterialParams, J):
    """``g'(J)``: soft phase plus stiff phase of the volume (area) ratio."""
    J = np.asarray(J, dtype=float)
    if p.material in STABLE_NEO_HOOKEAN:
        # λ'(J − α), λ' = λ + μ, α = 1 + μ/λ': λ'(J − 1) − μ
        soft = (p.lam + p.mu) * (J - 1.0) - p.mu
    else:
        soft = p.lam * (J - 1.0)
    e = J - 1.0
    return soft + p.kappa_b * np.sign(e) * hinge_slope(np.abs(e) - p.volume_threshold, p.transition_width)


def principal_stresses(p: MaterialParams, *sigma):
    """Closed-form ``ψi = f'(σi) + g'(J) Π_{j≠i} σj`` for the stretches ``sigma`` (2 or 3 arrays).

    Soft phases: co-rotated ``f' = 2μ(σ − 1)``, ``g' = λ(J − 1)``; Stable Neo-Hookean ``f' = μσ``,
    ``g' = λ'(J − α) = (λ + μ)(J − 1) − μ``. Stiff phase: ``+ μb sign(σ − 1) h'(|σ − 1| − εc)`` and
    ``+ κb sign(J − 1) h'(|J − 1| − jc)``.
    """
    stretches = [np.asarray(s, dtype=float) for s in sigma]
    J = np.prod(np.broadcast_arrays(*stretches), axis=0)
    dg = volume_slope(p, J)
    out = []
    for i, s in enumerate(stretches):
        others = np.ones_like(J)
        for j, t in enumerate(stretches):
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
    unique: list[tuple[str, float]] = []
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
