"""Rerun recordings: one per transient run, one per study.  The only module that imports
rerun's logging API.  Recordings are built in memory (a binary stream) and returned as
bytes, so that workers never write files; the store writes them.

Entity paths are the constants below; the blueprints use the same constants.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

import squeal

# --- run recordings ---------------------------------------------------------------------
TIMELINE = "time"
DOF = {d: f"dof/{d}" for d in squeal.DOFS}  # x1, x2, x3 [m], theta [rad]
CONTACT = {d: f"contact/{d}" for d in squeal.DERIVED_NAMES}  # d_r, v_r, F_c, F_f
IN_CONTACT = "contact/in_contact"  # 1 in contact, 0 separated (series)
STATE_CONTACT = "state/contact"  # StateChange: contact / separated
STATE_FRICTION = "state/friction"  # StateChange: slip+ / slip- / stick (exact model)
EVENTS = "events"  # TextLog at each event time
SPECTRUM = {d: f"spectrum/{d}" for d in squeal.DOFS}  # BarChart, abscissa in Hz
PHASE = "phase/x1"  # 2D plot: x1 - x1* [um] against dx1 / (2 pi f) [um]
PROPERTIES = "params"  # recording property with the run's parameters and run_id

# --- study recordings -------------------------------------------------------------------
FIGURES = "figures"  # figures/<name>: the study's figures (pipeline/figures.py) as PNG images
STUDY_LOG = "study"  # TextLog: the study's name and description

COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]
AXIS_COLOR = (160, 160, 160)


def _stream(app_id: str, recording_id: str, blueprint) -> tuple[rr.RecordingStream, Any]:
    rec = rr.RecordingStream(app_id, recording_id=recording_id)
    stream = rec.binary_stream()
    rec.send_blueprint(blueprint, make_default=True, make_active=True)
    return rec, stream


def _finish(rec, stream) -> bytes:
    rec.flush()
    data = stream.read()
    rec.disconnect()
    return bytes(data)


# ---------------------------------------------------------------------------------------
# 2D plots with axes (Rerun plots series only against a timeline)
# ---------------------------------------------------------------------------------------
W, H = 1000.0, 600.0


def _nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return np.array([lo])
    step = 10 ** math.floor(math.log10((hi - lo) / n))
    for m in (1, 2, 5, 10):
        if (hi - lo) / (m * step) <= n:
            step *= m
            break
    return np.arange(math.ceil(lo / step) * step, hi + 0.5 * step, step)


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def plot2d(rec, path: str, curves: list[tuple], xlabel: str, ylabel: str,
           points: bool = False, xlog: bool = False) -> None:
    """Curves (x, y, name[, label]) drawn in a 2D view on a W x H canvas with a frame, ticks
    and labels in data units (x to the right, y up); `name` is the entity path component."""
    xs = [np.asarray(c[0], float) for c in curves]
    ys = [np.asarray(c[1], float) for c in curves]
    if xlog:
        xs = [np.log10(np.where(x > 0, x, np.nan)) for x in xs]
    allx = np.concatenate([x[np.isfinite(x)] for x in xs] or [np.zeros(1)])
    ally = np.concatenate([y[np.isfinite(y)] for y in ys] or [np.zeros(1)])
    if allx.size == 0:
        allx = np.zeros(1)
    if ally.size == 0:
        ally = np.zeros(1)
    x0, x1 = float(allx.min()), float(allx.max())
    y0, y1 = float(ally.min()), float(ally.max())
    if x1 <= x0:
        x0, x1 = x0 - 0.5 * (abs(x0) + 1), x1 + 0.5 * (abs(x1) + 1)
    if y1 <= y0:
        y0, y1 = y0 - 0.5 * (abs(y0) + 1e-30), y1 + 0.5 * (abs(y1) + 1e-30)
    pad = 0.05 * (y1 - y0)
    y0, y1 = y0 - pad, y1 + pad

    def X(x):
        return (np.asarray(x) - x0) / (x1 - x0) * W

    def Y(y):
        return H - (np.asarray(y) - y0) / (y1 - y0) * H

    for k, (x, y, name, label) in enumerate(zip(xs, ys, [c[2] for c in curves], [c[-1] for c in curves])):
        pts = np.c_[X(x), Y(y)]
        color = COLORS[k % len(COLORS)]
        # break the line where a value is missing
        good = np.all(np.isfinite(pts), axis=1)
        if points:
            rec.log(f"{path}/{name}", rr.Points2D(pts[good], colors=color, radii=3.0), static=True)
            rec.log(f"{path}/{name}/label", rr.Points2D([[W + 20, 20 + 25 * k]], labels=label, colors=color, radii=3.0), static=True)
        else:
            segs = np.split(pts, np.nonzero(~good)[0])
            segs = [s[np.all(np.isfinite(s), axis=1)] for s in segs]
            segs = [s for s in segs if len(s) > 1]
            rec.log(f"{path}/{name}", rr.LineStrips2D(segs, colors=color, radii=1.5), static=True)
            rec.log(f"{path}/{name}/label", rr.Points2D([[W + 20, 20 + 25 * k]], labels=label, colors=color, radii=3.0), static=True)
    _axes(rec, path, x0, x1, y0, y1, xlabel, ylabel, xlog)


def _axes(rec, path, x0, x1, y0, y1, xlabel, ylabel, xlog=False):
    def X(v):
        return (np.asarray(v) - x0) / (x1 - x0) * W

    def Y(v):
        return H - (np.asarray(v) - y0) / (y1 - y0) * H

    xt = _nice_ticks(x0, x1)
    yt = _nice_ticks(y0, y1)
    frame = [np.array([[0, 0], [W, 0], [W, H], [0, H], [0, 0]], float)]
    if y0 < 0 < y1:
        frame.append(np.array([[0, Y(0.0)], [W, Y(0.0)]], float))
    rec.log(f"{path}/axes/frame", rr.LineStrips2D(frame, colors=AXIS_COLOR, radii=0.8), static=True)
    xl = [("1e" + _fmt(v)) if xlog else _fmt(v) for v in xt]
    rec.log(f"{path}/axes/xticks", rr.Points2D(np.c_[X(xt), np.full(len(xt), H + 15)], labels=xl,
                                              colors=AXIS_COLOR, radii=1.0), static=True)
    rec.log(f"{path}/axes/yticks", rr.Points2D(np.c_[np.full(len(yt), -10.0), Y(yt)], labels=[_fmt(v) for v in yt],
                                              colors=AXIS_COLOR, radii=1.0), static=True)
    rec.log(f"{path}/axes/labels", rr.Points2D([[W / 2, H + 45], [-10, -25]], labels=[xlabel, ylabel],
                                               colors=AXIS_COLOR, radii=0.5), static=True)


# ---------------------------------------------------------------------------------------
# Run recording
# ---------------------------------------------------------------------------------------
def run_blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.TimeSeriesView(name="Displacements x1, x2, x3 [m]", origin="/dof",
                                   contents=[f"/{DOF['x1']}", f"/{DOF['x2']}", f"/{DOF['x3']}"]),
                rrb.TimeSeriesView(name="Pad rotation theta [rad]", origin=f"/{DOF['theta']}"),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="Relative normal displacement d_r [m] (< 0: separated)",
                                   origin=f"/{CONTACT['d_r']}"),
                rrb.TimeSeriesView(name="Relative tangential velocity v_r [m/s]", origin=f"/{CONTACT['v_r']}"),
                rrb.TimeSeriesView(name="Contact and friction force [N]", origin="/contact",
                                   contents=[f"/{CONTACT['F_c']}", f"/{CONTACT['F_f']}"]),
            ),
            rrb.Horizontal(
                rrb.Tabs(*[rrb.BarChartView(name=f"Spectrum {d}", origin=f"/{SPECTRUM[d]}") for d in squeal.DOFS]),
                rrb.Spatial2DView(name="Phase portrait x1 (um) vs dx1/(2 pi f) (um)", origin=f"/{PHASE}"),
                rrb.Vertical(
                    rrb.StateTimelineView(name="Contact and friction state", origin="/state"),
                    rrb.TextLogView(name="Events", origin=f"/{EVENTS}"),
                ),
            ),
            row_shares=[2, 2, 3],
        ),
        collapse_panels=True,
    )


def run_recording(study_name: str, run_id: str, res: squeal.TransientResult, diag: squeal.Diagnostics,
                  properties: dict[str, Any]) -> bytes:
    rec, stream = _stream(study_name, run_id, run_blueprint())
    rec.send_recording_name(run_id)
    props = {k: v for k, v in properties.items() if v is not None and not (isinstance(v, float) and math.isnan(v))}
    rec.send_property(PROPERTIES, rr.AnyValues(run_id=run_id, study=study_name, **props))
    t = rr.TimeColumn(TIMELINE, duration=res.t)
    names = {**{d: d for d in squeal.DOFS}, "d_r": "d_r", "v_r": "v_r", "F_c": "F_c", "F_f": "F_f"}
    for k, d in enumerate(squeal.DOFS):
        rec.log(DOF[d], rr.SeriesLines(colors=COLORS[k], names=names[d], widths=1.0), static=True)
        rec.send_columns(DOF[d], indexes=[t], columns=rr.Scalars.columns(scalars=res.y[:, k]))
    for k, d in enumerate(squeal.DERIVED_NAMES):
        rec.log(CONTACT[d], rr.SeriesLines(colors=COLORS[k], names=names[d], widths=1.0), static=True)
        rec.send_columns(CONTACT[d], indexes=[t], columns=rr.Scalars.columns(scalars=res.derived[:, k]))
    rec.log(IN_CONTACT, rr.SeriesLines(colors=COLORS[4], names="in contact (1/0)"), static=True)
    rec.send_columns(IN_CONTACT, indexes=[t], columns=rr.Scalars.columns(scalars=res.contact.astype(float)))

    # states and events at their exact times, columnar like the series
    ev_t = np.asarray(res.events.t, float)
    kinds = [str(k) for k in res.events.kind]
    if len(ev_t):
        rec.send_columns(EVENTS, indexes=[rr.TimeColumn(TIMELINE, duration=ev_t)],
                         columns=rr.TextLog.columns(text=[f"{k} at t = {te:.9f} s" for k, te in zip(kinds, ev_t)],
                                                    level=["WARN" if k in ("separation", "stick") else "INFO" for k in kinds]))
    is_c = np.array([k in ("separation", "recontact") for k in kinds], bool)
    c_t = np.r_[0.0, ev_t[is_c]]
    c_s = ["contact" if res.contact[0] else "separated"] + ["separated" if k == "separation" else "contact"
                                                           for k in np.asarray(kinds, dtype=object)[is_c]]
    rec.send_columns(STATE_CONTACT, indexes=[rr.TimeColumn(TIMELINE, duration=c_t)], columns=rr.StateChange.columns(state=c_s))
    # friction state after each friction event: stick, or the slip direction read from the next sample
    f_t, f_s = [0.0], []
    exact = res.options.regularization == "switch"
    f_s.append({1: "slip+", -1: "slip-", 0: "stick"}[int(res.fstate[0])] if exact else ("slip+" if res["v_r"][0] >= 0 else "slip-"))
    fr = ~is_c
    if fr.any():
        i = np.minimum(np.searchsorted(res.t, ev_t[fr]) + 1, len(res.t) - 1)
        vr = res["v_r"][i]
        for te, k, v in zip(ev_t[fr], np.asarray(kinds, dtype=object)[fr], vr):
            f_t.append(float(te))
            f_s.append("stick" if k == "stick" else ("slip+" if v >= 0 else "slip-"))
    rec.send_columns(STATE_FRICTION, indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(f_t))],
                     columns=rr.StateChange.columns(state=f_s))

    # spectra over the analysis window, up to 4x the highest dominant DOF frequency (>= 2 kHz)
    fd = [f for f in diag.dof_frequency_hz.values() if math.isfinite(f)]
    fmax = max(2000.0, 4.0 * max(fd)) if fd else math.inf
    for k, d in enumerate(squeal.DOFS):
        sp = diag.spectra.get(d)
        if sp is None or len(sp.frequency_hz) == 0:
            continue
        keep = sp.frequency_hz <= fmax
        rec.log(SPECTRUM[d], rr.BarChart(sp.amplitude[keep], abscissa=sp.frequency_hz[keep],
                                         widths=np.full(int(keep.sum()), sp.resolution_hz), color=COLORS[k]), static=True)
    # phase portrait of x1 over the analysis window
    i0 = int(np.searchsorted(res.t, diag.window[0])) if math.isfinite(diag.window[0]) else 0
    x = (res.y[i0:, 0] - res.x_eq[0]) * 1e6
    f = diag.dof_frequency_hz.get("x1", math.nan)
    w = 2 * math.pi * f if math.isfinite(f) and f > 0 else 1.0
    v = res.y[i0:, 4] / w * 1e6
    plot2d(rec, PHASE, [(x, v, "x1")], "x1 - x1* [um]", f"dx1 / (2 pi {f:.4g} Hz) [um]")
    return _finish(rec, stream)


# ---------------------------------------------------------------------------------------
# Study recording
# ---------------------------------------------------------------------------------------
def figure_path(name: str) -> str:
    return f"{FIGURES}/{name}"


FIGURE_TITLES = {"root-locus": "Root loci", "stability-map": "Stability map",
                 "transient-summary": "Transient summary", "bifurcation": "Bifurcation diagram",
                 "transient-maps": "Transient maps"}


def study_blueprint(names: list[str]) -> rrb.Blueprint:
    """One 2D view per figure, side by side, filling the viewer (panels collapsed)."""
    views = [rrb.Spatial2DView(name=FIGURE_TITLES.get(n, n), origin=f"/{figure_path(n)}") for n in names]
    if not views:
        views = [rrb.TextLogView(name="Study", origin=f"/{STUDY_LOG}")]
    # everything is static: no time panel
    return rrb.Blueprint(rrb.Horizontal(*views) if len(views) <= 2 else rrb.Grid(*views),
                         rrb.TimePanel(state="hidden"), collapse_panels=True)


def study_recording(study_name: str, figures: dict[str, bytes], description: str = "") -> bytes:
    """The study's figures (name -> PNG bytes, in the order given) as images, one view each."""
    names = list(figures)
    rec, stream = _stream(study_name, f"{study_name}-study", study_blueprint(names))
    rec.send_recording_name(f"{study_name} (study)")
    rec.send_property(PROPERTIES, rr.AnyValues(study=study_name, figures=", ".join(names)))
    rec.log(STUDY_LOG, rr.TextLog(f"study {study_name}: {description}" if description else f"study {study_name}"),
            static=True)
    for name, png in figures.items():
        rec.log(figure_path(name), rr.EncodedImage(contents=png, media_type="image/png"), static=True)
    return _finish(rec, stream)
