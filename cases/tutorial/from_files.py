"""From files: a scene built the way a user's is, from a tet mesh, a skin mesh and a cached animation on disk.

What it shows
    The file path of a real production hand-off. In ``workdir`` the case first writes, as another tool
    would, the three inputs a character TD brings: the flesh's tet mesh (``flesh.msh``, gmsh, through
    :func:`~skinsim.mesh.save_tet_mesh`), the skin's triangle mesh (``skin.obj``, the flesh surface
    split 1→4, through :func:`~skinsim.mesh.save_surface`) and the animation as one mesh file per frame
    (``anim.0000.vtu``, ``anim.0001.vtu``, …, written with meshio): a capsule-shaped limb that bends and
    twists fast, then holds. Then it forgets them and **loads them back**
    (:func:`~skinsim.mesh.load_tet_mesh`, :func:`~skinsim.mesh.load_surface`,
    :meth:`~skinsim.animation.MeshSequence.from_files`) and builds the scene (flesh then sliding skin)
    from what it read. With ``write_files=false`` it only loads, so ``--set workdir=DIR`` runs it on
    your own files named the same way.

    The loaders check what they read and name the file and frame at fault: a frame missing from the
    numbered sequence (every index from 0 to the highest present is expected), a frame whose node count
    or tet connectivity differs from the tet mesh, an unreadable or empty file, a bad ``cache_fps``.

The maths
    The cache is interpolated in time by C¹ cubic Hermite (Catmull-Rom) splines through the frames at
    ``t_k = k / cache_fps`` (zero velocity at the first and last frame, held after the last). Nodes
    within ``bone_radius`` of the limb's axis are kinematic (``x = x_anim``); every tet's rest state is
    retargeted toward the rotation-free animated shape (docs/design.md 2.4), biphasic flesh (2.2), and the
    skin tracks the flesh's simulated surface (2.5).

    The written motion, for a rest point at axial coordinate ``u = x + length/2`` (clamped at 0), with
    ``s(t)`` a quintic smoothstep from 0 to 1 over ``[0.1, 0.1 + motion_time]``: a twist
    ``ψ = twist · s · u / length`` about the axis, then a bend of curvature ``κ = bend · s / length`` in
    the x–y plane: ``(x, y) ↦ (x0 + sin(κu)/κ − y sin(κu), y cos(κu) + (1 − cos(κu))/κ)``.

Symbols
    ======================  ===================================================  ======
    ``workdir``             directory of the input files; ``""``: a new temporary directory
    ``write_files``         write the example inputs first (false: only load what is there)
    ``tet_mesh``            tet mesh file name in ``workdir``
    ``skin_mesh``           skin mesh file name in ``workdir``
    ``animation``           frame file pattern, ``*`` = the zero-padded frame number
    ``cache_fps``           frames per second of the cached animation            1/s
    ``cache_frames``        frames to write                                      1
    ``frames``, ``fps``     frames to simulate, simulation frames per second     1, 1/s
    ``resolution``          coarse | default | fine (capsule refinement)
    ``radius``, ``length``  the limb's radius and cylinder length                m
    ``bone_radius``         radius of the kinematic bone core                    m
    ``bend``, ``twist``     bend and twist over the limb's length                rad
    ``motion_time``         duration of the move                                 s
    ``youngs_modulus``, ``poisson_ratio``, ``stiffening``, ``stretch_threshold``  flesh (Pa, 1, 1, 1)
    ``tau``                 flesh rest-retargeting time constant                 s
    ``damping``             damping of the motion relative to the animation      1/s
    ``skin_youngs_modulus``, ``skin_thickness``  skin sheet                       Pa, m
    ``k_n``, ``k_t``, ``c_n``, ``c_t``  skin tracking per unit mass              1/s², 1/s
    ``skin_tau``            skin rest-metric retargeting time constant           s
    ``integrator``          hybrid | implicit | explicit
    ======================  ===================================================  ======
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from skinsim import materials as mat
from skinsim.animation import AnimationError, MeshSequence
from skinsim.integrators import IntegratorName
from skinsim.mesh import boundary_surface, capsule_tets, edges, load_surface, load_tet_mesh, save_surface, save_tet_mesh
from skinsim.model import FleshModel, SkinModel
from skinsim.simulate import Scene

from .flagship import subdivide

REFINE = {"coarse": 1, "default": 2, "fine": 3}


@dataclass(frozen=True)
class Params:
    workdir: str = ""
    write_files: bool = True
    tet_mesh: str = "flesh.msh"
    skin_mesh: str = "skin.obj"
    animation: str = "anim.*.vtu"
    cache_fps: float = 24.0
    cache_frames: int = 37
    frames: int = 36
    fps: float = 24.0
    resolution: Literal["coarse", "default", "fine"] = "default"
    radius: float = 0.05
    length: float = 0.3
    bone_radius: float = 0.015
    bend: float = 1.2
    twist: float = 0.8
    motion_time: float = 0.35
    youngs_modulus: float = 3.0e4
    poisson_ratio: float = 0.4
    density: float = 1000.0
    stiffening: float = 10.0
    stretch_threshold: float = mat.STRETCH_THRESHOLD
    tau: float = 0.0
    damping: float = 1.0
    skin_youngs_modulus: float = 3.0e4
    skin_thickness: float = 1.0e-3
    k_n: float = 1.0e7
    k_t: float = 1000.0
    c_n: float = 6.0e3
    c_t: float = 40.0
    skin_tau: float = 0.2
    integrator: IntegratorName = "hybrid"


# --------------------------------------------------------------------------------------------------
# the example inputs (what another tool would hand over)


def _smootherstep(s):
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def limb_pose(X: np.ndarray, t: float, p: Params) -> np.ndarray:
    """Positions (3, N) m of the rest points ``X`` (3, N) bent and twisted by the amount at ``t`` (s)."""
    s = float(_smootherstep((t - 0.1) / p.motion_time))
    x, y, z = X
    x0 = -p.length / 2
    u = np.maximum(x - x0, 0.0)
    psi = p.twist * s * u / p.length
    c, sn = np.cos(psi), np.sin(psi)
    y, z = c * y - sn * z, sn * y + c * z
    kappa = p.bend * s / p.length
    phi = kappa * u
    small = np.abs(phi) < 1e-8
    safe = np.where(small, 1.0, phi)
    sinc = np.where(small, 1.0 - phi**2 / 6.0, np.sin(safe) / safe)  # sin φ / φ
    versc = np.where(small, phi / 2.0, (1.0 - np.cos(safe)) / safe)  # (1 − cos φ) / φ
    return np.vstack(
        [np.where(x < x0, x, x0 + u * sinc - y * np.sin(phi)), np.where(x < x0, y, y * np.cos(phi) + u * versc), z]
    )


def frame_name(pattern: str, k: int) -> str:
    """File name of frame ``k``: the pattern's ``*`` replaced by ``k`` zero-padded to 4 digits."""
    if pattern.count("*") != 1:
        raise ValueError(f"animation: the pattern needs exactly one '*' for the frame number, got {pattern!r}")
    return pattern.replace("*", f"{k:04d}")


def write_inputs(directory, p: Params = Params()) -> dict:
    """Write the tet mesh, the skin mesh and the frame files into ``directory``; returns their paths."""
    import meshio

    if p.resolution not in REFINE:
        raise ValueError(f"resolution: expected one of {sorted(REFINE)}, got {p.resolution!r}")
    if int(p.cache_frames) < 2:
        raise ValueError(f"cache_frames: must be >= 2, got {p.cache_frames}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    mesh = capsule_tets(radius=p.radius, length=p.length, axis="x", refine=REFINE[p.resolution])
    tet_path, skin_path = directory / p.tet_mesh, directory / p.skin_mesh
    save_tet_mesh(mesh, tet_path)
    save_surface(subdivide(boundary_surface(mesh), 1), skin_path)
    frames = []
    for k in range(int(p.cache_frames)):
        path = directory / frame_name(p.animation, k)
        x = limb_pose(mesh.p, k / p.cache_fps, p)
        meshio.write(path, meshio.Mesh(x.T, [("tetra", mesh.t.T)]))
        frames.append(path)
    return {"tet_mesh": tet_path, "skin_mesh": skin_path, "frames": frames}


# --------------------------------------------------------------------------------------------------
# loading them back


def frame_paths(directory, pattern: str) -> list:
    """The frame files of ``pattern`` in ``directory``: every index from 0 to the highest present.

    A gap is not skipped: its path is listed, so the loader reports the missing frame by name.
    """
    directory = Path(directory)
    frame_name(pattern, 0)  # validates the pattern
    head, tail = pattern.split("*")
    number = re.compile(re.escape(head) + r"(\d+)" + re.escape(tail) + r"\Z")
    found = [int(m.group(1)) for m in (number.match(name) for name in os.listdir(directory)) if m]
    if not found:
        raise AnimationError(f"animation: no frame files matching {pattern!r} in {str(directory)!r}")
    return [directory / frame_name(pattern, k) for k in range(max(found) + 1)]


def load_inputs(directory, p: Params = Params()):
    """Read the tet mesh, the skin and the animation from ``directory``: ``(mesh, skin, animation)``.

    Errors name the file (and the frame): :class:`~skinsim.mesh.MeshError` from the mesh loaders,
    :class:`~skinsim.animation.AnimationError` from the sequence loader.
    """
    directory = Path(directory)
    tet_path = directory / p.tet_mesh
    mesh = load_tet_mesh(tet_path)
    skin = load_surface(directory / p.skin_mesh)
    animation = MeshSequence.from_files(
        frame_paths(directory, p.animation), fps=p.cache_fps, rest_mesh=tet_path, cell_types=("tetra",)
    )
    if animation.n_points != mesh.p.shape[1]:  # the tet loader dropped nodes no tet references
        raise AnimationError(
            f"animation: the frames have {animation.n_points} nodes, the tet mesh "
            f"{str(tet_path)!r} has {mesh.p.shape[1]} used by its tets"
        )
    return mesh, skin, animation


def build(params: Params = Params()) -> Scene:
    p = params
    if not (p.fps > 0 and math.isfinite(p.fps)):
        raise ValueError(f"fps: must be finite and > 0, got {p.fps}")
    directory = Path(p.workdir) if p.workdir else Path(tempfile.mkdtemp(prefix="skinsim_from_files_"))
    if p.write_files:
        write_inputs(directory, p)
    mesh, skin, animation = load_inputs(directory, p)

    X = mesh.p
    kinematic = (np.hypot(X[1], X[2]) <= p.bone_radius + 1e-9) & (np.abs(X[0]) <= p.length / 2 + 1e-9)
    if not kinematic.any():
        raise ValueError(
            f"bone_radius: no node of {str(directory / p.tet_mesh)!r} lies within "
            f"{p.bone_radius} m of the x axis; the limb needs a bone"
        )
    material = mat.Biphasic(
        youngs_modulus=p.youngs_modulus,
        poisson_ratio=p.poisson_ratio,
        density=p.density,
        stiffening=p.stiffening,
        stretch_threshold=p.stretch_threshold,
    )
    active = ~kinematic[mesh.t].all(axis=0)
    flesh = FleshModel(
        points=X,
        tets=mesh.t,
        materials=material,
        animation=animation,
        kinematic=kinematic,
        tau=p.tau,
        damping_alpha=p.damping,
        active=active,
    )
    boundary = boundary_surface(mesh)
    skin_material = mat.MembraneBiphasic(
        youngs_modulus=p.skin_youngs_modulus, poisson_ratio=0.3, thickness=p.skin_thickness, density=p.density
    )
    skin_model = SkinModel(
        points=skin.points,
        triangles=skin.triangles,
        materials=skin_material,
        target_triangles=boundary.triangles,
        target_rest=boundary.points,
        normal_stiffness=p.k_n,
        tangential_stiffness=p.k_t,
        normal_damping=p.c_n,
        tangential_damping=p.c_t,
        tau=p.skin_tau,
    )
    edge_list, _ = edges(skin.triangles)
    skin_edge = float(np.median(np.linalg.norm(skin.points[:, edge_list[0]] - skin.points[:, edge_list[1]], axis=0)))
    meta = {
        "view": "top",
        "zoom": 0.8,
        "workdir": str(directory),
        "skin_edge": skin_edge,
        "motion_end": 0.1 + p.motion_time,
    }
    return Scene(
        name="from_files",
        fps=p.fps,
        frames=int(p.frames),
        flesh=flesh,
        skin=skin_model,
        skin_target_nodes=boundary.node_map,
        integrator=p.integrator,
        params=p,
        meta=meta,
    )


def check(scene: Scene, frames) -> dict:
    """Physical invariants: no NaN, no inverted tet or flipped skin triangle, the bone follows the loaded
    animation exactly, the skin on the flesh within 5% of its edge, bounded stretch."""
    flesh_stats = [f.stats["flesh"] for f in frames]
    skin_stats = [f.stats["skin"] for f in frames]
    assert not any(s["nan"] for s in flesh_stats + skin_stats), "NaN in the flesh or the skin"
    min_J = min(s["min_J"] for s in flesh_stats)
    assert min_J > 0, f"a flesh tet inverted (min J = {min_J:.3g})"
    flipped = max(s["inverted_elements"] for s in skin_stats)
    assert flipped == 0, f"{flipped} skin triangles flipped against the flesh surface"
    stretch = max(s["max_stretch"] for s in flesh_stats)
    assert stretch < 2.0, f"flesh max stretch {stretch:.3f} >= 2"
    nodes = scene.flesh.kinematic_nodes
    error = 0.0
    for f in frames:
        if f.flesh is None:
            continue
        x_anim = f.flesh_control.x_anim if f.flesh_control is not None else scene.flesh.animation.positions(f.t)
        error = max(error, float(np.abs(f.flesh.x[:, nodes] - x_anim[:, nodes]).max()))
    tolerance = 1e-12 * scene.params.length
    assert error <= tolerance, f"the bone is {error:.3g} m off the loaded animation (> {tolerance:.3g} m)"
    edge = scene.meta["skin_edge"]
    offset = max(s["normal_offset_max"] for s in skin_stats)
    assert offset <= 0.05 * edge, f"skin off the flesh by {offset:.3g} m (> 5% of the skin edge {edge:.3g} m)"
    return {
        "min_J": min_J,
        "max_stretch": stretch,
        "attachment_error": error,
        "normal_offset_max": offset,
        "normal_offset_relative": offset / edge,
        "max_ballistic_energy": max(s["ballistic_energy"] for s in flesh_stats),
    }
