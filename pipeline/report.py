"""Study-level views of the tables: what `pipeline show` prints and what study.rrd plots."""

from __future__ import annotations

import numpy as np
import pandas as pd

from . import recording
from .plan import Plan
from .store import ResultStore


def study_tables(plan: Plan, store: ResultStore) -> dict[str, pd.DataFrame | None]:
    """The tables restricted to this study's current runs (a study folder may also hold rows
    of earlier versions of the study, kept as cache)."""
    out = {}
    cea = store.read("cea")
    if cea is not None and plan.cea is not None:
        cea = cea[cea["run_id"].isin(set(plan.cea.run_id))]
    out["cea"] = cea
    onsets = store.read("onsets")
    if onsets is not None and cea is not None:
        onsets = onsets[onsets["line"].isin(set(cea["line"].unique()))] if "line" in onsets else onsets
    out["onsets"] = onsets
    ids = {r.run_id for r in plan.runs}
    tr = store.read("transient")
    out["transient"] = tr[tr["run_id"].isin(ids)] if tr is not None else None
    ev = store.read("events")
    out["events"] = ev[ev["run_id"].isin(ids)] if ev is not None else None
    return out


def _cea_line(plan: Plan, cea: pd.DataFrame) -> dict | None:
    cp = plan.cea
    if cp is None or cp.line_length < 2 or cea is None or cea.empty:
        return None
    first = cp.run_id[: cp.line_length]
    sub = cea[cea["run_id"].isin(set(first))]
    if sub.empty:
        return None
    order = {r: i for i, r in enumerate(first)}
    sub = sub.assign(_i=sub["run_id"].map(order)).sort_values(["_i", "mode"])
    n = sub["_i"].nunique()
    tracked = np.full((n, 4), np.nan + 0j)
    idx = sub["_i"].to_numpy()
    rank = {v: k for k, v in enumerate(sorted(set(idx)))}
    ii = np.array([rank[v] for v in idx])
    tracked[ii, sub["branch"].to_numpy().astype(int)] = sub["real"].to_numpy() + 1j * sub["imag"].to_numpy()
    x = sub.drop_duplicates("_i")[cp.axis].to_numpy()
    vals = np.asarray(x, float)
    log = bool(np.all(vals > 0) and len(vals) > 2 and np.allclose(np.diff(np.log(vals)), np.diff(np.log(vals))[0], rtol=1e-6))
    return {"axis": cp.axis, "values": vals, "tracked": tracked, "log": log}


def _cea_map(plan: Plan, cea: pd.DataFrame) -> dict | None:
    swept = [k for k in plan.study.sweep if plan.cea is not None and k in plan.cea.columns]
    if plan.study.sweep_mode != "grid" or len(swept) < 2 or cea is None or cea.empty:
        return None
    xk = plan.cea.axis
    yk = [k for k in swept if k != xk][0]
    others = [k for k in swept if k not in (xk, yk)]
    mr = cea.groupby("run_id").agg(max_real=("real", "max"), **{k: (k, "first") for k in [xk, yk] + others})
    for k in others:  # a 2D slice at the first value of the other axes
        mr = mr[np.isclose(mr[k], plan.study.sweep[k][0])]
    grid = mr.pivot_table(index=yk, columns=xk, values="max_real")
    return {"x_name": xk, "x": grid.columns.to_numpy(float), "y_name": yk, "y": grid.index.to_numpy(float),
            "max_real": grid.to_numpy()}


def _transient_summary(plan: Plan, tr: pd.DataFrame) -> dict | None:
    if tr is None or tr.empty or not plan.study.sweep:
        return None
    axis = next(iter(plan.study.sweep))
    col = axis if axis in tr.columns else (f"init_{axis.split('.', 1)[1]}" if axis.startswith("initial.") else None)
    if col is None or col not in tr.columns or not np.issubdtype(tr[col].dtype, np.number):
        return None
    t = tr.sort_values(col)
    metrics = {m: t[m].to_numpy(float) for m in ("lyapunov_max", "stick_fraction", "separation_fraction",
                                                   "dominant_frequency_hz", "rms_x1") if m in t}
    pc = [(float(v), np.asarray(m, float)) for v, m in zip(t[col], t["poincare_x1"]) if m is not None and len(m)]
    return {"axis": axis, "values": t[col].to_numpy(float), "metrics": metrics, "poincare": pc}


def write_study_recording(plan: Plan, store: ResultStore) -> None:
    tabs = study_tables(plan, store)
    data = recording.study_recording(plan.study.name, cea_line=_cea_line(plan, tabs["cea"]),
                                     cea_map=_cea_map(plan, tabs["cea"]),
                                     transient=_transient_summary(plan, tabs["transient"]))
    store.write_bytes(store.study_recording_path, data)


def describe(plan: Plan, store: ResultStore) -> str:
    tabs = study_tables(plan, store)
    lines = [f"study {plan.study.name} ({store.dir})"]
    cea = tabs["cea"]
    if cea is not None and not cea.empty:
        pts = cea["run_id"].nunique()
        unst = cea.groupby("run_id")["unstable"].any()
        lines.append(f"  cea.parquet: {pts} points, {len(cea)} rows; unstable at {int(unst.sum())} points "
                     f"({100 * unst.mean():.1f} %); largest real part {cea['real'].max():.4g} 1/s")
        on = tabs["onsets"]
        if on is not None and not on.empty:
            lines.append(f"  onsets.parquet: {len(on)} critical values along {on['axis'].iloc[0]}")
            for _, r in on.head(8).iterrows():
                lines.append(f"    {r['axis']} = {r['value']:.6g} ({r['direction']}, {r['frequency_hz']:.1f} Hz)")
            if len(on) > 8:
                lines.append(f"    ... {len(on) - 8} more")
    tr = tabs["transient"]
    if tr is not None and not tr.empty:
        st = ", ".join(f"{k} {v}" for k, v in tr["status"].value_counts().items())
        mo = ", ".join(f"{k} {v}" for k, v in tr["motion"].value_counts().items())
        lines.append(f"  transient.parquet: {len(tr)} runs ({st}); motion: {mo}")
        cols = ["run_id", "motion", "n_separations", "stick_fraction", "lyapunov_max", "dominant_frequency_hz"]
        with pd.option_context("display.width", 160, "display.max_columns", 20):
            lines.append("    " + tr[cols].head(10).to_string(index=False).replace("\n", "\n    "))
    ev = tabs["events"]
    if ev is not None and not ev.empty:
        lines.append("  events.parquet: " + ", ".join(f"{k} {v}" for k, v in ev["kind"].value_counts().items()))
    if len(lines) == 1:
        lines.append("  no results yet: pipeline run " + plan.study.source)
    return "\n".join(lines)
