"""Parameter sweeps ("wedges") on Dask: every point of a grid an independent run in its own directory.

``sweep(case, grid, name=...)`` runs the cartesian product of ``grid`` (``{key: [values]}``; or an
explicit list of ``points``) of the case at the import path ``case`` as independent tasks on a
``dask.distributed`` cluster and writes a summary table of every run's report::

    out/
      run-<key=value,...>/     one run directory per point (runner.run_scene: frames, report.json,
                               checkpoint.npz) and sweep.json, the point's full specification
      summary.json             {case, grid, fixed, rows: [...]}: a row per point (grid values and
      summary.csv              the key metrics of its report, see SUMMARY_COLUMNS)

The case travels as its import path (``package.module[:attribute]``; the command line gives
``skinsim.cases.case_path(name)``), which each worker imports (:func:`skinsim.params.load_case`);
``name``, the name the user typed, is what the summary and the run reports call it.

A key of the grid is a field of the case's ``Params`` (type-checked as ``--set`` is) or one the
sweep handles itself (:data:`SWEEP_KEYS`): ``integrator``, ``dt_max`` (the substep cap,
``Scene.dt_max``, s), ``frames`` and ``repeat`` (a label only: repeated runs for timing medians).

The cluster: by default a ``LocalCluster(n_workers=N, threads_per_worker=1, processes=True,
dashboard_address=None)``; ``scheduler='tcp://host:8786'`` connects to a running one (dask-jobqueue
for Slurm/PBS, docs/benchmarks.md). Tasks are submitted with ``pure=False`` and ``retries=2``; a
task whose worker dies is rescheduled by the scheduler (``distributed.scheduler.allowed-failures``),
so a task can run twice, or start over a half-written run directory: every file of a run is written
atomically (the runner's writes), an interrupted run with the same specification resumes from its
checkpoint, and a finished one (report status 'complete' with the same specification) is skipped,
on a re-run of the sweep as on a retried task.

The optional substep budget (``max_substeps``, per layer and frame) stops a run whose adaptive step
has collapsed with a ``SimulationError`` (so its report says 'failed' with the reason) instead of
letting it crawl: the adaptive explicit loop keeps a diverging run bounded by shrinking its step
rather than producing a NaN.

Dask is an optional extra (``pip install "skinsim[dask]"``), imported only when a sweep starts.
This package touches only the output directory it is given (and the cluster it starts or joins).

The package's modules: :mod:`.grid` (the grid and every point's specification), :mod:`.worker`
(one point on a worker), :mod:`.summary` (the rows and the summary files), :mod:`.cluster` (the
Dask client) and :mod:`.run` (:func:`sweep` itself); every name is importable from
``skinsim.sweep``.
"""

from .cluster import DASK_HINT, client_session, start_client
from .grid import INTEGRATOR_NAMES, SWEEP_KEYS, check_points, grid_points, parse_grid, plan, run_name
from .grid import _specs as _specs  # the specification a run is compared by (tests)
from .run import SweepResult, sweep
from .summary import SUMMARY_COLUMNS, SUMMARY_CSV, SUMMARY_JSON, format_rows, read_summary, summary_row, write_summary
from .worker import SWEEP_FILE, run_point, warm_up, warm_workers
from .worker import _finished as _finished  # whether a run directory holds a finished run (tests)

__all__ = [
    "sweep",
    "SweepResult",
    "parse_grid",
    "grid_points",
    "run_point",
    "plan",
    "check_points",
    "warm_up",
    "warm_workers",
    "summary_row",
    "write_summary",
    "read_summary",
    "start_client",
    "client_session",
    "SWEEP_KEYS",
    "SWEEP_FILE",
    "SUMMARY_COLUMNS",
    "DASK_HINT",
    "run_name",
    "format_rows",
    "INTEGRATOR_NAMES",
    "SUMMARY_JSON",
    "SUMMARY_CSV",
]
