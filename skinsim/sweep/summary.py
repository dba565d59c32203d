"""The summary of a sweep: a row per point (its grid values and the key metrics of its report),
``summary.json`` and ``summary.csv`` written atomically, and a plain-text table of the rows.

Touches only the sweep directory it is given.
"""

from __future__ import annotations

import csv
import io as _io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..atomic import PathLike
from ..io import atomic_write, write_json

__all__ = ["summary_row", "write_summary", "read_summary", "format_rows", "SUMMARY_COLUMNS"]

SUMMARY_JSON, SUMMARY_CSV = "summary.json", "summary.csv"

#: The metrics of a summary row (after the run name and the grid values), from the run's report.
SUMMARY_COLUMNS = (
    "status",
    "message",
    "skipped",
    "frames",
    "wall_seconds",
    "simulate_seconds",
    "substeps",
    "substeps.flesh",
    "substeps.skin",
    "dt_min.flesh",
    "dt_min.skin",
    "max_stretch.flesh",
    "max_stretch.skin",
    "min_J.flesh",
    "min_J.skin",
    "inverted.flesh",
    "inverted.skin",
    "nan",
    "attachment_max.flesh",
    "normal_offset_max.skin",
    "normal_offset_rms.skin",
    "sliding_max.skin",
    "check",
)


def summary_row(
    name: str, point: Mapping[str, Any], report: Mapping | None, skipped: bool = False, error: str | None = None
) -> dict:
    """A summary row: the run's name, its grid values, then :data:`SUMMARY_COLUMNS` from its
    report (per layer ``metric.layer``; missing values are ``None``)."""
    row: dict[str, Any] = {"run": name, **point}
    row.update({key: None for key in SUMMARY_COLUMNS})
    row["skipped"] = bool(skipped)
    if report is None:
        row["status"], row["message"] = "error", error
        return row
    row["status"] = report.get("status")
    row["message"] = report.get("message") or error
    row["frames"] = report.get("frames_completed")
    seconds = report.get("seconds", {})
    row["wall_seconds"] = seconds.get("total")
    row["simulate_seconds"] = seconds.get("simulate")
    substeps = report.get("substeps", {})
    row["substeps"] = int(sum(substeps.values())) if substeps else None
    for layer in ("flesh", "skin"):
        row[f"substeps.{layer}"] = substeps.get(layer)
        row[f"dt_min.{layer}"] = (report.get("dt", {}).get(layer) or {}).get("min")
        row[f"max_stretch.{layer}"] = report.get("max_stretch", {}).get(layer)
        row[f"min_J.{layer}"] = report.get("min_J", {}).get(layer)
        row[f"inverted.{layer}"] = report.get("inverted_elements", {}).get(layer)
    row["nan"] = report.get("nan")
    errors = report.get("tracking_error", {})
    row["attachment_max.flesh"] = errors.get("flesh", {}).get("attachment_max")
    for key in ("normal_offset_max", "normal_offset_rms", "sliding_max"):
        row[f"{key}.skin"] = errors.get("skin", {}).get(key)
    check = report.get("check")
    row["check"] = None if check is None else bool(check.get("passed"))
    return row


def write_summary(out_dir: PathLike, rows: Sequence[Mapping], meta: Mapping) -> tuple[Path, Path]:
    """``summary.json`` ({**meta, rows}) and ``summary.csv`` (one line per row), atomically."""
    out_dir = Path(out_dir)
    json_path = write_json(out_dir / SUMMARY_JSON, {**meta, "rows": list(rows)})
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    buffer = _io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
    text = buffer.getvalue()
    csv_path = atomic_write(out_dir / SUMMARY_CSV, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    return json_path, csv_path


def read_summary(out_dir: PathLike) -> dict:
    with open(Path(out_dir) / SUMMARY_JSON, encoding="utf-8") as fh:
        return json.load(fh)


def format_rows(rows: Sequence[Mapping], keys: Sequence[str]) -> str:
    """A plain-text table of ``rows``: the run name, the grid ``keys`` and the key metrics."""
    cols = ["run", *keys, "status", "wall_seconds", "substeps", "max_stretch", "min_J"]
    table = []
    for row in rows:
        layer = "skin" if row.get("max_stretch.skin") is not None and row.get("max_stretch.flesh") is None else "flesh"
        line = {
            "run": row["run"],
            **{k: row.get(k) for k in keys},
            "status": row["status"] + (" (skipped)" if row.get("skipped") else ""),
            "wall_seconds": row.get("wall_seconds"),
            "substeps": row.get("substeps"),
            "max_stretch": row.get(f"max_stretch.{layer}"),
            "min_J": row.get(f"min_J.{layer}"),
        }
        table.append(
            {k: ("-" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v)) for k, v in line.items()}
        )
    widths = {c: max([len(c)] + [len(t[c]) for t in table]) for c in cols}
    lines = ["  ".join(f"{c:<{widths[c]}}" for c in cols)]
    lines += ["  ".join(f"{t[c]:<{widths[c]}}" for c in cols) for t in table]
    return "\n".join(lines)
