"""`pipeline`: run brake-squeal studies, look at their results.

Exit status: 0 all runs ok, 1 some runs failed, 2 bad input or a refused study, 3 an
environment failure (unreachable cluster, disk full, ...), 130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import squeal

from .errors import Interrupted, PipelineError
from .store import DEFAULT_ROOT
from .study.schema import Study, StudyError, load_study

PROJECT_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_RESULTS = DEFAULT_ROOT
DEFAULT_STUDIES = "studies"
SET_HELP = (
    "override a study value, e.g. --set model.mu=0.3 (repeatable); the value is TOML "
    '(0.3, [1, 2], "tanh"), a bare word is taken as a string: --set transient.regularization=tanh'
)
UNSET_HELP = "remove a key of the study file before the --sets, e.g. --unset sweep.mu (its default applies; repeatable)"


def _err(msg: str, code: int = 2) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return code


def _find_study_file(arg: str, studies_dir: str) -> Path | None:
    """A study file, or the file in studies/ whose [study] name or file stem is `arg`."""
    p = Path(arg)
    if p.suffix == ".toml" or p.exists():
        return p
    d = Path(studies_dir)
    if (d / f"{arg}.toml").exists():
        return d / f"{arg}.toml"
    for f in sorted(d.rglob("*.toml")) if d.exists() else []:
        if f.stem == arg:
            return f
    for f in sorted(d.rglob("*.toml")) if d.exists() else []:
        try:  # its validity and name: no samples drawn (the file found is loaded whole)
            if load_study(f, check_samples=False).name == arg:
                return f
        except StudyError:
            continue
    return None


def _resolve_study(arg: str, studies_dir: str, sets=(), unset=()) -> Study:
    """A study file, or the name of a study in studies/ (its [study] name or file stem);
    the overrides apply to the file found, so a bad --set names its key."""
    f = _find_study_file(arg, studies_dir)
    if f is None:
        raise StudyError(arg, "", f"no such study file, and no study of that name in {studies_dir}/")
    return load_study(f, sets, unset)


# ---------------------------------------------------------------------------------------
def cmd_validate(a) -> int:
    st = _resolve_study(a.study, a.studies, a.set, a.unset)
    from .study.schema import n_cea_points, n_points

    n_cea = n_cea_points(st) if "cea" in st.analyses else 0  # counted, not planned (a big map hashes for minutes)
    n_tr = n_points(st) * st.n_samples if "transient" in st.analyses else 0
    print(
        f"{st.source}: ok: study {st.name!r}, analyses {', '.join(st.analyses)}; "
        f"{n_cea} CEA points, {n_tr} transient runs"
    )
    return 0


def _study_files(arg: str, studies_dir: str, sets, unset=()) -> list[Study]:
    """One study, or every study file of a folder (all validated before any runs)."""
    p = Path(arg)
    if p.is_dir():
        files = sorted(p.glob("*.toml"))
        if not files:
            raise StudyError(arg, "", "no study files (*.toml) in this folder")
        studies = [load_study(f, sets, unset) for f in files]
        names = [s.name for s in studies]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise StudyError(arg, "study.name", f"two study files share the name {sorted(dup)[0]!r}")
        return studies
    return [_resolve_study(arg, studies_dir, sets, unset)]


def cmd_run(a) -> int:
    from .compute.plan import make_plan
    from .session import Cluster, run
    from .store import ResultStore

    # a bad --workers, --scheduler, --cluster, --cluster-option or --adapt: exit 2
    cluster = Cluster(
        a.workers,
        a.scheduler,
        a.shared_fs,
        kind=a.cluster,
        options=_cluster_options(a.cluster_option),
        adapt=_adapt(a.adapt),
    )
    studies = _study_files(a.study, a.studies, a.set, a.unset)
    if a.dry_run:
        total = 0.0
        for st in studies:
            plan = make_plan(st, ResultStore(a.results, st.name), force=a.force, batch_s=cluster.batch_s())
            print(plan.summary(a.workers))
            total += plan.estimate_s(a.workers)
        if len(studies) > 1:
            print(f"{len(studies)} studies, estimated {total:.0f} s in all (rough)")
        return 0
    results = []
    old = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        if len(studies) > 1 and _overlapped(studies, a, cluster):
            from .run_folder import folder_command, run_folder

            studies_left = []
            results = run_folder(studies, a.results, cluster, a.force, a.quiet, folder_command(a.study, a, cluster))
        else:
            studies_left = studies
        for st in studies_left:
            try:
                r = run(
                    st, results=a.results, force=a.force, progress=not a.quiet, cluster=cluster, last=st is studies[-1]
                )
                print(f"results in {r.folder}: {r.summary}", file=sys.stderr)
                code, line = r.exit_code, r.summary
            except Interrupted as e:
                print(f"\n{e}. Resume with:\n  {e.resume}", file=sys.stderr)
                code, line = 130, "interrupted"
            except PipelineError as e:
                code, line = _err(str(e), e.exit_code), type(e).__name__
            results.append((st.name, code, line))
            if code in (3, 130):  # the environment failed, or Ctrl-C (a refused study costs only itself)
                break
    finally:
        signal.signal(signal.SIGTERM, old)
        cluster.close()
    codes = [c for _, c, _ in results]
    if len(studies) > 1:
        for name, _code, line in results:
            print(f"  {name:32s} {line}", file=sys.stderr)
        left = len(studies) - len(results)
        print(
            f"{len(results)} of {len(studies)} studies run"
            + (f" ({left} not started)" if left else "")
            + f"; {sum(c == 0 for c in codes)} all ok, {sum(c == 1 for c in codes)} with failed runs",
            file=sys.stderr,
        )
    for c in (130, 3, 2, 1):
        if c in codes:
            return c
    return 0


def _overlapped(studies: list[Study], a, cluster) -> bool:
    """Whether a folder's studies run overlapped on the cluster (run_folder): one of them
    needs it; otherwise they run one after the other, each in this process."""
    from .compute.plan import make_plan
    from .run_folder import overlaps
    from .store import ResultStore

    plans = (make_plan(st, ResultStore(a.results, st.name), force=a.force, batch_s=cluster.batch_s()) for st in studies)
    return overlaps(plans, cluster)  # planned up to the first study that needs the cluster


def _cluster_options(items: list[str]) -> dict:
    """--cluster-option KEY=VALUE...: a dict; a VALUE that reads as JSON (a number, true,
    {"host": "127.0.0.1"}) is that value, any other a string (2GB, 00:30:00)."""
    import json

    out = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise StudyError("--cluster-option", "", f"{item!r}: expected KEY=VALUE, e.g. walltime=01:00:00")
        try:
            out[key.strip()] = json.loads(value)
        except ValueError:
            out[key.strip()] = value
    return out


def _adapt(text: str | None) -> tuple[int, int] | None:
    """--adapt MIN,MAX: (min, max) worker jobs."""
    if text is None:
        return None
    try:
        lo, hi = (int(x) for x in text.split(","))
    except ValueError:
        raise StudyError("--adapt", "", f"{text!r}: expected MIN,MAX worker jobs, e.g. 0,20") from None
    return lo, hi


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def cmd_plot(a) -> int:
    """Figures and study.rrd of the study as last run, from the tables published in its folder."""
    from .report.summary import write_study_figures, write_study_recording
    from .store import TABLES, StudyLocked

    st, store = _as_run(a)
    if not any(store.table_path(t).exists() for t in TABLES):
        return _err(f"{st.name}: no tables in {store.dir}; run: {store.run_hint()}")
    try:
        store.lock()
    except StudyLocked as e:
        return _err(str(e))
    try:
        paths = write_study_figures(st, store)
        if not paths:
            return _err(
                f"{st.name}: the tables in {store.dir} hold nothing to draw (a figure needs a swept parameter)", 1
            )
        write_study_recording(st, store, paths)
    finally:
        store.unlock()
    for p in paths:
        print(p)
    print(store.study_recording_path)
    return 0


def cmd_list(a) -> int:
    from .store import ResultStore, study_folders

    d = Path(a.studies)
    files = sorted(d.rglob("*.toml")) if d.exists() else []
    seen, rows = set(), []
    for f in files:
        try:  # valid or not, and its name: a sampled study's samples are drawn by validate and run
            st = load_study(f, check_samples=False)
        except StudyError as e:
            rows.append((str(f), "INVALID:", str(e)))
            continue
        seen.add(st.name)
        rows.append((str(f), st.name, _state(ResultStore(a.results, st.name))))
    for name in study_folders(a.results):
        if name not in seen:
            rows.append(("(no study file)", name, _state(ResultStore(a.results, name))))
    w = [max((len(r[i]) for r in rows), default=0) for i in (0, 1)]  # columns as wide as their longest entry
    for f, name, state in rows:
        print(f"{f:{w[0]}s}  {name:{w[1]}s}  {state}")
    if not files and not seen and not study_folders(a.results):
        print(f"no study files in {d}/ and no results in {a.results}/")
    return 0


def _state(store) -> str:
    man = store.read_manifest()
    if man is None:
        return "not run" if not store.manifest_path.exists() else "manifest unreadable"
    r = man.get("runs", {})
    if not isinstance(r, dict):
        return "manifest unreadable"
    return (
        f"{man.get('state')} {man.get('finished') or ''}: {r.get('done', 0)} done, "
        f"{r.get('skipped', 0)} cached, {r.get('failed', 0)} failed"
    )


def _as_run(a, check_samples: bool = True):
    """The study as last run, from `results/<name>/study.toml`: STUDY is the name of a study
    folder in the results root (or a study file, whose name is used).  Without
    `check_samples`, a sampled study's samples are not drawn (see load_study)."""
    from .store import ResultStore, plain_name, study_folders

    name = a.study
    if not plain_name(name):  # a path: a study file (whose name is used), never a folder outside the root
        if not Path(name).is_file():
            raise StudyError(
                a.study,
                "",
                f"not a study name (a folder in {a.results}/: no '/', '..' or absolute path) nor a study file",
            )
        name = load_study(name, check_samples=False).name
    store = ResultStore(a.results, name)
    if not store.exists:
        f = _find_study_file(a.study, a.studies)
        if f is not None and f.exists():
            name = load_study(f, check_samples=False).name
            store = ResultStore(a.results, name)
    if not store.exists:
        have = study_folders(a.results)
        raise StudyError(
            a.study,
            "",
            f"no results of that name in {a.results}/ (have: {', '.join(have) or 'none'}); run: pipeline run {a.study}",
        )
    return load_study(store.study_toml_path, check_samples=check_samples), store


def _compare_with_file(a, st: Study, store) -> str | None:
    """Whether the study file it ran from (the manifest's, else the one in studies/) differs
    from the study as run (with the same --set and --unset), and what running it would add."""
    man = store.read_manifest() or {}
    src, sets, unset = man.get("source"), man.get("overrides") or [], man.get("unset") or []
    recorded = isinstance(src, str) and Path(src).is_file()
    f = Path(src) if recorded else _find_study_file(st.name, a.studies)
    if f is None or not f.exists():
        return None
    try:  # the sampled values drawn only when the file is not the study as run
        cur = load_study(f, sets, unset, check_samples=False) if recorded else load_study(f, check_samples=False)
        flags = " ".join([f"--unset {k}" for k in unset] + [f"--set {o}" for o in sets]) if recorded else ""
        if cur.resolved_toml() == st.resolved_toml():
            return f"{f}{f' (with {flags})' if flags else ''} is the study as run"
        cur = load_study(f, sets, unset) if recorded else load_study(f)
    except StudyError as e:
        return f"{f} does not validate: {e}"
    from .compute.plan import make_plan

    plan = make_plan(cur, store)
    pts = sum(c.stop - c.start for c in plan.todo_chunks)
    add = []
    if pts:
        add.append(f"{pts} CEA points")
    if plan.todo_runs:
        add.append(f"{len(plan.todo_runs)} transient runs")
    return (
        f"{f} differs from the study as run; running it would compute "
        + (" and ".join(add) if add else "nothing new (all in the run store)")
        + f": {store.run_hint() if recorded else f'pipeline run {f}'}"
    )


def cmd_show(a) -> int:
    # the study as run was checked when it ran: its sampled values are not drawn again here
    st, store = _as_run(a, check_samples=False)  # first: a bad name fails before the tables' modules load
    store.verify()  # the tables a user reads with pandas
    lines = store.show_text()  # as written with these tables: no pandas, no run store
    if lines is None:
        from .compute.plan import make_plan
        from .report.summary import describe

        print(describe(make_plan(st, store), store))
    else:
        print("\n".join(lines))
    man = store.read_manifest() or {}
    n = len(man.get("history", []))
    if n > 1:
        print(f"  {n - 1} earlier invocation(s): pipeline history {st.name}")
    note = _compare_with_file(a, st, store)
    if note:
        print("  " + note)
    figs = sorted(store.figures_dir.glob("*.png")) if store.figures_dir.is_dir() else []
    if figs:
        print("  figures to open: " + " ".join(map(str, figs)))
    return 0


def cmd_history(a) -> int:
    st, store = _as_run(a, check_samples=False)  # the name and the manifest only
    man = store.read_manifest() or {}
    hist = man.get("history", [])
    print(f"study {st.name}: {len(hist)} invocation(s) of pipeline run")
    for i, h in enumerate(hist):
        print(
            f"  {i + 1:3d}. {h.get('started')} .. {h.get('finished') or '-'} {h.get('state')}: "
            f"{h.get('done', 0)} done, {h.get('cached', 0)} cached ({h.get('failed_cached', 0)} of them failed), "
            f"{h.get('failed', 0)} failed; study {h.get('study_hash')}; {h.get('cluster') or 'no cluster'}, "
            f"compute {h.get('compute_s', 0):.1f} s\n       {h.get('command')}"
        )
        if i > 0:
            print("       " + _changed(hist[i - 1], h))
    return 0


def _changed(before: dict, after: dict) -> str:
    """The study values that differ between two history entries, in words."""
    old, new = before.get("values"), after.get("values")
    if not isinstance(old, dict) or not isinstance(new, dict):
        return "changed: " + (
            "nothing" if before.get("study_hash") == after.get("study_hash") else "not recorded (an older entry)"
        )
    diff = [
        f"{k}: {_short(old.get(k, '(unset)'))} -> {_short(new.get(k, '(unset)'))}"
        for k in sorted(old.keys() | new.keys())
        if old.get(k, "(unset)") != new.get(k, "(unset)")
    ]
    return "changed: " + ("; ".join(diff) if diff else "nothing")


def _short(v) -> str:
    t = str(v)
    return t if len(t) <= 60 else t[:57] + "..."


def _find_run(st: Study, run_id: str):
    from .study.schema import transient_runs

    if "transient" not in st.analyses:
        raise StudyError(st.name, "", "the study has no transient runs (analyses: " + ", ".join(st.analyses) + ")")
    for r in transient_runs(st):
        if r.run_id == run_id:
            return r
    raise StudyError(
        st.name,
        "",
        f"no transient run {run_id!r} in the study as last run (its run_ids are in {st.name}/transient.parquet)",
    )


def record_run(st: Study, store, run_id: str, output_rate: float | None = None) -> Path:
    """Compute the recording of one run of the study here, into the run store; returns its
    path.  Runs are deterministic: the run computed again is the run of the table."""
    import dataclasses

    from .compute import tasks
    from .session import compile_once

    run = _find_run(st, run_id)
    if output_rate is not None:
        try:
            run = dataclasses.replace(run, spec=dataclasses.replace(run.spec, output_rate=float(output_rate)))
        except squeal.ParameterError as e:
            raise StudyError("--output-rate", "", f"got {output_rate!r}, expected {e.allowed}") from None
    compile_once(study=st)
    out = tasks.transient_task(st.name, run, "all")
    if out.rrd is None:
        raise RecordFailed(f"run {run_id}: {out.row['status']}: {out.row['message']}")
    store.runs.write_recording(run_id, out.rrd)
    return store.runs.recording_path(run_id)


class RecordFailed(Exception):
    pass


def cmd_record(a) -> int:
    st, store = _as_run(a)
    if a.output_rate is not None and not a.output_rate > 0:
        return _err(f"--output-rate {a.output_rate:g}: expected a rate in Hz > 0")
    try:
        p = record_run(st, store, a.run_id, a.output_rate)
    except RecordFailed as e:
        return _err(str(e), 1)
    print(_publish_recording(st, store, a.run_id) or p)
    return 0


def _publish_recording(st: Study, store, run_id: str) -> Path | None:
    """The study's tables published again with the new recording: its link in recordings/
    and the transient table's `recording` column; the link, or None when the study's
    max_recordings leaves the run out."""
    from .compute.plan import make_plan
    from .report import views

    store.lock()
    try:
        views.publish(make_plan(st, store), store)
    finally:
        store.unlock()
    p = store.recording_path(run_id)
    if not p.exists():
        print(
            f"{st.name}: run {run_id} is beyond the study's max_recordings = {st.output['max_recordings']}: "
            "its recording is in the run store only",
            file=sys.stderr,
        )
    return p if p.exists() else None


def cmd_view(a) -> int:
    from .report.viewer import rerun_binary

    st, store = _as_run(a)
    if a.run_id:
        p = store.viewable_recording(a.run_id)
        if p is None:
            print(f"{st.name}: no intact recording of run {a.run_id}: computing it", file=sys.stderr)
            try:
                p = record_run(st, store, a.run_id)
            except RecordFailed as e:
                return _err(str(e), 1)
        from .report.recording import write_blueprint_file

        files = [write_blueprint_file(p.parent), p]  # the layout first: the recording holds none
    else:
        if not store.study_recording_path.exists():
            return _err(f"{st.name}: no study.rrd yet; run: {store.run_hint()}")
        files = [store.study_recording_path]
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return _err(
            "no display (neither DISPLAY nor WAYLAND_DISPLAY is set): the viewer opens a window. "
            f"Headless: `pipeline serve {st.name}` and a viewer elsewhere, or render to PNG as "
            "`make screenshots` does (docs/recordings.md)",
            3,
        )
    cmd = [rerun_binary(), "--bind", "127.0.0.1", *map(str, files)]
    env = {**os.environ, "CI": os.environ.get("CI", "1")}
    print(" ".join(cmd), file=sys.stderr)
    return subprocess.call(cmd, env=env)


def cmd_serve(a) -> int:
    from .report.serving import WritesNotRefused, read_only_server

    st, store = _as_run(a)
    if a.port is not None and not 0 < a.port < 65536:
        return _err(f"--port {a.port}: expected a port number in 1..65535")
    recs = store.intact_recordings()  # hashed now: a damaged one is moved aside, not served
    if not recs:
        return _err(f"{st.name}: no intact recordings in {store.recordings_dir}; run: {store.run_hint()}")
    if a.port is not None:
        import socket

        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", a.port))
            except OSError as e:
                return _err(f"--port {a.port}: cannot listen on 127.0.0.1:{a.port} ({e.strerror})", 3)
    try:
        from .report.recording import write_blueprint_file

        srv = read_only_server(
            st.name,
            recs,
            a.port,
            allow_writes=a.allow_local_writes,
            blueprint=write_blueprint_file(store.recordings_dir),
        )
    except WritesNotRefused as e:
        return _err(str(e), 3)
    with srv:
        url = srv.url()
        print(
            f"serving {len(recs)} recordings of {st.name} as dataset {st.name!r} at {url}"
            f"{' (read and WRITE access for every local user)' if a.allow_local_writes else ' (read-only)'}\n"
            f"  viewer:  rerun --bind 127.0.0.1 {url}\n"
            f"  python:  rr.catalog.CatalogClient({url!r}).get_dataset({st.name!r})\n"
            "Ctrl-C stops.",
            flush=True,
        )
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    return 0


def cmd_verify(a) -> int:
    from .store import ResultStore, RunStore, damaged_run_store_files, damaged_study_files, study_folders

    if not Path(a.results).is_dir():
        return _err(f"--results {a.results}: no such folder")
    stores = [_as_run(a)[1]] if a.study else [ResultStore(a.results, n) for n in study_folders(a.results)]
    runs = RunStore(a.results)
    n, bad, sha = damaged_run_store_files(runs)
    rec = runs.dir / "recordings"
    known = {
        (st.st_dev, st.st_ino): not any(b == f for b, _ in bad)
        for f in (rec.glob("*.rrd") if rec.exists() else [])
        for st in [f.stat()]
    }
    for store in stores:
        m, b = damaged_study_files(store, sha, known)
        n, bad = n + m, bad + b
    for f, why in bad:  # one line each (with --repair, the line that says where it went)
        if a.repair:
            runs.quarantine(f, why)
        else:
            print(f"damaged: {f} ({why})")
    print(
        f"{n} files checked under {a.results}: {len(bad) or 'none'} damaged"
        + (
            " (moved aside; `pipeline run` computes them again)"
            if bad and a.repair
            else " (`pipeline verify --repair` moves them aside)"
            if bad
            else ""
        ),
        file=sys.stderr,
    )
    return 3 if bad else 0


def _common(p, results=True):
    p.add_argument("--studies", default=DEFAULT_STUDIES, help="folder of study files (default: studies/)")
    if results:
        p.add_argument(
            "--results",
            default=DEFAULT_RESULTS,
            help="results folder (default: results/); a study writes DIR/<study name>/",
        )


def _run_parser(sub) -> None:
    """`pipeline run`: where and how the study's runs are computed."""
    p = sub.add_parser(
        "run", help="run a study", description="Expand a study into runs and compute the missing ones on Dask."
    )
    p.add_argument(
        "study",
        help="study file, a folder of study files (run in turn on one cluster), or the name of a study in studies/",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="local worker processes, or worker jobs with --cluster slurm/pbs/lsf/sge (default 2)",
    )
    p.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://127.0.0.1:8786")
    p.add_argument(
        "--cluster",
        default="local",
        choices=["local", "slurm", "pbs", "lsf", "sge"],
        help="where the workers run: the embedded local cluster (default), or batch jobs that "
        "dask-jobqueue submits (the hpc extra; docs/cluster.md)",
    )
    p.add_argument(
        "--cluster-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a worker job's setting over ~/.config/dask/jobqueue.yaml, e.g. walltime=01:00:00, "
        "queue=short, account=..., cores=4, memory=8GB (repeatable)",
    )
    p.add_argument(
        "--adapt",
        metavar="MIN,MAX",
        help="a batch cluster scaled with the load between MIN and MAX worker jobs, instead of --workers jobs",
    )
    p.add_argument("--force", action="store_true", help="recompute runs that already have results")
    p.add_argument("--dry-run", action="store_true", help="print the plan and a time estimate, run nothing")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    p.add_argument("--unset", action="append", default=[], metavar="KEY", help=UNSET_HELP)
    p.add_argument("--quiet", action="store_true", help="no progress bar (failures are still printed)")
    p.add_argument(
        "--shared-fs",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the workers see the results folder at the same absolute path (NFS, ...): they write "
        "the recordings themselves and return only their digests (checked before the study "
        "starts); the default with --cluster slurm/pbs/lsf/sge",
    )
    _common(p)
    p.set_defaults(fn=cmd_run)


def _reading_parsers(sub) -> None:
    """The commands that read a study file or the results: validate, list, show, history."""
    p = sub.add_parser("validate", help="check a study file without running it")
    p.add_argument("study")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    p.add_argument("--unset", action="append", default=[], metavar="KEY", help=UNSET_HELP)
    _common(p, results=False)
    p.set_defaults(fn=cmd_validate)

    p = sub.add_parser("list", help="study files and the state of their results")
    _common(p)
    p.set_defaults(fn=cmd_list)

    p = sub.add_parser("show", help="summary of a study's tables (the study as last run)")
    p.add_argument("study", help="name of a study folder in the results root (or a study file)")
    _common(p)
    p.set_defaults(fn=cmd_show)

    p = sub.add_parser("history", help="every `pipeline run` of a study")
    p.add_argument("study", help="name of a study folder in the results root (or a study file)")
    _common(p)
    p.set_defaults(fn=cmd_history)


def _output_parsers(sub) -> None:
    """The commands that draw, show or serve a study's results: plot, view, record, serve."""
    p = sub.add_parser(
        "plot",
        help="draw a study's figures (PNG, SVG) and its study.rrd from its tables",
        description="Write results/<study>/figures/*.png and *.svg from the study's published "
        "tables and refresh study.rrd, which shows them.",
    )
    p.add_argument("study", help="name of a study folder in the results root (or a study file)")
    _common(p)
    p.set_defaults(fn=cmd_plot)

    p = sub.add_parser(
        "view", help="open a study's recording (or one run's, computed first if absent) in the Rerun viewer"
    )
    p.add_argument("study")
    p.add_argument("run_id", nargs="?")
    _common(p)
    p.set_defaults(fn=cmd_view)

    p = sub.add_parser(
        "record",
        help="compute the recording of one transient run on demand, into the run store",
        description="Compute the recording of a run of the study as last run (runs are "
        "deterministic: the same rows), whatever its [output] recordings policy.",
    )
    p.add_argument("study")
    p.add_argument("run_id")
    p.add_argument(
        "--output-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="sample rate of the recording (default: the run's output_rate)",
    )
    _common(p)
    p.set_defaults(fn=cmd_record)

    p = sub.add_parser("serve", help="serve a study's recordings as one Rerun dataset on 127.0.0.1")
    p.add_argument("study")
    p.add_argument("--port", type=int, default=None, help="port (default: a free one)")
    p.add_argument(
        "--allow-local-writes",
        action="store_true",
        help="do not refuse the catalog's write calls: every local user can then add files "
        "readable by you to the dataset (and read their first bytes), create folders and delete the dataset",
    )
    _common(p)
    p.set_defaults(fn=cmd_serve)


def _verify_parser(sub) -> None:
    """`pipeline verify`: the digests of the tables and recordings."""
    p = sub.add_parser(
        "verify",
        help="check every table and recording against its sha256, hashed now",
        description="Hash every table, journal part and recording of the run store, and of the "
        "study folder NAME (or of every study folder), against its digest on record. "
        "One line per damaged file; exit 0 when all are intact, 3 when one is damaged.",
    )
    p.add_argument("study", nargs="?", help="a study folder (default: every one)")
    p.add_argument(
        "--repair",
        action="store_true",
        help="move the damaged files to results/.runs/damaged/ (their runs are computed again by the next `pipeline run`)",
    )
    _common(p)
    p.set_defaults(fn=cmd_verify)


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    ap = argparse.ArgumentParser(
        prog="pipeline", description="Brake-squeal parameter studies: CEA and nonlinear transients on Dask."
    )
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True)
    _run_parser(sub)
    _reading_parsers(sub)
    _output_parsers(sub)
    _verify_parser(sub)
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        return a.fn(a)
    except PipelineError as e:  # bad input (2), a damaged file (3), ...: one line
        return _err(str(e), e.exit_code)
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except OSError as e:  # disk full, permissions, ...: an environment failure, one line
        return _err(f"{e.filename or ''}: {e.strerror or e}".lstrip(": "), 3)


def entry() -> None:
    """The `pipeline` command (and `python -m pipeline`): main(), then exit at once.  Every
    file is written (atomically) and the cluster closed by then; what is skipped is the
    interpreter's teardown of some thousand modules (numba, scipy, pandas, matplotlib, rerun),
    about 0.5 s of CPU here.  An exception escaping main() exits the ordinary way."""
    code = main()
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


if __name__ == "__main__":
    entry()
