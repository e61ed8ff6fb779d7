"""How many runs per second one client sustains, for sizing a batch cluster (docs/cluster.md):

1. the client's cost per finished task and per run: journaling a real transient task's result
   (rows and events of k near-zero-cost runs) into a run store, k = 1 and k = 20, fitted as
   task + k * run;
2. the scheduler's cost per task: no-op tasks on W = 8, 16, 32 local worker processes, the
   scheduler and the client in one process as dask-jobqueue has them;
3. end to end: a study of 1-ms runs on 8 workers, one run per task and batched as the plan does.

    python benchmarks/client_throughput.py [--quick] [--workers 8,16,32]

Writes results/benchmarks/client_throughput.json and prints a summary.  On a 2-core machine
the worker processes share the cores with the client, so 2 and 3 are upper bounds of the cost.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "results" / "benchmarks" / "client_throughput.json"

STUDY = """
[study]
name = "bench-client"
analyses = ["transient"]
[model]
preset = "paper-fig8"
friction = "coulomb"
mu = 0.4
[sweep]
initial = {{ x2 = {xs} }}
[transient]
t_end = 0.001
output_rate = 20000
lyapunov = false
[output]
recordings = "none"
"""


def _study(tmp: Path, n: int):
    import pipeline

    f = tmp / f"bench-{n}.toml"
    f.write_text(STUDY.format(xs=[round(1e-6 * (i + 1), 9) for i in range(n)]))
    return pipeline.load_study(f)


def client_costs(tmp: Path, repeats: int) -> dict:
    """Seconds the client spends journaling one finished task of k runs, k = 1 and 20."""
    from pipeline.compute import execute, tasks
    from pipeline.compute.plan import batch_runs
    from pipeline.store import ResultStore
    from pipeline.study.schema import transient_runs

    st = _study(tmp, 20)
    out = {}
    for k in (1, 20):
        batch = batch_runs(transient_runs(st)[:k], "none", target_s=1e9)[0]
        result = tasks.transient_batch_task(st.name, batch.runs, "none")
        store = ResultStore(tmp / f"client-{k}", st.name)
        counts = execute.Counts()
        progress = execute.Progress(counts, quiet=True)
        t0 = time.perf_counter()
        for _ in range(repeats):
            execute._transient_done(store.runs, batch, result, None, counts, progress)
            progress.update()
        store.runs.flush()
        out[k] = (time.perf_counter() - t0) / repeats
    per_run = (out[20] - out[1]) / 19
    return {"task_s": out[1] - per_run, "run_s": per_run, "task_of_1_s": out[1], "task_of_20_s": out[20]}


def _noop(i):
    return i


def scheduler_cost(workers: int, n_tasks: int) -> dict:
    """Seconds per no-op task through the scheduler and back to the client, `workers` processes."""
    from dask.distributed import as_completed

    from pipeline.compute.execute import make_client

    client, _ = make_client(workers, None)
    try:
        client.wait_for_workers(workers, timeout=600)
        client.gather(client.map(_noop, range(workers), pure=False))  # warm
        t0 = time.perf_counter()
        for f in as_completed(client.map(_noop, range(n_tasks), pure=False)):
            f.result()
        dt = time.perf_counter() - t0
    finally:
        from pipeline.compute.execute import quiet_distributed

        quiet_distributed()  # the workers' heartbeats racing the close say nothing
        client.run(quiet_distributed)
        cluster = client.cluster
        client.close()
        cluster.close()
    return {
        "workers": workers,
        "tasks": n_tasks,
        "s_per_task": dt / n_tasks,
        "tasks_per_s": n_tasks / dt,
        "load": os.getloadavg()[0],
    }


def end_to_end(tmp: Path, workers: int, n: int) -> list[dict]:
    """A study of n 1-ms runs on `workers` local workers: one run per task, and batched."""
    import pipeline
    from pipeline.compute import plan as planmod

    st = _study(tmp, n)
    rows = []
    for label, target in (("1 run per task", 1e-9), ("batched (BATCH_TARGET_S)", planmod.BATCH_TARGET_S)):
        old = planmod.BATCH_TARGET_S
        planmod.BATCH_TARGET_S = target
        try:
            r = pipeline.run(st, results=tmp / f"e2e-{target}", workers=workers, progress=False, force=True)
        finally:
            planmod.BATCH_TARGET_S = old
        m = r.results.manifest
        tasks_n = len(planmod.batch_runs(planmod.transient_runs(st), "none", target_s=target))
        rows.append(
            {
                "case": label,
                "workers": workers,
                "runs": n,
                "tasks": tasks_n,
                "compute_s": m["compute_s"],
                "runs_per_s": n / m["compute_s"],
                "load": os.getloadavg()[0],
            }
        )
    return rows


def main(quick: bool, workers: tuple[int, ...]) -> dict:
    os.environ["PIPELINE_IN_PROCESS_MAX_S"] = "0"
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        c = client_costs(tmp, 20 if quick else 100)
        print(f"client: {c['task_s'] * 1e3:.2f} ms per task + {c['run_s'] * 1e3:.3f} ms per run", flush=True)
        s = []
        for w in workers:
            s.append(scheduler_cost(w, 500 if quick else 1000))
            _save(
                {
                    "command": " ".join(["python", "benchmarks/client_throughput.py", *sys.argv[1:]]),
                    "partial": True,
                    "client": c,
                    "scheduler": s,
                }
            )  # kept if a larger cluster never finishes
            print(
                f"scheduler, {w} workers: {s[-1]['s_per_task'] * 1e3:.2f} ms per task "
                f"({s[-1]['tasks_per_s']:.0f} tasks/s, load {s[-1]['load']:.1f})",
                flush=True,
            )
        e = end_to_end(tmp, 8, 200 if quick else 300)
        for row in e:
            print(
                f"end to end, {row['workers']} workers, {row['case']}: {row['runs_per_s']:.0f} runs/s "
                f"({row['runs']} runs in {row['compute_s']:.1f} s, load {row['load']:.1f})",
                flush=True,
            )
    per_task = c["task_s"] + max(x["s_per_task"] for x in s)
    out = {
        "command": " ".join(["python", "benchmarks/client_throughput.py", *sys.argv[1:]]),
        "cores": os.cpu_count(),
        "client": c,
        "scheduler": s,
        "end_to_end": e,
        "client_s_per_task": per_task,
        "client_s_per_run": c["run_s"],
        "runs_per_s_one_run_per_task": 1 / (per_task + c["run_s"]),
        "tasks_per_s": 1 / per_task,
    }
    print(
        f"one client: {out['tasks_per_s']:.0f} tasks/s; at 1 run per task {out['runs_per_s_one_run_per_task']:.0f} runs/s, "
        f"at most {1 / c['run_s']:.0f} runs/s however batched",
        flush=True,
    )
    _save(out)
    return out


def _save(out: dict) -> None:
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    ws = (
        sys.argv[sys.argv.index("--workers") + 1]
        if "--workers" in sys.argv
        else ("8" if "--quick" in sys.argv else "8,16,32")
    )
    main("--quick" in sys.argv, tuple(int(w) for w in ws.split(",")))
