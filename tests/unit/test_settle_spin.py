"""Settling a flesh held on a line: the free spin about the bone line (a zero-energy mode the load's
torque alone holds) is found and turned exactly, so the jiggle limb settles and stays settled."""

import numpy as np

from cases.tutorial import jiggle_limb
from skinsim.settle import _turn, settle, spins

G = np.array([0.0, -9.81, 0.0])


def _limb():
    scene = jiggle_limb.build(jiggle_limb.Params(resolution="coarse", gravity=tuple(G)))
    return scene, scene.flesh, scene.flesh.initial_state(0.0)


def test_the_coarse_limb_has_one_spin_about_its_bone_line():
    _, flesh, state = _limb()
    found = spins(flesh, state.x, state.rest)
    assert len(found) == 1
    spin = found[0]
    assert abs(abs(spin.axis[0]) - 1.0) < 1e-12  # the limb's axis, x
    np.testing.assert_array_equal(np.sort(spin.nodes), np.flatnonzero(flesh.free))


def test_the_turn_keeps_the_elastic_energy_and_lowers_the_load_potential():
    _, flesh, state = _limb()
    spin = spins(flesh, state.x, state.rest)[0]
    rng = np.random.default_rng(0)
    y = state.x + 2e-3 * rng.standard_normal(state.x.shape) * flesh.free
    weight = flesh.body_force(G)
    turned = _turn(y, weight, spin)
    e0, e1 = flesh.elastic_energy(y, state.rest), flesh.elastic_energy(turned, state.rest)
    assert abs(e1 - e0) <= 1e-9 * abs(e0)
    assert np.sum(weight * turned) > np.sum(weight * y)  # the potential −Σ w·y fell
    # at the optimum the load's torque about the line vanishes: a second turn moves nothing
    again = _turn(turned, weight, spin)
    assert np.abs(again - turned).max() < 1e-12


def test_settling_the_jiggle_limb_converges_and_is_idempotent():
    scene, flesh, start = _limb()
    settled = scene.settle()
    sag = np.abs(settled.x - start.x).max()
    assert sag > 1e-4  # the flesh sags about its bone
    np.testing.assert_array_equal(settled.x[:, flesh.kinematic], start.x[:, flesh.kinematic])
    again = settle(flesh, settled.x, settled.rest, flesh.control(0.0), G)
    assert again.iterations == 0 and again.gradient_norm <= again.tolerance  # settled already
    np.testing.assert_array_equal(again.x, settled.x)
    assert again.gradient_norm / flesh.tangent(settled.x, settled.rest).diagonal().max() < 1e-6
