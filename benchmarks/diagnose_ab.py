"""`diagnose` of two commits side by side in one process: each commit's squeal/_diagnostics.py
(read with `git show`, loaded into this checkout's squeal package) diagnoses the same runs of
the Fig. 8 set; the solver and the two diagnoses are timed in turn, 7 rounds, the median of
each in CPU time of the process (which, unlike wall time, does not grow when other jobs share
the cores), and their values compared bit for bit (K, motion, spectra, frequencies, stick
fraction).

    python benchmarks/diagnose_ab.py BEFORE AFTER [T_END]
    python benchmarks/diagnose_ab.py f786042 HEAD 0.5
"""
import dataclasses
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import squeal  # noqa: E402
from pipeline.compute import tasks# noqa: E402
from pipeline.study.schema import load_study, transient_runs  # noqa: E402


def module_at(commit: str, d: Path, k: int):
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:squeal/_diagnostics.py"], check=True,
                         capture_output=True, text=True).stdout
    path = d / f"diagnostics_{k}.py"  # its own file: numba caches _translation beside it
    path.write_text(src)
    name = f"squeal._diagnostics_ab{k}"  # inside the package: its relative imports work
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def same(a, b) -> bool:
    return (np.array_equal([a.chaos_01, a.dominant_frequency_hz, a.stick_fraction, a.separation_fraction],
                           [b.chaos_01, b.dominant_frequency_hz, b.stick_fraction, b.separation_fraction], equal_nan=True)
            and a.motion == b.motion and a.dof_frequency_hz == b.dof_frequency_hz
            and all(np.array_equal(a.spectra[k].amplitude, b.spectra[k].amplitude)
                    and np.array_equal(a.spectra[k].frequency_hz, b.spectra[k].frequency_hz) for k in a.spectra))


def main(argv) -> int:
    commits, t_end = argv[:2], float(argv[2]) if len(argv) > 2 else 0.5
    runs = transient_runs(load_study(ROOT / "studies" / "paper" / "fig08-contact-loss.toml"))
    with tempfile.TemporaryDirectory() as d:
        mods = {c: module_at(c, Path(d), k) for k, c in enumerate(commits)}
        print(f"| run ({t_end} s) | solver CPU | " + " | ".join(f"{c}: diagnose CPU, / solver" for c in commits)
              + " | after / before | values identical |")
        print("|---|---|" + "---|" * len(commits) + "---|---|")
        ratios, bad = [], 0
        for r in runs:
            s = dataclasses.replace(r.spec, t_end=t_end)
            p = squeal.Params(**{k: r.model[k] for k in squeal.NAMES})
            law = squeal.law_of(r.friction, r.model)
            res = squeal.simulate(p, law, s.solver_options(), initial=s.initial)
            fns = {"solver": lambda: squeal.simulate(p, law, s.solver_options(), initial=s.initial),
                   **{c: (lambda m=m: m.diagnose(res, transient_fraction=s.transient_fraction, lyapunov=False))
                      for c, m in mods.items()}}
            out = {c: fns[c]() for c in commits}  # warm, and the values compared
            ident = same(*out.values())
            bad += not ident
            cpu = {k: [] for k in fns}
            for _ in range(7):
                for k, fn in fns.items():
                    c0 = time.process_time()
                    fn()
                    cpu[k].append(time.process_time() - c0)
            med = {k: float(np.median(v)) for k, v in cpu.items()}
            ratios.append(med[commits[1]] / med[commits[0]])
            print(f"| x2 offset {s.initial.get('x2', 0.0):.3g} m | {1e3 * med['solver']:.1f} ms | "
                  + " | ".join(f"{1e3 * med[c]:.2f} ms, {med[c] / med['solver']:.3f}" for c in commits)
                  + f" | {ratios[-1]:.3f} | {ident} |", flush=True)
        print(f"median after / before: {np.median(ratios):.3f}; runs whose values differ: {bad}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
