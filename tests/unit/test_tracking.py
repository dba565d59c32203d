"""Tracking: closed-form per-vertex backward Euler, its stiff limit, stability, and the one source of the
tracking formulas (the potentials, their sum over a step, the explicit forces) the passes minimize."""

import numpy as np
import pytest

from skinsim.tracking import (
    apply_attachments,
    normal_pass,
    tangential_pass,
    tracking_energy_normal,
    tracking_energy_tangential,
    tracking_forces,
    tracking_potential,
)


def unit(v):
    return v / np.linalg.norm(v, axis=0)


def scene(n=12, seed=0):
    rng = np.random.default_rng(seed)
    return dict(
        x=rng.normal(size=(3, n)), v=rng.normal(size=(3, n)), mass=rng.uniform(0.5, 2.0, n),
        p=rng.normal(size=(3, n)), v_p=rng.normal(size=(3, n)), n=unit(rng.normal(size=(3, n))),
        k=rng.uniform(10.0, 1e3, n), c=rng.uniform(0.0, 5.0, n),
    )


def normal_force(s):
    def f(x, v):
        nn = np.einsum("in,jn->ijn", s["n"], s["n"])
        return (-s["k"] * np.einsum("ijn,jn->in", nn, x - s["p"])
                - s["c"] * np.einsum("ijn,jn->in", nn, v - s["v_p"]))
    return f


def tangential_force(s):
    def f(x, v):
        T = np.eye(3)[:, :, None] - np.einsum("in,jn->ijn", s["n"], s["n"])
        return (-s["k"] * np.einsum("ijn,jn->in", T, x - s["p"])
                - s["c"] * np.einsum("ijn,jn->in", T, v - s["v_p"]))
    return f


def dense_backward_euler(force, x, v, mass, dt):
    """Solve M (v+ - v) = dt f(x + dt v+, v+) as one stacked 3n system (f affine, Jacobians by columns)."""
    n = x.shape[1]
    flat = lambda a: a.T.ravel()                         # noqa: E731  (3, n) -> (3n,) vertex-major
    shaped = lambda a: a.reshape(n, 3).T                 # noqa: E731
    f0 = flat(force(x, np.zeros_like(v)))
    J = np.empty((3 * n, 3 * n))                         # d f(x + dt w, w) / d w
    for j in range(3 * n):
        e = np.zeros(3 * n)
        e[j] = 1.0
        J[:, j] = flat(force(x + dt * shaped(e), shaped(e))) - f0
    M = np.diag(np.repeat(mass, 3))
    return shaped(np.linalg.solve(M - dt * J, M @ flat(v) + dt * f0))


@pytest.mark.parametrize("dt", [1e-3, 0.04, 1.0])
def test_normal_pass_equals_dense_backward_euler(dt):
    s = scene()
    v_new = normal_pass(s["x"], s["v"], s["mass"], s["p"], s["v_p"], s["n"], s["k"], s["c"], dt)
    reference = dense_backward_euler(normal_force(s), s["x"], s["v"], s["mass"], dt)
    np.testing.assert_allclose(v_new, reference, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("dt", [1e-3, 0.04, 1.0])
def test_tangential_pass_equals_dense_backward_euler(dt):
    s = scene(seed=1)
    v_new = tangential_pass(s["x"], s["v"], s["mass"], s["p"], s["v_p"], s["n"], s["k"], s["c"], dt)
    reference = dense_backward_euler(tangential_force(s), s["x"], s["v"], s["mass"], dt)
    np.testing.assert_allclose(v_new, reference, rtol=1e-11, atol=1e-11)


def test_normal_then_tangential_pass_equals_dense_backward_euler_of_the_sum():
    sn, st = scene(seed=2), scene(seed=3)
    st.update(x=sn["x"], v=sn["v"], mass=sn["mass"], n=sn["n"])
    dt = 0.05
    v1 = normal_pass(sn["x"], sn["v"], sn["mass"], sn["p"], sn["v_p"], sn["n"], sn["k"], sn["c"], dt)
    v2 = tangential_pass(sn["x"], v1, sn["mass"], st["p"], st["v_p"], sn["n"], st["k"], st["c"], dt)
    fn, ft = normal_force(sn), tangential_force(st)
    reference = dense_backward_euler(lambda x, v: fn(x, v) + ft(x, v), sn["x"], sn["v"], sn["mass"], dt)
    np.testing.assert_allclose(v2, reference, rtol=1e-11, atol=1e-11)


def test_normal_pass_leaves_tangential_velocity_untouched():
    s = scene(seed=4)
    v_new = normal_pass(s["x"], s["v"], s["mass"], s["p"], s["v_p"], s["n"], 1e6, 3.0, 0.01)
    tangential = lambda v: v - np.sum(s["n"] * v, axis=0) * s["n"]       # noqa: E731
    np.testing.assert_allclose(tangential(v_new), tangential(s["v"]), atol=1e-12)


def test_tangential_pass_leaves_normal_velocity_untouched():
    s = scene(seed=5)
    v_new = tangential_pass(s["x"], s["v"], s["mass"], s["p"], s["v_p"], s["n"], 1e6, 3.0, 0.01)
    np.testing.assert_allclose(np.sum(s["n"] * v_new, axis=0), np.sum(s["n"] * s["v"], axis=0),
                               atol=1e-12)


def test_normal_pass_converges_to_projection_as_stiffness_grows():
    s = scene(seed=6)
    dt = 0.01
    x, mass, p, n = s["x"], s["mass"], s["p"], s["n"]
    v = np.zeros_like(x)
    d0 = np.abs(np.sum(n * (x - p), axis=0))
    stiffness = 10.0 ** np.arange(2, 11)
    offsets = []
    for k in stiffness:
        v_new = normal_pass(x, v, mass, p, np.zeros_like(p), n, k, 0.0, dt)
        offsets.append(np.abs(np.sum(n * (x + dt * v_new - p), axis=0)))
    offsets = np.array(offsets)                                   # (stiffness, vertex)
    assert np.all(np.diff(offsets, axis=0) < 0)                   # monotone
    # the rate: offset = d0 m / (m + dt^2 k) ~ d0 m / (dt^2 k)
    np.testing.assert_allclose(offsets, d0 * mass / (mass + dt * dt * stiffness[:, None]), rtol=1e-6)
    slope = np.polyfit(np.log(stiffness[4:]), np.log(offsets[4:, 0]), 1)[0]
    assert slope == pytest.approx(-1.0, abs=1e-3)


def test_infinite_normal_stiffness_is_exact_projection():
    s = scene(seed=7)
    dt = 0.02
    k = np.where(np.arange(s["x"].shape[1]) % 2 == 0, np.inf, 50.0)   # per vertex, some infinite
    v_new = normal_pass(s["x"], s["v"], s["mass"], s["p"], s["v_p"], s["n"], k, s["c"], dt)
    offset = np.sum(s["n"] * (s["x"] + dt * v_new - s["p"]), axis=0)
    np.testing.assert_allclose(offset[::2], 0.0, atol=1e-13)
    assert np.all(np.abs(offset[1::2]) > 1e-6)
    assert np.all(np.isfinite(v_new))


def test_infinite_tangential_stiffness_snaps_to_the_home_point_in_the_tangent_plane():
    s = scene(seed=16)
    dt = 0.02
    v_new = tangential_pass(s["x"], s["v"], s["mass"], s["p"], s["v_p"], s["n"], np.inf, 1.0, dt)
    r = s["x"] + dt * v_new - s["p"]
    np.testing.assert_allclose(r - np.sum(s["n"] * r, axis=0) * s["n"], 0.0, atol=1e-13)
    np.testing.assert_allclose(np.sum(s["n"] * v_new, axis=0), np.sum(s["n"] * s["v"], axis=0), atol=1e-13)


def test_normal_pass_is_unconditionally_stable():
    # k dt^2 / m = 1e8: explicit integration would explode at once; backward Euler never grows the offset
    s = scene(seed=8)
    x, mass, p, n = s["x"].copy(), s["mass"], s["p"], s["n"]
    v = s["v"].copy()
    dt, k = 0.1, 1e10 * mass
    d = np.sum(n * (x - p), axis=0)
    bound = np.sqrt(d ** 2 + mass * np.sum(n * v, axis=0) ** 2 / k)   # from the initial energy
    energy = 0.5 * mass * np.sum(n * v, axis=0) ** 2 + 0.5 * k * d ** 2
    round_off = 1e-12 * energy
    for _ in range(50):
        v = normal_pass(x, v, mass, p, np.zeros_like(p), n, k, 0.0, dt)
        x = x + dt * v
        d = np.sum(n * (x - p), axis=0)
        new_energy = 0.5 * mass * np.sum(n * v, axis=0) ** 2 + 0.5 * k * d ** 2
        assert np.all(np.abs(d) <= bound * (1 + 1e-12))
        assert np.all(new_energy <= energy * (1 + 1e-12) + round_off)
        energy = new_energy


def test_tangential_pass_with_zero_stiffness_slides_freely():
    # per-vertex stiffness maps are the sliding response: k_t = c_t = 0 leaves a vertex free
    s = scene(seed=9)
    k_t = np.where(np.arange(s["x"].shape[1]) < 6, 0.0, 1e4)
    v_new = tangential_pass(s["x"], s["v"], s["mass"], s["p"], s["v_p"], s["n"], k_t, 0.0, 0.01)
    np.testing.assert_allclose(v_new[:, :6], s["v"][:, :6], rtol=1e-14, atol=1e-15)
    assert not np.allclose(v_new[:, 6:], s["v"][:, 6:])


def test_passes_do_not_modify_their_inputs():
    s = scene(seed=10)
    copies = {key: np.copy(val) for key, val in s.items()}
    normal_pass(s["x"], s["v"], s["mass"], s["p"], s["v_p"], s["n"], s["k"], s["c"], 0.01)
    tangential_pass(s["x"], s["v"], s["mass"], s["p"], s["v_p"], s["n"], s["k"], s["c"], 0.01)
    for key in s:
        np.testing.assert_array_equal(s[key], copies[key])


@pytest.mark.parametrize("kwargs, name", [
    (dict(k_n=-1.0), "k_n"), (dict(c_n=np.inf), "c_n"), (dict(c_n=np.full(3, 1.0)), "c_n"),
    (dict(dt=0.0), "dt"), (dict(mass=0.0), "mass"),
])
def test_bad_parameters_raise_naming_the_parameter(kwargs, name):
    s = scene(seed=11)
    args = dict(x=s["x"], v=s["v"], mass=s["mass"], p=s["p"], v_p=s["v_p"], n=s["n"], k_n=1.0, c_n=1.0,
                dt=0.01)
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        normal_pass(**args)


def test_apply_attachments_sets_kinematic_nodes_in_place():
    rng = np.random.default_rng(12)
    x, v = rng.normal(size=(3, 10)), rng.normal(size=(3, 10))
    x_before, v_before = x.copy(), v.copy()
    nodes = np.array([1, 4, 7])
    xt, vt = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    x_out, v_out = apply_attachments(x, v, nodes, xt, vt)
    assert x_out is x and v_out is v
    np.testing.assert_array_equal(x[:, nodes], xt)
    np.testing.assert_array_equal(v[:, nodes], vt)
    free = np.setdiff1d(np.arange(10), nodes)
    np.testing.assert_array_equal(x[:, free], x_before[:, free])
    np.testing.assert_array_equal(v[:, free], v_before[:, free])
    with pytest.raises(ValueError, match="3 nodes"):
        apply_attachments(x, v, nodes, xt[:, :2], vt)


@pytest.mark.parametrize("energy", [tracking_energy_normal, tracking_energy_tangential])
def test_tracking_energy_gradient_matches_finite_differences(energy):
    s = scene(seed=13)
    x, h = s["x"], 1e-6
    _, gradient, _ = energy(x, s["p"], s["n"], s["k"])
    fd = np.empty_like(x)
    for i in range(3):
        e = np.zeros_like(x)
        e[i] = h
        value = lambda y: energy(y, s["p"], s["n"], s["k"])[0]            # noqa: E731
        fd[i] = (value(x + e) - value(x - e)) / (2 * h)
    np.testing.assert_allclose(gradient, fd, rtol=1e-7, atol=1e-6)


@pytest.mark.parametrize("energy", [tracking_energy_normal, tracking_energy_tangential])
def test_tracking_energy_hessian_matches_finite_differences(energy):
    s = scene(seed=14)
    x, h = s["x"], 1e-6
    _, _, hessian = energy(x, s["p"], s["n"], s["k"])
    fd = np.empty_like(hessian)
    for j in range(3):
        e = np.zeros_like(x)
        e[j] = h
        grad = lambda y: energy(y, s["p"], s["n"], s["k"])[1]             # noqa: E731
        fd[:, j] = (grad(x + e) - grad(x - e)) / (2 * h)
    np.testing.assert_allclose(hessian, fd, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(hessian, np.swapaxes(hessian, 0, 1), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(np.moveaxis(hessian, -1, 0)) >= -1e-9)


def test_implicit_energy_minimizer_equals_the_stiff_pass():
    # the fully implicit mode minimizes |x - x~|^2_M / (2 dt^2) + E_n(x); with n and p frozen its
    # minimizer is the backward-Euler step, i.e. the normal pass with c_n = 0
    s = scene(seed=15)
    dt = 0.05
    x_tilde = s["x"] + dt * s["v"]
    _, g0, H = tracking_energy_normal(x_tilde, s["p"], s["n"], s["k"])
    A = (s["mass"] / dt ** 2) * np.eye(3)[:, :, None] + H
    x_new = x_tilde - np.moveaxis(np.linalg.solve(np.moveaxis(A, -1, 0), g0.T[:, :, None])[:, :, 0], 0, 1)
    v_pass = normal_pass(s["x"], s["v"], s["mass"], s["p"], s["v_p"], s["n"], s["k"], 0.0, dt)
    np.testing.assert_allclose(x_new, s["x"] + dt * v_pass, rtol=1e-11, atol=1e-11)


def step_scene(seed):
    """A normal target (p, v_p) and an independent tangential one (a, v_a) with their own coefficients."""
    sn, st = scene(seed=seed), scene(seed=seed + 100)
    return dict(x=sn["x"], v=sn["v"], mass=sn["mass"], n=sn["n"], p=sn["p"], v_p=sn["v_p"], a=st["p"],
                v_a=st["v_p"], k_n=sn["k"], c_n=sn["c"], k_t=st["k"], c_t=st["c"])


def potential_of(s, dt):
    return lambda y: tracking_potential(y, s["x"], dt, s["p"], s["v_p"], s["a"], s["v_a"], s["n"], s["k_n"],
                                        s["c_n"], s["k_t"], s["c_t"])


def test_tracking_potential_gradient_and_blocks_match_finite_differences():
    s, dt, h = step_scene(20), 0.03, 1e-6
    potential = potential_of(s, dt)
    y = s["x"] + dt * s["v"]
    _, gradient, blocks = potential(y)
    fd_gradient, fd_blocks = np.empty_like(y), np.empty_like(blocks)
    for i in range(3):
        e = np.zeros_like(y)
        e[i] = h
        # the potential is a sum over vertices: a shift of component i of every vertex differentiates each
        fd_gradient[i] = (np.array([potential(y + e * mask)[0] for mask in np.eye(y.shape[1])])
                          - np.array([potential(y - e * mask)[0] for mask in np.eye(y.shape[1])])) / (2 * h)
        fd_blocks[:, i] = (potential(y + e)[1] - potential(y - e)[1]) / (2 * h)
    np.testing.assert_allclose(gradient, fd_gradient, rtol=1e-6, atol=1e-6 * np.abs(gradient).max())
    np.testing.assert_allclose(blocks, fd_blocks, rtol=1e-7, atol=1e-7 * np.abs(blocks).max())


def test_tracking_potential_gradient_is_minus_the_tracking_force_at_the_step_end():
    """∇Φ(y) = −f(y, (y − x)/dt): the damping enters the potential as the same quadratic of the velocity."""
    s, dt = step_scene(21), 0.02
    y = s["x"] + dt * s["v"]
    _, gradient, _ = potential_of(s, dt)(y)
    force = tracking_forces(y, (y - s["x"]) / dt, s["p"], s["v_p"], s["a"], s["v_a"], s["n"], s["k_n"],
                            s["c_n"], s["k_t"], s["c_t"])
    np.testing.assert_allclose(gradient, -force, rtol=1e-12, atol=1e-12 * np.abs(force).max())


@pytest.mark.parametrize("dt", [1e-3, 0.04, 1.0])
def test_passes_are_the_backward_euler_minimizer_of_the_tracking_potential(dt):
    """The normal pass then the tangential pass give exactly the minimizer of the inertia
    ½ m |y − x − dt v|² / dt² plus :func:`tracking_potential` (quadratic: one 3×3 solve per vertex)."""
    s = step_scene(22)
    y0 = s["x"] + dt * s["v"]
    _, gradient, blocks = potential_of(s, dt)(y0)
    H = (s["mass"] / dt ** 2) * np.eye(3)[:, :, None] + blocks
    step = np.linalg.solve(np.moveaxis(H, -1, 0), gradient.T[:, :, None])[:, :, 0].T  # inertia's gradient is 0
    y_min = y0 - step
    v1 = normal_pass(s["x"], s["v"], s["mass"], s["p"], s["v_p"], s["n"], s["k_n"], s["c_n"], dt)
    v2 = tangential_pass(s["x"], v1, s["mass"], s["a"], s["v_a"], s["n"], s["k_t"], s["c_t"], dt)
    scale = np.abs(y_min - s["x"]).max()
    np.testing.assert_allclose(s["x"] + dt * v2, y_min, rtol=0, atol=1e-11 * scale)
    assert np.abs(step).max() > 1e-3 * scale  # the tracking terms did move the step


def test_tracking_forces_are_the_explicit_normal_and_tangential_forces():
    s = step_scene(23)
    f = tracking_forces(s["x"], s["v"], s["p"], s["v_p"], s["a"], s["v_a"], s["n"], s["k_n"], s["c_n"], s["k_t"],
                        s["c_t"])
    fn = normal_force(dict(n=s["n"], p=s["p"], v_p=s["v_p"], k=s["k_n"], c=s["c_n"]))
    ft = tangential_force(dict(n=s["n"], p=s["a"], v_p=s["v_a"], k=s["k_t"], c=s["c_t"]))
    reference = fn(s["x"], s["v"]) + ft(s["x"], s["v"])
    np.testing.assert_allclose(f, reference, rtol=1e-12, atol=1e-12 * np.abs(reference).max())
