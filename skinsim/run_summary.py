"""The run-wide numbers of a run's report, folded in one frame record at a time.

:mod:`skinsim.rundir` keeps one :class:`Summary` per run: each frame's record (``frames.jsonl``'s
line) is added as it is written, and :meth:`Summary.fill` writes the totals, extremes and counts into
``report.json`` (the keys :func:`skinsim.rundir.report_schema` lists: substeps, substep sizes, what
set them, stretches, J, tracking errors), so the report costs the same at frame 2,000 as at frame 2.
"""

from __future__ import annotations

__all__ = ["Summary"]


class Summary:
    """The run-wide numbers of a report, folded in one frame record at a time (so a run keeps no
    per-frame list in memory and a frame's report costs the same all shot long)."""

    _OPTIONAL = {"max_stretch_from_bind": max, "min_J": min, "inverted_elements": max}
    _ERRORS = ("attachment_error", "normal_offset_max", "normal_offset_rms", "sliding_max")

    def __init__(self, layers: list[str]):
        self.layers = list(layers)
        self.count, self.last, self.nan = 0, None, False
        self.acc: dict[str, dict] = {}

    def add(self, f: dict) -> None:
        self.count, self.last = self.count + 1, f["frame"]
        for layer in self.layers:
            if layer not in f:
                continue
            s = f[layer]
            a = self.acc.setdefault(layer, {"substeps": 0, "dt_min": None, "dt_max": None, "max_stretch": None})
            a.setdefault("values", {})
            a.setdefault("missing", set())
            a["substeps"] += int(s.get("substeps", 0))
            limits = a.setdefault("step_limits", {})
            for limit, n in s.get("step_limits", {}).items():
                limits[limit] = limits.get(limit, 0) + int(n)
            if s.get("substeps"):
                a["dt_min"] = s["dt_min"] if a["dt_min"] is None else min(a["dt_min"], s["dt_min"])
                a["dt_max"] = s["dt_max"] if a["dt_max"] is None else max(a["dt_max"], s["dt_max"])
            a["max_stretch"] = s["max_stretch"] if a["max_stretch"] is None else max(a["max_stretch"], s["max_stretch"])
            for key in (*self._OPTIONAL, *self._ERRORS):  # a key counts only when every frame has it
                if key not in s:
                    a["missing"].add(key)
                elif key not in a["missing"]:
                    pick = self._OPTIONAL.get(key, max)
                    a["values"][key] = s[key] if key not in a["values"] else pick(a["values"][key], s[key])
            a["active"] = s.get("active_elements")
            self.nan = self.nan or bool(s.get("nan", False))

    def fill(self, report: dict) -> None:
        """Write the numbers into ``report`` (every key :func:`report_schema` lists for them)."""
        report["substeps"], report["dt"], report["max_stretch"], report["step_limits"] = {}, {}, {}, {}
        report["max_stretch_from_bind"], report["min_J"], report["active_elements"] = {}, {}, {}
        report["inverted_elements"], report["tracking_error"] = {}, {}
        report["nan"] = self.nan
        for layer in report["layers"]:
            a = self.acc.get(layer)
            if a is None:
                continue
            values = {k: v for k, v in a["values"].items() if k not in a["missing"]}
            report["substeps"][layer] = a["substeps"]
            report["dt"][layer] = {"min": a["dt_min"], "max": a["dt_max"]}
            report["step_limits"][layer] = dict(sorted(a.get("step_limits", {}).items()))
            report["max_stretch"][layer] = a["max_stretch"]
            for key in self._OPTIONAL:
                if key in values:
                    report[key][layer] = values[key]
            report["tracking_error"][layer] = {
                "attachment_max" if k == "attachment_error" else k: values[k] for k in self._ERRORS if k in values
            }
            if a["active"] is not None:
                report["active_elements"][layer] = a["active"]
        report["frames_completed"] = self.count
        report["last_frame"] = self.last
