"""Cost of one hybrid skin substep, by stage, at ~20k and ~100k skin triangles (run on demand).

    python benchmarks/skin_step.py [--out benchmarks/out] [--sizes 20000 100000] [--repeats 7]
                                   [--threads N] [--fold-figure docs/img/skin/fold_test.png]

The scene is the ``skin_slide`` tutorial's forearm (a cylinder twisting and bulging under its skin),
the target four times coarser than the skin. The skin is put in a sliding state without simulating up
to it: at time ``t`` it sits on the smooth cylinder twisted by 70% of the target's twist (so it slides
over the target at 30% of the twist rate), and its binding is carried there by lazy rebinding over the
substeps before ``t`` (so the share of vertices a lazy rebind must search is the steady one). Then each
stage of a substep is timed on that state, the median of ``--repeats`` runs in one process:

- ``step size``: ``SkinModel.stable_dt`` (wave moduli and strain rate of every triangle);
- ``membrane force``: ``elastic_force`` (rest matrices set, SVD, stress, scatter);
- ``tracking passes``: binding points, Phong normals, home points, normal then tangential pass;
- ``rebinding``: ``SkinModel.rebind`` as configured (lazy, ``rebind_tolerance``), and ``rebinding
  (every vertex)`` with ``rebind_tolerance = 0`` for comparison;
- ``retarget``: the rest-metric blend toward the home points' metric;
- ``substep``: ``stable_dt`` + ``integrators.hybrid.step`` (everything above plus damping and glue).

Writes ``skin_step.json`` and ``skin_step.png`` (a bar chart of the stages, ns per triangle) to
``--out``. Paired (interleaved runs, medians): the tracking pass and the whole substep with the numpy
tracking formulas (before) and the compiled pass (after), and the substep of the semi-implicit membrane
(``membrane_step = "semi-implicit"``) at its own step, with its cost per simulated second against the
explicit substep's; the load average before and after. ``--substep-study FILE`` runs the substep study
instead (substeps per frame, skin seconds per frame and the skin's position error against the explicit
hybrid at cfl = 0.05, on skin_slide coarse and default and the flagship at coarse). The targets
(issue 15): ≤ 300 ns per triangle per substep at 100k and rebinding ≤ 30% of the substep.
``--fold-figure`` also draws the fold test (local vs global binding across a thin U) for the docs.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def _forearm(size: int):
    """Skin and target meshes of the forearm with ~``size`` skin triangles (skin 2× finer per direction)."""
    from skinsim.cases.tutorial import skin_slide

    n = int(round(np.sqrt(size / 2.0)))  # n × n quads, two triangles each
    n -= n % 2
    p = skin_slide.Params()
    from skinsim.mesh import cylinder_surface

    target = cylinder_surface(p.radius, p.length, n_around=n // 2, n_along=n // 2, axis="x")
    skin = cylinder_surface(p.radius, p.length, n_around=n, n_along=n, axis="x")
    return p, skin, target


def _sliding_skin(p, skin_points, t):
    """The skin on the smooth cylinder, twisted (70% of the target) and bulged like the target at ``t``."""
    from dataclasses import replace

    from skinsim.cases.tutorial.skin_slide import target_motion

    lagging = target_motion(skin_points, replace(p, twist=0.7 * p.twist))
    return lagging.positions(t), lagging.velocities(t)


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm (compiled kernels, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _paired_ms(fns: dict, repeats: int) -> tuple[dict, dict]:
    """Median wall and CPU (process) ms of each of ``fns``, timed interleaved (one run of each per
    round), after a warm run. On a shared machine the CPU time is the steadier of the two."""
    for fn in fns.values():
        fn()
    wall: dict = {name: [] for name in fns}
    cpu: dict = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
    median = statistics.median
    return {k: 1e3 * median(t) for k, t in wall.items()}, {k: 1e3 * median(t) for k, t in cpu.items()}


def _tree_skin(tree: str):
    """``SkinModel`` of another source tree (say main's checkout), beside this one's: that tree's
    ``model/skin.py``, ``binding/bind.py`` and ``_tracking_kernels.py`` loaded as modules of their own,
    everything else (element pass, retargeting) shared; so a paired run times exactly those files."""
    import importlib.util

    import skinsim.binding
    import skinsim.model  # noqa: F401  (the packages the loaded modules live in)

    def load(name, path):
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        return module

    root = Path(tree) / "skinsim"
    bind = load("skinsim.binding._bind_before", root / "binding" / "bind.py")
    kernels = load("skinsim._tracking_kernels_before", root / "_tracking_kernels.py")
    skin = load("skinsim.model._skin_before", root / "model" / "skin.py")
    skin.rebind_local = bind.rebind_local
    skin._tracking_kernels = kernels
    return skin.SkinModel


def bench_size(size: int, repeats: int, warmup_substeps: int = 40, before: str | None = None) -> dict:
    from skinsim.cases.tutorial.skin_slide import material, target_motion
    from skinsim.integrators import hybrid
    from skinsim.model import SkinModel
    from skinsim.state import Control, State

    p, skin, target = _forearm(size)
    t_build = time.perf_counter()
    model = SkinModel(
        points=skin.points,
        triangles=skin.triangles,
        materials=material(p),
        target_triangles=target.triangles,
        target_rest=target.points,
        normal_stiffness=p.k_n,
        tangential_stiffness=p.k_t,
        normal_damping=p.c_n,
        tangential_damping=p.c_t,
        tau=p.tau,
        rings=p.rings,
        rebind_tolerance=p.rebind_tolerance,
    )
    build_s = time.perf_counter() - t_build
    exact = SkinModel(
        points=skin.points,
        triangles=skin.triangles,
        materials=material(p),
        target_triangles=target.triangles,
        target_rest=target.points,
        rings=p.rings,
        rebind_tolerance=0.0,
    )
    motion = target_motion(target.points, p)

    def control(t):
        P, V = motion.positions(t), motion.velocities(t)
        return Control(t=t, x_anim=P, v_anim=V, target_points=P, target_velocities=V)

    t_star = 0.25 / p.speed  # the fastest twist
    x, v = _sliding_skin(p, skin.points, t_star)
    dt, _ = model.stable_dt(x, v, model.rest0)
    # carry the binding along the sliding motion up to t*, substep by substep (lazy, as in a run)
    t0 = t_star - warmup_substeps * dt
    binding = model.initial_state(motion.positions(t0), t0).binding
    searched = []
    for k in range(1, warmup_substeps + 1):
        xk, _ = _sliding_skin(p, skin.points, t0 + k * dt)
        new = model.rebind(xk, binding, control(t0 + k * dt))
        searched.append(float(np.mean((new.triangle != binding.triangle) | np.any(new.bary != binding.bary, axis=0))))
        binding = new
    state = State(t=t_star, x=x, v=v, rest=model.rest0.copy(), binding=binding)
    spare = state.copy()
    c = control(t_star + dt)
    x_next = x + dt * v

    _, info = model.stable_dt(state.x, state.v, state.rest)
    force = info["elastic_force"]
    stages = {
        "step size": lambda: model.stable_dt(state.x, state.v, state.rest),
        "non-element": lambda: hybrid.step(model, state, spare, c, dt, elastic_force=force),
        "membrane force": lambda: model.elastic_force(state.x, state.rest),
        "tracking passes": lambda: model.tracking_passes(state.x, state.v, state.binding, c, dt),
        "rebinding": lambda: model.rebind(x_next, state.binding, c),
        "retarget": lambda: model.retarget(state.rest, c, dt),
    }
    out = {name: _median_ms(fn, repeats) for name, fn in stages.items()}
    out["rebinding (every vertex)"] = _median_ms(lambda: exact.rebind(x_next, state.binding, c), repeats)

    def substep():
        _, info = model.stable_dt(state.x, state.v, state.rest)
        hybrid.step(model, state, spare, c, dt, elastic_force=info["elastic_force"])

    out["substep"] = _median_ms(substep, repeats)

    # Before/after, paired (interleaved in one loop, so a change of load hits both): the tracking pass
    # by the numpy formulas (before) and compiled (after), alone and in the whole substep; and the
    # semi-implicit membrane's substep at its own, larger step.
    numpy_tracking = copy.copy(model)
    numpy_tracking._compiled_tracking = False
    semi = copy.copy(model)
    semi.membrane_step = "semi-implicit"
    dt_semi, _ = semi.stable_dt(state.x, state.v, state.rest)
    c_semi = control(t_star + dt_semi)

    def substep_of(m, dt_m, c_m):
        def run():
            _, info = m.stable_dt(state.x, state.v, state.rest)
            hybrid.step(m, state, spare, c_m, dt_m, elastic_force=info["elastic_force"])

        return run

    paired, paired_cpu = _paired_ms(
        {
            "tracking passes (numpy, before)": lambda: numpy_tracking.tracking_passes(
                state.x, state.v, state.binding, c, dt
            ),
            "tracking passes (compiled, after)": lambda: model.tracking_passes(state.x, state.v, state.binding, c, dt),
            "substep (numpy tracking, before)": substep_of(numpy_tracking, dt, c),
            "substep (compiled tracking, after)": substep_of(model, dt, c),
            "substep (semi-implicit membrane)": substep_of(semi, dt_semi, c_semi),
        },
        repeats,
    )
    out.update(paired)
    T = model.n_elements
    before_after = None
    if before is not None:  # the same substep with another tree's skin, interleaved with this one's
        kwargs = dict(points=skin.points, triangles=skin.triangles, materials=material(p))
        kwargs.update(target_triangles=target.triangles, target_rest=target.points, rings=p.rings)
        kwargs.update(normal_stiffness=p.k_n, tangential_stiffness=p.k_t, normal_damping=p.c_n)
        kwargs.update(tangential_damping=p.c_t, tau=p.tau, rebind_tolerance=p.rebind_tolerance)
        old = _tree_skin(before)(**kwargs)
        a, b = state.copy(), state.copy()
        hybrid.step(old, state, a, c, dt, elastic_force=force)
        hybrid.step(model, state, b, c, dt, elastic_force=force)
        same = all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("x", "v", "rest"))
        same &= np.array_equal(a.binding.triangle, b.binding.triangle)
        same &= np.array_equal(a.binding.bary, b.binding.bary)
        wall, cpu = _paired_ms(
            {
                "non-element, before": lambda: hybrid.step(old, state, spare, c, dt, elastic_force=force),
                "non-element, after": lambda: hybrid.step(model, state, spare, c, dt, elastic_force=force),
                "substep, before": substep_of(old, dt, c),
                "substep, after": substep_of(model, dt, c),
            },
            repeats,
        )
        before_after = {
            "before_tree": str(before),
            "bit_equal_after_one_substep": bool(same),
            "wall_ms": wall,
            "cpu_ms": cpu,
            "cpu_ns_per_triangle": {k: 1e6 * ms / T for k, ms in cpu.items()},
            "non_element_after_over_before_cpu": cpu["non-element, after"] / cpu["non-element, before"],
            "non_element_after_over_before_wall": wall["non-element, after"] / wall["non-element, before"],
            "load_average": os.getloadavg(),
        }
    # cost per simulated second of the semi-implicit substep over the explicit one (CPU times)
    semi_ratio = (paired_cpu["substep (semi-implicit membrane)"] / dt_semi) / (
        paired_cpu["substep (compiled tracking, after)"] / dt
    )
    return {
        "skin_triangles": T,
        "skin_vertices": model.n_points,
        "target_triangles": int(target.triangles.shape[1]),
        "dt": dt,
        "build_seconds": build_s,
        "median_ms": out,
        "ns_per_triangle": {k: 1e6 * ms / T for k, ms in out.items()},
        "paired_cpu_ms": paired_cpu,
        "paired_cpu_ns_per_triangle": {k: 1e6 * ms / T for k, ms in paired_cpu.items()},
        "dt_semi_implicit": dt_semi,
        "semi_implicit_cost_per_simulated_second_vs_explicit": semi_ratio,
        "rebinding_share_of_substep": out["rebinding"] / out["substep"],
        "vertices_rebound_per_substep": float(np.mean(searched[warmup_substeps // 2 :])),
        "before_after": before_after,
    }


def bar_chart(results: list, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [
        "step size",
        "membrane force",
        "tracking passes",
        "non-element",
        "rebinding",
        "rebinding (every vertex)",
        "retarget",
        "substep",
    ]
    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    width = 0.8 / len(results)
    for i, r in enumerate(results):
        values = [r["ns_per_triangle"][n] for n in names]
        ax.bar(
            np.arange(len(names)) + (i - (len(results) - 1) / 2) * width,
            values,
            width,
            label=f"{r['skin_triangles']:,} triangles",
        )
    ax.axhline(300.0, color="k", lw=0.8, ls="--")
    ax.text(len(names) - 0.5, 303.0, "target: 300 ns per triangle per substep", ha="right", va="bottom", fontsize=8)
    ax.set_xticks(np.arange(len(names)), [n.replace(" (", "\n(") for n in names], fontsize=8)
    ax.set_ylabel("ns per skin triangle")
    ax.set_title("hybrid skin substep, by stage (median)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ------------------------------------------------------------------------------------- fold figure


def fold_paths(gap=0.02, steps=15):
    """A skin patch bound to the lower sheet is pushed up and along, rebinding each step through
    ``SkinModel.rebind``. Returns the vertex path (of the patch's centre vertex), its local bindings and
    the global closest points, each (3, steps + 1)."""
    from skinsim.binding import bind_global
    from skinsim.materials import MembraneBiphasic
    from skinsim.mesh import folded_strip, triangle_strip
    from skinsim.model import SkinModel
    from skinsim.state import Control

    # the fold test's thin U (tests/unit/test_skin.py), the bend sampled finer for the figure
    fold = folded_strip(gap=gap, bend_points=9)
    P, tris = fold.points, fold.triangles
    patch = triangle_strip(length=0.04, width=0.04, nx=2, ny=2, origin=(0.4, 0.18, 0.001))
    model = SkinModel(
        points=patch.points,
        triangles=patch.triangles,
        materials=MembraneBiphasic(youngs_modulus=2e4, poisson_ratio=0.3, thickness=1e-3),
        target_triangles=tris,
        target_rest=P,
    )
    zero = np.zeros_like(P)
    control = Control(t=0.0, x_anim=P, v_anim=zero, target_points=P, target_velocities=zero)
    centre = 4  # the middle vertex of the 3 × 3 patch
    x = patch.points.copy()
    binding = model.initial_state(P).binding
    path, local, nearest = (
        [x[:, centre]],
        [binding.points(P, tris)[:, centre]],
        [bind_global(x[:, [centre]], P, tris).points(P, tris)[:, 0]],
    )
    for _ in range(steps):
        x = x + np.array([[0.01], [0.0], [0.001]])
        binding = model.rebind(x, binding, control)
        path.append(x[:, centre])
        local.append(binding.points(P, tris)[:, centre])
        nearest.append(bind_global(x[:, [centre]], P, tris).points(P, tris)[:, 0])
    return (P, tris), np.array(path).T, np.array(local).T, np.array(nearest).T


def fold_figure(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gap = 0.02
    (P, _), xs, local, nearest = fold_paths(gap)
    fig, ax = plt.subplots(figsize=(7.5, 2.8), dpi=110)
    section = np.abs(P[1] - P[1].min()) < 1e-12
    order = np.argsort(np.where(P[2, section] < gap / 2, -P[0, section], P[0, section] + 10))
    ax.plot(P[0, section][order], 1e3 * P[2, section][order], color="0.35", lw=2.5, label="target (U section)")
    ax.plot(xs[0], 1e3 * xs[2], "o-", color="k", ms=3, lw=0.8, label="skin vertex, pushed up and along")
    ax.plot(local[0], 1e3 * local[2], "s", color="tab:blue", ms=4, label="local k-ring binding (SkinModel.rebind)")
    ax.plot(nearest[0], 1e3 * nearest[2], "^", color="tab:red", ms=4, label="global closest point (bind_global)")
    for k in range(xs.shape[1]):
        ax.plot([xs[0, k], local[0, k]], 1e3 * np.array([xs[2, k], local[2, k]]), color="tab:blue", lw=0.5)
        ax.plot([xs[0, k], nearest[0, k]], 1e3 * np.array([xs[2, k], nearest[2, k]]), color="tab:red", lw=0.5, ls=":")
    ax.set_xlim(-0.03, 0.62)
    ax.set_ylim(-3, 1e3 * gap + 14)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (mm)")
    ax.set_title("Fold test: a vertex pushed toward the other sheet stays bound to its own", fontsize=10)
    ax.legend(fontsize=7, loc="upper left", ncol=2, frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


# ------------------------------------------------------------------------------------- substep study

#: the variants of the study: (label, skin attributes); the reference is the explicit step at cfl = 0.05.
#: ``theta`` (not a skin attribute) runs the semi-implicit step with the force at x + θ dt v⁺
#: (``membrane_step.semi_implicit_velocity``'s ``theta``); x1 is the semi-implicit step at the explicit
#: step's size (its linearization and damping alone), cfl 1.0 the explicit step at twice the default.
STUDY_VARIANTS = (
    ("explicit (default, cfl 0.5)", {}),
    ("semi-implicit x1", {"membrane_step": "semi-implicit", "membrane_cfl": 1.0}),
    ("semi-implicit x2", {"membrane_step": "semi-implicit", "membrane_cfl": 2.0}),
    (
        "semi-implicit x2, 40 CG iterations",
        {"membrane_step": "semi-implicit", "membrane_cfl": 2.0, "membrane_cg_iterations": 40},
    ),
    ("semi-implicit x2, theta 0.5", {"membrane_step": "semi-implicit", "membrane_cfl": 2.0, "theta": 0.5}),
    ("semi-implicit x4", {"membrane_step": "semi-implicit", "membrane_cfl": 4.0}),
    ("semi-implicit x4, theta 0.5", {"membrane_step": "semi-implicit", "membrane_cfl": 4.0, "theta": 0.5}),
    ("semi-implicit x8", {"membrane_step": "semi-implicit", "membrane_cfl": 8.0}),
    ("semi-implicit x4, 3 CG iterations", {"membrane_step": "semi-implicit", "membrane_cg_iterations": 3}),
    ("explicit, cfl 1.0", {"cfl": 1.0}),
)


def _study_run(scene_of, settings: dict):
    from functools import partial

    from skinsim.model import membrane_step
    from skinsim.simulate import simulate

    scene = scene_of()
    settings = dict(settings)
    theta = settings.pop("theta", None)
    for name, value in settings.items():
        setattr(scene.skin, name, value)
    step = membrane_step.semi_implicit_velocity
    if theta is not None:  # the skin calls the module's function: this run's step takes theta
        membrane_step.semi_implicit_velocity = partial(step, theta=theta)
    try:
        t0 = time.process_time()
        frames = list(simulate(scene))
        cpu = time.process_time() - t0
    finally:
        membrane_step.semi_implicit_velocity = step
    return scene, frames, cpu


def substep_study(cases: list) -> list:
    """Skin substeps per frame, skin seconds per frame and the skin's position error against the
    explicit hybrid at a small step (cfl = 0.05), for each variant of :data:`STUDY_VARIANTS`."""
    from skinsim.cases import resolve_case

    rows = []
    for name, overrides, scale_name in cases:
        module = resolve_case(name)

        def scene_of():
            return module.build(replace(module.Params(), **overrides))

        _, reference, _ = _study_run(scene_of, {"cfl": 0.05})
        for label, settings in STUDY_VARIANTS:
            scene, frames, cpu = _study_run(scene_of, settings)
            error = max(float(np.abs(f.skin.x - r.skin.x).max()) for f, r in zip(frames, reference, strict=True))
            skin = [f.stats["skin"] for f in frames]
            rows.append(
                {
                    "case": name,
                    "overrides": overrides,
                    "variant": label,
                    "settings": settings,
                    "frames": len(frames),
                    "skin_triangles": scene.skin.n_elements,
                    "substeps_per_frame": sum(s["substeps"] for s in skin) / len(frames),
                    "skin_seconds_per_frame_median": statistics.median(f.stats["seconds"]["skin"] for f in frames),
                    "cpu_seconds_per_frame": cpu / len(frames),
                    "position_error_max_m": error,
                    "error_scale_m": float(scene.meta.get(scale_name, np.nan)) if scale_name else None,
                    "max_stretch": max(s["max_stretch"] for s in skin),
                    "normal_offset_max_m": max(s["normal_offset_max"] for s in skin),
                    "inverted_elements": max(s["inverted_elements"] for s in skin),
                    "load_average": os.getloadavg(),
                }
            )
            r = rows[-1]
            print(
                f"{name} {overrides}: {label}: {r['substeps_per_frame']:.1f} substeps/frame, skin "
                f"{r['skin_seconds_per_frame_median']:.3f} s/frame, error {error:.3g} m",
                flush=True,
            )
    return rows


# ------------------------------------------------------------------------------------- entry point


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"))
    parser.add_argument("--sizes", type=int, nargs="+", default=[20000, 100000])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=None, help="numba threads (default: numba's)")
    parser.add_argument("--fold-figure", default=None, help="also write the fold-test figure here")
    parser.add_argument(
        "--substep-study", default=None, help="write the substep study (skin_slide, flagship coarse) JSON here"
    )
    parser.add_argument("--study-frames", type=int, default=24)
    parser.add_argument(
        "--before", default=None, help="a source tree (e.g. /work/main): its skin's non-element work timed paired"
    )
    args = parser.parse_args(argv)
    if args.repeats < 5:
        parser.error("--repeats must be at least 5")
    import numba

    if args.threads:
        numba.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.substep_study:
        cases = [
            ("skin_slide", {"resolution": "coarse", "frames": args.study_frames}, "target_edge"),
            ("skin_slide", {"resolution": "default", "frames": args.study_frames}, "target_edge"),
            ("flagship", {"resolution": "coarse", "frames": 2 * args.study_frames}, None),
        ]
        load_before = os.getloadavg()
        rows = substep_study(cases)
        study = {"benchmark": "skin_substeps", "load_average_before": load_before, "rows": rows}
        Path(args.substep_study).parent.mkdir(parents=True, exist_ok=True)
        with open(args.substep_study, "w") as fh:
            json.dump(study, fh, indent=2)
        print(f"wrote {args.substep_study}")
        return 0
    if args.fold_figure:
        fold_figure(Path(args.fold_figure))
        print(f"wrote {args.fold_figure}")
    results = []
    load_before = os.getloadavg()
    for size in args.sizes:
        r = bench_size(size, args.repeats, before=args.before)
        results.append(r)
        ms = r["median_ms"]
        print(
            f"{r['skin_triangles']:>7} triangles: "
            + ", ".join(f"{k} {v:.2f} ms" for k, v in ms.items())
            + f"; rebinding {100 * r['rebinding_share_of_substep']:.0f}% of the substep, "
            f"{100 * r['vertices_rebound_per_substep']:.1f}% of vertices rebound per substep",
            flush=True,
        )
        if r["before_after"]:
            ba = r["before_after"]
            print(
                f"  paired vs {ba['before_tree']}: non-element after/before "
                f"{ba['non_element_after_over_before_cpu']:.3f} "
                f"(CPU), {ba['non_element_after_over_before_wall']:.3f} (wall); bit-equal "
                f"{ba['bit_equal_after_one_substep']}; "
                + ", ".join(f"{k} {v:.0f} ns/tri" for k, v in ba["cpu_ns_per_triangle"].items()),
                flush=True,
            )
    report = {
        "benchmark": "skin_step",
        "repeats": args.repeats,
        "numba_threads": numba.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "load_average_before": load_before,
        "load_average": os.getloadavg(),
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        "results": results,
        "targets": {"ns_per_triangle_per_substep_at_100k": 300.0, "rebinding_share_max": 0.30},
    }
    with open(out / "skin_step.json", "w") as fh:
        json.dump(report, fh, indent=2)
    bar_chart(results, out / "skin_step.png")
    print(f"wrote {out / 'skin_step.json'} and {out / 'skin_step.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
