"""A study's plan: which tasks it has and which are already done.  No Dask here."""

from __future__ import annotations

import hashlib
import heapq
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from ..analyses import whole_study
from ..store import ResultStore
from ..study.schema import CEAPlan, Study, TransientRun, cea_plan, transient_runs

# rough costs per worker for --dry-run estimates, for batching and for running a small plan in
# the client, measured in one process on the 2-core development machine; `python -m
# benchmarks.estimate` measures each again beside these values.  A CEA point ~5e-6 s in the
# kernel, 2e-5 s end to end with its tables; a sweep line's onset search ~3 ms and ~28 ms per
# onset it finds (a few bisections, each a CEA; wall time at load ~3).  A transient run (Fig.
# 8 set, 20-50 kHz output; CPU time) costs its solver and diagnostics ~0.075 s per simulated
# second, the Lyapunov exponent (4 perturbation directions) ~0.26 s more, a recording ~15 ms
# plus ~0.01 s per simulated second, and ~1 ms of its own (row, events, the point's CEA,
# cached per point); a task ~0.05 s of scheduling, shipping and journaling
CEA_POINTS_PER_S = 5e4
ONSET_S_PER_LINE = 0.003
ONSET_S_PER_ROOT = 0.028
# a line of L points is taken to cross min(1, (L - 1) / ONSET_POINTS_PER_ROOT) times (the
# paper's maps: 0.7-1 onsets a line of 41-81 points; Saltelli lines of 2 points: 0.1)
ONSET_POINTS_PER_ROOT = 8
TRANSIENT_S_PER_SIM_S = 0.075
LYAPUNOV_S_PER_SIM_S = 0.26
RECORDING_S = 0.015
RECORDING_S_PER_SIM_S = 0.01
TRANSIENT_RUN_OVERHEAD_S = 0.001
# a CEA task with onsets holds at most the sweep lines whose onset searches take about this
# long: a map's chunks stay short enough that the workers share them
ONSET_TASK_S = 2.0
TRANSIENT_TASK_OVERHEAD_S = 0.05


# short transient runs go into one task until its estimated cost reaches this: the scheduler's
# ~1 ms and the task's own overhead stay a few % of the work, and a batch is still small enough
# that the workers finish together and a kill loses little
BATCH_TARGET_S = 1.0
BATCH_MAX_RUNS = 1000
# one client (with the scheduler of a batch cluster in its process) spends about this long on a
# finished task whatever its runs: journaling measured 10 ms, the scheduler's share taken as
# as much again (benchmarks/client_throughput.py, docs/cluster.md); with W workers and tasks
# of T s it is busy W * CLIENT_S_PER_TASK / T of the time, kept <= CLIENT_BUSY
CLIENT_S_PER_TASK = 0.02
CLIENT_BUSY = 0.5


def batch_target_s(workers: int) -> float:
    """The estimated seconds per transient task at which one client keeps `workers` busy:
    BATCH_TARGET_S up to 25 workers, then growing with them (100 workers: 4 s, 1000: 40 s)."""
    return max(BATCH_TARGET_S, workers * CLIENT_S_PER_TASK / CLIENT_BUSY)


# the columns of a transient row that the "notable" recordings policy looks at
NOTABLE_COLUMNS = ["n_separations", "cea_max_real", "cea_frequency_hz", "motion"]


def onset_line_s(line_length: int) -> float:
    """Estimated seconds of the onset search along one sweep line of `line_length` points."""
    return ONSET_S_PER_LINE + ONSET_S_PER_ROOT * min(1.0, (line_length - 1) / ONSET_POINTS_PER_ROOT)


def run_cost_s(run: TransientRun, recorded: bool = True) -> float:
    """Estimated seconds of one transient run inside a task (`recorded`: with its recording)."""
    t = run.spec.t_end
    cost = TRANSIENT_RUN_OVERHEAD_S + (TRANSIENT_S_PER_SIM_S + LYAPUNOV_S_PER_SIM_S * bool(run.spec.lyapunov)) * t
    return cost + (RECORDING_S + RECORDING_S_PER_SIM_S * t if recorded else 0.0)


@dataclass
class TransientBatch:
    """Runs computed by one task: consecutive missing runs of the plan, up to BATCH_TARGET_S
    of estimated cost.  Its key is a hash of its run_ids (and whether it records)."""

    index: int
    runs: list[TransientRun]
    key: str
    policy: str | bool = "all"  # the recordings policy its task applies


@dataclass
class CEAChunk:
    index: int
    start: int
    stop: int
    cached: bool
    key: str = ""  # content key: a hash of the chunk's run_ids, line ids and settings


@dataclass
class Plan:
    study: Study
    cea: CEAPlan | None
    chunks: list[CEAChunk] = field(default_factory=list)
    runs: list[TransientRun] = field(default_factory=list)
    cached_runs: set = field(default_factory=set)
    failed_runs: set = field(default_factory=set)  # cached runs whose status is not ok
    # the analyses computed in one task per study (onset_curve, orbits): analysis -> run
    whole: dict = field(default_factory=dict)
    whole_cached: set = field(default_factory=set)  # the analyses among them already in the store
    batches: list[TransientBatch] = field(default_factory=list)  # the missing runs, in tasks
    recordings_left: int | None = None  # with max_recordings: how many more recordings to write
    batch_s: float = BATCH_TARGET_S  # the estimated seconds of work per transient task
    # missing runs that another study's tasks compute (a folder run): in no batch of this plan
    elsewhere: set = field(default_factory=set)

    @property
    def curve(self):
        return self.whole.get("onset_curve")

    @property
    def todo_whole(self) -> list[tuple[str, Any]]:
        return [(a, r) for a, r in self.whole.items() if a not in self.whole_cached]

    @property
    def todo_chunks(self) -> list[CEAChunk]:
        return [c for c in self.chunks if not c.cached]

    @property
    def todo_runs(self) -> list[TransientRun]:
        return [r for r in self.runs if r.run_id not in self.cached_runs]

    @property
    def has_work(self) -> bool:
        """Whether anything is left to compute (else no cluster is needed)."""
        return bool(self.todo_chunks or self.todo_runs or self.todo_whole)

    def what(self) -> str:
        """What the study computes, counted in points and runs ("41 CEA points and 3 transient runs")."""
        parts = [f"{self.cea.n} CEA point{'s' * (self.cea.n != 1)}"] if self.cea is not None else []
        if self.runs:
            parts.append(f"{len(self.runs)} transient run{'s' * (len(self.runs) != 1)}")
        parts += list(self.whole)
        return " and ".join(parts) or "nothing"

    def task_costs_s(self) -> list[float]:
        """The estimated seconds of each task left to compute (a CEA chunk with its lines'
        onset searches, a transient batch with its recordings, a whole-study analysis)."""
        cp, costs = self.cea, []
        onsets = cp is not None and self.study.cea["onsets"] and cp.axis is not None and cp.line_length > 1
        for c in self.todo_chunks:
            pts = c.stop - c.start
            costs.append(
                pts / CEA_POINTS_PER_S + (onset_line_s(cp.line_length) * pts / cp.line_length if onsets else 0.0)
            )
        for b in self.batches:  # "failed" and "notable" counted as recording every run: an upper bound
            records = b.policy not in ("none", False)
            costs.append(TRANSIENT_TASK_OVERHEAD_S + sum(run_cost_s(r, records) for r in b.runs))
        costs += [whole_study()[a].cost_s for a, _ in self.todo_whole]
        return costs

    def estimate_s(self, workers: int) -> float:
        """Estimated seconds of work on `workers` workers: the tasks, longest first, each given
        to the worker free first (one task runs on one worker; three equal tasks on two
        workers take two rounds)."""
        costs = sorted(self.task_costs_s(), reverse=True)
        free = [0.0] * max(min(workers, len(costs)), 1)
        for c in costs:
            heapq.heapreplace(free, free[0] + c)
        return max(free)

    def summary(self, workers: int) -> str:
        lines = [f"study {self.study.name}: {self.study.description}".rstrip(": ")]
        if self.cea is not None:
            n = self.cea.n
            cached = sum(c.stop - c.start for c in self.chunks if c.cached)
            along = (
                f" (lines of {self.cea.line_length} along {self.cea.axis})"
                if self.cea.axis and self.cea.line_length > 1
                else ""
            )
            lines.append(
                f"  cea: {n} point{'s' * (n != 1)} in {len(self.chunks)} task{'s' * (len(self.chunks) != 1)}"
                f"{along}; {cached} cached, {n - cached} missing"
            )
        if self.runs:
            lines.append(
                f"  transient: {len(self.runs)} runs; "
                f"{len(self.cached_runs)} cached ({len(self.failed_runs)} of them failed), "
                f"{len(self.todo_runs)} missing, in {len(self.batches)} tasks"
                + (f" ({len(self.elsewhere)} of them in another study's)" if self.elsewhere else "")
            )
        for a, r in self.whole.items():
            what = whole_study()[a].describe(r.settings)
            lines.append(f"  {a}: {what} in 1 task; " + ("cached" if a in self.whole_cached else "missing"))
        lines.append(f"  estimated time on {workers} worker(s): {self.estimate_s(workers):.0f} s (rough)")
        return "\n".join(lines)


def make_plan(study: Study, store: ResultStore, force: bool = False, batch_s: float | None = None) -> Plan:
    """The study's tasks, each marked cached when the run store already holds all it would
    compute (a chunk: the eigenvalues of its points and, with onsets, its lines and as many
    onsets as each line found; a run: its row, as many events as it counted, and its
    recording where the study keeps recordings).  batch_s: the estimated seconds of work per
    transient task (default BATCH_TARGET_S; more on a large batch cluster)."""
    plan = Plan(study, None)
    if "cea" in study.analyses:
        _plan_cea(plan, store.runs, force)
    if "transient" in study.analyses:
        _plan_transients(plan, store.runs, force, batch_s)
    for a, w in whole_study().items():
        if a in study.analyses:
            plan.whole[a] = r = w.make_run(study)
            if not force and store.runs.existing(a, ids=[r.run_id]):
                plan.whole_cached.add(a)
    return plan


def _plan_cea(plan: Plan, runs, force: bool) -> None:
    """The CEA chunks of whole sweep lines, each cached when its points and lines are."""
    study = plan.study
    cp = plan.cea = cea_plan(study)
    want_lines = bool(study.cea["onsets"]) and cp.axis is not None and cp.line_length > 1
    have = set() if force else runs.existing("cea", ids=cp.run_id)
    done_lines = set()
    if want_lines and not force:
        ln = runs.read("lines", ids=list(cp.line_id))
        if ln is not None:
            ln = ln[ln["error"].isna()]
            done_lines = set(_complete(ln, "line_id", "n_onsets", runs.row_counts("onsets", ln["line_id"])))
    L = cp.line_length
    lines_per_chunk = max(1, study.cea["chunk_points"] // L)
    if want_lines:  # fewer lines a task where their onset searches would make it long
        lines_per_chunk = min(lines_per_chunk, max(1, int(ONSET_TASK_S / onset_line_s(L))))
    step = lines_per_chunk * L
    for i, start in enumerate(range(0, cp.n, step)):
        stop = min(start + step, cp.n)
        lids = cp.line_id[start // L : (stop + L - 1) // L]
        cached = (
            bool(have)
            and all(r in have for r in cp.run_id[start:stop])
            and (not want_lines or all(x in done_lines for x in lids))
        )
        key = "cea-" + _digest(study.friction, cp.axis, L, want_lines, *cp.run_id[start:stop], *lids)
        plan.chunks.append(CEAChunk(i, start, stop, cached, key))


def _plan_transients(plan: Plan, runs, force: bool, batch_s: float | None) -> None:
    """The transient runs, the cached ones, and the missing ones in batches."""
    study = plan.study
    plan.runs = transient_runs(study)
    policy, cap = study.output["recordings"], study.output["max_recordings"]
    plan.recordings_left = cap
    if not force:
        _cached_runs(plan, runs, policy, cap)
    if cap is not None:  # the runs recomputed for their recordings take theirs from the budget
        plan.recordings_left = max(plan.recordings_left, 0)
    plan.batch_s = batch_s or BATCH_TARGET_S
    _batch(plan)


def _batch(plan: Plan) -> None:
    """The plan's missing runs but those computed elsewhere, in batches (no recording budget
    left: the tasks build none)."""
    plan.batches = batch_runs(
        [r for r in plan.todo_runs if r.run_id not in plan.elsewhere], recordings_wanted(plan), plan.batch_s
    )


def recordings_wanted(plan: Plan) -> str | bool:
    """The recordings policy the plan's transient tasks apply ("none" once its budget is spent)."""
    return "none" if plan.recordings_left == 0 else plan.study.output["recordings"]


def hand_over(plan: Plan, run_ids: set) -> None:
    """Leave the missing runs `run_ids` to another study's tasks, which compute them in the
    same folder run: the plan's batches are made again without them (the rest in the same
    order and to the same cost).  They stay missing runs of the plan (todo_runs), whose rows
    its tables take from the run store."""
    plan.elsewhere |= set(run_ids) & {r.run_id for r in plan.todo_runs}
    _batch(plan)


def _cached_runs(plan: Plan, runs, policy, cap: int | None) -> None:
    """Mark the runs the store holds whole (row, every event, and the recording the policy
    wants) as cached, and count the recordings left to the budget `cap`."""
    df = runs.read(
        "transient",
        columns=["run_id", "status", "n_events", *NOTABLE_COLUMNS],
        ids=[r.run_id for r in plan.runs],
    )
    if df is None or df.empty:
        return
    done = df[df["status"] != "error"]  # "error" (an exception, a lost worker) is retried
    # a run whose events are not all in the store (a damaged events table or part) is computed again
    done = done[done["run_id"].isin(_complete(done, "run_id", "n_events", runs.row_counts("events", done["run_id"])))]
    if policy != "none":
        # a run the policy records (the first max_recordings of them, in plan order)
        # kept without its (intact) recording is computed again; the others need none
        pos = {r.run_id: i for i, r in reversed(list(enumerate(plan.runs)))}
        done = done.assign(_pos=done["run_id"].map(pos)).sort_values("_pos", kind="stable")
        from .tasks import wants_recording  # here: the tasks import the solver

        wanted = [wants_recording(policy, row) for row in done.to_dict("records")]
        need = done.loc[wanted, "run_id"].tolist()
        if cap is not None:
            need = need[:cap]
            plan.recordings_left = cap - len(need)
        good = runs.good_recordings(need) if need else set()
        done = done[~done["run_id"].isin(set(need) - good)]
    plan.cached_runs = set(done["run_id"])
    plan.failed_runs = set(done.loc[done["status"] != "ok", "run_id"])


def _complete(rows: pd.DataFrame, key: str, count: str, have: dict[str, int]) -> list[str]:
    """The `key`s of `rows` whose `count` column (the rows a run says it made in another
    table) equals the rows `have` of it (rows of a run store older than the column pass)."""
    if count not in rows:
        return rows[key].tolist()
    return [k for k, n in zip(rows[key], rows[count]) if have.get(k, 0) == n]


def batch_runs(
    runs: list[TransientRun],
    want_recordings: str | bool,
    target_s: float = BATCH_TARGET_S,
    max_runs: int = BATCH_MAX_RUNS,
) -> list[TransientBatch]:
    """Consecutive runs into tasks of about `target_s` estimated seconds each (a run that
    alone costs more is a task of its own)."""
    out: list[TransientBatch] = []
    cur: list[TransientRun] = []
    cost = 0.0

    def close():
        key = "transient-" + _digest(want_recordings, *(r.run_id for r in cur))
        out.append(TransientBatch(len(out), list(cur), key, want_recordings))

    recorded = want_recordings not in ("none", False)
    for r in runs:
        c = run_cost_s(r, recorded)
        if cur and (cost + c > target_s or len(cur) >= max_runs):
            close()
            cur, cost = [], 0.0
        cur.append(r)
        cost += c
    if cur:
        close()
    return out


def _digest(*parts) -> str:
    return hashlib.sha256("\x1f".join(map(str, parts)).encode()).hexdigest()[:24]
