"""Art direction (docs/design.md §1.3): region maps validate their input; the post edit is the simulation at
w = 1, the animation (flesh) / no sliding (skin) at w = 0 and linear in w, per region and per layer;
per-region stiffness, τ and tracking maps reach the models; an inactive region follows the animation
exactly and costs nothing, and an active island is held by the animated region around it.

Scenes: the jiggling limb (flesh only, coarse) and the limb with a loose skin on its boundary surface
(flesh then skin), simulated once per module; skin-only edits on hand-made frames.
"""

import json

import meshio
import numpy as np
import pytest

from skinsim import artdirect as ad
from skinsim import materials
from skinsim.edit import edit_frames, edit_run
from skinsim.animation import Procedural
from skinsim.cases.tutorial import jiggle_limb
from skinsim.mesh import sphere_surface
from skinsim.model import FleshModel, SkinModel
from skinsim.simulate import Frame, Scene, simulate
from skinsim.state import State

from helpers import count_element_evaluations, limb_with_skin

COARSE = jiggle_limb.Params(resolution="coarse")


def limb_flesh(**kw) -> FleshModel:
    """The coarse limb's flesh, rebuilt with the given FleshModel arguments."""
    f = jiggle_limb.build(COARSE).flesh
    args = dict(points=f.points, tets=f.tets, materials=f.materials, animation=f.animation,
                kinematic=f.kinematic, tau=f.tau)
    args.update(kw)
    return FleshModel(**args)


def two_layer_scene(frames=3) -> Scene:
    """The limb's flesh with a loose skin on its boundary surface (k_t low, so it slides)."""
    return limb_with_skin(fps=48.0, youngs_modulus=1e4, frames=frames, tangential_stiffness=5.0)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The two-layer scene run into a directory; its frames (states kept in memory)."""
    from skinsim.runner import run_scene

    scene = two_layer_scene()
    out = tmp_path_factory.mktemp("run") / "sim"
    result = run_scene(scene, out, render=False, progress=None)
    assert result.status == "complete", result.message
    return scene, result.frames, out   # positions, velocities, bindings; the last frame's rest too


def home_on(scene, flesh_x):
    return scene.skin.home_points(flesh_x[:, scene.skin_target_nodes])


def finite(frames):
    return all(np.isfinite(getattr(f, layer).x).all() and np.isfinite(getattr(f, layer).v).all()
               for f in frames for layer in ("flesh", "skin") if getattr(f, layer) is not None)


# --------------------------------------------------------------------------------------------
# maps


def test_check_map_names_the_map_and_the_bad_items():
    assert np.array_equal(ad.check_map(0.5, 4, "w"), np.full(4, 0.5))
    with pytest.raises(ad.MapError, match=r"volume_weights: expected a scalar or 4 values, one for each of "
                                          r"the flesh nodes; got shape \(3,\)"):
        ad.check_map(np.ones(3), 4, "volume_weights", what="flesh nodes")
    with pytest.raises(ad.MapError, match=r"w: NaN at flesh nodes \[1, 3\]"):
        ad.check_map([0.0, np.nan, 1.0, np.nan], 4, "w", what="flesh nodes")
    with pytest.raises(ad.MapError, match=r"w: values below 0 at vertices \[2\] \(smallest -0.5\)"):
        ad.check_map([0.0, 1.0, -0.5], 3, "w")
    with pytest.raises(ad.MapError, match=r"w: infinite values at vertices \[0\]"):
        ad.check_map([np.inf, 1.0], 2, "w")
    assert ad.check_map([np.inf, 1.0], 2, "tau", allow_inf=True)[0] == np.inf
    with pytest.raises(ad.MapError, match=r"scale: values must be > 0; zero or negative at tets \[1\]"):
        ad.check_map([1.0, 0.0], 2, "scale", what="tets", positive=True)


def test_set_maps_put_the_inside_value_on_the_set_and_name_bad_ids():
    w = ad.set_map(5, [1, 3], inside=0.2, outside=1.0)
    assert np.array_equal(w, [1.0, 0.2, 1.0, 0.2, 1.0])
    assert np.array_equal(ad.set_map(3, np.array([True, False, True])), [1.0, 0.0, 1.0])
    with pytest.raises(ad.MapError, match=r"belly: ids out of range \[0, 5\) in the set: \[5, 7\]"):
        ad.set_map(5, [0, 5, 7], name="belly")
    sets = {"belly": np.array([0, 2]), "arm": np.array([1])}
    assert np.array_equal(ad.named_set_map(sets, "belly", 3, what="tets"), [1.0, 0.0, 1.0])
    with pytest.raises(ad.MapError, match=r"'leg': no such set \(sets: arm, belly\)"):
        ad.named_set_map(sets, "leg", 3)


@pytest.mark.parametrize("shape, inside_point, surface_point", [
    (ad.Sphere(center=(0.0, 0.0, 0.0), radius=1.0), (0.2, 0.1, 0.0), (1.0, 0.0, 0.0)),
    (ad.Box(lower=(-1.0, -2.0, -3.0), upper=(1.0, 2.0, 3.0)), (0.5, 1.0, 2.0), (1.0, 0.0, 0.0)),
    (ad.HalfSpace(point=(1.0, 0.0, 0.0), normal=(-3.0, 0.0, 0.0)), (0.0, 5.0, 5.0), (1.0, 0.0, 0.0)),
])
def test_falloff_is_inside_within_the_shape_outside_beyond_the_width_and_smooth_between(
        shape, inside_point, surface_point):
    width = 0.4
    # along +x from the surface point: distance d outside the shape
    d = np.linspace(-0.2, 0.6, 81)
    points = np.array(surface_point)[:, None] + np.outer([1.0, 0.0, 0.0], d)
    points = np.hstack([points, np.array(inside_point)[:, None]])
    w = ad.falloff_map(points, shape, width, inside=2.0, outside=0.5)
    np.testing.assert_allclose(shape.signed_distance(points[:, :-1]), d, atol=1e-12)
    assert w[-1] == 2.0                                  # deep inside
    assert np.all(w[:-1][d <= 0] == 2.0) and np.all(w[:-1][d >= width] == 0.5)
    np.testing.assert_allclose(w[np.argmin(np.abs(d - width / 2))], 1.25, atol=1e-12)  # smoothstep midpoint
    assert np.all(np.diff(w[:-1]) <= 1e-15)                # monotone from inside to outside
    hard = ad.falloff_map(points, shape, 0.0, inside=1.0, outside=0.0)
    away = np.abs(d) > 1e-9
    assert np.array_equal(hard[:-1][away], (d[away] < 0).astype(float))


def test_shapes_and_falloffs_reject_bad_parameters():
    with pytest.raises(ad.MapError, match="Sphere.radius"):
        ad.Sphere((0, 0, 0), -1.0)
    with pytest.raises(ad.MapError, match="Box: upper must exceed lower"):
        ad.Box((0, 0, 0), (1, 0, 1))
    with pytest.raises(ad.MapError, match="HalfSpace.normal"):
        ad.HalfSpace((0, 0, 0), (0, 0, 0))
    with pytest.raises(ad.MapError, match="soft: width"):
        ad.falloff_map(np.zeros((3, 2)), ad.Sphere((0, 0, 0), 1.0), -1.0, name="soft")


def test_point_data_map_reads_a_field_and_names_what_is_wrong(tmp_path):
    points = np.random.default_rng(0).random((5, 3))
    cells = [("triangle", np.array([[0, 1, 2], [2, 3, 4]]))]
    path = tmp_path / "paint.vtu"
    meshio.write(path, meshio.Mesh(points, cells, point_data={
        "jiggle": np.array([0.0, 0.5, 1.0, 1.5, 2.0]), "rgb": np.arange(15.0).reshape(5, 3),
        "bad": np.array([0.0, np.nan, 1.0, 1.0, -1.0])}))
    np.testing.assert_array_equal(ad.point_data_map(path, "jiggle", n=5), [0.0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_array_equal(ad.point_data_map(path, "rgb", component=1), [1, 4, 7, 10, 13])
    np.testing.assert_array_equal(ad.point_data_map(path, "jiggle", node_map=[4, 0]), [2.0, 0.0])
    with pytest.raises(ad.MapError, match=r"'slide': no such field \(point data: bad, jiggle, rgb\)"):
        ad.point_data_map(path, "slide")
    with pytest.raises(ad.MapError, match="3 components; pick one with component="):
        ad.point_data_map(path, "rgb")
    with pytest.raises(ad.MapError, match=r"'bad'.*NaN at vertices \[1\]"):
        ad.point_data_map(path, "bad")
    with pytest.raises(ad.MapError, match="5 values for 7 vertices"):
        ad.point_data_map(path, "jiggle", n=7)
    with pytest.raises(ad.MapError, match="cannot read mesh"):
        ad.point_data_map(tmp_path / "missing.vtu", "jiggle")


def test_vertex_and_element_maps_convert_by_means():
    flesh = limb_flesh()
    X, tets = flesh.points, flesh.tets
    linear = 2.0 * X[0] + 3.0
    per_tet = ad.vertex_to_element(linear, tets)
    np.testing.assert_allclose(per_tet, 2.0 * ad.centroids(X, tets)[0] + 3.0, rtol=1e-12)  # exact for linear
    back = ad.element_to_vertex(np.full(tets.shape[1], 0.7), tets, X.shape[1])
    np.testing.assert_allclose(back, 0.7, rtol=1e-15)      # constants survive both ways
    with pytest.raises(ad.MapError, match=r"m: vertices \[3\] belong to no element"):
        ad.element_to_vertex([1.0], np.array([[0], [1], [2]]), 4, name="m")
    assert ad.element_to_vertex([1.0], np.array([[0], [1], [2]]), 4, fill=0.0)[3] == 0.0
    with pytest.raises(ad.MapError, match="NaN at vertices"):
        ad.vertex_to_element(np.full(X.shape[1], np.nan), tets)


# --------------------------------------------------------------------------------------------
# maps as simulation parameters


def test_per_region_stiffness_and_tau_reach_the_flesh_model():
    base = limb_flesh()
    tets = base.tets
    c = ad.centroids(base.points, tets)
    region = c[0] > 0.0                                    # the forearm
    stiffness = np.where(region, 3.0, 1.0)
    tau = np.where(region, 0.2, 0.0)
    kw = ad.flesh_maps(tets, base.materials, stiffness=stiffness, tau=tau)
    model = limb_flesh(**kw)
    E_base = base.materials[0].youngs_modulus
    E_tet = np.array([m.youngs_modulus for m in model.materials])[model.element_material]
    np.testing.assert_allclose(E_tet, stiffness * E_base, rtol=1e-15)   # two levels: exact
    assert len(model.materials) == 2
    np.testing.assert_array_equal(model.tau, tau)
    asm = model.assembler                                  # the assembler evaluates the scaled materials
    mu = np.array([m.mu for m in asm.materials])[asm.material_index]
    np.testing.assert_allclose(mu, np.where(region, 3.0, 1.0) * base.materials[0].mu, rtol=1e-15)

    smooth = 1.0 + 4.0 * (c[0] - c[0].min()) / np.ptp(c[0])             # 1 .. 5 continuously
    kw = ad.flesh_maps(tets, base.materials, stiffness=smooth, levels=6)
    E_tet = np.array([m.youngs_modulus for m in kw["materials"]])[kw["element_material"]]
    bound = 5.0 ** (1 / 12) - 1                                          # (max/min)^(1/2L) − 1
    assert len(kw["materials"]) <= 6
    assert np.max(np.abs(E_tet / (smooth * E_base) - 1)) <= bound + 1e-12


def test_flesh_maps_validate_their_maps():
    base = limb_flesh()
    with pytest.raises(ad.MapError, match="a per-vertex map\\? convert it with vertex_to_element"):
        ad.flesh_maps(base.tets, base.materials, stiffness=np.ones(base.n_points))
    with pytest.raises(ad.MapError, match=r"stiffness: values must be > 0; zero or negative at tets \[0\]"):
        ad.flesh_maps(base.tets, base.materials, stiffness=np.r_[0.0, np.ones(base.n_elements - 1)])
    with pytest.raises(ad.MapError, match="tau: NaN at tets"):
        ad.flesh_maps(base.tets, base.materials, tau=np.full(base.n_elements, np.nan))
    with pytest.raises(ad.MapError, match="not both"):
        ad.flesh_maps(base.tets, base.materials, active=np.ones(base.n_elements, bool),
                      active_nodes=np.ones(base.n_points, bool))
    with pytest.raises(ad.MapError, match="no tet is active"):
        ad.flesh_maps(base.tets, base.materials, active_nodes=np.zeros(base.n_points, bool))


def test_skin_maps_reach_the_skin_model():
    skin, target = sphere_surface(0.1, 2), sphere_surface(0.1, 1)
    N, T = skin.n_points, skin.triangles.shape[1]
    membrane = materials.MembraneBiphasic(youngs_modulus=2e4, poisson_ratio=0.3, thickness=1e-3)
    up = skin.points[2] > 0
    upper_triangles = ad.centroids(skin.points, skin.triangles)[2] > 0
    kw = ad.skin_maps(skin.triangles, membrane, tangential_stiffness=np.where(up, 5.0, 50.0),
                      normal_stiffness=1e5, stiffness=np.where(upper_triangles, 2.0, 1.0))
    model = SkinModel(points=skin.points, triangles=skin.triangles, target_triangles=target.triangles,
                      target_rest=target.points, **kw)
    np.testing.assert_array_equal(model.k_t, np.where(up, 5.0, 50.0))
    np.testing.assert_array_equal(model.k_n, np.full(N, 1e5))
    assert model.element_material.shape == (T,) and len(model.materials) == 2
    with pytest.raises(ad.MapError, match=r"tangential_stiffness: values below 0 at skin vertices \[0\]"):
        ad.skin_maps(skin.triangles, membrane, tangential_stiffness=np.r_[-1.0, np.ones(N - 1)])


# --------------------------------------------------------------------------------------------
# activity


def test_inactive_region_follows_the_animation_exactly_and_costs_nothing():
    full = limb_flesh()
    upper_arm = full.points[0] < 0.0                          # paint the forearm active, the rest not
    kw = ad.flesh_maps(full.tets, full.materials, active_nodes=~upper_arm, kinematic=full.kinematic)
    half = limb_flesh(**kw)
    assert half.n_active_elements == int(kw["active"].sum()) < 0.6 * full.n_elements
    assert half.assembler.nelems == half.n_active_elements
    assert np.all(half.kinematic[upper_arm]) and np.all(half.kinematic[full.kinematic])

    counts = {}
    for name, model in (("full", full), ("half", half)):
        counter = count_element_evaluations(model)
        scene = Scene(name=name, fps=24.0, frames=2, flesh=model)
        frames = list(simulate(scene))
        counts[name] = counter
        assert all(f.stats["flesh"]["active_elements"] == model.n_active_elements for f in frames)
        assert not any(f.stats["flesh"]["nan"] for f in frames)
    assert counts["half"]["elements"] == counts["half"]["passes"] * half.n_active_elements
    assert counts["half"]["elements"] < 0.6 * counts["full"]["elements"]
    for f in frames:                                          # the half-active run
        error = np.abs(f.flesh.x[:, upper_arm] - f.flesh_control.x_anim[:, upper_arm]).max()
        assert error <= 1e-12 * COARSE.length
        moved = np.abs(f.flesh.x[:, ~half.kinematic] - f.flesh_control.x_anim[:, ~half.kinematic]).max()
    assert moved > 1e-4                                       # the active forearm still jiggles


def test_an_active_island_is_held_by_the_animated_region_around_it():
    """An active region with no bone inside: the nodes it shares with inactive tets are attachments
    (unattached, retargeting alone fixes no position and the island drifts off the limb)."""
    base = limb_flesh()
    c = ad.centroids(base.points, base.tets)
    island = (np.hypot(c[1], c[2]) > 0.035) & (c[0] > 0.05)
    model = limb_flesh(active=island)
    nodes = np.unique(model.tets[:, island])
    assert not base.kinematic[nodes].any() and model.free[nodes].any()
    worst = 0.0
    for f in simulate(Scene(name="island", fps=24.0, frames=5, flesh=model)):
        off = f.flesh.x[:, nodes] - f.flesh_control.x_anim[:, nodes]
        worst = max(worst, np.linalg.norm(off, axis=0).max())
    assert 1e-5 < worst < 0.1 * COARSE.radius


# --------------------------------------------------------------------------------------------
# the post edit


def test_edit_with_unit_weights_is_the_simulation(run):
    scene, frames, _ = run
    ones = np.ones(scene.skin.n_points)
    for edited in (edit_frames(scene, frames), edit_frames(scene, frames, 1.0, ones)):
        for f, e in zip(frames, edited, strict=True):
            assert np.array_equal(e.flesh.x, f.flesh.x) and np.array_equal(e.skin.x, f.skin.x)
            assert np.array_equal(e.flesh.v, f.flesh.v) and np.array_equal(e.skin.v, f.skin.v)


def test_edit_with_zero_weights_is_the_animation_without_sliding(run):
    scene, frames, _ = run
    edited = edit_frames(scene, frames, volume_weights=0.0, slide_weights=0.0)
    assert finite(edited)
    for f, e in zip(frames, edited, strict=True):
        assert np.array_equal(e.flesh.x, f.flesh_control.x_anim)
        assert np.array_equal(e.flesh.v, f.flesh_control.v_anim)
        # the skin stuck to its home point on the animated surface
        np.testing.assert_allclose(e.skin.x, home_on(scene, f.flesh_control.x_anim), rtol=0, atol=1e-15)
    last = edited[-1].stats
    assert last["edit"] == {"flesh": True, "skin": True} and last["skin"]["sliding_max"] < 1e-12
    # the simulation did move: the edit removed something
    assert np.abs(frames[-1].flesh.x - frames[-1].flesh_control.x_anim).max() > 1e-3
    assert frames[-1].stats["skin"]["sliding_max"] > 1e-3


def test_edit_is_linear_in_the_weights(run):
    scene, frames, _ = run
    f = frames[-1]
    x = {w: edit_frames(scene, [f], volume_weights=w)[0] for w in (0.0, 0.5, 1.0, 2.0)}
    np.testing.assert_allclose(x[0.5].flesh.x, 0.5 * (x[0.0].flesh.x + x[1.0].flesh.x), rtol=0, atol=1e-15)
    np.testing.assert_allclose(x[2.0].flesh.x - x[1.0].flesh.x, x[1.0].flesh.x - x[0.0].flesh.x, atol=1e-15)
    for volume in (1.0, 0.3):                        # linear in the slide weight at any flesh edit
        s = {w: edit_frames(scene, [f], volume, w)[0].skin.x for w in (0.0, 0.5, 1.0)}
        np.testing.assert_allclose(s[0.5], 0.5 * (s[0.0] + s[1.0]), rtol=0, atol=1e-15)
        flesh = x[0.0].flesh.x + volume * (x[1.0].flesh.x - x[0.0].flesh.x)
        np.testing.assert_allclose(s[0.0], home_on(scene, flesh), atol=1e-15)


def test_two_regions_edit_independently(run):
    scene, frames, _ = run
    f = frames[-1]
    X = scene.flesh.points
    a, b = X[0] < -0.05, X[0] > 0.05
    wa = np.where(a, 0.3, 1.0)
    wb = np.where(b, 1.8, 1.0)
    both = np.where(a, 0.3, np.where(b, 1.8, 1.0))
    ea, eb, ab = (edit_frames(scene, [f], volume_weights=w)[0].flesh.x for w in (wa, wb, both))
    assert np.array_equal(ab[:, a], ea[:, a]) and np.array_equal(ab[:, b], eb[:, b])
    assert np.array_equal(ab[:, ~(a | b)], f.flesh.x[:, ~(a | b)])
    S = scene.skin.points
    sa, sb = np.where(S[0] < 0, 0.0, 1.0), np.where(S[0] >= 0, 2.0, 1.0)
    ka, kb, kab = (edit_frames(scene, [f], slide_weights=w)[0].skin.x for w in (sa, sb, sa * sb))
    left = S[0] < 0
    assert np.array_equal(kab[:, left], ka[:, left]) and np.array_equal(kab[:, ~left], kb[:, ~left])


def test_flesh_and_skin_edits_are_independent_and_the_skin_rides_the_edited_flesh(run):
    scene, frames, _ = run
    f = frames[-1]
    sim = edit_frames(scene, [f])[0]
    slid = edit_frames(scene, [f], slide_weights=0.2)[0]
    assert np.array_equal(slid.flesh.x, sim.flesh.x)               # the slide never touches the flesh
    flesh_edit = edit_frames(scene, [f], volume_weights=0.0)[0]
    both = edit_frames(scene, [f], volume_weights=0.0, slide_weights=0.2)[0]
    assert np.array_equal(both.flesh.x, flesh_edit.flesh.x)
    # w_slide = 1 on an edited flesh: the skin keeps its simulated offset from its home point, on the
    # edited surface (rotated with the surface normal, so its length is kept)
    a_sim, a_edit = home_on(scene, f.flesh.x), home_on(scene, flesh_edit.flesh.x)
    np.testing.assert_allclose(np.linalg.norm(flesh_edit.skin.x - a_edit, axis=0),
                               np.linalg.norm(f.skin.x - a_sim, axis=0), rtol=1e-9, atol=1e-15)
    assert np.abs(a_edit - a_sim).max() > 1e-3                     # the surface did move under it


def test_skin_only_edit_sticks_to_the_home_points_of_the_animated_surface():
    skin, target = sphere_surface(0.1, 2), sphere_surface(0.1, 1)
    model = SkinModel(points=skin.points, triangles=skin.triangles, target_triangles=target.triangles,
                      target_rest=target.points,
                      materials=materials.MembraneCorotatedLinear(youngs_modulus=2e4, poisson_ratio=0.3,
                                                                  thickness=1e-3))
    motion = Procedural(lambda t: (1 + 0.1 * t) * target.points, rest_positions=target.points,
                        velocity=lambda t: 0.1 * target.points)
    scene = Scene(name="skin_only", skin=model, skin_target=motion)
    rng = np.random.default_rng(3)
    t = 0.5
    x = (1 + 0.1 * t) * skin.points + 2e-3 * rng.normal(size=skin.points.shape)
    state = State(t=t, x=x, v=rng.normal(size=x.shape), rest=None,
                  binding=model.initial_state(target.points).binding)
    frame = Frame(index=0, t=t, flesh=None, skin=state, flesh_control=None, skin_control=None, stats={})
    home = model.home_points(motion.positions(t))
    zero, half, one = (edit_frames(scene, [frame], slide_weights=w)[0] for w in (0.0, 0.5, 1.0))
    assert np.array_equal(zero.skin.x, home) and np.array_equal(one.skin.x, x)
    np.testing.assert_allclose(half.skin.x, 0.5 * (home + x), rtol=0, atol=1e-16)
    with pytest.raises(ad.MapError, match="volume_weights: scene 'skin_only' has no flesh"):
        edit_frames(scene, [frame], volume_weights=0.5)


def test_edit_rejects_bad_weights(run):
    scene, frames, _ = run
    with pytest.raises(ad.MapError, match=r"volume_weights: expected a scalar or 194 values, one for each of "
                                          r"the flesh nodes; got shape \(3,\)"):
        edit_frames(scene, frames, volume_weights=np.ones(3))
    with pytest.raises(ad.MapError, match=r"slide_weights: values below 0 at skin vertices \[0\]"):
        edit_frames(scene, frames, slide_weights=np.r_[-1.0, np.ones(scene.skin.n_points - 1)])
    with pytest.raises(ad.MapError, match="slide_weights: NaN at skin vertices"):
        edit_frames(scene, frames, slide_weights=np.nan)


def test_edit_run_writes_the_edited_series_of_a_run_directory(run, tmp_path):
    from skinsim.io import read_frame, read_series

    scene, frames, run_dir = run
    volume = ad.falloff_map(scene.flesh.points, ad.HalfSpace((0.0, 0, 0), (1.0, 0, 0)), 0.1,
                            inside=0.0, outside=1.0)            # the forearm's jiggle removed
    slide = np.full(scene.skin.n_points, 0.5)
    out = edit_run(run_dir, tmp_path / "edited", volume_weights=volume, slide_weights=slide, scene=scene)
    expected = edit_frames(scene, frames, volume_weights=volume, slide_weights=slide)
    for layer in ("flesh", "skin"):
        series = read_series(out / f"{layer}.pvd")
        assert [p.name for _, p in series] == [f"{layer}.{k:04d}.vtu" for k in range(len(frames))]
        for (_, path), e in zip(series, expected, strict=True):
            x, point, cell = read_frame(path)
            np.testing.assert_allclose(x, getattr(e, layer).x, rtol=0, atol=1e-15)
            np.testing.assert_allclose(point["velocity"], getattr(e, layer).v, rtol=0, atol=1e-12)
            assert np.isfinite(x).all()
    x, point, cell = read_frame(out / "flesh.0002.vtu")
    np.testing.assert_allclose(point["displacement"], x - frames[2].flesh_control.x_anim, atol=1e-15)
    assert set(cell) == {"active"}                              # stretches need the rest state
    _, point, _ = read_frame(out / "skin.0002.vtu")
    assert point["sliding_distance"].max() < 0.75 * frames[2].stats["skin"]["sliding_max"]
    report = json.loads((out / "report.json").read_text())
    assert report["edit"]["slide_weights"] == {"min": 0.5, "max": 0.5, "mean": 0.5}
    np.testing.assert_array_equal(np.load(out / "edit_weights.npz")["volume_weights"], volume)

    # a slide-only edit leaves the flesh series as it was, fields included
    only_slide = edit_run(run_dir, tmp_path / "slide", slide_weights=slide, scene=scene)
    xs, ps, cs = read_frame(run_dir / "flesh.0001.vtu")
    xe, pe, ce = read_frame(only_slide / "flesh.0001.vtu")
    assert np.array_equal(xs, xe) and sorted(cs) == sorted(ce)
    assert all(np.array_equal(cs[k], ce[k]) for k in cs) and all(np.array_equal(ps[k], pe[k]) for k in ps)
    with pytest.raises(ad.MapError, match="exists and is not an empty directory"):
        edit_run(run_dir, out, slide_weights=slide, scene=scene)
    with pytest.raises(ad.MapError, match="never overwrites the run"):
        edit_run(run_dir, run_dir, slide_weights=slide, scene=scene)
    with pytest.raises(ad.MapError, match="not a registered scene case"):
        edit_run(run_dir, tmp_path / "no_scene", slide_weights=slide)
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]   # no temporaries left


def test_an_activity_mask_may_leave_out_the_highest_numbered_nodes():
    base = limb_flesh()
    hand = base.points[0] > 0.2                                 # the last nodes of the capsule mesh
    kw = ad.flesh_maps(base.tets, base.materials, active_nodes=~hand, kinematic=base.kinematic)
    assert base.tets[:, kw["active"]].max() < base.n_points - 1
    model = limb_flesh(**kw)
    assert model.assembler.nelems == model.n_active_elements
