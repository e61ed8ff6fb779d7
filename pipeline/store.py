"""Where results live and how they are written: the catalog.  The only module that knows the
result paths.  Every write is atomic (a temporary file in the same folder, then a rename),
and only the client process writes.

Layout of a results root (default results/):
  .runs/                                 the run store, shared by every study under the root
    cea.parquet onsets.parquet lines.parquet transient.parquet events.parquet
                                         every computed run, keyed by run_id (onsets and lines
                                         by the sweep line's line_id)
    parts/<table>/*.parquet              rows of finished tasks not yet merged (a journal)
    recordings/<run_id>.rrd              every recording
  <study>/                               one folder per study: its current version
    cea.parquet transient.parquet events.parquet onsets.parquet
                                         exactly the rows of the study as last run
    recordings/<run_id>.rrd              its runs' recordings (hard links into .runs/)
    study.rrd, figures/                  study-level recording and figures
    study.toml, manifest.json            the study as run; provenance and the history of runs
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

TABLES = ("cea", "transient", "events", "onsets")  # a study's tables
RUN_TABLES = ("cea", "onsets", "lines", "transient", "events")  # the run store's
# the columns that identify a row: a new row replaces an old one with the same key
KEYS = {"cea": ("run_id", "mode"), "transient": ("run_id",), "events": ("run_id", "index"),
        "onsets": ("line_id", "value"), "lines": ("line_id",)}
# rows of these tables belong to a run (or a line): a recomputed run replaces all of its rows
RUN_KEYED = {"cea": "run_id", "transient": "run_id", "events": "run_id", "onsets": "line_id", "lines": "line_id"}
RUNS_DIR = ".runs"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex}.tmp"
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_parquet(path: Path, df: pd.DataFrame, units: dict[str, str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(df, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta[b"units"] = json.dumps({c: units[c] for c in df.columns if c in units}).encode()
    table = table.replace_schema_metadata(meta)
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex}.tmp"
    try:
        pq.write_table(table, tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


class StudyLocked(Exception):
    pass


@contextlib.contextmanager
def _flock(path: Path, mode: int):
    """An advisory lock the operating system releases when the holder dies."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        fcntl.flock(f.fileno(), mode)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _read_frames(paths: list[Path], columns, filters) -> list[pd.DataFrame]:
    out = []
    for p in paths:
        try:
            out.append(pq.read_table(p, columns=columns, filters=filters).to_pandas())
        except FileNotFoundError:  # merged away by a concurrent flush: its rows are in the table
            continue
    return out


class RunStore:
    """Every computed run of every study under one results root, keyed by run_id.  Studies
    read their current rows from here; a run computed once is never computed again."""

    def __init__(self, root: str | Path, units: dict[str, str] | None = None):
        self.dir = Path(root) / RUNS_DIR
        self.units = units or {}
        self._lock_path = self.dir / ".lock"

    def table_path(self, table: str) -> Path:
        return self.dir / f"{table}.parquet"

    def parts_dir(self, table: str) -> Path:
        return self.dir / "parts" / table

    def recording_path(self, run_id: str) -> Path:
        return self.dir / "recordings" / f"{run_id}.rrd"

    def _part_files(self, table: str) -> list[Path]:
        d = self.parts_dir(table)
        return sorted(d.glob("*.parquet")) if d.exists() else []

    def read(self, table: str, columns: list[str] | None = None, ids: Iterable[str] | None = None) -> pd.DataFrame | None:
        """The table, journal included (newest rows of a run win); with `ids`, only the rows of
        those runs (lines, for onsets and lines)."""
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
        with _flock(self._lock_path, fcntl.LOCK_SH):
            paths = [self.table_path(table)] if self.table_path(table).exists() else []
            frames = _read_frames(paths + self._part_files(table), columns, filters)
        frames = [f for f in frames if not f.empty]
        if not frames:
            return None
        return _merge(frames, table)

    def existing(self, table: str, ids: Iterable[str] | None = None) -> set:
        df = self.read(table, columns=[RUN_KEYED[table]], ids=ids)
        return set() if df is None else set(df[RUN_KEYED[table]].tolist())

    def add(self, table: str, df: pd.DataFrame | None) -> None:
        """Journal the rows of a finished task at once (atomic): an interrupted study keeps them."""
        if df is None or df.empty:
            return
        name = f"{pd.Timestamp.now('UTC').value:020d}-{uuid.uuid4().hex[:8]}.parquet"  # sorts oldest first
        atomic_write_parquet(self.parts_dir(table) / name, df, self.units)

    def write_recording(self, run_id: str, data: bytes) -> Path:
        p = self.recording_path(run_id)
        atomic_write_bytes(p, data)
        return p

    def flush(self, tables: Iterable[str] = RUN_TABLES) -> None:
        """Merge the journal into the tables (each one atomic), then drop the merged parts."""
        with _flock(self._lock_path, fcntl.LOCK_EX):
            for table in tables:
                parts = self._part_files(table)
                if not parts:
                    continue
                p = self.table_path(table)
                frames = ([pd.read_parquet(p)] if p.exists() else []) + [pd.read_parquet(f) for f in parts]
                atomic_write_parquet(p, _merge(frames, table), self.units)
                for f in parts:
                    f.unlink(missing_ok=True)
                with contextlib.suppress(OSError):
                    self.parts_dir(table).rmdir()


class ResultStore:
    """One study's folder under a results root, and the run store beside it."""

    def __init__(self, root: str | Path, study_name: str, units: dict[str, str] | None = None):
        self.root = Path(root)
        self.name = study_name
        self.dir = self.root / study_name
        self.units = units or {}
        self.runs = RunStore(root, units)
        self._lock_file = None

    # --- paths ---------------------------------------------------------------------------
    def table_path(self, table: str) -> Path:
        return self.dir / f"{table}.parquet"

    @property
    def recordings_dir(self) -> Path:
        return self.dir / "recordings"

    def recording_path(self, run_id: str) -> Path:
        return self.recordings_dir / f"{run_id}.rrd"

    def recording_relpath(self, run_id: str) -> str:
        return f"recordings/{run_id}.rrd"

    @property
    def study_recording_path(self) -> Path:
        return self.dir / "study.rrd"

    @property
    def manifest_path(self) -> Path:
        return self.dir / "manifest.json"

    @property
    def study_toml_path(self) -> Path:
        return self.dir / "study.toml"

    @property
    def figures_dir(self) -> Path:
        return self.dir / "figures"

    @property
    def exists(self) -> bool:
        return self.study_toml_path.exists()

    # --- locking: one writer per study folder ---------------------------------------------
    def lock(self) -> None:
        """Take the study folder for this process; the lock dies with the process."""
        self.dir.mkdir(parents=True, exist_ok=True)
        f = open(self.dir / ".lock", "a+")
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            who = f.read().strip() or "another process"
            f.close()
            raise StudyLocked(f"{self.dir} is being written by {who}; wait for it or stop it") from None
        f.seek(0)
        f.truncate()
        f.write(f"process {os.getpid()}")
        f.flush()
        self._lock_file = f

    def unlock(self) -> None:
        if self._lock_file is not None:
            fcntl.flock(self._lock_file.fileno(), fcntl.LOCK_UN)
            self._lock_file.close()
            self._lock_file = None

    # --- the study's tables ---------------------------------------------------------------
    def read(self, table: str, columns: list[str] | None = None) -> pd.DataFrame | None:
        p = self.table_path(table)
        return pd.read_parquet(p, columns=columns) if p.exists() else None

    def publish(self, tables: dict[str, pd.DataFrame | None]) -> None:
        """Write the study's current tables (each atomically); a table the study does not
        have any more is removed."""
        for t in TABLES:
            df = tables.get(t)
            if df is None:
                self.table_path(t).unlink(missing_ok=True)
            else:
                atomic_write_parquet(self.table_path(t), df, self.units)

    def link_recordings(self, run_ids: Iterable[str]) -> set[str]:
        """recordings/ holds exactly the recordings of `run_ids` that the run store has (hard
        links, or copies across file systems).  Returns the run_ids linked."""
        want = {r for r in run_ids if self.runs.recording_path(r).exists()}
        d = self.recordings_dir
        have = {p.stem for p in d.glob("*.rrd")} if d.exists() else set()
        for r in have - want:
            (d / f"{r}.rrd").unlink(missing_ok=True)
        for r in want:
            dst, src = self.recording_path(r), self.runs.recording_path(r)
            if dst.exists() and os.path.samefile(dst, src):
                continue
            d.mkdir(parents=True, exist_ok=True)
            tmp = d / f".{r}.{uuid.uuid4().hex}.tmp"
            try:
                os.link(src, tmp)
            except OSError:
                shutil.copyfile(src, tmp)
            os.replace(tmp, dst)
        return want

    def write_bytes(self, path: Path, data: bytes) -> None:
        atomic_write_bytes(path, data)

    def write_text(self, path: Path, text: str) -> None:
        atomic_write_bytes(path, text.encode())

    # --- manifest ----------------------------------------------------------------------------
    def read_manifest(self) -> dict | None:
        try:
            m = json.loads(self.manifest_path.read_text())
        except (OSError, ValueError):
            return None
        return m if isinstance(m, dict) else None

    def write_manifest(self, manifest: dict) -> None:
        self.write_text(self.manifest_path, json.dumps(manifest, indent=2) + "\n")


def study_folders(root: str | Path) -> list[str]:
    """Names of the study folders under a results root (those with a study.toml)."""
    root = Path(root)
    return sorted(p.parent.name for p in root.glob("*/study.toml") if not p.parent.name.startswith("."))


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
    return out.drop_duplicates(subset=list(KEYS[table]), keep="last", ignore_index=True)
