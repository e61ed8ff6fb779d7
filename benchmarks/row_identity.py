"""Results check: the rows of a set of transient runs from this tree against the same rows
saved from another tree (an older commit checked out elsewhere).

    python -m benchmarks.row_identity --save rows.pkl        (in the old tree)
    python -m benchmarks.row_identity --compare rows.pkl     (in this tree)

The runs: the Fig. 8 set (0.5 s, defaults, the switch model too) and the cases of
tests/test_diagnostics.py, each through `pipeline.compute.tasks.transient_task` (no recording), plus
the diagnostics' spectra.  Every column is compared bit for bit except the timings
(`wall_s`, `solver_wall_s`); the Lyapunov columns, which an integration of the pair with other
steps may move, are reported with their difference in units of the old standard error.
Exits 1 when a non-Lyapunov value differs.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import pickle
import sys

import numpy as np

import squeal
from pipeline.compute import tasks
from pipeline.study.schema import TransientRun

TIMING = {"wall_s", "solver_wall_s"}
LYAPUNOV = {"lyapunov_max", "lyapunov_stderr", "lyapunov_status", "motion"}


def runs(quick: bool) -> list[TransientRun]:
    f8 = squeal.preset("paper-fig8")["params"]
    f7 = squeal.preset("paper-fig7")["params"]
    f11 = squeal.preset("paper-fig11")["params"]
    out = []

    def add(name, p, friction, law_fields, initial, **spec):
        model = {**p.as_dict(), **law_fields}
        out.append(TransientRun(name, friction, model, squeal.TransientSpec(initial=initial, **spec)))
    x2s = [7.7e-6, 1.54e-5, 2.31e-5, 3.08e-5, 4.6e-5, 6.15e-5, 9.2e-5, 1.23e-4]
    for x2 in (x2s[::3] if quick else x2s):
        add(f"fig8-tanh-{x2:g}", f8, "coulomb", {"mu": 0.4}, {"x2": x2}, t_end=0.5, output_rate=50000.0)
    for x2 in (x2s[1::3] if quick else x2s[::2]):
        add(f"fig8-switch-{x2:g}", f8, "coulomb", {"mu": 0.4}, {"x2": x2}, t_end=0.5, output_rate=50000.0,
            regularization="switch")
    c1 = 2 * 0.002 * math.sqrt(f7.k1 * f7.m_p)
    add("decaying", f7.replace(c1=c1), "coulomb", {"mu": 0.4}, {"x1": 1e-7, "x2": 1e-7}, t_end=1.0,
        output_rate=20000.0, rtol=1e-9)
    add("stick-slip-periodic", f7.replace(k1=1e5, v0=0.5), "stribeck", {"mu_s": 0.6, "mu_k": 0.3, "gamma": 2.0},
        {"dx1": 0.3}, t_end=1.0, output_rate=5000.0, regularization="switch")
    add("linear-undamped", f8.replace(k2=4e8, k3=4e7), "coulomb", {"mu": 0.4}, {"x2": 1e-5}, t_end=0.1,
        output_rate=50000.0)
    if not quick:
        add("fig11-linear", f11, "coulomb", {"mu": 0.4}, {"x2": 2.2e-5}, t_end=2.0, output_rate=50000.0)
        add("stribeck-growing", f7, "stribeck", {"mu_s": 0.6, "mu_k": 0.3, "gamma": 0.1}, {"x1": 1e-8}, t_end=0.2,
            output_rate=20000.0)
    return out


def compute(quick: bool) -> dict:
    out = {}
    for r in runs(quick):
        row = tasks.transient_task("identity", r, False)["row"]
        s = r.spec
        p = squeal.Params(**{k: r.model[k] for k in squeal.NAMES})
        res = squeal.simulate(p, squeal.law_of(r.friction, r.model), s.solver_options(), initial=s.initial)
        d = squeal.diagnose(res, transient_fraction=s.transient_fraction, lyapunov=False)
        out[r.run_id] = {"row": row, "spectra": {k: (v.frequency_hz, v.amplitude) for k, v in d.spectra.items()}}
        print(f"{r.run_id:24s} {row['status']:6s} lyapunov {row['lyapunov_max']:9.3f} +- {row['lyapunov_stderr']:7.3f} "
              f"({row['lyapunov_status']}), K {row['chaos_01']:.3f}, {row['motion']}", flush=True)
    return out


def same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or np.float64(a).view(np.int64) == np.float64(b).view(np.int64)
    if isinstance(a, (list, np.ndarray)):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and (
            bool(np.array_equal(a.view(np.int64), b.view(np.int64))) if a.dtype == np.float64 else bool(np.array_equal(a, b)))
    return a == b


def compare(old: dict, new: dict) -> int:
    bad = 0
    for rid, o in old.items():
        n = new[rid]
        diff = [k for k in o["row"] if k not in TIMING | LYAPUNOV and not same(o["row"][k], n["row"].get(k))]
        diff += [f"spectrum {k}" for k in o["spectra"] if not all(same(a, b) for a, b in zip(o["spectra"][k], n["spectra"][k]))]
        ro, rn = o["row"], n["row"]
        dl = rn["lyapunov_max"] - ro["lyapunov_max"]
        z = dl / ro["lyapunov_stderr"] if ro["lyapunov_stderr"] > 0 else math.nan
        ident = same(ro["lyapunov_max"], rn["lyapunov_max"]) and same(ro["lyapunov_stderr"], rn["lyapunov_stderr"])
        print(f"{'identical' if not diff else 'DIFFERS  '} {rid:24s} lyapunov old {ro['lyapunov_max']:9.3f} +- "
              f"{ro['lyapunov_stderr']:7.3f}, new {rn['lyapunov_max']:9.3f} +- {rn['lyapunov_stderr']:7.3f}"
              f" ({'bit-identical' if ident else f'{z:+.2f} old stderr'}); motion {ro['motion']} -> {rn['motion']}"
              + (f"  differs in: {', '.join(diff)}" if diff else ""))
        bad += bool(diff)
    print("all non-Lyapunov values identical" if not bad else f"{bad} run(s) differ")
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save")
    g.add_argument("--compare")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    rows = compute(a.quick)
    if a.save:
        with open(a.save, "wb") as f:
            pickle.dump(rows, f)
        return 0
    with open(a.compare, "rb") as f:
        return 1 if compare(pickle.load(f), rows) else 0


if __name__ == "__main__":
    sys.exit(main())
