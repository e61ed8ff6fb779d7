"""Whether two results roots hold the same tables: every Parquet file of the run store and of
each study folder, read back, compared column by column (values, NaNs equal, types, row order,
column order and the units metadata), timing columns aside (wall_s, solver_wall_s); the run
store's tables sorted by their keys first (their rows are in the order the tasks finished).

    python benchmarks/compare_tables.py RESULTS_A RESULTS_B

Exit status 1 and a line per difference if they differ."""
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from pipeline.store import KEYS  # noqa: E402

TIMING = {"wall_s", "solver_wall_s"}


def same_column(a: pa.ChunkedArray, b: pa.ChunkedArray) -> bool:
    if a.type != b.type or len(a) != len(b):
        return False
    if a.equals(b):
        return True
    if pa.types.is_floating(a.type):  # Arrow's equals counts NaN != NaN
        x, y = a.to_numpy(), b.to_numpy()
        return np.array_equal(x, y, equal_nan=True)
    return bool(pc.all(pc.equal(a, b)).as_py()) and a.null_count == b.null_count


def compare(a_root: Path, b_root: Path) -> list[str]:
    out = []
    fa = {p.relative_to(a_root) for p in a_root.rglob("*.parquet") if "damaged" not in p.parts}
    fb = {p.relative_to(b_root) for p in b_root.rglob("*.parquet") if "damaged" not in p.parts}
    for p in sorted(fa ^ fb):
        out.append(f"{p}: only in {'A' if p in fa else 'B'}")
    for p in sorted(fa & fb):
        ta, tb = pq.read_table(a_root / p), pq.read_table(b_root / p)
        if p.parts[0] == ".runs" and p.stem in KEYS:  # the run store's rows are in the order the tasks finished
            by = [(k, "ascending") for k in KEYS[p.stem] if k in ta.column_names]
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
            if c not in TIMING and not same_column(ta[c], tb[c]):
                out.append(f"{p}: column {c} differs ({ta[c].type} / {tb[c].type})")
        print(f"{p}: {ta.num_rows} rows, {ta.num_columns} columns compared", flush=True)
    return out


if __name__ == "__main__":
    diffs = compare(Path(sys.argv[1]), Path(sys.argv[2]))
    for d in diffs:
        print("DIFFERENT", d)
    print("same" if not diffs else f"{len(diffs)} differences")
    sys.exit(1 if diffs else 0)
