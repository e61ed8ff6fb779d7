"""Two commits on one case: the same case run against each commit's own code, alternately (so both
see the same load), its values compared bit for bit and its timings as new / old.

    python -m benchmarks.compare OLD NEW CASE [--repeats N] [--rounds N] [--quick]
    python -m benchmarks.compare HEAD~3 HEAD transient --quick
    python -m benchmarks.compare main . rows          (a folder, such as ., is used as it is)
    python -m benchmarks.compare --list
    python -m benchmarks.compare tables RESULTS_A RESULTS_B

Each commit is checked out into a temporary git worktree; benchmarks/cases.py of this checkout
runs there with this interpreter and the worktree first on the path, so the commit's squeal and
pipeline are the ones imported (each worktree compiles the solver once: a minute or two).  A
case needs its entry points in both commits (see `--list`): the solver's cases work on any
commit, the cases of pipeline.compute and pipeline.report only from the layout of 8cf8491 on.
Exit status 1 when a value differs, 2 for bad arguments, 3 when a case fails in a commit.

`tables` compares two results roots: every Parquet file of the run store and of each study
folder, read back, column by column (values, NaNs equal, types, row and column order, units
metadata), timing columns aside; the run store's tables sorted by their keys first.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.cases import CASES, TIMING_COLUMNS

ROOT = Path(__file__).resolve().parent.parent
CASES_PY = Path(__file__).resolve().parent / "cases.py"


@contextlib.contextmanager
def checkout(rev: str):
    """A folder holding `rev`'s tree: the folder itself if `rev` is one, else a temporary git
    worktree of the commit (removed afterwards)."""
    if Path(rev).is_dir():
        yield Path(rev).resolve()
        return
    commit = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--verify", f"{rev}^{{commit}}"], capture_output=True, text=True
    )
    if commit.returncode != 0:
        print(f"error: {rev!r} is neither a folder nor a commit of {ROOT}", file=sys.stderr)
        raise SystemExit(2)
    with tempfile.TemporaryDirectory(prefix=f"compare-{rev[:12].replace('/', '-')}-") as d:
        tree = Path(d) / "tree"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree), commit.stdout.strip()], check=True
        )
        try:
            yield tree
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=False)


def run_case(tree: Path, case: str, quick: bool, repeats: int) -> dict:
    """benchmarks/cases.py CASE in `tree`, with `tree`'s code first on the path."""
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "out.json"
        env = {**os.environ, "PYTHONPATH": str(tree), "CI": "1"}
        args = [sys.executable, str(CASES_PY), case, str(out), "--repeats", str(repeats)] + (
            ["--quick"] if quick else []
        )
        r = subprocess.run(args, cwd=tree, env=env, capture_output=True, text=True)
        if r.returncode != 0:
            print(
                f"error: case {case} failed in {tree} (exit {r.returncode}; a commit before the case's "
                f"entry points existed?):\n{r.stderr[-3000:]}",
                file=sys.stderr,
            )
            raise SystemExit(3)
        return json.loads(out.read_text())


def report(names: tuple[str, str], results: list[tuple[dict, dict]]) -> int:
    """Prints the values (identical or not) and the median timings; the number of differing values."""
    old, new = results[0]
    differ = [
        k for k in sorted(set(old["values"]) | set(new["values"])) if old["values"].get(k) != new["values"].get(k)
    ]
    for k in sorted(set(old["values"]) | set(new["values"])):
        print(f"{'DIFFERS  ' if k in differ else 'identical'} {k}")
    if old.get("timings"):
        print(
            f"\n| timing (best of repeats, median of rounds) | {names[0]} | {names[1]} | new / old |\n|---|---|---|---|"
        )
    for k in old.get("timings", {}):
        a = statistics.median(r[0]["timings"][k] for r in results)
        b = statistics.median(r[1]["timings"].get(k, float("nan")) for r in results)
        print(f"| {k} | {a * 1e3:.1f} ms | {b * 1e3:.1f} ms | {b / a:.3f} |")
    for k in old.get("info", {}):
        print(f"{k}: {old['info'][k]:.4g} / {new['info'].get(k, float('nan')):.4g}")
    print(f"load average {os.getloadavg()[0]:.1f}")
    print("all values identical" if not differ else f"{len(differ)} value(s) differ")
    return len(differ)


def compare_commits(a: argparse.Namespace) -> int:
    with checkout(a.old) as old, checkout(a.new) as new:
        results = []
        for i in range(a.rounds):
            pair = (run_case(old, a.case, a.quick, a.repeats), run_case(new, a.case, a.quick, a.repeats))
            results.append(pair)
            print(f"round {i + 1} of {a.rounds} done", file=sys.stderr, flush=True)
    return 1 if report((a.old, a.new), results) else 0


# --- two results roots ---------------------------------------------------------------------


def same_column(a, b) -> bool:
    import numpy as np
    import pyarrow as pa
    import pyarrow.compute as pc

    if a.type != b.type or len(a) != len(b):
        return False
    if a.equals(b):
        return True
    if pa.types.is_floating(a.type):  # Arrow's equals counts NaN != NaN
        return bool(np.array_equal(a.to_numpy(), b.to_numpy(), equal_nan=True))
    if pa.types.is_list(a.type) or pa.types.is_large_list(a.type):  # no Arrow kernel compares lists
        return a.to_pylist() == b.to_pylist()
    return bool(pc.all(pc.equal(a, b)).as_py()) and a.null_count == b.null_count


def _parquet_files(root: Path) -> dict[Path, str | None]:
    """Each table of a results root (relative path) and, for the run store's, its table name."""
    from pipeline.store import KEYS, TABLES, ResultStore, RunStore, study_folders

    runs = RunStore(root)
    out = {}
    for table in KEYS:
        if runs.table_path(table).exists():
            out[runs.table_path(table).relative_to(root)] = table
    for name in study_folders(root):
        st = ResultStore(root, name)
        out.update({st.table_path(t).relative_to(root): None for t in TABLES if st.table_path(t).exists()})
    return out


def compare_tables(a_root: Path, b_root: Path) -> list[str]:
    import pyarrow.parquet as pq

    from pipeline.store import KEYS

    out = []
    fa, fb = _parquet_files(a_root), _parquet_files(b_root)
    for p in sorted(set(fa) ^ set(fb)):
        out.append(f"{p}: only in {'A' if p in fa else 'B'}")
    for p in sorted(set(fa) & set(fb)):
        ta, tb = pq.read_table(a_root / p), pq.read_table(b_root / p)
        if fa[p] in KEYS:  # the run store's rows are in the order the tasks finished
            by = [(k, "ascending") for k in KEYS[fa[p]] if k in ta.column_names]
            ta, tb = ta.sort_by(by), tb.sort_by(by)
        if ta.column_names != tb.column_names:
            out.append(f"{p}: columns {ta.column_names} != {tb.column_names}")
            continue
        if ta.num_rows != tb.num_rows:
            out.append(f"{p}: {ta.num_rows} != {tb.num_rows} rows")
            continue
        ua, ub = (json.loads((t.schema.metadata or {}).get(b"units", b"{}")) for t in (ta, tb))
        if ua != ub:
            out.append(f"{p}: units {ua} != {ub}")
        for c in ta.column_names:
            if c not in TIMING_COLUMNS and not same_column(ta[c], tb[c]):
                out.append(f"{p}: column {c} differs ({ta[c].type} / {tb[c].type})")
        print(f"{p}: {ta.num_rows} rows, {ta.num_columns} columns compared", flush=True)
    return out


def tables_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.compare tables", description="Whether two results roots hold the same tables."
    )
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    a = ap.parse_args(argv)
    diffs = compare_tables(a.a, a.b)
    for d in diffs:
        print("DIFFERENT", d)
    print("same" if not diffs else f"{len(diffs)} differences")
    return 1 if diffs else 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["tables"]:
        return tables_main(argv[1:])
    if "--list" in argv:
        for name, (_, what) in CASES.items():
            print(f"{name:14s} {what}")
        return 0
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.compare",
        description=__doc__.split("\n\n")[0],
        epilog="Also: --list (the cases), tables RESULTS_A RESULTS_B.",
    )
    ap.add_argument("old", help="commit (or folder) measured first")
    ap.add_argument("new", help="commit (or folder) compared with it")
    ap.add_argument("case", choices=list(CASES))
    ap.add_argument("--repeats", type=int, default=3, help="calls per round in one process (the best counts)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating runs of old and new (the median counts)")
    ap.add_argument("--quick", action="store_true", help="shorter runs, fewer of them")
    return compare_commits(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
