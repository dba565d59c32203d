"""VTU frame series with a ParaView ``.pvd`` index, one series per layer.

Every file is written atomically (:func:`skinsim.atomic.atomic_write`), so after every frame the
series on disk is complete and readable. Touches only the files it is asked to write or read.

The files are the VTU that meshio writes (XML, binary arrays base64-encoded in zlib blocks of
32 KiB with a UInt32 header, float64 kept), written here by :func:`write_vtu` so that the frame's
cost is the data's: the connectivity, offsets and cell types, the same in every frame, are encoded
once per series, and the blocks are compressed at zlib level 1 (level 6 made the compression most
of a production frame's output for a few per cent of size: float64 positions and fields barely
compress). Any VTU reader (meshio's :func:`read_frame`, ParaView, PyVista) reads them.
"""

from __future__ import annotations

import base64
import hashlib
import os
import sys
import xml.etree.ElementTree as ET
import zlib
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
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
        self._cells_xml = _cells_xml(self.cell_type, self._cells_file[0][1])  # the same every frame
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
        self.last_record: dict | None = None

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
            key: _to_file_layout(val, n_cells, f"{where}: cell_data[{key!r}]") for key, val in (cell_data or {}).items()
        }
        path = self.frame_path(frame_index)
        records = []
        atomic_write(path, lambda tmp: records.append(write_vtu(tmp, x.T, self._cells_xml, n_cells, pdata, cdata)))
        #: ``{bytes, sha256}`` of the frame file last written (what a resume checks).
        self.last_record = records[0]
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


#: zlib level of the arrays (1: fastest; level 6, meshio's, compresses float64 a few per cent more).
ZLIB_LEVEL = 1
_BLOCK = 32768  # bytes of raw data per compressed block (meshio's, VTK's default)
_VTK_TYPES = {
    np.dtype(np.float64): "Float64",
    np.dtype(np.float32): "Float32",
    np.dtype(np.int64): "Int64",
    np.dtype(np.int32): "Int32",
    np.dtype(np.int16): "Int16",
    np.dtype(np.int8): "Int8",
    np.dtype(np.uint64): "UInt64",
    np.dtype(np.uint32): "UInt32",
    np.dtype(np.uint16): "UInt16",
    np.dtype(np.uint8): "UInt8",
}
#: VTK cell type ids of the cells a layer has.
_VTK_CELLS = {"tetra": 10, "triangle": 5}


_POOL: dict[int, ThreadPoolExecutor] = {}


def _compressor() -> ThreadPoolExecutor:
    """This process's two compressing threads (a forked child, a sweep's worker, makes its own: the
    parent's threads are not in it)."""
    pid = os.getpid()
    if pid not in _POOL:
        _POOL.clear()
        _POOL[pid] = ThreadPoolExecutor(max_workers=2, thread_name_prefix="skinsim-vtu")
    return _POOL[pid]


def _compress(block: bytes) -> bytes:
    return zlib.compress(block, ZLIB_LEVEL)


def _data_array(name: str, values: np.ndarray) -> str:
    """One binary ``DataArray`` element: ``(n,)`` or ``(n, k)`` values, zlib blocks, base64."""
    values = np.asarray(values)
    if values.dtype.byteorder not in ("=", "|"):
        values = values.astype(values.dtype.newbyteorder("="))
    vtk_type = _VTK_TYPES.get(values.dtype)
    if vtk_type is None:
        raise ValueError(f"VTU: array {name!r} has dtype {values.dtype}, which VTU cannot store")
    data = np.ascontiguousarray(values).tobytes()
    raw = [data[i : i + _BLOCK] for i in range(0, len(data), _BLOCK)]
    # zlib lets go of the GIL: a large array's blocks are compressed on two threads (order kept)
    blocks = list(_compressor().map(_compress, raw)) if len(raw) > 8 else [_compress(b) for b in raw]
    last = len(data) - (len(blocks) - 1) * _BLOCK
    header = np.array([len(blocks), _BLOCK, last] + [len(b) for b in blocks], dtype=np.uint32)
    text = base64.b64encode(header.tobytes()).decode() + base64.b64encode(b"".join(blocks)).decode()
    components = f' NumberOfComponents="{values.shape[1]}"' if values.ndim == 2 else ""
    name = escape(name, _ATTRIBUTE_ESCAPES)
    return f'<DataArray type="{vtk_type}" Name="{name}"{components} format="binary">\n{text}\n</DataArray>\n'


def _cells_xml(cell_type: str, cells: np.ndarray) -> str:
    """The ``Cells`` element of ``cells`` (E, nodes per cell) of one type."""
    n, k = cells.shape
    offsets = np.arange(k, k * n + 1, k, dtype=cells.dtype)
    types = np.full(n, _VTK_CELLS[cell_type], dtype=cells.dtype)
    body = _data_array("connectivity", cells.reshape(-1)) + _data_array("offsets", offsets)
    return "<Cells>\n" + body + _data_array("types", types) + "</Cells>\n"


def write_vtu(
    path: PathLike, points: np.ndarray, cells_xml: str, n_cells: int, point_data: Mapping, cell_data: Mapping
) -> dict:
    """Write one VTU file: ``points`` (N, 3) float64, the ``Cells`` element (:func:`_cells_xml`) of
    ``n_cells`` cells, point and cell data in the file layout (``(N,)``/``(N, k)``, ``(E,)``/``(E, k)``).
    Returns the file's record ``{bytes, sha256}`` (of the bytes written: no second read)."""
    order = "LittleEndian" if sys.byteorder == "little" else "BigEndian"
    parts = [
        '<?xml version="1.0"?>\n',
        f'<VTKFile type="UnstructuredGrid" version="0.1" byte_order="{order}" compressor="vtkZLibDataCompressor">\n',
        "<UnstructuredGrid>\n",
        f'<Piece NumberOfPoints="{len(points)}" NumberOfCells="{n_cells}">\n',
        "<Points>\n" + _data_array("Points", np.asarray(points, dtype=np.float64)) + "</Points>\n",
        cells_xml,
    ]
    for tag, data in (("PointData", point_data), ("CellData", cell_data)):
        if data:
            parts += [f"<{tag}>\n", *(_data_array(key, val) for key, val in data.items()), f"</{tag}>\n"]
    parts += ["</Piece>\n", "</UnstructuredGrid>\n", "</VTKFile>\n"]
    encoded = "".join(parts).encode("utf-8")
    with open(path, "wb") as fh:
        fh.write(encoded)
    return {"bytes": len(encoded), "sha256": hashlib.sha256(encoded).hexdigest()}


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
