"""Is this minute a slow one? The flesh's element pass against a compute-only loop, second by second
(run on demand).

    python benchmarks/machine_probe.py [--seconds 40] [--out benchmarks/results/machine_probe.json]

Builds the flagship at ``production`` at the landing (1.15 s, one frame simulated) and then, for
about ``seconds``, alternates: 15 calls of the flesh's step pass on one thread (its median, ms), a
latency-bound chain of square roots (5·10⁶ of them, ms; no memory traffic) and the share of CPU time
the hypervisor stole meanwhile (``/proc/stat``). A pass that slows while the chain keeps its time and
nothing is stolen is slowed by the memory system the machine shares, not by its clock.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from skinsim.io import write_json  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/machine_probe.json"))
    args = ap.parse_args(argv)
    if not args.seconds > 0:
        ap.error(f"--seconds must be > 0, got {args.seconds}")
    from numba import njit

    from skinsim.bench.machine import cpu_ticks, steal_share
    from skinsim.cases import resolve_case
    from skinsim.simulate import simulate

    @njit(nogil=True, cache=False)
    def chain(n):  # each root waits for the one before: latency, no loads
        s = 1.0
        for i in range(n):
            s = math.sqrt(s + i)
        return s

    flagship = resolve_case("flagship")
    scene = flagship.build(flagship.Params(resolution="production", frames=1, start_time=1.15))
    state = list(simulate(scene))[-1].flesh
    flesh = scene.flesh
    flesh.assembler.nthreads = 1

    def step_pass():
        flesh.assembler.force_and_step_bounds(
            state.x, state.v, state.rest, flesh.element_density, flesh.element_size, flesh.cfl, flesh.max_strain_step
        )

    step_pass()
    chain(10)
    rows = []
    end = time.perf_counter() + args.seconds
    while time.perf_counter() < end:
        before = cpu_ticks()
        times = []
        for _ in range(15):
            t = time.perf_counter()
            step_pass()
            times.append(time.perf_counter() - t)
        t = time.perf_counter()
        chain(5_000_000)
        spin = time.perf_counter() - t
        rows.append(
            {
                "element_pass_ms": 1e3 * statistics.median(times),
                "compute_chain_ms": 1e3 * spin,
                "steal_share": steal_share(before, cpu_ticks()),
            }
        )
    passes = [r["element_pass_ms"] for r in rows]
    chains = [r["compute_chain_ms"] for r in rows]
    stolen = [r["steal_share"] or 0.0 for r in rows]
    print(
        f"{len(rows)} samples: element pass {min(passes):.2f}–{max(passes):.2f} ms "
        f"(×{max(passes) / min(passes):.2f}), compute chain {min(chains):.1f}–{max(chains):.1f} ms "
        f"(×{max(chains) / min(chains):.2f}), stolen up to {100 * max(stolen):.1f}%"
    )
    result = {"what": __doc__.splitlines()[0], "load_average": list(os.getloadavg()), "samples": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, result, indent=1)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
