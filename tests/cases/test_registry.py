"""Every scene case in the registry runs a few frames at coarse size and passes its own check()."""

from __future__ import annotations

import dataclasses

import pytest

from skinsim.cases import get_case, list_cases
from skinsim.simulate import simulate

SCENES = [name for name, _summary, kind in list_cases() if kind == "scene"]


@pytest.mark.parametrize("name", SCENES)
def test_case_runs_at_coarse_size_and_passes_its_check(name):
    module = get_case(name)
    fields = {f.name for f in dataclasses.fields(module.Params)}
    overrides = {}
    if "resolution" in fields:
        overrides["resolution"] = "coarse"
    params = dataclasses.replace(module.Params(), **overrides)
    scene = module.build(params)
    frames = list(simulate(scene, frames=3))
    assert len(frames) == 3
    if hasattr(module, "check"):
        module.check(scene, frames)


def test_the_registry_holds_the_cases_the_product_promises():
    assert {"flagship", "jiggle_limb", "skin_slide", "from_files"} <= set(SCENES)
