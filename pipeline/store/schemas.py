"""The tables: their names, the columns that key their rows, and the layout numbers of the files."""

from __future__ import annotations

import squeal
from squeal import FRICTION_FIELDS, NAMES, STATE_NAMES

from . import DEFAULT_ROOT  # noqa: F401 (defined in the package: the command line reads it without pyarrow)

TABLES = (
    "cea",
    "transient",
    "events",
    "onsets",
    "onset_curve",
    "orbits",
    "probability",
    "cea_statistics",
    "sensitivity",
)  # a study's tables
RUN_TABLES = ("cea", "onsets", "lines", "transient", "events", "recordings", "onset_curve", "orbits")  # the run store's
# the columns that identify a row: a new row replaces an old one with the same key
KEYS = {
    "cea": ("run_id", "mode"),
    "transient": ("run_id",),
    "events": ("run_id", "index"),
    "onsets": ("line_id", "value"),
    "lines": ("line_id",),
    "recordings": ("run_id",),
    "onset_curve": ("run_id", "curve", "index"),
    "orbits": ("run_id", "branch", "index"),
}
# rows of these tables belong to a run (or a line): a recomputed run replaces all of its rows
RUN_KEYED = {
    "cea": "run_id",
    "transient": "run_id",
    "events": "run_id",
    "onsets": "line_id",
    "lines": "line_id",
    "recordings": "run_id",
    "onset_curve": "run_id",
    "orbits": "run_id",
}
RUNS_DIR = ".runs"
CHECKSUMS = "checksums.json"
# the layout of a run's recording (pipeline/report/recording.py): bump when its entity paths or
# components change, so that a run store's older recordings are made again (their runs
# recomputed) instead of mixing two layouts in one served study
RECORDING_FORMAT = 5  # 5: the spectra an envelope of 500 columns, the events in the state lanes' rows (no `events`), the recording made as chunks (name and start time one chunk, no log_time timeline); 4: the series at RECORDED_RATE or above (every second sample at 25 kHz), each 2D plot one entity; 3: no blueprint (recordings/blueprint.rbl beside them), application id "squeal"; 2: the eight series in one entity `series` (1, unnumbered: `dof` and `contact`)
SHARED_FS_DIR = "shared-fs"  # .runs/shared-fs/<token>.token: written by a --shared-fs client, read by workers
STALE_TMP_S = 3600.0  # a temporary file this old in a shared folder belongs to a dead writer


# --- columns ---------------------------------------------------------------------------
PARAM_COLUMNS = NAMES + FRICTION_FIELDS  # float64, one column each, in every table

ONSET_COLUMNS = ("axis", "value", "direction", "frequency_hz", "bracket_lo", "bracket_hi", "l1", "criticality")

SPEC_COLUMNS = (
    "t_end",
    "output_rate",
    "rtol",
    "atol",
    "regularization",
    "epsilon",
    "max_steps",
    "max_events",
    "transient_fraction",
    "lyapunov",
    "stop",
)


def __getattr__(name: str):
    """EVENTS_SCHEMA, made on first use: pyarrow loads where tables are written and read."""
    if name == "EVENTS_SCHEMA":
        import pyarrow as pa

        value = pa.schema([("run_id", pa.string()), ("index", pa.int64()), ("t", pa.float64()), ("kind", pa.string())])
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def param_columns(friction: str, values, n: int) -> dict:
    """The PARAM_COLUMNS of n rows, float64: the model's and the friction law's values (scalars or
    arrays of n), NaN for the coefficients the law does not have."""
    import numpy as np

    fk = squeal.law_fields(friction)
    return {
        k: np.broadcast_to(np.asarray(values[k], float), (n,)).copy() if k in NAMES or k in fk else np.full(n, np.nan)
        for k in PARAM_COLUMNS
    }


# the unit of every column of every table (in each Parquet file's metadata)
UNITS = {
    **squeal.UNITS,
    "mu": "1",
    "mu_s": "1",
    "mu_k": "1",
    "gamma": "s/m",
    "real": "1/s",
    "imag": "rad/s",
    "frequency_hz": "Hz",
    "damping_ratio": "1",
    "t_end": "s",
    "output_rate": "Hz",
    "epsilon": "s/m",
    "lyapunov_max": "1/s",
    "lyapunov_stderr": "1/s",
    "chaos_01": "1",
    "dominant_frequency_hz": "Hz",
    "growth_rate": "1/s",
    "cea_max_real": "1/s",
    "cea_frequency_hz": "Hz",
    "wall_s": "s",
    "solver_wall_s": "s",
    "t_stop_s": "s",
    "t": "s",
    "value": "(unit of axis)",
    "bracket_lo": "(unit of axis)",
    "bracket_hi": "(unit of axis)",
    "rtol": "1",
    "atol": "(unit of each state)",
    "transient_fraction": "1",
    "amplitude_ratio": "1",
    "poincare_x1": "m",
    "bytes": "B",
    # counts and indices
    **{
        k: "1"
        for k in (
            "mode",
            "branch",
            "line",
            "point",
            "index",
            "n_onsets",
            "n_separations",
            "n_events",
            "steps",
            "rejected",
            "rhs_evals",
            "max_steps",
            "max_events",
        )
    },
    "separation_fraction": "1",
    "stick_fraction": "1",
    "curve": "1",
    "residual": "1",
    "l1": "1/s per (SI state)^2 (<q, q> = 1)",
    # orbits.parquet
    "period_s": "s",
    "min_d_r": "m",
    "min_abs_v_r": "m/s",
    "multipliers": "1",
    "max_multiplier": "1",
    **{f"amplitude_{d}": u for d, u in zip(squeal.DOFS, squeal.STATE_UNITS)},
    # sampled studies (probability.parquet, cea_statistics.parquet)
    "sample": "1",
    "count": "1",
    "n": "1",
    "probability": "1",
    "ci_low": "1",
    "ci_high": "1",
    **{f"max_real_{s}": "1/s" for s in ("mean", "q05", "q50", "q95")},
    **{f"{i}{s}": "1" for i in ("first_order", "total") for s in ("", "_low", "_high")},
    **{f"init_{s}": u for s, u in zip(STATE_NAMES, squeal.STATE_UNITS)},
    **{f"rms_{d}": u for d, u in zip(squeal.DOFS, squeal.STATE_UNITS)},
    **{f"peak_{d}": u for d, u in zip(squeal.DOFS, squeal.STATE_UNITS)},
    **{f"frequency_{d}_hz": "Hz" for d in squeal.DOFS},
}
