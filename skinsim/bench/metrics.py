"""What the bench measures: a run's errors against a known answer, the equal-error speed-up, the
stability outcome of a cell, and the explicit tracking step limit.

Speed vs accuracy, per run (:func:`speed_rows`), relative to a known answer:

- ``position_rms_mm`` / ``position_max_mm`` (:func:`run_errors`): skin vertices (flesh-only scenes:
  the flesh's boundary nodes) against the reference, RMS and max over vertices and frames, mm;
- ``offset_mm``: skin: the largest normal tracking offset ``|n·(x − p)|``; flesh: the largest
  follow-through ``|x − x_anim|`` of a boundary node (mm), beside the reference's;
- ``ballistic_retained``: flesh: ballistic energy (kinetic energy relative to the animation plus
  elastic energy about the current rest) at the last frame over the reference's;

and per case and variant, :func:`equal_error_speedups`: the hybrid's time against each implicit
peer's line (backward Euler, implicit midpoint) at the hybrid's error. Stability, per cell
(:func:`outcome`, :func:`stability_rows`): diverged / inverted / over-stretched / off target /
stable, then per material and method the first failing speed-up (:func:`first_failures`) and for
skin studies the step caps against the predicted explicit limit (:func:`step_limits`,
:func:`explicit_tracking_limit`).

Reads run directories (frames, reports); writes nothing.
"""

from __future__ import annotations

import math
import os
import statistics
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import skfem

from skinsim.cases import resolve_case

from ..io import read_frame, read_series
from ..mesh import boundary_surface
from ..runner import apply_overrides, read_report

PathLike = str | os.PathLike

__all__ = [
    "PathLike",
    "FRAME",
    "method_label",
    "step_cap",
    "fmt",
    "explicit_tracking_limit",
    "run_errors",
    "speed_rows",
    "equal_error_speedups",
    "IMPLICIT_PEERS",
    "OUTCOMES",
    "outcome",
    "stability_rows",
    "failing_runs",
    "first_failures",
    "step_limits",
]

#: One frame at 24 fps (s): the step cap ``None`` of a study's method.
FRAME = 1.0 / 24.0


def method_label(integrator: str, dt_max: float | None) -> str:
    """A method's name in tables and charts: ``'implicit, dt ≤ frame/16'``."""
    if dt_max is None or abs(dt_max - FRAME) < 1e-12:
        return f"{integrator}, dt ≤ 1 frame"
    ratio = FRAME / dt_max
    if abs(ratio - round(ratio)) < 1e-6:
        return f"{integrator}, dt ≤ frame/{int(round(ratio))}"
    return f"{integrator}, dt ≤ {dt_max * 1e3:.3g} ms"


def step_cap(dt_max: float | None) -> float:
    """A method's substep cap (s): ``None`` is one frame."""
    return FRAME if dt_max is None else float(dt_max)


def fmt(value, digits: int = 3) -> str:
    """A table cell: ``–`` for None, yes/no, 3 significant digits (exponent outside [1e-3, 1e4))."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if value == 0:
            return "0"
        if abs(value) >= 1e4 or abs(value) < 1e-3:
            return f"{value:.{digits - 1}e}"
        return f"{value:.{digits}g}"
    return str(value)


def explicit_tracking_limit(k: float, c: float = 0.0) -> float:
    """The largest stable step (s) of explicit (symplectic Euler) tracking ``ẍ = −k x − c ẋ``
    (per unit mass): ``(sqrt(c² + 4k) − c) / k`` (``2 / sqrt(k)`` undamped), and ``dt < 2 / c``.

    From the amplification matrix of ``v⁺ = (1 − dt c) v − dt k x``, ``x⁺ = x + dt v⁺``: trace
    ``2 − dt² k − dt c``, determinant ``1 − dt c``; both eigenvalues inside the unit circle iff
    ``0 < dt c < 2`` and ``dt² k + 2 dt c < 4``.
    """
    limit = (math.sqrt(c * c + 4.0 * k) - c) / k
    return min(limit, 2.0 / c) if c > 0 else limit


# ============================================================================================
# errors of a run


def frames_of(run_dir: Path, layer: str) -> list[tuple[float, np.ndarray, dict]]:
    """``[(t, x (3, N), point data)]`` of a run's VTU series for ``layer`` (the whole frames)."""
    pvd = Path(run_dir) / f"{layer}.pvd"
    if not pvd.exists():
        return []
    out = []
    for t, path in read_series(pvd):
        if path.exists():
            x, point, _ = read_frame(path)
            out.append((float(t), x, point))
    return out


def observed_nodes(scene, layer: str) -> np.ndarray:
    """The vertices a user sees: every skin vertex, or the flesh's boundary nodes."""
    if layer == "skin":
        return np.arange(scene.skin.n_points)
    mesh = skfem.MeshTet1(
        np.ascontiguousarray(scene.flesh.points), np.ascontiguousarray(scene.flesh.tets), validate=False
    )
    return np.asarray(boundary_surface(mesh).node_map)


def run_errors(
    run_dir: PathLike, layer: str, nodes: np.ndarray, reference: Callable[[float], np.ndarray] | PathLike
) -> dict:
    """Position error (mm) of ``layer`` at ``nodes`` over the run's frames against ``reference``:
    a callable ``t -> x (3, N)`` (a closed form) or the run directory of a reference run (frame by
    frame). Returns ``position_rms_mm``, ``position_max_mm`` (RMS and max over vertices and
    frames) and ``frames_compared``; a run with no frame gives ``None`` errors."""
    frames = frames_of(Path(run_dir), layer)
    if callable(reference):
        ref = [(t, reference(t)) for t, _, _ in frames]
    else:
        ref = [(t, x) for t, x, _ in frames_of(Path(reference), layer)]
    n = min(len(frames), len(ref))
    if n == 0:
        return {"position_rms_mm": None, "position_max_mm": None, "frames_compared": 0}
    squares, worst = 0.0, 0.0
    for (t, x, _), (t_ref, x_ref) in zip(frames[:n], ref[:n], strict=True):
        if abs(t - t_ref) > 1e-9 * max(1.0, t):
            raise ValueError(f"{run_dir}: frame at t = {t} s against a reference at {t_ref} s")
        d = np.linalg.norm(x[:, nodes] - x_ref[:, nodes], axis=0)
        squares += float(np.sum(d * d))
        worst = max(worst, float(d.max()))
    rms = math.sqrt(squares / (n * len(nodes)))
    return {"position_rms_mm": 1e3 * rms, "position_max_mm": 1e3 * worst, "frames_compared": n}


def _follow_through(run_dir: Path, nodes: np.ndarray) -> float | None:
    """Largest ``|x − x_anim|`` of the flesh ``nodes`` over the frames, m."""
    worst = None
    for _, _, point in frames_of(run_dir, "flesh"):
        d = float(np.linalg.norm(point["displacement"][:, nodes], axis=0).max())
        worst = d if worst is None else max(worst, d)
    return worst


def last_ballistic(run_dir: Path) -> float | None:
    """The flesh's ballistic energy at the run's last frame (J), from its report; None if absent."""
    try:
        energies = read_report(run_dir).get("energies") or []
    except ValueError:
        return None
    flesh = [e["flesh"]["ballistic"] for e in energies if "ballistic" in e.get("flesh", {})]
    return flesh[-1] if flesh else None


def run_offset(run_dir: Path, layer: str, nodes: np.ndarray) -> float | None:
    """Skin: the largest normal tracking offset of the run (its report); flesh: the largest
    follow-through of ``nodes``. m; None if the run has none."""
    if layer == "skin":
        try:
            return read_report(run_dir).get("tracking_error", {}).get("skin", {}).get("normal_offset_max")
        except ValueError:
            return None
    return _follow_through(run_dir, nodes)


# ============================================================================================
# speed vs accuracy


def speed_rows(study, result, log) -> list[dict]:
    """The table rows of one speed study (a :class:`~skinsim.bench.studies.SpeedStudy`) from its
    sweep's ``result``: per variant and method, the median time over the repeats and the errors of
    the first repeat against the variant's reference."""
    case = resolve_case(study.case)
    out = []
    for variant in study.variants:
        rows = [r for r in result.rows if all(r.get(k) == v for k, v in variant.items())]
        scene = case.build(apply_overrides(case.Params(), {**study.fixed, **variant}, study.case))
        nodes = observed_nodes(scene, study.layer)
        if study.reference == "exact":
            reference = lambda t, scene=scene: case.exact(scene, t)  # noqa: E731
            ref_dir = None
        else:
            integrator, dt = study.reference
            ref_row = next(r for r in rows if r["integrator"] == integrator and r["dt_max"] == step_cap(dt))
            ref_dir = result.out_dir / ref_row["run"]
            reference = ref_dir
        ref_frames = [t for t, _, _ in frames_of(ref_dir, study.layer)] if ref_dir else None
        if ref_dir is None:
            times = [(k + 1) / scene.fps for k in range(study.frames)]
            ref_offset = case.exact_offset(scene, times)
            ref_ballistic = scene.meta.get("energy")
        else:
            ref_offset = run_offset(ref_dir, study.layer, nodes)
            ref_ballistic = last_ballistic(ref_dir)
        methods = list(study.methods)
        if study.reference != "exact":
            methods.append(study.reference)
        for integrator, dt in methods:
            reps = [r for r in rows if r["integrator"] == integrator and r["dt_max"] == step_cap(dt)]
            if not reps:
                continue
            is_reference = study.reference != "exact" and (integrator, dt) == tuple(study.reference)
            first = min(reps, key=lambda r: r.get("repeat") or 0)
            run_dir = result.out_dir / first["run"]
            # every frame done (a failed check is still a result; a stopped run is not)
            done = [r for r in reps if r.get("frames") == study.frames]
            seconds = [r["simulate_seconds"] for r in done if r.get("simulate_seconds") is not None]
            errors = run_errors(run_dir, study.layer, nodes, reference)
            offset = run_offset(run_dir, study.layer, nodes)
            ballistic = last_ballistic(run_dir) if scene.flesh is not None else None
            out.append(
                {
                    "study": study.name,
                    "case": study.case,
                    **{k: v for k, v in variant.items()},
                    "method": method_label(integrator, dt),
                    "integrator": integrator,
                    "dt_max": step_cap(dt),
                    "reference": is_reference,
                    "status": first["status"],
                    "ran": first.get("frames") == study.frames,
                    "message": first.get("message"),
                    "frames": first.get("frames"),
                    "seconds_median": statistics.median(seconds) if seconds else None,
                    "seconds_all": seconds,
                    "repeats": len(reps),
                    "substeps": first.get("substeps"),
                    **errors,
                    "offset_mm": None if offset is None else 1e3 * offset,
                    "offset_ref_mm": None if ref_offset is None else 1e3 * ref_offset,
                    "ballistic_retained": (
                        ballistic / ref_ballistic if ballistic is not None and ref_ballistic else None
                    ),
                    "run": first["run"],
                }
            )
        if ref_frames is not None and len(ref_frames) < study.frames:
            log(f"{study.name} {variant}: the reference has {len(ref_frames)} of {study.frames} frames")
    return out


#: The implicit integrators the hybrid is measured against at equal error (backward Euler, the
#: energy-conserving implicit midpoint).
IMPLICIT_PEERS = ("implicit", "midpoint")


def equal_error_speedups(rows: Sequence[Mapping], peers: Sequence[str] = IMPLICIT_PEERS) -> list[dict]:
    """Per study, variant and implicit peer (``peers``, the integrators with a step-cap ladder): the
    hybrid (at its own step) against the peer's line at equal RMS position error:
    ``T_peer(E_hybrid) / T_hybrid``, interpolated log–log between the two steps of the peer's ladder
    whose errors bracket ``E_hybrid`` (going down the ladder from the largest step); ``bound`` '>='
    when the hybrid is more accurate than every run of the peer (it would need a smaller step than the
    finest tried, whose time is used), '<=' when even its largest step is as accurate. The keys
    ``implicit_*`` are the peer's (named in ``peer``); ``best`` marks, per study and variant, the peer
    that reaches the hybrid's error soonest (the headline ratio)."""
    groups: dict = {}
    for r in rows:
        key = (r["study"],) + tuple((k, r[k]) for k in ("resolution", "material") if k in r)
        groups.setdefault(key, []).append(r)
    out = []
    for key, group in groups.items():
        hybrid = [
            r for r in group if r["integrator"] == "hybrid" and not r["reference"] and r["dt_max"] == FRAME and r["ran"]
        ]
        if not hybrid or not hybrid[0]["position_rms_mm"]:
            continue
        entries = [e for e in (_equal_error(key, hybrid[0], group, peer) for peer in peers) if e is not None]
        if entries:
            min(entries, key=lambda e: e["implicit_seconds_at_equal_error"])["best"] = True
        out += entries
    return out


def _equal_error(key: tuple, h: Mapping, group: Sequence[Mapping], peer: str) -> dict | None:
    """One entry of :func:`equal_error_speedups`: the hybrid run ``h`` against ``peer``'s ladder."""
    implicit = sorted(
        [r for r in group if r["integrator"] == peer and r["ran"] and r["position_rms_mm"] and r["seconds_median"]],
        key=lambda r: -r["dt_max"],
    )
    if not implicit:
        return None
    E, T = h["position_rms_mm"], h["seconds_median"]
    errors = [r["position_rms_mm"] for r in implicit]  # from the largest step down
    times = [r["seconds_median"] for r in implicit]
    finest = implicit[-1]
    # the first step of the ladder whose error is at or below the hybrid's
    below = next((i for i, e in enumerate(errors) if e <= E), None)
    if below is None:
        # more accurate than every implicit run: it would need a smaller step than the finest
        t_equal, bound = float(times[-1]), ">="
    elif below == 0:
        t_equal, bound = float(times[0]), "<="
    else:
        i = below - 1
        w = (math.log(E) - math.log(errors[i])) / (math.log(errors[i + 1]) - math.log(errors[i]))
        t_equal = float(math.exp((1 - w) * math.log(times[i]) + w * math.log(times[i + 1])))
        bound = "="
    entry = {
        "study": key[0],
        **dict(key[1:]),
        "peer": peer,
        "best": False,
        "hybrid_seconds": T,
        "hybrid_error_mm": E,
        "implicit_seconds_at_equal_error": t_equal,
        "speedup": t_equal / T,
        "bound": bound,
        "implicit_finest": finest["method"],
        "implicit_finest_error_mm": float(errors[-1]),
        "implicit_finest_seconds": float(times[-1]),
    }
    ballistic = [r.get("ballistic_retained") for r in (h, finest)]
    if all(b is not None for b in ballistic):
        entry["hybrid_ballistic_retained"], entry["implicit_finest_ballistic_retained"] = ballistic
    return entry


# ============================================================================================
# stability

OUTCOMES = ("stable", "off target", "over-stretched", "inverted", "diverged")


def outcome(row: Mapping, layer: str, stretch_bound: float, offset_bound: float | None = None) -> tuple[str, str]:
    """``(outcome, reason)`` of a sweep row (its run's report), worst first:

    - ``diverged``: a NaN was recorded, or the run stopped with an error other than a failed
      check (a ``SimulationError``: NaN, unbounded energy, the substep budget) before any element
      inverted;
    - ``inverted``: ``min_J <= 0`` or any inverted element in the frames it completed;
    - ``over-stretched``: ``max_stretch > stretch_bound``;
    - ``off target`` (with ``offset_bound``, skin): normal offset above it (m);
    - ``stable``.
    """
    message = row.get("message") or ""
    if row.get("nan"):
        return "diverged", "NaN"
    stopped = row.get("status") == "error" or (row.get("status") == "failed" and not message.startswith("check "))
    min_j, inverted = row.get(f"min_J.{layer}"), row.get(f"inverted.{layer}")
    if (min_j is not None and min_j <= 0) or (inverted or 0) > 0:
        reason = f"min J {fmt(min_j)}, {inverted or 0} inverted elements"
        return "inverted", reason + ("; then stopped: " + message[:120] if stopped else "")
    if stopped:
        return "diverged", message.split(";")[0][:160]
    stretch = row.get(f"max_stretch.{layer}")
    if stretch is not None and stretch > stretch_bound:
        return "over-stretched", f"max stretch {stretch:.3f} > {stretch_bound:g}"
    offset = row.get("normal_offset_max.skin") if layer == "skin" else None
    if offset_bound is not None and offset is not None and offset > offset_bound:
        return "off target", f"normal offset {offset * 1e3:.3g} mm > {offset_bound * 1e3:.3g} mm"
    return "stable", ""


def _cell_outcome(study, r: Mapping) -> tuple[str, str]:
    """A run's outcome in a stability study: its worse layer's."""
    label, reason = outcome(r, study.layer, study.stretch_bound, study.offset_bound)
    if study.skin_stretch_bound is not None and study.layer != "skin":
        skin_label, skin_reason = outcome(r, "skin", study.skin_stretch_bound)
        if OUTCOMES.index(skin_label) > OUTCOMES.index(label):
            label, reason = skin_label, "skin: " + skin_reason
    return label, reason


def stability_rows(study, result) -> list[dict]:
    """The cells of one stability study (a :class:`~skinsim.bench.studies.StabilityStudy`) from
    its sweep's ``result``: each run's outcome (its worse layer's) and the numbers behind it.

    With ``study.roundoff`` a cell's runs at the perturbed ``roundoff_param`` are folded into it:
    its numbers stay the unperturbed run's, ``roundoff`` lists every perturbed run (``eps``,
    outcome, stretches, min J), and its outcome is the worst of them all (``outcome_unperturbed``
    keeps the unperturbed one; the reason says when round-off decided it)."""
    param = study.roundoff_param
    base = study.roundoff_base() if study.roundoff else None
    key = lambda r: (r["material"], r["speed"], r["integrator"], r["dt_max"])  # noqa: E731
    perturbed: dict = {}
    mains = []
    for r in result.rows:
        if base is not None and r.get(param) is not None:
            perturbed.setdefault(key(r), []).append(r)
        else:
            mains.append(r)
    out = []
    for r in mains:
        label, reason = _cell_outcome(study, r)
        ballistic = last_ballistic(result.out_dir / r["run"]) if study.layer == "flesh" else None
        cell = {
            "study": study.name,
            "case": study.case,
            "material": r["material"],
            "speed": r["speed"],
            "integrator": r["integrator"],
            "dt_max": r["dt_max"],
            "method": method_label(r["integrator"], r["dt_max"]),
            "dt_over_limit": (r["dt_max"] / study.explicit_limit if study.explicit_limit else None),
            "outcome": label,
            "reason": reason,
            "status": r["status"],
            "max_stretch": r.get(f"max_stretch.{study.layer}"),
            "min_J": r.get(f"min_J.{study.layer}"),
            "inverted": r.get(f"inverted.{study.layer}"),
            "nan": bool(r.get("nan")),
            "offset_mm": (None if r.get("normal_offset_max.skin") is None else 1e3 * r["normal_offset_max.skin"]),
            "skin_max_stretch": r.get("max_stretch.skin"),
            "ballistic_energy": ballistic,
            "substeps": r.get("substeps"),
            "dt_min": r.get(f"dt_min.{study.layer}"),
            "wall_seconds": r.get("wall_seconds"),
            "frames": r.get("frames"),
            "run": r["run"],
        }
        if base is not None:
            _fold_roundoff(study, cell, perturbed.get(key(r), []), base)
        out.append(cell)
    return out


def failing_runs(cell: Mapping) -> tuple[int, int]:
    """``(failing, runs)`` of a stability cell: its unperturbed run and its round-off runs
    (:func:`stability_rows`); ``0 < failing < runs`` is a cell decided by round-off."""
    runs = [cell.get("outcome_unperturbed", cell["outcome"])] + [r["outcome"] for r in cell.get("roundoff", [])]
    return sum(1 for o in runs if o != "stable"), len(runs)


def _fold_roundoff(study, cell: dict, runs: Sequence[Mapping], base: float) -> None:
    """Fold a cell's ``runs`` at perturbed ``roundoff_param`` into ``cell`` (see :func:`stability_rows`)."""
    cell["outcome_unperturbed"] = cell["outcome"]
    cell["roundoff"] = []
    worst = None
    for r in runs:
        label, reason = _cell_outcome(study, r)
        eps = r[study.roundoff_param] / base - 1.0
        cell["roundoff"].append(
            {
                "eps": eps,
                "outcome": label,
                "reason": reason,
                "max_stretch": r.get(f"max_stretch.{study.layer}"),
                "skin_max_stretch": r.get("max_stretch.skin"),
                "min_J": r.get(f"min_J.{study.layer}"),
                "run": r["run"],
            }
        )
        if OUTCOMES.index(label) > OUTCOMES.index(cell["outcome"]) and (
            worst is None or OUTCOMES.index(label) > OUTCOMES.index(worst[0])
        ):
            worst = (label, reason, eps)
    if worst is not None:
        label, reason, eps = worst
        cell["outcome"] = label
        cell["reason"] = (
            f"decided by round-off: {cell['outcome_unperturbed']} as given, {label} with "
            f"{study.roundoff_param} ×(1 {eps:+.0e}): {reason}"
        )


def first_failures(study, cells: Sequence[Mapping]) -> list[dict]:
    """Per material and method: the smallest speed-up at which it fails (None: never)."""
    out = []
    for material in study.materials:
        for integrator, dt in study.methods:
            mine = sorted(
                [
                    c
                    for c in cells
                    if c["material"] == material and c["integrator"] == integrator and c["dt_max"] == step_cap(dt)
                ],
                key=lambda c: c["speed"],
            )
            failed = [c for c in mine if c["outcome"] != "stable"]
            entry = {
                "study": study.name,
                "material": material,
                "method": method_label(integrator, dt),
                "integrator": integrator,
                "dt_max": step_cap(dt),
                "first_failing_speed": failed[0]["speed"] if failed else None,
                "outcome": failed[0]["outcome"] if failed else "stable",
                "reason": failed[0]["reason"] if failed else "",
                "speeds": [c["speed"] for c in mine],
            }
            if study.explicit_limit:
                entry["dt_over_limit"] = step_cap(dt) / study.explicit_limit
            out.append(entry)
    return out


def step_limits(study, cells: Sequence[Mapping]) -> list[dict]:
    """Skin studies: per material, speed and integrator, the largest stable cap and the smallest
    failing one, against the predicted explicit tracking limit."""
    if not study.explicit_limit:
        return []
    out = []
    for material in study.materials:
        for speed, _ in study.speeds:
            for integrator in sorted({i for i, _ in study.methods}):
                mine = sorted(
                    [
                        c
                        for c in cells
                        if c["material"] == material and c["speed"] == speed and c["integrator"] == integrator
                    ],
                    key=lambda c: c["dt_max"],
                )
                stable = [c["dt_max"] for c in mine if c["outcome"] == "stable"]
                failing = [c["dt_max"] for c in mine if c["outcome"] != "stable"]
                out.append(
                    {
                        "study": study.name,
                        "material": material,
                        "speed": speed,
                        "integrator": integrator,
                        "largest_stable_dt": max(stable) if stable else None,
                        "smallest_failing_dt": min(failing) if failing else None,
                        "predicted_limit": study.explicit_limit,
                        "failures": {
                            f"{c['dt_max'] / study.explicit_limit:.2f}": c["outcome"]
                            for c in mine
                            if c["outcome"] != "stable"
                        },
                    }
                )
    return out
