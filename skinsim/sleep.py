"""Sleeping regions of the flesh: parts that hold still relative to the animation stop being simulated.

The flesh's active tets are split once into regions (:func:`partition`: a k-means of the element
centroids, each cluster split into its connected parts). At every frame boundary (:class:`Sleep`),
a region whose free nodes stayed within ``tolerance`` of the animation (``|x − x_anim|``) and within
``velocity_tolerance`` of its velocity (``|v − v_anim|``) for ``frames`` frames in a row, while the
animation's acceleration at them stays below ``wake_acceleration``, falls asleep; during the next
frame its tets are inactive, exactly as an inactive region of an activity mask is
(``FleshModel(active=)``, docs/art_direction.md §4): not assembled, not in the step size, their nodes
on the animation. A sleeping region wakes when the animation's acceleration at its nodes over the
coming frame reaches ``wake_acceleration`` or when an awake neighbour (a region sharing a node)
is off the animation by ``wake_tolerance`` or more. A sleeping tet's rest is retargeted toward the
animation once per frame (one pass of ``model.retarget``), so it wakes with the rest the animation asks for.

Why per frame and not per substep: the models fix their active set when they are built (the
assembler, the rest state of the active tets), so the loop steps a model built for the frame's awake
set (``dataclasses.replace(model, active=...)``, a few kept) and swaps it at frame boundaries only.

Layer 4 (with the frame loop that calls it): imports the model and the state, never the loop.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .model import FleshModel
from .state import Control, State

__all__ = ["SleepSettings", "Sleep", "partition", "region_neighbours"]


@dataclass(frozen=True)
class SleepSettings:
    """When a flesh region sleeps and wakes (SI).

    Attributes
    ----------
    regions : int — k-means clusters of the active tets' centroids (each split into connected parts)
    tolerance : m — a region is quiet while ``|x − x_anim|`` at its free nodes stays below it
    velocity_tolerance : m/s — and ``|v − v_anim|`` too
    frames : int — quiet frames in a row before a region falls asleep
    wake_tolerance : m — an awake neighbour this far off the animation wakes a sleeping region
    wake_acceleration : m/s² — the animation's acceleration at a region's nodes over the coming frame
        that wakes it (and keeps an awake one from falling asleep)
    keep_models : int — models built for an awake set kept for reuse
    """

    regions: int = 32
    tolerance: float = 5e-4
    velocity_tolerance: float = 5e-3
    frames: int = 3
    wake_tolerance: float = 2e-3
    wake_acceleration: float = 0.5
    keep_models: int = 8

    def __post_init__(self):
        if int(self.regions) < 1:
            raise ValueError(f"sleep regions: must be >= 1, got {self.regions}")
        if int(self.frames) < 1:
            raise ValueError(f"sleep frames: must be >= 1, got {self.frames}")
        for name in ("tolerance", "velocity_tolerance", "wake_tolerance", "wake_acceleration"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"sleep {name}: must be finite and >= 0, got {value}")


def partition(points: np.ndarray, tets: np.ndarray, n_regions: int, iterations: int = 20) -> np.ndarray:
    """Regions of ``tets`` (4, E): a k-means of their centroids into ``n_regions`` clusters (seeded by
    farthest-point sampling from tet 0: deterministic), each cluster split into its connected parts
    (tets sharing a node). Returns the region of every tet, (E,) int, numbered 0..R−1."""
    centroids = points[:, tets].mean(axis=1).T  # (E, 3)
    E = centroids.shape[0]
    k = max(1, min(int(n_regions), E))
    centers = [centroids[0]]
    dist = np.linalg.norm(centroids - centers[0], axis=1)
    for _ in range(1, k):
        centers.append(centroids[int(np.argmax(dist))])
        dist = np.minimum(dist, np.linalg.norm(centroids - centers[-1], axis=1))
    C = np.array(centers)
    label = np.zeros(E, np.intp)
    for it in range(iterations):
        d2 = ((centroids[:, None, :] - C[None, :, :]) ** 2).sum(axis=2)
        new = np.argmin(d2, axis=1)
        if it and np.array_equal(new, label):
            break
        label = new
        for j in range(k):
            members = label == j
            if members.any():
                C[j] = centroids[members].mean(axis=0)
    # Connected parts: a bipartite graph of tets and (node, cluster) pairs.
    keys = tets.astype(np.int64) * k + label[None, :]
    _, pair = np.unique(keys.ravel(), return_inverse=True)
    n_pairs = int(pair.max()) + 1
    rows = np.tile(np.arange(E), tets.shape[0])  # the tet of each corner, in keys.ravel()'s order
    graph = sp.coo_matrix((np.ones(rows.size), (rows, E + pair)), shape=(E + n_pairs, E + n_pairs))
    _, component = connected_components(graph, directed=False)
    _, region = np.unique(component[:E], return_inverse=True)
    return region.astype(np.intp)


def region_neighbours(tets: np.ndarray, region: np.ndarray, n_nodes: int) -> sp.csr_matrix:
    """(R, R) bool: the regions that share a node (the diagonal excluded)."""
    R = int(region.max()) + 1
    corners = tets.ravel()
    owners = np.repeat(region[None, :], tets.shape[0], axis=0).ravel()
    M = sp.csr_matrix((np.ones(corners.size), (corners, owners)), shape=(n_nodes, R))
    M.data[:] = 1.0
    A = (M.T @ M).tocsr()
    A.setdiag(0)
    A.eliminate_zeros()
    return A.astype(bool)


class Sleep:
    """One run's sleeping regions of a flesh (a per-run workspace, like the frame loop's; the model
    keeps no state). :meth:`enter` before a frame's substeps gives the model to step (None: all
    asleep, then :meth:`follow` advances the state), :meth:`leave` after them restores the state to
    the whole flesh and decides the next frame."""

    def __init__(self, model: FleshModel, settings: SleepSettings, frame_dt: float):
        self.model, self.settings, self.frame_dt = model, settings, float(frame_dt)
        tets = model.tets[:, model.active]
        self.region = partition(model.points, tets, settings.regions)
        self.n_regions = int(self.region.max()) + 1
        self.neighbours = region_neighbours(tets, self.region, model.points.shape[1])
        self._tets = tets
        self._free_corner = model.free[tets]  # (4, E_active): corners a region's motion is measured at
        self.asleep = np.zeros(self.n_regions, bool)
        self.quiet = np.zeros(self.n_regions, np.intp)
        self._models: OrderedDict[bytes, FleshModel] = OrderedDict()
        self._rest: np.ndarray | None = None  # the whole flesh's rest while some region sleeps
        self._awake: np.ndarray | None = None  # active-tet ids stepped this frame

    # -- the frame's model -------------------------------------------------------------------------
    def asleep_elements(self) -> np.ndarray:
        """(E_active,) bool: the active tets asleep in the coming frame."""
        return self.asleep[self.region]

    def _model_for(self, asleep_elements: np.ndarray) -> FleshModel:
        key = np.packbits(self.asleep).tobytes()
        if key in self._models:
            self._models.move_to_end(key)
            return self._models[key]
        base = np.asarray(self.model.active, bool)  # the model's own mask (set by its __post_init__)
        active = base.copy()
        active[np.flatnonzero(base)[asleep_elements]] = False
        built = dataclasses.replace(self.model, active=active)
        self._models[key] = built
        while len(self._models) > max(1, int(self.settings.keep_models)):
            self._models.popitem(last=False)
        return built

    def enter(self, current: State, spare: State) -> FleshModel | None:
        """The model to step this frame: the flesh's own when every region is awake (the states
        untouched), else one without the sleeping tets, the states' rest cut to its tets; None when
        every region sleeps."""
        self._rest = self._awake = None
        if not self.asleep.any():
            return self.model
        asleep = self.asleep_elements()
        self._rest = current.rest
        if asleep.all():
            return None
        self._awake = np.flatnonzero(~asleep)
        current.rest = np.ascontiguousarray(self._rest[:, :, self._awake])
        spare.rest = current.rest.copy()
        return self._model_for(asleep)

    def follow(self, current: State, t_end: float) -> None:
        """Every region asleep: the whole flesh onto the animation at ``t_end``."""
        control = self.model.control(t_end)
        current.t = float(t_end)
        current.x = control.x_anim.copy()
        current.v = control.v_anim.copy()

    def leave(self, current: State, spare: State, control: Control) -> dict:
        """After the frame's substeps: the whole flesh's rest back in the states (the sleeping tets'
        retargeted toward the animation), then the next frame's sleepers decided. Returns the frame's
        record: the share of the active tets that slept through it, the regions asleep, woken, fallen
        asleep."""
        slept = self.asleep.copy()
        share = float(self.asleep_elements().mean()) if slept.any() else 0.0
        if self._rest is not None:
            rest = self._rest
            if self._awake is not None:
                rest[:, :, self._awake] = current.rest
            sleeping = self.asleep_elements()
            retargeted = self.model.retarget(rest, control, self.frame_dt, x=current.x)
            rest[:, :, sleeping] = retargeted[:, :, sleeping]
            current.rest = rest
            spare.rest = rest.copy()
        self._decide(current, control)
        return {
            "regions": self.n_regions,
            "asleep_share": share,
            "asleep_regions": int(slept.sum()),
            "woke": int((slept & ~self.asleep).sum()),
            "fell_asleep": int((~slept & self.asleep).sum()),
        }

    # -- the decision --------------------------------------------------------------------------------
    def _region_max(self, per_node: np.ndarray) -> np.ndarray:
        corner = np.where(self._free_corner, per_node[self._tets], 0.0).max(axis=0)
        out = np.zeros(self.n_regions)
        np.maximum.at(out, self.region, corner)
        return out

    def _acceleration(self, control: Control) -> np.ndarray:
        """Each region's largest animation acceleration over the coming frame (m/s², sampled at its
        start, middle and end)."""
        h = 0.5 * self.frame_dt
        v0 = control.v_anim
        worst = np.zeros(v0.shape[1])
        for i in (1, 2):
            v1 = self.model.animation.velocities(control.t + i * h)
            worst = np.maximum(worst, np.linalg.norm(v1 - v0, axis=0) / h)
            v0 = v1
        corner = worst[self._tets].max(axis=0)
        out = np.zeros(self.n_regions)
        np.maximum.at(out, self.region, corner)
        return out

    def _decide(self, current: State, control: Control) -> None:
        s = self.settings
        dx = self._region_max(np.linalg.norm(current.x - control.x_anim, axis=0))
        dv = self._region_max(np.linalg.norm(current.v - control.v_anim, axis=0))
        accelerating = self._acceleration(control) >= s.wake_acceleration
        awake = ~self.asleep
        restless = awake & (dx >= s.wake_tolerance)
        woken = self.asleep & (accelerating | (self.neighbours @ restless.astype(np.int64) > 0))
        quiet = awake & (dx < s.tolerance) & (dv < s.velocity_tolerance) & ~accelerating
        self.quiet = np.where(quiet, self.quiet + 1, 0)
        falls = awake & (self.quiet >= int(s.frames))
        self.asleep = (self.asleep & ~woken) | falls
        self.quiet[woken] = 0
