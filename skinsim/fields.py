"""The per-frame fields of a run: what a run directory stores beside each layer's positions.

Per-frame fields (library layout; the files store them as ``(N, k)``):

=====================  ========  =================================================================
flesh point data                  ``velocity`` (3, N) m/s; ``displacement`` = x − x_anim (3, N) m
flesh cell data                   ``principal_stretches`` (3, E) (signed: the last is negative for
                                  an inverted tet); ``J`` (E,); ``stretch_excess`` (E,) =
                                  maxᵢ max(|σᵢ − 1| − εc, 0) (the biphasic stiff-phase reach; 0 for
                                  materials without a threshold); ``active`` (E,) 0/1. Inactive tets
                                  follow the animation: stretches 1, J 1, excess 0.
skin point data                   ``velocity`` (3, N) m/s; ``tracking_offset`` = x − p (3, N) m (p
                                  the binding point); ``normal_offset`` = n·(x − p) (N,) m;
                                  ``sliding_distance`` = |T(x − a)| (N,) m (a the home point)
skin cell data                    ``principal_stretches`` (2, T); ``J`` (T,) (area ratio);
                                  ``stretch_excess`` (T,). Inactive triangles (``SkinModel(active=)``)
                                  are held on the target: stretches 1, J 1, excess 0.
=====================  ========  =================================================================

The stiff-phase excess is the material's own (:meth:`skinsim.materials.Material.stretch_excess`,
``|σᵢ − 1| − εc``; ``−inf`` for a single-phase material), clipped at 0 and maximised over i.
This module computes from the scene and frame it is given and touches nothing else.
"""

from __future__ import annotations

import numpy as np

from .diagonalize import principal_stretches
from .simulate import Frame, Scene

__all__ = ["layer_fields", "point_fields", "CELL_FIELDS"]

#: Cell fields (the rest of a layer's fields are per point); USD needs to know which is which.
CELL_FIELDS = ("principal_stretches", "J", "stretch_excess", "active")


def _excess(model, S: np.ndarray, elements) -> np.ndarray:
    """maxᵢ max(|σᵢ − 1| − εc, 0) (n,) of the ``elements`` (a mask or slice of the model's) whose
    principal stretches are ``S`` (k, n): each element's material gives its excess."""
    which = model.element_material[elements]
    excess = np.empty_like(S)
    with np.errstate(invalid="ignore"):
        for m, material in enumerate(model.materials):
            mine = which == m
            excess[:, mine] = material.stretch_excess(S[:, mine])
        return np.maximum(excess, 0.0).max(axis=0)


def _stretches(x: np.ndarray, cells: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """Principal stretches (k, E) of F = Ds Dm⁻¹ (signed for tets) of cells the model does not
    assemble (a P2 flesh's P1 sub-tets)."""
    Ds = np.stack([x[:, cells[i]] - x[:, cells[0]] for i in range(1, cells.shape[0])], axis=1)
    Dm_inv = np.linalg.inv(np.moveaxis(rest, -1, 0))  # (E, k, k)
    F = np.einsum("ike,ekj->ije", Ds, Dm_inv)  # (3, k, E)
    return principal_stretches(F)


def point_fields(scene: Scene, frame: Frame, layer: str) -> dict:
    """The point data of one layer at a frame (the table in the module docstring): from its
    positions, velocities and control alone (the skin's also from its binding), so an edited frame
    without a rest state has them too."""
    if layer == "flesh":
        state, control = frame.flesh, frame.flesh_control
        return {"velocity": state.v, "displacement": state.x - control.x_anim}
    model, state, control = scene.skin, frame.skin, frame.skin_control
    p, _, n, a, _ = model.tracking_targets(state.binding, control)
    offset = state.x - p
    slide = state.x - a
    slide = slide - np.einsum("in,in->n", n, slide) * n
    return {
        "velocity": state.v,
        "tracking_offset": offset,
        "normal_offset": np.einsum("in,in->n", n, offset),
        "sliding_distance": np.sqrt(np.einsum("in,in->n", slide, slide)),
    }


def layer_fields(scene: Scene, frame: Frame, layer: str) -> tuple[dict, dict]:
    """``(point_data, cell_data)`` of one layer at a frame (the table in the module docstring)."""
    point = point_fields(scene, frame, layer)
    if layer == "flesh":
        model, state = scene.flesh, frame.flesh
        E = model.n_elements
        S = np.ones((3, E))
        if hasattr(model, "output_rest"):  # a P2 flesh writes its P1 sub-mesh: its rest per sub-tet
            S[:, model.active] = _stretches(state.x, model.tets[:, model.active], model.output_rest(state.rest))
        else:  # F as the model computes it (its compiled pass), the stretches as the measures do
            S[:, model.active] = principal_stretches(model.deformation_gradient(state.x, state.rest))
        excess = np.zeros(E)
        excess[model.active] = _excess(model, S[:, model.active], model.active)
        cell = {
            "principal_stretches": S,
            "J": np.prod(S, axis=0),
            "stretch_excess": excess,
            "active": model.active.astype(np.int32),
        }
        return point, cell
    model, state = scene.skin, frame.skin
    signed = principal_stretches(model.deformation_gradient(state.x, state.rest))  # the active triangles'
    if model.n_active_elements == model.n_elements:
        S = signed
        excess = _excess(model, S, slice(None))
    else:  # the rest state holds the active triangles only; inactive ones are on the target
        S = np.ones((2, model.n_elements))
        S[:, model.active] = signed
        excess = np.zeros(model.n_elements)
        excess[model.active] = _excess(model, S[:, model.active], model.active)
    cell = {"principal_stretches": S, "J": np.prod(S, axis=0), "stretch_excess": excess}
    return point, cell
