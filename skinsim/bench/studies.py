"""The bench's studies: what is run (:data:`QUICK`, :data:`FULL`), and running them as sweeps.

**Speed vs accuracy** (:class:`SpeedStudy`, :func:`speed_accuracy`). Per case, over integrator
(hybrid, implicit (backward Euler), midpoint (implicit midpoint), explicit), substep cap ``dt_max``,
mesh resolution and material: wall time of the frame loop against the error of what a user sees,
relative to a known answer: the closed form of a known-answer case (``skinsim.cases.benchmark``: the
plucked limb, the sliding plane), or for the tutorial scenes a reference run (the study's
``reference``: the hybrid at a fraction of its own stable step; docs/benchmarks.md says why not the
finest implicit run, which is kept as a row).

**Stability** (:class:`StabilityStudy`, :func:`stability`). Exaggerated motion (the cases'
``speed``) × material × integrator × step cap; every cell classified from its run's report
(:func:`skinsim.bench.metrics.outcome`).

:func:`run_bench` (``skinsim bench``) runs both on one Dask client: every case is handed to
:mod:`skinsim.sweep` as its import path (:func:`skinsim.cases.case_path`). What is measured is
:mod:`skinsim.bench.metrics`'s, what is drawn and written :mod:`skinsim.bench.charts`'s. Touches
only the output directory it is given (and a ``docs`` directory for the charts when asked).
"""

from __future__ import annotations

import math
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from skinsim.cases import case_path

from ..io import write_json
from ..sweep import client_session, plan, sweep, warm_workers
from .charts import write_speed, write_stability
from .machine import machine
from .metrics import (
    FRAME,
    PathLike,
    equal_error_speedups,
    explicit_tracking_limit,
    first_failures,
    fmt,
    speed_rows,
    stability_rows,
    step_cap,
    step_limits,
)

__all__ = [
    "SpeedStudy",
    "StabilityStudy",
    "QUICK",
    "FULL",
    "SKIN_LIMIT",
    "FLAGSHIP_AUTO",
    "FLAGSHIP_SPEEDS",
    "speed_accuracy",
    "stability",
    "run_bench",
    "BenchResult",
    "summary_lines",
    "speed_points",
    "stability_points",
]


@dataclass(frozen=True)
class SpeedStudy:
    """One case of the speed-vs-accuracy study.

    ``case``: a registered case name or an import path (``skinsim.cases.case_path`` gives the sweep
    the import path; a known-answer case's module also has ``exact`` and ``exact_offset``);
    ``layer``: ``'skin'`` or ``'flesh'``, what the errors are measured on; ``variants``: Params
    overrides per mesh resolution / material (each its own reference);
    ``methods``: ``(integrator, dt_max)`` pairs (dt_max s, None = one frame); ``reference``:
    ``'exact'`` (the case's closed form) or an ``(integrator, dt_max)`` run per variant.
    """

    name: str
    case: str
    layer: str
    frames: int
    variants: tuple
    methods: tuple
    reference: Any = "exact"
    fixed: Mapping = field(default_factory=dict)
    repeats: int = 1
    note: str = ""


@dataclass(frozen=True)
class StabilityStudy:
    """One case of the stability study: the cells are speeds × materials × methods.

    ``case``: a registered case name or an import path (with a ``speed`` parameter);
    ``speeds``: ``(speed, frames)`` pairs (the frames cover the motion at that speed);
    ``methods``: ``(integrator, dt_max)``; ``layer``: the layer the cells are drawn for
    (``skin_stretch_bound`` also classifies the skin of a two-layer scene: a cell's outcome is its
    worse layer's); ``stretch_bound``: over-stretched above it;
    ``offset_bound`` (m, skin): off target above it; ``max_substeps``: the budget per layer and
    frame (a collapsing step counts as diverged); ``explicit_limit``: the predicted explicit
    tracking step (s), if the study is about it; ``roundoff``: relative changes of the case's
    ``roundoff_param`` (1e-12: the size of round-off) at which every cell is run again. A cell is
    stable only when each of its runs is: an outcome that a change of 1e-12 in one material
    constant flips is decided by round-off, not by the method
    (:func:`skinsim.bench.metrics.stability_rows` keeps the unperturbed run's numbers and lists
    the others).
    """

    name: str
    case: str
    layer: str
    speeds: tuple
    materials: tuple
    methods: tuple
    stretch_bound: float
    fixed: Mapping = field(default_factory=dict)
    skin_stretch_bound: float | None = None
    offset_bound: float | None = None
    max_substeps: int | None = None
    explicit_limit: float | None = None
    roundoff: tuple = ()
    roundoff_param: str = "youngs_modulus"
    note: str = ""

    def roundoff_base(self) -> float:
        """The unperturbed value of ``roundoff_param``: the study's fixed one, else the case's default."""
        if self.roundoff_param in self.fixed:
            return float(self.fixed[self.roundoff_param])
        from skinsim.cases import resolve_case

        return float(getattr(resolve_case(self.case).Params(), self.roundoff_param))


#: The full map's round-off runs: every cell again with the material constant changed by ±1e-12
#: (relative), the size of round-off (docs/benchmarks.md, "Stability": decided by round-off).
ROUNDOFF = (1.0e-12, -1.0e-12)


def _ladder(divisions: Sequence[int], integrators: Sequence[str] = ("implicit", "midpoint")) -> tuple:
    """The implicit step-cap ladders (backward Euler, then implicit midpoint): one frame over each of
    ``divisions``."""
    return tuple((integrator, FRAME / d) for integrator in integrators for d in divisions)


#: The skin stability case: skin_slide with a soft sheet (its own explicit step, ~5 ms, is above
#: the tracking limit, so the tracking alone decides) and light normal damping.
SKIN_STAB = dict(youngs_modulus=500.0, k_n=1.0e6, c_n=200.0)
SKIN_LIMIT = explicit_tracking_limit(SKIN_STAB["k_n"], SKIN_STAB["c_n"])


def _skin_caps(ratios: Sequence[float]) -> tuple:
    caps = tuple(r * SKIN_LIMIT for r in ratios) + (FRAME,)
    return tuple((integrator, cap) for integrator in ("hybrid", "explicit") for cap in caps)


def _limb_frames(speed: float) -> int:
    """Frames that cover the limb's move (1.3 motion_time / speed) and one more."""
    return int(math.ceil(1.3 * 0.35 / speed * 24.0)) + 2


def _skin_stability(speeds: tuple, ratios: Sequence[float], roundoff: tuple = ()) -> StabilityStudy:
    """The skin study: skin_slide's soft sheet at ``speeds``, step caps at ``ratios`` of the
    explicit tracking limit (and a whole frame), hybrid against explicit tracking."""
    return StabilityStudy(
        "skin_slide",
        "skin_slide",
        "skin",
        speeds,
        ("biphasic", "corotated"),
        _skin_caps(ratios),
        stretch_bound=1.25,
        fixed={"resolution": "coarse", **SKIN_STAB},
        max_substeps=1500,
        explicit_limit=SKIN_LIMIT,
        roundoff=roundoff,
        note="over-stretched: above 1 + εc + w + 0.05 = 1.25; diverged includes "
        "more than 1500 substeps in a frame (the step collapsed)",
    )


#: The flesh study on the jiggling limb (the same in the quick and the full bench).
_LIMB_STABILITY = StabilityStudy(
    "jiggle_limb",
    "jiggle_limb",
    "flesh",
    tuple((s, _limb_frames(s)) for s in (1.0, 2.0, 4.0)),
    ("corotated", "biphasic", "biphasic_snh"),
    (("hybrid", None), ("implicit", FRAME / 16), ("implicit", None)),
    stretch_bound=2.0,
    fixed={"resolution": "coarse", "stiffening": 50.0},
    max_substeps=5000,
    note="over-stretched: a principal stretch above 2 (the flesh twice its animated length); "
    "stiff phase 50× the soft one",
)


#: The whole flagship motion at each speed-up (the same in every flagship stability study).
FLAGSHIP_SPEEDS = ((1.0, 66), (2.0, 33), (4.0, 17))

#: The flagship's "biphasic, auto" row: the hand-tuned biphasic rig's hybrid cells with every
#: biphasic value (thresholds, width, stiffening; flesh per region and skin) calibrated from the
#: character's own motion (``thresholds=auto``, docs/art_direction.md §6): one rig at every speed.
FLAGSHIP_AUTO = StabilityStudy(
    "flagship_auto",
    "flagship",
    "flesh",
    FLAGSHIP_SPEEDS,
    ("biphasic",),
    (("hybrid", None),),
    stretch_bound=2.0,
    skin_stretch_bound=1.5,
    fixed={"resolution": "coarse", "thresholds": "auto", "skin_thresholds": "auto"},
    max_substeps=5000,
    note="biphasic, auto: the flagship rig with thresholds=auto and skin_thresholds=auto (calibrated "
    "once from its own motion); the same bounds as the flagship study (flesh stretch 2, skin 1.5)",
)

QUICK = {
    "speed": (
        SpeedStudy(
            "plucked_limb",
            "skinsim.cases.benchmark.plucked_limb",
            "flesh",
            12,
            ({"resolution": "coarse", "material": "biphasic"},),
            (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64)),
            note="closed form (linear modes of the mesh)",
        ),
        SpeedStudy(
            "sliding_plane",
            "skinsim.cases.benchmark.sliding_plane",
            "skin",
            12,
            ({"resolution": "coarse"},),
            (("hybrid", None), ("explicit", None), ("explicit", FRAME / 128)) + _ladder((1, 4, 16, 64)),
            note="closed form (every vertex a forced oscillator)",
        ),
        SpeedStudy(
            "jiggle_limb",
            "jiggle_limb",
            "flesh",
            12,
            ({"resolution": "coarse", "material": "biphasic"},),
            (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64)),
            reference=("hybrid", 5.0e-5),
            note="reference: hybrid at dt_max 0.05 ms",
        ),
        SpeedStudy(
            "skin_slide",
            "skin_slide",
            "skin",
            12,
            ({"resolution": "coarse", "material": "biphasic"},),
            (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64)),
            reference=("hybrid", 1.0e-4),
            note="reference: hybrid at dt_max 0.1 ms",
        ),
    ),
    "stability": (
        _skin_stability(((1.0, 6), (4.0, 6)), (0.6, 0.9, 1.4, 2.2)),
        _LIMB_STABILITY,
    ),
}

FULL = {
    "speed": (
        SpeedStudy(
            "plucked_limb",
            "skinsim.cases.benchmark.plucked_limb",
            "flesh",
            12,
            tuple(
                {"resolution": r, "material": m} for r in ("coarse", "default") for m in ("biphasic", "biphasic_snh")
            ),
            (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64, 256)),
            repeats=3,
            note="closed form (linear modes of the mesh)",
        ),
        SpeedStudy(
            "sliding_plane",
            "skinsim.cases.benchmark.sliding_plane",
            "skin",
            12,
            tuple({"resolution": r} for r in ("coarse", "default")),
            (("hybrid", None), ("explicit", None), ("explicit", FRAME / 128)) + _ladder((1, 4, 16, 64, 256)),
            repeats=3,
            note="closed form (every vertex a forced oscillator)",
        ),
        SpeedStudy(
            "jiggle_limb",
            "jiggle_limb",
            "flesh",
            12,
            ({"resolution": "coarse", "material": "biphasic"},),
            (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64, 256, 1024)),
            reference=("hybrid", 5.0e-5),
            repeats=3,
            note="reference: hybrid at dt_max 0.05 ms; the implicit ladder down to "
            "frame/1024 (41 µs) shows both converging to it",
        ),
        SpeedStudy(
            "skin_slide",
            "skin_slide",
            "skin",
            12,
            ({"resolution": "coarse", "material": "biphasic"},),
            (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64, 256)),
            reference=("hybrid", 1.0e-4),
            repeats=3,
            note="reference: hybrid at dt_max 0.1 ms",
        ),
        SpeedStudy(
            "flagship",
            "flagship",
            "skin",
            24,
            ({"resolution": "coarse", "material": "biphasic"}, {"resolution": "coarse", "material": "biphasic_snh"}),
            (("hybrid", None), ("explicit", None)) + _ladder((1, 4, 16, 64, 256)),
            reference=("hybrid", 1.0e-4),
            fixed={"start_time": 1.1},
            repeats=3,
            note="the landing (from 1.1 s, 1 s); reference: hybrid at dt_max 0.1 ms",
        ),
        SpeedStudy(
            "flagship_default",
            "flagship",
            "skin",
            24,
            ({"resolution": "default", "material": "biphasic"},),
            (("hybrid", None),) + _ladder((1, 4, 16, 64, 256)),
            reference=("hybrid", 5.0e-5),
            fixed={"start_time": 1.1},
            note="the landing at the default resolution (one repeat); reference: hybrid "
            "at dt_max 0.05 ms (its own step is ~0.2 ms here)",
        ),
    ),
    "stability": (
        _skin_stability(((1.0, 6), (2.0, 6), (4.0, 6)), (0.5, 0.7, 0.9, 1.1, 1.4, 2.2), ROUNDOFF),
        replace(_LIMB_STABILITY, roundoff=ROUNDOFF),
        StabilityStudy(
            "flagship",
            "flagship",
            "flesh",
            FLAGSHIP_SPEEDS,
            ("corotated", "biphasic", "biphasic_snh"),
            (("hybrid", None), ("explicit", None), ("implicit", FRAME / 4), ("implicit", None)),
            stretch_bound=2.0,
            skin_stretch_bound=1.5,
            fixed={"resolution": "coarse"},
            max_substeps=5000,
            roundoff=ROUNDOFF,
            note="over-stretched: a flesh principal stretch above 2, or a skin one "
            "above 1 + εc + w + 0.3 = 1.5 (the case's own check); the whole "
            "motion at each speed",
        ),
        replace(FLAGSHIP_AUTO, roundoff=ROUNDOFF),
    ),
}


# ============================================================================================
# running the sweeps


def speed_points(study: SpeedStudy) -> list[dict]:
    """The sweep points of a speed study: variant × method × repeat, and each variant's reference."""
    points = []
    for variant in study.variants:
        for integrator, dt in study.methods:
            for r in range(study.repeats):
                points.append({**variant, "integrator": integrator, "dt_max": step_cap(dt), "repeat": r})
        if study.reference != "exact":
            integrator, dt = study.reference
            points.append({**variant, "integrator": integrator, "dt_max": step_cap(dt), "repeat": 0})
    return points


def stability_points(study: StabilityStudy) -> list[dict]:
    """The sweep points of a stability study: speed × material × method, then each of them again
    at every ``roundoff`` change of ``roundoff_param``."""
    cells = [
        {"speed": speed, "frames": frames, "material": material, "integrator": integrator, "dt_max": step_cap(dt)}
        for speed, frames in study.speeds
        for material in study.materials
        for integrator, dt in study.methods
    ]
    if not study.roundoff:
        return cells
    base = study.roundoff_base()
    return cells + [{**c, study.roundoff_param: base * (1.0 + eps)} for eps in study.roundoff for c in cells]


def _sweep_all(jobs: Mapping[str, Mapping[str, Any]], client, log) -> dict:
    """Run the sweeps ``{label: sweep kwargs}`` concurrently on one client (their tasks share
    the workers); returns ``{label: SweepResult}``. A job's ``case`` (a registered name or an
    import path) goes to the sweep as its import path, and as the name it records."""
    from concurrent.futures import ThreadPoolExecutor

    jobs = {label: {**kw, "case": case_path(kw["case"]), "name": kw["case"]} for label, kw in jobs.items()}
    specs = [
        spec
        for kw in jobs.values()
        for _, spec in plan(
            kw["case"], kw["points"], kw.get("fixed"), None, kw.get("frames"), kw.get("max_substeps"), name=kw["name"]
        )
    ]
    log(f"warming up the workers ({len(specs)} runs planned)")
    warm_workers(client, specs)

    def progress_for(label):
        def progress(row, done, total):
            skipped = " (done before)" if row.get("skipped") else ""
            log(f"{label} [{done}/{total}] {row['run']}: {row['status']}{skipped}")

        return progress

    with ThreadPoolExecutor(max(1, len(jobs))) as pool:
        futures = {
            label: pool.submit(sweep, client=client, skip_failed=True, progress=progress_for(label), **kw)
            for label, kw in jobs.items()
        }
        return {label: future.result() for label, future in futures.items()}


def speed_accuracy(
    studies: Sequence[SpeedStudy], out: PathLike, client, log=print, results: dict | None = None
) -> dict:
    """Run the speed-vs-accuracy ``studies`` (sweeps in ``out/<name>``) and write
    ``speed_accuracy.json``, ``speed_accuracy.md`` and ``speed_accuracy.png`` to ``out``."""
    out = Path(out)
    if results is None:
        jobs = {
            s.name: dict(case=s.case, points=speed_points(s), fixed=dict(s.fixed), frames=s.frames, out=out / s.name)
            for s in studies
        }
        results = _sweep_all(jobs, client, log)
    rows = []
    for s in studies:
        rows += speed_rows(s, results[s.name], log)
    return write_speed(studies, rows, equal_error_speedups(rows), out)


def stability(studies: Sequence[StabilityStudy], out: PathLike, client, log=print, results: dict | None = None) -> dict:
    """Run the stability ``studies`` (sweeps in ``out/<name>``) and write ``stability.json``,
    ``stability.md`` and ``stability.png`` to ``out``."""
    out = Path(out)
    if results is None:
        jobs = {
            s.name: dict(
                case=s.case,
                points=stability_points(s),
                fixed=dict(s.fixed),
                max_substeps=s.max_substeps,
                out=out / s.name,
            )
            for s in studies
        }
        results = _sweep_all(jobs, client, log)
    cells, failures, limits = [], [], []
    for s in studies:
        mine = stability_rows(s, results[s.name])
        cells += mine
        failures += first_failures(s, mine)
        limits += step_limits(s, mine)
    return write_stability(studies, cells, failures, limits, out)


# ============================================================================================
# the command


@dataclass
class BenchResult:
    """What :func:`run_bench` made: its output directory, each study's tables (None when not run:
    ``only``), and its wall time (s)."""

    out_dir: Path
    speed: dict | None
    stability: dict | None
    seconds: float

    @property
    def ok(self) -> bool:
        return (self.speed is None or bool(self.speed["rows"])) and (
            self.stability is None or bool(self.stability["cells"])
        )


def run_bench(
    quick: bool = False,
    out: PathLike | None = None,
    only: str | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    docs: PathLike | None = None,
    client=None,
    config: Mapping | None = None,
    log: Callable[[str], None] = None,
) -> BenchResult:
    """``skinsim bench``: the speed-vs-accuracy study and the stability study (``only`` one of
    them) in ``out/speed`` and ``out/stability``, ``out/bench.json`` (machine, command, timings)
    and, with ``docs``, the charts copied there (``speed_accuracy.png``, ``stability.png``)."""
    log = log or (lambda text: print(text, file=sys.stderr, flush=True))
    config = config or (QUICK if quick else FULL)
    out = Path(out) if out is not None else Path("runs") / ("bench-quick" if quick else "bench")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    info = {
        "machine_start": machine(),
        "quick": quick,
        "command": list(sys.argv),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    with client_session(client, scheduler, workers) as client:
        info["workers"] = len(client.scheduler_info(n_workers=-1)["workers"])
        jobs = {}
        if only in (None, "speed"):
            for s in config["speed"]:
                jobs[f"speed/{s.name}"] = dict(
                    case=s.case,
                    points=speed_points(s),
                    fixed=dict(s.fixed),
                    frames=s.frames,
                    out=out / "speed" / s.name,
                )
        if only in (None, "stability"):
            for s in config["stability"]:
                jobs[f"stability/{s.name}"] = dict(
                    case=s.case,
                    points=stability_points(s),
                    fixed=dict(s.fixed),
                    max_substeps=s.max_substeps,
                    out=out / "stability" / s.name,
                )
        results = _sweep_all(jobs, client, log)
        speed = stab = None
        if only in (None, "speed"):
            speed = speed_accuracy(
                config["speed"],
                out / "speed",
                client,
                log,
                {s.name: results[f"speed/{s.name}"] for s in config["speed"]},
            )
        if only in (None, "stability"):
            stab = stability(
                config["stability"],
                out / "stability",
                client,
                log,
                {s.name: results[f"stability/{s.name}"] for s in config["stability"]},
            )
    seconds = time.perf_counter() - t0
    info.update(
        seconds=seconds,
        machine_end=machine(),
        finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        sweeps={
            label: {
                "seconds": r.seconds,
                "runs": len(r.rows),
                "skipped": sum(bool(row.get("skipped")) for row in r.rows),
            }
            for label, r in results.items()
        },
    )
    write_json(out / "bench.json", info)
    if docs is not None:
        docs = Path(docs)
        docs.mkdir(parents=True, exist_ok=True)
        suffix = "_quick" if quick else ""
        for part in (speed, stab):
            if part is not None:
                chart = Path(part["chart"])
                shutil.copyfile(chart, docs / f"{chart.stem}{suffix}{chart.suffix}")
    result = BenchResult(out, speed, stab, seconds)
    for line in summary_lines(result):
        log(line)
    log(f"bench: {seconds:.0f} s; tables and charts in {out}")
    return result


def summary_lines(result: BenchResult) -> list[str]:
    """The headline numbers: equal-error speed-ups, first failing speed-ups, step limits."""
    lines = []
    if result.speed is not None:
        for e in result.speed["speedups"]:
            variant = "/".join(str(e[k]) for k in ("resolution", "material") if k in e)
            lines.append(
                f"speed: {e['study']} ({variant}): hybrid {e['hybrid_seconds']:.3g} s at "
                f"{e['hybrid_error_mm']:.3g} mm; {e['peer']} at that error "
                f"{e['bound']} {e['implicit_seconds_at_equal_error']:.3g} s: speed-up "
                f"{e['bound']} {e['speedup']:.3g}" + (" (the best implicit peer)" if e.get("best") else "")
            )
    if result.stability is not None:
        for e in result.stability["first_failures"]:
            first = "none" if e["first_failing_speed"] is None else f"{e['first_failing_speed']:g}x ({e['outcome']})"
            speeds = ",".join(f"{v:g}" for v in e["speeds"])
            lines.append(f"stability: {e['study']} {e['material']} {e['method']}: first failure at {first} of {speeds}")
        for e in result.stability["step_limits"]:
            lines.append(
                f"step caps: {e['study']} {e['material']} {e['speed']:g}x "
                f"{e['integrator']}: stable up to {fmt(e['largest_stable_dt'])} s, "
                f"fails from {fmt(e['smallest_failing_dt'])} s "
                f"(predicted {e['predicted_limit']:.3g} s)"
            )
    return lines
