"""SkinModel: the implicit tracking passes on a real skin, fold-safe rebinding, tracking a rotating target,
rest retargeting toward the target's pattern, and input validation (docs/design.md 2.5)."""

import numpy as np
import pytest

from skinsim import retarget as rt
from skinsim.animation import Procedural
from skinsim.binding import BindingError, bind_global, rebind_local
from skinsim.materials import MembraneBiphasic
from skinsim.mesh import MeshError, folded_strip, k_ring_triangles, sphere_surface, triangle_strip
from skinsim.model import SkinModel
from skinsim.simulate import Scene, simulate
from skinsim.state import Control

R = 0.1  # sphere radius, m
OMEGA = 2.0  # angular velocity of the rotating target, rad/s


# small meshes: one numba thread is fastest, and immune to a busy machine (conftest.py)
pytestmark = pytest.mark.usefixtures("one_numba_thread")


def soft_membrane(**kw):
    return MembraneBiphasic(youngs_modulus=kw.pop("youngs_modulus", 2.0e4), poisson_ratio=0.3, thickness=1e-3, **kw)


def sphere_skin(skin_subdivisions=2, target_subdivisions=1, **kw):
    """A skin icosphere bound to a coarser icosphere target of the same radius (skin finer than target)."""
    skin, target = sphere_surface(R, skin_subdivisions), sphere_surface(R, target_subdivisions)
    model = SkinModel(
        points=skin.points,
        triangles=skin.triangles,
        materials=kw.pop("materials", soft_membrane()),
        target_triangles=target.triangles,
        target_rest=target.points,
        **kw,
    )
    return model, target


def rotation(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotating(points, omega=OMEGA):
    """The target spinning about z at ``omega`` from t = 0, with exact velocities."""
    spin = omega * np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    return Procedural(
        lambda t: rotation(omega * t) @ points,
        rest_positions=points,
        velocity=lambda t: spin @ rotation(omega * t) @ points,
    )


def moved_target_control(target, seed=0):
    """The target rotated, shifted and given random velocities: a kinematic control of the skin step."""
    rng = np.random.default_rng(seed)
    P = rotation(0.3) @ target.points + np.array([[0.01], [-0.02], [0.005]])
    V = 0.1 * rng.normal(size=P.shape)
    return Control(t=0.01, x_anim=P, v_anim=V, target_points=P, target_velocities=V)


# ------------------------------------------------------------------------------ the tracking passes


def test_tracking_passes_equal_dense_backward_euler_with_per_vertex_maps():
    rng = np.random.default_rng(1)
    skin = sphere_surface(R, 2)
    N = skin.n_points
    maps = dict(
        normal_stiffness=10 ** rng.uniform(3, 6, N),
        tangential_stiffness=10 ** rng.uniform(0, 3, N),
        normal_damping=rng.uniform(0, 100, N),
        tangential_damping=rng.uniform(0, 10, N),
    )
    model, target = sphere_skin(**maps)
    control = moved_target_control(target)
    binding = model.initial_state(target.points).binding
    x = rotation(0.3) @ skin.points + 2e-3 * rng.normal(size=(3, N))
    v = 0.2 * rng.normal(size=(3, N))
    dt = 2e-3
    v_new = model.tracking_passes(x, v, binding, control, dt)

    # The same backward-Euler step as one dense 3N x 3N solve: (M + dt C + dt^2 K) v+ = M v - dt K (x - target)
    # + dt C v_target, with K = k_n m n n^T + k_t m T (toward p and a), n frozen in the substep.
    p, vp, n, a, va = model.tracking_targets(binding, control)
    m = model.mass
    nn = np.einsum("in,jn->nij", n, n)
    T = np.eye(3) - nn
    Kn, Kt = (model.k_n * m)[:, None, None] * nn, (model.k_t * m)[:, None, None] * T
    Cn, Ct = (model.c_n * m)[:, None, None] * nn, (model.c_t * m)[:, None, None] * T
    A = np.zeros((3 * N, 3 * N))
    rhs = np.zeros(3 * N)
    for i in range(N):
        s = slice(3 * i, 3 * i + 3)
        A[s, s] = m[i] * np.eye(3) + dt * (Cn[i] + Ct[i]) + dt * dt * (Kn[i] + Kt[i])
        rhs[s] = (
            m[i] * v[:, i]
            - dt * (Kn[i] @ (x[:, i] - p[:, i]) + Kt[i] @ (x[:, i] - a[:, i]))
            + dt * (Cn[i] @ vp[:, i] + Ct[i] @ va[:, i])
        )
    v_dense = np.linalg.solve(A, rhs).reshape(N, 3).T
    np.testing.assert_allclose(v_new, v_dense, rtol=0, atol=1e-12 * np.abs(v_dense).max())

    # ... and it is the backward-Euler step of the model's own (explicit) tracking force:
    # m (v+ - v) = dt f(x + dt v+, v+)
    f = model.tracking_forces(x + dt * v_new, v_new, binding, control)
    residual = m * (v_new - v) - dt * f
    assert np.abs(residual).max() < 1e-12 * np.abs(dt * f).max()


def test_normal_pass_converges_to_exact_projection_as_k_n_grows():
    rng = np.random.default_rng(2)
    model0, target = sphere_skin()
    control = moved_target_control(target, seed=3)
    binding = model0.initial_state(target.points).binding
    x = rotation(0.3) @ model0.points + 3e-3 * rng.normal(size=model0.points.shape)
    v = 0.3 * rng.normal(size=x.shape)
    dt = 1e-3
    offsets = []
    stiffnesses = [1e2, 1e4, 1e6, 1e8, 1e10, np.inf]
    for k_n in stiffnesses:
        model, _ = sphere_skin(normal_stiffness=k_n, normal_damping=10.0)
        p, _, n, _, _ = model.tracking_targets(binding, control)
        v_new = model.tracking_passes(x, v, binding, control, dt)
        offsets.append(np.abs(np.einsum("in,in->n", n, x + dt * v_new - p)).max())
    offsets = np.array(offsets)
    assert np.all(np.diff(offsets) < 0), f"normal offsets {offsets} must fall as k_n grows"
    # the offset left by a finite stiffness is the free one divided by (1 + dt c_n + dt^2 k_n) ...
    denominators = [1 + dt * 10.0 + dt * dt * k for k in stiffnesses[:-1]]
    np.testing.assert_allclose(offsets[:-1] * denominators, offsets[0] * denominators[0], rtol=1e-9)
    # ... and k_n = inf is the exact projection onto the target's tangent plane at the binding point
    assert offsets[-1] < 1e-15


# ------------------------------------------------------------------------------ fold-safe rebinding


@pytest.mark.parametrize("rebind_tolerance", [0.0, 0.05])
def test_skin_binding_does_not_cross_fold(rebind_tolerance):
    gap = 0.02
    fold = folded_strip(gap=gap)
    P, tris = fold.points, fold.triangles
    patch = triangle_strip(length=0.04, width=0.04, nx=2, ny=2, origin=(0.4, 0.18, 0.001))
    model = SkinModel(
        points=patch.points,
        triangles=patch.triangles,
        materials=soft_membrane(),
        target_triangles=tris,
        target_rest=P,
        rebind_tolerance=rebind_tolerance,
    )
    control = Control(t=0.0, x_anim=P, v_anim=np.zeros_like(P), target_points=P, target_velocities=np.zeros_like(P))
    binding = model.initial_state(P).binding
    assert np.allclose(binding.points(P, tris)[2], 0.0)  # bound to the lower sheet
    x = patch.points.copy()
    for _ in range(15):  # push the skin up toward the upper sheet, sliding along, rebinding each step
        x = x + np.array([[0.01], [0.0], [0.001]])
        binding = model.rebind(x, binding, control)
    assert np.all(x[2] > 0.75 * gap)  # now much closer to the upper sheet
    local = binding.points(P, tris)
    np.testing.assert_allclose(local[2], 0.0, atol=1e-12)  # local: still on the lower sheet ...
    np.testing.assert_allclose(local[:2], x[:2], atol=1e-12)  # ... right below the vertices
    p, _, n, _, _ = model.tracking_targets(binding, control)
    np.testing.assert_allclose(np.abs(n[2]), 1.0, atol=1e-9)  # the normal force pulls straight down
    global_points = bind_global(x, P, tris).points(P, tris)
    np.testing.assert_allclose(global_points[2], gap, atol=1e-12)  # the global closest point jumps the gap


def test_lazy_rebinding_stays_within_its_tolerance_of_the_exact_binding():
    model_exact, target = sphere_skin(rebind_tolerance=0.0)
    model_lazy, _ = sphere_skin(rebind_tolerance=0.05)
    P, tris = target.points, target.triangles
    control = Control(t=0.0, x_anim=P, v_anim=0 * P, target_points=P, target_velocities=0 * P)
    exact = lazy = model_exact.initial_state(P).binding
    skipped = 0
    for k in range(1, 40):  # the skin slides slowly over the target: a small rotation per step
        x = rotation(0.002 * k) @ model_exact.points
        exact = model_exact.rebind(x, exact, control)
        previous = lazy
        lazy = model_lazy.rebind(x, lazy, control)
        skipped += int(np.sum((lazy.triangle == previous.triangle) & np.all(lazy.bary == previous.bary, axis=0)))
        gap = np.linalg.norm(lazy.points(P, tris) - exact.points(P, tris), axis=0)
        # within the tolerance in the bound triangle's plane; where the exact point is on a neighbour
        # tilted by the dihedral angle (~0.36 rad on this coarse target) the distance grows by ~1/cos
        allowed = 0.05 * model_lazy.target_size[lazy.triangle] / np.cos(0.4)
        assert np.all(gap <= allowed), (k, (gap / allowed).max())
    assert skipped > 0.5 * 39 * model_exact.n_points  # most vertices were not searched on most steps


def test_compiled_rebind_equals_the_vectorized_path():
    rng = np.random.default_rng(4)
    fold = folded_strip(gap=0.02)
    P, tris = fold.points, fold.triangles
    P = P + 1e-3 * rng.normal(size=P.shape)
    tris = np.hstack([tris, tris[:, :5]])  # a few duplicate faces: ties
    P2 = P.copy()
    tris[2, 7] = tris[1, 7]  # one degenerate (segment) triangle
    rings = k_ring_triangles(tris, 2, P.shape[1])
    q = np.vstack([rng.uniform(-0.1, 1.0, 3000), rng.uniform(0, 0.4, 3000), rng.uniform(-0.01, 0.03, 3000)])
    binding = bind_global(q, P2, tris)
    q_new = q + 0.02 * rng.normal(size=q.shape)
    for keep in (None, np.full(tris.shape[1], 0.01)):
        compiled = rebind_local(q_new, P2, tris, binding, rings, keep_within=keep)
        vectorized = rebind_local(q_new, P2, tris, binding, rings, keep_within=keep, backend="numpy")
        np.testing.assert_array_equal(compiled.triangle, vectorized.triangle)
        np.testing.assert_allclose(compiled.bary, vectorized.bary, rtol=0, atol=1e-14)


# ------------------------------------------------------------------------------ a rotating target


def run_rotating(frames=8, **kw):
    """Skin-only scene on a rigidly rotating sphere; per frame the model's measures and the skin state."""
    model, target = sphere_skin(**kw)
    scene = Scene(name="rotating_sphere", frames=frames, skin=model, skin_target=rotating(target.points))
    out = []
    for frame in simulate(scene):  # the loop reuses its two states: keep a copy of each frame's
        frame.skin = frame.skin.copy()
        out.append(frame)
    return model, out


def test_normal_offset_vanishes_as_k_n_grows_on_a_rotating_sphere():
    # Exact rebinding here: the lazy tolerance adds its own small floor (see the next test).
    settled = []
    for k_n in (1e3, 1e4, 1e5):
        _, frames = run_rotating(normal_stiffness=k_n, rebind_tolerance=0.0)
        settled.append(max(f.stats["skin"]["normal_offset_max"] for f in frames[4:]))
    settled = np.array(settled)
    h = 0.6 * R  # edge of the coarse target
    assert np.all(np.diff(settled) < 0), f"settled normal offsets {settled} m must fall with k_n"
    assert settled[-1] < 1e-2 * h, settled
    assert settled[0] / settled[-1] > 10, settled


def test_lazy_rebinding_adds_a_normal_offset_within_tolerance_times_the_target_facet_angle():
    model, frames = run_rotating(normal_stiffness=1e5, rebind_tolerance=0.05)
    offset = max(f.stats["skin"]["normal_offset_max"] for f in frames[4:])
    # a binding up to eta sqrt(2A) behind on a facet tilted by at most the Phong-vs-face angle theta
    P, tris = model.target_rest, model.target_triangles
    from skinsim.binding import vertex_normals

    vn = vertex_normals(P, tris)
    face = np.cross(P[:, tris[1]] - P[:, tris[0]], P[:, tris[2]] - P[:, tris[0]], axis=0)
    face /= np.linalg.norm(face, axis=0)
    sin_theta = max(np.linalg.norm(np.cross(vn[:, tris[i]], face, axis=0), axis=0).max() for i in range(3))
    bound = 0.05 * model.target_size.max() * sin_theta
    assert offset < bound, (offset, bound)


def test_sliding_on_a_rotating_sphere_is_bounded_and_falls_with_k_t():
    # The skin starts at rest on a target already spinning at omega: the relative speed omega r <= omega R
    # is taken up by the tangential spring; energy bounds the (mass-weighted rms) slide by omega R / sqrt(k_t).
    slides = []
    for k_t in (20.0, 200.0, 2000.0):
        model, frames = run_rotating(tangential_stiffness=k_t, tangential_damping=0.0)
        rms = []
        for f in frames:
            _, _, n, a, _ = model.tracking_targets(f.skin.binding, f.skin_control)
            slide = f.skin.x - a
            slide -= np.einsum("in,in->n", n, slide) * n
            rms.append(np.sqrt(np.sum(model.mass * np.einsum("in,in->n", slide, slide)) / model.mass.sum()))
        bound = OMEGA * R / np.sqrt(k_t)
        assert max(rms) < 1.1 * bound, (k_t, max(rms), bound)
        slides.append(max(f.stats["skin"]["sliding_max"] for f in frames))
    assert np.all(np.diff(slides) < 0), f"max sliding {slides} m must fall as k_t grows"


def test_rest_metric_converges_to_the_metric_of_the_home_points():
    model, frames = run_rotating(tau=0.005)
    errors = []
    for f in [None] + frames:
        state = model.initial_state(model.target_rest) if f is None else f.skin
        P = model.target_rest if f is None else f.skin_control.target_points
        G = rt.metric(state.rest)
        G_target = rt.target_metric(model.home.points(P, model.target_triangles)[:, model.triangles])
        errors.append(np.abs(G - G_target).max() / np.abs(G_target).max())
    assert errors[0] > 1e-2  # the skin's own rest is not the target's pattern ...
    assert errors[-1] < 1e-9, errors  # ... and after 60 tau it is, while the target has turned 0.67 rad


# ------------------------------------------------------------------------------ the skin's own report


def test_measures_count_skin_triangles_facing_against_the_target():
    model, target = sphere_skin()
    state = model.initial_state(target.points)
    control = Control(
        t=0.0,
        x_anim=target.points,
        v_anim=0 * target.points,
        target_points=target.points,
        target_velocities=0 * target.points,
    )
    assert model.measures(state, control)["inverted_elements"] == 0
    skin = sphere_surface(R, 2)
    inside_out = SkinModel(
        points=skin.points,
        triangles=skin.triangles[[0, 2, 1]],
        materials=soft_membrane(),
        target_triangles=target.triangles,
        target_rest=target.points,
    )
    report = inside_out.measures(inside_out.initial_state(target.points), control)
    assert report["inverted_elements"] == inside_out.n_elements
    assert report["min_J"] < 0


# ------------------------------------------------------------------------------ bad input


def skin_model(points, triangles, **kw):
    target = sphere_surface(R, 1)
    return SkinModel(
        points=points,
        triangles=triangles,
        materials=soft_membrane(),
        target_triangles=target.triangles,
        target_rest=target.points,
        **kw,
    )


def test_non_manifold_skin_edges_are_named():
    skin = sphere_surface(R, 2)
    a, b = skin.triangles[0, 0], skin.triangles[1, 0]  # an edge of triangle 0
    apex = 0.5 * (skin.points[:, a] + skin.points[:, b]) + np.array([0.0, 0.0, 0.05])
    points = np.hstack([skin.points, apex[:, None]])
    triangles = np.hstack([skin.triangles, [[a], [b], [points.shape[1] - 1]]])  # a third triangle on it
    with pytest.raises(MeshError, match="non-manifold") as info:
        skin_model(points, triangles)
    assert "skin" in str(info.value)
    assert skin.n_triangles in info.value.ids and 0 in info.value.ids


def test_unreferenced_skin_vertices_are_named():
    skin = sphere_surface(R, 2)
    points = np.hstack([skin.points, [[0.0], [0.0], [0.0]]])
    with pytest.raises(MeshError, match="unreferenced") as info:
        skin_model(points, skin.triangles)
    assert str(skin.n_points) in str(info.value)


def test_duplicate_skin_vertices_name_the_vertices_and_their_triangles():
    skin = sphere_surface(R, 2)
    points = np.hstack([skin.points, skin.points[:, :1]])  # a copy of vertex 0 ...
    triangles = skin.triangles.copy()
    t = int(np.flatnonzero((triangles == 0).any(axis=0))[0])
    triangles[triangles[:, t] == 0, t] = points.shape[1] - 1  # ... used by one of its triangles
    with pytest.raises(MeshError, match="coincident") as info:
        skin_model(points, triangles)
    message = str(info.value)
    assert "0" in message and str(points.shape[1] - 1) in message
    assert "skin triangles [" in message and str(t) in message.split("skin triangles")[1]


def test_zero_area_skin_triangles_are_named():
    skin = sphere_surface(R, 2)
    points = skin.points.copy()
    a, b, c = skin.triangles[:, 17]
    points[:, a] = 0.5 * (points[:, b] + points[:, c])  # triangle 17 collapses onto an edge
    with pytest.raises(MeshError, match="zero-area") as info:
        skin_model(points, skin.triangles)
    assert 17 in info.value.ids


def test_skin_vertex_beyond_reach_of_the_target_is_reported():
    skin = sphere_surface(R, 2)
    points = skin.points.copy()
    points[:, 5] *= 3.0  # a spike far off the target
    with pytest.raises(BindingError, match="max_binding_distance") as info:
        skin_model(points, skin.triangles)
    assert info.value.vertices.tolist() == [5]
    # an explicit reach applies the same way; inf binds it anyway
    with pytest.raises(BindingError) as info:
        skin_model(skin.points, skin.triangles, max_binding_distance=1e-5)
    assert info.value.vertices.size > 0
    model = skin_model(points, skin.triangles, max_binding_distance=np.inf)
    assert model.home.triangle[5] >= 0


def test_target_out_of_reach_at_the_start_of_a_run_is_reported():
    model, target = sphere_skin()
    with pytest.raises(BindingError, match="t = 0"):
        model.initial_state(target.points + 1.0)


# ------------------------------------------------------------------------------ the tutorial case


def test_skin_slide_tutorial_runs_and_passes_its_check():
    from skinsim.cases.tutorial import skin_slide

    params = skin_slide.Params(resolution="coarse", frames=12, speed=2.0)
    scene = skin_slide.build(params)
    result = skin_slide.check(scene, list(simulate(scene)))
    assert result["sliding_max"] > 1e-3  # the skin does slide over the twisting target ...
    assert result["normal_offset_relative"] < 0.02  # ... and keeps its profile


@pytest.mark.parametrize(
    "setting, value",
    [
        ("cfl", 0.0),
        ("cfl", 1.5),
        ("max_strain_step", 0.0),
        ("max_strain_step", -1.0),
        ("damping_alpha", -1.0),
        ("damping_beta", np.nan),
    ],  # fmt: skip
)
def test_skin_rejects_a_bad_step_setting_by_name_as_the_flesh_does(setting, value):
    """The skin's Courant number, strain cap and damping are checked when it is built (the flesh's
    rule: one line naming the setting), not found out as a failed first step."""
    from skinsim.model import ModelError

    with pytest.raises(ModelError, match=rf"^{setting}: must be"):
        sphere_skin(**{setting: value})


def test_the_flagship_names_the_skin_when_a_skin_setting_is_bad():
    from skinsim.cases.tutorial import flagship
    from skinsim.model import ModelError

    with pytest.raises(ModelError, match=r"^skin: max_strain_step: must be > 0.*skin_\* parameter"):
        flagship.build(flagship.Params(resolution="coarse", skin_max_strain_step=-1.0))
