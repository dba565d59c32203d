"""The flagship scene and the from-files scene: a few frames at coarse size pass their checks, and a broken
file set is rejected with the file (and the frame) named.

The flagship runs a window around the hard landing (``start_time``), so the check sees the secondary
motion the landing starts, in seconds rather than the whole animation.
"""

import re

import numpy as np
import pytest

from skinsim import runner
from skinsim.animation import AnimationError
from skinsim.cases.tutorial import flagship, from_files
from skinsim.mesh import MeshError, capsule_tets
from skinsim.simulate import simulate

#: from just before the landing (1.20 s) to 0.25 s after the stop (1.28 s)
LANDING_WINDOW = flagship.Params(resolution="coarse", start_time=1.15, frames=9)


@pytest.fixture(scope="module")
def landing():
    scene = flagship.build(LANDING_WINDOW)
    return scene, list(simulate(scene))


def test_flagship_coarse_is_small_and_its_skin_is_finer_than_the_flesh_surface():
    scene = flagship.build(flagship.Params(resolution="coarse"))
    assert scene.flesh.n_elements <= 3000
    boundary = scene.skin.target_triangles.shape[1]
    assert scene.skin.n_elements == 4 * boundary
    # the skin's vertices lie on the flesh surface (the midpoints of its flat triangles)
    state = scene.skin.initial_state(scene.flesh.points[:, scene.skin_target_nodes])
    P = scene.flesh.points[:, scene.skin_target_nodes]
    on = state.binding.points(P, scene.skin.target_triangles)
    assert np.abs(on - scene.skin.points).max() < 1e-12


def test_flagship_bone_cores_and_arm_follow_the_rig():
    scene = flagship.build(flagship.Params(resolution="coarse"))
    kinematic = scene.flesh.kinematic_nodes
    assert kinematic.size > 0
    rig = scene.flesh.animation
    # the arm (weight 1 to its bone) moves rigidly with the chest's twist at the end
    arm = np.flatnonzero(rig.weights[3] == 1.0)
    x0, x1 = rig.positions(0.0)[:, arm], rig.positions(2.5)[:, arm]
    d0 = np.linalg.norm(x0[:, :, None] - x0[:, None, :50], axis=0)
    d1 = np.linalg.norm(x1[:, :, None] - x1[:, None, :50], axis=0)
    assert np.abs(d0 - d1).max() < 1e-9


def test_flagship_landing_window_passes_check(landing):
    scene, frames = landing
    values = flagship.check(scene, frames)
    assert values["belly_deviation_after_landing"] > 5e-3
    assert values["min_J"] > 0


def test_flagship_materials_all_build():
    for material in flagship.MATERIALS:
        scene = flagship.build(flagship.Params(resolution="coarse", material=material))
        assert type(scene.flesh.materials[0]) is flagship.MATERIALS[material]
    with pytest.raises(ValueError, match="material"):
        flagship.build(flagship.Params(resolution="coarse", material="rubber"))


def test_flagship_start_time_shifts_the_animation():
    whole = flagship.build(flagship.Params(resolution="coarse"))
    window = flagship.build(LANDING_WINDOW)
    t = 0.1
    assert np.allclose(
        window.flesh.animation.positions(t), whole.flesh.animation.positions(LANDING_WINDOW.start_time + t), atol=1e-14
    )


def test_flagship_cfl_sets_the_flesh_step_and_skin_cfl_the_skin_step():
    """Each layer's CFL bound scales with its own Courant number and not with the other's."""
    base = flagship.build(flagship.Params(resolution="coarse", cfl=0.5, skin_cfl=0.5))
    moved = flagship.build(flagship.Params(resolution="coarse", cfl=0.8, skin_cfl=0.9))
    assert (moved.flesh.cfl, moved.skin.cfl) == (0.8, 0.9)
    fs = base.flesh.initial_state(0.0)
    ss = base.skin.initial_state(fs.x[:, base.skin_target_nodes], 0.0)
    for layer, state, ratio in (("flesh", fs, 0.8 / 0.5), ("skin", ss, 0.9 / 0.5)):
        v = np.zeros_like(state.x)
        dt0 = getattr(base, layer).stable_dt(state.x, v, state.rest)[1]["dt_cfl"]
        dt1 = getattr(moved, layer).stable_dt(state.x, v, state.rest)[1]["dt_cfl"]
        assert dt1 / dt0 == pytest.approx(ratio, rel=1e-12), layer


def test_flagship_strain_caps_are_each_layers_own():
    """``max_strain_step`` caps the flesh's strain-rate step and ``skin_max_strain_step`` the skin's
    (default 0.05, docs/benchmarks.md "Re-run at stop 21"), each scaling its layer's bound alone."""
    assert flagship.Params().skin_max_strain_step == 0.05 and flagship.Params().max_strain_step == 0.02
    base = flagship.build(flagship.Params(resolution="coarse"))
    moved = flagship.build(flagship.Params(resolution="coarse", max_strain_step=0.03, skin_max_strain_step=0.1))
    assert (moved.flesh.max_strain_step, moved.skin.max_strain_step) == (0.03, 0.1)
    assert (base.flesh.max_strain_step, base.skin.max_strain_step) == (0.02, 0.05)
    fs = base.flesh.initial_state(0.0)
    ss = base.skin.initial_state(fs.x[:, base.skin_target_nodes], 0.0)
    rng = np.random.default_rng(3)
    for layer, state, ratio in (("flesh", fs, 0.03 / 0.02), ("skin", ss, 0.1 / 0.05)):
        v = 0.1 * rng.standard_normal(state.x.shape)  # a straining velocity field
        dt0 = getattr(base, layer).stable_dt(state.x, v, state.rest)[1]["dt_strain_rate"]
        dt1 = getattr(moved, layer).stable_dt(state.x, v, state.rest)[1]["dt_strain_rate"]
        assert np.isfinite(dt0) and dt1 / dt0 == pytest.approx(ratio, rel=1e-12), layer


def test_flagship_skin_is_in_the_assemblers_order_with_its_vertices_numbered_by_first_use():
    """The skin's triangles in the fused assembler's own order (its permutation is the identity) and
    its vertices in the order they first appear: the same surface as the subdivided flesh boundary
    (the same triangles, as vertex positions), only numbered so a chunk of triangles reads nearby
    vertices."""
    from skfem import MeshTet1

    from skinsim.mesh import Surface, boundary_surface

    scene = flagship.build(flagship.Params(resolution="coarse"))
    skin = scene.skin
    assert skin.assembler._identity
    tris = skin.triangles
    first = np.unique(tris.T.ravel(), return_index=True)[1]
    assert np.array_equal(np.argsort(first), np.arange(skin.points.shape[1]))  # vertex k first used k-th
    # the same triangles as the unordered subdivision, compared as sets of corner positions
    pose = scene.flesh.animation.positions(0.0)
    boundary = boundary_surface(MeshTet1(scene.flesh.points, scene.flesh.tets, sort_t=False, validate=False))
    levels = flagship.RESOLUTION["coarse"][2]
    plain = flagship.subdivide(Surface(pose[:, boundary.node_map], boundary.triangles), levels)

    def corners(P, T):  # each triangle as its corners' positions, rotated to start at the least one
        out = []
        for tri in P[:, T].transpose(2, 1, 0).round(12).tolist():  # (T, 3 corners, 3)
            k = min(range(3), key=lambda i: tri[i])
            out.append(tuple(map(tuple, tri[k:] + tri[:k])))  # the same orientation
        return sorted(out)

    assert corners(skin.points, tris) == corners(plain.points, plain.triangles)
    # a 64-triangle chunk spans a small range of vertex ids
    spans = [np.ptp(tris[:, i : i + 64]) for i in range(0, tris.shape[1], 64)]
    assert np.median(spans) < 0.3 * skin.points.shape[1]


def test_flagship_tets_are_in_the_assemblers_order_and_the_regions_follow_them():
    """The active tets come first, in the fused assembler's own order (its permutation is the
    identity: the per-tet arrays map in without a gather); the torso/arm regions moved with them."""
    p = flagship.Params(resolution="coarse", thresholds="auto")
    scene = flagship.build(p)
    flesh = scene.flesh
    assert flesh.assembler._identity
    n_active = flesh.n_active_elements
    assert flesh.active[:n_active].all() and not flesh.active[n_active:].any()
    # the arm's tets are those on the arm's nodes (its node ids follow the torso's)
    arm = flesh.tets.min(axis=0) >= flagship.torso_mesh(flagship.RESOLUTION["coarse"][0])[0].shape[1]
    assert not np.array_equal(arm, np.arange(arm.size) >= np.count_nonzero(~arm))  # interleaved now
    materials = flesh.element_material
    assert arm.any() and (~arm).any()
    assert np.unique(materials[arm]).size == 1 and np.unique(materials[~arm]).size == 1
    assert materials[arm][0] != materials[~arm][0]


def test_flagship_production_has_issue_15s_size():
    scene = flagship.build(flagship.Params(resolution="production", frames=1))
    assert 45_000 <= scene.flesh.n_active_elements <= 55_000  # ≈ 50k simulated tets
    assert 15_000 <= scene.skin.n_elements <= 25_000  # ≈ 20k skin triangles
    assert scene.skin.n_elements == 4 * scene.skin.target_triangles.shape[1]


def test_flagship_sleep_on_sleeps_before_the_crouch_and_stays_near_the_run_without_it():
    # 0–0.2 s: the rig holds still before the crouch; its regions fall asleep, then wake for it.
    window = flagship.Params(resolution="coarse", frames=6)
    off = flagship.build(window)
    assert off.sleep is None
    on = flagship.build(flagship.Params(resolution="coarse", frames=6, sleep="on"))
    awake, slept = list(simulate(off)), list(simulate(on))
    shares = [f.stats["flesh"]["sleep"]["asleep_share"] for f in slept]
    assert max(shares) == 1.0 and shares[0] == 0.0, shares
    flagship.check(on, slept)
    error = max(np.abs(a.flesh.x - b.flesh.x).max() for a, b in zip(awake, slept, strict=True))
    assert error < on.sleep.tolerance  # a sleeper is within its tolerance of the animation when it sleeps
    with pytest.raises(ValueError, match="sleep"):
        flagship.build(flagship.Params(resolution="coarse", sleep="maybe"))


# --------------------------------------------------------------------------------------------------
# from files

COARSE_FILES = dict(resolution="coarse", frames=6)


def test_from_files_round_trip_and_few_frames_pass_check(tmp_path):
    params = from_files.Params(workdir=str(tmp_path), **COARSE_FILES)
    scene = from_files.build(params)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names[:3] == ["anim.0000.vtu", "anim.0001.vtu", "anim.0002.vtu"]
    assert "flesh.msh" in names and "skin.obj" in names
    written = capsule_tets(radius=params.radius, length=params.length, axis="x", refine=1)
    assert np.abs(scene.flesh.points - written.p).max() < 1e-12
    assert np.abs(scene.flesh.animation.positions(1.0) - from_files.limb_pose(written.p, 1.0, params)).max() < 1e-12
    frames = list(simulate(scene))
    values = from_files.check(scene, frames)
    assert values["attachment_error"] == 0.0


def test_from_files_only_loads_when_asked(tmp_path):
    from_files.write_inputs(tmp_path, from_files.Params(**COARSE_FILES))
    before = {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
    from_files.build(from_files.Params(workdir=str(tmp_path), write_files=False, **COARSE_FILES))
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()} == before


def _break_missing_frame(directory):
    (directory / "anim.0003.vtu").unlink()


def _break_topology(directory):
    import meshio

    other = capsule_tets(radius=0.05, length=0.3, axis="x", refine=2)
    meshio.write(directory / "anim.0005.vtu", meshio.Mesh(other.p.T, [("tetra", other.t.T)]))


def _break_connectivity(directory):
    import meshio

    mesh = meshio.read(directory / "anim.0002.vtu")
    tets = mesh.cells_dict["tetra"].copy()
    tets[[0, 1]] = tets[[1, 0]]
    meshio.write(directory / "anim.0002.vtu", meshio.Mesh(mesh.points, [("tetra", tets)]))


def _break_tet_mesh(directory):
    (directory / "flesh.msh").write_text("this is not a mesh\n")


def _break_skin(directory):
    (directory / "skin.obj").unlink()


@pytest.mark.parametrize(
    "damage, named",
    [
        (_break_missing_frame, [r"frame 3", r"anim\.0003\.vtu", "does not exist"]),
        (_break_topology, [r"frame 5", r"anim\.0005\.vtu", "nodes"]),
        (_break_connectivity, [r"frame 2", r"anim\.0002\.vtu", "connectivity"]),
        (_break_tet_mesh, [r"flesh\.msh"]),
        (_break_skin, [r"skin\.obj"]),
    ],
)
def test_broken_file_set_is_rejected_naming_the_file(tmp_path, damage, named):
    from_files.write_inputs(tmp_path, from_files.Params(**COARSE_FILES))
    damage(tmp_path)
    with pytest.raises((AnimationError, MeshError)) as error:
        from_files.build(from_files.Params(workdir=str(tmp_path), write_files=False, **COARSE_FILES))
    for pattern in named:
        assert re.search(pattern, str(error.value)), f"{pattern!r} not in {error.value}"


def test_bad_cache_fps_is_rejected_naming_fps(tmp_path):
    from_files.write_inputs(tmp_path, from_files.Params(**COARSE_FILES))
    with pytest.raises(AnimationError, match="fps"):
        from_files.build(from_files.Params(workdir=str(tmp_path), write_files=False, cache_fps=0.0, **COARSE_FILES))


def test_no_frames_is_rejected_naming_the_pattern(tmp_path):
    from_files.write_inputs(tmp_path, from_files.Params(**COARSE_FILES))
    with pytest.raises(AnimationError, match=r"no frame files matching 'take2\.\*\.vtu'"):
        from_files.build(
            from_files.Params(workdir=str(tmp_path), write_files=False, animation="take2.*.vtu", **COARSE_FILES)
        )


def test_broken_file_set_surfaces_through_the_runner_as_a_usage_error(tmp_path):
    from_files.write_inputs(tmp_path, from_files.Params(**COARSE_FILES))
    _break_missing_frame(tmp_path)
    with pytest.raises(runner.UsageError, match=r"anim\.0003\.vtu"):
        runner.run_case(
            from_files,
            {"workdir": str(tmp_path), "write_files": "false", "resolution": "coarse"},
            out_dir=tmp_path / "run",
            frames=1,
            render=False,
            progress=None,
        )
