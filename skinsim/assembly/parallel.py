"""The assembler's parallel machinery: a small thread pool, the race-free schedule of element blocks
for the parallel tangent and the fixed CSR pattern they write into, and the Morton (Z-order) element
ordering.

Used by :mod:`.fused` and by the compiled retargeting pass (:mod:`skinsim.retarget`); touches no
mesh or material.
"""

from __future__ import annotations

import os
import queue
import threading

import numpy as np
from numpy import ndarray

try:  # the thread count of the compiled kernels; without numba, the cores
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None  # type: ignore[assignment]

__all__ = [
    "MIN_ELEMENTS_PER_THREAD",
    "default_threads",
    "run_tasks",
    "run_slabs",
    "tangent_schedule",
    "morton_order",
    "element_order",
    "csr_pattern",
]

# Below this many elements per thread a pass runs on the calling thread only (a thread handoff
# costs tens of microseconds).
MIN_ELEMENTS_PER_THREAD = 2048

_lanes_lock = threading.Lock()
_lanes: list = []  # one input queue per helper thread (daemons, started on first need)
_here = threading.local()  # ``solo``: when this thread runs its passes' tasks itself (keep_to_this_thread)
if hasattr(os, "register_at_fork"):  # a forked child has none of the parent's threads: start its own
    os.register_at_fork(after_in_child=_lanes.clear)


def _lane_loop(inbox: queue.SimpleQueue) -> None:
    while True:
        k, task, done, claim = inbox.get()
        if not claim.acquire(blocking=False):
            continue  # its caller ran it already (it found this lane busy with another caller's task)
        try:
            done.put((k, True, task()))
        except BaseException as error:  # handed back to the caller, which raises it
            done.put((k, False, error))


def keep_to_this_thread(when=True) -> None:
    """From now on, whenever ``when`` holds (a bool, or a callable asked at every call), the calling
    thread runs every task of its :func:`run_tasks` calls itself, in order, and leaves the helper
    threads to the others: the frame loop's low-priority skin thread, which must not take the
    flesh's helper while the flesh steps but takes it while the flesh waits. ``False``: the helpers
    again. The results are the same: a task's do not depend on its thread."""
    _here.solo = when if callable(when) else bool(when)


def start_helpers(count: int) -> list:
    """The first ``count`` helper threads' input queues, starting those not running yet. A thread
    starts with its creator's priority, so the frame loop's skin thread starts them before it
    lowers its own (a helper of the flesh's must not inherit the skin's nice value)."""
    with _lanes_lock:
        while len(_lanes) < count:
            inbox: queue.SimpleQueue = queue.SimpleQueue()
            threading.Thread(target=_lane_loop, args=(inbox,), name=f"skinsim-asm-{len(_lanes)}", daemon=True).start()
            _lanes.append(inbox)
        return _lanes[:count]


def default_threads() -> int:
    if numba is not None:
        return int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
    return os.cpu_count() or 1


def run_tasks(tasks):
    """Run callables concurrently (the kernels release the GIL); the first on this thread; their
    results in order (the first exception raised again, after every task ended).

    The others go to long-lived helper threads through a queue each (a task carries its own reply
    queue, so concurrent callers do not mix their results): a handoff costs ~20 µs against ~60 µs
    through a ``ThreadPoolExecutor``'s futures, and a substep runs a few such passes per layer.
    Each task runs once, on whichever thread claims it first: after its own, the caller takes back
    every task no helper has started (a helper busy with another caller's task, as when the frame
    loop runs the flesh and the skin at once), so no caller waits behind another's work. A task's
    result does not depend on the thread that runs it."""
    if len(tasks) == 1:
        return [tasks[0]()]
    solo = getattr(_here, "solo", False)
    if solo() if callable(solo) else solo:
        results, failure = [], None
        for task in tasks:
            try:
                results.append(task())
            except BaseException as error:
                results.append(None)
                failure = failure or error
        if failure is not None:
            raise failure
        return results
    lanes = start_helpers(len(tasks) - 1)
    done: queue.SimpleQueue = queue.SimpleQueue()
    claims = [threading.Lock() for _ in tasks]
    for k, (inbox, task) in enumerate(zip(lanes, tasks[1:], strict=True), start=1):
        inbox.put((k, task, done, claims[k]))
    results: list = [None] * len(tasks)
    failure = None
    helped = 0
    for k, task in enumerate(tasks):
        if k and not claims[k].acquire(blocking=False):
            helped += 1  # a helper has it: its result comes through ``done``
            continue
        try:
            results[k] = task()
        except BaseException as error:
            if failure is None:
                failure = error
    for _ in range(helped):
        k, ok, value = done.get()
        if ok:
            results[k] = value
        elif failure is None:
            failure = value
    if failure is not None:
        raise failure
    return results


def run_slabs(pass_over, count: int, align: int = 1) -> list:
    """``pass_over(lo, hi)`` over disjoint ranges covering ``count`` items, on this module's threads
    (as many as the kernels' thread count allows at ``MIN_ELEMENTS_PER_THREAD`` items each); the
    results, in range order. Every range but the last starts and ends at a multiple of ``align`` (a
    kernel's chunk: an item's chunk, and so its numbers, do not depend on the thread count)."""
    T = max(1, min(default_threads(), count // MIN_ELEMENTS_PER_THREAD))

    def bound(k):
        return count if k == T else (count * k) // T // align * align

    return run_tasks([lambda k=k: pass_over(bound(k), bound(k + 1)) for k in range(T)])


def _slab_phases(elems: ndarray, t: ndarray, nnodes: int, T: int):
    """Cut ``elems`` (in order) into 2T slabs: two phases (even, odd slabs) of node-disjoint groups.

    Returns ``(groups, deferred)``: per phase the T groups of its slabs without the elements that
    touch a node another slab of the same phase also touches, and those deferred elements.
    """
    B = 2 * T
    bounds = (np.arange(B + 1) * elems.size) // B
    block = np.repeat(np.arange(B), np.diff(bounds))
    deferred = np.zeros(elems.size, bool)
    for phase in range(2):
        mine = np.flatnonzero(block % 2 == phase)
        nodes = t[:, elems[mine]]
        blocks = np.broadcast_to(block[mine], nodes.shape).ravel()
        lo = np.full(nnodes, B, np.int64)
        hi = np.full(nnodes, -1, np.int64)
        np.minimum.at(lo, nodes.ravel(), blocks)
        np.maximum.at(hi, nodes.ravel(), blocks)
        deferred[mine] = (lo != hi)[nodes].any(axis=0)
    groups = [
        [elems[bounds[b] : bounds[b + 1]][~deferred[bounds[b] : bounds[b + 1]]] for b in range(phase, B, 2)]
        for phase in range(2)
    ]
    return groups, elems[deferred]


def tangent_schedule(
    t: ndarray, nnodes: int, nthreads: int, key: ndarray | None = None, locality: ndarray | None = None, levels: int = 4
):
    """A race-free parallel schedule of element blocks: ``(phase_ptr, group_ptr, order)``.

    Phases run one after the other; the groups of a phase (``order[group_ptr[g]:group_ptr[g+1]]``
    for ``g`` in ``phase_ptr[p]:phase_ptr[p+1]``) share no node, so one thread per group writes its
    element blocks without atomics. The elements, sorted by ``key`` (E,) (default: mesh order; the
    assembler passes the rest centroids' coordinate along the longest axis), are cut into
    ``2 nthreads`` slabs: even slabs form one phase, odd slabs the next, so for slabs thicker than
    an element everything runs in two parallel regions. Elements touching a node that two slabs of
    their phase share are scheduled the same way again (``levels`` times), and what is left runs as
    one serial group. Within a group the elements follow ``locality`` (an ordering of all elements,
    e.g. :func:`morton_order`) when given.
    """
    nn, E = t.shape
    T = max(1, int(nthreads))
    phases = []
    rest = np.arange(E) if key is None else np.argsort(key, kind="stable")
    for _ in range(levels):
        if rest.size < 2 * T:
            break
        groups, rest = _slab_phases(rest, t, nnodes, T)
        phases.extend(groups)
    if rest.size:
        phases.append([rest])
    phase_ptr = np.zeros(len(phases) + 1, np.int64)
    np.cumsum([len(p) for p in phases], out=phase_ptr[1:])
    flat = [g for p in phases for g in p]
    if locality is not None:
        rank = np.empty(E, np.int64)
        rank[np.asarray(locality)] = np.arange(E)
        flat = [g[np.argsort(rank[g], kind="stable")] for g in flat]
    group_ptr = np.zeros(len(flat) + 1, np.int64)
    np.cumsum([g.size for g in flat], out=group_ptr[1:])
    order = np.concatenate(flat) if flat else np.zeros(0, np.int64)
    return phase_ptr, group_ptr, np.ascontiguousarray(order, dtype=np.int64)


def morton_order(points: ndarray, bits: int = 10) -> ndarray:
    """Indices sorting points (d, n) along a Z-order (Morton) curve of ``2^bits`` cells per axis."""
    points = np.asarray(points, dtype=np.float64)
    if points.shape[1] == 0:
        return np.zeros(0, np.int64)
    lo = points.min(axis=1, keepdims=True)
    span = np.maximum(np.ptp(points, axis=1, keepdims=True), np.finfo(float).tiny)
    cells = np.minimum(((points - lo) / span * (1 << bits)).astype(np.int64), (1 << bits) - 1)
    code = np.zeros(points.shape[1], np.int64)
    for b in range(bits):
        for axis in range(points.shape[0]):
            code |= ((cells[axis] >> b) & 1) << (points.shape[0] * b + axis)
    return np.argsort(code, kind="stable")


def element_order(points: ndarray, t: ndarray) -> ndarray:
    """The fused assembler's element numbering of elements ``t`` (nn, E) on ``points`` (d, N): their
    rest centroids along a Z-order curve (:func:`morton_order`). A mesh whose elements are already in
    this order (a case may sort them so) runs with the identity permutation: its per-element arrays
    then map into the kernels without a gather."""
    centroids = np.asarray(points, dtype=np.float64)[:, t].mean(axis=1)
    return morton_order(centroids)


def csr_pattern(t: ndarray, nnodes: int):
    """The fixed CSR pattern of the dof matrix of elements ``t`` (nn, E) and where each element's node
    blocks go in it: ``(indptr, indices, nnz, block_slot, row_stride)``.

    Dof row ``3n + c`` holds the columns ``3m + k`` of the neighbours ``m`` of node ``n`` (sorted),
    ``k = 0..2``; ``block_slot[a, b, e]`` is the data slot of entry (0, 0) of the node block
    ``(t[a, e], t[b, e])``, entry ``(c, k)`` of it at ``+ row_stride[t[a, e]] c + k`` (what the
    race-free schedule's groups write through). Index arrays int32 where they fit.
    """
    N = nnodes
    nn, E = t.shape
    rows = np.broadcast_to(t[:, None, :], (nn, nn, E))
    cols = np.broadcast_to(t[None, :, :], (nn, nn, E))
    keys = (rows.astype(np.int64) * N + cols).ravel()
    node_keys, q = np.unique(keys, return_inverse=True)
    q = q.reshape(nn, nn, E)
    node_rows = node_keys // N
    node_cols = node_keys - node_rows * N
    nptr = np.zeros(N + 1, np.int64)
    np.cumsum(np.bincount(node_rows, minlength=N), out=nptr[1:])
    deg = np.diff(nptr)
    nnz = 9 * int(nptr[-1])
    index_type = np.int32 if max(nnz, 3 * N) < np.iinfo(np.int32).max else np.int64
    indptr = np.empty(3 * N + 1, np.int64)
    indptr[:-1] = (9 * nptr[:-1, None] + 3 * deg[:, None] * np.arange(3)[None, :]).ravel()
    indptr[-1] = nnz
    local = np.arange(node_keys.size) - nptr[node_rows]
    start = (
        (9 * nptr[node_rows])[:, None, None]
        + 3 * deg[node_rows][:, None, None] * np.arange(3)[None, :, None]
        + 3 * local[:, None, None]
        + np.arange(3)[None, None, :]
    )
    indices = np.empty(nnz, index_type)
    indices[start.ravel()] = np.broadcast_to(
        (3 * node_cols)[:, None, None] + np.arange(3)[None, None, :], start.shape
    ).ravel()
    block_slot = np.ascontiguousarray((6 * nptr[rows] + 3 * q).astype(index_type))
    return indptr.astype(index_type), indices, nnz, block_slot, (3 * deg).astype(index_type)
