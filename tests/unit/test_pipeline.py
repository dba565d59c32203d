"""The overlapped frame loop (``simulate(pipeline=True)``: the flesh's next frame on a thread of its
own while the skin takes the frame before) and what makes it safe: the helper threads' task claims
and one call at a time per assembler.

The overlapped loop must give the sequential loop's numbers bit for bit, stop its threads when the
caller leaves, and report a failure of the flesh's frame k + 1 after frame k, as the sequential loop
does.
"""

import threading
import time

import numpy as np
import pytest

import skinsim.simulate as S
from skinsim.assembly import parallel
from skinsim.cases.tutorial import flagship
from skinsim.simulate import SimulationError, simulate

WINDOW = flagship.Params(resolution="coarse", start_time=1.15, frames=4)


def _layers(frame):
    return {
        layer: (state.t, state.x, state.v, state.rest)
        for layer, state in (("flesh", frame.flesh), ("skin", frame.skin))
    }


def _same(a, b):
    for layer in ("flesh", "skin"):
        for u, w in zip(_layers(a)[layer], _layers(b)[layer], strict=True):
            if not np.array_equal(u, w):
                return False
    return True


def _without_seconds(stats):
    return {k: v for k, v in stats.items() if k != "seconds"}


def test_the_overlapped_loop_gives_the_sequential_loops_numbers_bit_for_bit():
    scene = flagship.build(WINDOW)
    sequential = list(simulate(scene, pipeline=False))
    overlapped = list(simulate(scene, pipeline=True))
    assert [f.index for f in overlapped] == [f.index for f in sequential] == [0, 1, 2, 3]
    for a, b in zip(sequential, overlapped, strict=True):
        assert _same(a, b), f"frame {a.index}"
        assert _without_seconds(a.stats) == _without_seconds(b.stats)
        assert np.array_equal(a.flesh_control.x_anim, b.flesh_control.x_anim)
        assert np.array_equal(a.skin_control.target_points, b.skin_control.target_points)
        assert {k for k in b.stats["seconds"] if k.startswith("skin_")} == {
            k for k in a.stats["seconds"] if k.startswith("skin_")
        }
    # the states yielded are copies: the flesh running ahead did not change frame 0's
    assert not np.array_equal(overlapped[0].flesh.x, overlapped[-1].flesh.x)


def test_the_default_overlaps_only_a_flesh_split_over_threads():
    """``pipeline=None`` keeps a small scene sequential (its time is Python, which two threads only
    take turns at): no frame-loop thread runs while the coarse flagship steps."""
    scene = flagship.build(WINDOW)
    loop = simulate(scene)
    next(loop)
    names = {t.name for t in threading.enumerate()}
    loop.close()
    assert scene.flesh.n_active_elements < 2 * parallel.MIN_ELEMENTS_PER_THREAD
    assert not any(n.startswith(("skinsim-flesh", "skinsim-skin")) for n in names)


def _loop_threads():
    return [t for t in threading.enumerate() if t.name.startswith(("skinsim-flesh", "skinsim-skin"))]


def test_leaving_the_overlapped_loop_early_stops_its_threads():
    scene = flagship.build(flagship.Params(resolution="coarse", start_time=1.15, frames=30))
    loop = simulate(scene, pipeline=True)
    first = next(loop)
    assert first.index == 0 and _loop_threads()  # the flesh's frame 1 is under way
    loop.close()
    assert not _loop_threads()


def test_a_stopped_frame_ends_at_its_next_substep():
    """What closing the loop tells the flesh's thread: a set ``stop`` ends the frame before the next
    substep (a frame of a production shot is seconds), and the state is the last one stepped."""
    scene = flagship.build(WINDOW)
    model = scene.flesh
    s = model.initial_state(0.0)
    run = S._LayerRun(model, s, s.copy())
    stop = threading.Event()
    stop.set()
    with pytest.raises(S._Stopped):
        S._substeps("hybrid", run, 1.0 / WINDOW.fps, 1.0, model.control, 0, {}, {}, name="flesh", stop=stop)
    assert run.current is s and run.current.t == 0.0


def test_a_flesh_failure_ahead_of_the_skin_is_raised_after_the_frames_before_it():
    """The flesh's frame 2 fails while the skin takes frame 1: frames 0 and 1 are yielded first,
    then the same SimulationError as in the sequential loop, and no thread is left running."""
    results = {}
    for pipeline in (False, True):
        scene = flagship.build(WINDOW)
        control = scene.flesh.control
        t_fail = 2.5 / WINDOW.fps  # inside frame 2

        def failing(t, control=control, t_fail=t_fail):
            if t > t_fail:
                raise SimulationError(f"the rig failed at t = {t_fail:.4f} s")
            return control(t)

        scene.flesh.control = failing
        frames = []
        with pytest.raises(SimulationError, match="the rig failed") as err:
            for frame in simulate(scene, pipeline=pipeline):
                frames.append(frame.index)
        results[pipeline] = (frames, str(err.value))
        assert not _loop_threads()
    assert results[True] == results[False] == ([0, 1], results[False][1])


def test_run_tasks_runs_each_task_once_when_two_callers_share_the_helpers():
    """Two threads call run_tasks at once with tasks that hold their thread a while: every task runs
    exactly once, each caller gets its own results in order, and a caller whose helper is busy with
    the other's task runs its own instead of waiting behind it."""
    runs: dict = {}
    lock = threading.Lock()

    def task(caller, k):
        def run():
            with lock:
                runs[(caller, k)] = runs.get((caller, k), 0) + 1
            time.sleep(0.02)
            return (caller, k)

        return run

    out = {}

    def call(caller):
        out[caller] = [parallel.run_tasks([task(caller, k) for k in range(3)]) for _ in range(5)]

    threads = [threading.Thread(target=call, args=(c,)) for c in ("a", "b")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for caller in ("a", "b"):
        assert out[caller] == [[(caller, k) for k in range(3)]] * 5
    assert set(runs.values()) == {5}  # each of the 3 tasks of each call ran once per call


def test_a_thread_kept_to_itself_runs_its_tasks_itself_while_its_condition_holds():
    """The overlapped skin thread: while the flesh steps (its condition true) its passes' tasks all
    run on it, in order; while the flesh waits (false) the helpers take them again."""
    flesh_stepping = threading.Event()
    seen: dict = {}

    def tasks(record):
        def task(k):
            def run():
                time.sleep(0.02)  # long enough that an idle helper claims task 1 first
                record.append(threading.get_ident())
                return k

            return run

        return [task(k) for k in range(2)]

    def body():
        parallel.keep_to_this_thread(flesh_stepping.is_set)
        me = threading.get_ident()
        for state in ("stepping", "waiting"):
            if state == "stepping":
                flesh_stepping.set()
            else:
                flesh_stepping.clear()
            record: list = []
            seen[state] = (parallel.run_tasks(tasks(record)), [t == me for t in record])

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert seen["stepping"] == ([0, 1], [True, True])
    result, on_me = seen["waiting"]
    assert result == [0, 1] and sorted(on_me) == [False, True]  # one on the caller, one on a helper


def test_an_assembler_takes_one_call_at_a_time():
    """Two threads asking the flesh's assembler for forces about different rests get each their own
    force: a call sets its rest and computes under the assembler's lock (without it, one thread's
    rest would be set while the other's pass reads it)."""
    scene = flagship.build(flagship.Params(resolution="coarse"))
    model = scene.flesh
    asm = model.assembler
    rng = np.random.default_rng(3)
    x = model.initial_state(0.0).x
    rests = [
        model.rest0[:, :, model.active] * (1.0 + 0.05 * rng.standard_normal((1, 1, model.n_active_elements)))
        for _ in range(2)
    ]
    want = [asm.force(x, r)[0] for r in rests]
    wrong = []

    def worker(i):
        for _ in range(40):
            f = asm.force(x, rests[i])[0]
            if not np.array_equal(f, want[i]):
                wrong.append(i)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not wrong


def test_a_run_through_the_run_layer_writes_the_same_bytes_overlapped(tmp_path, monkeypatch):
    """The run layer computes frame k's fields on the flesh model while the flesh steps ahead: the VTU
    frames it writes (their sha256 in frames.jsonl) and the checkpoint are those of the loop in turn."""
    import json

    from skinsim import runner

    params = {"resolution": "coarse", "start_time": 1.15, "frames": 4}
    records = {}
    for overlapped in (False, True):
        monkeypatch.setattr(S, "_large", lambda model, overlapped=overlapped: overlapped)
        monkeypatch.setattr(S, "_threads", lambda: 2)
        out = tmp_path / f"run_{overlapped}"
        result = runner.run_case(flagship, params, out, render=False, progress=None, name="flagship")
        assert result.status == "complete", result.message
        lines = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
        with np.load(out / "checkpoint.npz") as z:
            checkpoint = {k: z[k].copy() for k in z.files}
        records[overlapped] = ([line["files"] for line in lines], checkpoint)
    (files_a, ck_a), (files_b, ck_b) = records[False], records[True]
    assert len(files_a) == 4 and files_a == files_b
    assert ck_a.keys() == ck_b.keys() and all(np.array_equal(ck_a[k], ck_b[k]) for k in ck_a)


def test_the_skin_thread_lowers_itself_but_not_the_helpers_it_starts(monkeypatch):
    """A thread starts with its creator's priority: the overlapped skin thread starts the helper
    threads it may use before it lowers its own, so a helper the flesh shares stays at its nice."""
    import os

    monkeypatch.setattr(parallel, "_lanes", [])  # as in a fresh process: no helper yet
    monkeypatch.setattr(S, "_threads", lambda: 3)
    seen = {}

    def body():
        S._background(lambda: True)
        seen["own"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    base = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    t = threading.Thread(target=body)
    t.start()
    t.join()
    if seen["own"] == base:
        pytest.skip("this system does not let a thread lower its own priority")
    assert seen["own"] == base + S.NICE
    assert len(parallel._lanes) == 2
    helpers = [t for t in threading.enumerate() if t.name.startswith("skinsim-asm-")][-2:]
    assert all(os.getpriority(os.PRIO_PROCESS, h.native_id) == base for h in helpers)
