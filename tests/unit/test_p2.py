"""Quadratic tets on the scikit-fem path: a P2 patch test (a quadratic displacement reproduced
exactly), the force as the energy gradient, the HRZ lumped mass (positive, summing to the mass, where
row sums are not) and the P1 sub-mesh the output uses."""

import numpy as np
import pytest
from skfem import LinearForm, asm

from skinsim import materials as mat
from skinsim.assembly import SkfemAssembler
from skinsim.forms import hrz_lumped_mass, lumped_mass
from skinsim.mapping import p1_submesh, p2_nodes, tet_basis
from skinsim.mesh import box_tets, tet_volumes


def _mesh():
    mesh = box_tets((1.0, 0.6, 0.4), (3, 2, 2))
    rng = np.random.default_rng(0)
    p = mesh.p.copy()
    inner = mesh.interior_nodes()
    p[:, inner] += 0.04 * rng.uniform(-1, 1, (3, inner.size))
    return type(mesh)(p, mesh.t, sort_t=False, validate=False)


def _quadratic(X, a=0.05):
    """u = a (X², Y Z, X Y): grad u = a [[2X, 0, 0], [0, Z, Y], [Y, X, 0]]."""
    x, y, z = X
    return a * np.stack([x * x, y * z, x * y])


def test_p2_reproduces_a_quadratic_deformation_gradient_exactly():
    mesh = _mesh()
    basis = tet_basis(mesh, order=2, intorder=4)
    asm_ = SkfemAssembler(basis, mat.CorotatedLinear(1e4, 0.3))
    nodes = p2_nodes(mesh)
    F = asm_.deformation_gradient(nodes + _quadratic(nodes))
    x, y, z = basis.mapping.F(basis.quadrature[0])  # the quadrature points, (3, E, nqp)
    a = 0.05
    exact = np.zeros_like(F)
    exact[0, 0], exact[1, 1], exact[2, 2] = 1 + 2 * a * x, 1 + a * z, 1.0
    exact[1, 2], exact[2, 0], exact[2, 1] = a * y, a * y, a * x
    np.testing.assert_allclose(F, exact, rtol=0, atol=1e-13)
    # P1 cannot: the same field on the vertices leaves a gradient error of the order of a h
    p1 = SkfemAssembler(tet_basis(mesh, intorder=1), mat.CorotatedLinear(1e4, 0.3))
    F1 = p1.deformation_gradient(mesh.p + _quadratic(mesh.p))
    assert np.abs(F1 - exact[..., :1].mean(axis=-1)).max() > 1e-3


def test_p2_patch_test_linear_elasticity_solution_is_the_quadratic_field():
    """At the rest state the exact tangent of the co-rotated model is linear elasticity; with the body
    force of u = a (X², Y Z, X Y), b = −div σ(u) = −a ((λ + μ) (2, 0, 1) + μ (2, 0, 0)), and u on the
    boundary, the P2 solution is u at every node, to round-off."""
    mesh = _mesh()
    material = mat.CorotatedLinear(1e4, 0.3)
    mu, lam, a = material.mu, material.lam, 0.05
    basis = tet_basis(mesh, order=2, intorder=4)
    assembler = SkfemAssembler(basis, material)
    nodes = p2_nodes(mesh)
    K = assembler.tangent(nodes, project=False)
    b = -a * ((lam + mu) * np.array([2.0, 0.0, 1.0]) + mu * np.array([2.0, 0.0, 0.0]))

    @LinearForm
    def body(v, w):
        return b[0] * v[0] + b[1] * v[1] + b[2] * v[2]

    f = asm(body, basis)
    exact = assembler.to_dofs(_quadratic(nodes))
    boundary = basis.get_dofs().flatten()
    interior = np.setdiff1d(np.arange(basis.N), boundary)
    u = exact.copy()
    u[interior] = 0.0
    import scipy.sparse.linalg as spla

    rhs = f[interior] - K[interior][:, boundary] @ exact[boundary]
    u[interior] = spla.spsolve(K[interior][:, interior].tocsc(), rhs)
    assert interior.size > 30
    np.testing.assert_allclose(u, exact, rtol=0, atol=1e-12 * np.abs(exact).max())


def test_p2_force_is_minus_the_energy_gradient():
    mesh = _mesh()
    basis = tet_basis(mesh, order=2, intorder=4)
    assembler = SkfemAssembler(basis, mat.BiphasicStableNeoHookean(3e4, 0.45))
    rng = np.random.default_rng(1)
    x = p2_nodes(mesh) + 0.05 * rng.standard_normal((3, assembler.nnodes))
    f = assembler.force(x)[0]
    d = rng.standard_normal(x.shape)
    h = 1e-6
    fd = (assembler.energy(x + h * d) - assembler.energy(x - h * d)) / (2 * h)
    assert -np.sum(f * d) == pytest.approx(fd, rel=1e-6)
    K = assembler.tangent(x, project=False)
    df = (assembler.force(x + h * d)[0] - assembler.force(x - h * d)[0]) / (2 * h)
    np.testing.assert_allclose(-assembler.to_dofs(df), K @ assembler.to_dofs(d), rtol=0, atol=1e-5 * np.abs(df).max())


def test_hrz_lumped_mass_is_positive_and_sums_to_the_mass_where_row_sums_are_not():
    mesh = _mesh()
    density = 1000.0
    total = density * tet_volumes(mesh.p, mesh.t).sum()
    p2 = tet_basis(mesh, order=2, intorder=4)
    hrz = hrz_lumped_mass(p2, density)
    assert hrz.shape == (p2.N // 3,)
    assert hrz.min() > 0
    assert hrz.sum() == pytest.approx(total, rel=1e-12)
    assert lumped_mass(p2, density).min() < 0  # row-sum lumping: negative vertex masses for P2
    p1 = tet_basis(mesh, intorder=2)
    np.testing.assert_allclose(hrz_lumped_mass(p1, density), lumped_mass(p1, density)[::3], rtol=1e-12)


def test_p1_submesh_covers_the_p2_mesh_on_its_nodes():
    mesh = _mesh()
    nodes = p2_nodes(mesh)
    sub = p1_submesh(mesh)
    assert sub.shape == (4, 8 * mesh.t.shape[1]) and sub.max() == nodes.shape[1] - 1
    np.testing.assert_allclose(
        np.abs(tet_volumes(nodes, sub)).sum(), np.abs(tet_volumes(mesh.p, mesh.t)).sum(), rtol=1e-12
    )
