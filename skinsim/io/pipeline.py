"""Outputs a pipeline reads: a USD layer that overrides the input's prims, and OBJ/PLY sequences.

:func:`write_over_layer` writes the simulated meshes as a layer meant to be sublayered over the
input stage: an ``over`` on each input prim path (the prim keeps its topology, materials and
everything else from the input; the layer only adds time samples of ``points``, ``extent`` and
vertex ``normals``), at the time codes given (the input's), with the input's ``timeCodesPerSecond``
and ``framesPerSecond`` (a sublayer with other rates would be retimed by USD), up axis and units. A
prim skinned by UsdSkel in the input has its ``skel:skeleton`` binding cleared by the layer, so a
viewer shows the simulated points instead of skinning them a second time. A mesh the input lacks
(the flesh surface) is defined (``def Mesh``) with its topology.

:func:`write_mesh_sequence` writes one mesh file per sample (``stem.NNNN.obj`` / ``.ply``, NNNN the
time code) through meshio, for tools without USD.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import PathLike, atomic_write
from .usd import _pxr

__all__ = ["LayerMesh", "write_over_layer", "write_mesh_sequence"]


@dataclass
class LayerMesh:
    """One mesh of an output layer.

    Attributes:
        prim_path: where it goes (the input's prim path for an override).
        triangles: (3, T) int, for the normals (and the topology of a new prim).
        samples: ``{time code: positions (3, N) m}``.
        define: ``True`` for a prim the input does not have (written with ``def`` and its topology),
            ``False`` for an ``over`` of an input prim.
    """

    prim_path: str
    triangles: np.ndarray
    samples: Mapping[float, np.ndarray] = field(default_factory=dict)
    define: bool = False


def _stage_metadata(input_path: PathLike | None, time_codes_per_second: float | None):
    Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
    if input_path is None:  # nothing to sublayer over: a stage of its own
        rate = 24.0 if time_codes_per_second is None else float(time_codes_per_second)
        return {"tcps": rate, "fps": rate, "up": UsdGeom.Tokens.z, "meters": 1.0, "default_prim": "", "prims": set()}
    stage = Usd.Stage.Open(os.fspath(input_path))
    return {
        "tcps": stage.GetTimeCodesPerSecond(),
        "fps": stage.GetFramesPerSecond(),
        "up": UsdGeom.GetStageUpAxis(stage),
        "meters": UsdGeom.GetStageMetersPerUnit(stage),
        "default_prim": stage.GetDefaultPrim().GetName() if stage.GetDefaultPrim() else "",
        "prims": {str(p.GetPath()) for p in stage.Traverse()},
    }


def write_over_layer(
    path: PathLike,
    input_path: PathLike | None,
    meshes: Sequence[LayerMesh],
    time_codes_per_second: float | None = None,
) -> Path:
    """Write ``meshes`` as a layer over the USD stage ``input_path``; returns ``path`` (.usda/.usdc).

    The time codes are the samples' keys, unchanged; the rates are the input's (``input_path=None``:
    a stand-alone stage at ``time_codes_per_second``, z up, every mesh defined). Raises ``ValueError``
    naming an ``over`` prim the input does not have, or a mesh whose point count changes.
    """
    Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
    from pxr import UsdSkel

    from ..binding import vertex_normals

    meta = _stage_metadata(input_path, time_codes_per_second)
    stage = Usd.Stage.CreateInMemory()
    stage.SetTimeCodesPerSecond(meta["tcps"])
    stage.SetFramesPerSecond(meta["fps"])
    UsdGeom.SetStageUpAxis(stage, meta["up"])
    UsdGeom.SetStageMetersPerUnit(stage, meta["meters"])
    codes: list[float] = []
    for mesh in meshes:
        if not mesh.define and mesh.prim_path not in meta["prims"]:
            raise ValueError(f"{input_path}: no prim {mesh.prim_path!r} to override")
        triangles = np.asarray(mesh.triangles, dtype=np.int64)
        if mesh.define:  # a def of its own under overs of its ancestors (Define would def them over the input)
            spec = Sdf.CreatePrimInLayer(stage.GetRootLayer(), mesh.prim_path)
            spec.specifier, spec.typeName = Sdf.SpecifierDef, "Mesh"
            geom = UsdGeom.Mesh(stage.GetPrimAtPath(mesh.prim_path))
            geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            geom.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
            geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(triangles.shape[1], 3, dtype=np.int32)))
            geom.CreateFaceVertexIndicesAttr(
                Vt.IntArray.FromNumpy(np.ascontiguousarray(triangles.T, dtype=np.int32).reshape(-1))
            )
        else:
            geom = UsdGeom.Mesh(stage.OverridePrim(mesh.prim_path))
            UsdSkel.BindingAPI(geom.GetPrim()).CreateSkeletonRel().SetTargets([])  # show these points, unskinned
        points_attr = geom.CreatePointsAttr()
        extent_attr = geom.CreateExtentAttr()
        normals_attr = geom.CreateNormalsAttr()
        geom.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        n_points = None
        for code in sorted(mesh.samples):
            x = np.asarray(mesh.samples[code], dtype=float)
            if n_points is not None and x.shape[1] != n_points:
                raise ValueError(f"{mesh.prim_path}: {x.shape[1]} points at time code {code:g}, {n_points} before")
            n_points = x.shape[1]
            points_attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(x.T, dtype=np.float32)), code)
            extent_attr.Set(Vt.Vec3fArray.FromNumpy(np.array([x.min(axis=1), x.max(axis=1)], dtype=np.float32)), code)
            normals = vertex_normals(x, triangles)
            normals_attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(normals.T, dtype=np.float32)), code)
            codes.append(float(code))
    if codes:
        stage.SetStartTimeCode(min(codes))
        stage.SetEndTimeCode(max(codes))
    layer = stage.GetRootLayer()
    if meta["default_prim"]:
        layer.defaultPrim = meta["default_prim"]

    def export(tmp: Path) -> None:
        if not layer.Export(os.fspath(tmp)):
            raise OSError(f"exporting the layer to {tmp} failed")

    return atomic_write(Path(path), export)


def write_mesh_sequence(directory: PathLike, stem: str, triangles, samples: Mapping[float, np.ndarray], ext: str):
    """One ``stem.NNNN.<ext>`` per sample (NNNN the time code, rounded) in ``directory``; returns the paths."""
    import meshio

    if ext not in ("obj", "ply"):
        raise ValueError(f"mesh sequence: ext must be 'obj' or 'ply', got {ext!r}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    cells = [("triangle", np.asarray(triangles, dtype=np.int64).T)]
    paths = []
    for code in sorted(samples):
        path = directory / f"{stem}.{int(round(code)):04d}.{ext}"
        mesh = meshio.Mesh(np.asarray(samples[code], dtype=float).T, cells)

        def write(tmp: Path, mesh=mesh) -> None:
            meshio.write(os.fspath(tmp), mesh)

        atomic_write(path, write)
        paths.append(path)
    return paths
