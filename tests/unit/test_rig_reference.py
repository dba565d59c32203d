"""The rig's batched bone transforms and compiled blend equal the per-bone reference (issue 15).

The reference is the rig as it was before the batching: each bone evaluated on its own (cubic
Hermite translation, ``R_k exp(φ)`` rotation, ``Ṙ = R hat(J_r φ̇)``), the hierarchy composed bone by
bone, and the dense einsum blend of every bone at every node. The flagship's rig (four bones, a
chain) must give the same positions and velocities to 1e-12 m at every time of its shot.
"""

import numpy as np
import pytest

from skinsim.animation import Bone, Rig, _lbs, smooth_weights_along_axis
from skinsim.animation.base import _hermite, _segment
from skinsim.animation.rotations import _exp_so3, _hat, _right_jacobian


def reference_local(bone, t):
    """One bone's local transform and its derivative, as the rig computed it bone by bone."""
    times, R, P, m = bone.times, bone.rotations, bone.translations, bone._trans_m
    if t <= times[0] or t >= times[-1]:
        k = 0 if t <= times[0] else -1
        return R[k], P[k], np.zeros((3, 3)), np.zeros(3)
    k, s, dt = _segment(times, t)
    (h00, h10, h01, h11), (d00, d10, d01, d11) = _hermite(s)
    p = h00 * P[k] + h10 * dt * m[k] + h01 * P[k + 1] + h11 * dt * m[k + 1]
    dp = (d00 * P[k] + d10 * dt * m[k] + d01 * P[k + 1] + d11 * dt * m[k + 1]) / dt
    a, theta, b = bone._rot_a[k], bone._theta[k], bone._rot_b[k]
    phi = h10 * a + h01 * theta + h11 * b
    dphi = (d10 * a + d01 * theta + d11 * b) / dt
    Rt = R[k] @ _exp_so3(phi)
    return Rt, p, Rt @ _hat(_right_jacobian(phi) @ dphi), dp


def reference_motion(rig, t):
    """``(x, v)`` (3, N) of the rig at ``t``: bones one by one, then the dense blend."""
    nb = len(rig.bones)
    R, p, dR, dp = np.empty((nb, 3, 3)), np.empty((nb, 3)), np.empty((nb, 3, 3)), np.empty((nb, 3))
    for i, (bone, parent) in enumerate(zip(rig.bones, rig.parents, strict=True)):
        Rl, pl, dRl, dpl = reference_local(bone, t)
        if parent is None:
            R[i], p[i], dR[i], dp[i] = Rl, pl, dRl, dpl
        else:
            Rp, pp, dRp, dpp = R[parent], p[parent], dR[parent], dp[parent]
            R[i], p[i] = Rp @ Rl, Rp @ pl + pp
            dR[i], dp[i] = dRp @ Rl + Rp @ dRl, dRp @ pl + Rp @ dpl + dpp
    BT = np.swapaxes(rig.bind_rotations, -1, -2)
    A, dA = R @ BT, dR @ BT
    c = p - np.einsum("bij,bj->bi", A, rig.bind_translations)
    dc = dp - np.einsum("bij,bj->bi", dA, rig.bind_translations)
    X, W = rig.rest_positions, rig.weights
    x = np.einsum("bij,jn,bn->in", A, X, W) + c.T @ W
    v = np.einsum("bij,jn,bn->in", dA, X, W) + dc.T @ W
    return x, v


def flagship_rig():
    from skinsim.cases.tutorial import flagship

    scene = flagship.build(flagship.Params(resolution="coarse"))
    rig = scene.flesh.animation
    while not isinstance(rig, Rig):  # the case wraps it (time window, speed)
        rig = rig.animation
    return rig


def mixed_rig():
    """Bones with their own key times, one with a single key, a branching hierarchy, a bind pose."""
    rng = np.random.default_rng(7)

    def rotations(n):
        return np.array([_exp_so3(rng.uniform(-2.0, 2.0, 3)) for _ in range(n)])

    t5, t3 = np.array([0.0, 0.3, 0.45, 1.0, 1.2]), np.array([0.1, 0.6, 1.5])
    bones = [
        Bone("root", t5, rotations(5), rng.normal(size=(5, 3))),
        Bone("left", t3, rotations(3), rng.normal(size=(3, 3)), parent="root"),
        Bone("still", [0.0], rotations(1), rng.normal(size=(1, 3)), parent="root"),
        Bone("right", t5, rotations(5), rng.normal(size=(5, 3)), parent="root",
             bind_rotation=_exp_so3(np.array([0.2, -0.4, 0.1])), bind_translation=[0.1, 0.0, 0.3]),
        Bone("tip", t3 * 0.9, rotations(3), rng.normal(size=(3, 3)), parent="left"),
    ]  # fmt: skip
    X = rng.uniform(-1.0, 1.0, size=(3, 200))
    W = np.zeros((5, 200))
    W[[0, 1, 4]] = smooth_weights_along_axis(X, [-0.3, 0.3], axis=0, blend_width=0.4)
    W[:, :20] = rng.dirichlet(np.ones(5), size=20).T  # every bone at a few nodes
    return Rig(bones, W, X, bind_time=0.2)


@pytest.mark.parametrize("make", [flagship_rig, mixed_rig])
def test_rig_equals_the_per_bone_reference(make):
    rig = make()
    times = np.r_[-0.5, np.linspace(0.0, rig.duration, 301), rig.duration + 0.5]
    worst = 0.0
    for t in times:
        x, v = reference_motion(rig, t)
        worst = max(worst, np.abs(rig.positions(t) - x).max(), np.abs(rig.velocities(t) - v).max())
    assert worst <= 1e-12
    assert np.abs(rig.velocities(0.5 * rig.duration)).max() > 0.1  # the shot moves: the test can fail


def test_world_and_skinning_transforms_equal_the_reference():
    rig = mixed_rig()
    for t in (0.05, 0.37, 0.8, 1.3):
        R, p, dR, dp = rig.world_transforms(t)
        A, c, dA, dc = rig.skinning_transforms(t)
        np.testing.assert_allclose(A, R @ np.swapaxes(rig.bind_rotations, -1, -2), rtol=0, atol=1e-14)
        np.testing.assert_allclose(dc, dp - np.einsum("bij,bj->bi", dA, rig.bind_translations), rtol=0, atol=1e-13)
        for i, bone in enumerate(rig.bones):
            if rig.parents[i] is None:
                for got, want in zip((R[i], p[i], dR[i], dp[i]), reference_local(bone, t), strict=True):
                    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)


def test_compiled_blend_equals_the_dense_blend():
    rng = np.random.default_rng(3)
    nb, N = 6, 500
    M = rng.normal(size=(nb, 4, 4))
    X = rng.normal(size=(3, N))
    W = rng.uniform(size=(nb, N)) * (rng.uniform(size=(nb, N)) < 0.4)  # sparse, some nodes with one bone
    W[0, W.sum(axis=0) == 0] = 1.0
    W /= W.sum(axis=0)
    sparse = _lbs.sparse_weights(W)
    assert sparse[0][-1] == np.count_nonzero(W)
    np.testing.assert_allclose(_lbs.blend(M, X, sparse, W), _lbs.blend_dense(M, X, W), rtol=0, atol=1e-13)


def test_compiled_transforms_equal_the_numpy_path(monkeypatch):
    """The compiled bone transforms (numba) and the batched numpy ones the rig runs without numba;
    a bone turning by 1e-4 rad takes the series branch of the angle's coefficients."""
    tiny = np.array([np.eye(3), _exp_so3(np.array([1e-4, 2e-4, 0.0]))])
    small = Rig([Bone("b", [0.0, 1.0], tiny, [[0, 0, 0], [0.1, 0, 0]])], np.ones((1, 5)), np.ones((3, 5)))
    rigs = [mixed_rig(), small]
    times = np.r_[-0.5, np.linspace(0.0, rigs[0].duration, 61), rigs[0].duration + 0.5]
    compiled = [[(r.world_transforms(t), r.skinning_transforms(t), r.velocities(t)) for t in times] for r in rigs]
    assert np.abs(compiled[1][20][2]).max() > 0
    monkeypatch.setattr(_lbs, "skinning", None)
    for rig, expected in zip(rigs, compiled, strict=True):
        rig._transforms_cache = None
        for t, (world, skinning, v) in zip(times, expected, strict=True):
            for got, want in zip(rig.world_transforms(t) + rig.skinning_transforms(t), world + skinning, strict=True):
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)
            np.testing.assert_allclose(rig.velocities(t), v, rtol=0, atol=1e-13)
