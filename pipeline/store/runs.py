"""Where results live and how they are written: the catalog.  The only module that knows the
result paths.  Every write is atomic (a temporary file in the same folder, then a rename),
and only the client process writes (but for recordings with --shared-fs: workers that see the
results root at the same path write them, and the client journals their digests).

Layout of a results root (default results/):
  .runs/                                 the run store, shared by every study under the root
    cea.parquet onsets.parquet lines.parquet transient.parquet events.parquet
                                         every computed run, keyed by run_id (onsets and lines
                                         by the sweep line's line_id)
    recordings.parquet                   run_id, sha256, bytes of every recording
    checksums.json                       the sha256 of each table (what a reader verifies)
    parts/<table>/<time>-<id>-<sha256>.arrow
                                         rows of finished tasks not yet merged (a journal;
                                         each part named by its own digest, taken
                                         where it was encoded: a CEA chunk's on its worker)
    recordings/<run_id>.rrd              every recording
    shared-fs/<token>.token              while a --shared-fs run goes on: what its workers look for
    shared-fs/<token>/<run_id>.rrd       recordings its workers wrote, until the client moves them in
    damaged/                             files that failed their checksum, moved aside
  <study>/                               one folder per study: its current version
    cea.parquet transient.parquet events.parquet onsets.parquet
                                         exactly the rows of the study as last run
    probability.parquet cea_statistics.parquet sensitivity.parquet
                                         a sampled study's statistics over its samples
    recordings/<run_id>.rrd              its runs' recordings (hard links into .runs/)
    study.rrd, figures/                  study-level recording and figures
    study.toml, manifest.json            the study as run; provenance and the history of runs
    checksums.json                       the sha256 of each of its tables

Integrity: every table, journal part and recording is written with a sha256 that the reader
checks before it uses the file.  A file that fails (a flipped byte, a truncation, a lost
write) is moved to .runs/damaged/ with a one-line warning, and the runs it held are computed
again; a study's tables are views, rebuilt from the run store by the next `pipeline run`.
Recordings are checked by a stat cache when a run plans (see `_verified_recordings`) and
hashed again whenever one is handed out; `pipeline verify` hashes every file, moving nothing.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import sys
import time
import uuid
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .atomic import (
    SHA256_HEX,
    EncodedPart,
    TableStream,
    atomic_write,
    atomic_write_bytes,
    cached_digest,
    file_digest,
    fsync_dir,
    read_checksums,
    remove_stale_tmp,
    save_checksums,
    write_recorded_table,
)
from .locks import locked_file
from .schemas import (
    CHECKSUMS,
    KEYS,
    RECORDING_FORMAT,
    RUN_KEYED,
    RUN_TABLES,
    RUNS_DIR,
    SHARED_FS_DIR,
    STALE_TMP_S,
    UNITS,
)


class RunStore:
    """Every computed run of every study under one results root, keyed by run_id.  Studies
    read their current rows from here; a run computed once is never computed again."""

    def __init__(self, root: str | Path, units: dict[str, str] | None = None):
        self.dir = Path(root) / RUNS_DIR
        self.units = UNITS if units is None else units
        self._lock_path = self.dir / ".lock"

    def table_path(self, table: str) -> Path:
        return self.dir / f"{table}.parquet"

    def parts_dir(self, table: str) -> Path:
        return self.dir / "parts" / table

    def recording_path(self, run_id: str) -> Path:
        return self.dir / "recordings" / f"{run_id}.rrd"

    @property
    def checksums_path(self) -> Path:
        return self.dir / CHECKSUMS

    def _part_files(self, table: str) -> list[Path]:
        d = self.parts_dir(table)
        return sorted(d.glob("*.arrow")) if d.exists() else []

    # --- integrity ------------------------------------------------------------------------
    def _checksums(self) -> dict[str, list[str]]:
        return read_checksums(self.checksums_path)

    def quarantine(self, path: Path, why: str) -> None:
        """Move a damaged file aside (never delete what a user may want to inspect)."""
        dst = self.dir / "damaged" / f"{path.name}.{time.strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:6]}"
        dst.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            os.replace(path, dst)
            print(
                f"warning: {path} is damaged ({why}); moved to {dst}; its runs will be computed again", file=sys.stderr
            )

    def _verified(self, path: Path, expected) -> bool:
        """Whether `path` has one of the `expected` digests; a damaged file is moved aside."""
        try:
            d = cached_digest(path)
        except FileNotFoundError:
            return False
        if d in expected:
            return True
        self.quarantine(path, "checksum mismatch" if expected else "no checksum on record")
        return False

    def _trusted_paths(self, table: str) -> list[Path]:
        """The table (if its digest is on record) and its journal parts (each named by its
        digest), oldest first."""
        out = []
        p = self.table_path(table)
        if p.exists() and self._verified(p, set(self._checksums().get(table, ()))):
            out.append(p)
        for f in self._part_files(table):
            if self._verified(f, {f.stem.rsplit("-", 1)[-1]}):
                out.append(f)
        return out

    def _read_tables(self, paths: list[Path], columns, filters) -> list[pa.Table]:
        out = []
        value_set = None
        if filters is not None:  # one hash set for every file (a Parquet "in" filter costs twice as much)
            key, _, ids = filters[0]
            value_set = pa.array(ids, type=pa.string())

        def keep(t: pa.Table) -> pa.Table:
            if value_set is None:
                return t
            vs = value_set if t.schema.field(key).type == pa.string() else value_set.cast(t.schema.field(key).type)
            mask = pc.is_in(t[key], value_set=vs)
            return t if pc.all(mask).as_py() is not False else t.filter(mask)  # all wanted: no copy

        for p in paths:
            try:
                if p.suffix == ".arrow":  # a journal part
                    t = pa.ipc.open_file(pa.BufferReader(p.read_bytes())).read_all()
                    if columns is not None:
                        t = t.select([c for c in columns if c in t.column_names])
                    out.append(keep(t))
                else:
                    cols = columns
                    if columns is not None:  # a table or part written before a column existed
                        have = set(pq.read_schema(p).names)
                        cols = [c for c in columns if c in have]
                    out.append(keep(pq.read_table(p, columns=cols)))
            except FileNotFoundError:  # merged away by a concurrent flush: its rows are in the table
                continue
            except (OSError, pa.ArrowException) as e:  # right digest, unreadable: written damaged
                self.quarantine(p, f"unreadable: {str(e).splitlines()[0][:120]}")
        return out

    # --- reading and writing ----------------------------------------------------------------
    def read(
        self, table: str, columns: list[str] | None = None, ids: Iterable[str] | None = None, arrow: bool = False
    ) -> pd.DataFrame | pa.Table | None:
        """The table, journal included (newest rows of a run win); with `ids`, only the rows of
        those runs (lines, for onsets and lines).  With `arrow`, an Arrow table where no run's
        rows had to be chosen among files (a DataFrame otherwise)."""
        key = RUN_KEYED[table]
        if columns is not None and key not in columns:
            columns = [key] + list(columns)
        filters = None
        if ids is not None:
            ids = list(ids)
            if not ids:
                return None
            filters = [(key, "in", ids)]
        if not self.dir.exists():  # reading writes nothing, not even the lock file
            return None
        with locked_file(self._lock_path, fcntl.LOCK_SH):
            tables = self._read_tables(self._trusted_paths(table), columns, filters)
        tables = [t for t in tables if t.num_rows]
        if not tables:
            return None
        merged = _merge_tables(tables, table)
        if merged is not None:
            return merged if arrow else _to_pandas(merged)
        return _merge([_to_pandas(t) for t in tables], table)

    def merged_file(self, table: str, read_dictionary: list[str] | None = None) -> pq.ParquetFile | None:
        """The table's Parquet file, open (a flush that replaces it later leaves this one
        readable), when it holds all of the table: its digest on record and no journal part
        waiting; None otherwise (then `read` merges the journal in).  `read_dictionary`: the
        columns read as Arrow dictionary arrays (as pyarrow.parquet.ParquetFile takes it)."""
        if not self.dir.exists():
            return None
        with locked_file(self._lock_path, fcntl.LOCK_SH):
            paths = self._trusted_paths(table)
            if paths != [self.table_path(table)]:
                return None
            try:
                return pq.ParquetFile(paths[0], read_dictionary=read_dictionary)
            except FileNotFoundError:
                return None
            except (OSError, pa.ArrowException) as e:
                self.quarantine(paths[0], f"unreadable: {str(e).splitlines()[0][:120]}")
                return None

    def existing(self, table: str, ids: Iterable[str] | None = None) -> set:
        """The run_ids (line_ids) the store has, of `ids` or all; a key set in Arrow first (a
        map's 4 rows a point would make 4 Python strings of each id)."""
        key = RUN_KEYED[table]
        if ids is not None:
            ids = list(ids)
            if not ids:
                return set()
        if not self.dir.exists():
            return set()
        with locked_file(self._lock_path, fcntl.LOCK_SH):
            tables = self._read_tables(self._trusted_paths(table), [key], None if ids is None else [(key, "in", ids)])
        keys = [pc.unique(t[key].cast(pa.large_string())) for t in tables if t.num_rows]
        return set(pc.unique(pa.chunked_array(keys, type=pa.large_string())).to_pylist()) if keys else set()

    def row_counts(self, table: str, ids: Iterable[str]) -> dict[str, int]:
        """How many rows the store holds of each of `ids` (run_ids; line_ids for onsets), 0 for
        none: what a plan compares with the count a run's own row records (n_events of a
        transient row, n_onsets of a line), so a run whose events or onsets were lost (a
        damaged table moved aside, a journal part lost in a power cut) is computed again."""
        key = RUN_KEYED[table]
        ids = list(ids)
        out = dict.fromkeys(ids, 0)
        t = self.read(table, columns=[key], ids=ids, arrow=True) if ids else None
        if t is not None and not isinstance(t, pa.Table):  # rows chosen among files: a DataFrame
            t = pa.table({key: pa.array(t[key], pa.string())})
        if t is not None and t.num_rows:
            vc = pc.value_counts(t[key].cast(pa.string()))
            out.update(zip(vc.field("values").to_pylist(), vc.field("counts").to_pylist()))
        return out

    def add(self, table: str, df: pd.DataFrame | pa.Table | None) -> None:
        """Journal the rows of a finished task at once (atomic, an Arrow IPC file named by its
        digest: cheap to write, so the client keeps up with many workers): an interrupted
        study keeps them."""
        if df is None or len(df) == 0:
            return
        if not isinstance(df, EncodedPart):
            df = EncodedPart.of(
                df if isinstance(df, pa.Table) else pa.Table.from_pandas(df, preserve_index=False, nthreads=1)
            )
        # encoded and hashed on the worker (or just above): the digest is not checked here but
        # by every read of the part, which then tests the bytes on disk (see EncodedPart)
        if not SHA256_HEX.fullmatch(df.sha256):  # it names a file: nothing else may reach the path
            raise ValueError(f"journal part for {table}: {df.sha256!r} is not a sha256 hex digest")
        stem = f"{time.time_ns():020d}-{uuid.uuid4().hex[:8]}"  # sorts oldest first
        atomic_write(self.parts_dir(table) / f"{stem}-{df.sha256}.arrow", df.data, durable=False)

    def write_recording(self, run_id: str, data: bytes) -> None:
        """The recording, then its digest in the journal: a recording counts only once both are in."""
        self.write_recordings({run_id: data})

    def write_recordings(self, recordings: dict[str, bytes]) -> None:
        """Several recordings (of one task), then their digests in one journal part."""
        with self._recordings_locked():
            self._journal_recordings(
                {run_id: (self.put_recording(run_id, data), len(data)) for run_id, data in recordings.items()}
            )

    def _recordings_locked(self):
        """Held while a client puts recordings in place and journals their digests, and while
        a reader judges a recording that does not match its digest: two studies that share a
        run (two processes) write its recording one after the other, each file followed by its
        digest, so the newest digest on record is the file's; a reader that saw an older one
        judges again, and only then moves the file aside."""
        return locked_file(self.dir / ".recordings.lock", fcntl.LOCK_EX)

    def put_recording(self, run_id: str, data: bytes, token: str | None = None) -> str:
        """Write one recording file atomically (not journaled); returns its sha256.  What the
        client does with a task's recording bytes; a --shared-fs worker does it itself with
        the client's `token`, into the staging folder (`staged_recording_path`), and the client
        journals the digest it returns (`journal_recordings`)."""
        path = self.recording_path(run_id) if token is None else self.staged_recording_path(run_id, token)
        return atomic_write_bytes(path, data, durable=False)

    def staged_recording_path(self, run_id: str, token: str) -> Path:
        """Where a --shared-fs worker writes a recording: the client moves it into place when it
        journals it, so no worker replaces a recording the store holds (a worker the cluster
        gave up on, still writing, or another study's), and the ones the client does not keep
        (beyond max_recordings) never leave this folder, which goes with the token."""
        return self.dir / SHARED_FS_DIR / token / f"{run_id}.rrd"

    def journal_recordings(self, recorded: dict[str, tuple[str, int]], token: str) -> list[str]:
        """Journal recordings that workers wrote themselves (--shared-fs): run_id -> (sha256,
        size) as the worker computed them.  A cheap check first, no re-hash: each staged file
        must be there with that size, and is then moved into place; one that is not is left
        out (its run then lacks its recording and is computed again next time).  Returns the
        run_ids left out."""
        with self._recordings_locked():
            return self._journal_staged(recorded, token)

    def _journal_staged(self, recorded: dict[str, tuple[str, int]], token: str) -> list[str]:
        ok, missing = {}, []
        for run_id, (sha, size) in recorded.items():
            staged = self.staged_recording_path(run_id, token)
            try:
                if staged.stat().st_size != size:
                    raise FileNotFoundError
                self.recording_path(run_id).parent.mkdir(parents=True, exist_ok=True)
                os.replace(staged, self.recording_path(run_id))
                ok[run_id] = (sha, size)
            except OSError:  # not there, of another size, or the file system refused (NFS: ESTALE, ...)
                missing.append(run_id)
        self._journal_recordings(ok)
        return missing

    def _journal_recordings(self, recorded: dict[str, tuple[str, int]]) -> None:
        if recorded:
            ids = list(recorded)
            self.add(
                "recordings",
                pd.DataFrame(
                    {
                        "run_id": ids,
                        "sha256": [recorded[r][0] for r in ids],
                        "bytes": [int(recorded[r][1]) for r in ids],
                        "format": np.full(len(ids), RECORDING_FORMAT, dtype=np.int64),
                    }
                ),
            )

    # --- a shared file system (--shared-fs): can the workers see this run store? ----------
    def shared_fs_token_path(self, token: str) -> Path:
        return self.dir / SHARED_FS_DIR / f"{token}.token"

    def write_shared_fs_token(self) -> str:
        """A fresh token file under .runs/ that a worker must find (same name, same content) to
        write recordings here itself, and its staging folder; returns the token."""
        token = uuid.uuid4().hex
        (self.dir / SHARED_FS_DIR / token).mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.shared_fs_token_path(token), token.encode())
        return token

    def remove_shared_fs_token(self, token: str) -> None:
        """The token, and its staging folder with what no journal took."""
        self.shared_fs_token_path(token).unlink(missing_ok=True)
        shutil.rmtree(self.dir / SHARED_FS_DIR / token, ignore_errors=True)
        with contextlib.suppress(OSError):
            (self.dir / SHARED_FS_DIR).rmdir()

    def sees_shared_fs_token(self, token: str) -> bool:
        """Whether this process sees the token file the client wrote (one small read)."""
        try:
            return self.shared_fs_token_path(token).read_bytes() == token.encode()
        except OSError:
            return False

    def good_recordings(self, run_ids: Iterable[str]) -> set[str]:
        """Those of `run_ids` whose recording is present, has its recorded digest and the
        current layout (RECORDING_FORMAT; older ones are made again); a damaged one is moved
        aside (and its run computed again)."""
        rows = self._recording_rows(self.read("recordings", ids=list(run_ids)))
        if not rows:
            return set()
        seen = self._verified_recordings()
        before = dict(seen)
        ok, bad = set(), {}
        for r, sha, n in rows:
            why = self._recording_fault(r, sha, n, seen)
            if why is None:
                ok.add(r)
            elif why != "missing":
                bad[r] = why
        if bad:  # judged again under the writers' lock: another client may have just replaced one
            with self._recordings_locked():
                fresh = {r: (sha, n) for r, sha, n in self._recording_rows(self.read("recordings", ids=list(bad)))}
                for r, why in bad.items():
                    if r in fresh and (why := self._recording_fault(r, *fresh[r], seen)) is None:
                        ok.add(r)
                    elif why != "missing":
                        self.quarantine(self.recording_path(r), why)
        if seen != before:  # a cache: a read-only or full results folder only means hashing again
            with contextlib.suppress(OSError):
                atomic_write_bytes(self._verified_path, json.dumps(seen).encode(), durable=False)
        return ok

    def recording_digests(self, run_ids: Iterable[str] | None = None) -> dict[str, str]:
        """run_id -> the sha256 on record for its recording (any layout), of `run_ids` or all."""
        rec = self.read("recordings", columns=["sha256"], ids=None if run_ids is None else list(run_ids))
        return {} if rec is None else dict(zip(rec["run_id"], rec["sha256"]))

    @staticmethod
    def intact(path: Path, sha: str | None) -> bool:
        """Whether `path` has the digest `sha`, hashed now from its bytes: no stat cache, since
        a disk fault (a flipped bit on the medium) changes no size or time.  For the places
        where a recording is handed to a user (view, serve, linking into a study, verify)."""
        try:
            return sha is not None and file_digest(path) == sha
        except FileNotFoundError:
            return False

    @staticmethod
    def _recording_rows(rec: pd.DataFrame | None) -> list[tuple[str, str, int]]:
        """(run_id, sha256, bytes) of the recordings table's rows of the current layout."""
        if rec is None or "format" not in rec:  # no format: written before the layout had a number (1)
            return []
        rec = rec[rec["format"] == RECORDING_FORMAT]
        return list(zip(rec["run_id"], rec["sha256"], rec["bytes"]))

    def _recording_fault(self, run_id: str, sha: str, n: int, seen: dict[str, list]) -> str | None:
        """What is wrong with a recording against its recorded digest and size: None (it is
        intact; `seen` then has its stamp), "missing", or why it is damaged."""
        p = self.recording_path(run_id)
        try:
            st = p.stat()
        except FileNotFoundError:
            seen.pop(run_id, None)  # a removed recording leaves the cache
            return "missing"
        stamp = [sha, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns]
        if st.st_size == n and seen.get(run_id) == stamp:  # hashed before and not written to since
            return None
        seen.pop(run_id, None)
        if st.st_size != n:
            return f"{st.st_size} bytes, {n} recorded"
        try:
            if cached_digest(p) != sha:
                return "checksum mismatch"
        except FileNotFoundError:
            return "missing"
        seen[run_id] = stamp
        return None

    @property
    def _verified_path(self) -> Path:
        return self.dir / "recordings-verified.json"

    def _verified_recordings(self) -> dict[str, list]:
        """run_id -> [sha256, inode, size, mtime_ns, ctime_ns] of recordings hashed before: a
        file with the same inode, size and times has not been written to since (any write, a
        flipped byte or a truncation, moves ctime, which no user call can set back), so
        planning or `show` does not read every recording again.  A fault on the medium changes
        no stat field: where a recording is handed out (view, serve, linking into a study,
        `pipeline verify`) it is hashed again (`intact`).  A cache: unreadable means empty, a
        lost update only means hashing again."""
        try:
            d = json.loads(self._verified_path.read_bytes())
            return d if isinstance(d, dict) else {}
        except (OSError, ValueError):
            return {}

    def flush(self, tables: Iterable[str] = RUN_TABLES) -> None:
        """Merge the journal into the tables (each one atomic, its new digest on record before
        the rename, the old one dropped after), then drop the merged parts."""
        with locked_file(self._lock_path, fcntl.LOCK_EX):
            remove_stale_tmp(self.dir)  # only flush writes here, under this lock
            for d in (self.dir / "recordings", *(self.parts_dir(t) for t in RUN_TABLES)):
                remove_stale_tmp(d, STALE_TMP_S)  # other processes write here without the lock
            for table in tables:
                paths = self._trusted_paths(table)
                parts = [f for f in paths if f.parent == self.parts_dir(table)]
                if not parts:
                    continue
                p = self.table_path(table)
                merged = self._merge_stream(paths, table)
                if merged is None:  # runs in several files, files of different columns, or damaged
                    tables = [t for t in self._read_tables(paths, None, None) if t.num_rows]
                    merged = _merge([_to_pandas(t) for t in tables], table)
                c = self._checksums()
                if len(merged) == 0:
                    p.unlink(missing_ok=True)
                    c.pop(table, None)
                    save_checksums(self.checksums_path, c)
                else:
                    write_recorded_table(self.checksums_path, c, table, p, merged, self.units)
                # the parts are unsynced (cheap to write; a lost one is found and its runs
                # computed again): the merged table, fsynced, is where they start to count,
                # so its name and digest are made durable before the parts go
                fsync_dir(self.dir)
                for f in parts:
                    f.unlink(missing_ok=True)
                with contextlib.suppress(OSError):
                    self.parts_dir(table).rmdir()

    def _merge_stream(self, paths: list[Path], table: str) -> TableStream | None:
        """The merge of `_merge_tables` (every run in one file only, every file of the same
        columns: the files one after the other, oldest first) as a TableStream that reads and
        writes one journal part or row group at a time instead of holding the merged table (a
        1e6-point map's 4e6 rows are ~0.9 GB in Arrow).  None where that does not hold or a
        file cannot be read (then the caller merges in memory and moves damaged files aside)."""
        key = RUN_KEYED[table]
        files, ids, n = [], [], 0
        first = None
        try:
            for p in paths:
                if p.suffix == ".arrow":  # only the key column decompressed here: the rows are read below
                    data = p.read_bytes()
                    schema = pa.ipc.open_file(pa.BufferReader(data)).schema
                    only_key = pa.ipc.IpcReadOptions(included_fields=[schema.get_field_index(key)])
                    t = pa.ipc.open_file(pa.BufferReader(data), options=only_key).read_all()
                    k, rows = t[key], t.num_rows
                    del t, data
                else:
                    f = pq.ParquetFile(p)
                    schema, rows = f.schema_arrow, f.metadata.num_rows
                    k = f.read(columns=[key])[key] if rows else None
                if not rows:
                    continue
                if first is None:
                    first = schema
                elif not schema.equals(first, check_metadata=False):
                    return None
                ids.append(pc.unique(k))
                files.append(p)
                n += rows
        except (OSError, pa.ArrowException):
            return None
        if ids and pc.count_distinct(pa.chunked_array(ids)).as_py() != sum(len(i) for i in ids):
            return None
        del ids

        def pieces():
            for p in files:
                if p.suffix == ".arrow":
                    yield pa.ipc.open_file(pa.BufferReader(p.read_bytes())).read_all()
                else:
                    f = pq.ParquetFile(p)
                    for i in range(f.metadata.num_row_groups):
                        yield f.read_row_group(i)

        return TableStream(first if first is not None else pa.schema([]), n, pieces)


def _to_pandas(t: pa.Table) -> pd.DataFrame:
    # split_blocks: a DataFrame block per column instead of consolidating the float columns
    # into one 2-D block (a copy of them all at once)
    return t.to_pandas(split_blocks=True)


def _merge_tables(tables: list[pa.Table], table: str) -> pa.Table | None:
    """`_merge` in Arrow for the common case (every run in one file only, every file of the same
    columns): the files concatenated, oldest first, without a copy.  None otherwise (then
    `_merge` decides which rows win)."""
    if len(tables) == 1:
        return tables[0]
    first = tables[0].schema
    if any(not t.schema.equals(first, check_metadata=False) for t in tables[1:]):
        return None
    key = RUN_KEYED[table]
    ids = [pc.unique(t[key]) for t in tables]
    if pc.count_distinct(pa.chunked_array(ids)).as_py() != sum(len(i) for i in ids):
        return None
    return pa.concat_tables([t.replace_schema_metadata(first.metadata) for t in tables])


def _merge(frames: list[pd.DataFrame], table: str) -> pd.DataFrame:
    """Concatenate oldest first; a run that appears again replaces all of its older rows."""
    key = RUN_KEYED[table]
    frames = [f for f in frames if f is not None and not f.empty]
    if not frames:
        return pd.DataFrame()
    if len(frames) == 1:
        return frames[0].reset_index(drop=True)
    ids = pd.concat([pd.Series(pd.unique(f[key])) for f in frames], ignore_index=True)
    if not ids.duplicated().any():  # the common case: every run in one frame only
        return pd.concat(frames, ignore_index=True)
    gen = np.concatenate([np.full(len(f), i) for i, f in enumerate(frames)])
    out = pd.concat(frames, ignore_index=True)
    newest = pd.Series(gen).groupby(out[key].to_numpy()).transform("max").to_numpy()
    out = out[gen == newest]
    # a read of some columns only (the key, say) drops duplicates on the key columns it has
    return out.drop_duplicates(subset=[k for k in KEYS[table] if k in out.columns], keep="last", ignore_index=True)
