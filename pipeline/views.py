"""A study's tables as views of the run store: exactly the rows of the study's current plan,
with what only the study knows added (the sweep line of each point, the branch it was tracked
on along that line, the line number of each onset, the path of each run's recording)."""

from __future__ import annotations

import numpy as np
import pandas as pd

import squeal

from .plan import Plan
from .store import TABLES, ResultStore


def _order(ids: pd.Series, plan_ids) -> np.ndarray:
    """Position of each id in plan order (first occurrence)."""
    pos = pd.Series(np.arange(len(plan_ids)), index=pd.Index(plan_ids)).groupby(level=0).first()
    return pos.reindex(ids.to_numpy()).to_numpy()


def cea_table(plan: Plan, cea: pd.DataFrame | None) -> pd.DataFrame | None:
    cp = plan.cea
    if cp is None or cea is None or cea.empty:
        return None
    cea = cea.assign(_pos=_order(cea["run_id"], cp.run_id)).sort_values(["_pos", "mode"], kind="stable")
    first = cea["_pos"].to_numpy()[::4].astype(np.int64)  # first plan position of each point
    lam = (cea["real"].to_numpy() + 1j * cea["imag"].to_numpy()).reshape(-1, 4)
    # eigenvalues at every plan position, then the branches tracked along each complete line
    at = np.full((cp.n, 4), np.nan + 0j)
    slot = pd.Series(np.arange(len(first)), index=pd.Index(cea["run_id"].to_numpy()[::4]))
    have = pd.Index(cp.run_id).isin(slot.index)
    at[have] = lam[slot.reindex(cp.run_id[have]).to_numpy()]
    L = cp.line_length
    branch = np.full((cp.n, 4), -1, dtype=np.int8)
    complete = ~np.isnan(at.real).any(axis=1).reshape(-1, L).any(axis=1)
    if complete.any():
        _, br = squeal.track(at.reshape(-1, L, 4)[complete])
        branch.reshape(-1, L, 4)[complete] = br
    out = cea.drop(columns="_pos").reset_index(drop=True)
    out["branch"] = branch[np.repeat(first, 4), np.tile(np.arange(4), len(first))]
    out["line"] = np.repeat(cp.line[first], 4).astype(np.int64)
    return out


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
    tr["point"] = tr["run_id"].map(point).astype(np.int64)
    tr["recording"] = [store.recording_relpath(r) if r in linked else None for r in tr["run_id"]]
    return tr


def events_table(plan: Plan, ev: pd.DataFrame | None) -> pd.DataFrame | None:
    if not plan.runs:
        return None
    from .tasks import empty_events
    if ev is None or ev.empty:
        return empty_events()
    ids = [r.run_id for r in plan.runs]
    ev = ev.assign(_pos=_order(ev["run_id"], ids)).sort_values(["_pos", "index"], kind="stable")
    return ev.drop(columns="_pos").reset_index(drop=True)


def study_tables(plan: Plan, store: ResultStore, link: bool = True) -> dict[str, pd.DataFrame | None]:
    """The study's current tables, read from the run store (journal included).  With `link`,
    recordings/ is made to hold exactly the study's recordings; without, nothing is written."""
    runs = store.runs
    out: dict[str, pd.DataFrame | None] = {t: None for t in TABLES}
    if plan.cea is not None:
        out["cea"] = cea_table(plan, runs.read("cea", ids=pd.unique(plan.cea.run_id)))
        out["onsets"] = onsets_table(plan, runs.read("onsets", ids=list(plan.cea.line_id)))
    if plan.runs:
        ids = list(dict.fromkeys(r.run_id for r in plan.runs))
        # whatever the run store has, even if this study records none
        linked = store.link_recordings(ids) if link else {r for r in ids if store.recording_path(r).exists()}
        out["transient"] = transient_table(plan, runs.read("transient", ids=ids), linked, store)
        out["events"] = events_table(plan, runs.read("events", ids=ids))
    if plan.curve is not None:
        oc = runs.read("onset_curve", ids=[plan.curve.run_id])
        if oc is not None and not oc.empty:
            out["onset_curve"] = oc.sort_values(["curve", "index"], kind="stable").reset_index(drop=True)
    return out


def publish(plan: Plan, store: ResultStore) -> dict[str, pd.DataFrame | None]:
    """Write the study's tables as its current version; returns them."""
    tables = study_tables(plan, store)
    store.publish(tables)
    return tables
