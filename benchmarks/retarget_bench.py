"""Cost of rest retargeting against the force pass, flesh and skin (run on demand; not a test).

    python benchmarks/retarget_bench.py [--out benchmarks/results] [--sizes 10k 50k] [--repeats 9]
        [--flagship production] [--no-skin]

    git show main:skinsim/_retarget_kernels.py > /tmp/main_kernels.py
    RETARGET_BENCH_BEFORE=/tmp/main_kernels.py NUMBA_NUM_THREADS=2 python benchmarks/retarget_bench.py ...

Flesh: the limb box of ``benchmarks/flesh_step.py`` (``box_tets``, the ``jiggle_limb`` rig and
material, mid-swing, the flesh lagging the bones), at the tutorial's and the flagship's default τ = 0
and, on a second model, at τ = 50 ms (the energy-guarded partial blend); with ``--flagship production``
also the flagship's own flesh at that resolution (its tets in its mesh order, the landing at 1.15 s).
Measured side by side in every repeat, in a rotating order (the machine is shared: the per-repeat
ratios are what count):

- ``force``: ``FusedAssembler.force(x)`` at the rest already set (the element pass alone);
- ``set_rest``: ``FusedAssembler.set_rest(rest)`` (``_retarget_kernels.rest_pass``: what a new rest
  costs the next force call);
- ``kernel_before``: the retarget pass as it was (its Jacobi on 3×3 arrays, ``_kernels._jacobi3``),
  kept here to compare with; ``kernel``: ``_retarget_kernels.retarget_pass`` (the sweeps in registers);
- ``two_passes``: ``retarget_tets_from_positions`` then ``set_rest`` of its result: what a substep's
  retarget at τ = 0 costs in all (another rest set first, untimed);
- ``retarget``: ``FleshModel.retarget(rest, control, dt)`` at τ = 0 (the kernel and its Python), and
  ``compare``: the ``set_rest`` of an equal rest (a full comparison, nothing recomputed);
- ``tell_apart_numpy`` / ``tell_apart``: ``set_rest``'s test of a new rest against the one it holds,
  ``np.array_equal`` of the bits against ``_retarget_kernels.same_bits`` (stops at the first difference);
- ``main_two_passes`` (with ``RETARGET_BENCH_BEFORE``, a copy of another tree's
  ``_retarget_kernels.py``, compiled here): that tree's retarget pass, comparison, rest pass and copy,
  the "before" of a change paired in the same process;
- ``retarget_guarded``: ``FleshModel.retarget(rest, control, dt, x=x⁺)`` at τ = 50 ms from a rest
  halfway back to the bind pose (every tet's blend moves, the guard evaluates energies).

Skin: a sphere surface (``sphere_surface``) of ~20k and ~80k triangles, its rest perturbed and its bound
points moved: ``before`` the numpy chain (``metric``, ``target_metric``, ``retarget_metric``,
``dm_from_metric``), ``compiled`` ``retarget_metric_from_points``.

Writes ``retarget_bench_<threads>t.json`` (medians, samples, paired ratios, load average before and after
each size, threads, versions) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from skinsim.atomic import atomic_open

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import flesh_step  # noqa: E402  (the meshes and states of the flesh benchmark)

DEFAULT_SIZES = ["10k", "50k"]
SKIN_SUBDIVISIONS = {"20k": 5, "80k": 6}
TAU_GUARDED = flesh_step.TAU_GUARDED


def _load() -> list:
    return [round(v, 2) for v in os.getloadavg()]


def _timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _before_kernel():
    """The retarget pass before this change (its Jacobi on arrays), compiled here for the comparison."""
    from numba import njit

    from skinsim._kernels import _jacobi3

    @njit(cache=False, fastmath=False, nogil=True)
    def kernel(Dm, Dm0, Dm0_inv, x, tets, alpha, min_stretch, out, lo, hi):
        floor2 = min_stretch * min_stretch
        C = np.empty((3, 3))
        V = np.empty((3, 3))
        Fa = np.empty((3, 3))
        s = np.empty(3)
        for e in range(lo, hi):
            a = alpha[e] if alpha.shape[0] > 1 else alpha[0]
            n0 = tets[0, e]
            for i in range(3):
                for j in range(3):
                    acc = 0.0
                    for k in range(3):
                        acc += (x[i, tets[k + 1, e]] - x[i, n0]) * Dm0_inv[k, j, e]
                    Fa[i, j] = acc
            for i in range(3):
                for j in range(3):
                    V[i, j] = 1.0 if i == j else 0.0
                    acc = 0.0
                    for k in range(3):
                        acc += Fa[k, i] * Fa[k, j]
                    C[i, j] = acc
            _jacobi3(C, V)
            for k in range(3):
                s[k] = math.sqrt(max(C[k, k], floor2))
            for i in range(3):
                for j in range(3):
                    acc = 0.0
                    for m in range(3):
                        Sim = 0.0
                        for k in range(3):
                            Sim += V[i, k] * s[k] * V[m, k]
                        acc += Sim * Dm0[m, j, e]
                    out[i, j, e] = Dm[i, j, e] + a * (acc - Dm[i, j, e])

    return kernel


def _ratios(samples, num, den):
    return statistics.median(a / b for a, b in zip(samples[num], samples[den], strict=True))


def _main_kernels():
    """``/work/main``-style "before": the retarget and rest passes as ``git show main:`` has them, compiled
    here from that source (the file given by ``--before-kernels``), or None."""
    path = os.environ.get("RETARGET_BENCH_BEFORE")
    if not path:
        return None
    import types

    source = Path(path).read_text().replace("from ._kernels import", "from skinsim._kernels import")
    module = types.ModuleType("retarget_kernels_before")
    exec(compile(source.replace("cache=True", "cache=False"), path, "exec"), module.__dict__)
    return module


def _slabs(kernel, args, count, align):
    from skinsim.assembly import parallel

    T = max(1, min(parallel.default_threads(), count // parallel.MIN_ELEMENTS_PER_THREAD))

    def bound(k):
        return count if k == T else (count * k) // T // align * align

    return parallel.run_tasks([(lambda k=k: kernel(*args, bound(k), bound(k + 1))) for k in range(T)])


def flesh_paths(model, rest, control, dt, before, main):
    """The timed paths of one flesh model at τ = 0 (see the module docstring)."""
    from skinsim import _retarget_kernels
    from skinsim.retarget import retarget_tets_from_positions

    asm, E = model.assembler, model.n_active_elements
    alpha = np.ones(1)
    x_anim = np.ascontiguousarray(control.x_anim)
    args = (rest, model._rest0_active, model._rest0_active_inv, x_anim, model._tets_active, alpha)
    out_before, out_after = np.empty_like(rest), np.empty_like(rest)
    bad, target = np.zeros(E, np.bool_), np.empty((3, 3, 0))
    no, yes = np.zeros(1, np.bool_), np.ones(1, np.bool_)
    state_x = control.x_anim
    paths = {
        "force": lambda: asm.force(state_x),
        "set_rest": lambda: asm.set_rest(rest),
        "kernel": lambda: _retarget_kernels.retarget_pass(*args, no, 1e-3, out_after, bad, target, False, 0, E),
        # the at-once tet's rest as the animated shape itself (``direct``): a gather, no eigen-solve
        "kernel_direct": lambda: _retarget_kernels.retarget_pass(*args, yes, 1e-3, out_after, bad, target, False, 0, E),
        # what a substep's retarget at τ = 0 costs: the retarget pass, then the rest pass of its result
        "two_passes": lambda: asm.set_rest(retarget_tets_from_positions(*args[:5], 1.0)),
        "retarget": lambda: model.retarget(rest, control, dt),
        # set_rest's test of a new rest against the one it holds: numpy's, and the compiled early exit
        "tell_apart_numpy": lambda: np.array_equal(out_after.view(np.int64), asm._rest.view(np.int64)),
        "tell_apart": lambda: _retarget_kernels.same_bits(out_after.view(np.int64), asm._rest.view(np.int64)),
    }
    if before is not None:
        paths["kernel_before"] = lambda: before(*args, 1e-3, out_before, 0, E)
    if main is not None:
        G, V0, hmin = np.empty_like(asm._G), np.empty_like(asm._V0), np.empty_like(asm._hmin)
        keep = np.zeros_like(rest)  # main's copy of the rest set before (another rest: compared, unequal)

        def main_two_passes():  # main's retarget pass, then main's set_rest (compare, rest pass, copy)
            out = np.empty_like(rest)
            since_direct = "direct" in main.retarget_pass.py_func.__code__.co_varnames  # the ref's signature
            rest_args = (*args, no) if since_direct else args
            _slabs(main.retarget_pass, (*rest_args, 1e-3, out, bad, target, False), E, main.CHUNK)
            np.array_equal(out.view(np.int64), keep.view(np.int64))
            _slabs(main.rest_pass, (out, asm._perm, asm._dphi, G, V0, hmin), E, 1)
            return out.copy()

        paths["main_two_passes"] = main_two_passes
    return paths


def flesh_size(label, repeats, before, main, model=None, state=None):
    load_before = _load()
    if model is None:
        model, _, _, p = flesh_step.limb_model(flesh_step.SIZES[label])
        guarded, *_ = flesh_step.limb_model(flesh_step.SIZES[label], tau=TAU_GUARDED)
        state = flesh_step.lagging_state(model, 0.55 * p.motion_time)
    else:
        guarded = None
    asm, E = model.assembler, model.n_active_elements
    dt = 2e-4
    control = model.control(state.t + dt)
    rest = np.ascontiguousarray(state.rest)
    paths = flesh_paths(model, rest, control, dt, before, main)
    if guarded is not None:
        x_next = state.x + dt * state.v
        half_back = np.ascontiguousarray(0.5 * (state.rest + model._rest0_active))
        paths["retarget_guarded"] = lambda: guarded.retarget(half_back, control, dt, x=x_next)
    for fn in paths.values():  # compile and warm
        fn()
    asm.set_rest(rest)
    names = list(paths)
    samples = {k: [] for k in paths}
    for r in range(repeats):
        order = names[r % len(names) :] + names[: r % len(names)]
        for k in order:
            if k in ("set_rest", "two_passes", "retarget"):  # another rest first, untimed
                asm.set_rest(model._rest0_active)
            samples[k].append(_timed(paths[k]))
            if k == "retarget":  # what the next substep's first assembler call then costs: a comparison
                samples.setdefault("compare", []).append(_timed(lambda: asm.set_rest(asm._rest.copy())))
        asm.set_rest(rest)  # force() measures the element pass at the rest already set
    med = {k: statistics.median(v) for k, v in samples.items()}
    ratio = {k: _ratios(samples, k, "force") for k in samples if k != "force"}
    result = {
        "tets": E,
        "threads": asm.nthreads,
        "median_ms": {k: 1e3 * v for k, v in med.items()},
        "samples_ms": {k: [1e3 * s for s in v] for k, v in samples.items()},
        "paired_ratio_to_force": ratio,
        "load_before": load_before,
        "load_after": _load(),
    }
    if "main_two_passes" in samples:
        result["paired_speedup_over_main"] = _ratios(samples, "main_two_passes", "two_passes")
    line = (
        f"flesh {label} ({E} tets, {asm.nthreads} thread(s)): force {med['force'] * 1e3:.2f} ms; "
        f"retarget + rest pass: two passes {med['two_passes'] * 1e3:.2f} ms ({ratio['two_passes']:.2f}× force), "
        f"FleshModel.retarget {med['retarget'] * 1e3:.2f} ms ({ratio['retarget']:.2f}×), set_rest of an equal "
        f"rest {ratio['compare']:.3f}×, telling a new one apart {ratio['tell_apart_numpy']:.3f}× -> "
        f"{ratio['tell_apart']:.4f}×"
    )
    if "main_two_passes" in samples:
        line += f"; main {med['main_two_passes'] * 1e3:.2f} ms ({ratio['main_two_passes']:.2f}×), "
        line += f"×{result['paired_speedup_over_main']:.2f} paired"
    if guarded is not None:
        line += f"; guarded/force {ratio['retarget_guarded']:.2f}"
    print(line + f"; load {load_before} -> {result['load_after']}", flush=True)
    return result


def flagship_size(resolution, repeats, before, main):
    """The flagship's flesh at ``resolution`` (its tets, rig and landing window), the same paths."""
    from skinsim.cases.tutorial import flagship

    scene = flagship.build(flagship.Params(resolution=resolution, frames=1))
    model = scene.flesh
    state = model.initial_state(1.15)  # the landing, as benchmarks/frame_cost.py
    return flesh_size(f"flagship-{resolution}", repeats, before, main, model=model, state=state)


def skin_size(label, repeats):
    from skinsim.mesh import sphere_surface
    from skinsim.retarget import dm_from_metric, metric, retarget_metric, retarget_metric_from_points, target_metric

    load_before = _load()
    surface = sphere_surface(radius=0.1, subdivisions=SKIN_SUBDIVISIONS[label])
    tris, P = np.ascontiguousarray(surface.triangles), surface.points
    rng = np.random.default_rng(0)
    E = np.stack([P[:, tris[1]] - P[:, tris[0]], P[:, tris[2]] - P[:, tris[0]]], axis=1)
    Dm = dm_from_metric(metric(E) * (1.0 + 0.02 * rng.uniform(-1, 1, (1, 1, tris.shape[1]))))
    points = P * (1.0 + 0.05 * rng.uniform(-1, 1, P.shape))
    alpha = 0.01

    def before():
        return dm_from_metric(retarget_metric(metric(Dm), target_metric(np.take(points, tris, axis=1)), alpha))

    def compiled():
        return retarget_metric_from_points(Dm, points, tris, alpha)

    a, b = before(), compiled()
    difference = float(np.max(np.abs(a - b)) / np.max(np.abs(a)))
    samples = {"before": [], "compiled": []}
    for r in range(repeats):
        for k in ("before", "compiled") if r % 2 == 0 else ("compiled", "before"):
            samples[k].append(_timed(before if k == "before" else compiled))
    med = {k: statistics.median(v) for k, v in samples.items()}
    T = tris.shape[1]
    result = {
        "triangles": T,
        "median_ms": {k: 1e3 * v for k, v in med.items()},
        "ns_per_triangle": {k: 1e9 * v / T for k, v in med.items()},
        "samples_ms": {k: [1e3 * s for s in v] for k, v in samples.items()},
        "paired_speedup": _ratios(samples, "before", "compiled"),
        "max_relative_difference": difference,
        "load_before": load_before,
        "load_after": _load(),
    }
    print(
        f"skin {label} ({T} triangles): {med['before'] * 1e3:.2f} -> {med['compiled'] * 1e3:.2f} ms "
        f"(×{result['paired_speedup']:.1f} paired, {result['ns_per_triangle']['compiled']:.0f} ns/triangle); "
        f"max rel diff {difference:.1e}; load {load_before} -> {result['load_after']}",
        flush=True,
    )
    return result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE / "results")
    parser.add_argument("--sizes", nargs="+", default=DEFAULT_SIZES, choices=sorted(flesh_step.SIZES))
    parser.add_argument("--skin-sizes", nargs="+", default=sorted(SKIN_SUBDIVISIONS), choices=sorted(SKIN_SUBDIVISIONS))
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--flagship", nargs="*", default=[], help="flagship resolutions to time too (production)")
    parser.add_argument("--no-skin", action="store_true")
    args = parser.parse_args(argv)
    import numba

    import skinsim

    before, main = _before_kernel(), _main_kernels()
    report = {
        "flesh": {label: flesh_size(label, args.repeats, before, main) for label in args.sizes},
        "flagship": {r: flagship_size(r, args.repeats, before, main) for r in args.flagship},
        "skin": {} if args.no_skin else {label: skin_size(label, args.repeats) for label in args.skin_sizes},
        "repeats": args.repeats,
        "numba_threads": int(numba.config.NUMBA_NUM_THREADS),
        "cpu_count": os.cpu_count(),
        "versions": {"python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__},
        "skinsim": skinsim.__version__,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"retarget_bench_{report['numba_threads']}t.json"
    with atomic_open(path) as fh:  # whole or not at all
        fh.write(json.dumps(report, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
