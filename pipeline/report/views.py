"""A study's tables as views of the run store: exactly the rows of the study's current plan,
with what only the study knows added (the sweep line of each point, the branch it was tracked
on along that line, the line number of each onset, the path of each run's recording)."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

import squeal

from ..compute.plan import Plan
from ..store import TABLES, ResultStore, TableStream
from ..study import sampling


def _order(ids: pd.Series, plan_ids) -> np.ndarray:
    """Position of each id in plan order (first occurrence), NaN where absent: one hash join
    in Arrow (pandas' str Index costs seconds on a million ids)."""
    pos = pc.index_in(_arrow_ids(ids), value_set=_arrow_ids(plan_ids))
    return pos.to_numpy(zero_copy_only=False).astype(float)


def _arrow_ids(ids) -> pa.Array:
    a = pa.array(ids, type=pa.string()) if not isinstance(ids, (pa.Array, pa.ChunkedArray)) else ids
    return a.combine_chunks() if isinstance(a, pa.ChunkedArray) else a


def cea_table(
    plan: Plan, cea: pd.DataFrame | pa.Table | Callable | None, arrow: bool = False
) -> pd.DataFrame | pa.Table | None:
    """The study's cea.parquet: its points' rows in plan order with their line and tracked
    branch.  `cea` as the run store reads it: an Arrow table (put in plan order column by
    column, each source column let go once taken, so that a big map is held about once) or a
    DataFrame, or a function that reads it.  With `arrow` (and an Arrow `cea`), the result is an Arrow table: written as it
    is, without a pandas copy."""
    cp = plan.cea
    if callable(cea):  # the read itself: no caller's reference keeps the source table alive
        cea = cea() if cp is not None else None
    if cp is None or cea is None or len(cea) == 0:
        return None
    plan_ids = _arrow_ids(cp.run_id)
    pos = _order(cea["run_id"], plan_ids)
    # rows in plan order, then by mode (every position of a point is a distinct integer)
    mode = cea["mode"].to_numpy() if isinstance(cea, pa.Table) else cea["mode"].to_numpy(np.int64)
    key = pos * 4 + (mode.astype(np.int64) - 1)
    del mode
    order = np.argsort(key, kind="stable")
    del key
    if isinstance(cea, pa.Table):
        names = cea.column_names
        meta = {k: v for k, v in (cea.schema.metadata or {}).items() if k != b"pandas"}  # no stale index
        cols = cea.columns
        del cea
        taken = []
        for i in range(len(cols)):  # one column at a time: the source column is freed once taken
            taken.append(cols[i].take(order).combine_chunks())
            cols[i] = None
        del cols
        cea = pa.Table.from_arrays(taken, names=names).replace_schema_metadata(meta or None)
        del taken
        real, imag = cea["real"].to_numpy(), cea["imag"].to_numpy()
        run_id = cea["run_id"].take(pa.array(np.arange(0, cea.num_rows, 4)))  # one id a point
    else:
        cea = cea.take(order).reset_index(drop=True)
        real, imag, run_id = (
            cea["real"].to_numpy(),
            cea["imag"].to_numpy(),
            pa.array(cea["run_id"].iloc[::4], type=pa.string()),
        )
    first = pos[order][::4].astype(np.int64)  # first plan position of each point
    del order, pos
    lam = (real + 1j * imag).reshape(-1, 4)
    del real, imag
    # eigenvalues at every plan position, then the branches tracked along each complete line
    extra = _branch_and_line(plan, lam, first, run_id)
    del lam, run_id
    if isinstance(cea, pa.Table):
        for c, v in extra.items():
            cea = (
                cea.append_column(c, pa.array(v))
                if c not in cea.column_names
                else cea.set_column(cea.column_names.index(c), c, pa.array(v))
            )
        return cea if arrow else to_pandas_once(cea)
    out = cea.reset_index(drop=True)
    for c, v in extra.items():
        out[c] = v
    return out


def _branch_and_line(plan: Plan, lam: np.ndarray, first: np.ndarray, run_id: pa.Array) -> dict[str, np.ndarray]:
    """The columns cea_table adds to rows in plan order (4 a point): `lam` the points'
    eigenvalues (n, 4), `first` their first plan positions, `run_id` their ids."""
    cp = plan.cea
    plan_ids = _arrow_ids(cp.run_id)
    # every plan position the first of its own point, in order: the rows are the plan's points
    every = len(first) == cp.n and np.array_equal(first, np.arange(cp.n))
    if every:  # no id to look up, nothing to place
        at = lam
    else:
        at = np.full((cp.n, 4), np.nan + 0j)
        slot = pc.index_in(plan_ids, value_set=_arrow_ids(run_id).cast(pa.string()))
        have = slot.is_valid().to_numpy(zero_copy_only=False)
        at[have] = lam[slot.drop_null().to_numpy()]
    L = cp.line_length
    branch = np.full((cp.n, 4), -1, dtype=np.int8)
    complete = ~np.isnan(at.real).any(axis=1).reshape(-1, L).any(axis=1)
    if complete.all():  # no copy of the complete lines' eigenvalues
        branch.reshape(-1, L, 4)[:] = squeal.track(at.reshape(-1, L, 4))[1]
    elif complete.any():
        _, br = squeal.track(at.reshape(-1, L, 4)[complete])
        branch.reshape(-1, L, 4)[complete] = br
    del at
    extra = {
        "branch": branch.reshape(-1) if every else branch[np.repeat(first, 4), np.tile(np.arange(4), len(first))],
        "line": np.repeat(cp.line if every else cp.line[first], 4).astype(np.int64, copy=False),
    }
    if cp.sample is not None:  # a sampled study: the sweep point and sample of each point
        extra["point"] = np.repeat(cp.point[first], 4).astype(np.int64)
        extra["sample"] = np.repeat(cp.sample[first], 4).astype(np.int64)
    return extra


def cea_stream(plan: Plan, store: ResultStore) -> TableStream | None:
    """cea_table's rows, in the same order, as a TableStream that reads the run store's table
    one row group at a time: for a run store whose row groups each hold runs of plan order
    that do not interleave with another group's (the journal parts of a map, one group each,
    in whatever order the tasks finished).  The columns needed to order the rows and track the
    branches (run_id, mode, real, imag) are read first, group by group; the rows are then
    read again, group by group, in plan order.  None where that does not hold (cea rows
    still in the journal, this study's or, in a shared run store, another's; groups that
    interleave; a sampled study: then cea_table, which holds the whole table)."""
    cp = plan.cea
    if cp is None or plan.study.sample:
        return None
    # run_id as the dictionary Parquet stores it (4 rows a point repeat one id): its indices
    # and one string a point in memory, not 4e6 strings for a 1e6-point map
    f = store.runs.merged_file("cea", read_dictionary=["run_id"])
    if f is None or f.metadata.num_rows == 0:
        return None
    schema = f.metadata.schema.to_arrow_schema()  # the file's own types (run_id not as read)
    if not {"run_id", "mode", "real", "imag"} <= set(schema.names) or {"branch", "line"} & set(schema.names):
        return None
    plan_ids = _arrow_ids(cp.run_id)
    groups, keys, reals, imags = _ordered_groups(f, schema, plan_ids)
    if not groups:
        return None
    by = sorted(range(len(groups)), key=lambda j: groups[j][3])
    if any(groups[a][4] >= groups[b][3] for a, b in zip(by, by[1:])):  # two groups interleave
        return None
    groups = [groups[j] for j in by]
    n = sum(len(k) for k in keys)
    if n % 4:
        return None
    # the groups' keys and eigenvalues in plan order, one group at a time into one array each
    # (the values as a concatenation would give them, without its temporaries)
    key, lam, at = np.empty(n, np.int64), np.empty(n, np.complex128), 0
    for j in by:
        m = len(keys[j])
        key[at : at + m] = keys[j]
        lam[at : at + m] = reals[j] + 1j * imags[j]
        keys[j] = reals[j] = imags[j] = None
        at += m
    del keys, reals, imags
    lam = lam.reshape(-1, 4)
    first = key[::4] // 4  # first plan position of each point
    del key
    extra = _branch_and_line(plan, lam, first, plan_ids.take(pa.array(first)))
    del lam, first
    meta = {k: v for k, v in (schema.metadata or {}).items() if k != b"pandas"}  # no stale index
    out_schema = pa.schema(
        [*schema, *(pa.field(c, pa.from_numpy_dtype(v.dtype)) for c, v in extra.items())], metadata=meta or None
    )
    id_type = schema.field("run_id").type

    def pieces():
        off = 0
        for c in kept:
            kept[c].clear()
        for i, valid, order, _, _ in groups:
            t = f.read_row_group(i)
            t = t.set_column(t.schema.get_field_index("run_id"), "run_id", _plain(t["run_id"], id_type))
            if valid is not None:
                t = t.filter(pa.array(valid))
            if order is not None:
                t = t.take(pa.array(order))
            n = t.num_rows
            for c, v in extra.items():
                t = t.append_column(c, pa.array(v[off : off + n]))
            off += n
            for c in kept:
                kept[c].extend(t[c].chunks)
            yield t.replace_schema_metadata(out_schema.metadata)

    # the figures' columns, kept as they are written (only those columns' buffers stay)
    kept = {c: [] for c in dict.fromkeys((*FIGURE_CEA_COLUMNS, *plan.study.sweep)) if c in out_schema.names}
    stream = TableStream(out_schema, len(extra["line"]), pieces)
    stream.kept = lambda: pa.table({c: pa.chunked_array(v, type=out_schema.field(c).type) for c, v in kept.items()})
    return stream


def _plain(col: pa.ChunkedArray, type_: pa.DataType) -> pa.ChunkedArray:
    """A column read as a dictionary, decoded to `type_` (its values as the file holds them)."""
    return col.cast(type_) if pa.types.is_dictionary(col.type) else col


def _ordered_groups(f, schema: pa.Schema, plan_ids: pa.Array) -> tuple[list, list, list, list]:
    """For each row group of the run store's cea file `f` that holds rows of the plan: (its
    index, the mask of its plan rows or None for all, their order by plan position or None
    if sorted, its first and last key), and each such group's keys (plan position * 4 +
    mode - 1), real and imaginary parts, in that order.  `f` reads run_id as a dictionary
    (or not: then each group's ids are encoded here)."""
    groups = []  # (row group, rows of the plan or None for all, their order or None if sorted, min key, max key)
    keys, reals, imags = [], [], []
    cols = [f.read_row_group(i, columns=["run_id", "mode", "real", "imag"]) for i in range(f.metadata.num_row_groups)]
    id_type = schema.field("run_id").type
    ids = []
    for c in cols:
        col = c["run_id"]
        one = pa.types.is_dictionary(col.type) and col.num_chunks == 1
        ids.append(col.chunk(0) if one else _plain(col, id_type).combine_chunks().dictionary_encode())
    # one hash join for all the groups' distinct ids (the plan's ids hashed once, not once a group)
    dict_pos = pc.index_in(
        pa.chunked_array([a.dictionary.cast(id_type) for a in ids], type=id_type),
        value_set=plan_ids.cast(id_type),
    )
    dict_pos = dict_pos.fill_null(-1).to_numpy().astype(np.int64)  # -1: not in the plan
    at = 0
    for i in range(len(cols)):
        g, cols[i] = cols[i], None
        a, ids[i] = ids[i], None
        pos = dict_pos[at : at + len(a.dictionary)][a.indices.fill_null(0).to_numpy()]
        if a.null_count:  # no id: not a row of the plan
            pos[a.is_null().to_numpy(zero_copy_only=False)] = -1
        at += len(a.dictionary)
        del a
        valid = pos >= 0
        if not valid.any():
            continue
        key = np.where(valid, pos, 0) * 4 + (g["mode"].to_numpy().astype(np.int64) - 1)
        real, imag = g["real"].to_numpy(), g["imag"].to_numpy()
        del g, pos
        if valid.all():
            valid = None
        else:
            key, real, imag = key[valid], real[valid], imag[valid]
        order = None
        if len(key) > 1 and not (np.diff(key) > 0).all():
            order = np.argsort(key, kind="stable")
            key, real, imag = key[order], real[order], imag[order]
        groups.append((i, valid, order, key[0], key[-1]))
        keys.append(key)
        reals.append(real)
        imags.append(imag)
    del dict_pos, cols, ids
    return groups, keys, reals, imags


def to_pandas_once(t: pa.Table) -> pd.DataFrame:
    """An Arrow table as a DataFrame, its buffers released column by column as they are
    converted (the table must not be used again)."""
    return t.to_pandas(split_blocks=True, self_destruct=True)


def onsets_table(plan: Plan, onsets: pd.DataFrame | None) -> pd.DataFrame | None:
    cp = plan.cea
    if cp is None or onsets is None or onsets.empty:
        return None
    line_of = pd.Series(np.arange(len(cp.line_id)), index=pd.Index(cp.line_id)).groupby(level=0).first()
    out = onsets.assign(line=line_of.reindex(onsets["line_id"].to_numpy()).to_numpy().astype(np.int64))
    cols = ["line_id", "line"] + [c for c in out.columns if c not in ("line_id", "line")]
    return out[cols].sort_values(["line", "value"], kind="stable").reset_index(drop=True)


def transient_table(plan: Plan, tr: pd.DataFrame | None, linked: set[str], store: ResultStore) -> pd.DataFrame | None:
    if not plan.runs or tr is None or tr.empty:
        return None
    ids = [r.run_id for r in plan.runs]
    tr = tr.assign(_pos=_order(tr["run_id"], ids)).sort_values("_pos", kind="stable")
    point = {r.run_id: r.point for r in reversed(plan.runs)}
    tr = tr.drop(columns="_pos").reset_index(drop=True)
    # rows computed before stop existed: every such run went to t_end unless it failed
    tr["stop"] = tr["stop"].fillna("none") if "stop" in tr else "none"
    ts = tr["t_stop_s"] if "t_stop_s" in tr else pd.Series(np.nan, index=tr.index)
    tr["t_stop_s"] = ts.where(ts.notna() | (tr["status"] != "ok"), tr["t_end"]).astype(float)
    tr["point"] = tr["run_id"].map(point).astype(np.int64)
    if plan.study.sample:
        sample = {r.run_id: r.sample for r in reversed(plan.runs)}
        tr["sample"] = tr["run_id"].map(sample).astype(np.int64)
    tr["recording"] = [store.recording_relpath(r) if r in linked else None for r in tr["run_id"]]
    return tr


def events_table(plan: Plan, ev: pd.DataFrame | None) -> pd.DataFrame | None:
    if not plan.runs:
        return None
    from ..compute.tasks import empty_events

    if ev is None or ev.empty:
        return empty_events()
    ids = [r.run_id for r in plan.runs]
    ev = ev.assign(_pos=_order(ev["run_id"], ids)).sort_values(["_pos", "index"], kind="stable")
    return ev.drop(columns="_pos").reset_index(drop=True)


# ---------------------------------------------------------------------------------------
# Sampled studies: probabilities over the samples of each sweep point
# ---------------------------------------------------------------------------------------
MOTIONS = squeal.MOTIONS  # every class a run can have: each is an outcome, counted 0 where absent
TRANSIENT_OUTCOMES = ("separation", "stick", "cea_unstable") + tuple(f"motion:{m}" for m in MOTIONS)


def _column(key: str) -> str:
    """The table column of a swept key (initial.x2 -> init_x2, as in transient.parquet)."""
    return "init_" + key.split(".", 1)[1] if key.startswith("initial.") else key


def _point_columns(study, keys: list[str], n_points: int) -> dict[str, list]:
    """The swept values of each point, as columns (keys in sweep order: grid with the first
    key varying slowest, or zipped)."""
    if not keys:
        return {}
    if study.sweep_mode == "zip":
        tuples = list(zip(*[study.sweep[k] for k in keys]))
    else:
        tuples = list(itertools.product(*[study.sweep[k] for k in keys]))
    assert len(tuples) == n_points
    return {_column(k): [t[j] for t in tuples] for j, k in enumerate(keys)}


def _proportions(points: np.ndarray, outcome: str, hit: np.ndarray, defined: np.ndarray, n_points: int) -> pd.DataFrame:
    count = np.bincount(points[defined & hit], minlength=n_points)
    n = np.bincount(points[defined], minlength=n_points)
    lo, hi = sampling.wilson(count, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        prob = np.where(n > 0, count / np.maximum(n, 1), np.nan)
    return pd.DataFrame(
        {
            "point": np.arange(n_points, dtype=np.int64),
            "outcome": outcome,
            "count": count.astype(np.int64),
            "n": n.astype(np.int64),
            "probability": prob,
            "ci_low": lo,
            "ci_high": hi,
        }
    )


def _with_points(study, frames: list[pd.DataFrame], keys: list[str], n_points: int) -> pd.DataFrame:
    df = pd.concat(frames, ignore_index=True)
    df = df.sort_values("point", kind="stable").reset_index(drop=True)
    cols = _point_columns(study, keys, n_points)
    front = pd.DataFrame(
        {
            c: np.asarray(v, dtype=object if isinstance(v[0], str) else None)[df["point"].to_numpy()]
            for c, v in cols.items()
        }
    )
    return pd.concat([front, df], axis=1)


def transient_outcomes(plan: Plan, tr: pd.DataFrame) -> list[pd.DataFrame]:
    """The transient outcomes of each sweep point over its samples (a run counts where the
    outcome is defined: a finite separation/stick fraction or CEA; every run has a motion, but
    `motion:chaotic` counts only the runs whose Lyapunov exponent was asked for)."""
    from ..study.schema import n_points

    P = n_points(plan.study)
    by_id = tr.drop_duplicates("run_id").set_index("run_id")
    runs = [r for r in plan.runs if r.sample < _independent(plan.study)]
    ids = [r.run_id for r in runs]
    have = pd.Index(ids).isin(by_id.index)
    points = np.array([r.point for r in runs], dtype=np.int64)[have]
    rows = by_id.reindex(np.asarray(ids, dtype=object)[have])
    sep, stick = rows["separation_fraction"].to_numpy(float), rows["stick_fraction"].to_numpy(float)
    re_, f = rows["cea_max_real"].to_numpy(float), rows["cea_frequency_hz"].to_numpy(float)
    unstable = re_ > squeal.UNSTABLE_RTOL * np.hypot(re_, 2 * np.pi * f)
    motion = rows["motion"].to_numpy(object)
    every = np.ones(len(points), bool)
    out = [
        _proportions(points, "separation", sep > 0, np.isfinite(sep), P),
        _proportions(points, "stick", stick > 0, np.isfinite(stick), P),
        _proportions(points, "cea_unstable", unstable, np.isfinite(re_) & np.isfinite(f), P),
    ]
    # chaos is not measured without the Lyapunov exponent (lyapunov = false): n = 0 there
    measured = rows["lyapunov_status"].to_numpy(object) != "off" if "lyapunov_status" in rows.columns else every
    out += [_proportions(points, f"motion:{m}", motion == m, measured if m == "chaotic" else every, P) for m in MOTIONS]
    return out


def _cea_max_real(plan: Plan, cea: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points, samples, max_real) of every CEA point of the plan that has its eigenvalues."""
    cp = plan.cea
    mx = cea.groupby("run_id", sort=False)["real"].max()
    unst = cea.groupby("run_id", sort=False)["unstable"].any()
    have = pd.Index(cp.run_id).isin(mx.index) & (cp.sample < _independent(plan.study))
    ids = cp.run_id[have]
    return cp.point[have], mx.reindex(ids).to_numpy(float), unst.reindex(ids).to_numpy(bool)


def _independent(study) -> int:
    """The samples that are independent draws: all of them, or the A and B blocks (2 n) of a
    Saltelli design (its mixed matrices reuse their columns)."""
    sm = study.sample
    return 2 * sm["n"] if sm["method"] == "saltelli" else study.n_samples


SENSITIVITY_OUTPUTS = {
    "transient": ("rms_x1", "rms_x2", "rms_x3", "rms_theta", "separation_fraction"),
    "cea": ("max_real",),
}
N_BOOTSTRAP = 500


def sensitivity_table(plan: Plan, tr: pd.DataFrame | None, cea: pd.DataFrame | None) -> pd.DataFrame | None:
    """A row per (sweep point, sampled parameter, output) of a Saltelli study: first-order
    and total Sobol' indices with 95 % bootstrap intervals (pipeline/study/sampling.py), from the
    outputs of its n (d + 2) runs a point; a point with a missing or non-finite output gets
    NaN indices for it."""
    study = plan.study
    sm = study.sample
    if not sm or sm["method"] != "saltelli":
        return None
    from ..study.schema import model_keys, n_points

    keys = sorted(sm["dists"])
    d, n, N = len(keys), sm["n"], study.n_samples
    design = sampling.SaltelliDesign(np.zeros((n, d)), np.zeros((n, d)), np.zeros((d, n, d)))  # for split()
    frames = []

    def rows_for(values: np.ndarray, output: str, point: int) -> list[dict]:
        out = []
        if np.isfinite(values).all():
            res = sampling.sobol_indices(*design.split(values), n_bootstrap=N_BOOTSTRAP, seed=0)
        for j, k in enumerate(keys):
            r = {"point": point, "parameter": _column(k), "output": output, "n": n}
            for f in ("first_order", "first_order_low", "first_order_high", "total", "total_low", "total_high"):
                r[f] = float(getattr(res, f)[j]) if np.isfinite(values).all() else np.nan
            out.append(r)
        return out

    if plan.runs and tr is not None and not tr.empty:
        P = n_points(study)
        by_id = tr.drop_duplicates("run_id").set_index("run_id")
        rows = []
        for o in SENSITIVITY_OUTPUTS["transient"]:
            vals = np.full((P, N), np.nan)
            col = by_id[o] if o in by_id else None
            for r in plan.runs:
                if col is not None and r.run_id in col.index:
                    vals[r.point, r.sample] = col[r.run_id]
            for p in range(P):
                rows += rows_for(vals[p], o, p)
        frames.append(_with_points(study, [pd.DataFrame(rows)], list(study.sweep), P))
    if plan.cea is not None and cea is not None and not cea.empty:
        cp = plan.cea
        P = int(cp.point.max()) + 1
        mx = cea.groupby("run_id", sort=False)["real"].max()
        vals = np.full((P, N), np.nan)
        have = pd.Index(cp.run_id).isin(mx.index)
        vals[cp.point[have], cp.sample[have]] = mx.reindex(cp.run_id[have]).to_numpy(float)
        rows = []
        for p in range(P):
            rows += rows_for(vals[p], "max_real", p)
        mk = [k for k in study.sweep if k in model_keys(study.friction)]
        frames.append(_with_points(study, [pd.DataFrame(rows)], mk, P))
    if not frames:
        return None
    out = pd.concat(frames, ignore_index=True)
    return out.astype({"point": np.int64, "n": np.int64})


def probability_table(plan: Plan, tr: pd.DataFrame | None, cea: pd.DataFrame | None) -> pd.DataFrame | None:
    """A row per (sweep point, outcome) of a sampled study: count, n, probability and its
    95 % Wilson interval.  Transient outcomes over the swept keys; `unstable` (CEA) over the
    swept model parameters."""
    study = plan.study
    if not study.sample:
        return None
    from ..study.schema import model_keys, n_points

    frames = []
    if plan.runs and tr is not None and not tr.empty:
        frames.append(_with_points(study, transient_outcomes(plan, tr), list(study.sweep), n_points(study)))
    if plan.cea is not None and cea is not None and not cea.empty:
        mk = [k for k in study.sweep if k in model_keys(study.friction)]
        P = int(plan.cea.point.max()) + 1
        points, _, unstable = _cea_max_real(plan, cea)
        frames.append(
            _with_points(study, [_proportions(points, "unstable", unstable, np.ones(len(points), bool), P)], mk, P)
        )
    if not frames:
        return None
    return pd.concat(frames, ignore_index=True)


STAT_QUANTILES = (0.05, 0.5, 0.95)


def cea_statistics_table(plan: Plan, cea: pd.DataFrame | None) -> pd.DataFrame | None:
    """A row per sweep point (over the swept model parameters) of a sampled CEA: the
    distribution of the largest real part over the samples (mean and 5/50/95 % quantiles)."""
    study = plan.study
    if not study.sample or plan.cea is None or cea is None or cea.empty:
        return None
    from ..study.schema import model_keys

    points, mx, _ = _cea_max_real(plan, cea)
    P = int(plan.cea.point.max()) + 1
    rows = []
    for p in range(P):
        v = mx[points == p]
        q = np.quantile(v, STAT_QUANTILES) if len(v) else np.full(3, np.nan)
        rows.append(
            {
                "point": p,
                "n": len(v),
                "max_real_mean": float(v.mean()) if len(v) else np.nan,
                "max_real_q05": q[0],
                "max_real_q50": q[1],
                "max_real_q95": q[2],
            }
        )
    df = pd.DataFrame(rows).astype({"point": np.int64, "n": np.int64})
    mk = [k for k in study.sweep if k in model_keys(study.friction)]
    cols = _point_columns(study, mk, P)
    return pd.concat([pd.DataFrame(cols), df], axis=1)


def study_tables(
    plan: Plan, store: ResultStore, link: bool = True, arrow: bool = False
) -> dict[str, pd.DataFrame | pa.Table | None]:
    """The study's current tables, read from the run store (journal included).  With `link`,
    recordings/ is made to hold exactly the study's recordings; without, nothing in the
    study's folder is written (the same recordings are counted).  With `arrow`, the cea table
    of a study without samples may be an Arrow table or a TableStream (for writing it as it
    is)."""
    runs = store.runs
    out: dict[str, pd.DataFrame | None] = {t: None for t in TABLES}
    if plan.cea is not None:
        out["cea"] = cea_stream(plan, store) if arrow else None  # a big map: never held whole
        if out["cea"] is None:
            out["cea"] = cea_table(
                plan,
                lambda: runs.read("cea", ids=pd.unique(plan.cea.run_id), arrow=True),
                arrow=arrow and not plan.study.sample,
            )  # the sampled tables need pandas
        out["onsets"] = onsets_table(plan, runs.read("onsets", ids=list(plan.cea.line_id)))
    if plan.runs:
        ids = list(dict.fromkeys(r.run_id for r in plan.runs))
        # whatever the run store has, even if this study records none
        cap = plan.study.output["max_recordings"]
        linked = store.link_recordings(ids, cap) if link else store.study_recordings(ids, cap)
        if link and linked:  # their layout, once beside them (the recordings hold none)
            from .recording import write_blueprint_file

            write_blueprint_file(store.recordings_dir)
        out["transient"] = transient_table(plan, runs.read("transient", ids=ids), linked, store)
        out["events"] = events_table(plan, runs.read("events", ids=ids))
    from ..analyses import whole_study

    for a, spec in whole_study().items():
        if a in plan.whole:
            t = runs.read(a, ids=[plan.whole[a].run_id])
            if t is not None and not t.empty:
                out[a] = t.sort_values(list(spec.order), kind="stable").reset_index(drop=True)
    if plan.study.sample:
        out["probability"] = probability_table(plan, out["transient"], out["cea"])
        out["cea_statistics"] = cea_statistics_table(plan, out["cea"])
        out["sensitivity"] = sensitivity_table(plan, out["transient"], out["cea"])
    return out


# the columns of cea.parquet that the figures read (pipeline/report/figures.py), besides the swept keys
FIGURE_CEA_COLUMNS = ("mode", "real", "imag", "unstable", "line", "branch")


def figure_frame(t: pa.Table) -> pd.DataFrame:
    """The figures' columns of a big map's cea table (kept as it was written) as a DataFrame."""
    return to_pandas_once(t)


def release_freed_memory() -> None:
    """Hand back to the system the pages the C heap holds free (glibc's `malloc_trim`; nothing
    where there is no glibc).  After a 1e6-point map's compute phase and journal merge the
    client's heap held ~150 MB free in pieces among live blocks (the tasks' results and the
    merged row groups, freed), which the study's tables, built next, did not reuse: its peak
    came on top of them."""
    global _TRIM
    if _TRIM is None:
        import ctypes
        import ctypes.util

        try:
            _TRIM = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
        except (OSError, AttributeError):
            _TRIM = False
    if _TRIM:
        _TRIM(0)


_TRIM = None  # glibc's malloc_trim, once looked up (False: none)


def publish(plan: Plan, store: ResultStore) -> dict:
    """Write the study's tables as its current version; returns them (the cea table as Arrow,
    or for a big map the TableStream it was written from piece by piece)."""
    release_freed_memory()  # what the compute phase and the journal's merge freed
    tables = study_tables(plan, store, arrow=True)
    store.publish(tables)
    return tables


def figure_tables(tables: dict) -> dict[str, pd.DataFrame | None]:
    """The tables `publish` returned, with the cea table as a DataFrame for the figures: of a
    big map's, never held whole, only the columns the figures read (kept as the pieces were
    written)."""
    tables = dict(tables)
    if isinstance(tables["cea"], TableStream):
        tables["cea"] = figure_frame(tables["cea"].kept())
    elif isinstance(tables["cea"], pa.Table):  # written from Arrow; the figures read pandas
        tables["cea"] = to_pandas_once(tables["cea"])
    return tables
