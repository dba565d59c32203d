"""Caches on disk: VTU frame series (meshio), USD stages (usd-core), JSON reports; atomic writes.

Everything this package writes goes to a temporary file beside its target, which is then renamed over
it (``os.replace``), so a reader, a second run of a distributed task or a crash never sees a half
written file: a failed write leaves the old target as it was and no temporary file behind.

Arrays come in in the library's layout, positions ``(3, N)`` (m), per-point fields ``(N,)`` or
``(k, N)``, per-cell fields ``(E,)`` or ``(k, E)``, connectivity ``(4, E)`` / ``(3, T)``; they are
turned into the file formats' ``(N, k)`` layout here, and back on reading. The package knows nothing
of materials, integrators or time stepping, and touches only the files it is asked to write or read.

One module per format: :mod:`.vtu` (frame series with a ``.pvd`` index), :mod:`.usd` (stages),
:mod:`.jsonfile` (reports), :mod:`.pipeline` (a USD layer over a user's input stage, OBJ/PLY
sequences); :mod:`.layout` holds the array checks and transposes the first two share.
Every name is importable from ``skinsim.io``.

``usd-core`` is an optional extra (``pip install "skinsim[usd]"``): ``pxr`` is imported only when a
USD function is called.
"""

from ..atomic import atomic_open, atomic_write
from .jsonfile import _plain as _plain  # the run layer's JSON-ready values (runner, sweep)
from .jsonfile import write_json
from .pipeline import LayerMesh, write_mesh_sequence, write_over_layer
from .usd import USD_INSTALL_HINT, UsdWriter, read_usd_points, read_usd_primvars
from .usd import _chunk_records as _chunk_records  # a resume checks a USD run's chunks
from .usd import _open_stage as _open_stage  # pictures reads a stage's metadata
from .vtu import FrameWriter, read_frame, read_series

__all__ = [
    "atomic_write",
    "atomic_open",
    "FrameWriter",
    "read_frame",
    "read_series",
    "UsdWriter",
    "read_usd_points",
    "read_usd_primvars",
    "write_json",
    "USD_INSTALL_HINT",
    "LayerMesh",
    "write_over_layer",
    "write_mesh_sequence",
]
