"""The Python API (pipeline.run, pipeline.open_results): the same lock, manifest, tables and
failures as the command line, as results and exceptions; the documented example runs."""

import json
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import TRANSIENT_STUDY, write_study

import pipeline
import squeal
from pipeline.cli import main

ROOT = Path(__file__).resolve().parent.parent
# the tests check tables, manifests and exit codes: no figures drawn (tests/test_figures.py draws them)
pytestmark = pytest.mark.usefixtures("no_figures")


def _study(tmp_path, name="t-api", extra=""):
    return write_study(tmp_path, TRANSIENT_STUDY.replace('name = "t-tr"', f'name = "{name}"') + extra, f"{name}.toml")


def test_run_gives_the_tables_and_manifest_of_the_command_line(tmp_path):
    f = _study(tmp_path)
    r = pipeline.run(pipeline.load_study(f), results=tmp_path / "api", progress=False)
    assert r.exit_code == 0 and r.state == "finished"
    assert (r.counts.done, r.counts.cached, r.counts.failed, r.counts.total) == (3, 0, 0, 3)
    assert main(["run", str(f), "--results", str(tmp_path / "cli"), "--quiet"]) == 0
    cli = pipeline.open_results("t-api", results=tmp_path / "cli")
    for t in ("transient", "events"):
        a = r.tables[t].drop(columns=["wall_s", "solver_wall_s"], errors="ignore")
        b = cli.table(t).drop(columns=["wall_s", "solver_wall_s"], errors="ignore")
        pd.testing.assert_frame_equal(a, b)
    man = json.loads((tmp_path / "api" / "t-api" / "manifest.json").read_text())
    assert man["state"] == "finished" and man["runs"]["done"] == 3
    # run again: everything is cached, one more history entry
    r2 = pipeline.run(f, results=tmp_path / "api", progress=False)
    assert (r2.counts.done, r2.counts.cached) == (0, 3)
    assert len(pipeline.open_results("t-api", results=tmp_path / "api").history) == 2


def test_overrides_are_applied_recorded_and_resume_as_set(tmp_path):
    f = _study(tmp_path)
    st = pipeline.load_study(f, set={"model.mu": 0.3, "transient.t_end": 0.005})
    assert st.model["mu"] == 0.3 and st.transient["t_end"] == 0.005
    assert st.overrides == ("model.mu=0.3", "transient.t_end=0.005")
    r = pipeline.run(st, results=tmp_path / "res", progress=False)
    man = pipeline.open_results(tmp_path / "res" / "t-api").manifest
    assert man["overrides"] == list(st.overrides)
    assert "--set model.mu=0.3 --set transient.t_end=0.005" in man["command"] == r.command
    with pytest.raises(pipeline.StudyError, match="model.mu"):
        pipeline.load_study(f, set={"model.mu": -1.0})


def test_progress_callback_sees_every_run(tmp_path):
    seen = []
    pipeline.run(_study(tmp_path), results=tmp_path / "res", progress=lambda c: seen.append((c.done, c.total)))
    assert seen and seen[-1] == (3, 3) and all(t == 3 for _, t in seen)
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)


def test_failures_are_exceptions_with_the_exit_status_of_the_command_line(tmp_path, monkeypatch):
    import functools

    from pipeline.compute import execute

    # an unreachable scheduler given up after 1 s instead of the command line's 10 (its exception is tested)
    monkeypatch.setattr(execute, "make_client", functools.partial(execute.make_client, timeout_s=1.0))
    f = _study(tmp_path)
    res = tmp_path / "res"
    with pytest.raises(pipeline.ClusterUnavailable) as e:
        pipeline.run(f, results=res, scheduler="tcp://127.0.0.1:1", progress=False, force=True)
    assert e.value.exit_code == 3 and not (res / "t-api").exists()  # nothing written
    store = pipeline.results.ResultStore(res, "t-api")
    store.lock()
    try:
        with pytest.raises(pipeline.StudyLocked) as e:
            pipeline.run(f, results=res, progress=False)
        assert e.value.exit_code == 2
    finally:
        store.unlock()
    with pytest.raises(pipeline.StudyError) as e:
        pipeline.open_results("no-such-study", results=res)
    assert e.value.exit_code == 2


def test_a_failed_run_is_a_result_with_exit_code_1(tmp_path):
    f = _study(tmp_path, extra="max_steps = 50\n")
    r = pipeline.run(f, results=tmp_path / "res", progress=False)
    assert r.exit_code == 1 and r.counts.failed == 3
    assert set(r.tables["transient"]["status"]) == {"max_steps"}


def test_ctrl_c_is_interrupted_with_the_command_that_resumes(tmp_path, monkeypatch):
    """Ctrl-C (SIGINT in the main thread) after the first finished task: `Interrupted`, the
    manifest says interrupted, what finished is kept, and the resume command finishes the study."""
    text = (
        TRANSIENT_STUDY.replace('name = "t-tr"', 'name = "t-int"')
        .replace("initial = { x2 = [5e-6, 3e-5, 4.6e-5] }", "initial = { x2 = [1e-6, 2e-6, 3e-6, 4e-6, 5e-6, 6e-6] }")
        .replace("t_end = 0.01", "t_end = 2.0")
        .replace("lyapunov = true", "lyapunov = false")
    )  # batched into several tasks
    f = write_study(tmp_path, text, "t-int.toml")
    res = tmp_path / "res"
    from pipeline.compute import execute

    real = execute._transient_done
    calls = []

    def done(*a, **k):
        real(*a, **k)
        calls.append(1)
        if len(calls) == 1:
            signal.raise_signal(signal.SIGINT)

    monkeypatch.setattr(execute, "_transient_done", done)
    monkeypatch.setenv("PIPELINE_IN_PROCESS_MAX_S", "1000")  # in this process, where SIGINT is Ctrl-C's
    assert threading.current_thread() is threading.main_thread()
    with pytest.raises(pipeline.Interrupted) as e:
        pipeline.run(f, results=res, progress=False)
    assert e.value.exit_code == 130 and e.value.resume == f"pipeline run {f} --results {res}"
    man = pipeline.open_results("t-int", results=res).manifest
    assert man["state"] == "interrupted" and 1 <= man["runs"]["done"] < 6
    monkeypatch.setattr(execute, "_transient_done", real)
    r = pipeline.run(f, results=res, progress=False)
    assert r.counts.cached == man["runs"]["done"] and r.counts.done + r.counts.cached == 6


def test_a_recording_reads_back_as_the_solver_samples(tmp_path):
    f = _study(tmp_path)
    pipeline.run(f, results=tmp_path / "res", progress=False)
    res = pipeline.open_results("t-api", results=tmp_path / "res")
    row = res.transient.sort_values("init_x2").iloc[-1]
    got = res.recording(row.run_id)
    p = squeal.preset("paper-fig8")["params"]
    sim = squeal.simulate(
        p,
        squeal.Coulomb(0.4),
        squeal.SolverOptions(t_end=0.01, output_rate=20000, rtol=1e-8),
        initial={"x2": row.init_x2},
    )
    np.testing.assert_allclose(got["time"], sim.t, atol=1e-9)
    for q in ("x1", "x2", "d_r", "F_f"):
        np.testing.assert_array_equal(got[q].to_numpy(), sim[q].astype(np.float32), err_msg=q)
    np.testing.assert_array_equal(got["in_contact"].to_numpy(int), sim.contact)
    with pytest.raises(KeyError, match="no intact recording"):
        res.recording("0000000000000000")


@pytest.mark.slow
def test_the_documented_example_runs(tmp_path):
    p = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "examples" / "first_study.py"), str(tmp_path / "res")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    lines = p.stdout.splitlines()
    assert lines[0].startswith("demo: 5 done, 0 cached") and "'transient'" in lines[0]
    assert len(lines) == 7 and "separated for" in lines[-1]
    assert pipeline.open_results("demo", results=tmp_path / "res").transient["n_separations"].max() > 0
