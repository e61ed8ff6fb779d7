"""A study's folder under a results root: its published tables, recordings (links into the run
store), figures, study.toml and manifest, and its lock."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import functools
import json
import os
import shlex
import shutil
import stat
import sys
import time
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from .atomic import (
    Damaged,
    atomic_write_bytes,
    cached_digest,
    read_checksums,
    remove_stale_tmp,
    save_checksums,
    write_recorded_table,
)
from .locks import HELD_LOCKS, StudyLocked, UnsafePath, plain_name, refuse_link
from .schemas import CHECKSUMS, DEFAULT_ROOT, TABLES, UNITS

if TYPE_CHECKING:  # pandas, pyarrow and the run store load on first use: `pipeline list` needs none
    import pandas as pd

    from .runs import RunStore


class ResultStore:
    """One study's folder under a results root, and the run store beside it."""

    def __init__(self, root: str | Path, study_name: str, units: dict[str, str] | None = None):
        if not plain_name(study_name):
            raise ValueError(f"{study_name!r}: not a study name (one folder inside {root})")
        self.root = Path(root)
        self.name = study_name
        self.dir = self.root / study_name
        self.units = UNITS if units is None else units
        self._units_given = units
        self._lock_file = None

    @functools.cached_property
    def runs(self) -> RunStore:
        """The run store beside the study's folder (made on first use: with pandas and pyarrow)."""
        from .runs import RunStore

        return RunStore(self.root, self._units_given)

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

    def recording_files(self) -> list[Path]:
        """The study's run recordings, sorted by run_id."""
        d = self.recordings_dir
        return sorted(d.glob("*.rrd")) if d.exists() else []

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
    def show_text_path(self) -> Path:
        return self.dir / "show.json"

    def show_text(self) -> list[str] | None:
        """The lines `pipeline show` prints of the tables, as written when they were published
        (pipeline/report/summary.py write_show_text), or None when there are none or they are
        not of these tables (a table published since, another model version, a study file
        changed in the folder): then `show` rebuilds them from the run store."""
        try:
            d = json.loads(self.show_text_path.read_text())
        except (OSError, ValueError):
            return None
        ok = isinstance(d, dict) and d.get("key") == show_text_key(self) and isinstance(d.get("lines"), list)
        return [str(x) for x in d["lines"]] if ok else None

    @property
    def figures_dir(self) -> Path:
        return self.dir / "figures"

    def figure_path(self, name: str, suffix: str = ".png") -> Path:
        """figures/<name>.png (or .svg): a figure of pipeline/report/figures.py."""
        return self.figures_dir / f"{name}{suffix}"

    @property
    def exists(self) -> bool:
        return self.study_toml_path.exists()

    # --- locking: one writer per study folder ---------------------------------------------
    def lock(self) -> None:
        """Take the study folder for this process; the lock dies with the process."""
        refuse_link(self.dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        for d in (self.recordings_dir, self.figures_dir):
            refuse_link(d)
        f = self._open_lock_file()
        HELD_LOCKS.add(f.fileno())  # before the lock: a fork in between must not keep it
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            HELD_LOCKS.discard(f.fileno())
            f.seek(0)
            who = f.read().strip() or "another process"
            f.close()
            raise StudyLocked(f"{self.dir} is being written by {who}; wait for it or stop it") from None
        f.seek(0)
        f.truncate()
        f.write(f"process {os.getpid()}")
        f.flush()
        self._lock_file = f
        for d in (self.dir, self.recordings_dir, self.figures_dir):  # left by a writer that died
            remove_stale_tmp(d)

    def _open_lock_file(self):
        """.lock, opened without following a symbolic link (one would truncate its target)."""
        path = self.dir / ".lock"
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
        except OSError as e:
            if e.errno == errno.ELOOP:
                refuse_link(path)
            raise
        f = os.fdopen(fd, "r+")
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            f.close()
            raise UnsafePath(f"{path} is not a regular file; remove it")
        return f

    def unlock(self) -> None:
        if self._lock_file is not None:
            HELD_LOCKS.discard(self._lock_file.fileno())
            fcntl.flock(self._lock_file.fileno(), fcntl.LOCK_UN)
            self._lock_file.close()
            self._lock_file = None

    # --- the study's tables ---------------------------------------------------------------
    @property
    def checksums_path(self) -> Path:
        return self.dir / CHECKSUMS

    def _damaged(self, table: str, c: dict[str, list[str]]) -> Damaged | None:
        p = self.table_path(table)
        if p.exists() and cached_digest(p) not in c.get(table, ()):
            return Damaged(f"{p} is damaged (checksum mismatch); `{self.run_hint()}` rebuilds it from the run store")
        return None

    def verify(self) -> None:
        """Raises Damaged if a table of the study fails its checksum."""
        c = read_checksums(self.checksums_path)
        for t in TABLES:
            if (e := self._damaged(t, c)) is not None:
                raise e

    def read(self, table: str, columns: list[str] | None = None) -> pd.DataFrame | None:
        """A table of the study; raises Damaged if it fails its checksum or cannot be read
        (`pipeline run` rebuilds it from the run store)."""
        p = self.table_path(table)
        if not p.exists():
            return None
        if (e := self._damaged(table, read_checksums(self.checksums_path))) is not None:
            raise e
        import pandas as pd
        import pyarrow as pa

        try:
            return pd.read_parquet(p, columns=columns)
        except (OSError, pa.ArrowException) as e:
            raise Damaged(
                f"{p} cannot be read ({str(e).splitlines()[0][:100]}); "
                f"`{self.run_hint()}` rebuilds it from the run store"
            ) from None

    def publish(self, tables: dict[str, pd.DataFrame | None]) -> None:
        """Write the study's current tables (each atomically, its digest on record before
        the rename); a table the study does not have any more is removed."""
        c = read_checksums(self.checksums_path)
        for t in TABLES:
            df = tables.get(t)
            if df is None:
                self.table_path(t).unlink(missing_ok=True)
                c.pop(t, None)
            else:
                write_recorded_table(self.checksums_path, c, t, self.table_path(t), df, self.units)
        save_checksums(self.checksums_path, c)

    def study_recordings(self, run_ids: Iterable[str], limit: int | None = None) -> set[str]:
        """The run_ids whose recording the study shows: intact in the run store, the first
        `limit` of them in the order given."""
        run_ids = list(run_ids)
        good = self.runs.good_recordings(run_ids)
        return set([r for r in run_ids if r in good][:limit])

    def link_recordings(self, run_ids: Iterable[str], limit: int | None = None) -> set[str]:
        """recordings/ holds exactly the recordings of `run_ids` that the run store has (hard
        links, or copies across file systems), the first `limit` of them in the order given.
        Returns the run_ids linked."""
        want = self.study_recordings(run_ids, limit)
        d = self.recordings_dir
        refuse_link(d)  # its files would be removed and links made in the folder it points to
        have = {p.stem for p in d.glob("*.rrd")} if d.exists() else set()
        for r in have - want:
            (d / f"{r}.rrd").unlink(missing_ok=True)
        linked = {
            r
            for r in want
            if self.recording_path(r).exists() and os.path.samefile(self.recording_path(r), self.runs.recording_path(r))
        }
        sha = self.runs.recording_digests(want - linked) if want - linked else {}
        for r in want - linked:
            dst, src = self.recording_path(r), self.runs.recording_path(r)
            if not self.runs.intact(src, sha.get(r)):  # hashed now: the stat cache cannot see bit rot
                self._discard_recording(src, sha.get(r))
                dst.unlink(missing_ok=True)  # an older copy of the run's recording
                continue
            linked.add(r)
            d.mkdir(parents=True, exist_ok=True)
            tmp = d / f".{r}.{uuid.uuid4().hex}.tmp"
            try:
                os.link(src, tmp)
            except OSError:
                shutil.copyfile(src, tmp)
            os.replace(tmp, dst)
        return linked

    def intact_recording(self, run_id: str) -> Path | None:
        """The recording of `run_id` to hand to a user: the study folder's copy, else the run
        store's, hashed now against its digest on record; None when neither is intact (a damaged
        one is moved aside, and its run is computed again)."""
        sha = self.runs.recording_digests([run_id]).get(run_id)
        for p in (self.recording_path(run_id), self.runs.recording_path(run_id)):
            if p.exists():
                if self.runs.intact(p, sha):
                    return p
                self._discard_recording(p, sha)
        return None

    def viewable_recording(self, run_id: str) -> Path | None:
        """The file to open for `run_id`: its recording hashed now against its digest (a damaged
        one is moved aside) and of the current layout; None when it must be computed."""
        p = self.intact_recording(run_id)
        return p if p is not None and run_id in self.runs.good_recordings([run_id]) else None

    def intact_recordings(self) -> list[Path]:
        """The study's recordings (recordings/) whose bytes have their digest on record, hashed
        now; a damaged one is moved aside (with the run store's name for the same file)."""
        files = self.recording_files()
        sha = self.runs.recording_digests([p.stem for p in files]) if files else {}
        ok = [p for p in files if self.runs.intact(p, sha.get(p.stem))]
        for p in set(files) - set(ok):
            self._discard_recording(p, sha.get(p.stem))
        return ok

    def _discard_recording(self, p: Path, sha: str | None) -> None:
        """Move a damaged recording aside; when it is the study's hard link of the run store's
        file, that name too (the same bytes: `pipeline run` would link them again)."""
        why = "checksum mismatch" if sha else "no checksum on record"
        src = self.runs.recording_path(p.stem)
        with contextlib.suppress(OSError):
            if p != src and os.path.samefile(p, src):
                self.runs.quarantine(src, why)
        self.runs.quarantine(p, why)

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

    def previous_manifest(self) -> dict:
        """The manifest a new run extends ({} for none).  One that cannot be read, or whose
        history is not a list, is moved to manifest.json.damaged-<time> with a one-line
        warning (a new history starts; the old one is kept for whoever wants it)."""
        if not self.manifest_path.exists():
            return {}
        m = self.read_manifest()
        if m is not None and isinstance(m.get("history", []), list):
            return m
        dst = self.dir / f"{self.manifest_path.name}.damaged-{time.strftime('%Y%m%dT%H%M%S')}"
        os.replace(self.manifest_path, dst)
        print(
            f"warning: {self.manifest_path} cannot be read (not a JSON object with a list `history`); "
            f"moved to {dst}; a new history starts",
            file=sys.stderr,
        )
        return {}

    def run_hint(self) -> str:
        """The `pipeline run` command that computes this study again: the study file and the
        --set overrides its manifest records (the study's name without a manifest)."""
        man = self.read_manifest() or {}
        src, sets = man.get("source"), man.get("overrides")
        parts = ["pipeline", "run", src if isinstance(src, str) and src else self.name]
        unset = man.get("unset")
        for k in unset if isinstance(unset, list) else []:
            parts += ["--unset", str(k)]
        for o in sets if isinstance(sets, list) else []:
            parts += ["--set", str(o)]
        if str(self.root) != DEFAULT_ROOT:
            parts += ["--results", str(self.root)]
        return shlex.join(parts)

    def write_manifest(self, manifest: dict) -> None:
        self.write_text(self.manifest_path, json.dumps(manifest, indent=2) + "\n")


def study_folders(root: str | Path) -> list[str]:
    """Names of the study folders under a results root (those with a study.toml)."""
    root = Path(root)
    return sorted(p.parent.name for p in root.glob("*/study.toml") if not p.parent.name.startswith("."))


def show_text_key(store: ResultStore) -> dict:
    """What the lines of `pipeline show` are of: the model version, the study as run and the
    digest of each table in the folder."""
    from squeal import MODEL_VERSION

    p = store.study_toml_path
    return {
        "model_version": MODEL_VERSION,
        "study": cached_digest(p) if p.exists() else None,
        "tables": {t: cached_digest(store.table_path(t)) for t in TABLES if store.table_path(t).exists()},
    }
