"""The explicit step limit of ``benchmarks/stable_limit.py``: ``2/ω_max`` from ``eigsh`` is the step at
which the hybrid's linearized material update (symplectic Euler on the free dofs of the coarse
flagship, flesh and skin) turns unstable: 2% below it a perturbation stays bounded, 2% above it
grows; and the Courant number it implies with our ``h_e`` and ``c_e`` is above the defaults. And
``benchmarks/stability.py --compare``, which lists the stability map's changed cells, names a cell
that turned into a failure."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))


@pytest.fixture(scope="module")
def coarse():
    from skinsim.cases.tutorial import flagship

    scene = flagship.build(flagship.Params(resolution="coarse"))
    fs = scene.flesh.initial_state(0.0)
    ss = scene.skin.initial_state(fs.x[:, scene.skin_target_nodes], 0.0)
    return scene, {"flesh": (scene.flesh, fs), "skin": (scene.skin, ss)}


def _growth(model, x, rest, dt: float, steps: int = 400) -> float:
    """|u| after ``steps`` of ``v += dt M⁻¹(−K u)``, ``u += dt v`` from a random unit ``u`` on the free dofs."""
    asm = model.assembler
    K = model.tangent(x, rest, project=False).tocsr()
    free = asm.to_dofs(np.broadcast_to(model.free, x.shape).astype(float)) > 0.5
    m = asm.to_dofs(np.broadcast_to(model.mass, x.shape).astype(float))[free]
    K = K[free][:, free]
    rng = np.random.default_rng(0)
    u = rng.standard_normal(m.size)
    u /= np.linalg.norm(u)
    v = np.zeros_like(u)
    for _ in range(steps):
        v -= dt * (K @ u) / m
        u += dt * v
    return float(np.linalg.norm(u))


@pytest.mark.parametrize("layer", ["flesh", "skin"])
def test_linear_update_is_stable_below_two_over_omega_max_and_grows_above(coarse, layer):
    import stable_limit

    _, layers = coarse
    model, state = layers[layer]
    w = stable_limit.omega_max(model, state.x, state.rest)
    assert w > 0
    below = _growth(model, state.x, state.rest, 0.98 * 2 / w)
    above = _growth(model, state.x, state.rest, 1.02 * 2 / w)
    assert below < 1e2, below
    assert above > 1e6, above


def test_default_courant_numbers_are_inside_the_linear_limit(coarse):
    import stable_limit

    _, layers = coarse
    for layer, (model, state) in layers.items():
        limit = stable_limit.layer_limit(model, state.x, state.rest)
        assert model.cfl < limit["cfl_star"], (layer, limit)
        assert limit["dt_cfl_at_default"] < limit["dt_linear"], (layer, limit)


def test_map_comparison_lists_changed_cells_and_fails_on_a_new_failure(tmp_path):
    import importlib.util
    import json

    # by path: ``stability`` is also the name of this test directory
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "stability.py"
    spec = importlib.util.spec_from_file_location("stability_benchmark", path)
    assert spec is not None and spec.loader is not None
    stability = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(stability)

    def cell(speed, outcome, stretch):
        return {"study": "flagship", "material": "biphasic", "speed": speed, "method": "hybrid", "outcome": outcome,
                "max_stretch": stretch, "skin_max_stretch": 1.2, "min_J": 0.5, "substeps": 100}  # fmt: skip

    old = {"cells": [cell(1.0, "stable", 1.3), cell(4.0, "stable", 1.996)]}
    same = {"cells": [cell(1.0, "stable", 1.3 + 1e-6), cell(4.0, "stable", 1.996)]}
    worse = {"cells": [cell(1.0, "stable", 1.3), cell(4.0, "over-stretched", 2.06)]}
    assert stability.changed_cells(old, same) == []  # below the 3 decimals shown: not a change
    changes = stability.changed_cells(old, worse)
    assert [c["key"] for c in changes] == [("flagship", "biphasic", 4.0, "hybrid")]
    paths = {}
    for name, data in (("old", old), ("same", same), ("worse", worse)):
        paths[name] = tmp_path / f"{name}.json"
        paths[name].write_text(json.dumps(data))
    assert stability.compare(str(paths["old"]), str(paths["same"])) == 0
    assert stability.compare(str(paths["old"]), str(paths["worse"])) == 1
    # a cell stable as given that one of its round-off runs inverts is named as decided by round-off
    roundoff = [{"eps": 1e-12, "outcome": "stable"}, {"eps": -1e-12, "outcome": "inverted"}]
    flipped = {**cell(4.0, "inverted", 1.996), "outcome_unperturbed": "stable", "roundoff": roundoff}
    assert stability._turned(flipped) == "now decided by round-off (fails in 1 of its 3 runs)"
    assert stability._turned(cell(4.0, "over-stretched", 2.06)) == "turned into a failure"
    every = [{**r, "outcome": "inverted"} for r in roundoff]
    always = {**flipped, "outcome_unperturbed": "inverted", "roundoff": every}
    assert stability._turned(always) == "turned into a failure"
