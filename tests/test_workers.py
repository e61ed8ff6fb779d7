"""Workers that do not grow, a lost scheduler that ends the run in one line, and the small
run-time items around them (the time left, a figure that cannot be written).  Each test
injects the fault and compares with a clean run."""

import gc
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time

import pandas as pd
import psutil
import pytest
from conftest import TRANSIENT_STUDY, wait_for_cluster, write_study

import pipeline
from pipeline import study as S
from pipeline.cli import main
from pipeline.report import recording
from pipeline.store import RunStore


def _run_result(tmp_path):
    """A short run of the transient test study, solved and diagnosed once."""
    import squeal

    st = S.load_study(write_study(tmp_path, TRANSIENT_STUDY.replace("t_end = 0.01", "t_end = 0.005"), "tr.toml"))
    run = S.transient_runs(st)[0]
    s = run.spec
    p = squeal.Params.of(run.model)
    res = squeal.simulate(p, squeal.law_of(run.friction, run.model), s.solver_options(), initial=s.initial)
    diag = squeal.diagnose(res, transient_fraction=s.transient_fraction, lyapunov=s.lyapunov)
    return st, run, res, diag


@pytest.mark.slow
def test_a_process_making_hundreds_of_recordings_does_not_grow(tmp_path):
    """300 run recordings made one after the other in one process, as a worker's tasks make
    them (recording.run_recording): the process's memory and thread count stay flat.  rerun
    0.41 keeps every dropped RecordingStream in a list of orphans, and a blueprint stream's
    memory sink keeps that stream alive: before the fix the 300 recordings added 660 MB
    and 1200 threads (2.2 MB and 4 threads each; 770 MB through tasks.transient_task); now
    1 MB and none."""
    st, run, res, diag = _run_result(tmp_path)
    props = {"mu": 0.4}
    for i in range(20):  # warm-up: the blueprint's chunks, the style cache, allocator pools
        recording.run_recording(st.name, f"warm-{i}", res, diag, props)
    gc.collect()
    me = psutil.Process()
    rss0, threads0 = me.memory_info().rss, me.num_threads()
    for i in range(300):
        data = recording.run_recording(st.name, f"run-{i}", res, diag, props)
    gc.collect()
    grown = (me.memory_info().rss - rss0) / 2**20
    (tmp_path / "last.rrd").write_bytes(data)  # a whole recording each time, not an empty stream
    assert len(recording.read_series(tmp_path / "last.rrd")) == len(res.t)
    assert me.num_threads() - threads0 <= 2, me.num_threads() - threads0
    assert grown < 30, f"{grown:.0f} MB over 300 recordings"


def _scheduler_and_worker(port):
    """`dask scheduler` on 127.0.0.1:port and one `dask worker` of one thread, as subprocesses."""
    sched = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "distributed.cli.dask_scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--no-dashboard",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    worker = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "distributed.cli.dask_worker",
            f"tcp://127.0.0.1:{port}",
            "--nthreads",
            "1",
            "--host",
            "127.0.0.1",
            "--no-dashboard",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    wait_for_cluster(f"tcp://127.0.0.1:{port}", 1)
    return [worker, sched]


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait()


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(study, res, port, **kw):
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pipeline",
            "run",
            str(study),
            "--results",
            str(res),
            "--quiet",
            "--scheduler",
            f"tcp://127.0.0.1:{port}",
        ],
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def _table(res, name):
    t = pd.read_parquet(res / name / "transient.parquet").set_index("run_id").sort_index()
    return t[[c for c in t.columns if c not in ("wall_s", "solver_wall_s")]]


@pytest.mark.cluster
def test_a_lost_scheduler_ends_the_run_with_one_line_and_exit_3(tmp_path):
    """SIGKILL of an external scheduler while its worker computes a study of 90 short runs:
    exit 3 and one line naming the scheduler and the command that resumes (no traceback, no
    failed run per task in flight); the manifest says failed, the run store holds only the
    runs that finished (no error rows); a rerun on a new scheduler completes and equals a
    clean run."""
    text = (
        TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "t-lost-sched"')
        .replace("mu = 0.4\n", "")
        .replace("[sweep]\n", "[sweep]\nmu = { start = 0.35, stop = 0.45, num = 30 }\n")
    )
    study = write_study(tmp_path, text, "lost.toml")
    res, parts = tmp_path / "res", tmp_path / "res" / ".runs" / "parts" / "transient"
    procs = _scheduler_and_worker(_free_port())
    port = procs[1].args[procs[1].args.index("--port") + 1]
    try:
        p = _run(study, res, port)
        deadline = time.monotonic() + 300
        while not (parts.exists() and list(parts.glob("*.arrow"))) and time.monotonic() < deadline:
            assert p.poll() is None, p.stderr.read()
            time.sleep(0.02)
        procs[1].send_signal(signal.SIGKILL)  # the scheduler, by its pid
        err = p.communicate(timeout=300)[1]
    finally:
        _stop(procs)
    assert p.returncode == 3, err
    lines = [
        ln for ln in err.splitlines() if ln.strip() and not ln.startswith(("study ", "  transient:", "  estimated"))
    ]
    assert len(lines) == 1, err
    assert (
        lines[0].startswith(f"error: lost the Dask scheduler tcp://127.0.0.1:{port}")
        and f"resume with: pipeline run {study}" in lines[0]
    ), lines[0]
    man = json.loads((res / "t-lost-sched" / "manifest.json").read_text())
    assert man["state"] == "failed" and "lost the Dask scheduler" in man["error"]
    kept = pd.read_parquet(RunStore(res).table_path("transient"))
    assert 1 <= len(kept) < 90 and (kept["status"] == "ok").all(), kept["status"].value_counts()
    procs = _scheduler_and_worker(_free_port())
    port = procs[1].args[procs[1].args.index("--port") + 1]
    try:
        again, clean = _run(study, res, port), _run(study, tmp_path / "clean", port)
        assert again.wait(timeout=600) == 0 and clean.wait(timeout=600) == 0, again.stderr.read() + clean.stderr.read()
    finally:
        _stop(procs)
    pd.testing.assert_frame_equal(_table(res, "t-lost-sched"), _table(tmp_path / "clean", "t-lost-sched"))


def test_a_bad_scheduler_address_is_one_line(tmp_path, capsys):
    """A malformed --scheduler is bad input (exit 2); a tls:// address without TLS credentials
    (a TypeError traceback inside distributed before) is an environment failure (exit 3);
    one line each, nothing written."""
    study = write_study(tmp_path, TRANSIENT_STUDY, "tr.toml")
    for address, code, says in (
        ("tcp://", 2, "not a Dask scheduler address"),
        ("foo://h:1", 2, "unknown scheme"),
        ("tcp://h:99999", 2, "1..65535"),
        ("tls://127.0.0.1:1", 3, "no TLS credentials"),
    ):
        capsys.readouterr()
        assert main(["run", str(study), "--results", str(tmp_path / "res"), "--scheduler", address]) == code, address
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: --scheduler {address}: ") and says in err[0], err
    assert not (tmp_path / "res").exists()


def test_a_batch_sets_up_its_shared_point_once_with_the_rows_of_runs_made_alone(tmp_path, monkeypatch):
    """Three runs of one parameter point (a sweep of initial offsets) in one task: the point's
    static equilibrium is solved once, and each row is the row of that run computed on its
    own by squeal (timings aside)."""
    import squeal
    from pipeline.compute import tasks

    text = TRANSIENT_STUDY.replace("t_end = 0.01", "t_end = 0.005").replace("lyapunov = true", "lyapunov = false")
    runs = S.transient_runs(S.load_study(write_study(tmp_path, text, "tr.toml")))
    calls = []
    real = tasks.equilibrium_state
    monkeypatch.setattr(tasks, "equilibrium_state", lambda p, law: calls.append(1) or real(p, law))
    tasks._setup_of_point.cache_clear()
    out = tasks.transient_batch_task("t-tr", runs, "none")
    assert len(calls) == 1 and out.rows.num_rows == 3
    for run, row in zip(runs, out.rows.to_pylist()):
        s = run.spec
        res = squeal.simulate(
            squeal.Params.of(run.model), squeal.law_of(run.friction, run.model), s.solver_options(), initial=s.initial
        )
        diag = squeal.diagnose(res, transient_fraction=s.transient_fraction, lyapunov=False)
        alone = tasks.transient_row_base(run)
        tasks.fill_transient_row(alone, run, res, diag, tasks.point_cea(run.friction, run.model))
        for k, v in alone.items():
            if k not in ("wall_s", "solver_wall_s"):
                assert row[k] == v or (v != v and row[k] != row[k]), k


def test_the_time_left_follows_the_recent_rate():
    """The time left of a study whose first runs were fast (cached CEA points, warm workers:
    10 runs/s for 10 s) and whose later runs take longer (2 runs/s): extrapolated from the
    start it says 89 s where 140 s are left (the trial's "37 s left" with 85 s to go); from
    the recent rate it says 140 s.  A stall raises it; before the first result it is unknown."""
    from pipeline.compute.execute import time_left

    fast = [(t, 10 * t) for t in range(1, 11)]  # 100 runs by t = 10 s
    slow = [(10 + t, 100 + 2 * t) for t in range(1, 61)]  # 2 runs a second, for 60 s
    history = [(0.0, 0), *fast, *slow]
    now, done, todo = 70.0, 220, 500
    assert now / done * (todo - done) < 90  # the estimate from the start
    assert time_left(history, now, todo) == pytest.approx(140, rel=0.02)
    assert time_left(history, now + 60, todo) > 2 * 140  # nothing finished for a minute
    # results in bursts (a task of 19 runs every 10 s): 1.9 runs/s, right after a burst
    bursts = [(0.0, 0), *[(10.0 * k, 19 * k) for k in range(1, 11)]]
    assert time_left(bursts, 100.0, 1000) == pytest.approx((1000 - 190) / 1.9, rel=0.02)
    assert math.isnan(time_left([(0.0, 0)], 5.0, 10)) and time_left(history, now, done) == 0.0


def test_a_figure_that_cannot_be_written_is_exit_3_naming_the_file(tmp_path, monkeypatch, capsys):
    """ENOSPC while a figure is written (the write's OSError names no file): exit 3, one line
    naming the figure's path, the manifest says failed (it was exit 0 and a warning); run
    again with space, the figures are there."""
    import errno

    from pipeline.report import figures

    def full(path, data, durable=True):
        raise OSError(errno.ENOSPC, "No space left on device")

    study = write_study(tmp_path, TRANSIENT_STUDY, "tr.toml")
    res = tmp_path / "res"
    monkeypatch.setattr(figures, "atomic_write_bytes", full)
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 3
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "No space left on device" in err[0], err
    assert str(res / "t-tr" / "figures") in err[0], err
    assert json.loads((res / "t-tr" / "manifest.json").read_text())["state"] == "failed"
    monkeypatch.undo()
    assert pipeline.run(str(study), results=str(res), progress=False).exit_code == 0
    assert list((res / "t-tr" / "figures").glob("*.png"))


CLOSE_AFTER_THE_SCHEDULER = """
import time
from pipeline import Cluster
holder = Cluster(workers=1)
client, _ = holder.get()
assert client.submit(sum, [1, 2]).result() == 3
cluster = client.cluster
cluster.sync(cluster.scheduler.close)  # the fault: the scheduler goes first
time.sleep(2)
holder.close()
time.sleep(1)
"""


@pytest.mark.cluster
def test_closing_the_cluster_prints_no_traceback():
    """The embedded cluster closed after its scheduler went first (the fault: a close that
    races the workers' heartbeats and the client's reconnection): nothing from Dask on
    stderr, where the client's reconnection traceback was printed before."""
    env = {**os.environ, "DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "5s"}  # the client's reconnection: 30 s
    p = subprocess.run(
        [sys.executable, "-c", CLOSE_AFTER_THE_SCHEDULER], capture_output=True, text=True, timeout=300, env=env
    )
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr and "distributed." not in p.stderr, p.stderr


FORKED_AFTER_A_RECORDING = """
import os, sys
os.environ["PIPELINE_IN_PROCESS_MAX_S"] = "0"  # the study's runs on the forked cluster
import pipeline
from pipeline.compute import tasks
st = pipeline.load_study(sys.argv[1])
run = pipeline.study.transient_runs(st)[0]
assert tasks.transient_task(st.name, run, "all").rrd  # a recording made in this process first
r = pipeline.run(st, results=sys.argv[2], workers=1, progress=False)
print(r.counts.done, r.counts.failed, len(r.tables["transient"].recording.dropna()))
"""


@pytest.mark.cluster
def test_a_cluster_forked_after_a_recording_records_its_runs(tmp_path):
    """The client made a recording before it forked its workers (a small study run in the
    process, then a bigger one on the cluster): rerun refused to flush the streams a worker
    inherited ("Fork detected"), and every recording on that worker failed its run."""
    f = write_study(tmp_path, TRANSIENT_STUDY.replace("t_end = 0.01", "t_end = 0.004"), "tr.toml")
    p = subprocess.run(
        [sys.executable, "-c", FORKED_AFTER_A_RECORDING, str(f), str(tmp_path / "res")],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.split() == ["3", "0", "3"], p.stdout + p.stderr[-2000:]


def test_a_forked_worker_frees_its_recordings_too(tmp_path):
    """A worker forked from a client that made recordings before (the study recording of an
    earlier study, as the embedded cluster's forked workers are): its recordings are freed
    as well (rerun refuses to free anything in a child that inherited a stream)."""
    import multiprocessing

    st, run, res, diag = _run_result(tmp_path)
    recording.study_recording("s", {}, "made by the client")  # in the parent, before the fork
    recording.run_recording(st.name, "parent", res, diag, {})

    def child(q):
        me = psutil.Process()
        try:
            recording.run_recording(st.name, "warm", res, diag, {})
            threads = me.num_threads()
            for i in range(50):
                recording.run_recording(st.name, f"run-{i}", res, diag, {})
            q.put((me.num_threads() - threads, recording._CANNOT_FREE))
        except Exception as e:  # a recording that fails in the child fails the test, not a timeout
            q.put((repr(e), None))

    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=child, args=(q,))
    p.start()
    grown, gave_up = q.get(timeout=300)
    p.join(timeout=60)
    assert not gave_up and grown <= 2, (grown, gave_up)


def _big_result(i):
    return bytes(1_000_000)


@pytest.mark.cluster
def test_a_result_is_released_on_its_worker_once_journaled():
    """20 tasks of 1 MB results through the cluster runner: once the client has a result, its
    worker no longer holds it (the list of all futures, kept to the end, held every batch's
    recordings in the workers' memory: 100 MB a worker over 300 recorded runs)."""
    from dask.distributed import Client, LocalCluster

    from pipeline.compute.execute import _on_cluster

    with (
        LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address="127.0.0.1:0") as cluster,
        Client(cluster) as client,
    ):
        jobs = [("test", i, _big_result, (i,), f"big-{i}") for i in range(20)]
        held = []
        for _key, out, err in _on_cluster(client, jobs):
            assert err is None and len(out) == 1_000_000
            del out
            time.sleep(0.1)  # the client's release reaches the scheduler
            held.append(
                client.run_on_scheduler(
                    lambda dask_scheduler: sum(ts.state == "memory" for ts in dask_scheduler.tasks.values())
                )
            )
        # held beyond the results not yet handed over: the one in hand, a release in flight
        extra = [h - (len(jobs) - k - 1) for k, h in enumerate(held)]
        assert max(extra) <= 2, held
