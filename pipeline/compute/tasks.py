"""What one Dask task computes.  Plain functions of plain data: they call squeal, build the
recording bytes, and return table rows.  They never touch Dask, and never raise for a failed
run: the failure comes back as a row with its status and message.  They touch no file either,
but for one case: with --shared-fs (a results root the workers see at the same path) a
transient task writes its recordings into the run store itself and returns their digests."""

from __future__ import annotations

import functools
import math
import os
import socket
import time
import traceback
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

import squeal
from squeal import NAMES, STATE_NAMES
from squeal.linear import onset_criticality
from squeal.transient.solver import equilibrium_state

from ..report import recording
from ..store import RunStore
from ..store.atomic import EncodedPart
from ..store.schemas import EVENTS_SCHEMA, ONSET_COLUMNS, PARAM_COLUMNS, SPEC_COLUMNS, UNITS, param_columns  # noqa: F401 (UNITS: tasks.UNITS)
from ..study.schema import TransientRun


# ---------------------------------------------------------------------------------------
# what a task returns (pickled from the worker to the client)
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ChunkOutput:
    """A CEA chunk's rows: eigenvalues (4 a point), onsets and lines (None without onsets), as
    DataFrames or, from cea_task_for_store, as journal parts encoded on the worker; and the
    first line whose onset search failed (the chunk then fails), or None."""

    cea: Any
    onsets: Any
    lines: Any
    line_error: str | None = None


@dataclass(frozen=True)
class RunOutput:
    """One transient run: its row, its events and, where the recordings policy keeps one, its recording."""

    row: dict[str, Any]
    events: pa.Table
    rrd: bytes | None = None


@dataclass(frozen=True)
class BatchOutput:
    """A batch of transient runs: their rows and events as one table each, and their recordings:
    the bytes by run_id, or with --shared-fs (`recorded` not None) run_id -> (sha256, size) of
    the files the worker wrote into the staging folder of `token`."""

    rows: pa.Table
    events: pa.Table | None
    rrds: dict[str, bytes] = field(default_factory=dict)
    recorded: dict[str, tuple[str, int]] | None = None
    token: str | None = None

    @property
    def shared(self) -> bool:
        return self.recorded is not None


# ---------------------------------------------------------------------------------------
# CEA: a chunk of whole sweep lines
# ---------------------------------------------------------------------------------------
def cea_task(
    friction: str,
    columns: dict[str, np.ndarray],
    run_ids: np.ndarray,
    line_ids: np.ndarray,
    axis: str | None,
    line_length: int,
    want_onsets: bool,
) -> ChunkOutput:
    """The eigenvalues of a chunk of whole sweep lines, and the onsets along each line.
    Rows describe points and lines only (no study-local numbering), so the run store can
    serve them to any study."""
    cea = pd.DataFrame(_cea_columns(friction, columns, run_ids))
    onsets, lines = _onsets(friction, columns, line_ids, axis, line_length, want_onsets)
    return ChunkOutput(cea, onsets, lines, line_error(lines))


def line_error(lines: pd.DataFrame | None) -> str | None:
    """The failure of a chunk whose onset search failed on a line (the first such line), or None."""
    if lines is None or not lines["error"].notna().any():
        return None
    bad = lines[lines["error"].notna()].iloc[0]
    return f"onsets of line {bad['line_id']}: {bad['error']}"


def _cea_columns(friction: str, columns: dict[str, np.ndarray], run_ids: np.ndarray) -> dict[str, Any]:
    """The columns of a chunk's cea rows (4 a point), in table order."""
    n = len(run_ids)
    params = squeal.Params.of(columns)
    res = squeal.cea(params, squeal.law_of(friction, columns))
    pc = param_columns(friction, columns, n)
    rep = lambda a: np.repeat(a, 4)
    return {
        "run_id": rep(np.asarray(run_ids, dtype=object)),
        "friction": np.full(4 * n, friction, dtype=object),
        **{k: rep(v) for k, v in pc.items()},
        "mode": np.tile(np.arange(1, 5, dtype=np.int8), n),
        "real": res.real.reshape(-1),
        "imag": res.imag.reshape(-1),
        "frequency_hz": res.frequency_hz.reshape(-1),
        "damping_ratio": res.damping_ratio.reshape(-1),
        "unstable": res.unstable.reshape(-1),
        "in_contact": rep(np.asarray(res.lin.in_contact, bool)),
    }


def _onsets(friction, columns, line_ids, axis, line_length, want_onsets):
    onsets, lines = None, None
    if want_onsets and axis is not None and line_length > 1:
        onset_rows, line_rows = [], []
        for li, line_id in enumerate(line_ids):
            sl = slice(li * line_length, (li + 1) * line_length)
            base = {k: float(np.asarray(columns[k])[sl][0]) for k in columns}
            vals = np.asarray(columns[axis], float)[sl]
            if not np.all(np.diff(vals) > 0) and not np.all(np.diff(vals) < 0):
                line_rows.append(
                    {"line_id": line_id, "axis": axis, "n_onsets": 0, "error": None}
                )  # no onsets on a non-monotonic axis
                continue

            def point(v, base=base):
                q = dict(base)
                q[axis] = v
                return squeal.Params.of(q), squeal.law_of(friction, q)

            try:
                found = squeal.onsets(point, vals)
            except Exception as e:  # a failed root search is recorded on its line and retried
                line_rows.append({"line_id": line_id, "axis": axis, "n_onsets": 0, "error": repr(e)[:300]})
                continue
            line_rows.append({"line_id": line_id, "axis": axis, "n_onsets": len(found), "error": None})
            for o in found:
                l1, crit = onset_criticality(*point(np.float64(o.value)), o.frequency_hz)
                onset_rows.append(
                    {
                        "line_id": line_id,
                        "axis": axis,
                        "value": o.value,
                        "direction": o.direction,
                        "frequency_hz": o.frequency_hz,
                        "bracket_lo": o.bracket[0],
                        "bracket_hi": o.bracket[1],
                        "l1": l1,
                        "criticality": crit,
                        **base,
                        axis: o.value,
                    }
                )
        lines = pd.DataFrame(line_rows, columns=["line_id", "axis", "n_onsets", "error"]).astype(
            {"n_onsets": np.int64, "error": object}
        )
        if onset_rows:
            on = pd.DataFrame(onset_rows)
            pcs = param_columns(friction, {k: on[k].to_numpy() for k in on.columns if k in PARAM_COLUMNS}, len(on))
            onsets = pd.DataFrame(
                {"line_id": on["line_id"], "friction": friction, **pcs, **{k: on[k] for k in ONSET_COLUMNS}}
            )
    return onsets, lines


# ---------------------------------------------------------------------------------------
# Transient: one run
# ---------------------------------------------------------------------------------------
def failed_row(run: TransientRun, message: str) -> dict[str, Any]:
    """The row of a run whose task raised or whose worker was lost (status "error": retried)."""
    return {**transient_row_base(run), **_nan_row(message), "poincare_x1": [], "wall_s": math.nan}


def _nan_row(message: str, cea_point: tuple[float, float] = (math.nan, math.nan)):
    """The result columns of a failed run (status "error"), in the order fill_transient_row
    writes them: a failed run's row has the columns of a finished one, in the same order."""
    return {
        "status": "error",
        "message": message,
        "n_separations": 0,
        "n_events": 0,
        "separation_fraction": math.nan,
        "stick_fraction": math.nan,
        "lyapunov_max": math.nan,
        "lyapunov_stderr": math.nan,
        "lyapunov_status": "run_failed",
        "chaos_01": math.nan,
        "motion": "failed",
        "dominant_frequency_hz": math.nan,
        **{f"frequency_{d}_hz": math.nan for d in squeal.DOFS},
        **{f"rms_{d}": math.nan for d in squeal.DOFS},
        **{f"peak_{d}": math.nan for d in squeal.DOFS},
        "growth_rate": math.nan,
        "amplitude_ratio": math.nan,
        "cea_max_real": cea_point[0],
        "cea_frequency_hz": cea_point[1],
        "steps": 0,
        "rejected": 0,
        "rhs_evals": 0,
        "solver_wall_s": math.nan,
        "t_stop_s": math.nan,
    }


def transient_row_base(run: TransientRun) -> dict[str, Any]:
    """The columns of a transient row that describe the run (its parameters and settings)."""
    s = run.spec
    # param_columns' values for one row, as scalars (its arrays cost ~0.5 ms a run)
    fk = squeal.law_fields(run.friction)
    params = {k: float(run.model[k]) if k in NAMES or k in fk else math.nan for k in PARAM_COLUMNS}
    return {
        "run_id": run.run_id,
        "friction": run.friction,
        **params,
        **{k: getattr(s, k) for k in SPEC_COLUMNS},
        **{f"init_{k}": float(s.initial.get(k, 0.0)) for k in STATE_NAMES},
    }


def empty_events() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "run_id": pd.Series([], dtype=object),
            "index": pd.Series([], dtype=np.int64),
            "t": pd.Series([], dtype=float),
            "kind": pd.Series([], dtype=object),
        }
    )


def events_table(run_id: str, t: np.ndarray, kind: np.ndarray) -> pa.Table:
    """A run's events as Arrow (a pandas frame per run cost ~1 ms, a 0.05-s run's solver 3).
    The run_id repeated by Arrow and the kinds (str objects, or numpy strings) converted
    directly, not through a Python list and a numpy unicode copy: 0.1 instead of 0.5 ms for
    3000 events, the same table."""
    n = len(t)
    return pa.Table.from_arrays(
        [
            pa.repeat(pa.scalar(run_id, pa.string()), n),
            pa.array(np.arange(n, dtype=np.int64)),
            pa.array(np.asarray(t, float)),
            pa.array(np.asarray(kind), pa.string()),
        ],
        schema=EVENTS_SCHEMA,
    )


def notable(row) -> bool:
    """A run worth a recording under the "notable" policy: it failed, the pad separated, its
    equilibrium is linearly unstable (the CEA's rule on its largest real part) or its motion
    is chaotic.  From the row alone, so a plan can tell from the run store."""
    if row["status"] != "ok":
        return True
    re_, f = row.get("cea_max_real", math.nan), row.get("cea_frequency_hz", math.nan)
    unstable = bool(re_ > squeal.UNSTABLE_RTOL * math.hypot(re_, 2 * math.pi * f)) if math.isfinite(re_) else False
    return bool(row["n_separations"] > 0) or unstable or row["motion"] == "chaotic"


def wants_recording(policy: str | bool, row) -> bool:
    """Whether the [output] recordings policy keeps a recording of the run of `row`."""
    if policy is True or policy == "all":
        return True
    if policy is False or policy == "none":
        return False
    if policy == "failed":
        return row["status"] != "ok"
    if policy == "notable":
        return notable(row)
    raise ValueError(f"unknown recordings policy {policy!r}")


def transient_task(study_name: str, run: TransientRun, want_recording: str | bool = "all") -> dict[str, Any]:
    """One run: its row, its events and, where the recordings policy `want_recording` keeps
    it, its recording."""
    t0 = time.perf_counter()
    row = transient_row_base(run)
    events = EVENTS_SCHEMA.empty_table()
    rrd = None
    poincare = np.zeros(0)
    try:
        s = run.spec
        p, law, eq = point_setup(run.friction, run.model)
        res = squeal.simulate(
            p,
            law,
            s.solver_options(),
            initial=s.initial,
            stop=s.stop,
            transient_fraction=s.transient_fraction,
            equilibrium=eq,
        )
        diag = squeal.diagnose(res, transient_fraction=s.transient_fraction, lyapunov=s.lyapunov)
        poincare, events = fill_transient_row(row, run, res, diag, point_cea(run.friction, run.model))
        if wants_recording(want_recording, row):
            props = {
                k: v for k, v in row.items() if isinstance(v, (int, float, str)) and k not in ("message", "run_id")
            }
            rrd = recording.run_recording(study_name, run.run_id, res, diag, props)
    except Exception as e:  # anything unexpected: the run fails, the study goes on
        # every row has the columns a plan reads (the point's CEA kept where it was found)
        row.update(
            _nan_row(
                f"{type(e).__name__}: {e} | " + traceback.format_exc(limit=3).replace("\n", " ")[-500:],
                (row.get("cea_max_real", math.nan), row.get("cea_frequency_hz", math.nan)),
            )
        )
        events = EVENTS_SCHEMA.empty_table()  # as many events as its row counts: none
    row["poincare_x1"] = [float(v) for v in poincare]
    row["wall_s"] = time.perf_counter() - t0
    return RunOutput(row, events, rrd)


@functools.lru_cache(maxsize=256)
def _setup_of_point(friction: str, model: tuple) -> tuple:
    q = {k: v for k, _, v in model}
    p, law = squeal.Params.of(q), squeal.law_of(friction, q)
    eq = equilibrium_state(p, law)
    eq.flags.writeable = False
    return p, law, eq


def point_setup(friction: str, model: dict) -> tuple[Any, Any, np.ndarray | None]:
    """(parameters, friction law, static equilibrium state) of a run's parameter point, made
    once per point and task process: the runs of a batch (the samples of a sampled study's
    sweep point, a sweep of initial offsets) share them, and each is a pure function of the
    point (the values are those simulate would make itself: ~0.5 ms a run, a tenth of a 0.05-s
    run's solver).  A point whose set-up raises is made the run's own way (equilibrium None:
    simulate solves it), so its run fails as it always did."""
    keys = NAMES + squeal.law_fields(friction)
    try:
        key = tuple((k, type(model[k]).__name__, model[k]) for k in keys)  # 1 and 1.0 apart
        return _setup_of_point(friction, key)
    except Exception:
        return squeal.Params.of(model), squeal.law_of(friction, model), None


@functools.lru_cache(maxsize=1024)
def _cea_of_point(friction: str, model: tuple[tuple[str, float], ...]) -> tuple[float, float]:
    q = dict(model)
    c = squeal.cea(squeal.Params.of(q), squeal.law_of(friction, q))
    k = int(np.argmax(c.real))
    return float(c.real[k]), float(c.frequency_hz[k])


def point_cea(friction: str, model: dict) -> tuple[float, float]:
    """(largest real part, its frequency in Hz) of the CEA of a run's parameter point, cached
    per point: the runs of a batch (a sweep of initial offsets, say) share their point, and
    the CEA is a pure function of it."""
    keys = NAMES + squeal.law_fields(friction)
    return _cea_of_point(friction, tuple((k, float(model[k])) for k in keys))


def fill_transient_row(row: dict[str, Any], run: TransientRun, res, diag, cea_point: tuple[float, float]):
    """The result columns of a finished run into `row`; returns the Poincare maxima of x1 and
    the events table."""
    row.update(
        {
            "status": res.status,
            "message": res.message,
            "n_separations": diag.n_separations,
            "n_events": len(res.events.t),
            "separation_fraction": diag.separation_fraction,
            "stick_fraction": diag.stick_fraction,
            "lyapunov_max": diag.lyapunov_max,
            "lyapunov_stderr": diag.lyapunov_stderr,
            "lyapunov_status": diag.lyapunov.status,
            "chaos_01": diag.chaos_01,
            "motion": diag.motion,
            "dominant_frequency_hz": diag.dominant_frequency_hz,
            **{f"frequency_{d}_hz": diag.dof_frequency_hz.get(d, math.nan) for d in squeal.DOFS},
            **{f"rms_{d}": diag.rms.get(d, math.nan) for d in squeal.DOFS},
            **{f"peak_{d}": diag.peak.get(d, math.nan) for d in squeal.DOFS},
            "growth_rate": diag.growth_rate,
            "amplitude_ratio": diag.amplitude_ratio,
            "cea_max_real": cea_point[0],
            "cea_frequency_hz": cea_point[1],
            "steps": res.steps,
            "rejected": res.rejected,
            "rhs_evals": res.rhs_evals,
            "solver_wall_s": res.wall_s,
            "t_stop_s": res.t_stop,
        }
    )
    poincare = np.zeros(0)
    if res.ok and math.isfinite(diag.window[0]):
        i0 = int(np.searchsorted(res.t, diag.window[0]))
        x = res.y[i0:, 0] - res.x_eq[0]
        poincare = squeal.poincare_maxima(x)[1][-200:]
    return poincare, events_table(run.run_id, res.events.t, res.events.kind)


def cea_task_for_store(
    friction: str,
    columns: dict[str, np.ndarray],
    run_ids: np.ndarray,
    line_ids: np.ndarray,
    axis: str | None,
    line_length: int,
    want_onsets: bool,
) -> ChunkOutput:
    """cea_task, with its (large) eigenvalue rows as a journal part already encoded (Arrow
    IPC, LZ4: a tenth of the bytes, most columns being constant along a chunk) on the worker:
    the client writes those bytes as they are instead of converting and encoding 4 rows a
    point itself.  The rows are built as Arrow columns directly (no DataFrame), with the
    schema, pandas metadata included, that the DataFrame of cea_task converts to."""
    cols = _cea_columns(friction, columns, run_ids)
    schema = pa.Schema.from_pandas(pd.DataFrame({k: v[:4] for k, v in cols.items()}), preserve_index=False)
    table = pa.Table.from_arrays([pa.array(cols[f.name], type=f.type) for f in schema], schema=schema)
    onsets, lines = _onsets(friction, columns, line_ids, axis, line_length, want_onsets)
    # onsets and lines too: converting and encoding these two small frames (17 and 4 columns)
    # was most of the client's time per chunk, more than writing the chunk's 4000 rows
    return ChunkOutput(EncodedPart.of(table), _encoded(onsets), _encoded(lines), line_error(lines))


def _encoded(df: pd.DataFrame | None) -> EncodedPart | None:
    """A frame as the journal part RunStore.add would make of it (None when it has no rows:
    add writes nothing for those)."""
    if df is None or len(df) == 0:
        return None
    return EncodedPart.of(pa.Table.from_pandas(df, preserve_index=False, nthreads=1))


class SharedFsNotVisible(Exception):
    """--shared-fs, but this worker does not see the client's results root: `str()` is the
    one line the client prints (exit 3)."""


def worker_name() -> str:
    return f"{socket.gethostname()} (pid {os.getpid()})"


def sees_shared_fs(root: str, token: str) -> bool:
    """Whether this process sees the token file a --shared-fs client wrote under `root`/.runs/."""
    return RunStore(root).sees_shared_fs_token(token)


def not_visible(root: str, token: str, worker: str) -> SharedFsNotVisible:
    return SharedFsNotVisible(
        f"--shared-fs: worker {worker} cannot see the results folder {root} "
        f"(no {RunStore(root).shared_fs_token_path(token)} there); mount it at the same absolute path on every "
        "worker, or run without --shared-fs"
    )


def require_shared_fs(root: str, token: str) -> None:
    """Raises SharedFsNotVisible unless this process sees the token file the client wrote
    (one small read: every --shared-fs task checks it before it writes)."""
    if not sees_shared_fs(root, token):
        raise not_visible(root, token, worker_name())


def transient_batch_task(
    study_name: str, runs: list[TransientRun], want_recording: str | bool, shared: tuple[str, str] | None = None
) -> BatchOutput:
    """Several runs in one task (short runs batched by the plan): their rows as one table,
    their events as one table, their recordings by run_id (`rrds`: the bytes).  A failed run
    is its own row; the others go on.  With `shared` = (results root, token) (--shared-fs:
    the worker sees the client's results root), the task first checks that it sees the
    token file, then writes each recording into the run store's staging folder for that token
    itself (atomically, as the client would) and returns `recorded`: run_id -> (sha256, size)
    instead of the bytes, and the token; the client moves them into place and journals them."""
    if shared is not None:
        require_shared_fs(*shared)
    outs = [transient_task(study_name, r, want_recording) for r in runs]
    # rows as an Arrow table, built here: the client journals it as it is (a DataFrame would
    # cost the client a pandas-to-Arrow conversion per task)
    rows, events = pa.Table.from_pylist([o.row for o in outs]), pa.concat_tables([o.events for o in outs])
    rrds = {r.run_id: o.rrd for r, o in zip(runs, outs) if o.rrd is not None}
    if shared is None:
        return BatchOutput(rows, events, rrds)
    store = RunStore(shared[0])
    return BatchOutput(
        rows,
        events,
        recorded={rid: (store.put_recording(rid, data, shared[1]), len(data)) for rid, data in rrds.items()},
        token=shared[1],
    )
