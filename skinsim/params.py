"""Case parameters: ``--set key=value`` overrides typed by a case's ``Params``, and loading a case
from its import path.

A case is a module (or any object) with a frozen dataclass ``Params``, ``build(params) -> Scene``
and optionally ``check(scene, frames)`` (docs/architecture.md, ``skinsim.cases``). This module
never imports a registered case by name: the command line resolves names
(``skinsim.cases.resolve_case``); a distributed run carries the case's import path
(``skinsim.cases.case_path``), which :func:`load_case` imports on the worker.

It touches nothing outside the objects it is given (and the modules it imports).
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .integrators.implicit import NewtonSettings

__all__ = ["UsageError", "apply_overrides", "parse_set", "load_case", "case_summary", "check_speed", "PARAMETER_RULES"]


class UsageError(ValueError):
    """The user asked for something that cannot run (unknown parameter, bad value, nothing to
    resume); the message names what is wrong. The command line exits with status 2."""


# --------------------------------------------------------------------------------------------
# parameters


def _describe(tp) -> str:
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return " or ".join(_describe(a) for a in args) + " or none"
    if origin is tuple:
        return "comma-separated " + "/".join(_describe(a) for a in typing.get_args(tp) if a is not Ellipsis)
    names = {int: "an integer", float: "a number", bool: "a boolean (true/false)", str: "a string"}
    return names.get(tp, getattr(tp, "__name__", str(tp)))


_TRUE = {"1", "true", "yes", "on", "y", "t"}
_FALSE = {"0", "false", "no", "off", "n", "f"}


def _coerce(value: Any, tp) -> Any:
    """``value`` (a string from the command line, or already a value) as type ``tp``; ValueError."""
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        choices = typing.get_args(tp)
        for choice in choices:
            if value == choice:
                return choice
            if isinstance(value, str) and not isinstance(choice, str):
                try:
                    if _coerce(value, type(choice)) == choice:
                        return choice
                except ValueError:
                    pass
        raise ValueError
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = typing.get_args(tp)
        if type(None) in args and (value is None or (isinstance(value, str) and value.lower() in ("none", "null"))):
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg)
            except ValueError:
                continue
        raise ValueError
    if origin is tuple:
        args = typing.get_args(tp)
        items = value.split(",") if isinstance(value, str) else list(value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v.strip() if isinstance(v, str) else v, args[0]) for v in items)
        if len(items) != len(args):
            raise ValueError
        return tuple(_coerce(v.strip() if isinstance(v, str) else v, a) for v, a in zip(items, args, strict=True))
    if tp is bool:
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        if isinstance(value, str) and value.strip().lower() in _TRUE | _FALSE:
            return value.strip().lower() in _TRUE
        raise ValueError
    if tp is int:
        if isinstance(value, (bool, np.bool_)):
            raise ValueError
        if isinstance(value, (int, np.integer)):
            return int(value)
        if isinstance(value, str):
            return int(value.strip().replace("_", ""), 10)
        raise ValueError
    if tp is float:
        if isinstance(value, (bool, np.bool_)):
            raise ValueError
        if isinstance(value, (int, float, np.integer, np.floating)):
            return float(value)
        if isinstance(value, str):
            return float(value.strip())
        raise ValueError
    if tp is str:
        if isinstance(value, str):
            return value
        raise ValueError
    raise TypeError(f"a parameter of type {_describe(tp)} cannot be set from the command line")


def check_speed(speed: Any, where: str = "speed") -> float:
    """The one rule for a motion's time scale ``speed`` (every case that has one): a finite number
    > 0 (2 plays the motion twice as fast). Returns it as a float; :class:`UsageError` naming
    ``where`` otherwise."""
    try:
        value = float(speed)
    except (TypeError, ValueError):
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"{where}: must be a finite number > 0 (the motion's time scale), got {speed!r}")
    return value


#: Rules of parameters several cases share, by name: :func:`apply_overrides` checks an override of
#: one before any scene is built (and a case's ``build`` calls the same rule for the Python API).
PARAMETER_RULES = {"speed": check_speed}


def _field_types(params_cls) -> dict[str, Any]:
    hints = typing.get_type_hints(params_cls)
    return {f.name: hints.get(f.name, type(f.default)) for f in dataclasses.fields(params_cls)}


def apply_overrides(params, overrides: Mapping[str, Any] | None, case: str = "") -> Any:
    """``params`` (a frozen dataclass instance or class) with ``overrides`` applied, type-checked.

    Values may be strings (from ``--set key=value``: parsed by the field's annotation: int, float,
    bool, str, ``Literal[...]`` choices, ``X | None``, tuples as ``a,b,c``) or values. Raises
    :class:`UsageError` for an unknown key (listing the valid ones) or a bad value (naming the key,
    the value and the type expected; NaN is never a value; a key of :data:`PARAMETER_RULES` by its
    rule).
    """
    if isinstance(params, type):
        params = params()
    if not overrides:
        return params
    types = _field_types(type(params))
    where = f"case {case}: " if case else ""
    changes = {}
    for key, value in overrides.items():
        if key not in types:
            import difflib

            close = difflib.get_close_matches(key, list(types), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise UsageError(f"{where}unknown parameter {key!r}{hint}; valid keys: {', '.join(types)}")
        try:
            changes[key] = _coerce(value, types[key])
        except TypeError as err:
            raise UsageError(f"{where}--set {key}: {err}") from None
        except ValueError:
            raise UsageError(
                f"{where}--set {key}={value}: bad value {value!r} for {key!r}: expected {_describe(types[key])}"
            ) from None
        if key in PARAMETER_RULES:
            PARAMETER_RULES[key](changes[key], f"{where}--set {key}={value}")
        if _has_nan(changes[key]):  # one rule for every parameter, before any scene is built
            raise UsageError(f"{where}--set {key}={value}: NaN is not a value for {key!r}: expected a number")
    return dataclasses.replace(params, **changes)


def _has_nan(value: Any) -> bool:
    if isinstance(value, float):
        return value != value
    return isinstance(value, tuple) and any(_has_nan(v) for v in value)


#: Scene settings a run may override beside the case's parameters, as ``--set GROUP.KEY=VALUE``:
#: ``newton`` is the implicit integrator's :class:`~skinsim.integrators.implicit.NewtonSettings`
#: (``newton.linear_solver=cg|amg|direct``, ``newton.tol``, ``newton.max_iterations``, ...).
SCENE_SETTINGS = {"newton": NewtonSettings}


def case_overrides(overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """The overrides that set the case's ``Params`` (every key but the ``GROUP.KEY`` scene settings)."""
    return {k: v for k, v in (overrides or {}).items() if k.partition(".")[0] not in SCENE_SETTINGS}


def scene_overrides(overrides: Mapping[str, Any] | None) -> dict[str, dict[str, Any]]:
    """The scene-setting overrides, ``{group: {key: value}}`` (``newton.tol=1e-8`` → ``{'newton': {'tol': ...}}``)."""
    out: dict[str, dict[str, Any]] = {}
    for key, value in (overrides or {}).items():
        group, dot, rest = key.partition(".")
        if dot and group in SCENE_SETTINGS:
            out.setdefault(group, {})[rest] = value
    return out


def check_scene_settings(overrides: Mapping[str, Any] | None, case: str = "") -> None:
    """Validate the ``GROUP.KEY`` settings in ``overrides`` against the defaults, before any scene is
    built (a sweep checks every point first). Raises :class:`UsageError` naming the key."""
    defaults = types.SimpleNamespace(**{group: make() for group, make in SCENE_SETTINGS.items()})
    apply_scene_settings(defaults, overrides, case)


def apply_scene_settings(scene, overrides: Mapping[str, Any] | None, case: str = ""):
    """``scene`` with its ``GROUP.KEY`` settings overridden (in place; also returned).

    Each group is a dataclass on the scene (``scene.newton``): values are coerced by its field types
    and validated by its constructor. Raises :class:`UsageError` naming the key.
    """
    where = f"case {case}: " if case else ""
    for group, values in scene_overrides(overrides).items():
        current = getattr(scene, group)
        types = _field_types(type(current))
        for key in values:
            if key not in types:
                import difflib

                close = difflib.get_close_matches(key, list(types), n=1)
                hint = f" (did you mean '{group}.{close[0]}'?)" if close else ""
                raise UsageError(
                    f"{where}unknown setting '{group}.{key}'{hint}; valid keys: "
                    f"{', '.join(f'{group}.{k}' for k in types)}"
                )
        try:
            updated = apply_overrides(current, values, case)
        except UsageError as err:
            raise UsageError(str(err).replace("--set ", f"--set {group}.", 1)) from None
        try:
            setattr(scene, group, dataclasses.replace(updated))  # replace() runs the validation
        except ValueError as err:
            raise UsageError(f"{where}--set {group}: {err}") from None
    return scene


def parse_set(items: Sequence[str]) -> dict[str, str]:
    """``['key=value', ...]`` → ``{key: value}`` (the last of a repeated key wins)."""
    out = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set {item!r}: expected key=value")
        out[key] = value
    return out


# --------------------------------------------------------------------------------------------
# cases


def load_case(import_path: str):
    """The case at ``import_path``: ``package.module`` (a module with ``Params`` and ``build``),
    ``package.module:attribute`` (any object with them), or a Python file outside the package
    (``path/to/my_case.py``, optionally ``:attribute``), imported now.

    What a sweep's workers call with the path the command line gave them
    (``skinsim.cases.case_path``). Raises :class:`UsageError` naming the path and what is wrong.
    """
    module_path, _, attribute = str(import_path).partition(":")
    if module_path.endswith(".py"):
        return _case_from_file(module_path, attribute, import_path)
    if "." not in module_path and not attribute:
        raise UsageError(
            f"case {import_path!r}: not an import path (package.module[:attribute]); "
            f"skinsim.cases.case_path gives a registered case's"
        )
    try:
        obj = importlib.import_module(module_path)
    except ImportError as err:
        raise UsageError(f"case {import_path!r}: cannot import {module_path!r} ({err})") from None
    if attribute:
        try:
            obj = getattr(obj, attribute)
        except AttributeError:
            raise UsageError(f"case {import_path!r}: {module_path} has no {attribute!r}") from None
    if not (hasattr(obj, "Params") and callable(getattr(obj, "build", None))):
        raise UsageError(f"case {import_path!r}: not a case (needs Params and build(params))")
    return obj


def _case_from_file(file: str, attribute: str, import_path: str):
    """The case in the Python file ``file`` (outside the package), imported under a name of its own."""
    import hashlib
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(file).resolve()
    if not path.is_file():
        raise UsageError(f"case {import_path!r}: no such file {str(path)!r}")
    name = f"skinsim_user_case_{path.stem}_{hashlib.sha1(str(path).encode()).hexdigest()[:8]}"
    module = sys.modules.get(name)
    if module is None:
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            raise UsageError(f"case {import_path!r}: cannot import {str(path)!r}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # dataclasses and pickling look the module up by name
        try:
            spec.loader.exec_module(module)
        except Exception as err:
            del sys.modules[name]
            raise UsageError(
                f"case {import_path!r}: importing {str(path)!r} failed ({type(err).__name__}: {err})"
            ) from None
    obj = module
    if attribute:
        try:
            obj = getattr(module, attribute)
        except AttributeError:
            raise UsageError(f"case {import_path!r}: {path.name} has no {attribute!r}") from None
    if not (hasattr(obj, "Params") and callable(getattr(obj, "build", None))):
        raise UsageError(f"case {import_path!r}: not a case (needs Params and build(params))")
    return obj


def case_summary(case) -> str:
    """The first line of a case's docstring (its one-line summary; ``''`` without one)."""
    doc = (getattr(case, "__doc__", None) or "").strip()
    return doc.splitlines()[0].strip() if doc else ""
