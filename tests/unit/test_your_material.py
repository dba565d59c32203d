"""The tutorial's own material (``cases/tutorial/your_material.py``): each derivative against finite
differences of the one before, over random, large and inverted F, and its small-strain limit."""

import numpy as np
import pytest

from skinsim.cases.tutorial.your_material import FungType
from skinsim.materials import CorotatedLinear, MaterialError


def _samples(rng, n=40):
    F = np.eye(3)[:, :, None] + 0.4 * rng.standard_normal((3, 3, n))
    F[:, 2, : n // 4] *= -1.0  # inverted
    return F


MATERIAL = FungType(youngs_modulus=3e4, poisson_ratio=0.4, exponent=3.0)


def test_stress_is_the_energy_gradient():
    rng = np.random.default_rng(0)
    F = _samples(rng)
    P = MATERIAL.stress(F)
    h = 1e-6
    for i in range(3):
        for J in range(3):
            dF = np.zeros_like(F)
            dF[i, J] = h
            fd = (MATERIAL.energy(F + dF) - MATERIAL.energy(F - dF)) / (2 * h)
            np.testing.assert_allclose(P[i, J], fd, rtol=1e-6, atol=1e-6 * np.abs(P).max())


def test_exact_tangent_is_the_stress_gradient_and_the_projected_one_is_psd():
    rng = np.random.default_rng(1)
    F = _samples(rng)
    A = MATERIAL.tangent(F, project=False)
    h = 1e-6
    for k in range(3):
        for L in range(3):
            dF = np.zeros_like(F)
            dF[k, L] = h
            fd = (MATERIAL.stress(F + dF) - MATERIAL.stress(F - dF)) / (2 * h)
            np.testing.assert_allclose(A[:, :, k, L], fd, rtol=1e-5, atol=1e-5 * np.abs(A).max())
    Ap = np.moveaxis(MATERIAL.tangent(F, project=True).reshape(9, 9, -1), -1, 0)
    assert np.linalg.eigvalsh(0.5 * (Ap + Ap.transpose(0, 2, 1))).min() >= -1e-8 * np.abs(Ap).max()


def test_small_strain_limit_is_the_corotated_model_and_parameters_are_checked():
    rng = np.random.default_rng(2)
    F = np.eye(3)[:, :, None] + 1e-4 * rng.standard_normal((3, 3, 10))
    reference = CorotatedLinear(youngs_modulus=3e4, poisson_ratio=0.4)
    np.testing.assert_allclose(MATERIAL.stress(F), reference.stress(F), rtol=1e-3, atol=1e-3)
    with pytest.raises(MaterialError, match="exponent"):
        FungType(youngs_modulus=3e4, poisson_ratio=0.4, exponent=0.0)
    with pytest.raises(MaterialError, match="poisson_ratio"):
        FungType(youngs_modulus=3e4, poisson_ratio=0.5)
