"""Reading a file through a library, one rule for every reader: the path is checked first (missing,
a folder, empty, unreadable), and any failure of the library below (meshio calls ``sys.exit`` on a
file it cannot parse; pxr raises chains of C++ messages) becomes the caller's own error, one line
naming the file.

This module sits at the bottom of the import order (docs/architecture.md): it knows only paths.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

__all__ = ["check_readable", "read_with", "first_line"]

T = TypeVar("T")

#: What a reader says of a file it cannot parse when the library gives no usable reason.
DAMAGED = "damaged, truncated or not in a format it reads"


def check_readable(path: str | os.PathLike, error: Callable[[str], BaseException]) -> Path:
    """``path`` as a Path if it is a readable, non-empty file; else ``raise error(problem)``, the
    problem one of: does not exist, is a folder, not readable, empty."""
    path = Path(path)
    if path.is_dir():
        raise error("is a folder, not a file")
    if not path.exists():
        raise error("does not exist (no such file)")
    if not os.access(path, os.R_OK):
        raise error("not readable (permission denied)")
    if path.stat().st_size == 0:
        raise error("the file is empty (0 bytes)")
    return path


def first_line(err: BaseException) -> str:
    """One line saying why a library failed: its message's first meaningful line, with no C++
    source locations; :data:`DAMAGED` when it said nothing usable (``sys.exit``)."""
    if isinstance(err, SystemExit):
        return DAMAGED
    for line in str(err).splitlines():
        line = line.strip().strip("-").strip()
        if not line or line.startswith(("Error in", "Failed to", "at line", "in ", "Coding Error")) and "'" in line:
            continue
        return line[:200]
    return DAMAGED


def read_with(reader: Callable[[Path], T], path: str | os.PathLike, error: Callable[[str], BaseException]) -> T:
    """``reader(path)`` after :func:`check_readable`; any exception of the reader (``SystemExit``
    included, ``KeyboardInterrupt`` not) becomes ``error("cannot read: <one line>")``, chained."""
    path = check_readable(path, error)
    try:
        return reader(path)
    except KeyboardInterrupt:
        raise
    except BaseException as err:
        raise error(f"cannot read: {first_line(err)}") from err
