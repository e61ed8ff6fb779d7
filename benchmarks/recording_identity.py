"""Recordings check: the run recordings of two commits' pipeline/recording.py (read with `git
show`, run against this checkout's squeal) for the same Fig. 8 runs, read back chunk by chunk
(rerun.chunk.RrdReader) and compared entity by entity: every component column's type and
values, the time column included; row ids, chunk ids, log times and the recording's start
time aside (they differ between any two recordings).  The blueprint store is not compared (its
views carry fresh ids in every process).  Exits 1 when an entity differs.

    python benchmarks/recording_identity.py BEFORE AFTER [T_END ...]
    python benchmarks/recording_identity.py f786042 HEAD 0.01 0.5
"""
import dataclasses
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import squeal  # noqa: E402
from pipeline.compute import tasks# noqa: E402
from pipeline.study.schema import load_study, transient_runs  # noqa: E402
from recording_ab import module_at  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

SKIP = ("log_time", "log_tick")


def content(rrd: bytes, path: Path) -> dict:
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
                if md.get("rerun:kind") == "control" or f.name in SKIP or "start_time" in comp:
                    continue
                cols[comp] = (str(f.type), rb.column(i).to_pylist())
            out.setdefault(str(ch.entity_path), []).append(cols)
    return {e: sorted(v, key=repr) for e, v in out.items()}


def main(argv) -> int:
    commits, lengths = argv[:2], [float(x) for x in argv[2:]] or [0.01, 0.5]
    runs = transient_runs(load_study(ROOT / "studies" / "paper" / "fig08-contact-loss.toml"))
    bad = 0
    with tempfile.TemporaryDirectory() as d:
        mods = [module_at(c, Path(d)) for c in commits]
        for r in [runs[0], runs[3], runs[-1]]:
            for t_end in lengths:
                s = dataclasses.replace(r.spec, t_end=t_end)
                p = squeal.Params(**{k: r.model[k] for k in squeal.NAMES})
                res = squeal.simulate(p, squeal.law_of(r.friction, r.model), s.solver_options(), initial=s.initial)
                diag = squeal.diagnose(res, transient_fraction=s.transient_fraction, lyapunov=False)
                a, b = (content(m.run_recording("identity", r.run_id, res, diag, {"run": r.run_id}), Path(d) / f"{k}.rrd")
                        for k, m in enumerate(mods))
                diff = [e for e in sorted(set(a) | set(b)) if a.get(e) != b.get(e)]
                bad += bool(diff)
                print(f"{r.run_id} {t_end} s, {len(res.events.t)} events: {len(a)} / {len(b)} entities, "
                      + (f"DIFFER: {', '.join(diff)}" if diff else "identical"), flush=True)
    print("all recordings identical" if not bad else f"{bad} recording(s) differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
