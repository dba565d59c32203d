"""Speed of the fused P1 assembler against scikit-fem's own assembly (run on demand, not a test).

For tet boxes of ~10k, ~50k and ~200k elements (``MeshTet.init_tensor``), the median of
``--repeats`` timings of:

- the **force pass** (``Biphasic``, with its invertible SVD): the fused assembler with the compiled
  kernels (cold SVD, and warm-started as in a time loop where x changes a little per call; on
  ``--threads`` threads and on one), with the numpy backend, and scikit-fem's ``LinearForm``
  ``internal_force``; the scikit-fem time counts its material evaluation (``F`` from the basis,
  ``P = material.stress(F)``), reported apart as well;
- the **projected tangent**: the fused assembler (both backends) against scikit-fem's
  ``BilinearForm`` ``tangent_stiffness`` with ``A = material.tangent(F)`` (material time counted).

scikit-fem runs with ``intorder=1`` (F is constant on a P1 tet: one point gives the same vector and
matrix as the default four, at a quarter of its work), its best case. The fused results are checked
against it at every size. Writes ``assembly_bench.json`` and ``assembly_bench.png`` to ``--out``.

    python benchmarks/assembly_bench.py [--out benchmarks/out] [--repeats 5] [--sizes 12 20 32]

Every timing is recorded as the median wall time (``*_s``, the numbers the targets are about) and
the median CPU time of the process (``*_s_cpu``; for the one-thread runs this is the cost on an idle
core). The machine's load average is recorded too: on a shared machine other processes inflate the
wall times and take away the second core.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

# The baselines' batched 3×3 SVDs and sparse assembly gain nothing from BLAS threads, and OpenBLAS
# threads spin after each call, taking the second core from the fused kernels' threads. Set before
# numpy loads OpenBLAS; an explicit setting in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

# Before numba is imported by skinsim: the thread count of the kernels can be set from the CLI.
_parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
_parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out")
_parser.add_argument("--repeats", type=int, default=5)
_parser.add_argument(
    "--sizes",
    type=int,
    nargs="+",
    default=[12, 20, 32],
    help="cubes per side; 6 tets per cube (12, 20, 32 → 10k, 48k, 197k tets)",
)
_parser.add_argument("--threads", type=int, default=None, help="kernel threads (default: cores)")
_parser.add_argument(
    "--reference-repeats", type=int, default=None, help="repeats of the scikit-fem timings (default: --repeats)"
)
_parser.add_argument(
    "--element-pass",
    action="store_true",
    help="instead: the flesh element pass at 50k tets, the kernel of --before against this one, paired, "
    "1 vs 2 threads, and its phase breakdown (writes benchmarks/results/element_pass.json)",
)
_parser.add_argument("--before", default="main", help="git ref of the 'before' kernel of --element-pass")
_parser.add_argument(
    "--hybrid-substep",
    action="store_true",
    help="instead: the whole hybrid flesh substep at 50k tets over the force pass, its phases, with and "
    "without the rest pass, and 1 vs 2 threads (writes benchmarks/results/hybrid_substep.json)",
)


SUBSTEPS = 6  # --element-pass: the inputs, hybrid substeps from the limb's mid-swing state


def _median_time(fn, repeats):
    """Median wall time and median CPU time of this process (all its threads), s."""
    wall, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def _timed(row, key, fn, repeats):
    row[key], row[key + "_cpu"] = _median_time(fn, repeats)


def run(args):
    import scipy.sparse as sp
    from skfem import MeshTet, asm

    import skinsim
    from skinsim.assembly import FusedAssembler
    from skinsim.forms import internal_force, tangent_stiffness
    from skinsim.mapping import deformation_gradient, tet_basis, to_dofs
    from skinsim.materials import Biphasic

    material = Biphasic(
        youngs_modulus=2e4,
        poisson_ratio=0.45,
        stiffening=10.0,
        stretch_threshold=0.05,
        volume_threshold=0.05,
        transition_width=0.05,
    )
    repeats = max(5, args.repeats)
    ref_repeats = max(1, args.reference_repeats or repeats)
    rows = []
    for n in args.sizes:
        mesh = MeshTet.init_tensor(*[np.linspace(0.0, 1.0, n + 1)] * 3)
        basis = tet_basis(mesh, intorder=1)
        E, N = mesh.t.shape[1], mesh.p.shape[1]
        rng = np.random.default_rng(0)
        # a deformed state: a rotation, a stretch into the stiff phase, and 3 % jitter of the mesh
        # spacing (some elements compressed, a few near inversion)
        c, s = np.cos(0.3), np.sin(0.3)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        x = R @ (np.diag([1.1, 0.95, 1.0]) @ mesh.p) + 0.03 / n * rng.standard_normal(mesh.p.shape)
        x = np.ascontiguousarray(x)
        row = {"cubes_per_side": n, "elements": E, "nodes": N, "dofs": 3 * N}
        print(f"--- {E} tets, {N} nodes", flush=True)

        t0 = time.perf_counter()
        fused = FusedAssembler(basis, material, backend="numba", nthreads=args.threads, warm_start=False)
        row["fused_build_s"] = time.perf_counter() - t0
        fused_1 = FusedAssembler(basis, material, backend="numba", nthreads=1, warm_start=False)
        fused_warm = FusedAssembler(basis, material, backend="numba", nthreads=args.threads, warm_start=True)
        fused_np = FusedAssembler(basis, material, backend="numpy")
        row["threads"] = fused.nthreads

        # ---- force pass
        def skfem_material():
            return material.stress(deformation_gradient(basis, x))

        P = skfem_material()
        f_ref = -asm(internal_force, basis, P=P)
        for a in (fused, fused_1, fused_np):
            f = a.force(x)[0]  # also compiles / warms up
            assert np.abs(to_dofs(f, basis) - f_ref).max() <= 1e-11 * np.abs(f_ref).max()
        _timed(row, "force_fused_numba_s", lambda: fused.force(x), repeats)
        _timed(row, "force_fused_numba_1thread_s", lambda: fused_1.force(x), repeats)
        # time loop: each call sees a slightly different x (1e-4 of the spacing), the SVD starts
        # from the previous V
        states = [x + 1e-4 / n * rng.standard_normal(x.shape) for _ in range(repeats + 1)]
        fused_warm.force(states[-1])
        it = iter(states)
        _timed(row, "force_fused_numba_warm_s", lambda: fused_warm.force(next(it)), repeats)
        _timed(row, "force_fused_numpy_s", lambda: fused_np.force(x), repeats)
        _timed(row, "force_skfem_material_s", skfem_material, ref_repeats)
        _timed(row, "force_skfem_asm_s", lambda: asm(internal_force, basis, P=P), ref_repeats)
        row["force_skfem_s"] = row["force_skfem_material_s"] + row["force_skfem_asm_s"]
        row["force_skfem_s_cpu"] = row["force_skfem_material_s_cpu"] + row["force_skfem_asm_s_cpu"]
        print(
            f"force:   fused numba {row['force_fused_numba_s'] * 1e3:8.2f} ms "
            f"(1 thread {row['force_fused_numba_1thread_s'] * 1e3:.2f}, warm "
            f"{row['force_fused_numba_warm_s'] * 1e3:.2f}), numpy "
            f"{row['force_fused_numpy_s'] * 1e3:8.2f} ms, skfem {row['force_skfem_s'] * 1e3:8.2f}"
            f" ms (material {row['force_skfem_material_s'] * 1e3:.2f})",
            flush=True,
        )

        # ---- projected tangent
        def skfem_tangent_material():
            return material.tangent(deformation_gradient(basis, x), project=True)

        A = skfem_tangent_material()
        K_ref = asm(tangent_stiffness, basis, A=A)
        del A
        for a in (fused, fused_1, fused_np):
            K = a.tangent(x)
            assert abs(K - K_ref).max() <= 1e-11 * abs(K_ref).max()
            assert isinstance(K, sp.csr_matrix)
        del K
        _timed(row, "tangent_fused_numba_s", lambda: fused.tangent(x), repeats)
        _timed(row, "tangent_fused_numba_1thread_s", lambda: fused_1.tangent(x), repeats)
        _timed(row, "tangent_fused_numpy_s", lambda: fused_np.tangent(x), repeats)
        _timed(row, "tangent_skfem_material_s", skfem_tangent_material, ref_repeats)
        A = skfem_tangent_material()
        _timed(row, "tangent_skfem_asm_s", functools.partial(asm, tangent_stiffness, basis, A=A), ref_repeats)
        del A, K_ref
        row["tangent_skfem_s"] = row["tangent_skfem_material_s"] + row["tangent_skfem_asm_s"]
        row["tangent_skfem_s_cpu"] = row["tangent_skfem_material_s_cpu"] + row["tangent_skfem_asm_s_cpu"]
        print(
            f"tangent: fused numba {row['tangent_fused_numba_s'] * 1e3:8.1f} ms "
            f"(1 thread {row['tangent_fused_numba_1thread_s'] * 1e3:.1f}), numpy "
            f"{row['tangent_fused_numpy_s'] * 1e3:8.1f} ms, skfem "
            f"{row['tangent_skfem_s'] * 1e3:8.1f} ms (material "
            f"{row['tangent_skfem_material_s'] * 1e3:.1f})",
            flush=True,
        )
        row["force_speedup_vs_skfem"] = row["force_skfem_s"] / row["force_fused_numba_s"]
        row["tangent_speedup_vs_skfem"] = row["tangent_skfem_s"] / row["tangent_fused_numba_s"]
        row["force_speedup_vs_skfem_1thread_cpu"] = row["force_skfem_s_cpu"] / row["force_fused_numba_1thread_s_cpu"]
        row["tangent_speedup_vs_skfem_1thread_cpu"] = (
            row["tangent_skfem_s_cpu"] / row["tangent_fused_numba_1thread_s_cpu"]
        )
        rows.append(row)

    import numba
    import scipy
    import skfem

    result = {
        "benchmark": "fused P1 assembler vs scikit-fem forms (Biphasic)",
        "material": repr(material),
        "repeats": repeats,
        "reference_repeats": ref_repeats,
        "sizes": rows,
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
            "load_average_end": os.getloadavg(),
            "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
            "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
        },
        "versions": {
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "scikit-fem": skfem.__version__,
            "numba": numba.__version__,
            "skinsim": getattr(skinsim, "__version__", None),
        },
    }
    result["machine"]["load_average_start"] = args.load_start
    result["scaling"] = _scaling(rows)
    result["targets_at_50k"] = _targets(rows)
    return result


def _scaling(rows):
    """Cost per element at the largest size over that at the smallest (1 = linear)."""
    if len(rows) < 2:
        return {}
    lo, hi = rows[0], rows[-1]
    out = {}
    for key in (
        "force_fused_numba_s",
        "force_fused_numba_1thread_s",
        "tangent_fused_numba_s",
        "tangent_fused_numba_1thread_s",
        "force_skfem_s",
        "tangent_skfem_s",
        "force_fused_numba_1thread_s_cpu",
        "tangent_fused_numba_1thread_s_cpu",
    ):
        out[key] = (hi[key] / hi["elements"]) / (lo[key] / lo["elements"])
    return out


def _targets(rows):
    row = min(rows, key=lambda r: abs(r["elements"] - 50_000))
    return {
        "elements": row["elements"],
        "force_le_5ms": row["force_fused_numba_s"] <= 5e-3,
        "force_ge_25x_skfem": row["force_speedup_vs_skfem"] >= 25.0,
        "tangent_le_0.2s": row["tangent_fused_numba_s"] <= 0.2,
        "tangent_ge_10x_skfem": row["tangent_speedup_vs_skfem"] >= 10.0,
    }


def chart(result, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["sizes"]
    E = [r["elements"] for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    series = {
        "force": [
            ("force_fused_numba_s", f"fused numba ({rows[0]['threads']} threads)", "C0", "-"),
            ("force_fused_numba_1thread_s", "fused numba (1 thread)", "C0", ":"),
            ("force_fused_numba_1thread_s_cpu", "fused numba (1 thread), CPU time", "0.5", "-."),
            ("force_fused_numba_warm_s", "fused numba, warm-started SVD", "C0", "--"),
            ("force_fused_numpy_s", "fused numpy", "C1", "-"),
            ("force_skfem_s", "skfem LinearForm (+ material)", "C3", "-"),
            ("force_skfem_asm_s", "skfem LinearForm (asm only)", "C3", ":"),
        ],
        "tangent": [
            ("tangent_fused_numba_s", f"fused numba ({rows[0]['threads']} threads)", "C0", "-"),
            ("tangent_fused_numba_1thread_s", "fused numba (1 thread)", "C0", ":"),
            ("tangent_fused_numba_1thread_s_cpu", "fused numba (1 thread), CPU time", "0.5", "-."),
            ("tangent_fused_numpy_s", "fused numpy", "C1", "-"),
            ("tangent_skfem_s", "skfem BilinearForm (+ material)", "C3", "-"),
            ("tangent_skfem_asm_s", "skfem BilinearForm (asm only)", "C3", ":"),
        ],
    }
    titles = {"force": "force pass (Biphasic, with SVD)", "tangent": "projected tangent"}
    for ax, (kind, lines) in zip(axes, series.items(), strict=True):
        for key, label, color, style in lines:
            ax.loglog(E, [r[key] for r in rows], style, color=color, marker="o", label=label)
        ax.set_xlabel("tets")
        ax.set_ylabel("median time (s): wall, or CPU where marked")
        ax.set_title(titles[kind])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    load = result["machine"]
    fig.suptitle(
        f"skinsim fused P1 assembler vs scikit-fem — {load['cpus']} cores, load average "
        f"{load['load_average_start'][0]:.1f} → {load['load_average_end'][0]:.1f}",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def element_pass(args):
    """The flesh element pass at ~50k tets (the limb of ``flesh_step.py``), its kernel before and after.

    "Before" is ``skinsim/_kernels.py`` at git ``--before`` (default ``main``), imported apart and
    swapped into the fused assembler for its calls (``element_kernel.kernels_at``); "after" is the
    worktree's. Inputs: the limb mid-swing and ``SUBSTEPS`` hybrid substeps from there (x, v and rest
    of each), the assembler as ``FleshModel`` builds it (no warm start: each SVD from V = I). First
    both kernels' forces and step bounds are compared at every input (``same_bits``). Then per
    repeat, in rotating order, each of {before, after} × {1, 2 threads} × {one pass
    (``force_and_step_bounds``, what ``stable_dt`` runs), force pass alone}: the mean over the inputs
    of one call (the rest of the input set first, untimed). Medians, speed-ups as the medians of the
    per-repeat ratios, ``os.getloadavg()`` before and after. Last the after kernel's phase breakdown
    (``element_kernel.phase_cycles``, one thread, median shares over repeats and inputs, scaled to the
    one pass's median time) and its whole-chunk Jacobi sweeps per chunk.
    """
    from element_kernel import PHASES, kernels_at, phase_cycles
    from flesh_step import SIZES, lagging_state, limb_model

    from skinsim.assembly import fused
    from skinsim.integrators import hybrid

    before, after = kernels_at(args.before), fused._kernels
    model, _, _, p = limb_model(SIZES["50k"])
    asm = model.assembler
    s = lagging_state(model, 0.55 * p.motion_time)
    spare, inputs = s.copy(), []
    for _ in range(SUBSTEPS):
        dt, info = model.stable_dt(s.x, s.v, s.rest)
        inputs.append((s.x.copy(), s.v.copy(), s.rest.copy()))
        hybrid.step(model, s, spare, model.control(s.t + dt), dt, elastic_force=info["elastic_force"])
        s, spare = spare, s
    extra = (model.element_density, model.element_size, model.cfl, model.max_strain_step)
    kernels = {"before": before, "after": after}

    def call(kernel, what, x, v, rest):
        fused._kernels = kernels[kernel]
        try:
            return asm.force_and_step_bounds(x, v, rest, *extra) if what == "one_pass" else asm.force(x, rest)[0]
        finally:
            fused._kernels = after

    same = True
    for x, v, rest in inputs:  # also compiles and warms both
        (f0, b0), (f1, b1) = (call(k, "one_pass", x, v, rest) for k in kernels)
        same = same and bool(np.array_equal(f0, f1)) and b0 == b1
        same = same and bool(np.array_equal(call("before", "force", x, v, rest), call("after", "force", x, v, rest)))
    keys = [(k, T, w) for k in kernels for T in (1, 2) for w in ("one_pass", "force")]
    samples: dict = {key: [] for key in keys}
    nthreads = asm.nthreads
    load_before = os.getloadavg()
    for j in range(args.repeats):
        for key in keys[j % len(keys) :] + keys[: j % len(keys)]:
            kernel, asm.nthreads, what = key
            total = 0.0
            for x, v, rest in inputs:
                asm.set_rest(rest)
                t0 = time.perf_counter()
                call(kernel, what, x, v, None)
                total += time.perf_counter() - t0
            samples[key].append(total / len(inputs))
    asm.nthreads = nthreads
    load_mid = os.getloadavg()
    shares, sweeps, soft = [], [], []
    for _ in range(args.repeats):
        for x, v, rest in inputs:
            asm.set_rest(rest)
            cycles, per_chunk, soft_share = phase_cycles(asm, x, v, *extra)
            shares.append(cycles / cycles.sum())
            sweeps.append(per_chunk)
            soft.append(soft_share)
    share = np.median(np.array(shares), axis=0)
    share /= share.sum()

    def ratio(a, b):
        return statistics.median([x / y for x, y in zip(a, b, strict=True)])

    E = model.n_elements
    one_pass_after = statistics.median(samples[("after", 1, "one_pass")])
    label = {key: f"{key[0]}_{key[2]}_{key[1]}_thread{'s' if key[1] > 1 else ''}" for key in keys}
    return {
        "tets": E,
        "inputs": len(inputs),
        "repeats": args.repeats,
        "before": args.before,
        "same_bits": same,
        "median_ms": {label[k]: 1e3 * statistics.median(v) for k, v in samples.items()},
        "ns_per_tet": {label[k]: 1e9 * statistics.median(v) / E for k, v in samples.items()},
        "speedup": {
            f"{w}_{T}_thread{'s' if T > 1 else ''}": ratio(samples[("before", T, w)], samples[("after", T, w)])
            for T in (1, 2)
            for w in ("one_pass", "force")
        },
        "thread_speedup": {k: ratio(samples[(k, 1, "one_pass")], samples[(k, 2, "one_pass")]) for k in kernels},
        "phases_after_1_thread": {
            name: {"share": float(sh), "ns_per_tet": float(1e9 * one_pass_after * sh / E)}
            for name, sh in zip(PHASES, share, strict=True)
        },
        "whole_chunk_sweeps_per_chunk": statistics.median(sweeps),
        "soft_chunk_share": statistics.median(soft),
        "load_before": list(load_before),
        "load_after_timings": list(load_mid),
        "load_after": list(os.getloadavg()),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
    }


def hybrid_substep(args):
    """The whole hybrid flesh substep on the limb of ``flesh_step.py`` at ~50k tets, over the force pass.

    The substep as ``simulate._substeps`` takes it (the limb's α = β = 0: no damping matrix; gravity
    on): ``FleshModel.stable_dt`` (the one element pass, setting the rest it is given), the control at
    t + dt, ``hybrid.step`` with the pass's force (v*, damping, goal pass, x⁺, attachments, the
    retarget pass); the state advances substep by substep through the swing. Two models: the
    tutorial's τ = 0 (the rest changes every substep) and τ = ∞ (a fixed rest: ``set_rest`` finds the
    rest it has, equal bit for bit, and skips its pass). Per repeat, paired, in rotating order, for
    each: the substep as it runs now (the assembler holding, untimed, the previous substep's rest, as in
    a run); the substep with the rest pass (another rest is set first, untimed, so ``stable_dt``
    measures its rest again: what main did every substep); the force pass
    alone about the rest set. Apart, for the phase table: the one pass about the rest set, the rest
    pass, the retarget, the per-node work (``hybrid.step`` without the retarget, at τ = ∞). Then the
    τ = 0 substep on 1 and on 2 threads (the assembler's and the retarget's), paired. Medians and the
    medians of the per-repeat ratios, with ``os.getloadavg()`` before and after.
    """
    import numba
    from flesh_step import SIZES, lagging_state, limb_model

    from skinsim.integrators import hybrid

    gravity = np.array([0.0, 0.0, -9.81])
    runs = {}
    for name, tau in (("tau_0", None), ("tau_inf", np.inf)):
        model, _, _, p = limb_model(SIZES["50k"], tau=tau)
        s = lagging_state(model, 0.55 * p.motion_time)
        runs[name] = dict(model=model, state=[s, s.copy()], bind=np.ascontiguousarray(model.rest0[:, :, model.active]))

    def substep(run, rest_pass):
        model, (s, spare) = run["model"], run["state"]
        # untimed: the assembler holds what a run leaves there, the rest of the substep before (or,
        # with rest_pass, another one, so stable_dt must measure s.rest again)
        model.assembler.set_rest(run["bind"] if rest_pass else run.get("previous", s.rest))
        t0 = time.perf_counter()
        dt, info = model.stable_dt(s.x, s.v, s.rest)
        control = model.control(s.t + dt)
        hybrid.step(model, s, spare, control, dt, elastic_force=info["elastic_force"], gravity=gravity)
        t1 = time.perf_counter()
        run["state"], run["previous"] = [spare, s], s.rest
        run["last"] = (s, spare, control, dt, info)
        return t1 - t0

    def timed(fn):
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0

    r0, rinf = runs["tau_0"], runs["tau_inf"]
    m0, asm0 = r0["model"], r0["model"].assembler
    extra = (m0.element_density, m0.element_size, m0.cfl, m0.max_strain_step)

    def phases():
        s, nxt, control, dt, info = r0["last"]
        asm0.set_rest(s.rest)
        out = {"one_pass_without_set_rest": timed(lambda: asm0.force_and_step_bounds(s.x, s.v, None, *extra))}
        asm0.set_rest(r0["bind"])
        out["rest_pass"] = timed(lambda: asm0.set_rest(s.rest))
        out["retarget"] = timed(lambda: m0.retarget(s.rest, control, dt, x=nxt.x))
        out["control"] = timed(lambda: m0.control(s.t + dt))
        si, spare_i, control_i, dt_i, info_i = rinf["last"]
        f = info_i["elastic_force"]
        out["per_node_work"] = timed(
            lambda: hybrid.step(rinf["model"], si, spare_i, control_i, dt_i, elastic_force=f, gravity=gravity)
        )
        return out

    for _ in range(2):  # compile and warm
        for run in runs.values():
            substep(run, True), substep(run, False)
        phases()
    load_before = os.getloadavg()
    keys = [(n, k) for n in runs for k in ("now", "rest_pass", "force")]
    samples: dict = {f"{n}_{k}": [] for n, k in keys}
    threads: dict = {1: [], 2: []}
    nthreads = asm0.nthreads
    for j in range(args.repeats):
        for name, kind in keys[j % len(keys) :] + keys[: j % len(keys)]:
            run = runs[name]
            if kind == "force":
                asm = run["model"].assembler
                asm.set_rest(run["state"][0].rest)
                t = timed(lambda asm=asm, run=run: asm.force(run["state"][0].x))
            else:
                t = substep(run, kind == "rest_pass")
            samples[f"{name}_{kind}"].append(t)
        for k, v in phases().items():
            samples.setdefault(k, []).append(v)
        for T in (1, 2) if j % 2 == 0 else (2, 1):
            asm0.nthreads = numba.config.NUMBA_NUM_THREADS = T
            threads[T].append(substep(r0, False))
        asm0.nthreads = numba.config.NUMBA_NUM_THREADS = nthreads
    med = {k: statistics.median(v) for k, v in samples.items()}

    def ratio(a, b):
        return statistics.median([x / y for x, y in zip(a, b, strict=True)])

    force = samples["tau_0_force"]
    return {
        "tets": m0.n_elements,
        "repeats": args.repeats,
        "kernel_threads": nthreads,
        "median_s": med,
        "over_force": {
            k: ratio(samples[k], force)
            for k in ("one_pass_without_set_rest", "rest_pass", "retarget", "control", "per_node_work")
        }
        | {
            "substep_tau_0": ratio(samples["tau_0_now"], force),
            "substep_tau_0_with_rest_pass": ratio(samples["tau_0_rest_pass"], force),
            "substep_tau_inf": ratio(samples["tau_inf_now"], samples["tau_inf_force"]),
            "substep_tau_inf_with_rest_pass": ratio(samples["tau_inf_rest_pass"], samples["tau_inf_force"]),
        },
        "speedup_tau_inf": ratio(samples["tau_inf_rest_pass"], samples["tau_inf_now"]),
        "target_substep_over_force": 1.5,
        "substep_1_thread_s": statistics.median(threads[1]),
        "substep_2_threads_s": statistics.median(threads[2]),
        "thread_speedup": ratio(threads[1], threads[2]),
        "load_before": list(load_before),
        "load_after": list(os.getloadavg()),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
    }


def main(argv=None):
    args = _parser.parse_args(argv)
    args.load_start = os.getloadavg()
    if args.threads is not None:
        os.environ.setdefault("NUMBA_NUM_THREADS", str(args.threads))
    if args.hybrid_substep:
        out = Path(__file__).resolve().parent / "results" / "hybrid_substep.json"
        result = hybrid_substep(args)
        out.write_text(json.dumps(result, indent=2) + "\n")
        print(json.dumps(result, indent=2))
        return
    if args.element_pass:
        out = Path(__file__).resolve().parent / "results" / "element_pass.json"
        result = element_pass(args)
        out.write_text(json.dumps(result, indent=2) + "\n")
        print(json.dumps(result, indent=2))
        return
    result = run(args)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "assembly_bench.json").write_text(json.dumps(result, indent=2) + "\n")
    chart(result, args.out / "assembly_bench.png")
    print(json.dumps({"scaling": result["scaling"], "targets_at_50k": result["targets_at_50k"]}, indent=2))
    print(f"wrote {args.out / 'assembly_bench.json'} and {args.out / 'assembly_bench.png'}")


if __name__ == "__main__":
    main()
