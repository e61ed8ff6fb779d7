"""The pipeline end to end on real Dask clusters; tables and recordings checked against squeal."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from conftest import TRANSIENT_STUDY, wait_for_cluster, write_study

import squeal
from pipeline import study as S
from pipeline.cli import main
from pipeline.compute.plan import batch_runs, make_plan
from pipeline.report.viewer import rerun_binary
from pipeline.store import RECORDING_FORMAT, ResultStore

PARAMS = list(squeal.NAMES) + ["mu", "mu_s", "mu_k", "gamma"]


@pytest.mark.cluster
def test_cea_tables_match_squeal(ran_studies):
    assert ran_studies["codes"] == [0, 0]
    d = ran_studies["results"] / "t-cea"
    cea = pd.read_parquet(d / "cea.parquet")
    assert len(cea) == 41 * 4 and cea["run_id"].nunique() == 41
    for c in PARAMS:
        assert cea[c].dtype == np.float64
    assert cea["mu_s"].isna().all() and (cea["friction"] == "coulomb").all()
    cea = cea.sort_values(["mu", "mode"])
    p = squeal.preset("paper-cea")["params"]
    direct = squeal.cea(p, squeal.Coulomb(np.linspace(0, 0.8, 41)))
    np.testing.assert_allclose(cea["real"].to_numpy().reshape(41, 4), direct.real, atol=1e-6)
    np.testing.assert_allclose(cea["frequency_hz"].to_numpy().reshape(41, 4), direct.frequency_hz, rtol=1e-12)
    np.testing.assert_array_equal(cea["unstable"].to_numpy().reshape(41, 4), direct.unstable)
    on = pd.read_parquet(d / "onsets.parquet")
    assert len(on) == 1 and on["axis"][0] == "mu" and on["direction"][0] == "destabilising"
    assert on["value"][0] == pytest.approx(0.411009, abs=1e-6) and on["mu"][0] == on["value"][0]
    units = json.loads(__import__("pyarrow.parquet", fromlist=["x"]).read_schema(d / "cea.parquet").metadata[b"units"])
    assert units["k1"] == "N/m" and units["real"] == "1/s" and units["frequency_hz"] == "Hz"
    man = json.loads((d / "manifest.json").read_text())
    assert man["state"] == "finished" and man["runs"]["done"] == 1 and man["packages"]["numba"]
    assert "LocalCluster(2 workers)" == man["cluster"] and man["workers"] == 2


def test_transient_tables_match_squeal(ran_studies):
    d = ran_studies["results"] / "t-tr"
    tr = pd.read_parquet(d / "transient.parquet")
    ev = pd.read_parquet(d / "events.parquet")
    assert len(tr) == 3 and (tr["status"] == "ok").all()
    st = S.load_study(ran_studies["transient"])
    for run in S.transient_runs(st):
        row = tr[tr["run_id"] == run.run_id].iloc[0]
        p = squeal.Params.of(run.model)
        res = squeal.simulate(
            p,
            squeal.Coulomb(0.4),
            squeal.SolverOptions(t_end=0.01, output_rate=20000, rtol=1e-8),
            initial=run.spec.initial,
        )
        assert row["init_x2"] == run.spec.initial["x2"]
        assert row["n_separations"] == np.sum(res.events.kind == "separation")
        assert row["steps"] == res.steps
        mine = ev[ev["run_id"] == run.run_id].sort_values("index")
        np.testing.assert_array_equal(mine["kind"].to_numpy(), res.events.kind)
        np.testing.assert_allclose(mine["t"].to_numpy(), res.events.t, rtol=0, atol=1e-15)
        d_eq = squeal.diagnose(res, lyapunov=False)
        assert row["rms_x2"] == pytest.approx(d_eq.rms["x2"], rel=1e-12)
        assert row["recording"] == f"recordings/{run.run_id}.rrd"
        assert (d / row["recording"]).exists()
    # the largest offset starts separated (3x the static compression), the smallest does not
    by = tr.set_index("init_x2")
    assert by.loc[4.6e-5, "n_separations"] > 0 and by.loc[5e-6, "n_separations"] == 0


def test_rerun_skips_everything_and_adds_no_rows(ran_studies, capsys):
    d = ran_studies["results"]
    before = {t: len(pd.read_parquet(d / "t-tr" / f"{t}.parquet")) for t in ("transient", "events")}
    mtimes = {p: p.stat().st_mtime_ns for p in (d / "t-tr" / "recordings").glob("*.rrd")}
    code = main(["run", str(ran_studies["transient"]), "--results", str(d), "--quiet"])
    err = capsys.readouterr().err
    assert code == 0 and "0 done, 3 cached (0 of them failed), 0 failed" in err
    after = {t: len(pd.read_parquet(d / "t-tr" / f"{t}.parquet")) for t in ("transient", "events")}
    assert after == before
    assert mtimes == {p: p.stat().st_mtime_ns for p in (d / "t-tr" / "recordings").glob("*.rrd")}
    # the plan says so too
    assert main(["run", str(ran_studies["transient"]), "--results", str(d), "--dry-run"]) == 0
    assert "3 cached (0 of them failed), 0 missing" in capsys.readouterr().out


def rrd(*args):
    return subprocess.run(
        [rerun_binary(), "rrd", *map(str, args)],
        capture_output=True,
        text=True,
        env={**os.environ, "CI": "1"},
        timeout=60,
    )


@pytest.mark.cluster
def test_recordings_verify_and_hold_the_run(ran_studies):
    import rerun as rr

    d = ran_studies["results"] / "t-tr"
    files = sorted((d / "recordings").glob("*.rrd"))
    assert len(files) == 3
    v = rrd("verify", *files, d / "study.rrd")
    assert v.returncode == 0 and "4 files verified without error" in (v.stdout + v.stderr)
    tr = pd.read_parquet(d / "transient.parquet")
    st = S.load_study(ran_studies["transient"])
    run = S.transient_runs(st)[2]
    with rr.server.Server(host="127.0.0.1", datasets={"t": [str(d / "recordings" / f"{run.run_id}.rrd")]}) as srv:
        ds = srv.client().get_dataset("t")
        assert ds.segment_ids() == [run.run_id]
        df = ds.filter_contents(["/series/**", "/state/**"]).reader(index="time").to_pandas()
        seg = ds.segment_table().to_pandas()
    # the eight series share one entity (one row id and time per sample): a struct with one
    # float32 field per series
    col = df["/series:squeal:samples"].dropna()
    assert list(col.iloc[0][0]) == [*squeal.DOFS, *squeal.DERIVED_NAMES]
    p = squeal.Params.of(run.model)
    res = squeal.simulate(
        p, squeal.Coulomb(0.4), squeal.SolverOptions(t_end=0.01, output_rate=20000, rtol=1e-8), initial=run.spec.initial
    )
    df = df.sort_values("time")
    # every sample at the solver's time; rows of the state lanes alone (at events) hold no samples
    series = df.dropna(subset=["/series:squeal:samples"])
    np.testing.assert_array_equal(
        series["time"].to_numpy().astype("timedelta64[ns]").astype(np.int64), np.round(res.t * 1e9).astype(np.int64)
    )
    # each value is the solver's, rounded to float32: exactly, not within a tolerance
    rows = [v[0] for v in series["/series:squeal:samples"]]
    for q in (*squeal.DOFS, *squeal.DERIVED_NAMES):
        got = np.array([r[q] for r in rows], np.float32)
        np.testing.assert_array_equal(got, res[q].astype(np.float32), err_msg=q)
    # the contact lane: the state from t = 0, a change at each contact event
    ic = df.dropna(subset=["/state/contact:StateChange:state"])
    c_ev = np.isin(res.events.kind, ["separation", "recontact"])
    assert c_ev.sum() > 0  # the largest offset starts separated
    np.testing.assert_allclose(ic["time"].dt.total_seconds().to_numpy(), np.r_[0.0, res.events.t[c_ev]], atol=1e-9)
    states = np.array([v[0] for v in ic["/state/contact:StateChange:state"]])
    np.testing.assert_array_equal(states[1:], np.where(res.events.kind[c_ev] == "recontact", "contact", "separated"))
    assert states[0] == ("contact" if res.contact[0] else "separated")
    # properties lead back to the Parquet row
    assert seg["property:params:run_id"][0][0] == run.run_id
    assert seg["property:params:k2"][0][0] == run.model["k2"]
    assert seg["property:params:motion"][0][0] == tr.set_index("run_id").loc[run.run_id, "motion"]
    # events and spectra are in the recording
    printed = rrd("print", d / "recordings" / f"{run.run_id}.rrd").stdout
    for path in ("/state/contact", "/state/friction", "/spectrum/x1", "/phase/x1"):
        assert path in printed


@pytest.mark.cluster
def test_recordings_of_a_served_study_read_back_whole(ran_studies):
    """All columns of all recordings in one dataframe, without a content filter: no column
    type pandas cannot convert (a bar chart's dense union), no large static payload that
    the read would repeat in every row (the 2D plots are logged once, at t = 0)."""
    import rerun as rr

    d = ran_studies["results"] / "t-tr"
    st = S.load_study(ran_studies["transient"])
    runs = S.transient_runs(st)
    with rr.server.Server(
        host="127.0.0.1", datasets={"t": [str(d / "recordings" / f"{r.run_id}.rrd") for r in runs]}
    ) as srv:
        client = srv.client()  # held: the reader's query runs inside the client
        ds = client.get_dataset("t")
        df = ds.reader(index="time").to_pandas()
    assert sorted(df["rerun_segment_id"].unique()) == sorted(r.run_id for r in runs)
    for col in (
        "/series:squeal:samples",
        "/state/contact:TextLog:text",  # the events: in the rows of the lane they change
        "/state/contact:StateChange:state",
        "/spectrum/x1:LineStrips2D:strips",
        "/phase/x1:LineStrips2D:strips",
    ):
        assert col in df.columns, col
    for r in runs:
        mine = df[df["rerun_segment_id"] == r.run_id]
        assert mine["/series:squeal:samples"].notna().sum() == round(r.spec.t_end * r.spec.output_rate) + 1
        for col in ("/spectrum/x1:LineStrips2D:strips", "/phase/x1:LineStrips2D:strips"):
            plotted = mine[mine[col].notna()]
            assert len(plotted) == 1 and plotted["time"].iloc[0] == pd.Timedelta(0), col
            assert len(plotted[col].iloc[0][0]) > 10  # a curve, not an empty strip
        # each plot is one entity: its strips (the curve, then the frame) and its points (the
        # legend, the ticks, the axis labels), each with its own colour and radius
        from pipeline.report.recording import AXIS_COLOR, COLORS

        for entity, legend, labels in (
            ("/spectrum/x1", "x1 amplitude", ["frequency [Hz]", "amplitude of x1 [m]"]),
            ("/spectrum/x2", "x2 amplitude", ["frequency [Hz]", "amplitude of x2 [m]"]),
            ("/phase/x1", "x1", ["x1 - x1* [um]"]),
        ):
            row = mine[mine[f"{entity}:LineStrips2D:strips"].notna()].iloc[0]
            colors = [int(c) for c in row[f"{entity}:LineStrips2D:colors"]]
            radii = [float(r) for r in row[f"{entity}:LineStrips2D:radii"]]
            assert (colors[0], radii[0], colors[-1], radii[-1]) == (COLORS[0], 1.5, AXIS_COLOR, float(np.float32(0.8)))
            assert len(colors) == len(radii) == len(row[f"{entity}:LineStrips2D:strips"])
            texts = list(row[f"{entity}:Points2D:labels"])
            pc = [int(c) for c in row[f"{entity}:Points2D:colors"]]
            pr = [float(r) for r in row[f"{entity}:Points2D:radii"]]
            assert (texts[0], pc[0], pr[0]) == (legend, COLORS[0], 3.0)
            assert texts[-2:][: len(labels)] == labels and (pc[-1], pr[-1]) == (AXIS_COLOR, 0.5)
            assert len(texts) == len(pc) == len(pr) == len(row[f"{entity}:Points2D:positions"])


def test_study_recording_has_root_loci(ran_studies):
    d = ran_studies["results"] / "t-cea"
    printed = rrd("print", d / "study.rrd").stdout
    assert "/figures/root-locus" in printed


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def _start_scheduler(port: int) -> subprocess.Popen:
    """`dask scheduler` on 127.0.0.1:port in its own session (_stop ends it by its process group)."""
    return subprocess.Popen(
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
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


@pytest.mark.cluster
def test_external_scheduler_and_workers(tmp_path):
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = []
    try:
        procs.append(_start_scheduler(port))
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "distributed.cli.dask_worker",
                        addr,
                        "--nthreads",
                        "1",
                        "--host",
                        "127.0.0.1",
                        "--no-dashboard",
                    ],
                    start_new_session=True,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        study = write_study(tmp_path, TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "t-ext"'), "ext.toml")
        wait_for_cluster(addr, 2)
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "pipeline",
                "run",
                str(study),
                "--scheduler",
                addr,
                "--results",
                str(tmp_path / "res"),
                "--quiet",
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, r.stderr
        tr = pd.read_parquet(tmp_path / "res" / "t-ext" / "transient.parquet")
        assert len(tr) == 3 and (tr["status"] == "ok").all()
        man = json.loads((tmp_path / "res" / "t-ext" / "manifest.json").read_text())
        assert man["cluster"] == addr and man["workers"] == 2
    finally:
        _stop(procs)


@pytest.mark.cluster
def test_resume_after_kill_loses_nothing(tmp_path):
    text = (
        TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "t-kill"')
        .replace(
            "initial = { x2 = [5e-6, 3e-5, 4.6e-5] }",
            "initial = { x2 = [1e-6, 2e-6, 3e-6, 4e-6, 5e-6, 6e-6, 7e-6, 8e-6] }",
        )
        .replace("t_end = 0.01", "t_end = 1.0")
    )
    study = write_study(tmp_path, text, "kill.toml")
    # runs of 1 s are batched 2 to a task: the kill comes after 2 of the 4 tasks
    assert [len(b.runs) for b in make_plan(S.load_study(study), ResultStore(tmp_path / "x", "t-kill")).batches] == [
        2
    ] * 4
    res = tmp_path / "res"
    out = tmp_path / "res" / "t-kill"
    journal = res / ".runs" / "parts" / "transient"
    p = subprocess.Popen(
        [sys.executable, "-m", "pipeline", "run", str(study), "--results", str(res), "--workers", "1", "--quiet"],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            parts = list(journal.glob("*.arrow")) if journal.exists() else []
            if len(parts) >= 2:
                break
            if p.poll() is not None:
                pytest.fail("pipeline run finished before it could be killed")
            time.sleep(0.05)
        os.killpg(p.pid, signal.SIGKILL)  # the client and its LocalCluster, no chance to clean up
        p.wait()
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    finished = pd.concat([pd.read_feather(f) for f in journal.glob("*.arrow")])
    assert 2 <= len(finished) < 8
    rec_mtimes = {r: (res / ".runs" / "recordings" / f"{r}.rrd").stat().st_mtime_ns for r in finished["run_id"]}
    r = subprocess.run(
        [sys.executable, "-m", "pipeline", "run", str(study), "--results", str(res), "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert f"{8 - len(finished)} done, {len(finished)} cached (0 of them failed), 0 failed" in r.stderr
    tr = pd.read_parquet(out / "transient.parquet")
    ev = pd.read_parquet(out / "events.parquet")
    assert len(tr) == 8 and tr["run_id"].is_unique
    assert not ev.duplicated(["run_id", "index"]).any()
    # the runs finished before the kill were kept, not recomputed
    for rid, m in rec_mtimes.items():
        assert (out / "recordings" / f"{rid}.rrd").stat().st_mtime_ns == m
        assert tr.set_index("run_id").loc[rid, "wall_s"] == finished.set_index("run_id").loc[rid, "wall_s"]
    assert not list(journal.glob("*.arrow"))  # the journal is merged


def test_failed_run_is_recorded_and_study_goes_on(tmp_path, capsys):
    text = (
        TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "t-fail"')
        .replace("initial = { x2 = [5e-6, 3e-5, 4.6e-5] }", "t_end = [0.0005, 0.01]")
        .replace("t_end = 0.01\n", "max_steps = 400\ninitial = { x2 = 4.6e-5 }\n")
    )
    study = write_study(tmp_path, text, "fail.toml")
    # both runs are short: one task computes them, and the failed one is still its own row
    assert len(make_plan(S.load_study(study), ResultStore(tmp_path / "x", "t-fail")).batches) == 1
    code = main(["run", str(study), "--results", str(tmp_path / "res"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    assert "FAILED run" in err and "max_steps" in err and "1 done" in err
    tr = pd.read_parquet(tmp_path / "res" / "t-fail" / "transient.parquet").set_index("t_end")
    assert tr.loc[0.0005, "status"] == "ok"
    assert tr.loc[0.01, "status"] == "max_steps" and "max_steps" in tr.loc[0.01, "message"]
    # a numerical failure is a result: it is cached, and the study still exits 1
    assert main(["run", str(study), "--results", str(tmp_path / "res"), "--quiet"]) == 1
    assert "0 done, 2 cached" in capsys.readouterr().err


@pytest.mark.cluster
def test_serve_offers_the_recordings_as_one_dataset(ran_studies):
    import rerun as rr

    d = ran_studies["results"]
    port = _free_port()
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pipeline",
            "serve",
            str(ran_studies["transient"]),
            "--results",
            str(d),
            "--port",
            str(port),
        ],
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "CI": "1"},
    )
    try:
        line = p.stdout.readline()
        assert f"127.0.0.1:{port}" in line and "3 recordings" in line
        client = rr.catalog.CatalogClient(f"rerun+http://127.0.0.1:{port}")
        ds = client.get_dataset("t-tr")
        st = S.load_study(ran_studies["transient"])
        assert sorted(ds.segment_ids()) == sorted(r.run_id for r in S.transient_runs(st))
        # the study's blueprint file is the dataset's default blueprint (the recordings hold none)
        assert ds.default_blueprint() is not None and len(ds.blueprints()) == 1
    finally:
        _stop([p])


def _runs(n, t_end):
    text = TRANSIENT_STUDY.replace(
        "initial = { x2 = [5e-6, 3e-5, 4.6e-5] }",
        "initial = { x2 = [" + ", ".join(f"{1e-7 * (k + 1)}" for k in range(n)) + "] }",
    )
    return S.transient_runs(S.validate(__import__("tomllib").loads(text.replace("t_end = 0.01", f"t_end = {t_end}"))))


def test_plan_batches_short_runs_by_their_estimated_cost():
    from pipeline.compute import plan as P

    short = _runs(2000, 0.01)
    b = batch_runs(short, True)
    # every run once, in plan order, in tasks of about BATCH_TARGET_S estimated seconds
    assert [r.run_id for x in b for r in x.runs] == [r.run_id for r in short]
    per_task = P.BATCH_TARGET_S // P.run_cost_s(short[0], recorded=True)
    assert all(len(x.runs) == per_task for x in b[:-1]) and 0 < len(b[-1].runs) <= per_task
    assert len(b) == -(-2000 // per_task) and len(b) <= 200  # not 2000 tasks
    # a run that alone costs more than the target is a task of its own
    long = _runs(32, 4.0)
    assert P.run_cost_s(long[0]) > P.BATCH_TARGET_S
    assert [len(x.runs) for x in batch_runs(long, True)] == [1] * 32
    # a run's recording and its Lyapunov exponent are part of its cost: without them, more to a task
    assert P.run_cost_s(short[0], recorded=False) < P.run_cost_s(short[0])
    assert len(batch_runs(short, "none")[0].runs) > per_task
    # keys are content hashes of the runs (and whether they record): stable, and a batch with
    # other runs (one cached since, say) is another task
    assert [x.key for x in batch_runs(short, True)] == [x.key for x in b]
    assert batch_runs(short[1:], True)[0].key != b[0].key
    assert batch_runs(short, False)[0].key != b[0].key
    assert len({x.key for x in b}) == len(b)


def test_a_folder_hands_a_run_over_only_to_a_task_keeping_its_recording(tmp_path):
    """A folder run's later study leaves a missing run to an earlier study's task only when
    that task keeps every recording the later study needs: its batches made again without
    the runs handed over (the rest in order), the runs still missing ones of its plan."""
    import tomllib

    from pipeline import run_folder as F

    def plan(name, x2, recordings):
        text = TRANSIENT_STUDY.replace('name = "t-tr"', f'name = "{name}"').replace(
            "initial = { x2 = [5e-6, 3e-5, 4.6e-5] }", f"initial = {{ x2 = {x2} }}"
        )
        st = S.validate(tomllib.loads(text + f"[output]\nrecordings = {recordings}\n"))
        return make_plan(st, ResultStore(tmp_path / "res", name), batch_s=1e-6)  # a task a run

    first = plan("t-a", [1e-6, 2e-6, 3e-6], '"all"')
    owners = {r.run_id: (b.key, b.policy, False) for b in first.batches for r in b.runs}
    later = plan("t-b", [4e-6, 2e-6, 3e-6, 5e-6], '"all"')
    deps = F._hand_over(later, owners)
    ids = [r.run_id for r in later.runs]
    assert {k: [r.run_id for r in v] for k, v in deps.items()} == {owners[i][0]: [i] for i in ids[1:3]}
    assert [r.run_id for b in later.batches for r in b.runs] == [ids[0], ids[3]]
    assert later.elsewhere == set(ids[1:3]) and len(later.todo_runs) == 4
    # a later study that records its runs is not served by a task that keeps none (or keeps
    # only the first max_recordings); one that keeps none is served by either
    for policy, capped, want, served in [
        ("none", False, '"all"', False),
        ("all", True, '"all"', False),
        ("notable", False, '"notable"', True),
        ("notable", False, '"failed"', False),
        ("none", True, '"none"', True),
    ]:
        later = plan("t-b", [4e-6, 2e-6], want)
        own = {i: (k, policy, capped) for i, (k, _, _) in owners.items()}
        assert bool(F._hand_over(later, own)) == served, (policy, capped, want)
        assert len(later.batches) == 2 - served


def test_the_estimate_counts_what_a_study_computes_and_its_longest_task(tmp_path):
    """The dry-run estimate (which also decides whether a plan runs in the client): the
    Lyapunov exponent, recordings and onset searches cost their share, and the work of one
    task is never shared between workers."""
    from pipeline.compute import plan as P

    def plan(text, name):
        st = S.load_study(write_study(tmp_path, text, name))
        return make_plan(st, ResultStore(tmp_path / "results", st.name))

    runs = dict(lyapunov=TRANSIENT_STUDY, none=TRANSIENT_STUDY.replace("lyapunov = true", "lyapunov = false"))
    runs["long"] = runs["lyapunov"].replace("t_end = 0.01", "t_end = 4.0")
    est = {k: plan(t + "[output]\nrecordings = false\n", f"{k}.toml").estimate_s(1) for k, t in runs.items()}
    rec = plan(TRANSIENT_STUDY, "rec.toml").estimate_s(1)
    # three runs of 0.01 s in one task: the exponent and the recordings add their measured costs
    assert est["lyapunov"] - est["none"] == pytest.approx(3 * 0.01 * P.LYAPUNOV_S_PER_SIM_S)
    assert rec - est["lyapunov"] == pytest.approx(3 * (P.RECORDING_S + 0.01 * P.RECORDING_S_PER_SIM_S))
    # three 4-s runs are three tasks: two workers take two rounds, not half the work
    long = plan(runs["long"] + "[output]\nrecordings = false\n", "long.toml")
    assert len(long.batches) == 3 and long.estimate_s(2) == pytest.approx(2 / 3 * est["long"])
    assert long.estimate_s(8) == pytest.approx(est["long"] / 3)  # more workers than tasks: the longest
    # a map with onsets: each line's onset search counted, and lines split into tasks of about
    # ONSET_TASK_S so that the workers share them
    cea = "[study]\nname = 'm'\nanalyses = ['cea']\n[model]\npreset = 'paper-cea'\nfriction = 'coulomb'\n"
    cea += "[sweep]\nk2 = { start = 1e6, stop = 1e8, num = 400 }\nmu = { start = 0.0, stop = 0.8, num = 20 }\n"
    with_on, without = plan(cea, "on.toml"), plan(cea + "[cea]\nonsets = false\n", "off.toml")
    assert with_on.estimate_s(1) - without.estimate_s(1) == pytest.approx(
        400 * (P.ONSET_S_PER_LINE + P.ONSET_S_PER_ROOT)
    )
    per_task = int(P.ONSET_TASK_S / P.onset_line_s(20))
    assert [c.stop - c.start for c in with_on.chunks] == [20 * min(per_task, 400 - i) for i in range(0, 400, per_task)]
    assert len(without.chunks) == 1  # 8000 points within chunk_points


def test_a_dead_batch_fails_each_of_its_runs(tmp_path):
    from pipeline.compute import execute
    from pipeline.store import RunStore

    runs = RunStore(tmp_path)
    batch = batch_runs(_runs(3, 0.01), True)[0]
    counts = execute.Counts(total=3)
    execute._transient_done(runs, batch, None, "KilledWorker: lost", counts, execute.Progress(counts, quiet=True))
    tr = runs.read("transient")
    assert sorted(tr["run_id"]) == sorted(r.run_id for r in batch.runs)
    assert (tr["status"] == "error").all() and tr["message"].str.contains("KilledWorker").all()
    assert counts.failed == 3 and counts.done == 0


def test_a_cold_numba_cache_is_detected(tmp_path):
    # an empty cache folder is a fresh clone: nothing compiled; this one's cache is warm (the
    # session's studies ran)
    code = "import squeal; print(squeal.cache_is_cold())"
    cold = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)},
    )
    assert cold.stdout.strip() == "True", cold.stderr
    squeal.compile_solver()
    assert squeal.cache_is_cold() is False


def test_the_solver_is_compiled_in_the_client_only_when_the_cache_is_cold(monkeypatch, capsys):
    from pipeline import session as cli
    from squeal import warmup

    calls = []
    monkeypatch.setattr(warmup, "compile_kernel", calls.append)
    monkeypatch.setattr(warmup, "cold_kernels", lambda names=None: [])
    assert cli.compile_once() is False and not calls
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(
        warmup,
        "cold_kernels",
        lambda names=None: [k for k in names or warmup.KERNELS if k not in ("chaos", "monodromy")],
    )
    assert cli.compile_once() is True and calls == ["eigenvalues", "solver", "lyapunov"]
    err = capsys.readouterr().err.splitlines()
    assert cli.COMPILING in err[0]
    # a line per kernel, with its seconds, written as it compiles
    assert [line.split(" ...")[0].strip() for line in err[1:4]] == [warmup.KERNELS[k][0] for k in calls]
    assert all(line.rstrip().endswith("s CPU)") for line in err[1:4])


def test_a_study_compiles_only_the_kernels_it_calls(tmp_path):
    """A CEA study needs the eigenvalues only; a transient study the solver too, and the
    Lyapunov pair only when it computes Lyapunov exponents; an orbits study the variational
    flow."""
    from squeal import warmup

    assert warmup.kernels_for(("cea",)) == ["eigenvalues"]
    assert warmup.kernels_for(("cea", "transient"), lyapunov=False) == ["eigenvalues", "solver", "chaos"]
    assert warmup.kernels_for(("transient",)) == ["eigenvalues", "solver", "lyapunov", "chaos"]
    assert warmup.kernels_for(("orbits",)) == ["eigenvalues", "solver", "monodromy"]
    # on an empty cache, compiling the CEA's kernel leaves the solver's cold
    code = "from squeal import warmup; warmup.compile_solver(['eigenvalues']); print(warmup.cold_kernels())"
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)},
    )
    assert r.stdout.strip() == "['solver', 'lyapunov', 'chaos', 'monodromy']", r.stderr


TIMING = ["wall_s", "solver_wall_s"]


def test_a_run_computed_again_gives_bit_identical_rows(ran_studies):
    """Runs are deterministic: what `pipeline record` and the recordings policies rest on."""
    from pipeline.compute import tasks

    tr = pd.read_parquet(ran_studies["results"] / "t-tr" / "transient.parquet").set_index("run_id")
    ev = pd.read_parquet(ran_studies["results"] / "t-tr" / "events.parquet")
    for run in S.transient_runs(S.load_study(ran_studies["transient"])):
        out = tasks.transient_task("t-tr", run, "none")  # here, not on a worker: the same bits
        again = pd.DataFrame([out.row]).set_index("run_id")
        stored = tr.loc[[run.run_id], again.columns]
        pd.testing.assert_frame_equal(
            again.drop(columns=TIMING + ["poincare_x1"]),
            stored.drop(columns=TIMING + ["poincare_x1"]),
            check_exact=True,
            check_dtype=False,
        )
        got, want = np.asarray(again["poincare_x1"].iloc[0], float), np.asarray(stored["poincare_x1"].iloc[0], float)
        assert len(want) > 0 and got.tobytes() == want.tobytes()  # the same bits
        mine = ev[ev["run_id"] == run.run_id].reset_index(drop=True)
        pd.testing.assert_frame_equal(out.events.to_pandas(), mine, check_exact=True, check_dtype=False)


def _policy_study(tmp_path, name, output):
    text = (
        TRANSIENT_STUDY.replace('name = "t-tr"', f'name = "{name}"')
        .replace("initial = { x2 = [5e-6, 3e-5, 4.6e-5] }", "t_end = [0.0005, 0.01]\nrtol = [1e-8, 1e-9]")
        .replace("t_end = 0.01\n", "max_steps = 400\ninitial = { x2 = 4.6e-5 }\n")
        .replace("rtol = 1e-8\n", "")
        + output
    )
    return write_study(tmp_path, text, f"{name}.toml")


def test_recordings_policy_failed_records_only_the_failed_runs(tmp_path, capsys, monkeypatch):
    study = _policy_study(tmp_path, "t-pol", '[output]\nrecordings = "failed"\n')
    res = tmp_path / "res"
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 1
    tr = pd.read_parquet(res / "t-pol" / "transient.parquet")
    failed = set(tr.loc[tr["status"] != "ok", "run_id"])
    assert len(failed) == 2 and len(tr) == 4  # t_end 0.01 exceeds max_steps at both rtols
    assert {p.stem for p in (res / "t-pol" / "recordings").glob("*.rrd")} == failed
    assert set(tr.loc[tr["recording"].notna(), "run_id"]) == failed
    capsys.readouterr()
    # the ok runs need no recording under this policy: all cached
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 1  # the command prints the counts
    assert "0 done, 4 cached" in capsys.readouterr().err
    # one of them on demand, into the run store; bad input is one line and exit 2
    ok = tr.loc[tr["status"] == "ok", "run_id"].iloc[0]
    assert main(["record", "t-pol", ok, "--results", str(res)]) == 0
    assert capsys.readouterr().out.strip() == str(res / "t-pol" / "recordings" / f"{ok}.rrd")  # linked
    assert rrd("verify", res / ".runs" / "recordings" / f"{ok}.rrd").returncode == 0
    assert main(["record", "t-pol", "0123456789abcdef", "--results", str(res)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no transient run '0123456789abcdef'" in err
    assert main(["record", "t-pol", ok, "--output-rate", "-5", "--results", str(res)]) == 2
    assert "--output-rate" in capsys.readouterr().err
    # view computes an absent recording first, then opens it
    from pipeline import cli

    opened = []
    monkeypatch.setattr(cli.subprocess, "call", lambda cmd, env=None: opened.append(cmd) or 0)
    monkeypatch.setenv("DISPLAY", ":0")  # the viewer is not started: a display is not needed
    other = tr.loc[tr["status"] == "ok", "run_id"].iloc[1]
    assert not (res / ".runs" / "recordings" / f"{other}.rrd").exists()
    assert main(["view", "t-pol", other, "--results", str(res)]) == 0
    assert opened[-1][-1] == str(res / ".runs" / "recordings" / f"{other}.rrd")
    assert rrd("verify", opened[-1][-1]).returncode == 0
    # with the run recordings' blueprint file before it (the recording holds no layout)
    from pipeline.report.recording import run_blueprint_file

    assert Path(opened[-1][-2]).name == "blueprint.rbl"
    assert Path(opened[-1][-2]).read_bytes() == run_blueprint_file()


def test_max_recordings_keeps_the_first_runs_of_the_plan(tmp_path, capsys):
    study = _policy_study(tmp_path, "t-max", "[output]\nmax_recordings = 1\n")
    res = tmp_path / "res"
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 1
    first = S.transient_runs(S.load_study(study))[0].run_id
    assert [p.stem for p in (res / "t-max" / "recordings").glob("*.rrd")] == [first]
    assert [p.stem for p in (res / ".runs" / "recordings").glob("*.rrd")] == [first]
    capsys.readouterr()
    assert main(["run", str(study), "--results", str(res), "--quiet"]) == 1
    assert "0 done, 4 cached" in capsys.readouterr().err


def test_events_table_holds_each_event_with_its_run_id_index_time_and_kind():
    from pipeline.compute import tasks

    t = np.array([0.1, 0.25, 0.3])
    want = pa.table(
        {
            "run_id": ["r1"] * 3,
            "index": pa.array([0, 1, 2], pa.int64()),
            "t": t,
            "kind": ["separation", "recontact", "stick"],
        },
        schema=tasks.EVENTS_SCHEMA,
    )
    for kind in (
        np.array(["separation", "recontact", "stick"], dtype=object),
        np.array(["separation", "recontact", "stick"]),
    ):
        assert tasks.events_table("r1", t, kind).equals(want)
    empty = tasks.events_table("r1", np.zeros(0), np.zeros(0, dtype=object))
    assert empty.num_rows == 0 and empty.schema == tasks.EVENTS_SCHEMA


# --- --shared-fs: the workers write the recordings ----------------------------------------
def _walk(x):
    """Every object inside a task's result (dicts, lists, tuples)."""
    yield x
    if isinstance(x, dict):
        for v in x.values():
            yield from _walk(v)
    elif isinstance(x, (list, tuple)):
        for v in x:
            yield from _walk(v)


def test_shared_fs_task_writes_its_recordings_and_returns_only_digests(tmp_path):
    """Without Dask: the task checks the token, writes each recording atomically into the run
    store and returns (sha256, size); a root it cannot see fails it before any work."""
    from pipeline.compute import tasks
    from pipeline.store import RunStore, file_digest

    runs = RunStore(tmp_path)
    token = runs.write_shared_fs_token()
    batch = _runs(2, 0.01)
    out = tasks.transient_batch_task("t", batch, "all", (str(tmp_path), token))
    assert not out.rrds and not any(isinstance(x, (bytes, bytearray)) for x in _walk(vars(out)))
    assert sorted(out.recorded) == sorted(r.run_id for r in batch)
    assert out.token == token
    for rid, (sha, size) in out.recorded.items():
        p = runs.staged_recording_path(rid, token)  # staged: the client moves it into place
        assert p.stat().st_size == size > 1000 and file_digest(p) == sha
        assert not runs.recording_path(rid).exists()
    assert not list(p.parent.glob(".*.tmp"))  # atomic: no temporary left
    # the rows are those of the same task without --shared-fs
    plain = tasks.transient_batch_task("t", batch, "all")
    assert set(plain.rrds) == set(out.recorded)
    drop = ["wall_s", "solver_wall_s"]
    pd.testing.assert_frame_equal(plain.rows.drop(drop).to_pandas(), out.rows.drop(drop).to_pandas(), check_exact=True)
    # a worker whose view of the path differs: no such root, or not this client's token
    for root, tok in ((str(tmp_path / "elsewhere"), token), (str(tmp_path), "0" * 32)):
        with pytest.raises(tasks.SharedFsNotVisible, match=f"cannot see the results folder {root} ") as e:
            tasks.transient_batch_task("t", batch, "all", (root, tok))
        assert len(str(e.value).splitlines()) == 1 and "--shared-fs" in str(e.value)
    assert not (tmp_path / "elsewhere").exists()


def test_shared_fs_client_journals_digests_checks_sizes_and_keeps_the_cap(tmp_path, capsys):
    """The client's side, without Dask: the recorded digests are journaled as the client's own
    writes are; a file that is not there with its size is not; beyond max_recordings the
    worker's files are removed; a task that did not see the root ends the study."""
    from pipeline.compute import execute, tasks
    from pipeline.store import RunStore, file_digest

    runs = RunStore(tmp_path)
    token = runs.write_shared_fs_token()
    batch = batch_runs(_runs(3, 0.01), True)[0]
    out = tasks.transient_batch_task("t", batch.runs, "all", (str(tmp_path), token))
    ids = [r.run_id for r in batch.runs]
    runs.staged_recording_path(ids[1], token).write_bytes(b"truncated")  # not the size the worker returned
    runs.recording_path(ids[1]).parent.mkdir(parents=True, exist_ok=True)
    runs.recording_path(ids[1]).write_bytes(b"held")  # what the store holds stays until a good one comes
    counts = execute.Counts(total=3)
    execute._transient_done(runs, batch, out, None, counts, execute.Progress(counts, quiet=True))
    rec = runs.read("recordings").set_index("run_id")
    assert sorted(rec.index) == sorted([ids[0], ids[2]])  # never a row for a recording not there
    for rid in rec.index:
        assert rec.loc[rid, "sha256"] == file_digest(runs.recording_path(rid)) == out.recorded[rid][0]
        assert rec.loc[rid, "bytes"] == out.recorded[rid][1] and rec.loc[rid, "format"] == RECORDING_FORMAT
    assert runs.good_recordings(ids) == {ids[0], ids[2]}
    assert runs.recording_path(ids[1]).read_bytes() == b"held"
    assert not runs.staged_recording_path(ids[0], token).exists()  # moved in
    assert f"run {ids[1]}: its recording" in capsys.readouterr().err
    assert len(runs.read("transient")) == 3 and counts.done == 3
    # max_recordings: one left in the budget, the worker wrote three
    res2 = RunStore(tmp_path / "b")
    tok2 = res2.write_shared_fs_token()
    out = tasks.transient_batch_task("t", batch.runs, "all", (str(tmp_path / "b"), tok2))
    left = execute.RecordingBudget(1)
    execute._transient_done(res2, batch, out, None, counts, execute.Progress(counts, quiet=True), left)
    assert left.left == 0 and list(res2.read("recordings")["run_id"]) == [ids[0]]
    assert [p.stem for p in res2.recording_path("x").parent.glob("*.rrd")] == [ids[0]]
    assert not list(res2.staged_recording_path("x", tok2).parent.glob("*.rrd"))  # the others removed
    res2.remove_shared_fs_token(tok2)
    assert not (res2.dir / "shared-fs").exists()
    # a task that did not see the root: the study ends (exit 3 in the CLI), its runs not journaled
    err = str(tasks.not_visible("/nowhere", tok2, "w1"))
    with pytest.raises(execute.ClusterUnavailable, match="cannot see the results folder /nowhere"):
        execute._transient_done(
            RunStore(tmp_path / "c"),
            batch,
            None,
            f"SharedFsNotVisible: {err}",
            counts,
            execute.Progress(counts, quiet=True),
        )
    assert RunStore(tmp_path / "c").read("transient") is None


def test_shared_fs_check_names_the_worker_that_does_not_see_the_folder():
    from pipeline.compute import execute

    class Client:
        def run(self, fn, *args):
            return {"tcp://10.0.0.1:1": True, "tcp://10.0.0.2:2": fn("/no/such/root", *args[1:])}

    with pytest.raises(execute.ClusterUnavailable) as e:
        execute.check_shared_fs(Client(), "/no/such/root", "abc")
    msg = str(e.value)
    assert "worker tcp://10.0.0.2:2 cannot see the results folder /no/such/root" in msg and "\n" not in msg


@pytest.mark.cluster
def test_shared_fs_study_gives_the_same_rows_and_verified_recordings(ran_studies, tmp_path, monkeypatch):
    """The session's transient study again on an embedded cluster, with --shared-fs: the same
    rows but for timing, every recording written by a worker and its digest on record, and
    the client never received recording bytes."""
    from pipeline.compute import execute
    from pipeline.store import RunStore, file_digest

    seen = []
    real = execute._transient_done

    def spy(runs, batch, out, err, *a, **k):
        seen.append((out, err))
        return real(runs, batch, out, err, *a, **k)

    monkeypatch.setattr(execute, "_transient_done", spy)
    monkeypatch.setenv("PIPELINE_IN_PROCESS_MAX_S", "0")
    res = tmp_path / "res"
    assert main(["run", str(ran_studies["transient"]), "--results", str(res), "--shared-fs", "--quiet"]) == 0
    assert seen and all(err is None and not out.rrds and out.shared for out, err in seen)
    assert not any(isinstance(x, (bytes, bytearray)) for out, _ in seen for x in _walk(out))
    a = pd.read_parquet(ran_studies["results"] / "t-tr" / "transient.parquet").set_index("run_id").sort_index()
    b = pd.read_parquet(res / "t-tr" / "transient.parquet").set_index("run_id").sort_index()
    pd.testing.assert_frame_equal(a.drop(columns=TIMING), b.drop(columns=TIMING), check_exact=True)
    pd.testing.assert_frame_equal(
        pd.read_parquet(ran_studies["results"] / "t-tr" / "events.parquet"),
        pd.read_parquet(res / "t-tr" / "events.parquet"),
        check_exact=True,
    )
    runs = RunStore(res)
    rec = runs.read("recordings").set_index("run_id")
    assert sorted(rec.index) == sorted(b.index) and (rec["format"] == RECORDING_FORMAT).all()
    for rid in rec.index:
        assert file_digest(runs.recording_path(rid)) == rec.loc[rid, "sha256"]
        assert runs.recording_path(rid).stat().st_size == rec.loc[rid, "bytes"]
        assert (res / "t-tr" / b.loc[rid, "recording"]).samefile(runs.recording_path(rid))
    v = rrd("verify", *sorted((res / "t-tr" / "recordings").glob("*.rrd")))
    assert v.returncode == 0, v.stderr
    assert not (res / ".runs" / "shared-fs").exists()  # the token is gone with the run
    man = json.loads((res / "t-tr" / "manifest.json").read_text())
    assert "--shared-fs" in man["command"]
    # not part of the study: the same runs are cached for a run without it
    assert main(["run", str(ran_studies["transient"]), "--results", str(res), "--quiet"]) == 0


@pytest.mark.cluster
def test_shared_fs_max_recordings_holds(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PIPELINE_IN_PROCESS_MAX_S", "0")
    study = _policy_study(tmp_path, "t-fsmax", "[output]\nmax_recordings = 1\n")
    res = tmp_path / "res"
    # the 4 short runs are one task: its worker writes 4 recordings, the client keeps 1
    assert len(make_plan(S.load_study(study), ResultStore(tmp_path / "x", "t-fsmax")).batches) == 1
    assert main(["run", str(study), "--results", str(res), "--shared-fs", "--quiet"]) == 1
    first = S.transient_runs(S.load_study(study))[0].run_id
    assert [p.stem for p in (res / "t-fsmax" / "recordings").glob("*.rrd")] == [first]
    assert [p.stem for p in (res / ".runs" / "recordings").glob("*.rrd")] == [first]
    assert list(pd.read_parquet(res / ".runs" / "recordings.parquet")["run_id"]) == [first]
    capsys.readouterr()
    assert main(["run", str(study), "--results", str(res), "--shared-fs", "--quiet"]) == 1
    assert "0 done, 4 cached" in capsys.readouterr().err


@pytest.mark.cluster
def test_shared_fs_a_worker_that_does_not_see_the_folder_fails_the_study(tmp_path):
    """A real worker whose view of the path differs: an external `dask worker` in its own
    mount namespace, an empty tmpfs mounted over the results folder.  Exit 3, one line naming
    the folder and the worker; no table written."""
    import shutil

    if shutil.which("unshare") is None or subprocess.run(["unshare", "-r", "-m", "true"]).returncode != 0:
        pytest.skip("needs unprivileged user and mount namespaces (unshare -r -m)")
    res = tmp_path / "res"
    res.mkdir()
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = []
    try:
        procs.append(_start_scheduler(port))
        worker = (
            f"mount -t tmpfs tmpfs {res} && exec {sys.executable} -m distributed.cli.dask_worker {addr} "
            "--nthreads 1 --host 127.0.0.1 --no-dashboard --no-nanny"
        )
        procs.append(
            subprocess.Popen(
                ["unshare", "-r", "-m", "sh", "-c", worker],
                start_new_session=True,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        study = write_study(tmp_path, TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "t-fsno"'), "fsno.toml")
        from distributed import Client

        with Client(addr, timeout="30s") as c:  # the worker is up before the study starts
            c.wait_for_workers(1, timeout=60)
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "pipeline",
                "run",
                str(study),
                "--scheduler",
                addr,
                "--shared-fs",
                "--results",
                str(res),
                "--quiet",
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 3, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: --shared-fs: worker tcp://127.0.0.1:"), r.stderr
        assert f"cannot see the results folder {res.resolve()} " in lines[0]
        assert not (res / "t-fsno").exists()
        assert not list(res.rglob("*.parquet")) and not list(res.rglob("*.arrow")) and not list(res.rglob("*.token"))
    finally:
        _stop(procs)
