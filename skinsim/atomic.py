"""Atomic file writes: a reader, a second run or a crash never sees a half-written file.

Every output skinsim writes goes through :func:`atomic_write` (or :func:`atomic_open`): the content is
written to a temporary file beside its target, which is then renamed over it (``os.replace``). A
failed write leaves the old target as it was and no temporary file behind. The temporary file is
created with the process umask (``0666 & ~umask``, like any other output), not ``mkstemp``'s 0600.

This module sits at the bottom of the import order (docs/architecture.md): it knows only paths.
"""

from __future__ import annotations

import contextlib
import io
import os
import secrets
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

PathLike = str | os.PathLike

__all__ = ["atomic_write", "atomic_open"]


def atomic_write(path: PathLike, write_fn: Callable[[Path], Any]) -> Path:
    """Call ``write_fn(tmp)`` on a temporary path beside ``path``, then rename it over ``path``.

    The temporary name keeps every suffix of the target (``.frame.tmpXXXX.0001.vtu`` for
    ``frame.0001.vtu``): meshio, imageio and USD pick the format by extension. If ``write_fn`` raises,
    the temporary file is removed, the exception propagates and an existing ``path`` is untouched.
    The parent directory must exist. Returns ``path`` as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    suffixes = "".join(path.suffixes)
    base = path.name[: len(path.name) - len(suffixes)] if suffixes else path.name
    for _ in range(100):
        tmp = path.parent / f".{base}.tmp{secrets.token_hex(4)}{suffixes}"
        try:
            # os.open applies the process umask (mkstemp would make it 0600)
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
            break
        except FileExistsError:
            continue
    else:
        raise FileExistsError(f"no free temporary name beside {path}")
    try:
        write_fn(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


@contextlib.contextmanager
def atomic_open(path: PathLike, mode: str = "w", **kwargs) -> Iterator[Any]:
    """``with atomic_open(path) as fh: fh.write(...)``: the file appears only if the block succeeds.

    ``mode`` is ``"w"`` (text, UTF-8 unless ``encoding`` is given) or ``"wb"``. The content is
    buffered in memory and written at the end of the block, so use :func:`atomic_write` with a
    writer function for outputs too large for memory.
    """
    if mode not in ("w", "wt", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w', 'wt' or 'wb', got {mode!r}")
    if mode == "wb":
        if kwargs:
            raise TypeError(f"atomic_open: unexpected arguments {sorted(kwargs)}")
        raw = io.BytesIO()
        yield raw
        payload = raw.getvalue()
        atomic_write(path, lambda tmp: Path(tmp).write_bytes(payload))
        return
    encoding = kwargs.pop("encoding", "utf-8")
    text = io.StringIO(newline=kwargs.pop("newline", None))
    if kwargs:
        raise TypeError(f"atomic_open: unexpected arguments {sorted(kwargs)}")
    yield text
    content = text.getvalue()
    atomic_write(path, lambda tmp: Path(tmp).write_text(content, encoding=encoding))
