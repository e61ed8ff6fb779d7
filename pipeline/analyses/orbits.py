"""Limit cycles (analysis "orbits"): branches of periodic orbits continued in one model parameter
from the Hopf points in its range (or from a settled transient), with their Floquet multipliers and
special points (one task a study)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

import squeal

if TYPE_CHECKING:
    import pyarrow as pa
from ..study.schema import _RANGE, Study, _keyed_section, _model_parameter, _parameter_range, _spec, model_keys, run_id
from . import Analysis

# [orbits]: key -> (type, default (None: required), check, allowed)
ORBIT_STARTS = ("onset", "transient")
ORBITS_KEYS: dict[str, tuple] = {
    "parameter": (str, None, lambda v: True, "a model parameter (the continued one)"),
    "range": _RANGE,
    "start": (
        str,
        "onset",
        lambda v: v in ORBIT_STARTS,
        " or ".join(repr(s) for s in ORBIT_STARTS)
        + " (from the critical eigenvector at a Hopf point in range, or from a settled transient at range[0])",
    ),
    "max_points": (int, 100, lambda v: 0 < v <= 10_000, "an integer in 1..10000 (orbits per branch)"),
}


def _orbits_section(src, doc, analyses, friction, model) -> dict[str, Any] | None:
    """The resolved [orbits] section (None when the study has no orbits analysis); the
    [transient] settings (regularization, epsilon, tolerances, the start's t_end and initial
    offsets) apply to the shooting."""
    out = _keyed_section(src, doc, "orbits", ORBITS_KEYS, analyses)
    if out is None:
        return None
    p = _model_parameter(src, "orbits.parameter", friction, out["parameter"])
    out["range"] = _parameter_range(src, "orbits.range", friction, model, p, *out["range"])
    return out


ORBIT_SPEC_KEYS = ("rtol", "atol", "regularization", "epsilon", "max_steps", "max_events")


@dataclass(frozen=True)
class OrbitsRun:
    run_id: str
    friction: str
    model: dict  # NAMES + law fields (the base point; the parameter varies along the branches)
    settings: dict  # the resolved [orbits] section
    spec: squeal.TransientSpec  # the [transient] settings the shooting uses


def orbits_run(study: Study) -> OrbitsRun | None:
    if study.orbits is None:
        return None
    model = {k: float(study.model[k]) for k in model_keys(study.friction)}
    settings = dict(study.orbits)
    spec = _spec(study.source, "transient", study.transient)
    # the settings the shooting reads: the integrator's, and the start transient's
    used = ORBIT_SPEC_KEYS + (("t_end", "initial") if settings["start"] == "transient" else ())
    rid = run_id(
        {
            "v": squeal.MODEL_VERSION,
            "analysis": "orbits",
            "friction": study.friction,
            "model": model,
            "settings": settings,
            "transient": {k: v for k, v in spec.canonical().items() if k in used},
        }
    )
    return OrbitsRun(rid, study.friction, model, settings, spec)


_ROW_KEYS = (
    "branch",
    "index",
    "value",
    "period_s",
    "amp",
    "min_d_r",
    "min_abs_v_r",
    "stable",
    "max_multiplier",
    "multipliers",
    "label",
    "refined",
    "residual",
    "end",
)


def _no_branch_error(s: dict, infos) -> RuntimeError:
    """Why the continuation gave no branch at all: the failed starts' reasons, else no Hopf
    onset in the range (start "onset") or no settled orbit (start "transient")."""
    failed = [i.end for i in infos if i.end.startswith("failed")]
    return RuntimeError(
        "no branch: "
        + (
            "; ".join(failed)
            if failed
            else f"no Hopf onset of {s['parameter']} in {s['range']}"
            if s["start"] == "onset"
            else "the transient did not settle to an orbit"
        )
    )


def _orbit_rows(branches, ends: list[str]) -> dict[str, list]:
    """The orbits of every branch, in order, as columns (_ROW_KEYS -> one value an orbit);
    `ends[b]` is why branch b stopped."""
    rows: dict[str, list] = {c: [] for c in _ROW_KEYS}
    for b, branch in enumerate(branches):
        for i, o in enumerate(branch):
            mx = o.max_nontrivial
            for c, v in (
                ("branch", b),
                ("index", i),
                ("value", o.value),
                ("period_s", o.period_s),
                ("amp", np.asarray(o.amplitude, float)),
                ("min_d_r", o.min_d_r),
                ("min_abs_v_r", o.min_abs_v_r),
                ("stable", bool(o.stable)),
                ("max_multiplier", mx if len(o.multipliers) > 1 else math.nan),
                ("multipliers", sorted(np.abs(np.asarray(o.multipliers, complex)).tolist(), reverse=True)),
                ("label", o.label),
                ("refined", bool(o.refined)),
                ("residual", o.residual),
                ("end", ends[b]),
            ):
                rows[c].append(v)
    return rows


def _orbits_table(run: OrbitsRun, rows: dict[str, list]) -> pa.Table:
    """The orbits table of `run` from its `_orbit_rows`: the model parameters (the continued one
    at each orbit's value), the period and frequency, the amplitudes a DOF each, the rest."""
    import pyarrow as pa  # here: checking a study file imports this module, and needs no pyarrow

    from ..store.schemas import param_columns

    n = len(rows["branch"])
    cols = dict(run.model)
    cols[run.settings["parameter"]] = np.asarray(rows["value"], float)
    amp = np.asarray(rows["amp"], float).reshape(n, len(squeal.DOFS))
    period = np.asarray(rows["period_s"], float)
    data = {
        "run_id": pa.array([run.run_id] * n, pa.string()),
        "friction": pa.array([run.friction] * n, pa.string()),
        **{c: pa.array(v) for c, v in param_columns(run.friction, cols, n).items()},
        "branch": pa.array(rows["branch"], pa.int64()),
        "index": pa.array(rows["index"], pa.int64()),
        "period_s": pa.array(period),
        "frequency_hz": pa.array(1.0 / period if n else period),
        **{f"amplitude_{d}": pa.array(amp[:, j]) for j, d in enumerate(squeal.DOFS)},
        "min_d_r": pa.array(rows["min_d_r"], pa.float64()),
        "min_abs_v_r": pa.array(rows["min_abs_v_r"], pa.float64()),
        "stable": pa.array(rows["stable"], pa.bool_()),
        "max_multiplier": pa.array(rows["max_multiplier"], pa.float64()),
        "multipliers": pa.array(rows["multipliers"], pa.list_(pa.float64())),
        "label": pa.array(rows["label"], pa.string()),
        "refined": pa.array(rows["refined"], pa.bool_()),
        "residual": pa.array(rows["residual"], pa.float64()),
        "end": pa.array(rows["end"], pa.string()),
    }
    return pa.table(data)


def orbits_task(run: OrbitsRun) -> pa.Table:
    """Every orbit of every branch of the continuation, a row each; `end` says why its branch
    stopped.  No branch at all (no Hopf onset in the range, a mode coalescence, a start that
    did not converge) raises with the reasons: the task is counted failed, its message in the
    run's summary, and computed again next time.  `multipliers` are the moduli of all Floquet
    multipliers, largest first; `max_multiplier` the largest modulus besides the trivial one;
    a special point located by root finding between two steps is a row of its own, in place
    along the branch, with `refined` true."""
    s, base = run.settings, run.model
    branches, infos = squeal.continue_orbits(
        squeal.Params.of(base),
        squeal.law_of(run.friction, base),
        run.spec,
        s["parameter"],
        tuple(s["range"]),
        squeal.Continuation(max_points=s["max_points"]),
        start=s["start"],
    )
    if not branches:  # nothing to tabulate: the run fails, saying why (and is tried again next time)
        raise _no_branch_error(s, infos)
    ends = [i.end for i in infos if not i.end.startswith("failed")]  # one per branch, in order
    return _orbits_table(run, _orbit_rows(branches, ends))


ANALYSIS = Analysis(
    "orbits",
    "orbits",
    ("orbits",),
    ("orbits",),
    keys=ORBITS_KEYS,
    resolve=_orbits_section,
    make_run=orbits_run,
    task=orbits_task,
    order=("branch", "index"),
    cost_s=10.0,  # about 0.1 s an orbit
    draw=lambda study, tables: _figures().orbits_figures(study, tables),
    describe=lambda s: f"along {s['parameter']} from {s['start']}",
)


def _figures():
    from ..report import figures  # matplotlib only when figures are drawn

    return figures
