"""The skin's activity mask, ``SkinModel(active=...)``: only active triangles are assembled, every vertex
of an inactive triangle is held on its home point on the target (the skin with no sliding), and no mask
is bit for bit the model without one, for the hybrid and the fully implicit integrators."""

import dataclasses

import numpy as np
import pytest

from skinsim import artdirect as ad
from skinsim.integrators import explicit
from skinsim.model import ModelError, SkinModel
from skinsim.runner import layer_fields
from skinsim.simulate import simulate
from skinsim.state import Control

from helpers import count_element_evaluations

pytestmark = pytest.mark.usefixtures("one_numba_thread")


def slide_scene(frames=3, integrator="hybrid", **skin):
    """The coarse ``skin_slide`` forearm (a twisting, bulging target), its skin rebuilt with ``skin``."""
    from skinsim.cases.tutorial import skin_slide

    scene = skin_slide.build(skin_slide.Params(resolution="coarse", frames=frames, speed=2.0,
                                               integrator=integrator))
    if skin:
        scene = dataclasses.replace(scene, skin=dataclasses.replace(scene.skin, **skin))
    return scene


def half_mask(model) -> np.ndarray:
    """Active: the skin triangles of the half x > 0 of the forearm (the target twists about x)."""
    return model.points[0][model.triangles].mean(axis=0) > 0.0


def run(scene, integrator=None):
    return [f for f in simulate(scene, integrator=integrator)]


@pytest.mark.parametrize("integrator", ["hybrid", "implicit"])
def test_all_true_mask_equals_no_mask_bit_for_bit(integrator):
    plain = slide_scene(frames=3)
    masked = slide_scene(frames=3, active=np.ones(plain.skin.n_elements, bool))
    assert plain.skin.active is not masked.skin.active and masked.skin.active.all()
    for a, b in zip(run(plain, integrator), run(masked, integrator), strict=True):
        for name in ("x", "v", "rest"):
            np.testing.assert_array_equal(getattr(a.skin, name), getattr(b.skin, name))
        np.testing.assert_array_equal(a.skin.binding.triangle, b.skin.binding.triangle)
        np.testing.assert_array_equal(a.skin.binding.bary, b.skin.binding.bary)
        assert a.stats["skin"]["active_elements"] == b.stats["skin"]["active_elements"] == plain.skin.n_elements


@pytest.mark.parametrize("integrator", ["hybrid", "implicit"])
def test_half_inactive_sheet_holds_its_vertices_on_the_target_and_costs_less(integrator):
    full = slide_scene(frames=4).skin
    active = half_mask(full)
    scene = slide_scene(frames=4, active=active)
    model = scene.skin
    assert model.n_active_elements == model.assembler.nelems == int(active.sum()) < 0.6 * model.n_elements
    held = model.held
    assert held.sum() > 0.4 * model.n_points and model.free.sum() > 0.3 * model.n_points
    assert np.all(held[model.triangles[:, ~active]])      # every vertex of an inactive triangle is held

    counts = {}
    for name, sc in (("full", slide_scene(frames=4)), ("half", scene)):
        counts[name] = count_element_evaluations(sc.skin)
        frames = run(sc, integrator)
    assert counts["half"]["elements"] == counts["half"]["passes"] * model.n_active_elements
    assert counts["half"]["elements"] < 0.6 * counts["full"]["elements"]

    radius = scene.params.radius
    for f in frames:                                      # the half-active run
        c = f.skin_control
        a = model.home_points(c.target_points)
        va = model.home_points(c.target_velocities)
        assert np.abs(f.skin.x[:, held] - a[:, held]).max() <= 1e-14 * radius
        assert np.abs(f.skin.v[:, held] - va[:, held]).max() <= 1e-12 * max(1.0, np.abs(va).max())
        np.testing.assert_array_equal(f.skin.binding.triangle[held], model.home.triangle[held])
        assert f.skin.rest.shape == (2, 2, model.n_active_elements)
        assert f.stats["skin"]["active_elements"] == model.n_active_elements
        assert not f.stats["skin"]["nan"] and f.stats["skin"]["inverted_elements"] == 0
    free = model.free
    slide = np.linalg.norm(f.skin.x[:, free] - a[:, free], axis=0).max()
    assert slide > 1e-4 and slide > 1e6 * np.linalg.norm(f.skin.x[:, held] - a[:, held], axis=0).max()


def test_explicit_step_holds_the_inactive_vertices():
    scene = slide_scene(frames=1)
    model = dataclasses.replace(scene.skin, active=half_mask(scene.skin))
    P0 = scene.skin_target.positions(0.0)
    state = model.initial_state(P0)
    out = state.copy()
    dt = 1e-4
    P, V = scene.skin_target.positions(dt), scene.skin_target.velocities(dt)
    control = Control(t=dt, x_anim=P, v_anim=V, target_points=P, target_velocities=V)
    explicit.step(model, state, out, control, dt)
    held = model.held_vertices
    np.testing.assert_array_equal(out.x[:, held], model.home_points(P)[:, held])
    np.testing.assert_array_equal(out.v[:, held], model.home_points(V)[:, held])
    assert np.abs(out.x[:, model.free] - state.x[:, model.free]).max() > 0


def test_skin_fields_of_inactive_triangles_are_at_rest():
    scene = slide_scene(frames=2)
    active = half_mask(scene.skin)
    scene = dataclasses.replace(scene, skin=dataclasses.replace(scene.skin, active=active))
    frame = run(scene)[-1]
    point, cell = layer_fields(scene, frame, "skin")
    T = scene.skin.n_elements
    assert cell["principal_stretches"].shape == (2, T)
    np.testing.assert_array_equal(cell["principal_stretches"][:, ~active], 1.0)
    assert np.all(cell["principal_stretches"][:, active] != 1.0)
    held = scene.skin.held
    assert np.abs(point["sliding_distance"][held]).max() < 1e-12
    assert point["sliding_distance"][~held].max() > 1e-4


def test_bad_activity_masks_name_active():
    model = slide_scene(frames=1).skin
    T = model.n_elements
    kw = {f.name: getattr(model, f.name) for f in dataclasses.fields(model) if f.name != "active"}
    for bad, message in ((np.ones(T - 1, bool), r"active: .*shape \(%d,\).*got shape \(%d,\)" % (T, T - 1)),
                         (np.ones(T, int), "active: .*boolean.*dtype int"),
                         (np.zeros(T, bool), "active: no skin triangle is active")):
        with pytest.raises(ModelError, match=message):
            SkinModel(active=bad, **kw)


def test_skin_maps_activity_from_painted_vertices():
    model = slide_scene(frames=1).skin
    tris, N = model.triangles, model.n_points
    marks = model.points[0] > 0.0                         # paint the half x > 0 active
    kw = ad.skin_maps(tris, model.materials, active_vertices=marks)
    assert np.array_equal(kw["active"], marks[tris].all(axis=0))
    kw_model = {f.name: getattr(model, f.name) for f in dataclasses.fields(model) if f.name != "active"}
    painted = SkinModel(**{**kw_model, "active": kw["active"]})
    assert np.all(painted.held[~marks])                   # every vertex marked inactive is held
    assert painted.free.any() and np.all(marks[painted.free])
    np.testing.assert_array_equal(ad.skin_maps(tris, model.materials, active=kw["active"].astype(int))["active"],
                                  kw["active"])
    with pytest.raises(ad.MapError, match="active, active_vertices"):
        ad.skin_maps(tris, model.materials, active=kw["active"], active_vertices=marks)
    with pytest.raises(ad.MapError, match="active: no skin triangle is active"):
        ad.skin_maps(tris, model.materials, active_vertices=np.zeros(N, bool))
    with pytest.raises(ad.MapError, match="active_vertices: expected %d values" % N):
        ad.skin_maps(tris, model.materials, active_vertices=np.ones(N + 1, bool), n_points=N)


@pytest.mark.parametrize("which", ["x > 0", "x < 0"])
def test_masked_retarget_and_force_equal_the_full_model_on_the_active_triangles(which):
    scene = slide_scene(frames=1)
    full = scene.skin
    active = half_mask(full) if which == "x > 0" else ~half_mask(full)
    half = dataclasses.replace(full, active=active)
    if which == "x < 0":    # leaves out the highest-numbered vertices: the assembler still takes it
        assert half.held[-1] and full.triangles[:, active].max() < full.n_points - 1
        assert half.assembler.nelems == active.sum()
    t = 0.05
    P, V = scene.skin_target.positions(t), scene.skin_target.velocities(t)
    control = Control(t=t, x_anim=P, v_anim=V, target_points=P, target_velocities=V)
    rng = np.random.default_rng(0)
    rest = full.rest0 * (1.0 + 0.05 * rng.standard_normal(full.rest0.shape))
    np.testing.assert_array_equal(half.retarget(rest[:, :, active], control, 1e-3),
                                  full.retarget(rest, control, 1e-3)[:, :, active])
    # the membrane force on a free vertex comes from active triangles only: the same as the full sheet's
    x = full.points + 1e-3 * rng.standard_normal(full.points.shape)
    f_full = full.elastic_force(x, rest)
    f_half = half.elastic_force(x, rest[:, :, active])
    np.testing.assert_allclose(f_half[:, half.free], f_full[:, half.free], rtol=1e-12,
                               atol=1e-12 * np.abs(f_full).max())
