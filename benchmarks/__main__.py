"""Benchmarks: the project against what a user would use instead, side by side in one process.

    python -m benchmarks            full run (a few minutes), writes results/benchmarks/latest.json
    python -m benchmarks --quick    seconds; CI runs it so that the benchmarks never rot
    python -m benchmarks.compare OLD NEW CASE    two commits on one case (--list: the cases)

Every case first checks that both sides computed the same thing, then times them alternately
(best of several repeats), and reports ratios.  Targets are read off the table, not asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

import squeal
from benchmarks.first_use import bench_first_use
from pipeline.store import DEFAULT_ROOT, ResultStore
from squeal.transient import core as _core
from squeal.transient.reference import _ref_rhs, reference_solve

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / DEFAULT_ROOT / "benchmarks"


def best_of(fn, repeats):
    ws = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ws.append(time.perf_counter() - t0)
    return min(ws), out


def machine() -> dict:
    cpu = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from importlib.metadata import version

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": version("numba"),
        "scipy": version("scipy"),
        "dask": version("dask"),
        "rerun-sdk": version("rerun-sdk"),
        "host": platform.node(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }


# ---------------------------------------------------------------------------------------
# 1-2. transient solver against scipy and CyRK, and the evaluation bound
# ---------------------------------------------------------------------------------------
def transient_cases():
    f8 = squeal.preset("paper-fig8")["params"]
    f7 = squeal.preset("paper-fig7")["params"]
    law8 = squeal.Coulomb(0.4)
    d8 = float(squeal.linearise(f8, law8).F_c / f8.k_c)
    return [
        (
            "fig8-contact-loss",
            f8,
            law8,
            {"x2": 3 * d8},
            "Fig. 8 set started separated (x2 = 3 d_r*), Coulomb 0.4, tanh",
        ),
        ("fig7-stribeck", f7, squeal.Stribeck(0.6, 0.3, 0.1), {"x1": 1e-6}, "Fig. 7 set, Stribeck 0.6/0.3/0.1, tanh"),
    ]


def cyrk_solver():
    from CyRK import nbsolve_ivp
    from numba import njit

    @njit(cache=True)
    def f(t, y, q, law, lp, eps):
        d_r = q[15] + y[2] - y[1] - q[4] * y[3]
        return _ref_rhs(t, y, q, law, lp, 0, eps, d_r > 0.0, 1)

    def solve(p, law, y0, t_end, rtol, atol, t_eval):
        q = tuple(float(getattr(p, n)) for n in squeal.NAMES)
        r = nbsolve_ivp(
            f,
            (0.0, t_end),
            y0,
            args=(q, law.law_id, law.core_coeffs(), 1e4),
            rtol=rtol,
            atol=atol,
            rk_method=1,
            t_eval=t_eval,
            warnings=False,
        )
        return r

    return solve


def bench_transient(quick: bool) -> dict:
    T = 0.02 if quick else 1.0
    T_check = 0.005
    rtol, atol, fs = 1e-7, 1e-12, 50_000.0
    reps = 2 if quick else 3
    cy = cyrk_solver()
    out = {}
    for name, p, law, init, desc in transient_cases():
        o = squeal.SolverOptions(t_end=T, output_rate=fs, rtol=rtol, atol=atol)
        mine = lambda: squeal.simulate(p, law, o, initial=init)
        r = mine()  # compiled and cached
        y0 = r.y0
        t_eval = r.t
        # same answer first, on a horizon where the motion is not yet sensitive
        oc = squeal.SolverOptions(t_end=T_check, output_rate=fs, rtol=rtol, atol=atol)
        rc = squeal.simulate(p, law, oc, initial=init)
        checks = {}
        peers = {}
        # differences relative to the largest displacement (velocity) of the run, per group:
        # a component that stays ~0 (theta in the Fig. 8 set at mu = 0.4) is not a scale
        grp = np.abs(rc.y).max(axis=0)
        scale = np.r_[np.full(4, grp[:3].max()), np.full(4, grp[4:7].max())]
        scale[3] = max(grp[3], 1e-300) if grp[3] > 1e-12 * grp[:3].max() / 0.03 else grp[:3].max() / 0.03
        scale[7] = scale[3] * scale[4] / scale[0]

        def rel(y):
            return float(np.max(np.abs(np.asarray(y) - rc.y[-1]) / scale))

        for method in ("RK45", "DOP853", "LSODA"):
            t, y, et, ek = reference_solve(p, law, y0, T_check, rtol=rtol, atol=atol, method=method, t_eval=[T_check])
            checks[f"scipy-{method}"] = rel(y[-1])
            peers[f"scipy-{method}"] = lambda method=method: reference_solve(
                p, law, y0, T, rtol=rtol, atol=atol, method=method, t_eval=t_eval
            )
        rcy = cy(p, law, y0, T_check, rtol, atol, np.empty(0))
        checks["cyrk-RK45"] = rel(rcy.y[:, -1])
        peers["cyrk-RK45"] = lambda: cy(p, law, y0, T, rtol, atol, t_eval)
        cy(p, law, y0, T, rtol, atol, t_eval)
        ok = {k: v < 1e-4 for k, v in checks.items()}
        w_mine, r = best_of(mine, reps)
        res = {
            "description": desc,
            "t_end_s": T,
            "rtol": rtol,
            "atol": atol,
            "output_rate_hz": fs,
            "agreement_final_state_at_5ms_rel": checks,
            "agree": ok,
            "mine": {
                "wall_s": w_mine,
                "s_per_sim_s": w_mine / T,
                "steps": r.steps,
                "rejected": r.rejected,
                "rhs_evals": r.rhs_evals,
                "us_per_step": w_mine / r.steps * 1e6,
                "events": len(r.events.t),
            },
            "peers": {},
        }
        for k, fn in peers.items():
            if not ok[k]:
                res["peers"][k] = {"skipped": f"answers differ by {checks[k]:.2e}"}
                continue
            w, _ = best_of(fn, 1 if k.startswith("scipy") else reps)
            res["peers"][k] = {"wall_s": w, "s_per_sim_s": w / T, "ratio_to_mine": w / w_mine}
        # the evaluation bound: one right-hand side in a dependent chain, as RK stages are
        lat = rhs_latency_ns(p, law)
        bound = lat * 1e-9 * r.rhs_evals
        res["bound"] = {
            "rhs_eval_ns": lat,
            "evals_per_step": r.rhs_evals / r.steps,
            "bound_s": bound,
            "solver_over_bound": w_mine / bound,
        }
        out[name] = res
    return out


def rhs_latency_ns(p, law) -> float:
    from numba import njit

    @njit(cache=True)
    def chain(n, y, q, lp, law_id, K):
        # each evaluation takes the previous one's output as its input: the latency a stage sees
        for _ in range(n):
            _core.rhs(y, q, law_id, lp, _core.TANH, 1e4, 1, 1, K, 0)
            for j in range(8):
                y[j] = y[j] + 1e-30 * K[0, j]
        return y[0]

    q = _core.with_derived(p.as_array())
    y = squeal.equilibrium_state(p, law)
    K = np.zeros((7, 8))
    chain(10, y.copy(), q, law.core_coeffs(), law.law_id, K)
    n = 2_000_000
    w, _ = best_of(lambda: chain(n, y.copy(), q, law.core_coeffs(), law.law_id, K), 3)
    return w / n * 1e9


# ---------------------------------------------------------------------------------------
# 3. CEA
# ---------------------------------------------------------------------------------------
def bench_cea(quick: bool) -> dict:
    n = 20_000 if quick else 200_000
    p = squeal.preset("paper-cea")["params"]
    out = {}
    for name, law in (
        ("coulomb-basic", squeal.Coulomb(np.linspace(0, 0.8, n))),
        ("stribeck-basic", squeal.Stribeck(0.6, 0.3, np.linspace(0.01, 1.0, n))),
    ):
        squeal.cea(p, law)
        w, r = best_of(lambda: squeal.cea(p, law), 3)
        m = 2000 if quick else 10_000
        J = squeal.jacobian(r.lin)[:m]
        wl, ev = best_of(lambda: [np.linalg.eigvals(J[i]) for i in range(m)], 2)
        # same answer: largest real parts agree
        mx = np.array([e.real.max() for e in ev])
        scale = np.abs(r.eig[:m]).max(axis=1)
        agree = bool(np.all(np.abs(mx - r.max_real[:m]) <= 1e-7 * scale))
        out[name] = {
            "points": n,
            "batched_points_per_s": n / w,
            "loop_points_per_s": m / wl,
            "speedup_over_loop": (n / w) / (m / wl),
            "agree": agree,
        }
    return out


def bench_onset_curve(quick: bool) -> dict:
    """An onset curve of about 200 points (target: at most 1 s) on Fig. 5d's (k_r, mu) plane,
    checked against the root finder on lines of constant k_r that it crosses."""
    from squeal.linear.continuation import _Axis, _crossings, onset_curves

    p = squeal.preset("paper-cea")["params"]
    point = lambda x, y: (p.replace(k_r=x), squeal.Coulomb(y))
    xr, yr, step = (3e4, 6e5), (0.0, 0.8), (0.02 if quick else 0.0055)
    run = lambda: onset_curves(point, 3e5, xr, yr, scale=("log", "linear"), ds_max=step)
    run()
    w, curves = best_of(run, 2 if quick else 5)
    c = curves[0]
    ax, ay = _Axis(*xr, "log"), _Axis(*yr, "linear")
    err = 0.0
    for kr in np.geomspace(c.x.min(), c.x.max(), 7)[1:-1]:
        found = squeal.onsets(
            lambda v: point(np.full(np.shape(v), kr) if np.ndim(v) else kr, v), np.linspace(0, 0.8, 161)
        )
        cross = np.sort(ay.to_v(_crossings(c, kr, ax, ay)))
        if len(cross) != len(found):
            err = np.inf
            break
        err = max(err, float(np.max(np.abs(cross - np.sort([o.value for o in found])))))
    return {
        "points": len(c),
        "wall_s": w,
        "max_residual": float(c.residual.max()),
        "max_dev_from_root_finder": err,
        "agree": bool(err <= 1e-3 and c.residual.max() <= 1e-9),
    }


def bench_orbits(quick: bool) -> dict:
    """A limit-cycle branch of 100 points (target: at most 10 s on one core) against the
    brute-force transients that would draw the same diagram: one 1 s transient (the duration
    of the paper's stick-slip studies, ~80 periods) per branch point.  The case: the
    stick-slip set of Fig. 13-14 with c1 = 20 N s/m, tanh, from its subcritical Hopf point
    in v0 in [1, 4] m/s over the fold into the stable creep cycle.  Checked: the branch starts
    at the CEA onset, and (full run) its stable orbit at v0 = 1 m/s has the amplitude a
    transient settles to, within 1 %.  The transients are timed on a few of the branch's
    values and scaled to all of them."""
    from squeal.orbits import continue_orbits

    p = squeal.preset("paper-fig7")["params"].replace(k1=1e5, c1=20.0)
    law = squeal.Stribeck(0.6, 0.3, 0.1)
    opt = squeal.SolverOptions(regularization="tanh")
    rng, n = (1.0, 4.0), (10 if quick else 100)
    onset = squeal.onsets(lambda v: (p.replace(v0=np.asarray(v, float)), law), np.linspace(*rng, 61))[0].value
    run = lambda: continue_orbits(
        p, law, opt, "v0", rng, squeal.Continuation(max_points=n), start="onset", onset_grid=61
    )
    t0 = time.perf_counter()
    (branch,), (info,) = run()
    wall = time.perf_counter() - t0
    values = np.array([o.value for o in branch])
    t_end = 0.05 if quick else 1.0
    sample = values[np.linspace(0, len(values) - 1, 2 if quick else 5).astype(int)]
    tr_opt = squeal.SolverOptions(regularization="tanh", t_end=t_end, output_rate=20000)
    t0 = time.perf_counter()
    for v in sample:
        squeal.simulate(p.replace(v0=float(v)), law, tr_opt, initial={"x1": 1e-3})
    per_transient = (time.perf_counter() - t0) / len(sample) * (1.0 / t_end)  # per 1 s transient
    agree = bool(branch[0].label == "hopf" and abs(branch[0].value - onset) <= 1e-6 * onset)
    amp_dev = None
    if not quick:
        last = branch[-1]
        r = squeal.simulate(
            p.replace(v0=last.value), law, squeal.SolverOptions(regularization="tanh", t_end=2.0), initial={"x1": 1e-3}
        )
        tail = r.y[len(r.y) * 3 // 4 :, :4]
        amp_dev = float(np.max(np.abs(np.max(np.abs(tail - r.x_eq), axis=0)[[0, 3]] / last.amplitude[[0, 3]] - 1)))
        agree = agree and last.stable and amp_dev <= 1e-2 and info.end == "boundary"
    brute = per_transient * len(branch)
    return {
        "points": len(branch),
        "wall_s": wall,
        "flow_evaluations": info.evaluations,
        "end": info.end,
        "labels": sorted({o.label for o in branch} - {""}),
        "transient_1s_wall_s": per_transient,
        "brute_force_s": brute,
        "ratio_brute_over_orbits": brute / wall,
        "amplitude_dev_from_transient": amp_dev,
        "agree": agree,
    }


# ---------------------------------------------------------------------------------------
# 3b, 4, 5, 6: through the pipeline
# ---------------------------------------------------------------------------------------
MAP_STUDY = """
[study]
name = "bench-map"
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
name = "bench-dask"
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


ON_CLUSTER = {"PIPELINE_IN_PROCESS_MAX_S": "0"}  # always start the embedded cluster
PIPELINE = [sys.executable, "-m", "pipeline"]
# --quick: `pipeline` without the study figures (about half of a small study's `pipeline run`
# here; quick mode keeps the benchmarks' own code running, and the tests check the figures)
NO_FIGURES = [
    sys.executable,
    "-c",
    "from pipeline.report import summary; summary.write_study_figures_or_warn = lambda *a: []; "
    "from pipeline.cli import entry; entry()",
]


def run_cli(args, env=None) -> tuple[float, int, str]:
    """Wall time, peak RSS of the process tree's largest child (KiB) and stderr."""
    t0 = time.perf_counter()
    r = subprocess.run([*PIPELINE, *args], capture_output=True, text=True, env={**os.environ, **(env or {})})
    w = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"pipeline {' '.join(args)} failed ({r.returncode}): {r.stderr[-2000:]}")
    return w, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, r.stderr


def run_cli_measured(args, env=None, every_s: float = 0.05) -> dict:
    """`pipeline ARGS` in a subprocess: wall time, and the peak over time of the summed RSS of
    its process tree (client, nannies, workers) and of its largest process, sampled every
    `every_s` (ru_maxrss cannot tell: Linux carries it across fork and exec)."""
    import psutil

    t0 = time.perf_counter()
    p = subprocess.Popen(
        [*PIPELINE, *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **(env or {})},
    )
    import threading

    err = []
    reader = threading.Thread(target=lambda: err.append(p.stderr.read()), daemon=True)
    reader.start()
    peak_tree = peak_one = 0
    root = psutil.Process(p.pid)
    while p.poll() is None:
        try:
            procs = [root, *root.children(recursive=True)]
        except psutil.NoSuchProcess:
            break
        rss = []
        for q in procs:
            try:
                rss.append(q.memory_info().rss)
            except psutil.Error:
                pass
        peak_tree, peak_one = max(peak_tree, sum(rss)), max(peak_one, max(rss, default=0))
        time.sleep(every_s)
    p.wait()
    w = time.perf_counter() - t0
    reader.join()
    if p.returncode != 0:
        raise RuntimeError(f"pipeline {' '.join(args)} failed ({p.returncode}): {err[0][-2000:]}")
    return {"wall_s": w, "peak_tree_rss_mib": peak_tree / 2**20, "peak_process_rss_mib": peak_one / 2**20}


def bench_pipeline(quick: bool) -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        res = d / "res"
        # a stability map end to end (the target: 1e6 points in 12 s and 1.0 GB)
        ne, nmu = (100, 1000) if quick else (1000, 1000)
        (d / "map.toml").write_text(MAP_STUDY.format(ne=ne, nmu=nmu))
        m = run_cli_measured(["run", str(d / "map.toml"), "--results", str(res), "--quiet"])
        out["cea_map"] = {
            "points": ne * nmu,
            **m,
            "points_per_s": ne * nmu / m["wall_s"],
            "peak_rss_mib": m["peak_process_rss_mib"],
        }
        # a 32-run transient study on 1 and 2 workers, then the same study again (all cached)
        nrun = 4 if quick else 32
        t_end = 0.01 if quick else 2.0  # about 0.5 s of work per run with the Lyapunov exponent
        offsets = "[" + ", ".join(f"{1e-6 * (1 + k)}" for k in range(nrun)) + "]"
        walls, phases = {}, {}
        for workers in (1, 2):
            (d / f"tr{workers}.toml").write_text(
                TR_STUDY.format(offsets=offsets, t_end=t_end, rec="true").replace("bench-dask", f"bench-dask-{workers}")
            )
            # a results folder per worker count: one run store would hand the second study the first's runs
            # on the cluster even when the plan is small enough for the client process (quick mode)
            w, _, err = run_cli(
                [
                    "run",
                    str(d / f"tr{workers}.toml"),
                    "--results",
                    str(res / f"w{workers}"),
                    "--workers",
                    str(workers),
                    "--quiet",
                ],
                ON_CLUSTER,
            )
            walls[workers] = w
            phases[workers] = ResultStore(res / f"w{workers}", f"bench-dask-{workers}").read_manifest()["compute_s"]
        tr = ResultStore(res / "w2", "bench-dask-2").read("transient")
        solver = float(tr["solver_wall_s"].sum())
        task = float(tr["wall_s"].sum())
        w_cached, _, _ = run_cli(["run", str(d / "tr2.toml"), "--results", str(res / "w2"), "--quiet"])
        out["dask"] = {
            "runs": nrun,
            "t_end_s": t_end,
            "wall_1_worker_s": walls[1],
            "wall_2_workers_s": walls[2],
            "speedup_2_over_1": walls[1] / walls[2],
            "compute_1_worker_s": phases[1],
            "compute_2_workers_s": phases[2],
            "compute_speedup_2_over_1": phases[1] / phases[2],
            "solver_s_total": solver,
            "task_s_total": task,
            "overhead_per_run_s": (walls[2] * 2 - solver) / nrun,
            "cached_rerun_s": w_cached,
        }
        # many short runs on 1 and 2 workers: batched into tasks by the plan
        nshort = 40 if quick else 2000
        offsets = "[" + ", ".join(f"{1e-7 * (1 + k)}" for k in range(nshort)) + "]"
        sw = {}
        for workers in (1, 2):
            (d / f"sh{workers}.toml").write_text(
                TR_STUDY.format(offsets=offsets, t_end=0.01, rec="true").replace("bench-dask", f"bench-short-{workers}")
            )
            sw[workers], _, _ = run_cli(
                [
                    "run",
                    str(d / f"sh{workers}.toml"),
                    "--results",
                    str(res / f"s{workers}"),
                    "--workers",
                    str(workers),
                    "--quiet",
                ],
                ON_CLUSTER,
            )
        from pipeline.compute.plan import make_plan
        from pipeline.study.schema import load_study as _load

        n_tasks = len(make_plan(_load(d / "sh1.toml"), ResultStore(d / "empty", "x")).batches)
        out["short"] = {
            "runs": nshort,
            "t_end_s": 0.01,
            "tasks": n_tasks,
            "wall_1_worker_s": sw[1],
            "wall_2_workers_s": sw[2],
            "speedup_2_over_1": sw[1] / sw[2],
        }
        # first use after compiling (the target: at most 3 s): a one-run study end to end,
        # a fresh results root each time; in the client process (the plan is too small for a
        # cluster), and forced onto the embedded cluster for comparison
        (d / "one.toml").write_text(
            TR_STUDY.format(offsets="[1e-6]", t_end=0.01, rec="true").replace("bench-dask", "bench-one")
        )
        reps = 1 if quick else 5
        one = {}
        for label, env in (("in_process", {}), ("cluster", ON_CLUSTER)):
            ws = [
                run_cli_measured(
                    ["run", str(d / "one.toml"), "--results", str(res / f"one-{label}-{i}"), "--quiet"], env
                )["wall_s"]
                for i in range(reps)
            ]
            one[label] = float(np.median(ws))
        out["one_run_study_s"] = one["in_process"]
        out["one_run_study_cluster_s"] = one["cluster"]
        out["one_run_study_repeats"] = reps
        # logging: the same runs with and without their recordings, inside the task
        from pipeline.compute import tasks
        from pipeline.study.schema import load_study, transient_runs

        st = load_study(d / "tr2.toml")
        import dataclasses

        runs = [
            dataclasses.replace(r, spec=dataclasses.replace(r.spec, lyapunov=False, t_end=0.5 if not quick else 0.01))
            for r in transient_runs(st)[: (2 if quick else 8)]
        ]
        tasks.transient_task("b", runs[0], True)
        with_rec, _ = best_of(lambda: [tasks.transient_task("b", r, True) for r in runs], 2)
        without, outs = best_of(lambda: [tasks.transient_task("b", r, False) for r in runs], 2)
        one = tasks.transient_task("b", runs[-1], True)
        rrd_bytes = len(one.rrd)
        import pandas as pd

        from pipeline.store import atomic_write_parquet

        big = pd.concat([pd.DataFrame([o.row]) for o in outs] * 100, ignore_index=True)
        wp, _ = best_of(lambda: atomic_write_parquet(d / "x.parquet", big, {}), 3)
        sim = sum(r.spec.t_end for r in runs)
        out["logging"] = {
            "runs": len(runs),
            "with_recording_s": with_rec,
            "without_recording_s": without,
            "recording_overhead": with_rec / without - 1,
            "rrd_bytes_per_sim_s": rrd_bytes / runs[-1].spec.t_end,
            "parquet_write_s_per_1000_rows": wp / len(big) * 1000,
            "sim_s": sim,
            "scheduling_and_logging_share_of_solver": (walls[2] * 2 - solver) / solver,
        }
        # memory of a worker during a 1-second run
        # VmHWM, not ru_maxrss: Linux carries ru_maxrss across exec, so a child would report
        # this (large) benchmark process's peak
        hwm = "print(next(int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmHWM')))"
        code = (
            textwrap.dedent(f"""
            import squeal
            from pipeline.compute import tasks
            from pipeline.study.schema import TransientRun
            p = squeal.preset('paper-fig8')['params']
            run = TransientRun('mem', 'coulomb', {{**p.as_dict(), 'mu': 0.4}},
                               squeal.TransientSpec(t_end={0.05 if quick else 1.0}, output_rate=50000.0, rtol=1e-8,
                                                    atol=1e-12, regularization='tanh', epsilon=1e4,
                                                    transient_fraction=0.5, lyapunov=True, max_steps=50000000,
                                                    initial={{'x2': 4.6e-5}}))
            tasks.transient_task('mem', run, True)
        """)
            + hwm
        )
        base = subprocess.run(
            [sys.executable, "-c", "import squeal\n" + hwm], capture_output=True, text=True
        ).stdout.strip()
        peak = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        if peak.returncode != 0:
            raise RuntimeError(peak.stderr[-2000:])
        out["memory"] = {
            "import_rss_mib": int(base) / 1024,
            "one_run_task_peak_rss_mib": int(peak.stdout.strip()) / 1024,
            "map_peak_rss_mib": out["cea_map"]["peak_rss_mib"],
        }
        out["workers"] = bench_two_workers(d, quick)
        out["sampled"] = bench_sampled_throughput(d, quick)
        out["paper"] = bench_paper(d, quick)
    return out


PHASES = ("plan", "cluster_start", "compute", "tables", "figures")


def bench_two_workers(d: Path, quick: bool) -> dict:
    """1 against 2 workers on 64 runs of 5 s (Lyapunov exponent, no recordings), end to end,
    on the embedded cluster; the part of the run two workers cannot share, F = 2 W2 - W1 (from
    W = F + C / workers), and the phases the 2-worker run's manifest records (the rest of
    its wall time: the interpreter's start, imports, loading the study, the exit)."""
    nrun, t_end = (4, 0.05) if quick else (64, 5.0)
    offsets = "[" + ", ".join(f"{1e-6 * (1 + k)}" for k in range(nrun)) + "]"
    walls, phases = {}, {}
    for workers in (1, 2):
        name = f"bench-workers-{workers}"
        (d / f"{name}.toml").write_text(
            TR_STUDY.format(offsets=offsets, t_end=t_end, rec="false").replace("bench-dask", name)
        )
        res = d / "res" / f"workers-{workers}"
        walls[workers], _, _ = run_cli(
            ["run", str(d / f"{name}.toml"), "--results", str(res), "--workers", str(workers), "--quiet"], ON_CLUSTER
        )
        phases[workers] = ResultStore(res, name).read_manifest()["phases_s"]
    ph = phases[2]
    return {
        "runs": nrun,
        "t_end_s": t_end,
        "wall_1_worker_s": walls[1],
        "wall_2_workers_s": walls[2],
        "speedup_2_over_1": walls[1] / walls[2],
        "unshared_s": 2 * walls[2] - walls[1],
        "phases_2_workers_s": {k: ph.get(k, 0.0) for k in PHASES},
        "other_2_workers_s": walls[2] - sum(ph.get(k, 0.0) for k in PHASES),
        "compute_speedup_2_over_1": phases[1]["compute"] / phases[2]["compute"],
    }


def bench_sampled_throughput(d: Path, quick: bool) -> dict:
    """A sampled study of 10,000 runs of 0.05 s (the basin study's set, 10 values of k2 x 1000
    samples; recordings off, no Lyapunov exponent, as the study) on 2 workers end to end,
    against the solver alone on the same runs: squeal.simulate on every `every`-th of them in
    this process, scaled to all, over 2 cores.  Throughput = (solver alone / 2) / wall."""
    from pipeline.compute.plan import make_plan
    from pipeline.study.schema import load_study, transient_runs

    n, nk2, every = (20, 2, 4) if quick else (1000, 10, 4)
    sets = [
        "study.name=bench-sampled",
        f"sample.n={n}",
        "transient.t_end=0.05",
        f"sweep.k2={{start=1e7, stop=1.5e8, num={nk2}}}",
    ]
    study = ROOT / "studies" / "paper" / "beyond-basin-separation.toml"
    res = d / "res" / "sampled"
    args = ["run", str(study), "--results", str(res), "--quiet", "--workers", "2"]
    wall, _, _ = run_cli(args + [a for s in sets for a in ("--set", s)], ON_CLUSTER)
    man = ResultStore(res, "bench-sampled").read_manifest()
    tr = ResultStore(res, "bench-sampled").read("transient")
    runs = transient_runs(load_study(study, sets))
    some = runs[::every]
    r0 = some[0]
    squeal.simulate(squeal.Params.of(r0.model), squeal.law_of(r0.friction, r0.model), r0.spec.solver_options())
    t0 = time.perf_counter()
    for r in some:
        s = r.spec
        squeal.simulate(
            squeal.Params.of(r.model),
            squeal.law_of(r.friction, r.model),
            s.solver_options(),
            initial=s.initial,
            stop=s.stop,
            transient_fraction=s.transient_fraction,
        )
    solver = (time.perf_counter() - t0) * len(runs) / len(some)
    return {
        "runs": len(runs),
        "t_end_s": 0.05,
        "tasks": len(make_plan(load_study(study, sets), ResultStore(d / "empty-sampled", "x")).batches),
        "wall_s": wall,
        "compute_s": man["compute_s"],
        "solver_alone_s": solver,
        "throughput_of_solver": solver / 2 / wall,
        "solver_wall_s_in_study": float(tr["solver_wall_s"].sum()),
        "task_s_in_study": float(tr["wall_s"].sum()),
    }


def bench_paper(d: Path, quick: bool) -> dict:
    """`make paper` (`pipeline run studies/paper/`, 2 workers) from an empty run store; in
    --quick mode two of its small studies only.  The wall time, and the studies that took
    longest (their manifests' start and end)."""
    import datetime as dt
    import shutil

    src = ROOT / "studies" / "paper"
    if quick:
        src = d / "paper-quick"
        src.mkdir()
        for f in ("fig04-coulomb-mu.toml", "fig07a-coulomb-transient.toml"):
            shutil.copy(ROOT / "studies" / "paper" / f, src / f)
    res = d / "res" / "paper"
    wall, _, _ = run_cli(["run", str(src), "--results", str(res), "--quiet"])
    took = {}
    for m in res.glob("*/manifest.json"):
        h = json.loads(m.read_text())["history"][-1]
        took[m.parent.name] = (
            dt.datetime.fromisoformat(h["finished"]) - dt.datetime.fromisoformat(h["started"])
        ).total_seconds()
    longest = sorted(took.items(), key=lambda kv: -kv[1])[:3]
    return {"studies": len(took), "wall_s": wall, "longest": longest}


def _recording_options():
    """Recording layouts measured against each other (the recording target): the same run recorded with its
    eight series logged each way, everything else as run_recording logs it.  (name, series
    logger, blueprint: "logged" per run, "chunks" made once and sent to every recording, or
    None: none in the recording, run_recording's layout: the study's recordings/blueprint.rbl).
    Each is logged through a RecordingStream, as layout 4 and before were; run_recording makes
    its chunks itself (its own rows of the table)."""
    import pyarrow as pa
    import rerun as rr

    from pipeline.report import recording as R

    def two_entities(rec, res):  # before: `dof` and `contact`, four float32 fields each
        t = R._times(res.t)
        R._samples(rec, "dof", t, squeal.DOFS, res.y[:, :4].T)
        R._samples(rec, "contact", t, squeal.DERIVED_NAMES, res.derived.T)

    def every_sample(rec, res):  # layout 3: every output sample, not every k-th (R.recorded_samples)
        R._samples(rec, R.SERIES, R._times(res.t), R.SERIES_FIELDS, [*res.y[:, :4].T, *res.derived.T])

    def sequence(rec, res):  # the sample number as the timeline: the viewer shows #n, not seconds
        i = R.recorded_samples(res)
        R._samples(
            rec,
            R.SERIES,
            rr.TimeColumn("sample", sequence=i),
            R.SERIES_FIELDS,
            [*res.y[i, :4].T, *res.derived[i].T],
        )

    def float16(rec, res):
        i = R.recorded_samples(res)
        v = np.c_[res.y[i, :4], res.derived[i]].astype(np.float16)
        st = pa.StructArray.from_arrays([pa.array(v[:, k]) for k in range(v.shape[1])], names=list(R.SERIES_FIELDS))
        rec.send_columns(
            R.SERIES,
            indexes=[R._times(res.t[i])],
            columns=rr.DynamicArchetype.columns("squeal", components={"samples": st}),
        )

    return [
        ("two entities dof + contact, float32, blueprint logged per run (before)", two_entities, "logged"),
        ("one entity series, float32, blueprint logged per run", R.log_series, "logged"),
        ("one entity series, float32, blueprint chunks made once, sent to every recording", R.log_series, "chunks"),
        ("one entity series, float32, no blueprint (run_recording: the study's blueprint.rbl)", R.log_series, None),
        ("... with every output sample (layout 3), not every k-th (RECORDED_RATE)", every_sample, None),
        ("... with a sequence timeline (sample number) instead of the time in ns", sequence, None),
        ("... with float16 fields", float16, None),
    ]


def _record_option(rid, res, diag, series, blueprint) -> bytes:
    from pipeline.report import recording as R

    bp = {"logged": R.run_blueprint, "chunks": R._blueprint_chunks, None: lambda: None}[blueprint]()
    rec, stream = R._stream(R.RUN_APPLICATION_ID, rid, bp)
    rec.send_recording_name(rid)
    R.log_properties(rec, "bench", rid, {"run": rid})
    series(rec, res)
    R.log_state(rec, res)
    R.log_spectrum(rec, diag)
    R.log_phase(rec, res, diag)
    return R._finish(rec, stream)


def _timed(fn):
    """(wall s, CPU s of the whole process, result) of one call.  The CPU time counts the
    recording stream's background threads (batcher, encoder) and does not grow when other
    jobs share the cores, which the wall time of a multi-threaded recording does."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w0, time.process_time() - c0, out


def bench_recording(quick: bool) -> dict:
    """A run's recording against its solver, side by side in one process: the Fig. 8 set as
    the study runs it (2 s at the default 25 kHz output; --quick: 0.05 s), and 0.5-s runs of
    it; the solver, run_recording and each recording layout of _recording_options timed in
    turn, 5 rounds (--quick: 2), the best of each in wall and CPU time.  The fixed cost of a
    recording: run_recording of 0.01-s runs of the set (250 samples, no event), the best CPU
    time of 20 (--quick: 5) and its bytes."""
    import dataclasses

    from pipeline.report import recording
    from pipeline.study.schema import load_study, transient_runs

    runs = transient_runs(load_study(ROOT / "studies" / "paper" / "fig08-contact-loss.toml"))
    runs = [runs[0], runs[3], runs[-1]]  # no separation, some, every cycle
    lengths = [0.05] if quick else [runs[0].spec.t_end, 0.5]
    rounds = 2 if quick else 5
    options = _recording_options()
    out = {"output_rate_hz": runs[0].spec.output_rate, "options": [o[0] for o in options], "cases": []}
    out["fixed"] = _recording_fixed_cost(runs, 5 if quick else 20)
    for t_end in lengths:
        case = []
        for r in runs[1:] if quick else runs:
            s = dataclasses.replace(r.spec, t_end=t_end)
            p = squeal.Params(**{k: r.model[k] for k in squeal.NAMES})
            law = squeal.law_of(r.friction, r.model)
            res = squeal.simulate(p, law, s.solver_options(), initial=s.initial)
            diag = squeal.diagnose(res, transient_fraction=s.transient_fraction, lyapunov=False)
            recording.run_recording("bench", r.run_id, res, diag, {"run": r.run_id})  # the blueprint cache
            fns = {
                "solver": lambda: squeal.simulate(p, law, s.solver_options(), initial=s.initial),
                "run_recording": lambda: recording.run_recording("bench", r.run_id, res, diag, {"run": r.run_id}),
                **{
                    name: (lambda series=series, bp=bp: _record_option(r.run_id, res, diag, series, bp))
                    for name, series, bp in options
                },
            }
            wall, cpu, size = {k: [] for k in fns}, {k: [] for k in fns}, {}
            for _ in range(rounds):
                for k, fn in fns.items():
                    w, c, b = _timed(fn)
                    wall[k].append(w)
                    cpu[k].append(c)
                    if isinstance(b, bytes):
                        size[k] = len(b)
            sw, sc = min(wall["solver"]), min(cpu["solver"])
            v = np.c_[res.y[:, :4], res.derived]
            span = np.ptp(v, axis=0)
            f16 = np.max(np.abs(v.astype(np.float16).astype(float) - v), axis=0) / np.where(span > 0, span, np.inf)
            case.append(
                {
                    "x2_offset": s.initial.get("x2", 0.0),
                    "events": len(res.events.t),
                    "samples": len(res.t),
                    "solver_s": sw,
                    "solver_cpu_s": sc,
                    "recording_s": min(wall["run_recording"]),
                    "recording_cpu_s": min(cpu["run_recording"]),
                    "recording_over_solver": min(wall["run_recording"]) / sw,
                    "recording_over_solver_cpu": min(cpu["run_recording"]) / sc,
                    "rrd_bytes_per_sim_s": size["run_recording"] / t_end,
                    "options": {
                        name: {
                            "recording_over_solver": min(wall[name]) / sw,
                            "recording_over_solver_cpu": min(cpu[name]) / sc,
                            "rrd_bytes_per_sim_s": size[name] / t_end,
                        }
                        for name, *_ in options
                    },
                    "float16_error_over_range": dict(zip(recording.SERIES_FIELDS, map(float, f16))),
                }
            )
        out["cases"].append({"t_end_s": t_end, "runs": case})
    first = out["cases"][0]["runs"]
    out["recording_over_solver"] = float(np.median([x["recording_over_solver"] for x in first]))
    out["rrd_bytes_per_sim_s"] = float(np.median([x["rrd_bytes_per_sim_s"] for x in first]))
    return out


def _recording_fixed_cost(runs, rounds: int) -> dict:
    """run_recording of a 0.01-s run of each of `runs`: the best CPU time (whole process: the
    stream's threads count) and the bytes, the largest over the runs."""
    import dataclasses

    from pipeline.report import recording

    cpu, size = [], []
    for r in runs:
        s = dataclasses.replace(r.spec, t_end=0.01)
        res = squeal.simulate(
            squeal.Params.of(r.model), squeal.law_of(r.friction, r.model), s.solver_options(), initial=s.initial
        )
        diag = squeal.diagnose(res, transient_fraction=s.transient_fraction, lyapunov=False)
        fn = lambda: recording.run_recording("bench", r.run_id, res, diag, {"run": r.run_id})
        fn()
        got = [_timed(fn) for _ in range(rounds)]
        cpu.append(min(c for _, c, _ in got))
        size.append(len(got[0][2]))
    return {"t_end_s": 0.01, "cpu_s": float(max(cpu)), "bytes": int(max(size))}


# 1 % of critical damping on each DOF of the Fig. 8 set (nominal stiffnesses; k2 at 2 k_c)
DAMPED_FIG12 = {"c1": 40.0, "c2": 130.0, "c3": 180.0, "c_r": 0.25}


def bench_early_stop(quick: bool) -> dict:
    """stop = "settled" against "none" on the runs of the basin study
    (studies/paper/beyond-basin-separation.toml, fewer samples and k2 values), as the study
    has it (undamped) and with 1 % damping, each run as its task computes it (no recording),
    in one process.  Both sides must give every run the same motion class and the same
    separation and stick verdicts; the saving is the tasks' summed time."""
    from pipeline.compute import tasks
    from pipeline.study.schema import load_study, transient_runs

    n, t_end, k2 = (2, 0.2, "[1e8]") if quick else (16, 0.5, "[2e7, 5e7, 1e8]")
    study = ROOT / "studies" / "paper" / "beyond-basin-separation.toml"
    out = {}
    for label, damping in (("undamped", {}), ("damped_1pct", DAMPED_FIG12)):
        sets = [f"sample.n={n}", f"transient.t_end={t_end}", f"sweep.k2={k2}"] + [
            f"model.{k}={v}" for k, v in damping.items()
        ]
        runs_of = {
            stop: transient_runs(load_study(study, sets + [f'transient.stop="{stop}"'])) for stop in ("none", "settled")
        }
        for runs in runs_of.values():  # warm: the first call of each path in the process loads code
            tasks.transient_task("bench", runs[0], False)
        rows = {"none": [], "settled": []}
        for pair in zip(runs_of["none"], runs_of["settled"]):  # alternately, so both see the same load
            for stop, r in zip(("none", "settled"), pair):
                rows[stop].append(tasks.transient_task("bench", r, False).row)
        a, b = rows["none"], rows["settled"]
        verdict = lambda r: (r["status"], r["motion"], r["separation_fraction"] > 0, r["stick_fraction"] > 0)
        agree = sum(verdict(x) == verdict(y) for x, y in zip(a, b))
        stopped = [y for y in b if y["t_stop_s"] < y["t_end"]]
        out[label] = {
            "runs": len(a),
            "t_end_s": t_end,
            "stopped": len(stopped),
            "stopped_motions": sorted({y["motion"] for y in stopped}),
            "simulated_share": sum(y["t_stop_s"] for y in b) / sum(x["t_end"] for x in a),
            "task_s_none": sum(x["wall_s"] for x in a),
            "task_s_settled": sum(y["wall_s"] for y in b),
            "solver_s_none": sum(x["solver_wall_s"] for x in a),
            "solver_s_settled": sum(y["solver_wall_s"] for y in b),
            "verdicts_agree": agree,
            "agree": agree == len(a),
        }
        o = out[label]
        o["task_saving"] = 1 - o["task_s_settled"] / o["task_s_none"]
    return out


def bench_task_overhead(quick: bool) -> dict:
    """What a transient task computes besides its solver, side by side in
    one process on the Fig. 8 set (0.5 s runs, the study's defaults otherwise): per run the
    solver (the compiled integration, `solver_wall_s`), the diagnostics without the Lyapunov
    exponent, the Lyapunov exponent, the CEA of the run's point as the task gets it (cached
    per point: the first run of a point pays, the cache is cleared before each round) and the
    row (columns, Poincare maxima, events table), each the median of `repeats` rounds; then
    whole tasks with the Lyapunov exponent, without and with the recording (`wall_s /
    solver_wall_s` of their own rows, the measure of the target).  Ratios to the solver: the
    median over the runs."""
    import dataclasses

    from pipeline.compute import tasks
    from pipeline.study.schema import load_study, transient_runs

    runs = transient_runs(load_study(ROOT / "studies" / "paper" / "fig08-contact-loss.toml"))
    t_end = 0.05 if quick else 0.5
    runs = [dataclasses.replace(r, spec=dataclasses.replace(r.spec, t_end=t_end)) for r in runs]
    if quick:
        runs = runs[3::4]
    repeats = 1 if quick else 5
    parts = ("solver", "diagnostics", "lyapunov", "cea", "row", "task", "task_recording")
    times = {r.run_id: {k: [] for k in parts} for r in runs}
    prepared = []
    for r in runs:
        s = r.spec
        p = squeal.Params(**{k: r.model[k] for k in squeal.NAMES})
        law = squeal.law_of(r.friction, r.model)
        prepared.append((r, s, p, law))
        squeal.simulate(p, law, s.solver_options(), initial=s.initial)  # compiled
    tasks.transient_task("bench", runs[0], "all")
    for _ in range(repeats):
        tasks._cea_of_point.cache_clear()
        for r, s, p, law in prepared:
            tm = times[r.run_id]
            res = squeal.simulate(p, law, s.solver_options(), initial=s.initial)
            tm["solver"].append(res.wall_s)
            t0 = time.perf_counter()
            diag = squeal.diagnose(res, transient_fraction=s.transient_fraction, lyapunov=False)
            t1 = time.perf_counter()
            ly = squeal.lyapunov_exponent(res, t_start=diag.window[0])
            t2 = time.perf_counter()
            c = tasks.point_cea(r.friction, r.model)
            t3 = time.perf_counter()
            diag = dataclasses.replace(diag, lyapunov=ly)
            tasks.fill_transient_row(tasks.transient_row_base(r), r, res, diag, c)
            t4 = time.perf_counter()
            tm["diagnostics"].append(t1 - t0)
            tm["lyapunov"].append(t2 - t1)
            tm["cea"].append(t3 - t2)
            tm["row"].append(t4 - t3)
            for key, rec in (("task", "none"), ("task_recording", "all")):
                row = tasks.transient_task("bench", r, rec).row
                tm[key].append(row["wall_s"] / row["solver_wall_s"])
    rows = []
    for r, s, *_ in prepared:
        tm = times[r.run_id]
        sol = float(np.median(tm["solver"]))
        x = {"x2_offset": s.initial.get("x2", 0.0), "solver_s": sol}
        for k in ("diagnostics", "lyapunov", "cea", "row"):
            x[k + "_over_solver"] = float(np.median(tm[k])) / sol
        x["diagnostics_cea_row_over_solver"] = (
            x["diagnostics_over_solver"] + x["cea_over_solver"] + x["row_over_solver"]
        )
        x["task_over_solver"] = float(np.median(tm["task"]))
        x["task_recording_over_solver"] = float(np.median(tm["task_recording"]))
        rows.append(x)
    keys = [k for k in rows[0] if k.endswith("_over_solver")]
    return {
        "t_end_s": t_end,
        "repeats": repeats,
        "runs": rows,
        "solver_s": float(np.median([x["solver_s"] for x in rows])),
        **{k: float(np.median([x[k] for x in rows])) for k in keys},
        **{k + "_range": [float(min(x[k] for x in rows)), float(max(x[k] for x in rows))] for k in keys},
    }


def bench_client(quick: bool) -> dict:
    """The client's own cost per finished task (its performance target): a synthetic stream of
    real task results (one transient run of the Fig. 8 set with its recording, one CEA chunk of
    1000 points with its onsets) fed to the functions that journal them, as run_plan does,
    without Dask; the final merge of the journal timed apart."""
    import dataclasses
    import tempfile

    from pipeline.compute import execute, tasks
    from pipeline.store import RunStore
    from pipeline.study.schema import load_study, transient_runs

    st = load_study(ROOT / "studies" / "paper" / "fig08-contact-loss.toml")
    run = transient_runs(st)[3]
    run = dataclasses.replace(run, spec=dataclasses.replace(run.spec, t_end=0.05, lyapunov=False))
    out = tasks.transient_task("bench", run, True)
    p = squeal.preset("paper-cea")["params"]
    mu = np.linspace(0.0, 0.8, 1000)
    cols = {k: np.full(1000, float(getattr(p, k))) for k in squeal.NAMES}
    cols["mu"] = mu
    rid = np.array([f"c{i:06d}" for i in range(1000)], dtype=object)
    cea_out = tasks.cea_task_for_store("coulomb", cols, rid, np.array(["line0"], dtype=object), "mu", 1000, True)

    class Quiet:
        def failure(self, *a):
            pass

    n_runs, n_chunks = (40, 3) if quick else (400, 20)
    from pipeline.compute.plan import CEAChunk, TransientBatch

    def batch_out(batch):
        rows = pa.Table.from_pylist([{**out.row, "run_id": r.run_id} for r in batch.runs])  # as the task builds it
        ev = out.events
        events = pa.concat_tables(
            [
                tasks.events_table(r.run_id, ev["t"].to_numpy(), ev["kind"].to_numpy(zero_copy_only=False))
                for r in batch.runs
            ]
        )
        return tasks.BatchOutput(rows, events, {r.run_id: out.rrd for r in batch.runs})

    import pyarrow as pa

    per_run, per_run_shared = {}, {}
    with tempfile.TemporaryDirectory() as d:
        runs = RunStore(d, tasks.UNITS)
        counts = execute.Counts()
        for size in (1, 20):  # a long run is a task of its own; short runs come 20 to a task
            batches = [
                TransientBatch(i, [dataclasses.replace(run, run_id=f"r{size}-{i}-{j}") for j in range(size)], f"b{i}")
                for i in range(n_runs // size)
            ]
            outs = [batch_out(b) for b in batches]  # what the workers send back
            t0 = time.perf_counter()
            for b, o in zip(batches, outs):
                execute._transient_done(runs, b, o, None, counts, Quiet(), execute.RecordingBudget(None))
            per_run[size] = (time.perf_counter() - t0) / n_runs
            # --shared-fs: the workers wrote the recordings (not timed: their work) and sent
            # (sha256, size); the client checks each size and journals the digests
            batches = [
                TransientBatch(i, [dataclasses.replace(run, run_id=f"s{size}-{i}-{j}") for j in range(size)], f"s{i}")
                for i in range(n_runs // size)
            ]
            outs, token = [], runs.write_shared_fs_token()
            for b in batches:
                o = batch_out(b)
                outs.append(
                    dataclasses.replace(
                        o,
                        rrds={},
                        token=token,
                        recorded={
                            rid: (runs.put_recording(rid, data, token), len(data)) for rid, data in o.rrds.items()
                        },
                    )
                )
            t0 = time.perf_counter()
            for b, o in zip(batches, outs):
                execute._transient_done(runs, b, o, None, counts, Quiet(), execute.RecordingBudget(None))
            per_run_shared[size] = (time.perf_counter() - t0) / n_runs
        t0 = time.perf_counter()
        runs.flush()
        flush_runs = time.perf_counter() - t0
        t0 = time.perf_counter()
        for i in range(n_chunks):
            execute._cea_done(runs, CEAChunk(i, 0, 1000, False, f"k{i}"), cea_out, None, counts, Quiet())
        per_chunk = (time.perf_counter() - t0) / n_chunks
        t0 = time.perf_counter()
        runs.flush()
        flush_cea = time.perf_counter() - t0
    return {
        "runs": 4 * n_runs,
        "client_s_per_transient_run": per_run[1],
        "client_s_per_batched_run": per_run[20],
        "client_s_per_transient_run_shared_fs": per_run_shared[1],
        "client_s_per_batched_run_shared_fs": per_run_shared[20],
        "rrd_bytes": len(out.rrd),
        "merge_s_for_runs": flush_runs,
        "chunks_of_1000_points": n_chunks,
        "client_s_per_1000_cea_points": per_chunk,
        "merge_s_for_chunks": flush_cea,
    }


def fmt_table(r: dict) -> str:
    L = [
        f"machine: {r['machine']['cpu']}, {r['machine']['cores']} cores, Python {r['machine']['python']}, "
        f"numba {r['machine']['numba']}, numpy {r['machine']['numpy']} ({r['machine']['date']})",
        "",
    ]
    if "transient" in r:
        L.append("| transient case | solver | s per simulated s | us per step | ratio (peer / ours) |")
        L.append("|---|---|---|---|---|")
        for name, c in r["transient"].items():
            m = c["mine"]
            L.append(
                f"| {name} | squeal DP5 + events ({m['steps']} steps, {m['events']} events) | {m['s_per_sim_s']:.4f} | {m['us_per_step']:.3f} | 1 |"
            )
            for k, v in c["peers"].items():
                if "skipped" in v:
                    L.append(f"| {name} | {k} | skipped: {v['skipped']} | | |")
                else:
                    L.append(
                        f"| {name} | {k}{' (no events)' if 'cyrk' in k else ' (events)'} | {v['s_per_sim_s']:.4f} | | {v['ratio_to_mine']:.1f} |"
                    )
            b = c["bound"]
            L.append(
                f"| {name} | evaluation bound: {b['evals_per_step']:.2f} evals/step x {b['rhs_eval_ns']:.1f} ns | {b['bound_s'] / c['t_end_s']:.4f} | | ours / bound = {b['solver_over_bound']:.2f} |"
            )
    if "cea" in r:
        L += [
            "",
            "| CEA | batched points/s | per-point eigvals loop points/s | speed-up | same answer |",
            "|---|---|---|---|---|",
        ]
        for name, c in r["cea"].items():
            L.append(
                f"| {name} | {c['batched_points_per_s']:.3g} | {c['loop_points_per_s']:.3g} | {c['speedup_over_loop']:.1f} | {c['agree']} |"
            )
    if "onset_curve" in r:
        oc = r["onset_curve"]
        L += [
            "",
            "| onset curve (Fig. 5d plane, k_r x mu) | points | wall | max residual | max deviation from the root finder (mu) | agree |",
            "|---|---|---|---|---|---|",
            f"| pseudo-arclength, coalescence | {oc['points']} | {oc['wall_s']:.3f} s | {oc['max_residual']:.2g} | {oc['max_dev_from_root_finder']:.2g} | {oc['agree']} |",
        ]
    if "orbits" in r:
        ob = r["orbits"]
        dev = "" if ob["amplitude_dev_from_transient"] is None else f"{ob['amplitude_dev_from_transient']:.2g}"
        L += [
            "",
            "| limit-cycle branch (stick-slip set, c1 = 20, v0 in [1, 4], from the Hopf point) | points | wall | flow evaluations | brute force: one 1 s transient per point | ratio | amplitude vs transient | agree |",
            "|---|---|---|---|---|---|---|---|",
            f"| shooting + pseudo-arclength ({', '.join(ob['labels'])}; end: {ob['end']}) | {ob['points']} | {ob['wall_s']:.2f} s | "
            f"{ob['flow_evaluations']} | {ob['brute_force_s']:.1f} s ({ob['transient_1s_wall_s']:.3f} s each) | {ob['ratio_brute_over_orbits']:.1f} | {dev} | {ob['agree']} |",
        ]
    if "recording" in r:
        rc = r["recording"]
        for case in rc["cases"]:
            L += [
                "",
                f"| recording of a {case['t_end_s']} s Fig. 8 run at {rc['output_rate_hz'] / 1e3:.0f} kHz | events | solver | recording, wall / CPU | recording / solver, wall / CPU | .rrd per simulated s |",
                "|---|---|---|---|---|---|",
            ]
            for x in case["runs"]:
                L.append(
                    f"| initial x2 offset {x['x2_offset']:.3g} m | {x['events']} | {1e3 * x['solver_s']:.1f} ms | "
                    f"{1e3 * x['recording_s']:.1f} / {1e3 * x['recording_cpu_s']:.1f} ms | "
                    f"{x['recording_over_solver']:.2f} / {x['recording_over_solver_cpu']:.2f} | {x['rrd_bytes_per_sim_s'] / 1e6:.2f} MB |"
                )
        L += [
            "",
            "| recording layout (the same runs, side by side) | "
            + " | ".join(
                f"{c['t_end_s']} s runs: recording / solver in CPU time; MB per simulated s" for c in rc["cases"]
            )
            + " |",
            "|---|" + "---|" * len(rc["cases"]),
        ]
        for name in rc["options"]:
            cells = []
            for c in rc["cases"]:
                o = [x["options"][name] for x in c["runs"]]
                q = [x["recording_over_solver_cpu"] for x in o]
                m = [x["rrd_bytes_per_sim_s"] / 1e6 for x in o]
                cells.append(f"{min(q):.2f}-{max(q):.2f}; {min(m):.2f}-{max(m):.2f}")
            L.append(f"| {name} | " + " | ".join(cells) + " |")
        f16 = {}
        for x in (x for c in rc["cases"] for x in c["runs"]):
            for k, e in x["float16_error_over_range"].items():
                f16[k] = max(f16.get(k, 0.0), e)
        worst = ", ".join(f"{k} {e:.1g}" for k, e in sorted(f16.items(), key=lambda kv: -kv[1])[:4])
        L.append(
            f"| float16: largest rounding error over the series' range in these runs: {worst} |"
            + " |" * len(rc["cases"])
        )
        if "fixed" in rc:
            fx = rc["fixed"]
            L += [
                "",
                f"| a recording's fixed cost: run_recording of {fx['t_end_s']} s runs of the set (best CPU time) | value | target |",
                "|---|---|---|",
                f"| CPU time | {1e3 * fx['cpu_s']:.1f} ms | 5 ms |",
                f"| bytes | {fx['bytes'] / 1e3:.0f} kB | |",
            ]
    if "early_stop" in r:
        L += [
            "",
            '| stop = "settled" against "none", basin study\'s runs (task each, no recording) | runs | stopped early | simulated time | task time none / settled | saving | verdicts agree |',
            "|---|---|---|---|---|---|---|",
        ]
        for k, c in r["early_stop"].items():
            L.append(
                f"| {k.replace('_1pct', ', 1 % damping')} ({c['t_end_s']} s runs) | {c['runs']} | {c['stopped']} ({', '.join(c['stopped_motions']) or '-'}) | "
                f"{100 * c['simulated_share']:.0f} % | {c['task_s_none']:.1f} / {c['task_s_settled']:.1f} s | {100 * c['task_saving']:.0f} % | {c['verdicts_agree']} of {c['runs']} |"
            )
    if "task_overhead" in r:
        to = r["task_overhead"]
        rg = lambda k: f"{to[k]:.3f} ({to[k + '_range'][0]:.3f}-{to[k + '_range'][1]:.3f})"
        L += [
            "",
            f"| a task on the Fig. 8 set ({len(to['runs'])} runs of {to['t_end_s']} s, solver median "
            f"{1e3 * to['solver_s']:.1f} ms; median of {to['repeats']}) | / solver: median (range over the runs) | target |",
            "|---|---|---|",
            f"| diagnostics without the Lyapunov exponent | {rg('diagnostics_over_solver')} | |",
            f"| CEA of the run's point (cached per point) | {rg('cea_over_solver')} | |",
            f"| the row (columns, Poincare maxima, events) | {rg('row_over_solver')} | |",
            f"| diagnostics + CEA + row | {rg('diagnostics_cea_row_over_solver')} | 0.15 |",
            f"| largest Lyapunov exponent | {rg('lyapunov_over_solver')} | 1.1 |",
            f"| whole task with the Lyapunov exponent, no recording (`wall_s / solver_wall_s`) | {rg('task_over_solver')} | |",
            f"| whole task with the Lyapunov exponent and recording | {rg('task_recording_over_solver')} | 2.0 |",
        ]
    if "client" in r:
        c = r["client"]
        L += [
            "",
            "| client's own cost per finished task (synthetic stream, no Dask) | value | target |",
            "|---|---|---|",
            f"| a transient run, one to a task: its recording ({c['rrd_bytes'] / 1e6:.2f} MB), row, events, digests journaled | {1e3 * c['client_s_per_transient_run']:.1f} ms | 5 ms |",
            f"| the same, short runs 20 to a task | {1e3 * c['client_s_per_batched_run']:.1f} ms | 5 ms |",
            f"| with `--shared-fs` (the worker wrote the recording; the client checks its size, journals its digest, row, events), one run to a task | {1e3 * c['client_s_per_transient_run_shared_fs']:.1f} ms | 5 ms |",
            f"| the same, short runs 20 to a task | {1e3 * c['client_s_per_batched_run_shared_fs']:.1f} ms | 5 ms |",
            f"| 1000 CEA points of a chunk: rows, onsets, lines journaled | {1e3 * c['client_s_per_1000_cea_points']:.1f} ms | 2 ms |",
            f"| merging the journal: {c['runs']} runs / {c['chunks_of_1000_points']} chunks | {c['merge_s_for_runs']:.2f} / {c['merge_s_for_chunks']:.2f} s | |",
        ]
    if "pipeline" in r:
        pp = r["pipeline"]
        m, dk, lg, mem = pp["cea_map"], pp["dask"], pp["logging"], pp["memory"]
        L += [
            "",
            "| pipeline | value |",
            "|---|---|",
            f"| {m['points']}-point stability map through `pipeline run` | {m['wall_s']:.1f} s ({m['points_per_s']:.3g} points/s; peak RSS {m['peak_tree_rss_mib']:.0f} MiB summed over client and workers, {m['peak_process_rss_mib']:.0f} MiB its largest process) |",
            f"| {dk['runs']} transient runs of {dk['t_end_s']} s with Lyapunov exponent and recording, 1 worker, end to end | {dk['wall_1_worker_s']:.1f} s |",
            f"| same, 2 workers | {dk['wall_2_workers_s']:.1f} s (speed-up {dk['speedup_2_over_1']:.2f}) |",
            f"| compute phase only (first task submitted to last row merged), 1 / 2 workers | {dk['compute_1_worker_s']:.1f} / {dk['compute_2_workers_s']:.1f} s (speed-up {dk['compute_speedup_2_over_1']:.2f}) |",
            f"| work inside the tasks: solver / whole task (diagnostics, Lyapunov, CEA, recording) | {dk['solver_s_total']:.1f} / {dk['task_s_total']:.1f} s |",
            f"| same study again, all cached | {dk['cached_rerun_s']:.1f} s |",
            f"| {pp['short']['runs']} transient runs of {pp['short']['t_end_s']} s ({pp['short']['tasks']} tasks), 1 / 2 workers, end to end | {pp['short']['wall_1_worker_s']:.1f} / {pp['short']['wall_2_workers_s']:.1f} s (speed-up {pp['short']['speedup_2_over_1']:.2f}) |",
            f"| a one-run study end to end, solver compiled: in the client process (as run) / forced onto the embedded cluster, median of {pp['one_run_study_repeats']} | {pp['one_run_study_s']:.1f} / {pp['one_run_study_cluster_s']:.1f} s |",
            f"| scheduling + logging + start-up per run (2 workers) | {dk['overhead_per_run_s']:.3f} s |",
            f"| recording overhead inside a task | {100 * lg['recording_overhead']:.1f} % |",
            f"| .rrd size per simulated second (the benchmark study's 20 kHz) | {lg['rrd_bytes_per_sim_s'] / 1e6:.2f} MB |",
            f"| Parquet write per 1000 transient rows | {1000 * lg['parquet_write_s_per_1000_rows']:.1f} ms |",
            f"| peak RSS of a worker-like process: after import / one 1-s run as a task (recording, Lyapunov) | {mem['import_rss_mib']:.0f} / {mem['one_run_task_peak_rss_mib']:.0f} MiB |",
        ]
        if "workers" in pp:
            wk, sa, pa_ = pp["workers"], pp["sampled"], pp["paper"]
            ph = ", ".join(f"{k.replace('_', ' ')} {v:.2f}" for k, v in wk["phases_2_workers_s"].items())
            L += [
                f"| {wk['runs']} runs of {wk['t_end_s']} s with Lyapunov exponent, no recordings, 1 / 2 workers, end to end | {wk['wall_1_worker_s']:.1f} / {wk['wall_2_workers_s']:.1f} s (speed-up {wk['speedup_2_over_1']:.2f}, compute phase {wk['compute_speedup_2_over_1']:.2f}) |",
                f"| the part two workers cannot share (2 W2 - W1); the 2-worker run's phases | {wk['unshared_s']:.2f} s; {ph}; interpreter, imports, exit {wk['other_2_workers_s']:.2f} s |",
                f"| sampled study, {sa['runs']} runs of {sa['t_end_s']} s ({sa['tasks']} tasks), 2 workers, end to end / the solver alone on the same runs over 2 cores | {sa['wall_s']:.1f} / {sa['solver_alone_s'] / 2:.1f} s (throughput {sa['throughput_of_solver']:.2f}; in the study: solver {sa['solver_wall_s_in_study']:.1f} s, tasks {sa['task_s_in_study']:.1f} s) |",
                f"| `make paper` from an empty run store ({pa_['studies']} studies), longest: "
                + ", ".join(f"{k} {v:.0f} s" for k, v in pa_["longest"])
                + f" | {pa_['wall_s']:.0f} s |",
            ]
    if "first_use" in r:
        from benchmarks.first_use import fmt

        L += fmt(r["first_use"])
    L += targets_table(r)
    return "\n".join(L)


def targets_table(r: dict) -> list[str]:
    """The speed targets against this run's numbers: a row per target that the run
    measured, with its verdict (in --quick mode the sizes are not the targets' sizes, so the
    verdicts say nothing)."""
    rows = []

    def row(target, measured, ok):
        rows.append(f"| {target} | {measured} | {'yes' if ok else 'no'} |")

    for name, c in r.get("transient", {}).items():
        peers = {k: v["ratio_to_mine"] for k, v in c["peers"].items() if "ratio_to_mine" in v}
        cy = [v for k, v in peers.items() if k.startswith("cyrk")]
        sp = [v for k, v in peers.items() if k.startswith("scipy")]
        if cy:
            row(f"{name}: >= 2x faster than CyRK", f"{min(cy):.1f}x", min(cy) >= 2)
        if sp:
            row(f"{name}: >= 25x faster than scipy's best method", f"{min(sp):.0f}x", min(sp) >= 25)
        row(
            f"{name}: within 1.5x of the evaluation bound",
            f"{c['bound']['solver_over_bound']:.2f}x",
            c["bound"]["solver_over_bound"] <= 1.5,
        )
    for name, c in r.get("cea", {}).items():
        row(
            f"CEA {name}: >= 1e5 points/s on one core",
            f"{c['batched_points_per_s']:.2g}",
            c["batched_points_per_s"] >= 1e5,
        )
    if "onset_curve" in r:
        oc = r["onset_curve"]
        row(f"onset curve: {oc['points']} points in <= 1 s", f"{oc['wall_s']:.2f} s", oc["wall_s"] <= 1.0)
    if "orbits" in r:
        ob = r["orbits"]
        per100 = 100 * ob["wall_s"] / max(ob["points"], 1)
        row(
            "limit cycles: 100 orbits of a branch in <= 10 s",
            f"{ob['points']} in {ob['wall_s']:.1f} s ({per100:.1f} s per 100)",
            per100 <= 10,
        )
    if "task_overhead" in r:
        to = r["task_overhead"]
        for k, lim, what in (
            ("diagnostics_cea_row_over_solver", 0.15, "diagnostics + CEA + row"),
            ("lyapunov_over_solver", 1.1, "largest Lyapunov exponent"),
            ("task_recording_over_solver", 2.0, "whole task with Lyapunov exponent and recording"),
        ):
            row(
                f"{what} <= {lim}x the solver ({to['t_end_s']} s Fig. 8 runs)",
                f"{to[k]:.2f}x ({to[k + '_range'][0]:.2f}-{to[k + '_range'][1]:.2f})",
                to[k] <= lim,
            )
    if "recording" in r:
        rc = r["recording"]
        for case in rc["cases"]:
            q = [x["recording_over_solver_cpu"] for x in case["runs"]]
            mb = [x["rrd_bytes_per_sim_s"] / 1e6 for x in case["runs"]]
            row(
                f"recording <= 0.25x the solver, <= 1 MB per simulated s at the default {rc['output_rate_hz'] / 1e3:.0f} kHz "
                f"({case['t_end_s']} s runs, CPU time)",
                f"{min(q):.2f}-{max(q):.2f}x; {min(mb):.2f}-{max(mb):.2f} MB",
                max(q) <= 0.25 and max(mb) <= 1.0,
            )
        if "fixed" in rc:
            fx = rc["fixed"]
            row(
                "a recording's fixed cost <= 5 ms of CPU (0.01-s runs)",
                f"{1e3 * fx['cpu_s']:.1f} ms ({fx['bytes'] / 1e3:.0f} kB)",
                fx["cpu_s"] <= 5e-3,
            )
    if "pipeline" in r:
        pp = r["pipeline"]
        row(
            "a compiled one-run study end to end <= 3 s",
            f"{pp['one_run_study_s']:.1f} s",
            pp["one_run_study_s"] <= 3,
        )
        dk, sh = pp["dask"], pp["short"]
        if "workers" in pp:
            wk, sa, pa_ = pp["workers"], pp["sampled"], pp["paper"]
            row(
                f"2 workers >= 1.8x 1 worker, {wk['runs']} runs of {wk['t_end_s']} s with Lyapunov exponent, end to end",
                f"{wk['speedup_2_over_1']:.2f}x (compute phase {wk['compute_speedup_2_over_1']:.2f}x)",
                wk["speedup_2_over_1"] >= 1.8,
            )
            row(
                "the part of a run two workers cannot share <= 1.5 s",
                f"{wk['unshared_s']:.2f} s",
                wk["unshared_s"] <= 1.5,
            )
            row(
                f"a sampled study of {sa['runs']} runs of {sa['t_end_s']} s at >= 0.75 of the solver's throughput",
                f"{sa['throughput_of_solver']:.2f}",
                sa["throughput_of_solver"] >= 0.75,
            )
            row(
                f"`make paper` ({pa_['studies']} studies) from an empty run store <= 2 min",
                f"{pa_['wall_s']:.0f} s",
                pa_["wall_s"] <= 120,
            )
        row(
            f"2 workers >= 1.8x 1 worker, {dk['runs']} runs of {dk['t_end_s']} s, end to end",
            f"{dk['speedup_2_over_1']:.2f}x (compute phase {dk['compute_speedup_2_over_1']:.2f}x)",
            dk["speedup_2_over_1"] >= 1.8,
        )
        row(
            f"the same, {sh['runs']} runs of {sh['t_end_s']} s",
            f"{sh['speedup_2_over_1']:.2f}x",
            sh["speedup_2_over_1"] >= 1.8,
        )
        m = pp["cea_map"]
        row(
            f"a {m['points']:.0e}-point map end to end <= 12 s and <= 1.0 GB peak (largest process)",
            f"{m['wall_s']:.1f} s, {m['peak_process_rss_mib'] * 2**20 / 1e9:.2f} GB ({m['peak_tree_rss_mib'] * 2**20 / 1e9:.2f} GB all processes)",
            m["wall_s"] <= 12 and m["peak_process_rss_mib"] * 2**20 <= 1.0e9,
        )
    if "client" in r:
        c = r["client"]
        row(
            "the client <= 5 ms per finished transient run",
            f"{1e3 * c['client_s_per_transient_run']:.1f} ms",
            c["client_s_per_transient_run"] <= 5e-3,
        )
        row(
            "the client <= 2 ms per 1000 CEA points",
            f"{1e3 * c['client_s_per_1000_cea_points']:.1f} ms",
            c["client_s_per_1000_cea_points"] <= 2e-3,
        )
    if "first_use" in r:
        from benchmarks.first_use import target_rows

        for target, measured, ok in target_rows(r["first_use"]):
            row(target, measured, ok)
    if not rows:
        return []
    head = "targets (quick sizes: the verdicts say nothing)" if r.get("quick") else "target"
    return ["", f"| {head} | measured | met |", "|---|---|---|"] + rows


SECTIONS = {
    "transient": bench_transient,
    "cea": bench_cea,
    "recording": bench_recording,
    "task_overhead": bench_task_overhead,
    "client": bench_client,
    "onset_curve": bench_onset_curve,
    "orbits": bench_orbits,
    "early_stop": bench_early_stop,
    "pipeline": bench_pipeline,
    "first_use": bench_first_use,
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks")
    ap.add_argument("--quick", action="store_true", help="tiny sizes: checks that every case still runs")
    ap.add_argument("--no-pipeline", action="store_true", help="skip the cases that go through `pipeline run`")
    ap.add_argument("--only", choices=sorted(SECTIONS), help="one section; prints its table, writes no file")
    a = ap.parse_args(argv)
    global PIPELINE
    PIPELINE = NO_FIGURES if a.quick else [sys.executable, "-m", "pipeline"]
    t0 = time.perf_counter()
    if a.only:
        r = {"quick": a.quick, "machine": machine(), a.only: SECTIONS[a.only](a.quick)}
        print(fmt_table(r))
        return 0
    r = {"quick": a.quick, "machine": machine(), **{k: f(a.quick) for k, f in SECTIONS.items() if k != "pipeline"}}
    if not a.no_pipeline:
        r["pipeline"] = bench_pipeline(a.quick)
    r["total_s"] = time.perf_counter() - t0
    table = fmt_table(r)
    print(table)
    OUT.mkdir(parents=True, exist_ok=True)
    name = "quick.json" if a.quick else "latest.json"
    (OUT / name).write_text(json.dumps(r, indent=2, default=float) + "\n")
    if not a.quick:
        (OUT / "latest.md").write_text(table + "\n")
    print(f"\nwritten {OUT / name} ({r['total_s']:.0f} s)")
    bad = [f"{k}: {n}" for k, c in r["transient"].items() for n, ok in c["agree"].items() if not ok]
    bad += [f"cea {k}" for k, c in r["cea"].items() if not c["agree"]]
    bad += ["onset curve"] if not r["onset_curve"]["agree"] else []
    bad += ["orbits"] if not r["orbits"]["agree"] else []
    bad += [f"early stop {k}" for k, c in r["early_stop"].items() if not c["agree"]]
    if bad:
        print("DISAGREE: " + ", ".join(bad), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
