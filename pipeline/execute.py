"""Running a plan on Dask.  The only module that imports Dask.

Workers compute and return rows and recording bytes; the client (this process) writes every
file through the store, as results arrive, so a cluster on other machines needs no shared
file system and an interrupted study keeps every finished run.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass, field

import pandas as pd
from dask.distributed import Client, LocalCluster, as_completed

from . import tasks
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


def make_client(workers: int, scheduler: str | None) -> tuple[Client, str]:
    if scheduler:
        client = Client(scheduler, timeout="20s")
        return client, scheduler
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, silence_logs=logging.ERROR)
    client = Client(cluster)
    return client, f"LocalCluster({workers} workers)"


def run_plan(plan: Plan, store: ResultStore, client: Client, counts: Counts, progress: Progress) -> None:
    study = plan.study
    want_rec = bool(study.output["recordings"])
    futures = {}
    cp = plan.cea
    if cp is not None:
        for ch in plan.todo_chunks:
            sl = slice(ch.start, ch.stop)
            cols = {k: v[sl] for k, v in cp.columns.items()}
            f = client.submit(tasks.cea_task, cp.friction, cols, cp.run_id[sl], cp.line[sl], cp.axis,
                              cp.line_length, bool(study.cea["onsets"]), key=f"cea-{study.name}-{ch.index}-{ch.start}",
                              pure=False)
            futures[f] = ("cea", ch)
    for r in plan.todo_runs:
        f = client.submit(tasks.transient_task, study.name, r, want_rec, key=f"transient-{r.run_id}", pure=False)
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
            if err:
                counts.failed += 1
                counts.failures.append((f"cea points {item.start}-{item.stop}", err))
                progress.failure(f"cea points {item.start}-{item.stop}", err)
            else:
                store.add("cea", out["cea"])
                store.add("onsets", out["onsets"])
                counts.done += 1
        else:
            if err:
                row = {**tasks.transient_row_base(item), **tasks._nan_row(), "status": "error", "message": err,
                       "poincare_x1": [], "wall_s": math.nan}
                out = {"row": row, "events": None, "rrd": None}
            row = out["row"]
            if out["rrd"] is not None:
                store.write_bytes(store.recording_path(item.run_id), out["rrd"])
                row["recording"] = store.recording_relpath(item.run_id)
            else:
                row["recording"] = None
            store.add("events", out["events"])
            store.add("transient", pd.DataFrame([row]))
            if row["status"] == "ok":
                counts.done += 1
            else:
                counts.failed += 1
                counts.failures.append((f"run {item.run_id}", f"{row['status']}: {row['message']}"))
                progress.failure(f"run {item.run_id}", f"{row['status']}: {row['message']}")
        progress.update()
        # merging rewrites the tables: keep it to a small share of the run (the journal is
        # already safe on disk; merging only makes the rows visible in the table files)
        if time.monotonic() - last_flush > max(FLUSH_EVERY_S, 10 * flush_cost):
            t0 = time.monotonic()
            store.flush()
            flush_cost = time.monotonic() - t0
            last_flush = time.monotonic()
    store.flush()
    if plan.runs:
        store.ensure("events", tasks.empty_events())
