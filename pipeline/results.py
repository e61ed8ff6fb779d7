"""Reading a study's results from Python: `open_results(name)` gives its tables as pandas
DataFrames, the study as it was run, its manifest and history, and its runs' recordings."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from .errors import StudyError
from .store import DEFAULT_ROOT, TABLES, ResultStore, plain_name, study_folders
from .study import Study, load_study


class Results:
    """One study folder of a results root, read.  Every table is checked against its digest
    before it is returned (`Damaged` if it fails: its message names the `pipeline run` that rebuilds it).

    Tables (None where the study has none): `cea`, `transient`, `events`, `onsets`,
    `onset_curve`, `orbits`, `probability`, `cea_statistics`, `sensitivity`; or
    `table(name)`, and `tables` for all of them."""

    def __init__(self, store: ResultStore):
        self._store = store

    @property
    def name(self) -> str:
        return self._store.name

    @property
    def folder(self) -> Path:
        return self._store.dir

    @property
    def study(self) -> Study:
        """The study as it was last run (its study.toml, every default resolved)."""
        return load_study(self._store.study_toml_path)

    @property
    def manifest(self) -> dict:
        """manifest.json: the last run's state and counts, the software that ran it, its history."""
        return self._store.read_manifest() or {}

    @property
    def history(self) -> pd.DataFrame:
        """Every `pipeline run` of the study, a row each, oldest first."""
        return pd.DataFrame(self.manifest.get("history", []))

    def table(self, name: str) -> pd.DataFrame | None:
        if name not in TABLES:
            raise KeyError(f"{name!r}: not a study table; the tables are {', '.join(TABLES)}")
        return self._store.read(name)

    @property
    def tables(self) -> dict[str, pd.DataFrame]:
        """The tables the study has, by name."""
        return {t: df for t in TABLES if (df := self.table(t)) is not None}

    def __getattr__(self, name: str):
        if name in TABLES:
            return self.table(name)
        raise AttributeError(name)

    def __dir__(self):
        return [*super().__dir__(), *TABLES]

    def recording_path(self, run_id: str) -> Path:
        """The run's recording in the study folder, checked against its digest now (a damaged
        one is moved aside: `pipeline view NAME RUN_ID` computes it again)."""
        p = self._store.viewable_recording(run_id)
        if p is None:
            raise KeyError(
                f"{self.name}: no intact recording of run {run_id!r} "
                f"(the transient table's `recording` column lists those the study has; "
                f"`pipeline record {self.name} {run_id}` makes one)"
            )
        return p

    def recording(self, run_id: str) -> pd.DataFrame:
        """The run's recorded samples as a tidy DataFrame: time [s], x1, x2, x3, theta, d_r,
        v_r, F_c, F_f (SI units, float32 as recorded) and in_contact."""
        from .report.recording import read_series

        return read_series(self.recording_path(run_id))

    def __repr__(self) -> str:
        return f"Results({self.name!r}, folder={str(self.folder)!r}, tables={list(self.tables)})"


def open_results(study: str | Path | Study, results: str | Path = DEFAULT_ROOT) -> Results:
    """The results of a study: a Study, the name of a study folder under `results`, or the
    path of a study folder (one with a study.toml)."""
    if isinstance(study, Study):
        name, root = study.name, Path(results)
    elif (Path(study) / "study.toml").is_file():
        name, root = Path(study).resolve().name, Path(study).resolve().parent
    else:
        name, root = str(study), Path(results)
        if not plain_name(name):
            raise StudyError(name, "", "expected the name of a study folder (no '/', no '..') or a study folder's path")
    store = ResultStore(root, name)
    if not store.exists:
        have = study_folders(root)
        raise StudyError(str(study), "", f"no results of that name in {root}/ (have: {', '.join(have) or 'none'})")
    return Results(store)
