"""The cantilever convergence study (``cases/validation/cantilever.py``): its Richardson/GCI arithmetic
on a known sequence, its beam against Euler–Bernoulli at small deflection, and (slow) the whole study
through ``skinsim validate``."""

import math

import numpy as np
import pytest
from matplotlib.image import imread

from skinsim.cases.validation import STUDIES, cantilever
from skinsim.validate import main, run_validation


def test_richardson_recovers_the_order_and_the_limit_of_a_known_sequence():
    h = np.array([0.4, 0.2, 0.1])
    out = cantilever.richardson(2.0 + 3.0 * h**2)
    assert out["asymptotic"] and out["order"] == pytest.approx(2.0, rel=1e-12)
    assert out["extrapolated"] == pytest.approx(2.0, rel=1e-12)
    # Roache's GCI: 1.25 |w1 − w2| / |w1| / (2^p − 1)
    assert out["gci"] == pytest.approx(1.25 * (3 * 0.04 - 3 * 0.01) / (2.0 + 0.03) / 3.0, rel=1e-12)


def test_richardson_says_when_the_meshes_are_not_asymptotic():
    out = cantilever.richardson(np.array([0.011, 0.031, 0.070]))  # growing increments (locking P1)
    assert not out["asymptotic"] and math.isnan(out["extrapolated"]) and out["gci"] == math.inf


@pytest.mark.slow
def test_stiff_p2_beam_approaches_euler_bernoulli():
    """Small deflection: w = q L⁴ / (8 E I) = 1.5 ρ g L⁴ / (E a²) for a square section (the converged 3-D
    beam is ~1% softer: shear). P2 approaches it from below as the mesh is refined (measured: 8% low
    on 8 × 2 × 2 tets cells; the clamped root and the coarse section are stiff)."""
    params = cantilever.Params(youngs_modulus=1e9)
    beam_theory = 1.5 * params.density * params.gravity * params.length**4 / (params.youngs_modulus * params.width**2)
    coarse, fine = (cantilever.solve(params, n, order=2)[0] for n in (4, 8))
    assert coarse < fine < 1.02 * beam_theory
    assert abs(fine - beam_theory) < 0.1 * beam_theory


def test_the_study_is_registered_apart_from_the_default_run():
    assert "cantilever" in STUDIES
    assert main(["--list"]) == 0


@pytest.mark.slow
def test_cantilever_study_converges_and_draws_its_chart(tmp_path):
    (result,) = run_validation(["cantilever"], out=tmp_path, echo=None)
    assert result.passed, result.errors
    p2 = result.exact["richardson_P2"]
    assert p2["asymptotic"] and p2["order"] > 1.5
    assert result.fem["tip_P2"][-1] > 0.1 * result.params.length  # a large deflection
    # P1 locks: its finest mesh is further from the reference than P2's coarsest
    reference = result.exact["tip_P2_extrapolated"][0]
    assert abs(result.fem["tip_P1"][-1] - reference) > abs(result.fem["tip_P2"][0] - reference)
    image = imread(tmp_path / "cantilever.png")
    assert image.shape[:2] == (400, 600) and image[..., :3].std() > 0.05
