"""Studies on a batch cluster: workers as SLURM jobs (dask-jobqueue) against a real single-node
SLURM that tests/slurm/start.sh starts on this host.  The `cluster` tests skip with a message
where SLURM cannot start (not root, no apt-get) and fail instead under CI.  The others check
the options, the missing extra and the file-system probe without SLURM."""

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from conftest import TRANSIENT_STUDY, write_study

import pipeline
from pipeline.cli import main

ROOT = Path(__file__).resolve().parent.parent
SLURM = ROOT / "tests" / "slurm"
DEATH_TIMEOUT_S = 10  # a worker job whose scheduler is gone ends after this (jobqueue.slurm.death-timeout)


WORKER_JOB = "dask-worker"  # the name of the worker jobs (dask-jobqueue's default)
WALLTIME_JOB = "walltime-test"  # the worker job of the walltime study, which runs beside the others


def _squeue(name: str = WORKER_JOB) -> list[str]:
    """Ids of the jobs named `name` SLURM still has (pending, running, completing)."""
    out = subprocess.run(["squeue", "-h", "-n", name, "-o", "%i %T"], capture_output=True, text=True, timeout=30)
    return [ln.split()[0] for ln in out.stdout.splitlines() if ln.strip()]


def _wait_no_jobs(timeout_s: float, name: str = WORKER_JOB) -> list[str]:
    deadline = time.monotonic() + timeout_s
    while (jobs := _squeue(name)) and time.monotonic() < deadline:
        time.sleep(0.5)
    return jobs


def _jobqueue_conf(d: Path, **extra) -> Path:
    """A Dask configuration (jobqueue.yaml, as HPC users keep one) for the worker jobs: the
    scheduler on 127.0.0.1, job logs in `d`/logs; `extra` over it."""
    conf = {
        "queue": "debug",
        "walltime": "00:10:00",
        "death-timeout": DEATH_TIMEOUT_S,
        "log-directory": str(d / "logs"),
        "scheduler-options": {"host": "127.0.0.1", "dashboard_address": "127.0.0.1:0"},
        **extra,
    }
    (d / "jobqueue.yaml").write_text(json.dumps({"jobqueue": {"slurm": conf}}))
    return d


@pytest.fixture(scope="session")
def slurm_up():
    """A running SLURM for the whole session (the walltime study runs across modules)."""
    was_up = subprocess.run("sinfo -h", shell=True, capture_output=True).returncode == 0
    p = subprocess.run(["bash", str(SLURM / "start.sh")], capture_output=True, text=True, timeout=600)
    if p.returncode != 0:
        why = (p.stderr.strip().splitlines() or ["start.sh failed"])[-1]
        if os.environ.get("CI"):
            pytest.fail(f"SLURM did not start under CI: {why}")
        pytest.skip(f"no SLURM here: {why}")
    yield
    subprocess.run(["scancel", "--full", "-u", "root"], capture_output=True)
    if not was_up:  # started here: stopped here (.ci/run and `make slurm` start and stop it themselves)
        subprocess.run(["bash", str(SLURM / "stop.sh")], capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def slurm(slurm_up, tmp_path_factory, request):
    """SLURM running and a Dask configuration for its worker jobs.  When the walltime test is
    to run, its study starts here in the background (it waits out SLURM's one-minute walltime
    while the other tests run)."""
    conf = _jobqueue_conf(tmp_path_factory.mktemp("dask"))
    import dask
    import dask.config

    old_env = {k: os.environ.get(k) for k in ("DASK_CONFIG", "PIPELINE_IN_PROCESS_MAX_S")}
    os.environ["DASK_CONFIG"] = str(conf)  # for `pipeline run` subprocesses
    os.environ["PIPELINE_IN_PROCESS_MAX_S"] = "0"  # small studies on the cluster all the same
    dask.config.update(dask.config.config, dask.config.collect([str(conf)], env={}), priority="new")
    if any("walltime_study" in getattr(i, "fixturenames", ()) for i in request.session.items):
        request.getfixturevalue("walltime_study")
    yield conf
    for k, v in old_env.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    subprocess.run(["scancel", "--full", "-u", "root", "-n", WORKER_JOB], capture_output=True)


def _study(tmp_path, name, n=3, t_end=0.01):
    xs = ", ".join(f"{1e-6 * (i + 1):.3g}" for i in range(n))
    text = (
        TRANSIENT_STUDY.replace('name = "t-tr"', f'name = "{name}"')
        .replace("initial = { x2 = [5e-6, 3e-5, 4.6e-5] }", f"initial = {{ x2 = [{xs}] }}")
        .replace("t_end = 0.01", f"t_end = {t_end}")
        .replace("lyapunov = true", "lyapunov = false")
    )
    return write_study(tmp_path, text, f"{name}.toml")


def _run_embedded(f, results):
    """The study on the embedded cluster, in a process of its own (a fork of this one, which has
    written recordings, would inherit rerun's state)."""
    p = subprocess.run(
        [sys.executable, "-m", "pipeline", "run", str(f), "--results", str(results), "--quiet"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert p.returncode == 0, p.stderr[-2000:]


def _tables(results, name):
    res = pipeline.open_results(name, results=results)
    out = {}
    for t in ("transient", "events"):
        df = res.table(t).drop(columns=["wall_s", "solver_wall_s"], errors="ignore")
        out[t] = df.sort_values("run_id" if t == "transient" else list(df.columns)[:3]).reset_index(drop=True)
    return out


def _assert_same_tables(a, b):
    for t in a:
        pd.testing.assert_frame_equal(a[t], b[t], check_like=True)


@pytest.mark.cluster
def test_a_study_on_slurm_jobs_has_the_tables_of_the_embedded_cluster(slurm, tmp_path):
    """Workers as SLURM jobs, recordings written by them (shared fs is the default): the same
    tables as the embedded cluster; no job is left once the command has returned."""
    f = _study(tmp_path, "t-slurm")
    _run_embedded(f, tmp_path / "local")
    assert main(["run", str(f), "--results", str(tmp_path / "slurm"), "--quiet", "--cluster", "slurm"]) == 0
    _assert_same_tables(_tables(tmp_path / "local", "t-slurm"), _tables(tmp_path / "slurm", "t-slurm"))
    man = pipeline.open_results("t-slurm", results=tmp_path / "slurm").manifest
    assert man["cluster"].startswith("SLURMCluster(2 jobs") and "--cluster slurm" in man["command"]
    assert "--shared-fs" not in man["command"]  # the default on a batch cluster
    assert _wait_no_jobs(30) == []


@pytest.mark.cluster
def test_a_cancelled_worker_job_is_a_lost_worker_and_the_study_finishes(slurm, tmp_path, monkeypatch):
    """scancel of one of the two worker jobs after the first finished task: Dask computes its
    tasks on the other worker; the tables equal the embedded cluster's."""
    f = _study(tmp_path, "t-scancel", n=60)
    from pipeline.compute import plan

    monkeypatch.setattr(plan, "BATCH_TARGET_S", 0.2)  # many small tasks
    cancelled = []

    def progress(c):
        if c.done and not cancelled and len(jobs := _squeue()) == 2:
            subprocess.run(["scancel", jobs[0]], check=True)
            cancelled.append(jobs[0])

    with pipeline.Cluster(workers=2, kind="slurm") as cl:
        r = pipeline.run(f, results=tmp_path / "slurm", cluster=cl, progress=progress)
    assert cancelled and r.exit_code == 0 and r.counts.done == 60
    _run_embedded(f, tmp_path / "local")
    _assert_same_tables(_tables(tmp_path / "local", "t-scancel"), _tables(tmp_path / "slurm", "t-scancel"))
    assert _wait_no_jobs(30) == []


@pytest.mark.cluster
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT])
def test_no_job_is_left_when_the_client_ends(slurm, tmp_path, sig):
    """The `pipeline run` client killed mid-study: SIGTERM and Ctrl-C cancel the jobs as it
    exits (130); after SIGKILL the worker jobs end on their own once their scheduler (in the
    killed process) is gone, within the death-timeout (bounded wait: that is the behaviour
    under test)."""
    f = _study(tmp_path, "t-kill", n=400, t_end=0.05)
    p = subprocess.Popen(
        [sys.executable, "-m", "pipeline", "run", str(f), "--results", str(tmp_path / "res"), "--cluster", "slurm"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # not ignored, as in `cmd &`
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (tmp_path / "res" / ".runs").exists() or len(_squeue()) < 2:
            assert p.poll() is None, p.stderr.read()[-2000:]
            time.sleep(0.5)
        time.sleep(3)  # tasks running on the workers
        assert len(_squeue()) == 2 and p.poll() is None
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
        left = _wait_no_jobs(DEATH_TIMEOUT_S + 40 if sig == signal.SIGKILL else 15)
    finally:
        if p.poll() is None:
            p.kill()
    assert left == [], f"jobs left after {sig.name}: {left}"
    if sig != signal.SIGKILL:
        assert p.returncode == 130 and "Resume with:" in err, err[-2000:]


# the walltime study's client: `pipeline run` with the lost-cluster wait cut from 60 s to 3
WALLTIME_CLIENT = (
    "import sys; from pipeline.compute import execute; execute.LOST_AFTER_S = 3.0; "
    "from pipeline.cli import main; sys.exit(main(sys.argv[1:]))"
)


@pytest.fixture(scope="session")
def walltime_study(slurm_up, tmp_path_factory):
    """The walltime test's study, started in the background (by the `slurm` fixture when the
    test is among those to run, so that its minute overlaps the other tests; the test, marked
    `late`, runs last): one worker job with a 1-minute walltime (SLURM's smallest) on a study
    of far more work (~1000 s on one worker here, so that SLURM ends it mid-study however fast
    the machine).  The running client, the study file and the results root."""
    d = tmp_path_factory.mktemp("walltime")
    conf = _jobqueue_conf(d, name=WALLTIME_JOB)
    f = _study(d, "t-wall", n=2000, t_end=1.5)
    res = d / "res"
    args = ["run", str(f), "--results", str(res), "--quiet", "--cluster", "slurm", "--workers", "1"]
    args += ["--cluster-option", "walltime=00:01:00"]
    env = {**os.environ, "DASK_CONFIG": str(conf), "PIPELINE_IN_PROCESS_MAX_S": "0"}
    with open(d / "client.err", "w") as err:  # a file: a pipe nobody reads for a minute could fill
        p = subprocess.Popen(
            [sys.executable, "-c", WALLTIME_CLIENT, *args], stdout=subprocess.DEVNULL, stderr=err, cwd=ROOT, env=env
        )
    yield p, f, res
    if p.poll() is None:
        p.kill()
        p.wait()
    subprocess.run(["scancel", "--full", "-u", "root", "-n", WALLTIME_JOB], capture_output=True)


@pytest.mark.cluster
@pytest.mark.late
def test_walltime_shorter_than_the_study_keeps_the_runs_and_resumes(walltime_study):
    """The worker job reaches its walltime mid-study: the run ends with exit 3, the finished
    runs kept, one line with the command that resumes; that command parses back to the same
    cluster (resuming itself is the lost-cluster path the other tests run)."""
    p, f, res = walltime_study
    assert p.wait(timeout=400) == 3, (res.parent / "client.err").read_text()[-2000:]
    man = pipeline.open_results("t-wall", results=res).manifest
    assert man["state"] == "failed" and 0 < man["runs"]["done"] < 2000
    assert "walltime=00:01:00" in man["command"]
    assert _wait_no_jobs(30, WALLTIME_JOB) == []
    from pipeline.cli import build_parser

    hint = shlex.split(man["command"])
    assert hint[:2] == ["pipeline", "run"] and build_parser().parse_args(hint[1:]).cluster_option == [
        "walltime=00:01:00"
    ]
    st = pipeline.load_study(f)
    from pipeline.compute.plan import make_plan
    from pipeline.store import ResultStore

    assert len(make_plan(st, ResultStore(res, "t-wall")).cached_runs) == man["runs"]["done"]  # kept


# without SLURM: options, the missing extra, the file-system probe, the batch size


def test_cluster_options_and_adapt_resume_as_given(tmp_path):
    from pipeline.session import run_command

    st = pipeline.load_study(_study(tmp_path, "t-cmd"))
    cl = pipeline.Cluster(kind="slurm", options={"walltime": "01:00:00", "cores": 4}, adapt=(0, 20))
    assert cl.shared_fs and cl.batch
    assert run_command(st, "out", cl) == (
        f"pipeline run {st.source} --results out --cluster slurm "
        "--cluster-option walltime=01:00:00 --cluster-option cores=4 --adapt 0,20"
    )
    import shlex

    from pipeline.cli import _adapt, _cluster_options, build_parser

    a = build_parser().parse_args(shlex.split(run_command(st, "out", cl))[1:])
    assert (a.cluster, _cluster_options(a.cluster_option), _adapt(a.adapt), a.shared_fs) == (
        "slurm",
        {"walltime": "01:00:00", "cores": 4},
        (0, 20),
        None,
    )
    cl = pipeline.Cluster(workers=8, kind="slurm", shared_fs=False)
    assert run_command(st, "out", cl).endswith("--cluster slurm --workers 8 --no-shared-fs")
    for argv in (
        ["--adapt", "5,1"],
        ["--cluster-option", "walltime"],
        ["--cluster", "slurm", "--scheduler", "tcp://127.0.0.1:1"],
        ["--cluster-option", "queue=x"],
    ):
        assert main(["run", str(st.source), "--results", str(tmp_path / "r"), *argv]) == 2
    assert not (tmp_path / "r").exists()


@pytest.mark.cluster  # it asks for a cluster (refused before one starts): the guard counts it
def test_a_missing_dask_jobqueue_is_one_line_naming_the_extra(tmp_path, monkeypatch, capsys):
    """dask_jobqueue made unimportable: exit 2, one line naming the hpc extra, nothing written."""
    monkeypatch.setitem(sys.modules, "dask_jobqueue", None)
    monkeypatch.setenv("PIPELINE_IN_PROCESS_MAX_S", "0")
    f = _study(tmp_path, "t-extra")
    assert main(["run", str(f), "--results", str(tmp_path / "r"), "--cluster", "slurm", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "brake-squeal[hpc]" in err[0] and "dask-jobqueue" in err[0]
    assert not (tmp_path / "r" / "t-extra").exists()


@pytest.mark.parametrize("fault, feature", [("flock", "flock"), ("replace", "atomic rename")])
def test_a_file_system_without_what_the_store_needs_is_refused(tmp_path, monkeypatch, fault, feature):
    """The probe on a file system that lacks flock or rename (the call raises ENOLCK/EPERM,
    as on some FUSE and SMB mounts): a refusal naming it, nothing left behind."""
    import errno
    import fcntl

    from pipeline.compute import execute

    def refuse(*a, **k):
        raise OSError(errno.ENOLCK if fault == "flock" else errno.EPERM, "Operation not supported")

    target = {"flock": (fcntl, "flock"), "replace": (os, "replace")}[fault]
    execute.probe_store_fs(str(tmp_path))  # passes here
    monkeypatch.setattr(*target, refuse)
    with pytest.raises(pipeline.ClusterUnavailable, match=feature) as e:
        execute.probe_store_fs(str(tmp_path))
    assert e.value.exit_code == 3 and str(tmp_path) in str(e.value)
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []


def test_a_file_system_without_hard_links_is_a_warning(tmp_path, monkeypatch, capsys):
    """os.link fails (EPERM): the store copies recordings instead; the probe only warns."""
    from pipeline.compute import execute

    def refuse(*a, **k):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "link", refuse)
    execute.probe_store_fs(str(tmp_path))
    assert "no hard links" in capsys.readouterr().err and list(tmp_path.iterdir()) == []


def test_a_large_batch_cluster_gets_larger_tasks(tmp_path):
    from pipeline.compute import plan as planmod

    assert pipeline.Cluster(workers=2).batch_s() is None
    assert pipeline.Cluster(workers=4, kind="slurm").batch_s() == planmod.BATCH_TARGET_S
    big = pipeline.Cluster(workers=1000, kind="slurm").batch_s()
    assert big == pytest.approx(1000 * planmod.CLIENT_S_PER_TASK / planmod.CLIENT_BUSY) and big > planmod.BATCH_TARGET_S
    st = pipeline.load_study(_study(tmp_path, "t-batch", n=400))
    store = pipeline.results.ResultStore(tmp_path / "r", "t-batch")
    small, large = (planmod.make_plan(st, store, batch_s=s) for s in (None, big))
    assert len(large.batches) < len(small.batches) and sum(len(b.runs) for b in large.batches) == 400


def test_a_batch_cluster_waits_for_its_first_worker_then_is_lost_without_any(monkeypatch):
    """Worker jobs still in the queue: no worker for longer than LOST_AFTER_S is no lost
    cluster; once a worker was seen (then its job ended: walltime), it is."""
    from pipeline.compute import execute

    monkeypatch.setattr(execute, "LOST_AFTER_S", 0.0)
    monkeypatch.setattr(execute, "CHECK_WORKERS_S", 0.0)

    class Client:
        workers = {}
        cluster = type("JobCluster", (), {"job_cls": object})()

        def scheduler_info(self):
            return {"workers": self.workers}

    c = Client()
    w = execute._Watch(c)
    for _ in range(3):
        w.check()
        time.sleep(0.01)
    c.workers = {"tcp://w": {}}
    w.check()
    c.workers = {}
    w.check()
    time.sleep(0.01)
    with pytest.raises(pipeline.ClusterUnavailable, match="no Dask worker"):
        w.check()
    c.cluster = None  # the embedded cluster or --scheduler: lost without ever having a worker
    w = execute._Watch(c)
    w.check()
    time.sleep(0.01)
    with pytest.raises(pipeline.ClusterUnavailable):
        w.check()
