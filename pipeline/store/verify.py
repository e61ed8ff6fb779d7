"""`pipeline verify`: every table, journal part and recording against its digest, hashed now;
nothing moved unless asked."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from .atomic import file_digest, read_checksums
from .folders import ResultStore
from .runs import RunStore
from .schemas import RUN_TABLES, TABLES


# --- `pipeline verify`: every file against its digest, hashed now, nothing moved ---------------
def _damage(f: Path, expected: set[str]) -> str | None:
    """Why `f` is damaged, or None: intact, or gone (merged away by a concurrent run)."""
    try:
        d = file_digest(f)
    except FileNotFoundError:
        return None
    except OSError as e:
        return f"unreadable: {e.strerror}"
    return None if d in expected else "checksum mismatch" if expected else "no checksum on record"


def damaged_run_store_files(runs: RunStore) -> tuple[int, list[tuple[Path, str]], dict[str, str]]:
    """The run store's tables, journal parts and recordings, each hashed now against its digest
    on record.  Returns (files checked, [(damaged file, why)], run_id -> recording digest as
    read from the intact recordings table and parts); reads only, moves nothing."""
    n, bad, c = 0, [], runs._checksums()
    intact_rec = []
    for t in RUN_TABLES:
        p = runs.table_path(t)
        files = ([(p, set(c.get(t, ())))] if p.exists() else []) + [
            (f, {f.stem.rsplit("-", 1)[-1]}) for f in runs._part_files(t)
        ]
        for f, expected in files:
            n += 1
            if (why := _damage(f, expected)) is not None:
                bad.append((f, why))
            elif t == "recordings":
                intact_rec.append(f)
    sha = {}
    for f in intact_rec:  # the table first, then the parts oldest first: a newer row wins
        try:
            t = (
                pa.ipc.open_file(pa.BufferReader(f.read_bytes())).read_all()
                if f.suffix == ".arrow"
                else pq.read_table(f, columns=["run_id", "sha256"])
            )
            sha.update(zip(t["run_id"].to_pylist(), t["sha256"].to_pylist()))
        except FileNotFoundError:
            continue
        except (OSError, pa.ArrowException) as e:
            bad.append((f, f"unreadable: {str(e).splitlines()[0][:120]}"))
    d = runs.dir / "recordings"
    for f in sorted(d.glob("*.rrd")) if d.exists() else []:
        n += 1
        if (why := _damage(f, {sha[f.stem]} if f.stem in sha else set())) is not None:
            bad.append((f, why))
    return n, bad, sha


def damaged_study_files(
    store: ResultStore, sha: dict[str, str], known: dict[tuple, bool] | None = None
) -> tuple[int, list[tuple[Path, str]]]:
    """A study folder's tables (against its checksums.json) and recordings (against the run
    store's digests `sha`), hashed now; `known` maps (device, inode) of files already hashed
    to whether they were intact (a hard link into the run store is not read twice)."""
    n, bad, c = 0, [], read_checksums(store.checksums_path)
    known = {} if known is None else known
    files = [(store.table_path(t), set(c.get(t, ()))) for t in TABLES if store.table_path(t).exists()]
    files += [(p, {sha[p.stem]} if p.stem in sha else set()) for p in store.recording_files()]
    for f, expected in files:
        n += 1
        try:
            st = f.stat()
        except FileNotFoundError:
            continue
        ok = known.get((st.st_dev, st.st_ino))
        why = (
            (None if ok else "checksum mismatch" if expected else "no checksum on record")
            if ok is not None
            else _damage(f, expected)
        )
        if why is not None:
            bad.append((f, why))
    return n, bad
