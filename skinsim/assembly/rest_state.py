"""The fused assembler's rest state: the measures of a rest ``Dm`` and when they are recomputed.

:class:`~skinsim.assembly.FusedAssembler` keeps, in its own element order, the rest gradients
``G = Dm⁻ᵀ ∇̂φ`` (d, nn, E), the rest measures ``V0 = |det Dm| / d!`` and the minimum heights
``1 / max_a |G_a|`` (E,) of the rest last set, and a copy of that rest: a ``Dm`` equal to it bit for bit
recomputes nothing. The measures come from the compiled ``_retarget_kernels.rest_pass`` (numba) or
:func:`.numpy_backend.rest_measures`, or from a caller that computed them already in the same pass as
the rest itself (``_retarget_kernels.retarget_rest_pass``, the flesh's retarget at τ = 0): it fills the
spare buffers :func:`workspace` lends it and hands them back to :func:`set_rest`, which swaps them in.
Touches only the assembler it is given.
"""

from __future__ import annotations

import numpy as np

from . import numpy_backend, parallel

try:  # the approved accelerator; everything works without it (backend='numpy')
    from skinsim import _retarget_kernels
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _retarget_kernels = None  # type: ignore[assignment]


def set_rest(asm, Dm, measures=None) -> None:
    """Make ``Dm`` (d, d, E) the rest of ``asm``: its ``G``, ``V0`` and minimum heights.

    ``measures = (G, V0, hmin)``: the spare buffers of :func:`workspace`, filled by the caller with the
    measures of exactly this ``Dm`` (no rest pass, no comparison). Otherwise a ``Dm`` equal bit for bit
    to the rest last set (kept as a copy: a rest changed in place is a new rest) recomputes nothing; the
    comparison costs ~3% of the rest pass. Raises ``ValueError`` naming the elements whose ``Dm`` is
    singular.
    """
    Dm = np.asarray(Dm, dtype=np.float64)
    d = asm.dim
    if Dm.shape != (d, d, asm.nelems):
        raise ValueError(f"Dm must have shape {(d, d, asm.nelems)}, got {Dm.shape}")
    if measures is not None:
        spare = workspace(asm)
        if spare is None or len(measures) != 3 or any(m is not s for m, s in zip(measures, spare[2:], strict=False)):
            raise ValueError("set_rest: measures must be the buffers rest_workspace() lent, filled for this Dm")
        asm._spare_measures = (asm._G, asm._V0, asm._hmin)
        asm._G, asm._V0, asm._hmin = measures
        _keep(asm, Dm)
        return
    if asm._rest is not None and np.array_equal(Dm.view(np.int64), asm._rest.view(np.int64)):
        return  # bit for bit the rest set (a NaN never is: it raised)
    asm._rest = None  # nothing valid is set until the measures are
    if asm.backend == "numba":
        Dm, E, T = np.ascontiguousarray(Dm), asm.nelems, asm._threads()
        args = (Dm, asm._perm, asm._dphi, asm._G, asm._V0, asm._hmin)

        def slab(k):
            return lambda: _retarget_kernels.rest_pass(*args, (E * k) // T, (E * (k + 1)) // T)

        bad = sum(parallel.run_tasks([slab(k) for k in range(T)]))
    else:
        bad = numpy_backend.rest_measures(asm, Dm)
    if bad:
        which = numpy_backend.singular_rests(Dm)
        raise ValueError(
            f"singular rest matrices Dm at elements {which[:10].tolist()}{' ...' if which.size > 10 else ''}"
        )
    _keep(asm, Dm)


def _keep(asm, Dm) -> None:
    """The copy of the rest set that the next :func:`set_rest` compares with (its buffer reused)."""
    keep = asm._rest_copy
    if keep is None or keep.shape != Dm.shape:
        keep = asm._rest_copy = np.empty_like(Dm)
    np.copyto(keep, Dm)
    asm._rest = keep


def workspace(asm):
    """``(slot, dphi, G, V0, hmin)`` for a caller that computes a rest's measures itself, or None
    (the numpy backend, membranes).

    ``slot`` (E,) int: mesh element ``e`` is element ``slot[e]`` of the assembler's order; ``dphi``
    (3, 4) the reference gradients; ``G`` (3, 4, E), ``V0``, ``hmin`` (E,) spare buffers in the
    assembler's order, not in use (:func:`set_rest` with ``measures`` swaps them with the ones in use).
    """
    if asm.backend != "numba" or asm.dim != 3:
        return None
    if asm._spare_measures is None:
        slot = np.empty_like(asm._perm)
        slot[asm._perm] = np.arange(asm.nelems)
        asm._slot = slot
        asm._spare_measures = (np.empty_like(asm._G), np.empty_like(asm._V0), np.empty_like(asm._hmin))
    return (asm._slot, asm._dphi, *asm._spare_measures)
