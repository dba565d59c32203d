"""Benchmarks: the known answers are right (the closed forms solve their equations, the plucked
mode is a mode), the explicit tracking limit is where symplectic Euler leaves the unit circle, the
stability outcomes and the equal-error speed-up follow their definitions; and ``skinsim bench
--quick`` makes the charts and tables with every method, finds explicit tracking failing above its
predicted step where the hybrid biphasic rig does not, and the single-phase flesh failing where the
biphasic flesh holds (asserted from the study's own output)."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from skinsim.bench import metrics, studies
from skinsim.cases.benchmark import plucked_limb, sliding_plane
from skinsim.simulate import simulate

# ------------------------------------------------------------------------------ known answers


def test_explicit_tracking_limit_is_where_symplectic_euler_leaves_the_unit_circle():
    def radius(dt, k, c):
        A = np.array([[1 - dt * dt * k, dt * (1 - dt * c)], [-dt * k, 1 - dt * c]])
        return max(abs(np.linalg.eigvals(A)))

    for k, c in ((1e6, 0.0), (1e6, 200.0), (1e6, 2e3), (30.0, 5.0)):
        limit = metrics.explicit_tracking_limit(k, c)
        assert radius(0.99 * limit, k, c) <= 1 + 1e-9, (k, c)
        assert radius(1.01 * limit, k, c) > 1 + 1e-6, (k, c)
    assert metrics.explicit_tracking_limit(1e6) == pytest.approx(2e-3)


@pytest.mark.parametrize("k, c", [(1e6, 2e3), (30.0, 5.0), (4.0, 0.0)])
def test_sliding_plane_offset_solves_the_forced_oscillator(k, c):
    A, omega = 0.02, 2 * math.pi

    def e(t):
        return sliding_plane.forced_offset(A, omega, k, c, t)

    h = 1e-4 / math.sqrt(max(k, 1.0)) * 10
    assert e(0.0) == pytest.approx(0.0, abs=1e-15)
    assert (e(h) - e(-h)) / (2 * h) == pytest.approx(-A * omega, rel=1e-5)
    for t in (0.013, 0.2, 0.77):
        d1 = (e(t + h) - e(t - h)) / (2 * h)
        d2 = (e(t + h) - 2 * e(t) + e(t - h)) / h**2
        scale = A * omega**2
        assert d2 + c * d1 + k * e(t) == pytest.approx(scale * math.sin(omega * t), abs=1e-4 * scale)


def test_plucked_limb_starts_on_a_vibration_mode_every_build_the_same():
    scene = plucked_limb.build()
    flesh, shape, omega = scene.flesh, scene.meta["shape"], scene.meta["omega"]
    asm = flesh.assembler
    K = flesh.tangent(flesh.points, flesh.rest0[:, :, flesh.active], project=False)
    phi = asm.to_dofs(shape)
    m = asm.to_dofs(np.broadcast_to(flesh.mass, shape.shape))
    free = asm.to_dofs(np.broadcast_to(flesh.free, shape.shape).astype(float)) > 0.5
    residual = (K @ phi - omega**2 * m * phi)[free]
    assert np.linalg.norm(residual) <= 1e-8 * np.linalg.norm((K @ phi)[free])
    assert omega > 1.0  # not the free spin about the bone line
    assert np.abs(shape).max() == pytest.approx(scene.params.amplitude)
    assert np.array_equal(plucked_limb.build().meta["shape"], shape)


def test_known_answers_agree_with_a_fine_hybrid_run():
    limb = plucked_limb.build(plucked_limb.Params(frames=2))
    limb.dt_max = 2e-4
    for frame in simulate(limb):
        error = np.abs(frame.flesh.x - plucked_limb.exact(limb, frame.t)).max()
        assert error < 0.01 * limb.params.amplitude, error
    plane = sliding_plane.build(sliding_plane.Params(frames=2))
    for frame in simulate(plane):
        x_exact = sliding_plane.exact(plane, frame.t)
        moved = np.abs(x_exact - plane.skin.points).max()
        assert np.abs(frame.skin.x - x_exact).max() < 0.02 * moved


def test_known_answer_checks_pass_the_exact_answer_and_reject_a_wrong_one():
    limb = plucked_limb.build(plucked_limb.Params(frames=3))
    plane = sliding_plane.build(sliding_plane.Params(frames=3))
    times = [(k + 1) / 24.0 for k in range(3)]

    def frames(module, scene, layer, shift):
        return [
            SimpleNamespace(
                t=t,
                stats={layer: {"nan": False, "ballistic_energy": 0.0}},
                **{layer: SimpleNamespace(x=module.exact(scene, t) + shift)},
            )
            for t in times
        ]

    a, slide = limb.params.amplitude, plane.params.slide
    assert plucked_limb.check(limb, frames(plucked_limb, limb, "flesh", 0.0))["max_error"] == 0.0
    assert sliding_plane.check(plane, frames(sliding_plane, plane, "skin", 0.0))["max_error"] == 0.0
    with pytest.raises(AssertionError, match="above twice the amplitude"):
        plucked_limb.check(limb, frames(plucked_limb, limb, "flesh", 3 * a))
    with pytest.raises(AssertionError, match="above the slide"):
        sliding_plane.check(plane, frames(sliding_plane, plane, "skin", 1.5 * slide))


def test_exact_offset_is_the_largest_offset_of_the_exact_answer():
    times = [0.01 * k for k in range(1, 40)]
    limb = plucked_limb.build()
    follow = max(float(np.linalg.norm(plucked_limb.exact(limb, t) - limb.flesh.points, axis=0).max()) for t in times)
    # the mode's largest nodal displacement is along one axis at the node where |φ| peaks
    assert plucked_limb.exact_offset(limb, times) <= follow * (1 + 1e-12)
    assert plucked_limb.exact_offset(limb, times) >= follow / math.sqrt(3)
    plane = sliding_plane.build()
    p, omega = plane.params, 2 * math.pi * plane.params.frequency
    normal = max(
        abs(float(sliding_plane.exact(plane, t)[2, 0] - plane.skin.points[2, 0]) - p.lift * math.sin(omega * t))
        for t in times
    )
    assert sliding_plane.exact_offset(plane, times) == pytest.approx(normal, rel=1e-9, abs=1e-15)


def test_every_study_names_a_case_that_resolves():
    from skinsim.cases import case_path, resolve_case

    for config in (studies.QUICK, studies.FULL):
        for study in config["speed"] + config["stability"]:
            case = resolve_case(case_path(study.case))
            assert hasattr(case, "Params") and callable(case.build), study.name
            if getattr(study, "reference", None) == "exact":
                assert callable(case.exact) and callable(case.exact_offset), study.name


# ------------------------------------------------------------------------------ definitions


def row(**values):
    base = {
        "status": "complete",
        "message": None,
        "nan": False,
        "max_stretch.flesh": 1.2,
        "min_J.flesh": 0.8,
        "inverted.flesh": 0,
    }
    return {**base, **values}


def test_outcomes_follow_their_definitions():
    assert metrics.outcome(row(), "flesh", 2.0) == ("stable", "")
    assert metrics.outcome(row(**{"max_stretch.flesh": 2.5}), "flesh", 2.0)[0] == "over-stretched"
    assert metrics.outcome(row(**{"min_J.flesh": -0.1}), "flesh", 2.0)[0] == "inverted"
    assert metrics.outcome(row(**{"inverted.flesh": 3}), "flesh", 2.0)[0] == "inverted"
    assert metrics.outcome(row(nan=True), "flesh", 2.0)[0] == "diverged"
    collapsed = row(status="failed", message="frame 3: step collapsed: more than 10 substeps")
    assert metrics.outcome(collapsed, "flesh", 2.0)[0] == "diverged"
    # a failed check is judged on the numbers; an inversion before a stop is an inversion
    assert metrics.outcome(row(status="failed", message="check failed: x"), "flesh", 2.0)[0] == "stable"
    assert metrics.outcome({**collapsed, "min_J.flesh": -1.0}, "flesh", 2.0)[0] == "inverted"
    skin = {
        "status": "complete",
        "max_stretch.skin": 1.1,
        "min_J.skin": 0.9,
        "inverted.skin": 0,
        "normal_offset_max.skin": 2e-3,
    }
    assert metrics.outcome(skin, "skin", 1.25)[0] == "stable"
    assert metrics.outcome(skin, "skin", 1.25, offset_bound=1e-3)[0] == "off target"


def test_a_cell_is_stable_only_when_its_round_off_runs_are_too(tmp_path):
    study = studies.StabilityStudy(
        "s", "jiggle_limb", "flesh", ((1.0, 3),), ("biphasic",), (("hybrid", None), ("explicit", None)),
        stretch_bound=2.0, fixed={"youngs_modulus": 1.0e4}, roundoff=(1e-12, -1e-12),
    )  # fmt: skip
    points = studies.stability_points(study)
    moduli = {p.get("youngs_modulus") for p in points}
    assert len(points) == 6 and moduli == {None, 1.0e4 * (1 + 1e-12), 1.0e4 * (1 - 1e-12)}
    inverted = {"min_J.flesh": -0.2, "inverted.flesh": 1}
    rows = []
    for i, p in enumerate(points):  # the explicit cell inverts only at -1e-12
        bad = p["integrator"] == "explicit" and p.get("youngs_modulus", 1e4) < 1e4
        rows.append(row(**p, run=f"r{i}", **(inverted if bad else {})))
    cells = {c["integrator"]: c for c in metrics.stability_rows(study, SimpleNamespace(rows=rows, out_dir=tmp_path))}
    assert len(cells) == 2
    hybrid, explicit = cells["hybrid"], cells["explicit"]
    assert hybrid["outcome"] == hybrid["outcome_unperturbed"] == "stable" and len(hybrid["roundoff"]) == 2
    assert explicit["outcome_unperturbed"] == "stable" and explicit["outcome"] == "inverted"
    assert explicit["reason"].startswith("decided by round-off") and "-1e-12" in explicit["reason"]
    assert explicit["run"] == "r1" and explicit["min_J"] == 0.8  # the numbers shown are the unperturbed run's
    assert sorted(r["outcome"] for r in explicit["roundoff"]) == ["inverted", "stable"]
    failures = metrics.first_failures(study, list(cells.values()))
    assert [f["first_failing_speed"] for f in failures] == [None, 1.0]
    from skinsim.bench.charts import write_stability

    text = write_stability([study], list(cells.values()), failures, [], tmp_path)["table"].read_text()
    assert "1 such cells" in text and "decided by round-off: stable as given, inverted" in text


def test_steal_share_is_the_stolen_part_of_the_cpu_time_between_two_readings():
    from skinsim.bench.machine import cpu_ticks, machine, steal_share

    a = dict.fromkeys(("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal"), 100)
    b = {**a, "user": 160, "idle": 130, "steal": 110}  # 100 ticks passed, 10 of them stolen
    assert steal_share(a, b) == pytest.approx(0.1)
    assert steal_share(a, a) is None and steal_share(None, b) is None
    now = cpu_ticks()
    if now is not None:  # Linux: the machine record carries them, and they only grow
        assert set(now) >= {"user", "idle", "steal"} and machine()["cpu_ticks"]["user"] >= now["user"]


def test_speedup_is_read_along_the_implicit_ladder_at_the_hybrids_error():
    def r(integrator, dt, error, seconds):
        return {
            "study": "s",
            "integrator": integrator,
            "dt_max": dt,
            "reference": False,
            "ran": True,
            "status": "complete",
            "position_rms_mm": error,
            "seconds_median": seconds,
            "method": f"{integrator} {dt}",
        }

    F = metrics.FRAME
    ladder = [r("implicit", F, 1.0, 1.0), r("implicit", F / 4, 0.1, 4.0), r("implicit", F / 16, 0.01, 16.0)]
    (inside,) = metrics.equal_error_speedups([r("hybrid", F, 0.1**1.5, 2.0)] + ladder)
    assert (
        inside["bound"] == "="
        and inside["implicit_seconds_at_equal_error"] == pytest.approx(8.0)
        and inside["speedup"] == pytest.approx(4.0)
    )
    (beyond,) = metrics.equal_error_speedups([r("hybrid", F, 1e-3, 2.0)] + ladder)
    assert beyond["bound"] == ">=" and beyond["speedup"] == pytest.approx(8.0)


def test_the_best_implicit_peer_is_the_one_that_reaches_the_hybrids_error_soonest():
    """One entry per implicit peer; the headline (``best``) is the smaller time at the hybrid's error,
    whichever peer it is (here the midpoint ladder: second order, so the same error at a larger step)."""

    def r(integrator, dt, error, seconds):
        return {
            "study": "s",
            "integrator": integrator,
            "dt_max": dt,
            "reference": False,
            "ran": True,
            "status": "complete",
            "position_rms_mm": error,
            "seconds_median": seconds,
            "method": f"{integrator} {dt}",
        }

    F = metrics.FRAME
    euler = [r("implicit", F, 1.0, 1.0), r("implicit", F / 4, 0.1, 4.0), r("implicit", F / 16, 0.01, 16.0)]
    midpoint = [r("midpoint", F, 0.1, 1.5), r("midpoint", F / 4, 0.001, 6.0)]
    entries = metrics.equal_error_speedups([r("hybrid", F, 0.01, 2.0)] + euler + midpoint)
    by_peer = {e["peer"]: e for e in entries}
    assert set(by_peer) == {"implicit", "midpoint"}
    assert by_peer["implicit"]["implicit_seconds_at_equal_error"] == pytest.approx(16.0)
    assert by_peer["midpoint"]["implicit_seconds_at_equal_error"] == pytest.approx(3.0)  # log–log halfway
    assert by_peer["midpoint"]["best"] and not by_peer["implicit"]["best"]
    # with the ladders' times swapped the headline moves to backward Euler
    slow = [dict(m, seconds_median=100 * m["seconds_median"]) for m in midpoint]
    entries = metrics.equal_error_speedups([r("hybrid", F, 0.01, 2.0)] + euler + slow)
    assert [e["peer"] for e in entries if e["best"]] == ["implicit"]


# ------------------------------------------------------------------------------ the quick bench


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    from skinsim import cli

    out = tmp_path_factory.mktemp("bench") / "quick"
    assert cli.main(["bench", "--quick", "--out", str(out), "--workers", "2"]) == 0
    return out


@pytest.mark.slow
def test_bench_quick_makes_the_charts_and_a_table_with_every_method(quick):
    for name in ("speed/speed_accuracy.png", "stability/stability.png"):
        data = (quick / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, name
    for name in ("speed/speed_accuracy.md", "stability/stability.md", "bench.json"):
        assert (quick / name).stat().st_size > 0, name
    table = json.loads((quick / "speed" / "speed_accuracy.json").read_text())
    machine = json.loads((quick / "bench.json").read_text())["machine_start"]
    assert machine["nproc"] >= 1 and machine["cpu_model"] and machine["ram_gib"] > 0
    for study in studies.QUICK["speed"]:
        rows = [r for r in table["rows"] if r["study"] == study.name and not r["reference"]]
        assert {r["integrator"] for r in rows} == {"hybrid", "implicit", "midpoint", "explicit"}, study.name
        for r in rows:
            assert r["ran"] and r["seconds_median"] > 0 and r["position_rms_mm"] is not None, r
        assert any(s["study"] == study.name for s in table["speedups"]), study.name
        peers = {s["peer"]: s for s in table["speedups"] if s["study"] == study.name}
        assert set(peers) == {"implicit", "midpoint"}, study.name
        assert sum(s["best"] for s in peers.values()) == 1, study.name
    markdown = (quick / "speed" / "speed_accuracy.md").read_text()
    for method in ("hybrid", "implicit", "midpoint", "explicit"):
        assert f"| {method}, dt ≤" in markdown


@pytest.mark.slow
def test_stability_explicit_tracking_fails_above_its_step_where_the_hybrid_biphasic_rig_does_not(quick):
    study = json.loads((quick / "stability" / "stability.json").read_text())
    skin = [c for c in study["cells"] if c["study"] == "skin_slide"]
    limit = studies.SKIN_LIMIT
    explicit = [c for c in skin if c["integrator"] == "explicit"]
    above = [c for c in explicit if c["dt_max"] > 1.2 * limit]
    below = [c for c in explicit if c["dt_max"] < 0.7 * limit]
    assert above and below
    assert all(c["outcome"] != "stable" for c in above), [(c["dt_over_limit"], c["outcome"]) for c in above]
    assert all(c["outcome"] == "stable" for c in below), [(c["dt_over_limit"], c["outcome"]) for c in below]
    for c in above:  # the hybrid biphasic skin at the same speed and step cap
        twin = next(
            h
            for h in skin
            if h["integrator"] == "hybrid"
            and h["material"] == "biphasic"
            and h["speed"] == c["speed"]
            and h["dt_max"] == c["dt_max"]
        )
        assert twin["outcome"] == "stable", twin
        assert c["outcome"] == "diverged" or twin["max_stretch"] < c["max_stretch"]
    flesh = {
        (c["material"], c["speed"]): c
        for c in study["cells"]
        if c["study"] == "jiggle_limb" and c["integrator"] == "hybrid"
    }
    speeds = sorted({s for _, s in flesh})
    assert any(flesh[("corotated", s)]["outcome"] != "stable" for s in speeds)
    assert all(flesh[(m, s)]["outcome"] == "stable" for m in ("biphasic", "biphasic_snh") for s in speeds), {
        k: v["outcome"] for k, v in flesh.items()
    }
    first = {
        (f["material"], f["integrator"]): f["first_failing_speed"]
        for f in study["first_failures"]
        if f["study"] == "jiggle_limb"
    }
    assert first[("biphasic", "hybrid")] is None and first[("corotated", "hybrid")] is not None
