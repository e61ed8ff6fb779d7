"""Where results live and how they are written.  The only module that knows the result
paths.  Every write is atomic (a temporary file in the same folder, then a rename), and only
the client process writes.

Layout of results/<study>/:
  cea.parquet, transient.parquet, events.parquet, onsets.parquet   the tables
  recordings/<run_id>.rrd, study.rrd                                Rerun recordings
  study.toml, manifest.json                                         the study as run, provenance
  parts/<table>/*.parquet                                           rows of finished tasks not yet
                                                                    merged into the tables (a journal:
                                                                    merged by the next run or flush)
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

TABLES = ("cea", "transient", "events", "onsets")
# the columns that identify a row: a new row replaces an old one with the same key
KEYS = {"cea": ("run_id", "mode"), "transient": ("run_id",), "events": ("run_id", "index"),
        "onsets": ("line_id", "value")}
# rows of these tables belong to a run: a recomputed run replaces all of its old rows
RUN_KEYED = {"cea": "run_id", "transient": "run_id", "events": "run_id", "onsets": "line_id"}


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex}.tmp"
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_parquet(path: Path, df: pd.DataFrame, units: dict[str, str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(df, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta[b"units"] = json.dumps({c: units[c] for c in df.columns if c in units}).encode()
    table = table.replace_schema_metadata(meta)
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex}.tmp"
    pq.write_table(table, tmp)
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


class StudyLocked(Exception):
    pass


class ResultStore:
    def __init__(self, root: str | Path, study_name: str, units: dict[str, str] | None = None):
        self.root = Path(root)
        self.dir = self.root / study_name
        self.units = units or {}
        self._lock_path = self.dir / ".lock"
        self._locked = False

    # --- paths ---------------------------------------------------------------------------
    def table_path(self, table: str) -> Path:
        return self.dir / f"{table}.parquet"

    def recording_path(self, run_id: str) -> Path:
        return self.dir / "recordings" / f"{run_id}.rrd"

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

    def parts_dir(self, table: str) -> Path:
        return self.dir / "parts" / table

    # --- locking: one writer per study folder ---------------------------------------------
    def lock(self) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                fd = os.open(self._lock_path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
                os.write(fd, str(os.getpid()).encode())
                os.close(fd)
                self._locked = True
                return
            except FileExistsError:
                try:
                    pid = int(self._lock_path.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and _alive(pid):
                    raise StudyLocked(f"{self.dir} is being written by process {pid}; wait for it or stop it") from None
                self._lock_path.unlink(missing_ok=True)  # a stale lock from a killed run
        raise StudyLocked(f"cannot lock {self.dir}")

    def unlock(self) -> None:
        if self._locked:
            self._lock_path.unlink(missing_ok=True)
            self._locked = False

    # --- reading ---------------------------------------------------------------------------
    def _part_files(self, table: str) -> list[Path]:
        d = self.parts_dir(table)
        return sorted(d.glob("*.parquet")) if d.exists() else []

    def read(self, table: str, columns: list[str] | None = None) -> pd.DataFrame | None:
        """The table including rows still in the journal (newest row per key wins)."""
        frames = []
        p = self.table_path(table)
        if p.exists():
            frames.append(pd.read_parquet(p, columns=columns))
        for f in self._part_files(table):
            frames.append(pd.read_parquet(f, columns=columns))
        if not frames:
            return None
        if len(frames) == 1:
            return frames[0]
        return _merge(frames, table)

    def existing(self, table: str, column: str = "run_id") -> set:
        """Values of `column` present in the table, journal included."""
        df = self.read(table, columns=[column])
        return set() if df is None or df.empty else set(df[column].tolist())

    # --- writing ---------------------------------------------------------------------------
    def add(self, table: str, df: pd.DataFrame | None) -> None:
        """Journal the rows of a finished task at once (atomic): an interrupted study keeps them."""
        if df is None or df.empty:
            return
        path = self.parts_dir(table) / f"{uuid.uuid4().hex}.parquet"
        atomic_write_parquet(path, df, self.units)

    def write_bytes(self, path: Path, data: bytes) -> None:
        atomic_write_bytes(path, data)

    def write_text(self, path: Path, text: str) -> None:
        atomic_write_bytes(path, text.encode())

    def flush(self, tables: Iterable[str] = TABLES) -> None:
        """Merge the journal into the tables (each one atomic), then drop the merged parts."""
        for table in tables:
            parts = self._part_files(table)
            if not parts:
                continue
            frames = []
            p = self.table_path(table)
            if p.exists():
                frames.append(pd.read_parquet(p))
            frames += [pd.read_parquet(f) for f in parts]
            atomic_write_parquet(p, _merge(frames, table), self.units)
            for f in parts:
                f.unlink(missing_ok=True)
        for d in (self.dir / "parts").glob("*") if (self.dir / "parts").exists() else []:
            if d.is_dir() and not any(d.iterdir()):
                d.rmdir()
        if (self.dir / "parts").exists() and not any((self.dir / "parts").iterdir()):
            (self.dir / "parts").rmdir()


    def ensure(self, table: str, empty: pd.DataFrame) -> None:
        """Write an empty table with the right columns if the study produced no rows for it
        (a study whose runs had no events still has an events.parquet to read)."""
        if not self.table_path(table).exists() and not self._part_files(table):
            atomic_write_parquet(self.table_path(table), empty, self.units)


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


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
