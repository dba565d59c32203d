"""Material models: every potential against finite differences of the one before, invariances,
definiteness of the projected tangent, the small-strain limit (also through scikit-fem), the closed
forms of docs/design.md 2.7, the hinge and the parameter validation."""

import numpy as np
import pytest

from skinsim.materials import (Biphasic, BiphasicStableNeoHookean, CorotatedLinear, MaterialError,
                               MembraneBiphasic, MembraneCorotatedLinear, StableNeoHookean, hinge,
                               lame, lame_plane_stress)

from helpers import random_rotation

THRESHOLDS = dict(stiffening=8.0, volume_stiffening=5.0, stretch_threshold=0.15,
                  volume_threshold=0.1, transition_width=0.05)
MATERIALS = {
    "corotated": CorotatedLinear(1e4, 0.3),
    "biphasic": Biphasic(1e4, 0.3, **THRESHOLDS),
    "snh": StableNeoHookean(1e4, 0.3),
    "biphasic_snh": BiphasicStableNeoHookean(1e4, 0.3, **THRESHOLDS),
    "membrane": MembraneCorotatedLinear(1e5, 0.3, thickness=2e-3),
    "membrane_biphasic": MembraneBiphasic(1e5, 0.3, thickness=2e-3, **THRESHOLDS),
}
VOLUMETRIC = [k for k, m in MATERIALS.items() if m.dim == 3]
BIPHASIC = ["biphasic", "biphasic_snh", "membrane_biphasic"]


@pytest.fixture(params=list(MATERIALS), ids=list(MATERIALS))
def material(request):
    return MATERIALS[request.param]


def scale(mat):
    """A modulus scale for tolerances (Pa or N/m)."""
    return mat.mu + abs(mat.lam) + getattr(mat, "mu_b", 0.0) + getattr(mat, "kappa_b", 0.0)


# Principal stretches that cross every regime of the biphasic models (thresholds 0.15 in stretch and
# 0.1 in volume, band width 0.05): soft, inside the bands, stiff; compressed, inverted, near-degenerate,
# near-repeated. No pair sums near zero (where the co-rotated pair modulus is truly singular), and
# no stretch or J exactly on a knot of the hinge (the tangent is only C⁰ there: FD error O(h)).
TET_STRETCHES = [
    (1.0, 1.0, 1.0), (1.05, 0.97, 1.02), (1.17, 1.0, 1.0), (1.12, 1.0, 1.0), (1.19, 0.83, 1.0),
    (1.3, 1.0, 0.95), (1.6, 0.7, 0.9), (0.82, 0.82, 1.0), (0.6, 0.86, 1.1), (1.21, 1.0, -0.3),
    (0.9, 1.1, -0.05), (1.4, 0.5, 0.05), (1.0, 1.0 + 1e-9, 1.3), (1.17, 1.17, 1.17 + 1e-10),
    (1.0, 1.0, 0.5), (0.4, 1.5, 1.8), (2.0, 1.0, -0.6), (0.88, 0.9, 1.25),
]
MEMBRANE_STRETCHES = [
    (1.0, 1.0), (1.05, 0.97), (1.17, 1.0), (1.12, 1.0), (1.19, 0.83), (1.3, 0.95), (1.6, 0.7),
    (0.82, 0.82), (0.6, 1.1), (1.0, 1.0 + 1e-9), (1.17, 1.17 + 1e-10), (0.4, 1.8), (0.88, 1.27),
    (1.08, 1.04),
]


def sample_gradients(mat, seed=0):
    """Deformation gradients ``R1 diag(σ) R2ᵀ`` (3, dim, N) over the stretch list, random rotations."""
    rng = np.random.default_rng(seed)
    stretches = TET_STRETCHES if mat.dim == 3 else MEMBRANE_STRETCHES
    F = []
    for sig in stretches:
        for _ in range(2):
            R1, R2 = random_rotation(rng, 3), random_rotation(rng, mat.dim)
            F.append(R1[:, :mat.dim] @ np.diag(sig) @ R2.T)
    return np.stack(F, axis=-1)


def central_difference(fun, F, h=1e-6):
    """``d fun / dF`` with the perturbed index (k, L) appended after fun's own leading indices."""
    d, k = F.shape[:2]
    columns = []
    for a in range(d):
        for b in range(k):
            step = np.zeros_like(F)
            step[a, b] = h
            columns.append((fun(F + step) - fun(F - step)) / (2.0 * h))
    G = np.stack(columns, axis=-2)
    return G.reshape(G.shape[:-2] + (d, k, F.shape[-1]))


def as_matrices(A):
    """(3, dim, 3, dim, N) -> (N, 3 dim, 3 dim)."""
    n = A.shape[0] * A.shape[1]
    return np.moveaxis(A.reshape(n, n, -1), -1, 0)


# ---------------------------------------------------------------- derivatives

def test_stress_is_energy_gradient(material):
    F = sample_gradients(material)
    P = material.stress(F)
    assert np.abs(P - central_difference(material.energy, F)).max() <= 1e-7 * scale(material)


def test_unprojected_tangent_is_stress_gradient(material):
    F = sample_gradients(material, seed=1)
    A = material.tangent(F, project=False)
    assert np.abs(A - central_difference(material.stress, F)).max() <= 1e-7 * scale(material)


def test_diagonal_space_derivatives_are_consistent(material):
    rng = np.random.default_rng(2)
    S = np.array(TET_STRETCHES if material.dim == 3 else MEMBRANE_STRETCHES).T
    S = S + 1e-3 * rng.standard_normal(S.shape)
    h = 1e-6
    eye = np.eye(material.dim)[:, :, None]
    grad = np.stack([(material.psi(S + h * e) - material.psi(S - h * e)) / (2 * h) for e in eye])
    hess = np.stack([(material.dpsi(S + h * e) - material.dpsi(S - h * e)) / (2 * h) for e in eye],
                    axis=1)
    assert np.abs(material.dpsi(S) - grad).max() <= 1e-7 * scale(material)
    assert np.abs(material.d2psi(S) - hess).max() <= 1e-7 * scale(material)


def test_stress_and_tangent_agree_with_separate_calls(material):
    F = sample_gradients(material, seed=3)
    P, A = material.stress_and_tangent(F, project=True)
    assert np.array_equal(P, material.stress(F))
    assert np.allclose(A, material.tangent(F), rtol=0, atol=1e-12 * scale(material))


def test_batch_shape_follows_skfem_layout(material):
    F = sample_gradients(material)[..., :12].reshape(3, material.dim, 4, 3)
    P, A = material.stress_and_tangent(F)
    assert material.energy(F).shape == (4, 3)
    assert P.shape == (3, material.dim, 4, 3)
    assert A.shape == (3, material.dim, 3, material.dim, 4, 3)
    assert material.wave_modulus(F).shape == (4, 3)
    flat = material.tangent(F.reshape(3, material.dim, 12))
    assert np.array_equal(A.reshape(flat.shape), flat)


# ---------------------------------------------------------------- definiteness

def hard_gradients(mat, seed=4):
    """Anything goes: large random F, inverted, flattened, near the singular pair sums."""
    rng = np.random.default_rng(seed)
    F = np.eye(3, mat.dim)[:, :, None] + 0.8 * rng.standard_normal((3, mat.dim, 400))
    extra = [np.zeros((3, mat.dim)), np.eye(3, mat.dim), np.diag([1.0, 1.0, -1.0])[:, :mat.dim],
             np.diag([0.3, -0.3, 1.0])[:, :mat.dim], np.diag([2.0, 1e-9, 1e-9])[:, :mat.dim]]
    return np.concatenate([F, np.stack(extra, axis=-1), sample_gradients(mat, seed)], axis=-1)


def test_projected_tangent_is_symmetric_positive_semidefinite(material):
    A = as_matrices(material.tangent(hard_gradients(material), project=True))
    assert np.all(np.isfinite(A))
    size = np.abs(A).max(axis=(1, 2)) + scale(material)
    assert np.all(np.abs(A - np.swapaxes(A, 1, 2)).max(axis=(1, 2)) <= 1e-12 * size)
    assert np.all(np.linalg.eigvalsh(A)[:, 0] >= -1e-9 * size)


def test_projection_leaves_a_definite_tangent_unchanged(material):
    rng = np.random.default_rng(5)
    near_rest = np.eye(3, material.dim)[:, :, None] + 0.02 * rng.standard_normal((3, material.dim, 200))
    rest = np.eye(3, material.dim)[:, :, None]
    for F in (rest, near_rest):
        exact = material.tangent(F, project=False)
        eig = np.linalg.eigvalsh(as_matrices(exact))
        # A membrane's out-of-plane modes have eigenvalue ψj/σj: zero at rest, either sign nearby.
        definite = eig[:, 0] >= -1e-12 * scale(material)
        assert definite.any()
        projected = material.tangent(F, project=True)
        assert np.allclose(projected[..., definite], exact[..., definite], rtol=0,
                           atol=1e-12 * scale(material))


# ---------------------------------------------------------------- invariance and rest state

def test_energy_is_rotation_invariant_and_isotropic(material):
    rng = np.random.default_rng(6)
    F = sample_gradients(material, seed=6)
    Q, G = random_rotation(rng, 3), random_rotation(rng, material.dim)
    psi = material.energy(F)
    tol = 1e-10 * scale(material)
    assert np.allclose(material.energy(np.einsum("ij,jkn->ikn", Q, F)), psi, rtol=0, atol=tol)
    assert np.allclose(material.energy(np.einsum("ijn,jk->ikn", F, G)), psi, rtol=0, atol=tol)
    # and the stress turns with the deformation: P(QF) = Q P(F)
    assert np.allclose(material.stress(np.einsum("ij,jkn->ikn", Q, F)),
                       np.einsum("ij,jkn->ikn", Q, material.stress(F)), rtol=0, atol=tol)


def test_rest_and_rigid_rotation_are_stress_free(material):
    rng = np.random.default_rng(7)
    F = np.stack([np.eye(3, material.dim), random_rotation(rng)[:, :material.dim]], axis=-1)
    assert np.allclose(material.energy(F), 0.0, atol=1e-12 * scale(material))
    assert np.allclose(material.stress(F), 0.0, atol=1e-12 * scale(material))


# ---------------------------------------------------------------- small strain

def linear_elasticity_tensor(mu, lam, dim):
    """``λ δiJ δkL + μ (δik δJL + δiL δkJ)``; for a membrane only in plane (no transverse stiffness
    at rest: the out-of-plane modulus ψj/σj vanishes with the stress)."""
    d = np.eye(3)[:, :dim]  # δ between a spatial index and a material one
    plane = d @ d.T
    return (lam * np.einsum("iJ,kL->iJkL", d, d)
            + mu * (np.einsum("ik,JL->iJkL", plane, np.eye(dim)) + np.einsum("iL,kJ->iJkL", d, d)))


def test_tangent_at_rest_is_linear_elasticity(material):
    A = material.tangent(np.eye(3, material.dim)[:, :, None], project=False)[..., 0]
    expected = linear_elasticity_tensor(material.mu, material.lam, material.dim)
    assert np.allclose(A, expected, rtol=0, atol=1e-12 * scale(material))


@pytest.mark.parametrize("name", VOLUMETRIC)
def test_tangent_at_rest_assembles_to_skfem_linear_elasticity(name):
    from skfem import Basis, BilinearForm, ElementTetP1, ElementVector, MeshTet, asm
    from skfem.helpers import grad
    from skfem.models.elasticity import linear_elasticity

    mat = MATERIALS[name]
    mesh = MeshTet().refined(1)
    basis = Basis(mesh, ElementVector(ElementTetP1()))
    x = np.zeros(basis.N)
    x[basis.nodal_dofs] = mesh.p  # the current position field at rest: grad(x) = F = I
    F = grad(basis.interpolate(x))
    A = mat.tangent(F)

    @BilinearForm
    def tangent_stiffness(u, v, w):
        return np.einsum("iJkL...,kL...,iJ...->...", w["A"], grad(u), grad(v))

    K = asm(tangent_stiffness, basis, A=A).toarray()
    K_ref = asm(linear_elasticity(Lambda=mat.lam, Mu=mat.mu), basis).toarray()
    assert np.abs(K - K_ref).max() <= 1e-10 * np.abs(K_ref).max()


# ---------------------------------------------------------------- closed forms (docs/design.md 2.7)

@pytest.mark.parametrize("cls", [Biphasic, MembraneBiphasic])
def test_uniaxial_stress_without_volume_terms_matches_closed_form(cls):
    mu, mu_b, eps_c, w = 2.0, 30.0, 0.15, 0.05
    kw = dict(thickness=1e-3) if cls is MembraneBiphasic else {}
    mat = cls.from_lame(mu, 0.0, stiffening=mu_b / mu, stretch_threshold=eps_c,
                        transition_width=w, **kw)
    assert mat.lam == 0.0 and mat.kappa_b == 0.0
    s = np.linspace(0.5, 1.5, 101)
    F = np.zeros((3, mat.dim, s.size))
    F[0, 0] = s
    F[1, 1] = 1.0
    if mat.dim == 3:
        F[2, 2] = 1.0
    P = mat.stress(F)
    e = s - 1.0
    P11 = 2 * mu * e + mu_b * np.sign(e) * hinge(np.abs(e) - eps_c, w, 1)
    assert np.allclose(P[0, 0], P11, rtol=1e-12, atol=1e-12 * mu_b)
    off = P.copy()
    off[0, 0] = 0.0
    assert np.abs(off).max() <= 1e-12 * mu_b  # zero lateral traction at lateral stretch 1


@pytest.mark.parametrize("cls", [Biphasic, CorotatedLinear])
def test_confined_uniaxial_strain_matches_closed_form(cls):
    mat = cls(1e4, 0.35, **(THRESHOLDS if cls is Biphasic else {}))
    mu_b = getattr(mat, "mu_b", 0.0)
    kappa_b = getattr(mat, "kappa_b", 0.0)
    s = np.linspace(0.6, 1.4, 81)
    F = np.zeros((3, 3, s.size))
    F[0, 0], F[1, 1], F[2, 2] = s, 1.0, 1.0
    P = mat.stress(F)
    e = s - 1.0
    dg = mat.lam * e + kappa_b * np.sign(e) * hinge(np.abs(e) - THRESHOLDS["volume_threshold"],
                                                    THRESHOLDS["transition_width"], 1)
    stretch = 2 * mat.mu * e + mu_b * np.sign(e) * hinge(np.abs(e) - THRESHOLDS["stretch_threshold"],
                                                         THRESHOLDS["transition_width"], 1)
    tol = 1e-11 * scale(mat)
    assert np.allclose(P[0, 0], stretch + dg, rtol=0, atol=tol)
    assert np.allclose(P[1, 1], s * dg, rtol=0, atol=tol)
    assert np.allclose(P[2, 2], s * dg, rtol=0, atol=tol)


@pytest.mark.parametrize("name", ["snh", "biphasic_snh"])
def test_stable_neo_hookean_simple_shear_matches_closed_form(name):
    mat = MATERIALS[name]
    gamma = np.array([0.05, 0.1, 0.2])  # stretches stay below the stiff-phase threshold
    F = np.repeat(np.eye(3)[:, :, None], gamma.size, axis=-1)
    F[0, 1] = gamma
    P = mat.stress(F)
    expected = np.zeros_like(P)
    expected[0, 1] = expected[1, 0] = mat.mu * gamma
    assert np.allclose(P, expected, rtol=0, atol=1e-11 * scale(mat))


# ---------------------------------------------------------------- wave modulus

def test_wave_modulus_is_p_wave_modulus_at_rest(material):
    rng = np.random.default_rng(8)
    F = np.stack([np.eye(3, material.dim), random_rotation(rng)[:, :material.dim]], axis=-1)
    assert np.allclose(material.wave_modulus(F), material.lam + 2 * material.mu, rtol=1e-12)


def test_wave_modulus_is_nonnegative_everywhere(material):
    assert np.all(material.wave_modulus(hard_gradients(material)) >= 0)


@pytest.mark.parametrize("name", BIPHASIC)
def test_wave_modulus_reports_the_stiff_phase(name):
    mat = MATERIALS[name]
    s = np.array([1.0, 1.1, 1.5, 0.6])  # rest, soft phase, far past the threshold both ways
    F = np.zeros((3, mat.dim, s.size))
    F[0, 0], F[1, 1] = s, 1.0
    if mat.dim == 3:
        F[2, 2] = 1.0
    c = mat.wave_modulus(F)
    stiff = 2 * (mat.mu + mat.mu_b)
    assert np.all(c[2:] >= stiff)
    assert np.all(c[:2] < stiff)


# ---------------------------------------------------------------- hinge

def test_hinge_is_twice_continuously_differentiable():
    w = 0.05
    for knot in (0.0, w):
        for k in range(3):
            left, right = hinge(knot - 1e-12, w, k), hinge(knot + 1e-12, w, k)
            assert abs(left - right) < 1e-9
    d = np.linspace(-0.05, 0.2, 251) + 1e-4 / 3  # avoid evaluating exactly on a knot
    h = 1e-7
    for k in range(2):
        fd = (hinge(d + h, w, k) - hinge(d - h, w, k)) / (2 * h)
        assert np.allclose(fd, hinge(d, w, k + 1), rtol=0, atol=1e-6)
    assert np.all(hinge(d, w) >= 0) and np.all(hinge(d, w, 1) >= 0) and np.all(hinge(d, w, 2) >= 0)
    # past the band it is a parabola of curvature 2: the stiff phase adds exactly 2 μb
    assert np.allclose(hinge(np.array([0.1, 0.3]), w, 2), 2.0)
    with pytest.raises(ValueError, match="derivative"):
        hinge(0.1, w, 3)


# ---------------------------------------------------------------- parameters

def test_lame_parameters_follow_the_standard_formulas():
    mu, lam = lame(1e4, 0.3)
    assert np.isclose(mu, 1e4 / 2.6) and np.isclose(lam, 1e4 * 0.3 / (1.3 * 0.4))
    mu2, lam2 = lame_plane_stress(1e4, 0.3)
    assert mu2 == mu and np.isclose(lam2, 1e4 * 0.3 / 0.91)
    membrane = MembraneCorotatedLinear(1e4, 0.3, thickness=2e-3, density=1100.0)
    assert np.isclose(membrane.mu, 2e-3 * mu) and np.isclose(membrane.lam, 2e-3 * lam2)
    assert np.isclose(membrane.areal_density, 2.2)


@pytest.mark.parametrize("name", list(MATERIALS))
@pytest.mark.parametrize("mu,lam", [(3.0, 0.0), (2.5, 4.0), (1.0, -0.5)])
def test_from_lame_round_trips(name, mu, lam):
    cls = type(MATERIALS[name])
    kw = dict(thickness=1e-3) if MATERIALS[name].dim == 2 else {}
    if "biphasic" in name:
        kw["volume_stiffening"] = 2.0 if lam >= 0 else 0.0
    mat = cls.from_lame(mu, lam, **kw)
    assert np.isclose(mat.mu, mu, rtol=1e-14) and np.isclose(mat.lam, lam, rtol=1e-14, atol=1e-15)
    if lam == 0.0:
        assert mat.lam == 0.0


INVALID = [
    ("youngs_modulus", 0.0), ("youngs_modulus", -1.0), ("youngs_modulus", np.nan),
    ("poisson_ratio", 0.5), ("poisson_ratio", -1.0), ("poisson_ratio", 0.7),
    ("density", 0.0), ("density", -5.0),
]
INVALID_BIPHASIC = [
    ("stretch_threshold", -0.1), ("volume_threshold", -0.01), ("transition_width", 0.0),
    ("transition_width", -0.05), ("stiffening", -1.0), ("volume_stiffening", -2.0),
]
INVALID_MEMBRANE = [("thickness", 0.0), ("thickness", -1e-3)]


def invalid_cases():
    for name, mat in MATERIALS.items():
        rules = INVALID + (INVALID_BIPHASIC if name in BIPHASIC else []) \
            + (INVALID_MEMBRANE if mat.dim == 2 else [])
        for parameter, value in rules:
            yield pytest.param(name, parameter, value, id=f"{name}-{parameter}={value}")


@pytest.mark.parametrize("name,parameter,value", list(invalid_cases()))
def test_invalid_parameter_raises_naming_it(name, parameter, value):
    base = MATERIALS[name]
    kw = {f: getattr(base, f) for f in base.__dataclass_fields__}
    kw[parameter] = value
    with pytest.raises(ValueError, match=parameter) as info:
        type(base)(**kw)
    assert isinstance(info.value, MaterialError)
    assert any(word in str(info.value) for word in (">", "interval"))  # states the allowed range


def test_negative_volumetric_stiffness_is_refused():
    with pytest.raises(ValueError, match="volume_stiffening"):
        Biphasic(1e4, -0.2)
    assert Biphasic(1e4, -0.2, volume_stiffening=0.0).kappa_b == 0.0


def test_from_lame_refuses_out_of_range_moduli():
    with pytest.raises(ValueError, match="mu"):
        CorotatedLinear.from_lame(0.0, 1.0)
    with pytest.raises(ValueError, match="lam"):
        StableNeoHookean.from_lame(3.0, -2.5)
    with pytest.raises(ValueError, match="lam"):
        MembraneCorotatedLinear.from_lame(1.0, 2.0, thickness=1e-3)
    with pytest.raises(ValueError, match="thickness"):
        MembraneCorotatedLinear.from_lame(1.0, 0.5)


def test_wrong_gradient_shape_is_rejected():
    with pytest.raises(ValueError, match="shape"):
        MATERIALS["membrane"].stress(np.zeros((3, 3, 4)))
    with pytest.raises(ValueError, match="shape"):
        MATERIALS["biphasic"].psi(np.ones((2, 4)))
