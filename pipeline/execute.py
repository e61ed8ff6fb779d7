"""Running a plan on Dask.  The only module that imports Dask.

Workers compute and return rows and recording bytes; the client (this process) writes every
file through the store, as results arrive, so a cluster on other machines needs no shared
file system and an interrupted study keeps every finished run.
"""

from __future__ import annotations

import logging
import signal
import math
import sys
import time
from dataclasses import dataclass, field

import pandas as pd
from dask.distributed import Client, LocalCluster, as_completed

from . import tasks, views
from .plan import Plan
from .store import ResultStore

FLUSH_EVERY_S = 15.0


@dataclass
class Counts:
    done: int = 0
    cached: int = 0
    failed: int = 0
    total: int = 0
    failures: list = field(default_factory=list)


class Progress:
    """One status line: done, cached, failed, total and time left; failures as they happen."""

    def __init__(self, counts: Counts, stream=None, quiet: bool = False):
        self.c, self.stream, self.quiet = counts, stream or sys.stderr, quiet
        self.t0 = time.monotonic()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = 0.0

    def _line(self) -> str:
        c = self.c
        finished = c.done + c.failed
        todo = c.total - c.cached
        el = time.monotonic() - self.t0
        left = (el / finished * (todo - finished)) if finished else math.nan
        w = 30
        frac = (finished + c.cached) / c.total if c.total else 1.0
        bar = "#" * int(w * frac) + "." * (w - int(w * frac))
        eta = f"{left:5.0f} s left" if math.isfinite(left) else "  ... s left"
        return f"[{bar}] {c.done} done, {c.cached} cached, {c.failed} failed / {c.total} | {el:.0f} s, {eta}"

    def update(self, force: bool = False) -> None:
        if self.quiet:
            return
        now = time.monotonic()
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


class ClusterUnavailable(Exception):
    """The scheduler cannot be reached (or the cluster cannot be started): `str()` is one line."""


def make_client(workers: int, scheduler: str | None, timeout_s: float = 10.0) -> tuple[Client, str]:
    if scheduler:
        try:
            client = Client(scheduler, timeout=f"{timeout_s}s")
        except (OSError, TimeoutError, ValueError) as e:
            raise ClusterUnavailable(f"--scheduler {scheduler}: cannot reach the Dask scheduler within "
                                     f"{timeout_s:g} s ({type(e).__name__})") from None
        return client, scheduler
    # Worker processes inherit an ignored SIGINT: Ctrl-C (which reaches the whole process group)
    # interrupts the client, which stops the cluster, instead of printing a traceback per worker.
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.ERROR)
    finally:
        signal.signal(signal.SIGINT, old)
    client = Client(cluster)
    return client, f"LocalCluster({workers} workers)"


def run_plan(plan: Plan, store: ResultStore, client: Client, counts: Counts, progress: Progress) -> None:
    """Submit the plan's missing tasks; journal each result into the run store as it arrives,
    and now and then publish the study's tables from it."""
    study = plan.study
    runs = store.runs
    want_rec = bool(study.output["recordings"])
    futures = {}
    cp = plan.cea
    if cp is not None:
        L = cp.line_length
        for ch in plan.todo_chunks:
            sl = slice(ch.start, ch.stop)
            cols = {k: v[sl] for k, v in cp.columns.items()}
            f = client.submit(tasks.cea_task, cp.friction, cols, cp.run_id[sl], cp.line_id[ch.start // L:ch.stop // L],
                              cp.axis, L, bool(study.cea["onsets"]), key=ch.key, pure=False)
            futures[f] = ("cea", ch)
    for r in plan.todo_runs:
        f = client.submit(tasks.transient_task, study.name, r, want_rec, key=f"transient-{r.run_id}-{int(want_rec)}",
                          pure=False)
        futures[f] = ("transient", r)

    last_flush = time.monotonic()
    flush_cost = 0.0
    for fut in as_completed(list(futures)):
        kind, item = futures.pop(fut)
        try:
            out = fut.result()
            err = None
        except Exception as e:  # the task itself died (worker lost, unpicklable, ...)
            out, err = None, f"{type(e).__name__}: {e}"
        if kind == "cea":
            _cea_done(runs, item, out, err, counts, progress)
        else:
            _transient_done(runs, item, out, err, counts, progress)
        progress.update()
        # merging and publishing rewrite tables: keep them to a small share of the run (the
        # journal is already safe on disk; this only makes the rows visible in the study's tables)
        if time.monotonic() - last_flush > max(FLUSH_EVERY_S, 10 * flush_cost):
            t0 = time.monotonic()
            runs.flush()
            views.publish(plan, store)
            flush_cost = time.monotonic() - t0
            last_flush = time.monotonic()
    runs.flush()


def _cea_done(runs, chunk, out, err, counts: Counts, progress: Progress) -> None:
    what = f"cea points {chunk.start}-{chunk.stop}"
    if err is None and out["lines"] is not None and out["lines"]["error"].notna().any():
        bad = out["lines"][out["lines"]["error"].notna()].iloc[0]
        err = f"onsets of line {bad['line_id']}: {bad['error']}"
    # the lines go last: a chunk counts as done only when its lines are in, so a kill
    # between the writes recomputes the chunk instead of losing its onsets
    if out is not None:
        runs.add("cea", out["cea"])
        runs.add("onsets", out["onsets"])
        runs.add("lines", out["lines"])
    if err:
        counts.failed += 1
        counts.failures.append((what, err))
        progress.failure(what, err)
    else:
        counts.done += 1


def _transient_done(runs, run, out, err, counts: Counts, progress: Progress) -> None:
    if err:
        out = {"row": tasks.failed_row(run, err), "events": None, "rrd": None}
    row = out["row"]
    if out["rrd"] is not None:  # the recording first: a row in the store means its recording is too
        runs.write_recording(run.run_id, out["rrd"])
    runs.add("events", out["events"])
    runs.add("transient", pd.DataFrame([row]))
    if row["status"] == "ok":
        counts.done += 1
    else:
        counts.failed += 1
        counts.failures.append((f"run {run.run_id}", f"{row['status']}: {row['message']}"))
        progress.failure(f"run {run.run_id}", f"{row['status']}: {row['message']}")
