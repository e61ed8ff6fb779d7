"""Files written atomically (a temporary file in the same folder, then a rename) with their sha256,
and the digests read back: what every other part of the store writes through."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import queue
import re
import threading
import time
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import Damaged  # noqa: F401

if TYPE_CHECKING:  # pandas and pyarrow load where tables are written: `pipeline list` reads none
    import pandas as pd
    import pyarrow as pa


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 23):
            h.update(chunk)
    return h.hexdigest()


_DIGESTS: dict[tuple, str] = {}  # (path, inode, size, mtime): digest, checked once per process


def cached_digest(path: Path) -> str:
    st = path.stat()
    key = (str(path), st.st_ino, st.st_size, st.st_mtime_ns)
    if key not in _DIGESTS:
        _DIGESTS[key] = file_digest(path)
    return _DIGESTS[key]


def remove_stale_tmp(folder: Path, older_than_s: float = 0.0) -> None:
    """Temporary files of writers that died before their rename."""
    if not folder.exists():
        return
    now = time.time()
    for t in folder.glob(".*.tmp"):
        with contextlib.suppress(OSError):
            if now - t.stat().st_mtime >= older_than_s:
                t.unlink()


def atomic_write_bytes(path: Path, data: bytes, durable: bool = True) -> str:
    """Write `data` to `path` atomically; returns its sha256.  `durable=False` skips the
    fsync: for journal parts and recordings, whose digests catch what a power loss damages
    (those runs are computed again), while a kill loses nothing either way."""
    atomic_write(path, data, durable)
    return hashlib.sha256(data).hexdigest()


def atomic_write(path: Path, data: bytes, durable: bool = True) -> None:
    """atomic_write_bytes without hashing `data` (its digest is known already)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex}.tmp"
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            if durable:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def fsync_dir(folder: Path) -> None:
    """Make the renames and removals in `folder` durable (a power cut keeps them)."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class TableStream:
    """Rows to be written as Parquet piece by piece, so that no step holds them all: a schema
    (its metadata is the file's), the number of rows, and a function that yields the pieces
    (Arrow tables of that schema) in order, each written as it comes."""

    def __init__(self, schema: pa.Schema, num_rows: int, pieces):
        self.schema = schema
        self.num_rows = num_rows
        self.pieces = pieces

    def __len__(self) -> int:
        return self.num_rows


# pieces of a TableStream are gathered into row groups of at least this many rows (a map's
# journal part, 4 rows a point of a 20000-point chunk, is one group; a transient study's
# parts of a few rows do not make a file of tiny groups)
MIN_ROW_GROUP = 65536


def _ahead(pieces, depth: int = 2):
    """The items of the iterator `pieces`, made in a thread up to `depth` ahead of the
    caller: reading and ordering the next piece (Arrow, which releases the GIL) overlaps the
    encoding of this one, on a core the workers have left idle by the end of a run.  An
    exception in the thread is raised here, in order; a caller that stops early stops the
    thread."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    end = object()

    def put(x) -> bool:
        while not stop.is_set():
            try:
                q.put(x, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def make():
        try:
            for item in pieces:
                if not put((item, None)):
                    return
            put((end, None))
        except BaseException as e:  # handed to the caller
            put((end, e))

    th = threading.Thread(target=make, name="table-pieces", daemon=True)
    th.start()
    try:
        while True:
            item, err = q.get()
            if err is not None:
                raise err
            if item is end:
                return
            yield item
    finally:
        stop.set()
        th.join()


def _write_stream(path: Path, stream: TableStream, schema: pa.Schema) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    with pq.ParquetWriter(path, schema) as w:
        held, n = [], 0
        for t in _ahead(stream.pieces()):
            if not t.num_rows:
                continue
            held.append(t.replace_schema_metadata(schema.metadata))
            n += t.num_rows
            if n >= MIN_ROW_GROUP:
                w.write_table(held[0] if len(held) == 1 else pa.concat_tables(held).combine_chunks())
                held, n = [], 0
        if held:
            w.write_table(pa.concat_tables(held).combine_chunks())


def atomic_write_parquet(
    path: Path, df: pd.DataFrame | pa.Table | TableStream, units: dict[str, str], before_replace=None
) -> Path:
    """Write `df` (a DataFrame, an Arrow table converted from one, or a TableStream written
    piece by piece) as Parquet (units in the schema metadata) atomically; `before_replace(digest)`
    runs between the write and the rename (to record the digest first).  Returns the path."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    folder = path.parent
    folder.mkdir(parents=True, exist_ok=True)
    if isinstance(df, TableStream):
        table, schema = None, df.schema
    else:
        table = (
            df if isinstance(df, pa.Table) else pa.Table.from_pandas(df, preserve_index=False, nthreads=1)
        )  # small frames: a thread pool costs more than it saves
        schema = table.schema
    meta = dict(schema.metadata or {})
    meta[b"units"] = json.dumps({c: units[c] for c in schema.names if c in units}).encode()
    schema = schema.with_metadata(meta)
    tmp = folder / f".{uuid.uuid4().hex}.parquet.tmp"
    try:
        if table is None:
            _write_stream(tmp, df, schema)
        else:
            pq.write_table(table.replace_schema_metadata(meta), tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        digest = file_digest(tmp)
        if before_replace is not None:
            before_replace(digest)
        os.replace(tmp, path)
        st = path.stat()  # the bytes just hashed: a reader in this process need not hash them again
        _DIGESTS[(str(path), st.st_ino, st.st_size, st.st_mtime_ns)] = digest
    finally:
        tmp.unlink(missing_ok=True)
    return path


class EncodedPart:
    """A journal part encoded by `encode_part` (on a worker), with the sha256 of its bytes
    taken there: RunStore.add writes the bytes as they are and names the part by that digest
    without hashing them again.  The digest travels with the bytes, so the check every reader
    makes of a part (its bytes on disk against the digest in its name) covers the whole way
    from the worker's memory through the network and the client to the disk: a part damaged
    anywhere on it is moved aside and its rows computed again.  (A wrapper, not a bytes
    subclass: Dask ships bytes as plain bytes.)"""

    __slots__ = ("data", "sha256")

    def __init__(self, data: bytes, sha256: str | None = None):
        self.data = data
        self.sha256 = hashlib.sha256(data).hexdigest() if sha256 is None else sha256

    @classmethod
    def of(cls, t: pa.Table) -> EncodedPart:
        return cls(encode_part(t))

    def __len__(self) -> int:
        return len(self.data)

    def __getstate__(self):
        return self.data, self.sha256

    def __setstate__(self, state):
        if isinstance(state, bytes):  # from a worker of an older version: bytes only, hashed here
            state = state, hashlib.sha256(state).hexdigest()
        self.data, self.sha256 = state


SHA256_HEX = re.compile(r"[0-9a-f]{64}")


@functools.cache
def part_options() -> pa.ipc.IpcWriteOptions:
    """How journal parts are written, made on first use (pyarrow loads where tables are
    written).  They are compressed: a chunk of CEA rows (mostly constant parameter columns)
    is a tenth of its size in LZ4, which costs less to write and to hash than it saves."""
    import pyarrow as pa

    return pa.ipc.IpcWriteOptions(compression="lz4")


def __getattr__(name: str):
    if name == "PART_OPTIONS":  # the name other modules import
        return part_options()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def encode_part(t: pa.Table) -> bytes:
    """Rows as a journal part: an Arrow IPC file (LZ4-compressed buffers)."""
    import pyarrow as pa

    sink = pa.BufferOutputStream()
    with pa.ipc.new_file(sink, t.schema, options=part_options()) as w:
        w.write_table(t)
    return sink.getvalue().to_pybytes()


def read_checksums(path: Path) -> dict[str, list[str]]:
    """table -> its accepted sha256 digests; {} when absent or unreadable (then no table is
    trusted: each fails its check and is rebuilt or recomputed)."""
    try:
        c = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return c if isinstance(c, dict) else {}


def write_recorded_table(
    checksums_path: Path,
    c: dict[str, list[str]],
    table: str,
    path: Path,
    df: pd.DataFrame | pa.Table | TableStream,
    units: dict[str, str],
) -> None:
    """Write a table atomically with its digest on record: the new digest is saved beside the
    old one before the rename and the old one dropped after, so a crash at any point leaves a
    table whose digest is on record.  `c` is updated in place."""

    def record(digest):
        c[table] = [*c.get(table, [])[-1:], digest]
        save_checksums(checksums_path, c)

    atomic_write_parquet(path, df, units, before_replace=record)
    c[table] = c[table][-1:]
    save_checksums(checksums_path, c)


def save_checksums(path: Path, c: dict[str, list[str]]) -> None:
    atomic_write_bytes(path, (json.dumps(c, indent=1, sort_keys=True) + "\n").encode())
