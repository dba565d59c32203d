"""State and Control: what changes during a run, and what drives it.

A ``State`` is everything a restart needs for one layer (flesh or skin): time, positions, velocities,
the per-element rest matrices (retargeted every substep) and, for the skin, its bindings. Integrators
read ``state_in`` and write ``state_out``; the frame loop swaps the two. A ``Control`` is what the
animation prescribes at the end of a substep. Nothing here knows about meshes or materials.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .atomic import atomic_write
from .binding import Binding


@dataclass
class State:
    """The changing state of one layer.

    Attributes
    ----------
    t : float
        Time, s.
    x : ndarray (3, N)
        Node positions, m.
    v : ndarray (3, N)
        Node velocities, m/s.
    rest : ndarray (d, d, E)
        Per-element rest matrices ``Dm`` (3×3 for tets; 2×2 in a local frame for triangles), m.
    binding : Binding or None
        Skin only: each vertex's current closest point on the target (triangle id, barycentrics).
    """

    t: float
    x: np.ndarray
    v: np.ndarray
    rest: np.ndarray
    binding: Binding | None = None

    def copy(self) -> State:
        return State(
            t=float(self.t),
            x=self.x.copy(),
            v=self.v.copy(),
            rest=self.rest.copy(),
            binding=None if self.binding is None else Binding(self.binding.triangle.copy(), self.binding.bary.copy()),
        )

    def assign(self, other: State) -> None:
        """Copy ``other`` into this state's arrays (no reallocation when the shapes agree)."""
        self.t = float(other.t)
        for name in ("x", "v", "rest"):
            dst, src = getattr(self, name), getattr(other, name)
            if dst.shape == src.shape:
                dst[...] = src
            else:
                setattr(self, name, src.copy())
        if other.binding is None:
            self.binding = None
        else:
            self.binding = Binding(other.binding.triangle.copy(), other.binding.bary.copy())

    # -- checkpoints ---------------------------------------------------------------------------
    def arrays(self, prefix: str = "") -> dict:
        out = {prefix + "t": np.array(self.t), prefix + "x": self.x, prefix + "v": self.v, prefix + "rest": self.rest}
        if self.binding is not None:
            out[prefix + "binding_triangle"] = self.binding.triangle
            out[prefix + "binding_bary"] = self.binding.bary
        return out

    @classmethod
    def from_arrays(cls, data, prefix: str = "") -> State:
        binding = None
        if prefix + "binding_triangle" in data:
            binding = Binding(np.asarray(data[prefix + "binding_triangle"]), np.asarray(data[prefix + "binding_bary"]))
        return cls(
            t=float(data[prefix + "t"]),
            x=np.array(data[prefix + "x"]),
            v=np.array(data[prefix + "v"]),
            rest=np.array(data[prefix + "rest"]),
            binding=binding,
        )


@dataclass
class Control:
    """What the animation prescribes at time ``t`` (the end of a substep).

    Attributes
    ----------
    t : float
        Time, s.
    x_anim, v_anim : ndarray (3, N)
        Animated positions (m) and velocities (m/s) of the layer's nodes (flesh: from the rig or cache;
        skin: the animated positions of the skin vertices, used for inactive regions and the post edit).
    target_points, target_velocities : ndarray (3, M) or None
        Skin only: the target surface (the flesh's simulated surface, or an animated surface) at ``t``.
    """

    t: float
    x_anim: np.ndarray
    v_anim: np.ndarray
    target_points: np.ndarray | None = None
    target_velocities: np.ndarray | None = None


def save_checkpoint(path: str | os.PathLike, previous: str | os.PathLike | None = None, **states: State) -> None:
    """Write the named states to an ``.npz`` checkpoint atomically (temp file, then rename).

    With ``previous``, an existing checkpoint at ``path`` is first renamed to ``previous`` (the
    generation before, to fall back to when the newest is damaged): a kill between the two renames
    leaves ``previous`` whole and no ``path``.
    """
    path = os.fspath(path)
    if previous is not None and os.path.exists(path):
        os.replace(path, os.fspath(previous))
    arrays = {}
    for name, state in states.items():
        if state is not None:
            arrays.update(state.arrays(prefix=name + "/"))

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    atomic_write(path, write)


def load_checkpoint(path: str | os.PathLike) -> dict[str, State]:
    """Read a checkpoint written by :func:`save_checkpoint` → ``{name: State}``."""
    with np.load(os.fspath(path)) as data:
        names = sorted({key.split("/", 1)[0] for key in data.files})
        return {name: State.from_arrays(data, prefix=name + "/") for name in names}
