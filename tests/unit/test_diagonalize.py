"""Invertible SVD and polar decomposition: reconstruction, orientation, sign convention, degeneracy."""

import numpy as np
import pytest
from helpers import random_rotation
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from skinsim.diagonalize import polar, principal_stretches, svd_invertible


def degenerate_gradients(d=3, k=3):
    """Hard cases as a (d, k, N) batch: repeated, zero, negative stretches, F = 0, reflections."""
    rng = np.random.default_rng(7)
    R, Q = random_rotation(rng, d), random_rotation(rng, k)
    cases = [np.zeros((d, k)), np.eye(d, k), 2.0 * np.eye(d, k), R[:, :k] @ Q]
    for sig in (
        [1.0, 1.0, 0.0],
        [1.0, 0.0, 0.0],
        [2.0, 2.0, 1e-14],
        [1.0, 1.0, -1.0],
        [-1.0, -1.0, -1.0],
        [3.0, 1e-9, 1e-9],
        [1.0, 1.0 + 1e-13, 1.0],
    ):
        cases.append(R[:, :k] @ np.diag(sig[:k]) @ Q.T)
    cases.append(np.diag([1.0, 1.0, -1.0][:d])[:, :k])
    return np.stack(cases, axis=-1)


def random_gradients(rng, shape, d=3, k=3):
    F = np.eye(d, k).reshape((d, k) + (1,) * len(shape)) + 0.6 * rng.standard_normal((d, k) + shape)
    return F


def reconstruct(U, S, V):
    return np.einsum("ia...,a...,ja...->ij...", U, S, V)


@pytest.mark.parametrize("d,k", [(3, 3), (2, 2), (3, 2)])
def test_svd_reconstructs_random_and_degenerate_gradients(d, k):
    rng = np.random.default_rng(0)
    F = np.concatenate([random_gradients(rng, (200,), d, k), degenerate_gradients(d, k)], axis=-1)
    U, S, V = svd_invertible(F)
    assert U.shape == (d, k, F.shape[-1]) and S.shape == (k, F.shape[-1]) and V.shape == (k, k, F.shape[-1])
    assert np.all(np.isfinite(U)) and np.all(np.isfinite(S)) and np.all(np.isfinite(V))
    scale = 1.0 + np.abs(F).max(axis=(0, 1))
    assert np.all(np.abs(reconstruct(U, S, V) - F).max(axis=(0, 1)) <= 1e-12 * scale)


@pytest.mark.parametrize("d", [3, 2])
def test_square_svd_rotations_are_proper_and_only_last_stretch_negative_when_inverted(d):
    rng = np.random.default_rng(1)
    F = np.concatenate([random_gradients(rng, (300,), d, d), degenerate_gradients(d, d)], axis=-1)
    U, S, V = svd_invertible(F)
    eye = np.eye(d)[:, :, None]
    for R in (U, V):
        assert np.allclose(np.einsum("ian,ibn->abn", R, R), eye, atol=1e-12)
        assert np.allclose(np.linalg.det(np.moveaxis(R, -1, 0)), 1.0, atol=1e-12)
    assert np.all(S[:-1] >= 0)
    assert np.all(np.diff(np.abs(S), axis=0) <= 1e-15)  # decreasing magnitude
    detF = np.linalg.det(np.moveaxis(F, -1, 0))
    clear = np.abs(detF) > 1e-10
    assert np.array_equal(S[-1, clear] < 0, detF[clear] < 0)
    assert np.allclose(np.prod(S, axis=0), detF, atol=1e-12)


def test_inverted_tet_keeps_sign_on_smallest_stretch():
    F = np.diag([2.0, 0.5, -0.25])[:, :, None]
    U, S, V = svd_invertible(F)
    assert np.allclose(S[:, 0], [2.0, 0.5, -0.25], atol=1e-14)


def test_thin_svd_has_orthonormal_columns_proper_v_and_outward_normal():
    rng = np.random.default_rng(2)
    F = np.concatenate([random_gradients(rng, (300,), 3, 2), degenerate_gradients(3, 2)], axis=-1)
    U, S, V = svd_invertible(F)
    assert np.allclose(np.einsum("ian,ibn->abn", U, U), np.eye(2)[:, :, None], atol=1e-12)
    assert np.allclose(np.linalg.det(np.moveaxis(V, -1, 0)), 1.0, atol=1e-12)
    assert np.all(S >= 0)
    normal = np.cross(U[:, 0], U[:, 1], axis=0)
    area = np.cross(F[:, 0], F[:, 1], axis=0)
    nondegenerate = np.linalg.norm(area, axis=0) > 1e-8
    assert np.all(np.einsum("in,in->n", normal, area)[nondegenerate] > 0)
    assert np.allclose(np.prod(S, axis=0), np.linalg.norm(area, axis=0), atol=1e-12)


def test_svd_keeps_skfem_batch_shape():
    rng = np.random.default_rng(3)
    F = random_gradients(rng, (5, 4))
    U, S, V = svd_invertible(F)
    assert U.shape == (3, 3, 5, 4) and S.shape == (3, 5, 4) and V.shape == (3, 3, 5, 4)
    assert np.allclose(reconstruct(U, S, V), F, atol=1e-12)
    U1, S1, V1 = svd_invertible(F[:, :, 2, 3])  # no batch at all
    assert S1.shape == (3,) and np.allclose(S1, S[:, 2, 3], atol=1e-13)


def test_nonfinite_entries_give_nan_only_for_their_element():
    F = np.stack([np.eye(3), np.full((3, 3), np.nan), 2.0 * np.eye(3)], axis=-1)
    U, S, V = svd_invertible(F)
    assert np.all(np.isnan(S[:, 1])) and np.allclose(S[:, 2], 2.0)


def test_bad_shape_is_rejected():
    with pytest.raises(ValueError, match="shape"):
        svd_invertible(np.zeros((2, 3, 4)))


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, (3, 3), elements=st.floats(-3.0, 3.0, allow_nan=False)))
def test_svd_reconstructs_any_bounded_gradient(F):
    U, S, V = svd_invertible(F)
    assert np.abs(reconstruct(U, S, V) - F).max() <= 1e-12 * (1.0 + np.abs(F).max())
    assert abs(np.linalg.det(U) - 1.0) < 1e-12 and abs(np.linalg.det(V) - 1.0) < 1e-12


@pytest.mark.parametrize("d,k", [(3, 3), (2, 2), (3, 2)])
def test_polar_gives_proper_rotation_and_symmetric_stretch(d, k):
    rng = np.random.default_rng(4)
    F = np.concatenate([random_gradients(rng, (200,), d, k), degenerate_gradients(d, k)], axis=-1)
    R, S = polar(F)
    assert np.allclose(np.einsum("ijn,jkn->ikn", R, S), F, atol=1e-12)
    assert np.array_equal(S, np.swapaxes(S, 0, 1))
    assert np.allclose(np.einsum("ian,ibn->abn", R, R), np.eye(k)[:, :, None], atol=1e-12)
    if d == k:
        assert np.allclose(np.linalg.det(np.moveaxis(R, -1, 0)), 1.0, atol=1e-12)


def test_polar_stretch_is_indefinite_exactly_when_inverted():
    rng = np.random.default_rng(5)
    Q = random_rotation(rng)
    F = np.stack([Q @ np.diag([1.5, 0.8, 0.6]), Q @ np.diag([1.5, 0.8, -0.6]) @ Q.T], axis=-1)
    _, S = polar(F)
    eig = np.linalg.eigvalsh(np.moveaxis(S, -1, 0))
    assert np.all(eig[0] > 0)
    assert eig[1, 0] < 0 and np.all(eig[1, 1:] > 0)


@pytest.mark.parametrize("d, k", [(3, 3), (2, 2), (3, 2)])
def test_principal_stretches_equal_the_invertible_svd_stretches(d, k):
    """The compiled stretches-only path keeps svd_invertible's order and sign rule, to 1e-12."""
    rng = np.random.default_rng(11)
    F = np.concatenate([random_gradients(rng, (2000,), d, k), degenerate_gradients(d, k)], axis=-1)
    F[:, :, 3] = np.nan  # a non-finite element: NaN for it alone
    want, got = svd_invertible(F)[1], principal_stretches(F)
    assert got.shape == want.shape == (k, F.shape[-1])
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    assert np.isnan(got[:, 3]).all() and np.isfinite(np.delete(got, 3, axis=1)).all()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12, equal_nan=True)
    if d == k:
        assert (got[-1] < 0).sum() > 100  # inverted elements are in the batch: the sign is tested


def test_principal_stretches_keep_skfem_batch_shape():
    rng = np.random.default_rng(2)
    F = random_gradients(rng, (7, 4))
    np.testing.assert_allclose(principal_stretches(F), svd_invertible(F)[1], rtol=0, atol=1e-12)
    assert principal_stretches(F).shape == (3, 7, 4)
