"""Side by side, end to end: 2 workers against 1 on many short and a few long transient runs, for one or
more checkouts (e.g. main and this branch), each study in a fresh results root.

    python benchmarks/scaling.py CHECKOUT[,CHECKOUT...] N_SHORT T_SHORT N_LONG T_LONG
    python benchmarks/scaling.py /tmp/main,. 400 0.01 16 2.0

Each checkout runs `python -m pipeline run` from its own folder (so it imports its own code) with this
interpreter; the checkouts alternate, so they see the same load."""
import json, os, subprocess, sys, tempfile, time
from pathlib import Path
roots, ns, ts, nl, tl = sys.argv[1].split(","), int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
ST = """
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
"""
out = {}
with tempfile.TemporaryDirectory() as d:
    d = Path(d)
    for label, n, t in (("short", ns, ts), ("long", nl, tl)):
        if n == 0: continue
        offs = "[" + ", ".join(f"{1e-7 * (1 + k)}" for k in range(n)) + "]"
        for w in (1, 2):
          for root in roots:
            name = f"sc-{label}-{w}"
            (d / f"{name}.toml").write_text(ST.format(name=name, offsets=offs, t_end=t))
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "pipeline", "run", str(d / f"{name}.toml"), "--results", str(d / f"res-{label}-{w}-{Path(root).name}"),
                                "--workers", str(w), "--quiet"], cwd=root, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if r.returncode != 0:
                print(r.stderr[-3000:]); sys.exit(1)
            comp = json.loads((d / f"res-{label}-{w}-{Path(root).name}" / name / "manifest.json").read_text())["compute_s"]
            out[f"{label}_{w}_{root}"] = (wall, comp)
            print(root, label, n, t, "workers", w, f"wall {wall:.1f} s compute {comp:.1f} s", r.stderr.strip().splitlines()[0:3], flush=True)
        for root in roots:
            a, b = out[f"{label}_1_{root}"], out[f"{label}_2_{root}"]
            print(f"{root} {label}: speed-up 2/1 wall {a[0]/b[0]:.2f} compute {a[1]/b[1]:.2f}", flush=True)
