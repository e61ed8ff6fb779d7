"""Side by side, end to end: a compiled one-run study, or a 1e6-point stability map, for one or more
checkouts (e.g. main and this branch), alternating so that they see the same load; wall time and peak
RSS (summed over the process tree, and its largest process) as `python -m benchmarks` measures them.

    python benchmarks/side_by_side.py CHECKOUT[,CHECKOUT...] one|map REPEATS
    python benchmarks/side_by_side.py /tmp/main,. one 5

Each checkout runs `python -m pipeline run` with its own folder first on PYTHONPATH (so it imports its
own code) and this interpreter."""
import json, os, shutil, statistics, sys, tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.__main__ import MAP_STUDY, TR_STUDY, run_cli_measured  # noqa: E402

roots, case, reps = [str(Path(r).resolve()) for r in sys.argv[1].split(",")], sys.argv[2], int(sys.argv[3])
out = {r: [] for r in roots}
with tempfile.TemporaryDirectory() as d:
    d = Path(d)
    if case == "one":
        (d / "s.toml").write_text(TR_STUDY.format(offsets="[1e-6]", t_end=0.01, rec="true").replace("bench-dask", "bench-one"))
    else:
        (d / "s.toml").write_text(MAP_STUDY.format(ne=1000, nmu=1000))
    for i in range(reps):
        for r in roots:
            os.chdir(r)
            res = d / f"res-{i}"
            m = run_cli_measured(["run", str(d / "s.toml"), "--results", str(res), "--quiet"], {"PYTHONPATH": r})
            m["load"] = os.getloadavg()[0]
            out[r].append(m)
            print(r, i, json.dumps({k: round(v, 2) for k, v in m.items()}), flush=True)
            shutil.rmtree(res, ignore_errors=True)
for r in roots:
    med = lambda k: statistics.median(m[k] for m in out[r])
    print(f"{r}: median wall {med('wall_s'):.1f} s, peak RSS {med('peak_tree_rss_mib'):.0f} MiB summed, "
          f"{med('peak_process_rss_mib'):.0f} MiB largest process")
