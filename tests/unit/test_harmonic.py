"""Harmonic transfer of surface data to the tet nodes (skinsim.animation.harmonic): weights and motion."""

import numpy as np
import pytest

from skinsim.animation import Bone, MeshSequence, Rig, smooth_weights_along_axis
from skinsim.animation.harmonic import (
    HarmonicExtension,
    HarmonicSequence,
    SurfaceTransfer,
    depth_below_surface,
    harmonic_weights,
)
from skinsim.animation.rotations import _exp_so3
from skinsim.mesh import ball_tets, boundary_surface, box_tets, sphere_surface


@pytest.fixture(scope="module")
def ball():
    mesh = ball_tets(radius=0.1, refine=2)
    return mesh, HarmonicExtension(mesh.p, mesh.t)


def _surface_weights(points):
    """Three joints blended along x over the ball's surface: non-negative, summing to 1."""
    return smooth_weights_along_axis(points, [-0.03, 0.03], 0, 0.04)


def test_affine_surface_field_is_reproduced_inside(ball):
    mesh, ext = ball
    A, b = np.array([[0.3, -1.2, 0.5], [2.0, 0.1, -0.7], [0.4, 0.9, 1.1]]), np.array([0.01, -0.02, 0.03])
    field = A @ mesh.p + b[:, None]
    extended = ext.extend(field[:, ext.boundary_nodes])
    assert ext.interior_nodes.size > 50
    np.testing.assert_allclose(extended[:, ext.interior_nodes], field[:, ext.interior_nodes], atol=1e-12)


def test_a_non_harmonic_field_is_not_reproduced(ball):
    """The check above can fail: a quadratic field's interior values differ from its extension."""
    mesh, ext = ball
    field = mesh.p[0] ** 2
    extended = ext.extend(field[ext.boundary_nodes])
    assert np.abs(extended - field).max() > 1e-4


def test_transferred_weights_sum_to_one_lie_in_unit_interval_and_equal_surface_data(ball):
    mesh, ext = ball
    W_b = _surface_weights(mesh.p[:, ext.boundary_nodes])
    W = harmonic_weights(ext, W_b)
    np.testing.assert_allclose(W.sum(axis=0), 1.0, atol=1e-12)
    assert W.min() >= 0.0 and W.max() <= 1.0
    np.testing.assert_allclose(W[:, ext.boundary_nodes], W_b, atol=1e-12)
    assert 0.05 < W[1, ext.interior_nodes].mean() < 0.95  # the middle joint reaches inside


def test_rigid_motion_of_all_joints_moves_every_node_rigidly(ball):
    mesh, ext = ball
    W = harmonic_weights(ext, _surface_weights(mesh.p[:, ext.boundary_nodes]))
    R, c = _exp_so3(np.array([0.4, -0.9, 0.3])), np.array([0.05, -0.2, 0.1])
    times = np.array([0.0, 1.0])
    bones = [
        Bone(f"b{j}", times, rotations=np.stack([np.eye(3), R]), translations=np.stack([np.zeros(3), c]))
        for j in range(3)
    ]
    x = Rig(bones, W, mesh.p).positions(1.0)
    np.testing.assert_allclose(x, R @ mesh.p + c[:, None], atol=1e-10)


def test_surface_transfer_interpolates_affine_fields_on_a_different_surface():
    surface = sphere_surface(0.1, 3)
    mesh = ball_tets(radius=0.1, refine=2)  # its boundary nodes are not the surface's vertices
    ext = HarmonicExtension(mesh.p, mesh.t)
    transfer = SurfaceTransfer(surface.points, surface.triangles, mesh.p[:, ext.boundary_nodes])
    field = np.array([[1.0, 2.0, -3.0]]) @ surface.points
    on_tet = transfer(field)
    closest = transfer.binding.points(surface.points, surface.triangles)
    np.testing.assert_allclose(on_tet, np.array([[1.0, 2.0, -3.0]]) @ closest, atol=1e-14)
    assert transfer.distance.max() < 0.01


@pytest.mark.parametrize("on_surface", [True, False], ids=["tet-surface-on-input", "tet-surface-off-input"])
def test_harmonic_sequence_reproduces_an_affine_surface_motion_and_its_velocity(on_surface):
    """Exact where the tet mesh's surface lies on the input; otherwise off by at most |A − I|·distance
    (the transfer evaluates the displacement at each boundary node's closest point on the input)."""
    mesh = ball_tets(radius=0.1, refine=2)
    surface = boundary_surface(mesh) if on_surface else sphere_surface(0.1, 2)
    times = np.linspace(0.0, 1.0, 6)
    A = lambda t: np.eye(3) + t * np.array([[0.2, 0.1, 0.0], [0.0, -0.1, 0.3], [0.1, 0.0, 0.2]])  # noqa: E731
    frames = np.stack([A(t) @ surface.points + np.array([[0.1 * t], [0.0], [-0.2 * t]]) for t in times])
    sequence = MeshSequence(frames, times)
    motion = HarmonicSequence(sequence, surface.triangles, mesh.p, mesh.t)
    t = 0.37
    # the cache is a spline through affine frames, so at t it is affine too: x = A_s(t) X + c_s(t)
    s_t, X_s = sequence.positions(t), surface.points
    M = np.linalg.lstsq(np.vstack([X_s, np.ones(X_s.shape[1])]).T, s_t.T, rcond=None)[0].T
    expected = M[:, :3] @ mesh.p + M[:, 3:]
    error = np.abs(motion.positions(t) - expected).max()
    if on_surface:
        assert error < 1e-12
    else:
        bound = np.linalg.norm(M[:, :3] - np.eye(3), 2) * motion.transfer.distance.max()
        assert 1e-8 < error <= bound
    h = 1e-6
    fd = (motion.positions(t + h) - motion.positions(t - h)) / (2 * h)
    np.testing.assert_allclose(motion.velocities(t), fd, atol=1e-7)
    assert motion.duration == sequence.duration


def test_depth_below_surface_of_a_box():
    mesh = box_tets(size=(1.0, 1.0, 1.0), divisions=(4, 4, 4))
    depth = depth_below_surface(mesh.p, mesh.t)
    exact = np.min(np.vstack([mesh.p, 1.0 - mesh.p]), axis=0)
    np.testing.assert_allclose(depth, exact, atol=1e-12)
