"""Per-frame fields: the stiff-phase excess of an element is its own material's, max over i of
max(|σi − 1| − εc, 0) (signed stretches, so an inverted element counts its flip), and 0 for a
single-phase material or an inactive element (which follows the animation: stretches 1, J 1).

Closed forms: every node moved by one linear map F = diag(a, b, c), so every element has the
principal stretches {|a|, |b|, |c|}, the sign of det F on the smallest (the invertible SVD).
"""

import numpy as np
import pytest

from skinsim import materials
from skinsim.animation import Static
from skinsim.fields import CELL_FIELDS, layer_fields
from skinsim.mesh import box_tets, triangle_strip
from skinsim.model import FleshModel, SkinModel
from skinsim.simulate import Frame, Scene
from skinsim.state import Control, State

EPS_C = 0.2  # the stiff phase's threshold εc of the biphasic elements here


def two_material_flesh() -> FleshModel:
    """A box of 6 tets: biphasic (εc = 0.2) and corotated tets alternating; the last one inactive."""
    mesh = box_tets((1.0, 1.0, 1.0), 1)
    E = mesh.t.shape[1]
    soft = dict(youngs_modulus=1e4, poisson_ratio=0.3, density=1000.0)
    mats = [materials.Biphasic(**soft, stretch_threshold=EPS_C), materials.CorotatedLinear(**soft)]
    active = np.ones(E, bool)
    active[-1] = False
    return FleshModel(points=mesh.p, tets=mesh.t, materials=mats, element_material=np.arange(E) % 2,
                      animation=Static(mesh.p), active=active)


@pytest.mark.parametrize("diagonal, largest_strain", [
    ((1.6, 0.9, 1.0), 0.6),      # stretched: the 1.6 stretch is the furthest from 1
    ((1.6, 0.9, -1.0), 1.9),     # inverted: the flip is on the smallest stretch, −0.9, 1.9 from 1
])
def test_flesh_stretch_excess_is_each_elements_own_material(diagonal, largest_strain):
    model = two_material_flesh()
    F = np.diag(diagonal)
    x = F @ model.points
    rest = model.rest0[:, :, model.active]
    frame = Frame(index=0, t=0.0, flesh=State(t=0.0, x=x, v=np.zeros_like(x), rest=rest), skin=None,
                  flesh_control=model.control(0.0), skin_control=None, stats={})
    point, cell = layer_fields(Scene(name="fields", flesh=model), frame, "flesh")
    assert set(cell) <= set(CELL_FIELDS) and not set(point) & set(CELL_FIELDS)
    active, biphasic = model.active, model.element_material == 0
    S = cell["principal_stretches"]
    np.testing.assert_allclose(np.sort(np.abs(S[:, active]), axis=0),
                               np.sort(np.abs(np.array(diagonal)))[:, None].repeat(active.sum(), 1),
                               rtol=1e-12)
    np.testing.assert_allclose(cell["J"][active], np.linalg.det(F), rtol=1e-12)
    expected = np.where(biphasic, largest_strain - EPS_C, 0.0)
    expected[~active] = 0.0
    np.testing.assert_allclose(cell["stretch_excess"], expected, rtol=1e-12, atol=1e-15)
    assert (cell["stretch_excess"][active & biphasic] > 0).all()      # the map can show something
    assert np.array_equal(S[:, ~active], np.ones((3, 1))) and cell["J"][~active] == 1.0
    assert np.array_equal(cell["active"], active.astype(np.int32))
    np.testing.assert_allclose(point["displacement"], x - model.points, atol=1e-15)


def test_skin_stretch_excess_is_each_triangles_own_material():
    strip = triangle_strip(length=1.0, width=0.25, nx=4, ny=1)
    T = strip.triangles.shape[1]
    soft = dict(youngs_modulus=1e4, poisson_ratio=0.3, thickness=1e-3)
    mats = [materials.MembraneCorotatedLinear(**soft),
            materials.MembraneBiphasic(**soft, stretch_threshold=EPS_C)]
    model = SkinModel(points=strip.points, triangles=strip.triangles, materials=mats,
                      element_material=np.arange(T) % 2, target_triangles=strip.triangles,
                      target_rest=strip.points)
    state = model.initial_state(strip.points)
    state.x = np.diag((1.5, 1.1, 1.0)) @ strip.points            # in-plane stretches 1.5 and 1.1
    P, V = strip.points, np.zeros_like(strip.points)                # the target at rest
    control = Control(t=0.0, x_anim=P, v_anim=V, target_points=P, target_velocities=V)
    frame = Frame(index=0, t=0.0, flesh=None, skin=state, flesh_control=None, skin_control=control,
                  stats={})
    scene = Scene(name="fields", skin=model, skin_target=Static(strip.points))
    _, cell = layer_fields(scene, frame, "skin")
    np.testing.assert_allclose(np.sort(cell["principal_stretches"], axis=0),
                               np.array([[1.1], [1.5]]).repeat(T, 1), rtol=1e-12)
    expected = np.where(model.element_material == 1, 0.5 - EPS_C, 0.0)
    np.testing.assert_allclose(cell["stretch_excess"], expected, rtol=1e-12, atol=1e-15)
