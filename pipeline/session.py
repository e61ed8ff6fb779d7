"""A study run from Python: `run(study)` plans it, locks its folder, computes the missing runs
on Dask (or in this process when that is cheaper), journals every finished task, publishes the
study's tables, draws its figures and writes its manifest.  `pipeline run` is this function
with its arguments parsed.

Failures are exceptions with the exit status the command line gives them (pipeline.errors):
bad input or a locked study `StudyError` / `StudyLocked` (2), an unreachable or lost cluster
`ClusterUnavailable` (3), a damaged file `Damaged` (3), Ctrl-C `Interrupted` (130, with the
command that resumes); a study whose runs failed is no exception: its result says so.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import platform
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import squeal

from .errors import ClusterUnavailable, Interrupted
from .store import DEFAULT_ROOT, ResultStore
from .study import Study, load_study

PROJECT_ROOT = Path(__file__).resolve().parent.parent
COMPILING = "compiling the numerical kernels with numba, once (they are cached)"


def compile_once(stream=None, study: Study | None = None) -> bool:
    """With a cold numba cache (a fresh clone, an edited solver), compile the kernels the
    study needs (every kernel without one) here, once, before the workers start: they then
    load them from the cache instead of each compiling them at the same time, silently.  A
    line per kernel, with its seconds, on `stream` (stderr) while it compiles.  Returns
    whether it compiled."""
    from squeal import warmup

    names = warmup.kernels_for(study.analyses, bool(study.transient.get("lyapunov", True))) if study else None
    cold = warmup.cold_kernels(names)
    if not cold:
        return False
    stream = stream or sys.stderr
    print(f"{COMPILING}: {len(cold)} kernel{'s' * (len(cold) != 1)}", file=stream, flush=True)
    t_all = time.perf_counter()
    for name in cold:
        print(f"  {warmup.KERNELS[name][0]} ...", end="", file=stream, flush=True)
        t0, c0 = time.perf_counter(), time.process_time()
        warmup.compile_kernel(name)
        print(f" {time.perf_counter() - t0:.1f} s ({time.process_time() - c0:.1f} s CPU)", file=stream, flush=True)
    print(f"compiled in {time.perf_counter() - t_all:.0f} s", file=stream, flush=True)
    return True


class Cluster:
    """Where a study's tasks run: the embedded local cluster of `workers` processes, the Dask
    scheduler at `scheduler`, or a batch cluster (kind "slurm", "pbs", "lsf" or "sge") whose
    `workers` worker jobs dask-jobqueue submits; started on first need and shared by the
    studies run with it; a plan too small to pay for a cluster runs in this process instead.
    A context manager (closing it cancels every job it submitted):

        with pipeline.Cluster(workers=2) as cluster:
            for study in studies:
                pipeline.run(study, cluster=cluster)

    shared_fs: the workers see the results root at the same absolute path and write the
    recordings themselves (checked on every worker before the first task); the default for a
    batch cluster, whose results folder is then also probed for what the run store needs.
    options: a batch cluster's job (cores, memory, walltime, queue, account, ...: the
    arguments of dask-jobqueue's cluster class) over Dask's configuration (jobqueue.yaml).
    adapt: (min, max) jobs, scaled with the load, instead of `workers` jobs."""

    def __init__(
        self,
        workers: int = 2,
        scheduler: str | None = None,
        shared_fs: bool | None = None,
        kind: str = "local",
        options: dict | None = None,
        adapt: tuple[int, int] | None = None,
    ):
        from .compute.execute import BATCH_CLUSTERS, bad_scheduler_address
        from .errors import StudyError

        if workers < 1:
            raise StudyError(f"--workers {workers}", "", "must be >= 1")
        if scheduler and (bad := bad_scheduler_address(scheduler)):
            raise StudyError(f"--scheduler {scheduler}", "", bad.split(": ", 1)[1])
        if kind != "local" and kind not in BATCH_CLUSTERS:
            raise StudyError("--cluster", "", f"{kind!r}: expected local, {', '.join(BATCH_CLUSTERS)}")
        if kind != "local" and scheduler:
            raise StudyError("--cluster", kind, "starts its own scheduler: not with --scheduler")
        if (options or adapt) and kind == "local":
            raise StudyError(
                "--cluster-option" if options else "--adapt", "", "only with --cluster slurm, pbs, lsf or sge"
            )
        if adapt is not None and not (len(adapt) == 2 and 0 <= adapt[0] <= adapt[1] and adapt[1] >= 1):
            raise StudyError("--adapt", "", f"{adapt}: expected MIN,MAX jobs with 0 <= MIN <= MAX and MAX >= 1")
        self.workers, self.scheduler, self.kind = workers, scheduler, kind
        self.options, self.adapt = dict(options or {}), tuple(adapt) if adapt else None
        self.shared_fs = self.batch if shared_fs is None else shared_fs
        self.client, self.where = None, None
        self._closing = None
        self._tokens = {}  # shared_fs: results root -> (RunStore, token) the workers were checked with
        self._probed = set()  # results roots whose file system was probed (batch clusters)

    @property
    def batch(self) -> bool:
        """Whether the workers are batch jobs (dask-jobqueue)."""
        return self.kind != "local"

    def batch_s(self) -> float | None:
        """The estimated seconds of work per transient task on this cluster: None (the plan's
        default) but on a batch cluster, where it grows with the workers so that one client
        keeps them busy (compute.plan.batch_target_s)."""
        if not self.batch:
            return None
        from .compute.execute import workers_per_job
        from .compute.plan import batch_target_s

        jobs = self.adapt[1] if self.adapt else self.workers
        return batch_target_s(jobs * workers_per_job(self.kind, self.options))

    def __enter__(self) -> Cluster:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def get(self, plan=None):
        """(client, where): the runner for `plan`, and what the manifest calls it."""
        from .compute.execute import InProcess, runs_in_process

        compile_once(study=plan.study if plan is not None else None)  # what this study needs, if cold
        if plan is not None and runs_in_process(plan, self.scheduler):
            return InProcess(), InProcess.where
        return self.start()

    def start(self):
        """(client, where) of the cluster itself, started on first need (the kernels it
        needs compiled by then: compile_once)."""
        from .compute.execute import make_client

        if self.client is None:
            self.client, self.where = make_client(
                self.workers, self.scheduler, kind=self.kind, options=self.options, adapt=self.adapt
            )
        return self.client, self.where

    def shared(self, client, results) -> tuple[str, str] | None:
        """With shared_fs on a cluster: (results root, token) for the tasks, once every worker
        was seen to find the token file under the root's .runs/ (ClusterUnavailable if one does
        not); None otherwise (in this process the client writes, as without)."""
        from .compute.execute import InProcess, check_shared_fs, probe_store_fs, shared_fs_root
        from .store import RunStore

        if isinstance(client, InProcess):
            return None
        root = shared_fs_root(results)
        if self.batch and root not in self._probed:  # flock, atomic rename (hard links: a warning)
            probe_store_fs(root)
            self._probed.add(root)
        if not self.shared_fs:
            return None
        if root not in self._tokens:
            runs = RunStore(root)
            token = runs.write_shared_fs_token()
            self._tokens[root] = (runs, token)
            check_shared_fs(client, root, token)
        return root, self._tokens[root][1]

    def close_soon(self) -> None:
        """Start closing the cluster in a thread (the last study has all its results): the
        workers' shutdown (~1 s here) then overlaps the publishing and the figures;
        close() waits for it."""
        if self.client is None or self._closing is not None:
            return
        import threading

        self._closing = threading.Thread(target=self._close, name="close-cluster", daemon=True)
        self._closing.start()

    def close(self) -> None:
        if self._closing is not None:
            self._closing.join()
        else:
            self._close()
        # after the workers: a task still running (Ctrl-C, a lost cluster) would write its
        # staging folder again
        for runs, token in self._tokens.values():
            runs.remove_shared_fs_token(token)
        self._tokens = {}
        self.client, self._closing = None, None

    def _close(self) -> None:
        """Close the client and the embedded cluster, Dask's loggers quiet first (in this
        process: the scheduler, the nannies, the client; and in the cluster's own workers):
        the tracebacks of a heartbeat or a reconnection racing the close say nothing."""
        if self.client is not None:
            from .compute.execute import quiet_distributed

            try:
                quiet_distributed()
                cluster = self.client.cluster
                if cluster is not None and self.client.status == "running":
                    self.client.run(quiet_distributed)
                self.client.close()
                if cluster is not None:
                    cluster.close()
            except Exception:
                pass


@dataclass(frozen=True)
class RunResult:
    """What `run` did: the study, its folder, the state the manifest records ("finished"), the
    task counts, and the exit status the command line gives it (0 all ok, 1 some runs failed)."""

    study: Study
    folder: Path
    state: str
    counts: object  # compute.execute.Counts
    exit_code: int
    command: str = field(repr=False, default="")

    @property
    def summary(self) -> str:
        c = self.counts
        of = f" of {c.total} CEA tasks and transient runs" + (f" ({c.what})" if c.what else "")
        return f"{c.done} done, {c.cached} cached ({c.failed_cached} of them failed), {c.failed} failed{of}"

    @property
    def results(self):
        """The study's results (pipeline.Results): its tables, history and recordings."""
        from .results import Results

        return Results(ResultStore(self.folder.parent, self.study.name))

    @property
    def tables(self) -> dict:
        """The study's published tables (pandas), by name."""
        return self.results.tables


def versions() -> dict[str, str]:
    out = {}
    for pkg in ("brake-squeal", "numpy", "scipy", "numba", "dask", "distributed", "pandas", "pyarrow", "rerun-sdk"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _git_commit() -> str | None:
    try:
        r = subprocess.run(
            ["git", "-C", str(PROJECT_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        if r.returncode == 0:
            dirty = subprocess.run(
                ["git", "-C", str(PROJECT_ROOT), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                timeout=5,
            ).stdout.strip()
            return r.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return None


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def run_command(
    study: Study, results: str | Path = DEFAULT_ROOT, cluster: Cluster | None = None, force: bool = False
) -> str:
    """The `pipeline run` command line of a run, with every option that changes what it plans
    or where it writes: for the manifest, and (without --force) as the hint that resumes it."""
    parts = ["pipeline", "run", study.source]
    for k in study.unset:
        parts += ["--unset", k]
    for s in study.overrides:
        parts += ["--set", s]
    if str(results) != DEFAULT_ROOT:
        parts += ["--results", str(results)]
    if cluster is not None:
        parts += _cluster_args(cluster)
    if force:
        parts.append("--force")
    return shlex.join(parts)


def study_values(st: Study) -> dict:
    """The resolved study as a flat {"model.mu": 0.4, "sweep.mu": [...], ...} map: what each
    history entry records, so that `pipeline history` shows what changed from one run to the next."""
    import tomllib

    def flat(d: dict, pre: str = "") -> dict:
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{pre}{k}.") if isinstance(v, dict) else {f"{pre}{k}": v})
        return out

    return flat(tomllib.loads(st.resolved_toml()))


def _cluster_args(cluster: Cluster) -> list[str]:
    """The options of `pipeline run` that make `cluster` again."""
    parts = []
    if cluster.scheduler:
        parts += ["--scheduler", cluster.scheduler]
    if cluster.batch:
        parts += ["--cluster", cluster.kind]
        for k, v in cluster.options.items():
            parts += ["--cluster-option", f"{k}={v if isinstance(v, str) else json.dumps(v)}"]
    if cluster.adapt:
        parts += ["--adapt", f"{cluster.adapt[0]},{cluster.adapt[1]}"]
    elif not cluster.scheduler and cluster.workers != 2:
        parts += ["--workers", str(cluster.workers)]
    if cluster.shared_fs != cluster.batch:
        parts.append("--shared-fs" if cluster.shared_fs else "--no-shared-fs")
    return parts


def _manifest_base(st: Study) -> dict:
    """What a study's manifest says of the study and of the software that ran it."""
    v = versions()
    return {
        "study": st.name,
        "source": st.source,
        "overrides": list(st.overrides),
        "unset": list(st.unset),
        "description": st.description,
        "project_version": v["brake-squeal"],
        "model_version": squeal.MODEL_VERSION,
        "git_commit": _git_commit(),
        "packages": v,
        "python": platform.python_version(),
        "host": platform.node(),
    }


def run(
    study: Study | str | Path,
    *,
    results: str | Path = DEFAULT_ROOT,
    workers: int = 2,
    scheduler: str | None = None,
    force: bool = False,
    shared_fs: bool | None = None,
    progress: bool | Callable = True,
    cluster: Cluster | None = None,
    last: bool = True,
) -> RunResult:
    """Run a study (a Study, or the path of a study file) into `results`/<name>/: the runs it
    lacks are computed on `workers` local processes, or on the Dask scheduler at `scheduler`,
    or on `cluster` (shared by several studies); the cached ones are taken from the run store.

    progress: True prints the status line on stderr (as `pipeline run`), False only the plan
    and the failures, a callable is called with the task counts at every update instead.
    last: with a `cluster` given, whether this is its last study (its workers then close while
    the tables and figures are written).
    Returns a RunResult; raises the errors of pipeline.errors (module docstring)."""
    st = study if isinstance(study, Study) else load_study(study)
    own = cluster is None
    cl = Cluster(workers, scheduler, shared_fs) if own else cluster
    try:
        return _run(st, results, cl, force, progress, last or own)
    finally:
        if own:
            cl.close()


def _run(st: Study, results, cluster: Cluster, force: bool, progress, last: bool) -> RunResult:
    from .compute.execute import Counts
    from .compute.plan import make_plan

    store = ResultStore(results, st.name)
    t0 = time.perf_counter()
    # planning writes no result (only the run store's cache of hashed recordings)
    plan = make_plan(st, store, force=force, batch_s=cluster.batch_s())
    phases = {"plan": time.perf_counter() - t0}
    if plan.has_work:  # before anything is written: an unreachable cluster leaves no trace,
        t0 = time.perf_counter()
        client, _ = cluster.get(plan)
        phases["cluster_start"] = time.perf_counter() - t0
        if plan.todo_runs:  # nor does a --shared-fs that the workers do not see (but its token file)
            cluster.shared(client, results)
    store.lock()
    try:
        counts, state, error = Counts(), "finished", None
        entry, history = _begin_entry(st, store, results, cluster, force, phases)
        made = {"plan": plan}  # the plan made under the lock, once there is one
        try:
            _compute_and_publish(st, store, cluster, counts, entry, force, progress, last, made)
        except KeyboardInterrupt:
            state = "interrupted"
            _keep_finished(store, made["plan"])
        except ClusterUnavailable as e:
            state, error = "failed", str(e)
            _keep_finished(store, made["plan"])
        except BaseException as e:  # disk full, ...: the manifest says so, the caller reports it
            state, error = "failed", f"{type(e).__name__}: {e}"
            raise
        finally:
            _write_manifest(st, store, entry, history, counts, state, error)
    finally:
        store.unlock()
    resume = run_command(st, results, cluster)
    if state == "interrupted":
        raise Interrupted(
            f"interrupted after {counts.done} of the {counts.total - counts.cached} CEA tasks and "
            f"transient runs to compute had finished ({counts.what}; {counts.cached} cached); "
            f"the finished ones are kept in {store.runs.dir}",
            resume,
        )
    if error:  # the cluster was lost: one line, with the command that resumes
        raise ClusterUnavailable(f"{error}; resume with: {resume}")
    return RunResult(
        st, store.dir, state, counts, 1 if (counts.failed or counts.failed_cached) else 0, entry["command"]
    )


def _begin_entry(st: Study, store: ResultStore, results, cluster: Cluster, force: bool, phases: dict):
    """(this run's history entry, the earlier entries): what the manifest will say, begun."""
    entry = {
        "started": _now(),
        "finished": None,
        "state": "running",
        "command": run_command(st, results, cluster, force),
        "study_hash": hashlib.sha256(st.resolved_toml().encode()).hexdigest()[:16],
        "values": study_values(st),
        "cluster": None,
        "workers": 0,
        "compute_s": 0.0,
        "phases_s": phases,  # where the run's time went (compute: first submit to last merge)
    }
    previous = store.previous_manifest()
    _warn_if_other_file(st, store, previous)
    return entry, [h for h in previous.get("history", []) if isinstance(h, dict)]


def _publish_and_draw(st: Study, store: ResultStore, plan, phases: dict) -> None:
    """The study's tables published, its figures and study.rrd drawn from them."""
    from .report import views
    from .report.summary import write_show_text, write_study_figures_or_warn, write_study_recording

    t0 = time.perf_counter()
    tables = views.publish(plan, store)
    write_show_text(plan, store, tables)
    t1 = time.perf_counter()
    write_study_recording(st, store, write_study_figures_or_warn(st, store, views.figure_tables(tables)))
    phases.update(tables=t1 - t0, figures=time.perf_counter() - t1)


def _compute_and_publish(
    st: Study, store: ResultStore, cluster: Cluster, counts, entry: dict, force: bool, progress, last: bool, made: dict
) -> None:
    """Plan again under the lock (with what an interrupted earlier run journaled), compute
    what is missing, publish the tables, draw the figures and study.rrd."""
    from .compute.execute import Progress
    from .compute.plan import make_plan

    store.runs.flush()  # rows journaled by an interrupted earlier run
    plan = made["plan"] = make_plan(st, store, force=force, batch_s=cluster.batch_s())
    counts.start(plan)
    store.write_text(store.study_toml_path, st.resolved_toml())
    bar = Progress(
        counts, quiet=progress is False or callable(progress), callback=progress if callable(progress) else None
    )
    try:
        print(plan.summary(cluster.workers), file=sys.stderr)
        if plan.has_work:
            _compute(plan, store, cluster, counts, bar, entry, last)
    finally:
        bar.close()  # ends the status line: what follows goes on a line of its own
    _publish_and_draw(st, store, plan, entry["phases_s"])


def _warn_if_other_file(st: Study, store: ResultStore, previous: dict) -> None:
    """A study folder written from another study file (two files with one [study] name) is
    replaced: say so, and how to keep both."""
    src = previous.get("source")
    if isinstance(src, str) and src and Path(src).resolve() != Path(st.source).resolve():
        print(
            f"warning: {store.dir} holds the results of {src}, also named {st.name!r}; this run of {st.source} "
            "replaces them (to keep both, give one file another [study] name, or run it with --results DIR)",
            file=sys.stderr,
        )


def _keep_finished(store: ResultStore, plan) -> None:
    """After an interruption or a lost cluster: what finished is merged and published."""
    from .report import views

    store.runs.flush()
    views.publish(plan, store)


def _compute(plan, store: ResultStore, cluster: Cluster, counts, progress, entry: dict, last: bool) -> None:
    """The plan's missing tasks, on the cluster or in this process; what ran where, on how
    many workers and for how long goes into the manifest's `entry`."""
    from .compute.execute import InProcess, run_plan

    client, entry["cluster"] = cluster.get(plan)
    if isinstance(client, InProcess) and not progress.quiet:
        print(
            f"  computed in this process: about {plan.estimate_s(1):.1f} s of work, less than starting a cluster costs",
            file=sys.stderr,
        )
    entry["workers"] = len(client.scheduler_info()["workers"])
    progress.update(force=True)
    t_phase = time.perf_counter()
    run_plan(
        plan, store, client, counts, progress, shared=cluster.shared(client, store.root) if plan.todo_runs else None
    )
    entry["compute_s"] = round(time.perf_counter() - t_phase, 3)  # first submit to last merge
    entry["phases_s"]["compute"] = entry["compute_s"]
    if last:
        cluster.close_soon()


def _write_manifest(
    st: Study, store: ResultStore, entry: dict, history: list, counts, state: str, error: str | None
) -> None:
    entry["phases_s"] = {k: round(v, 3) for k, v in entry.get("phases_s", {}).items()}
    entry.update(
        {
            "finished": _now(),
            "state": state,
            "total": counts.total,
            "done": counts.done,
            "cached": counts.cached,
            "failed": counts.failed,
            "failed_cached": counts.failed_cached,
        }
    )
    if error:
        entry["error"] = error
    store.write_manifest(
        {
            **_manifest_base(st),
            **entry,
            "history": history + [entry],
            "runs": {
                "total": counts.total,
                "done": counts.done,
                "skipped": counts.cached,
                "failed": counts.failed,
                "failed_cached": counts.failed_cached,
            },
        }
    )
