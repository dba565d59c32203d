"""Analytic validation, the core: what a validation case returns and how it is judged and written.

Each validation case of ``skinsim.cases.validation`` (docs/design.md 2.7) solves a small boundary-value
problem through the real forms and assembly and reads the stress back from the FEM solution; its
``check`` compares the read-back with the closed form using what this module provides:

- :class:`Result`: what a case returns (readouts, closed form, relative errors, pass/fail);
- :func:`evaluate`: the error measure every ``check`` uses;
- :func:`write_chart`, :func:`write_report`, :func:`format_table`: the stress–stretch chart of a
  case, ``validation.json`` and the printed table (every file written atomically).

Running the registry (``skinsim validate``) is :mod:`skinsim.validate`'s job: this module is below
the cases (layer 5) and imports none of them.

Error measure (per load step, the maximum over the components and quadrature points of a readout):
stress readouts (keys starting with ``P``) are compared relative to the size of the exact stress
tensor at that load, ``|P_fem − P_exact| / max(max|P_exact|, 1e-3 μ)`` (the floor only matters
within ~1e-3 of the rest state, where every stress vanishes); kinematic readouts (``F``, stretches)
relative to their exact magnitude. Matplotlib is used through its Agg canvas directly, so no global
backend is switched. Touches only the output directory it is given.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import asdict, dataclass, field, is_dataclass, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from .atomic import atomic_write

__all__ = ["Result", "evaluate", "write_chart", "write_report", "format_table", "TOLERANCE",
           "STRESS_FLOOR"]

#: Default pass threshold on the maximum relative error of a case.
TOLERANCE = 1e-8
#: Stress floor of the relative error, as a fraction of the soft-phase ``μ`` of the case.
STRESS_FLOOR = 1e-3


@dataclass(frozen=True)
class Result:
    """Outcome of one validation case.

    Attributes
    ----------
    name : str
        Registry name (``skinsim validate NAME``).
    title : str
        One line: what is checked.
    params : dataclass
        The case's frozen ``Params``.
    load_label : str
        Axis label of the load parameter (a stretch ``s`` or a shear ``γ``), dimensionless.
    loads : ndarray (n,)
        The load steps.
    fem : dict str -> ndarray (n, ...)
        Read back from the FEM solution: scalar stresses from reaction forces (Pa; N/m for
        membranes), ``"F"`` and ``"P"`` at every quadrature point ``(n, 3, d, nq)``, stretches.
    plot : tuple of str
        Scalar stress keys drawn on the chart.
    stress_unit : str
        ``"Pa"`` or ``"N/m"``.
    stress_scale : float
        ``μ`` of the case (units of ``stress_unit``): the floor of the relative stress error.
    markers : tuple of (str, float)
        Loads where the stiff-phase thresholds are crossed (``εc``, ``εc + w``, ``jc``, ``jc + w``).
    iterations : ndarray (n,) of int
        Newton iterations per load step.
    seconds : float
        Wall time of the case, s.
    tolerance : float
        Pass threshold on :attr:`max_error`.
    exact : dict str -> ndarray
        Closed form at ``loads`` (filled by the case's ``check``).
    errors : dict str -> ndarray (n,)
        Relative error of each readout per load (filled by ``check``).
    """

    name: str
    title: str
    params: Any
    load_label: str
    loads: np.ndarray
    fem: Mapping[str, np.ndarray]
    plot: tuple = ()
    stress_unit: str = "Pa"
    stress_scale: float = 1.0
    markers: tuple = ()
    iterations: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    seconds: float = 0.0
    tolerance: float = TOLERANCE
    exact: Mapping[str, np.ndarray] = field(default_factory=dict)
    errors: Mapping[str, np.ndarray] = field(default_factory=dict)

    @property
    def max_error(self) -> float:
        """Largest relative error over every readout and load (inf if nothing was compared)."""
        if not self.errors:
            return math.inf
        worst = max(float(np.max(e)) if np.size(e) else 0.0 for e in self.errors.values())
        return worst if math.isfinite(worst) else math.inf

    @property
    def passed(self) -> bool:
        """``max_error <= tolerance`` (NaN and missing comparisons fail)."""
        return self.max_error <= self.tolerance


def _per_load_max(a, n):
    return np.max(np.abs(np.asarray(a, dtype=float)).reshape(n, -1), axis=1)


def evaluate(result: Result, exact: Mapping[str, np.ndarray]) -> Result:
    """``result`` with ``exact`` and the relative errors of every FEM readout against it.

    ``exact[key]`` has shape ``(n,) + tensor`` and broadcasts against ``result.fem[key]``
    ``(n,) + tensor + (points,)``. A readout missing from ``exact`` is an error (inf).
    """
    n = len(result.loads)
    stress_norm = None
    if "P" in exact:
        stress_norm = np.maximum(_per_load_max(exact["P"], n),
                                 STRESS_FLOOR * result.stress_scale)
    errors = {}
    for key, fem in result.fem.items():
        fem = np.asarray(fem, dtype=float)
        if key not in exact:
            errors[key] = np.full(n, np.inf)
            continue
        ref = np.asarray(exact[key], dtype=float)
        ref_b = ref.reshape(ref.shape + (1,) * (fem.ndim - ref.ndim))
        deviation = _per_load_max(fem - ref_b, n)
        if key.startswith("P"):
            scale = stress_norm if stress_norm is not None else np.maximum(
                _per_load_max(ref, n), STRESS_FLOOR * result.stress_scale)
        else:
            scale = np.maximum(_per_load_max(ref, n), np.finfo(float).tiny)
        err = deviation / scale
        errors[key] = np.where(np.isfinite(err), err, np.inf)
    return replace(result, exact=dict(exact), errors=errors)


# -------------------------------------------------------------------- files

# marker label -> (legend text, line style)
_MARKER_STYLE = {
    "εc": ("|σi − 1| = εc", dict(color="0.35", linestyle="--")),
    "εc + w": ("|σi − 1| = εc + w", dict(color="0.35", linestyle=":")),
    "jc": ("|J − 1| = jc", dict(color="tab:purple", linestyle="-.")),
    "jc + w": ("|J − 1| = jc + w", dict(color="tab:purple", linestyle=(0, (1, 3)))),
}


def write_chart(result: Result, exact: Callable, path) -> Path:
    """Stress–load chart of ``result`` as a 600×400 PNG at ``path`` (written atomically).

    ``exact(params, loads)`` is the case's closed form, drawn as a line on a dense sampling; the FEM
    readouts are points; the stiff-phase thresholds are vertical lines.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    loads = np.asarray(result.loads, dtype=float)
    dense = np.linspace(loads.min(), loads.max(), 400)
    curve = exact(result.params, dense)
    fig = Figure(figsize=(7.5, 5.0), dpi=80)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for k, key in enumerate(result.plot):
        color = f"C{k}"
        ax.plot(dense, np.asarray(curve[key]), color=color, lw=1.6, label=f"{key} closed form")
        ax.plot(loads, np.asarray(result.fem[key]), "o", color=color, mfc="none", ms=6,
                label=f"{key} FEM (reactions)")
    seen = set()
    for label, x in result.markers:
        text, style = _MARKER_STYLE.get(label, (label, dict(color="0.5", linestyle="--")))
        ax.axvline(x, lw=1.0, label=None if label in seen else text, **style)
        seen.add(label)
    ax.axhline(0.0, color="0.8", lw=0.8, zorder=0)
    ax.set_xlabel(result.load_label)
    ax.set_ylabel(f"first Piola–Kirchhoff stress [{result.stress_unit}]")
    verdict = "pass" if result.passed else "FAIL"
    ax.set_title(f"{result.name}: max rel. error {result.max_error:.1e} "
                 f"(tol {result.tolerance:.0e}, {verdict})", fontsize=11)
    ax.legend(fontsize=8, loc="best", framealpha=0.85)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    _write_into(path, lambda tmp: _save_png(fig, tmp))
    return path


def _write_into(path: Path, write: Callable[[Path], None]) -> None:
    """Atomic write into ``path``, creating its folder."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, write)


def _save_png(fig, path):
    """Save ``fig`` as a 64-colour palette PNG (a chart needs no more; ~15 kB instead of ~50 kB)."""
    from PIL import Image  # matplotlib's own dependency

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=fig.dpi)
    buffer.seek(0)
    with Image.open(buffer) as image:
        image.convert("RGB").quantize(colors=64).save(path, format="PNG", optimize=True)


def _jsonable(value):
    if is_dataclass(value) and not isinstance(value, type):
        return _jsonable(asdict(value))
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _result_record(result: Result, chart: str | None) -> dict:
    readouts = {}
    for key, err in result.errors.items():
        entry = {"max_relative_error": float(np.max(err)) if np.size(err) else None,
                 "relative_error": err}
        fem = np.asarray(result.fem[key])
        if fem.ndim == 1:  # scalar readouts: values too (tensors are per quadrature point)
            entry["fem"] = fem
            entry["exact"] = np.asarray(result.exact.get(key, np.full(fem.shape, np.nan)))
        readouts[key] = entry
    return {
        "name": result.name, "title": result.title, "passed": result.passed,
        "max_relative_error": result.max_error, "tolerance": result.tolerance,
        "seconds": result.seconds, "params": result.params,
        "load": {"label": result.load_label, "values": result.loads},
        "stress_unit": result.stress_unit,
        "newton_iterations": result.iterations,
        "markers": [{"label": label, "load": x} for label, x in result.markers],
        "readouts": readouts, "chart": chart,
    }


def write_report(results: Sequence[Result], path, charts: Mapping[str, str] | None = None) -> Path:
    """``validation.json``: every case's parameters, readouts, errors and verdict (atomic)."""
    charts = charts or {}
    report = {
        "passed": all(r.passed for r in results),
        "tolerance": max((r.tolerance for r in results), default=TOLERANCE),
        "stress_floor_fraction_of_mu": STRESS_FLOOR,
        "seconds": sum(r.seconds for r in results),
        "results": [_result_record(r, charts.get(r.name)) for r in results],
    }
    text = json.dumps(_jsonable(report), indent=1, ensure_ascii=False)
    path = Path(path)
    _write_into(path, lambda tmp: tmp.write_text(text + "\n", encoding="utf-8"))
    return path


# -------------------------------------------------------------------- table


def format_table(results: Iterable[Result]) -> str:
    """The table ``run_validation`` prints: test, max relative error, tolerance, pass."""
    results = list(results)
    width = max([len("test")] + [len(r.name) for r in results])
    lines = [f"{'test':<{width}}  {'max rel. error':>14}  {'tolerance':>9}  pass",
             f"{'-' * width}  {'-' * 14}  {'-' * 9}  ----"]
    for r in results:
        lines.append(f"{r.name:<{width}}  {r.max_error:>14.2e}  {r.tolerance:>9.0e}  "
                     f"{'yes' if r.passed else 'NO'}")
    passed = sum(r.passed for r in results)
    lines.append(f"{passed}/{len(results)} passed in {sum(r.seconds for r in results):.1f} s")
    return "\n".join(lines)
