"""The cost model of the plan's estimates (pipeline.compute.plan), measured again in one process.

    python -m benchmarks.estimate

The plan estimates a study's work from a few constants (a CEA point, a sweep line's onset
search, a transient run's fixed cost and its cost per simulated second, with the Lyapunov
exponent and with a recording).  `--dry-run` prints that estimate, batching packs runs by it,
and a plan estimated under a few seconds runs in the client instead of starting a cluster.
This command measures each constant here (Fig. 8 set transients of 0.05, 0.5 and 2 s, the
Fig. 5c and 5d maps and a sampled map with lines of 41 points) and prints it beside the plan's value: a ratio far from 1 means the
constant should be updated.  Under load every measured number is larger.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _study(text: str):
    import tempfile

    import pipeline

    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "s.toml"
        f.write_text(text)
        return pipeline.load_study(f)


def _fig8(t_end: float, lyapunov: bool) -> str:
    return f"""[study]
name = "estimate"
analyses = ["transient"]
[model]
preset = "paper-fig8"
friction = "coulomb"
mu = 0.4
[sweep]
k2 = {{ start = 1e7, stop = 1.5e8, num = 8 }}
[transient]
t_end = {t_end}
lyapunov = {str(lyapunov).lower()}
initial = {{ x2 = 1.23e-4 }}
"""


def _runs_s(t_end: float, lyapunov: bool, record: bool) -> float:
    """The median seconds of one transient task's run (row, diagnostics, recording)."""
    from pipeline.compute import tasks
    from pipeline.study.schema import transient_runs

    runs = transient_runs(_study(_fig8(t_end, lyapunov)))
    tasks.transient_task("estimate", runs[0], record)  # compiled, cached CEA
    return statistics.median(tasks.transient_task("estimate", r, record).row["wall_s"] for r in runs[1:])


def _fit(t: list[float], s: list[float]) -> tuple[float, float]:
    """(fixed, per simulated second) of a straight line through (t, s)."""
    slope, icpt = np.polyfit(t, s, 1)
    return float(max(icpt, 0.0)), float(slope)


def _cea_s(name: str) -> tuple[int, int, int, float, float]:
    """(points, lines, onsets found, seconds without onsets, seconds with) of a paper map's CEA task."""
    import pipeline
    from pipeline.compute import plan as P
    from pipeline.compute import tasks

    cp = P.cea_plan(pipeline.load_study(ROOT / "studies" / "paper" / f"{name}.toml"))
    out = []
    for onsets in (False, True):
        t0 = time.perf_counter()
        res = tasks.cea_task(cp.friction, cp.columns, cp.run_id, cp.line_id, cp.axis, cp.line_length, onsets)
        out.append(time.perf_counter() - t0)
    return cp.n, len(cp.line_id), len(res.onsets) if res.onsets is not None else 0, out[0], out[1]


def main() -> int:
    from pipeline.compute import plan as P

    print(f"load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", flush=True)
    lengths = [0.05, 0.5, 2.0]
    rows = []
    base = [_runs_s(t, False, False) for t in lengths]
    fixed, per_s = _fit(lengths, base)
    rows += [("TRANSIENT_RUN_OVERHEAD_S", P.TRANSIENT_RUN_OVERHEAD_S, fixed)]
    rows += [("TRANSIENT_S_PER_SIM_S", P.TRANSIENT_S_PER_SIM_S, per_s)]
    lyap = [_runs_s(t, True, False) for t in lengths]
    rows += [("LYAPUNOV_S_PER_SIM_S", P.LYAPUNOV_S_PER_SIM_S, _fit(lengths, np.subtract(lyap, base))[1])]
    rec = [_runs_s(t, False, True) for t in lengths]
    rf, rs = _fit(lengths, np.subtract(rec, base))
    rows += [("RECORDING_S", P.RECORDING_S, rf), ("RECORDING_S_PER_SIM_S", P.RECORDING_S_PER_SIM_S, rs)]
    _cea_s("fig04-coulomb-mu")  # compiled
    maps = ["fig05c-coulomb-k2", "fig05d-coulomb-kr", "beyond-robustness-cea"]
    found = [_cea_s(name) for name in maps]
    for name, (n, _lines, _roots, off, _on) in zip(maps, found):
        rows += [(f"CEA_POINTS_PER_S ({name}, kernel only)", P.CEA_POINTS_PER_S, n / off)]
    # onset seconds = lines * ONSET_S_PER_LINE + onsets * ONSET_S_PER_ROOT, least squares over the maps
    a = np.array([[lines, roots] for _n, lines, roots, _off, _on in found], float)
    per_line, per_root = np.linalg.lstsq(a, np.array([on - off for *_x, off, on in found]), rcond=None)[0]
    rows += [("ONSET_S_PER_LINE", P.ONSET_S_PER_LINE, per_line), ("ONSET_S_PER_ROOT", P.ONSET_S_PER_ROOT, per_root)]
    print(f"{'constant':48} {'plan':>10} {'measured':>10} {'ratio':>7}")
    for name, have, got in rows:
        print(f"{name:48} {have:10.4g} {got:10.4g} {got / have:7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
