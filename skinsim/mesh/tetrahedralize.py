"""The flesh's tet mesh from the user's closed surface: fTetWild through ``pytetwild``, cached on disk.

:func:`tetrahedralize` meshes the inside of a closed (or nearly closed) triangle surface at a target
edge length with fTetWild (``pytetwild``, MPL-2.0; the optional extra ``skinsim[mesh]``), orients the
tets, and reports their quality in a :class:`TetQuality`: the count, the smallest dihedral angle, the
radius ratio ``3 r_in / r_circ`` (1 for a regular tet, 0 for a flat one) and the two-sided distance
between the tet mesh's surface and the input (vertex to surface, as a fraction of the bounding box's
diagonal). The result is cached under ``cache_dir`` in ``tets-<hash>.npz``, the hash over the
surface's points and triangles and the mesher's settings, so a rerun does not remesh.

A surface with a large hole has no inside; it is refused before meshing (:class:`MeshError` naming the
hole's length) rather than filled by the winding number into something the user did not draw.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import skfem

from .topology import boundary_surface
from .validation import MeshError, PathLike, orient_tets

__all__ = ["TetQuality", "tetrahedralize", "tet_quality", "MAX_HOLE"]

#: the longest total length of open (boundary) edges a surface may have, as a fraction of its
#: bounding box's diagonal, and still count as nearly closed
MAX_HOLE = 0.25

INSTALL_HINT = "tetrahedralizing a surface needs pytetwild: pip install 'skinsim[mesh]' (or pip install pytetwild)"


@dataclass(frozen=True)
class TetQuality:
    """What :func:`tetrahedralize` made and how good it is.

    Attributes:
        tets, nodes: counts.
        min_dihedral: the smallest dihedral angle over all tets, degrees.
        min_radius_ratio, mean_radius_ratio: ``3 r_in / r_circ`` (1 regular, 0 flat).
        surface_distance: two-sided largest vertex-to-surface distance between the tet mesh's surface
            and the input, as a fraction of the input's bounding-box diagonal.
        volume: m³.
        seconds: wall time of the mesher (0 when read from the cache).
        cached: the mesh came from the cache.
    """

    tets: int
    nodes: int
    min_dihedral: float
    min_radius_ratio: float
    mean_radius_ratio: float
    surface_distance: float
    volume: float
    seconds: float
    cached: bool

    def as_dict(self) -> dict:
        return asdict(self)


def _open_edge_length(points, triangles) -> float:
    """Total length (m) of the edges used by one triangle only."""
    counts: dict = {}
    for a, b, c in np.asarray(triangles).T:
        for e in ((a, b), (b, c), (c, a)):
            key = (min(e), max(e))
            counts[key] = counts.get(key, 0) + 1
    open_edges = np.array([k for k, n in counts.items() if n == 1], dtype=np.int64).reshape(-1, 2).T
    if open_edges.size == 0:
        return 0.0
    return float(np.linalg.norm(points[:, open_edges[0]] - points[:, open_edges[1]], axis=0).sum())


def tet_quality(points, tets):
    """Per-tet smallest dihedral angle (deg) and radius ratio ``3 r_in / r_circ``, each (E,)."""
    x = [np.asarray(points)[:, np.asarray(tets)[i]].T for i in range(4)]  # 4 × (E, 3)
    faces = [(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)]  # outward for a positive tet, opposite node i
    normals = []
    areas = []
    for a, b, c in faces:
        n = np.cross(x[b] - x[a], x[c] - x[a])
        area = np.linalg.norm(n, axis=1)
        normals.append(n / np.maximum(area, 1e-300)[:, None])
        areas.append(0.5 * area)
    dihedral = np.full(x[0].shape[0], np.inf)
    for i in range(4):
        for j in range(i + 1, 4):
            cos = np.clip(-np.einsum("ij,ij->i", normals[i], normals[j]), -1.0, 1.0)
            dihedral = np.minimum(dihedral, np.degrees(np.arccos(cos)))
    e1, e2, e3 = x[1] - x[0], x[2] - x[0], x[3] - x[0]
    volume = np.abs(np.einsum("ij,ij->i", e1, np.cross(e2, e3))) / 6.0
    r_in = 3.0 * volume / np.maximum(sum(areas), 1e-300)
    # circumradius: |a²(b×c) + b²(c×a) + c²(a×b)| / (12 V)
    num = (
        np.sum(e1 * e1, 1)[:, None] * np.cross(e2, e3)
        + np.sum(e2 * e2, 1)[:, None] * np.cross(e3, e1)
        + np.sum(e3 * e3, 1)[:, None] * np.cross(e1, e2)
    )
    r_circ = np.linalg.norm(num, axis=1) / np.maximum(12.0 * volume, 1e-300)
    return dihedral, 3.0 * r_in / np.maximum(r_circ, 1e-300)


def _surface_distance(points, triangles, mesh) -> float:
    from ..binding import bind_global

    boundary = boundary_surface(mesh)
    there = bind_global(boundary.points, points, triangles)
    back = bind_global(points, boundary.points, boundary.triangles)
    d1 = np.linalg.norm(there.points(points, triangles) - boundary.points, axis=0).max()
    d2 = np.linalg.norm(back.points(boundary.points, boundary.triangles) - points, axis=0).max()
    diagonal = float(np.linalg.norm(points.max(axis=1) - points.min(axis=1)))
    return float(max(d1, d2) / diagonal)


def _pytetwild(vertices, faces, edge_length, epsilon):
    try:
        import pytetwild
    except ImportError as err:
        raise ImportError(INSTALL_HINT) from err
    # fTetWild writes a scratch file (__tracked_surface.stl) into the working directory: run it in a
    # temporary one so the user's folder stays clean
    previous = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="skinsim_tetwild_") as scratch:
        os.chdir(scratch)
        try:
            return pytetwild.tetrahedralize(
                np.array(vertices, dtype=np.float64, order="C"),  # writable copies: the binding refuses
                np.array(faces, dtype=np.int32, order="C"),  # read-only arrays (a cache's rest pose is one)
                edge_length_abs=edge_length,
                epsilon=epsilon,
                num_threads=1,
                quiet=True,
            )
        finally:
            os.chdir(previous)


def _cache_key(points, triangles, edge_length, epsilon) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(points, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(triangles, dtype=np.int64).tobytes())
    h.update(f"fTetWild edge_length={edge_length!r} epsilon={epsilon!r} v1".encode())
    return h.hexdigest()[:20]


def tetrahedralize(
    points,
    triangles,
    edge_length: float,
    cache_dir: PathLike | None = None,
    epsilon: float = 1e-3,
    mesher: Callable | None = None,
    name: str = "the surface",
) -> tuple[skfem.MeshTet1, TetQuality]:
    """The tet mesh of the inside of a closed surface, and its quality.

    Args:
        points: the surface (3, S), m; triangles (3, T) int, outward or not (fTetWild does not care).
        edge_length: target tet edge length, m, > 0.
        cache_dir: where the result is cached (``tets-<hash>.npz``); ``None``: no cache.
        epsilon: fTetWild's envelope, the largest distance of the tet surface from the input, as a
            fraction of the bounding box's diagonal.
        mesher: ``mesher(vertices (S, 3), faces (T, 3), edge_length, epsilon) -> (nodes (N, 3), tets (E, 4))``;
            default fTetWild (``pytetwild``).
        name: what error messages call the surface (its file).

    Raises:
        MeshError: a surface with a hole (open edges longer in total than :data:`MAX_HOLE` of the
            bounding-box diagonal), a bad edge length, or a mesher that returns no tets.
        ImportError: pytetwild missing (with the install hint).
    """
    P = np.asarray(points, dtype=float)
    T = np.asarray(triangles, dtype=np.int64)
    if P.ndim != 2 or P.shape[0] != 3 or T.ndim != 2 or T.shape[0] != 3:
        raise MeshError(f"{name}: points must be (3, N) and triangles (3, T), got {P.shape} and {T.shape}")
    if not (np.isfinite(edge_length) and edge_length > 0):
        raise MeshError(f"{name}: edge_length must be finite and > 0 (m), got {edge_length}")
    diagonal = float(np.linalg.norm(P.max(axis=1) - P.min(axis=1)))
    hole = _open_edge_length(P, T)
    if hole > MAX_HOLE * diagonal:
        raise MeshError(
            f"{name}: the surface is open (its boundary edges are {hole:.4g} m long in total, "
            f"{hole / diagonal:.1%} of its bounding box's diagonal; at most {MAX_HOLE:.0%} is taken as nearly "
            "closed): a surface with a hole has no inside to fill with tets; close it first"
        )
    cache_path = None
    if cache_dir is not None:
        cache_path = Path(cache_dir) / f"tets-{_cache_key(P, T, float(edge_length), float(epsilon))}.npz"
    if cache_path is not None and cache_path.is_file():
        with np.load(cache_path) as data:
            nodes, tets = data["nodes"], data["tets"]
        seconds, cached = 0.0, True
    else:
        t0 = time.perf_counter()
        nodes, tets = (mesher or _pytetwild)(
            np.ascontiguousarray(P.T), np.ascontiguousarray(T.T), float(edge_length), float(epsilon)
        )
        seconds, cached = time.perf_counter() - t0, False
        nodes, tets = np.asarray(nodes, dtype=float).T, np.asarray(tets, dtype=np.int64).T
        if tets.size == 0:
            raise MeshError(f"{name}: the mesher made no tets (is the surface closed around a volume?)")
        used = np.unique(tets)
        remap = np.full(nodes.shape[1], -1, dtype=np.int64)
        remap[used] = np.arange(used.size)
        nodes, tets = nodes[:, used], remap[tets]
        if cache_path is not None:
            from ..atomic import atomic_write

            cache_path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(cache_path, lambda tmp: np.savez(tmp, nodes=nodes, tets=tets))
    tets, _ = orient_tets(nodes, tets)
    mesh = skfem.MeshTet(nodes, tets)
    dihedral, ratio = tet_quality(nodes, tets)
    e1, e2, e3 = (nodes[:, tets[i]] - nodes[:, tets[0]] for i in (1, 2, 3))
    volume = float(np.einsum("ij,ij->j", e1, np.cross(e2, e3, axis=0)).sum() / 6.0)
    quality = TetQuality(
        tets=int(tets.shape[1]),
        nodes=int(nodes.shape[1]),
        min_dihedral=float(dihedral.min()),
        min_radius_ratio=float(ratio.min()),
        mean_radius_ratio=float(ratio.mean()),
        surface_distance=_surface_distance(P, T, mesh),
        volume=volume,
        seconds=seconds,
        cached=cached,
    )
    return mesh, quality
