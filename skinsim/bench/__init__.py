"""Benchmarks: speed vs accuracy and the stability map, run through :mod:`skinsim.sweep`.

``skinsim bench [--quick]`` (and ``benchmarks/speed_accuracy.py``, ``benchmarks/stability.py``)
run two studies as sweeps of cases, so the same tables and charts can be made on a cluster:

- **speed vs accuracy**: per case, over integrator (hybrid, implicit, explicit), substep cap
  ``dt_max``, mesh resolution and material, wall time of the frame loop against the error of what a
  user sees, relative to a known answer (the closed forms of ``skinsim.cases.benchmark``, or a
  small-step reference run), with the hybrid's speed-up over the implicit integrator at equal error;
- **stability**: exaggerated motion × material × integrator × step cap, every cell classified from
  its run's report as stable / off target / over-stretched / inverted / diverged.

The package, one concept a module:

- :mod:`.studies`: what is run (:data:`QUICK`, :data:`FULL`: :class:`SpeedStudy`,
  :class:`StabilityStudy`) and running it (:func:`run_bench`, :func:`speed_accuracy`,
  :func:`stability`);
- :mod:`.metrics`: what is measured (errors of a run, the equal-error speed-up, the outcome of a
  cell, the explicit tracking limit);
- :mod:`.charts`: what is drawn and written (charts, markdown tables, JSON);
- :mod:`.machine`: where the numbers come from.

The known-answer scenes are case modules of ``skinsim.cases.benchmark`` (``plucked_limb``,
``sliding_plane``), importable here under their former names :data:`PluckedLimb` and
:data:`SlidingPlane`. Touches only the output directory it is given (and a ``docs`` directory for
the charts when asked).
"""

from __future__ import annotations

from skinsim.cases.benchmark import plucked_limb as PluckedLimb
from skinsim.cases.benchmark import sliding_plane as SlidingPlane

from .machine import machine
from .metrics import FRAME, explicit_tracking_limit, outcome, run_errors
from .studies import (FULL, QUICK, BenchResult, SpeedStudy, StabilityStudy, run_bench,
                      speed_accuracy, stability, summary_lines)

__all__ = ["PluckedLimb", "SlidingPlane", "speed_accuracy", "stability", "run_bench", "outcome",
           "summary_lines", "explicit_tracking_limit", "run_errors", "machine", "QUICK", "FULL",
           "FRAME", "BenchResult", "SpeedStudy", "StabilityStudy"]
