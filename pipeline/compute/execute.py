"""Running a plan on Dask, or in this process when it is too small to pay for a cluster.
The only module that imports Dask (and only when a cluster is used).

Workers compute and return rows and recording bytes; the client (this process) writes every
file through the store, as results arrive, so a cluster on other machines needs no shared
file system and an interrupted study keeps every finished run.  With --shared-fs (the
workers see the results root at the same path) the workers write the recordings themselves
and return their digests, which the client journals after checking each file's size.  In
this process the same task functions are called one after the other and their results
journaled the same way.
"""

from __future__ import annotations

import bisect
import hashlib
import logging
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import pyarrow as pa

from ..analyses import whole_study
from ..errors import ClusterUnavailable  # noqa: F401
from ..report import views
from ..store import ResultStore
from . import tasks
from .plan import Plan

FLUSH_EVERY_S = 15.0


@dataclass
class Counts:
    """A study run's tasks so far: computed, taken from the run store, failed, in all; and
    `failed_cached`, the cached ones that had failed before (they are not tried again)."""

    done: int = 0
    cached: int = 0
    failed: int = 0
    total: int = 0
    failed_cached: int = 0
    failures: list = field(default_factory=list)
    what: str = ""  # the study's points and runs, in words (Plan.what)

    def start(self, plan) -> None:
        """The totals of a freshly made plan: its tasks in all, those the run store has, and
        the runs that failed before (not tried again)."""
        self.failed_cached = len(plan.failed_runs)
        self.total = len(plan.chunks) + len(plan.runs) + len(plan.whole)
        self.what = plan.what()
        self.cached = (len(plan.chunks) - len(plan.todo_chunks)) + len(plan.cached_runs) + len(plan.whole_cached)


ETA_WINDOW_S = 30.0  # the time left is extrapolated from the runs finished in about this long
ETA_MIN_RESULTS = 4  # ... and from at least this many results (a task each)


def time_left(
    history: list[tuple[float, int]],
    now: float,
    todo: int,
    window_s: float = ETA_WINDOW_S,
    min_results: int = ETA_MIN_RESULTS,
) -> float:
    """Seconds left until `todo` runs are finished, at the rate of the recent ones: `history`
    holds (time, runs finished) at the start and after each result, oldest first.  The rate
    is taken from the last `window_s` (at least the last `min_results` results) up to `now`,
    not from the start: the first results (workers warming up, or fast) say little of the
    rest, and a stall since the last result slows the rate.  NaN before the first result."""
    done = history[-1][1]
    if done <= 0:
        return math.nan
    if done >= todo:
        return 0.0
    # from the last sample at or before the window's start, or min_results results back
    i = bisect.bisect_right([t for t, _ in history], now - window_s) - 1
    t0, f0 = history[max(0, min(i, len(history) - 1 - min_results))]
    return (todo - done) * max(now - t0, 1e-9) / (done - f0)


class Progress:
    """One status line: done, cached, failed, total and time left; failures as they happen.
    `callback(counts)`, if given, is called at every update as well (a notebook's own bar)."""

    def __init__(self, counts: Counts, stream=None, quiet: bool = False, callback=None):
        self.c, self.stream, self.quiet, self.callback = counts, stream or sys.stderr, quiet, callback
        self.t0 = time.monotonic()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = 0.0
        self.history: list[tuple[float, int]] = [(self.t0, 0)]  # (time, runs finished): time_left's

    def _line(self) -> str:
        c = self.c
        finished = c.done + c.failed
        todo = c.total - c.cached
        now = time.monotonic()
        el = now - self.t0
        self._note(now)
        left = time_left(self.history, now, todo)
        w = 30
        frac = (finished + c.cached) / c.total if c.total else 1.0
        bar = "#" * int(w * frac) + "." * (w - int(w * frac))
        eta = f"{left:5.0f} s left" if math.isfinite(left) else "  ... s left"
        return f"[{bar}] {c.done} done, {c.cached} cached, {c.failed} failed / {c.total} | {el:.0f} s, {eta}"

    def _note(self, now: float) -> None:
        """A sample for time_left when runs finished since the last (the last 500 are plenty)."""
        finished = self.c.done + self.c.failed
        if finished != self.history[-1][1]:
            self.history.append((now, finished))
            if len(self.history) > 1000:
                self.history = self.history[-500:]

    def update(self, force: bool = False) -> None:
        if self.callback is not None:
            self.callback(self.c)
        if self.quiet:
            return
        now = time.monotonic()
        self._note(now)
        if not force and now - self._last < (0.2 if self.tty else 5.0):
            return
        self._last = now
        if self.tty:
            self.stream.write("\r" + self._line())
        else:
            self.stream.write(self._line() + "\n")
        self.stream.flush()

    def failure(self, what: str, message: str) -> None:
        if self.tty and not self.quiet:
            self.stream.write("\r\033[K")
        self.stream.write(f"FAILED {what}: {message}\n")
        self.stream.flush()
        self.update(force=True)

    def close(self) -> None:
        if self.quiet:
            return
        self.update(force=True)
        if self.tty:
            self.stream.write("\n")
        self.stream.flush()


# a cluster without any worker for this long is lost (the run ends with exit 3)
LOST_AFTER_S = 60.0
CHECK_WORKERS_S = 2.0


# a plan whose estimated work on one worker is at most this runs in the client process: starting
# the embedded cluster and warming its workers costs more here (3-5 s on the 2-core machine)
IN_PROCESS_MAX_S = 3.0


class InProcess:
    """Runs a plan's tasks in this process, one after the other (nothing to parallelise)."""

    where = "in-process (no cluster: the plan is too small)"

    def scheduler_info(self) -> dict:
        return {"workers": {"in-process": {}}}


def runs_in_process(plan: Plan, scheduler: str | None) -> bool:
    """Whether `pipeline run` computes the plan here instead of on a cluster: only without
    --scheduler, and when its estimated work is at most IN_PROCESS_MAX_S (the environment
    variable PIPELINE_IN_PROCESS_MAX_S overrides it; 0 always starts the cluster)."""
    if scheduler:
        return False
    try:
        limit = float(os.environ.get("PIPELINE_IN_PROCESS_MAX_S", IN_PROCESS_MAX_S))
    except ValueError:
        print(
            f"warning: PIPELINE_IN_PROCESS_MAX_S={os.environ['PIPELINE_IN_PROCESS_MAX_S']!r} is not a number "
            f"of seconds; using {IN_PROCESS_MAX_S:g}",
            file=sys.stderr,
        )
        limit = IN_PROCESS_MAX_S
    return plan.estimate_s(1) <= limit


FORK_ENV = "DASK_DISTRIBUTED__WORKER__MULTIPROCESSING_METHOD"


def _fork_workers() -> None:
    """On Linux, the embedded cluster's workers are forked from this process instead of
    spawned as fresh interpreters (Dask's default), unless the environment chooses (FORK_ENV).
    By now the client has imported squeal, numpy, pyarrow and the tasks and loaded the
    compiled solver, so a forked worker starts with all of it: starting 2 workers, their first
    tasks and closing them took 11 s spawned and 1.3 s forked here (load ~6; a spawned worker
    imports for ~2.7 s and its nanny waits ~3 s for it to exit).  Safe here: the tasks use no
    GPU or OpenMP pool, and rerun drops a forked child's inherited recordings itself
    (os.register_at_fork in rerun/__init__.py)."""
    import dask

    if sys.platform.startswith("linux") and FORK_ENV not in os.environ:
        dask.config.set({"distributed.worker.multiprocessing-method": "fork"})
        global _AT_FORK
        if not _AT_FORK:
            os.register_at_fork(after_in_child=_worker_signals)
            _AT_FORK = True


_AT_FORK = False


def _worker_signals() -> None:
    """In a process forked from the client (a worker, also one a nanny restarts later): Ctrl-C
    ignored, as a spawned worker has it (the client stops the cluster), and SIGTERM back to
    its default, so the nanny's terminate ends the worker instead of raising the client's
    KeyboardInterrupt in it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def bad_scheduler_address(address: str) -> str | None:
    """Why `address` is no Dask scheduler address (a one-line message), or None: a known
    scheme (tcp:// when none is given) and, for tcp and tls, host:port."""
    from distributed.comm import registry
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, loc = parse_address(address)
        if scheme not in registry.backends:
            return f"--scheduler {address}: unknown scheme {scheme}:// (expected one of {', '.join(sorted(registry.backends))})"
        if scheme in ("tcp", "tls") and not 0 < parse_host_port(loc)[1] < 65536:
            raise ValueError("the port must be in 1..65535")
    except ValueError as e:
        return f"--scheduler {address}: not a Dask scheduler address ({e}); expected e.g. tcp://127.0.0.1:8786"
    return None


def _connect(scheduler: str, timeout_s: float):
    """A Client of the scheduler at `scheduler` (a well-formed address); ClusterUnavailable
    when it cannot be reached, or when tls:// finds no credentials in the Dask configuration."""
    from dask.distributed import Client

    try:
        return Client(scheduler, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError, ValueError) as e:
        raise ClusterUnavailable(
            f"--scheduler {scheduler}: cannot reach the Dask scheduler within {timeout_s:g} s ({type(e).__name__})"
        ) from None
    except TypeError:  # distributed: "TLS expects a `ssl_context` argument ..."
        if not scheduler.startswith("tls://"):
            raise
        raise ClusterUnavailable(
            f"--scheduler {scheduler}: no TLS credentials for this client; set "
            "distributed.comm.tls.ca-file, distributed.comm.tls.client.cert and "
            "distributed.comm.tls.client.key in the Dask configuration"
        ) from None


def quiet_distributed() -> None:
    """No more log lines from Dask in this process: called when the cluster is lost or being
    closed, when its tracebacks (a reconnecting client cancelled, a heartbeat to a scheduler
    that is going) say nothing the one-line result does not."""
    for name in ["distributed", *logging.root.manager.loggerDict]:
        if name == "distributed" or name.startswith("distributed."):
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)


# the batch systems of dask-jobqueue (the `hpc` extra): --cluster KIND -> its cluster class
BATCH_CLUSTERS = {"slurm": "SLURMCluster", "pbs": "PBSCluster", "lsf": "LSFCluster", "sge": "SGECluster"}
HPC_EXTRA = "pip install 'brake-squeal[hpc]'"


def job_options(kind: str, options: dict) -> dict:
    """The keyword arguments of dask-jobqueue's cluster class for `kind`: `options` (from
    --cluster-option or Cluster(options=...)) over Dask's configuration (jobqueue.KIND in
    ~/.config/dask/jobqueue.yaml, read by dask-jobqueue itself).  Where neither sets them: a
    job of 1 core and 2GB, and one single-threaded worker process per core (the tasks are
    single-threaded)."""
    import dask

    conf = dask.config.get(f"jobqueue.{kind}", default={}) or {}
    kw = {k.replace("-", "_"): v for k, v in options.items()}
    if kw.get("cores") is None and conf.get("cores") is None:
        kw["cores"] = 1
    if kw.get("memory") is None and conf.get("memory") is None:
        kw["memory"] = "2GB"
    if kw.get("processes") is None and conf.get("processes") is None:
        kw["processes"] = kw.get("cores") or conf.get("cores")
    return kw


def workers_per_job(kind: str, options: dict) -> int:
    """Dask worker processes in one job of a batch cluster."""
    import dask

    kw = job_options(kind, options)
    return int(kw.get("processes") or dask.config.get(f"jobqueue.{kind}.processes", default=1) or 1)


def _job_cluster(kind: str, jobs: int, options: dict, adapt: tuple[int, int] | None):
    """dask-jobqueue's cluster for `kind`, its jobs submitted (`jobs` of them, or adaptive
    between adapt = (min, max) jobs).  Bad options are StudyError (exit 2); a batch system
    that refuses the first submission is ClusterUnavailable (exit 3)."""
    from ..errors import StudyError

    main = threading.current_thread() is threading.main_thread()
    ctrl_c = signal.getsignal(signal.SIGINT) if main else None
    try:
        import dask_jobqueue
    except ImportError:
        raise StudyError("--cluster", kind, f"needs dask-jobqueue, which is not installed: {HPC_EXTRA}") from None
    finally:  # importing it makes Ctrl-C a silent sys.exit() (dask_jobqueue/runner.py): Ctrl-C stays ours
        if main and ctrl_c is not None:
            signal.signal(signal.SIGINT, ctrl_c)
    kw = job_options(kind, options)
    try:
        cluster = getattr(dask_jobqueue, BATCH_CLUSTERS[kind])(**kw)
    except (TypeError, ValueError) as e:  # an unknown keyword, cores without memory, ...
        raise StudyError(
            "--cluster-option",
            kind,
            f"{e} (keys: the arguments of dask_jobqueue."
            f"{BATCH_CLUSTERS[kind]}, e.g. cores, memory, walltime, queue, account)",
        ) from None
    try:
        if adapt:
            cluster.adapt(minimum_jobs=adapt[0], maximum_jobs=adapt[1])
        else:  # cluster.scale(jobs=...), but submitted here: a refused job raises instead of being logged
            while len(cluster.worker_spec) < jobs:
                cluster.worker_spec.update(cluster.new_worker_spec())
            cluster.sync(cluster._correct_state)
    except Exception as e:
        try:
            cluster.close()
        except Exception:
            pass
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        raise ClusterUnavailable(
            f"--cluster {kind}: the batch system refused the worker job: {lines[-1] if lines else type(e).__name__}"
        ) from None
    return cluster


def make_client(
    workers: int,
    scheduler: str | None,
    timeout_s: float = 10.0,
    kind: str = "local",
    options: dict | None = None,
    adapt: tuple[int, int] | None = None,
):
    """(client, where): a Client of the scheduler at `scheduler`, of a batch cluster whose
    `workers` jobs (or `adapt` = (min, max) jobs) dask-jobqueue submits (kind slurm, pbs, lsf,
    sge), or of the embedded LocalCluster of `workers` processes."""
    from dask.distributed import Client, LocalCluster
    from distributed.security import Security

    if scheduler:
        return _connect(scheduler, timeout_s), scheduler
    if kind != "local":
        cluster = _job_cluster(kind, workers, options or {}, adapt)
        jobs = f"{adapt[0]}-{adapt[1]} jobs, adaptive" if adapt else f"{workers} jobs"
        return Client(cluster), f"{type(cluster).__name__}({jobs} of {workers_per_job(kind, options or {})} workers)"
    _fork_workers()
    # Worker processes inherit an ignored SIGINT: Ctrl-C (which reaches the whole process group)
    # interrupts the client, which stops the cluster, instead of printing a traceback per worker.
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        # TLS with temporary credentials: only this process (which holds the key) can reach the
        # scheduler, not every local user; Dask's HTTP servers (always started) on random
        # 127.0.0.1 ports instead of 8787
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
            security=Security.temporary(),
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
        )
    finally:
        signal.signal(signal.SIGINT, old)
    client = Client(cluster)
    return client, f"LocalCluster({workers} workers)"


def probe_store_fs(root: str) -> None:
    """What the run store needs of the file system under `root`, tried on a scratch folder at
    the start of a run on a batch cluster (whose results folder is a shared file system as a
    rule): flock (one writer per study folder) and an atomic rename over an existing file
    (every table, journal part and recording) are needed: ClusterUnavailable naming the one
    missing; hard links (a study folder's recordings are links into the run store) are not:
    without them a warning says the recordings are copied.  Leaves nothing behind."""
    import fcntl
    import shutil
    import tempfile

    Path(root).mkdir(parents=True, exist_ok=True)
    d = Path(tempfile.mkdtemp(prefix=".fs-probe-", dir=root))
    try:
        a, b = d / "a", d / "b"
        a.write_bytes(b"a")
        b.write_bytes(b"b")
        try:
            os.link(a, d / "c")
        except OSError as e:
            print(
                f"warning: {root}: no hard links on this file system ({e.strerror or e}): each study "
                "folder's recordings are copies of the run store's (twice the disk)",
                file=sys.stderr,
            )
        for feature, step in (
            ("flock (file locks)", lambda: _flock_once(a, fcntl)),
            ("atomic rename over an existing file", lambda: os.replace(a, b)),
        ):
            try:
                step()
            except OSError as e:
                raise ClusterUnavailable(
                    f"{root}: the file system does not support {feature} "
                    f"({e.strerror or e}), which the results folder needs; "
                    "use --results on a file system that does (docs/cluster.md)"
                ) from None
        if b.read_bytes() != b"a" or a.exists():
            raise ClusterUnavailable(
                f"{root}: a rename over an existing file did not replace it; "
                "the results folder needs atomic rename (docs/cluster.md)"
            )
    finally:
        shutil.rmtree(d, ignore_errors=True)


def _flock_once(path: Path, fcntl) -> None:
    with open(path, "rb") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def shared_fs_root(results) -> str:
    """The results root as the workers are told it with --shared-fs: its absolute path (a
    worker's working folder is not the client's)."""
    return str(Path(results).resolve())


def check_shared_fs(client, root: str, token: str) -> None:
    """Before any task is submitted: every worker of the cluster must see the token file the
    client wrote under `root`/.runs/ (tasks check it again, for workers that join later).
    Raises ClusterUnavailable naming the folder and the first worker that does not."""
    seen = client.run(tasks.sees_shared_fs, root, token)
    for worker, ok in sorted(seen.items()):
        if not ok:
            raise ClusterUnavailable(str(tasks.not_visible(root, token, worker)))


class Job(NamedTuple):
    """One task of a plan: its kind ("cea", "transient", or a one-task-a-study analysis), the
    plan's item it computes (a chunk, a batch, a run), the function and its arguments, and its
    Dask key (a content hash: the same work on a shared scheduler is one task)."""

    kind: str
    item: Any
    fn: Any
    args: tuple
    key: str


@dataclass
class RecordingBudget:
    """How many more recordings a study run may write (max_recordings), or None: no limit."""

    left: int | None

    def take(self, run_ids: list[str]) -> list[str]:
        """The first of `run_ids` that fit in what is left (and take them from it)."""
        if self.left is None:
            return run_ids
        kept = run_ids[: self.left]
        self.left -= len(kept)
        return kept


def _jobs(plan: Plan, shared: tuple[str, str] | None = None):
    """The Job of each missing task of the plan; `shared` = (results root, token) with --shared-fs."""
    study = plan.study
    cp = plan.cea
    if cp is not None:
        L = cp.line_length
        for ch in plan.todo_chunks:
            sl = slice(ch.start, ch.stop)
            cols = {k: v[sl] for k, v in cp.columns.items()}
            yield Job(
                "cea",
                ch,
                tasks.cea_task_for_store,
                (
                    cp.friction,
                    cols,
                    cp.run_id[sl],
                    cp.line_id[ch.start // L : ch.stop // L],
                    cp.axis,
                    L,
                    bool(study.cea["onsets"]),
                ),
                ch.key,
            )
    # with --shared-fs the task writes into one results root and returns digests, not bytes:
    # another task (key) than the same runs' without, or with another root or client (its
    # token names the staging folder), on a shared scheduler
    fs = "" if shared is None else "-fs-" + hashlib.sha256("\0".join(shared).encode()).hexdigest()[:12]
    for b in plan.batches:
        args = (study.name, b.runs, b.policy) if shared is None else (study.name, b.runs, b.policy, shared)
        yield Job("transient", b, tasks.transient_batch_task, args, b.key + fs)
    for a, r in plan.todo_whole:
        yield Job(a, r, whole_study()[a].task, (r,), f"{a.replace('_', '-')}-{r.run_id}")


def _in_process(jobs):
    """((kind, item), result, error) of each job, computed here in turn.  An exception is the
    task's failure, as on a worker.  Ctrl-C and SIGTERM are held while a task runs and raise
    KeyboardInterrupt once its result has been handed over (and journaled): a KeyboardInterrupt
    raised inside the compiled solver's return to Python crashes the process (SIGSEGV), which
    is why the cluster's workers ignore SIGINT."""
    held: list[int] = []

    def hold(signum, frame):
        held.append(signum)

    for kind, item, fn, args, _ in jobs:
        if held:
            raise KeyboardInterrupt
        # a signal ignored when the command started (`nohup ... &`) stays ignored
        old = (
            {
                s: signal.signal(s, hold)
                for s in (signal.SIGINT, signal.SIGTERM)
                if signal.getsignal(s) is not signal.SIG_IGN
            }
            if threading.current_thread() is threading.main_thread()
            else {}
        )
        try:
            out, err = fn(*args), None
        except Exception as e:
            out, err = None, f"{type(e).__name__}: {e}"
        finally:
            for s, h in old.items():
                signal.signal(s, h)
        yield (kind, item), out, err
    if held:
        raise KeyboardInterrupt


def submit(client, job: Job, priority: float = 0):
    """The job's future on the cluster (its key is its content hash); `job` a Job or a tuple
    of its fields.  Dask runs the tasks of higher `priority` first (those of one priority in
    the order submitted)."""
    _, _, fn, args, key = job
    return client.submit(fn, *args, key=key, pure=False, priority=priority)


def journal(runs, kind: str, item, out, err, counts: Counts, progress, budget: RecordingBudget | None) -> None:
    """A finished task's result (or error) into the run store's journal, counted."""
    if kind == "cea":
        _cea_done(runs, item, out, err, counts, progress)
    elif kind in whole_study():
        _whole_done(runs, kind, item, out, err, counts, progress)
    else:
        _transient_done(runs, item, out, err, counts, progress, budget)


def _on_cluster(client, jobs):
    futures = {submit(client, job): (job[0], job[1]) for job in jobs}
    for fut, out, err in _completed(client, list(futures)):
        yield futures.pop(fut), out, err


def run_plan(
    plan: Plan, store: ResultStore, client, counts: Counts, progress: Progress, shared: tuple[str, str] | None = None
) -> None:
    """Submit the plan's missing tasks (or, with an InProcess client, compute them here);
    journal each result into the run store as it arrives, and now and then publish the study's
    tables from it.  `shared` = (results root, token): --shared-fs, the transient tasks write
    their recordings themselves (check_shared_fs has run)."""
    runs = store.runs
    budget = RecordingBudget(plan.recordings_left)  # with max_recordings: what this run may still write
    jobs = list(_jobs(plan, shared))
    results = _in_process(jobs) if isinstance(client, InProcess) else _on_cluster(client, jobs)

    t_start = last_flush = time.monotonic()
    flush_cost = 0.0
    finished = 0
    for (kind, item), out, err in results:
        finished += 1
        journal(runs, kind, item, out, err, counts, progress, budget)
        progress.update()
        # merging and publishing rewrite tables: keep them to a small share of the run (the
        # journal is already safe on disk; this only makes the rows visible in the study's
        # tables), and skip one that the final merge would follow within FLUSH_EVERY_S
        now = time.monotonic()
        left_s = (now - t_start) / finished * (len(jobs) - finished)
        if now - last_flush > max(FLUSH_EVERY_S, 10 * flush_cost) and left_s > FLUSH_EVERY_S:
            t0 = time.monotonic()
            runs.flush()
            views.publish(plan, store)
            flush_cost = time.monotonic() - t0
            last_flush = time.monotonic()
    runs.flush()


class _Watch:
    """Raises ClusterUnavailable when the cluster has had no worker for LOST_AFTER_S (every
    worker dead: the tasks, or a result that lived on a dead worker, would wait for ever) or
    the scheduler cannot be reached."""

    def __init__(self, client):
        self.client = client
        self.last_check = time.monotonic()
        self.no_workers_since = None
        # a batch cluster's jobs may wait in the queue for long: none is lost before its first worker
        self.waiting = getattr(getattr(client, "cluster", None), "job_cls", None) is not None

    def check(self) -> None:
        now = time.monotonic()
        if now - self.last_check < CHECK_WORKERS_S:
            return
        self.last_check = now
        try:
            n = len(self.client.scheduler_info()["workers"])
        except Exception as e:  # the scheduler is gone
            raise _lost(self.client, type(e).__name__) from None
        if n:
            self.no_workers_since, self.waiting = None, False
        elif self.waiting:
            return
        elif self.no_workers_since is None:
            self.no_workers_since = now
        elif now - self.no_workers_since > LOST_AFTER_S:
            raise ClusterUnavailable(
                f"no Dask worker for {LOST_AFTER_S:g} s: the cluster is lost; "
                "finished runs are kept, rerun when workers are back"
            )


def _lost(client, reason: str) -> ClusterUnavailable:
    """The cluster went away (`reason`: the connection to the scheduler lost, a task cancelled
    by Dask, not by this client, which never cancels): the runs in flight did not fail."""
    quiet_distributed()  # the client's reconnection attempts would print their tracebacks
    address = getattr(getattr(client, "scheduler", None), "address", None) or "(address unknown)"
    return ClusterUnavailable(f"lost the Dask scheduler {address} ({reason}); finished runs are kept")


def _completed(client, futures: list):
    """(future, result, error) as the futures finish; raises ClusterUnavailable when the
    cluster is lost."""
    from dask.distributed import as_completed
    from distributed.client import FutureCancelledError

    watch = _Watch(client)
    ac = as_completed(futures)
    # the futures from here on only in `ac`, which drops each as it is yielded: a future
    # held keeps its result (a batch's recordings, MBs) in its worker's memory to the end
    futures.clear()
    while not ac.is_empty():
        if not ac.has_ready():
            time.sleep(0.02)
            watch.check()
            continue
        fut = next(ac)  # one at a time: a batch of them, held while the first is journaled, held theirs
        while True:
            try:
                out = fut.result(timeout=CHECK_WORKERS_S)
            except FutureCancelledError as e:  # not by this client: the scheduler is gone
                raise _lost(client, e.reason) from None
            except Exception as e:
                if isinstance(e, TimeoutError) and fut.status != "error":
                    watch.check()  # its result was on a worker that died: being recomputed
                    continue
                out, err = None, f"{type(e).__name__}: {e}"  # the task died (worker lost, ...)
            else:
                err = None
            yield fut, out, err
            break
        del fut, out


def _cea_done(runs, chunk, out, err, counts: Counts, progress: Progress) -> None:
    what = f"cea points {chunk.start}-{chunk.stop}"
    if err is None:  # a line's failed onset search fails the chunk (found on the worker: lines may come encoded)
        err = out.line_error
    # the lines go last: a chunk counts as done only when its lines are in, so a kill
    # between the writes recomputes the chunk instead of losing its onsets
    if out is not None:
        runs.add("cea", out.cea)
        runs.add("onsets", out.onsets)
        runs.add("lines", out.lines)
    if err:
        counts.failed += 1
        counts.failures.append((what, err))
        progress.failure(what, err)
    else:
        counts.done += 1


def _whole_done(runs, analysis, run, out, err, counts: Counts, progress: Progress) -> None:
    """A one-task-per-study analysis (onset_curve, orbits): its rows, or its failure (it is
    then computed again next time)."""
    if err is None:
        runs.add(analysis, out)
        counts.done += 1
    else:
        what = f"{analysis.replace('_', ' ')} {run.run_id}"
        counts.failed += 1
        counts.failures.append((what, err))
        progress.failure(what, err)


NOT_VISIBLE = f"{tasks.SharedFsNotVisible.__name__}: "


def _transient_done(
    runs, batch, out, err, counts: Counts, progress: Progress, budget: RecordingBudget | None = None
) -> None:
    """A batch's results: its recordings first (a row in the store means its recording is
    too), then one journal part per table.  A task that died fails each of its runs.
    `budget`: how many more recordings may be written (max_recordings)."""
    if err and err.startswith(NOT_VISIBLE):  # --shared-fs on a worker that does not see the root
        raise ClusterUnavailable(err[len(NOT_VISIBLE) :])
    if err:
        out = _failed_batch(batch.runs, err)
    recs = out.recorded if out.shared else out.rrds
    kept = budget.take(list(recs)) if budget is not None else list(recs)
    if len(kept) < len(recs):  # max_recordings: the first ones are kept
        if out.shared:
            for rid in recs:
                if rid not in kept:
                    runs.staged_recording_path(rid, out.token).unlink(missing_ok=True)
        recs = {rid: recs[rid] for rid in kept}
    if out.shared:
        for rid in runs.journal_recordings(recs, out.token):
            print(
                f"warning: run {rid}: its recording, written by a worker, is not in {runs.recording_path(rid).parent} "
                "with the size the worker reported; the run is computed again next time",
                file=sys.stderr,
            )
    elif recs:
        runs.write_recordings(recs)
    runs.add("events", out.events)
    runs.add("transient", out.rows)
    _count_runs(out.rows, counts, progress)


def _failed_batch(runs: list, err: str):
    """The output of a batch whose task died (`err`): a failed row for each of its runs."""
    return tasks.BatchOutput(pa.Table.from_pylist([tasks.failed_row(r, err) for r in runs]), None)


def _count_runs(rows: pa.Table, counts: Counts, progress: Progress | None, only: set | None = None) -> None:
    """Each run of `rows` (those of `only`, if given) counted done or failed; a failure also
    shown on `progress`, if given."""
    for rid, status, message in zip(*(rows.column(c).to_pylist() for c in ("run_id", "status", "message"))):
        if only is not None and rid not in only:
            continue
        if status == "ok":
            counts.done += 1
        else:
            counts.failed += 1
            counts.failures.append((f"run {rid}", f"{status}: {message}"))
            if progress is not None:
                progress.failure(f"run {rid}", f"{status}: {message}")


def count_shared(runs: list, out, err, counts: Counts) -> None:
    """`runs` of a study that another study's task computed (its result `out` or its error
    `err`, which that study journals): counted for this one as well, done or failed as their
    rows say; nothing journaled again, no failure shown twice."""
    rows = _failed_batch(runs, err).rows if err else out.rows
    _count_runs(rows, counts, None, {r.run_id for r in runs})
