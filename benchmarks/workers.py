"""1 worker against 2, end to end, alternating checkouts and worker counts, with the client's own CPU.

    python benchmarks/workers.py CHECKOUT[,CHECKOUT...] STUDY.toml 1,2 REPS [FLAGS[,FLAGS...]]
    python benchmarks/workers.py /tmp/main,. /tmp/long.toml 1,2 3
    python benchmarks/workers.py . /tmp/long.toml 2 3 ,--shared-fs    # without and with --shared-fs

Each `pipeline run` gets a fresh results root and runs from its checkout's folder (so it imports
that checkout's code) with this interpreter.  Prints wall time, the manifest's compute phase, the
CPU seconds of the `pipeline run` process itself (read from /proc every 50 ms: imports, the
in-process scheduler, journaling, publishing, figures; not the workers) and the load average,
then the medians and the 2-vs-1 ratios per checkout.  STUDY is an absolute path (the README's
32 x 2 s and 2000 x 10 ms studies are benchmarks/scaling.py's study with those sweeps).  Linux only
(/proc)."""
import json, os, subprocess, sys, time, tempfile, shutil, statistics
roots, study, ws, reps = sys.argv[1].split(","), sys.argv[2], [int(w) for w in sys.argv[3].split(",")], int(sys.argv[4])
# optional: variants of extra `pipeline run` flags, alternating like the checkouts ("" = none)
flagsets = sys.argv[5].split(",") if len(sys.argv) > 5 else [""]
if len(flagsets) > 1 or flagsets[0]:
    roots = [(r, f) for r in roots for f in flagsets]
else:
    roots = [(r, "") for r in roots]
tick = os.sysconf("SC_CLK_TCK")
def cpu(pid):
    try:
        f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / tick
    except Exception: return None
res = {}
for rep in range(reps):
    for w in ws:
        for root, flags in roots:
            d = tempfile.mkdtemp()
            env = dict(os.environ)
            t0 = time.perf_counter()
            p = subprocess.Popen([sys.executable, "-m", "pipeline", "run", study, "--results", d, "--workers", str(w), "--quiet",
                                  *flags.split()],
                                 cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
            c = 0.0
            while p.poll() is None:
                v = cpu(p.pid); c = v if v is not None else c
                time.sleep(0.05)
            wall = time.perf_counter() - t0
            err = p.stderr.read()
            if p.returncode: print(err[-2000:]); sys.exit(1)
            name = os.path.splitext(os.path.basename(study))[0]
            m = json.load(open(f"{d}/{name}/manifest.json"))
            res.setdefault(((root, flags), w), []).append((wall, m["compute_s"], c))
            print(f"rep {rep} {root} {flags or '-'} w{w} wall {wall:.1f} compute {m['compute_s']:.1f} client_cpu {c:.1f} load {os.getloadavg()[0]:.1f}", flush=True)
            shutil.rmtree(d)
for root in roots:
    a = [statistics.median(x) for x in zip(*res[(root, 1)])] if (root,1) in res else None
    b = [statistics.median(x) for x in zip(*res[(root, 2)])] if (root,2) in res else None
    print(root[0], root[1] or "-", "median w1", [round(x,1) for x in a] if a else "-", "w2", [round(x,1) for x in b] if b else "-",
          f"ratio wall {a[0]/b[0]:.2f} compute {a[1]/b[1]:.2f}" if a and b else "")
