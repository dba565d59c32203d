"""Scenes: validation and tutorial cases (importable as ``skinsim.cases``), and their registry.

:data:`CASES` maps the name a user types (``skinsim run NAME``) to the case module's import path.
Importing this package imports no case: a module is imported by :func:`get_case` when it is run, and
:func:`list_cases` reads the summaries from the module sources without importing them. Registering a
scene is one line in :data:`CASES`. The analytic validation cases live in their own registry,
``skinsim.cases.validation.CASES`` (run by ``skinsim validate``); :func:`list_cases` lists them too.

A scene case module has a docstring whose first line is its one-line summary, a frozen ``Params``
dataclass, ``build(params) -> skinsim.simulate.Scene`` and optionally ``check(scene, frames)``
(physical invariants of a finished run; raises ``AssertionError`` on failure, may return a dict of
measured values for the report).
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
from types import ModuleType

__all__ = ["CASES", "CaseError", "get_case", "case_path", "resolve_case", "list_cases"]

#: Scene cases: name → module path. One line per case.
CASES: dict[str, str] = {
    "jiggle_limb": "skinsim.cases.tutorial.jiggle_limb",
    "skin_slide": "skinsim.cases.tutorial.skin_slide",
    "flagship": "skinsim.cases.tutorial.flagship",
    "from_files": "skinsim.cases.tutorial.from_files",
}


class CaseError(KeyError):
    """An unknown or unusable case name; the message lists the known ones."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


def _validation_cases() -> dict:
    from .validation import CASES as validation

    return validation


def get_case(name: str) -> ModuleType:
    """The scene case module registered as ``name`` (imported now).

    Raises :class:`CaseError` for an unknown name, or a validation case's name (those run with
    ``skinsim validate``), listing the known scene cases.
    """
    if name not in CASES:
        known = ", ".join(sorted(CASES)) or "none"
        if name in _validation_cases():
            raise CaseError(f"{name!r} is a validation case: run it with 'skinsim validate {name}' "
                            f"(scene cases: {known})")
        raise CaseError(f"unknown case {name!r}; known scene cases: {known} "
                        f"(and 'skinsim validate --list' for the validation cases)")
    return importlib.import_module(CASES[name])


def case_path(name: str) -> str:
    """The import path of the case ``name``: a registered name's module path, or ``name`` itself when
    it is an import path (``package.module`` or ``package.module:attribute``).

    What a distributed run carries to its workers, which import the case from it. Raises
    :class:`CaseError` for a bare name that is not registered.
    """
    if name in CASES:
        return CASES[name]
    if "." not in name and ":" not in name:
        get_case(name)  # raises, listing the known cases
    return name


def resolve_case(name: str):
    """The case object named ``name`` (a module, or any object with ``Params`` and ``build``).

    ``name`` is a registered case (``skinsim cases``) or an import path: ``package.module`` (a module
    with ``Params`` and ``build``, e.g. an unregistered ``skinsim.cases.tutorial.x``) or
    ``package.module:attribute``. Raises :class:`CaseError` naming the case and what is wrong.
    """
    if name in CASES or ("." not in name and ":" not in name):
        return get_case(name)
    from skinsim.params import UsageError, load_case

    try:
        return load_case(name)  # the loader sweep workers use: one place that imports a case path
    except UsageError as err:
        raise CaseError(str(err)) from None


def _summary(module_path: str) -> str:
    """First line of a module's docstring, read from its source (the module is not imported)."""
    spec = importlib.util.find_spec(module_path)
    doc = None
    if spec is not None and spec.origin and spec.origin.endswith(".py"):
        with open(spec.origin, encoding="utf-8") as fh:
            doc = ast.get_docstring(ast.parse(fh.read()))
    if doc is None:
        doc = importlib.import_module(module_path).__doc__
    return (doc or "").strip().splitlines()[0].strip() if (doc or "").strip() else ""


def list_cases() -> list[tuple[str, str, str]]:
    """Every case as ``(name, one-line summary, kind)``, kind ``'scene'`` or ``'validation'``.

    Scene cases first (in registry order), then the validation cases.
    """
    out = [(name, _summary(path), "scene") for name, path in CASES.items()]
    out += [(name, case.summary, "validation") for name, case in _validation_cases().items()]
    return out
