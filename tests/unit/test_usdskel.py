"""UsdSkel characters (skinsim.animation.usdskel) and the procedural tutorial asset that writes one."""

import numpy as np
import pytest

pytest.importorskip("pxr", reason="needs usd-core")

from pxr import Usd, UsdGeom, UsdSkel, Vt  # noqa: E402

from skinsim.animation import AnimationError  # noqa: E402
from skinsim.animation.usdskel import read_usdskel  # noqa: E402
from skinsim.cases.tutorial import character_asset  # noqa: E402


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    return character_asset.write_asset(tmp_path_factory.mktemp("character"), "coarse")


def test_asset_surface_is_closed_and_outward():
    points, triangles, _ = character_asset.body_surface("coarse")
    edges = np.sort(np.vstack([triangles[[0, 1]], triangles[[1, 2]], triangles[[2, 0]]]).T.reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)  # every edge shared by two triangles: closed
    x0, x1, x2 = (points[:, triangles[i]] for i in range(3))
    assert np.einsum("ij,ij->j", x0, np.cross(x1, x2, axis=0)).sum() > 0


def test_default_asset_has_five_to_ten_thousand_triangles():
    _, triangles, _ = character_asset.body_surface("default")
    assert 5000 <= triangles.shape[1] <= 10000


def test_reader_gives_the_skeleton_weights_and_time_codes(asset):
    character = read_usdskel(asset["usdskel"])
    assert character.joint_names == character_asset.JOINTS
    assert character.parents == character_asset.PARENTS
    np.testing.assert_array_equal(character.time_codes, np.arange(character_asset.FRAMES))
    assert character.time_codes_per_second == character_asset.FPS
    np.testing.assert_allclose(character.weights.sum(axis=0), 1.0, atol=1e-6)
    assert character.points.shape[1] == asset["points"]


def test_our_skinning_equals_usd_skinning_at_every_time_code(asset):
    character = read_usdskel(asset["usdskel"])
    rig = character.rig()
    stage = Usd.Stage.Open(str(asset["usdskel"]))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/Character"))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    skel = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(character_asset.SKELETON)))
    skinning = cache.GetSkinningQuery(stage.GetPrimAtPath(character_asset.BODY))
    rest = UsdGeom.Mesh(stage.GetPrimAtPath(character_asset.BODY)).GetPointsAttr().Get()
    worst, moved = 0.0, 0.0
    for code in character.time_codes:
        points = Vt.Vec3fArray(rest)
        assert skinning.ComputeSkinnedPoints(skel.ComputeSkinningTransforms(code), points, code)
        usd = np.asarray(points, dtype=float).T
        ours = rig.positions(code / character.time_codes_per_second)
        worst = max(worst, np.abs(usd - ours).max())
        moved = max(moved, np.abs(usd - character.points).max())
    assert moved > 0.05  # the character jumps
    assert worst < 1e-6  # float32 in the file


def test_the_cache_holds_the_skinned_surface(asset):
    character = read_usdskel(asset["usdskel"])
    rig = character.rig()
    stage = Usd.Stage.Open(str(asset["cache"]))
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(character_asset.BODY)).GetPointsAttr()
    assert list(attr.GetTimeSamples()) == list(character.time_codes)
    for code in (0, 17, 47):
        np.testing.assert_allclose(np.asarray(attr.Get(code)).T, rig.positions(code / 24.0), atol=1e-6)


def test_bone_distance_is_zero_on_the_bones_and_grows_off_them(asset):
    character = read_usdskel(asset["usdskel"])
    seg = character.segments()
    assert seg.shape == (len(character.joint_names) - 1, 2, 3)
    mid = 0.5 * (seg[:, 0] + seg[:, 1])
    np.testing.assert_allclose(character.bone_distance(mid.T), 0.0, atol=1e-12)
    off = mid + np.array([0.0, 0.05, 0.0])  # every bone lies in y = 0
    np.testing.assert_allclose(character.bone_distance(off.T), 0.05, atol=1e-12)


def test_reader_errors_name_the_file(tmp_path):
    with pytest.raises(AnimationError, match="does not exist"):
        read_usdskel(tmp_path / "missing.usda")
    stage = Usd.Stage.CreateNew(str(tmp_path / "plain.usda"))
    UsdGeom.Mesh.Define(stage, "/Body")
    stage.GetRootLayer().Save()
    with pytest.raises(AnimationError, match="plain.usda.*no UsdSkel.Root"):
        read_usdskel(tmp_path / "plain.usda")


def test_reader_refuses_a_named_mesh_that_is_not_skinned(asset):
    with pytest.raises(AnimationError, match="no skinned mesh '/Character/Nope'"):
        read_usdskel(asset["usdskel"], "/Character/Nope")
