"""Rest-state retargeting: the rest shapes of flesh tets and skin triangles follow the animation.

docs/design.md 2.4 (flesh) and 2.5 (skin), step 3 of the hybrid integrator. The elastic forces then measure
only the deviation from the animated shape, so secondary motion is a free oscillation about a moving rest
state instead of being bled off by goal springs.

Flesh (:func:`retarget_tets`): with the animated edge matrix ``Ds_anim`` and the original rest ``Dm0``,
``F_a = Ds_anim Dm0^-1 = R_a S_a`` (polar); the target rest is the animated shape with its rotation removed,
``Dm* = S_a Dm0``, and the rest is blended toward it, ``Dm <- Dm + alpha (Dm* - Dm)`` with
``alpha = 1 - exp(-dt / tau)`` (:func:`alpha_from_tau`). Starting from ``Dm = Dm0`` every rest stays of the
form ``S Dm0`` with ``S`` symmetric positive definite (a convex combination of such), hence rotation-free
with ``det Dm > 0``. Where the animated shape is inverted (``det F_a < 0``) the polar stretch is
indefinite and ``S_a Dm0`` would be an inverted rest; the target stretch is then the positive square root
of the animated *metric*, ``sqrt(F_a^T F_a)`` (the stretch of the animated shape's mirror image: same edge
lengths and angles), which equals ``S_a`` wherever the animation is not inverted. Principal stretches of
the target are floored at ``min_stretch`` so that a flat or collapsed animated tet still gives an
invertible rest.

Energy guard (:func:`limit_retarget_energy`): a retarget step must not inject elastic energy beyond what
the caller budgets for it (the work the animation does; zero when the animation is held still). Per
element, a step that would add more is scaled back by bisection on the blend factor.

Skin (:func:`target_metric`, :func:`retarget_metric`, :func:`dm_from_metric`): a triangle's rest is kept as
its metric ``G = Dm^T Dm`` (2x2), blended toward the metric of the triangle that its three bound points form
on the target, and ``Dm`` is rebuilt rotation-free as the upper-triangular Cholesky factor of ``G``.

Layout: matrix indices lead, elements trail: ``Dm`` is ``(3, 3, E)`` for tets and ``(2, 2, T)`` for
triangles (docs/design.md / docs/architecture.md). Everything is vectorized over elements. Lengths in m.
Functions of arrays only: this module touches no model, state, mesh or mapping (the models call it and
hand the new rest matrices to the rest mapping). The polar stretch is taken from numpy's SVD directly:
only its positive factor ``V |Sigma| V^T`` is needed, which needs no sign fix.

The time loop's paths are compiled (:mod:`skinsim._retarget_kernels`, split over the assembler's
threads): :func:`retarget_tets_from_positions` for the flesh, :func:`retarget_metric_from_points` for the
skin, each one pass per element, equal to the numpy functions to round-off. The animated targets are
computed every substep (interpolating them over a frame misses the tolerance: docs/design.md 2.4).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "alpha_from_tau",
    "retarget_tets",
    "limit_retarget_energy",
    "metric",
    "target_metric",
    "retarget_metric",
    "dm_from_metric",
    "retarget_metric_from_points",
]


def _lead(A):
    """(d, d, ...) -> (..., d, d) for numpy's batched linear algebra."""
    return np.moveaxis(np.moveaxis(A, 0, -1), 0, -1)


def _trail(A):
    """(..., d, d) -> (d, d, ...)."""
    return np.moveaxis(np.moveaxis(A, -1, 0), -1, 0)


def _alpha(alpha, count, name="alpha"):
    alpha = np.asarray(alpha, dtype=float)
    if alpha.ndim not in (0, 1) or (alpha.ndim == 1 and alpha.shape[0] != count):
        raise ValueError(f"{name} must be a scalar or per element ({count},), got shape {alpha.shape}")
    if np.any(~np.isfinite(alpha) | (alpha < 0.0) | (alpha > 1.0)):
        raise ValueError(f"{name} must lie in [0, 1]")
    return alpha


def alpha_from_tau(dt, tau):
    """Blend factor of one retarget step: ``alpha = 1 - exp(-dt / tau)``.

    ``tau = 0`` retargets at once (``alpha = 1``); ``tau = inf`` never (``alpha = 0``).

    Parameters
    ----------
    dt : float
        Step (s), > 0.
    tau : scalar or array float
        Time constant(s) (s), in [0, inf]; per-element arrays give per-element factors.
    """
    tau = np.asarray(tau, dtype=float)
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"alpha_from_tau: dt must be positive and finite, got {dt}")
    if np.any(np.isnan(tau) | (tau < 0.0)):
        raise ValueError("alpha_from_tau: tau must be in [0, inf] (s)")
    with np.errstate(divide="ignore"):
        alpha = -np.expm1(-dt / tau)
    return alpha[()] if alpha.ndim == 0 else alpha


def _stretch_target(F, min_stretch):
    """Positive stretch ``sqrt(F^T F)`` of each ``(..., 3, 3)`` F, principal values floored."""
    _, sigma, Vt = np.linalg.svd(F)
    sigma = np.maximum(sigma, min_stretch)
    return np.einsum("...ki,...k,...kj->...ij", Vt, sigma, Vt)


def retarget_tets(Dm, Dm0, Ds_anim, alpha, min_stretch=1e-3, return_target=False):
    """One retarget step of tet rest matrices toward the rotation-free animated shape.

    ``F_a = Ds_anim Dm0^-1``, target stretch ``S* = sqrt(F_a^T F_a)`` (the polar stretch ``S_a`` when
    ``det F_a > 0``), ``Dm* = S* Dm0``, and ``Dm <- Dm + alpha (Dm* - Dm)``.

    Parameters
    ----------
    Dm : (3, 3, E) float
        Current rest edge matrices (m).
    Dm0 : (3, 3, E) float
        Original rest edge matrices (m), ``det > 0``.
    Ds_anim : (3, 3, E) float
        Edge matrices of the animated shape now (m).
    alpha : scalar or (E,) float in [0, 1]
        Blend factor (:func:`alpha_from_tau`).
    min_stretch : float
        Floor of the target's principal stretches (dimensionless): a collapsed animated tet gives a rest
        that thin, not a singular one.
    return_target : bool
        Also return the fully retargeted rest ``Dm* = S* Dm0`` (what ``alpha = 1`` blends to).

    Returns
    -------
    (3, 3, E) float
        The new rest matrices (and ``Dm*``, (3, 3, E), with ``return_target``). If ``Dm Dm0^-1`` is
        symmetric positive definite (true of every rest this function makes from ``Dm0``), so is the
        result's. For any other ``Dm`` whose plain blend would
        reach ``det <= 0`` (e.g. a rest carrying a large rotation), the blend is done on the positive
        stretches instead, so ``det Dm > 0`` always holds.
    """
    Dm = np.asarray(Dm, dtype=float)
    Dm0 = np.asarray(Dm0, dtype=float)
    Ds_anim = np.asarray(Ds_anim, dtype=float)
    if Dm.shape[:2] != (3, 3) or Dm0.shape != Dm.shape or Ds_anim.shape != Dm.shape:
        raise ValueError(
            f"retarget_tets: Dm, Dm0, Ds_anim must all be (3, 3, E); got {Dm.shape}, {Dm0.shape}, {Ds_anim.shape}"
        )
    E = Dm.shape[2]
    alpha = _alpha(alpha, E)
    if not min_stretch > 0.0:
        raise ValueError(f"retarget_tets: min_stretch must be > 0, got {min_stretch}")
    Dm0_l = _lead(Dm0)
    Dm0_inv = np.linalg.inv(Dm0_l)
    F_a = _lead(Ds_anim) @ Dm0_inv
    target = _trail(_stretch_target(F_a, min_stretch) @ Dm0_l)
    new = Dm + alpha * (target - Dm)
    det_new = np.linalg.det(_lead(new))
    bad = ~(det_new > 0.0)
    if np.any(bad):
        # Blend the positive stretches (SPD + SPD stays SPD) where the plain blend would invert.
        idx = np.flatnonzero(bad)
        S_now = _stretch_target(_lead(Dm[:, :, idx]) @ Dm0_inv[idx], min_stretch)
        S_tgt = _lead(target[:, :, idx]) @ Dm0_inv[idx]
        a = alpha if alpha.ndim == 0 else alpha[idx, None, None]
        new[:, :, idx] = _trail((S_now + a * (S_tgt - S_now)) @ Dm0_l[idx])
    return (new, target) if return_target else new


def limit_retarget_energy(energy_fn, Dm_old, Dm_new, budget, iterations=12, energy_old=None):
    """Scale back, per element, retarget steps that would add more elastic energy than budgeted.

    The step of element ``e`` is ``Dm_old + beta_e (Dm_new - Dm_old)``; ``beta_e = 1`` where
    ``E_e(Dm_new) - E_e(Dm_old) <= budget_e``, otherwise the largest ``beta`` found by ``iterations``
    bisection steps on ``[0, 1]`` with an energy increase within budget (``beta = 0``, no step, always
    qualifies). Cheap: two energy evaluations for all elements (one if ``energy_old`` is given), then
    ``iterations`` evaluations on the offending elements only (not on those whose ``energy_old`` is
    NaN, which no step can satisfy: their ``beta`` is 0).

    Parameters
    ----------
    energy_fn : callable ``(Dm (d, d, m), elements (m,) int) -> (m,) float``
        Elastic energy (J) of the listed elements with the given rest matrices, at the current positions,
        e.g. ``lambda Dm, e: V0(Dm) * material.energy(Ds[:, :, e] @ inv(Dm))``. Non-finite energies
        count as over budget.
    Dm_old, Dm_new : (d, d, E) float
        Rest matrices before and after the retarget step (m).
    budget : scalar or (E,) float, >= 0
        Energy each element's step may add (J): the work the animation does on it; ``0`` makes the
        retargeting energy non-increasing.
    iterations : int
        Bisection steps (the step is resolved to ``2**-iterations``).
    energy_old : (E,) float, optional
        ``energy_fn(Dm_old, all elements)`` if already known.

    Returns
    -------
    Dm : (d, d, E) float
        The limited rest matrices.
    beta : (E,) float
        The fraction of each element's step that was kept, in [0, 1].
    """
    Dm_old = np.asarray(Dm_old, dtype=float)
    Dm_new = np.asarray(Dm_new, dtype=float)
    if Dm_old.shape != Dm_new.shape or Dm_old.ndim != 3:
        raise ValueError(
            f"limit_retarget_energy: Dm_old and Dm_new must be (d, d, E) of equal shape, "
            f"got {Dm_old.shape} and {Dm_new.shape}"
        )
    E = Dm_old.shape[2]
    budget = np.broadcast_to(np.asarray(budget, dtype=float), (E,))
    if np.any(~(budget >= 0.0)):
        raise ValueError("limit_retarget_energy: budget must be >= 0 (J)")
    every = np.arange(E)
    e_old = energy_fn(Dm_old, every) if energy_old is None else np.asarray(energy_old, dtype=float)
    e_new = energy_fn(Dm_new, every)
    beta = np.ones(E)
    over = np.flatnonzero(~(e_new - e_old <= budget))
    if over.size == 0:
        return Dm_new.copy(), beta
    Dm = Dm_new.copy()
    # An offender whose energy before the step is NaN fails every comparison: its step is 0 without
    # bisecting. The others all bracket to the end (each halving keeps a non-empty interval), so the
    # bisection evaluates exactly those.
    stuck = np.isnan(e_old[over])
    if stuck.any():
        beta[over[stuck]] = 0.0
        Dm[:, :, over[stuck]] = Dm_old[:, :, over[stuck]]
        over = over[~stuck]
        if over.size == 0:
            return Dm, beta
    base = Dm_old[:, :, over]
    step = Dm_new[:, :, over] - base
    e_old_over, budget_over = e_old[over], budget[over]
    lo = np.zeros(over.size)
    hi = np.ones(over.size)
    for _ in range(int(iterations)):
        mid = 0.5 * (lo + hi)
        e_mid = energy_fn(base + mid * step, over)
        ok = e_mid - e_old_over <= budget_over
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    beta[over] = lo
    Dm[:, :, over] = base + lo * step
    return Dm, beta


def metric(Dm):
    """Metric ``G = Dm^T Dm`` of edge matrices ``(k, d, ...)`` -> ``(d, d, ...)`` (m^2)."""
    Dm = np.asarray(Dm, dtype=float)
    return np.einsum("ki...,kj...->ij...", Dm, Dm)


def target_metric(corner_points):
    """Metric of the triangles formed by bound points on the target.

    Parameters
    ----------
    corner_points : (3, 3, T) float
        ``[coordinate, corner, triangle]``: the target points bound to each skin triangle's three
        vertices (m), e.g. ``bound_points[:, skin_triangles]`` for bound points ``(3, n_skin)``.

    Returns
    -------
    (2, 2, T) float
        ``G* = E^T E`` with ``E = [p1 - p0, p2 - p0]`` (m^2).
    """
    corner_points = np.asarray(corner_points, dtype=float)
    if corner_points.ndim != 3 or corner_points.shape[:2] != (3, 3):
        raise ValueError(f"target_metric: corner_points must be (3, 3, T), got {corner_points.shape}")
    edges = corner_points[:, 1:, :] - corner_points[:, :1, :]  # (3, 2, T)
    return metric(edges)


def retarget_metric(G, G_target, alpha):
    """One retarget step of skin metrics: ``G <- G + alpha (G* - G)`` (a convex blend: stays SPD).

    Parameters
    ----------
    G, G_target : (2, 2, T) float
        Current and target metrics (m^2).
    alpha : scalar or (T,) float in [0, 1]
    """
    G = np.asarray(G, dtype=float)
    G_target = np.asarray(G_target, dtype=float)
    if G.shape != G_target.shape or G.shape[:2] != (2, 2):
        raise ValueError(f"retarget_metric: G and G_target must be (2, 2, T), got {G.shape}, {G_target.shape}")
    alpha = _alpha(alpha, G.shape[2])
    return G + alpha * (G_target - G)


def dm_from_metric(G, floor=1e-4):
    """Rotation-free rest matrix from a metric: the upper-triangular Cholesky factor, closed form.

    ``Dm = [[sqrt(G11), G12 / sqrt(G11)], [0, sqrt(G22 - G12^2 / G11)]]``, so ``Dm^T Dm = G``: the first
    rest edge lies along the local x axis.

    Parameters
    ----------
    G : (2, 2, T) float
        Metrics (m^2), symmetric (the mean of the off-diagonal entries is used).
    floor : float
        Near-degenerate metrics are clamped: each pivot (the length of edge 1, and the height of the
        triangle over edge 1) is at least ``floor`` times the triangle's rms edge length
        ``sqrt(tr G / 2)``. Where no clamp is active the factor is exact.

    Returns
    -------
    (2, 2, T) float
        Upper-triangular ``Dm`` with a positive diagonal (m).
    """
    G = np.asarray(G, dtype=float)
    if G.ndim != 3 or G.shape[:2] != (2, 2):
        raise ValueError(f"dm_from_metric: G must be (2, 2, T), got {G.shape}")
    g11, g22 = G[0, 0], G[1, 1]
    g12 = 0.5 * (G[0, 1] + G[1, 0])
    scale2 = 0.5 * (g11 + g22)
    bad = ~(np.isfinite(scale2) & (scale2 > 0.0))
    if np.any(bad):
        raise ValueError(
            f"dm_from_metric: metrics of triangles {np.flatnonzero(bad)[:20].tolist()} are zero or not finite"
        )
    min2 = floor * floor * scale2
    g11 = np.maximum(g11, min2)
    d11 = np.sqrt(g11)
    d12 = g12 / d11
    d22 = np.sqrt(np.maximum(g22 - d12 * d12, min2))
    Dm = np.zeros_like(G)
    Dm[0, 0] = d11
    Dm[0, 1] = d12
    Dm[1, 1] = d22
    return Dm


# -- compiled path for the time loop -------------------------------------------------------------

try:  # numba is the approved accelerator; without it the numpy path above is used
    from . import _retarget_kernels
except ImportError:  # pragma: no cover - exercised only where numba is absent
    _retarget_kernels = None  # type: ignore[assignment]


#: The relative margin of the τ = 0 retarget's sufficient test (:func:`direct_bounds`): far above its
#: round-off, so where it passes the exact test passes too (where it does not, the exact test decides).
DIRECT_BOUND_MARGIN = 1e-6


def direct_bounds(Dm0):
    """Per tet ``(1 / det Dm0, |Dm0⁻¹|₂² (1 + DIRECT_BOUND_MARGIN))``, (2, E): what the compiled τ = 0
    retarget tests first (``_retarget_kernels.direct_pass``), computed once per model from the rest
    ``Dm0`` (3, 3, E)."""
    D = np.moveaxis(np.asarray(Dm0, dtype=float), -1, 0)
    inv_norm2 = 1.0 / np.linalg.svd(D, compute_uv=False)[:, -1] ** 2  # |Dm0⁻¹|₂ = 1 / σ_min(Dm0)
    return np.ascontiguousarray(np.vstack([1.0 / np.linalg.det(D), inv_norm2 * (1.0 + DIRECT_BOUND_MARGIN)]))


def retarget_tets_from_positions(
    Dm, Dm0, Dm0_inv, x_anim, tets, alpha, min_stretch=1e-3, return_target=False, direct=False, direct_bound=None
):
    """:func:`retarget_tets` with the animated edge matrices taken from node positions, compiled.

    The time loop's path: one fused pass per tet (animated edges, ``F_a``, its positive stretch, the
    blend) with no temporaries, split over the assembler's threads. ``Dm0_inv`` (3, 3, E) is ``Dm0⁻¹``,
    computed once per model;
    ``x_anim`` (3, N) the animated node positions, m; ``tets`` (4, E). Elements whose plain blend would
    invert (a rest not made by this function) fall back to :func:`retarget_tets`. Without numba it is
    :func:`retarget_tets` on the edge matrices of ``x_anim``. ``return_target``: also return the fully
    retargeted rest ``Dm*`` (3, 3, E), from the same pass.

    ``direct`` (bool, or (E,) bool; only where ``alpha = 1``, τ = 0): the new rest of those tets is the
    animated edge matrix ``Ds_anim = R_a S_a Dm0`` itself rather than its rotation-free ``S_a Dm0``. The
    two differ by the rotation ``R_a`` alone: with ``F = Ds Dm⁻¹``, ``F' = Ds Ds_anim⁻¹ = F R_aᵀ``, and
    for an isotropic material (every one here) ``ψ(F R_aᵀ) = ψ(F)`` and ``P(F R_aᵀ) = P(F) R_aᵀ``, so
    the nodal forces ``−V₀ P Dm⁻ᵀ``, the energy, the stretches, the wave moduli, the strain rate and
    the heights are the same to round-off. No eigen-solve is needed: the retarget of an at-once tet
    becomes a gather. It is taken only where the animated tet is not inverted and
    ``2 det F_a / |F_a|²`` (a lower bound of its smallest principal stretch) is at least
    ``min_stretch``; elsewhere the floor or the mirror image of the design applies as without it.
    Such a rest is not rotation-free, so it must not be blended partially later (τ > 0 tets are
    never direct). Without numba ``direct`` is ignored (the rotation-free rest: the same physics).
    ``direct_bound``: :func:`direct_bounds` of ``Dm0``, which lets the all-direct pass test most tets
    from two numbers each instead of ``Dm0⁻¹``'s nine (the same result; ``None``: the nine).
    """
    E = Dm.shape[2]
    alpha = np.atleast_1d(_alpha(alpha, E)).astype(float)
    direct = np.atleast_1d(np.asarray(direct, dtype=np.bool_))
    if direct.shape not in ((1,), (E,)):
        raise ValueError(f"direct must be a bool or per element ({E},), got shape {direct.shape}")
    if np.any(direct & (alpha != 1.0)):
        raise ValueError("direct tets must retarget at once (alpha = 1)")
    if _retarget_kernels is None:
        from .mapping import rest_matrices_tet

        return retarget_tets(
            Dm,
            Dm0,
            rest_matrices_tet(x_anim, tets),
            alpha if alpha.size > 1 else alpha[0],
            min_stretch,
            return_target=return_target,
        )
    if direct.shape == (1,) and direct[0]:  # every tet at once (α = 1 checked above): a gather
        out, taken = np.empty_like(Dm), np.empty(E, dtype=np.bool_)
        x_c = np.ascontiguousarray(x_anim)
        bound = np.zeros((2, 0)) if direct_bound is None else np.ascontiguousarray(direct_bound, dtype=float)
        if bound.shape not in ((2, 0), (2, E)):
            raise ValueError(f"direct_bound must be (2, {E}) (retarget.direct_bounds), got {bound.shape}")
        args = (x_c, tets, Dm0_inv, bound, float(min_stretch), out, taken)
        _run_slabs(_retarget_kernels.direct_pass, args, E)
        if not taken.all():  # inverted or collapsed animated tets: the rotation-free target of the design
            from .mapping import rest_matrices_tet

            idx = np.flatnonzero(~taken)
            out[:, :, idx] = retarget_tets(
                Dm[:, :, idx], Dm0[:, :, idx], rest_matrices_tet(x_c, tets[:, idx]), 1.0, min_stretch
            )
        return (out, out.copy()) if return_target else out
    out = np.empty_like(Dm)
    bad = np.zeros(E, dtype=np.bool_)
    target = np.empty((3, 3, E if return_target else 0))
    args = (
        np.ascontiguousarray(Dm),
        Dm0,
        Dm0_inv,
        np.ascontiguousarray(x_anim),
        tets,
        alpha,
        direct,
        float(min_stretch),
        out,
        bad,
        target,
        bool(return_target),
    )
    _run_slabs(_retarget_kernels.retarget_pass, args, E, align=_retarget_kernels.CHUNK)
    if bad.any():
        from .mapping import rest_matrices_tet

        idx = np.flatnonzero(bad)
        a = alpha if alpha.size == 1 else alpha[idx]
        out[:, :, idx] = retarget_tets(
            Dm[:, :, idx],
            Dm0[:, :, idx],
            rest_matrices_tet(x_anim, tets[:, idx]),
            a[0] if a.size == 1 else a,
            min_stretch,
        )
    return (out, target) if return_target else out


def _run_slabs(kernel, args, count, align=1):
    """``kernel(*args, lo, hi)`` over disjoint element ranges on the assembler's threads
    (:func:`skinsim.assembly.parallel.run_slabs`); the results."""
    from .assembly import parallel

    return parallel.run_slabs(lambda lo, hi: kernel(*args, lo, hi), count, align=align)


def retarget_metric_from_points(Dm, points, triangles, alpha, floor=1e-4):
    """One skin retarget step from the bound target points, compiled: :func:`dm_from_metric` of
    :func:`retarget_metric` of ``metric(Dm)`` toward :func:`target_metric` of ``points[:, triangles]``.

    The time loop's path: one pass per triangle (the rest's metric, the target's, the blend, the
    Cholesky factor) with no temporaries, split over the assembler's threads; without numba the numpy
    functions above. Equal to them to round-off.

    Parameters
    ----------
    Dm : (2, 2, T) float
        Current rest matrices (m).
    points : (3, n) float
        Target points the triangles' corners are bound to (m).
    triangles : (3, T) int
        Corner indices into ``points``.
    alpha : scalar or (T,) float in [0, 1]
    floor : float
        As :func:`dm_from_metric`.
    """
    Dm = np.ascontiguousarray(Dm, dtype=float)
    if Dm.ndim != 3 or Dm.shape[:2] != (2, 2) or np.shape(triangles) != (3, Dm.shape[2]):
        raise ValueError(
            f"retarget_metric_from_points: Dm must be (2, 2, T) and triangles (3, T), "
            f"got {Dm.shape} and {np.shape(triangles)}"
        )
    T = Dm.shape[2]
    alpha = np.atleast_1d(_alpha(alpha, T)).astype(float)
    if _retarget_kernels is None:
        G_target = target_metric(np.take(points, triangles, axis=1))
        return dm_from_metric(retarget_metric(metric(Dm), G_target, alpha if alpha.size > 1 else alpha[0]), floor)
    out = np.empty_like(Dm)
    args = (Dm, np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(triangles), alpha, float(floor), out)
    if sum(_run_slabs(_retarget_kernels.metric_retarget_pass, args, T)):
        G_target = target_metric(np.take(points, triangles, axis=1))
        dm_from_metric(retarget_metric(metric(Dm), G_target, alpha if alpha.size > 1 else alpha[0]), floor)  # raises
        raise ValueError("retarget_metric_from_points: a metric is zero or not finite")  # pragma: no cover
    return out
