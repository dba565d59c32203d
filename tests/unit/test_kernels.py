"""The compiled element kernels' cheaper paths against their exact ones (skinsim._kernels).

The Jacobi SVD of the element pass computes a rotation whose pivot is small by a series
(``_small_rotation``) and sweeps rotation by rotation: the rotation is held to the exact formula to
round-off, and whole passes, where the small rotations do the last sweeps, to the numpy backend's
SVD (``numpy.linalg.svd``) to 1e-12.
"""

import numpy as np
import pytest
from skfem import MeshTet

from skinsim import materials as M
from skinsim.assembly import FusedAssembler, numba_available
from skinsim.mapping import tet_basis

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is not installed")

EPS = np.finfo(float).eps


def rotations(kind, spp, sqq, spq):
    """(t, c, s) of the ``kind`` ('small' or 'exact') rotation for each pivot (arrays)."""
    from numba import njit

    from skinsim import _kernels

    @njit
    def run(small, a, b, h, out):
        for i in range(a.size):
            if small:
                t, c, s = _kernels._small_rotation(a[i], b[i], h[i])
            else:
                t, c, s = _kernels._rotation(a[i], b[i], h[i])
            out[0, i], out[1, i], out[2, i] = t, c, s

    out = np.empty((3, spp.size))
    run(kind == "small", spp, sqq, spq, out)
    return out


def pivots(q_max, n=4000, seed=0):
    """Pivots (S_pp, S_qq, S_pq) with |2 S_pq / (S_qq − S_pp)| log-spread up to q_max, both signs,
    at scales 1e-3 … 1e3."""
    rng = np.random.default_rng(seed)
    q = rng.choice([-1.0, 1.0], n) * q_max * 10.0 ** rng.uniform(-14.0, 0.0, n)
    d = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-3.0, 3.0, n)
    spp = rng.uniform(0.5, 2.0, n) * np.abs(d)
    return spp, spp + d, 0.5 * q * d


def test_small_rotation_is_the_exact_rotation_to_round_off():
    from skinsim._kernels import SMALL_ANGLE

    spp, sqq, spq = pivots(np.sqrt(SMALL_ANGLE))
    small, exact = rotations("small", spp, sqq, spq), rotations("exact", spp, sqq, spq)
    assert np.all(np.abs(small[1] - exact[1]) <= 4 * EPS)  # c ≈ 1
    assert np.all(np.abs(small[0] - exact[0]) <= 4 * EPS * np.abs(exact[0]))
    assert np.all(np.abs(small[2] - exact[2]) <= 6 * EPS * np.abs(exact[2]))
    # and the comparison can fail: ten times the pivot bound is outside the series' domain
    spp, sqq, spq = pivots(10 * np.sqrt(SMALL_ANGLE), seed=1)
    far = np.abs(rotations("small", spp, sqq, spq)[0] - rotations("exact", spp, sqq, spq)[0])
    assert far.max() > 1e3 * EPS * np.abs(rotations("exact", spp, sqq, spq)[0]).max()


def test_a_zero_pivot_of_equal_diagonals_is_no_rotation():
    zero = np.zeros(1)
    t, c, s = rotations("small", np.ones(1), np.ones(1), zero)[:, 0]
    assert (t, c, s) == (0.0, 1.0, 0.0)


@pytest.mark.parametrize("warm_start", [False, True])
@pytest.mark.parametrize("strain", [1e-2, 1e-5])
def test_a_pass_whose_last_sweeps_are_small_rotations_equals_the_numpy_svd(strain, warm_start):
    """Distinct stretches (1 ± 0.2, 1) under random rotations, perturbed by ``strain``: after the
    first sweeps every lane's pivots are small, so the last sweeps take the series; the forces,
    stretches and energy equal the numpy backend's (numpy.linalg.svd) to 1e-12."""
    mesh = MeshTet.init_tensor(*[np.linspace(0.0, 1.0, 9)] * 3)  # 3072 tets: 48 chunks
    rng = np.random.default_rng(2)
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    R = np.eye(3) + np.sin(0.7) * K + (1.0 - np.cos(0.7)) * K @ K
    A = R @ np.diag([1.2, 1.0, 0.8]) @ R.T
    x = A @ mesh.p + strain * rng.standard_normal(mesh.p.shape)
    basis = tet_basis(mesh)
    material = M.Biphasic(youngs_modulus=2e4, poisson_ratio=0.35, stiffening=5.0, stretch_threshold=0.05)
    fused = FusedAssembler(basis, material, backend="numba", warm_start=warm_start)
    numpy = FusedAssembler(basis, material, backend="numpy")
    for k in range(2):  # the second call warm-starts from the first
        xk = x + 0.1 * strain * k * rng.standard_normal(x.shape)
        (f, fields), (f_ref, fields_ref) = fused.force(xk), numpy.force(xk)
        assert np.max(np.abs(f - f_ref)) <= 1e-12 * np.max(np.abs(f_ref))
        assert np.max(np.abs(fields.stretches - fields_ref.stretches)) <= 1e-12
        assert abs(fields.energy - fields_ref.energy) <= 1e-12 * abs(fields_ref.energy)
