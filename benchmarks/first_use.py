"""First use and command start: the CPU time of the numba compile a fresh clone's `make demo`
needs (in a subprocess with an empty numba cache), and the start of the light `pipeline`
commands (each in a fresh interpreter, median of several)."""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# what `make demo` runs: the Fig. 4 CEA study, then the demo's CEA and transients with Lyapunov exponents
DEMO_ANALYSES = ("cea", "transient")

COMPILE = """
import json, sys, time
from squeal import warmup
out = {}
for name in sys.argv[1:]:
    c0 = time.process_time()
    warmup.compile_kernel(name)
    out[name] = time.process_time() - c0
print(json.dumps(out))
"""


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _timed(args: list[str], env: dict | None = None) -> tuple[float, float, subprocess.CompletedProcess]:
    """Wall and CPU (user + sys) seconds of a subprocess, and its result."""
    c0, t0 = _child_cpu(), time.perf_counter()
    r = subprocess.run(args, capture_output=True, text=True, cwd=ROOT, env={**os.environ, **(env or {})})
    return time.perf_counter() - t0, _child_cpu() - c0, r


def bench_compile(quick: bool) -> dict:
    """The kernels `make demo` compiles, with an empty numba cache: the whole process's CPU
    time (interpreter start and imports included) and each kernel's."""
    from squeal import warmup

    names = ["eigenvalues"] if quick else warmup.kernels_for(DEMO_ANALYSES, lyapunov=True)
    with tempfile.TemporaryDirectory() as cache:
        wall, cpu, r = _timed([sys.executable, "-c", COMPILE, *names], {"NUMBA_CACHE_DIR": cache})
    if r.returncode != 0:
        raise RuntimeError(f"compile failed: {r.stderr[-2000:]}")
    return {"kernels": json.loads(r.stdout.strip().splitlines()[-1]), "cpu_s": cpu, "wall_s": wall}


def _commands(tmp: Path) -> dict[str, list[str]]:
    bad = tmp / "bad.toml"
    bad.write_text((ROOT / "studies" / "demo.toml").read_text().replace("[model]", "[model]\nmuu = 0.3"))
    res = ["--results", str(tmp / "results")]
    return {
        "validate studies/demo.toml": ["validate", "studies/demo.toml"],
        "validate (an unknown key)": ["validate", str(bad)],
        "validate (no such file)": ["validate", str(tmp / "missing.toml")],
        "list": ["list", *res],
        "show fig04-coulomb-mu": ["show", "fig04-coulomb-mu", *res],
        "history fig04-coulomb-mu": ["history", "fig04-coulomb-mu", *res],
        "show (no such study)": ["show", "no-such-study", *res],
    }


def bench_start(quick: bool) -> dict:
    """Each command's median wall and CPU seconds over `repeats` fresh interpreters (the
    results root holds the Fig. 4 study, run first)."""
    repeats = 1 if quick else 7  # quick: that every command runs, not its median
    out = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        pipe = [sys.executable, "-m", "pipeline"]
        r = subprocess.run(
            [*pipe, "run", "studies/paper/fig04-coulomb-mu.toml", "--results", str(tmp / "results")],
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        if r.returncode != 0:
            raise RuntimeError(f"pipeline run failed: {r.stderr[-2000:]}")
        for label, args in _commands(tmp).items():
            walls, cpus = [], []
            for _ in range(repeats):
                w, c, _r = _timed([*pipe, *args])
                walls.append(w)
                cpus.append(c)
            out[label] = {"wall_s": statistics.median(walls), "cpu_s": statistics.median(cpus), "status": _r.returncode}
    return {"repeats": repeats, "load": os.getloadavg()[0], "commands": out}


def bench_first_use(quick: bool) -> dict:
    return {"load_before": os.getloadavg()[0], "compile": bench_compile(quick), "start": bench_start(quick)}


def fmt(r: dict) -> list[str]:
    c, s = r["compile"], r["start"]
    per = ", ".join(f"{k} {v:.1f} s" for k, v in c["kernels"].items())
    L = [
        "",
        f"| first use and command start (load {r['load_before']:.1f} before, {s['load']:.1f} after) | wall | CPU (user + sys) |",
        "|---|---|---|",
        f"| the compile `make demo` needs, empty numba cache, one process ({per}) | {c['wall_s']:.1f} s | {c['cpu_s']:.1f} s |",
    ]
    for label, m in s["commands"].items():
        L.append(
            f"| `pipeline {label}` (exit {m['status']}), median of {s['repeats']} | {m['wall_s']:.2f} s | {m['cpu_s']:.2f} s |"
        )
    return L


def target_rows(r: dict) -> list[tuple[str, str, bool]]:
    c, s = r["compile"], r["start"]
    worst = max(s["commands"].items(), key=lambda kv: kv[1]["wall_s"])
    return [
        ("first use: compile <= 40 s CPU", f"{c['cpu_s']:.1f} s CPU ({c['wall_s']:.0f} s wall)", c["cpu_s"] <= 40),
        (
            "commands start <= 0.5 s (validate, list, show, history, the error paths; median)",
            f"slowest `pipeline {worst[0]}` {worst[1]['wall_s']:.2f} s ({worst[1]['cpu_s']:.2f} s CPU)",
            worst[1]["wall_s"] <= 0.5,
        ),
    ]
