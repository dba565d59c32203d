"""The grid of a sweep and its validation: ``--grid`` items parsed, the cartesian product of the
grid, run names, and every point's full specification checked against the case before any run.

Imports the case from its path (:func:`skinsim.params.load_case`); touches no file.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

from ..integrators import INTEGRATOR_NAMES
from ..io import _plain
from ..params import (
    SCENE_SETTINGS,
    UsageError,
    apply_overrides,
    apply_scene_settings,
    case_overrides,
    check_scene_settings,
    load_case,
)

__all__ = ["parse_grid", "grid_points", "run_name", "plan", "check_points", "SWEEP_KEYS", "INTEGRATOR_NAMES"]

#: Grid keys the sweep handles itself (not fields of the case's Params), with their types.
SWEEP_KEYS: dict[str, type] = {"integrator": str, "dt_max": float, "frames": int, "repeat": int}


def parse_grid(items: Sequence[str]) -> dict[str, list[str]]:
    """``['key=v1,v2', ...]`` → ``{key: ['v1', 'v2']}`` (values as typed; ``;`` separates them
    instead of ``,`` when a value is itself a comma-separated tuple). A repeated key is an error."""
    grid: dict[str, list[str]] = {}
    for item in items or ():
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--grid {item!r}: expected key=v1,v2,...")
        if key in grid:
            raise UsageError(f"--grid {key}: given twice; list every value in one --grid {key}=...")
        parts = [v.strip() for v in values.split(";" if ";" in values else ",")]
        if not parts or any(not v for v in parts):
            raise UsageError(f"--grid {item!r}: an empty value")
        grid[key] = parts
    return grid


def grid_points(grid: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """The cartesian product of ``grid`` as dicts, the first key varying slowest."""
    keys = list(grid)
    return [dict(zip(keys, values, strict=True)) for values in itertools.product(*(grid[k] for k in keys))]


_UNSAFE = re.compile(r"[^A-Za-z0-9._+=-]")


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def run_name(point: Mapping[str, Any]) -> str:
    """``run-key=value,key=value`` (characters unsafe in a file name replaced by ``_``)."""
    if not point:
        return "run"
    return "run-" + ",".join(_UNSAFE.sub("_", f"{k}={_text(v)}") for k, v in point.items())


# --------------------------------------------------------------------------------------------
# the runs' specifications


def plan(
    case: str,
    points: Sequence[Mapping[str, Any]],
    fixed: Mapping[str, Any] | None = None,
    integrator: str | None = None,
    frames: int | None = None,
    max_substeps: int | None = None,
    name: str | None = None,
) -> list[tuple[dict, dict]]:
    """``(point, spec)`` per point of a sweep of the case at the import path ``case``, called
    ``name`` (default: the path) in messages and reports (validated; see :func:`sweep`)."""
    name = name or case
    return _specs(name, case, load_case(case), points, fixed or {}, integrator, frames, max_substeps)


def _specs(
    case_name: str,
    case_path: str,
    case,
    points: Sequence[Mapping[str, Any]],
    fixed: Mapping[str, Any],
    integrator: str | None,
    frames: int | None,
    max_substeps: int | None,
) -> list[tuple[dict, dict]]:
    """``(point, spec)`` per point: the point's values coerced, and everything a run depends on.

    ``case`` is the case loaded from ``case_path``; ``case_name`` the name the user gave it. The
    spec is what ``sweep.json`` holds and what a re-run compares: a finished run is skipped only if
    its spec is equal; its ``case`` is the name (the run reports carry it), its ``case_path`` what a
    worker loads. Raises :class:`UsageError` for an unknown key or a bad value.
    """
    fields = {f.name for f in dataclasses.fields(case.Params)}
    base = apply_overrides(case.Params(), case_overrides(fixed), case_name)
    check_scene_settings(fixed, case_name)
    out = []
    for raw in points:
        unknown = [
            k for k in raw if k not in fields and k not in SWEEP_KEYS and k.partition(".")[0] not in SCENE_SETTINGS
        ]
        if unknown:
            raise UsageError(
                f"case {case_name}: unknown grid key {unknown[0]!r}; valid keys: "
                f"{', '.join(sorted(fields | set(SWEEP_KEYS)))}"
            )
        point, overrides = {}, dict(fixed or {})
        run = {"integrator": integrator, "dt_max": None, "frames": frames, "repeat": None}
        for key, value in raw.items():
            if key.partition(".")[0] in SCENE_SETTINGS:  # newton.linear_solver=..., checked now
                check_scene_settings({key: value}, case_name)
                point[key] = value if isinstance(value, str) else _plain(value)
                overrides[key] = point[key]
                continue
            if key in fields:
                params = apply_overrides(base, {key: value}, case_name)
                point[key] = _plain(getattr(params, key))
                overrides[key] = value if isinstance(value, str) else _plain(value)
                if key == "integrator":
                    run["integrator"] = point[key]
                continue
            try:
                coerced = SWEEP_KEYS[key](value) if not isinstance(value, str) else SWEEP_KEYS[key](value.strip())
            except ValueError:
                expected = {float: "a number", int: "an integer"}.get(SWEEP_KEYS[key], "a string")
                raise UsageError(f"grid {key}={value!r}: expected {expected}") from None
            if key == "integrator" and coerced not in INTEGRATOR_NAMES:
                raise UsageError(f"grid integrator={value!r}: expected one of {', '.join(INTEGRATOR_NAMES)}")
            if key == "dt_max" and not (coerced > 0 and math.isfinite(coerced)):
                raise UsageError(f"grid dt_max={value!r}: must be finite and > 0 (s)")
            if key in ("frames",) and coerced < 1:
                raise UsageError(f"grid frames={value!r}: must be >= 1")
            point[key] = coerced
            run[key] = coerced
        if run["integrator"] is not None and "integrator" in fields:
            overrides["integrator"] = run["integrator"]  # Params and run agree on what ran
        params = apply_overrides(base, case_overrides(overrides), case_name)
        spec = {
            "case": case_name,
            "case_path": case_path,
            "overrides": {k: _plain(v) for k, v in overrides.items()},
            "parameters": _plain(params),
            "integrator": run["integrator"],
            "dt_max": run["dt_max"],
            "frames": run["frames"],
            "repeat": run["repeat"],
            "max_substeps": max_substeps,
        }
        out.append((point, json.loads(json.dumps(spec))))
    return out


def check_points(case_name: str, case, specs: Sequence[tuple[Mapping, Mapping]]) -> None:
    """Build the scene of every distinct parameter set of ``specs`` (``(point, spec)`` pairs of
    :func:`_specs`), simulating nothing, so a value that fails only when the case builds its scene
    (a negative modulus, a degenerate shape) or a point with no frames is refused before any
    worker starts: UsageError naming the grid point and the reason."""
    built: set[str] = set()
    for point, spec in specs:
        where = f"case {case_name}: grid point {run_name(point)}"
        key = json.dumps([spec["parameters"], spec["overrides"]], sort_keys=True, default=str)
        if key in built:
            continue
        built.add(key)
        params = apply_overrides(case.Params(), case_overrides(spec["overrides"]), case_name)
        try:
            scene = case.build(params)
            apply_scene_settings(scene, spec["overrides"], case_name)
        except UsageError as err:
            raise UsageError(f"{where}: {err}") from None
        except (ValueError, TypeError, ArithmeticError) as err:
            raise UsageError(f"{where}: {err}") from None
        frames = spec["frames"] if spec["frames"] is not None else scene.frames
        if int(frames) < 1:
            raise UsageError(f"{where}: frames={frames}: a run needs at least one frame")
