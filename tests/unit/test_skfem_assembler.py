"""The scikit-fem assembler (the forms assembled by ``skfem.asm``) against the fused one.

Element by element on a partly inverted mesh with its own rest state, and over whole coarse scenes
(flesh and skin, hybrid and implicit): the two assembly paths give the same run to 1e-10. A material
the kernels do not compile runs on both paths, the fused one saying so in one line.
"""

import warnings

import numpy as np
import pytest
from helpers import curved_sheet, jittered_box, random_distorted

from skinsim import materials as mat
from skinsim.assembly import COMPILED_MATERIALS, FallbackNotice, FusedAssembler, SkfemAssembler, make_assembler
from skinsim.cases.tutorial import jiggle_limb, skin_slide, your_material
from skinsim.integrators.implicit import NewtonSettings
from skinsim.mapping import rest_matrices_tet, rest_matrices_tri, surface_basis, tet_basis
from skinsim.model import FleshModel
from skinsim.simulate import simulate


def _tet_case(rng):
    mesh = jittered_box(3, seed=1)
    rest = random_distorted(rest_matrices_tet(mesh.p, mesh.t), rng, 0.2)
    x = mesh.p + 0.25 * rng.standard_normal(mesh.p.shape) / 3
    return tet_basis(mesh, rest, intorder=1), rest, x, mat.BiphasicStableNeoHookean(3e4, 0.4)


def _tri_case(rng):
    points, tris = curved_sheet(4, seed=2)
    rest = random_distorted(rest_matrices_tri(points, tris)[0], rng, 0.2)
    x = points + 0.1 * rng.standard_normal(points.shape) / 4
    material = mat.MembraneBiphasic(2e4, 0.3, thickness=1e-3)
    return surface_basis(points, tris, rest, intorder=1), rest, x, material


@pytest.mark.parametrize("case", [_tet_case, _tri_case], ids=["tets", "membrane"])
def test_skfem_assembler_equals_fused_element_quantities(case):
    rng = np.random.default_rng(0)
    basis, rest, x, material = case(rng)
    fused = FusedAssembler(basis, material, Dm=rest)
    skfem = SkfemAssembler(basis, material, Dm=rest)
    if basis.mesh.t.shape[0] == 4:
        J = np.linalg.det(np.moveaxis(fused.deformation_gradient(x, rest), -1, 0))
        assert 0 < np.count_nonzero(J < 0) < J.size // 2  # a partly inverted mesh
    rest2 = random_distorted(rest, rng, 0.1)
    for r in (rest, rest2, rest):  # the rest each call names, whatever the last call set
        f1, e1 = fused.force(x, r, wave_moduli=True)
        f2, e2 = skfem.force(x, r, wave_moduli=True)
        scale = np.abs(f1).max()
        np.testing.assert_allclose(f2, f1, rtol=0, atol=1e-11 * scale)
        assert e2.energy == pytest.approx(e1.energy, rel=1e-11)
        np.testing.assert_allclose(e2.wave_moduli, e1.wave_moduli, rtol=1e-11)
        np.testing.assert_allclose(np.abs(e2.stretches), np.abs(e1.stretches), rtol=1e-11)
        assert skfem.energy(x, r) == pytest.approx(fused.energy(x, r), rel=1e-11)
        for project in (True, False):
            K1, K2 = fused.tangent(x, r, project=project), skfem.tangent(x, r, project=project)
            assert K2.shape == K1.shape
            assert abs(K2 - K1).max() <= 1e-11 * abs(K1).max()
        np.testing.assert_allclose(skfem.deformation_gradient(x, r), fused.deformation_gradient(x, r), atol=1e-13)
        np.testing.assert_allclose(skfem.min_heights(), fused.min_heights(), rtol=1e-12)
    edges = np.stack([x[:, basis.mesh.t[j + 1]] - x[:, basis.mesh.t[0]] for j in range(fused.dim)], axis=1)
    np.testing.assert_allclose(
        skfem.element_energies(edges, rest2), fused.element_energies(edges, rest2), rtol=1e-11, atol=1e-300
    )


def test_skfem_assembler_refuses_a_basis_without_the_rest_mapping_and_make_assembler_an_unknown_kind():
    from skfem import CellBasis, ElementTetP2, ElementVector, MeshTet

    mesh = MeshTet()
    with pytest.raises(ValueError, match="rest mapping"):
        SkfemAssembler(CellBasis(mesh, ElementVector(ElementTetP2())), mat.CorotatedLinear(1e4, 0.3))
    with pytest.raises(ValueError, match="assembler: expected one of"):
        make_assembler("magic", tet_basis(mesh), mat.CorotatedLinear(1e4, 0.3))


def _final_states(build, params, frames, newton=None):
    scene = build(params)
    if newton is not None:
        scene.newton = newton
    return list(simulate(scene, frames=frames))[-1]


@pytest.mark.parametrize("integrator", ["hybrid", "implicit"])
def test_whole_flesh_scene_is_the_same_on_both_assembly_paths(integrator):
    """The coarse jiggle limb through its fast swing, fused and skfem: the same run to 1e-10 m.

    The implicit run solves its Newton systems directly: with inexact CG (the default) each path's
    CG amplifies the round-off of its own matrix to the CG tolerance, which is not an assembly
    difference."""
    newton = NewtonSettings(linear_solver="direct") if integrator == "implicit" else None
    runs = [
        _final_states(
            jiggle_limb.build,
            jiggle_limb.Params(resolution="coarse", integrator=integrator, assembler=kind),
            frames=2 if integrator == "hybrid" else 4,
            newton=newton,
        )
        for kind in ("fused", "skfem")
    ]
    fused, skfem = (r.flesh for r in runs)
    assert np.abs(fused.x - runs[0].flesh_control.x_anim).max() > 1e-4  # the flesh moved off the animation
    np.testing.assert_allclose(skfem.x, fused.x, rtol=0, atol=1e-10)
    np.testing.assert_allclose(skfem.v, fused.v, rtol=0, atol=1e-10 * max(1.0, np.abs(fused.v).max()))
    np.testing.assert_allclose(skfem.rest, fused.rest, rtol=0, atol=1e-10)


@pytest.mark.parametrize("integrator", ["hybrid", "implicit"])
def test_whole_skin_scene_is_the_same_on_both_assembly_paths(integrator):
    """The coarse sliding skin over its twisting target, fused and skfem, to 1e-10 m."""
    newton = NewtonSettings(linear_solver="direct") if integrator == "implicit" else None
    runs = [
        _final_states(
            skin_slide.build,
            skin_slide.Params(resolution="coarse", integrator=integrator, assembler=kind),
            frames=3,
            newton=newton,
        )
        for kind in ("fused", "skfem")
    ]
    fused, skfem = (r.skin for r in runs)
    assert np.abs(fused.x - skin_slide.build(skin_slide.Params(resolution="coarse")).skin.points).max() > 1e-4
    np.testing.assert_allclose(skfem.x, fused.x, rtol=0, atol=1e-10)
    np.testing.assert_allclose(skfem.rest, fused.rest, rtol=0, atol=1e-10)


def test_a_material_the_kernels_do_not_compile_runs_on_both_paths_with_a_notice():
    material = your_material.FungType(youngs_modulus=3e4, poisson_ratio=0.4)
    assert type(material) not in COMPILED_MATERIALS
    assert mat.Biphasic in COMPILED_MATERIALS
    params = your_material.Params(frames=1)
    with pytest.warns(FallbackNotice, match="FungType"):
        fused_scene = your_material.build(params.__class__(frames=1, assembler="fused"))
    with warnings.catch_warnings():
        warnings.simplefilter("error", FallbackNotice)  # the skfem path runs it without a notice
        skfem_scene = your_material.build(params)
    assert skfem_scene.flesh.assembler.backend == "skfem"
    assert fused_scene.flesh.assembler.backend == "numpy"
    frames = 1
    a = list(simulate(fused_scene, frames=frames))
    b = list(simulate(skfem_scene, frames=frames))
    your_material.check(skfem_scene, b)
    np.testing.assert_allclose(b[-1].flesh.x, a[-1].flesh.x, rtol=0, atol=1e-10)


def test_assembly_is_checked_by_the_model():
    limb = jiggle_limb.build(jiggle_limb.Params(resolution="coarse"))
    flesh = limb.flesh
    with pytest.raises(ValueError, match="assembly: expected one of"):
        FleshModel(
            points=flesh.points, tets=flesh.tets, materials=flesh.materials, animation=flesh.animation, assembly="gpu"
        )
