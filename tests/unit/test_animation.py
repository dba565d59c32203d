"""Properties of the animated targets: rigs (bones, hierarchy, LBS), cached sequences, time scaling."""

import math

import meshio
import numpy as np
import pytest

from skinsim.animation import (
    Animation,
    AnimationError,
    Bone,
    MeshSequence,
    Procedural,
    Rig,
    Static,
    smooth_weights_along_axis,
    time_scaled,
)


def axis_angle(axis, angle):
    """Rotation matrix about ``axis`` by ``angle`` (rad)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[math.cos(angle / 2), math.sin(angle / 2) * axis]


def rotation_angle(R):
    return math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1))


def limb_points(n=60, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-0.1, 0.1, size=(3, n))
    X[2] = rng.uniform(0.0, 1.5, size=n)
    return X


def three_bone_rig(seed=0):
    """A chain along z with joints at 0.5 and 1.0, large irregular rotations and non-uniform keys."""
    rng = np.random.default_rng(seed)
    times = np.array([0.0, 0.3, 0.45, 1.0, 1.2])
    axes = rng.normal(size=(3, len(times), 3))
    angles = rng.uniform(-2.5, 2.5, size=(3, len(times)))
    angles[:, 0] = 0.0
    rot = [np.array([axis_angle(a, g) for a, g in zip(axes[b], angles[b], strict=True)]) for b in range(3)]
    root_t = rng.normal(scale=0.2, size=(len(times), 3))
    root_t[0] = 0
    bones = [
        Bone("hip", times, rot[0], root_t),
        # quaternion keys for one bone: both input forms in one rig
        Bone("knee", times, np.array([quat(a, g) for a, g in zip(axes[1], angles[1], strict=True)]),
             np.tile([0, 0, 0.5], (len(times), 1)), parent=0),
        Bone("ankle", times, rot[2], np.tile([0, 0, 0.5], (len(times), 1)), parent="knee"),
    ]  # fmt: skip
    X = limb_points()
    W = smooth_weights_along_axis(X, [0.5, 1.0], axis=2, blend_width=0.2)
    return Rig(bones, W, X)


def central_difference(anim, t, h=1e-6):
    return (anim.positions(t + h) - anim.positions(t - h)) / (2 * h)


def assert_velocities_match_fd(anim, times, rtol=1e-6):
    for t in times:
        v = anim.velocities(t)
        fd = central_difference(anim, t)
        scale = max(1.0, np.abs(fd).max())
        np.testing.assert_allclose(v, fd, atol=rtol * scale, err_msg=f"t={t}")


def test_every_animation_is_an_animation():
    X = limb_points()
    sequence = MeshSequence([X, X + 1], [0, 1])
    for anim in [Static(X), three_bone_rig(), sequence, Procedural(lambda t: X)]:
        assert isinstance(anim, Animation)
        assert anim.n_points == X.shape[1]
        assert anim.rest_positions.shape == (3, X.shape[1])
        assert anim.positions(0.2).shape == anim.velocities(0.2).shape == (3, X.shape[1])
    with pytest.raises(TypeError):
        Animation()


def test_static_holds_still():
    X = limb_points()
    anim = Static(X)
    for t in [-1.0, 0.0, 3.5]:
        np.testing.assert_array_equal(anim.positions(t), X)
        np.testing.assert_array_equal(anim.velocities(t), 0.0)
    assert anim.duration == math.inf
    anim.positions(0.0)[:] = 7.0  # callers get copies
    np.testing.assert_array_equal(anim.positions(0.0), X)


def test_rig_velocities_equal_central_difference():
    rig = three_bone_rig()
    rng = np.random.default_rng(1)
    times = np.r_[rng.uniform(0.0, 1.2, 20), -0.5, 2.0]
    assert_velocities_match_fd(rig, times)


def test_rig_world_rotation_derivative_equals_central_difference():
    rig = three_bone_rig()
    h = 1e-6
    for t in [0.1, 0.4, 0.77, 1.1]:
        R, p, dR, dp = rig.world_transforms(t)
        Rp, pp, _, _ = rig.world_transforms(t + h)
        Rm, pm, _, _ = rig.world_transforms(t - h)
        np.testing.assert_allclose(dR, (Rp - Rm) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(dp, (pp - pm) / (2 * h), atol=1e-6)


def test_rig_hits_keyframes_exactly():
    times = np.array([0.0, 0.5, 1.0, 2.0])
    rotations = np.array([axis_angle([1, 2, 3], a) for a in [0.0, 0.7, -1.2, 3.0]])
    translations = np.array([[0, 0, 0], [0.1, 0.2, 0.3], [-0.4, 0, 0.2], [1, 1, 1.0]])
    bind_R, bind_p = axis_angle([0, 1, 0], 0.3), np.array([0.2, 0.0, -0.1])
    X = limb_points()
    bone = Bone("b", times, rotations, translations, bind_rotation=bind_R, bind_translation=bind_p)
    rig = Rig([bone], np.ones((1, X.shape[1])), X)
    for k, t in enumerate(times):
        expected = rotations[k] @ bind_R.T @ (X - bind_p[:, None]) + translations[k][:, None]
        np.testing.assert_allclose(rig.positions(t), expected, rtol=0, atol=1e-14)


def test_rest_pose_is_the_pose_at_bind_time():
    rig = three_bone_rig()
    np.testing.assert_allclose(rig.positions(rig.bind_time), rig.rest_positions, atol=1e-14)


def test_interpolation_is_c1_across_keys():
    rig = three_bone_rig()
    eps = 1e-9
    for t in rig.bones[0].times:  # the ends too: the motion eases into the holds
        jump = np.abs(rig.velocities(t + eps) - rig.velocities(t - eps)).max()
        assert jump < 1e-5, (t, jump)
        R_after = rig.world_transforms(t + eps)[2]
        R_before = rig.world_transforms(t - eps)[2]
        assert np.abs(R_after - R_before).max() < 1e-5


def test_interpolated_rotations_are_proper():
    rig = three_bone_rig()
    for t in np.linspace(-0.1, 1.3, 141):
        R = rig.world_transforms(t)[0]
        RtR = np.swapaxes(R, -1, -2) @ R
        np.testing.assert_allclose(RtR, np.broadcast_to(np.eye(3), R.shape), atol=1e-13)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-13)


def test_rotation_takes_the_shortest_path_for_either_quaternion_sign():
    times = [0.0, 1.0]
    q0, q1 = quat([0, 0, 1], 0.0), quat([0, 0, 1], np.radians(170))
    for sign in (1, -1):
        bone = Bone("b", times, np.array([q0, sign * q1]))
        R = bone.evaluate(0.5)[0]
        assert rotation_angle(R) == pytest.approx(np.radians(85))
        assert R[1, 0] > 0  # about +z, not the long way round through -z
    # a turn of 240° between keys is interpolated as the shorter 120° the other way
    bone = Bone("b", times, np.array([axis_angle([0, 0, 1], a) for a in (0.0, np.radians(240))]))
    assert rotation_angle(bone.evaluate(0.5)[0]) == pytest.approx(np.radians(60))


def test_quaternion_and_matrix_keys_agree():
    rng = np.random.default_rng(3)
    axes, angles = rng.normal(size=(4, 3)), rng.uniform(-3, 3, 4)
    times = [0.0, 0.2, 0.9, 1.0]
    a = Bone("a", times, np.array([axis_angle(x, g) for x, g in zip(axes, angles, strict=True)]))
    b = Bone("b", times, np.array([quat(x, g) * s for x, g, s in zip(axes, angles, [1, -1, 1, -1], strict=True)]))
    for t in [0.1, 0.5, 0.95]:
        for u, w in zip(a.evaluate(t), b.evaluate(t), strict=True):
            np.testing.assert_allclose(u, w, atol=1e-12)


def test_one_bone_lbs_is_the_rigid_motion():
    times = [0.0, 0.4, 1.0]
    rotations = np.array([axis_angle([0.3, 1, 0.2], a) for a in (0.0, 1.0, 2.5)])
    translations = np.array([[0, 0, 0], [0.5, -0.2, 0.1], [1.0, 0.3, -0.7]])
    bone = Bone("only", times, rotations, translations)
    X = limb_points()
    rig = Rig([bone], np.ones((1, X.shape[1])), X)
    for t in [0.13, 0.5, 0.83]:
        R, p, dR, dp = bone.evaluate(t)
        np.testing.assert_allclose(rig.positions(t), R @ X + p[:, None], atol=1e-14)
        np.testing.assert_allclose(rig.velocities(t), dR @ X + dp[:, None], atol=1e-13)
        x = rig.positions(t)
        d0 = np.linalg.norm(X[:, :, None] - X[:, None, :], axis=0)
        d = np.linalg.norm(x[:, :, None] - x[:, None, :], axis=0)
        np.testing.assert_allclose(d, d0, atol=1e-13)


def test_rig_holds_still_outside_the_keys():
    rig = three_bone_rig()
    np.testing.assert_array_equal(rig.positions(-3.0), rig.positions(0.0))
    np.testing.assert_array_equal(rig.positions(9.0), rig.positions(1.2))
    np.testing.assert_array_equal(rig.velocities(-3.0), 0.0)
    np.testing.assert_array_equal(rig.velocities(9.0), 0.0)
    assert rig.duration == 1.2


def test_negative_weight_error_names_the_node_and_bone():
    X = limb_points(n=10)
    W = np.vstack([np.full(10, 0.5), np.full(10, 0.5)])
    W[0, 7], W[1, 7] = -0.25, 1.25
    bones = [Bone("thigh", [0.0]), Bone("shin", [0.0], parent="thigh")]
    with pytest.raises(AnimationError, match=r"thigh.*\[7\]"):
        Rig(bones, W, X)


def test_weight_sum_error_names_the_nodes():
    X = limb_points(n=10)
    W = np.vstack([np.full(10, 0.5), np.full(10, 0.5)])
    W[1, [3, 5]] = 0.4
    bones = [Bone("thigh", [0.0]), Bone("shin", [0.0], parent=0)]
    with pytest.raises(AnimationError, match=r"\[3, 5\]"):
        Rig(bones, W, X)
    W[1, [3, 5]] = 0.5 + 1e-9  # within the tolerance
    Rig(bones, W, X)


REFLECTION = np.diag([1.0, 1.0, -1.0])


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(times=[0.0, 0.0]), "strictly increasing"),
        (dict(times=[0.0, 1.0], rotations=np.array([np.eye(3), REFLECTION])), r"key\(s\) \[1\]"),
        (dict(times=[0.0, 1.0], rotations=np.array([np.eye(3), 2 * np.eye(3)])), r"key\(s\) \[1\]"),
        (dict(times=[0.0, 1.0], rotations=np.zeros((2, 4))), "zero quaternion"),
        (dict(times=[0.0, 1.0], translations=np.zeros((3, 3))), "translations"),
    ],
)
def test_bad_bone_keys_are_rejected_naming_the_bone(kwargs, needle):
    with pytest.raises(AnimationError, match=needle) as err:
        Bone("elbow", **kwargs)
    assert "elbow" in str(err.value)


def test_parent_must_come_first():
    X = limb_points(n=4)
    with pytest.raises(AnimationError, match="child"):
        Rig([Bone("child", [0.0], parent=1), Bone("root", [0.0])], np.full((2, 4), 0.5), X)


def test_smooth_weights_partition_unity_and_are_rigid_away_from_joints():
    X = limb_points(n=400)
    W = smooth_weights_along_axis(X, [0.5, 1.0], axis=[0, 0, 2.0], blend_width=0.2)
    assert W.shape == (3, 400)
    assert np.all(W >= 0)
    np.testing.assert_allclose(W.sum(axis=0), 1.0, atol=1e-15)
    z = X[2]
    np.testing.assert_array_equal(W[0, z < 0.4], 1.0)
    np.testing.assert_array_equal(W[1, (z > 0.6) & (z < 0.9)], 1.0)
    np.testing.assert_array_equal(W[2, z > 1.1], 1.0)
    # halfway through a blend the two bones share equally
    W_mid = smooth_weights_along_axis(np.array([[0.0], [0.0], [0.5]]), [0.5, 1.0], 2, 0.2)
    np.testing.assert_allclose(W_mid[:, 0], [0.5, 0.5, 0.0])
    rig = three_bone_rig()
    np.testing.assert_array_equal(rig.bone_of_node(), np.argmax(rig.weights, axis=0))
    assert set(rig.bone_of_node()[rig.rest_positions[2] < 0.4]) == {0}


def make_sequence():
    rng = np.random.default_rng(5)
    X = limb_points(n=30)
    times = np.array([0.0, 0.1, 0.25, 0.3, 0.6])
    frames = X[None] + rng.normal(scale=0.1, size=(len(times), 3, 30))
    return MeshSequence(frames, times), frames, times


def test_sequence_hits_frames_and_velocities_equal_central_difference():
    seq, frames, times = make_sequence()
    for f, t in enumerate(times):
        np.testing.assert_array_equal(seq.positions(t), frames[f])
    rng = np.random.default_rng(6)
    assert_velocities_match_fd(seq, np.r_[rng.uniform(0, 0.6, 20), -1.0, 2.0])
    np.testing.assert_array_equal(seq.rest_positions, frames[0])
    assert seq.duration == 0.6


def test_sequence_is_c1_across_frames():
    seq, _, times = make_sequence()
    for t in times:
        jump = np.abs(seq.velocities(t + 1e-9) - seq.velocities(t - 1e-9)).max()
        assert jump < 1e-5, (t, jump)


def write_frames(directory, n_frames=4, n_nodes=8, seed=0):
    rng = np.random.default_rng(seed)
    cells = [("tetra", np.array([[0, 1, 2, 3], [4, 5, 6, 7]]))]
    paths = []
    for f in range(n_frames):
        path = directory / f"frame_{f:03d}.vtu"
        meshio.write(path, meshio.Mesh(rng.uniform(size=(n_nodes, 3)), cells))
        paths.append(path)
    return paths, cells


def test_from_files_reads_frames_at_index_over_fps(tmp_path):
    paths, cells = write_frames(tmp_path)
    seq = MeshSequence.from_files(paths, fps=24, start_time=1.0)
    np.testing.assert_allclose(seq.times, 1.0 + np.arange(4) / 24)
    for f, p in enumerate(paths):
        np.testing.assert_allclose(seq.positions(seq.times[f]), meshio.read(p).points.T)
    np.testing.assert_array_equal(seq.cells["tetra"], cells[0][1].T)
    rest = meshio.Mesh(np.zeros((8, 3)), cells)
    from_rest = MeshSequence.from_files(paths, 24, rest_mesh=rest)
    np.testing.assert_array_equal(from_rest.rest_positions, 0.0)


def break_frame(path, how):
    mesh = meshio.read(path)
    if how == "missing":
        path.unlink()
    elif how == "node count":
        meshio.write(path, meshio.Mesh(np.vstack([mesh.points, [[0, 0, 0]]]), mesh.cells))
    elif how == "connectivity":
        swapped = np.array([[0, 1, 2, 3], [4, 5, 7, 6]])
        meshio.write(path, meshio.Mesh(mesh.points, [("tetra", swapped)]))
    elif how == "nan":
        points = mesh.points.copy()
        points[5, 1] = np.nan
        meshio.write(path, meshio.Mesh(points, mesh.cells))


@pytest.mark.parametrize("how", ["missing", "node count", "connectivity", "nan"])
def test_from_files_rejects_bad_frame_naming_file_and_frame(tmp_path, how):
    paths, _ = write_frames(tmp_path)
    break_frame(paths[2], how)
    with pytest.raises(AnimationError) as err:
        MeshSequence.from_files(paths, fps=24)
    message = str(err.value)
    assert "frame 2" in message and "frame_002.vtu" in message, message


def test_from_files_rejects_frames_unlike_the_rest_mesh(tmp_path):
    paths, cells = write_frames(tmp_path)
    rest = meshio.Mesh(np.zeros((9, 3)), cells)
    with pytest.raises(AnimationError, match=r"frame 0.*frame_000\.vtu.*rest mesh"):
        MeshSequence.from_files(paths, fps=24, rest_mesh=rest)


@pytest.mark.parametrize("fps", [0.0, -24.0, math.inf, math.nan])
def test_from_files_rejects_bad_fps(tmp_path, fps):
    paths, _ = write_frames(tmp_path, n_frames=2)
    with pytest.raises(AnimationError, match="fps"):
        MeshSequence.from_files(paths, fps=fps)


def test_from_usd_reads_time_samples_in_seconds(tmp_path):
    pytest.importorskip("pxr", reason="usd-core not installed")
    from pxr import Usd, UsdGeom, Vt

    path = str(tmp_path / "cache.usda")
    stage = Usd.Stage.CreateNew(path)
    stage.SetTimeCodesPerSecond(24)
    mesh = UsdGeom.Mesh.Define(stage, "/skin")
    mesh.GetFaceVertexCountsAttr().Set([3, 3])
    mesh.GetFaceVertexIndicesAttr().Set([0, 1, 2, 0, 2, 3])
    rng = np.random.default_rng(7)
    frames = rng.uniform(size=(3, 4, 3)).astype(np.float32)
    for code, pts in zip([0, 2, 4], frames, strict=True):
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts), Usd.TimeCode(code))
    stage.Save()
    seq = MeshSequence.from_usd(path, "/skin")
    np.testing.assert_allclose(seq.times, [0, 2 / 24, 4 / 24])
    np.testing.assert_allclose(seq.positions(2 / 24), frames[1].T)
    np.testing.assert_array_equal(seq.cells["triangle"], [[0, 0], [1, 2], [2, 3]])

    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(frames[0][:3]), Usd.TimeCode(6))
    stage.Save()
    with pytest.raises(AnimationError, match=r"cache\.usda.*time sample 6"):
        MeshSequence.from_usd(path, "/skin")
    with pytest.raises(AnimationError, match="/nothing"):
        MeshSequence.from_usd(path, "/nothing")


def test_time_scaled_plays_faster_and_scales_velocity():
    rig = three_bone_rig()
    fast = time_scaled(rig, 4.0)
    for t in [0.05, 0.13, 0.29]:
        np.testing.assert_array_equal(fast.positions(t), rig.positions(4 * t))
        np.testing.assert_allclose(fast.velocities(t), 4 * rig.velocities(4 * t), rtol=1e-15)
    assert fast.duration == pytest.approx(0.3)
    assert_velocities_match_fd(fast, [0.07, 0.2])
    for speed in (0.0, -1.0, math.inf):
        with pytest.raises(AnimationError, match="speed"):
            time_scaled(rig, speed)


def test_procedural_velocity_matches_analytic():
    X = limb_points(n=5)
    omega = 3.0

    def x(t):
        return X * (1 + 0.1 * math.sin(omega * t))

    anim = Procedural(x)
    for t in [0.0, 0.4, 1.7]:
        np.testing.assert_allclose(anim.velocities(t), X * 0.1 * omega * math.cos(omega * t), atol=1e-9)
    np.testing.assert_array_equal(anim.rest_positions, X)


def test_from_usd_reads_a_tet_mesh_and_its_connectivity(tmp_path):
    pytest.importorskip("pxr", reason="usd-core not installed")
    from pxr import Usd, UsdGeom, Vt

    path = str(tmp_path / "flesh.usdc")
    stage = Usd.Stage.CreateNew(path)
    tets = UsdGeom.TetMesh.Define(stage, "/flesh")
    tets.GetTetVertexIndicesAttr().Set(Vt.Vec4iArray.FromNumpy(np.array([[0, 1, 2, 3]], np.int32)))
    rest = np.eye(4, 3).astype(np.float32)
    tets.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(rest))  # the default value is the rest pose
    for code in (1, 2):
        tets.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(rest + code), Usd.TimeCode(code))
    stage.Save()
    seq = MeshSequence.from_usd(path, "/flesh")
    np.testing.assert_array_equal(seq.rest_positions, rest.T)
    np.testing.assert_array_equal(seq.frames, [rest.T + 1, rest.T + 2])
    np.testing.assert_array_equal(seq.cells["tetra"], [[0], [1], [2], [3]])


def test_from_usd_without_usd_core_says_how_to_install(monkeypatch, tmp_path):
    import sys

    monkeypatch.setitem(sys.modules, "pxr", None)
    with pytest.raises(ImportError, match="pip install usd-core"):
        MeshSequence.from_usd(tmp_path / "x.usdc", "/m")


def test_skinning_a_node_does_not_depend_on_the_others():
    rig = three_bone_rig()
    X = np.tile(rig.rest_positions, 1000)  # 60k nodes, one vectorized evaluation
    big = Rig(rig.bones, np.tile(rig.weights, 1000), X)
    x, v = big.positions(0.7), big.velocities(0.7)
    np.testing.assert_allclose(x[:, : rig.n_points], rig.positions(0.7), atol=1e-14)
    np.testing.assert_allclose(v[:, : rig.n_points], rig.velocities(0.7), atol=1e-13)
