"""Rest-state retargeting: rotation-free targets, time constants, det > 0, metrics, the energy guard."""

import numpy as np
import pytest
from scipy.linalg import polar

from skinsim.retarget import (
    alpha_from_tau,
    dm_from_metric,
    limit_retarget_energy,
    metric,
    retarget_metric,
    retarget_tets,
    target_metric,
)


def lead(A):
    return np.moveaxis(A, -1, 0)


def trail(A):
    return np.moveaxis(A, 0, -1)


def random_rotations(rng, count):
    Q, R = np.linalg.qr(rng.normal(size=(count, 3, 3)))
    Q = Q * np.sign(np.diagonal(R, axis1=1, axis2=2))[:, None, :]
    Q[np.linalg.det(Q) < 0, :, 0] *= -1
    return Q


def deformation(rng, count):
    """F = R S: a random rotation R and an SPD stretch S with principal stretches in [0.5, 2]."""
    V = random_rotations(rng, count)
    S = V @ (rng.uniform(0.5, 2.0, (count, 3))[:, :, None] * np.swapaxes(V, 1, 2))
    return random_rotations(rng, count), S


def tets(count, seed=0):
    """Rest matrices Dm0 and an animated shape Ds = R S Dm0."""
    rng = np.random.default_rng(seed)
    Dm0 = trail(np.eye(3) + 0.2 * rng.normal(size=(count, 3, 3)))
    R, S = deformation(rng, count)
    return Dm0, trail(R @ S @ lead(Dm0)), R, S


def test_alpha_from_tau_limits_and_arrays():
    assert alpha_from_tau(0.01, 0.0) == 1.0
    assert alpha_from_tau(0.01, np.inf) == 0.0
    assert alpha_from_tau(0.01, 0.1) == pytest.approx(1 - np.exp(-0.1), rel=1e-15)
    np.testing.assert_allclose(alpha_from_tau(0.5, np.array([0.0, 1.0, np.inf])), [1.0, 1 - np.exp(-0.5), 0.0])
    with pytest.raises(ValueError, match="tau"):
        alpha_from_tau(0.01, -1.0)


def test_tau_zero_reproduces_the_rotation_free_animated_shape():
    Dm0, Ds, R, _ = tets(50)
    Dm = retarget_tets(Dm0, Dm0, Ds, alpha_from_tau(0.01, 0.0))
    F = lead(Ds) @ np.linalg.inv(lead(Dm))  # the animated shape against the new rest ...
    np.testing.assert_allclose(F, R, atol=1e-10)  # ... is a pure rotation: the polar R_a
    R_ref = np.array([polar(f)[0] for f in lead(Ds) @ np.linalg.inv(lead(Dm0))])
    np.testing.assert_allclose(F, R_ref, atol=1e-10)


def test_tau_infinite_changes_nothing():
    Dm0, Ds, _, _ = tets(20, seed=1)
    Dm = retarget_tets(Dm0, Dm0, Ds, 1.0)
    Dm_mid = Dm0 + 0.4 * (Dm - Dm0)
    np.testing.assert_array_equal(retarget_tets(Dm_mid, Dm0, Ds, alpha_from_tau(0.01, np.inf)), Dm_mid)


def test_retargeted_rest_is_rotation_free_with_positive_determinant():
    rng = np.random.default_rng(2)
    Dm0, _, _, _ = tets(40, seed=2)
    Dm = Dm0.copy()
    alpha = rng.uniform(0.05, 0.9, 40)  # per-element time constants
    for _ in range(10):  # a changing animation
        R, S = deformation(rng, 40)
        Dm = retarget_tets(Dm, Dm0, trail(R @ S @ lead(Dm0)), alpha)
        S = lead(Dm) @ np.linalg.inv(lead(Dm0))
        np.testing.assert_allclose(S, np.swapaxes(S, 1, 2), atol=1e-12)  # Dm Dm0^-1 symmetric
        assert np.all(np.linalg.eigvalsh(0.5 * (S + np.swapaxes(S, 1, 2))) > 0)  # ... and SPD
        assert np.all(np.linalg.det(lead(Dm)) > 0)


def test_repeated_retarget_converges_geometrically_to_the_target():
    Dm0, Ds, _, S = tets(10, seed=3)
    target = trail(S @ lead(Dm0))
    Dm, alpha = Dm0.copy(), 0.3
    for k in range(1, 30):
        Dm = retarget_tets(Dm, Dm0, Ds, alpha)
        np.testing.assert_allclose(Dm - target, (1 - alpha) ** k * (Dm0 - target), atol=1e-12)


def test_inverted_animation_keeps_det_positive_and_the_animated_metric():
    Dm0, Ds, _, _ = tets(30, seed=4)
    mirror = np.diag([1.0, 1.0, -1.0])
    Ds_inverted = trail(mirror @ lead(Ds))  # det F_a < 0: S_a indefinite
    for alpha in (0.3, 1.0):
        Dm = retarget_tets(Dm0, Dm0, Ds_inverted, alpha)
        assert np.all(np.linalg.det(lead(Dm)) > 0)
    # at alpha = 1 the rest has the animated shape's metric (edge lengths and angles)
    np.testing.assert_allclose(metric(Dm), metric(Ds_inverted), rtol=1e-10, atol=1e-12)


def test_collapsed_animation_gives_a_floored_invertible_rest():
    Dm0, Ds, _, _ = tets(5, seed=5)
    Ds_flat = Ds.copy()
    Ds_flat[2] = 0.0  # every animated tet flattened into z = 0
    Dm = retarget_tets(Dm0, Dm0, Ds_flat, 1.0, min_stretch=1e-3)
    S = lead(Dm) @ np.linalg.inv(lead(Dm0))
    assert np.all(np.linalg.eigvalsh(S) >= 1e-3 * (1 - 1e-9))
    assert np.all(np.linalg.det(lead(Dm)) > 0)


def test_blend_from_a_rotated_rest_never_inverts():
    # a rest that carries a 179 degree rotation: the plain blend toward S* Dm0 would cross det = 0
    Dm0, Ds, _, _ = tets(8, seed=6)
    c, s = np.cos(np.radians(179)), np.sin(np.radians(179))
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    Dm_rotated = trail(Rz @ lead(Dm0))
    target = retarget_tets(Dm0, Dm0, Ds, 1.0)
    plain_inverts = False
    for alpha in np.linspace(0.0, 1.0, 11):
        plain = Dm_rotated + alpha * (target - Dm_rotated)
        plain_inverts |= bool(np.any(np.linalg.det(lead(plain)) <= 0))
        Dm = retarget_tets(Dm_rotated, Dm0, Ds, alpha)
        assert np.all(np.linalg.det(lead(Dm)) > 0)
    assert plain_inverts  # the case the fallback is for did occur


# ------------------------------------------------------------------------------------------ skin


def random_metrics(count, seed=7):
    rng = np.random.default_rng(seed)
    edges = rng.normal(size=(3, 2, count))  # two edge vectors in 3D
    return metric(edges), edges


def test_dm_from_metric_reproduces_the_metric_and_is_upper_triangular():
    G, _ = random_metrics(100)
    Dm = dm_from_metric(G)
    np.testing.assert_allclose(metric(Dm), G, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(Dm[1, 0], 0.0)
    assert np.all(Dm[0, 0] > 0) and np.all(Dm[1, 1] > 0)


def test_dm_from_metric_is_rotation_free():
    _, edges = random_metrics(20, seed=8)
    R = random_rotations(np.random.default_rng(8), 20)
    rotated = trail(R @ lead(edges))
    np.testing.assert_allclose(dm_from_metric(metric(rotated)), dm_from_metric(metric(edges)), atol=1e-12)


def test_dm_from_metric_clamps_degenerate_metrics_to_the_floor():
    e1 = np.array([1.0, 2.0, 0.5])
    edges = np.stack(
        [
            np.stack([e1, 3 * e1], axis=1),  # collinear edges: zero area
            np.stack([0 * e1, e1], axis=1),
        ],
        axis=-1,
    )  # a zero-length first edge
    G = metric(edges)
    floor = 1e-4
    Dm = dm_from_metric(G, floor=floor)
    scale = np.sqrt(0.5 * (G[0, 0] + G[1, 1]))
    assert np.all(np.isfinite(Dm))
    np.testing.assert_allclose(np.minimum(Dm[0, 0], Dm[1, 1]), floor * scale, rtol=1e-6)
    assert np.all(np.linalg.det(lead(Dm)) > 0)
    with pytest.raises(ValueError, match="triangles"):
        dm_from_metric(np.zeros((2, 2, 3)))


def test_target_metric_is_the_metric_of_the_bound_triangle():
    rng = np.random.default_rng(9)
    corners = rng.normal(size=(3, 3, 25))  # [xyz, corner, triangle]
    G = target_metric(corners)
    e1, e2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    np.testing.assert_allclose(G[0, 0], np.sum(e1 * e1, axis=0))
    np.testing.assert_allclose(G[0, 1], np.sum(e1 * e2, axis=0))
    np.testing.assert_allclose(G[1, 1], np.sum(e2 * e2, axis=0))
    # a rigid motion of the target does not change it
    R = random_rotations(rng, 1)[0]
    moved = np.einsum("ij,jkt->ikt", R, corners) + rng.normal(size=(3, 1, 1))
    np.testing.assert_allclose(target_metric(moved), G, rtol=1e-12, atol=1e-12)


def test_metric_retarget_converges_to_the_target_metric():
    G, _ = random_metrics(30, seed=10)
    G_target, _ = random_metrics(30, seed=11)
    alpha = alpha_from_tau(0.01, 0.05)
    errors = []
    for _ in range(200):
        G = retarget_metric(G, G_target, alpha)
        assert np.all(np.linalg.eigvalsh(lead(G)) > 0)  # stays SPD
        errors.append(np.max(np.abs(G - G_target)))
    assert errors[-1] < 1e-12
    np.testing.assert_allclose(errors[1] / errors[0], 1 - alpha, rtol=1e-10)
    # tau = 0 is the target at once; the rebuilt Dm has the target metric
    G0 = retarget_metric(random_metrics(30, seed=12)[0], G_target, 1.0)
    np.testing.assert_allclose(metric(dm_from_metric(G0)), G_target, rtol=1e-12, atol=1e-14)


# ------------------------------------------------------------------------------------ energy guard


def corotated_energy(Ds, mu=1.0):
    """energy_fn for the guard: V0(Dm) mu sum (sigma - 1)^2 of F = Ds Dm^-1 (an isotropic energy)."""
    calls = []

    def energy(Dm, elements):
        calls.append(len(elements))
        F = lead(Ds[:, :, elements]) @ np.linalg.inv(lead(Dm))
        sigma = np.linalg.svd(F, compute_uv=False)
        return np.abs(np.linalg.det(lead(Dm))) / 6 * mu * np.sum((sigma - 1) ** 2, axis=1)

    return energy, calls


def test_energy_guard_scales_steps_that_would_add_energy():
    count = 60
    Dm0, Ds_anim, _, _ = tets(count, seed=13)
    rng = np.random.default_rng(13)
    # the simulated shape lags the animation: some retarget steps raise the elastic energy
    Ds_now = trail(lead(Ds_anim) @ (np.eye(3) + 0.3 * rng.normal(size=(count, 3, 3))))
    energy, calls = corotated_energy(Ds_now)
    Dm_old = Dm0
    Dm_new = retarget_tets(Dm_old, Dm0, Ds_anim, 0.5)
    every = np.arange(count)
    gain = energy(Dm_new, every) - energy(Dm_old, every)
    assert np.any(gain > 0) and np.any(gain < 0)
    calls.clear()
    iterations = 14
    Dm, beta = limit_retarget_energy(energy, Dm_old, Dm_new, budget=0.0, iterations=iterations)
    limited = energy(Dm, every) - energy(Dm_old, every)
    assert np.all(limited <= 1e-15)  # no energy injected
    np.testing.assert_array_equal(beta[gain <= 0], 1.0)  # harmless steps untouched
    np.testing.assert_array_equal(Dm[:, :, gain <= 0], Dm_new[:, :, gain <= 0])
    over = np.flatnonzero(gain > 0)
    assert np.all(beta[over] < 1)
    step = (Dm_new - Dm_old)[:, :, over]
    np.testing.assert_allclose(Dm[:, :, over], Dm_old[:, :, over] + beta[over] * step)
    # bisection is tight: a step 2^-iterations longer would exceed the budget
    longer = Dm_old[:, :, over] + (beta[over] + 2.0**-iterations) * step
    assert np.all(energy(longer, over) - energy(Dm_old[:, :, over], over) > 0)
    # cheap: two passes over all elements, then the offenders only
    assert calls[:2] == [count, count] and all(c == over.size for c in calls[2 : 2 + iterations])


def test_energy_guard_allows_steps_within_budget():
    count = 20
    Dm0, Ds_anim, _, _ = tets(count, seed=14)
    rng = np.random.default_rng(14)
    Ds_now = trail(lead(Ds_anim) @ (np.eye(3) + 0.3 * rng.normal(size=(count, 3, 3))))
    energy, _ = corotated_energy(Ds_now)
    Dm_new = retarget_tets(Dm0, Dm0, Ds_anim, 1.0)
    every = np.arange(count)
    gain = energy(Dm_new, every) - energy(Dm0, every)
    Dm, beta = limit_retarget_energy(energy, Dm0, Dm_new, budget=np.maximum(gain, 0.0) * 1.01)
    np.testing.assert_array_equal(beta, 1.0)
    np.testing.assert_array_equal(Dm, Dm_new)
    _, beta_half = limit_retarget_energy(energy, Dm0, Dm_new, budget=np.maximum(gain, 0.0) * 0.5)
    assert np.all(beta_half[gain > 0] < 1) and np.all(beta_half[gain > 0] > 0)


def test_energy_guard_bisects_only_elements_that_can_pass():
    """An offender whose energy before the step is NaN fails every comparison: it gets beta = 0 and the
    bisection never evaluates it; the others come out as if it were not there."""
    count = 60
    Dm0, Ds_anim, _, _ = tets(count, seed=13)
    rng = np.random.default_rng(13)
    Ds_now = trail(lead(Ds_anim) @ (np.eye(3) + 0.3 * rng.normal(size=(count, 3, 3))))
    energy, calls = corotated_energy(Ds_now)
    Dm_new = retarget_tets(Dm0, Dm0, Ds_anim, 0.5)
    every = np.arange(count)
    e_old = energy(Dm0, every)
    expected, beta_expected = limit_retarget_energy(energy, Dm0, Dm_new, budget=0.0, energy_old=e_old)
    over = np.flatnonzero(beta_expected < 1)
    broken = e_old.copy()
    broken[over[:3]] = np.nan
    listed = []

    def spy(Dm, elements):
        listed.append(np.array(elements))
        return energy(Dm, elements)

    Dm, beta = limit_retarget_energy(spy, Dm0, Dm_new, budget=0.0, energy_old=broken)
    np.testing.assert_array_equal(beta[over[:3]], 0.0)
    np.testing.assert_array_equal(Dm[:, :, over[:3]], Dm0[:, :, over[:3]])
    keep = np.setdiff1d(every, over[:3])
    np.testing.assert_array_equal(beta[keep], beta_expected[keep])
    np.testing.assert_array_equal(Dm[:, :, keep], expected[:, :, keep])
    assert len(listed) == 13 and all(np.array_equal(e, over[3:]) for e in listed[1:])


def test_compiled_retarget_from_positions_equals_the_numpy_retarget():
    from skinsim.mapping import rest_matrices_tet
    from skinsim.mesh import box_tets
    from skinsim.retarget import retarget_tets, retarget_tets_from_positions

    mesh = box_tets(size=(1.0, 0.5, 0.5), divisions=(4, 2, 2))
    rng = np.random.default_rng(3)
    X, t = mesh.p, mesh.t
    Dm0 = rest_matrices_tet(X, t)
    Dm0_inv = np.ascontiguousarray(np.moveaxis(np.linalg.inv(np.moveaxis(Dm0, -1, 0)), 0, -1))
    x_anim = X + 0.08 * rng.standard_normal(X.shape)
    x_anim[2, :5] *= -1.0  # a few animated tets inverted or collapsed
    Dm = rest_matrices_tet(X + 0.02 * rng.standard_normal(X.shape), t)
    for alpha in (1.0, 0.3, rng.uniform(0, 1, t.shape[1])):
        expected = retarget_tets(Dm, Dm0, rest_matrices_tet(x_anim, t), alpha)
        got = retarget_tets_from_positions(Dm, Dm0, Dm0_inv, x_anim, t, alpha)
        assert np.allclose(got, expected, rtol=1e-10, atol=1e-12 * np.abs(Dm0).max())
        # the fully retargeted rest, from the same pass: what alpha = 1 blends to
        got2, target = retarget_tets_from_positions(Dm, Dm0, Dm0_inv, x_anim, t, alpha, return_target=True)
        np.testing.assert_array_equal(got2, got)
        full, target_np = retarget_tets(Dm, Dm0, rest_matrices_tet(x_anim, t), 1.0, return_target=True)
        assert np.allclose(target, target_np, rtol=1e-10, atol=1e-12 * np.abs(Dm0).max())
        assert np.allclose(target, full, rtol=1e-10, atol=1e-12 * np.abs(Dm0).max())
        # split over threads: the same numbers
        from skinsim.assembly import parallel

        minimum = parallel.MIN_ELEMENTS_PER_THREAD
        parallel.MIN_ELEMENTS_PER_THREAD = 8
        try:
            threaded, threaded_target = retarget_tets_from_positions(
                Dm, Dm0, Dm0_inv, x_anim, t, alpha, return_target=True
            )
        finally:
            parallel.MIN_ELEMENTS_PER_THREAD = minimum
        np.testing.assert_array_equal(threaded, got)
        np.testing.assert_array_equal(threaded_target, target)


def _skin_retarget_inputs(seed=5):
    from skinsim.mesh import sphere_surface

    surface = sphere_surface(radius=0.1, subdivisions=2)
    rng = np.random.default_rng(seed)
    tris = np.ascontiguousarray(surface.triangles)
    P = surface.points
    # rests: upper-triangular factors of the bind metrics, perturbed; bound points: the surface moved
    E = np.stack([P[:, tris[1]] - P[:, tris[0]], P[:, tris[2]] - P[:, tris[0]]], axis=1)
    Dm = dm_from_metric(metric(E)) * (1.0 + 0.05 * rng.standard_normal((2, 2, tris.shape[1])))
    Dm[1, 0] = 0.0
    points = P * (1.0 + 0.2 * rng.uniform(-1, 1, P.shape)) + 0.01 * rng.standard_normal(P.shape)
    return Dm, points, tris, rng


def test_compiled_skin_retarget_equals_the_numpy_metric_blend():
    from skinsim.assembly import parallel
    from skinsim.retarget import retarget_metric_from_points

    Dm, points, tris, rng = _skin_retarget_inputs()
    points[:, tris[1, 0]] = points[:, tris[0, 0]]  # a target with a zero edge: the floor clamps its pivot
    for alpha in (1.0, 0.3, 0.0, rng.uniform(0, 1, tris.shape[1])):
        expected = dm_from_metric(retarget_metric(metric(Dm), target_metric(points[:, tris]), alpha))
        got = retarget_metric_from_points(Dm, points, tris, alpha)
        # round-off of each triangle's own size (the height pivot sqrt(g22 - g12²/g11) cancels)
        size = np.sqrt(0.5 * np.trace(metric(expected)))
        assert np.all(np.abs(got - expected) <= 1e-13 * size)
        assert np.all(got[1, 0] == 0.0) and np.all(np.diagonal(got) > 0.0)
        minimum = parallel.MIN_ELEMENTS_PER_THREAD
        parallel.MIN_ELEMENTS_PER_THREAD = 8
        try:
            threaded = retarget_metric_from_points(Dm, points, tris, alpha)
        finally:
            parallel.MIN_ELEMENTS_PER_THREAD = minimum
        np.testing.assert_array_equal(threaded, got)


def test_compiled_skin_retarget_names_degenerate_metrics():
    from skinsim.retarget import retarget_metric_from_points

    Dm, points, tris, _ = _skin_retarget_inputs()
    Dm[:, :, 7] = 0.0
    points[:, tris[:, 7]] = 0.0  # rest and target both zero: nothing to factor
    with pytest.raises(ValueError, match=r"triangles \[7\]"):
        retarget_metric_from_points(Dm, points, tris, 0.5)
    with pytest.raises(ValueError, match=r"\(2, 2, T\)"):
        retarget_metric_from_points(Dm[:, :, :-1], points, tris, 0.5)


# Once per frame? The animated target rests Dm*(t) depend only on the animation, so they could be
# computed at a frame's two ends and interpolated linearly inside it. That is allowed only if the rests
# it gives stay within INTERPOLATION_TOLERANCE of the per-substep ones: an error of the rest is an
# error of the strain the elastic force measures, and the secondary motion it carries is a few percent
# of strain. Measured (8 substeps a frame, over the fast parts of each shot): about 1e-2 on the flagship
# coarse and on the jiggle limb, ten times the tolerance, so retargeting stays per substep.
INTERPOLATION_TOLERANCE = 1e-3  # largest ‖ΔDm‖_F / ‖Dm0‖_F of an element


def _interpolation_error(model, fps, frames, substeps):
    from skinsim.retarget import retarget_tets_from_positions

    Dm0, Dm0_inv, tets = model._rest0_active, model._rest0_active_inv, model._tets_active
    tau = np.asarray(model.tau)[model.active]

    def target(t):
        return retarget_tets_from_positions(Dm0, Dm0, Dm0_inv, model.animation.positions(t), tets, 1.0)

    scale = np.sqrt(np.sum(Dm0**2, axis=(0, 1)))
    per_substep = interpolated = target(frames[0] / fps)
    worst = 0.0
    for frame in frames:
        t0, t1 = frame / fps, (frame + 1) / fps
        start, end = target(t0), target(t1)
        dt = (t1 - t0) / substeps
        alpha = alpha_from_tau(dt, tau)
        for k in range(1, substeps + 1):
            per_substep = retarget_tets_from_positions(
                per_substep, Dm0, Dm0_inv, model.animation.positions(t0 + k * dt), tets, alpha
            )
            s = k / substeps
            interpolated = interpolated + alpha * ((1.0 - s) * start + s * end - interpolated)
            worst = max(worst, float(np.max(np.sqrt(np.sum((interpolated - per_substep) ** 2, axis=(0, 1))) / scale)))
    return worst


@pytest.mark.parametrize("shot", ["flagship_coarse", "jiggle_limb"])
def test_targets_interpolated_over_a_frame_miss_the_tolerance_so_retargeting_stays_per_substep(shot):
    from skinsim.cases.tutorial import flagship, jiggle_limb

    if shot == "flagship_coarse":
        p = flagship.Params(resolution="coarse")
        scene, frames = flagship.build(p), range(10, 20)  # the arm's swing
    else:
        p = jiggle_limb.Params()
        scene, frames = jiggle_limb.build(p), range(4, 12)  # the limb's swing
    error = _interpolation_error(scene.flesh, p.fps, frames, substeps=8)
    # If this fails, interpolation now meets the tolerance: make it an option of the frame loop.
    assert error > INTERPOLATION_TOLERANCE, f"{shot}: interpolated rests within {error:.2e} of the per-substep ones"
    # and the measurement can tell: one substep a frame lands on the frame's end either way (round-off)
    assert _interpolation_error(scene.flesh, p.fps, [frames[0]], substeps=1) < 1e-14


def test_compiled_retarget_numbers_do_not_depend_on_how_the_tets_are_split():
    """Slabs that start at a multiple of the kernel's chunk give the serial pass's numbers bit for bit."""
    from skinsim import _retarget_kernels
    from skinsim.mapping import rest_matrices_tet
    from skinsim.mesh import box_tets

    mesh = box_tets(size=(1.0, 0.5, 0.5), divisions=(6, 4, 3))  # 432 tets: chunks and a partial one
    rng = np.random.default_rng(11)
    X, t = mesh.p, np.ascontiguousarray(mesh.t)
    Dm0 = rest_matrices_tet(X, t)
    Dm0_inv = np.ascontiguousarray(np.moveaxis(np.linalg.inv(np.moveaxis(Dm0, -1, 0)), 0, -1))
    x_anim = np.ascontiguousarray(X + 0.05 * rng.standard_normal(X.shape))
    Dm = rest_matrices_tet(X + 0.02 * rng.standard_normal(X.shape), t)
    E, C = t.shape[1], _retarget_kernels.CHUNK
    assert E % C != 0

    def run(bounds):
        out, target = np.empty_like(Dm), np.empty_like(Dm)
        bad = np.zeros(E, np.bool_)
        args = (Dm, Dm0, Dm0_inv, x_anim, t, np.full(1, 0.4), np.zeros(1, np.bool_), 1e-3, out, bad, target, True)
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
            _retarget_kernels.retarget_pass(*args, lo, hi)
        return out, target

    serial = run([0, E])
    for bounds in ([0, C, E], [0, 2 * C, 5 * C, E]):
        split = run(bounds)
        np.testing.assert_array_equal(split[0], serial[0])
        np.testing.assert_array_equal(split[1], serial[1])


def test_same_bits_finds_any_difference_of_bits_and_only_those():
    """``set_rest``'s comparison of a rest with the one it holds equals ``np.array_equal`` of the bits: a
    difference in any entry (first, last, one ulp, -0.0 against 0.0, another NaN payload) is found, equal
    arrays (also non-contiguous views) are equal, and a NaN equals the same NaN bit for bit."""
    from skinsim import _retarget_kernels

    rng = np.random.default_rng(2)
    A = rng.standard_normal((3, 3, 257))
    A[1, 2, 5] = 0.0
    A[2, 0, 7] = np.nan

    def same(a, b):
        got = _retarget_kernels.same_bits(a.view(np.int64), b.view(np.int64))
        assert got == np.array_equal(a.view(np.int64), b.view(np.int64))
        return got

    assert same(A, A.copy())
    assert same(A[:, :, ::2], A[:, :, ::2].copy())  # strided
    assert same(np.asfortranarray(A), A)
    for index, value in (
        ((0, 0, 0), np.nextafter(A[0, 0, 0], np.inf)),
        ((2, 2, 256), np.nextafter(A[2, 2, 256], -np.inf)),
        ((1, 2, 5), -0.0),
        ((2, 0, 7), np.float64(np.frombuffer(np.int64(0x7FF8000000000001).tobytes(), np.float64)[0])),
    ):
        B = A.copy()
        B[index] = value
        assert not same(A, B), index


def _direct_inputs(seed=7):
    """A box whose animation rotates it by a large angle and stretches it (a few tets inverted or
    collapsed), and simulated positions off the animation: (X, t, Dm0, Dm0_inv, x_anim, x, v)."""
    from skinsim.mapping import rest_matrices_tet
    from skinsim.mesh import box_tets

    mesh = box_tets(size=(1.0, 0.5, 0.5), divisions=(6, 3, 3))
    rng = np.random.default_rng(seed)
    X, t = mesh.p, np.ascontiguousarray(mesh.t)
    Dm0 = rest_matrices_tet(X, t)
    Dm0_inv = np.ascontiguousarray(np.moveaxis(np.linalg.inv(np.moveaxis(Dm0, -1, 0)), 0, -1))
    R = random_rotations(rng, 1)[0]
    x_anim = R @ (X * np.array([[1.3], [0.8], [1.1]]) + 0.03 * rng.standard_normal(X.shape))
    x = x_anim + 0.02 * rng.standard_normal(X.shape)
    v = rng.standard_normal(X.shape)
    return X, t, Dm0, Dm0_inv, np.ascontiguousarray(x_anim), x, v


def test_direct_retarget_is_the_animated_shape_where_it_may_be_and_the_polar_one_elsewhere():
    from skinsim.mapping import rest_matrices_tet
    from skinsim.retarget import retarget_tets_from_positions

    X, t, Dm0, Dm0_inv, x_anim, _, _ = _direct_inputs()
    x_anim[:, :4] = x_anim[:, [4]]  # tets at that corner collapse (a point)
    x_anim[2, 10:14] *= -1.0  # and some invert
    E = t.shape[1]
    Ds_anim = rest_matrices_tet(x_anim, t)
    polar_rest = retarget_tets_from_positions(Dm0, Dm0, Dm0_inv, x_anim, t, 1.0)
    direct = retarget_tets_from_positions(Dm0, Dm0, Dm0_inv, x_anim, t, 1.0, direct=True)
    F_a = lead(Ds_anim) @ lead(Dm0_inv)
    sigma_min = np.linalg.svd(F_a, compute_uv=False)[:, -1]
    healthy = (np.linalg.det(F_a) > 0) & (sigma_min > 0.2)
    unhealthy = (np.linalg.det(F_a) <= 0) | (sigma_min < 1e-3)
    assert healthy.sum() > 0.8 * E and unhealthy.any()
    np.testing.assert_array_equal(direct[:, :, healthy], Ds_anim[:, :, healthy])  # a gather, bit for bit
    # floor and mirror kept there (to round-off: a chunk sweeps until its slowest lane converges)
    scale = np.abs(Dm0).max()
    assert np.allclose(direct[:, :, unhealthy], polar_rest[:, :, unhealthy], rtol=1e-12, atol=1e-14 * scale)
    # the direct rest is the rotation-free one turned by the animation's rotation: same metric
    G_direct, G_polar = metric(direct), metric(polar_rest)
    assert np.allclose(G_direct, G_polar, rtol=1e-12, atol=1e-14 * np.abs(G_polar).max())
    # per tet, and only where it retargets at once
    pick = np.zeros(E, bool)
    pick[::2] = True
    mixed = retarget_tets_from_positions(Dm0, Dm0, Dm0_inv, x_anim, t, 1.0, direct=pick)
    np.testing.assert_array_equal(mixed[:, :, pick & healthy], Ds_anim[:, :, pick & healthy])
    assert np.allclose(mixed[:, :, ~pick], polar_rest[:, :, ~pick], rtol=1e-12, atol=1e-14 * scale)
    with pytest.raises(ValueError, match="at once"):
        retarget_tets_from_positions(Dm0, Dm0, Dm0_inv, x_anim, t, 0.5, direct=True)


def test_direct_pass_tested_first_from_two_numbers_a_tet_takes_the_same_rests_and_flags():
    """The all-direct pass's sufficient test (``direct_bounds``: ``1 / det Dm0`` and ``|Dm0⁻¹|₂²``)
    decides most tets without ``Dm0⁻¹``; where it cannot, the exact test does: the rests and the
    may-be-direct flags are those of the exact test alone, bit for bit, for healthy, nearly
    collapsed, inverted and just-passing tets."""
    from skinsim import _retarget_kernels as K
    from skinsim.mapping import rest_matrices_tet
    from skinsim.retarget import direct_bounds, retarget_tets_from_positions

    X, t, Dm0, Dm0_inv, x_anim, _, _ = _direct_inputs()
    x_anim[:, :4] = x_anim[:, [4]]  # collapsed
    x_anim[2, 10:14] *= -1.0  # inverted
    E = t.shape[1]
    bound = direct_bounds(Dm0)
    Ds = rest_matrices_tet(x_anim, t)
    F_a = lead(Ds) @ lead(Dm0_inv)
    ratio = 2.0 * np.linalg.det(F_a) / np.einsum("eij,eij->e", F_a, F_a)
    # a min_stretch between the tets' ratios: some pass the exact test but not the sufficient one
    for min_stretch in (1e-3, float(np.quantile(ratio[ratio > 0], 0.3)), float(np.quantile(ratio[ratio > 0], 0.9))):
        out = [np.empty((3, 3, E)) for _ in range(2)]
        taken = [np.empty(E, np.bool_) for _ in range(2)]
        K.direct_pass(x_anim, t, Dm0_inv, np.zeros((2, 0)), min_stretch, out[0], taken[0], 0, E)
        K.direct_pass(x_anim, t, Dm0_inv, bound, min_stretch, out[1], taken[1], 0, E)
        np.testing.assert_array_equal(out[1], out[0])
        np.testing.assert_array_equal(taken[1], taken[0])
        assert taken[0].any() and not taken[0].all()
    det_d = np.linalg.det(lead(Ds))
    norm2_d = np.einsum("ije,ije->e", Ds, Ds)
    sure = 2.0 * det_d * bound[0] >= min_stretch * norm2_d * bound[1]
    exact = (ratio >= min_stretch) & (np.linalg.det(F_a) > 0)
    assert (exact & ~sure).any()  # the exact test decided some tets at the last threshold
    np.testing.assert_array_equal(
        retarget_tets_from_positions(Dm0, Dm0, Dm0_inv, x_anim, t, 1.0, direct=True, direct_bound=bound),
        retarget_tets_from_positions(Dm0, Dm0, Dm0_inv, x_anim, t, 1.0, direct=True),
    )
    with pytest.raises(ValueError, match="direct_bound"):
        retarget_tets_from_positions(Dm0, Dm0, Dm0_inv, x_anim, t, 1.0, direct=True, direct_bound=bound[:, :-1])


@pytest.mark.parametrize("name", ["biphasic", "corotated", "snh", "biphasic_snh"])
def test_direct_rest_gives_the_forces_energy_and_step_bounds_of_the_rotation_free_one(name):
    """For an isotropic material ψ(F Rᵀ) = ψ(F): about Ds_anim = R_a S_a Dm0 the physics is that about
    S_a Dm0, to round-off (the reason τ = 0 tets may skip the eigen-solve)."""
    from skfem import MeshTet1

    from skinsim import materials as M
    from skinsim.assembly import FusedAssembler, numba_available
    from skinsim.mapping import tet_basis
    from skinsim.retarget import retarget_tets_from_positions

    if not numba_available():
        pytest.skip("numba is not installed")
    stiff = dict(stiffening=5.0, stretch_threshold=0.05, volume_threshold=0.05, transition_width=0.1)
    material = {
        "biphasic": M.Biphasic(youngs_modulus=2e4, poisson_ratio=0.4, **stiff),
        "corotated": M.CorotatedLinear(youngs_modulus=2e4, poisson_ratio=0.4),
        "snh": M.StableNeoHookean(youngs_modulus=2e4, poisson_ratio=0.45),
        "biphasic_snh": M.BiphasicStableNeoHookean(youngs_modulus=2e4, poisson_ratio=0.45, **stiff),
    }[name]
    X, t, Dm0, Dm0_inv, x_anim, x, v = _direct_inputs()
    polar_rest = retarget_tets_from_positions(Dm0, Dm0, Dm0_inv, x_anim, t, 1.0)
    direct = retarget_tets_from_positions(Dm0, Dm0, Dm0_inv, x_anim, t, 1.0, direct=True)
    assert not np.allclose(direct, polar_rest)  # a large rotation apart
    basis = tet_basis(MeshTet1(X, t, sort_t=False, validate=False))
    asm = FusedAssembler(basis, material, backend="numba", warm_start=False)
    E = t.shape[1]
    density, size = np.full(E, 1000.0), np.full(E, 0.05)

    def physics(rest):
        f, bounds = asm.force_and_step_bounds(x, v, rest, density, size, 0.5, 0.02)
        stretches = asm.force(x, rest)[1].stretches
        return f, asm.energy(x, rest), bounds, stretches, asm.min_heights(), asm.tangent(x, rest).toarray()

    f1, e1, b1, s1, h1, K1 = physics(polar_rest)
    f2, e2, b2, s2, h2, K2 = physics(direct)
    assert abs(f1).max() > 1.0 and e1 > 0  # the positions are off the animation: real forces
    np.testing.assert_allclose(f2, f1, rtol=0, atol=1e-11 * abs(f1).max())
    assert e2 == pytest.approx(e1, rel=1e-11)
    np.testing.assert_allclose(s2, s1, rtol=1e-12)
    np.testing.assert_allclose(h2, h1, rtol=1e-12)
    np.testing.assert_allclose(K2, K1, rtol=0, atol=1e-10 * abs(K1).max())
    assert b2.dt_cfl == pytest.approx(b1.dt_cfl, rel=1e-12)
    assert b2.dt_strain_rate == pytest.approx(b1.dt_strain_rate, rel=1e-12)
    assert b2.max_wave_speed == pytest.approx(b1.max_wave_speed, rel=1e-12)


def test_flesh_model_takes_the_direct_rest_only_for_tets_that_retarget_at_once():
    from skinsim.cases.tutorial import jiggle_limb
    from skinsim.mapping import rest_matrices_tet

    scene = jiggle_limb.build(jiggle_limb.Params())
    flesh = scene.flesh
    c = flesh.control(0.3)
    Ds_anim = rest_matrices_tet(c.x_anim, flesh._tets_active)
    state = flesh.initial_state(0.3)
    if np.all(flesh.tau[flesh.active] == 0):
        np.testing.assert_array_equal(flesh.retarget(state.rest, c, 1e-4), Ds_anim)
    flesh.tau = np.where(np.arange(flesh.n_elements) % 2 == 0, 0.0, 0.05)
    flesh.__post_init__()
    at_once = flesh.tau[flesh.active] == 0
    new = flesh.retarget(flesh.rest0[:, :, flesh.active], c, 1e-4)
    np.testing.assert_array_equal(new[:, :, at_once], Ds_anim[:, :, at_once])
    # the others blend rotation-free: their rest times Dm0⁻¹ stays symmetric
    S = lead(new[:, :, ~at_once]) @ lead(flesh._rest0_active_inv[:, :, ~at_once])
    assert np.allclose(S, np.swapaxes(S, 1, 2), atol=1e-12)
