"""The optional hinge bending energy of the skin (skinsim/bending.py, docs/skin.md "Bending").

Derivatives against finite differences, the rest state and rigid motions, the plate limit on a
cylinder, the explicit step bound, bending_stiffness = 0 bit for bit the model without it, and one
physical effect (wrinkles on a soft normal spring flatten)."""


import numpy as np
import pytest

from skinsim.bending import HingeBending, interior_hinges
from skinsim.integrators import hybrid, implicit
from skinsim.materials import MembraneCorotatedLinear
from skinsim.mesh import sphere_surface, triangle_strip
from skinsim.model import LayerBase, ModelError, SkinModel
from skinsim.simulate import simulate
from skinsim.state import Control

pytestmark = pytest.mark.usefixtures("one_numba_thread")


def equilateral_strip(width, height, n):
    """A flat sheet of equilateral triangles, ``n`` along x (rows along x, edges along x)."""
    a = width / n
    dy = a * np.sqrt(3.0) / 2.0
    m = max(1, int(round(height / dy)))
    ids = np.arange((m + 1) * (n + 1)).reshape(m + 1, n + 1)
    r, c = np.meshgrid(np.arange(m + 1), np.arange(n + 1), indexing="ij")
    points = np.vstack([(c * a + 0.5 * a * (r % 2)).ravel(), (r * dy).ravel(), np.zeros(ids.size)])
    tris = []
    for row in range(m):
        for col in range(n):
            p, q, s, t = ids[row, col], ids[row, col + 1], ids[row + 1, col], ids[row + 1, col + 1]
            tris += [(p, q, s), (q, t, s)] if row % 2 == 0 else [(p, t, s), (p, q, t)]
    return points, np.array(tris).T


def folded_mesh(seed=0):
    """A random, strongly folded sheet with random (folded) rest points."""
    rng = np.random.default_rng(seed)
    sheet = triangle_strip(1.0, 0.6, nx=4, ny=3)
    rest = sheet.points + 0.1 * rng.standard_normal(sheet.points.shape)
    x = rest + 0.1 * rng.standard_normal(rest.shape)
    rigidity = rng.uniform(0.5, 2.0, sheet.triangles.shape[1])
    return HingeBending(rest, sheet.triangles, rigidity), rest, x


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_interior_hinges_are_the_interior_edges_with_their_opposite_vertices():
    sphere = sphere_surface(1.0, subdivisions=1)
    hinges, faces = interior_hinges(sphere.triangles)
    assert hinges.shape[1] == 3 * sphere.triangles.shape[1] // 2          # closed: every edge a hinge
    strip = triangle_strip(1.0, 1.0, nx=3, ny=2)
    hinges, faces = interior_hinges(strip.triangles)
    assert hinges.shape[1] == 2 * 2 + 3 * 1 + 3 * 2          # inner vertical and horizontal grid edges + diagonals
    for k in range(hinges.shape[1]):
        t1, t2 = strip.triangles[:, faces[0, k]], strip.triangles[:, faces[1, k]]
        assert set(hinges[[0, 1, 2], k]) == set(t1) and set(hinges[[0, 1, 3], k]) == set(t2)


def test_gradient_equals_central_differences_of_the_energy():
    bend, _, x = folded_mesh()
    g = bend.gradient(x)
    h, fd = 1e-6, np.zeros_like(x)
    for i in range(3):
        for n in range(x.shape[1]):
            xp, xm = x.copy(), x.copy()
            xp[i, n] += h
            xm[i, n] -= h
            fd[i, n] = (bend.energy(xp) - bend.energy(xm)) / (2 * h)
    assert np.abs(g - fd).max() <= 1e-6 * np.abs(g).max()
    e, g2 = bend.energy_gradient(x)
    assert e == bend.energy(x)
    np.testing.assert_allclose(g2, g, rtol=0, atol=1e-12 * np.abs(g).max())


def test_compiled_force_and_bound_equal_the_numpy_path():
    bend, _, x = folded_mesh(5)
    density = np.random.default_rng(5).uniform(0.5, 2.0, bend.areas.size)
    d, g = bend.terms(x)
    f_numpy = bend.force_from_terms(d, g)
    f, dt = bend.force_and_dt(x, density)
    np.testing.assert_allclose(f, f_numpy, rtol=0, atol=1e-12 * np.abs(f_numpy).max())
    np.testing.assert_allclose(bend.force(x), f_numpy, rtol=0, atol=1e-12 * np.abs(f_numpy).max())
    assert dt == pytest.approx(bend.stable_dt(x, density, g=g), rel=1e-12)


def test_hessian_equals_central_differences_of_the_gradient():
    bend, _, x = folded_mesh(1)
    H = bend.hessian(x, project=False).toarray()
    h, fd = 1e-6, np.zeros_like(H)
    u = x.T.ravel()
    for j in range(u.size):
        up, um = u.copy(), u.copy()
        up[j] += h
        um[j] -= h
        fd[:, j] = (bend.gradient(up.reshape(-1, 3).T).T.ravel()
                    - bend.gradient(um.reshape(-1, 3).T).T.ravel()) / (2 * h)
    assert np.abs(H - fd).max() <= 1e-6 * np.abs(H).max()
    assert np.linalg.eigvalsh(H).min() < 0                                  # folded: indefinite, hence projection


def test_projected_hessian_is_symmetric_psd_and_exact_where_convex():
    bend, rest, x = folded_mesh(2)
    P = bend.hessian(x).toarray()
    np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-12 * np.abs(P).max())
    assert np.linalg.eigvalsh(P).min() >= -1e-10 * np.abs(P).max()
    # at the rest state the Hessian 2 w ∇θ ∇θᵀ is PSD already: projection changes nothing
    np.testing.assert_allclose(bend.hessian(rest).toarray(), bend.hessian(rest, project=False).toarray(),
                               rtol=0, atol=1e-9 * np.abs(P).max())


def test_rest_state_has_zero_energy_and_force_and_rigid_motions_change_nothing():
    bend, rest, x = folded_mesh(3)
    assert bend.energy(rest) == 0.0 and np.abs(bend.force(rest)).max() == 0.0
    R, shift = rotation([1.0, -2.0, 0.5], 0.9), np.array([[0.3], [-1.0], [2.0]])
    moved = R @ rest + shift
    assert bend.energy(moved) <= 1e-24 and np.abs(bend.force(moved)).max() <= 1e-10
    e, f = bend.energy(x), bend.force(x)
    assert bend.energy(R @ x + shift) == pytest.approx(e, rel=1e-10)
    np.testing.assert_allclose(bend.force(R @ x + shift), R @ f, rtol=0, atol=1e-9 * np.abs(f).max())


def test_force_has_no_net_force_and_no_net_torque():
    bend, _, x = folded_mesh(4)
    f = bend.force(x)
    scale = np.abs(f).max()
    assert np.abs(f.sum(axis=1)).max() <= 1e-12 * scale * x.shape[1]
    torque = np.cross(x, f, axis=0).sum(axis=1)
    assert np.abs(torque).max() <= 1e-12 * scale * x.shape[1]


def test_strip_bent_to_a_cylinder_converges_to_the_plate_energy_at_first_order():
    """E → ½ D ∫ (1/R)² dA on an equilateral sheet; the error halves with h (the open strip's edge)."""
    R, D, errors = 0.3, 2.0, []
    for n in (8, 16, 32, 64):
        points, tris = equilateral_strip(0.5, 0.25, n)
        bend = HingeBending(points, tris, D)
        u, v = points[0], points[1]
        bent = np.vstack([R * np.sin(u / R), v, R * (1 - np.cos(u / R))])
        exact = 0.5 * D * bend.areas.sum() / R ** 2
        errors.append(abs(bend.energy(bent) / exact - 1.0))
    assert errors[-1] < 0.011
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((rates > 0.9) & (rates < 1.1)), rates


def test_explicit_step_bound_is_stable_and_twice_it_is_not():
    """Symplectic Euler of a free plate (bending only): bounded at the bound, blows up at 2x it.

    On the equilateral plate the bound is the closed form sqrt(2/27) h² sqrt(ρt / D)."""
    points, tris = equilateral_strip(0.2, 0.2, 20)
    D, rho_t = 1e-3, 1.0
    bend = HingeBending(points, tris, D)
    density = np.full(tris.shape[1], rho_t)
    m = np.bincount(tris.ravel(), weights=np.repeat((rho_t * bend.areas / 3)[None], 3, 0).ravel())
    dt = bend.stable_dt(points, density)
    h = 0.2 / 20 * np.sqrt(3) / 2
    assert dt == pytest.approx(np.sqrt(2 / 27) * h ** 2 * np.sqrt(rho_t / D), rel=1e-9)

    def run(step, n=1500):
        rng = np.random.default_rng(0)
        x = points.copy()
        x[2] += 1e-6 * rng.standard_normal(x.shape[1])
        v = np.zeros_like(x)
        e0 = bend.energy(x)
        for _ in range(n):
            v += step * bend.force(x) / m
            x += step * v
        return (bend.energy(x) + 0.5 * np.sum(m * v * v)) / e0

    assert run(dt) < 2.0
    assert run(2.0 * dt) > 1e6


def flat_skin(bending_stiffness=0.0, **kw):
    """A 10 cm flat skin sheet over a flat target, soft overdamped normal spring, fixed rest."""
    target = triangle_strip(0.1, 0.1, nx=5, ny=5)
    skin = triangle_strip(0.1, 0.1, nx=24, ny=24)
    membrane = MembraneCorotatedLinear(youngs_modulus=2.0e4, poisson_ratio=0.3, thickness=1e-3, density=1000.0)
    args = dict(normal_stiffness=100.0, normal_damping=200.0, tangential_stiffness=50.0, tangential_damping=5.0,
                tau=np.inf, bending_stiffness=bending_stiffness)
    args.update(kw)
    return SkinModel(points=skin.points, triangles=skin.triangles, materials=membrane,
                     target_triangles=target.triangles, target_rest=target.points, **args), target


def test_bending_dt_joins_the_skins_step_with_the_cfl_factor():
    model, target = flat_skin(1.8e-6, cfl=0.5)
    assert model.bending is not None
    x = model.points
    dt, info = model.stable_dt(x, 0 * x, model.rest0)
    assert info["dt_bending"] == pytest.approx(0.5 * model.bending.stable_dt(x, model.element_density))
    assert dt == min(info["dt_bending"], info["dt_cfl"], info["dt_strain_rate"])
    plain, _ = flat_skin(0.0)
    assert plain.bending is None and "dt_bending" not in plain.stable_dt(x, 0 * x, plain.rest0)[1]
    with pytest.raises(ModelError, match="bending_stiffness"):
        flat_skin(-1.0)


@pytest.mark.parametrize("integrator", ["hybrid", "implicit"])
def test_bending_flattens_wrinkles_on_a_soft_normal_spring(integrator):
    """A 2 cm wrinkle on an overdamped normal spring (k_n = 100/s², c_n = 200/s): without bending it
    creeps at k_n / c_n = 0.5/s; skin-like bending (D = 1.8e-6 N·m, k⁴ D / ρt ≈ 1.7e4/s²) flattens it
    in 40 ms: the largest dihedral angle (the curvature) and the normal offset away from the free
    edges (where the stiffened sheet pivots) fall by far more than without."""
    amplitude, results = 1e-3, {}
    for D in (0.0, 1.8e-6):
        model, target = flat_skin(D)
        angles = HingeBending(model.points, model.triangles, 1.0).angles
        P = target.points
        control = Control(t=0.0, x_anim=model.points, v_anim=0 * model.points, target_points=P,
                          target_velocities=0 * P)
        s = model.initial_state(P)
        s.x = s.x.copy()
        s.x[2] += amplitude * np.sin(2 * np.pi * s.x[0] / 0.02) * np.sin(np.pi * s.x[1] / 0.1)
        theta0 = np.abs(angles(s.x)).max()
        out = s.copy()
        t_end = 0.04
        while s.t < t_end - 1e-12:
            if integrator == "hybrid":
                dt = min(model.stable_dt(s.x, s.v, s.rest)[0], t_end - s.t)
                hybrid.step(model, s, out, control, dt)
            else:
                implicit.step(model, s, out, control, 0.01)
            s, out = out, s
        inner = (np.abs(model.points[0] - 0.05) < 0.04) & (np.abs(model.points[1] - 0.05) < 0.04)
        results[D] = (np.abs(angles(s.x)).max() / theta0, np.abs(s.x[2, inner]).max() / amplitude)
    (theta_off, offset_off), (theta_on, offset_on) = results[0.0], results[1.8e-6]
    assert theta_off > 0.5 and offset_off > 0.5          # the membrane alone barely resists a wrinkle
    assert theta_on < 0.2 * theta_off and offset_on < 0.25 * offset_off


@pytest.mark.parametrize("integrator", ["hybrid", "implicit"])
def test_zero_bending_stiffness_is_bit_for_bit_the_model_without_bending(integrator, monkeypatch):
    """``skin_slide`` (coarse, 3 frames): the default (bending_stiffness = 0) against the membrane-only
    methods the skin had before bending existed (``LayerBase``'s), every array equal."""
    from skinsim.cases import get_case

    case = get_case("skin_slide")
    scene = case.build(case.Params(resolution="coarse", frames=3, integrator=integrator))
    assert scene.skin.bending_stiffness == 0.0 and scene.skin.bending is None
    default = list(simulate(scene))
    with monkeypatch.context() as patch:
        for name in ("elastic_force", "elastic_energy", "tangent", "stable_dt"):
            patch.setattr(SkinModel, name, getattr(LayerBase, name))
        scene = case.build(case.Params(resolution="coarse", frames=3, integrator=integrator))
        before = list(simulate(scene))
    assert len(default) == len(before) == 3
    for a, b in zip(default, before, strict=True):
        for name in ("x", "v", "rest"):
            np.testing.assert_array_equal(getattr(a.skin, name), getattr(b.skin, name))
        np.testing.assert_array_equal(a.skin.binding.triangle, b.skin.binding.triangle)
        np.testing.assert_array_equal(a.skin.binding.bary, b.skin.binding.bary)
        assert a.stats["skin"]["elastic_energy"] == b.stats["skin"]["elastic_energy"]


def test_skin_slide_with_bending_runs_and_passes_its_check():
    from skinsim.cases import get_case

    case = get_case("skin_slide")
    scene = case.build(case.Params(resolution="coarse", frames=4, speed=2.0, bending_stiffness=1.8e-6))
    assert scene.skin.bending is not None
    case.check(scene, list(simulate(scene)))
