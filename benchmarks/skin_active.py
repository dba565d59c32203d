"""Cost of a hybrid skin substep with half the sheet inactive vs all of it active (run on demand).

    python benchmarks/skin_active.py [--out benchmarks/out] [--sizes 20000 100000] [--repeats 7]
                                     [--threads N]

The scene and the sliding state are ``benchmarks/skin_step.py``'s (the ``skin_slide`` forearm, target
4× coarser than the skin, the skin sliding at 30% of the target's twist rate). The masked model is the
same skin with ``active`` = the triangles whose centroid has x > 0 (the half toward the wrist); its held
vertices are put on their home points. Per size and model: the triangles assembled
(``assembler.nelems``), the free vertices, and the median time of the stages and of a whole substep
(``stable_dt`` + ``integrators.hybrid.step``). Writes ``skin_active.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from skin_step import _forearm, _median_ms, _sliding_skin  # noqa: E402


def bench_size(size: int, repeats: int, warmup_substeps: int = 40) -> dict:
    from skinsim.cases.tutorial.skin_slide import material, target_motion
    from skinsim.integrators import hybrid
    from skinsim.model import SkinModel
    from skinsim.state import Control, State

    p, skin, target = _forearm(size)
    motion = target_motion(target.points, p)

    def control(t):
        P, V = motion.positions(t), motion.velocities(t)
        return Control(t=t, x_anim=P, v_anim=V, target_points=P, target_velocities=V)

    half = skin.points[0][skin.triangles].mean(axis=0) > 0.0
    out = {}
    for name, active in (("all active", None), ("half inactive", half)):
        model = SkinModel(points=skin.points, triangles=skin.triangles, materials=material(p),
                          target_triangles=target.triangles, target_rest=target.points,
                          normal_stiffness=p.k_n, tangential_stiffness=p.k_t, normal_damping=p.c_n,
                          tangential_damping=p.c_t, tau=p.tau, rings=p.rings,
                          rebind_tolerance=p.rebind_tolerance, active=active)
        t_star = 0.25 / p.speed
        x, v = _sliding_skin(p, skin.points, t_star)
        model.apply_attachments(x, v, control(t_star))       # held vertices on their home points
        start = model.initial_state(motion.positions(t_star), t_star)
        dt, _ = model.stable_dt(x, v, start.rest)
        t0 = t_star - warmup_substeps * dt
        binding = model.initial_state(motion.positions(t0), t0).binding
        for k in range(1, warmup_substeps + 1):
            xk, vk = _sliding_skin(p, skin.points, t0 + k * dt)
            model.apply_attachments(xk, vk, control(t0 + k * dt))
            binding = model.rebind(xk, binding, control(t0 + k * dt))
        state = State(t=t_star, x=x, v=v, rest=start.rest, binding=binding)
        spare = state.copy()
        c = control(t_star + dt)
        x_next = x + dt * v
        stages = {
            "step size": lambda: model.stable_dt(state.x, state.v, state.rest),
            # the assembler itself (the substep takes the force stable_dt computed for the same state)
            "membrane force": lambda: model.assembler.force(state.x, state.rest),
            "tracking passes": lambda: model.tracking_passes(state.x, state.v, state.binding, c, dt),
            "rebinding": lambda: model.rebind(x_next, state.binding, c),
            "retarget": lambda: model.retarget(state.rest, c, dt),
            "substep": lambda: hybrid.step(model, state, spare, c, dt,
                                elastic_force=model.stable_dt(state.x, state.v, state.rest)[1]["elastic_force"]),
        }
        out[name] = {"triangles": model.n_elements, "assembled_triangles": int(model.assembler.nelems),
                     "free_vertices": int(model.free.sum()), "vertices": model.n_points,
                     "median_ms": {k: _median_ms(fn, repeats) for k, fn in stages.items()}}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"))
    parser.add_argument("--sizes", type=int, nargs="+", default=[20000, 100000])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=None, help="numba threads (default: numba's)")
    args = parser.parse_args(argv)
    import numba

    if args.threads:
        numba.set_num_threads(args.threads)
    results = {}
    for size in args.sizes:
        r = bench_size(size, args.repeats)
        results[size] = r
        full, half = r["all active"], r["half inactive"]
        print(f"~{size} triangles: assembled {full['assembled_triangles']} vs {half['assembled_triangles']}, "
              f"free vertices {full['free_vertices']} vs {half['free_vertices']}")
        for stage in full["median_ms"]:
            a, b = full["median_ms"][stage], half["median_ms"][stage]
            print(f"    {stage:16s} {a:8.2f} ms  {b:8.2f} ms  ({b / a:.2f}×)", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"benchmark": "skin_active", "repeats": args.repeats, "numba_threads": numba.get_num_threads(),
              "cpu_count": os.cpu_count(), "load_average": os.getloadavg(), "results": results,
              "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    with open(out / "skin_active.json", "w") as fh:
        json.dump(report, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
