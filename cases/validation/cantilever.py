"""A nonlinear cantilever hanging under its own weight, P1 and P2 on a sequence of meshes, against its
Richardson-extrapolated tip deflection (docs/theory.md §6.6).

What it checks
    A square beam of Stable Neo-Hookean flesh (ν = 0.45), clamped at ``X = 0``, settles under gravity
    (:func:`skinsim.settle.settle`, the scikit-fem assembly of :mod:`skinsim.forms`, HRZ lumped weights)
    into a large deflection. Each element order is solved on three meshes refined by 2; the tip
    deflection ``w_h`` (the displacement at the centre of the free end) gives the observed order
    ``p = ln((w₃ − w₂)/(w₂ − w₁)) / ln 2``, the Richardson value ``w* = w₁ + (w₁ − w₂)/(2^p − 1)`` and
    Roache's grid-convergence index ``GCI = 1.25 |(w₁ − w₂)/w₁| / (2^p − 1)`` (the relative
    uncertainty of the finest mesh; ``w₁`` finest). There is no closed form for the large deflection:
    the reference is P2's extrapolated value, and the case passes when P2's GCI and the distance of
    P2's finest mesh to its extrapolation are below the tolerance (5%). P1 is reported against the
    same reference: linear tets lock in bending at ν = 0.45, and on these meshes their increments do
    not even shrink (not in the asymptotic range: no observed order, no GCI).

Symbols
    ==================  ===========================================  ======
    ``length``          beam length                                  m
    ``width``           side of the square section                   m
    ``youngs_modulus``  Young's modulus                              Pa
    ``poisson_ratio``   Poisson ratio                                1
    ``density``         mass density                                 kg/m³
    ``gravity``         acceleration of gravity (along −z)           m/s²
    ``p1_meshes``       elements along the length, P1 (section ×1/4)  1
    ``p2_meshes``       elements along the length, P2                 1
    ==================  ===========================================  ======
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skinsim import materials as mat
from skinsim.assembly import SkfemAssembler
from skinsim.forms import hrz_lumped_mass
from skinsim.mapping import p2_nodes, tet_basis
from skinsim.mesh import box_tets
from skinsim.settle import SettleSettings, settle
from skinsim.validation import Result

__all__ = ["Params", "Beam", "build", "run", "check", "richardson", "exact", "write_chart"]


@dataclass(frozen=True)
class Params:
    length: float = 1.0
    width: float = 0.1
    youngs_modulus: float = 1.0e7
    poisson_ratio: float = 0.45
    density: float = 1000.0
    gravity: float = 9.81
    p1_meshes: tuple[int, ...] = (4, 8, 16)
    p2_meshes: tuple[int, ...] = (4, 8, 16)
    tolerance: float = 0.05  # measured: GCI 2.9% on n = 4, 8, 16 (1% needs n = 32: about an hour)


class Beam:
    """The clamped beam as the static solve sees a layer (assembler, mass, fixed nodes, weight)."""

    def __init__(self, params: Params, divisions: int, order: int):
        p = params
        section = max(1, divisions // 4)  # cells of aspect 2.5 at the default sizes
        mesh = box_tets((p.length, p.width, p.width), (divisions, section, section))
        self.material = mat.StableNeoHookean(p.youngs_modulus, p.poisson_ratio, density=p.density)
        basis = tet_basis(mesh, order=order, intorder=1 if order == 1 else 4)
        self.assembler = SkfemAssembler(basis, self.material)
        self.points = mesh.p if order == 1 else p2_nodes(mesh)
        self.mass = hrz_lumped_mass(tet_basis(mesh, order=order, intorder=2 * order), p.density)
        self.free = self.points[0] > 1e-9 * p.length
        self.rest = basis.mapping.Dm
        # the tip: the field at the centre of the free end (just inside it, for the element finder)
        centre = np.array([[p.length * (1.0 - 1e-9)], [p.width / 2], [p.width / 2]])
        self.tip_probe = basis.probes(centre)  # (3, N) dofs → the displacement's three components

    @property
    def fixed(self) -> np.ndarray:
        return ~self.free

    def fixed_positions(self, control) -> np.ndarray:
        return self.points

    def body_force(self, gravity) -> np.ndarray:
        return np.asarray(gravity, dtype=np.float64)[:, None] * self.mass[None, :]

    def elastic_energy(self, x, rest) -> float:
        return self.assembler.energy(x, rest)

    def elastic_force(self, x, rest) -> np.ndarray:
        return self.assembler.force(x, rest)[0]

    def tangent(self, x, rest, project=True):
        return self.assembler.tangent(x, rest, project=project)


def build(params: Params = Params(), divisions: int = 8, order: int = 2) -> Beam:
    return Beam(params, divisions, order)


def solve(params: Params, divisions: int, order: int) -> tuple[float, float, int]:
    """``(tip deflection m (downward positive), seconds, Newton iterations)`` of one mesh."""
    beam = build(params, divisions, order)
    start = time.perf_counter()
    settings = SettleSettings(tol=1e-8, first_increment=0.25, max_iterations=60)
    result = settle(beam, beam.points, beam.rest, None, (0.0, 0.0, -params.gravity), settings)
    seconds = time.perf_counter() - start
    displacement = beam.tip_probe @ beam.assembler.to_dofs(result.x - beam.points)
    return -float(displacement[2]), seconds, result.iterations


def richardson(w: np.ndarray, ratio: float = 2.0) -> dict:
    """Observed order, extrapolated value and GCI (factor 1.25) of three values, coarse to fine."""
    w3, w2, w1 = (float(v) for v in w)
    quotient = (w3 - w2) / (w2 - w1)
    if not quotient > 1.0:  # increments not shrinking: the meshes are not in the asymptotic range
        return {
            "order": math.log(abs(quotient)) / math.log(ratio) if quotient else -math.inf,
            "extrapolated": math.nan,
            "gci": math.inf,
            "asymptotic": False,
        }
    p = math.log(quotient) / math.log(ratio)
    extrapolated = w1 + (w1 - w2) / (ratio**p - 1.0)
    gci = 1.25 * abs((w1 - w2) / w1) / (ratio**p - 1.0)
    return {"order": p, "extrapolated": extrapolated, "gci": gci, "asymptotic": True}


def exact(params: Params, loads) -> dict:
    """No closed form: the reference is the P2 Richardson value (see :func:`check`)."""
    return {}


def run(params: Params = Params(), name: str = "cantilever", title: str = "") -> Result:
    fem: dict[str, np.ndarray] = {}
    for order, meshes in ((1, params.p1_meshes), (2, params.p2_meshes)):
        out = np.array([solve(params, n, order) for n in meshes])
        fem[f"tip_P{order}"], fem[f"seconds_P{order}"], fem[f"iterations_P{order}"] = out.T
    result = Result(
        name=name,
        title=title or "nonlinear cantilever under its own weight, P1 and P2, Richardson + GCI",
        params=params,
        load_label="elements along the length",
        loads=np.asarray(params.p2_meshes, dtype=float),
        fem=fem,
        stress_unit="m",
        iterations=np.asarray(fem["iterations_P2"], dtype=int),
        tolerance=params.tolerance,
    )
    return check(result)


def check(result: Result) -> Result:
    """Errors: P2's GCI, and P1's finest deflection against P2's extrapolated value (relative)."""
    from dataclasses import replace

    p2 = richardson(result.fem["tip_P2"])
    p1 = richardson(result.fem["tip_P1"])
    reference = p2["extrapolated"]
    finest = abs(result.fem["tip_P2"][-1] - reference) / reference
    errors = {"gci_P2": np.array([p2["gci"]]), "tip_P2_finest": np.array([finest])}
    errors = {k: np.where(np.isfinite(v), v, np.inf) for k, v in errors.items()}
    fem = {**result.fem, "gci_P2": np.array([p2["gci"]]), "tip_P2_finest": result.fem["tip_P2"][-1:]}
    exact_values = {
        "gci_P2": np.array([0.0]),
        "tip_P2_finest": np.array([reference]),
        "tip_P2_extrapolated": np.array([reference]),
        "richardson_P1": p1,
        "richardson_P2": p2,
    }
    return replace(result, fem=fem, exact=exact_values, errors=errors)


def write_chart(result: Result, path) -> Path:
    """Accuracy against cost, P1 and P2: |w_h − w*| / w* against the seconds of each solve (log–log)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from skinsim.validation import _save_png, _write_into

    reference = result.exact["tip_P2_extrapolated"][0]
    fig = Figure(figsize=(7.5, 5.0), dpi=80)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for k, order in enumerate((1, 2)):
        params = result.params
        meshes = params.p1_meshes if order == 1 else params.p2_meshes
        error = np.abs(result.fem[f"tip_P{order}"] - reference) / reference
        seconds = result.fem[f"seconds_P{order}"]
        ax.loglog(seconds, np.maximum(error, 1e-16), "o-", color=f"C{k}", label=f"P{order}")
        for n, s, e in zip(meshes, seconds, error, strict=True):
            ax.annotate(f"{n}", (s, max(e, 1e-16)), textcoords="offset points", xytext=(4, 4), fontsize=8)
    p2 = result.exact["richardson_P2"]
    ax.set_xlabel("static solve, s (skfem assembly, direct solves)")
    ax.set_ylabel("|tip deflection − Richardson (P2)| / Richardson")
    ax.set_title(
        f"{result.name}: w* = {reference:.5f} m ± {100 * p2['gci']:.2g}% (GCI), P2 order {p2['order']:.2f}",
        fontsize=10,
    )
    ax.legend(fontsize=9)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    path = Path(path)
    _write_into(path, lambda tmp: _save_png(fig, tmp))
    return path
