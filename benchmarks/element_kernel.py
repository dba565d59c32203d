"""Pieces of ``assembly_bench.py --element-pass`` (issue 15, item 5): the element kernel of a git ref
as the "before", and the phase breakdown of the 3D lane pipeline by the cycle counter.

- :func:`kernels_at`: ``skinsim/_kernels.py`` as it is at a git ref (default ``main``), imported as a
  module of its own (``_kernels_before``) whose ``element_pass`` has the signature of today's: swapped
  into :mod:`skinsim.assembly.fused` for a call, it gives the before of a paired measurement in the
  same process, on the same inputs (compiled afresh, ~30 s: numba's disk cache of it is off).
- :func:`phase_cycles`: the stages of ``_kernels.element_pass`` for tets with the step bounds (what
  ``FleshModel.stable_dt`` runs, the soft path's too), chunk by chunk in its order, with the CPU's cycle counter
  (``llvm.readcyclecounter``, a few tens of cycles a read, ~12 reads per 64 tets) read between
  stages: the share of each stage in one pass. It mirrors the pass's calls; a change of the pass's
  stages must be made here too (:data:`PHASES` names them).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from skinsim import _kernels as K

ROOT = Path(__file__).resolve().parents[1]
PHASES = (
    "load (x, v, G, V0 gathers)",
    "F",
    "strain rate",
    "Jacobi start",
    "Jacobi sweeps (whole chunk)",
    "Jacobi stragglers",
    "SVD finish (sort, U, S)",
    "SVD fallback (svd3)",
    "warm-start store",
    "stress + wave modulus",
    "element forces + scatter",
    "step bounds",
    "polar rotation (soft chunks, Newton)",
    "soft-phase certificate + stress",
    "CFL-critical test",
)


def kernels_at(ref: str = "main"):
    """The module ``skinsim/_kernels.py`` of git ``ref``, imported apart (compiled on first use)."""
    src = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{ref}:skinsim/_kernels.py"], capture_output=True, text=True, check=True
    ).stdout.replace("cache=True", "cache=False")  # compiled afresh: no disk cache of a module outside the package
    folder = Path(tempfile.gettempdir()) / "skinsim_kernels_before"
    folder.mkdir(exist_ok=True)
    path = folder / "_kernels_before.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("_kernels_before", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    today = K.element_pass.py_func.__code__.co_argcount
    theirs = module.element_pass.py_func.__code__.co_argcount
    if theirs < today:  # an older pass without today's trailing arguments (the inline rest): drop them
        older = module.element_pass
        module.element_pass = lambda *args: older(*args[:theirs])
    return module


@intrinsic
def _cycles(typingctx):
    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter")
        return builder.call(fn, [])

    return types.uint64(), codegen


@njit(nogil=True)
def _phases(x, t, G, V0, mat, params, Vw, warm, elems, lo_g, hi_g, f, v, perm, density, size, cfl, rate, cyc, bounds):
    CH = K.CHUNK
    buf = np.empty(K._ROWS3 * CH)
    side = np.empty(K._ROWS3 * CH)
    idx = np.empty(CH, np.int64)
    sweeps = 0
    soft_chunks = 0
    for lo in range(lo_g, hi_g, CH):
        n = min(CH, hi_g - lo)
        c0 = _cycles()
        K._load3(buf, x, v, True, t, G, V0, Vw, warm, elems, lo, n, False)
        c1 = _cycles()
        K._F_lanes3(buf, n)
        c2 = _cycles()
        K._rate_lanes3(buf, n)
        c3 = _cycles()
        cyc[0] += c1 - c0
        cyc[1] += c2 - c1
        cyc[2] += c3 - c2
        p = params[mat[elems[lo]]]  # one material per chunk (the benchmark's limb has one)
        if not warm:  # the soft phase without the SVD, as element_pass takes it
            K._polar_lanes3(buf, n)
            s1 = _cycles()
            soft = K._soft_lanes3(buf, p, n) == 0
            s2 = _cycles()
            soft = soft and not K._cfl_critical3(buf, elems, lo, n, perm, density, size, cfl, bounds)
            s3 = _cycles()
            cyc[12] += s1 - c3
            cyc[13] += s2 - s1
            cyc[14] += s3 - s2
            if soft:
                soft_chunks += 1
                K._fe_lanes3(buf, n)
                K._scatter3(buf, f, t, elems, lo, n)
                s4 = _cycles()
                K._bound_lanes(buf, elems, lo, n, 3, perm, density, size, cfl, rate, bounds, False)
                s5 = _cycles()
                cyc[10] += s4 - s3
                cyc[11] += s5 - s4
                continue
            c3 = _cycles()
        K._jacobi_start3(buf, n, warm)
        c4 = _cycles()
        cyc[3] += c4 - c3
        c5 = c4
        for _ in range(K.MAX_SWEEPS):
            unconverged = K._jacobi_unconverged3(buf, n)
            if unconverged == 0:
                break
            if 4 * unconverged <= n:
                c5 = _cycles()
                K._jacobi_stragglers3(buf, side, idx, n)
                break
            sweeps += 1
            K._jacobi_sweep3(buf, n)
        c6 = _cycles()
        if c5 == c4:
            c5 = c6
        K._svd_finish3(buf, n)
        c7 = _cycles()
        K._svd_fallback3(buf, n)
        c8 = _cycles()
        if warm:
            K._store_V3(buf, Vw, elems, lo, n)
        c9 = _cycles()
        cyc[4] += c5 - c4
        cyc[5] += c6 - c5
        cyc[6] += c7 - c6
        cyc[7] += c8 - c7
        cyc[8] += c9 - c8
        K._stress_wave_lanes3(buf, p, n)
        c10 = _cycles()
        K._fe_lanes3(buf, n)
        K._scatter3(buf, f, t, elems, lo, n)
        c11 = _cycles()
        K._bound_lanes(buf, elems, lo, n, 3, perm, density, size, cfl, rate, bounds)
        c12 = _cycles()
        cyc[9] += c10 - c9
        cyc[10] += c11 - c10
        cyc[11] += c12 - c11
    return sweeps, soft_chunks


def phase_cycles(asm, x, v, density, size, cfl, max_strain_step, Vw=None):
    """(cycles per phase (len(PHASES),), whole-chunk sweeps per SVD chunk, share of the chunks taken
    by the soft path): one pass of ``asm`` (a tet FusedAssembler of one material, rest set) at
    ``x``, ``v`` (3, N), on one thread; ``Vw`` the warm start (copied; ``None``: cold, as a
    FleshModel runs, and then the soft path is tried on every chunk, as ``element_pass`` does)."""
    if len(asm.materials) != 1 or asm.dim != 3:
        raise ValueError("phase_cycles: a tet assembler of one material")
    warm = Vw is not None
    Vw = np.array(Vw, dtype=np.float64) if warm else np.zeros((9, 0))
    cyc = np.zeros(len(PHASES), np.uint64)
    f = np.zeros((asm.nnodes, 3))
    bounds = np.array([np.inf, np.inf, np.inf, -np.inf])
    E = asm.nelems
    sweeps, soft = _phases(
        np.ascontiguousarray(x.T),
        asm._t,
        asm._G,
        asm._V0,
        asm._mat,
        asm._params,
        Vw,
        warm,
        asm._elements,
        0,
        E,
        f,
        np.ascontiguousarray(v.T),
        asm._perm,
        np.ascontiguousarray(density, dtype=np.float64),
        np.ascontiguousarray(size, dtype=np.float64),
        float(cfl),
        float(max_strain_step),
        cyc,
        bounds,
    )
    chunks = -(-E // K.CHUNK)
    return cyc.astype(np.float64), sweeps / max(1, chunks - soft), soft / max(1, chunks)
