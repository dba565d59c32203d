"""Scene files (skinsim.scene_file, ``skinsim run SCENE.toml``): every key read, one-line errors, the
template, Python case files, the USD layer at the input's time codes, and the tutorial's two paths."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from skinsim.cli import main
from skinsim.mesh import ball_tets, box_tets, save_surface, save_tet_mesh, sphere_surface
from skinsim.scene_file import SCHEMA, SceneFileError, load_scene, template

pxr = pytest.importorskip("pxr", reason="needs usd-core")
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt  # noqa: E402


def _write_usd_cache(path, surfaces, codes, tcps=24.0, shift=(0.0, 0.0, 0.01)):
    """A stage with one Mesh per ``{prim: Surface}`` whose points move by ``shift`` per code."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(tcps)
    stage.SetFramesPerSecond(tcps)
    stage.SetStartTimeCode(codes[0])
    stage.SetEndTimeCode(codes[-1])
    for prim, surface in surfaces.items():
        mesh = UsdGeom.Mesh.Define(stage, prim)
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * surface.triangles.shape[1]))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(surface.triangles.T.reshape(-1).tolist()))
        points = mesh.CreatePointsAttr()
        for k, code in enumerate(codes):
            x = surface.points + k * np.asarray(shift)[:, None]
            points.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(x.T, dtype=np.float32)), code)
    stage.GetRootLayer().Save()


def _fake_mesher(calls):
    def mesher(vertices, faces, edge_length, epsilon):
        calls.append(edge_length)
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        mesh = box_tets(size=tuple(0.6 * (hi - lo)), divisions=(5, 5, 8) if edge_length > 0.04 else (6, 6, 10))
        return (mesh.p + (lo + 0.2 * (hi - lo))[:, None]).T, mesh.t.T

    return mesher


@pytest.fixture
def world(tmp_path, monkeypatch):
    """Input files of every kind, and fTetWild replaced by a recording stand-in."""
    calls = []
    monkeypatch.setattr("skinsim.mesh.tetrahedralize._pytetwild", _fake_mesher(calls))
    sphere = sphere_surface(0.1, 2)
    save_surface(sphere, tmp_path / "sphere.obj")
    save_surface(sphere_surface(0.12, 2), tmp_path / "sphere2.obj")
    save_surface(sphere_surface(0.1, 3), tmp_path / "skin.obj")
    save_tet_mesh(ball_tets(0.1, refine=2), tmp_path / "ball.vtu")
    save_tet_mesh(ball_tets(0.1, refine=1), tmp_path / "ball1.vtu")
    for folder, step in (("frames", 0.01), ("frames2", -0.02)):
        (tmp_path / folder).mkdir()
        for k in range(3):
            moved = dataclasses.replace(sphere, points=sphere.points + np.array([[k * step], [0.0], [0.0]]))
            save_surface(moved, tmp_path / folder / f"ball.{k:04d}.obj")
    _write_usd_cache(
        tmp_path / "cache.usda", {"/World/Ball": sphere, "/World/Small": sphere_surface(0.05, 1)}, [0, 1, 2, 3, 4]
    )
    from skinsim.cases.tutorial import character_asset

    character_asset.write_asset(tmp_path, "coarse")
    return tmp_path, calls


BASES = {
    "obj": {
        "input": {"surface": "sphere.obj", "animation": "cache", "cache": "frames/ball.*.obj"},
        "flesh": {"tet_mesh": "ball.vtu", "attach": "depth", "depth": 0.03},
    },
    "usd": {  # skin only: the small sphere is far from the ball
        "scene": {"layers": "skin"},
        "input": {"surface": "cache.usda", "animation": "cache", "prim": "/World/Ball"},
        "flesh": {"tet_mesh": "ball.vtu", "attach": "depth", "depth": 0.03},
    },
    "skel": {  # the stand-in mesher's box is not the surface: flesh only
        "scene": {"layers": "flesh"},
        "input": {"surface": "character.usda", "animation": "usdskel"},
        "flesh": {"edge_length": 0.05, "attach": "bones", "bone_radius": 0.03},
    },
}


def _toml(tables):
    lines = []
    for section, table in tables.items():
        lines.append(f"[{section}]")
        for key, value in table.items():
            text = (
                f'"{value}"'
                if isinstance(value, str)
                else repr(value).lower()
                if isinstance(value, bool)
                else repr(value)
            )
            lines.append(f"{key} = {text}")
    return "\n".join(lines) + "\n"


def _scene(directory, base, section=None, key=None, value=None, name="scene.toml"):
    tables = {s: dict(t) for s, t in BASES[base].items()}
    if section is not None:
        tables.setdefault(section, {})[key] = value
    path = directory / name
    path.write_text(_toml(tables))
    case = load_scene(path)
    return case, case.build()


def _kinematic(case, scene):
    return int(scene.flesh.kinematic.sum())


# key -> (base, changed value, probe(case, scene)): the probe must differ between the base and the change
PROBES = {
    ("scene", "name"): ("obj", "other", lambda c, s: s.name),
    ("scene", "layers"): ("obj", "skin", lambda c, s: (s.flesh is None, s.skin is None)),
    ("scene", "frames"): ("obj", 3, lambda c, s: s.frames),
    ("scene", "fps"): ("obj", 30.0, lambda c, s: s.fps),
    ("scene", "integrator"): ("obj", "implicit", lambda c, s: s.integrator),
    ("scene", "format"): ("obj", "obj", lambda c, s: c.format),
    ("input", "surface"): ("obj", "sphere2.obj", lambda c, s: float(s.skin.points.max())),
    ("input", "prim"): ("usd", "/World/Small", lambda c, s: s.skin.points.shape),
    ("input", "animation"): ("obj", "static", lambda c, s: type(s.flesh.animation).__name__),
    ("input", "cache"): ("obj", "frames2/ball.*.obj", lambda c, s: float(s.flesh.animation.positions(0.05)[0].sum())),
    ("input", "cache_fps"): ("obj", 12.0, lambda c, s: s.flesh.animation.duration),
    ("flesh", "tet_mesh"): ("obj", "ball1.vtu", lambda c, s: s.flesh.points.shape),
    ("flesh", "edge_length"): ("skel", 0.03, lambda c, s: s.meta["tetrahedralization"]["tets"]),
    ("flesh", "attach"): ("skel", "depth", _kinematic),
    ("flesh", "bone_radius"): ("skel", 0.06, _kinematic),
    ("flesh", "depth"): ("obj", 0.05, _kinematic),
    ("flesh", "model"): ("obj", "neo_hookean", lambda c, s: repr(s.flesh.materials)),
    ("flesh", "youngs_modulus"): ("obj", 5e4, lambda c, s: repr(s.flesh.materials)),
    ("flesh", "poisson_ratio"): ("obj", 0.3, lambda c, s: repr(s.flesh.materials)),
    ("flesh", "density"): ("obj", 1100.0, lambda c, s: repr(s.flesh.materials)),
    ("flesh", "thresholds"): ("obj", "auto", lambda c, s: (repr(s.flesh.materials), "calibration" in s.meta)),
    ("flesh", "stiffening"): ("obj", 5.0, lambda c, s: repr(s.flesh.materials)),
    ("flesh", "stretch_threshold"): ("obj", 0.2, lambda c, s: repr(s.flesh.materials)),
    ("flesh", "tau"): ("obj", 0.1, lambda c, s: float(np.mean(s.flesh.tau))),
    ("flesh", "damping"): ("obj", 2.0, lambda c, s: s.flesh.damping_alpha),
    ("skin", "mesh"): ("obj", "skin.obj", lambda c, s: s.skin.points.shape),
    ("skin", "thresholds"): ("usd", "auto", lambda c, s: (repr(s.skin.materials), "calibration" in s.meta)),
    ("skin", "model"): ("obj", "corotated", lambda c, s: repr(s.skin.materials)),
    ("skin", "youngs_modulus"): ("obj", 5e4, lambda c, s: repr(s.skin.materials)),
    ("skin", "poisson_ratio"): ("obj", 0.2, lambda c, s: repr(s.skin.materials)),
    ("skin", "thickness"): ("obj", 2e-3, lambda c, s: repr(s.skin.materials)),
    ("skin", "density"): ("obj", 1100.0, lambda c, s: repr(s.skin.materials)),
    ("skin", "k_n"): ("obj", 2e6, lambda c, s: s.skin.normal_stiffness),
    ("skin", "k_t"): ("obj", 200.0, lambda c, s: s.skin.tangential_stiffness),
    ("skin", "c_n"): ("obj", 100.0, lambda c, s: s.skin.normal_damping),
    ("skin", "c_t"): ("obj", 10.0, lambda c, s: s.skin.tangential_damping),
    ("skin", "tau"): ("obj", 0.5, lambda c, s: s.skin.tau),
}


def test_every_documented_key_has_a_probe():
    assert set(PROBES) == {(s, k) for s, keys in SCHEMA.items() for k in keys}


@pytest.mark.parametrize("section,key", sorted(PROBES), ids=[f"{s}.{k}" for s, k in sorted(PROBES)])
def test_every_documented_key_is_read(world, section, key):
    directory, _ = world
    base, value, probe = PROBES[(section, key)]
    before = probe(*_scene(directory, base, name="a.toml"))
    after = probe(*_scene(directory, base, section, key, value, name="b.toml"))
    assert before != after, f"{section}.{key} = {value!r} changed nothing"


def test_tetrahedralization_is_cached_beside_the_scene(world):
    directory, calls = world
    _scene(directory, "skel")
    _scene(directory, "skel")
    assert calls == [0.05]
    assert list((directory / ".skinsim_cache").glob("tets-*.npz"))


@pytest.mark.parametrize(
    "text,message",
    [
        (
            "[flesh]\nyoungs_modulu = 1e4\n",
            r"bad\.toml: unknown key 'flesh\.youngs_modulu' \(did you mean 'flesh\.youngs_modulus'\?\)",
        ),
        ("[flash]\ntau = 1\n", r"bad\.toml: unknown section 'flash' \(did you mean 'flesh'\?\)"),
        ("[flesh]\nyoungs_modulus = 'soft'\n", r"bad\.toml: flesh\.youngs_modulus: expected a number, got 'soft'"),
        ("[flesh]\nyoungs_modulus = -3.0\n", r"bad\.toml: flesh\.youngs_modulus: must be > 0"),
        (
            "[scene]\nintegrator = 'rk4'\n",
            r"bad\.toml: scene\.integrator: expected one of hybrid \| implicit \| midpoint \| explicit",
        ),
        ("[scene]\nframes = 2.5\n", r"bad\.toml: scene\.frames: expected an integer"),
        ("[scene\n", r"bad\.toml: not valid TOML"),
    ],
)
def test_bad_keys_and_values_name_file_and_key(tmp_path, text, message):
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(SceneFileError, match=message) as err:
        load_scene(tmp_path / "bad.toml")
    assert "\n" not in str(err.value)


def test_a_bad_path_names_file_and_key(world):
    directory, _ = world
    (directory / "bad.toml").write_text(
        '[input]\nsurface = "nope.obj"\nanimation = "static"\n[flesh]\nattach = "depth"\n'
    )
    case = load_scene(directory / "bad.toml")
    with pytest.raises(SceneFileError, match=r"bad\.toml: input\.surface: no file '.*nope\.obj'"):
        case.build()


def test_cli_errors_are_one_line_with_exit_status_2(world, capsys):
    directory, _ = world
    (directory / "bad.toml").write_text("[skin]\nk_nn = 1.0\n")
    assert main(["run", str(directory / "bad.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.toml: unknown key 'skin.k_nn' (did you mean 'skin.k_n'?)" in err


def test_template_lists_every_key_and_loads_to_the_defaults(tmp_path):
    text = template("body.obj", "static")
    for section, keys in SCHEMA.items():
        assert f"[{section}]" in text
        for key in keys:
            assert f"\n{key} = " in text
    (tmp_path / "t.toml").write_text(text)
    params = load_scene(tmp_path / "t.toml").Params()
    assert params.input_surface == "body.obj" and params.input_animation == "static"
    assert params.flesh_attach == "depth" and params.skin_k_n == SCHEMA["skin"]["k_n"].default


def test_template_command_writes_next_to_the_files_and_never_overwrites(tmp_path, capsys):
    (tmp_path / "me").mkdir()
    (tmp_path / "me" / "body.usda").write_text("#usda 1.0\n")
    assert main(["template", str(tmp_path / "me"), "--surface", str(tmp_path / "me" / "body.usda")]) == 0
    params = load_scene(tmp_path / "me" / "scene.toml").Params()
    assert params.input_surface == "body.usda" and params.input_animation == "usdskel"
    assert main(["template", str(tmp_path / "me")]) == 2
    assert "exists; not overwritten" in capsys.readouterr().err


def test_a_python_case_file_outside_the_package_runs(tmp_path):
    (tmp_path / "my_case.py").write_text(
        '"""My case: the skin-slide tutorial under another name."""\n'
        "from skinsim.cases.tutorial.skin_slide import Params, build  # noqa: F401\n"
    )
    out = tmp_path / "run"
    code = main(
        [
            "run",
            str(tmp_path / "my_case.py"),
            "--frames",
            "1",
            "--no-render",
            "--out",
            str(out),
            "--set",
            "resolution=coarse",
        ]
    )
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["case"] == "my_case" and report["frames_completed"] == 1


def test_a_missing_python_case_file_is_a_usage_error(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.py")]) == 2
    assert "no such file" in capsys.readouterr().err


def _sublayered(layer, input_path):
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths.append(str(layer))
    root.subLayerPaths.append(str(input_path))
    return Usd.Stage.Open(root)


@pytest.mark.parametrize("first_code", [0, 1001])
def test_usd_layer_over_the_input_has_the_input_time_codes_and_the_simulated_points(tmp_path, first_code):
    codes = list(range(first_code, first_code + 5))
    _write_usd_cache(tmp_path / "anim.usda", {"/World/Body": sphere_surface(0.1, 2)}, codes, shift=(0.0, 0.0, 0.004))
    (tmp_path / "skin_only.toml").write_text(
        '[scene]\nlayers = "skin"\n[input]\nsurface = "anim.usda"\nanimation = "cache"\n'
    )
    out = tmp_path / "run"
    assert main(["run", str(tmp_path / "skin_only.toml"), "--no-render", "--out", str(out)]) == 0
    layer = out / "skin_only_sim.usda"
    stage = _sublayered(layer, tmp_path / "anim.usda")
    assert stage.GetTimeCodesPerSecond() == 24.0
    points = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Body")).GetPointsAttr()
    assert [float(c) for c in points.GetTimeSamples()] == [float(c) for c in codes]
    simulated = {c: np.asarray(v) for c, v in _frames(out / "frames.usdc").items()}
    for k, code in enumerate(codes[1:], start=1):
        np.testing.assert_allclose(np.asarray(points.Get(code)).T, simulated[k], atol=1e-6)
    moved = np.asarray(points.Get(codes[-1]))[:, 2] - np.asarray(points.Get(codes[0]))[:, 2]
    assert abs(np.median(moved) - 0.016) < 2e-3  # the skin followed the cache
    layer_stage = Usd.Stage.Open(str(layer))
    assert layer_stage.GetPrimAtPath("/World/Body").GetSpecifier() == Sdf.SpecifierOver
    assert layer_stage.GetPrimAtPath("/World").GetSpecifier() == Sdf.SpecifierOver
    normals = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Body")).GetNormalsAttr()
    assert [float(c) for c in normals.GetTimeSamples()] == [float(c) for c in codes]
    extent = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Body")).GetExtentAttr().Get(codes[2]))
    np.testing.assert_allclose(
        extent, [np.asarray(points.Get(codes[2])).min(0), np.asarray(points.Get(codes[2])).max(0)]
    )


def _frames(path):
    from skinsim.io import read_usd_points

    # frame k (at code k) ends at t = (k + 1) / fps: the layer's k + 1-th code after the input's first
    return {int(c) + 1: x for c, x in read_usd_points(path, "/skinsim/skin").items()}


def test_obj_sequence_is_numbered_by_the_input_time_codes(tmp_path):
    _write_usd_cache(tmp_path / "anim.usda", {"/World/Body": sphere_surface(0.1, 2)}, [10, 11, 12, 13])
    (tmp_path / "s.toml").write_text(
        '[scene]\nlayers = "skin"\nformat = "obj"\n[input]\nsurface = "anim.usda"\nanimation = "cache"\n'
    )
    out = tmp_path / "run"
    assert main(["run", str(tmp_path / "s.toml"), "--no-render", "--out", str(out)]) == 0
    names = sorted(p.name for p in (out / "sequence").iterdir())
    assert names == [f"skin.{c:04d}.obj" for c in (10, 11, 12, 13)]


# --------------------------------------------------------------------------------------------------
# the tutorial's two paths, at a coarse size, with the real fTetWild


@pytest.mark.slow
@pytest.mark.parametrize("animation", ["usdskel", "cache"])
def test_tutorial_paths_from_the_files_to_a_usd_layer(tmp_path, animation):
    pytest.importorskip("pytetwild", reason="needs pytetwild (pip install 'skinsim[mesh]')")
    subprocess.run(
        [sys.executable, "-m", "skinsim.cases.tutorial.character_asset", str(tmp_path), "--resolution", "coarse"],
        check=True,
    )
    surface = "character.usda" if animation == "usdskel" else "character_cache.usda"
    assert (
        main(["template", str(tmp_path / "scene.toml"), "--surface", str(tmp_path / surface), "--animation", animation])
        == 0
    )
    text = (tmp_path / "scene.toml").read_text().replace("edge_length = 0.03", "edge_length = 0.05")
    (tmp_path / "scene.toml").write_text(text)
    out = tmp_path / "run"
    assert main(["run", str(tmp_path / "scene.toml"), "--frames", "2", "--no-render", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    quality = report["check"]["values"]["tetrahedralization"]
    assert quality["tets"] > 500 and quality["min_dihedral"] > 5.0 and quality["surface_distance"] < 0.01
    stage = _sublayered(out / "scene_sim.usda", tmp_path / surface)
    body = UsdGeom.Mesh(stage.GetPrimAtPath("/Character/Body"))
    assert [float(c) for c in body.GetPointsAttr().GetTimeSamples()] == [0.0, 1.0, 2.0]
    assert stage.GetPrimAtPath("/Character/Body_flesh").IsValid()
    if animation == "usdskel":  # the simulated points are shown, not skinned again
        cache = UsdSkel.Cache()
        root = UsdSkel.Root(stage.GetPrimAtPath("/Character"))
        cache.Populate(root, Usd.PrimDefaultPredicate)
        targets = [t for b in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate) for t in b.GetSkinningTargets()]
        assert not targets
