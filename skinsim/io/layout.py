"""The library's array layout and the file formats': checks of positions and connectivity, and the
transposes between them.

Positions ``(3, N)`` (m), per-point fields ``(N,)`` or ``(k, N)``, per-cell fields ``(E,)`` or
``(k, E)``, connectivity ``(4, E)`` / ``(3, T)`` in the library; ``(N, k)`` in VTU and USD. Shared
by :mod:`.vtu` and :mod:`.usd`; touches no file.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

_CELL_NODES = {"tetra": 4, "triangle": 3}


def _check_cells(cells: Mapping[str, np.ndarray], n_points: int, where: str) -> tuple[str, np.ndarray]:
    if len(cells) != 1:
        raise ValueError(f"{where}: cells must hold exactly one of {sorted(_CELL_NODES)}, got {sorted(cells)}")
    ((kind, conn),) = cells.items()
    if kind not in _CELL_NODES:
        raise ValueError(f"{where}: cell type {kind!r} is not one of {sorted(_CELL_NODES)}")
    conn = np.asarray(conn)
    k = _CELL_NODES[kind]
    if conn.ndim != 2 or conn.shape[0] != k or not np.issubdtype(conn.dtype, np.integer):
        raise ValueError(
            f"{where}: {kind} connectivity must be an integer array ({k}, E), got {conn.dtype} {conn.shape}"
        )
    if conn.size and (conn.min() < 0 or conn.max() >= n_points):
        raise ValueError(f"{where}: {kind} connectivity refers to nodes outside 0..{n_points - 1}")
    return kind, conn


def _check_points(x: np.ndarray, n_points: int | None, where: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] != 3 or (n_points is not None and x.shape[1] != n_points):
        want = "(3, N)" if n_points is None else f"(3, {n_points})"
        raise ValueError(f"{where}: positions must have shape {want}, got {x.shape}")
    return x


def _to_file_layout(values: np.ndarray, n: int, what: str) -> np.ndarray:
    """``(n,)`` stays; ``(k, n)`` becomes ``(n, k)``."""
    values = np.asarray(values)
    if values.ndim == 1 and values.shape[0] == n:
        return values
    if values.ndim == 2 and values.shape[1] == n:
        return np.ascontiguousarray(values.T)
    raise ValueError(f"{what} must have shape ({n},) or (k, {n}), got {values.shape}")


def _from_file_layout(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values)
    return values if values.ndim == 1 else np.ascontiguousarray(values.T)
