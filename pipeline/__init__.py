"""pipeline: parameter studies of the brake-squeal model, from a study file to Parquet tables,
figures and Rerun recordings.  The `pipeline` command is this API with its arguments parsed:

    import pipeline
    study = pipeline.load_study("studies/paper/fig04-coulomb-mu.toml", set={"model.mu": 0.3})
    result = pipeline.run(study, results="results", workers=2)   # or scheduler="tcp://..."
    result.counts, result.tables["cea"]                          # pandas
    res = pipeline.open_results("fig04-coulomb-mu")              # any results folder
    res.transient, res.recording(run_id), res.history

Sub-packages: `study` (the study file: schema, expansion, sampling), `compute` (plan, tasks,
Dask), `store` (the results root: run store, study folders, schemas, digests), `report`
(views, figures, recordings, the paper's table); `session` (run), `results` (open_results),
`errors` (each with its exit status), `cli` (the command line).
"""

from importlib import metadata as _metadata
from typing import TYPE_CHECKING

from .errors import ClusterUnavailable, Damaged, Interrupted, PipelineError, StudyError, StudyLocked, UnsafePath
from .study import Study, load_study

if TYPE_CHECKING:  # loaded on first use (`__getattr__`): with them pandas, pyarrow and the solver
    from .results import Results, open_results
    from .session import Cluster, RunResult, run

_LAZY = {
    "Results": ".results",
    "open_results": ".results",
    "Cluster": ".session",
    "RunResult": ".session",
    "run": ".session",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")


try:
    __version__ = _metadata.version("brake-squeal")
except _metadata.PackageNotFoundError:  # a source tree that was not installed
    __version__ = "0+unknown"

__all__ = [
    "Cluster",
    "ClusterUnavailable",
    "Damaged",
    "Interrupted",
    "PipelineError",
    "Results",
    "RunResult",
    "Study",
    "StudyError",
    "StudyLocked",
    "UnsafePath",
    "__version__",
    "load_study",
    "open_results",
    "run",
]
