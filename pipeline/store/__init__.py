"""The results root: the run store shared by every study (`runs`), a study's folder (`folders`),
the tables' schemas (`schemas`), atomic files and digests (`atomic`), locks (`locks`), and
`pipeline verify` (`verify`).  The only package that knows the result paths."""

from typing import TYPE_CHECKING

DEFAULT_ROOT = "results"  # the results root the command line, the paper table and the screenshots use

# the rest loads on first use (`__getattr__`): pyarrow and pandas, which `pipeline validate` does not need
_LAZY = {
    ".atomic": (
        "MIN_ROW_GROUP",
        "PART_OPTIONS",
        "SHA256_HEX",
        "Damaged",
        "EncodedPart",
        "TableStream",
        "atomic_write",
        "atomic_write_bytes",
        "atomic_write_parquet",
        "cached_digest",
        "encode_part",
        "file_digest",
        "fsync_dir",
        "read_checksums",
        "remove_stale_tmp",
        "save_checksums",
        "write_recorded_table",
    ),
    ".folders": ("ResultStore", "study_folders"),
    ".locks": ("HELD_LOCKS", "StudyLocked", "UnsafePath", "locked_file", "plain_name", "refuse_link"),
    ".runs": ("RunStore",),
    ".schemas": (
        "CHECKSUMS",
        "EVENTS_SCHEMA",
        "KEYS",
        "ONSET_COLUMNS",
        "PARAM_COLUMNS",
        "RECORDING_FORMAT",
        "RUN_KEYED",
        "RUN_TABLES",
        "RUNS_DIR",
        "SHARED_FS_DIR",
        "SPEC_COLUMNS",
        "STALE_TMP_S",
        "TABLES",
        "UNITS",
    ),
    ".verify": ("damaged_run_store_files", "damaged_study_files"),
}
_WHERE = {name: mod for mod, names in _LAZY.items() for name in names}

if TYPE_CHECKING:  # the same names for readers and tools
    from .atomic import (
        MIN_ROW_GROUP,
        PART_OPTIONS,
        SHA256_HEX,
        Damaged,
        EncodedPart,
        TableStream,
        atomic_write,
        atomic_write_bytes,
        atomic_write_parquet,
        cached_digest,
        encode_part,
        file_digest,
        fsync_dir,
        read_checksums,
        remove_stale_tmp,
        save_checksums,
        write_recorded_table,
    )
    from .folders import ResultStore, study_folders
    from .locks import HELD_LOCKS, StudyLocked, UnsafePath, locked_file, plain_name, refuse_link
    from .runs import RunStore
    from .schemas import (
        CHECKSUMS,
        EVENTS_SCHEMA,
        KEYS,
        ONSET_COLUMNS,
        PARAM_COLUMNS,
        RECORDING_FORMAT,
        RUN_KEYED,
        RUN_TABLES,
        RUNS_DIR,
        SHARED_FS_DIR,
        SPEC_COLUMNS,
        STALE_TMP_S,
        TABLES,
        UNITS,
    )
    from .verify import damaged_run_store_files, damaged_study_files


def __getattr__(name: str):
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'pipeline.store' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(mod, __name__), name)
    globals()[name] = value
    return value


__all__ = [
    "TABLES",
    "RUN_TABLES",
    "KEYS",
    "RUN_KEYED",
    "DEFAULT_ROOT",
    "RUNS_DIR",
    "CHECKSUMS",
    "RECORDING_FORMAT",
    "SHARED_FS_DIR",
    "STALE_TMP_S",
    "PARAM_COLUMNS",
    "ONSET_COLUMNS",
    "SPEC_COLUMNS",
    "EVENTS_SCHEMA",
    "UNITS",
    "Damaged",
    "file_digest",
    "cached_digest",
    "remove_stale_tmp",
    "atomic_write_bytes",
    "atomic_write",
    "fsync_dir",
    "TableStream",
    "MIN_ROW_GROUP",
    "atomic_write_parquet",
    "EncodedPart",
    "PART_OPTIONS",
    "SHA256_HEX",
    "encode_part",
    "read_checksums",
    "write_recorded_table",
    "save_checksums",
    "StudyLocked",
    "UnsafePath",
    "refuse_link",
    "plain_name",
    "HELD_LOCKS",
    "locked_file",
    "RunStore",
    "ResultStore",
    "study_folders",
    "damaged_run_store_files",
    "damaged_study_files",
]
