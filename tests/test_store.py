"""The result store: atomic journaled writes and merging without duplicates."""

import os

import numpy as np
import pandas as pd
import pytest

from pipeline.store import ResultStore, RunStore
from pipeline.store.runs import _merge


def rows(ids, value, modes=1):
    return pd.DataFrame(
        {"run_id": np.repeat(ids, modes), "mode": np.tile(np.arange(modes), len(ids)), "real": float(value)}
    )


def test_merge_keeps_the_newest_rows_of_a_run():
    old = rows(["a", "b", "c"], 1.0, modes=4)
    new = rows(["b"], 2.0, modes=4)
    newer = rows(["c", "d"], 3.0, modes=4)
    m = _merge([old, new, newer], "cea")
    assert len(m) == 16 and not m.duplicated(["run_id", "mode"]).any()
    assert m.groupby("run_id")["real"].first().to_dict() == {"a": 1.0, "b": 2.0, "c": 3.0, "d": 3.0}
    # a run recomputed with fewer rows loses its old extra rows
    m = _merge([rows(["a"], 1.0, modes=4), rows(["a"], 5.0, modes=2)], "cea")
    assert len(m) == 2 and (m["real"] == 5.0).all()


def test_add_journals_and_flush_merges(tmp_path):
    st = RunStore(tmp_path, {"real": "1/s"})
    st.add("cea", rows(["a", "b"], 1.0, modes=4))
    assert not st.table_path("cea").exists() and len(st.read("cea")) == 8  # readable from the journal
    assert set(st.read("cea", ids=["b"])["run_id"]) == {"b"} and st.read("cea", ids=["zz"]) is None
    st.flush()
    assert len(pd.read_parquet(st.table_path("cea"))) == 8 and not list(st.parts_dir("cea").glob("*"))
    st.add("cea", rows(["b", "c"], 2.0, modes=4))
    st.flush()
    t = pd.read_parquet(st.table_path("cea"))
    assert len(t) == 12 and t.groupby("run_id")["real"].first().to_dict() == {"a": 1.0, "b": 2.0, "c": 2.0}
    assert not list(st.dir.rglob(".*.tmp"))  # no temporary files left


def test_lock_refuses_a_second_writer_and_clears_a_stale_lock(tmp_path):
    import os

    import pytest

    from pipeline.store import StudyLocked

    a = ResultStore(tmp_path, "s")
    a.lock()
    with pytest.raises(StudyLocked, match=str(os.getpid())):
        ResultStore(tmp_path, "s").lock()
    a.unlock()


def test_a_lock_held_by_another_process_refuses_and_a_dead_holders_lock_is_free(tmp_path):
    """Another process holds the study's flock: lock() here refuses, naming it; once that
    process is killed (its lock file still names it) the lock is free."""
    import signal
    import subprocess
    import sys

    import pytest

    from pipeline.store import StudyLocked

    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from pipeline.store import ResultStore; "
            f"st = ResultStore({str(tmp_path)!r}, 's'); st.lock(); print('held', flush=True); "
            "sys.stdin.read()",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(StudyLocked, match=f"process {holder.pid}"):
            ResultStore(tmp_path, "s").lock()
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=60)
    assert (tmp_path / "s" / ".lock").read_text() == f"process {holder.pid}"  # left by the dead holder
    b = ResultStore(tmp_path, "s")
    b.lock()
    b.unlock()


def test_a_study_lock_dies_with_its_process_even_when_it_forked(tmp_path):
    """The embedded cluster forks its workers from the client: a process forked while the
    client holds a study's lock must not keep the lock alive after the client has died."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(f"""
        import os, sys, time
        from pipeline.store import ResultStore
        st = ResultStore({str(tmp_path)!r}, "s")
        st.lock()
        pid = os.fork()
        if pid == 0:  # a worker: outlives the client (and lets go of its output pipes)
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            os.dup2(null, 2)
            time.sleep(60)
            os._exit(0)
        print(pid, flush=True)
        os._exit(0)  # the client dies without unlocking
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=True)
    child = int(out.stdout.split()[0])
    try:
        assert os.path.exists(f"/proc/{child}")  # the forked process still runs ...
        b = ResultStore(tmp_path, "s")
        b.lock()  # ... and the lock is free
        b.unlock()
    finally:
        os.kill(child, 9)


def test_a_part_without_a_column_asked_for_is_read_not_quarantined(tmp_path):
    """A journal part written before a column existed (an old error row has no cea_max_real)
    gives the columns it has; it is not damaged."""
    import pandas as pd

    from pipeline.store import RunStore

    runs = RunStore(tmp_path)
    runs.add("transient", pd.DataFrame({"run_id": ["a"], "status": ["error"]}))
    runs.add("transient", pd.DataFrame({"run_id": ["b"], "status": ["ok"], "cea_max_real": [1.5]}))
    df = runs.read("transient", columns=["status", "cea_max_real"])
    assert sorted(df["run_id"]) == ["a", "b"]
    assert df.set_index("run_id").loc["b", "cea_max_real"] == 1.5
    assert not (tmp_path / ".runs" / "damaged").exists()


def test_a_part_is_named_by_the_digest_shipped_with_it_and_a_mismatch_is_never_read(tmp_path, capsys):
    """RunStore.add names an EncodedPart by the sha256 taken on the worker, without hashing its
    bytes again; so bytes changed after that digest was taken (damaged on the way to the
    client, or in the client before the write) make a part that every read rejects: moved to
    damaged/, its rows not used."""
    import hashlib
    import pickle

    import pyarrow as pa
    import pytest

    from pipeline.store import EncodedPart, encode_part

    t = pa.Table.from_pandas(rows(["a", "b"], 1.0, modes=4), preserve_index=False)
    part = pickle.loads(pickle.dumps(EncodedPart.of(t)))  # as Dask ships it: the digest travels along
    assert part.sha256 == hashlib.sha256(encode_part(t)).hexdigest()
    old = EncodedPart.__new__(EncodedPart)
    old.__setstate__(part.data)  # as a worker of the version before shipped it: bytes only
    assert old.data == part.data and old.sha256 == part.sha256
    st = RunStore(tmp_path)
    st.add("cea", part)
    (f,) = st.parts_dir("cea").glob("*.arrow")
    assert f.read_bytes() == part.data and f.stem.endswith("-" + part.sha256)
    assert st.read("cea", arrow=True).equals(t)

    flipped = bytearray(part.data)
    flipped[len(flipped) // 2] ^= 0x10
    st2 = RunStore(tmp_path / "two")
    st2.add("cea", EncodedPart(bytes(flipped), part.sha256))  # the worker's digest, other bytes
    assert st2.read("cea") is None
    assert not list(st2.parts_dir("cea").glob("*.arrow")) and len(list((st2.dir / "damaged").iterdir())) == 1
    assert "checksum mismatch" in capsys.readouterr().err
    st2.flush()  # the merge does not take it either
    assert not st2.table_path("cea").exists()

    with pytest.raises(ValueError, match="not a sha256"):  # the digest names a file: only hex digits
        st.add("cea", EncodedPart(part.data, "../../x"))
    assert len(list(st.parts_dir("cea").glob("*.arrow"))) == 1 and not (tmp_path / "x.arrow").exists()


def test_flush_writes_each_journal_part_as_a_row_group_and_keeps_the_old_ones(tmp_path, monkeypatch):
    """The merge streams: every part (and every row group of the old table) is written as it
    is read, oldest first; the rows read back as the parts concatenated."""
    import pyarrow.parquet as pq

    from pipeline.store import atomic as store

    monkeypatch.setattr(store, "MIN_ROW_GROUP", 8)
    st = RunStore(tmp_path, {"real": "1/s"})
    parts = [rows([f"r{i}a", f"r{i}b"], i, modes=4) for i in range(3)]
    for p in parts:
        st.add("cea", p)
    st.flush()
    assert pq.ParquetFile(st.table_path("cea")).metadata.num_row_groups == 3
    late = rows(["z", "y", "x"], 9.0, modes=4)
    st.add("cea", late)
    st.flush()
    f = pq.ParquetFile(st.table_path("cea"))
    assert [f.metadata.row_group(i).num_rows for i in range(f.metadata.num_row_groups)] == [8, 8, 8, 12]
    want = pd.concat([*parts, late], ignore_index=True)
    pd.testing.assert_frame_equal(pd.read_parquet(st.table_path("cea")), want)
    assert json_units(st.table_path("cea")) == {"real": "1/s"}
    # small parts are gathered into groups of at least MIN_ROW_GROUP rows
    for i in range(4):
        st.add("transient", pd.DataFrame({"run_id": [f"t{i}"], "status": ["ok"]}))
    st.flush()
    assert pq.ParquetFile(st.table_path("transient")).metadata.num_row_groups == 1
    assert list(pd.read_parquet(st.table_path("transient"))["run_id"]) == ["t0", "t1", "t2", "t3"]


def json_units(path):
    import json

    import pyarrow.parquet as pq

    return json.loads(pq.read_schema(path).metadata[b"units"])


def _map_store(tmp_path, order, monkeypatch, split=None):
    """A 6 x 5 map's cea rows journaled chunk by chunk (one chunk a line: 5 points) in `order`,
    with another study's rows in between, merged (each part a row group); `split` joins
    chunks into one part."""
    from pipeline.compute.plan import make_plan
    from pipeline.compute.tasks import cea_task
    from pipeline.store import atomic as store_mod
    from pipeline.study.schema import validate

    monkeypatch.setattr(store_mod, "MIN_ROW_GROUP", 1)
    st = validate(
        {
            "study": {"name": "m", "analyses": ["cea"]},
            "model": {"preset": "paper-cea", "friction": "coulomb"},
            "sweep": {"e": {"start": -0.02, "stop": 0.02, "num": 6}, "mu": {"start": 0.0, "stop": 0.8, "num": 5}},
            "cea": {"onset_axis": "mu", "onsets": False, "chunk_points": 5},
        }
    )
    other = validate(
        {
            "study": {"name": "o", "analyses": ["cea"]},
            "model": {"preset": "paper-cea", "friction": "coulomb", "k1": 1.1e6},
            "sweep": {"mu": {"start": 0.1, "stop": 0.7, "num": 3}},
        }
    )
    res = ResultStore(tmp_path, st.name)
    plan = make_plan(st, res)
    cp = plan.cea
    chunk = lambda c: (
        cea_task(
            st.friction,
            {k: np.asarray(v)[c * 5 : (c + 1) * 5] for k, v in cp.columns.items()},
            cp.run_id[c * 5 : (c + 1) * 5],
            [],
            cp.axis,
            5,
            False,
        ).cea
    )
    ocp = make_plan(other, ResultStore(tmp_path, other.name)).cea
    res.runs.add("cea", cea_task(other.friction, ocp.columns, ocp.run_id, [], ocp.axis, 3, False).cea)
    for group in split or [[c] for c in order]:
        res.runs.add("cea", pd.concat([chunk(c) for c in group], ignore_index=True))
    res.runs.flush()
    return plan, res


def _streamed(stream):
    import pyarrow as pa

    return pa.concat_tables(list(stream.pieces())).replace_schema_metadata(stream.schema.metadata)


def test_the_streamed_cea_table_is_cea_table(tmp_path, monkeypatch):
    """Parts in any order of whole chunks, another study's rows among them: the study's cea
    table built row group by row group is the one cea_table builds from the whole table."""
    from pipeline.report import views

    for k, order in enumerate(([0, 1, 2, 3, 4, 5], [3, 0, 5, 1, 4, 2])):
        plan, res = _map_store(tmp_path / str(k), order, monkeypatch)
        stream = views.cea_stream(plan, res)
        assert stream is not None
        want = views.cea_table(plan, res.runs.read("cea", ids=list(plan.cea.run_id), arrow=True), arrow=True)
        got = _streamed(stream)
        assert got.schema.equals(want.schema, check_metadata=True) and got.equals(want)
        assert len(stream) == want.num_rows == 120
        # the figures' columns as written, without run_id (a big map's 4e6 Python strings)
        assert "run_id" not in stream.kept().column_names
        pd.testing.assert_frame_equal(
            views.figure_frame(stream.kept()),
            views.to_pandas_once(want.select(list(stream.kept().column_names))),
        )


def test_the_streamed_cea_table_sorts_within_a_group_and_declines_interleaved_groups(tmp_path, monkeypatch):
    import pyarrow as pa

    from pipeline.report import views

    # parts holding chunks 3 then 2, 5 then 4: rows out of plan order inside a group, sorted there
    plan, res = _map_store(tmp_path / "a", None, monkeypatch, split=[[0], [3, 2], [1], [5, 4]])
    stream = views.cea_stream(plan, res)
    want = views.cea_table(plan, res.runs.read("cea", ids=list(plan.cea.run_id), arrow=True), arrow=True)
    assert stream is not None and _streamed(stream).equals(want)
    # chunks missing (failed, or not computed yet): the branches of the lines there are -1
    plan, res = _map_store(tmp_path / "d", None, monkeypatch, split=[[4], [0], [2]])
    stream = views.cea_stream(plan, res)
    want = views.cea_table(plan, res.runs.read("cea", ids=list(plan.cea.run_id), arrow=True), arrow=True)
    assert stream is not None and len(stream) == 60 and _streamed(stream).equals(want)
    # a part of chunks 0 and 2 around a part of chunk 1: groups interleave, cea_table builds it
    plan, res = _map_store(tmp_path / "b", None, monkeypatch, split=[[0, 2], [1], [3, 4, 5]])
    assert views.cea_stream(plan, res) is None
    got = views.study_tables(plan, res, arrow=True)["cea"]
    want = views.cea_table(plan, res.runs.read("cea", ids=list(plan.cea.run_id), arrow=True), arrow=True)
    assert isinstance(got, pa.Table) and got.equals(want)
    # rows in the journal, not merged yet: not streamed either
    plan, res = _map_store(tmp_path / "c", [0, 1, 2, 3, 4, 5], monkeypatch)
    res.runs.add("cea", res.runs.read("cea", ids=list(plan.cea.run_id[:5])))
    assert views.cea_stream(plan, res) is None


def test_table_pieces_made_ahead_come_in_order_raise_in_order_and_stop_with_the_caller():
    import threading

    from pipeline.store import atomic

    assert list(atomic._ahead(iter(range(50)))) == list(range(50))

    def failing():
        yield 1
        yield 2
        raise OSError("unreadable part")

    got = []
    with pytest.raises(OSError, match="unreadable part"):
        for x in atomic._ahead(failing()):
            got.append(x)
    assert got == [1, 2]  # what came before the failure, then the failure itself
    made = []

    def endless():
        while True:
            made.append(1)
            yield len(made)

    it = atomic._ahead(endless(), depth=2)
    assert next(it) == 1
    it.close()  # the caller stops: the thread stops too, a few pieces ahead at most
    assert not any(t.name == "table-pieces" for t in threading.enumerate()) and len(made) <= 5
