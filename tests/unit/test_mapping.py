"""Properties of the rest mapping (skinsim.mapping): F = grad(x), rest measures, retargeting, dofs."""

import numpy as np
import pytest
from helpers import curved_sheet, edge_matrix, jittered_box, random_distorted
from skfem import Basis, ElementTriP1, ElementVector, MeshTet, MeshTri, asm

from skinsim.forms import mass
from skinsim.mapping import (
    MappingRest,
    basis_with_rest,
    deformation_gradient,
    from_dofs,
    rest_matrices_tet,
    rest_matrices_tri,
    surface_basis,
    surface_mesh,
    tet_basis,
    to_dofs,
)


def test_rest_matrices_tet_follow_skfem_affine_convention():
    m = jittered_box()
    Dm = rest_matrices_tet(m.p, m.t)
    np.testing.assert_allclose(Dm, m.mapping().A, rtol=0, atol=1e-15)


def test_rest_matrices_tri_are_upper_triangular_in_an_orthonormal_frame():
    points, tri = curved_sheet()
    Dm, frame = rest_matrices_tri(points, tri)
    assert np.all(Dm[1, 0] == 0) and np.all(Dm[0, 0] > 0) and np.all(Dm[1, 1] > 0)
    gram = np.einsum("iaT,ibT->abT", frame, frame)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(2)[:, :, None], gram.shape), atol=1e-14)
    np.testing.assert_allclose(np.einsum("iaT,abT->ibT", frame, Dm), edge_matrix(points, tri), atol=1e-14)


def test_degenerate_rest_triangle_is_rejected():
    points = np.array([[0.0, 1.0, 2.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="degenerate"):
        rest_matrices_tri(points, np.array([[0], [1], [2]]))


def test_singular_rest_matrix_is_rejected():
    m = jittered_box(2)
    Dm = rest_matrices_tet(m.p, m.t)
    Dm[:, 2, 5] = Dm[:, 0, 5]
    with pytest.raises(ValueError, match="elements \\[5\\]"):
        MappingRest(m, Dm)


@pytest.mark.parametrize("retargeted", [False, True])
def test_grad_of_position_is_Ds_Dm_inverse_on_tets(retargeted):
    rng = np.random.default_rng(1)
    m = jittered_box()
    Dm = rest_matrices_tet(m.p, m.t)
    if retargeted:
        Dm = random_distorted(Dm, rng)
    basis = tet_basis(m, Dm)
    x = m.p + 0.3 * rng.standard_normal(m.p.shape)
    F = deformation_gradient(basis, x)
    expected = np.einsum("ijE,jkE->ikE", edge_matrix(x, m.t), np.linalg.inv(Dm.T).T)
    assert F.shape == (3, 3, m.nelements, basis.X.shape[1])
    np.testing.assert_allclose(
        F, np.broadcast_to(expected[..., None], F.shape), rtol=0, atol=1e-13 * np.abs(expected).max()
    )


@pytest.mark.parametrize("retargeted", [False, True])
def test_grad_of_position_is_Ds_Dm_inverse_on_membranes(retargeted):
    rng = np.random.default_rng(2)
    points, tri = curved_sheet()
    Dm = rest_matrices_tri(points, tri)[0]
    if retargeted:
        Dm = random_distorted(Dm, rng)  # no longer upper triangular: any invertible 2x2 works
    basis = surface_basis(points, tri, Dm)
    x = points + 0.2 * rng.standard_normal(points.shape)
    F = deformation_gradient(basis, x)
    expected = np.einsum("ijT,jkT->ikT", edge_matrix(x, tri), np.linalg.inv(Dm.T).T)
    assert F.shape == (3, 2, tri.shape[1], basis.X.shape[1])
    np.testing.assert_allclose(
        F, np.broadcast_to(expected[..., None], F.shape), rtol=0, atol=1e-13 * np.abs(expected).max()
    )


def test_dx_sums_to_rest_volume_and_area():
    rng = np.random.default_rng(3)
    m = jittered_box()
    Dm = random_distorted(rest_matrices_tet(m.p, m.t), rng)
    basis = tet_basis(m, Dm)
    np.testing.assert_allclose(basis.dx.sum(axis=1), np.abs(np.linalg.det(Dm.T)) / 6, rtol=1e-13)
    np.testing.assert_allclose(basis.mapping.rest_measure, np.abs(np.linalg.det(Dm.T)) / 6, rtol=1e-13)
    points, tri = curved_sheet()
    sbasis = surface_basis(points, tri)
    d1, d2 = (points[:, tri[j]] - points[:, tri[0]] for j in (1, 2))
    area = 0.5 * np.linalg.norm(np.cross(d1, d2, axis=0), axis=0)
    np.testing.assert_allclose(sbasis.dx.sum(axis=1), area, rtol=1e-13)


def test_tet_rest_from_positions_Y_equals_basis_rebuilt_on_Y():
    rng = np.random.default_rng(4)
    m = jittered_box()
    Y = m.p + 0.1 * rng.standard_normal(m.p.shape)
    retargeted = basis_with_rest(tet_basis(m), rest_matrices_tet(Y, m.t))
    rebuilt = tet_basis(MeshTet(Y, m.t))
    x = Y + 0.2 * rng.standard_normal(Y.shape)
    np.testing.assert_allclose(
        deformation_gradient(retargeted, x), deformation_gradient(rebuilt, x), rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(retargeted.dx, rebuilt.dx, rtol=1e-13)
    M1, M2 = asm(mass(3.0), retargeted), asm(mass(3.0), rebuilt)
    np.testing.assert_allclose(M1.toarray(), M2.toarray(), rtol=0, atol=1e-13 * abs(M2).max())


def test_surface_rest_from_positions_Y_equals_basis_rebuilt_on_Y():
    rng = np.random.default_rng(5)
    points, tri = curved_sheet()
    Y = points + 0.05 * rng.standard_normal(points.shape)
    retargeted = basis_with_rest(surface_basis(points, tri), rest_matrices_tri(Y, tri)[0])
    rebuilt = surface_basis(Y, tri)
    x = Y + 0.1 * rng.standard_normal(Y.shape)
    np.testing.assert_allclose(
        deformation_gradient(retargeted, x), deformation_gradient(rebuilt, x), rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(retargeted.dx, rebuilt.dx, rtol=1e-13)


def test_retargeting_keeps_mesh_quadrature_and_dofs():
    m = jittered_box(2)
    basis = tet_basis(m, intorder=1)
    Dm = 1.1 * basis.mapping.Dm
    new = basis_with_rest(basis, Dm)
    assert new.mesh is basis.mesh and new.dofs is basis.dofs
    assert np.array_equal(new.X, basis.X) and np.array_equal(new.element_dofs, basis.element_dofs)
    np.testing.assert_allclose(new.dx, 1.1**3 * basis.dx, rtol=1e-13)


def test_planar_surface_basis_matches_skfem_2d_basis():
    m = MeshTri.init_tensor(*[np.linspace(0.0, 1.0, 4)] * 2)
    points = np.vstack([m.p, np.zeros(m.p.shape[1])])
    ours = surface_basis(points, m.t)
    theirs = Basis(m, ElementVector(ElementTriP1(), dim=3))
    np.testing.assert_allclose(ours.dx, theirs.dx, rtol=1e-13)
    np.testing.assert_allclose(asm(mass(2.0), ours).toarray(), asm(mass(2.0), theirs).toarray(), atol=1e-15)


def test_global_coordinates_are_the_3d_positions():
    points, tri = curved_sheet()
    basis = surface_basis(points, tri)
    xq = basis.interpolate(to_dofs(points, basis))
    np.testing.assert_allclose(np.asarray(xq), np.asarray(basis.global_coordinates()), atol=1e-14)
    np.testing.assert_allclose(basis.doflocs[:, basis.nodal_dofs[0]], points, atol=1e-15)


def test_dofs_are_interleaved_by_node_and_round_trip():
    m = jittered_box(2)
    basis = tet_basis(m)
    n = m.p.shape[1]
    assert np.array_equal(basis.nodal_dofs, 3 * np.arange(n)[None, :] + np.arange(3)[:, None])
    x = np.random.default_rng(6).standard_normal((3, n))
    u = to_dofs(x, basis)
    np.testing.assert_array_equal(u.reshape(-1, 3).T, x)
    np.testing.assert_array_equal(from_dofs(u, basis), x)


def test_tet_inverse_map_recovers_reference_points():
    m = jittered_box(2)
    mapping = tet_basis(m).mapping
    Xref = np.array([[0.1, 0.2, 0.3], [0.25, 0.25, 0.25]]).T
    np.testing.assert_allclose(
        mapping.invF(mapping.F(Xref)), np.broadcast_to(Xref[:, None, :], (3, m.nelements, 2)), atol=1e-13
    )


def test_meaningless_methods_raise_with_a_message():
    points, tri = curved_sheet(2)
    mapping = surface_basis(points, tri).mapping
    with pytest.raises(NotImplementedError, match="no inverse map"):
        mapping.invF(np.zeros((3, tri.shape[1], 1)))
    with pytest.raises(NotImplementedError, match="facet"):
        mapping.G(np.zeros((2, 1)))
    with pytest.raises(NotImplementedError, match="facet"):
        tet_basis(jittered_box(1)).mapping.detDG(np.zeros((2, 1)))


def test_surface_mesh_keeps_node_order_within_triangles():
    points, tri = curved_sheet(2)
    shuffled = tri[::-1].copy()  # skfem's MeshTri1 would sort this back by default
    assert np.array_equal(surface_mesh(points, shuffled).t, shuffled)


def test_element_subset_basis_sees_the_same_rest_state():
    rng = np.random.default_rng(7)
    m = jittered_box(2)
    basis = tet_basis(m, random_distorted(rest_matrices_tet(m.p, m.t), rng))
    subset = np.array([3, 7, 11])
    x = m.p + 0.1 * rng.standard_normal(m.p.shape)
    part = basis.with_elements(subset)
    np.testing.assert_allclose(deformation_gradient(part, x), deformation_gradient(basis, x)[:, :, subset], atol=1e-14)
    np.testing.assert_allclose(part.dx, basis.dx[subset], rtol=1e-14)
