"""Recordings of two commits side by side in one process: each commit's pipeline/recording.py
(read with `git show`, run against this checkout's squeal) records the same Fig. 8 runs; the
solver and the two recordings are timed in turn, 5 rounds, the best of each in CPU time of the
whole process (wall time too), and the .rrd sizes.

    python benchmarks/recording_ab.py BEFORE AFTER [T_END ...]
    python benchmarks/recording_ab.py 8c1644a HEAD 2.0 0.5

The runs are those of the recording section of `python -m benchmarks` (no separation, some,
every cycle), at the study's 50 kHz."""
import dataclasses
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import squeal  # noqa: E402
from pipeline.compute import tasks# noqa: E402
from pipeline.study.schema import load_study, transient_runs  # noqa: E402


def module_at(commit: str, d: Path):
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:pipeline/recording.py"], check=True,
                         capture_output=True, text=True).stdout
    path = d / f"recording_{len(list(d.iterdir()))}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w0, time.process_time() - c0, out


def main(argv) -> int:
    commits, lengths = argv[:2], [float(x) for x in argv[2:]] or [2.0, 0.5]
    runs = transient_runs(load_study(ROOT / "studies" / "paper" / "fig08-contact-loss.toml"))
    runs = [runs[0], runs[3], runs[-1]]
    with tempfile.TemporaryDirectory() as d:
        mods = {c: module_at(c, Path(d)) for c in commits}
        print(f"| run | events | solver CPU | " + " | ".join(f"{c}: recording CPU (wall), / solver, MB per simulated s" for c in commits) + " |")
        print("|---|---|---|" + "---|" * len(commits))
        for t_end in lengths:
            for r in runs:
                s = dataclasses.replace(r.spec, t_end=t_end)
                p = squeal.Params(**{k: r.model[k] for k in squeal.NAMES})
                law = squeal.law_of(r.friction, r.model)
                res = squeal.simulate(p, law, s.solver_options(), initial=s.initial)
                diag = squeal.diagnose(res, transient_fraction=s.transient_fraction, lyapunov=False)
                fns = {"solver": lambda: squeal.simulate(p, law, s.solver_options(), initial=s.initial),
                       **{c: (lambda m=m: m.run_recording("ab", r.run_id, res, diag, {"run": r.run_id})) for c, m in mods.items()}}
                for fn in fns.values():
                    fn()  # warm: imports, the blueprint cache
                wall, cpu, size = {k: [] for k in fns}, {k: [] for k in fns}, {}
                for _ in range(5):
                    for k, fn in fns.items():
                        w, c, b = timed(fn)
                        wall[k].append(w)
                        cpu[k].append(c)
                        if isinstance(b, bytes):
                            size[k] = len(b)
                sc = min(cpu["solver"])
                cells = [f"{1e3 * min(cpu[c]):.1f} ms ({1e3 * min(wall[c]):.1f}), {min(cpu[c]) / sc:.2f}, {size[c] / t_end / 1e6:.2f} MB"
                         for c in commits]
                print(f"| {t_end} s, x2 offset {s.initial.get('x2', 0.0):.3g} m | {len(res.events.t)} | {1e3 * sc:.1f} ms | "
                      + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
