"""Reliability (issue 14): damaged files are never used silently, dead writers leave nothing
behind, a lost cluster ends the run with exit 3, and every failure is one line with its exit
code.  Each test injects the fault."""

import dataclasses
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np
import pandas as pd
import pytest
from conftest import CEA_STUDY, TRANSIENT_STUDY, wait_for_cluster, write_study

import pipeline
from pipeline.cli import main
from pipeline.store import ResultStore, RunStore


def _rows(ids, value):
    return pd.DataFrame(
        {
            "run_id": np.repeat(ids, 4),
            "mode": np.tile(np.arange(4), len(ids)),
            "real": np.linspace(value, value + 1, 4 * len(ids)),
            "note": "x" * 30,
        }
    )


def _filled_store(root):
    st = RunStore(root, {"real": "1/s"})
    st.add("cea", _rows([f"a{i}" for i in range(50)], 1.0))
    st.flush()  # a table ...
    st.add("cea", _rows([f"b{i}" for i in range(20)], 2.0))  # ... and a journal part
    st.write_recording("r1", os.urandom(5000))
    return st


def test_no_damaged_byte_or_truncation_is_used_silently(tmp_path, capsys):
    """200 random byte flips and truncations of the run store's files (table, journal part,
    recording): every read gives the original rows of each run or none of them (the damaged
    file moved aside, its runs to be computed again); never other values."""
    clean = tmp_path / "clean"
    ref = _filled_store(clean)
    truth = ref.read("cea").set_index(["run_id", "mode"]).sort_index()
    rng = np.random.default_rng(0)
    used_damaged = []
    caught = 0
    for trial in range(200):
        root = tmp_path / f"t{trial}"
        shutil.copytree(clean, root)
        st = RunStore(root, {"real": "1/s"})
        files = [st.table_path("cea"), *st._part_files("cea"), st.recording_path("r1")]
        f = files[trial % 3]
        data = bytearray(f.read_bytes())
        if rng.random() < 0.3:
            data = data[: int(rng.integers(0, len(data)))]  # what a power loss leaves
        else:
            i = int(rng.integers(0, len(data)))
            data[i] ^= 1 << int(rng.integers(0, 8))
        f.write_bytes(bytes(data))
        got = st.read("cea")
        recs = st.good_recordings(["r1"])
        if f.suffix == ".rrd":
            used_damaged += [] if not recs else [(trial, "recording")]
        else:
            got = got.set_index(["run_id", "mode"]).sort_index() if got is not None else truth.iloc[:0]
            # rows present are exactly the original rows of whole runs
            common = truth.loc[got.index]
            if not got.equals(common):
                used_damaged.append((trial, f.name))
            assert len(got) < len(truth) or f.exists()
        caught += not f.exists()  # moved aside
        shutil.rmtree(root)
    assert not used_damaged, used_damaged
    assert caught == 200  # every damaged file was detected (none happened to be harmless)
    assert "is damaged" in capsys.readouterr().err


def test_a_verified_recording_is_not_read_again_until_written_to(tmp_path, monkeypatch):
    """Planning (and `show`) checks every recording of a study: a recording hashed once is
    trusted while its inode, size and times stand (no process re-reads gigabytes), and a byte
    written into it afterwards is still caught."""
    import pipeline.store.atomic as store_mod

    st = _filled_store(tmp_path)
    st.write_recording("r2", os.urandom(5000))
    assert st.good_recordings(["r1", "r2"]) == {"r1", "r2"}
    hashed = []
    monkeypatch.setattr(store_mod, "_DIGESTS", {})  # a new process: nothing cached in memory
    real = store_mod.file_digest
    monkeypatch.setattr(store_mod, "file_digest", lambda p: hashed.append(p) if p.suffix == ".rrd" else real(p))
    assert RunStore(tmp_path).good_recordings(["r1", "r2"]) == {"r1", "r2"}
    assert hashed == []
    monkeypatch.undo()
    monkeypatch.setattr(store_mod, "_DIGESTS", {})
    f = st.recording_path("r2")
    data = bytearray(f.read_bytes())
    data[100] ^= 4
    with open(f, "r+b") as fh:  # in place: same inode, same size
        fh.write(bytes(data))
    assert RunStore(tmp_path).good_recordings(["r1", "r2"]) == {"r1"}
    assert not f.exists()  # moved aside
    import json

    cache = st.dir / "recordings-verified.json"
    assert set(json.loads(cache.read_bytes())) == {"r1"}  # the damaged one left the cache
    st.recording_path("r1").unlink()
    assert RunStore(tmp_path).good_recordings(["r1"]) == set()
    assert json.loads(cache.read_bytes()) == {}  # and so does a removed one


def test_a_recording_of_an_older_layout_is_made_again(tmp_path):
    """A run store written before the recording layout changed (no `format` in its
    recordings table, or an older number) has no usable recordings: their runs are computed
    again rather than mixing two layouts in one served study."""
    import pipeline.store as store_mod

    st = RunStore(tmp_path)
    data = os.urandom(3000)
    st.recording_path("old").parent.mkdir(parents=True)
    st.recording_path("old").write_bytes(data)
    import hashlib

    st.add(
        "recordings",
        pd.DataFrame({"run_id": ["old"], "sha256": [hashlib.sha256(data).hexdigest()], "bytes": [len(data)]}),
    )  # the layout before numbering
    assert st.good_recordings(["old"]) == set()
    st.write_recording("new", os.urandom(3000))
    assert st.good_recordings(["old", "new"]) == {"new"}
    st.flush()  # merged: the old row without a format, the new one with it
    assert st.good_recordings(["old", "new"]) == {"new"}
    st.add(
        "recordings",
        pd.DataFrame({"run_id": ["new"], "sha256": ["x"], "bytes": [1], "format": [store_mod.RECORDING_FORMAT - 1]}),
    )
    assert st.good_recordings(["new"]) == set()


def test_a_crash_between_a_table_and_its_checksum_loses_nothing(tmp_path, monkeypatch):
    """The new digest is on record before the rename: a kill after the checksum write and
    before the rename leaves the old table, still trusted."""
    import pipeline.store.atomic as store_mod

    st = _filled_store(tmp_path)
    before = st.read("cea")
    real_replace = os.replace

    def crash(src, dst):
        if str(dst).endswith("cea.parquet"):
            raise KeyboardInterrupt  # the process dies here
        real_replace(src, dst)

    monkeypatch.setattr(store_mod.os, "replace", crash)
    with pytest.raises(KeyboardInterrupt):
        st.flush()
    monkeypatch.setattr(store_mod.os, "replace", real_replace)
    pd.testing.assert_frame_equal(RunStore(tmp_path).read("cea"), before)


def test_dead_writers_leave_no_temporary_files(tmp_path):
    st = _filled_store(tmp_path)
    stale = st.dir / ".cea.parquet.deadbeef.tmp"
    stale.write_bytes(b"half")
    part_tmp = st.parts_dir("cea") / ".x.parquet.tmp"
    part_tmp.write_bytes(b"half")
    old = time.time() - 7200
    os.utime(part_tmp, (old, old))
    fresh = st.parts_dir("cea") / ".y.parquet.tmp"  # maybe another process writing right now
    fresh.write_bytes(b"half")
    st.flush()
    assert not stale.exists() and not part_tmp.exists() and fresh.exists()
    rs = ResultStore(tmp_path, "s")
    rs.dir.mkdir()
    (rs.dir / ".cea.parquet.1.tmp").write_bytes(b"x")
    rs.lock()
    assert not list(rs.dir.glob("*.tmp")) and not list(rs.dir.glob(".*.tmp"))
    rs.unlock()


def _tr(tmp_path, name, extra_sub=(("t_end = 0.01", "t_end = 0.004"),)):
    text = TRANSIENT_STUDY.replace('name = "t-tr"', f'name = "{name}"')
    for a, b in extra_sub:
        text = text.replace(a, b)
    return write_study(tmp_path, text, f"{name}.toml")


def test_damaged_store_and_recordings_are_recomputed_end_to_end(tmp_path, capsys):
    study = _tr(tmp_path, "t-dmg")
    res = tmp_path / "res"
    assert pipeline.run(str(study), results=str(res), progress=False).exit_code == 0
    clean = pd.read_parquet(res / "t-dmg" / "transient.parquet").set_index("run_id").sort_index()
    runs = RunStore(res)
    # flip a byte in the store's transient table
    p = runs.table_path("transient")
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0x10
    p.write_bytes(bytes(b))
    # the study's own table too: `show` refuses it (exit 3), `run` rebuilds it
    t = res / "t-dmg" / "transient.parquet"
    t.write_bytes(t.read_bytes()[:-10])
    capsys.readouterr()
    assert main(["show", "t-dmg", "--results", str(res)]) == 3
    assert "damaged" in capsys.readouterr().err
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "transient.parquet is damaged" in err and "3 done, 0 cached" in err, err  # its runs computed again
    cols = [c for c in clean.columns if c not in ("wall_s", "solver_wall_s")]
    again = pd.read_parquet(res / "t-dmg" / "transient.parquet").set_index("run_id").sort_index()
    pd.testing.assert_frame_equal(again[cols], clean[cols])
    assert main(["show", "t-dmg", "--results", str(res)]) == 0
    # a truncated recording: that run alone is computed again
    rec = sorted((runs.dir / "recordings").glob("*.rrd"))[0]
    rec.write_bytes(rec.read_bytes()[:100])
    capsys.readouterr()
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"{rec.name} is damaged" in err and "1 done, 2 cached" in err, err
    again = pd.read_parquet(res / "t-dmg" / "transient.parquet").set_index("run_id").sort_index()
    pd.testing.assert_frame_equal(again[cols], clean[cols])
    assert rec.stat().st_size > 100
    assert len(list((runs.dir / "damaged").iterdir())) == 2


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.cluster
def test_a_lost_cluster_ends_the_run_with_exit_3(tmp_path, monkeypatch):
    """An external cluster whose only worker dies: the run stops after LOST_AFTER_S with one
    line and exit 3, the manifest says failed, and what finished is kept."""
    from pipeline.compute import execute

    monkeypatch.setattr(execute, "LOST_AFTER_S", 3.0)
    monkeypatch.setattr(execute, "CHECK_WORKERS_S", 0.5)
    port = _free_port()
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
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
        env=env,
    )
    worker = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "distributed.cli.dask_worker",
            f"tcp://127.0.0.1:{port}",
            "--no-nanny",
            "--nthreads",
            "1",
            "--host",
            "127.0.0.1",
            "--no-dashboard",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        study = _tr(
            tmp_path,
            "t-lost",
            (
                ("t_end = 0.01", "t_end = 0.5"),
                (
                    "initial = { x2 = [5e-6, 3e-5, 4.6e-5] }",
                    # 24 runs in ~5 tasks: batched by cost, 8 made 2 tasks, and the second could
                    # finish before the worker was killed
                    "initial = { x2 = [" + ", ".join(f"{k}e-6" for k in range(1, 25)) + "] }",
                ),
            ),
        )
        wait_for_cluster(f"tcp://127.0.0.1:{port}", 1)
        res = tmp_path / "res"
        import threading

        def kill_soon():
            parts = res / ".runs" / "parts" / "transient"
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline and not (parts.exists() and list(parts.glob("*.arrow"))):
                time.sleep(0.05)
            worker.send_signal(signal.SIGKILL)

        threading.Thread(target=kill_soon, daemon=True).start()
        # a hang here is ended by the test's timeout (pytest-timeout, pyproject.toml)
        code = main(["run", str(study), "--results", str(res), "--quiet", "--scheduler", f"tcp://127.0.0.1:{port}"])
        assert code == 3
        man = json.loads((res / "t-lost" / "manifest.json").read_text())
        # ended by the watch with this test's LOST_AFTER_S, not by the timeout
        assert man["state"] == "failed" and "no Dask worker for 3 s" in man["error"], man["error"]
        done = pd.read_parquet(res / "t-lost" / "transient.parquet")
        assert 1 <= len(done) < 24  # what finished before the loss is kept and published
    finally:
        for p in (worker, sched):
            p.kill()
            p.wait()


def test_every_failure_is_one_line_and_its_exit_code(tmp_path, capsys):
    # a study file that is not UTF-8
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b'[study]\nname = "\xff\xfe"\n')
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not UTF-8" in err[0] and str(bad) in err[0]
    # a name with a trailing newline is no plain name
    nl = write_study(tmp_path, TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "x\\n"'), "nl.toml")
    assert main(["validate", str(nl)]) == 2
    assert "study.name" in capsys.readouterr().err
    # `list` on a garbled manifest
    study = _tr(tmp_path, "t-man")
    res = tmp_path / "res"
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 0
    (res / "t-man" / "manifest.json").write_text('{"runs": 7}')
    capsys.readouterr()
    assert main(["list", "--results", str(res), "--studies", str(tmp_path)]) == 0
    assert "manifest unreadable" in capsys.readouterr().out
    # `serve` on a port in use
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        assert main(["serve", "t-man", "--results", str(res), "--port", str(s.getsockname()[1])]) == 3
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "cannot listen" in err[0]


def test_degenerate_values_are_refused_at_validation(tmp_path, capsys, monkeypatch):
    """Refused by the checks of the study file: nothing is solved or compiled on the way (each
    would fail the test)."""
    import squeal

    for name in ("simulate", "cea", "linearise", "compile_solver"):
        monkeypatch.setattr(squeal, name, lambda *a, _n=name, **k: pytest.fail(f"validation called squeal.{_n}"))
    for sub, key in (
        (("[model]", "[model]\nm_p = 1e-300"), "model.m_p"),
        (("output_rate = 20000", "output_rate = 1e12"), "transient.output_rate"),
        (("initial = { x2 = [5e-6, 3e-5, 4.6e-5] }", "initial = { x2 = [5e-6, 1e300] }"), "sweep.initial.x2"),
    ):
        st = write_study(tmp_path, TRANSIENT_STUDY.replace(*sub), "deg.toml")
        assert main(["validate", str(st)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and key in err[0], err


@pytest.mark.cluster
def test_the_embedded_cluster_admits_only_its_client():
    """TLS with temporary credentials: a client without them cannot use the scheduler."""
    from pipeline.compute.execute import make_client

    client, where = make_client(1, None)
    try:
        addr = client.scheduler.address
        assert addr.startswith("tls://127.0.0.1:")
        assert client.submit(sum, [1, 2]).result() == 3
        # a client without the credentials, in its own process (a refused TLS handshake may
        # also just hang: either way it must not get to run anything)
        probe = (
            "import sys\nfrom dask.distributed import Client\n"
            "try:\n    c = Client(sys.argv[1], timeout='5s')\n    print(c.submit(sum, [1, 2]).result(timeout=5))\n"
            "except Exception as e:\n    print('refused', type(e).__name__)\n"
        )
        for a in (addr, addr.replace("tls://", "tcp://")):
            try:
                out = subprocess.run(
                    [sys.executable, "-c", probe, a], capture_output=True, text=True, timeout=90
                ).stdout
            except subprocess.TimeoutExpired:
                out = "hung"
            assert "3" not in out.split() and out.strip(), (a, out)
    finally:
        cluster = client.cluster
        client.close()
        cluster.close()


def test_a_chunk_killed_between_its_rows_and_its_lines_is_recomputed(tmp_path, monkeypatch):
    """The cea and onsets rows of a chunk are in the journal, its lines are not (a kill
    between the writes): the chunk is not cached, so its onsets cannot be lost."""
    from pipeline import study as S
    from pipeline.compute import execute, tasks
    from pipeline.compute.execute import Counts
    from pipeline.compute.plan import make_plan

    st = S.load_study(write_study(tmp_path, CEA_STUDY, "cea.toml"))
    store = ResultStore(tmp_path / "res", st.name, tasks.UNITS)
    plan = make_plan(st, store)
    (ch,) = plan.chunks
    cp = plan.cea
    out = tasks.cea_task(cp.friction, cp.columns, cp.run_id, cp.line_id, cp.axis, cp.line_length, True)
    assert len(out.onsets) == 1
    real_add = store.runs.add

    def killed(table, df):
        if table == "lines":
            raise KeyboardInterrupt
        real_add(table, df)

    monkeypatch.setattr(store.runs, "add", killed)

    class P:
        def failure(self, *a):
            pass

    with pytest.raises(KeyboardInterrupt):
        execute._cea_done(store.runs, ch, out, None, Counts(), P())
    monkeypatch.setattr(store.runs, "add", real_add)
    assert store.runs.read("cea") is not None  # the rows are there ...
    assert make_plan(st, store).todo_chunks  # ... yet the chunk is computed again
    execute._cea_done(store.runs, ch, out, None, Counts(), P())
    assert not make_plan(st, store).todo_chunks


@pytest.mark.cluster
def test_same_named_studies_on_one_scheduler_keep_their_own_results(tmp_path):
    """Two studies of one name, differing in h, at once on one shared scheduler: each
    folder holds the rows of its own study."""
    from dask.distributed import LocalCluster

    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address="127.0.0.1:0"
    )
    try:
        study = write_study(tmp_path, CEA_STUDY.replace("num = 41", "num = 401"), "cea.toml")
        procs = []
        for i, h in enumerate((0.03, 0.035)):
            procs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "pipeline",
                        "run",
                        str(study),
                        "--results",
                        str(tmp_path / f"r{i}"),
                        "--quiet",
                        "--scheduler",
                        cluster.scheduler_address,
                        "--set",
                        f"model.h={h}",
                    ],
                    stderr=subprocess.PIPE,
                    text=True,
                )
            )
        for p in procs:
            assert p.wait(timeout=600) == 0, p.stderr.read()
        for i, h in enumerate((0.03, 0.035)):
            cea = pd.read_parquet(tmp_path / f"r{i}" / "t-cea" / "cea.parquet")
            assert len(cea) == 401 * 4 and (cea["h"] == h).all()
        on = [pd.read_parquet(tmp_path / f"r{i}" / "t-cea" / "onsets.parquet")["value"].iloc[0] for i in range(2)]
        assert on[0] == pytest.approx(0.411009, abs=1e-6) and abs(on[1] - on[0]) > 1e-3
    finally:
        cluster.close()


def test_a_full_disk_is_one_line_exit_3_and_a_rerun_recovers(tmp_path, capsys):
    """Results on a small tmpfs, nearly full: the run ends with one line and exit 3, leaves
    no temporary or damaged file; with space freed, a rerun finishes and matches a clean run."""
    small = tmp_path / "small"
    small.mkdir()
    if (
        subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(small)], capture_output=True).returncode
        != 0
    ):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        study = _tr(tmp_path, "t-full")
        clean = tmp_path / "clean"
        assert main(["run", str(study), "--results", str(clean), "--quiet"]) == 0
        filler = small / "filler"
        with open(filler, "wb") as f:  # leave ~150 kB: less than the run's recordings need
            f.write(b"\0" * (4 * 2**20 - 150 * 2**10))
        res = small / "res"
        capsys.readouterr()
        assert main(["run", str(study), "--results", str(res), "--quiet"]) == 3
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
        assert len(err) == 1 and "No space left" in err[0], err
        assert not [p for p in res.rglob("*") if p.name.endswith(".tmp")]
        filler.unlink()
        assert main(["run", str(study), "--results", str(res), "--quiet"]) == 0
        assert "is damaged" not in capsys.readouterr().err  # nothing half-written was found
        a = pd.read_parquet(res / "t-full" / "transient.parquet").set_index("run_id").sort_index()
        b = pd.read_parquet(clean / "t-full" / "transient.parquet").set_index("run_id").sort_index()
        cols = [c for c in a.columns if c not in ("wall_s", "solver_wall_s")]
        pd.testing.assert_frame_equal(a[cols], b[cols])
    finally:
        subprocess.run(["umount", str(small)], capture_output=True)


@pytest.mark.cluster
def test_a_killed_client_loses_nothing_that_finished(tmp_path, capsys):
    """SIGKILL of `pipeline run` and its workers after the first finished run: the rerun takes
    what finished from the journal and ends with the tables of a clean run."""
    study = _tr(
        tmp_path,
        "t-kill",
        (
            ("t_end = 0.01", "t_end = 1.0"),  # several runs a task, more than one task
            ("initial = { x2 = [5e-6, 3e-5, 4.6e-5] }", "initial = { x2 = [1e-6, 2e-6, 3e-6, 4e-6, 5e-6, 6e-6] }"),
        ),
    )
    res = tmp_path / "res"
    p = subprocess.Popen(
        [sys.executable, "-m", "pipeline", "run", str(study), "--results", str(res), "--workers", "1"],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    parts = res / ".runs" / "parts" / "transient"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not (parts.exists() and list(parts.glob("*.arrow"))):
        assert p.poll() is None
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    finished = len(list(parts.glob("*.arrow")))
    assert finished >= 1
    capsys.readouterr()
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 0
    err = capsys.readouterr().err
    import re

    done, cached = map(int, re.search(r"(\d+) done, (\d+) cached", err.splitlines()[-1]).groups())
    assert cached >= 1 and done >= 1, err  # what finished before the kill is not computed again
    clean = tmp_path / "clean"
    assert pipeline.run(str(study), results=str(clean), progress=False).exit_code == 0
    a = pd.read_parquet(res / "t-kill" / "transient.parquet").set_index("run_id").sort_index()
    b = pd.read_parquet(clean / "t-kill" / "transient.parquet").set_index("run_id").sort_index()
    cols = [c for c in a.columns if c not in ("wall_s", "solver_wall_s")]
    pd.testing.assert_frame_equal(a[cols], b[cols])


def _cea_plan(tmp_path, name):
    from pipeline import study as S
    from pipeline.compute import tasks
    from pipeline.compute.plan import make_plan

    st = S.load_study(write_study(tmp_path, CEA_STUDY, "cea.toml"))
    store = ResultStore(tmp_path / name, st.name, tasks.UNITS)
    return st, store, make_plan(st, store)


class _Quiet:
    def failure(self, *a):
        pass


def test_a_chunk_journaled_from_the_worker_parts_has_the_rows_of_the_frames(tmp_path):
    """cea_task_for_store ships the chunk's cea, onsets and lines as parts encoded (and hashed)
    on the worker; journaled, they are exactly the rows of cea_task's DataFrames journaled by
    the client, byte for byte in the parts."""
    from pipeline.compute import execute, tasks
    from pipeline.compute.execute import Counts
    from pipeline.store import EncodedPart

    st, a, plan = _cea_plan(tmp_path, "a")
    _, b, _ = _cea_plan(tmp_path, "b")
    (ch,) = plan.chunks
    cp = plan.cea
    args = (cp.friction, cp.columns, cp.run_id, cp.line_id, cp.axis, cp.line_length, True)
    shipped, frames = tasks.cea_task_for_store(*args), tasks.cea_task(*args)
    assert all(isinstance(getattr(shipped, k), EncodedPart) for k in ("cea", "onsets", "lines"))
    execute._cea_done(a.runs, ch, shipped, None, Counts(), _Quiet())
    execute._cea_done(b.runs, ch, frames, None, Counts(), _Quiet())
    for t in ("onsets", "lines"):
        (pa_,), (pb,) = a.runs.parts_dir(t).glob("*.arrow"), b.runs.parts_dir(t).glob("*.arrow")
        assert pa_.read_bytes() == pb.read_bytes()
    for t in ("cea", "onsets", "lines"):
        pd.testing.assert_frame_equal(a.runs.read(t), b.runs.read(t))
        assert len(a.runs.read(t))
    a.runs.flush()
    b.runs.flush()
    for t in ("cea", "onsets", "lines"):
        pd.testing.assert_frame_equal(pd.read_parquet(a.runs.table_path(t)), pd.read_parquet(b.runs.table_path(t)))


def test_a_chunk_whose_lines_part_arrives_damaged_is_computed_again(tmp_path, capsys):
    """A lines part whose bytes do not match the digest the worker shipped is moved aside on
    the next read, so the chunk does not count as done and its onsets are computed again."""
    from pipeline.compute import execute, tasks
    from pipeline.compute.execute import Counts
    from pipeline.compute.plan import make_plan
    from pipeline.store import EncodedPart

    st, store, plan = _cea_plan(tmp_path, "res")
    (ch,) = plan.chunks
    cp = plan.cea
    out = tasks.cea_task_for_store(cp.friction, cp.columns, cp.run_id, cp.line_id, cp.axis, cp.line_length, True)
    data = bytearray(out.lines.data)
    data[-40] ^= 0x01
    execute._cea_done(
        store.runs,
        ch,
        dataclasses.replace(out, lines=EncodedPart(bytes(data), out.lines.sha256)),
        None,
        Counts(),
        _Quiet(),
    )
    assert make_plan(st, store).todo_chunks  # the damaged lines do not make the chunk done
    assert "checksum mismatch" in capsys.readouterr().err
    execute._cea_done(store.runs, ch, out, None, Counts(), _Quiet())
    assert not make_plan(st, store).todo_chunks


def test_a_failed_onset_search_fails_its_chunk_from_the_worker_parts(tmp_path, monkeypatch):
    """The onset search's failure on a line is found on the worker (the lines come encoded):
    the chunk is a failure naming the line, and its lines are still journaled."""
    import squeal
    from pipeline.compute import execute, tasks
    from pipeline.compute.execute import Counts

    st, store, plan = _cea_plan(tmp_path, "res")
    (ch,) = plan.chunks
    cp = plan.cea

    def broken(*a, **k):
        raise RuntimeError("no bracket")

    monkeypatch.setattr(squeal, "onsets", broken)
    out = tasks.cea_task_for_store(cp.friction, cp.columns, cp.run_id, cp.line_id, cp.axis, cp.line_length, True)
    c = Counts()
    execute._cea_done(store.runs, ch, out, None, c, _Quiet())
    assert c.failed == 1 and c.done == 0
    assert c.failures[0][1].startswith(f"onsets of line {cp.line_id[0]}: RuntimeError('no bracket')")
    assert store.runs.read("lines")["error"].notna().all()


def test_a_forked_worker_ignores_ctrl_c_and_ends_on_sigterm():
    """The embedded cluster forks its workers from the client (from Dask's event-loop thread,
    also when a nanny restarts one): they must not inherit the client's handlers, which
    raise KeyboardInterrupt, but ignore SIGINT and end on SIGTERM as spawned workers do."""
    script = textwrap.dedent("""
        import multiprocessing as mp, signal, threading
        from pipeline.compute import execute
        signal.signal(signal.SIGTERM, lambda *a: None)  # as cmd_run installs one
        execute._fork_workers()
        q = mp.get_context("fork").Queue()
        def child(q):
            q.put((int(signal.getsignal(signal.SIGINT)), int(signal.getsignal(signal.SIGTERM))))
        def start():
            p = mp.get_context("fork").Process(target=child, args=(q,))
            p.start()
            p.join()
        t = threading.Thread(target=start)
        t.start()
        t.join()
        print(q.get())
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == f"({int(signal.SIG_IGN)}, {int(signal.SIG_DFL)})"
