"""JSON files: values turned into plain Python, written atomically (``report.json``, ``sweep.json``,
``summary.json``).

Touches only the file it is asked to write.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import PathLike, atomic_write

__all__ = ["write_json"]


def _plain(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays, paths, dataclasses and sets turned into plain Python."""
    if isinstance(obj, Mapping):
        return {_plain_key(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _plain(dataclasses.asdict(obj))
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return [_plain(v) for v in sorted(obj, key=repr)]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def _plain_key(key: Any) -> Any:
    if isinstance(key, np.generic):
        key = key.item()
    if isinstance(key, os.PathLike):
        key = os.fspath(key)
    return key


def write_json(path: PathLike, obj: Any, indent: int = 2) -> Path:
    """Write ``obj`` as JSON, atomically (used for ``report.json``).

    Numpy scalars and arrays (also as dict keys), paths, dataclasses and sets become plain Python
    values. Non-finite floats are written as ``NaN`` / ``Infinity``, as :mod:`json` reads them back.
    """
    text = json.dumps(_plain(obj), indent=indent) + "\n"
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
