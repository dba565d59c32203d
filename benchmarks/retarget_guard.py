"""Cost of the energy guard of partial retargeting (0 < τ < ∞): before and after the compiled energies,
side by side in one run (run on demand; not a test).

    python benchmarks/retarget_guard.py [--out benchmarks/out] [--sizes 10k 50k] [--repeats 7]
                                        [--blas-threads 1]

The measurement is the ``retarget_guarded`` row of ``benchmarks/flesh_step.py``, on its meshes and states
(``flesh_step.SizeBench``: the limb box with the ``jiggle_limb`` rig and material, mid-swing, the flesh
lagging the bones; hybrid substeps taken one after another give the states): ``FleshModel.retarget(rest,
control, dt, x=x⁺)`` at τ = 50 ms from a rest halfway back to the bind pose (so every tet's blend moves),
``x⁺`` the next substep's positions. Per size, three paths on the same inputs, in every repeat, in a
rotating order (the machine is shared: the per-repeat ratios are what count):

- ``before``: the guard as it was, on a ``backend='numpy'`` model: the compiled blend, a second compiled
  pass for ``Dm*``, then the numpy materials' energies (batched inverse, determinant and SVD) of every
  partially blended tet about the old rest, ``Dm*`` and the new rest, and the bisection
  (``tests/unit/test_flesh.py::guard_reference``, the implementation before this change);
- ``numpy``: ``FleshModel.retarget`` now, ``backend='numpy'`` (the fallback without numba);
- ``numba``: ``FleshModel.retarget`` now, ``backend='numba'`` (the default): the compiled element
  energies, ``Dm*`` from the blend's own pass.

All three must give the same rests (the largest relative difference is recorded). Also measured once per
repeat: the guarded retarget when the animation holds still and the rest has converged to ``Dm*`` (no
tet's blend moves it: one energy pass), and the unguarded blend (the same call without ``x``).

Writes ``retarget_guard.json`` (medians, samples, paired speedups, tets scaled back by the bisection,
load average before and after each size, threads, versions) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests" / "unit"))

import flesh_step  # noqa: E402  (the meshes, states and lagging rest of the flesh benchmark)

TAU = flesh_step.TAU_GUARDED
DEFAULT_SIZES = ["10k", "50k"]


def _load() -> list:
    return [round(v, 2) for v in os.getloadavg()]


def _timed(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return time.perf_counter() - t0, out


def _relative(a, b) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


class GuardBench:
    def __init__(self, label: str, repeats: int):
        from test_flesh import guard_reference

        self.label = label
        self.load_before = _load()
        bench = flesh_step.SizeBench(label)  # the τ = 0 limb; builds, compiles and warms
        for _ in range(repeats + 1):
            bench.substep()
        self.states, self.dts = bench.states, bench.dts
        base = flesh_step.limb_model(flesh_step.SIZES[label], tau=TAU)[0]
        self.models = {b: self._rebuild(base, b) for b in ("numba", "numpy")}
        self.paths = {
            "before": lambda rest, c, dt, x: guard_reference(self.models["numpy"], rest, c, dt, x),
            "numpy": lambda rest, c, dt, x: self.models["numpy"].retarget(rest, c, dt, x=x),
            "numba": lambda rest, c, dt, x: self.models["numba"].retarget(rest, c, dt, x=x),
        }
        self.samples = {k: [] for k in ("before", "numpy", "numba", "numba_still", "unguarded")}
        self.difference = {"numpy_vs_before": 0.0, "numba_vs_before": 0.0}
        self.scaled_back = []
        model = self.models["numba"]
        print(
            f"{label}: {model.n_elements} tets, backends {[m.assembler.backend for m in self.models.values()]}, "
            f"{model.assembler.nthreads} threads; load {self.load_before}",
            flush=True,
        )
        self.sample(0, record=False)  # compile and warm every path

    @staticmethod
    def _rebuild(model, backend):
        """The same limb model with the given assembler backend (``limb_model`` builds 'auto')."""
        from skinsim.model import FleshModel

        return FleshModel(
            points=model.points,
            tets=model.tets,
            materials=model.materials,
            animation=model.animation,
            kinematic=model.kinematic,
            tau=TAU,
            damping_alpha=model.damping_alpha,
            damping_beta=model.damping_beta,
            backend=backend,
        )

    def inputs(self, j: int):
        s, s_next = self.states[j], self.states[j + 1]
        model = self.models["numba"]
        control = model.control(s.t + self.dts[j])
        lagging = 0.5 * (s.rest + model.rest0)  # as flesh_step: halfway back to the bind pose
        return lagging, control, self.dts[j], s_next.x

    def sample(self, j: int, record: bool = True):
        rest, control, dt, x = self.inputs(j)
        names = ["before", "numpy", "numba"]
        names = names[j % 3 :] + names[: j % 3]  # rotate which path goes first
        out = {}
        for name in names:
            t, out[name] = _timed(self.paths[name], rest, control, dt, x)
            if record:
                self.samples[name].append(t)
        model = self.models["numba"]
        t_plain, plain = _timed(model.retarget, rest, control, dt)
        converged = model.retarget(model.retarget(rest, control, None), control, None)  # Dm* exactly
        t_still, still = _timed(model.retarget, converged, control, dt, x=x)
        if record:
            self.samples["unguarded"].append(t_plain)
            self.samples["numba_still"].append(t_still)
            self.scaled_back.append(int(np.any(out["numba"] != plain, axis=(0, 1)).sum()))
            for name in ("numpy", "numba"):
                key = f"{name}_vs_before"
                self.difference[key] = max(self.difference[key], _relative(out[name], out["before"]))
        assert np.array_equal(still, converged)

    def result(self) -> dict:
        m = self.samples
        med = {k: statistics.median(v) for k, v in m.items()}
        pair = lambda a, b: statistics.median([y / x for x, y in zip(m[a], m[b], strict=True)])
        model = self.models["numba"]
        return {
            "label": self.label,
            "tets": model.n_elements,
            "nodes": model.n_points,
            "tau": TAU,
            "partially_blended_tets": int(model._partial_blend.sum()),
            "substep_dt_s": self.dts,
            "seconds": med,
            "samples_s": m,
            "speedup_numba_vs_before": pair("numba", "before"),
            "speedup_numpy_vs_before": pair("numpy", "before"),
            "numba_over_unguarded_blend": pair("unguarded", "numba"),
            "tets_scaled_back_per_sample": self.scaled_back,
            "max_rel_difference": self.difference,
            "load_before": self.load_before,
            "load_after": _load(),
        }


def table(results: list) -> str:
    rows = [
        ("tets", [f"{r['tets']:,}" for r in results]),
        ("before: numpy energies (s)", [f"{r['seconds']['before']:.3f}" for r in results]),
        ("now, backend='numpy' (s)", [f"{r['seconds']['numpy']:.3f}" for r in results]),
        ("now, backend='numba' (ms)", [f"{1e3 * r['seconds']['numba']:.1f}" for r in results]),
        ("  speedup over before (paired median)", [f"{r['speedup_numba_vs_before']:.0f}×" for r in results]),
        ("  unguarded blend, same call without x (ms)", [f"{1e3 * r['seconds']['unguarded']:.1f}" for r in results]),
        ("  held still, rest converged (ms)", [f"{1e3 * r['seconds']['numba_still']:.1f}" for r in results]),
        ("tets scaled back (median)", [f"{statistics.median(r['tets_scaled_back_per_sample'])}" for r in results]),
        ("largest difference from before", [f"{max(r['max_rel_difference'].values()):.0e}" for r in results]),
        ("load average (1 min) after", [f"{r['load_after'][0]:.1f}" for r in results]),
    ]
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"{name:<{width}}  " + "  ".join(f"{c:>9}" for c in cells) for name, cells in rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(HERE / "out"))
    parser.add_argument("--sizes", nargs="+", choices=sorted(flesh_step.SIZES), default=DEFAULT_SIZES)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument(
        "--blas-threads",
        type=int,
        default=None,
        help="run with OPENBLAS_NUM_THREADS/OMP_NUM_THREADS set to this (re-executes)",
    )
    args = parser.parse_args(argv)
    flesh_step.reexec_with_blas_threads(args.blas_threads, __file__, argv)
    if args.repeats < 3:
        parser.error("--repeats must be at least 3")
    import numba
    import scipy
    import skfem

    load_start = _load()
    print(
        f"load average at the start: {load_start} on {os.cpu_count()} cores; numba threads "
        f"{numba.get_num_threads()}; OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}",
        flush=True,
    )
    sizes = sorted(args.sizes, key=lambda s: flesh_step.SIZES[s][0])
    benches = [GuardBench(label, args.repeats) for label in sizes]
    for j in range(args.repeats):  # round-robin over the sizes, as flesh_step
        for b in benches:
            b.sample(j)
    results = [b.result() for b in benches]
    text = table(results)
    print("\n" + text + "\n")
    report = {
        "benchmark": "retarget_guard",
        "repeats": args.repeats,
        "numba_threads": numba.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "load_average_start": load_start,
        "load_average_end": _load(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "skfem": skfem.__version__,
        "machine": platform.machine(),
        "blas_threads_env": {
            k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "NUMBA_NUM_THREADS")
        },
        "results": results,
        "table": text,
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "retarget_guard.json", "w") as fh:
        json.dump(report, fh, indent=1)
    print(f"wrote {out / 'retarget_guard.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
