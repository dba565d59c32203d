"""Character asset: a torso with an arm written as a UsdSkel asset and as a surface cache (no downloads).

What it is
    The files a character TD would hand over, made procedurally so the tutorial
    (docs/tutorials/your_character.md) and its tests need nothing from the network:

    - ``character.usda``: a ``UsdSkel.Root`` ``/Character`` holding the render surface ``/Character/Body``
      (a closed triangle ``UsdGeom.Mesh``, ~8k triangles at ``resolution='default'``), its skeleton
      ``/Character/Skel`` (joints ``root``, ``spine``, ``chest``, ``shoulder``, ``elbow`` and the arm's
      end joint ``hand``, as paths ``root/spine/...``; bind and rest transforms), the skinning weights
      (``skel:jointIndices``,
      ``skel:jointWeights``, two influences per point) and a jump-and-land ``UsdSkel.Animation``
      ``/Character/Skel/Anim`` at 24 fps, time codes 0…47;
    - ``character_cache.usda``: the same surface on the same prim path with the skinned points as time
      samples at the same codes (what a TD exports when the rig stays home).

    Run it as ``python -m skinsim.cases.tutorial.character_asset DIR [--resolution coarse]``.

The shape
    A tube swept along a centreline in the x–z plane (z up): a vertical torso of length ``0.42`` m, a
    quarter bend of radius ``0.1`` m at the shoulder and a horizontal arm of ``0.38`` m along +x, its
    radius passing smoothly from ``0.13`` m (torso) to ``0.065`` m (shoulder) and ``0.04`` m (hand),
    closed by hemispherical caps. Rings are spaced by their own circumference over the ring's vertex
    count, and the caps' rings have fewer vertices toward the poles, so the triangles stay close to
    equilateral and of one size (the skin's stable step is set by its smallest triangle). Weights
    blend along the centreline's arclength (:func:`~skinsim.animation.smooth_weights_along_axis`
    over ``s``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator

from skinsim.animation import Bone, Rig, smooth_weights_along_axis

TORSO, BEND, ARM = 0.42, 0.1, 0.38
FPS, FRAMES = 24.0, 48
JOINTS = (
    "root",
    "root/spine",
    "root/spine/chest",
    "root/spine/chest/shoulder",
    "root/spine/chest/shoulder/elbow",
    "root/spine/chest/shoulder/elbow/hand",
)
PARENTS = (None, 0, 1, 2, 3, 4)
#: joints that carry skinning weight (the hand is the arm's end joint: it only ends the forearm's bone)
WEIGHTED = 5
RING_VERTICES = {"coarse": 14, "default": 36, "fine": 64}
BODY, SKELETON, ANIMATION = "/Character/Body", "/Character/Skel", "/Character/Skel/Anim"


def _arclength_total() -> float:
    return TORSO + 0.5 * math.pi * BEND + ARM


def joint_arclengths() -> np.ndarray:
    """Arclength (m) along the centreline of each joint: root, spine, chest, shoulder, elbow, hand."""
    shoulder = TORSO + 0.5 * math.pi * BEND
    return np.array([0.0, 0.22, TORSO, shoulder, shoulder + 0.2, _arclength_total() - 0.03])


def centreline(s):
    """Centre ``(3, n)`` m, tangent and in-plane normal ``(3, n)`` at arclengths ``s`` (n,) m."""
    s = np.asarray(s, dtype=float)
    a = np.clip((s - TORSO) / BEND, 0.0, 0.5 * math.pi)
    after = np.maximum(s - TORSO - 0.5 * math.pi * BEND, 0.0)
    below = np.minimum(s, TORSO)
    base = 0.13
    c = np.vstack([BEND - BEND * np.cos(a) + after, np.zeros_like(s), base + below + BEND * np.sin(a)])
    tangent = np.vstack([np.sin(a), np.zeros_like(s), np.cos(a)])
    normal = np.vstack([np.cos(a), np.zeros_like(s), -np.sin(a)])
    return c, tangent, normal


def radius(s):
    """Tube radius (m) at arclength ``s`` (m): torso 0.13, shoulder 0.065, hand 0.04 (smooth)."""
    s = np.asarray(s, dtype=float)
    knots = [0.0, 0.22, TORSO, TORSO + 0.5 * math.pi * BEND, _arclength_total()]
    values = [0.13, 0.13, 0.065, 0.052, 0.04]
    return PchipInterpolator(knots, values)(np.clip(s, 0.0, _arclength_total()))


def _stitch(a, b):
    """Triangles between two closed rings ``(ids, angles)`` of any vertex counts (1 = a pole), both
    starting at angle 0: walk both in angle order, advancing the ring whose next vertex comes first."""
    (ia, aa), (ib, ab) = a, b
    na, nb = len(ia), len(ib)
    if nb == 1:
        return [(ia[i], ia[(i + 1) % na], ib[0]) for i in range(na)]
    if na == 1:
        return [(ia[0], ib[(j + 1) % nb], ib[j]) for j in range(nb)]
    tris, i, j = [], 0, 0
    while i < na or j < nb:
        next_a = aa[i + 1] if i + 1 < na else 2 * math.pi
        next_b = ab[j + 1] if j + 1 < nb else 2 * math.pi
        if j == nb or (i < na and next_a <= next_b):
            tris.append((ia[i % na], ia[(i + 1) % na], ib[j % nb]))
            i += 1
        else:
            tris.append((ia[i % na], ib[(j + 1) % nb], ib[j % nb]))
            j += 1
    return tris


def body_surface(resolution: str = "default"):
    """The closed render surface: points (3, N) m, triangles (3, T), arclength of each point (N,) m.

    Rings of ``n`` vertices along the tube; towards each pole the cap's rings keep their edges near
    the tube's by having fewer vertices (``n cos β``), so no triangle is much smaller than the rest.
    """
    if resolution not in RING_VERTICES:
        raise ValueError(f"resolution: expected one of {sorted(RING_VERTICES)}, got {resolution!r}")
    n = RING_VERTICES[resolution]
    total = _arclength_total()
    ring_s = [0.0]
    while ring_s[-1] < total:
        ring_s.append(ring_s[-1] + 2 * math.pi * float(radius(ring_s[-1])) / n * 0.87)
    ring_s = np.linspace(0.0, total, len(ring_s))
    binormal = np.array([0.0, 1.0, 0.0])
    c, tng, nrm = centreline(ring_s)
    r = radius(ring_s)
    rings = []  # (points (3, m), arclength)

    def ring(center, normal, rr, count):
        theta = 2 * math.pi * np.arange(count) / count
        around = np.cos(theta)[None] * normal[:, None] + np.sin(theta)[None] * binormal[:, None]
        return center[:, None] + rr * around

    n_cap = max(2, n // 4)
    beta = (0.5 * math.pi) * np.arange(1, n_cap) / n_cap
    counts = [max(6, int(round(n * math.cos(b)))) for b in beta]
    for b, m in reversed(list(zip(beta, counts, strict=True))):  # the bottom cap, from the pole up
        rings.append((ring(c[:, 0] - tng[:, 0] * r[0] * math.sin(b), nrm[:, 0], r[0] * math.cos(b), m), 0.0))
    rings.insert(0, ((c[:, 0] - tng[:, 0] * r[0])[:, None], 0.0))
    for k in range(ring_s.size):
        rings.append((ring(c[:, k], nrm[:, k], r[k], n), ring_s[k]))
    for b, m in zip(beta, counts, strict=True):
        rings.append((ring(c[:, -1] + tng[:, -1] * r[-1] * math.sin(b), nrm[:, -1], r[-1] * math.cos(b), m), total))
    rings.append(((c[:, -1] + tng[:, -1] * r[-1])[:, None], total))
    points = np.hstack([p for p, _ in rings])
    arc = np.concatenate([np.full(p.shape[1], a) for p, a in rings])
    starts = np.cumsum([0] + [p.shape[1] for p, _ in rings])
    indexed = [
        (np.arange(starts[k], starts[k + 1]), 2 * math.pi * np.arange(p.shape[1]) / p.shape[1])
        for k, (p, _) in enumerate(rings)
    ]
    tri = np.array([t for k in range(len(rings) - 1) for t in _stitch(indexed[k], indexed[k + 1])]).T
    x0, x1, x2 = (points[:, tri[i]] for i in range(3))
    volume = np.einsum("ij,ij->j", x0, np.cross(x1, x2, axis=0)).sum() / 6.0
    if volume < 0:
        tri = tri[[0, 2, 1]]
    return points, tri, arc


# --------------------------------------------------------------------------------------------------
# the skeleton and the jump


def _keys(pairs):
    t, v = np.array(pairs, dtype=float).T
    return PchipInterpolator(t, v)


#: the jump and land: root height (m) and the joints' rotations about +y (deg) at key times (s)
_ROOT_Z = _keys([(0, 0), (0.3, -0.05), (0.5, 0.0), (0.85, 0.22), (1.2, 0.0), (1.35, -0.07), (1.6, 0.01), (2.0, 0)])
_SPINE = _keys([(0, 0), (0.3, 8), (0.85, -5), (1.2, 0), (1.35, 10), (1.6, 0), (2.0, 0)])
_SHOULDER = _keys([(0, 0), (0.3, 10), (0.5, -30), (0.85, -60), (1.2, -20), (1.35, 15), (1.6, -5), (2.0, 0)])
_ELBOW = _keys([(0, 0), (0.5, -20), (0.85, -50), (1.2, -10), (1.35, 5), (2.0, 0)])


def _rot_y(degrees):
    a = math.radians(float(degrees))
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def joint_positions() -> np.ndarray:
    """World positions of the joints at the bind pose, (4, 3) m."""
    c, _, _ = centreline(joint_arclengths())
    return c.T


def joint_animation(times):
    """Local joint transforms at ``times`` (K,) s: rotations (K, J, 3, 3) and translations (K, J, 3) m."""
    world = joint_positions()
    J = len(JOINTS)
    local_t = np.array([world[0]] + [world[j] - world[PARENTS[j]] for j in range(1, J)])
    R = np.empty((len(times), J, 3, 3))
    T = np.broadcast_to(local_t, (len(times), J, 3)).copy()
    for k, t in enumerate(times):
        T[k, 0, 2] += float(_ROOT_Z(t))
        R[k] = [np.eye(3), _rot_y(_SPINE(t)), np.eye(3), _rot_y(_SHOULDER(t)), _rot_y(_ELBOW(t)), np.eye(3)]
    return R, T


def character_rig(points, arc) -> Rig:
    """The character's :class:`~skinsim.animation.Rig` over ``points`` (3, N) with arclengths ``arc``."""
    weights = smooth_weights_along_axis(np.vstack([arc, 0 * arc, 0 * arc]), joint_arclengths()[1:WEIGHTED], 0, 0.08)
    weights = np.vstack([weights, np.zeros((len(JOINTS) - WEIGHTED, arc.size))])
    times = np.arange(FRAMES) / FPS
    R, T = joint_animation(times)
    world = joint_positions()
    bones = [
        Bone(JOINTS[j], times, R[:, j], T[:, j], parent=PARENTS[j], bind_rotation=np.eye(3), bind_translation=world[j])
        for j in range(len(JOINTS))
    ]
    return Rig(bones, weights, points)


# --------------------------------------------------------------------------------------------------
# writing the files


def _matrix(R, p):
    from pxr import Gf

    M = np.eye(4)
    M[:3, :3], M[3, :3] = np.asarray(R).T, p  # Gf: row vectors, p' = p M
    return Gf.Matrix4d(M.tolist())


def _stage(path):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(FPS)
    stage.SetFramesPerSecond(FPS)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(FRAMES - 1)
    return stage


def _mesh(stage, points, triangles):
    from pxr import UsdGeom, Vt

    mesh = UsdGeom.Mesh.Define(stage, BODY)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * triangles.shape[1]))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(triangles.T.reshape(-1).tolist()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points.T, dtype=np.float32)))
    return mesh


def write_asset(directory, resolution: str = "default") -> dict:
    """Write ``character.usda`` (UsdSkel) and ``character_cache.usda`` (time samples) into ``directory``."""
    from pxr import Gf, UsdGeom, UsdSkel, Vt

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    points, triangles, arc = body_surface(resolution)
    rig = character_rig(points, arc)
    times = np.arange(FRAMES) / FPS
    R, T = joint_animation(times)
    world = joint_positions()

    skel_path = directory / "character.usda"
    stage = _stage(skel_path)
    root = UsdSkel.Root.Define(stage, "/Character")
    stage.SetDefaultPrim(root.GetPrim())
    skel = UsdSkel.Skeleton.Define(stage, SKELETON)
    skel.CreateJointsAttr(list(JOINTS))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([_matrix(np.eye(3), world[j]) for j in range(len(JOINTS))]))
    rest_local = [world[0]] + [world[j] - world[PARENTS[j]] for j in range(1, len(JOINTS))]
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([_matrix(np.eye(3), p) for p in rest_local]))
    anim = UsdSkel.Animation.Define(stage, ANIMATION)
    anim.CreateJointsAttr(list(JOINTS))
    translations, rotations, scales = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr(), anim.CreateScalesAttr()
    for k in range(FRAMES):
        joints = range(len(JOINTS))
        quats = [Gf.Quatf(_matrix(R[k, j], (0, 0, 0)).ExtractRotationQuat()) for j in joints]
        translations.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, T[k, j])) for j in joints]), k)
        rotations.Set(Vt.QuatfArray(quats), k)
        scales.Set(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * len(JOINTS)), k)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    mesh = _mesh(stage, points, triangles)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    order = np.argsort(-rig.weights, axis=0, kind="stable")[:2]  # two influences per point
    w = np.take_along_axis(rig.weights, order, axis=0)
    w = w / w.sum(axis=0)
    binding.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray(order.T.reshape(-1).tolist()))
    binding.CreateJointWeightsPrimvar(False, 2).Set(Vt.FloatArray(w.T.reshape(-1).tolist()))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    UsdGeom.Boundable(mesh).CreateExtentAttr(UsdGeom.Boundable.ComputeExtentFromPlugins(mesh, 0))
    stage.GetRootLayer().Save()

    cache_path = directory / "character_cache.usda"
    stage = _stage(cache_path)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/Character").GetPrim())
    mesh = _mesh(stage, points, triangles)
    two = Rig(rig.bones, _two_influences(rig.weights), points)
    points_attr, extent = mesh.GetPointsAttr(), mesh.CreateExtentAttr()
    for k in range(FRAMES):
        x = np.ascontiguousarray(two.positions(times[k]).T, dtype=np.float32)
        points_attr.Set(Vt.Vec3fArray.FromNumpy(x), k)
        extent.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, x.min(0))), Gf.Vec3f(*map(float, x.max(0)))]), k)
    stage.GetRootLayer().Save()
    return {"usdskel": skel_path, "cache": cache_path, "triangles": triangles.shape[1], "points": points.shape[1]}


def _two_influences(W):
    """The weights as written to USD: the two largest per point, renormalised (J, N)."""
    order = np.argsort(-W, axis=0, kind="stable")[:2]
    w = np.take_along_axis(W, order, axis=0)
    out = np.zeros_like(W)
    np.put_along_axis(out, order, w / w.sum(axis=0), axis=0)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m skinsim.cases.tutorial.character_asset", description=__doc__.splitlines()[0]
    )
    parser.add_argument("directory", help="where to write character.usda and character_cache.usda")
    parser.add_argument("--resolution", choices=sorted(RING_VERTICES), default="default")
    args = parser.parse_args(argv)
    out = write_asset(args.directory, args.resolution)
    print(
        f"{out['usdskel']} (UsdSkel) and {out['cache']} (surface cache): {out['triangles']} triangles, "
        f"{out['points']} points, {FRAMES} frames at {FPS:g} fps"
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
