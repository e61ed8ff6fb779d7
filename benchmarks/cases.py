"""The cases of `python -m benchmarks.compare`: each measures one thing of the code it imports.

`python benchmarks/cases.py CASE OUT.json [--quick]` runs CASE with whichever `squeal` and
`pipeline` come first on sys.path (the compare tool puts a commit's worktree there) and writes
{"values": {name: sha256}, "timings": {name: seconds}, "info": {...}}.  Values are compared
bit for bit between two commits, timings as new / old.  This file imports only squeal,
pipeline and the standard library, numpy and psutil: it must run against old commits' code.

Entry points per case (a case supports the commits that have them):
  transient, diagnose   squeal.simulate, squeal.diagnose, squeal.preset      (any layout)
  study-one, study-map, workers
                        `python -m pipeline run`, pipeline.store.ResultStore (any layout with store)
  rows                  pipeline.compute.tasks.transient_task                (today's layout on, 8cf8491)
  recording             pipeline.report.recording.run_recording              (today's layout on, 8cf8491)
  worker-start, end-phase
                        pipeline.compute.execute, pipeline.report.views      (today's layout on, 8cf8491)
  commands              `python -m pipeline validate|list|show|history`      (any layout with them)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FIG8_X2 = [7.7e-6, 1.54e-5, 2.31e-5, 3.08e-5, 4.6e-5, 6.15e-5, 9.2e-5, 1.23e-4]
TIMING_COLUMNS = ("wall_s", "solver_wall_s")


def sha(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def best_of(fn, repeats: int) -> tuple[float, object]:
    """The smallest CPU time of the process over `repeats` calls (CPU time, unlike wall time,
    does not grow when other jobs share the cores), and the last result."""
    best, out = math.inf, None
    for _ in range(repeats):
        c0 = time.process_time()
        out = fn()
        best = min(best, time.process_time() - c0)
    return best, out


# --- squeal: the solver and the diagnostics ------------------------------------------------


def transients(quick: bool) -> list[tuple[str, object, object, object, dict]]:
    """(name, params, law, solver options, initial offsets): the paper's Fig. 7 and Fig. 8 cases."""
    import squeal

    f7, f8 = squeal.preset("paper-fig7")["params"], squeal.preset("paper-fig8")["params"]
    t = 0.05 if quick else 0.5
    out = []
    for reg in ("tanh", "switch"):
        o = squeal.SolverOptions(t_end=t, output_rate=20000, regularization=reg)
        out.append((f"fig7b-stribeck-{reg}", f7, squeal.Stribeck(0.6, 0.3, 0.1), o, {"x1": 1e-6, "x2": 1e-6}))
        for x2 in FIG8_X2[2::3] if quick else FIG8_X2:
            out.append((f"fig8-{reg}-x2={x2:g}", f8, squeal.Coulomb(0.4), o, {"x2": x2}))
    return out


def transient_digest(res) -> str:
    """Every output of a run bit for bit: samples, modes, events, counts and status."""
    ev = res.events
    counts = np.array([res.steps, res.rejected, res.rhs_evals], dtype=np.int64)
    return sha(
        res.t,
        res.y,
        res.derived,
        res.contact,
        res.fstate,
        ev.t,
        np.asarray(ev.kind, dtype=str),
        ev.contact,
        ev.friction,
        counts,
        np.array([res.status]),
    )


def case_transient(quick: bool, repeats: int) -> dict:
    import squeal

    values, timings = {}, {}
    for name, p, law, o, init in transients(quick):
        res = squeal.simulate(p, law, o, initial=init)  # compiled, cached
        values[name] = transient_digest(res)
        timings[name], _ = best_of(
            lambda p=p, law=law, o=o, init=init: squeal.simulate(p, law, o, initial=init), repeats
        )
    return {"values": values, "timings": timings}


def diagnose_values(d) -> str:
    scalars = np.array([d.chaos_01, d.dominant_frequency_hz, d.stick_fraction, d.separation_fraction], dtype=float)
    spectra = [a for k in sorted(d.spectra) for a in (d.spectra[k].frequency_hz, d.spectra[k].amplitude)]
    return sha(scalars, np.array([d.motion, json.dumps(d.dof_frequency_hz, sort_keys=True, default=str)]), *spectra)


def case_diagnose(quick: bool, repeats: int) -> dict:
    import squeal

    values, timings = {}, {}
    for name, p, law, o, init in transients(quick):
        if not name.startswith("fig8-tanh"):
            continue
        res = squeal.simulate(p, law, o, initial=init)
        diag = lambda res=res: squeal.diagnose(res, transient_fraction=0.5, lyapunov=False)  # noqa: E731
        timings[name], d = best_of(diag, repeats)
        values[name] = diagnose_values(d)
    return {"values": values, "timings": timings}


# --- pipeline: one task, one recording --------------------------------------------------


def fig8_runs(quick: bool):
    import pipeline
    from pipeline.study.schema import load_study, transient_runs

    root = Path(pipeline.__file__).resolve().parent.parent  # the checkout measured: its own study files
    runs = transient_runs(load_study(root / "studies" / "paper" / "fig08-contact-loss.toml"))
    return [runs[0], runs[3], runs[-1]][: 1 if quick else 3]


def task_row(out) -> dict:
    """The row of a transient task's output (a dict before 2f996c7, a RunOutput from it on)."""
    return out["row"] if isinstance(out, dict) else out.row


def row_digest(row: dict) -> str:
    keep = {k: v for k, v in sorted(row.items()) if k not in TIMING_COLUMNS}
    return hashlib.sha256(repr(keep).encode()).hexdigest()


def case_rows(quick: bool, repeats: int) -> dict:
    from pipeline.compute import tasks

    values, timings = {}, {}
    for r in fig8_runs(quick):
        r = dataclasses.replace(r, spec=dataclasses.replace(r.spec, t_end=0.05 if quick else r.spec.t_end))
        timings[r.run_id], out = best_of(lambda r=r: tasks.transient_task("compare", r, False), repeats)
        values[r.run_id] = row_digest(task_row(out))
    return {"values": values, "timings": timings}


def recording_content(rrd: bytes) -> str:
    """The recording's entities and component columns (types and values), read back chunk by
    chunk; row ids, chunk ids, log times and the start time aside (they differ between any two
    recordings)."""
    from rerun.chunk import RrdReader

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "r.rrd"
        path.write_bytes(rrd)
        reader = RrdReader(path)
        out: dict = {}
        for store in reader.recordings():
            for ch in reader.stream(store=store):
                rb = ch.to_record_batch()
                cols = {}
                for i, f in enumerate(rb.schema):
                    md = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
                    comp = md.get("rerun:component") or f.name
                    if md.get("rerun:kind") == "control" or f.name in ("log_time", "log_tick") or "start_time" in comp:
                        continue
                    cols[comp] = (str(f.type), rb.column(i).to_pylist())
                out.setdefault(str(ch.entity_path), []).append(cols)
    return hashlib.sha256(repr({e: sorted(v, key=repr) for e, v in sorted(out.items())}).encode()).hexdigest()


def solve(run, spec):
    """The run's transient through squeal's public API (Params, make_law, simulate)."""
    import squeal

    p = squeal.Params(**{k: run.model[k] for k in squeal.NAMES})
    law = squeal.make_law(run.friction, **{k: run.model[k] for k in squeal.law_fields(run.friction)})
    res = squeal.simulate(p, law, spec.solver_options(), initial=spec.initial)
    return res, squeal.diagnose(res, transient_fraction=spec.transient_fraction, lyapunov=False)


def case_recording(quick: bool, repeats: int) -> dict:
    from pipeline.report import recording

    values, timings, info = {}, {}, {}
    for r in fig8_runs(quick):
        res, diag = solve(r, dataclasses.replace(r.spec, t_end=0.01 if quick else 0.5))
        rec = lambda r=r, res=res, diag=diag: recording.run_recording("compare", r.run_id, res, diag, {"run": r.run_id})  # noqa: E731
        rec()  # the blueprint cache
        timings[r.run_id], rrd = best_of(rec, repeats)
        values[r.run_id] = recording_content(rrd)
        info[f"{r.run_id} MB"] = len(rrd) / 1e6
    return {"values": values, "timings": timings, "info": info}


# --- end to end: `pipeline run` in a subprocess ---------------------------------------------

MAP_STUDY = """
[study]
name = "cmp-map"
analyses = ["cea"]
[model]
preset = "paper-cea"
friction = "coulomb"
[sweep]
e = {{ start = -0.02, stop = 0.02, num = {ne} }}
mu = {{ start = 0.0, stop = 0.8, num = {nmu} }}
[cea]
onset_axis = "mu"
onsets = false
"""

TR_STUDY = """
[study]
name = "{name}"
analyses = ["transient"]
[model]
preset = "paper-fig8"
friction = "coulomb"
[sweep]
initial = {{ x2 = {offsets} }}
[transient]
t_end = {t_end}
output_rate = 20000
lyapunov = true
[output]
recordings = {rec}
"""


def pipeline_run(study: Path, results: Path, *flags: str) -> dict:
    """`python -m pipeline run` of the code on sys.path: wall time, the peak of the summed RSS
    of its process tree and of its largest process, the CPU time of the client process."""
    import psutil

    t0 = time.perf_counter()
    p = subprocess.Popen(
        [sys.executable, "-m", "pipeline", "run", str(study), "--results", str(results), "--quiet", *flags],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    root, peak_tree, peak_one, cpu = psutil.Process(p.pid), 0, 0, 0.0
    while p.poll() is None:
        try:
            procs = [root, *root.children(recursive=True)]
            t = root.cpu_times()
            cpu = t.user + t.system
        except psutil.NoSuchProcess:
            break
        rss = []
        for q in procs:
            try:
                rss.append(q.memory_info().rss)
            except psutil.Error:
                pass
        peak_tree, peak_one = max(peak_tree, sum(rss)), max(peak_one, max(rss, default=0))
        time.sleep(0.05)
    err = p.stderr.read()
    if p.wait() != 0:
        raise RuntimeError(f"pipeline run {study} failed ({p.returncode}): {err[-2000:]}")
    return {
        "wall_s": time.perf_counter() - t0,
        "peak_tree_rss_mib": peak_tree / 2**20,
        "peak_process_rss_mib": peak_one / 2**20,
        "client_cpu_s": cpu,
    }


def study_tables(results: Path, name: str) -> dict:
    from pipeline.store import ResultStore

    st = ResultStore(results, name)
    out = {}
    for table in ("cea", "transient", "events"):
        df = st.read(table)
        if df is not None:
            df = df.drop(columns=[c for c in TIMING_COLUMNS if c in df.columns])
            out[table] = hashlib.sha256(df.to_csv(index=False).encode()).hexdigest()
    return out


def case_study(text: str, name: str, repeats: int, *flags: str) -> dict:
    values, timings, info = {}, {}, {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "s.toml").write_text(text)
        ms = []
        for i in range(repeats):
            ms.append(pipeline_run(d / "s.toml", d / f"res{i}", *flags))
        values.update(study_tables(d / "res0", name))
    timings["wall"] = min(m["wall_s"] for m in ms)
    timings["client CPU"] = min(m["client_cpu_s"] for m in ms)
    info["peak RSS summed MiB"] = min(m["peak_tree_rss_mib"] for m in ms)
    info["peak RSS largest MiB"] = min(m["peak_process_rss_mib"] for m in ms)
    return {"values": values, "timings": timings, "info": info}


def case_study_one(quick: bool, repeats: int) -> dict:
    """A compiled one-run study end to end, with its recording."""
    text = TR_STUDY.format(name="cmp-one", offsets="[1e-6]", t_end=0.01, rec="true")
    return case_study(text, "cmp-one", repeats)


def case_study_map(quick: bool, repeats: int) -> dict:
    """A stability map end to end: 1e6 points (1e4 with --quick)."""
    n = 100 if quick else 1000
    return case_study(MAP_STUDY.format(ne=n, nmu=n), "cmp-map", repeats)


def case_workers(quick: bool, repeats: int) -> dict:
    """1 worker against 2 on many short and a few long transient runs (the embedded cluster)."""
    out = {"values": {}, "timings": {}, "info": {}}
    shapes = (("short", 40 if quick else 400, 0.01), ("long", 2 if quick else 16, 0.2 if quick else 2.0))
    os.environ["PIPELINE_IN_PROCESS_MAX_S"] = "0"  # always the cluster
    for label, n, t_end in shapes:
        offsets = "[" + ", ".join(f"{1e-7 * (1 + k):g}" for k in range(n)) + "]"
        name = f"cmp-{label}"
        for w in (1, 2):
            r = case_study(
                TR_STUDY.format(name=name, offsets=offsets, t_end=t_end, rec="false"),
                name,
                repeats,
                "--workers",
                str(w),
            )
            out["values"].update({f"{label} {k}": v for k, v in r["values"].items()})
            out["timings"].update({f"{label} {w} worker(s) {k}": v for k, v in r["timings"].items()})
    return out


def case_worker_start(quick: bool, repeats: int) -> dict:
    """What starting the embedded cluster costs: make_client(2), one task per worker, closing."""
    import pipeline.compute.tasks  # noqa: F401 (the client as `pipeline run` has it)
    from pipeline.compute.execute import make_client

    timings = {}
    for _ in range(repeats):
        t1 = time.perf_counter()
        client, _ = make_client(2, None)
        t2 = time.perf_counter()
        client.gather([client.submit(os.getpid, pure=False) for _ in range(2)])
        t3 = time.perf_counter()
        cluster = client.cluster
        client.close()
        cluster.close()
        t4 = time.perf_counter()
        for k, v in (("start (wall)", t2 - t1), ("first tasks (wall)", t3 - t2), ("close (wall)", t4 - t3)):
            timings[k] = min(timings.get(k, math.inf), v)
    return {"values": {}, "timings": timings}


def machine() -> dict:
    """What bit-identical results depend on besides the code: the CPU and the numeric libraries."""
    import platform

    import llvmlite.binding
    import numba

    return {
        "machine": platform.machine(),
        "cpu": llvmlite.binding.get_host_cpu_name(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "python": platform.python_version(),
    }


def reference_values() -> dict:
    """The small set of tests/test_reference_values.py: three short transients, one task's row
    (Lyapunov and 0-1 test included) and one recording, at fixed settings."""
    import squeal
    from pipeline.compute import tasks
    from pipeline.report import recording

    out = {}
    for name, p, law, o, init in transients(True)[:3]:
        out[f"transient {name}"] = transient_digest(squeal.simulate(p, law, o, initial=init))
    r = fig8_runs(True)[0]
    r = dataclasses.replace(r, spec=dataclasses.replace(r.spec, t_end=0.05))
    out[f"row {r.run_id}"] = row_digest(task_row(tasks.transient_task("compare", r, False)))
    res, diag = solve(r, dataclasses.replace(r.spec, t_end=0.01))
    out[f"recording {r.run_id}"] = recording_content(
        recording.run_recording("compare", r.run_id, res, diag, {"run": r.run_id})
    )
    return out


REFERENCE_COMMAND = "python benchmarks/cases.py --reference tests/data/reference_values.json"


def case_end_phase(quick: bool, repeats: int) -> dict:
    """Where a big map's end phase goes: `pipeline run` in this process with its stages timed
    (wall) and the client's peak RSS in each (VmHWM, reset before the stage); stages nest."""
    import re

    from pipeline import cli, store
    from pipeline.compute import execute, plan
    from pipeline.report import views

    timings, info = {}, {}

    def timed(owner, name):
        f = getattr(owner, name, None)
        if f is None:  # a commit without this stage
            return

        def wrapper(*a, **k):
            with __import__("contextlib").suppress(OSError):
                Path("/proc/self/clear_refs").write_text("5")
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                key = f"{getattr(owner, '__name__', owner)}.{name}"
                timings[key] = timings.get(key, 0.0) + time.perf_counter() - t
                hwm = int(re.search(r"VmHWM:\s+(\d+)", Path("/proc/self/status").read_text()).group(1)) / 1024
                info[f"{key} peak MiB"] = max(info.get(f"{key} peak MiB", 0.0), hwm)

        setattr(owner, name, wrapper)

    for owner, name in (
        (plan, "make_plan"),
        (execute, "make_client"),
        (execute, "run_plan"),
        (store.RunStore, "flush"),
        (views, "cea_table"),
        (views, "cea_stream"),
        (views, "publish"),
        (store.ResultStore, "publish"),
        (views, "figure_frame"),
    ):
        timed(owner, name)
    n = 100 if quick else 1000
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "s.toml").write_text(MAP_STUDY.format(ne=n, nmu=n))
        code = cli.main(["run", str(Path(d) / "s.toml"), "--results", str(Path(d) / "res"), "--quiet"])
        if code != 0:
            raise RuntimeError(f"pipeline run of the map ended with exit status {code}")
        values = study_tables(Path(d) / "res", "cmp-map")
    return {"values": values, "timings": timings, "info": info}


COMMANDS_RESULTS = "BENCH_COMMANDS_RESULTS"  # a results root for case `commands` (read, never written)


def _command(args: list[str], root: Path) -> tuple[str, float, float]:
    """`python -m pipeline ARGS` in a fresh interpreter: the sha256 of its exit status and output
    (the results root's path replaced), its CPU time (user + sys) and wall time."""
    import resource

    def cpu():
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    c0, t0 = cpu(), time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pipeline", *args], capture_output=True, text=True)
    wall, used = time.perf_counter() - t0, cpu() - c0
    text = f"{r.returncode}\n{r.stdout}\n{r.stderr}".replace(str(root), "<ROOT>")
    return hashlib.sha256(text.encode()).hexdigest(), used, wall


def case_commands(quick: bool, repeats: int) -> dict:
    """The commands that compute nothing (validate, list, show, history, a study that does not
    exist), each started `repeats` times in a fresh interpreter: their output bit for bit, CPU
    time (best of repeats) and median wall time.  The results root is $BENCH_COMMANDS_RESULTS
    (every study folder in it shown; one root for both commits, so that the outputs compare),
    else a new one where the Fig. 4 study is run first (its history then differs by its times)."""
    import statistics

    with tempfile.TemporaryDirectory() as d:
        root = Path(os.environ.get(COMMANDS_RESULTS) or Path(d) / "results")
        if not root.exists():
            pipeline_run(Path("studies/paper/fig04-coulomb-mu.toml"), root)
        names = sorted(p.parent.name for p in root.glob("*/study.toml") if not p.parent.name.startswith("."))
        res = ["--results", str(root)]
        cmds = {"validate studies/demo.toml": ["validate", "studies/demo.toml"], "list": ["list", *res]}
        for n in names[:1] if quick else names:
            cmds[f"show {n}"], cmds[f"history {n}"] = ["show", n, *res], ["history", n, *res]
        cmds["show (no such study)"] = ["show", "no-such-study", *res]
        values, timings, info = {}, {}, {}
        for label, args in cmds.items():
            runs = [_command(args, root) for _ in range(max(repeats, 1))]
            values[label] = runs[0][0]
            timings[f"{label} CPU"] = min(r[1] for r in runs)
            info[f"{label} wall s (median)"] = statistics.median(r[2] for r in runs)
    return {"values": values, "timings": timings, "info": info}


CASES = {
    "transient": (case_transient, "the solver on the paper's Fig. 7/8 runs: every output bit for bit, CPU time"),
    "diagnose": (case_diagnose, "squeal.diagnose on Fig. 8 runs: K, motion, spectra bit for bit, CPU time"),
    "rows": (case_rows, "a transient task's row (Lyapunov, 0-1 test, diagnostics), timings aside"),
    "recording": (case_recording, "a run's recording read back entity by entity, CPU time, size"),
    "study-one": (case_study_one, "a one-run study end to end: tables, wall, client CPU, peak RSS"),
    "study-map": (case_study_map, "a 1e6-point stability map end to end: tables, wall, peak RSS"),
    "workers": (case_workers, "1 worker against 2 on short and long transients: tables, wall, client CPU"),
    "worker-start": (case_worker_start, "starting and closing the embedded cluster"),
    "end-phase": (case_end_phase, "a big map's stages in the client: wall and peak RSS of each"),
    "commands": (case_commands, "validate, list, show, history started anew: output bit for bit, CPU, wall"),
}


def main(argv=None) -> int:
    import argparse

    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--reference"]:  # the stored values of tests/test_reference_values.py
        ref = {"command": REFERENCE_COMMAND, "machine": machine(), "values": reference_values()}
        Path(argv[1]).write_text(json.dumps(ref, indent=1, sort_keys=True) + "\n")
        return 0
    ap = argparse.ArgumentParser(description="One case of benchmarks.compare, against the code on sys.path.")
    ap.add_argument("case", choices=sorted(CASES))
    ap.add_argument("out", type=Path)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    r = CASES[a.case][0](a.quick, a.repeats)
    a.out.write_text(json.dumps(r, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
