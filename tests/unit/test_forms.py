"""Properties of the skfem forms (skinsim.forms) on the rest mapping, tets and membranes.

The forms are checked against a per-element reference written from docs/design.md §2.1 (nodal forces
``[f1 f2 f3] = −V0 P Dm⁻ᵀ``, ``f0 = −(f1 + f2 + f3)``), against complex-step derivatives, against
scikit-fem's own linear elasticity, and by patch tests. A local St. Venant–Kirchhoff material (closed
form tangent, analytic in F so complex steps are exact) stands in for the library materials; the
library materials are checked the same way where they import.
"""

from dataclasses import dataclass

import numpy as np
import pytest
import scipy.sparse.linalg as spla
from skfem import Basis, ElementTetP1, ElementVector, MeshTri, asm
from skfem.models.elasticity import linear_elasticity

from skinsim.forms import (assemble_force, assemble_tangent, internal_force, lumped_mass, mass,
                           normal_blocks, rayleigh, rayleigh_damping, tangent_stiffness,
                           tangential_blocks, tracking_energy, tracking_gradient,
                           tracking_hessian)
from skinsim.mapping import (deformation_gradient, rest_matrices_tet, rest_matrices_tri,
                             surface_basis, tet_basis, to_dofs)

from helpers import curved_sheet, edge_matrix, jittered_box, random_distorted


@dataclass(frozen=True)
class SaintVenantKirchhoff:
    """Ψ = μ |E|² + λ/2 (tr E)², E = ½(FᵀF − I); F (3, d, ...) with d = 3 or 2 (membrane).

    ``P = F S``, ``S = 2μ E + λ tr(E) I``; ``∂P_iJ/∂F_kL = δ_ik S_JL + μ (F_iL F_kJ + F_iM F_kM δ_JL)
    + λ F_iJ F_kL`` (the same for 3×3 and 3×2 F). Polynomial in F: complex steps are exact.
    """

    mu: float = 1.0
    lam: float = 0.5

    @staticmethod
    def _eye(d, F):
        return np.eye(d).reshape((d, d) + (1,) * (F.ndim - 2))

    def _strain_and_pk2(self, F):
        E = 0.5 * (np.einsum("kI...,kJ...->IJ...", F, F) - self._eye(F.shape[1], F))
        return E, 2 * self.mu * E + self.lam * np.einsum("II...->...", E) * self._eye(F.shape[1], F)

    def energy(self, F):
        E, _ = self._strain_and_pk2(F)
        return (self.mu * np.einsum("IJ...,IJ...->...", E, E)
                + 0.5 * self.lam * np.einsum("II...->...", E) ** 2)

    def stress(self, F):
        return np.einsum("iK...,KJ...->iJ...", F, self._strain_and_pk2(F)[1])

    def tangent(self, F, project=False):
        if project:
            raise NotImplementedError("the test material has only the exact tangent")
        _, S = self._strain_and_pk2(F)
        return (np.einsum("ik...,JL...->iJkL...", self._eye(3, F), S)
                + self.mu * (np.einsum("iL...,kJ...->iJkL...", F, F)
                             + np.einsum("iM...,kM...,JL...->iJkL...", F, F,
                                         self._eye(F.shape[1], F)))
                + self.lam * np.einsum("iJ...,kL...->iJkL...", F, F))

    def stress_and_tangent(self, F, project=False):
        return self.stress(F), self.tangent(F, project)


SVK = SaintVenantKirchhoff(mu=1.3, lam=0.7)


def reference_force(x, t, Dm, P):
    """Nodal elastic forces (3, N) of docs/design.md §2.1 from one P (3, d, E) per element."""
    d = Dm.shape[0]
    V0 = np.abs(np.linalg.det(np.moveaxis(Dm, -1, 0))) / (6.0 if d == 3 else 2.0)
    H = -V0 * np.einsum("iJE,kJE->ikE", P, np.linalg.inv(np.moveaxis(Dm, -1, 0)).transpose(1, 2, 0))
    f = np.zeros(x.shape, dtype=H.dtype)
    for j in range(d):
        np.add.at(f.T, t[j + 1], H[:, j].T)
    np.add.at(f.T, t[0], -H.sum(axis=1).T)
    return f


def element_F(x, t, Dm):
    return np.einsum("ijE,jkE->ikE", edge_matrix(x, t), np.linalg.inv(np.moveaxis(Dm, -1, 0))
                     .transpose(1, 2, 0))


def complex_step_stiffness(x, t, Dm, material, basis, h=1e-30):
    """K[:, a] = −∂f/∂u_a of the reference force, exact to round-off (Ψ analytic in F)."""
    K = np.zeros((basis.N, basis.N))
    for a in range(basis.N):
        e = np.zeros(basis.N)
        e[a] = h
        xc = x + 1j * e[basis.nodal_dofs]
        f = reference_force(xc, t, Dm, material.stress(element_F(xc, t, Dm)))
        K[:, a] = -to_dofs(f.imag, basis) / h
    return K


def tet_case(seed=0, retargeted=True):
    rng = np.random.default_rng(seed)
    m = jittered_box(2, seed)
    Dm = rest_matrices_tet(m.p, m.t)
    if retargeted:
        Dm = random_distorted(Dm, rng, 0.3)
    x = m.p + 0.15 * rng.standard_normal(m.p.shape)
    return tet_basis(m, Dm), x, m.t, Dm


def membrane_case(seed=0, retargeted=True):
    rng = np.random.default_rng(seed)
    points, tri = curved_sheet(3, seed)
    Dm = rest_matrices_tri(points, tri)[0]
    if retargeted:
        Dm = random_distorted(Dm, rng, 0.3)
    x = points + 0.1 * rng.standard_normal(points.shape)
    return surface_basis(points, tri, Dm), x, tri, Dm


CASES = {"tet": tet_case, "membrane": membrane_case}


def rel_err(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max()


@pytest.mark.parametrize("kind", CASES)
def test_assembled_force_is_minus_reference_nodal_force(kind):
    basis, x, t, Dm = CASES[kind]()
    F = deformation_gradient(basis, x)
    g = asm(internal_force, basis, P=SVK.stress(F))
    f_ref = reference_force(x, t, Dm, SVK.stress(element_F(x, t, Dm)))
    assert rel_err(g, -to_dofs(f_ref, basis)) < 1e-12


@pytest.mark.parametrize("kind", CASES)
def test_assembled_tangent_is_complex_step_of_reference_force(kind):
    basis, x, t, Dm = CASES[kind]()
    K = asm(tangent_stiffness, basis, A=SVK.tangent(deformation_gradient(basis, x))).toarray()
    K_ref = complex_step_stiffness(x, t, Dm, SVK, basis)
    assert rel_err(K, K_ref) < 1e-12
    assert rel_err(K, K.T) < 1e-13


@pytest.mark.parametrize("kind", CASES)
def test_force_is_energy_gradient(kind):
    basis, x, t, Dm = CASES[kind]()
    g = assemble_force(basis, SVK.stress(deformation_gradient(basis, x)))
    rng = np.random.default_rng(7)
    direction = rng.standard_normal(x.shape)
    h = 1e-30

    def energy(xc):
        return np.sum(SVK.energy(deformation_gradient(basis, xc)) * basis.dx)

    dE = energy(x + 1j * h * direction).imag / h
    assert abs(dE - g @ to_dofs(direction, basis)) < 1e-12 * abs(dE)


@pytest.mark.parametrize("kind", CASES)
def test_wrappers_accept_per_element_fields_and_check_shapes(kind):
    basis, x, t, Dm = CASES[kind]()
    Fe = element_F(x, t, Dm)
    Fq = deformation_gradient(basis, x)
    np.testing.assert_allclose(assemble_force(basis, SVK.stress(Fe)),
                               asm(internal_force, basis, P=SVK.stress(Fq)), rtol=1e-12,
                               atol=1e-13)
    Ke = assemble_tangent(basis, SVK.tangent(Fe))
    Kq = asm(tangent_stiffness, basis, A=SVK.tangent(Fq))
    assert abs(Ke - Kq).max() < 1e-12 * abs(Kq).max()
    with pytest.raises(ValueError, match="P must"):
        assemble_force(basis, SVK.stress(Fe)[:, :, :-1])
    with pytest.raises(ValueError, match="lead with"):
        assemble_force(basis, np.zeros((3, 1, basis.nelems)))


@pytest.mark.parametrize("kind", CASES)
def test_total_force_and_torque_vanish_for_any_configuration(kind):
    basis, _, t, Dm = CASES[kind]()
    rng = np.random.default_rng(11)
    X = basis.mesh.p
    for scale in (0.1, 1.0):  # the large one inverts many elements
        x = X + scale * rng.standard_normal(X.shape)
        g = assemble_force(basis, SVK.stress(deformation_gradient(basis, x)))
        f = -g[basis.nodal_dofs]
        size = np.abs(f).max()
        assert np.abs(f.sum(axis=1)).max() < 1e-12 * size * f.shape[1]
        torque = np.cross(x, f, axis=0).sum(axis=1)
        assert np.abs(torque).max() < 1e-12 * size * np.abs(x).max() * f.shape[1]


def newton_patch(basis, free_nodes, material, x0):
    """Newton (unprojected tangent) on the free nodes, the others fixed; positions (3, N)."""
    free = basis.nodal_dofs[:, free_nodes].ravel()
    u = to_dofs(x0, basis)
    for _ in range(30):
        F = deformation_gradient(basis, u[basis.nodal_dofs])
        P, A = material.stress_and_tangent(F, project=False)
        K = assemble_tangent(basis, A)
        step = spla.spsolve(K[free][:, free].tocsc(), assemble_force(basis, P)[free])
        u[free] -= step
        if np.abs(step).max() < 1e-14:
            break
    return u[basis.nodal_dofs]


def affine_maps():
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    stretch = np.diag([1.15, 0.9, 1.05]) + 0.05 * np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]])
    A = Q @ stretch
    return {"proper": A, "inverting": A @ np.diag([1.0, 1.0, -1.0])}


def tet_patch(material, A):
    m = jittered_box(3, seed=4)
    basis = tet_basis(m, intorder=1)
    c = np.array([0.1, -0.2, 0.3])
    exact = A @ m.p + c[:, None]
    interior = m.interior_nodes()
    x0 = exact.copy()
    # a small start perturbation: the inverted affine state is a saddle of the co-rotated energies
    # (pair moduli (ψi + ψj)/(σi + σj) with σi + σj small), Newton's basin there is narrow
    x0[:, interior] += 1e-3 * np.random.default_rng(5).standard_normal((3, interior.size))
    x = newton_patch(basis, interior, material, x0)
    return np.abs(x[:, interior] - exact[:, interior]).max()


@pytest.mark.parametrize("orientation", ["proper", "inverting"])
def test_patch_test_tets_reproduce_affine_motion(orientation):
    assert tet_patch(SVK, affine_maps()[orientation]) < 1e-10


def membrane_patch(material):
    """A planar jittered sheet (tilted in 3D) stretched in its plane and moved rigidly."""
    rng = np.random.default_rng(6)
    m = MeshTri.init_tensor(*[np.linspace(0.0, 1.0, 5)] * 2)
    interior = m.interior_nodes()
    uv = m.p.copy()
    uv[:, interior] += 0.04 * rng.uniform(-1, 1, (2, interior.size))
    R0, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    X = R0[:, :2] @ uv
    basis = surface_basis(X, m.t, intorder=1)
    R1, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    R1 *= np.sign(np.linalg.det(R1))
    A = R1 @ R0 @ np.diag([1.2, 1.1, 1.0]) @ R0.T  # in-plane tension: a well posed membrane
    exact = A @ X + np.array([[0.3], [0.1], [-0.2]])
    x0 = exact.copy()
    x0[:, interior] += 0.005 * rng.standard_normal((3, interior.size))
    x = newton_patch(basis, interior, material, x0)
    return np.abs(x[:, interior] - exact[:, interior]).max()


def test_patch_test_membrane_reproduces_in_plane_affine_motion():
    assert membrane_patch(SVK) < 1e-10


@pytest.mark.parametrize("kind", CASES)
def test_lumped_mass_sums_to_density_times_rest_measure(kind):
    basis, _, t, Dm = CASES[kind]()
    rho = 7.0
    m = lumped_mass(basis, rho)
    d = Dm.shape[0]
    measure = np.abs(np.linalg.det(np.moveaxis(Dm, -1, 0))) / (6.0 if d == 3 else 2.0)
    np.testing.assert_allclose(m[basis.nodal_dofs].sum(axis=1), rho * measure.sum(), rtol=1e-13)
    per_node = np.zeros(basis.mesh.p.shape[1])
    np.add.at(per_node, t.ravel(), np.tile(rho * measure / (d + 1), d + 1))
    np.testing.assert_allclose(m[basis.nodal_dofs], np.broadcast_to(per_node, (3,) + per_node.shape),
                               rtol=1e-12)
    M = asm(mass(rho), basis)
    np.testing.assert_allclose(np.asarray(M.sum(axis=1)).ravel(), m, rtol=1e-12)


def test_mass_accepts_per_element_density():
    basis, _, _, _ = tet_case()
    rho = np.linspace(1.0, 2.0, basis.nelems)
    m = lumped_mass(basis, rho)
    np.testing.assert_allclose(m.sum() / 3, np.sum(rho * basis.dx.sum(axis=1)), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(asm(mass(rho), basis).sum(axis=1)).ravel(), m,
                               rtol=1e-12)


def test_small_strain_tangent_equals_skfem_linear_elasticity():
    m = jittered_box(3, seed=2)
    lam, mu = 2.5, 1.5
    d = np.eye(3)
    C = (lam * np.einsum("iJ,kL->iJkL", d, d)
         + mu * (np.einsum("ik,JL->iJkL", d, d) + np.einsum("iL,Jk->iJkL", d, d)))
    basis = tet_basis(m, intorder=1)
    K = assemble_tangent(basis, np.broadcast_to(C[..., None], C.shape + (m.nelements,)))
    K_skfem = asm(linear_elasticity(Lambda=lam, Mu=mu), Basis(m, ElementVector(ElementTetP1())))
    assert abs(K - K_skfem).max() < 1e-12 * abs(K_skfem).max()
    # and the SVK tangent at the rest state is this small-strain tangent
    K_svk = assemble_tangent(basis, SaintVenantKirchhoff(mu, lam).tangent(
        deformation_gradient(basis, m.p)))
    assert abs(K_svk - K_skfem).max() < 1e-12 * abs(K_skfem).max()


@pytest.mark.parametrize("kind", CASES)
def test_rayleigh_form_equals_alpha_mass_plus_beta_stiffness(kind):
    basis, x, _, _ = CASES[kind]()
    alpha, beta, rho = 0.3, 0.02, 5.0
    A = SVK.tangent(deformation_gradient(basis, x))
    M, K = asm(mass(rho), basis), asm(tangent_stiffness, basis, A=A)
    D = rayleigh_damping(M, K, alpha, beta)
    D_form = asm(rayleigh(alpha, beta, rho), basis, A=A)
    assert abs(D - D_form).max() < 1e-12 * abs(D).max()
    D_lumped = rayleigh_damping(lumped_mass(basis, rho), K, alpha, beta)
    np.testing.assert_allclose(D_lumped.diagonal() - beta * K.diagonal(),
                               alpha * lumped_mass(basis, rho), rtol=1e-12)
    with pytest.raises(ValueError, match="Rayleigh"):
        rayleigh_damping(M, K, -1.0, beta)


def test_tracking_gradient_and_hessian_are_derivatives_of_the_energy():
    basis, x, _, _ = membrane_case()
    rng = np.random.default_rng(8)
    N = x.shape[1]
    normals = rng.standard_normal((3, N))
    target = x + 0.1 * rng.standard_normal(x.shape)
    k = rng.uniform(0.0, 10.0, N)
    for blocks in (normal_blocks(normals, k), tangential_blocks(normals, 3.0)):
        g = tracking_gradient(x, target, blocks, basis)
        H = tracking_hessian(blocks, basis)
        direction = rng.standard_normal(x.shape)
        h = 1e-4  # quadratic energy: central differences are exact up to round-off
        dE = (tracking_energy(x + h * direction, target, blocks)
              - tracking_energy(x - h * direction, target, blocks)) / (2 * h)
        assert abs(dE - g @ to_dofs(direction, basis)) < 1e-9 * np.abs(g).sum()
        np.testing.assert_allclose(H @ to_dofs(x - target, basis), g, rtol=1e-12, atol=1e-12)
        assert abs(H - H.T).max() == 0


def test_tracking_blocks_split_normal_and_tangential_directions():
    rng = np.random.default_rng(9)
    n = rng.standard_normal((3, 5))
    Bn, Bt = normal_blocks(n, 4.0), tangential_blocks(n, 4.0)
    unit = n / np.linalg.norm(n, axis=0)
    np.testing.assert_allclose(np.einsum("ijn,jn->in", Bn, unit), 4.0 * unit, atol=1e-14)
    np.testing.assert_allclose(np.einsum("ijn,jn->in", Bt, unit), 0.0, atol=1e-14)
    np.testing.assert_allclose(Bn + Bt, np.broadcast_to(4.0 * np.eye(3)[:, :, None], Bn.shape),
                               atol=1e-14)


# ---------------------------------------------------------------- the library materials
TET_MATERIALS = ["CorotatedLinear", "Biphasic", "StableNeoHookean", "BiphasicStableNeoHookean"]
MEMBRANE_MATERIALS = ["MembraneCorotatedLinear", "MembraneBiphasic"]


def library_material(name):
    """A library material with its stiff phase (if any) engaged by the strains used here."""
    from skinsim import materials  # imported here so a broken materials module fails only these

    cls = getattr(materials, name)
    kw = {"thickness": 1e-3} if name.startswith("Membrane") else {}
    if "Biphasic" in name:
        kw.update(stiffening=5.0, stretch_threshold=0.04, volume_threshold=0.04,
                  transition_width=0.05)
    return cls(youngs_modulus=1.0e3, poisson_ratio=0.3, **kw)


def central_difference_stiffness(x, t, Dm, material, basis, h=1e-6):
    K = np.zeros((basis.N, basis.N))
    for a in range(basis.N):
        e = np.zeros(basis.N)
        e[a] = h
        fp, fm = (reference_force(x + s * e[basis.nodal_dofs], t, Dm,
                                  material.stress(element_F(x + s * e[basis.nodal_dofs], t, Dm)))
                  for s in (1.0, -1.0))
        K[:, a] = -to_dofs(fp - fm, basis) / (2 * h)
    return K


def library_case(name, seed=0):
    return (tet_case if name in TET_MATERIALS else membrane_case)(seed)


@pytest.mark.parametrize("name", TET_MATERIALS + MEMBRANE_MATERIALS)
def test_library_material_force_and_tangent_match_reference(name):
    material = library_material(name)
    basis, x, t, Dm = library_case(name)
    x = basis.mesh.p + 0.5 * (x - basis.mesh.p)  # moderate strains: stiff phase on, few inversions
    P, A = material.stress_and_tangent(deformation_gradient(basis, x), project=False)
    g = assemble_force(basis, P)
    f_ref = reference_force(x, t, Dm, material.stress(element_F(x, t, Dm)))
    assert rel_err(g, -to_dofs(f_ref, basis)) < 1e-12
    K = assemble_tangent(basis, A).toarray()
    assert rel_err(K, central_difference_stiffness(x, t, Dm, material, basis)) < 1e-6


@pytest.mark.parametrize("name", TET_MATERIALS + MEMBRANE_MATERIALS)
def test_library_material_projected_tangent_assembles_symmetric_psd(name):
    material = library_material(name)
    basis, x, _, _ = library_case(name, seed=1)
    K = assemble_tangent(basis, material.tangent(deformation_gradient(basis, x), project=True))
    K = K.toarray()
    assert rel_err(K, K.T) < 1e-13
    assert np.linalg.eigvalsh(0.5 * (K + K.T)).min() > -1e-10 * np.abs(K).max()


@pytest.mark.parametrize("name", TET_MATERIALS + MEMBRANE_MATERIALS)
def test_library_material_total_force_and_torque_vanish(name):
    material = library_material(name)
    basis, _, _, _ = library_case(name, seed=2)
    rng = np.random.default_rng(12)
    X = basis.mesh.p
    for scale in (0.1, 1.0):
        x = X + scale * rng.standard_normal(X.shape)
        f = -assemble_force(basis, material.stress(deformation_gradient(basis, x)))[
            basis.nodal_dofs]
        size = np.abs(f).max()
        assert np.abs(f.sum(axis=1)).max() < 1e-12 * size * f.shape[1]
        torque = np.cross(x, f, axis=0).sum(axis=1)
        assert np.abs(torque).max() < 1e-12 * size * np.abs(x).max() * f.shape[1]


@pytest.mark.parametrize("orientation", ["proper", "inverting"])
@pytest.mark.parametrize("name", TET_MATERIALS)
def test_patch_test_tets_reproduce_affine_motion_library_materials(name, orientation):
    assert tet_patch(library_material(name), affine_maps()[orientation]) < 1e-10


@pytest.mark.parametrize("name", MEMBRANE_MATERIALS)
def test_patch_test_membrane_reproduces_affine_motion_library_materials(name):
    assert membrane_patch(library_material(name)) < 1e-10


@pytest.mark.parametrize("name", TET_MATERIALS)
def test_library_material_rest_tangent_equals_skfem_linear_elasticity(name):
    material = library_material(name)
    m = jittered_box(2, seed=3)
    basis = tet_basis(m, intorder=1)
    K = assemble_tangent(basis, material.tangent(deformation_gradient(basis, m.p)))
    K_skfem = asm(linear_elasticity(Lambda=material.lam, Mu=material.mu),
                  Basis(m, ElementVector(ElementTetP1())))
    assert abs(K - K_skfem).max() < 1e-12 * abs(K_skfem).max()
