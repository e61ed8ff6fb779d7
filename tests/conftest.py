import os
import signal
import textwrap
import time
from pathlib import Path

import pytest

import pipeline

# A test session started in the background by a non-interactive shell inherits SIGINT
# ignored, and Python then installs no Ctrl-C handler: the tests of Ctrl-C need it delivered
# (the processes they start get the default back when they exec).
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

os.environ.setdefault("CI", "1")  # Rerun analytics off for every viewer/CLI the tests start

# Fixtures that start the embedded Dask cluster or the Rerun viewer: a test that uses one is a
# `cluster` test (make test-fast leaves those out).  Tests that start a scheduler, workers or a
# Rerun server themselves carry @pytest.mark.cluster.
CLUSTER_FIXTURES = {"ran_studies", "viewer", "ran_orbits"}
_running = {}  # the test being run, for the guard below


# Under pytest-xdist (`make test` runs two processes, `--dist loadgroup`), a module's tests stay
# in one process, so that its module fixtures are computed once; the modules of the session
# fixture `ran_studies` share one group, so that both studies run once, and so do the SLURM
# tests (their session fixtures start SLURM and the walltime study, and they count jobs).
SHARED_GROUPS = {
    "test_figures.py": "ran_studies",
    "test_pipeline.py": "ran_studies",
    "test_tracking.py": "ran_studies",
    "test_viewer.py": "ran_studies",
}

# the groups of the longest total time (in a `make test`, 100-125 s each, then 30-45 s), in
# the order the two processes start them: SLURM first, whose walltime study then has the
# whole suite to run in
LONGEST = (
    "test_slurm.py",
    "ran_studies",
    "test_workers.py",
    "test_reliability.py",
    "test_integrity.py",
    "test_paper.py",
    "test_folder_run.py",
)


def _group(item) -> str:
    """The xdist group of a test: its module's, or the one its module shares (SHARED_GROUPS)."""
    return SHARED_GROUPS.get(item.path.name, item.path.name)


def pytest_collection_modifyitems(config, items):
    xdist = config.pluginmanager.hasplugin("xdist")
    for item in items:
        if CLUSTER_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.cluster)
        if xdist and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(_group(item)))

    # the longest groups first (each process takes the next group when it is free: the longest
    # last would leave the other process idle), then `late` tests last in their group (in
    # their order): each waits for a study that ran while the others did
    def order(item):
        group = _group(item)
        first = LONGEST.index(group) if xdist and group in LONGEST else len(LONGEST)
        return first, item.get_closest_marker("late") is not None

    items.sort(key=order)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _running["item"] = item
    yield
    _running.pop("item", None)


def pytest_configure(config):
    """A test (or a fixture of it) not marked `cluster` that starts the embedded cluster in this
    process fails, naming the marker: otherwise make test-fast would quietly start clusters."""
    from pipeline.compute import execute

    real = execute.make_client

    def make_client(workers, scheduler, *args, **kwargs):
        item = _running.get("item")
        if scheduler is None and item is not None and item.get_closest_marker("cluster") is None:
            pytest.fail(f"{item.nodeid} starts a Dask cluster: mark it @pytest.mark.cluster", pytrace=False)
        return real(workers, scheduler, *args, **kwargs)

    execute.make_client = make_client


CEA_STUDY = """
[study]
name = "t-cea"
description = "Fig. 4 onset on a coarse grid"
analyses = ["cea"]
[model]
preset = "paper-cea"
friction = "coulomb"
[sweep]
mu = { start = 0.0, stop = 0.8, num = 41 }
"""

TRANSIENT_STUDY = """
[study]
name = "t-tr"
description = "contact-loss transients"
analyses = ["transient"]
[model]
preset = "paper-fig8"
friction = "coulomb"
mu = 0.4
[sweep]
initial = { x2 = [5e-6, 3e-5, 4.6e-5] }
[transient]
t_end = 0.01
output_rate = 20000
rtol = 1e-8
lyapunov = true
"""


def wait_for_cluster(address: str, n_workers: int, timeout_s: float = 240.0) -> None:
    """Block until the scheduler at `address` has `n_workers` workers.  A test that starts
    `dask scheduler` and `dask worker` itself waits for them before `pipeline run`: on a
    loaded machine they take longer to start than `pipeline run` waits for a scheduler (10 s),
    and a worker that registers late would change what the test measures."""
    from distributed import Client

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with Client(address, timeout=10) as c:
                c.wait_for_workers(n_workers, timeout=max(deadline - time.monotonic(), 1.0))
            return
        except OSError:  # not listening yet (TimeoutError is an OSError too)
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def write_study(dirpath: Path, text: str, name: str) -> Path:
    p = Path(dirpath) / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.fixture(scope="module")
def no_figures():
    """For a module whose tests check the run store and the tables, not the figures: a
    `pipeline run` in this process draws no figures (about three quarters of a small study's
    run; tests/test_figures.py and others check them)."""
    from pipeline.report import summary

    mp = pytest.MonkeyPatch()
    _FIGURES.setdefault("draw", summary.write_study_figures_or_warn)
    mp.setattr(summary, "write_study_figures_or_warn", lambda study, store, tables: [])
    yield
    mp.undo()


_FIGURES = {}  # the real figure drawing, while no_figures replaces it (ran_studies draws them)


@pytest.fixture(scope="session")
def ran_studies(tmp_path_factory):
    """Both small studies run once through `pipeline run` on a LocalCluster of 2 workers (forced:
    plans this small would otherwise run in the client process)."""
    import os

    d = tmp_path_factory.mktemp("studies")
    res = d / "results"
    cea = write_study(d, CEA_STUDY, "cea.toml")
    tr = write_study(d, TRANSIENT_STUDY, "tr.toml")
    from pipeline.report import summary

    old = os.environ.get("PIPELINE_IN_PROCESS_MAX_S")
    os.environ["PIPELINE_IN_PROCESS_MAX_S"] = "0"
    mp = pytest.MonkeyPatch()
    if "draw" in _FIGURES:  # made first by a test of a no_figures module: the figures all the same
        mp.setattr(summary, "write_study_figures_or_warn", _FIGURES["draw"])
    try:
        codes = [
            pipeline.run(str(cea), results=str(res), progress=False).exit_code,
            pipeline.run(str(tr), results=str(res), progress=False).exit_code,
        ]
    finally:
        mp.undo()
        if old is None:
            os.environ.pop("PIPELINE_IN_PROCESS_MAX_S")
        else:
            os.environ["PIPELINE_IN_PROCESS_MAX_S"] = old
    return {"results": res, "cea": cea, "transient": tr, "codes": codes}
