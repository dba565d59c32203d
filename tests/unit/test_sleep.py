"""Sleeping regions (skinsim.sleep): a still scene falls asleep onto its animation, a jolt wakes it,
a partly sleeping flesh steps only its awake tets, and a sleep that never triggers changes nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from skinsim.animation import Procedural, Static
from skinsim.materials import CorotatedLinear
from skinsim.mesh import box_tets
from skinsim.model import FleshModel
from skinsim.simulate import Scene, simulate
from skinsim.sleep import SleepSettings, partition, region_neighbours

MESH = box_tets(size=(0.4, 0.1, 0.1), divisions=(8, 2, 2))
X = MESH.p
JOLT = 0.3  # s: the animation starts moving


def _flesh(animation, kinematic=X[0] < 1e-9):
    return FleshModel(
        points=X,
        tets=MESH.t,
        materials=CorotatedLinear(youngs_modulus=3e4, poisson_ratio=0.3, density=1000.0),
        animation=animation,
        kinematic=kinematic,
        tau=0.0,
        damping_alpha=2.0,
    )


def _jolt(t):
    s = np.clip((t - JOLT) / 0.1, 0.0, 1.0)
    return X + np.array([[0.0], [0.0], [0.05 * s * s * (3 - 2 * s)]])


def _run(flesh, sleep, frames=12):
    return list(simulate(Scene(name="sleep", fps=24.0, frames=frames, flesh=flesh, sleep=sleep)))


def test_partition_covers_every_tet_with_connected_regions():
    region = partition(X, MESH.t, 5)
    assert region.shape == (MESH.t.shape[1],) and region.min() == 0
    R = region.max() + 1
    assert 5 <= R <= MESH.t.shape[1]
    for r in range(R):  # each region connected through shared nodes
        tets = MESH.t[:, region == r]
        reached, nodes = {0}, set(tets[:, 0])
        grown = True
        while grown:
            grown = False
            for e in range(tets.shape[1]):
                if e not in reached and nodes & set(tets[:, e]):
                    reached.add(e)
                    nodes |= set(tets[:, e])
                    grown = True
        assert len(reached) == tets.shape[1], f"region {r} is not connected"
    A = region_neighbours(MESH.t, region, X.shape[1])
    assert A.shape == (R, R) and not A.diagonal().any() and (A != A.T).nnz == 0 and A.nnz > 0


def test_a_scene_that_holds_still_falls_asleep_onto_its_animation():
    frames = _run(_flesh(Static(X)), SleepSettings(regions=4, frames=2), frames=6)
    shares = [f.stats["flesh"]["sleep"]["asleep_share"] for f in frames]
    assert shares[:2] == [0.0, 0.0] and shares[2:] == [1.0] * 4, shares
    for f in frames[2:]:
        assert f.stats["flesh"]["substeps"] == 0
        assert np.array_equal(f.flesh.x, f.flesh_control.x_anim)
        assert np.array_equal(f.flesh.v, f.flesh_control.v_anim)


def test_a_sleeping_flesh_is_woken_by_a_jolt_and_then_moves_as_without_sleep():
    animation = Procedural(_jolt)
    awake = _run(_flesh(animation), None)
    slept = _run(_flesh(animation), SleepSettings(regions=4, frames=2))
    records = [f.stats["flesh"]["sleep"] for f in slept]
    jolt_frame = math.ceil(JOLT * 24.0) - 2  # the last frame ending before the jolt: it looks ahead into it
    assert records[2]["asleep_share"] == 1.0
    assert records[jolt_frame]["woke"] == records[jolt_frame]["regions"], records
    after = slept[jolt_frame + 1 :]
    assert all(f.stats["flesh"]["sleep"]["asleep_share"] == 0.0 for f in after)
    assert all(f.stats["flesh"]["substeps"] > 0 for f in after)
    deviation = max(np.abs(f.flesh.x - f.flesh_control.x_anim).max() for f in after)
    assert deviation > 1e-2, "the woken flesh lags the jolt (secondary motion)"
    error = max(np.abs(a.flesh.x - b.flesh.x).max() for a, b in zip(awake, slept, strict=True))
    assert error < 1e-9  # before the jolt both sit on the animation; after it both step the same flesh


def test_a_partly_sleeping_flesh_steps_only_its_awake_tets():
    # The far end is pushed at the jolt; the rest of the bar stays still: regions far away sleep on.
    def push(t):
        s = np.clip((t - JOLT) / 0.1, 0.0, 1.0)
        return X + np.array([[0.0], [0.0], [0.02]]) * (X[0] > 0.35) * s * s * (3 - 2 * s)

    flesh = _flesh(Procedural(push), kinematic=(X[0] < 1e-9) | (X[0] > 0.35))
    settings = SleepSettings(regions=6, frames=2, wake_tolerance=1e-3)
    frames = _run(flesh, settings, frames=10)
    shares = [f.stats["flesh"]["sleep"]["asleep_share"] for f in frames]
    partial = [s for s in shares[math.ceil(JOLT * 24.0) - 1 :] if 0.0 < s < 1.0]
    assert partial, f"no frame with some regions asleep and some awake: {shares}"
    for f in frames:
        assert f.flesh.rest.shape == (3, 3, flesh.n_active_elements)  # the whole flesh's rest handed on


def test_sleep_that_never_triggers_is_bit_identical_to_no_sleep():
    animation = Procedural(_jolt)
    off = _run(_flesh(animation), None, frames=10)
    never = _run(_flesh(animation), SleepSettings(tolerance=0.0, velocity_tolerance=0.0), frames=10)
    for a, b in zip(off, never, strict=True):
        assert np.array_equal(a.flesh.x, b.flesh.x) and np.array_equal(a.flesh.v, b.flesh.v)
        assert np.array_equal(a.flesh.rest, b.flesh.rest)
        assert b.stats["flesh"]["sleep"]["asleep_share"] == 0.0


def test_sleep_settings_reject_bad_values():
    with pytest.raises(ValueError, match="tolerance"):
        SleepSettings(tolerance=-1.0)
    with pytest.raises(ValueError, match="regions"):
        SleepSettings(regions=0)


def test_a_frames_phases_add_up_to_its_layer_timers_and_reach_its_record():
    from skinsim.rundir import frame_stats
    from skinsim.simulate import phase_seconds

    flesh = _flesh(Procedural(_jolt))
    scene = Scene(name="phases", fps=24.0, frames=3, flesh=flesh, sleep=SleepSettings(regions=4, frames=1))
    for frame in simulate(scene):
        seconds = frame.stats["seconds"]
        phases = phase_seconds(seconds)["flesh"]
        timed = sum(
            seconds.get(f"flesh_{k}", 0.0) for k in ("damping", "step_size", "control", "integrate", "measure", "sleep")
        )
        assert sum(phases.values()) == pytest.approx(timed, rel=1e-12, abs=1e-15)
        assert min(phases.values()) >= 0.0
        assert (phases["retarget"] > 0.0) == (frame.stats["flesh"]["substeps"] > 0)  # frame 0 steps, then asleep
        assert (phases["control"] > 0.0) == (frame.stats["flesh"]["substeps"] > 0)  # the rig at each substep
        assert frame_stats(scene, frame, 0.0)["phases"]["flesh"] == pytest.approx(phases)
