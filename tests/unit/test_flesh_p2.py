"""The P2 flesh in the time loop (FleshP2Model): an affinely moving P2 body stays affine through the
substeps, a rigidly animated limb stays at zero elastic energy, hybrid and implicit run it (no NaN,
J > 0), a free P2 body conserves momentum, its P1 sub-mesh output has the right rests, and the P2
jiggle is close to the P1 one on the coarse limb."""

import numpy as np
import pytest

from cases.tutorial import jiggle_limb
from skinsim import materials as mat
from skinsim.animation import Procedural, Static
from skinsim.fields import layer_fields
from skinsim.integrators import hybrid, implicit
from skinsim.mesh import box_tets
from skinsim.model.flesh_p2 import FleshP2Model
from skinsim.simulate import Scene, simulate

MATERIAL = mat.BiphasicStableNeoHookean(3e4, 0.4)


def _box(animation=None, kinematic=None, tau=0.0):
    mesh = box_tets((0.2, 0.1, 0.1), (2, 1, 1))
    anim = Static(mesh.p) if animation is None else animation(mesh.p)
    return FleshP2Model(points=mesh.p, tets=mesh.t, materials=MATERIAL, animation=anim, kinematic=kinematic, tau=tau)


def _affine(t):
    return np.eye(3) + t * np.array([[0.1, 0.05, 0.0], [0.0, -0.04, 0.02], [0.03, 0.0, 0.06]])


def test_an_affinely_animated_p2_block_stays_affine_through_the_substeps():
    """Boundary vertices follow an affine motion; a P2 interior starting on it (and at rest about it,
    τ = 0: the rest is the stretch of the affine map) feels zero net force and stays on it."""
    mesh = box_tets((0.2, 0.1, 0.1), (2, 2, 2))
    X0 = mesh.p.mean(axis=1, keepdims=True)

    def animation(X):
        return Procedural(
            lambda t: X0 + _affine(t) @ (X - X0),
            X,
            duration=1.0,
            velocity=lambda t: (_affine(1.0) - np.eye(3)) @ (X - X0),
        )

    boundary = np.zeros(mesh.p.shape[1], bool)
    boundary[mesh.boundary_nodes()] = True
    model = FleshP2Model(
        points=mesh.p, tets=mesh.t, materials=MATERIAL, animation=animation(mesh.p), kinematic=boundary
    )
    assert model.free.sum() > 0
    state = model.initial_state(0.0)
    out = model.initial_state(0.0)
    for k in range(5):
        control = model.control((k + 1) * 1e-3)
        hybrid.step(model, state, out, control, 1e-3)
        state, out = out, state
    np.testing.assert_allclose(state.x, control.x_anim, rtol=0, atol=1e-12)


def test_a_rigidly_animated_p2_limb_with_tau_zero_stays_at_zero_elastic_energy():
    angle = 0.7

    def animation(X):
        return Procedural(lambda t: _rot(t * angle) @ X + np.array([[0.1 * t], [0.0], [0.0]]), X, duration=1.0, h=1e-3)

    model = _box(animation)
    scale = MATERIAL.mu * model.assembler.rest_measures().sum()  # J
    for t in (0.0, 0.5, 1.0):
        c = model.control(t)
        rest = model.retarget(model.rest0.copy(), c, None)
        energy = model.elastic_energy(c.x_anim, rest)
        assert abs(energy) <= 1e-13 * scale  # round-off of the energy's terms linear in J − 1
    # a non-rigid (bending) animation: the retargeted rest makes the animated shape stress free too
    c = model.control(0.0)
    bent = c.x_anim + 0.02 * np.stack(
        [np.zeros_like(c.x_anim[0]), (c.x_anim[0] / 0.2) ** 2, np.zeros_like(c.x_anim[0])]
    )
    bent[:, model.vertices.shape[1] :] = 0.5 * (bent[:, model.edges[0]] + bent[:, model.edges[1]])
    from skinsim.state import Control

    rest = model.retarget(model.rest0.copy(), Control(0.0, bent, np.zeros_like(bent)), None)
    assert model.elastic_energy(bent, model.rest0) > 1e-6 * scale
    assert abs(model.elastic_energy(bent, rest)) <= 1e-13 * scale


def _rot(a):
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


@pytest.mark.parametrize("integrator", ["hybrid", "implicit"])
def test_a_free_p2_body_conserves_momentum(integrator):
    """No attachment, no gravity: internal forces sum to zero, so the hybrid conserves momentum to
    round-off; the implicit step to its Newton tolerance (its residual times dt is the momentum error)."""
    model = _box(tau=np.inf)
    step = {"hybrid": hybrid.step, "implicit": implicit.step}[integrator]
    rng = np.random.default_rng(2)
    state = model.initial_state(0.0)
    state.x = state.x + 2e-3 * rng.standard_normal(state.x.shape)
    state.v = 0.1 * rng.standard_normal(state.x.shape)
    scale = np.abs(model.mass * state.v).sum()
    p0 = (model.mass * state.v).sum(axis=1)
    out = model.initial_state(0.0)
    for _ in range(3):
        step(model, state, out, model.control(0.0), 2e-4)
        state, out = out, state
    p1 = (model.mass * state.v).sum(axis=1)
    assert np.isfinite(state.x).all()
    tolerance = 1e-12 if integrator == "hybrid" else 1e-6
    np.testing.assert_allclose(p1, p0, rtol=0, atol=tolerance * scale)


def test_the_p1_submesh_output_is_at_stretch_one_on_the_rest_and_names_the_parent():
    model = _box()
    state = model.initial_state(0.0)

    for s in range(model.tets.shape[1]):  # every sub-tet lies in its parent element
        e = model.parent[s]
        nodes = set(model.p2_tets[:, e]) | {model.vertices.shape[1] + k for k in _edges_of(model, e)}
        assert set(model.tets[:, s]) <= nodes
    from skinsim.simulate import Frame

    frame = Frame(0, 0.0, state, None, model.control(0.0), None, {})
    scene = type("S", (), {"flesh": model})()
    _, cell = layer_fields(scene, frame, "flesh")
    assert cell["J"].shape == (model.tets.shape[1],)
    np.testing.assert_allclose(cell["principal_stretches"], 1.0, atol=1e-12)
    # a uniform stretch about the bind rest reads as that stretch on every sub-tet
    state.x = np.diag([1.1, 1.0, 0.95]) @ state.x
    state.rest = model.rest0
    _, cell = layer_fields(scene, Frame(0, 0.0, state, None, model.control(0.0), None, {}), "flesh")
    expected = np.array([1.1, 1.0, 0.95])[:, None]
    S = cell["principal_stretches"]
    np.testing.assert_allclose(S, np.broadcast_to(expected, S.shape), atol=1e-12)


def _edges_of(model, e):
    v = set(model.p2_tets[:, e])
    return [k for k in range(model.edges.shape[1]) if set(model.edges[:, k]) <= v]


@pytest.mark.parametrize("integrator", ["hybrid", "implicit"])
def test_a_small_p2_limb_swung_by_one_end_runs_under_both_integrators(integrator):
    """A P2 bar clamped at one end to a fast swing: the frame loop runs it (no NaN, J > 0 at every
    quadrature point), the clamped nodes follow the animation exactly and the rest lags it."""
    mesh = box_tets((0.2, 0.04, 0.04), (4, 1, 1))
    X = mesh.p

    def positions(t):
        return _rot(2.0 * t) @ X

    def velocities(t):
        w = np.array([[0.0, -2.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        return w @ _rot(2.0 * t) @ X

    anim = Procedural(positions, X, velocity=velocities)
    model = FleshP2Model(points=X, tets=mesh.t, materials=MATERIAL, animation=anim, kinematic=X[0] < 1e-9)
    scene = Scene(name="p2_bar", fps=24, frames=2, flesh=model, integrator=integrator)
    frames = list(simulate(scene))
    for frame in frames:
        stats = frame.stats["flesh"]
        assert not stats["nan"] and stats["min_J"] > 0
        nodes = model.kinematic_nodes
        np.testing.assert_allclose(frame.flesh.x[:, nodes], frame.flesh_control.x_anim[:, nodes], rtol=0, atol=1e-12)
    lag = np.abs(frames[-1].flesh.x - frames[-1].flesh_control.x_anim).max()
    assert lag > 1e-6  # the free end lags the swing


def test_p2_and_p1_jiggle_agree_on_the_coarse_limb():
    """One frame of the coarse limb's fast swing (implicit): P2 and P1 lag the animation the same way
    (the mass-weighted cosine of their lags > 0.8) and by a similar amount: the P2 lag is larger, by
    less than 2× — the 194-node P1 limb is stiffer (linear tets lock at ν = 0.4; P2 does not), which is
    the difference a coarse level is allowed (measured: 1.5–1.8× over the first frames)."""
    runs = {}
    for element in ("p1", "p2"):
        params = jiggle_limb.Params(resolution="coarse", frames=1, element=element, integrator="implicit")
        scene = jiggle_limb.build(params)
        runs[element] = (scene, list(simulate(scene))[-1])
    for _, frame in runs.values():
        assert not frame.stats["flesh"]["nan"] and frame.stats["flesh"]["min_J"] > 0
    (s1, f1), (_, f2) = runs["p1"], runs["p2"]
    nv, m = s1.flesh.n_points, s1.flesh.mass
    d1 = f1.flesh.x - f1.flesh_control.x_anim
    d2 = (f2.flesh.x - f2.flesh_control.x_anim)[:, :nv]
    dot = float(np.sum(m * d1 * d2))
    n1, n2 = np.sqrt(np.sum(m * d1 * d1)), np.sqrt(np.sum(m * d2 * d2))
    assert n1 > 1e-6  # the flesh lags the swing
    assert dot / (n1 * n2) > 0.8
    assert 1.0 <= n2 / n1 <= 2.0


def test_skinsim_run_jiggle_limb_p2_writes_vtu_frames_on_the_p1_submesh(tmp_path):
    """``skinsim run jiggle_limb --set element=p2 --frames 3`` (coarse, implicit: the cheap settings)
    writes VTU frames whose mesh is the P1 sub-mesh: the P2 nodes, eight tets per P2 tet, and cell
    fields over those tets."""
    import meshio

    from skinsim import cli

    out = tmp_path / "run"
    argv = ["run", "jiggle_limb", "--set", "element=p2", "--set", "resolution=coarse"]
    argv += ["--set", "integrator=implicit", "--frames", "3", "--no-render", "--out", str(out)]
    assert cli.main(argv) == 0
    files = sorted(out.glob("flesh.*.vtu"))
    assert [f.name for f in files] == [f"flesh.{k:04d}.vtu" for k in range(3)]
    scene = jiggle_limb.build(jiggle_limb.Params(resolution="coarse", element="p2"))
    flesh = scene.flesh
    written = meshio.read(files[-1])
    assert written.points.shape == (flesh.n_points, 3)
    tets = written.cells_dict["tetra"]
    assert tets.shape == (8 * flesh.p2_tets.shape[1], 4)
    np.testing.assert_array_equal(tets, flesh.tets.T)
    J = written.cell_data_dict["J"]["tetra"]
    assert J.shape == (tets.shape[0],) and J.min() > 0


def test_element_energies_at_sum_to_the_assembled_energy():
    model = _box()
    rng = np.random.default_rng(4)
    x = model.points + 3e-3 * rng.standard_normal(model.points.shape)
    rest = model.rest0 * (1.0 + 0.05 * rng.standard_normal(model.rest0.shape))
    every = np.arange(model.n_active_elements)
    e = model.assembler.element_energies_at(x, rest, every)
    assert e.sum() == pytest.approx(model.elastic_energy(x, rest), rel=1e-12)
    some = every[::3]
    np.testing.assert_allclose(model.assembler.element_energies_at(x, rest[:, :, some], some), e[some], rtol=1e-13)


def test_a_partial_p2_retarget_never_adds_energy_beyond_its_budget():
    """τ > 0: each element's energy after the guarded blend is at most the larger of its energy before
    and about the full target (plus the 1e-12 slack). The construction of test_flesh.py's
    ``overshooting_retarget``: the rest a random SPD stretch (0.1–3) of the bind, the animated target
    random node offsets, the positions at the bind: along such blends the energy is not convex, and the
    plain (unguarded) blend overshoots on some elements, which the guarded one scales back."""
    mesh = box_tets((0.1, 0.1, 0.1), (2, 2, 2))
    rng = np.random.default_rng(7)
    animated = mesh.p + 0.025 * rng.standard_normal(mesh.p.shape)
    model = FleshP2Model(points=mesh.p, tets=mesh.t, materials=MATERIAL, animation=Static(animated), tau=0.05)
    E = model.n_active_elements
    q, _ = np.linalg.qr(rng.standard_normal((E, 3, 3)))
    rest = np.einsum("eij,ej,ekj->ike", q, rng.uniform(0.1, 3.0, (E, 3)), q)
    rest = np.einsum("ije,jke->ike", rest, model.rest0)
    x, control, dt = model.points.copy(), model.control(0.0), 0.02
    every = np.arange(E)
    energy = model.assembler.element_energies_at
    e_old = energy(x, rest, every)
    target = model.retarget(rest, control, None)
    bound = np.maximum(e_old, energy(x, target, every)) + 1e-12 * np.abs(e_old).max()
    plain = model.retarget(rest, control, dt)  # no x: unguarded
    assert np.any(energy(x, plain, every) > bound * (1 + 1e-9))  # the construction overshoots
    guarded = model.retarget(rest, control, dt, x=x)
    assert np.all(energy(x, guarded, every) <= bound * (1 + 1e-12))
