"""Cost of the flesh: assembly (fused vs scikit-fem), one hybrid substep, one implicit Newton iteration,
and the jiggling limb's seconds per frame (run on demand; not a test).

    python benchmarks/flesh_step.py [--out benchmarks/out] [--quick] [--sizes 10k 50k 200k]
                                    [--repeats 7] [--limb-frames 36] [--figure PATH]

Meshes: a limb-shaped box (``skinsim.mesh.box_tets``, 0.5 × 0.12 × 0.12 m, ~cubic cells of six tets)
at ~10k, ~50k and ~200k tets (``--quick``: 10k only), with the ``jiggle_limb`` tutorial's material
(``Biphasic``, E = 3e4 Pa, ν = 0.4, stiffening 10), its two-bone ``Rig`` and a kinematic bone core
(nodes within 2 cm of the axis). The state is taken mid-swing: the bones at t* = 0.55 × motion_time
(the limb's tip at ~2 m/s), the flesh lagging them smoothly by up to 2 ms of the motion (nothing at the
bone core, all of it at the surface; strains of a few percent), the rest retargeted (τ = 0). From there
``--repeats`` hybrid substeps are run one after
another (``stable_dt`` then ``integrators.hybrid.step``, as the frame loop does) and their positions
are the inputs of every other measurement, so the SVD warm start sees per-substep changes as in a run.

Measured, one process, median of ``--repeats`` (≥ 5). The sizes are measured round-robin (sample j of
every size, then sample j + 1), so a change of the machine's load hits all sizes alike; where two paths
are compared they run side by side in the same repeat (alternating which goes first), and the ratio is
the median of the per-repeat ratios — the machine is shared, so the ratios are what count:

- ``force``: ``FusedAssembler.force(x)`` (F, invertible SVD, Biphasic stress, scatter) vs scikit-fem:
  ``F`` interpolated by the basis (``skinsim.mapping.deformation_gradient``), ``P =
  material.stress(F)``, ``skinsim.forms.assemble_force(basis, P)`` (the ``internal_force``
  ``LinearForm``), one quadrature point per tet as in the model's basis. Material work counted in both.
- ``tangent``: ``FusedAssembler.tangent(x, project=True)`` vs ``material.tangent(F, project=True)`` +
  ``assemble_tangent(basis, A)`` (the ``tangent_stiffness`` ``BilinearForm``). Both results are
  compared (max relative difference in the JSON).
- ``hybrid substep``: ``FleshModel.stable_dt`` + ``hybrid.step``, and each alone (``stable_dt`` computes
  the elastic force in its pass and the step reuses it); also the rest pass (``FusedAssembler.set_rest``)
  and the retarget as ``finish`` calls it (``FleshModel.retarget(..., x=x⁺)``): at the tutorial's τ = 0,
  and, on a second model with τ = 50 ms, the energy-guarded partial blend.
- ``implicit Newton iteration``: ``implicit.step`` with ``NewtonSettings(max_iterations=1)`` at a frame
  (dt = 1/24 s) — energy and force, projected tangent, the free-dof system, Jacobi-CG (rtol 1e-6, at most
  500 iterations), the line search and the retarget. The linear solve is timed by wrapping
  ``implicit._solve``; its CG iteration count is measured once afterwards on the same system. Run with
  ``--blas-threads 1`` too: scipy's CG spends its time in level-1 BLAS, which OpenBLAS threads.
- ``jiggle_limb``: ``simulate`` of the tutorial at ``coarse`` and ``default`` resolution, hybrid (and
  implicit for comparison), wall seconds per frame over ``--limb-frames`` frames, substeps per frame and
  the share of substeps whose step the strain-rate limit (not the CFL bound) set.

Targets (2-core machine, 50k tets): force ≤ 5 ms and ≥ 25× the skfem ``LinearForm``; projected tangent
≤ 0.2 s and ≥ 10× the skfem ``BilinearForm``; every cost growing no faster than linearly from 10k to 200k
(fitted exponent of time vs tets ≤ 1.1, the 0.1 for timing noise on a loaded machine).

Writes ``flesh_step.json`` (every timing, the load average before and after each size, threads,
versions) and ``flesh_step.png`` (time vs tets, log-log) to ``--out``; ``--figure`` writes the chart
there instead.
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

# divisions (x, y, z) of the 0.5 × 0.12 × 0.12 m box: ~10k, ~50k, ~200k tets
SIZES = {"10k": (30, 8, 8), "50k": (50, 13, 13), "200k": (80, 20, 20)}
LIMB_SIZE = (0.5, 0.12, 0.12)
BONE_RADIUS = 0.02
LAG = 0.002  # s, how far the outer flesh lags the bones in the benchmark state
FRAME = 1.0 / 24.0  # s, the implicit step
TAU_GUARDED = 0.05  # s, the partial-blend τ whose energy-guarded retarget is timed too

TARGETS = {
    "force_ms_at_50k": 5.0,
    "force_speedup_at_50k": 25.0,
    "tangent_s_at_50k": 0.2,
    "tangent_speedup_at_50k": 10.0,
    "max_growth_exponent": 1.1,
}


def _load() -> list:
    return [round(v, 2) for v in os.getloadavg()]


def limb_model(divisions, tau=None):
    """A FleshModel of the limb box with the jiggle_limb rig, material and bone core (τ: the tutorial's)."""
    from skinsim.cases.tutorial import jiggle_limb
    from skinsim.mesh import box_tets
    from skinsim.model import FleshModel

    p = jiggle_limb.Params()
    mesh = box_tets(size=LIMB_SIZE, divisions=divisions, origin=tuple(-0.5 * s for s in LIMB_SIZE))
    X = mesh.p
    material = jiggle_limb.MATERIALS[p.material](
        youngs_modulus=p.youngs_modulus,
        poisson_ratio=p.poisson_ratio,
        density=p.density,
        stiffening=p.stiffening,
        stretch_threshold=p.stretch_threshold,
    )
    kinematic = np.hypot(X[1], X[2]) <= BONE_RADIUS + 1e-9
    model = FleshModel(
        points=X,
        tets=mesh.t,
        materials=material,
        animation=jiggle_limb.rig(X, p),
        kinematic=kinematic,
        tau=p.tau if tau is None else tau,
        damping_alpha=p.damping_alpha,
        damping_beta=p.damping_beta,
    )
    return model, mesh, material, p


def lagging_state(model, t_star):
    """Bones at ``t_star``; the flesh lags them by up to ``LAG``, more the farther from the bone core.

    Each free node sits at ``x_anim(t*) + w (x_anim(t* − LAG) − x_anim(t*))`` with velocity blended the
    same way, ``w`` growing linearly from 0 at the bone radius to 1 at the surface: a smooth
    follow-through in the soft phase (strains of a few percent), the rest retargeted to ``t*`` (τ = 0).
    """
    state = model.initial_state(t_star)
    r = np.hypot(model.points[1], model.points[2])
    w = np.clip((r - BONE_RADIUS) / (r.max() - BONE_RADIUS), 0.0, 1.0) * model.free
    state.x += w * (model.animation.positions(t_star - LAG) - state.x)
    state.v += w * (model.animation.velocities(t_star - LAG) - state.v)
    return state


def _median(samples):
    return statistics.median(samples)


def _timed(fn, *args):
    t0 = time.perf_counter()
    result = fn(*args)
    return time.perf_counter() - t0, result


class SizeBench:
    """One mesh size: its model, skfem basis and the states the measurements run on."""

    def __init__(self, label: str):
        from skfem import MeshTet1

        from skinsim.forms import assemble_force, assemble_tangent
        from skinsim.integrators import hybrid
        from skinsim.mapping import deformation_gradient, tet_basis

        self.label = label
        self.load_before = _load()
        t0 = time.perf_counter()
        self.model, _, self.material, p = limb_model(SIZES[label])
        self.build_s = time.perf_counter() - t0
        model, material = self.model, self.material
        self.asm = model.assembler
        print(
            f"{label}: {model.n_elements} tets, {model.n_points} nodes ({int(model.kinematic.sum())} kinematic), "
            f"backend {self.asm.backend}, {self.asm.nthreads} threads; load {self.load_before}",
            flush=True,
        )
        self.state = lagging_state(model, 0.55 * p.motion_time)
        self.spare = self.state.copy()
        for _ in range(2):  # compile and warm
            dt, info = model.stable_dt(self.state.x, self.state.v, self.state.rest)
            hybrid.step(
                model, self.state, self.spare, model.control(self.state.t + dt), dt, elastic_force=info["elastic_force"]
            )
            self.state, self.spare = self.spare, self.state
        self.states, self.dts, self.limits = [], [], []
        self.samples = {
            k: []
            for k in (
                "step_size",
                "step",
                "set_rest",
                "retarget",
                "retarget_guarded",
                "force_fused",
                "force_skfem",
                "tangent_fused",
                "tangent_skfem",
                "newton",
                "newton_solve",
            )
        }
        self.basis = None
        self.model_tau = None
        self._skfem_force = lambda x: assemble_force(self.basis, material.stress(deformation_gradient(self.basis, x)))
        self._skfem_tangent = lambda x: assemble_tangent(
            self.basis, material.tangent(deformation_gradient(self.basis, x), project=True)
        )
        self._MeshTet1, self._tet_basis = MeshTet1, tet_basis

    # -- one sample of each measurement ------------------------------------------------------------
    def substep(self):
        """One hybrid substep as the frame loop takes it: stable_dt, then hybrid.step (state advances)."""
        from skinsim.integrators import hybrid

        model, s = self.model, self.state
        self.states.append(s.copy())
        t_size, (dt, info) = _timed(model.stable_dt, s.x, s.v, s.rest)
        control = model.control(s.t + dt)
        t_step, _ = _timed(hybrid.step, model, s, self.spare, control, dt, elastic_force=info["elastic_force"])
        self.state, self.spare = self.spare, self.state
        self.samples["step_size"].append(t_size)
        self.samples["step"].append(t_step)
        self.dts.append(dt)
        self.limits.append("strain rate" if info["dt_strain_rate"] < info["dt_cfl"] else "CFL")

    def rest_and_retarget(self, j: int):
        s, s_next = self.states[j], self.states[min(j + 1, len(self.states) - 1)]
        control = self.model.control(s.t + self.dts[j])
        self.asm.set_rest(self.model._rest0_active)  # another rest (set_rest skips the one it has)
        self.samples["set_rest"].append(_timed(self.asm.set_rest, s.rest)[0])
        self.samples["retarget"].append(_timed(self.model.retarget, s.rest, control, self.dts[j], s_next.x)[0])
        # A partial blend (τ = 50 ms) is energy-guarded: the same step on a model with that τ, from a rest
        # halfway back to the bind pose (so the blend really moves).
        if self.model_tau is None:
            self.model_tau = limb_model(SIZES[self.label], tau=TAU_GUARDED)[0]
        lagging = 0.5 * (s.rest + self.model_tau.rest0)
        self.samples["retarget_guarded"].append(
            _timed(self.model_tau.retarget, lagging, control, self.dts[j], s_next.x)[0]
        )

    def _prepare_assembly(self):
        if self.basis is None:
            rest = self.states[0].rest
            self.basis = self._tet_basis(
                self._MeshTet1(self.model.points, self.model.tets, sort_t=False, validate=False), rest, intorder=1
            )
            self.asm.set_rest(rest)
            self.asm.force(self.states[0].x), self._skfem_force(self.states[0].x)  # warm
        self.asm.set_rest(self.states[0].rest)

    def _pair(self, j, fused, skfem, names):
        x = self.states[j].x
        order = [(fused, names[0]), (skfem, names[1])]
        if j % 2:  # alternate which path goes first
            order.reverse()
        out = {}
        for fn, name in order:
            t, out[name] = _timed(fn, x)
            self.samples[name].append(t)
        return out[names[0]], out[names[1]]

    def force(self, j: int):
        self._prepare_assembly()
        f, g = self._pair(j, lambda x: self.asm.force(x)[0], self._skfem_force, ("force_fused", "force_skfem"))
        if j == 0:
            self.force_difference = float(np.abs(self.asm.to_dofs(f) + g).max() / np.abs(g).max())

    def tangent(self, j: int):
        self._prepare_assembly()
        K, K_skfem = self._pair(
            j, lambda x: self.asm.tangent(x, project=True), self._skfem_tangent, ("tangent_fused", "tangent_skfem")
        )
        if j == 0:
            self.tangent_difference = float(abs(K - K_skfem).max() / abs(K_skfem).max())

    def newton(self, warm: bool = False):
        """One implicit Newton iteration at a frame; the linear solve timed by wrapping implicit._solve."""
        from skinsim.integrators import implicit

        settings = implicit.NewtonSettings(max_iterations=1)
        original, solves = implicit._solve, []

        def timed_solve(H, rhs, st, modes=None):
            t, d = _timed(original, H, rhs, st, modes)
            solves.append(t)
            if not hasattr(self, "_system"):
                self._system = (H, rhs, st)
            return d

        implicit._solve = timed_solve
        try:
            s = self.states[0]
            out = s.copy()
            t, _ = _timed(
                lambda: implicit.step(self.model, s, out, self.model.control(s.t + FRAME), FRAME, settings=settings)
            )
        finally:
            implicit._solve = original
        if not warm:
            self.samples["newton"].append(t)
            self.samples["newton_solve"].append(sum(solves))

    def cg_iterations(self) -> int:
        """CG iterations of the first Newton system, to the solver's own tolerance (measured once)."""
        import scipy.sparse.linalg as spla

        H, rhs, st = self._system
        diag = H.diagonal()
        count = [0]
        spla.cg(
            H,
            rhs,
            rtol=st.cg_rtol,
            atol=0.0,
            maxiter=st.cg_maxiter,
            M=spla.LinearOperator(H.shape, matvec=lambda r: r / diag),
            callback=lambda _: count.__setitem__(0, count[0] + 1),
        )
        del self._system
        return count[0]

    def result(self) -> dict:
        from skinsim.integrators import implicit

        m = {k: v for k, v in self.samples.items()}
        pair = lambda a, b: _median([y / x for x, y in zip(m[a], m[b], strict=True)])
        cg = self.cg_iterations()
        return {
            "label": self.label,
            "tets": self.model.n_elements,
            "nodes": self.model.n_points,
            "kinematic_nodes": int(self.model.kinematic.sum()),
            "divisions": SIZES[self.label],
            "build_seconds": self.build_s,
            "substep_dt_s": self.dts,
            "dt_limits": self.limits,
            "force": {
                "fused_s": _median(m["force_fused"]),
                "skfem_s": _median(m["force_skfem"]),
                "speedup": pair("force_fused", "force_skfem"),
                "max_rel_difference": self.force_difference,
                "fused_samples_s": m["force_fused"],
                "skfem_samples_s": m["force_skfem"],
            },
            "tangent": {
                "fused_s": _median(m["tangent_fused"]),
                "skfem_s": _median(m["tangent_skfem"]),
                "speedup": pair("tangent_fused", "tangent_skfem"),
                "max_rel_difference": self.tangent_difference,
                "fused_samples_s": m["tangent_fused"],
                "skfem_samples_s": m["tangent_skfem"],
            },
            "hybrid": {
                "step_size_s": _median(m["step_size"]),
                "step_s": _median(m["step"]),
                "substep_s": _median([a + b for a, b in zip(m["step_size"], m["step"], strict=True)]),
                "set_rest_s": _median(m["set_rest"]),
                "retarget_s": _median(m["retarget"]),
                "retarget_guarded_s": _median(m["retarget_guarded"]),
                "tau_guarded": TAU_GUARDED,
            },
            "implicit_newton_iteration": {
                "dt": FRAME,
                "iteration_s": _median(m["newton"]),
                "linear_solve_s": _median(m["newton_solve"]),
                "cg_iterations": cg,
                "cg_maxiter": implicit.NewtonSettings().cg_maxiter,
                "samples_s": m["newton"],
            },
            "load_before": self.load_before,
            "load_after": _load(),
        }


def bench_sizes(labels: list, repeats: int) -> list:
    """Every measurement round-robin over the sizes (sample j of every size, then sample j + 1), so a
    change of the machine's load hits all sizes alike and the growth exponents stay meaningful."""
    benches = [SizeBench(label) for label in labels]
    stages = [
        ("hybrid substeps", lambda b, j: b.substep()),
        ("rest pass and retarget", lambda b, j: b.rest_and_retarget(j)),
        ("force pass, fused vs skfem", lambda b, j: b.force(j)),
        ("tangent, fused vs skfem", lambda b, j: b.tangent(j)),
    ]
    for name, fn in stages:
        for j in range(repeats):
            for b in benches:
                fn(b, j)
        print(f"  {name}: done, load {_load()}", flush=True)
    for b in benches:
        b.newton(warm=True)
    for _ in range(repeats):
        for b in benches:
            b.newton()
    print(f"  implicit Newton iterations: done, load {_load()}", flush=True)
    results = [b.result() for b in benches]
    for r in results:
        f, k, h, n = r["force"], r["tangent"], r["hybrid"], r["implicit_newton_iteration"]
        print(
            f"  {r['label']}: force fused {1e3 * f['fused_s']:.2f} ms, skfem {1e3 * f['skfem_s']:.1f} ms, "
            f"×{f['speedup']:.1f}; tangent fused {k['fused_s']:.3f} s, skfem {k['skfem_s']:.2f} s, "
            f"×{k['speedup']:.1f}; substep {1e3 * h['substep_s']:.1f} ms (stable_dt {1e3 * h['step_size_s']:.1f}, "
            f"step {1e3 * h['step_s']:.1f}); Newton iteration {n['iteration_s']:.2f} s "
            f"({n['cg_iterations']} CG iterations)",
            flush=True,
        )
    return results


def bench_limb(resolution: str, integrator: str, frames: int) -> dict:
    """Wall seconds per frame of the jiggle_limb tutorial, with the dt limit of every substep."""
    from skinsim.cases.tutorial import jiggle_limb
    from skinsim.simulate import simulate

    load_before = _load()
    scene = jiggle_limb.build(jiggle_limb.Params(resolution=resolution, frames=frames))
    model = scene.flesh
    limits = []
    stable_dt = model.stable_dt

    def recording_stable_dt(x, v, rest):
        dt, info = stable_dt(x, v, rest)
        limits.append(info["dt_strain_rate"] < info["dt_cfl"])
        return dt, info

    model.stable_dt = recording_stable_dt  # instance attribute: only this benchmark's model
    walls, substeps, newton = [], [], []
    last = time.perf_counter()
    for fr in simulate(scene, integrator=integrator):
        now = time.perf_counter()
        walls.append(now - last)
        last = now
        substeps.append(fr.stats["flesh"]["substeps"])
        newton.append(fr.stats["flesh"].get("newton_iterations", 0))
    out = {
        "resolution": resolution,
        "integrator": integrator,
        "tets": model.n_elements,
        "frames": frames,
        "seconds_per_frame_mean": float(np.mean(walls)),
        "seconds_per_frame_median": _median(walls),
        "seconds_total": float(np.sum(walls)),
        "substeps_per_frame": float(np.mean(substeps)),
        "ms_per_substep": 1e3 * float(np.sum(walls)) / max(1, sum(substeps)),
        "strain_rate_limited_share": float(np.mean(limits)) if limits else None,
        "newton_iterations_per_frame": float(np.mean(newton)),
        "wall_per_frame_s": walls,
        "load_before": load_before,
        "load_after": _load(),
    }
    print(
        f"jiggle_limb {resolution} ({out['tets']} tets), {integrator}: {out['seconds_per_frame_mean']:.3f} s per "
        f"frame (median {out['seconds_per_frame_median']:.3f}), {out['substeps_per_frame']:.0f} substeps per frame"
        + (
            f", {100 * out['strain_rate_limited_share']:.0f}% strain-rate limited"
            if limits
            else f", {out['newton_iterations_per_frame']:.1f} Newton iterations per frame"
        )
        + f"; load {out['load_after']}",
        flush=True,
    )
    return out


def growth(results: list, pick) -> float | None:
    """Fitted exponent b of time ∝ tets^b over the measured sizes (None with one size)."""
    if len(results) < 2:
        return None
    E = np.log([r["tets"] for r in results])
    t = np.log([pick(r) for r in results])
    return float(np.polyfit(E, t, 1)[0])


MEASURES = {
    "force, fused": lambda r: r["force"]["fused_s"],
    "force, skfem LinearForm": lambda r: r["force"]["skfem_s"],
    "tangent, fused": lambda r: r["tangent"]["fused_s"],
    "tangent, skfem BilinearForm": lambda r: r["tangent"]["skfem_s"],
    "hybrid substep": lambda r: r["hybrid"]["substep_s"],
    "implicit Newton iteration": lambda r: r["implicit_newton_iteration"]["iteration_s"],
}


def chart(results: list, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = {
        "force, fused": ("tab:blue", "-o"),
        "force, skfem LinearForm": ("tab:blue", "--o"),
        "tangent, fused": ("tab:orange", "-s"),
        "tangent, skfem BilinearForm": ("tab:orange", "--s"),
        "hybrid substep": ("tab:green", "-^"),
        "implicit Newton iteration": ("tab:red", "-v"),
    }
    fig, ax = plt.subplots(figsize=(7.5, 5.0), dpi=80)
    E = np.array([r["tets"] for r in results], float)
    for name, pick in MEASURES.items():
        color, style = styles[name]
        ax.loglog(E, [pick(r) for r in results], style, color=color, ms=5, lw=1.4, label=name)
    if E.size > 1:
        ref = np.array([E.min(), E.max()])
        ax.loglog(
            ref,
            2e-2 * ref / ref[0] * results[0]["force"]["fused_s"] / 2e-2,
            ":",
            color="0.5",
            lw=1,
            label="linear growth (from fused force at 10k)",
        )
    near = min(results, key=lambda r: abs(np.log(r["tets"] / 5e4)))
    ax.plot([near["tets"]], [TARGETS["force_ms_at_50k"] * 1e-3], "*", color="tab:blue", ms=11, mfc="none")
    ax.plot([near["tets"]], [TARGETS["tangent_s_at_50k"]], "*", color="tab:orange", ms=11, mfc="none")
    ax.set_xlabel("tets")
    ax.set_ylabel("seconds (median)")
    ax.set_title("Flesh costs: fused assembler vs scikit-fem forms (stars: targets at 50k)", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(True, which="major", lw=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def table(results: list, limbs: list, exponents: dict) -> str:
    rows = [("tets", [f"{r['tets']:,}" for r in results], "")]
    rows += [
        ("force, fused (ms)", [f"{1e3 * r['force']['fused_s']:.2f}" for r in results], exponents["force, fused"]),
        (
            "force, skfem LinearForm (ms)",
            [f"{1e3 * r['force']['skfem_s']:.1f}" for r in results],
            exponents["force, skfem LinearForm"],
        ),
        ("  speedup (paired median)", [f"{r['force']['speedup']:.1f}×" for r in results], ""),
        ("tangent, fused (s)", [f"{r['tangent']['fused_s']:.3f}" for r in results], exponents["tangent, fused"]),
        (
            "tangent, skfem BilinearForm (s)",
            [f"{r['tangent']['skfem_s']:.2f}" for r in results],
            exponents["tangent, skfem BilinearForm"],
        ),
        ("  speedup (paired median)", [f"{r['tangent']['speedup']:.1f}×" for r in results], ""),
        (
            "hybrid substep (ms)",
            [f"{1e3 * r['hybrid']['substep_s']:.1f}" for r in results],
            exponents["hybrid substep"],
        ),
        ("  stable_dt (ms)", [f"{1e3 * r['hybrid']['step_size_s']:.1f}" for r in results], ""),
        ("  hybrid.step (ms)", [f"{1e3 * r['hybrid']['step_s']:.1f}" for r in results], ""),
        ("  set_rest, one call (ms)", [f"{1e3 * r['hybrid']['set_rest_s']:.2f}" for r in results], ""),
        ("  retarget, τ = 0 (ms)", [f"{1e3 * r['hybrid']['retarget_s']:.2f}" for r in results], ""),
        (
            "  retarget, τ = 50 ms, guarded (ms)",
            [f"{1e3 * r['hybrid']['retarget_guarded_s']:.1f}" for r in results],
            "",
        ),
        (
            "implicit Newton iteration (s)",
            [f"{r['implicit_newton_iteration']['iteration_s']:.2f}" for r in results],
            exponents["implicit Newton iteration"],
        ),
        ("  of which CG solve (s)", [f"{r['implicit_newton_iteration']['linear_solve_s']:.2f}" for r in results], ""),
        ("  CG iterations", [f"{r['implicit_newton_iteration']['cg_iterations']}" for r in results], ""),
        ("load average (1 min) after", [f"{r['load_after'][0]:.1f}" for r in results], ""),
    ]
    width = max(len(r[0]) for r in rows)
    lines = []
    for name, cells, exp in rows:
        e = "" if exp == "" else ("growth exponent" if name == "tets" else (f"{exp:.2f}" if exp is not None else "-"))
        if name == "tets":
            e = "exponent"
        lines.append(f"{name:<{width}}  " + "  ".join(f"{c:>9}" for c in cells) + f"  {e:>8}")
    for limb in limbs:
        lines.append(
            f"jiggle_limb {limb['resolution']} ({limb['tets']} tets), {limb['integrator']}: "
            f"{limb['seconds_per_frame_mean']:.3f} s/frame (median {limb['seconds_per_frame_median']:.3f}), "
            f"{limb['substeps_per_frame']:.0f} substeps/frame, {limb['ms_per_substep']:.2f} ms/substep"
        )
    return "\n".join(lines)


def verdicts(results: list, exponents: dict) -> dict:
    out = {}
    near = [r for r in results if r["label"] == "50k"]
    if near:
        r = near[0]
        force_ms = 1e3 * r["force"]["fused_s"]
        out["force_ms_at_50k"] = (force_ms, force_ms <= TARGETS["force_ms_at_50k"])
        out["force_speedup_at_50k"] = (r["force"]["speedup"], r["force"]["speedup"] >= TARGETS["force_speedup_at_50k"])
        out["tangent_s_at_50k"] = (r["tangent"]["fused_s"], r["tangent"]["fused_s"] <= TARGETS["tangent_s_at_50k"])
        out["tangent_speedup_at_50k"] = (
            r["tangent"]["speedup"],
            r["tangent"]["speedup"] >= TARGETS["tangent_speedup_at_50k"],
        )
    for name in ("force, fused", "tangent, fused", "hybrid substep", "implicit Newton iteration"):
        if exponents[name] is not None:
            out[f"linear growth: {name}"] = (exponents[name], exponents[name] <= TARGETS["max_growth_exponent"])
    return {k: {"value": v, "met": bool(m)} for k, (v, m) in out.items()}


def reexec_with_blas_threads(threads, script, argv=None) -> None:
    """Re-execute ``script`` with OPENBLAS_NUM_THREADS/OMP_NUM_THREADS = ``threads`` unless already so
    (BLAS reads its thread count once, at import); ``threads`` None: keep the environment."""
    if threads is None or os.environ.get("OPENBLAS_NUM_THREADS") == str(threads):
        return
    os.environ["OPENBLAS_NUM_THREADS"] = os.environ["OMP_NUM_THREADS"] = str(threads)
    os.execv(sys.executable, [sys.executable, os.path.abspath(script)] + list(sys.argv[1:] if argv is None else argv))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"))
    parser.add_argument("--quick", action="store_true", help="10k tets only, coarse limb only")
    parser.add_argument("--sizes", nargs="+", choices=sorted(SIZES), default=None)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--limb-frames", type=int, default=36, help="frames of the jiggle_limb runs (0: skip)")
    parser.add_argument("--figure", default=None, help="chart path (default: OUT/flesh_step.png)")
    parser.add_argument(
        "--blas-threads",
        type=int,
        default=None,
        help="run with OPENBLAS_NUM_THREADS/OMP_NUM_THREADS set to this (re-executes)",
    )
    args = parser.parse_args(argv)
    reexec_with_blas_threads(args.blas_threads, __file__, argv)
    if args.repeats < 5:
        parser.error("--repeats must be at least 5")
    sizes = args.sizes or (["10k"] if args.quick else ["10k", "50k", "200k"])
    sizes = sorted(sizes, key=lambda s: SIZES[s][0])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import numba
    import scipy
    import skfem

    load_start = _load()
    print(
        f"load average at the start: {load_start} on {os.cpu_count()} cores; numba threads "
        f"{numba.get_num_threads()}; OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}",
        flush=True,
    )
    results = bench_sizes(sizes, args.repeats)
    limbs = []
    if args.limb_frames > 0:
        for resolution in ["coarse"] if args.quick else ["coarse", "default"]:
            for integrator in ("hybrid", "implicit"):
                limbs.append(bench_limb(resolution, integrator, args.limb_frames))
    exponents = {name: growth(results, pick) for name, pick in MEASURES.items()}
    checks = verdicts(results, exponents)
    text = table(results, limbs, exponents)
    print("\n" + text + "\n")
    for name, v in checks.items():
        print(f"target {name}: {v['value']:.3g} -> {'met' if v['met'] else 'NOT met'}")
    report = {
        "benchmark": "flesh_step",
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
        "targets": TARGETS,
        "blas_threads_env": {
            k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "NUMBA_NUM_THREADS")
        },
        "growth_exponents": exponents,
        "verdicts": checks,
        "results": results,
        "jiggle_limb": limbs,
        "table": text,
    }
    with open(out / "flesh_step.json", "w") as fh:
        json.dump(report, fh, indent=1)
    png = Path(args.figure) if args.figure else out / "flesh_step.png"
    chart(results, png)
    print(f"wrote {out / 'flesh_step.json'} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
