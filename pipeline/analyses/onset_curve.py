"""Onset curves (analysis "onset_curve"): the curves in a plane of two model parameters where
the steady sliding loses stability, continued from the onsets along y at the base x (one task
a study, about a second), with the first Lyapunov coefficient (sub- or supercritical) at each point."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

import squeal

from ..errors import StudyError
from ..study.schema import _NUM, _RANGE, Study, _keyed_section, _model_parameter, _parameter_range, model_keys, run_id
from . import Analysis

if TYPE_CHECKING:
    import pandas as pd

ONSET_CURVE_KEYS: dict[str, tuple] = {
    "x": (str, None, lambda v: True, "a model parameter (the continued one)"),
    "y": (str, None, lambda v: True, "a model parameter (the onset axis)"),
    "x_range": _RANGE,
    "y_range": _RANGE,
    "x_scale": (str, "linear", lambda v: v in ("linear", "log"), "'linear' or 'log'"),
    "y_scale": (str, "linear", lambda v: v in ("linear", "log"), "'linear' or 'log'"),
    "step": (_NUM, 0.01, lambda v: 0 < v <= 0.25, "a number in (0, 0.25] (largest step, in units of the scaled plane)"),
    "max_points": (int, 2000, lambda v: 0 < v <= 100_000, "an integer in 1..100000 (per direction)"),
    "onset_grid": (int, 161, lambda v: 2 <= v <= 100_000, "an integer in 2..100000 (points of the onset search)"),
    "seed_edges": (bool, False, lambda v: True, "true or false (also start from onsets on the plane's edges)"),
}


def _onset_curve_section(src, doc, analyses, friction, model) -> dict[str, Any] | None:
    """The resolved [onset_curve] section (None when the study has no onset_curve analysis)."""
    out = _keyed_section(src, doc, "onset_curve", ONSET_CURVE_KEYS, analyses)
    if out is None:
        return None
    for k in ("x", "y"):
        _model_parameter(src, f"onset_curve.{k}", friction, out[k])
    if out["x"] == out["y"]:
        raise StudyError(src, "onset_curve.y", f"got {out['y']!r}, expected a parameter other than x")
    for k in ("x", "y"):
        out[f"{k}_range"] = _parameter_range(
            src, f"onset_curve.{k}_range", friction, model, out[k], *out[f"{k}_range"], out[f"{k}_scale"]
        )
    x0 = model[out["x"]]
    lo, hi = out["x_range"]
    if not lo <= x0 <= hi:
        raise StudyError(
            src,
            "onset_curve.x_range",
            f"got {[lo, hi]!r}, expected it to hold the base value "
            f"{out['x']} = {x0!r} (where the onsets along {out['y']} are searched)",
        )
    return out


@dataclass(frozen=True)
class OnsetCurveRun:
    run_id: str
    friction: str
    model: dict  # NAMES + law fields (the base point; x and y vary along the curves)
    settings: dict  # the resolved [onset_curve] section


def onset_curve_run(study: Study) -> OnsetCurveRun | None:
    if study.onset_curve is None:
        return None
    model = {k: float(study.model[k]) for k in model_keys(study.friction)}
    settings = dict(study.onset_curve)
    rid = run_id(
        {
            "v": squeal.MODEL_VERSION,
            "analysis": "onset_curve",
            "friction": study.friction,
            "model": model,
            "settings": settings,
        }
    )
    return OnsetCurveRun(rid, study.friction, model, settings)


def _hopf_kind(point, curve, i) -> tuple[float, str]:
    """l1 and criticality at point i of a curve (`squeal.linear.onset_criticality`: a Hopf
    point's from squeal's formula; at a coalescence 0 / degenerate when the model is linear
    (Coulomb), else NaN / not_hopf)."""
    from squeal.linear import onset_criticality

    p, law = point(np.float64(curve.x[i]), np.float64(curve.y[i]))
    return onset_criticality(p, law, float(curve.frequency_hz[i]), coalescence=curve.formulation != "hopf")


def onset_curve_task(run: OnsetCurveRun) -> pd.DataFrame:
    """Every point of every onset curve of the plane, a row each (raises on failure: the
    task is then counted failed and computed again next time)."""
    import pandas as pd  # here: checking a study file imports this module, and needs no pandas

    from squeal.linear import onset_curves

    from ..store.schemas import PARAM_COLUMNS, param_columns

    s, base = run.settings, run.model
    xk, yk = s["x"], s["y"]

    def point(x, y):
        q = dict(base)
        q[xk], q[yk] = x, y
        return squeal.Params.of(q), squeal.law_of(run.friction, q)

    curves = onset_curves(
        point,
        base[xk],
        tuple(s["x_range"]),
        tuple(s["y_range"]),
        y_values=np.linspace(*s["y_range"], s["onset_grid"]),
        scale=(s["x_scale"], s["y_scale"]),
        ds_max=s["step"],
        max_points=s["max_points"],
        seed_edges=s["seed_edges"],
    )
    frames = []
    for ci, c in enumerate(curves):
        n = len(c)
        cols = dict(base)
        cols[xk], cols[yk] = c.x, c.y
        hk = [_hopf_kind(point, c, i) for i in range(n)]
        frames.append(
            pd.DataFrame(
                {
                    "run_id": np.full(n, run.run_id, dtype=object),
                    "friction": run.friction,
                    **param_columns(run.friction, cols, n),
                    "curve": np.full(n, ci, dtype=np.int64),
                    "index": np.arange(n, dtype=np.int64),
                    "frequency_hz": c.frequency_hz,
                    "residual": c.residual,
                    "kind": c.kind.astype(object),
                    "l1": np.array([h[0] for h in hk], float),
                    "criticality": np.array([h[1] for h in hk], dtype=object),
                }
            )
        )
    if not frames:  # no onset along y at the base x: an empty table that still has its columns
        empty = {k: pd.Series([], dtype=float) for k in PARAM_COLUMNS}
        return pd.DataFrame(
            {
                "run_id": pd.Series([], dtype=object),
                "friction": pd.Series([], dtype=object),
                **empty,
                "curve": pd.Series([], dtype=np.int64),
                "index": pd.Series([], dtype=np.int64),
                "frequency_hz": pd.Series([], dtype=float),
                "residual": pd.Series([], dtype=float),
                "kind": pd.Series([], dtype=object),
                "l1": pd.Series([], dtype=float),
                "criticality": pd.Series([], dtype=object),
            }
        )
    return pd.concat(frames, ignore_index=True)


ANALYSIS = Analysis(
    "onset_curve",
    "onset_curve",
    ("onset_curve",),
    ("onset-curves",),
    keys=ONSET_CURVE_KEYS,
    resolve=_onset_curve_section,
    make_run=onset_curve_run,
    task=onset_curve_task,
    order=("curve", "index"),
    cost_s=2.0,  # about 0.5 s per 200 points, a few curves
    draw=lambda study, tables: _figures().onset_curve_figures(study, tables),
    describe=lambda s: f"{s['x']} x {s['y']}",
)


def _figures():
    from ..report import figures  # matplotlib only when figures are drawn

    return figures
