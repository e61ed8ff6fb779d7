"""Tracking (issue 8): a study's tables are its current version, every computed run is kept in
the run store and reused, the manifest keeps the history, and every printed hint works."""

import json
import os
import shlex
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from conftest import CEA_STUDY, TRANSIENT_STUDY, write_study

import pipeline
import squeal
from pipeline import study as S
from pipeline.cli import build_parser, main
from pipeline.session import Cluster, run_command
from pipeline.study import load_study

# the tests check tables, manifests and exit codes: no figures drawn (tests/test_figures.py draws them)
pytestmark = pytest.mark.usefixtures("no_figures")


def _tr_study(tmp_path, name="t-track", extra=""):
    text = TRANSIENT_STUDY.replace('name = "t-tr"', f'name = "{name}"').replace("t_end = 0.01", "t_end = 0.004")
    return write_study(tmp_path, text + extra, f"{name}.toml")


@pytest.mark.slow
def test_tables_hold_the_current_version_and_the_store_keeps_every_run(tmp_path, capsys):
    study = _tr_study(tmp_path)
    res = tmp_path / "res"
    d = res / "t-track"
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 0
    first = pd.read_parquet(d / "transient.parquet")
    assert len(first) == 3 and (first["t_end"] == 0.004).all()
    capsys.readouterr()
    # the same study with another duration: its tables hold only the new version ...
    assert main(["run", str(study), "--results", str(res), "--quiet", "--set", "transient.t_end=0.002"]) == 0
    err = capsys.readouterr().err
    assert "3 done, 0 cached" in err
    tr = pd.read_parquet(d / "transient.parquet")
    assert len(tr) == 3 and (tr["t_end"] == 0.002).all()
    ev = pd.read_parquet(d / "events.parquet")
    assert set(ev["run_id"]) <= set(tr["run_id"])
    assert sorted(p.stem for p in (d / "recordings").glob("*.rrd")) == sorted(tr["run_id"])
    assert tr["recording"].tolist() == [f"recordings/{r}.rrd" for r in tr["run_id"]]
    assert S.load_study(d / "study.toml").transient["t_end"] == 0.002
    # ... and the run store all six runs, so going back recomputes nothing
    store = pd.read_parquet(res / ".runs" / "transient.parquet")
    assert len(store) == 6 and store["run_id"].is_unique
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 0
    assert "0 done, 3 cached (0 of them failed), 0 failed" in capsys.readouterr().err
    back = pd.read_parquet(d / "transient.parquet")
    pd.testing.assert_frame_equal(back.drop(columns=["recording"]), first.drop(columns=["recording"]))
    # another study holding the same points takes them from the store
    other = write_study(tmp_path, study.read_text().replace('name = "t-track"', 'name = "t-other"'), "other.toml")
    assert main(["run", str(other), "--results", str(res), "--quiet"]) == 0
    assert "0 done, 3 cached" in capsys.readouterr().err
    assert sorted(pd.read_parquet(res / "t-other" / "transient.parquet")["run_id"]) == sorted(first["run_id"])


@pytest.mark.cluster
def test_history_keeps_every_invocation(tmp_path, capsys, monkeypatch):
    study = _tr_study(tmp_path, "t-hist")
    res = tmp_path / "res"
    with monkeypatch.context() as m:  # the embedded cluster even for a plan this small
        m.setenv("PIPELINE_IN_PROCESS_MAX_S", "0")
        assert pipeline.run(str(study), results=str(res), progress=False).exit_code == 0
    assert (
        pipeline.run(
            pipeline.load_study(str(study), ["transient.rtol=1e-7"]), results=str(res), progress=False
        ).exit_code
        == 0
    )
    assert pipeline.run(str(study), results=str(res), progress=False).exit_code == 0
    man = json.loads((res / "t-hist" / "manifest.json").read_text())
    h = man["history"]
    assert len(h) == 3
    assert [e["done"] for e in h] == [3, 3, 0] and [e["cached"] for e in h] == [0, 0, 3]
    assert "--set transient.rtol=1e-7" in h[1]["command"] and "--results" in h[1]["command"]
    assert h[0]["study_hash"] == h[2]["study_hash"] != h[1]["study_hash"]
    assert h[0]["cluster"] == "LocalCluster(2 workers)" and h[0]["compute_s"] > 0
    assert h[1]["cluster"].startswith("in-process") and h[1]["workers"] == 1  # too small for a cluster
    assert h[2]["cluster"] is None and h[2]["compute_s"] == 0  # the latest computed nothing
    # where each run's time went: planning always, the cluster's start and the compute phase
    # when it computed, the tables and figures always
    assert set(h[0]["phases_s"]) == {"plan", "cluster_start", "compute", "tables", "figures"}
    assert h[0]["phases_s"]["compute"] == h[0]["compute_s"] and set(h[2]["phases_s"]) == {"plan", "tables", "figures"}
    assert man["done"] == 0 and man["cached"] == 3 and man["started"] == h[2]["started"]  # top level: the latest
    for e in h:
        assert {
            "started",
            "finished",
            "command",
            "study_hash",
            "done",
            "cached",
            "failed",
            "cluster",
            "compute_s",
        } <= set(e)
    capsys.readouterr()
    assert main(["history", "t-hist", "--results", str(res)]) == 0
    out = capsys.readouterr().out
    assert "3 invocation(s)" in out and out.count("\n       pipeline run ") == 3
    assert main(["show", "t-hist", "--results", str(res), "--studies", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "2 earlier invocation(s)" in out


def test_show_describes_the_study_as_run_and_what_the_file_would_add(tmp_path, capsys):
    study = _tr_study(tmp_path, "t-show")
    res = tmp_path / "res"
    assert main(["run", str(study), "--results", str(res), "--quiet", "--set", "transient.t_end=0.002"]) == 0
    capsys.readouterr()
    assert main(["show", "t-show", "--results", str(res), "--studies", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "transient.parquet: 3 runs" in out
    assert "init_x2" in out  # the swept parameter of each run
    assert f"{study} (with --set transient.t_end=0.002) is the study as run" in out  # the file as it was run
    study.write_text(study.read_text().replace("mu = 0.4", "mu = 0.41"))  # then edited
    assert main(["show", "t-show", "--results", str(res)]) == 0
    out = capsys.readouterr().out
    assert f"{study} differs from the study as run; running it would compute 3 transient runs" in out
    # a name that has no results: one line, exit 2
    assert main(["show", "nope", "--results", str(res), "--studies", str(tmp_path)]) == 2
    assert "no results of that name" in capsys.readouterr().err


def test_show_prints_the_lines_written_with_the_tables_and_rebuilds_them_when_stale(tmp_path, capsys, monkeypatch):
    from pipeline.store import TABLES, ResultStore

    study = _tr_study(tmp_path, "t-fast")
    res = tmp_path / "res"
    d = res / "t-fast"
    assert main(["run", str(study), "--results", str(res), "--quiet", "--set", "transient.t_end=0.002"]) == 0
    assert (d / "show.json").is_file()  # written with the tables
    capsys.readouterr()
    assert main(["show", "t-fast", "--results", str(res)]) == 0
    fast = capsys.readouterr().out
    assert "transient.parquet: 3 runs" in fast
    (d / "show.json").rename(tmp_path / "show.json")  # without it: rebuilt from the run store, the same text
    assert main(["show", "t-fast", "--results", str(res)]) == 0
    assert capsys.readouterr().out == fast
    (tmp_path / "show.json").rename(d / "show.json")
    # read in a fresh interpreter without the tables' modules
    code = (
        "import sys; from pipeline.cli import main; rc = main(['show', 't-fast', '--results', sys.argv[1]]); "
        "print(sorted(m for m in ('pandas', 'pyarrow', 'numba', 'scipy', 'dask') if m in sys.modules)); sys.exit(rc)"
    )
    p = subprocess.run([sys.executable, "-c", code, str(res)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.endswith("[]\n") and p.stdout[: -len("[]\n")] == fast, p.stdout + p.stderr
    store = ResultStore(res, "t-fast")
    assert store.show_text() is not None
    monkeypatch.setattr(squeal, "MODEL_VERSION", "another")  # another model version: not these lines
    assert store.show_text() is None
    monkeypatch.undo()
    # a table published since (a periodic publish writes none): stale, so rebuilt
    tabs = {t: store.read(t) for t in TABLES}
    store.publish({**tabs, "transient": tabs["transient"].head(1)})
    assert store.show_text() is None
    assert main(["show", "t-fast", "--results", str(res)]) == 0
    assert "transient.parquet: 3 runs" in capsys.readouterr().out  # the run store's three


def test_show_of_a_map_from_its_lines_is_the_text_rebuilt_from_the_run_store(tmp_path, capsys):
    # a map's table is written piece by piece (never held whole): its lines come from the
    # columns kept as it was written
    study = write_study(tmp_path, CEA_STUDY.replace('name = "t-cea"', 'name = "t-map"'), "map.toml")
    res = tmp_path / "res"
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["show", "t-map", "--results", str(res)]) == 0
    fast = capsys.readouterr().out
    assert "cea.parquet: 41 points, 164 rows; unstable at" in fast and "mu = 0.411009" in fast, fast
    (res / "t-map" / "show.json").unlink()
    assert main(["show", "t-map", "--results", str(res)]) == 0
    assert capsys.readouterr().out == fast


def test_narrowed_cea_sweep_has_no_stale_onsets(tmp_path, capsys):
    study = write_study(tmp_path, CEA_STUDY.replace('name = "t-cea"', 'name = "t-narrow"'), "narrow.toml")
    res = tmp_path / "res"
    d = res / "t-narrow"
    assert pipeline.run(str(study), results=str(res), progress=False).exit_code == 0
    on = pd.read_parquet(d / "onsets.parquet")
    assert len(on) == 1 and on["value"][0] == pytest.approx(0.411009, abs=1e-6) and on["line"][0] == 0
    narrow = ["--set", "sweep.mu={start=0.0, stop=0.3, num=16}"]
    assert main(["run", str(study), "--results", str(res), "--quiet", *narrow]) == 0
    assert not (d / "onsets.parquet").exists()
    cea = pd.read_parquet(d / "cea.parquet")
    assert cea["run_id"].nunique() == 16 and cea["mu"].max() == 0.3
    capsys.readouterr()
    assert main(["show", "t-narrow", "--results", str(res)]) == 0
    out = capsys.readouterr().out
    assert "onsets" not in out and "0.411" not in out
    # back to the full sweep: everything from the store, the onset again
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 0
    assert "0 done, 1 cached" in capsys.readouterr().err
    assert len(pd.read_parquet(d / "onsets.parquet")) == 1


def test_validate_fails_every_check_the_solver_makes(tmp_path, capsys):
    study = _tr_study(tmp_path, "t-val")
    for sets, key, limit in (
        (["transient.t_end=10", "transient.output_rate=1e7"], "transient.output_rate", "at most 5e+06 Hz"),
        (["transient.max_events=0"], "transient.max_events", "an integer > 0"),
        (["transient.rtol=2"], "transient.rtol", "in [1e-16, 1)"),
        (["sweep.t_end=[0.1, 5000]"], "transient.output_rate", "t_end = 5000"),
    ):
        args = ["validate", str(study)] + [x for s in sets for x in ("--set", s)]
        assert main(args) == 2, sets
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and f"{key}:" in err and limit in err, err
    # max_events is a key, and the message that advises it names it
    assert main(["validate", str(study), "--set", "transient.max_events=10"]) == 0
    p = squeal.preset("paper-fig7")
    res = squeal.simulate(
        p["params"].replace(k1=3e5),
        squeal.Stribeck(0.6, 0.3, 0.1),
        squeal.SolverOptions(t_end=0.3, regularization="switch", max_events=3),
        initial={"x1": 1e-3},
    )
    assert res.status == "too_many_events" and "transient.max_events" in res.message
    capsys.readouterr()


def test_validation_checks_only_what_the_study_runs(tmp_path, capsys):
    """A zip sweep pairs mu_s with mu_k: only the pairs are checked, not their product."""
    text = """
    [study]
    name = "t-zip"
    analyses = ["cea"]
    [model]
    preset = "paper-cea"
    friction = "stribeck"
    [sweep]
    mode = "zip"
    mu_s = [0.2198, 0.5, 0.7]
    mu_k = [0.2, 0.3373, 0.4]
    """
    p = write_study(tmp_path, text, "zip.toml")
    assert main(["validate", str(p)]) == 0
    assert "3 CEA points" in capsys.readouterr().out
    bad = write_study(tmp_path, text.replace("mu_k = [0.2, 0.3373, 0.4]", "mu_k = [0.3, 0.3373, 0.4]"), "bad.toml")
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "sweep.mu_s" in err and "mu_s = 0.2198" in err and "mu_k = 0.3" in err


def test_run_id_holds_what_changes_a_result():
    st = S.validate(__import__("tomllib").loads(TRANSIENT_STUDY), "t.toml")
    sw = lambda **kw: (
        S.transient_run(
            "coulomb", S.transient_runs(st)[0].model, squeal.TransientSpec(**{"regularization": "switch", **kw})
        ).run_id
    )
    assert sw(epsilon=1e3) == sw(epsilon=1e5)  # no effect with exact stick-slip
    th = lambda **kw: S.transient_run("coulomb", S.transient_runs(st)[0].model, squeal.TransientSpec(**kw)).run_id
    assert th(epsilon=1e3) != th(epsilon=1e5)
    assert th(initial={"x2": 0.0}) == th() != th(initial={"x2": 1e-9})
    assert th(max_events=10) != th()


def test_hints_can_be_followed(tmp_path, capsys):
    study = _tr_study(tmp_path, "t-hint")
    # a bad --set on a study given by name names the key, not "no such study file"
    assert main(["validate", "t-hint", "--studies", str(tmp_path), "--set", "transient.t_endd=1"]) == 2
    err = capsys.readouterr().err
    assert "transient.t_endd: unknown key" in err and "no such study" not in err
    # the resume command reproduces every --set and --results (and drops --force), with the
    # study file's path, so that it runs from anywhere the file is found
    st = load_study(study, ["model.mu=0.3", "transient.t_end=0.2"])
    cmd = run_command(st, "out", Cluster(workers=1))
    assert shlex.split(cmd) == [
        "pipeline",
        "run",
        str(study),
        "--set",
        "model.mu=0.3",
        "--set",
        "transient.t_end=0.2",
        "--results",
        "out",
        "--workers",
        "1",
    ]
    b = build_parser().parse_args(shlex.split(cmd)[1:])
    assert (b.set, b.results, b.force) == (["model.mu=0.3", "transient.t_end=0.2"], "out", False)
    assert load_study(b.study, b.set).resolved_toml() == st.resolved_toml()


@pytest.mark.slow
def test_unreachable_scheduler_is_one_line_exit_3_nothing_written(tmp_path, capsys, monkeypatch):
    """One attempt to connect, with a bounded timeout (not a wait measured in seconds here)."""
    import dask.distributed

    real, tries = dask.distributed.Client, []

    def client(address, timeout=None, **kw):
        tries.append(timeout)
        return real(address, timeout=timeout, **kw)

    monkeypatch.setattr(dask.distributed, "Client", client)
    study = _tr_study(tmp_path, "t-sched")
    res = tmp_path / "res"
    code = main(["run", str(study), "--results", str(res), "--scheduler", "tcp://127.0.0.1:1", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 3
    assert err.splitlines()[-1].startswith("error: --scheduler tcp://127.0.0.1:1: cannot reach"), err
    assert "Traceback" not in err
    assert not res.exists()
    assert tries == ["10.0s"], tries


@pytest.mark.slow
def test_cached_failures_are_counted_and_a_folder_run_summarises(tmp_path, capsys):
    folder = tmp_path / "many"
    folder.mkdir()
    fail = (
        TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "t-f1"')
        .replace("initial = { x2 = [5e-6, 3e-5, 4.6e-5] }", "t_end = [0.0005, 0.01]")
        .replace("t_end = 0.01\n", "max_steps = 400\ninitial = { x2 = 4.6e-5 }\n")
    )
    write_study(folder, fail, "a.toml")
    write_study(folder, CEA_STUDY.replace('name = "t-cea"', 'name = "t-f2"'), "b.toml")
    res = tmp_path / "res"
    assert main(["run", str(folder), "--results", str(res), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "t-f1" in err.splitlines()[-3] and "1 failed" in err.splitlines()[-3]
    assert "t-f2" in err.splitlines()[-2]
    assert err.splitlines()[-1] == "2 of 2 studies run; 1 all ok, 1 with failed runs"
    assert main(["run", str(folder), "--results", str(res), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "0 done, 2 cached (1 of them failed), 0 failed" in err


def test_every_numeric_column_has_a_unit(ran_studies):
    for study in ("t-cea", "t-tr"):
        for t in ("cea", "onsets", "transient", "events"):
            p = ran_studies["results"] / study / f"{t}.parquet"
            if not p.exists():
                continue
            schema = pq.read_schema(p)
            units = json.loads(schema.metadata[b"units"])
            df = pd.read_parquet(p)
            numeric = [c for c in df.columns if pd.api.types.is_numeric_dtype(df[c]) and df[c].dtype != bool]
            missing = [c for c in numeric if c not in units]
            assert not missing, (study, t, missing)


def test_onsets_are_zero_crossings_not_threshold_crossings():
    """Stribeck over v0 (0.1..20, log) and gamma 0..1: the largest real part falls towards 0
    but never reaches it, so there is no onset; the Fig. 4 onset is still found."""
    p = squeal.preset("paper-cea")["params"]
    v0 = np.geomspace(0.1, 20.0, 100)
    for g in np.linspace(0.0, 1.0, 11):
        r = squeal.cea(p.replace(v0=v0), squeal.Stribeck(0.6, 0.3, g))
        assert np.all(r.max_real > 0)  # the fact the rule rests on: never at or below 0
        found = squeal.onsets(lambda v, g=g: (p.replace(v0=v), squeal.Stribeck(0.6, 0.3, g)), v0)
        assert found == [], (g, found)
    f4 = squeal.onsets(lambda m: (p, squeal.Coulomb(m)), np.linspace(0, 0.8, 81))
    assert len(f4) == 1 and f4[0].value == pytest.approx(0.411009, abs=1e-6)
    # with damping the branch really crosses 0: an onset where the real part changes sign
    pd_ = p.replace(c1=500.0, c2=500.0, c3=500.0, c_r=1.0)  # every mode damped
    f = squeal.onsets(lambda m: (pd_, squeal.Coulomb(m)), np.linspace(0, 0.8, 41))
    assert len(f) == 1
    lo, hi = squeal.cea(pd_, squeal.Coulomb(f[0].value - 1e-6)), squeal.cea(pd_, squeal.Coulomb(f[0].value + 1e-6))
    assert lo.max_real < 0 < hi.max_real


@pytest.mark.parametrize("where", [pytest.param("cluster", marks=pytest.mark.cluster), "in-process"])
def test_interrupt_prints_a_resume_command_that_plans_the_same_study(tmp_path, where):
    text = (
        TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "t-int"')
        .replace("initial = { x2 = [5e-6, 3e-5, 4.6e-5] }", "initial = { x2 = [1e-6, 2e-6, 3e-6, 4e-6, 5e-6, 6e-6] }")
        .replace("t_end = 0.01", "t_end = 2.0")
    )  # long enough that the 6 runs are batched into several tasks
    study = write_study(tmp_path, text, "int.toml")
    res = tmp_path / "res"
    args = ["run", str(study), "--results", str(res), "--workers", "1", "--set", "transient.rtol=1e-7"]
    # the same plan on the embedded cluster, or (a limit above its estimate) in the client process
    env = {**os.environ, "PIPELINE_IN_PROCESS_MAX_S": "0" if where == "cluster" else "1000"}
    p = subprocess.Popen(
        [sys.executable, "-m", "pipeline", *args],
        start_new_session=True,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    parts = res / ".runs" / "parts" / "transient"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and not (parts.exists() and list(parts.glob("*.arrow"))):
        assert p.poll() is None, p.stderr.read()
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGINT)  # as Ctrl-C does: the client and its workers
    err = p.communicate(timeout=120)[1]
    assert p.returncode == 130, err
    hint = err.strip().splitlines()[-1].strip()
    from pipeline.cli import build_parser

    parsed = lambda argv: {k: v for k, v in vars(build_parser().parse_args(argv)).items() if k != "fn"}
    assert shlex.split(hint)[0] == "pipeline" and parsed(shlex.split(hint)[1:]) == parsed(args)
    man = json.loads((res / "t-int" / "manifest.json").read_text())
    assert man["state"] == "interrupted"
    assert man["cluster"].startswith("in-process") == (where == "in-process")
    assert len(err.strip().splitlines()) < 12, err  # no worker tracebacks


def _readme_columns(table: str) -> set[str]:
    """The column names the documentation's result tables page describes for `table`
    (docs/tables.toml, from which docs/reference/tables.md is generated), the shared ones and
    the {dof} and {state} patterns expanded."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "docs"))
    try:
        import gen_pages
    finally:
        sys.path.pop(0)
    return gen_pages.documented_columns(table)


def test_readme_lists_every_column_of_every_table(ran_studies):
    """The documentation's table schemas name each column the files hold."""
    for study, tables in (("t-cea", ("cea", "onsets")), ("t-tr", ("transient", "events"))):
        for t in tables:
            listed = _readme_columns(t)
            cols = pq.read_schema(ran_studies["results"] / study / f"{t}.parquet").names
            missing = [
                c for c in cols if c not in listed and not any(p.endswith("*") and c.startswith(p[:-1]) for p in listed)
            ]
            assert not missing, (t, missing)


def test_list_names_each_study_and_its_state(tmp_path, capsys):
    studies, res = tmp_path / "studies", tmp_path / "res"
    studies.mkdir()
    small = CEA_STUDY.replace("num = 41", "num = 5")
    ran = write_study(studies, small.replace('name = "t-cea"', 'name = "t-ran"'), "ran.toml")
    write_study(studies, small.replace('name = "t-cea"', 'name = "t-new"'), "new.toml")
    write_study(studies, small.replace('friction = "coulomb"', 'friction = "glue"'), "bad.toml")
    gone = write_study(tmp_path, small.replace('name = "t-cea"', 'name = "t-gone"'), "gone.toml")
    for p in (ran, gone):
        assert main(["run", str(p), "--results", str(res), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["list", "--studies", str(studies), "--results", str(res)]) == 0
    lines = {
        ln.split()[1] if not ln.startswith("(") else ln.split()[3]: ln
        for ln in capsys.readouterr().out.splitlines()
        if "INVALID" not in ln
    }
    assert "finished" in lines["t-ran"] and "1 done, 0 cached, 0 failed" in lines["t-ran"], lines
    assert lines["t-new"].rstrip().endswith("not run") and str(studies / "new.toml") in lines["t-new"]
    # a results folder whose study file is elsewhere; its CEA chunk is t-ran's (the same points)
    assert lines["t-gone"].startswith("(no study file)") and "0 done, 1 cached" in lines["t-gone"]
    assert main(["list", "--studies", str(studies), "--results", str(res)]) == 0
    assert "bad.toml" in capsys.readouterr().out.split("INVALID")[0].splitlines()[-1]


def test_zip_sweep_runs_the_pairs_only(tmp_path, capsys):
    text = """
    [study]
    name = "t-zip-run"
    analyses = ["cea"]
    [model]
    preset = "paper-cea"
    friction = "stribeck"
    [sweep]
    mode = "zip"
    mu_s = [0.5, 0.6, 0.7]
    mu_k = [0.3, 0.35, 0.4]
    """
    p = write_study(tmp_path, text, "zip.toml")
    assert pipeline.run(str(p), results=str(tmp_path / "res"), progress=False).exit_code == 0
    cea = pd.read_parquet(tmp_path / "res" / "t-zip-run" / "cea.parquet")
    pts = cea.groupby("run_id")[["mu_s", "mu_k"]].first().sort_values("mu_s")
    assert [tuple(r) for r in pts.to_numpy()] == [(0.5, 0.3), (0.6, 0.35), (0.7, 0.4)]
