"""Study-level views of the tables: what `pipeline show` prints and what study.rrd plots."""

from __future__ import annotations

import numpy as np
import pandas as pd

from . import recording
from .plan import Plan
from .store import ResultStore
from .views import study_tables


def _points(cea: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """One row per CEA point: the swept keys and the 4 eigenvalues (mode order)."""
    c = cea.sort_values(["run_id", "mode"])
    lam = (c["real"].to_numpy() + 1j * c["imag"].to_numpy()).reshape(-1, 4)
    first = c.iloc[::4]
    out = first[["run_id"] + keys].reset_index(drop=True)
    out["lam"] = list(lam)
    return out


def _cea_line(plan: Plan, cea: pd.DataFrame) -> dict | None:
    """Root loci (Fig. 4, Fig. 5-6 left): along the only swept parameter, or for a grid along
    the first swept parameter that is not the onset axis, at the onset axis value nearest the
    study's base value (mu = 0.5 for paper-cea, as in Fig. 5), other axes at their first value."""
    cp = plan.cea
    if cp is None or cp.line_length < 2 or cea is None or cea.empty:
        return None
    swept = [k for k in plan.study.sweep if k in cp.columns]
    pts = _points(cea, swept)
    if plan.study.sweep_mode == "grid" and len(swept) >= 2:
        along = [k for k in swept if k != cp.axis][0]
        base = plan.study.model[cp.axis]
        vals = np.asarray(plan.study.sweep[cp.axis], float)
        at = vals[np.argmin(np.abs(vals - base))]
        sel = np.isclose(pts[cp.axis], at)
        for k in swept:
            if k not in (along, cp.axis):
                sel &= np.isclose(pts[k], plan.study.sweep[k][0])
        pts = pts[sel]
    else:
        along = cp.axis
    pts = pts.sort_values(along)
    if len(pts) < 2:
        return None
    import squeal
    lam = np.stack(pts["lam"].to_numpy())
    # real parts below the numerical zero of the eigensolver are drawn as 0
    lam = np.where(np.abs(lam.real) <= squeal.UNSTABLE_RTOL * np.abs(lam), 0.0, lam.real) + 1j * lam.imag
    tracked, _ = squeal.track(lam)
    vals = pts[along].to_numpy(float)
    log = bool(np.all(vals > 0) and len(vals) > 2 and np.allclose(np.diff(np.log(vals)), np.diff(np.log(vals))[0], rtol=1e-6))
    title = along if along == cp.axis else f"{along} at {cp.axis} = {at:.4g}"
    return {"axis": title, "values": vals, "tracked": tracked, "log": log}


def _cea_map(plan: Plan, cea: pd.DataFrame) -> dict | None:
    swept = [k for k in plan.study.sweep if plan.cea is not None and k in plan.cea.columns]
    if plan.study.sweep_mode != "grid" or len(swept) < 2 or cea is None or cea.empty:
        return None
    xk = plan.cea.axis
    yk = [k for k in swept if k != xk][0]
    others = [k for k in swept if k not in (xk, yk)]
    # real parts of modes that are not unstable (numerical zeros of an undamped system) count as 0
    cea = cea.assign(_re=np.where(cea["unstable"], cea["real"], np.minimum(cea["real"], 0.0)))
    mr = cea.groupby("run_id").agg(max_real=("_re", "max"), **{k: (k, "first") for k in [xk, yk] + others})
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
    tabs = {t: store.read(t) for t in ("cea", "onsets", "transient", "events")}
    data = recording.study_recording(plan.study.name, cea_line=_cea_line(plan, tabs["cea"]),
                                     cea_map=_cea_map(plan, tabs["cea"]),
                                     transient=_transient_summary(plan, tabs["transient"]))
    store.write_bytes(store.study_recording_path, data)


def swept_columns(study) -> list[str]:
    """The table columns of the study's swept keys (initial offsets are init_* columns)."""
    return [f"init_{k.split('.', 1)[1]}" if k.startswith("initial.") else k for k in study.sweep]


def describe(plan: Plan, store: ResultStore) -> str:
    """What `pipeline show` prints: the study's current tables, from the run store."""
    tabs = study_tables(plan, store, link=False)
    swept = swept_columns(plan.study)
    lines = [f"study {plan.study.name} ({store.dir}): {plan.study.description}".rstrip(": ")]
    if swept:
        lines.append("  swept: " + ", ".join(f"{k} ({len(v)} values)" for k, v in plan.study.sweep.items())
                     + f", {plan.study.sweep_mode}")
    cea = tabs["cea"]
    if cea is not None and not cea.empty:
        pts = cea["run_id"].nunique()
        unst = cea.groupby("run_id")["unstable"].any()
        lines.append(f"  cea.parquet: {pts} points, {len(cea)} rows; unstable at {int(unst.sum())} points "
                     f"({100 * unst.mean():.1f} %); largest real part {cea['real'].max():.4g} 1/s")
        on = tabs["onsets"]
        if on is not None and not on.empty:
            axis = on["axis"].iloc[0]
            fixed = [k for k in swept if k in on.columns and k != axis]
            lines.append(f"  onsets.parquet: {len(on)} critical values along {axis}")
            for _, r in on.head(8).iterrows():
                at = ", ".join(f"{k} = {r[k]:.4g}" for k in fixed)
                lines.append(f"    line {r['line']}{' (' + at + ')' if at else ''}: {axis} = {r['value']:.6g} "
                             f"({r['direction']}, {r['frequency_hz']:.1f} Hz)")
            if len(on) > 8:
                lines.append(f"    ... {len(on) - 8} more")
    tr = tabs["transient"]
    if tr is not None and not tr.empty:
        st = ", ".join(f"{k} {v}" for k, v in tr["status"].value_counts().items())
        mo = ", ".join(f"{k} {v}" for k, v in tr["motion"].value_counts().items())
        lines.append(f"  transient.parquet: {len(tr)} runs ({st}); motion: {mo}")
        cols = ["run_id"] + [c for c in swept if c in tr.columns] + [
            "status", "motion", "n_separations", "stick_fraction", "lyapunov_max", "dominant_frequency_hz"]
        with pd.option_context("display.width", 200, "display.max_columns", 30):
            lines.append("    " + tr[cols].head(12).to_string(index=False).replace("\n", "\n    "))
        if len(tr) > 12:
            lines.append(f"    ... {len(tr) - 12} more")
    ev = tabs["events"]
    if ev is not None and not ev.empty:
        lines.append("  events.parquet: " + ", ".join(f"{k} {v}" for k, v in ev["kind"].value_counts().items()))
    missing = len(plan.todo_runs) + sum(c.stop - c.start for c in plan.todo_chunks)
    if missing:
        lines.append(f"  {len(plan.todo_runs)} runs and {sum(c.stop - c.start for c in plan.todo_chunks)} CEA points "
                     f"of this study are not computed yet: pipeline run {plan.study.name}")
    if len(lines) == 1:
        lines.append("  no results yet: pipeline run " + plan.study.name)
    return "\n".join(lines)
