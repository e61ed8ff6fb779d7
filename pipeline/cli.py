"""`pipeline`: run brake-squeal studies, look at their results.

Exit status: 0 all runs ok, 1 some runs failed, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import squeal

from .study import Study, StudyError, load_study

PROJECT_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_RESULTS = "results"
DEFAULT_STUDIES = "studies"


def _err(msg: str, code: int = 2) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return code


def _versions() -> dict[str, str]:
    out = {}
    for pkg in ("brake-squeal", "numpy", "scipy", "numba", "dask", "distributed", "pandas", "pyarrow", "rerun-sdk"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _git_commit() -> str | None:
    try:
        r = subprocess.run(["git", "-C", str(PROJECT_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if r.returncode == 0:
            dirty = subprocess.run(["git", "-C", str(PROJECT_ROOT), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=5).stdout.strip()
            return r.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return None


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _resolve_study(arg: str, studies_dir: str, sets=()) -> Study:
    """A study file, or the name of a study in studies/ (its [study] name or file stem)."""
    p = Path(arg)
    if p.suffix == ".toml" or p.exists():
        return load_study(p, sets)
    d = Path(studies_dir)
    cand = d / f"{arg}.toml"
    if cand.exists():
        return load_study(cand, sets)
    for f in sorted(d.rglob("*.toml")) if d.exists() else []:
        try:
            st = load_study(f, sets)
        except StudyError:
            continue
        if st.name == arg:
            return st
    raise StudyError(arg, "", f"no such study file, and no study of that name in {d}/")


# ---------------------------------------------------------------------------------------
def cmd_validate(a) -> int:
    st = _resolve_study(a.study, a.studies, a.set)
    from .study import cea_plan, transient_runs
    n_cea = cea_plan(st).n if "cea" in st.analyses else 0
    n_tr = len(transient_runs(st)) if "transient" in st.analyses else 0
    print(f"{st.source}: ok: study {st.name!r}, analyses {', '.join(st.analyses)}; "
          f"{n_cea} CEA points, {n_tr} transient runs")
    return 0


def _study_files(arg: str, studies_dir: str, sets) -> list[Study]:
    """One study, or every study file of a folder (all validated before any runs)."""
    p = Path(arg)
    if p.is_dir():
        files = sorted(p.glob("*.toml"))
        if not files:
            raise StudyError(arg, "", "no study files (*.toml) in this folder")
        studies = [load_study(f, sets) for f in files]
        names = [s.name for s in studies]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise StudyError(arg, "study.name", f"two study files share the name {sorted(dup)[0]!r}")
        return studies
    return [_resolve_study(arg, studies_dir, sets)]


class _Client:
    """The Dask client, started on first need and shared by the studies of one command."""

    def __init__(self, a):
        self.a, self.client, self.where = a, None, None

    def get(self):
        if self.client is None:
            from .execute import make_client
            self.client, self.where = make_client(self.a.workers, self.a.scheduler)
        return self.client

    def close(self):
        if self.client is not None:
            try:
                cluster = self.client.cluster
                self.client.close()
                if cluster is not None:
                    cluster.close()
            except Exception:
                pass


def cmd_run(a) -> int:
    from .plan import make_plan
    from .store import ResultStore
    from .tasks import UNITS

    if a.workers < 1:
        return _err(f"--workers {a.workers}: must be >= 1")
    studies = _study_files(a.study, a.studies, a.set)
    if a.dry_run:
        total = 0.0
        for st in studies:
            plan = make_plan(st, ResultStore(a.results, st.name, UNITS), force=a.force)
            print(plan.summary(a.workers))
            total += plan.estimate_s(a.workers)
        if len(studies) > 1:
            print(f"{len(studies)} studies, estimated {total:.0f} s in all (rough)")
        return 0
    holder = _Client(a)
    codes = []
    old = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        for st in studies:
            code = _run_one(a, st, holder)
            codes.append(code)
            if code in (2, 130):
                break
    finally:
        signal.signal(signal.SIGTERM, old)
        holder.close()
    if 130 in codes:
        return 130
    if 2 in codes:
        return 2
    return 1 if 1 in codes else 0


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _run_one(a, st: Study, holder: _Client) -> int:
    from .execute import Counts, Progress, run_plan
    from .plan import make_plan
    from .report import write_study_recording
    from .store import ResultStore, StudyLocked
    from .tasks import UNITS

    store = ResultStore(a.results, st.name, UNITS)
    try:
        store.lock()
    except StudyLocked as e:
        return _err(str(e))
    manifest = {"study": st.name, "source": st.source, "description": st.description,
                "project_version": _versions()["brake-squeal"], "model_version": squeal.MODEL_VERSION,
                "git_commit": _git_commit(), "packages": _versions(), "python": platform.python_version(),
                "host": platform.node(), "started": _now(), "finished": None, "state": "running",
                "command": " ".join(["pipeline"] + sys.argv[1:])}
    interrupted = False
    counts = Counts()
    plan = None
    try:
        store.flush()  # rows journaled by an interrupted earlier run
        plan = make_plan(st, store, force=a.force)
        store.write_text(store.study_toml_path, st.resolved_toml())
        counts.total = len(plan.chunks) + len(plan.runs)
        counts.cached = (len(plan.chunks) - len(plan.todo_chunks)) + len(plan.cached_runs)
        progress = Progress(counts, quiet=a.quiet)
        print(plan.summary(a.workers), file=sys.stderr)
        manifest["cluster"] = None
        if plan.todo_chunks or plan.todo_runs:
            client = holder.get()
            manifest["cluster"] = holder.where
            manifest["workers"] = len(client.scheduler_info()["workers"])
            progress.update(force=True)
            t_phase = time.perf_counter()
            run_plan(plan, store, client, counts, progress)
            manifest["compute_s"] = round(time.perf_counter() - t_phase, 3)  # first submit to last merge
        progress.close()
        write_study_recording(plan, store)
    except KeyboardInterrupt:
        interrupted = True
        store.flush()
    finally:
        manifest.update({"finished": _now(), "state": "interrupted" if interrupted else "finished",
                         "runs": {"total": counts.total, "done": counts.done, "skipped": counts.cached,
                                  "failed": counts.failed,
                                  "failed_cached": len(plan.failed_runs) if plan is not None else 0}})
        store.write_text(store.manifest_path, json.dumps(manifest, indent=2) + "\n")
        store.unlock()
    if interrupted:
        print(f"\ninterrupted: finished runs are kept in {store.dir}. Resume with:\n  pipeline run {a.study}"
              + (f" --results {a.results}" if a.results != DEFAULT_RESULTS else ""), file=sys.stderr)
        return 130
    print(f"results in {store.dir}: {counts.done} done, {counts.cached} cached, {counts.failed} failed", file=sys.stderr)
    return 1 if (counts.failed or plan.failed_runs) else 0


def cmd_list(a) -> int:
    d = Path(a.studies)
    files = sorted(d.rglob("*.toml")) if d.exists() else []
    if not files:
        print(f"no study files in {d}/")
        return 0
    for f in files:
        try:
            st = load_study(f)
        except StudyError as e:
            print(f"{str(f):45s} INVALID: {e}")
            continue
        m = Path(a.results) / st.name / "manifest.json"
        if m.exists():
            man = json.loads(m.read_text())
            r = man.get("runs", {})
            status = f"{man.get('state')} {man.get('finished') or ''}: {r.get('done', 0)} done, {r.get('skipped', 0)} cached, {r.get('failed', 0)} failed"
        else:
            status = "not run"
        print(f"{str(f):45s} {st.name:28s} {status}")
    return 0


def _plan_and_store(a):
    from .plan import make_plan
    from .store import ResultStore
    st = _resolve_study(a.study, a.studies)
    store = ResultStore(a.results, st.name)
    return st, store, make_plan(st, store)


def cmd_show(a) -> int:
    from .report import describe
    st, store, plan = _plan_and_store(a)
    print(describe(plan, store))
    return 0


def _rerun_binary() -> str:
    try:
        import rerun_cli
        b = Path(rerun_cli.__file__).parent / "rerun"
        if b.exists():
            return str(b)
    except ImportError:
        pass
    return shutil.which("rerun") or "rerun"


def cmd_view(a) -> int:
    st, store, plan = _plan_and_store(a)
    if a.run_id:
        p = store.recording_path(a.run_id)
        if not p.exists():
            return _err(f"{st.name}: no recording for run {a.run_id!r} in {p.parent}")
        files = [p]
    else:
        if not store.study_recording_path.exists():
            return _err(f"{st.name}: no study.rrd yet; run: pipeline run {st.source}")
        files = [store.study_recording_path]
    cmd = [_rerun_binary(), "--bind", "127.0.0.1", *map(str, files)]
    env = {**os.environ, "CI": os.environ.get("CI", "1")}
    print(" ".join(cmd), file=sys.stderr)
    return subprocess.call(cmd, env=env)


def cmd_serve(a) -> int:
    import rerun as rr
    st, store, plan = _plan_and_store(a)
    recs = sorted((store.dir / "recordings").glob("*.rrd"))
    if not recs:
        return _err(f"{st.name}: no recordings in {store.dir / 'recordings'}; run: pipeline run {st.source}")
    with rr.server.Server(host="127.0.0.1", port=a.port, datasets={st.name: [str(r) for r in recs]}) as srv:
        url = srv.url() if callable(srv.url) else srv.url
        print(f"serving {len(recs)} recordings of {st.name} as dataset {st.name!r} at {url}\n"
              f"  viewer:  rerun --bind 127.0.0.1 {url}\n"
              f"  python:  rr.catalog.CatalogClient({url!r}).get_dataset({st.name!r})\n"
              "Ctrl-C stops.", flush=True)
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="pipeline", description="Brake-squeal parameter studies: CEA and nonlinear transients on Dask.")
    sub = ap.add_subparsers(dest="cmd", required=True)

    def common(p, results=True):
        p.add_argument("--studies", default=DEFAULT_STUDIES, help="folder of study files (default: studies/)")
        if results:
            p.add_argument("--results", default=DEFAULT_RESULTS, help="results folder (default: results/); a study writes DIR/<study name>/")

    p = sub.add_parser("run", help="run a study", description="Expand a study into runs and compute the missing ones on Dask.")
    p.add_argument("study", help="study file, a folder of study files (run in turn on one cluster), or the name of a study in studies/")
    p.add_argument("--workers", type=int, default=2, help="local worker processes (default 2)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--force", action="store_true", help="recompute runs that already have results")
    p.add_argument("--dry-run", action="store_true", help="print the plan and a time estimate, run nothing")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a study value, e.g. --set model.mu=0.3 (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (failures are still printed)")
    common(p)
    p.set_defaults(fn=cmd_run)

    p = sub.add_parser("validate", help="check a study file without running it")
    p.add_argument("study")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    common(p, results=False)
    p.set_defaults(fn=cmd_validate)

    p = sub.add_parser("list", help="study files and the state of their results")
    common(p)
    p.set_defaults(fn=cmd_list)

    p = sub.add_parser("show", help="summary of a study's tables")
    p.add_argument("study")
    common(p)
    p.set_defaults(fn=cmd_show)

    p = sub.add_parser("view", help="open a study's recording (or one run's) in the Rerun viewer")
    p.add_argument("study")
    p.add_argument("run_id", nargs="?")
    common(p)
    p.set_defaults(fn=cmd_view)

    p = sub.add_parser("serve", help="serve a study's recordings as one Rerun dataset on 127.0.0.1")
    p.add_argument("study")
    p.add_argument("--port", type=int, default=None, help="port (default: a free one)")
    common(p)
    p.set_defaults(fn=cmd_serve)
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        return a.fn(a)
    except StudyError as e:
        return _err(str(e))
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
