"""``report.html``: a run directory's report as one self-contained page that opens in a browser.

:func:`write_report_page` reads a run directory (``report.json``, the frames, ``snapshots/``) and
writes ``report.html`` beside them: the case and its parameters, the check values, charts over the
frames (substeps, substep sizes, energies, max stretch, min J, the share of flesh elements in the
stiff phase, the skin's offset from its target and its sliding), the snapshots, the flipbook and an
interactive 3D view of chosen frames (the skin coloured by sliding or by the flesh's stiff phase;
drag to turn, wheel to zoom). Everything is inside the file (pictures as data URIs, the numbers as
JSON, a small canvas viewer): it works with no network.

The charts are drawn in the browser from the JSON block ``<script id="skinsim-series">`` so the
numbers plotted are exactly the numbers stored: each series is the report's per-frame value (the
share in the stiff phase, not in the report, is counted here from the frame files). Nothing here
imports the runner (the runner may import this); the run directory is read with
:mod:`skinsim.rundir` and :mod:`skinsim.pictures`.
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .io import atomic_write
from .params import UsageError
from .pictures import CONTACT_SHEET, FIELDS, GIF, GIF_MAX_FRAMES, MP4, PICTURES_JSON, Shot
from .rundir import SNAPSHOTS, read_report

__all__ = ["write_report_page", "report_series", "REPORT_PAGE"]

PathLike = str | os.PathLike

REPORT_PAGE = "report.html"
#: Largest flipbook embedded in the page (bytes); a larger one is linked instead.
EMBED_MAX_BYTES = 12_000_000

#: (chart title, unit, [(series key, label, layer, report entry or None: counted here, scale)])
_CHARTS: list[tuple[str, str, list[tuple[str, str, str, str | None, float]]]] = [
    (
        "substeps per frame",
        "",
        [("flesh.substeps", "flesh", "flesh", "substeps", 1.0), ("skin.substeps", "skin", "skin", "substeps", 1.0)],
    ),
    (
        "what set each substep's size (substeps per frame)",
        "",
        [
            (f"{layer}.limit.{limit}", f"{layer}: {label}", layer, f"step_limits.{limit}", 1.0)
            for layer in ("flesh", "skin")
            for limit, label in (
                ("cfl", "CFL"),
                ("strain_rate", "strain rate"),
                ("bending", "bending"),
                ("dt_max", "step cap"),
                ("frame_end", "frame end"),
            )
        ],
    ),
    (
        "substep size",
        "ms",
        [
            ("flesh.dt_min", "flesh min", "flesh", "dt_min", 1e3),
            ("flesh.dt_max", "flesh max", "flesh", "dt_max", 1e3),
            ("skin.dt_min", "skin min", "skin", "dt_min", 1e3),
            ("skin.dt_max", "skin max", "skin", "dt_max", 1e3),
        ],
    ),
    (
        "flesh energy",
        "J",
        [
            ("flesh.kinetic_energy", "kinetic", "flesh", "kinetic_energy", 1.0),
            ("flesh.elastic_energy", "elastic", "flesh", "elastic_energy", 1.0),
            ("flesh.ballistic_energy", "ballistic", "flesh", "ballistic_energy", 1.0),
        ],
    ),
    (
        "skin energy",
        "J",
        [
            ("skin.kinetic_energy", "kinetic", "skin", "kinetic_energy", 1.0),
            ("skin.elastic_energy", "elastic", "skin", "elastic_energy", 1.0),
        ],
    ),
    (
        "max principal stretch",
        "",
        [
            ("flesh.max_stretch", "flesh", "flesh", "max_stretch", 1.0),
            ("skin.max_stretch", "skin", "skin", "max_stretch", 1.0),
        ],
    ),
    (
        "min J (volume / area ratio)",
        "",
        [("flesh.min_J", "flesh", "flesh", "min_J", 1.0), ("skin.min_J", "skin", "skin", "min_J", 1.0)],
    ),
    (
        "share of elements in the stiff phase",
        "%",
        [("flesh.stiff_share", "flesh", "flesh", None, 100.0), ("skin.stiff_share", "skin", "skin", None, 100.0)],
    ),
    (
        "skin offset from its target and sliding",
        "mm",
        [
            ("skin.normal_offset_max", "normal offset max", "skin", "normal_offset_max", 1e3),
            ("skin.normal_offset_rms", "normal offset rms", "skin", "normal_offset_rms", 1e3),
            ("skin.sliding_max", "sliding max", "skin", "sliding_max", 1e3),
        ],
    ),
]


def _stiff_shares(shot: Shot, frames: Sequence[int]) -> dict[str, list[float | None]]:
    """Per frame and layer, the share of active elements with ``stretch_excess > 0``."""
    out: dict[str, list[float | None]] = {"flesh": [], "skin": []}
    for k in frames:
        data = shot.read(k) if k in shot.source.indices else {}
        for layer in out:
            cell = data[layer][3] if layer in data else {}
            excess = cell.get("stretch_excess")
            if excess is None:
                out[layer].append(None)
                continue
            active = cell.get("active")
            mask = np.ones(excess.shape, bool) if active is None else np.asarray(active) > 0
            out[layer].append(float(np.mean(excess[mask] > 0.0)) if mask.any() else 0.0)
    return out


def _entry(stats: dict, entry: str, scale: float) -> float | None:
    """A frame's value of ``entry`` (``key`` or ``group.key``, a count inside a dict of counts: 0 where
    the dict lacks it) times ``scale``; None where the frame has no such entry."""
    group, dot, key = entry.partition(".")
    if dot:
        counts = stats.get(group)
        return None if counts is None else scale * float(counts.get(key, 0))
    value = stats.get(entry)
    return None if value is None else scale * float(value)


def report_series(report: dict, shot: Shot | None = None) -> dict[str, Any]:
    """The charts' numbers: ``{"frame": [...], "t": [...], "charts": [{title, unit, series:
    [{key, label, values}]}]}``, each value the report's per-frame entry times the chart's scale
    (None where a frame lacks it). The stiff-phase shares are counted from the frames (``shot``;
    without one they are left out)."""
    frames = report.get("frames", [])
    index = [int(f["frame"]) for f in frames]
    shares = _stiff_shares(shot, index) if shot is not None else None
    charts = []
    for title, unit, entries in _CHARTS:
        series = []
        for key, label, layer, entry, scale in entries:
            if layer not in report.get("layers", []):
                continue
            if entry is None:
                if shares is None:
                    continue
                values = [None if v is None else scale * v for v in shares[layer]]
            else:
                values = [_entry(f.get(layer, {}), entry, scale) for f in frames]
            counted = entry is not None and "." in entry  # a count that is zero in every frame says nothing
            if any(v for v in values) if counted else any(v is not None for v in values):
                series.append({"key": key, "label": label, "values": values})
        if series:
            charts.append({"title": title, "unit": unit, "series": series})
    return {"frame": index, "t": [float(f["t"]) for f in frames], "charts": charts}


def _rgb(values: np.ndarray, lo: float, hi: float, cmap: str) -> np.ndarray:
    import matplotlib

    span = hi - lo if hi > lo else 1.0
    colours = matplotlib.colormaps[cmap](np.clip((values - lo) / span, 0.0, 1.0))[:, :3]
    return np.round(255 * colours).astype(np.uint8)


def _b64(array: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")


def _mesh_data(shot: Shot, frames: Sequence[int], fields: Sequence[str]) -> dict:
    """The 3D view's data: per frame the simulated shape's points (float32) and per field the
    vertex colours (uint8 RGB) and the colour range; triangles once (the mesh does not change)."""
    points0, triangles = shot.simulated(frames[0])
    out: dict[str, Any] = {
        "triangles": _b64(triangles.T.astype(np.uint32)),
        "n_points": int(points0.shape[1]),
        "frames": [],
        "fields": [],
    }
    for field in fields:
        spec = FIELDS[field]
        lo, hi = shot.ranges[field]
        out["fields"].append(
            {
                "name": field,
                "title": shot.field_title(field),
                "range": [lo, hi],
                "stops": [
                    [int(c) for c in _rgb(np.array([lo + s * (hi - lo)]), lo, hi, spec.cmap)[0]]
                    for s in np.linspace(0.0, 1.0, 6)
                ],
            }
        )
    for k in frames:
        points, _ = shot.simulated(k)
        colours = {}
        for field in fields:
            values, per_cell = shot.values(k, field)
            if values is None:
                values = np.zeros(points.shape[1])
            elif per_cell:  # to the vertices: mean over the triangles around each vertex
                total = np.bincount(triangles.ravel(), np.tile(values, 3), points.shape[1])
                count = np.bincount(triangles.ravel(), minlength=points.shape[1])
                values = total / np.maximum(count, 1)
            colours[field] = _b64(_rgb(values, *shot.ranges[field], FIELDS[field].cmap))
        out["frames"].append(
            {"frame": int(k), "t": shot.time(k), "points": _b64(points.T.astype(np.float32)), "colours": colours}
        )
    return out


def _data_uri(path: Path, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _table(rows: Sequence[tuple[str, Any]]) -> str:
    def cell(v):
        if isinstance(v, float):
            return f"{v:.6g}"
        if isinstance(v, (dict, list)):
            return html.escape(json.dumps(v))
        return html.escape(str(v))

    body = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{cell(v)}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _json_block(element_id: str, data: Any) -> str:
    text = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    return f'<script type="application/json" id="{element_id}">{text}</script>'


def write_report_page(
    run_dir: PathLike,
    frames3d: Sequence[int] | None = None,
    fields3d: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> Path:
    """Write ``report.html`` into ``run_dir`` (atomically) and return its path.

    ``frames3d`` are the frames of the 3D view (default: those of the snapshots, else the first,
    middle and last); ``fields3d`` its colourings (names of :data:`skinsim.pictures.FIELDS`;
    default: :data:`skinsim.pictures.DEFAULT_FIELDS` of the run's layers).
    The pictures are the ones in ``snapshots/`` (every ``frame.NNNN.png``; make them first with
    :func:`skinsim.pictures.render_run`; without them the page says so). ``progress`` gets one plain
    line per step. Raises :class:`~skinsim.params.UsageError` for a directory without a report or
    frames.
    """
    say = progress or (lambda line: None)
    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    report = read_report(run_dir)
    snapshots = run_dir / SNAPSHOTS
    pictures = {}
    if (snapshots / PICTURES_JSON).exists():
        pictures = json.loads((snapshots / PICTURES_JSON).read_text(encoding="utf-8"))
    unknown = [f for f in fields3d or () if f not in FIELDS or f == "none"]
    if unknown:
        raise UsageError(
            f"fields3d: expected some of {', '.join(f for f in FIELDS if f != 'none')}, got {list(fields3d or ())}"
        )
    shot = Shot(run_dir, fields=fields3d, render_info=report.get("render"))
    fields3d = [f for f in shot.fields if f != "none"] or ["sliding" if shot.has_skin else "jiggle"]
    idx = shot.source.indices
    shots = sorted(snapshots.glob("frame.*.png")) if snapshots.is_dir() else []
    if frames3d is None:
        drawn = [int(m.group(1)) for m in (re.fullmatch(r"frame\.(\d+)\.png", p.name) for p in shots) if m]
        frames3d = [k for k in drawn if k in idx] or sorted({idx[0], idx[len(idx) // 2], idx[-1]})
    missing = [k for k in frames3d if k not in idx]
    if missing:
        raise UsageError(f"{run_dir}: no frame {missing[0]} (frames {idx[0]}..{idx[-1]})")
    series = report_series(report, shot)
    say(f"report page: series of {len(series['frame'])} frames ({time.perf_counter() - t0:.1f} s)")
    stride = max(1, -(-len(idx) // GIF_MAX_FRAMES))
    shot.fix(sorted(set(frames3d) | set(idx[::stride]) | {idx[-1]}))  # the ranges of render_run
    mesh = _mesh_data(shot, list(frames3d), list(fields3d))
    say(f"report page: 3D view of frames {', '.join(map(str, frames3d))} ({time.perf_counter() - t0:.1f} s)")

    parts = [
        f"<h1>{html.escape(str(report.get('case', run_dir.name)))}</h1>",
        f"<p class=summary>{html.escape(str(report.get('summary', '')))}</p>",
        _table(
            [
                ("status", report.get("status")),
                ("message", report.get("message")),
                (
                    "frames",
                    f"{report.get('frames_completed')} of {report.get('frames_requested')} at {report.get('fps')} fps",
                ),
                ("integrator", report.get("integrator")),
                ("command", report.get("command")),
                ("updated", report.get("updated")),
            ]
        ),
    ]
    check = report.get("check") or {}
    parts.append("<h2>Check</h2>")
    if check:
        verdict = "passed" if check.get("passed") else f"FAILED: {check.get('message')}"
        parts.append(f"<p class=check-{'ok' if check.get('passed') else 'failed'}>{html.escape(verdict)}</p>")
        parts.append(_table(sorted((check.get("values") or {}).items())))
    else:
        parts.append("<p>no check ran</p>")
    parts.append(
        "<h2>Over the frames</h2><p class=note>Per frame, from report.json: what set each substep's size "
        "(the CFL of the current stiffness, the strain-rate cap, the skin's bending, the step cap or the "
        "frame's end), the sizes, energies, stretch, J, the stiff phase and the skin's tracking.</p>"
        "<div id=charts></div>"
    )

    parts.append("<h2>Pictures</h2>")
    if not shots:
        parts.append(
            "<p>no snapshots (rendering was off or unavailable: <code>skinsim render RUN_DIR --gif"
            "</code> makes them)</p>"
        )
    for path in shots:
        parts.append(
            f'<figure><img alt="{path.name}" src="{_data_uri(path, "image/png")}">'
            f"<figcaption>{path.name}</figcaption></figure>"
        )
    for name, mime in ((MP4, "video/mp4"), (GIF, "image/gif")):
        path = snapshots / name
        if path.exists():
            if path.stat().st_size > EMBED_MAX_BYTES:
                parts.append(f'<p>flipbook: <a href="{SNAPSHOTS}/{name}">{name}</a> (too large to embed)</p>')
            elif mime == "video/mp4":
                parts.append(
                    f'<figure><video controls loop muted autoplay src="{_data_uri(path, mime)}">'
                    f"</video><figcaption>flipbook ({name})</figcaption></figure>"
                )
            else:
                parts.append(
                    f'<figure><img alt="flipbook" src="{_data_uri(path, mime)}">'
                    f"<figcaption>flipbook ({name})</figcaption></figure>"
                )
            break
    if (snapshots / CONTACT_SHEET).exists():
        parts.append(
            f'<figure><img alt="contact sheet" src="{_data_uri(snapshots / CONTACT_SHEET, "image/png")}">'
            f"<figcaption>{CONTACT_SHEET}</figcaption></figure>"
        )
    parts.append("<h2>3D view</h2><p class=note>drag to turn, wheel to zoom</p><div id=viewer></div>")
    parts.append("<h2>Parameters</h2>" + _table(sorted((report.get("parameters") or {}).items())))
    parts.append(
        "<h2>Run</h2>"
        + _table(
            [
                ("seconds", report.get("seconds")),
                ("substeps", report.get("substeps")),
                ("dt", report.get("dt")),
                ("versions", report.get("versions")),
                ("pictures", pictures.get("seconds")),
            ]
        )
    )
    page = (
        _HEAD.replace("{title}", html.escape(f"skinsim: {report.get('case', run_dir.name)}"))
        + "\n".join(parts)
        + _json_block("skinsim-series", series)
        + _json_block("skinsim-mesh", mesh)
        + f"<script>{_SCRIPT}</script></body></html>\n"
    )
    path = atomic_write(run_dir / REPORT_PAGE, lambda tmp: Path(tmp).write_text(page, encoding="utf-8"))
    say(f"report page: {path.name} ({path.stat().st_size / 1e6:.1f} MB, {time.perf_counter() - t0:.1f} s)")
    return path


_HEAD = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>
body { font-family: sans-serif; margin: 1.5em auto; max-width: 1280px; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 2px 8px; text-align: left; vertical-align: top; }
th { background: #f3f3f3; font-weight: normal; }
td { font-family: monospace; max-width: 900px; overflow-wrap: anywhere; }
figure { display: inline-block; margin: 0.5em; } img, video { max-width: 100%; }
.note { color: #666; font-size: 0.85em; } .check-ok { color: #176b1a; } .check-failed { color: #b00; }
#charts { display: flex; flex-wrap: wrap; gap: 12px; }
.chart { border: 1px solid #ddd; } .chart text { font-size: 11px; }
#viewer canvas { border: 1px solid #ddd; cursor: grab; } #viewer button { margin: 2px; }
</style></head><body>
"""

# Charts (SVG) and the 3D view (canvas 2D: depth-sorted, Lambert-shaded triangles), no libraries.
_SCRIPT = r"""
(function () {
  "use strict";
  const COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e"];
  const SVG = "http://www.w3.org/2000/svg";
  function el(name, attrs, parent) {
    const e = document.createElementNS(SVG, name);
    for (const k in attrs) e.setAttribute(k, attrs[k]);
    if (parent) parent.appendChild(e);
    return e;
  }
  function fmt(v) {
    return Math.abs(v) >= 1e4 || (Math.abs(v) < 1e-2 && v !== 0) ? v.toExponential(2) : (+v.toPrecision(3)).toString();
  }
  const data = JSON.parse(document.getElementById("skinsim-series").textContent);
  const holder = document.getElementById("charts");
  const W = 400, H = 240, L = 58, R = 10, T = 24, B = 34;
  for (const chart of data.charts) {
    const svg = el("svg", {width: W, height: H, class: "chart", "data-chart": chart.title}, holder);
    let lo = Infinity, hi = -Infinity;
    for (const s of chart.series) {
      for (const v of s.values) if (v !== null) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
    }
    if (lo >= 0 && lo < 0.2 * hi) lo = 0;  // counts, energies, shares: from zero
    if (!(hi > lo)) { hi = lo + 1; lo = lo - 1; }
    const t0 = data.t[0], t1 = data.t[data.t.length - 1] > t0 ? data.t[data.t.length - 1] : t0 + 1;
    const X = t => L + (W - L - R) * (t - t0) / (t1 - t0);
    const Y = v => H - B - (H - T - B) * (v - lo) / (hi - lo);
    el("rect", {x: L, y: T, width: W - L - R, height: H - T - B, fill: "none", stroke: "#999"}, svg);
    el("text", {x: L, y: 14}, svg).textContent = chart.title + (chart.unit ? " (" + chart.unit + ")" : "");
    el("text", {x: L - 4, y: T + 8, "text-anchor": "end"}, svg).textContent = fmt(hi);
    el("text", {x: L - 4, y: H - B, "text-anchor": "end"}, svg).textContent = fmt(lo);
    el("text", {x: L, y: H - B + 14}, svg).textContent = fmt(t0) + " s";
    el("text", {x: W - R, y: H - B + 14, "text-anchor": "end"}, svg).textContent = fmt(t1) + " s";
    chart.series.forEach(function (s, i) {
      const pts = [];
      s.values.forEach(function (v, j) { if (v !== null) pts.push(X(data.t[j]).toFixed(2) + "," + Y(v).toFixed(2)); });
      el("polyline", {points: pts.join(" "), fill: "none", stroke: COLOURS[i % COLOURS.length], "stroke-width": 1.5,
                      "data-series": s.key, "data-count": pts.length}, svg);
      el("text", {x: L + 6 + 92 * i, y: H - 6, fill: COLOURS[i % COLOURS.length]}, svg).textContent = s.label;
    });
  }

  const mesh = JSON.parse(document.getElementById("skinsim-mesh").textContent);
  function decode(b64, Type) {
    const bin = atob(b64), bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    return new Type(bytes.buffer);
  }
  const tris = decode(mesh.triangles, Uint32Array), nTri = tris.length / 3;
  const frames = mesh.frames.map(function (f) {
    const c = {};
    for (const k in f.colours) c[k] = decode(f.colours[k], Uint8Array);
    return {frame: f.frame, t: f.t, p: decode(f.points, Float32Array), c: c};
  });
  const view = document.getElementById("viewer");
  const bar = document.createElement("div"); view.appendChild(bar);
  const canvas = document.createElement("canvas"); canvas.width = 900; canvas.height = 640; view.appendChild(canvas);
  const legend = document.createElement("div"); legend.className = "note"; view.appendChild(legend);
  const ctx = canvas.getContext("2d");
  let current = 0, field = mesh.fields[0].name, yaw = 0, pitch = 0, zoom = 1;
  // centre and size from the first frame; z up, looking from -y (the front view)
  const p0 = frames[0].p; let c = [0, 0, 0], r = 0;
  const n = p0.length / 3;
  for (let i = 0; i < n; i++) for (let a = 0; a < 3; a++) c[a] += p0[3 * i + a] / n;
  for (let i = 0; i < n; i++) r = Math.max(r, Math.hypot(p0[3 * i] - c[0], p0[3 * i + 1] - c[1], p0[3 * i + 2] - c[2]));
  function button(label, onclick) {
    const b = document.createElement("button");
    b.textContent = label; b.onclick = onclick; bar.appendChild(b);
    return b;
  }
  frames.forEach(function (f, i) {
    button("frame " + f.frame + " (t = " + f.t.toFixed(3) + " s)", function () { current = i; draw(); });
  });
  mesh.fields.forEach(function (f) { button(f.name.replace("_", " "), function () { field = f.name; draw(); }); });
  function draw() {
    const f = frames[current], p = f.p, col = f.c[field];
    const cy = Math.cos(yaw), sy = Math.sin(yaw), cp = Math.cos(pitch), sp = Math.sin(pitch);
    const s = zoom * 0.45 * Math.min(canvas.width, canvas.height) / r;
    const q = new Float32Array(p.length);
    for (let i = 0; i < n; i++) {
      const x = p[3 * i] - c[0], y = p[3 * i + 1] - c[1], z = p[3 * i + 2] - c[2];
      const x1 = cy * x - sy * y, y1 = sy * x + cy * y;           // turn about z
      const y2 = cp * y1 - sp * z, z2 = sp * y1 + cp * z;          // tilt about the screen x axis
      q[3 * i] = canvas.width / 2 + s * x1; q[3 * i + 1] = canvas.height / 2 - s * z2;
      q[3 * i + 2] = y2;  // depth: +y is away from the viewer
    }
    const order = new Array(nTri), depth = new Float32Array(nTri);
    for (let t = 0; t < nTri; t++) {
      order[t] = t;
      depth[t] = q[3 * tris[3 * t] + 2] + q[3 * tris[3 * t + 1] + 2] + q[3 * tris[3 * t + 2] + 2];
    }
    order.sort(function (a, b) { return depth[b] - depth[a]; });
    ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, canvas.width, canvas.height);
    for (const t of order) {
      const a = tris[3 * t], b = tris[3 * t + 1], d = tris[3 * t + 2];
      const ux = q[3 * b] - q[3 * a], uy = q[3 * b + 1] - q[3 * a + 1], uz = q[3 * b + 2] - q[3 * a + 2];
      const vx = q[3 * d] - q[3 * a], vy = q[3 * d + 1] - q[3 * a + 1], vz = q[3 * d + 2] - q[3 * a + 2];
      const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
      const len = Math.hypot(nx, ny, nz / s) || 1;
      const light = 0.35 + 0.65 * Math.abs(nz / s) / len;
      const rgb = [0, 1, 2].map(function (k) {
        return Math.round(light * (col[3 * a + k] + col[3 * b + k] + col[3 * d + k]) / 3);
      });
      ctx.fillStyle = ctx.strokeStyle = "rgb(" + rgb.join(",") + ")";
      ctx.beginPath(); ctx.moveTo(q[3 * a], q[3 * a + 1]);
      ctx.lineTo(q[3 * b], q[3 * b + 1]); ctx.lineTo(q[3 * d], q[3 * d + 1]);
      ctx.closePath(); ctx.fill(); ctx.stroke();
    }
    const spec = mesh.fields.find(function (x) { return x.name === field; });
    const grad = spec.stops.map(function (s, i) { return "rgb(" + s.join(",") + ") " + (20 * i) + "%"; }).join(",");
    legend.innerHTML = "frame " + f.frame + ", t = " + f.t.toFixed(3) + " s &mdash; " + spec.title + ": " +
      fmt(spec.range[0]) + ' <span style="display:inline-block;width:200px;height:10px;' +
      'background:linear-gradient(90deg,' + grad + ')"></span> ' + fmt(spec.range[1]);
  }
  let drag = null;
  canvas.addEventListener("mousedown", function (e) { drag = [e.clientX, e.clientY]; });
  window.addEventListener("mouseup", function () { drag = null; });
  window.addEventListener("mousemove", function (e) {
    if (!drag) return;
    yaw += 0.01 * (e.clientX - drag[0]); pitch = Math.max(-1.5, Math.min(1.5, pitch + 0.01 * (e.clientY - drag[1])));
    drag = [e.clientX, e.clientY]; draw();
  });
  canvas.addEventListener("wheel", function (e) {
    e.preventDefault(); zoom *= Math.exp(-0.001 * e.deltaY); draw();
  }, {passive: false});
  draw();
  document.body.setAttribute("data-ready", "1");
})();
"""


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m skinsim.report_page RUN_DIR [RUN_DIR ...]``: (re)make ``report.html`` of finished runs."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m skinsim.report_page", description=main.__doc__)
    parser.add_argument("run_dir", nargs="+", type=Path)
    args = parser.parse_args(argv)
    for run_dir in args.run_dir:
        try:
            print(write_report_page(run_dir, progress=lambda line: print(line, file=sys.stderr)))
        except UsageError as err:
            print(f"skinsim: {err}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
