"""A character read from UsdSkel: its surface, skeleton, bind pose, joint animation and skinning weights.

:func:`read_usdskel` reads, with usd-core's ``UsdSkel`` queries (the same the renderers use), the
skinned ``UsdGeom.Mesh`` of a ``UsdSkel.Root`` and its skeleton into a :class:`SkelCharacter`: the
bind-pose surface (``geomBindTransform`` applied), the joints' world bind transforms, their local
transforms at every time sample of the animation and the per-point weights in the skeleton's joint
order. :meth:`SkelCharacter.rig` turns it into the library's :class:`~skinsim.animation.Rig` (linear
blend skinning, ``x = Σ_j w_j (A_j(t) X + c_j(t))`` with ``A_j = R_j(t) R_j,bindᵀ``, exactly USD's
``ComputeSkinnedPoints``) over the surface or over any other points given their weights (the tet nodes,
with :func:`~skinsim.animation.harmonic.harmonic_weights`). :meth:`SkelCharacter.bone_distance` gives
each point's distance to the bones (parent-to-child joint segments at the bind pose), for the
kinematic attachments of the flesh.

Times are the time codes divided by the stage's ``timeCodesPerSecond``; the codes are kept
(:attr:`SkelCharacter.time_codes`) so the outputs can be written at the input's codes. Joint scales must
be 1 (a scaled joint is refused) and the skeleton prim's own transform is taken as the identity.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .base import AnimationError
from .rig import Bone, Rig
from .sequence import triangulate_polygons

__all__ = ["SkelCharacter", "read_usdskel"]

_SCALE_TOL = 1e-4


@dataclass(frozen=True)
class SkelCharacter:
    """What a UsdSkel asset holds for one skinned mesh (see :func:`read_usdskel`).

    Attributes:
        path: the USD file.
        mesh_path, skeleton_path: prim paths of the skinned mesh and of its skeleton.
        points: the surface at the bind pose, (3, S) m (``geomBindTransform`` applied).
        triangles: (3, T) int (polygons fan-triangulated).
        joint_names: the skeleton's joint paths, (J,) str.
        parents: parent index of each joint (``None`` for a root).
        bind_rotations, bind_translations: world bind transforms, (J, 3, 3) and (J, 3) m.
        time_codes: the animation's time codes (K,); ``times`` = codes / ``time_codes_per_second`` (s).
        rotations, translations: local joint transforms at each code, (K, J, 3, 3) and (K, J, 3) m.
        weights: skinning weights of the surface points, (J, S), summing to 1.
        time_codes_per_second, frames_per_second: the stage's.
    """

    path: str
    mesh_path: str
    skeleton_path: str
    points: np.ndarray
    triangles: np.ndarray
    joint_names: tuple
    parents: tuple
    bind_rotations: np.ndarray
    bind_translations: np.ndarray
    time_codes: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    weights: np.ndarray
    time_codes_per_second: float
    frames_per_second: float

    @property
    def times(self) -> np.ndarray:
        """Key times (K,) s."""
        return self.time_codes / self.time_codes_per_second

    def bones(self) -> list[Bone]:
        """One :class:`~skinsim.animation.Bone` per joint, keyed at :attr:`times`, bind pose as authored."""
        times = self.times
        return [
            Bone(
                name,
                times,
                self.rotations[:, j],
                self.translations[:, j],
                parent=self.parents[j],
                bind_rotation=self.bind_rotations[j],
                bind_translation=self.bind_translations[j],
            )
            for j, name in enumerate(self.joint_names)
        ]

    def rig(self, points=None, weights=None) -> Rig:
        """The LBS :class:`~skinsim.animation.Rig` of ``points`` (3, N) with ``weights`` (J, N); default the surface."""
        points = self.points if points is None else points
        weights = self.weights if weights is None else weights
        return Rig(self.bones(), weights, points)

    def segments(self) -> np.ndarray:
        """The bones as segments from each parent joint to its child at the bind pose, (B, 2, 3) m."""
        pairs = [(p, j) for j, p in enumerate(self.parents) if p is not None]
        return np.array([[self.bind_translations[p], self.bind_translations[j]] for p, j in pairs]).reshape(-1, 2, 3)

    def bone_distance(self, points) -> np.ndarray:
        """Distance (m) of each point (3, N) to the nearest bone segment at the bind pose, (N,)."""
        X = np.asarray(points, dtype=float).T
        seg = self.segments()
        if seg.shape[0] == 0:  # one joint: the distance to it
            return np.linalg.norm(X - self.bind_translations[0], axis=1)
        best = np.full(X.shape[0], np.inf)
        for a, b in seg:
            ab = b - a
            s = np.clip((X - a) @ ab / max(float(ab @ ab), 1e-300), 0.0, 1.0)
            best = np.minimum(best, np.linalg.norm(X - (a + s[:, None] * ab), axis=1))
        return best


def _matrices(values) -> tuple[np.ndarray, np.ndarray]:
    """Gf matrices (row vectors, ``p' = p M``) as column-vector rotations (n, 3, 3) and translations (n, 3)."""
    M = np.array([np.array(m) for m in values], dtype=float).reshape(-1, 4, 4)
    return np.swapaxes(M[:, :3, :3], 1, 2), M[:, 3, :3].copy()


def read_usdskel(path: str | os.PathLike, mesh_path: str | None = None) -> SkelCharacter:
    """Read the skinned mesh ``mesh_path`` (default: the first skinned mesh found) of a UsdSkel asset.

    Needs usd-core. Raises :class:`~skinsim.animation.AnimationError` naming the file and the prim: no
    file, no ``SkelRoot``, no skinned mesh (or not the named one), no joint influences, a joint with a
    scale, weights that do not sum to 1.
    """
    try:
        from pxr import Usd, UsdGeom, UsdSkel
    except ImportError as err:
        raise ImportError("read_usdskel needs usd-core: pip install usd-core") from err
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise AnimationError(f"read_usdskel: file {path!r} does not exist")
    stage = Usd.Stage.Open(path)
    cache = UsdSkel.Cache()
    found = []
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.Root):
            root = UsdSkel.Root(prim)
            cache.Populate(root, Usd.PrimDefaultPredicate)
            for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
                for target in binding.GetSkinningTargets():
                    if target.GetPrim().IsA(UsdGeom.Mesh):
                        found.append((binding.GetSkeleton(), target))
    if not found:
        raise AnimationError(f"read_usdskel: {path!r} has no UsdSkel.Root with a skinned UsdGeom.Mesh")
    if mesh_path is not None:
        found = [f for f in found if str(f[1].GetPrim().GetPath()) == mesh_path]
        if not found:
            raise AnimationError(f"read_usdskel: {path!r} has no skinned mesh {mesh_path!r}")
    skeleton, skinning = found[0]
    prim = skinning.GetPrim()
    where = f"{path!r} {prim.GetPath()}"
    skel_query = cache.GetSkelQuery(skeleton)
    joints = [str(j) for j in skel_query.GetJointOrder()]
    topology = skel_query.GetTopology()
    parents = tuple(None if topology.GetParent(j) < 0 else int(topology.GetParent(j)) for j in range(len(joints)))
    bind_R, bind_p = _matrices(skel_query.GetJointWorldBindTransforms())

    mesh = UsdGeom.Mesh(prim)
    points = np.asarray(mesh.GetPointsAttr().Get(Usd.TimeCode.Default()) or mesh.GetPointsAttr().Get(), dtype=float)
    if points.size == 0:
        raise AnimationError(f"{where}: the mesh has no points")
    geom_R, geom_p = _matrices([skinning.GetGeomBindTransform(Usd.TimeCode.Default())])
    points = points @ geom_R[0].T + geom_p[0]
    triangles = triangulate_polygons(mesh.GetFaceVertexCountsAttr().Get(), mesh.GetFaceVertexIndicesAttr().Get(), where)

    if not skinning.HasJointInfluences():
        raise AnimationError(f"{where}: no skel:jointIndices / skel:jointWeights")
    indices, values = skinning.ComputeJointInfluences(Usd.TimeCode.Default())
    per_point = skinning.GetNumInfluencesPerComponent()
    indices = np.asarray(indices, dtype=np.int64).reshape(-1, per_point)
    values = np.asarray(values, dtype=float).reshape(-1, per_point)
    if indices.shape[0] == 1:  # constant interpolation: one set for the whole mesh
        indices, values = np.repeat(indices, len(points), 0), np.repeat(values, len(points), 0)
    if indices.shape[0] != len(points):
        raise AnimationError(f"{where}: {indices.shape[0]} influence sets for {len(points)} points")
    order = skinning.GetJointOrder()
    if order:  # the mesh's own joint order: map to the skeleton's
        index = {name: j for j, name in enumerate(joints)}
        missing = [str(n) for n in order if str(n) not in index]
        if missing:
            raise AnimationError(f"{where}: skel:joints names joints the skeleton lacks: {missing[:5]}")
        indices = np.array([index[str(n)] for n in order])[indices]
    weights = np.zeros((len(joints), len(points)))
    np.add.at(weights, (indices.T, np.broadcast_to(np.arange(len(points)), indices.T.shape)), values.T)
    sums = weights.sum(axis=0)
    if np.any(sums <= 0):
        raise AnimationError(f"{where}: {int((sums <= 0).sum())} points have no joint weight")
    weights /= sums  # USD normalises the weights it skins with

    anim = skel_query.GetAnimQuery()
    codes = list(anim.GetJointTransformTimeSamples()) if anim else []
    if not codes:
        codes = [stage.GetStartTimeCode()]
    rotations = np.empty((len(codes), len(joints), 3, 3))
    translations = np.empty((len(codes), len(joints), 3))
    for k, code in enumerate(codes):
        M = np.array([np.array(m) for m in skel_query.ComputeJointLocalTransforms(Usd.TimeCode(code))], dtype=float)
        scale = np.linalg.norm(M[:, :3, :3], axis=2)
        if np.abs(scale - 1.0).max() > _SCALE_TOL:
            j = int(np.argmax(np.abs(scale - 1.0).max(axis=1)))
            raise AnimationError(f"{where}: joint {joints[j]!r} is scaled at time code {code:g}; scales must be 1")
        rotations[k], translations[k] = _matrices(M)
    # float quaternions: re-orthonormalise so the bones' rotation check (1e-6) holds
    U, _, Vt = np.linalg.svd(rotations)
    rotations = U @ Vt
    U, _, Vt = np.linalg.svd(bind_R)
    bind_R = U @ Vt
    return SkelCharacter(
        path=path,
        mesh_path=str(prim.GetPath()),
        skeleton_path=str(skeleton.GetPrim().GetPath()),
        points=points.T.copy(),
        triangles=triangles,
        joint_names=tuple(joints),
        parents=parents,
        bind_rotations=bind_R,
        bind_translations=bind_p,
        time_codes=np.asarray(codes, dtype=float),
        rotations=rotations,
        translations=translations,
        weights=weights,
        time_codes_per_second=float(stage.GetTimeCodesPerSecond()),
        frames_per_second=float(stage.GetFramesPerSecond()),
    )
