"""Biphasic thresholds calibrated from the shot's own animation (docs/art_direction.md §6).

The talk's biphasic rig has three numbers a character TD tunes by hand per character: the strain
where the stiff phase starts (``εc`` for the principal stretches, ``jc`` for the volume), its width
``w`` and how much stiffer it is (``stiffening``). Here they come from the shot itself, without a
simulation:

1. **Measure** the strain the animated target imposes on every element over the shot: for a tet,
   ``F_a(t) = Ds(x_anim(t)) Dm0⁻¹`` against the bind pose (its rotation-free part is the retargeting
   target, docs/design.md 2.4), principal strain ``max_i |σi − 1|`` and volume strain ``|J − 1|``; for
   a skin triangle the same of the ``3 × 2`` membrane gradient of its target surface (area strain
   ``|σ1 σ2 − 1|``). Each element contributes its **peak over the shot's sample times**.
2. **Threshold** per layer and region: ``εc = Q_q(peaks) + margin`` (``jc`` likewise from the volume
   peaks), ``Q_q`` the ``quantile`` of the elements' peaks (numpy's linear interpolation). The
   animation's own deformation stays in the soft phase; only the simulation's excursion beyond it
   stiffens.
3. **Width** ``w = width_ratio · min(εc, jc)``.
4. **Stiffening** from the cost of the stiff phase: the largest ``s`` with
   ``M(F_stiff; s) ≤ M(I) / f²``, ``M`` the material's own CFL wave modulus
   (:meth:`skinsim.materials.Material.wave_modulus`), ``F_stiff`` the smallest uniaxial stretch with
   both hinges past their bands and ``f = step_fraction``: the stiff phase keeps the explicit step
   (``∝ 1/√M``) above ``f`` times the soft one. ``M`` grows monotonically with ``s``, so a bisection
   finds it.

Public: :class:`CalibrationSettings`, :func:`shot_times`, :func:`target_strains`,
:func:`calibrate_layer`, :class:`RegionCalibration`, :class:`Calibration`,
:func:`stiffening_for_step`, :func:`write_calibration`. Touches only the directory
:func:`write_calibration` is given.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import PathLike, atomic_write
from .diagonalize import svd_invertible
from .io import write_json
from .mapping import rest_matrices_tet, rest_matrices_tri
from .materials import Material

__all__ = [
    "CalibrationSettings",
    "RegionCalibration",
    "Calibration",
    "shot_times",
    "target_strains",
    "stiffening_for_step",
    "calibrate_layer",
    "write_calibration",
    "calibrate_from_motion",
    "FLESH_SETTINGS",
    "SKIN_SETTINGS",
    "merge",
    "CALIBRATION_JSON",
    "CALIBRATION_CHART",
]

CALIBRATION_JSON = "calibration.json"
CALIBRATION_CHART = "calibration.png"

#: ``make(stretch_threshold, volume_threshold, transition_width, stiffening) -> Material``: the layer's
#: biphasic material with those values (the calibration needs it for the wave modulus).
MaterialFactory = Callable[[float, float, float, float], Material]


@dataclass(frozen=True)
class CalibrationSettings:
    """How the thresholds are chosen from the measured strains.

    ``quantile`` (0–1): the quantile of the elements' peak strains the threshold sits on;
    ``margin`` (strain): added to it; ``width_ratio``: ``w / min(εc, jc)``; ``step_fraction`` (0–1):
    the stiff phase's explicit step at least this fraction of the soft one; ``samples_per_frame``:
    sample times of the animation per frame of the shot; ``bins``: histogram bins of the chart and
    the JSON; ``max_stiffening``: the bisection's upper end.
    """

    quantile: float = 0.95
    margin: float = 0.05
    width_ratio: float = 1.0 / 3.0
    step_fraction: float = 0.25
    samples_per_frame: int = 2
    bins: int = 40
    max_stiffening: float = 1.0e3

    def __post_init__(self):
        checks = [
            ("quantile", 0.0 <= self.quantile <= 1.0, "in [0, 1]"),
            ("margin", self.margin >= 0.0 and math.isfinite(self.margin), "finite and >= 0"),
            ("width_ratio", 0.0 < self.width_ratio and math.isfinite(self.width_ratio), "finite and > 0"),
            ("step_fraction", 0.0 < self.step_fraction < 1.0, "in (0, 1)"),
            ("samples_per_frame", int(self.samples_per_frame) >= 1, ">= 1"),
            ("bins", int(self.bins) >= 1, ">= 1"),
            ("max_stiffening", self.max_stiffening > 0.0, "> 0"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"CalibrationSettings.{name}: must be {allowed}, got {getattr(self, name)!r}")


#: The flesh's settings (docs/art_direction.md §6): its rest follows the animation at once (τ = 0), so
#: its material sees only the excursion past the animation: the median + 0.02, a 15% step fraction.
FLESH_SETTINGS = CalibrationSettings(quantile=0.5, margin=0.02, step_fraction=0.15)
#: The skin's: its rest lags, so it sees the motion's own strain: the class defaults.
SKIN_SETTINGS = CalibrationSettings()


@dataclass(frozen=True)
class RegionCalibration:
    """The calibrated biphasic values of one region of one layer, and what they came from.

    Strains are dimensionless. ``stretch_quantile`` / ``volume_quantile``: ``Q_q`` of the peaks;
    ``step_ratio``: the stiff phase's step over the soft one at ``stiffening`` (≥ ``step_fraction``);
    ``stretch_histogram`` / ``volume_histogram``: ``{counts, edges}`` of the peaks; ``peak_stretch``,
    ``peak_volume``: the largest peaks; ``elements``: how many elements were measured;
    ``settings``: what chose the values.
    """

    layer: str
    region: str
    elements: int
    stretch_threshold: float
    volume_threshold: float
    transition_width: float
    stiffening: float
    stretch_quantile: float
    volume_quantile: float
    step_ratio: float
    peak_stretch: float
    peak_volume: float
    stretch_histogram: dict = field(repr=False)
    volume_histogram: dict = field(repr=False)
    settings: CalibrationSettings = CalibrationSettings()

    def values(self) -> dict[str, float]:
        """The four material values: ``stretch_threshold``, ``volume_threshold``,
        ``transition_width``, ``stiffening``."""
        return {
            "stretch_threshold": self.stretch_threshold,
            "volume_threshold": self.volume_threshold,
            "transition_width": self.transition_width,
            "stiffening": self.stiffening,
        }


@dataclass(frozen=True)
class Calibration:
    """A scene's calibration: the sample times (s) and every layer's regions (each with its settings)."""

    times: np.ndarray
    regions: tuple[RegionCalibration, ...]

    def region(self, layer: str, region: str | None = None) -> RegionCalibration:
        """The calibration of ``layer``'s ``region`` (its only one when None); KeyError naming them."""
        mine = [r for r in self.regions if r.layer == layer and (region is None or r.region == region)]
        if len(mine) != 1:
            have = [f"{r.layer}/{r.region}" for r in self.regions]
            raise KeyError(f"calibration: no single region {layer}/{region or '*'} (have {have})")
        return mine[0]

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON: sample times (first, last, count) and the regions."""
        return {
            "times": {"first": float(self.times[0]), "last": float(self.times[-1]), "count": int(self.times.size)},
            "regions": [asdict(r) for r in self.regions],
        }

    def summary(self) -> dict[str, dict[str, float]]:
        """``{'layer/region': values}``: what a report shows first."""
        return {f"{r.layer}/{r.region}": r.values() for r in self.regions}


# --------------------------------------------------------------------------------------------
# measuring


def shot_times(frames: int, fps: float, samples_per_frame: int = 2) -> np.ndarray:
    """The sample times of a shot of ``frames`` frames at ``fps`` (s): from 0 to the last frame's
    end ``frames / fps``, ``samples_per_frame`` per frame (``frames · samples_per_frame + 1``)."""
    count = int(frames) * int(samples_per_frame)
    return np.arange(count + 1) / (float(fps) * int(samples_per_frame))


def _gradients(points: np.ndarray, elements: np.ndarray, rest_inverse: np.ndarray) -> np.ndarray:
    edges = np.stack([points[:, elements[j + 1]] - points[:, elements[0]] for j in range(elements.shape[0] - 1)], 1)
    return np.einsum("ike,kje->ije", edges, rest_inverse)


def target_strains(
    bind_points: np.ndarray, elements: np.ndarray, positions: Iterable[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Each element's peak principal strain and peak volume (area) strain over ``positions``.

    ``bind_points`` (3, N) m, the bind pose; ``elements`` (4, E) tets or (3, E) triangles;
    ``positions``: the target's (3, N) positions at each sample time. Returns ``(stretch, volume)``,
    each (E,): ``max_t max_i |σi(t) − 1|`` and ``max_t |J(t) − 1|`` of ``F = Ds(x) Dm0⁻¹`` (tets; the
    invertible SVD, so an inverted target counts as a large strain) or of the membrane gradient
    ``Ds(x) Dm0⁻¹`` (3 × 2) in each triangle's rest frame (triangles).
    """
    elements = np.asarray(elements)
    bind_points = np.asarray(bind_points, dtype=float)
    nodes = elements.shape[0]
    if nodes not in (3, 4):
        raise ValueError(f"target_strains: elements must be (4, E) tets or (3, E) triangles, got {elements.shape}")
    # Tets: the rest edges themselves; triangles: in each one's rest frame (F is then 3 × 2).
    Dm = rest_matrices_tet(bind_points, elements) if nodes == 4 else rest_matrices_tri(bind_points, elements)[0]
    rest_inverse = np.moveaxis(np.linalg.inv(np.moveaxis(Dm, -1, 0)), 0, -1)
    stretch = np.zeros(elements.shape[1])
    volume = np.zeros(elements.shape[1])
    count = 0
    for x in positions:
        F = _gradients(np.asarray(x, dtype=float), elements, rest_inverse)
        _, S, _ = svd_invertible(F)
        stretch = np.maximum(stretch, np.abs(S - 1.0).max(axis=0))
        volume = np.maximum(volume, np.abs(np.prod(S, axis=0) - 1.0))
        count += 1
    if count == 0:
        raise ValueError("target_strains: no sample positions")
    return stretch, volume


# --------------------------------------------------------------------------------------------
# choosing


def _stiff_probe(material: Any) -> np.ndarray:
    """The smallest uniaxial stretch ``F = diag(σ, 1[, 1])`` (3 × dim, 1) with both hinges past their
    bands: ``σ = 1 + max(εc, jc) + w`` (then ``|σ − 1| − εc ≥ w`` and ``|J − 1| − jc ≥ w``)."""
    eps, jc, w = material.stretch_threshold, material.volume_threshold, material.transition_width
    F = np.eye(3, material.dim)[:, :, None].copy()
    F[0, 0, 0] = 1.0 + max(eps, jc) + w + 1e-9
    return F


def stiffening_for_step(
    make: Callable[[float], Material], step_fraction: float, max_stiffening: float = 1.0e3, iterations: int = 60
) -> tuple[float, float]:
    """The largest ``stiffening`` whose stiff phase keeps the explicit step ``≥ step_fraction`` of
    the soft one, and the step ratio it gives.

    ``make(s)`` is the layer's biphasic material at stiffening ``s``. The step ratio is
    ``√(M(I) / M(F_stiff))`` with ``M`` the material's wave modulus (the CFL step is ``∝ h/√(M/ρ)``)
    and ``F_stiff`` the smallest uniaxial stretch with both hinges past their bands. ``M`` grows
    with ``s``: a bisection of ``iterations`` halvings on ``[0, max_stiffening]``.
    """
    identity = np.eye(3, make(0.0).dim)[:, :, None]

    def ratio(s: float) -> float:
        material = make(s)
        soft = float(material.wave_modulus(identity)[0])
        stiff = float(material.wave_modulus(_stiff_probe(material))[0])
        return math.sqrt(soft / stiff)

    if ratio(0.0) < step_fraction:
        return 0.0, ratio(0.0)
    if ratio(max_stiffening) >= step_fraction:
        return float(max_stiffening), ratio(max_stiffening)
    low, high = 0.0, float(max_stiffening)
    for _ in range(int(iterations)):
        mid = 0.5 * (low + high)
        if ratio(mid) >= step_fraction:
            low = mid
        else:
            high = mid
    return low, ratio(low)


def _histogram(values: np.ndarray, bins: int, top: float) -> dict:
    """Counts of ``values`` in ``bins`` equal bins from 0 to ``max(values.max(), top)``."""
    top = max(float(values.max(initial=0.0)), float(top))
    counts, edges = np.histogram(values, bins=int(bins), range=(0.0, top))
    return {"counts": counts.tolist(), "edges": edges.tolist()}


def calibrate_layer(
    layer: str,
    stretch: np.ndarray,
    volume: np.ndarray,
    make: MaterialFactory,
    regions: Mapping[str, np.ndarray] | None = None,
    settings: CalibrationSettings = CalibrationSettings(),
) -> tuple[RegionCalibration, ...]:
    """Calibrate one layer's regions from its elements' peak strains (:func:`target_strains`).

    ``regions``: ``{name: element mask (E,) bool or element ids}`` (None: one region ``'all'`` of
    every element); ``make``: the layer's biphasic material from the four values (the stiffening
    search uses its wave modulus). Raises ValueError naming an empty region.
    """
    stretch, volume = np.asarray(stretch, dtype=float), np.asarray(volume, dtype=float)
    regions = regions if regions is not None else {"all": np.ones(stretch.shape, bool)}
    out = []
    q, margin = settings.quantile, settings.margin
    for name, members in regions.items():
        members = np.asarray(members)
        ids = np.flatnonzero(members) if members.dtype == bool else members.astype(int)
        if ids.size == 0:
            raise ValueError(f"calibration: {layer} region {name!r} has no elements")
        s, v = stretch[ids], volume[ids]
        s_q, v_q = float(np.quantile(s, q)), float(np.quantile(v, q))
        eps, jc = s_q + margin, v_q + margin
        width = settings.width_ratio * min(eps, jc)
        stiffening, step_ratio = stiffening_for_step(
            functools.partial(make, eps, jc, width), settings.step_fraction, settings.max_stiffening
        )
        out.append(
            RegionCalibration(
                layer=layer,
                region=str(name),
                elements=int(ids.size),
                stretch_threshold=eps,
                volume_threshold=jc,
                transition_width=width,
                stiffening=stiffening,
                stretch_quantile=s_q,
                volume_quantile=v_q,
                step_ratio=step_ratio,
                peak_stretch=float(s.max()),
                peak_volume=float(v.max()),
                stretch_histogram=_histogram(s, settings.bins, eps + width),
                volume_histogram=_histogram(v, settings.bins, jc + width),
                settings=settings,
            )
        )
    return tuple(out)


# --------------------------------------------------------------------------------------------
# writing


def _chart(calibration: Calibration, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    regions = calibration.regions
    fig = Figure(figsize=(10.0, 2.9 * len(regions) + 0.4), dpi=90)
    FigureCanvasAgg(fig)
    for i, r in enumerate(regions):
        q = r.settings.quantile
        volume_kind = "area strain |J−1|" if r.layer == "skin" else "volume strain |J−1|"
        for j, (kind, hist, quantile, threshold) in enumerate(
            (
                ("principal strain max|σ−1|", r.stretch_histogram, r.stretch_quantile, r.stretch_threshold),
                (volume_kind, r.volume_histogram, r.volume_quantile, r.volume_threshold),
            )
        ):
            ax = fig.add_subplot(len(regions), 2, 2 * i + j + 1)
            edges = np.asarray(hist["edges"])
            ax.stairs(hist["counts"], edges, fill=True, color="0.6", label="elements (peak over the shot)")
            ax.axvline(quantile, color="C0", ls="--", label=f"{q:.0%} quantile {quantile:.3f}")
            ax.axvline(threshold, color="C3", lw=2, label=f"threshold {threshold:.3f}")
            band = threshold + r.transition_width
            ax.axvspan(threshold, band, color="C3", alpha=0.15, label=f"transition w {r.transition_width:.3f}")
            ax.set_xlim(0.0, max(edges[-1], band) * 1.05)
            ax.set_title(f"{r.layer}/{r.region} ({r.elements} elements): {kind}", fontsize=9)
            ax.set_xlabel(kind, fontsize=8)
            ax.set_ylabel("elements", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(
        "Biphasic thresholds from the shot's own animation (stiffening: "
        + ", ".join(f"{r.layer}/{r.region} {r.stiffening:.3g}" for r in regions)
        + ")",
        fontsize=10,
    )
    fig.tight_layout()
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"))


def write_calibration(calibration: Calibration, out_dir: PathLike) -> dict[str, Path]:
    """``calibration.json`` (:meth:`Calibration.to_dict`) and ``calibration.png`` (the strain
    histograms with the quantile, threshold and transition band of every region) in ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = write_json(out_dir / CALIBRATION_JSON, calibration.to_dict())
    chart = _chart(calibration, out_dir / CALIBRATION_CHART)
    return {"json": json_path, "chart": chart}


def merge(parts: Sequence[tuple[RegionCalibration, ...]], times: np.ndarray) -> Calibration:
    """One :class:`Calibration` of several layers' regions (:func:`calibrate_layer` results)."""
    return Calibration(np.asarray(times, dtype=float), tuple(r for part in parts for r in part))


def calibrate_from_motion(
    layer: str,
    bind_points: np.ndarray,
    elements: np.ndarray,
    positions: Iterable[np.ndarray],
    make: MaterialFactory,
    settings: CalibrationSettings = CalibrationSettings(),
    regions: Mapping[str, np.ndarray] | None = None,
) -> tuple[RegionCalibration, ...]:
    """:func:`calibrate_layer` on the peak strains the animated ``positions`` impose on ``elements``
    against ``bind_points`` (:func:`target_strains`): one layer's calibration from its own motion."""
    stretch, volume = target_strains(bind_points, elements, positions)
    return calibrate_layer(layer, stretch, volume, make, regions, settings)
