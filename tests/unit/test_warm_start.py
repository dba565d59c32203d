"""The flesh's warm-started element SVD (each tet's Jacobi iteration starts from its V of the substep
before) restarts at every frame, so a run resumed at a frame boundary is bit for bit the one that was
not interrupted, and a warm-started force equals a cold-started one to round-off."""

from __future__ import annotations

import numpy as np
import pytest

from skinsim.animation import Procedural
from skinsim.materials import Biphasic
from skinsim.mesh import box_tets
from skinsim.model import FleshModel
from skinsim.simulate import Scene, simulate

MESH = box_tets(size=(0.4, 0.1, 0.1), divisions=(8, 2, 2))
X = MESH.p


def _bend(t):  # the free end swings down and twists: every tet's stretch directions turn
    s = X[0] / 0.4
    angle = 0.6 * np.sin(2 * np.pi * 3.0 * t) * s
    y, z = X[1] - 0.05, X[2] - 0.05
    return np.vstack([X[0], 0.05 + np.cos(angle) * y - np.sin(angle) * z, 0.05 + np.sin(angle) * y + np.cos(angle) * z])


def _flesh(warm: bool = True):
    flesh = FleshModel(
        points=X,
        tets=MESH.t,
        materials=Biphasic(youngs_modulus=3e4, poisson_ratio=0.3, density=1000.0),
        animation=Procedural(_bend),
        kinematic=X[0] < 1e-9,
        tau=0.05,
        damping_alpha=2.0,
    )
    flesh.assembler.warm_start = warm
    return flesh


def _scene(flesh, frames):
    return Scene(name="warm", fps=24.0, frames=frames, flesh=flesh)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_a_run_resumed_at_a_frame_boundary_is_bit_for_bit_the_uninterrupted_run():
    flesh = _flesh()
    assert flesh.assembler.warm_start  # the flesh runs warm-started
    whole = list(simulate(_scene(flesh, 4)))
    first = list(simulate(_scene(_flesh(), 2)))
    assert np.array_equal(first[-1].flesh.x, whole[1].flesh.x)
    resumed = list(simulate(_scene(_flesh(), 2), start={"flesh": first[-1].flesh}, start_frame=2))
    for a, b in zip(resumed, whole[2:], strict=True):
        assert np.array_equal(a.flesh.x, b.flesh.x) and np.array_equal(a.flesh.v, b.flesh.v)
        assert np.array_equal(a.flesh.rest, b.flesh.rest)


def test_the_warm_start_restarts_at_each_frame_and_its_force_equals_a_cold_one():
    flesh = _flesh()
    state = flesh.initial_state(0.0)
    x = _bend(0.03) + 1e-3 * np.sin(7.0 * X)  # off the animation: stressed tets
    rest = flesh.retarget(state.rest, flesh.control(0.03), dt=None)
    warm = flesh.elastic_force(x, rest)  # a first pass: V = I, then the last V kept
    assert flesh.assembler._Vw is not None
    again = flesh.elastic_force(x + 1e-4 * np.cos(5.0 * X), rest)  # warm-started from the last V
    cold = _flesh(warm=False)
    reference = cold.elastic_force(x + 1e-4 * np.cos(5.0 * X), rest)
    scale = np.abs(reference).max()
    assert np.abs(again - reference).max() <= 1e-12 * scale
    assert np.abs(warm).max() > 0
    flesh.begin_frame()
    assert flesh.assembler._Vw is None  # the next pass starts cold
