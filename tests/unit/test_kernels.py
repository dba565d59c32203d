"""The compiled element kernels' restructured paths against their references (skinsim._kernels).

The element pass's Jacobi SVD sweeps rotation by rotation (one lane loop each): held equal to the
bit to the scalar sweep, and whole passes, cold and warm-started, to the numpy backend's SVD
(``numpy.linalg.svd``) to 1e-12.
"""

import numpy as np
import pytest
from skfem import MeshTet

from skinsim import materials as M
from skinsim.assembly import FusedAssembler, numba_available
from skinsim.mapping import tet_basis

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is not installed")


def test_the_lane_sweep_rotation_by_rotation_is_the_scalar_sweep_to_the_bit():
    """``_jacobi_sweep3`` (one lane loop per rotation) against ``_sweep`` (the retarget kernel's, the
    whole sweep per lane): the same operations in the same order, so the same bits, sweep after sweep."""
    from numba import njit

    from skinsim import _kernels as K

    @njit
    def both(n, sweeps, lanes, scalar):
        for _ in range(sweeps):
            K._jacobi_sweep3(lanes, n)
            for l in range(n):
                s = _sweep_one(scalar, l)
                for k in range(15):
                    scalar[k, l] = s[k]

    @njit
    def _sweep_one(state, l):
        return K._sweep(
            state[0, l], state[1, l], state[2, l], state[3, l], state[4, l], state[5, l],
            state[6, l], state[7, l], state[8, l], state[9, l], state[10, l], state[11, l],
            state[12, l], state[13, l], state[14, l],
        )  # fmt: skip

    rng = np.random.default_rng(0)
    n = K.CHUNK
    F = np.eye(3) + 0.3 * rng.standard_normal((n, 3, 3))
    F[: n // 4] = np.eye(3) + 1e-9 * rng.standard_normal((n // 4, 3, 3))  # near-degenerate clusters
    C = np.einsum("lki,lkj->lij", F, F)
    scalar = np.zeros((15, n))
    for k, (i, j) in enumerate([(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]):
        scalar[k] = C[:, i, j]
    scalar[[6, 10, 14]] = 1.0
    lanes = np.zeros(K._ROWS3 * n)
    for k in range(15):
        row = K._C3 + k if k < 6 else K._V3 + k - 6
        lanes[row * n : (row + 1) * n] = scalar[k]
    both(n, 5, lanes, scalar)
    for k in range(15):
        row = K._C3 + k if k < 6 else K._V3 + k - 6
        np.testing.assert_array_equal(lanes[row * n : (row + 1) * n], scalar[k])
    # the state is diagonalized: the check above compares converged sweeps, not a no-op
    assert np.max(np.abs(scalar[3:6])) <= 1e-14 * np.max(np.abs(scalar[:3]))
    assert np.max(np.abs(C[:, 0, 1])) > 1e-2


@pytest.mark.parametrize("warm_start", [False, True])
@pytest.mark.parametrize("strain", [1e-2, 1e-5])
def test_the_pass_equals_the_numpy_svd_cold_and_warm_started(strain, warm_start):
    """Distinct stretches (1 ± 0.2, 1) under a rotation, perturbed by ``strain`` (1e-5: nearly the
    same FᵀF in every lane of a chunk; 1e-2: lanes that converge after different sweep counts, so
    stragglers): the forces, stretches and energy equal the numpy backend's (numpy.linalg.svd) to
    1e-12."""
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
