"""Properties of the fused P1 assembler (skinsim.assembly), tets and membranes, both backends.

The fused assembler is a second formulation of the physics declared by the skfem forms: one test
holds it equal to ``skfem.asm`` of ``internal_force`` / ``tangent_stiffness`` fed with
:mod:`skinsim.materials` on the same rest mapping, on a distorted mesh with inverted tets. The
others check it against itself: finite differences of the energy and the force, symmetry and
definiteness of the projected tangent, a new rest state against a fresh assembler, and the
vanishing of the total force and torque.
"""

import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from skfem import MeshTet, MeshTri

from skinsim import materials as M
from skinsim.assembly import FusedAssembler, numba_available, numpy_backend, tangent_schedule
from skinsim.diagonalize import svd_invertible
from skinsim.forms import assemble_force, assemble_tangent
from skinsim.mapping import basis_with_rest, deformation_gradient, rest_matrices_tet, surface_basis, tet_basis, to_dofs

BACKENDS = [
    pytest.param("numba", marks=pytest.mark.skipif(not numba_available(), reason="numba is not installed")),
    "numpy",
]

# Thresholds low enough that the stiff phases are active at the strains of the distorted meshes.
STIFF = dict(stiffening=5.0, stretch_threshold=0.05, volume_threshold=0.05, transition_width=0.1)
TET_MATERIALS = {
    "corotated": M.CorotatedLinear(youngs_modulus=2e4, poisson_ratio=0.35),
    "biphasic": M.Biphasic(youngs_modulus=2e4, poisson_ratio=0.35, **STIFF),
    "neo_hookean": M.StableNeoHookean(youngs_modulus=2e4, poisson_ratio=0.45),
    "biphasic_neo_hookean": M.BiphasicStableNeoHookean(youngs_modulus=2e4, poisson_ratio=0.45, **STIFF),
}
MEMBRANE_MATERIALS = {
    "membrane_corotated": M.MembraneCorotatedLinear(youngs_modulus=1e5, poisson_ratio=0.3, thickness=1e-3),
    "membrane_biphasic": M.MembraneBiphasic(youngs_modulus=1e5, poisson_ratio=0.3, thickness=1e-3, **STIFF),
}


def tet_scene(amplitude, seed=0, n=3):
    """A tet box with random displacements of ``amplitude`` mesh spacings: (basis, x)."""
    mesh = MeshTet.init_tensor(*[np.linspace(0.0, 1.0, n + 1)] * 3)
    rng = np.random.default_rng(seed)
    x = mesh.p + amplitude / n * rng.standard_normal(mesh.p.shape)
    return tet_basis(mesh), x


def sheet_scene(amplitude, seed=0, n=4):
    """A bent triangle sheet in 3D with random 3D displacements: (basis, x)."""
    m = MeshTri.init_tensor(*[np.linspace(0.0, 1.0, n + 1)] * 2)
    points = np.vstack([m.p[0], m.p[1], 0.3 * np.sin(2.0 * m.p[0]) + 0.2 * m.p[1] ** 2])
    rng = np.random.default_rng(seed)
    x = points + amplitude / n * rng.standard_normal(points.shape)
    return surface_basis(points, m.t), x


def biphasic(kind):
    return TET_MATERIALS["biphasic"] if kind == "tet" else MEMBRANE_MATERIALS["membrane_biphasic"]


def scene(kind, amplitude=0.35, seed=0):
    return tet_scene(amplitude, seed) if kind == "tet" else sheet_scene(amplitude, seed)


CASES = (
    [("tet", name, [m]) for name, m in TET_MATERIALS.items()]
    + [("tet", "two_regions", [TET_MATERIALS["biphasic"], TET_MATERIALS["neo_hookean"]])]
    + [("membrane", name, [m]) for name, m in MEMBRANE_MATERIALS.items()]
)


def regions(basis, materials):
    """Element → material index: the first half of the elements, then the rest."""
    index = np.zeros(basis.nelems, dtype=np.int64)
    index[basis.nelems // 2 :] = len(materials) - 1
    return index


def reference(basis, materials, index, x, project):
    """The skfem path: per-element P, A from skinsim.materials, assembled by skfem.asm."""
    F = deformation_gradient(basis, x)
    P = np.empty_like(F)
    A = np.empty(F.shape[:2] + F.shape[:2] + F.shape[2:])
    psi = np.empty(F.shape[2:])
    for k, material in enumerate(materials):
        idx = index == k
        P[:, :, idx] = material.stress(F[:, :, idx])
        A[:, :, :, :, idx] = material.tangent(F[:, :, idx], project=project)
        psi[idx] = material.energy(F[:, :, idx])
    energy = float(np.sum(basis.dx * psi))
    return F, -assemble_force(basis, P), assemble_tangent(basis, A), energy


def relative(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def sparse_relative(A, B):
    return abs(A - B).max() / abs(B).max()


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kind, name, materials", CASES, ids=[c[1] for c in CASES])
def test_fused_assembly_equals_skfem_forms(kind, name, materials, backend):
    basis, x = scene(kind)
    index = regions(basis, materials)
    fused = FusedAssembler(basis, materials, index, backend=backend)
    assert fused.backend == backend
    if kind == "tet":
        F = deformation_gradient(basis, x)
        inverted = np.count_nonzero(np.linalg.det(np.moveaxis(F[..., 0], -1, 0)) < 0)
        assert 0 < inverted < basis.nelems // 2  # a partly inverted mesh
    # every stiff phase is really tested: some of its elements are past the stretch threshold
    S = svd_invertible(deformation_gradient(basis, x)[..., 0])[1]
    for k, material in enumerate(materials):
        excess = material.stretch_excess(S[:, index == k])
        if np.isfinite(excess).all():  # a biphasic material (a single phase has no threshold: -inf)
            assert (excess > 0).any(axis=0).sum() > 0, name

    for project in (True, False):
        F, f_ref, K_ref, energy_ref = reference(basis, materials, index, x, project)
        f, fields = fused.force(x, wave_moduli=True)
        K = fused.tangent(x, project=project)
        assert relative(fused.deformation_gradient(x), F[..., 0]) < 1e-13
        assert relative(fused.to_dofs(f), f_ref) < 1e-12
        assert sparse_relative(K, K_ref) < 1e-12
        assert abs(fused.energy(x) - energy_ref) < 1e-12 * abs(energy_ref)
        assert abs(fields.energy - energy_ref) < 1e-12 * abs(energy_ref)
        f2, K2 = fused.force_and_tangent(x, project=project)
        assert relative(f2, f) < 1e-13 and sparse_relative(K2, K) < 1e-13

    wave = np.concatenate([m.wave_modulus(F[:, :, index == k, 0]) for k, m in enumerate(materials)])
    order = np.argsort(np.concatenate([np.flatnonzero(index == k) for k in range(len(materials))]))
    assert relative(fields.wave_moduli, wave[order]) < 1e-12
    assert relative(fused.wave_moduli(x), wave[order]) < 1e-12
    S = np.linalg.svd(np.moveaxis(F[..., 0], -1, 0), compute_uv=False).T
    assert relative(np.abs(fields.stretches), S) < 1e-13
    assert K.has_canonical_format and K.shape == (basis.N, basis.N)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    "kind, material",
    [
        ("tet", TET_MATERIALS["biphasic"]),
        ("tet", TET_MATERIALS["biphasic_neo_hookean"]),
        ("membrane", MEMBRANE_MATERIALS["membrane_biphasic"]),
    ],
)
def test_force_is_minus_energy_gradient_and_tangent_is_minus_force_jacobian(kind, material, backend):
    basis, x = scene(kind, amplitude=0.2, seed=3)
    fused = FusedAssembler(basis, material, backend=backend)
    rng = np.random.default_rng(7)
    f = fused.force(x)[0]
    K = fused.tangent(x, project=False)
    h = 1e-6
    for _ in range(3):
        d = rng.standard_normal(x.shape)
        dE = (fused.energy(x + h * d) - fused.energy(x - h * d)) / (2 * h)
        assert abs(dE + np.sum(f * d)) < 1e-6 * np.sum(np.abs(f * d))
        df = (fused.force(x + h * d)[0] - fused.force(x - h * d)[0]) / (2 * h)
        Kd = fused.from_dofs(K @ fused.to_dofs(d))
        assert relative(-df, Kd) < 1e-6


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kind", ["tet", "membrane"])
def test_projected_tangent_is_symmetric_positive_semidefinite(kind, backend):
    basis, x = scene(kind)
    material = biphasic(kind)
    fused = FusedAssembler(basis, material, backend=backend)
    K = fused.tangent(x, project=True).toarray()
    scale = np.abs(K).max()
    assert np.abs(K - K.T).max() < 1e-14 * scale
    assert np.linalg.eigvalsh(K).min() > -1e-12 * scale
    # the unprojected tangent of this distorted state is indefinite: the projection did something
    assert np.linalg.eigvalsh(fused.tangent(x, project=False).toarray()).min() < -1e-6 * scale


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kind", ["tet", "membrane"])
def test_set_rest_matches_a_fresh_assembler(kind, backend):
    basis, x = scene(kind)
    material = biphasic(kind)
    fused = FusedAssembler(basis, material, backend=backend)
    fused.force(x)  # leaves a warm start behind: the new rest state must not depend on it
    rng = np.random.default_rng(11)
    Dm0 = basis.mapping.Dm
    d = Dm0.shape[0]
    distortion = np.eye(d)[:, :, None] + 0.3 * rng.uniform(-1, 1, (d, d, Dm0.shape[2]))
    Dm = np.einsum("ijE,jkE->ikE", distortion, Dm0)
    fused.set_rest(Dm)
    fresh = FusedAssembler(basis_with_rest(basis, Dm), material, backend=backend)
    for attribute in ("G", "V0"):
        assert relative(getattr(fused, attribute), getattr(fresh, attribute)) < 1e-14
    assert relative(fused.min_heights(), fresh.min_heights()) < 1e-14
    assert relative(fused.force(x)[0], fresh.force(x)[0]) < 1e-12
    assert sparse_relative(fused.tangent(x), fresh.tangent(x)) < 1e-12
    assert abs(fused.energy(x) - fresh.energy(x)) < 1e-12 * abs(fresh.energy(x))
    with pytest.raises(ValueError, match="singular rest matrices"):
        Dm[:, 0, 5] = 0.0
        fused.set_rest(Dm)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kind", ["tet", "membrane"])
def test_a_rest_changed_in_place_is_never_served_stale_and_an_equal_rest_is_not_measured_again(
    kind, backend, monkeypatch
):
    basis, x = scene(kind)
    material = biphasic(kind)
    fused = FusedAssembler(basis, material, backend=backend, warm_start=False)
    Dm = basis.mapping.Dm.copy()
    fused.set_rest(Dm)
    before = fused.force(x)[0]
    Dm *= 1.1  # the same array, a new rest
    fused.set_rest(Dm)
    fresh = FusedAssembler(basis_with_rest(basis, Dm.copy()), material, backend=backend, warm_start=False)
    np.testing.assert_array_equal(fused.V0, fresh.V0)
    np.testing.assert_array_equal(fused.G, fresh.G)
    np.testing.assert_array_equal(fused.force(x)[0], fresh.force(x)[0])
    assert not np.allclose(fused.force(x)[0], before)

    calls = []
    from skinsim import _retarget_kernels

    for module, name in ((_retarget_kernels, "rest_pass"), (numpy_backend, "rest_measures")):
        original = getattr(module, name)
        monkeypatch.setattr(module, name, lambda *a, _f=original: calls.append(1) or _f(*a))
    fused.set_rest(Dm.copy())  # another array with the same values: nothing to recompute
    assert calls == []
    changed = Dm.copy()
    changed[0, 0, 3] = np.nextafter(changed[0, 0, 3], np.inf)  # one entry one ulp off is another rest
    fused.set_rest(changed)
    assert len(calls) >= 1
    fresh = FusedAssembler(basis_with_rest(basis, changed), material, backend=backend, warm_start=False)
    np.testing.assert_array_equal(fused.V0, fresh.V0)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kind", ["tet", "membrane"])
def test_total_force_and_torque_vanish(kind, backend):
    basis, x = scene(kind)
    material = biphasic(kind)
    f = FusedAssembler(basis, material, backend=backend).force(x)[0]
    scale = np.sum(np.abs(f))
    assert np.abs(f.sum(axis=1)).max() < 1e-13 * scale
    torque = np.cross(x, f, axis=0).sum(axis=1)
    assert np.abs(torque).max() < 1e-13 * scale * np.abs(x).max()


@pytest.mark.parametrize("backend", BACKENDS)
def test_degenerate_and_non_finite_states_give_finite_balanced_or_local_results(backend):
    """Flattened (rank-2 F) and collapsed (F = 0) tets, and a NaN node: the SVD's rare paths.

    Where det F = 0 the invertible SVD is not unique (the sign of u₃ for a flat tet, all of U for a
    collapsed one) and P jumps there (the rotation of a flat tet is undefined), so only finiteness
    and balance are properties; a NaN stays on the elements it touches.
    """
    basis, x = tet_scene(0.3)
    material = TET_MATERIALS["biphasic"]
    fused = FusedAssembler(basis, material, backend=backend)
    flat = x.copy()
    flat[2] = 0.5
    for state in (flat, np.zeros_like(x)):
        f = fused.force(state)[0]
        K = fused.tangent(state)
        assert np.isfinite(f).all() and np.isfinite(K.data).all()
        assert np.abs(f.sum(axis=1)).max() < 1e-12 * np.abs(f).sum()
    broken = x.copy()
    broken[:, 7] = np.nan
    f = fused.force(broken)[0]
    touching = np.unique(basis.mesh.t[:, np.any(basis.mesh.t == 7, axis=0)])
    assert np.isnan(f[:, touching]).all() and np.isfinite(np.delete(f, touching, axis=1)).all()
    # the next state is computed as if nothing had happened (the warm start was reset)
    fresh = FusedAssembler(basis, material, backend=backend)
    assert relative(fused.force(x)[0], fresh.force(x)[0]) < 1e-13


def test_min_heights_and_rest_measures_are_those_of_the_rest_tets():
    basis, _ = tet_scene(0.0)
    fused = FusedAssembler(basis, TET_MATERIALS["corotated"])
    p, t = basis.mesh.p, basis.mesh.t
    assert relative(fused.V0, basis.dx.sum(axis=1)) < 1e-14
    # height of vertex a above the opposite face: 3 V / area of that face
    heights = []
    for a in range(4):
        face = [b for b in range(4) if b != a]
        e1 = p[:, t[face[1]]] - p[:, t[face[0]]]
        e2 = p[:, t[face[2]]] - p[:, t[face[0]]]
        heights.append(6.0 * fused.V0 / np.linalg.norm(np.cross(e1, e2, axis=0), axis=0))
    assert relative(fused.min_heights(), np.min(heights, axis=0)) < 1e-13
    assert relative(rest_matrices_tet(p, t), basis.mapping.Dm) == 0.0


def test_dof_ordering_is_the_skfem_one():
    basis, x = tet_scene(0.3)
    fused = FusedAssembler(basis, TET_MATERIALS["corotated"])
    u = fused.to_dofs(x)
    assert np.array_equal(u, to_dofs(x, basis))
    assert np.array_equal(fused.from_dofs(u), x)
    assert np.array_equal(basis.nodal_dofs, fused.to_dofs(np.arange(basis.N).reshape(-1, 3).T).reshape(-1, 3).T)


@pytest.mark.parametrize("backend", BACKENDS)
def test_points_no_element_uses_get_empty_rows(backend):
    """scikit-fem gives dofs only to nodes 0..max(t); trailing unused points keep theirs here."""
    mesh = MeshTet.init_tensor(*[np.linspace(0.0, 1.0, 4)] * 3)
    lower = np.flatnonzero(mesh.p[2, mesh.t].max(axis=0) <= 2.0 / 3.0 + 1e-12)  # drop the top layer
    part = MeshTet(mesh.p, mesh.t[:, lower], sort_t=False, validate=False)
    basis = tet_basis(part)
    assert basis.N < mesh.p.size  # the top nodes have no skfem dofs
    material = TET_MATERIALS["biphasic"]
    x = mesh.p + 0.05 * np.random.default_rng(2).standard_normal(mesh.p.shape)
    fused = FusedAssembler(basis, material, backend=backend)
    f = fused.force(x)[0]
    K = fused.tangent(x)
    assert f.shape == x.shape and K.shape == (x.size, x.size)
    unused = np.setdiff1d(np.arange(mesh.p.shape[1]), part.t)
    assert np.all(f[:, unused] == 0.0)
    assert np.all(np.diff(K.indptr)[(3 * unused[:, None] + np.arange(3)).ravel()] == 0)
    F = deformation_gradient(basis, x[:, : basis.N // 3])
    assert relative(fused.to_dofs(f)[: basis.N], -assemble_force(basis, material.stress(F))) < 1e-12


@pytest.mark.parametrize("nthreads", [2, 3])
def test_tangent_schedule_groups_of_a_phase_share_no_node(nthreads):
    basis, x = tet_scene(0.2, n=6)
    t = basis.mesh.t
    rng = np.random.default_rng(5)
    for key in (None, rng.permutation(t.shape[1]).astype(float)):  # mesh order, scrambled order
        phase_ptr, group_ptr, order = tangent_schedule(t, basis.mesh.p.shape[1], nthreads, key)
        assert np.array_equal(np.sort(order), np.arange(t.shape[1]))
        for p in range(phase_ptr.size - 1):
            owner = np.full(basis.mesh.p.shape[1], -1)
            for g in range(phase_ptr[p], phase_ptr[p + 1]):
                nodes = np.unique(t[:, order[group_ptr[g] : group_ptr[g + 1]]])
                assert np.all(owner[nodes] == -1)
                owner[nodes] = g
    if numba_available():
        material = TET_MATERIALS["biphasic"]
        serial = FusedAssembler(basis, material, backend="numba", nthreads=1)
        threaded = FusedAssembler(basis, material, backend="numba", nthreads=nthreads)
        from skinsim.assembly import parallel

        minimum, parallel.MIN_ELEMENTS_PER_THREAD = parallel.MIN_ELEMENTS_PER_THREAD, 1
        try:
            assert sparse_relative(threaded.tangent(x), serial.tangent(x)) < 1e-14
            assert relative(threaded.force(x)[0], serial.force(x)[0]) < 1e-14
        finally:
            parallel.MIN_ELEMENTS_PER_THREAD = minimum


def _rotation(rng, n):
    q, r = np.linalg.qr(rng.standard_normal((n, 3, 3)))
    q *= np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1.0
    return q


def energy_cases(dim, seed=5):
    """(Ds (3, dim, m), Dm (dim, dim, m), labels (m,)): random, inverted and near-degenerate F."""
    rng = np.random.default_rng(seed)
    n = 40
    if dim == 3:
        U, V = _rotation(rng, 8 * n), _rotation(rng, 8 * n)
        sigma = np.concatenate(
            [
                rng.uniform(0.5, 1.6, (n, 3)),  # random
                rng.uniform(0.5, 1.6, (n, 3)) * [1.0, 1.0, -1.0],  # inverted
                rng.uniform(0.1, 4.0, (n, 3)) * rng.choice([-1.0, 1.0], (n, 3)),  # large, either sign
                np.c_[rng.uniform(0.5, 1.6, (n, 2)), 10.0 ** rng.uniform(-9, -5, n)],  # nearly flat
                np.c_[rng.uniform(0.5, 1.6, (n, 2)), -(10.0 ** rng.uniform(-9, -5, n))],  # barely inverted
                np.c_[rng.uniform(0.5, 1.6, (n, 2)), np.zeros(n)],  # flat (rank 2)
                np.repeat(rng.uniform(0.6, 1.4, (n, 1)), 3, axis=1) * (1 + 1e-9 * rng.standard_normal((n, 3))),
                np.c_[np.repeat(rng.uniform(0.6, 1.4, (n, 1)), 2, axis=1), rng.uniform(0.2, 2.0, n)],  # two equal
            ]
        )
        F = np.einsum("eij,ej,ekj->eik", U, sigma, V)
        labels = np.repeat(
            ["random", "inverted", "large", "nearly_flat", "barely_inverted", "flat", "near_isotropic", "two_equal"], n
        )
        Dm = np.eye(3) + 0.2 * rng.standard_normal((F.shape[0], 3, 3))
        Dm[np.linalg.det(Dm) < 0, :, 0] *= -1.0
    else:
        a = rng.standard_normal((3 * n, 3, 2))
        F = np.concatenate(
            [
                np.eye(3, 2) + 0.4 * a[:n],  # random
                a[n : 2 * n],  # folded / wild
                np.stack([a[2 * n :, :, 0], a[2 * n :, :, 0] * (1 + 1e-7)], axis=2),
            ]
        )  # collinear
        labels = np.repeat(["random", "wild", "collinear"], n)
        Dm = np.eye(2) + 0.2 * rng.standard_normal((F.shape[0], 2, 2))
        Dm[np.linalg.det(Dm) < 0, :, 0] *= -1.0
    Ds = F @ Dm
    return np.moveaxis(Ds, 0, -1).copy(), np.moveaxis(Dm, 0, -1).copy(), labels


ENERGY_CASES = [("tet", name, m) for name, m in TET_MATERIALS.items()] + [
    ("membrane", name, m) for name, m in MEMBRANE_MATERIALS.items()
]


@pytest.mark.skipif(not numba_available(), reason="numba is not installed")
@pytest.mark.parametrize("kind, name, material", ENERGY_CASES, ids=[c[1] for c in ENERGY_CASES])
def test_compiled_element_energies_equal_the_material_energies(kind, name, material):
    """``element_energies`` (the retarget guard's energies): the compiled pass equals
    ``material.energy(Ds Dm⁻¹) V0`` to 1e-12 relative on random, inverted and near-degenerate F, for
    every material the kernels implement; NaN where F is not finite, as the materials give."""
    dim = 3 if kind == "tet" else 2
    Ds, Dm, labels = energy_cases(dim)
    m = Ds.shape[2]
    basis, _ = tet_scene(0.0, n=4) if kind == "tet" else sheet_scene(0.0, n=8)
    # the listed elements pick their materials: two regions, the studied material on the listed ones
    other = TET_MATERIALS["corotated"] if kind == "tet" else MEMBRANE_MATERIALS["membrane_corotated"]
    index = np.zeros(basis.nelems, np.int64)
    index[::2] = 1
    compiled = FusedAssembler(basis, [other, material], index, backend="numba")
    vectorized = FusedAssembler(basis, [other, material], index, backend="numpy")
    assert basis.nelems >= m // 2
    elements = np.r_[np.arange(0, basis.nelems, 2)[: m // 2], np.arange(1, basis.nelems, 2)[: m - m // 2]]
    assert elements.size == m and set(index[elements[: m // 2]]) == {1}
    Dmb = np.moveaxis(Dm, -1, 0)
    F = np.moveaxis(np.moveaxis(Ds, -1, 0) @ np.linalg.inv(Dmb), 0, -1)
    V0 = np.abs(np.linalg.det(Dmb)) / math.factorial(dim)
    mats = [other, material]
    expected = V0 * np.array([mats[index[e]].energy(F[:, :, k : k + 1])[0] for k, e in enumerate(elements)])
    got = compiled.element_energies(Ds, Dm, elements)
    np.testing.assert_array_equal(vectorized.element_energies(Ds, Dm, elements), expected)
    assert np.all(np.isfinite(got)) and np.all(expected > 0)
    error = np.abs(got - expected) / np.abs(expected)
    worst = {lab: float(error[labels == lab].max()) for lab in np.unique(labels)}
    assert max(worst.values()) <= 1e-12, worst
    # non-finite input: NaN where the materials give NaN, the other elements untouched
    Ds[0, 0, 3] = np.nan
    Ds[1, 0, 7] = np.inf
    got_nan = compiled.element_energies(Ds, Dm, elements)
    ref_nan = vectorized.element_energies(Ds, Dm, elements)
    assert np.isnan(got_nan[[3, 7]]).all() and np.isnan(ref_nan[[3, 7]]).all()
    keep = np.setdiff1d(np.arange(m), [3, 7])
    assert np.max(np.abs(got_nan[keep] - expected[keep]) / expected[keep]) <= 1e-12
    # threads: the same numbers whichever way the list is split
    from skinsim.assembly import parallel

    minimum = parallel.MIN_ELEMENTS_PER_THREAD
    parallel.MIN_ELEMENTS_PER_THREAD = 8
    try:
        compiled.nthreads = 3
        assert (
            np.max(np.abs(compiled.element_energies(Ds, Dm, elements)[keep] - got_nan[keep]) / expected[keep]) <= 1e-13
        )
    finally:
        parallel.MIN_ELEMENTS_PER_THREAD = minimum


def test_numpy_path_runs_without_numba():
    code = textwrap.dedent("""
        import sys
        sys.modules["numba"] = None  # import numba now raises ImportError
        import numpy as np
        from skfem import MeshTet
        from skinsim.assembly import FusedAssembler, numba_available
        from skinsim.mapping import tet_basis
        from skinsim.materials import Biphasic
        mesh = MeshTet.init_tensor(*[np.linspace(0, 1, 3)] * 3)
        fused = FusedAssembler(tet_basis(mesh), Biphasic(youngs_modulus=1e4, poisson_ratio=0.3))
        assert not numba_available() and fused.backend == "numpy"
        f, fields = fused.force(mesh.p * 1.1)
        K = fused.tangent(mesh.p * 1.1)
        print("ok", float(np.abs(f).max()) > 0, K.shape)
    """)
    env = dict(os.environ)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("ok True")


def test_unknown_backend_and_wrong_material_dimension_raise():
    basis, _ = tet_scene(0.0)
    with pytest.raises(ValueError, match="backend"):
        FusedAssembler(basis, TET_MATERIALS["corotated"], backend="cuda")
    with pytest.raises(ValueError, match="dim"):
        FusedAssembler(basis, MEMBRANE_MATERIALS["membrane_corotated"])
    with pytest.raises(ValueError, match="material_index"):
        FusedAssembler(basis, [TET_MATERIALS["corotated"]], np.ones(basis.nelems, dtype=int))


# -- the one element pass of the step size (force, CFL and strain-rate steps) ----------------------

needs_numba = pytest.mark.skipif(not numba_available(), reason="numba is not installed")
CFL, MAX_STRAIN_STEP = 0.5, 0.01


def bounds_inputs(basis, seed):
    """(v, density, size) of a scene: random velocities, densities and CFL lengths per element."""
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((3, basis.mesh.p.shape[1]))
    density = rng.uniform(500.0, 2000.0, basis.nelems)
    size = rng.uniform(0.01, 0.1, basis.nelems)
    return v, density, size


def both_ways(asm, x, v, rest, density, size, twin=None):
    """The one pass of ``asm`` and the slow way on ``twin`` (an assembler in the same state: the SVD's
    warm start of one call is the previous call's V)."""
    one = asm.force_and_step_bounds(x, v, rest, density, size, CFL, MAX_STRAIN_STEP)
    slow = numpy_backend.force_and_step_bounds(twin or asm, x, v, rest, density, size, CFL, MAX_STRAIN_STEP)
    return one, slow


@needs_numba
@pytest.mark.parametrize("warm_start", [True, False])
@pytest.mark.parametrize("kind, name, materials", CASES)
def test_one_pass_gives_the_bits_of_the_force_pass_and_the_strain_rate_einsum(kind, name, materials, warm_start):
    basis, x = scene(kind)
    asm, twin = (
        FusedAssembler(basis, materials, regions(basis, materials), backend="numba", warm_start=warm_start)
        for _ in range(2)
    )
    v, density, size = bounds_inputs(basis, seed=1)
    for k in range(3):  # the later calls warm-start from the earlier ones
        (f1, b1), (f2, b2) = both_ways(asm, x + 0.01 * k * v, v, None, density, size, twin)
        np.testing.assert_array_equal(f1, f2)
        assert b1 == b2
    assert np.isfinite(b1.dt_cfl) and np.isfinite(b1.dt_strain_rate)


@needs_numba
@pytest.mark.parametrize("nthreads", [1, 2, 3])
def test_one_pass_over_threads_gives_the_bits_of_one_thread(nthreads):
    mesh = MeshTet.init_tensor(*[np.linspace(0.0, 1.0, 12)] * 3)  # 7986 tets: 3 slabs of ≥ 2048
    rng = np.random.default_rng(3)
    x = mesh.p + 0.02 * rng.standard_normal(mesh.p.shape)
    basis = tet_basis(mesh)
    v, density, size = bounds_inputs(basis, seed=4)
    mat = M.Biphasic(youngs_modulus=2e4, poisson_ratio=0.35)
    serial = FusedAssembler(basis, mat, backend="numba", nthreads=1)
    threaded, twin = (FusedAssembler(basis, mat, backend="numba", nthreads=nthreads) for _ in range(2))
    assert threaded._threads() == nthreads
    (f1, b1), (f2, b2) = both_ways(threaded, x, v, None, density, size, twin)
    np.testing.assert_array_equal(f1, f2)  # the slabs of the force pass, summed alike
    assert b1 == b2
    _, b0 = serial.force_and_step_bounds(x, v, None, density, size, CFL, MAX_STRAIN_STEP)
    assert b0 == b1


@needs_numba
def test_at_rest_the_cfl_step_is_the_closed_form_and_ties_go_to_the_lowest_element():
    """At the rest shape every element of the same size ties: the limiting element is the lowest index
    (numpy's argmin), c = sqrt((λ + 2μ) / ρ), and nothing deforms (no strain-rate bound)."""
    mesh = MeshTet.init_tensor(*[np.linspace(0.0, 1.0, 5)] * 3)
    basis = tet_basis(mesh)
    mat = M.CorotatedLinear(youngs_modulus=2e4, poisson_ratio=0.35)
    asm = FusedAssembler(basis, mat, backend="numba")
    E = basis.nelems
    density = np.full(E, 1000.0)
    size = np.full(E, 0.05)
    size[[7, 3, 11]] = 0.01  # three tied smallest elements; the lowest is 3
    (f, b), (_, slow) = both_ways(asm, mesh.p, np.zeros_like(mesh.p), None, density, size)
    assert b == slow
    assert b.limiting_element == 3
    speed = np.sqrt((mat.lam + 2 * mat.mu) / 1000.0)
    assert b.max_wave_speed == pytest.approx(speed, rel=1e-12)
    assert b.dt_cfl == pytest.approx(CFL * 0.01 / speed, rel=1e-12)
    assert b.dt_strain_rate == np.inf
    assert np.abs(f).max() <= 1e-9 * mat.mu


@needs_numba
def test_the_strain_rate_step_of_an_affine_velocity_is_the_closed_form():
    """v = L x about the rest shape: Ḟ = L, the Green-strain rate sym(L) in every element; a rotation
    rate (L skew) gives none."""
    mesh = MeshTet.init_tensor(*[np.linspace(0.0, 1.0, 4)] * 3)
    basis = tet_basis(mesh)
    asm = FusedAssembler(basis, M.Biphasic(youngs_modulus=2e4, poisson_ratio=0.35), backend="numba")
    ones = np.ones(basis.nelems)
    L = np.array([[0.3, -1.0, 0.2], [0.4, -0.1, 0.7], [0.0, 0.5, 0.2]])
    _, b = asm.force_and_step_bounds(mesh.p, L @ mesh.p, None, ones, ones, CFL, MAX_STRAIN_STEP)
    rate = np.linalg.norm(0.5 * (L + L.T))
    assert b.dt_strain_rate == pytest.approx(MAX_STRAIN_STEP / rate, rel=1e-12)
    W = 0.5 * (L - L.T)
    _, b = asm.force_and_step_bounds(mesh.p, W @ mesh.p, None, ones, ones, CFL, MAX_STRAIN_STEP)
    assert b.dt_strain_rate >= MAX_STRAIN_STEP / 1e-12


# The flagship's biphasic material: soft up to 15% principal and volume strain.
SOFT_BAND = dict(stretch_threshold=0.15, volume_threshold=0.15, transition_width=0.05)


def soft_band_scene(offset, seed=5):
    """A 7986-tet box (125 chunks) turned by a large rotation, with random nodal offsets of
    ``offset`` mesh spacings, and CFL lengths that vary tenfold: (basis, x, v, density, size)."""
    mesh = MeshTet.init_tensor(*[np.linspace(0.0, 1.0, 12)] * 3)
    rng = np.random.default_rng(seed)
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + math.sin(2.0) * K + (1 - math.cos(2.0)) * K @ K
    x = R @ (mesh.p + offset / 11 * rng.standard_normal(mesh.p.shape))
    basis = tet_basis(mesh)
    v, density, size = bounds_inputs(basis, seed=seed)
    return basis, x, v, density, size


@needs_numba
@pytest.mark.parametrize("regions_of", ["one", "two"])
def test_the_soft_path_gives_the_forces_of_the_forms_and_the_exact_cfl_step(regions_of):
    """Chunks wholly in the soft phase take P = 2μ(F − R) + g'(J) cof F from the polar rotation
    (no SVD): the forces equal the scikit-fem forms' to round-off, the CFL step, its element and the
    strain-rate step are those of the SVD everywhere, bit for bit (the chunks that may set the CFL step
    take the SVD), and the largest wave speed becomes an upper bound, which shows the path ran. With
    two regions of different moduli and bands, chunks hold runs of both."""
    basis, x, v, density, size = soft_band_scene(offset=0.01)
    materials = [M.Biphasic(youngs_modulus=2e4, poisson_ratio=0.35, **SOFT_BAND)]
    if regions_of == "two":
        band = dict(stretch_threshold=0.1, volume_threshold=0.12, transition_width=0.03)
        materials.append(M.Biphasic(youngs_modulus=5e4, poisson_ratio=0.45, **band))
    index = (basis.mesh.t[0] % len(materials)).astype(np.int64)  # alternating within every chunk
    F = deformation_gradient(basis, x)
    stretches = svd_invertible(F)[1]
    assert 0.02 < np.abs(stretches - 1).max() < 0.1  # deformed, and every tet in both soft bands
    soft, svd = (
        FusedAssembler(basis, materials, index, backend="numba", soft_path=on, warm_start=False) for on in (True, False)
    )
    (f1, b1), (f2, b2) = (a.force_and_step_bounds(x, v, None, density, size, CFL, MAX_STRAIN_STEP) for a in (soft, svd))
    assert relative(f1, f2) <= 1e-12
    P = np.empty_like(F)
    for k, material in enumerate(materials):
        P[:, :, index == k] = material.stress(F[:, :, index == k])
    assert relative(soft.to_dofs(f1), -assemble_force(basis, P)) <= 1e-12
    assert (b1.dt_cfl, b1.limiting_element, b1.dt_strain_rate) == (b2.dt_cfl, b2.limiting_element, b2.dt_strain_rate)
    assert b2.max_wave_speed < b1.max_wave_speed <= 1.1 * b2.max_wave_speed


@needs_numba
@pytest.mark.parametrize("case", ["stiff", "inverted", "snh"])
def test_the_soft_path_leaves_chunks_it_cannot_certify_to_the_svd(case):
    """Past a threshold, an inverted tet in every chunk or a soft phase of another family: every chunk
    takes the SVD path, so the pass gives the bits of the pass without the soft path."""
    basis, x, v, density, size = soft_band_scene(offset=0.3 if case == "stiff" else 0.01)
    mat = (M.BiphasicStableNeoHookean if case == "snh" else M.Biphasic)(
        youngs_modulus=2e4, poisson_ratio=0.35, **SOFT_BAND
    )
    soft, svd = (
        FusedAssembler(basis, mat, backend="numba", soft_path=on, warm_start=False, nthreads=1) for on in (True, False)
    )
    if case == "inverted":  # every 8th tet of the assembler's order (one thread: 64-lane chunks from 0)
        t = basis.mesh.t
        for e in soft._elements[::8]:
            a, b, c, d = t[:, e]
            x[:, a] = x[:, b] + x[:, c] + x[:, d] - 2.0 * x[:, a]
    (f1, b1), (f2, b2) = (a.force_and_step_bounds(x, v, None, density, size, CFL, MAX_STRAIN_STEP) for a in (soft, svd))
    np.testing.assert_array_equal(f1, f2)
    assert b1 == b2


@needs_numba
@pytest.mark.parametrize("kind", ["tet", "membrane"])
def test_the_numpy_backend_gives_the_step_bounds_of_the_compiled_pass(kind):
    """The numpy backend runs the slow way (its force pass, then F and Ḟ): the same bounds to round-off."""
    basis, x = scene(kind)
    materials = [biphasic(kind)]
    v, density, size = bounds_inputs(basis, seed=2)
    fast, slow = (FusedAssembler(basis, materials, backend=b) for b in ("numba", "numpy"))
    f1, b1 = fast.force_and_step_bounds(x, v, None, density, size, CFL, MAX_STRAIN_STEP)
    f2, b2 = slow.force_and_step_bounds(x, v, None, density, size, CFL, MAX_STRAIN_STEP)
    assert relative(f1, f2) <= 1e-12
    assert b1.limiting_element == b2.limiting_element
    for name in ("dt_cfl", "dt_strain_rate", "max_wave_speed"):
        assert getattr(b1, name) == pytest.approx(getattr(b2, name), rel=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_mesh_in_the_assemblers_own_order_runs_unpermuted_with_the_same_results(backend):
    """``parallel.element_order`` is the fused assembler's numbering: a mesh sorted by it gets the
    identity permutation, and its per-element results are those of the shuffled mesh, per element."""
    from skinsim.assembly import element_order

    basis, x = tet_scene(0.3, seed=4)
    mesh = basis.mesh
    order = element_order(mesh.p, mesh.t)
    assert not np.array_equal(order, np.arange(mesh.t.shape[1]))  # the tensor mesh is not in it
    sorted_mesh = MeshTet(mesh.p, mesh.t[:, order], sort_t=False, validate=False)
    material = biphasic("tet")
    shuffled = FusedAssembler(basis, material, backend=backend)
    ordered = FusedAssembler(tet_basis(sorted_mesh), material, backend=backend)
    assert ordered._identity and not shuffled._identity
    f1, fields1 = shuffled.force(x)
    f2, fields2 = ordered.force(x)
    np.testing.assert_allclose(f2, f1, rtol=0, atol=1e-12 * abs(f1).max())
    np.testing.assert_array_equal(fields2.stretches, fields1.stretches[:, order])
    np.testing.assert_array_equal(ordered.min_heights(), shuffled.min_heights()[order])
    heights = ordered.min_heights()
    heights[:] = 0.0  # a copy: the assembler's own heights are not the caller's to change
    assert ordered.min_heights().min() > 0


@pytest.mark.skipif(not numba_available(), reason="numba is not installed")
@pytest.mark.parametrize("kind", ["tet", "membrane"])
def test_step_bounds_pass_with_the_rest_inline_equals_the_rest_pass_bit_for_bit(kind):
    """A rest handed to ``force_and_step_bounds`` is taken inline (no rest pass): the same force and
    bounds to the bit as after ``set_rest``, and a later call without a rest means that rest."""
    from skinsim.mapping import rest_matrices_tri

    basis, x = scene(kind, 0.3, seed=5)
    material = biphasic(kind)
    E = basis.mesh.t.shape[1]
    rng = np.random.default_rng(2)
    if kind == "tet":
        rest = rest_matrices_tet(basis.mesh.p + 0.02 * rng.standard_normal(basis.mesh.p.shape), basis.mesh.t)
    else:
        rest = rest_matrices_tri(x, basis.mesh.t)[0]  # the deformed sheet's shape as the rest
        rest *= 1.0 + 0.05 * rng.standard_normal(rest.shape)
    v = rng.standard_normal(x.shape)
    args = (np.full(E, 1000.0), np.full(E, 0.05), 0.5, 0.02)
    inline = FusedAssembler(basis, material, backend="numba", warm_start=False)
    assert not inline._identity  # the kernel reads the mesh-order rest through the element order
    f_inline, b_inline = inline.force_and_step_bounds(x, v, rest, *args)
    assert not np.array_equal(inline.G, FusedAssembler(basis_with_rest(basis, rest), material, backend="numba").G)
    reference = FusedAssembler(basis, material, backend="numba", warm_start=False)
    reference.set_rest(rest)
    f_ref, b_ref = reference.force_and_step_bounds(x, v, None, *args)
    np.testing.assert_array_equal(f_inline, f_ref)
    assert b_inline == b_ref
    # the rest it took is the one a call without a rest means
    np.testing.assert_array_equal(inline.force(x)[0], reference.force(x)[0])
    np.testing.assert_array_equal(inline.G, reference.G)
    # and the next rest given replaces it
    inline.force_and_step_bounds(x, v, rest * 1.01, *args)
    np.testing.assert_array_equal(inline.force(x, rest)[0], reference.force(x)[0])


@pytest.mark.skipif(not numba_available(), reason="numba is not installed")
def test_a_singular_rest_taken_inline_is_named_as_set_rest_names_it():
    """The inline rest skips the rest pass, not its check: a singular ``Dm`` handed to the step-bounds
    pass raises the ``ValueError`` of ``set_rest``, naming the elements."""
    basis, x = tet_scene(0.0)
    E = basis.mesh.t.shape[1]
    asm = FusedAssembler(basis, biphasic("tet"), backend="numba")
    rest = rest_matrices_tet(basis.mesh.p, basis.mesh.t)
    rest[:, :, 5] = 0.0
    rest[:, 2, 9] = 0.0
    args = (np.full(E, 1000.0), np.full(E, 0.05), 0.5, 0.02)
    with pytest.raises(ValueError, match=r"singular rest matrices Dm at elements \[5, 9\]"):
        asm.force_and_step_bounds(x, np.zeros_like(x), rest, *args)
    # a regular rest after it is taken as before
    f, bounds = asm.force_and_step_bounds(x, np.zeros_like(x), rest_matrices_tet(basis.mesh.p, basis.mesh.t), *args)
    assert np.isfinite(f).all() and np.isfinite(bounds.max_wave_speed)


def test_run_tasks_returns_results_in_order_raises_a_tasks_error_and_keeps_concurrent_callers_apart():
    """The helper threads of ``parallel.run_tasks``: results in task order, the first on the caller's
    thread; an exception in any task is raised after every task ended (and the lanes keep working);
    two callers running at once each get their own results."""
    import threading

    from skinsim.assembly import parallel

    ran_on = []
    assert parallel.run_tasks([lambda: ran_on.append(threading.get_ident()) or "a", lambda: "b", lambda: "c"]) == [
        "a",
        "b",
        "c",
    ]
    assert ran_on == [threading.get_ident()]
    finished = []

    def slow_ok():
        import time

        time.sleep(0.05)
        finished.append(True)
        return 1

    def fails():
        raise RuntimeError("task failed")

    with pytest.raises(RuntimeError, match="task failed"):
        parallel.run_tasks([fails, slow_ok])
    assert finished == [True]  # the other task ran to its end before the error was raised
    with pytest.raises(RuntimeError, match="task failed"):
        parallel.run_tasks([lambda: 0, fails])
    assert parallel.run_tasks([lambda: 1, lambda: 2]) == [1, 2]  # the lanes survive a failed task

    out = {}

    def caller(tag):
        out[tag] = [parallel.run_tasks([lambda i=i: (tag, i, 0), lambda i=i: (tag, i, 1)]) for i in range(200)]

    threads = [threading.Thread(target=caller, args=(tag,)) for tag in ("x", "y")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for tag in ("x", "y"):
        assert out[tag] == [[(tag, i, 0), (tag, i, 1)] for i in range(200)]


@needs_numba
def test_a_chunk_whose_lane_is_surely_stiff_skips_the_polar_rotation_only_where_its_certificate_would_fail():
    """``surely_stiff3`` (F alone: the diagonals of FᵀF and FFᵀ bound σ², J is the certificate's) sends
    a chunk straight to the SVD. Over random F about the soft band's edges it fires only where the
    principal stretches or J are outside the band (so the soft certificate would have failed: the same
    results), and for most of those; never for another family's row it cannot certify."""
    from skinsim import _kernels as K
    from skinsim.assembly import material_parameters

    p = material_parameters(M.Biphasic(youngs_modulus=2e4, poisson_ratio=0.35, **SOFT_BAND))
    rng = np.random.default_rng(11)
    fired = outside = 0
    for _ in range(4000):
        Q = np.linalg.qr(rng.standard_normal((3, 3)))[0]
        W = np.linalg.qr(rng.standard_normal((3, 3)))[0]
        sigma = 1.0 + rng.uniform(-0.25, 0.25, 3)
        F = Q @ np.diag(sigma) @ W.T
        buf = np.zeros(K._ROWS3 * K.CHUNK)
        buf[np.arange(9) * K.CHUNK] = F.ravel()
        surely = K.surely_stiff3(buf, p, 1)
        J = np.linalg.det(F)
        out = sigma.max() > 1.15 or sigma.min() < 0.85 or abs(J - 1.0) > 0.15 - K.SOFT_SLACK
        assert not surely or out, (sigma, J)
        fired += surely
        outside += out
    assert fired > 0.5 * outside  # it catches most of them (the rest the certificate rejects)
    buf = np.zeros(K._ROWS3 * K.CHUNK)
    buf[np.arange(9) * K.CHUNK] = np.eye(3).ravel()
    assert not K.surely_stiff3(buf, p, 1)  # at rest: soft
    snh = material_parameters(M.BiphasicStableNeoHookean(youngs_modulus=2e4, poisson_ratio=0.35, **SOFT_BAND))
    assert K.surely_stiff3(buf, snh, 1)  # the soft path is the co-rotated family's only
