"""The true explicit step limit of the flagship's flesh and skin against the CFL estimate (run on demand).

    python benchmarks/stable_limit.py [--resolutions coarse default production] [--out benchmarks/results]

The hybrid's material update is symplectic Euler (``v ← v + dt M⁻¹ f(x)``, ``x ← x + dt v``;
docs/design.md 2.6). Linearized about a state, it is stable for ``dt < 2 / ω_max`` with ``ω_max² =
λ_max(M⁻¹ K)`` over the free dofs (``K`` the exact Hessian, ``M`` the lumped mass). The adaptive step
instead takes ``dt_cfl = cfl · min_e(h_e / c_e)`` (``h_e`` the element's smallest height, ``c_e`` its
P-wave speed; ``LayerBase.stable_dt``). Their ratio

    cfl* = (2 / ω_max) / min_e(h_e / c_e)

is the Courant number at which the linear update becomes unstable with *our* ``h_e`` and ``c_e``:
a ``cfl`` below it is inside the linear limit, by the factor ``cfl* / cfl``.

Both at the bind pose (the soft phase) and at the stiff phase's modulus (the flagship built with
``E × (1 + stiffening)`` for the flesh and ``E_skin × (1 + skin_stiffening)`` for the skin: past the
transition band the biphasic stiff phase adds ``2 μb`` to the modulus, ``hinge`` in
skinsim.materials.base, so its small-strain tangent is ``(1 + stiffening)`` times the soft one).
``λ_max`` of the symmetric ``M^-1/2 K M^-1/2`` by ``scipy.sparse.linalg.eigsh`` (Lanczos, largest
algebraic). For the skin ``K`` is the membrane's alone: its tracking passes are implicit
(closed-form backward Euler) and do not bound the step. Writes ``stable_limit.json`` and prints the
table of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh

from skinsim.atomic import atomic_open


def omega_max(model, x: np.ndarray, rest: np.ndarray) -> float:
    """``sqrt(λ_max(M⁻¹ K))`` over the model's free dofs at ``x`` about ``rest``, 1/s."""
    asm = model.assembler
    K = model.tangent(x, rest, project=False).tocsr()
    mass = asm.to_dofs(np.broadcast_to(model.mass, x.shape).astype(float))
    free = asm.to_dofs(np.broadcast_to(model.free, x.shape).astype(float)) > 0.5
    s = 1.0 / np.sqrt(mass[free])
    A = sp.diags(s) @ K[free][:, free] @ sp.diags(s)
    lam = eigsh(A, k=1, which="LA", tol=1e-8, return_eigenvectors=False, maxiter=20000)
    return float(np.sqrt(max(lam[0], 0.0)))


def layer_limit(model, x: np.ndarray, rest: np.ndarray) -> dict:
    """The linear limit ``2/ω_max``, the CFL's ``min(h/c)`` at ``x``, and their ratio ``cfl*``."""
    _, info = model.stable_dt(x, np.zeros_like(x), rest)
    h_over_c = info["dt_cfl"] / model.cfl
    t0 = time.perf_counter()
    w = omega_max(model, x, rest)
    dt_linear = 2.0 / w
    return {
        "omega_max": w,
        "dt_linear": dt_linear,
        "min_h_over_c": h_over_c,
        "cfl_star": dt_linear / h_over_c,
        "dt_cfl_at_default": info["dt_cfl"],
        "eigsh_seconds": time.perf_counter() - t0,
    }


def limits(resolution: str, phase: str) -> dict:
    """Both layers' limits of the flagship at ``resolution`` in the ``soft`` or ``stiff`` phase."""
    from skinsim.cases.tutorial import flagship

    p = flagship.Params(resolution=resolution)
    if phase == "stiff":
        p = flagship.Params(
            resolution=resolution,
            youngs_modulus=p.youngs_modulus * (1 + float(p.stiffening)),
            skin_youngs_modulus=p.skin_youngs_modulus * (1 + float(p.skin_stiffening)),
        )
    scene = flagship.build(p)
    flesh, skin = scene.flesh, scene.skin
    fs = flesh.initial_state(0.0)
    ss = skin.initial_state(fs.x[:, scene.skin_target_nodes], 0.0)
    return {
        "resolution": resolution,
        "phase": phase,
        "flesh": {"dofs": 3 * int(flesh.free.sum()), **layer_limit(flesh, fs.x, fs.rest)},
        "skin": {"dofs": 3 * int(skin.free.sum()), **layer_limit(skin, ss.x, ss.rest)},
    }


def markdown(rows: list[dict]) -> str:
    lines = [
        "| resolution | phase | layer | free dofs | ω_max (1/s) | 2/ω_max (ms) | min h/c (ms) | cfl* | "
        "margin at cfl 0.5 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for layer in ("flesh", "skin"):
            d = r[layer]
            lines.append(
                f"| {r['resolution']} | {r['phase']} | {layer} | {d['dofs']:,} | {d['omega_max']:.4g} | "
                f"{1e3 * d['dt_linear']:.4f} | {1e3 * d['min_h_over_c']:.4f} | {d['cfl_star']:.3f} | "
                f"{d['cfl_star'] / 0.5:.2f}× |"
            )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--resolutions", nargs="+", default=["coarse", "default", "production"])
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args(argv)
    rows = []
    for resolution in args.resolutions:
        for phase in ("soft", "stiff"):
            rows.append(limits(resolution, phase))
            print(json.dumps(rows[-1]), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_open(out / "stable_limit.json") as fh:
        fh.write(json.dumps({"what": __doc__.split("\n")[0], "load": list(os.getloadavg()), "rows": rows}, indent=1))
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
