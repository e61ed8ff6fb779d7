"""A folder of studies run overlapped on one cluster (pipeline/run_folder.py): every study's
tasks submitted before the first study is finished, each study's tables those of the study
run alone, a study that cannot run costing only itself, an interruption keeping every finished
task."""

import distributed
import pyarrow.parquet as pq
import pytest
from conftest import CEA_STUDY, TRANSIENT_STUDY, write_study

import pipeline
from pipeline.cli import main
from pipeline.report import summary
from pipeline.store import TABLES, ResultStore

pytestmark = [pytest.mark.cluster, pytest.mark.slow]

TIMING = {"wall_s", "solver_wall_s"}
# a study with one failed run (too few steps for its longer run): exit 1, the others go on
FAILING = (
    TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "f-c-fail"')
    .replace("initial = { x2 = [5e-6, 3e-5, 4.6e-5] }", "t_end = [0.0005, 0.01]")
    .replace("t_end = 0.01\n", "max_steps = 400\ninitial = { x2 = 4.6e-5 }\n")
)
NAMES = ["f-a-cea", "f-b-tr", "f-c-fail"]


def _folder(tmp_path):
    d = tmp_path / "folder"
    d.mkdir()
    files = [
        write_study(d, CEA_STUDY.replace('name = "t-cea"', 'name = "f-a-cea"'), "a.toml"),
        write_study(d, TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "f-b-tr"'), "b.toml"),
        write_study(d, FAILING, "c.toml"),
    ]
    return d, files


def _same_tables(a: ResultStore, b: ResultStore) -> int:
    """Assert the two study folders hold the same tables, column by column (the timings
    aside); returns the number of columns compared."""
    n = 0
    for t in TABLES:
        pa_, pb = a.table_path(t), b.table_path(t)
        assert pa_.exists() == pb.exists(), t
        if not pa_.exists():
            continue
        ta, tb = pq.read_table(pa_), pq.read_table(pb)
        assert ta.column_names == tb.column_names and ta.num_rows == tb.num_rows, t
        for c in ta.column_names:
            if c not in TIMING:
                # by value, NaN equal to NaN (the same bits: repr round-trips a float)
                assert list(map(repr, ta[c].to_pylist())) == list(map(repr, tb[c].to_pylist())), f"{a.name}/{t}: {c}"
                n += 1
    return n


def test_a_folder_run_overlaps_its_studies_and_each_has_its_tables_alone(tmp_path, capsys, monkeypatch):
    folder, files = _folder(tmp_path)
    events = []
    submit, recording = distributed.Client.submit, summary.write_study_recording

    def spy_submit(self, *a, **kw):
        events.append("submit")
        return submit(self, *a, **kw)

    def spy_recording(study, store, figures=None):
        events.append(study.name)
        return recording(study, store, figures)

    monkeypatch.setattr(distributed.Client, "submit", spy_submit)
    monkeypatch.setattr(summary, "write_study_recording", spy_recording)
    monkeypatch.setenv("PIPELINE_IN_PROCESS_MAX_S", "0")  # these small studies on the cluster
    res = tmp_path / "res"
    assert main(["run", str(folder), "--results", str(res), "--quiet"]) == 1
    err = capsys.readouterr().err.splitlines()
    # every study's tasks were on the cluster before the first study was finished
    assert events.count("submit") >= 3 and sorted(events[events.count("submit") :]) == NAMES, events
    assert events.index(NAMES[0]) > max(i for i, e in enumerate(events) if e == "submit")
    assert err[-1] == "3 of 3 studies run; 2 all ok, 1 with failed runs", err
    assert [ln.split()[0] for ln in err[-4:-1]] == NAMES and "1 failed" in err[-2]

    # each study alone (in this process), into its own results root: the same tables
    monkeypatch.setattr(distributed.Client, "submit", submit)
    monkeypatch.delenv("PIPELINE_IN_PROCESS_MAX_S")
    alone = tmp_path / "alone"
    cols = 0
    for f, name in zip(files, NAMES):
        pipeline.run(str(f), results=str(alone), progress=False)
        cols += _same_tables(ResultStore(res, name), ResultStore(alone, name))
        man = ResultStore(res, name).read_manifest()
        assert man["state"] == "finished" and man["phases_s"]["compute"] > 0, man
    assert cols > 40


def test_a_study_that_cannot_run_does_not_stop_the_others(tmp_path, capsys, monkeypatch):
    """The first study is locked by another writer: refused (exit 2), the other two run."""
    folder, _ = _folder(tmp_path)
    monkeypatch.setenv("PIPELINE_IN_PROCESS_MAX_S", "0")
    res = tmp_path / "res"
    held = ResultStore(res, NAMES[0])
    held.lock()
    try:
        code = main(["run", str(folder), "--results", str(res), "--quiet"])
    finally:
        held.unlock()
    err = capsys.readouterr().err.splitlines()
    assert code == 2
    assert err[-1] == "3 of 3 studies run; 1 all ok, 1 with failed runs", err
    assert err[-4].split() == [NAMES[0], "StudyLocked"]
    for name in NAMES[1:]:
        assert ResultStore(res, name).read_manifest()["state"] == "finished"
        assert ResultStore(res, name).table_path("transient").exists()
    assert not ResultStore(res, NAMES[0]).manifest_path.exists()  # refused: nothing written


def test_an_interrupted_folder_run_keeps_every_finished_task(tmp_path, capsys, monkeypatch):
    """Ctrl-C after the first transient task's rows are journaled: exit 130, every study not
    finished says `interrupted` and has published what finished; the same command again
    computes only the rest."""
    from pipeline.compute import execute

    folder, _ = _folder(tmp_path)
    monkeypatch.setenv("PIPELINE_IN_PROCESS_MAX_S", "0")
    real = execute._transient_done

    def once_then_ctrl_c(*a, **kw):
        real(*a, **kw)
        raise KeyboardInterrupt

    monkeypatch.setattr(execute, "_transient_done", once_then_ctrl_c)
    res = tmp_path / "res"
    assert main(["run", str(folder), "--results", str(res), "--quiet"]) == 130
    err = capsys.readouterr().err
    assert f"pipeline run {folder} --results {res}" in err
    states = {n: ResultStore(res, n).read_manifest()["state"] for n in NAMES}
    assert set(states.values()) <= {"finished", "interrupted"} and "interrupted" in states.values(), states
    kept = {n: ResultStore(res, n).read_manifest()["done"] for n in NAMES}
    assert sum(kept.values()) >= 1
    monkeypatch.setattr(execute, "_transient_done", real)
    assert main(["run", str(folder), "--results", str(res), "--quiet"]) == 1
    for n in NAMES:
        h = ResultStore(res, n).read_manifest()["history"]
        assert len(h) == 2 and h[-1]["state"] == "finished"
        # what the first run computed is cached in the second, which computes only the rest
        assert (
            h[-1]["cached"] >= h[-2]["done"] and h[-1]["done"] + h[-1]["failed"] + h[-1]["cached"] == h[-1]["total"]
        ), h
        if states[n] == "finished":
            assert h[-1]["done"] == 0, h


# two studies sharing runs: the second's t_end 0.0005 and 0.01 are the first's runs (the 0.01
# run fails in both, too few steps), its 0.002 (which fails too) its own
SHARE_A = FAILING.replace('name = "f-c-fail"', 'name = "f-d-share"')
SHARE_B = SHARE_A.replace('name = "f-d-share"', 'name = "f-e-share"').replace(
    "t_end = [0.0005, 0.01]", "t_end = [0.002, 0.01, 0.0005]"
)


def test_a_run_two_studies_share_is_computed_and_journaled_once(tmp_path, capsys, monkeypatch):
    """The second study waits for the first's task holding their shared runs instead of
    submitting them again: each run is submitted and journaled once, the failed shared run
    counts as failed in both, and each study's tables and counts are those of it run alone."""
    from pipeline.store import RunStore

    d = tmp_path / "folder"
    d.mkdir()
    files = [write_study(d, SHARE_A, "a.toml"), write_study(d, SHARE_B, "b.toml")]
    submitted, journaled = [], []
    submit, add = distributed.Client.submit, RunStore.add

    def spy_submit(self, fn, *a, **kw):
        if fn.__name__ == "transient_batch_task":
            submitted.extend(r.run_id for r in a[1])
        return submit(self, fn, *a, **kw)

    def spy_add(self, table, df):
        if table == "transient" and df is not None:
            journaled.extend(df.column("run_id").to_pylist())
        return add(self, table, df)

    monkeypatch.setattr(distributed.Client, "submit", spy_submit)
    monkeypatch.setattr(RunStore, "add", spy_add)
    monkeypatch.setenv("PIPELINE_IN_PROCESS_MAX_S", "0")
    res = tmp_path / "res"
    assert main(["run", str(d), "--results", str(res), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "(2 of them in another study's)" in err, err
    assert len(submitted) == len(set(submitted)) == 3, submitted
    assert sorted(journaled) == sorted(submitted), journaled

    monkeypatch.setattr(distributed.Client, "submit", submit)
    monkeypatch.setattr(RunStore, "add", add)
    monkeypatch.delenv("PIPELINE_IN_PROCESS_MAX_S")
    for f, name, failed in zip(files, ["f-d-share", "f-e-share"], [1, 2]):
        alone = tmp_path / f"alone-{name}"  # each into a root of its own: nothing cached
        pipeline.run(str(f), results=str(alone), progress=False)
        assert _same_tables(ResultStore(res, name), ResultStore(alone, name)) > 20
        man, one = ResultStore(res, name).read_manifest(), ResultStore(alone, name).read_manifest()
        assert man["state"] == "finished" and man["failed"] == failed, man
        assert [man[k] for k in ("done", "failed", "cached", "total")] == [
            one[k] for k in ("done", "failed", "cached", "total")
        ]


def test_the_study_of_less_work_is_computed_and_finished_first(tmp_path, capsys, monkeypatch):
    """On one worker: the small study, submitted after the big one's five tasks, runs before
    the big one's last task and is finished (tables, figures) while the worker computes the
    rest, instead of last, with the worker idle."""
    from pipeline import run_folder as F

    d = tmp_path / "folder"
    d.mkdir()
    x2 = ", ".join(f"{1e-6 * (k + 1):.1e}" for k in range(48))
    big = TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "f-a-big"').replace("t_end = 0.01", "t_end = 0.2")
    write_study(d, big.replace("initial = { x2 = [5e-6, 3e-5, 4.6e-5] }", f"initial = {{ x2 = [{x2}] }}"), "a.toml")
    small = TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "f-b-small"').replace("t_end = 0.01", "t_end = 0.0005")
    write_study(d, small, "b.toml")
    events = []
    result, finish = F._Member.result, F._finish

    def spy_result(self, *a, **kw):
        events.append(("result", self.st.name))
        return result(self, *a, **kw)

    def spy_finish(m, outcome):
        events.append(("finish", m.st.name))
        return finish(m, outcome)

    monkeypatch.setattr(F._Member, "result", spy_result)
    monkeypatch.setattr(F, "_finish", spy_finish)
    monkeypatch.setenv("PIPELINE_IN_PROCESS_MAX_S", "0")
    assert main(["run", str(d), "--results", str(tmp_path / "res"), "--workers", "1", "--quiet"]) == 0
    assert "48 missing, in 5 tasks" in capsys.readouterr().err
    last_big = max(i for i, e in enumerate(events) if e == ("result", "f-a-big"))
    assert events.index(("finish", "f-b-small")) < last_big, events
