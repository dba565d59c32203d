"""The flesh's retarget at τ = 0 and the rest measures of its result in one compiled pass
(``retarget.retarget_tets_and_measures``, ``FusedAssembler.set_rest(Dm, measures=)``): the same
numbers bit for bit as the retarget pass followed by the assembler's rest pass."""

from __future__ import annotations

import numpy as np
import pytest

from skinsim import materials as mat
from skinsim.animation import Static
from skinsim.mesh import box_tets
from skinsim.model import FleshModel
from skinsim.retarget import retarget_tets_and_measures, retarget_tets_from_positions

numba = pytest.importorskip("numba")


def limb(tau=0.0, seed=3, active=None):
    """A box of 432 tets (not a multiple of the kernel's chunk) animated to random node offsets, and a
    rest a previous substep left (another random animated shape, retargeted)."""
    mesh = box_tets(size=(0.3, 0.15, 0.15), divisions=(6, 4, 3))
    X = np.ascontiguousarray(mesh.p)
    rng = np.random.default_rng(seed)
    animated = X + 0.012 * rng.standard_normal(X.shape)
    model = FleshModel(
        points=X,
        tets=mesh.t,
        materials=mat.StableNeoHookean(youngs_modulus=2e4, poisson_ratio=0.45, density=1000.0),
        animation=Static(animated),
        tau=tau,
        backend="numba",
        active=active,
    )
    earlier = X + 0.012 * rng.standard_normal(X.shape)
    rest = retarget_tets_from_positions(
        model._rest0_active, model._rest0_active, model._rest0_active_inv, earlier, model._tets_active, 1.0
    )
    return model, rest, model.control(0.0)


def two_passes(model, rest, control, dt):
    """The reference: the retarget pass, then the assembler's rest pass of its result."""
    alpha = 1.0 if dt is None else np.where(np.isinf(model._tau_active), 0.0, 1.0)
    new = retarget_tets_from_positions(
        rest, model._rest0_active, model._rest0_active_inv, control.x_anim, model._tets_active, alpha
    )
    asm = model.assembler
    asm.set_rest(model._rest0_active)  # another rest first: the next one is measured again
    asm.set_rest(new)
    return new, asm.G, asm.V0, asm.min_heights()


def relative_difference(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize(
    "case", ["every tet", "a region active", "per-tet tau of 0 and inf", "initial state"]
)  # fmt: skip
def test_one_pass_equals_the_retarget_then_the_rest_pass_bit_for_bit(case):
    """Dm, G, V0 and the minimum heights the model's retarget leaves in the assembler equal the two
    passes' to the bit: the largest relative difference of each is 0 (a test of the same operations,
    not of a tolerance)."""
    E = 432
    active = np.arange(E) % 5 != 0 if case == "a region active" else None
    tau = np.where(np.arange(E) % 3 == 0, np.inf, 0.0) if case == "per-tet tau of 0 and inf" else 0.0
    model, rest, control = limb(tau=tau, active=active)
    assert model._measured_rest  # the compiled assembler lends its buffers
    dt = None if case == "initial state" else 1e-3
    asm = model.assembler
    new = model.retarget(rest, control, dt)
    got = (new, asm.G, asm.V0, asm.min_heights())
    calls = []
    original = asm._threads
    asm._threads = lambda: calls.append(1) or original()  # set_rest of the same rest: no rest pass
    asm.set_rest(new.copy())
    assert calls == []
    del asm._threads
    expected = two_passes(model, rest, control, dt)
    for name, a, b in zip(("Dm", "G", "V0", "hmin"), got, expected, strict=True):
        assert relative_difference(a, b) == 0.0, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    if case == "per-tet tau of 0 and inf":
        keep = np.isinf(model._tau_active)
        np.testing.assert_array_equal(new[:, :, keep], rest[:, :, keep])  # α = 0 there
        assert not np.array_equal(new[:, :, ~keep], rest[:, :, ~keep])


def test_the_force_about_the_measured_rest_equals_the_force_of_a_fresh_assembler():
    """What the next substep sees: the force about the rest the one pass set equals the force of an
    assembler that measured that rest itself."""
    model, rest, control = limb()
    new = model.retarget(rest, control, 1e-3)
    x = control.x_anim + 1e-3 * np.random.default_rng(0).standard_normal(control.x_anim.shape)
    f = model.elastic_force(x, new)
    fresh, *_ = limb()
    fresh.assembler.set_rest(new.copy())
    np.testing.assert_array_equal(f, fresh.assembler.force(x)[0])


def test_numbers_do_not_depend_on_how_the_tets_are_split():
    """Slabs that start at a multiple of the kernel's chunk give the serial pass's numbers bit for bit."""
    from skinsim import _retarget_kernels

    model, rest, control = limb()
    slot, dphi, *_ = model.assembler.rest_workspace()
    Dm0, Dm0_inv, tets = model._rest0_active, model._rest0_active_inv, model._tets_active
    E, C = rest.shape[2], _retarget_kernels.CHUNK

    def run(bounds):
        out, bad = np.empty_like(rest), np.zeros(E, np.bool_)
        G, V0, hmin = np.empty((3, 4, E)), np.empty(E), np.empty(E)
        no_target = np.empty((3, 3, 0))
        args = (rest, Dm0, Dm0_inv, control.x_anim, tets, np.ones(1), 1e-3, out, bad, no_target, False)
        args += (slot, dphi, G, V0, hmin)
        slabs = zip(bounds[:-1], bounds[1:], strict=True)
        assert sum(_retarget_kernels.retarget_rest_pass(*args, lo, hi) for lo, hi in slabs) == 0
        return out, G, V0, hmin

    serial = run([0, E])
    for bounds in ([0, C, E], [0, 2 * C, 5 * C, E]):
        for a, b in zip(run(bounds), serial, strict=True):
            np.testing.assert_array_equal(a, b)


def test_a_blend_that_would_invert_is_redone_and_its_measures_are_not_handed_on():
    """A partial blend from a rest carrying a large rotation (not one retargeting makes) inverts where
    it is plain: those tets are redone on the stretches (``retarget_tets``), as the retarget pass's
    caller does, and the pass says its measures are not the result's."""
    model, rest, control = limb()
    c, s = np.cos(3.0), np.sin(3.0)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    rotated = np.ascontiguousarray(np.einsum("ij,jke->ike", R, rest))
    slot, dphi, G, V0, hmin = model.assembler.rest_workspace()
    Dm0, Dm0_inv, tets = model._rest0_active, model._rest0_active_inv, model._tets_active
    args = (Dm0, Dm0_inv, control.x_anim, tets, 0.5, slot, dphi, G, V0, hmin)
    new, measured = retarget_tets_and_measures(rotated, *args)
    expected = retarget_tets_from_positions(
        rotated, model._rest0_active, model._rest0_active_inv, control.x_anim, model._tets_active, 0.5
    )
    assert not measured
    np.testing.assert_array_equal(new, expected)
    assert np.all(np.linalg.det(np.moveaxis(new, -1, 0)) > 0)


def test_set_rest_takes_only_the_buffers_it_lent():
    model, rest, _ = limb()
    asm = model.assembler
    slot, dphi, G, V0, hmin = asm.rest_workspace()
    with pytest.raises(ValueError, match="rest_workspace"):
        asm.set_rest(rest, measures=(G.copy(), V0, hmin))
    with pytest.raises(ValueError, match="shape"):
        asm.set_rest(rest[:, :, :-1], measures=(G, V0, hmin))
