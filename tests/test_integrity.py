"""No silent loss of results: a run or chunk counts as cached only when every table it owns is
in the run store, so that each file of the run store damaged in turn (zeroed, truncated,
deleted, a flipped byte) gives, after `pipeline run` again, the study tables of a clean run."""

import shutil

import pandas as pd
import pytest
from conftest import CEA_STUDY, TRANSIENT_STUDY, write_study

from pipeline.cli import main
from pipeline.store import RunStore

STUDIES = {"transient": (TRANSIENT_STUDY, "t-tr"), "cea": (CEA_STUDY, "t-cea")}
STUDY_TABLES = ("transient", "events", "cea", "onsets")
NOT_REPEATABLE = ("wall_s", "solver_wall_s")  # timings
# the run store's files each study owns: tables and journal parts, and the recordings
TARGETS = {
    "transient": (
        "table:transient",
        "table:events",
        "table:recordings",
        "part:transient",
        "part:events",
        "part:recordings",
        "recording",
    ),
    "cea": ("table:cea", "table:onsets", "table:lines", "part:cea", "part:onsets", "part:lines"),
}
# the tests check the run store and the tables: no figures drawn (tests/test_figures.py draws them)
pytestmark = pytest.mark.usefixtures("no_figures")
KEYS = {
    "transient": ["run_id"],
    "events": ["run_id", "index"],
    "cea": ["run_id", "mode"],
    "onsets": ["line_id", "value"],
}


def _run(d, kind) -> int:
    text, name = STUDIES[kind]
    return main(["run", str(write_study(d, text, f"{name}.toml")), "--results", str(d / "results"), "--quiet"])


def _tables(root, name) -> dict:
    out = {}
    for t in STUDY_TABLES:
        p = root / name / f"{t}.parquet"
        if p.exists():
            df = pd.read_parquet(p).drop(columns=list(NOT_REPEATABLE), errors="ignore")
            out[t] = df.sort_values(KEYS[t], kind="stable").reset_index(drop=True)
    recs = root / name / "recordings"
    out["recordings"] = sorted(p.name for p in recs.glob("*.rrd")) if recs.exists() else []
    return out


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """Each study run once with its rows merged into the run store's tables, and once with
    them left in the journal (no merge: as a killed client or a power cut leaves them)."""
    out = {}
    mp = pytest.MonkeyPatch()
    for journal in (False, True):
        for kind in STUDIES:
            d = tmp_path_factory.mktemp(f"{kind}-{'journal' if journal else 'merged'}")
            if journal:
                mp.setattr(RunStore, "flush", lambda self, tables=None: None)
            try:
                assert _run(d, kind) == 0
            finally:
                mp.undo()
            out[kind, journal] = d
    return out


def _damage(f, how):
    data = f.read_bytes()
    if how == "zeroed":
        f.write_bytes(bytes(len(data)))
    elif how == "truncated":
        f.write_bytes(data[: len(data) // 2])
    elif how == "emptied":  # what a power cut leaves of a file written but not fsynced
        f.write_bytes(b"")
    elif how == "deleted":
        f.unlink()
    else:
        b = bytearray(data)
        b[len(b) // 2] ^= 0x10
        f.write_bytes(bytes(b))


def _files(runs: RunStore, target: str, study_dir) -> list:
    what, _, table = target.partition(":")
    if what == "table":
        return [runs.table_path(table)]
    if what == "part":
        return runs._part_files(table)
    # the recording of the run with the most events
    tr = pd.read_parquet(study_dir / "transient.parquet")
    return [runs.recording_path(tr.sort_values("n_events")["run_id"].iloc[-1])]


# make test-fast flips a bit of each file; the other four kinds of damage run in make test
@pytest.mark.parametrize(
    "how",
    [pytest.param(h, marks=pytest.mark.slow) for h in ("zeroed", "truncated", "emptied", "deleted")] + ["flipped"],
)
@pytest.mark.parametrize("kind,target", [(k, t) for k, ts in TARGETS.items() for t in ts])
def test_a_damaged_run_store_file_is_computed_again(clean, tmp_path, kind, target, how, capsys):
    """Damage one table, journal part or recording of the run store, run the study again:
    exit 0 and every study table equal to a clean run's."""
    journal = target.startswith("part:")
    name = STUDIES[kind][1]
    src = clean[kind, journal]
    ref = _tables(src / "results", name)
    shutil.copytree(src, tmp_path / "d")
    d = tmp_path / "d"
    runs = RunStore(d / "results")
    files = _files(runs, target, d / "results" / name)
    assert files and all(f.exists() for f in files), target
    for f in files:
        _damage(f, how)
    assert _run(d, kind) == 0
    err = capsys.readouterr().err
    got = _tables(d / "results", name)
    assert set(got) == set(ref)
    for t in ref:
        if t == "recordings":
            assert got[t] == ref[t]
        else:
            pd.testing.assert_frame_equal(got[t], ref[t], check_dtype=False, obj=t)
    if how != "deleted":
        assert "is damaged" in err
    assert ": 0 done," not in err  # what was lost was computed again, not counted cached


def test_the_merged_table_is_durable_before_its_journal_parts_go(tmp_path, monkeypatch):
    """The journal parts are not fsynced: a flush makes the merged table and its directory
    entry durable before it removes them (else a power cut could lose both)."""
    import os
    from pathlib import Path

    st = RunStore(tmp_path)
    st.add("events", pd.DataFrame({"run_id": ["a", "a", "b"], "index": [0, 1, 0], "t": [0.1, 0.2, 0.3]}))
    parts = st._part_files("events")
    log = []
    real_fsync, real_unlink = os.fsync, Path.unlink
    monkeypatch.setattr(
        os, "fsync", lambda fd: (log.append(("fsync", os.readlink(f"/proc/self/fd/{fd}"))), real_fsync(fd))
    )
    monkeypatch.setattr(
        Path,
        "unlink",
        lambda self, missing_ok=False: (log.append(("unlink", str(self))), real_unlink(self, missing_ok=missing_ok)),
    )
    st.flush()
    first_unlink = log.index(("unlink", str(parts[0])))
    assert ("fsync", str(st.dir.resolve())) in log[:first_unlink]
    assert len(st.read("events")) == 3


@pytest.mark.parametrize("text", ['{"study": "t-tr", "history": [{"sta', '{"history": "none"}', "[]"])
def test_a_damaged_manifest_is_kept_aside_not_silently_replaced(clean, tmp_path, text, capsys):
    """A manifest.json that is not JSON, or not a manifest: the next run moves it aside with a
    one-line warning and starts a new history, instead of dropping the old one unseen."""
    import json

    shutil.copytree(clean["transient", False], tmp_path / "d")
    d = tmp_path / "d"
    m = d / "results" / "t-tr" / "manifest.json"
    m.write_text(text)
    assert _run(d, "transient") == 0
    err = capsys.readouterr().err
    kept = list(m.parent.glob("manifest.json.damaged-*"))
    assert len(kept) == 1 and kept[0].read_text() == text
    assert (
        sum(line.startswith(f"warning: {m} cannot be read") and str(kept[0]) in line for line in err.splitlines()) == 1
    )
    assert len(json.loads(m.read_text())["history"]) == 1


@pytest.mark.parametrize("failing", [0, 1])
def test_a_failed_run_gives_the_column_order_of_a_clean_table(clean, tmp_path, monkeypatch, failing):
    """The solver raises for one run (the first of its task, or the second): transient.parquet,
    in the study and in the run store, has the columns of a clean run's in the same order."""
    import pipeline.compute.tasks as tasks
    from pipeline.store import ResultStore

    real = tasks.squeal.simulate
    calls = []

    def simulate(*a, **k):
        calls.append(1)
        if len(calls) - 1 == failing:
            raise RuntimeError("injected")
        return real(*a, **k)

    monkeypatch.setattr(tasks.squeal, "simulate", simulate)
    d = tmp_path / "d"
    d.mkdir()
    assert _run(d, "transient") == 1
    ref = clean["transient", False] / "results"
    for rel in ("t-tr/transient.parquet", ".runs/transient.parquet"):
        assert pd.read_parquet(d / "results" / rel).columns.tolist() == pd.read_parquet(ref / rel).columns.tolist(), rel
    tr = ResultStore(d / "results", "t-tr").read("transient")
    assert (tr["status"] == "error").sum() == 1


def _two_writers(tmp_path, monkeypatch, where):
    """Client A writes run r's recording and journals its digest; client B (another study
    sharing the run, another process: another RunStore) writes its own recording of r while A
    is delayed at `where`: between its file and its journal part ("writer"), or between
    reading the recorded digest and checking the file ("reader")."""
    import os
    import threading

    a, b = RunStore(tmp_path), RunStore(tmp_path)
    data_a, data_b = os.urandom(4000), os.urandom(4000)  # the two studies' recordings of one run
    if where == "reader":
        a.write_recordings({"r": data_a})
    gate = threading.Event()
    real = RunStore._journal_recordings if where == "writer" else RunStore._verified_recordings

    def delayed(self, *args):
        if self is a and not gate.is_set():
            gate.set()
            threading.Event().wait(0.5)  # the injected delay, in which B writes
        return real(self, *args)

    monkeypatch.setattr(RunStore, "_journal_recordings" if where == "writer" else "_verified_recordings", delayed)
    t = threading.Thread(
        target=(lambda: a.write_recordings({"r": data_a})) if where == "writer" else (lambda: a.good_recordings(["r"]))
    )
    t.start()
    gate.wait(10)
    b.write_recordings({"r": data_b})
    t.join()
    monkeypatch.undo()
    return a


@pytest.mark.parametrize("where", ["writer", "reader"])
def test_a_recording_two_studies_write_at_once_is_not_quarantined(tmp_path, monkeypatch, capsys, where):
    """Two clients write and journal the same run's recording at once (an injected delay in
    one of them): the run store ends with a recording whose digest is the one on record,
    nothing moved aside as damaged."""
    a = _two_writers(tmp_path, monkeypatch, where)
    assert RunStore(tmp_path).good_recordings(["r"]) == {"r"}
    assert "is damaged" not in capsys.readouterr().err
    assert not (a.dir / "damaged").exists()
