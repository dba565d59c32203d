"""The ballistic-energy figure: how much secondary motion survives, hybrid vs implicit vs goal springs.

    python benchmarks/ballistic_energy.py [--out benchmarks/out] [--figure PATH] [--periods 12]

The scene is the wobbling jelly block of ``tests/unit/test_flesh.py::
test_ballistic_energy_survives_under_hybrid_but_not_implicit_or_goal_springs``, rebuilt here: a 0.1 m
cube of 3×3×3 cells (162 tets), its bottom face kinematic, slid 2 cm along x in 0.05 s (smoothstep)
and then held; ``Biphasic`` with E = 2e4 Pa, ν = 0.3, τ = 0, no damping. The wobble's period comes from
the lowest mode: ``scipy.sparse.linalg.eigsh`` of the projected tangent on the free dofs with the lumped
mass, at rest after the move. Three runs at 24 fps, the energy read at the end of every frame:

- ``hybrid``: the method (explicit elastic forces in adaptive substeps, retargeted rest, τ = 0);
- ``implicit``: backward Euler at the frame rate (one Newton solve per frame), same model;
- ``goal springs``: no retargeting (τ = ∞) and per-node springs toward the animated positions with
  the stiffness of the lowest mode (``goal_stiffness = ω²``), applied implicitly per node in the
  hybrid substeps.

The ballistic energy is ``FleshModel.ballistic_energy`` — kinetic energy of ``v − v_anim`` plus elastic
energy about the current rest — and, for the goal springs, their own potential ``½ Σ ω² m |x − x_anim|²``
too. Each curve is normalised by its value at the hold (the first frame at or after 0.05 s + one
frame), as in the test; the retained fraction after 10 periods is read at the first frame at or after
the hold + 10 periods (the test's last frame). Writes ``ballistic_energy.json`` (parameters, period,
every frame's energy, substeps, retained fractions) and the PNG (log-y).

Two diagnostics go to the JSON only: the hybrid with a constant substep (``Scene.dt_max`` = 0.25 ms,
below every adaptive step, so each frame splits into equal substeps) and the goal springs integrated
explicitly (``integrators.explicit``, symplectic Euler): they show where the losses of the two drawn
curves come from.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

SIZE = 0.1  # m, edge of the cube
CELLS = 3  # cells per edge (6 tets per cell)
SHIFT = 0.02  # m, how far the plate slides the block
DURATION = 0.05  # s, length of the slide
FPS = 24.0
YOUNGS_MODULUS = 2e4
POISSON_RATIO = 0.3
CONSTANT_DT = 2.5e-4  # s, below every adaptive substep of the hybrid run after the hold (diagnostic)


def wobbling_block(tau: float, goal_stiffness: float = 0.0):
    """The jelly block on its sliding plate as a ``FleshModel`` (the test's scene)."""
    from skinsim import materials as mat
    from skinsim.animation import Procedural
    from skinsim.mesh import box_tets
    from skinsim.model import FleshModel

    mesh = box_tets(size=(SIZE,) * 3, divisions=(CELLS,) * 3)
    X, tets = mesh.p.copy(), mesh.t.copy()
    base = X[2] <= X[2].min() + 1e-9

    def s(time):
        return np.clip(time / DURATION, 0.0, 1.0)

    def positions(time):
        x = X.copy()
        x[0] += SHIFT * (3 * s(time) ** 2 - 2 * s(time) ** 3)
        return x

    def velocities(time):
        v = np.zeros_like(X)
        if 0 < time < DURATION:
            v[0] = SHIFT * (6 * s(time) - 6 * s(time) ** 2) / DURATION
        return v

    animation = Procedural(positions, rest_positions=X, velocity=velocities, duration=DURATION)
    material = mat.Biphasic(youngs_modulus=YOUNGS_MODULUS, poisson_ratio=POISSON_RATIO)
    return FleshModel(
        points=X,
        tets=tets,
        materials=material,
        animation=animation,
        kinematic=base,
        tau=tau,
        goal_stiffness=goal_stiffness,
    )


def lowest_frequency(model) -> float:
    """ω (rad/s) of the lowest mode of the free dofs, at rest after the move."""
    state = model.initial_state(DURATION + 1.0)
    K = model.tangent(state.x, state.rest, project=True)
    free = np.repeat(model.free, 3)
    M = sp.diags(np.repeat(model.mass, 3)[free])
    w2 = spla.eigsh(K[free][:, free], k=1, M=M, sigma=0, which="LM")[0]
    return float(np.sqrt(w2[0]))


def energy_run(model, integrator: str, frames: int, goal: float = 0.0, dt_max: float | None = None) -> dict:
    """Per frame: t, ballistic energy (plus the goal springs' potential), substeps, substep sizes; wall s."""
    from skinsim.simulate import Scene, simulate

    t, energy, substeps, dt_min, dt_max_seen = [], [], [], [], []
    limits = []  # per substep: (t, CFL bound, strain-rate bound)
    stable_dt = model.stable_dt

    def recording_stable_dt(x, v, rest):
        dt, info = stable_dt(x, v, rest)
        limits.append((recording_stable_dt.t, info["dt_cfl"], info["dt_strain_rate"]))
        return dt, info

    recording_stable_dt.t = 0.0
    model.stable_dt = recording_stable_dt  # instance attribute: only this script's model
    t0 = time.perf_counter()
    scene = Scene(name="wobble", fps=FPS, frames=frames, flesh=model, dt_max=dt_max)
    for fr in simulate(scene, integrator=integrator):
        e = fr.stats["flesh"]["ballistic_energy"]
        if goal:
            d = fr.flesh.x - fr.flesh_control.x_anim
            e += 0.5 * float(np.sum(goal * model.mass * d * d))
        t.append(fr.t)
        energy.append(e)
        substeps.append(fr.stats["flesh"]["substeps"])
        dt_min.append(fr.stats["flesh"]["dt_min"])
        dt_max_seen.append(fr.stats["flesh"]["dt_max"])
        recording_stable_dt.t = fr.t
    after = [(c, r) for (ta, c, r) in limits if ta >= DURATION + 1.0 / FPS - 1e-9]
    return {
        "t": t,
        "energy": energy,
        "substeps": substeps,
        "dt_min": dt_min,
        "dt_max": dt_max_seen,
        "strain_rate_limited_share_after_hold": float(np.mean([r < c for c, r in after])) if after else None,
        "cfl_bound_after_hold": [float(min(c for c, _ in after)), float(max(c for c, _ in after))] if after else None,
        "wall_seconds": time.perf_counter() - t0,
    }


def figure(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = {"hybrid": ("tab:blue", "-"), "implicit": ("tab:red", "-"), "goal springs": ("tab:green", "-")}
    labels = {
        "hybrid": "hybrid (retargeted rest)",
        "implicit": "implicit, dt = 1 frame",
        "goal springs": "goal springs (k = ω²), no retargeting",
    }
    fig, ax = plt.subplots(figsize=(7.5, 5.0), dpi=80)
    P, t_hold = result["period"], result["t_hold"]
    for name, run in result["runs"].items():
        t = np.asarray(run["t"])
        e = np.asarray(run["normalised_energy"])
        keep = t >= t_hold - 1e-9
        color, ls = styles[name]
        ax.semilogy(
            (t[keep] - t_hold) / P,
            np.maximum(e[keep], 1e-30),
            ls,
            color=color,
            lw=1.6,
            marker="o",
            ms=2.5,
            label=f"{labels[name]}: {run['retained_10_periods']:.3g}",
        )
        k = result["frame_10_periods"] - 1  # the frame the retained fraction is read at
        ax.plot([(t[k] - t_hold) / P], [e[k]], "o", color=color, ms=7, mfc="none", mew=1.5)
    ax.axvline(10.0, color="k", lw=0.8, ls="--")
    ax.text(10.15, 1e-9, "10 periods", rotation=90, va="center", fontsize=9)
    ax.text(7.6, 3e-20, "implicit: round-off floor", fontsize=8, color="0.4")
    ax.set_xlabel(f"periods of the lowest mode (T = {1e3 * P:.0f} ms) since 0.05 s + 1 frame")
    ax.set_ylabel("ballistic energy / value at the hold")
    ax.set_ylim(1e-21, 3.0)
    ax.set_title("Wobbling jelly block, no damping: energy left after 10 periods", fontsize=11)
    ax.legend(fontsize=9, loc="lower left")
    ax.grid(True, which="major", lw=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"))
    parser.add_argument("--figure", default=None, help="PNG path (default: OUT/ballistic_energy.png)")
    parser.add_argument("--periods", type=float, default=12.0, help="periods to simulate after the hold")
    args = parser.parse_args(argv)
    if args.periods < 10:
        parser.error("--periods must be at least 10 (the figure marks the 10-period point)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    png = Path(args.figure) if args.figure else out / "ballistic_energy.png"

    omega = lowest_frequency(wobbling_block(tau=0.0))
    period = 2 * np.pi / omega
    t_hold = DURATION + 1.0 / FPS
    frames = int(np.ceil((t_hold + args.periods * period) * FPS))
    frames_10 = int(np.ceil((t_hold + 10 * period) * FPS))  # the test's run length
    runs = {
        "hybrid": energy_run(wobbling_block(tau=0.0), "hybrid", frames),
        "implicit": energy_run(wobbling_block(tau=0.0), "implicit", frames),
        "goal springs": energy_run(
            wobbling_block(tau=np.inf, goal_stiffness=omega**2), "hybrid", frames, goal=omega**2
        ),
    }
    # Where the losses come from (JSON only, not drawn): the hybrid at a constant substep (dt_max below
    # every adaptive step, so each frame is split into equal substeps), and the same goal springs
    # integrated explicitly (symplectic Euler, no numerical damping of the springs).
    diagnostics = {
        "hybrid, constant substep": energy_run(wobbling_block(tau=0.0), "hybrid", frames_10, dt_max=CONSTANT_DT),
        "goal springs, explicit": energy_run(
            wobbling_block(tau=np.inf, goal_stiffness=omega**2), "explicit", frames_10, goal=omega**2
        ),
    }
    for name, run in list(runs.items()) + list(diagnostics.items()):
        t, e = np.asarray(run["t"]), np.asarray(run["energy"])
        i = int(np.searchsorted(t, t_hold - 1e-9))
        run["energy_at_hold"] = float(e[i])
        run["normalised_energy"] = (e / e[i]).tolist()
        run["retained_10_periods"] = float(e[frames_10 - 1] / e[i])
        run["retained_end"] = float(e[-1] / e[i])
        run["mean_substeps_per_frame"] = float(np.mean(run["substeps"]))
        hold = slice(i, None)
        run["dt_range_after_hold"] = [float(min(run["dt_min"][hold])), float(max(run["dt_max"][hold]))]
        print(
            f"{name:>24}: energy at the hold {e[i]:.4g} J, retained after 10 periods "
            f"{run['retained_10_periods']:.3g} (at the last frame: {run['retained_end']:.3g}), "
            f"{run['mean_substeps_per_frame']:.1f} substeps per frame, substeps after the hold "
            f"{run['dt_range_after_hold'][0]:.3g}..{run['dt_range_after_hold'][1]:.3g} s"
            + (
                f" ({100 * run['strain_rate_limited_share_after_hold']:.0f}% strain-rate limited, CFL bound "
                f"{run['cfl_bound_after_hold'][0]:.3g}..{run['cfl_bound_after_hold'][1]:.3g} s)"
                if run["strain_rate_limited_share_after_hold"] is not None
                else ""
            )
            + ", "
            f"{run['wall_seconds']:.1f} s",
            flush=True,
        )
    result = {
        "benchmark": "ballistic_energy",
        "scene": {
            "size_m": SIZE,
            "cells": CELLS,
            "tets": 6 * CELLS**3,
            "shift_m": SHIFT,
            "slide_seconds": DURATION,
            "youngs_modulus_pa": YOUNGS_MODULUS,
            "poisson_ratio": POISSON_RATIO,
            "tau_s": 0.0,
            "damping": 0.0,
            "fps": FPS,
        },
        "omega_rad_s": omega,
        "period": period,
        "t_hold": t_hold,
        "frames": frames,
        "frame_10_periods": frames_10,
        "backward_euler_energy_factor_per_frame": 1.0 / (1.0 + (omega / FPS) ** 2),
        "load_average": os.getloadavg(),
        "runs": runs,
        "diagnostics": diagnostics,
    }
    print(
        f"lowest mode: ω = {omega:.4g} rad/s, period {1e3 * period:.1f} ms, ω dt = {omega / FPS:.3f} at the frame rate"
    )
    with open(out / "ballistic_energy.json", "w") as fh:
        json.dump(result, fh, indent=1)
    figure(result, png)
    print(f"wrote {out / 'ballistic_energy.json'} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
