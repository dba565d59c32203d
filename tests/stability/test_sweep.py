"""Sweeps on Dask: a two-run sweep on a LocalCluster (2 worker processes) completes and its summary
is its runs' reports; a worker killed mid-run does not lose its run (the scheduler re-runs the task,
which resumes from the run's checkpoint); a re-run skips the finished runs; bad grids are usage
errors that name the key."""

import csv
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("dask.distributed")

from skinsim import sweep as sw  # noqa: E402
from skinsim.cases import case_path  # noqa: E402
from skinsim.params import load_case  # noqa: E402
from skinsim.runner import UsageError, read_report  # noqa: E402

SKIN = {"resolution": "coarse"}


@pytest.fixture(scope="module")
def client():
    from dask.distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    yield client
    client.close()
    cluster.close()


@pytest.fixture(scope="module")
def two_runs(client, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "skin"
    result = sw.sweep(
        case_path("skin_slide"),
        {"integrator": ["hybrid", "explicit"]},
        fixed=SKIN,
        frames=2,
        out=out,
        client=client,
        name="skin_slide",
    )
    return out, result


def test_two_run_sweep_completes_and_its_summary_is_the_reports(two_runs):
    out, result = two_runs
    assert [r["run"] for r in result.rows] == ["run-integrator=hybrid", "run-integrator=explicit"]
    summary = json.loads((out / "summary.json").read_text())
    with open(out / "summary.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(summary["rows"]) == len(table) == 2
    for row, line in zip(summary["rows"], table, strict=True):
        report = read_report(out / row["run"])
        assert row["status"] == report["status"] == "complete", row["message"]
        assert row["integrator"] == report["integrator"] == line["integrator"]
        assert row["frames"] == report["frames_completed"] == 2
        assert row["substeps.skin"] == report["substeps"]["skin"] == int(line["substeps.skin"])
        assert row["max_stretch.skin"] == report["max_stretch"]["skin"]
        assert float(line["max_stretch.skin"]) == pytest.approx(row["max_stretch.skin"], rel=1e-12)
        assert row["min_J.skin"] == report["min_J"]["skin"]
        assert row["normal_offset_max.skin"] == report["tracking_error"]["skin"]["normal_offset_max"]
        assert row["wall_seconds"] == report["seconds"]["total"]
        assert row["check"] is True and line["check"] == "True"
        spec = json.loads((out / row["run"] / sw.SWEEP_FILE).read_text())
        assert spec["parameters"] == report["parameters"] and spec["integrator"] == row["integrator"]
        assert report["parameters"]["resolution"] == "coarse"
        # the name the user typed is what the runs are called; the import path is what they load
        assert report["case"] == spec["case"] == summary["case"] == "skin_slide"
        assert spec["case_path"] == summary["case_path"] == "skinsim.cases.tutorial.skin_slide"


def test_a_rerun_skips_the_finished_runs_without_a_cluster(two_runs):
    out, first = two_runs
    stamps = {r["run"]: read_report(out / r["run"])["updated"] for r in first.rows}
    # no client, no scheduler: if any run were not skipped, a LocalCluster would have to start
    again = sw.sweep(
        case_path("skin_slide"),
        {"integrator": ["hybrid", "explicit"]},
        fixed=SKIN,
        frames=2,
        out=out,
        scheduler="tcp://127.0.0.1:9",
        name="skin_slide",
    )
    assert all(r["skipped"] and r["status"] == "complete" for r in again.rows)
    assert {r["run"]: read_report(out / r["run"])["updated"] for r in again.rows} == stamps
    assert [r["max_stretch.skin"] for r in again.rows] == [r["max_stretch.skin"] for r in first.rows]
    # a changed parameter is a different run: not skipped
    path = case_path("skin_slide")
    specs = sw._specs(
        "skin_slide", path, load_case(path), [{"integrator": "hybrid"}], {**SKIN, "k_t": "40"}, None, 2, None
    )
    assert sw._finished(out / "run-integrator=hybrid", specs[0][1]) is None


def _kill_worker_mid_run(client, out: Path, killed: dict) -> None:
    """Wait until a run has a whole frame on disk, then SIGKILL the worker process running it."""
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        for report_path in out.glob("run-*/report.json"):
            try:
                report = json.loads(report_path.read_text())
            except (OSError, ValueError):
                continue
            # the report counts a frame before its checkpoint is written: wait for both, or a kill in
            # between leaves nothing to resume from (the rerun then starts over, correctly, but this
            # test is about resuming)
            checkpointed = (report_path.parent / "checkpoint.npz").exists()
            if report.get("status") == "interrupted" and report.get("frames_completed", 0) >= 1 and checkpointed:
                run = report_path.parent.name
                for address, keys in client.processing().items():
                    if any(f"skinsim-run-{run}-" in str(k) for k in keys):
                        pid = client.run(os.getpid, workers=[address])[address]
                        killed.update(run=run, address=address, frames=report["frames_completed"])
                        os.kill(pid, signal.SIGKILL)
                        return
        time.sleep(0.05)


def test_a_worker_killed_mid_run_still_completes_every_run(client, tmp_path):
    out = tmp_path / "limb"
    killed: dict = {}
    killer = threading.Thread(target=_kill_worker_mid_run, args=(client, out, killed), daemon=True)
    killer.start()
    result = sw.sweep(
        case_path("jiggle_limb"),
        {"repeat": [0, 1]},
        fixed={"resolution": "coarse"},
        frames=6,
        out=out,
        client=client,
        name="jiggle_limb",
    )
    killer.join(timeout=5)
    assert killed, "no run was caught mid-run"
    assert all(r["status"] == "complete" and r["frames"] == 6 for r in result.rows), result.rows
    report = read_report(out / killed["run"])
    # the task ran again on a live worker and continued from the killed run's checkpoint
    assert report["resumed"], report["resumed"]
    assert report["resumed"][0]["from_frame"] >= 1
    assert [f["frame"] for f in report["frames"]] == list(range(6))
    other = next(r["run"] for r in result.rows if r["run"] != killed["run"])
    mine, theirs = read_report(out / killed["run"]), read_report(out / other)
    # the same scene (repeat is a label): the resumed run's numbers are the uninterrupted one's
    assert mine["max_stretch"]["flesh"] == pytest.approx(theirs["max_stretch"]["flesh"], rel=1e-9)
    assert mine["substeps"] == theirs["substeps"]


def test_grid_usage_errors_name_the_key():
    assert sw.parse_grid(["a=1,2", "b=x"]) == {"a": ["1", "2"], "b": ["x"]}
    assert sw.parse_grid(["t=1,2;3,4"]) == {"t": ["1,2", "3,4"]}
    with pytest.raises(UsageError, match="expected key=v1"):
        sw.parse_grid(["novalue"])
    with pytest.raises(UsageError, match="given twice"):
        sw.parse_grid(["a=1", "a=2"])
    with pytest.raises(UsageError, match="unknown grid key 'stifening'"):
        sw.plan(case_path("jiggle_limb"), [{"stifening": "2"}], name="jiggle_limb")
    with pytest.raises(UsageError, match="youngs_modulus"):
        sw.plan(case_path("jiggle_limb"), [{"youngs_modulus": "soft"}], name="jiggle_limb")
    with pytest.raises(UsageError, match="dt_max"):
        sw.plan(case_path("jiggle_limb"), [{"dt_max": "-1"}], name="jiggle_limb")
    assert sw.run_name({"dt_max": 1 / 24, "material": "a/b"}) == "run-dt_max=0.0416667,material=a_b"


def test_a_sweep_loads_its_case_from_an_import_path_only():
    point, spec = sw.plan(
        "skinsim.cases.tutorial.jiggle_limb", [{"repeat": 0}], fixed={"resolution": "coarse"}, name="jiggle_limb"
    )[0]
    assert spec["case"] == "jiggle_limb" and spec["case_path"] == "skinsim.cases.tutorial.jiggle_limb"
    assert spec["parameters"]["resolution"] == "coarse" and point == {"repeat": 0}
    # a bare name is not looked up (the sweep never imports the registry): the caller resolves it
    with pytest.raises(UsageError, match="not an import path"):
        sw.plan("jiggle_limb", [{"repeat": 0}])
    with pytest.raises(UsageError, match=r"cannot import 'skinsim\.cases\.tutorial\.no_such_case'"):
        sw.plan("skinsim.cases.tutorial.no_such_case", [{"repeat": 0}])
    with pytest.raises(UsageError, match="has no 'nothing'"):
        sw.plan("skinsim.cases.tutorial.jiggle_limb:nothing", [{"repeat": 0}])
    with pytest.raises(UsageError, match="not a case"):
        sw.plan("skinsim.mesh", [{"repeat": 0}])


def test_without_dask_the_message_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(UsageError, match=r'pip install "skinsim\[dask\]"'):
        sw.start_client()


def test_newton_settings_in_a_grid_are_checked_before_any_run():
    path = case_path("jiggle_limb")
    specs = sw.plan(
        path,
        [{"newton.linear_solver": "amg"}, {"newton.linear_solver": "direct"}],
        fixed={"resolution": "coarse"},
        name="jiggle_limb",
    )
    assert [spec["overrides"]["newton.linear_solver"] for _, spec in specs] == ["amg", "direct"]
    assert all("newton.linear_solver" not in spec["parameters"] for _, spec in specs)
    with pytest.raises(UsageError, match="newton.linear_solver"):
        sw.plan(path, [{"newton.linear_solver": "lu"}], name="jiggle_limb")
    with pytest.raises(UsageError, match="unknown setting 'newton.tl'"):
        sw.plan(path, [{}], fixed={"newton.tl": "1e-8"}, name="jiggle_limb")


@pytest.mark.parametrize(
    ("axis", "says"),
    [
        ("frames=0,1", "frames=0"),  # a Params field: only the built scene knows it has no frame
        ("youngs_modulus=-1,3e4", "youngs_modulus"),  # refused by the material the case builds
        ("youngs_modulus=nan,3e4", "NaN"),
    ],
)
def test_every_grid_point_is_checked_before_the_cluster_starts(tmp_path, monkeypatch, axis, says):
    started = []
    monkeypatch.setattr(sw.run, "client_session", lambda *a, **k: started.append(a) or pytest.fail("started"))
    grid = sw.parse_grid([axis])
    with pytest.raises(UsageError, match=says) as err:
        sw.sweep(case_path("jiggle_limb"), grid, fixed={"resolution": "coarse"}, out=tmp_path / "s", name="jiggle_limb")
    assert "grid point run-" in str(err.value) or "NaN" in str(err.value)
    assert started == [] and not (tmp_path / "s").exists()
