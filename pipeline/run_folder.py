"""A folder of studies run overlapped on one cluster: every study's missing tasks are submitted
up front, and each study is finished (its tables published, its figures, study.rrd and
manifest written) as soon as its own tasks are in, while the workers compute the others.

Each study keeps what `pipeline.run` gives it alone: its folder locked while it runs, the same
plan, tasks and tables, its own manifest, counts and exit status.  A study that cannot start
(locked, damaged) or cannot be finished (a figure's file not written) costs that study only;
an interruption or a lost cluster stops every study not finished yet, each keeping (merged and
published) what finished.  A missing run that an earlier study's task computes is not
submitted again: the later study waits for that task.  The tasks of the study of less
estimated work run first, so that the small studies are finished while the workers compute.
A folder whose studies are all too small for a cluster runs them one after the other in this
process instead (`pipeline.run` each).
"""

from __future__ import annotations

import sys
import time
import traceback

from .errors import ClusterUnavailable, PipelineError
from .session import (
    Cluster,
    RunResult,
    _begin_entry,
    _keep_finished,
    _publish_and_draw,
    _write_manifest,
    compile_once,
)
from .store import ResultStore
from .study import Study


def overlaps(plans, cluster: Cluster) -> bool:
    """Whether a folder run goes overlapped on the cluster: some study of `plans` (an iterable,
    consumed up to the first that does) needs the cluster (too big for this process, or an
    external scheduler)."""
    from .compute.execute import runs_in_process

    return any(p.has_work and not runs_in_process(p, cluster.scheduler) for p in plans)


class _Totals:
    """The task counts of every study of the folder, summed: one status line for all."""

    def __init__(self, members):
        self.members = members

    def __getattr__(self, name):
        if name in ("done", "cached", "failed", "total", "failed_cached"):
            return sum(getattr(m.counts, name) for m in self.members)
        raise AttributeError(name)


class _StudyProgress:
    """A study's view of the folder's status line: its failures named with the study."""

    def __init__(self, name: str, bar):
        self.name, self.bar = name, bar

    def failure(self, what: str, message: str) -> None:
        self.bar.failure(f"{self.name}: {what}", message)


class _Member:
    """One study of the folder run: begun (locked, planned, its tasks submitted), then
    finished (published, drawn, its manifest written) or stopped (what finished kept)."""

    def __init__(self, st: Study, results, cluster: Cluster, force: bool):
        from .compute.execute import Counts

        self.st, self.results, self.cluster, self.force = st, results, cluster, force
        self.store = ResultStore(results, st.name)
        self.counts = Counts()
        self.plan, self.entry, self.history, self.left = None, None, [], 0
        self.t_submit, self.ended = None, False
        self.fresh = False  # rows journaled since its tables were last published

    def begin(self, phases: dict, where: str, workers: int):
        """Lock the folder, plan under the lock, write study.toml; returns the plan (its
        missing tasks are the caller's to submit).  Raises what `pipeline.run` would: with
        nothing written but the lock (released again)."""
        from .compute.execute import RecordingBudget
        from .compute.plan import make_plan

        st, store = self.st, self.store
        store.lock()
        try:
            self.entry, self.history = _begin_entry(st, store, self.results, self.cluster, self.force, phases)
            store.runs.flush()  # rows journaled by an interrupted earlier run
            t0 = time.perf_counter()
            plan = self.plan = make_plan(st, store, force=self.force, batch_s=self.cluster.batch_s())
            phases["plan"] = phases.get("plan", 0.0) + time.perf_counter() - t0
        except BaseException:
            store.unlock()
            raise
        try:
            self.counts.start(plan)
            store.write_text(store.study_toml_path, st.resolved_toml())
            self.budget = RecordingBudget(plan.recordings_left)
            if plan.has_work:
                self.entry["cluster"], self.entry["workers"] = where, workers
        except BaseException as e:
            self._end("failed", f"{type(e).__name__}: {e}")
            raise
        return plan

    def submitted(self, n: int) -> None:
        self.left, self.t_submit = n, time.perf_counter()

    def result(self, kind: str, item, out, err, bar) -> None:
        """A task's result journaled and counted; of kind "shared" (`item` this study's runs in
        an earlier study's task, which journals them), counted only."""
        from .compute.execute import count_shared, journal

        if kind == "shared":
            count_shared(item, out, err, self.counts)
        else:
            journal(self.store.runs, kind, item, out, err, self.counts, _StudyProgress(self.st.name, bar), self.budget)
        self.left -= 1
        self.fresh = True

    def finish(self) -> RunResult:
        """Merge, publish the tables, draw the figures and study.rrd, write the manifest."""
        st, store, c = self.st, self.store, self.counts
        try:
            if self.t_submit is not None:
                store.runs.flush()
                self.entry["compute_s"] = round(time.perf_counter() - self.t_submit, 3)
                self.entry["phases_s"]["compute"] = self.entry["compute_s"]
            _publish_and_draw(st, store, self.plan, self.entry["phases_s"])
        except KeyboardInterrupt:
            self.stop("interrupted", None)
            raise
        except BaseException as e:
            self._end("failed", f"{type(e).__name__}: {e}")
            raise
        self._end("finished", None)
        return RunResult(st, store.dir, "finished", c, 1 if (c.failed or c.failed_cached) else 0, self.entry["command"])

    def stop(self, state: str, error: str | None) -> None:
        """Interrupted, or the cluster lost: what finished is merged and published."""
        try:
            _keep_finished(self.store, self.plan)
        finally:
            self._end(state, error)

    def _end(self, state: str, error: str | None) -> None:
        self.ended = True
        try:
            _write_manifest(self.st, self.store, self.entry, self.history, self.counts, state, error)
        finally:
            self.store.unlock()


def run_folder(studies: list[Study], results, cluster: Cluster, force: bool, quiet: bool, resume: str) -> list:
    """Run `studies` overlapped on `cluster`; returns (name, exit status, summary line) of
    each.  `resume`: the command that resumes the folder (printed on Ctrl-C)."""
    from .compute.execute import Progress

    for st in studies:  # the kernels every study needs, before the workers fork from here
        compile_once(study=st)
    t0 = time.perf_counter()
    client, where = cluster.start()
    start_s = time.perf_counter() - t0
    workers = len(client.scheduler_info()["workers"])
    members, outcome = [], {}
    bar = Progress(_Totals(members), quiet=quiet)
    try:
        waiting = _begin_all(studies, results, cluster, force, client, where, workers, start_s, members, outcome)
        for m in [m for m in members if m.left == 0]:  # nothing to compute: finished while the workers start
            _finish(m, outcome)
        bar.update(force=True)
        _collect(client, waiting, members, outcome, bar, cluster)
    except KeyboardInterrupt:
        bar.close()
        _stop_all(members, outcome, "interrupted", None)
        print(f"\ninterrupted; every finished task is kept. Resume with:\n  {resume}", file=sys.stderr)
    except ClusterUnavailable as e:
        bar.close()
        _stop_all(members, outcome, "failed", str(e))
        print(f"error: {e}; resume with: {resume}", file=sys.stderr)
    else:
        bar.close()
    return [outcome[st.name] for st in studies if st.name in outcome]


def _begin_all(studies, results, cluster, force, client, where, workers, start_s, members, outcome) -> dict:
    """Begin every study and submit its missing tasks; returns {task key: (future, [(member,
    kind, item), ...])}.  Two studies with the same task share its future; a missing run that
    an earlier study's task computes is not submitted again: the later study waits for that
    task (kind "shared", item its runs in it)."""
    from .compute.execute import _jobs, submit

    waiting: dict = {}
    owners: dict = {}  # run_id -> (key, recordings policy, capped) of the task that computes it
    shared = None
    for i, st in enumerate(studies):
        m = _Member(st, results, cluster, force)
        phases = {"cluster_start": start_s} if i == 0 else {}
        try:
            plan = m.begin(phases, where, workers)
            if plan.todo_runs and shared is None:
                shared = cluster.shared(client, results) or ()
        except (PipelineError, OSError) as e:  # this study's: locked, damaged, its folder not writable
            outcome[st.name] = _failed(st.name, e)
            continue
        members.append(m)
        deps = _hand_over(plan, owners)
        print(plan.summary(cluster.workers), file=sys.stderr)
        n, priority = 0, _priority(plan, workers)
        for job in _jobs(plan, shared or None):
            fut, to = waiting.get(job.key) or (submit(client, job, priority), [])
            to.append((m, job.kind, job.item))
            waiting[job.key] = (fut, to)
            n += 1
            if job.kind == "transient":
                for r in job.item.runs:
                    owners.setdefault(r.run_id, (job.key, job.item.policy, plan.recordings_left is not None))
        for key, runs in deps.items():
            waiting[key][1].append((m, "shared", runs))
            n += 1
        if n:
            m.submitted(n)
    return waiting


def _priority(plan, workers: int) -> float:
    """The Dask priority of a study's tasks: the study of less estimated work first.  Each
    study is finished in this process (tables, figures: ~3 s of the client's time a study)
    when its tasks are in, so the small ones finish while the workers compute the big ones,
    instead of one after the other at the end with the workers idle (make paper: ~57 s of its
    ~210 s, at load ~3)."""
    return -round(plan.estimate_s(workers), 3)


def _hand_over(plan, owners: dict) -> dict:
    """The missing runs of `plan` that an earlier study's task computes (`owners`) with every
    recording this study keeps, by that task's key; the plan's batches made again without
    them.  A task that keeps fewer recordings (another policy, or max_recordings) does not
    serve: this study computes the run itself, as it would run alone after that study."""
    from .compute.plan import hand_over, recordings_wanted

    want = recordings_wanted(plan)
    deps: dict = {}
    for r in plan.todo_runs if plan.batches else ():
        key, policy, capped = owners.get(r.run_id, (None, None, True))
        if key is not None and _serves(policy, capped, want):
            deps.setdefault(key, []).append(r)
    if deps:
        hand_over(plan, {r.run_id for runs in deps.values() for r in runs})
    return deps


def _serves(policy, capped: bool, want) -> bool:
    """Whether a task of recordings `policy` (`capped`: under max_recordings) keeps every
    recording a study of policy `want` needs of its runs."""
    if want in ("none", False):
        return True
    return not capped and (policy in ("all", True) or policy == want)


def _collect(client, waiting: dict, members: list, outcome: dict, bar, cluster: Cluster) -> None:
    """Journal each task's result as it arrives; finish each study once its tasks are in."""
    from .compute.execute import FLUSH_EVERY_S, _completed

    by_future = {fut: to for fut, to in waiting.values()}
    waiting.clear()
    left = len(by_future)
    last_flush, flush_cost = time.monotonic(), 0.0
    for fut, out, err in _completed(client, list(by_future)):
        left -= 1
        for m, kind, item in by_future.pop(fut):  # the study that journals it first
            m.result(kind, item, out, err, bar)
        del fut, out
        bar.update()
        if not left:
            cluster.close_soon()  # every result is in: the workers close while the last studies finish
        for m in [m for m in members if m.left == 0 and m.st.name not in outcome]:
            _finish(m, outcome)
        now = time.monotonic()
        if left and now - last_flush > max(FLUSH_EVERY_S, 10 * flush_cost):
            _publish_running(members, outcome)
            flush_cost, last_flush = time.monotonic() - now, time.monotonic()


def _publish_running(members: list, outcome: dict) -> None:
    """The journal merged and the tables of the running studies with new rows published with
    it (now and then: the journal is safe on disk already; this makes the rows visible in the
    tables)."""
    from .report import views

    running = [m for m in members if m.st.name not in outcome and m.fresh]
    if running:
        running[0].store.runs.flush()
    for m in running:
        views.publish(m.plan, m.store)
        m.fresh = False


def _finish(m: _Member, outcome: dict) -> None:
    """A study whose tasks are all in: published and drawn; a failure here is its own."""
    name = m.st.name
    try:
        r = m.finish()
    except (PipelineError, OSError) as e:  # a damaged file, a disk full: this study's, one line
        outcome[name] = _failed(name, e)
        return
    except Exception as e:  # a fault of this program: its traceback, and the other studies go on
        traceback.print_exc()
        outcome[name] = (name, 3, type(e).__name__)
        return
    print(f"results in {r.folder}: {r.summary}", file=sys.stderr)
    outcome[name] = (name, r.exit_code, r.summary)


def _failed(name: str, e: Exception) -> tuple[str, int, str]:
    """A study's error, printed in one line as `pipeline run` prints it: (name, status, line)."""
    if isinstance(e, PipelineError):
        msg, code = str(e), e.exit_code
    else:
        msg, code = f"{e.filename or ''}: {e.strerror or e}".lstrip(": "), 3
    print(f"error: {msg}", file=sys.stderr)
    return name, code, type(e).__name__


def _stop_all(members: list, outcome: dict, state: str, error: str | None) -> None:
    """Every study not finished yet: what finished is kept, its manifest says `state`."""
    code = 130 if state == "interrupted" else 3
    for m in members:
        if m.st.name not in outcome:
            outcome[m.st.name] = (m.st.name, code, state)
        if m.ended:
            continue
        try:
            m.stop(state, error)
        except KeyboardInterrupt:  # a second Ctrl-C: the next study is still stopped
            continue


def folder_command(folder: str, a, cluster: Cluster) -> str:
    """The `pipeline run` of the folder again, with the options that change what it plans or where."""
    import shlex

    from .session import _cluster_args

    parts = ["pipeline", "run", str(folder)]
    for k in a.unset:
        parts += ["--unset", k]
    for s in a.set:
        parts += ["--set", s]
    if str(a.results) != "results":
        parts += ["--results", str(a.results)]
    return shlex.join(parts + _cluster_args(cluster))
