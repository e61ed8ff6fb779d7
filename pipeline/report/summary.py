"""Study-level views of the tables: what `pipeline show` prints, the study's figures and
study.rrd, which shows them."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from ..compute.plan import Plan
from ..store import TABLES, ResultStore
from ..store.runs import TableStream
from ..study.schema import Study
from .views import study_tables


def published_tables(store: ResultStore) -> dict[str, pd.DataFrame | None]:
    """The study's tables as last published in results/<study>/ (what a reader opens)."""
    return {t: store.read(t) for t in TABLES}


def write_study_figures(
    study: Study, store: ResultStore, tables: dict[str, pd.DataFrame | None] | None = None
) -> list[Path]:
    """The study's figures (pipeline/report/figures.py) as PNG and SVG in results/<study>/figures/,
    drawn from `tables` (those just published) or the published tables in the folder."""
    from . import figures  # matplotlib is loaded only when figures are drawn

    return figures.write_figures(study, tables if tables is not None else published_tables(store), store.figures_dir)


def write_study_figures_or_warn(study: Study, store: ResultStore, tables) -> list[Path]:
    """The study's figures from the tables just published; a figure that cannot be drawn
    costs a warning, not the results.  One that cannot be written (disk full, ...) is an
    environment failure: the OSError, naming the file, ends the run (exit 3)."""
    try:
        return write_study_figures(study, store, tables)
    except OSError:
        raise
    except Exception as e:
        print(
            f"warning: {study.name}: figures not drawn ({type(e).__name__}: {e}); "
            f"retry with: pipeline plot {study.name}",
            file=sys.stderr,
        )
        return []


def write_study_recording(study: Study, store: ResultStore, figures: list[Path] | None = None) -> None:
    """study.rrd: the study's PNG figures as images (those just written, or those in the
    figures folder)."""
    from . import recording  # here: rerun, which `pipeline show` does not need
    from .figures import NAMES

    pngs = [
        p for p in (figures if figures is not None else sorted(store.figures_dir.glob("*.png"))) if p.suffix == ".png"
    ]
    order = {n: i for i, n in enumerate(NAMES)}
    pngs.sort(key=lambda p: order.get(p.stem, len(order)))
    data = recording.study_recording(
        study.name,
        {p.stem: p.read_bytes() for p in pngs},
        study.description,
        probability_curves(study, store.read("probability")),
    )
    store.write_bytes(store.study_recording_path, data)


def probability_curves(study: Study, pr: pd.DataFrame | None):
    """(swept key, outcome -> {x, probability, ci_low, ci_high, count, n}, log x) from
    probability.parquet along the first swept key that varies (the other swept keys at
    their first value), or None (not sampled, or nothing swept)."""
    if pr is None or pr.empty or not study.sample:
        return None
    cols = [c for c in swept_columns(study) if c in pr.columns]
    keys = [c for c in cols if pr[c].nunique() > 1]
    if not keys:
        return None
    key = keys[0]
    for other in cols:
        if other != key:
            pr = pr[pr[other] == pr[other].iloc[0]]
    curves = {}
    for o, g in pr.sort_values(key, kind="stable").groupby("outcome", sort=False):
        curves[o] = {
            "x": g[key].to_numpy(float),
            **{c: g[c].to_numpy() for c in ("probability", "ci_low", "ci_high", "count", "n")},
        }
    x = pr[key].to_numpy(float)
    return key, curves, bool(np.all(x > 0) and x.max() / x.min() > 100)


def swept_columns(study) -> list[str]:
    """The table columns of the study's swept keys (initial offsets are init_* columns)."""
    return [f"init_{k.split('.', 1)[1]}" if k.startswith("initial.") else k for k in study.sweep]


def describe(plan: Plan, store: ResultStore) -> str:
    """What `pipeline show` prints: the study's current tables, from the run store."""
    lines = table_lines(plan.study, store, study_tables(plan, store, link=False))
    missing = len(plan.todo_runs) + sum(c.stop - c.start for c in plan.todo_chunks)
    if missing:
        lines.append(
            f"  {len(plan.todo_runs)} runs and {sum(c.stop - c.start for c in plan.todo_chunks)} CEA points "
            f"of this study are not computed yet: {store.run_hint()}"
        )
    if len(lines) == 1:
        lines.append("  no results yet: " + store.run_hint())
    return "\n".join(lines)


def table_lines(study: Study, store: ResultStore, tabs: dict) -> list[str]:
    """The study's name and sweep, then a few lines for each of its tables `tabs`."""
    swept = swept_columns(study)
    lines = [f"study {study.name} ({store.dir}): {study.description}".rstrip(": ")]
    if swept:
        lines.append(
            "  swept: " + ", ".join(f"{k} ({len(v)} values)" for k, v in study.sweep.items()) + f", {study.sweep_mode}"
        )
    lines += _cea_lines(tabs, swept)
    lines += _transient_lines(tabs, swept)
    lines += _whole_study_lines(tabs)
    lines += _probability_lines(tabs, swept, study.sample)
    return lines


def write_show_text(plan: Plan, store: ResultStore, tables: dict) -> None:
    """show.json beside the tables: what `pipeline show` prints of the tables just published,
    with their digests and the model version, so that `show` prints it without rebuilding the
    tables from the run store while the tables are these and the study is complete.  Not
    written (and an older one removed) for a study with work left, whose count another
    study's runs can change."""
    from ..store.folders import show_text_key

    store.show_text_path.unlink(missing_ok=True)
    tabs = {t: (df.to_pandas() if isinstance(df, pa.Table) else df) for t, df in tables.items()}
    cea, tr = tabs.get("cea"), tabs.get("transient")
    points = 0 if cea is None else len(cea) // 4 if isinstance(cea, TableStream) else cea["run_id"].nunique()
    if points != (plan.cea.n if plan.cea is not None else 0) or len(plan.runs) != (0 if tr is None else len(tr)):
        return  # work left (failed runs and points have their rows): `show` counts it from the run store
    lines = table_lines(plan.study, store, tabs)
    if len(lines) == 1:
        return
    store.write_text(store.show_text_path, json.dumps({"key": show_text_key(store), "lines": lines}) + "\n")


def _cea_lines(tabs: dict, swept: list[str]) -> list[str]:
    """cea.parquet and onsets.parquet in a few lines."""
    lines: list[str] = []
    cea = tabs["cea"]
    if isinstance(cea, TableStream):  # a map as written, in plan order, 4 rows (modes) a point
        kept = cea.kept()
        unst = kept["unstable"].to_numpy().reshape(-1, 4).any(axis=1)
        pts, rows, real = len(unst), cea.num_rows, pc.max(kept["real"]).as_py()
    elif cea is not None and not cea.empty:
        unst = cea.groupby("run_id")["unstable"].any().to_numpy()
        pts, rows, real = len(unst), len(cea), cea["real"].max()
    if cea is not None and len(cea):
        lines.append(
            f"  cea.parquet: {pts} points, {rows} rows; unstable at {int(unst.sum())} points "
            f"({100 * unst.mean():.1f} %); largest real part {real:.4g} 1/s"
        )
        on = tabs["onsets"]
        if on is not None and not on.empty:
            axis = on["axis"].iloc[0]
            fixed = [k for k in swept if k in on.columns and k != axis]
            lines.append(f"  onsets.parquet: {len(on)} critical values along {axis}")
            for _, r in on.head(8).iterrows():
                at = ", ".join(f"{k} = {r[k]:.4g}" for k in fixed)
                lines.append(
                    f"    line {r['line']}{' (' + at + ')' if at else ''}: {axis} = {r['value']:.6g} "
                    f"({r['direction']}, {r['frequency_hz']:.1f} Hz)"
                )
            if len(on) > 8:
                lines.append(f"    ... {len(on) - 8} more")
    return lines


def _transient_lines(tabs: dict, swept: list[str]) -> list[str]:
    """transient.parquet (its first runs) and events.parquet."""
    lines: list[str] = []
    tr = tabs["transient"]
    if tr is not None and not tr.empty:
        st = ", ".join(f"{k} {v}" for k, v in tr["status"].value_counts().items())
        mo = ", ".join(f"{k} {v}" for k, v in tr["motion"].value_counts().items())
        lines.append(f"  transient.parquet: {len(tr)} runs ({st}); motion: {mo}")
        cols = (
            ["run_id"]
            + [c for c in swept if c in tr.columns]
            + ["status", "motion", "n_separations", "stick_fraction", "lyapunov_max", "dominant_frequency_hz"]
        )
        with pd.option_context("display.width", 200, "display.max_columns", 30):
            lines.append("    " + tr[cols].head(12).to_string(index=False).replace("\n", "\n    "))
        if len(tr) > 12:
            lines.append(f"    ... {len(tr) - 12} more")
    ev = tabs["events"]
    if ev is not None and not ev.empty:
        lines.append("  events.parquet: " + ", ".join(f"{k} {v}" for k, v in ev["kind"].value_counts().items()))
    return lines


def _whole_study_lines(tabs: dict) -> list[str]:
    """The tables of the analyses of one task a study (onset_curve, orbits)."""
    lines: list[str] = []
    from ..analyses import whole_study

    for a, spec in whole_study().items():  # onset_curve, orbits: the analyses of one task a study
        t = tabs.get(a)
        if t is not None and not t.empty:
            group = next((c for c in spec.order if c not in ("run_id", "index") and c in t.columns), None)
            by = f" in {t[group].nunique()} {group}{'s' * (t[group].nunique() != 1)}" if group else ""
            lines.append(
                f"  {a}.parquet: {len(t)} rows{by}; columns: {', '.join(map(str, t.columns[:12]))}"
                + (", ..." if len(t.columns) > 12 else "")
            )
    return lines


def _probability_lines(tabs: dict, swept: list[str], sample: dict | None) -> list[str]:
    """A sampled study's probability.parquet: the main outcomes per point."""
    lines: list[str] = []
    pr = tabs.get("probability")
    if pr is not None and not pr.empty:  # a sampled study: the main outcomes per point
        sm = sample
        lines.append(
            f"  probability.parquet: {sm['n']} samples per point ({sm['method']}, seed {sm['seed']}), "
            "95 % Wilson intervals"
        )
        sel = pr[pr["outcome"].isin(("separation", "stick", "cea_unstable", "unstable", "motion:chaotic"))]
        keys = [c for c in swept if c in pr.columns]
        for _, r in sel.head(16).iterrows():
            at = ", ".join(f"{k} = {r[k]:.4g}" if isinstance(r[k], float) else f"{k} = {r[k]}" for k in keys)
            p = (
                f"{r['probability']:.3f} [{r['ci_low']:.3f}, {r['ci_high']:.3f}] ({r['count']}/{r['n']})"
                if r["n"] > 0
                else "not measured"
            )
            lines.append(f"    point {r['point']}{' (' + at + ')' if at else ''}: P({r['outcome']}) = {p}")
        if len(sel) > 16:
            lines.append(f"    ... {len(sel) - 16} more")
    return lines
