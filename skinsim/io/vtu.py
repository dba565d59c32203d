"""VTU frame series (meshio) with a ParaView ``.pvd`` index, one series per layer.

Every file is written atomically (:func:`skinsim.atomic.atomic_write`), so after every frame the
series on disk is complete and readable. Touches only the files it is asked to write or read.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from ..atomic import PathLike, atomic_write
from ..readers import read_with
from .layout import _check_cells, _check_points, _from_file_layout, _to_file_layout

__all__ = ["FrameWriter", "read_frame", "read_series"]


class FrameWriter:
    """A VTU frame series with a ParaView ``.pvd`` index, one per layer (flesh and skin apart).

    ``FrameWriter(out_dir, "skin", surface.points, {"triangle": surface.triangles})`` then
    ``write(frame, t, x, point_data={"velocity": v}, cell_data={"stretch": s})`` writes
    ``out_dir/skin.0007.vtu`` (meshio, zlib-compressed binary) and rewrites ``out_dir/skin.pvd``,
    each atomically, so after every frame the series on disk is complete and readable.

    Parameters
    ----------
    out_dir : path
        Directory of the series (created if missing).
    name : str
        File stem: frames are ``name.{frame:04d}.vtu``, the index ``name.pvd``.
    points_rest : ndarray (3, N), m
        Rest positions; fix the node count N.
    cells : {"tetra": (4, E)} or {"triangle": (3, T)}
        The connectivity, the same for every frame.
    append : bool
        Keep the entries of an existing ``name.pvd`` (resuming a run); a frame written again
        replaces its entry. Otherwise the index starts empty.
    """

    def __init__(
        self,
        out_dir: PathLike,
        name: str,
        points_rest: np.ndarray,
        cells: Mapping[str, np.ndarray],
        append: bool = False,
    ):
        if not name or os.sep in name or (os.altsep and os.altsep in name):
            raise ValueError(f"FrameWriter: name must be a plain file stem, got {name!r}")
        self.out_dir = Path(out_dir)
        self.name = name
        #: Rest positions (3, N), m.
        self.points_rest = _check_points(points_rest, None, f"FrameWriter {name!r}")
        n = self.points_rest.shape[1]
        self.cell_type, conn = _check_cells(cells, n, f"FrameWriter {name!r}")
        self._cells_file = [(self.cell_type, np.ascontiguousarray(conn.T, dtype=np.int64))]
        self.out_dir.mkdir(parents=True, exist_ok=True)
        #: Path of the ``.pvd`` index.
        self.pvd_path = self.out_dir / f"{name}.pvd"
        #: frame → its index line, rendered once (the index is rewritten whole after every frame:
        #: joining the lines keeps that a copy, not a rebuilt XML tree of every frame so far).
        self._entries: dict[int, str] = {}
        self._sorted = True  # frames arrive in order; a resumed or rewritten frame may not
        if append and self.pvd_path.exists():
            for t, path in read_series(self.pvd_path):
                frame = _frame_of(path.name, name)
                if frame is not None:
                    self._add_entry(frame, t, path.name)
        self._closed = False

    @property
    def n_points(self) -> int:
        return self.points_rest.shape[1]

    def frame_path(self, frame_index: int) -> Path:
        """``out_dir/name.{frame:04d}.vtu``."""
        return self.out_dir / f"{self.name}.{int(frame_index):04d}.vtu"

    def write(
        self,
        frame_index: int,
        t: float,
        x: np.ndarray,
        point_data: Mapping[str, np.ndarray] | None = None,
        cell_data: Mapping[str, np.ndarray] | None = None,
    ) -> Path:
        """Write frame ``frame_index`` at time ``t`` (s) with positions ``x`` (3, N), m.

        ``point_data`` values are ``(N,)`` or ``(k, N)`` (velocity ``(3, N)`` is stored as an
        ``(N, 3)`` vector field); ``cell_data`` values ``(E,)`` or ``(k, E)``. Returns the VTU path.
        """
        import meshio

        if self._closed:
            raise ValueError(f"FrameWriter {self.name!r} is closed")
        where = f"FrameWriter {self.name!r} frame {frame_index}"
        x = _check_points(x, self.n_points, where)
        n_cells = self._cells_file[0][1].shape[0]
        pdata = {
            key: _to_file_layout(val, self.n_points, f"{where}: point_data[{key!r}]")
            for key, val in (point_data or {}).items()
        }
        cdata = {
            key: [_to_file_layout(val, n_cells, f"{where}: cell_data[{key!r}]")]
            for key, val in (cell_data or {}).items()
        }
        mesh = meshio.Mesh(np.ascontiguousarray(x.T), self._cells_file, point_data=pdata, cell_data=cdata)
        path = self.frame_path(frame_index)
        atomic_write(path, lambda tmp: meshio.write(tmp, mesh, file_format="vtu"))
        self._add_entry(int(frame_index), float(t), path.name)
        self._write_index()
        return path

    def _add_entry(self, frame: int, t: float, file: str) -> None:
        if self._entries and frame <= next(reversed(self._entries)):
            self._sorted = False
        self._entries[frame] = _dataset_line(t, file)

    def _write_index(self) -> None:
        if not self._sorted:
            self._entries = dict(sorted(self._entries.items()))
            self._sorted = True
        text = _PVD_HEAD + "".join(self._entries.values()) + _PVD_TAIL
        atomic_write(self.pvd_path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))

    def close(self) -> None:
        """Finish the series (the index is already current after every frame)."""
        if not self._closed:
            self._write_index()
            self._closed = True

    def __enter__(self) -> FrameWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_PVD_HEAD = (
    '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n  <Collection>\n'
)
_PVD_TAIL = "  </Collection>\n</VTKFile>\n"
#: What ElementTree escapes in an attribute value beyond & < >.
_ATTRIBUTE_ESCAPES = {'"': "&quot;", "\r": "&#13;", "\n": "&#10;", "\t": "&#09;"}


def _dataset_line(t: float, file: str) -> str:
    """One ``DataSet`` line of the ``.pvd`` index, as ElementTree writes it (indented, attributes escaped)."""
    file = escape(file, _ATTRIBUTE_ESCAPES)
    return f'    <DataSet timestep="{float(t)!r}" group="" part="0" file="{file}" />\n'


def _frame_of(file_name: str, stem: str) -> int | None:
    prefix, suffix = stem + ".", ".vtu"
    middle = file_name[len(prefix) : -len(suffix)]
    if file_name.startswith(prefix) and file_name.endswith(suffix) and middle.isdigit():
        return int(middle)
    return None


def read_series(pvd_path: PathLike) -> list[tuple[float, Path]]:
    """The ``(time s, file path)`` entries of a ``.pvd`` index, in file order.

    Paths are resolved against the index's directory.
    """
    pvd_path = Path(pvd_path)
    try:
        root = ET.parse(pvd_path).getroot()
    except ET.ParseError as err:
        raise ValueError(f"{pvd_path}: not a ParaView collection: {err}") from err
    out = []
    for item in root.iter("DataSet"):
        if "file" not in item.attrib:
            raise ValueError(f"{pvd_path}: a DataSet has no 'file' attribute")
        out.append((float(item.get("timestep", "0")), pvd_path.parent / item.attrib["file"]))
    return out


def read_frame(path: PathLike) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Read one frame written by :class:`FrameWriter` (or any single-cell-type mesh file).

    Returns ``(x (3, N) m, point_data, cell_data)`` in the library's layout: fields ``(N,)`` /
    ``(k, N)`` and ``(E,)`` / ``(k, E)`` (cell blocks of one field are concatenated). A missing,
    empty or unreadable file raises ``ValueError`` naming it (never meshio's ``SystemExit``).
    """
    import meshio

    mesh = read_with(meshio.read, path, lambda problem: ValueError(f"{path}: {problem}"))
    x = np.ascontiguousarray(np.asarray(mesh.points, dtype=np.float64).T)
    point_data = {key: _from_file_layout(val) for key, val in mesh.point_data.items()}
    cell_data = {
        key: _from_file_layout(np.concatenate([np.asarray(b) for b in blocks], axis=0))
        for key, blocks in mesh.cell_data.items()
    }
    return x, point_data, cell_data
