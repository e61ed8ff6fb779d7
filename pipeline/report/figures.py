"""Paper-style figures of a study, chosen by what the study holds:

  CEA along one parameter        root-locus       real part and frequency of the tracked branches
                                                  against the parameter, onsets marked (Fig. 4)
  CEA over two parameters        root-locus       along the parameter at the onset axis' base value
                                                  (Fig. 5-6 left)
                                 stability-map    largest real part over the two, stable grey,
                                                  onsets drawn over it (Fig. 5-6 right)
  transients along a parameter   transient-summary  each summary metric on its own axis
                                 bifurcation      Poincare maxima of x1 against the parameter
  transients over two            transient-maps   separation and stick fraction, Lyapunov exponent,
                                                  motion class, each as a map
  onset curves (onset_curve)     onset-curves     the continued curves, turning points and points
                                                  where a second pair is critical marked, over the
                                                  stability map of the same plane when the study has one
  limit cycles (orbits)          orbits           amplitude and frequency of each branch against the
                                                  parameter (stable solid, unstable dashed, special
                                                  points labelled) over the brute-force transients
                                                  of the same range when the study has them
  a sampled study along a        probability      the probability of each outcome over the samples
  parameter                                       of a point, with its 95 % Wilson band

`make_figures` builds matplotlib Figure objects from a study and its tables (no files, no
display: figures are made with `matplotlib.figure.Figure` and rendered by Agg, pyplot is never
imported); `write_figures` saves them as PNG and SVG, each file written atomically.  The only
module that imports matplotlib.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import pickle
import select
import signal
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.colors import BoundaryNorm, ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

import squeal
from squeal.diagnostics.motion import CHAOS_SIGMAS

from ..compute.tasks import UNITS
from ..store import atomic_write_bytes
from ..study.schema import Study

ROOT_LOCUS = "root-locus"
STABILITY_MAP = "stability-map"
TRANSIENT_SUMMARY = "transient-summary"
BIFURCATION = "bifurcation"
TRANSIENT_MAPS = "transient-maps"
ONSET_CURVES = "onset-curves"
PROBABILITY = "probability"
TIME_HISTORY = "time-history"
ORBITS = "orbits"
NAMES = (
    ROOT_LOCUS,
    STABILITY_MAP,
    TRANSIENT_SUMMARY,
    BIFURCATION,
    TRANSIENT_MAPS,
    ONSET_CURVES,
    PROBABILITY,
    TIME_HISTORY,
    ORBITS,
)
FORMATS = ("png", "svg")
DPI = 120  # a 10 x 6.2 in figure is 1200 x 744 px: readable at the README's width

STYLE = {
    "font.size": 11,
    "axes.titlesize": 11,
    "axes.labelsize": 11,
    "legend.fontsize": 9.5,
    "xtick.labelsize": 10,
    "ytick.labelsize": 10,
    "figure.titlesize": 12,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "svg.hashsalt": "brake-squeal",
}

# what a quantity is called on an axis (the key is a study's sweep key or a table column)
QUANTITY = {
    "mu": "friction coefficient μ",
    "mu_s": "static friction coefficient μ_s",
    "mu_k": "kinetic friction coefficient μ_k",
    "gamma": "Stribeck decay γ",
    "e": "contact-point offset e",
    "h": "pad thickness h",
    "m_p": "pad mass m_p",
    "m_d": "disc mass m_d",
    "I": "pad inertia I",
    "k1": "pad tangential stiffness k1",
    "k2": "pad normal stiffness k2",
    "k3": "disc normal stiffness k3",
    "k_r": "pad rotational stiffness k_r",
    "k_c": "contact stiffness k_c",
    "c1": "pad tangential damping c1",
    "c2": "pad normal damping c2",
    "c3": "disc normal damping c3",
    "c_r": "pad rotational damping c_r",
    "c_c": "contact damping c_c",
    "l0": "pre-compression l0",
    "v0": "disc speed v0",
    "t_end": "duration t_end",
    "epsilon": "tanh steepness ε",
    "regularization": "friction regularisation",
    "separation_fraction": "separation fraction",
    "stick_fraction": "stick fraction",
    "lyapunov_max": "largest Lyapunov exponent",
    "dominant_frequency_hz": "dominant frequency",
    "rms_x1": "RMS of x1 - x1*",
    "n_separations": "separations",
    "motion": "motion class",
}
SYMBOL = {"mu": "μ", "mu_s": "μ_s", "mu_k": "μ_k", "gamma": "γ", "epsilon": "ε"}
# summary metrics of a transient sweep: (column, unit); the motion class is drawn apart
METRICS = (
    ("separation_fraction", "1"),
    ("stick_fraction", "1"),
    ("lyapunov_max", "1/s"),
    ("dominant_frequency_hz", "Hz"),
    ("rms_x1", "m"),
)
MAP_METRICS = (("separation_fraction", "1"), ("stick_fraction", "1"), ("lyapunov_max", "1/s"))
# one fixed colour per motion class, the same in every figure
MOTION_COLORS = {
    "equilibrium": "#7f7f7f",
    "periodic": "#1f77b4",
    "quasi-periodic": "#2ca02c",
    "chaotic": "#d62728",
    "undetermined": "#bcbd22",
    "growing": "#ff7f0e",
    "diverged": "#9467bd",
    "failed": "#000000",
}
BRANCH_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")
STABLE_GREY = "#cfcfcf"


# ---------------------------------------------------------------------------------------
# entry points
# ---------------------------------------------------------------------------------------
def make_figures(study: Study, tables: dict[str, pd.DataFrame | None]) -> dict[str, Figure]:
    """The figures this study's tables support, by name (see the module doc).  `tables` maps
    "cea", "onsets", "transient" to the study's rows (None or empty: not there)."""
    from matplotlib import rc_context

    out: dict[str, Figure] = {}
    with rc_context(STYLE):
        cea, tr = _rows(tables, "cea"), _rows(tables, "transient")
        if cea is not None and "cea" in study.analyses:
            keys = _cea_keys(study, cea)
            if keys:
                fig = root_locus(study, cea, _rows(tables, "onsets"))
                if fig is not None:
                    out[ROOT_LOCUS] = fig
            if len(keys) >= 2 and study.sweep_mode == "grid":
                out[STABILITY_MAP] = stability_map(study, cea, _rows(tables, "onsets"))
        if tr is not None and "transient" in study.analyses:
            keys = _transient_keys(study, tr)
            if len(keys) >= 2 and study.sweep_mode == "grid":
                fig = transient_maps(study, tr)
                if fig is not None:
                    out[TRANSIENT_MAPS] = fig
            elif keys:
                out[TRANSIENT_SUMMARY] = transient_summary(study, tr)
                fig = bifurcation(study, tr)
                if fig is not None:
                    out[BIFURCATION] = fig
            elif len(tr) == 1 and not study.sample:
                fig = time_history(study, tr.iloc[0])
                if fig is not None:
                    out[TIME_HISTORY] = fig
        from ..analyses import whole_study

        for a in whole_study().values():  # onset curves, orbits: their module says what they draw
            if a.name in study.analyses and _rows(tables, a.tables[0]) is not None:
                out.update(a.draw(study, {t: _rows(tables, t) for t in tables}))
        pr = _rows(tables, "probability")
        if pr is not None and study.sample:
            fig = probability(study, pr)
            if fig is not None:
                out[PROBABILITY] = fig
    return out


def onset_curve_figures(study: Study, tables: dict[str, pd.DataFrame | None]) -> dict[str, Figure]:
    """The onset curves over the stability map when the study's CEA grid is the curves' plane
    (and its onset axis their y), else on their own."""
    oc, cea, s = tables["onset_curve"], tables.get("cea"), study.onset_curve
    keys = _cea_keys(study, cea) if cea is not None and "cea" in study.analyses else []
    if (
        study.sweep_mode == "grid"
        and len(keys) == 2
        and set(keys) == {s["x"], s["y"]}
        and _onset_axis(study, keys) == s["y"]
    ):
        return {ONSET_CURVES: stability_map(study, cea, tables.get("onsets"), curves=oc)}
    return {ONSET_CURVES: onset_curves_figure(study, oc)}


def orbits_figures(study: Study, tables: dict[str, pd.DataFrame | None]) -> dict[str, Figure]:
    tr = tables.get("transient")
    return {ORBITS: orbits_figure(study, tables["orbits"], tr if "transient" in study.analyses else None)}


def write_figures(
    study: Study,
    tables: dict[str, pd.DataFrame | None],
    out_dir: Path,
    formats: tuple[str, ...] = FORMATS,
    dpi: int = DPI,
) -> list[Path]:
    """Write the study's figures to out_dir as <name>.png and <name>.svg (atomically), drop
    figure files of kinds the study no longer has, and return the paths written."""
    out_dir = Path(out_dir)
    written = []
    figs = make_figures(study, tables)
    rendered = render_all([(name, fmt) for name in figs for fmt in formats], figs, dpi)
    for name in figs:
        for fmt in formats:
            path = out_dir / f"{name}.{fmt}"
            data = rendered[name, fmt]
            try:
                atomic_write_bytes(path, data)
            except OSError as e:  # disk full, ...: a write's error names no file
                raise OSError(e.errno, e.strerror or str(e), str(path)) from None
            written.append(path)
    for name in NAMES:  # a figure of an earlier version of the study that this one does not have
        for fmt in FORMATS:
            p = out_dir / f"{name}.{fmt}"
            if p not in written:
                p.unlink(missing_ok=True)
    return written


def render_all(jobs: list[tuple[str, str]], figs: dict[str, Figure], dpi: int = DPI) -> dict[tuple[str, str], bytes]:
    """The bytes of each (figure name, format) of `jobs`.  With two or more of them and a
    second core, every other one is rendered in a process forked from this one (it inherits
    the figures; only the bytes come back through a pipe) while this process renders the
    rest: a study's PNG and SVG files in about half the time.  What the child did not hand
    back whole (it failed, was killed) is rendered here."""

    def here(js) -> dict:
        return {j: render(figs[j[0]], j[1], dpi) for j in js}

    if len(jobs) < 2 or (os.cpu_count() or 1) < 2 or not hasattr(os, "fork"):
        return here(jobs)
    theirs, mine = jobs[1::2], jobs[0::2]
    try:
        r, w = os.pipe()
    except OSError:  # no file descriptors left: everything here
        return here(jobs)
    from .views import release_freed_memory

    release_freed_memory()  # the child's pages are the client's: not the figures' freed temporaries too
    try:
        pid = os.fork()
    except OSError:  # no memory for a child (a big client): everything here
        os.close(r)
        os.close(w)
        return here(jobs)
    if pid == 0:  # the child: render, hand the bytes over, exit without running any cleanup
        code = 1
        try:
            os.close(r)
            with os.fdopen(w, "wb") as f:
                pickle.dump(here(theirs), f)
            code = 0
        finally:
            os._exit(code)
    os.close(w)
    out = {}
    try:
        t0 = time.monotonic()
        out = here(mine)
        # a child that hangs (forked while another thread held a lock) is given up on: its
        # share is rendered here
        data = _read_until(r, time.monotonic() + max(CHILD_WAIT_S, 5 * (time.monotonic() - t0)))
        if data is not None:
            _, status = os.waitpid(pid, 0)
            pid = None
            if status == 0:
                out.update(pickle.loads(data))
    finally:
        os.close(r)
        if pid is not None:  # interrupted, or the child hangs: it goes
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
    rest = here([j for j in jobs if j not in out])
    return {j: out[j] if j in out else rest[j] for j in jobs}


# the longest a figure-rendering child is waited for beyond five times the parent's own share
CHILD_WAIT_S = 60.0


def _read_until(fd: int, deadline: float) -> bytes | None:
    """Everything from the pipe `fd` up to its end, or None if it has not ended by `deadline`
    (time.monotonic())."""
    chunks = []
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        ready, _, _ = select.select([fd], [], [], left)
        if not ready:
            continue
        b = os.read(fd, 1 << 20)
        if not b:
            return b"".join(chunks)
        chunks.append(b)


def render(fig: Figure, fmt: str = "png", dpi: int = DPI) -> bytes:
    buf = io.BytesIO()
    meta = {"Date": None} if fmt == "svg" else {"Software": None} if fmt == "png" else None
    from matplotlib import rc_context

    with rc_context(STYLE):
        fig.savefig(buf, format=fmt, dpi=dpi, metadata=meta)
    return buf.getvalue()


# ---------------------------------------------------------------------------------------
# labels, units, titles
# ---------------------------------------------------------------------------------------
def _rows(tables, name) -> pd.DataFrame | None:
    df = tables.get(name)
    return df if df is not None and not df.empty else None


def unit_of(key: str) -> str:
    if key.startswith("initial."):
        key = "init_" + key.split(".", 1)[1]
    return UNITS.get(key, squeal.UNITS.get(key, "1"))


def _display_scale(unit: str, values) -> tuple[float, str]:
    """Lengths in mm or um where that reads better; everything else in SI."""
    v = np.abs(np.asarray(values, float))
    v = v[np.isfinite(v) & (v > 0)]
    if unit == "m" and v.size:
        top = float(v.max())
        if top < 1e-3:
            return 1e6, "µm"
        if top < 1.0:
            return 1e3, "mm"
    return 1.0, unit


def quantity(key: str) -> str:
    if key.startswith("initial.") or key.startswith("init_"):
        s = key.split(".", 1)[1] if "." in key else key[5:]
        return f"initial {s} offset"
    return QUANTITY.get(key, squeal.DESCRIPTIONS.get(key, key))


def axis_label(key: str, unit: str | None = None) -> str:
    """'quantity [unit]' (unit '1' for a dimensionless quantity, as in the tables)."""
    return f"{quantity(key)} [{unit if unit is not None else unit_of(key)}]"


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _fixed(study: Study, swept: set[str]) -> str:
    """The fixed values a reader needs to set a figure beside the paper's: the preset and
    the friction law with its coefficients (those not swept)."""
    law = squeal.law_fields(study.friction)
    coeffs = ", ".join(
        f"{SYMBOL.get(k, k)} = {_fmt(study.model[k])}{'' if unit_of(k) == '1' else ' ' + unit_of(k)}"
        for k in law
        if k not in swept
    )
    out = f"preset {study.preset}, {study.friction} friction" + (f" ({coeffs})" if coeffs else "")
    if "transient" in study.analyses:  # what a transient's outcome depends on besides the model
        tr = study.transient
        reg = tr["regularization"] + (f" (ε = {_fmt(tr['epsilon'])} s/m)" if tr["regularization"] == "tanh" else "")
        out += (f"; t_end = {_fmt(tr['t_end'])} s" if "t_end" not in swept else "") + (
            f", {reg} regularisation" if "regularization" not in swept else ""
        )
    return out


def _title(fig: Figure, study: Study, swept: set[str], extra: str = "") -> None:
    desc = textwrap.fill(study.description or study.name, 95)
    sub = _fixed(study, swept) + (f"; {extra}" if extra else "")
    fig.suptitle(f"{desc}\n{textwrap.fill(sub, 110)}", fontsize=STYLE["figure.titlesize"])


def _is_log(vals: np.ndarray) -> bool:
    """A log axis for positive values over more than a decade that are spaced more evenly in
    log than linearly (k1 = 1e5, 3e5, 1e6, 3e6; k_c = logspace(6, 10))."""
    v = np.unique(np.asarray(vals, float))
    if len(v) < 3 or np.any(v <= 0) or v[-1] / v[0] < 20:
        return False
    cv = lambda d: float(np.std(d) / np.mean(d))
    return cv(np.diff(np.log(v))) < cv(np.diff(v))


def _edges(v: np.ndarray, log: bool) -> np.ndarray:
    """Cell edges around sorted centres (midpoints, geometric on a log axis)."""
    v = np.asarray(v, float)
    if len(v) == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if log else np.array([v[0] - 0.5, v[0] + 0.5])
    w = np.log(v) if log else v
    mid = (w[1:] + w[:-1]) / 2
    e = np.r_[2 * w[0] - mid[0], mid, 2 * w[-1] - mid[-1]]
    return np.exp(e) if log else e


def _slice(df: pd.DataFrame, study: Study, keys: list[str], col) -> tuple[pd.DataFrame, list[str]]:
    """Rows at one value of each swept key in `keys` (the value nearest the study's base
    value, or the first one); returns the rows and the 'key = value' texts."""
    texts = []
    for k in keys:
        if not all(isinstance(v, (int, float)) for v in study.sweep[k]):
            at = study.sweep[k][0]
            df = df[df[col(k)] == at]
            texts.append(f"{k} = {at}")
            continue
        vals = np.asarray(study.sweep[k], float)
        base = study.model.get(k, vals[0])
        at = float(vals[np.argmin(np.abs(vals - base))])
        df = df[np.isclose(df[col(k)].to_numpy(float), at)]
        s, u = _display_scale(unit_of(k), [at])
        texts.append(f"{SYMBOL.get(k, k)} = {_fmt(at * s)}{'' if u == '1' else ' ' + u}")
    return df, texts


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _scaled_axis(ax, which: str, key: str, values, log: bool = False, ticks_at_values: bool = False) -> float:
    """Label an axis for a sweep key; returns the factor to multiply its data by.  With
    ticks_at_values a short irregular sweep (initial offsets 15, 30, 46, 92 um) is ticked at
    its own values."""
    s, u = _display_scale(unit_of(key), values)
    v = np.abs(np.asarray(values, float))
    v = v[np.isfinite(v) & (v > 0)]
    if not log and u not in ("1", "µm", "mm") and v.size and v.max() >= 1e4:
        # 1e7..1.5e8 N/m on a linear axis: the power of ten in the label, not as an offset
        # text at the axis' end that a reader at README size misses
        p = int(math.floor(math.log10(float(v.max()))))
        s, u = s * 10.0**-p, f"10{str(p).translate(_SUPERSCRIPT)} {u}"
    (ax.set_xlabel if which == "x" else ax.set_ylabel)(axis_label(key, u))
    if log:
        (ax.set_xscale if which == "x" else ax.set_yscale)("log")
    v = np.unique(np.asarray(values, float))
    if ticks_at_values and not log and len(v) <= 8:
        (ax.set_xticks if which == "x" else ax.set_yticks)(v * s, [f"{x:.3g}" for x in v * s])
    return s


# ---------------------------------------------------------------------------------------
# CEA
# ---------------------------------------------------------------------------------------
def _cea_keys(study: Study, cea: pd.DataFrame) -> list[str]:
    return [k for k in study.sweep if k in cea.columns and k in study.model]


def _onset_axis(study: Study, keys: list[str]) -> str | None:
    return study.cea.get("onset_axis") or (keys[-1] if keys else None)


def _clamped(lam: np.ndarray) -> np.ndarray:
    """Real parts below the eigensolver's numerical zero drawn as 0."""
    return np.where(np.abs(lam.real) <= squeal.UNSTABLE_RTOL * np.abs(lam), 0.0, lam.real) + 1j * lam.imag


def _locus_data(study: Study, cea: pd.DataFrame) -> tuple[str, np.ndarray, np.ndarray, list[str]] | None:
    """(parameter, values (n,), tracked eigenvalues (n, 4), slice texts).  Along the onset axis
    (one swept parameter, or a zip line) the stored `branch` column gives the branches; for a
    grid the locus runs along the first other swept parameter at the onset axis' base value,
    so the branches are tracked along it here."""
    keys = _cea_keys(study, cea)
    axis = _onset_axis(study, keys)
    if study.sweep_mode == "grid" and len(keys) >= 2:
        along = [k for k in keys if k != axis][0]
        rows, texts = _slice(cea, study, [k for k in keys if k != along], lambda k: k)
        rows = rows.sort_values([along, "mode"])
        if rows[along].nunique() < 2:
            return None
        lam = (rows["real"].to_numpy() + 1j * rows["imag"].to_numpy()).reshape(-1, 4)
        vals = rows[along].to_numpy(float)[::4]
        tracked, _ = squeal.track(_clamped(lam))
        return along, vals, tracked, texts
    along = keys[0] if study.sweep_mode == "zip" else axis
    line = cea[cea["line"] == cea["line"].min()]
    if line[along].nunique() < 2:
        return None
    vals = np.sort(line[along].unique().astype(float))
    tracked = np.full((len(vals), 4), np.nan + 0j)
    idx = np.searchsorted(vals, line[along].to_numpy(float))
    tracked[idx, line["branch"].to_numpy(int)] = line["real"].to_numpy() + 1j * line["imag"].to_numpy()
    return along, vals, _clamped(tracked), []


def root_locus(study: Study, cea: pd.DataFrame, onsets: pd.DataFrame | None) -> Figure | None:
    d = _locus_data(study, cea)
    if d is None:
        return None
    along, x, lam, texts = d
    fig = Figure(figsize=(10, 6.8), layout="constrained")
    ax_re, ax_f = fig.subplots(2, 1, sharex=True)
    log = _is_log(x)
    s = _scaled_axis(ax_f, "x", along, x, log)
    xs = x * s
    handles = []
    for b in range(lam.shape[1]):
        re, f = lam[:, b].real, lam[:, b].imag / (2 * np.pi)
        c = BRANCH_COLORS[b % len(BRANCH_COLORS)]
        f0 = f[np.isfinite(f)][0] if np.isfinite(f).any() else math.nan
        label = f"branch {b + 1} ({f0:.0f} Hz at start)"
        ax_re.plot(xs, re, color=c, lw=1.8, label=label)
        ax_f.plot(xs, f, color=c, lw=1.8)
        handles.append(Line2D([], [], color=c, lw=1.8, label=label))
    # the parameter ranges where some branch is unstable, shaded on both axes
    unst = np.nanmax(lam.real, axis=1) > 0
    for a, b in _runs(unst):
        lo = (xs[a - 1] + xs[a]) / 2 if a > 0 else xs[0]
        hi = (xs[b] + xs[b + 1]) / 2 if b + 1 < len(xs) else xs[-1]
        for ax in (ax_re, ax_f):
            ax.axvspan(lo, hi, color="#d62728", alpha=0.10, lw=0)
    if unst.any():
        handles.append(Patch(color="#d62728", alpha=0.10, label="unstable (some Re λ > 0)"))
    ax_re.axhline(0, color="k", lw=0.8)
    ax_re.set_ylabel("real part Re(λ) [1/s]")
    ax_f.set_ylabel("frequency Im(λ)/2π [Hz]")
    if onsets is not None and "axis" in onsets:
        on = onsets[(onsets["axis"] == along) & np.isfinite(onsets["value"].to_numpy(float))]
        if study.sweep_mode == "grid" and len(_cea_keys(study, cea)) >= 2:
            on = on.iloc[0:0]  # onsets of a grid run along the other axis (drawn on the stability map)
        on = on.sort_values("value").drop_duplicates("value")
        for i, (_, r) in enumerate(on.head(8).iterrows()):
            v = float(r["value"]) * s
            for ax in (ax_re, ax_f):
                ax.axvline(v, color="k", ls="--", lw=1)
            s2, u = _display_scale(unit_of(along), x)
            ax_re.annotate(
                f"{SYMBOL.get(along, along)}_c = {float(r['value']) * s2:.4g}{'' if u == '1' else ' ' + u}\n"
                f"({r['direction']}, {float(r['frequency_hz']):.0f} Hz)",
                xy=(v, 0.96 - 0.16 * (i % 3)),
                xycoords=("data", "axes fraction"),
                xytext=(4, 0),
                textcoords="offset points",
                va="top",
                fontsize=9.5,
                bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.85),
            )
        if len(on):
            handles.append(Line2D([], [], color="k", ls="--", lw=1, label="onset (root-found)"))
    fig.legend(handles=handles, loc="outside right center")
    ax_re.set_title(f"Root loci along {quantity(along)}" + (f" at {', '.join(texts)}" if texts else ""))
    _title(fig, study, {along} | set(study.sweep))
    return fig


def _runs(flag: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [a, b] (inclusive) where flag is true."""
    out, start = [], None
    for i, f in enumerate(flag):
        if f and start is None:
            start = i
        if not f and start is not None:
            out.append((start, i - 1))
            start = None
    if start is not None:
        out.append((start, len(flag) - 1))
    return out


def _max_real(cea: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """The largest real part of each point, with its swept values."""
    # real parts of modes that are not unstable (numerical zeros of an undamped system) count as 0
    re = np.array(cea["real"].to_numpy(float))
    np.minimum(re, 0.0, out=re, where=~cea["unstable"].to_numpy(bool))  # in place: no 4e6-element temporary
    n = len(cea)
    # a study's table: each point's modes 1-4 in consecutive rows, one point's swept values on
    # them: a reshape instead of grouping 4e6 rows by run_id (which a big map's figure frame
    # does not carry: 4e6 Python strings)
    if n % 4 == 0 and "mode" in cea and (cea["mode"].to_numpy().reshape(-1, 4) == np.arange(1, 5)).all():
        blocks = {k: cea[k].to_numpy().reshape(-1, 4) for k in keys}
        if all((b == b[:, :1]).all() for b in blocks.values()):
            return pd.DataFrame(
                {"max_real": np.fmax.reduce(re.reshape(-1, 4), axis=1), **{k: b[:, 0] for k, b in blocks.items()}}
            )
    g = cea.assign(_re=re).groupby("run_id")
    return g.agg(max_real=("_re", "max"), **{k: (k, "first") for k in keys})


def _draw_curves(ax, study: Study, oc: pd.DataFrame, sx: float, sy: float) -> None:
    """The onset curves of onset_curve.parquet, special points marked (the legend picks them up)."""
    xk, yk = study.onset_curve["x"], study.onset_curve["y"]
    colors = ("#000000", "#d62728", "#1f77b4", "#9467bd", "#8c564b")
    for ci, c in oc.groupby("curve", sort=True):
        c = c.sort_values("index")
        f = c.loc[c["kind"] == "onset", "frequency_hz"]
        f = float(f.iloc[0]) if len(f) else float(c["frequency_hz"].iloc[0])
        ax.plot(
            c[xk].to_numpy(float) * sx,
            c[yk].to_numpy(float) * sy,
            color=colors[int(ci) % len(colors)],
            lw=1.6,
            zorder=4,
            label=f"onset curve {int(ci)} ({f:.0f} Hz at its start)",
        )
    for kind, style in (
        ("onset", dict(marker="*", s=90, color="#ffbf00", edgecolor="k", lw=0.6)),
        ("turning_point", dict(marker="^", s=40, color="white", edgecolor="k", lw=0.8)),
        ("second_pair", dict(marker="D", s=30, color="#ff7f0e", edgecolor="k", lw=0.6)),
    ):
        k = oc[oc["kind"] == kind]
        if len(k):
            label = {
                "onset": "start (an onset the root finder found)",
                "turning_point": f"turning point (d{xk} changes sign)",
                "second_pair": "a second pair critical",
            }[kind]
            ax.scatter(k[xk].to_numpy(float) * sx, k[yk].to_numpy(float) * sy, zorder=5, label=label, **style)


def onset_curves_figure(study: Study, oc: pd.DataFrame) -> Figure:
    s = study.onset_curve
    xk, yk = s["x"], s["y"]
    fig = Figure(figsize=(9, 6.8), layout="constrained")
    ax = fig.subplots()
    xr, yr = np.asarray(s["x_range"], float), np.asarray(s["y_range"], float)
    sx = _scaled_axis(ax, "x", xk, xr, s["x_scale"] == "log")
    sy = _scaled_axis(ax, "y", yk, yr, s["y_scale"] == "log")
    _draw_curves(ax, study, oc, sx, sy)
    ax.set_xlim(xr * sx)
    ax.set_ylim(yr * sy)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=2, frameon=False, markerscale=1.4)
    ax.set_title(f"Onset curves over ({quantity(xk)}, {quantity(yk)})")
    _title(fig, study, {xk, yk})
    return fig


# markers of the special points along an orbit branch
ORBIT_LABELS = {
    "hopf": ("*", "Hopf point"),
    "fold": ("D", "fold"),
    "period_doubling": ("s", "period doubling"),
    "neimark_sacker": ("h", "Neimark-Sacker"),
    "grazing": ("v", "grazing (separation begins)"),
    "stick_onset": ("^", "stick onset"),
    "stick_end": ("<", "stick end"),
    "reversal": (">", "slip reversal begins"),
}


ORBIT_COLORS = ("#222222", "#8c564b", "#e377c2", "#17becf")  # branches (apart from the motion colours)
NEUTRAL_TOL = 1e-4  # a largest non-trivial multiplier this close to 1: a neutral orbit (a centre's family)


def orbits_figure(study: Study, orb: pd.DataFrame, tr: pd.DataFrame | None) -> Figure:
    """The branches of orbits.parquet against the continued parameter: the largest deviation of
    x1 from the equilibrium (top) and the frequency (bottom); stable orbits solid, unstable
    dashed, neutral ones (largest non-trivial multiplier 1, e.g. the family of a linear
    centre) dotted, special points marked; the peak deviation and dominant frequency of each
    brute-force transient of the same parameter (its analysis window) drawn under them, as
    rings in the colour of its motion class."""
    k = study.orbits["parameter"]
    fig = Figure(figsize=(10, 7.4), layout="constrained")
    ax, axf = fig.subplots(2, 1, sharex=True, height_ratios=(2.2, 1))
    lo, hi = study.orbits["range"]
    sx = _scaled_axis(axf, "x", k, np.array([lo, hi]), False)
    amp = orb["amplitude_x1"].to_numpy(float)
    has_tr = tr is not None and k in tr and tr[k].nunique() > 1
    peaks = tr["peak_x1"].to_numpy(float) if has_tr else np.array([])
    sy, du = _display_scale("m", np.concatenate([amp, peaks]))
    handles = []
    if has_tr:
        mo = tr["motion"].astype(str).to_numpy()
        ring = dict(
            s=46, facecolors="none", edgecolors=[MOTION_COLORS.get(m, "k") for m in mo], linewidths=1.4, zorder=5
        )
        ax.scatter(tr[k].to_numpy(float) * sx, peaks * sy, **ring)
        axf.scatter(tr[k].to_numpy(float) * sx, tr["dominant_frequency_hz"].to_numpy(float), **ring)
        handles += [
            Line2D(
                [],
                [],
                ls="",
                marker="o",
                markerfacecolor="none",
                markeredgecolor=MOTION_COLORS.get(m, "k"),
                markersize=7,
                label=f"transient: {m}",
            )
            for m in squeal.MOTIONS
            if m in set(mo)
        ]
    for b, g in orb.groupby("branch", sort=True):
        g = g.sort_values("index")
        x, y, f = g[k].to_numpy(float) * sx, g["amplitude_x1"].to_numpy(float) * sy, g["frequency_hz"].to_numpy(float)
        st = g["stable"].to_numpy(bool)
        neutral = np.abs(g["max_multiplier"].to_numpy(float) - 1.0) <= NEUTRAL_TOL
        color = ORBIT_COLORS[int(b) % len(ORBIT_COLORS)]
        for i in range(len(g) - 1):  # a segment's style: both its ends stable, neutral, else unstable
            ls = "-" if st[i] and st[i + 1] else (":" if neutral[i] and neutral[i + 1] else "--")
            ax.plot(x[i : i + 2], y[i : i + 2], ls=ls, color=color, lw=1.8, zorder=3)
            axf.plot(x[i : i + 2], f[i : i + 2], ls=ls, color=color, lw=1.6, zorder=3)
        if len(g) == 1:
            ax.plot(x, y, "o" if st[0] else "x", color=color, zorder=3)
        if orb["branch"].nunique() > 1:
            handles.append(Line2D([], [], color=color, lw=1.8, label=f"branch {b}"))
        for lab, (m, _) in ORBIT_LABELS.items():
            sel = g["label"].to_numpy(str) == lab
            if sel.any():
                ax.scatter(x[sel], y[sel], marker=m, s=80, facecolor="white", edgecolor="k", lw=1.0, zorder=6)
    mm = orb["max_multiplier"].to_numpy(float)
    kinds = [
        ("-", "stable orbit", orb["stable"].to_numpy(bool).any()),
        ("--", "unstable orbit", (~orb["stable"].to_numpy(bool) & (np.abs(mm - 1) > NEUTRAL_TOL)).any()),
        (":", "neutral orbit (multiplier 1)", (np.abs(mm - 1) <= NEUTRAL_TOL).any()),
    ]
    handles += [Line2D([], [], color="k", lw=1.5, ls=ls, label=t) for ls, t, present in kinds if present]
    present = set(orb["label"].astype(str))
    handles += [
        Line2D([], [], ls="", marker=m, markerfacecolor="white", markeredgecolor="k", markersize=8, label=t)
        for lab, (m, t) in ORBIT_LABELS.items()
        if lab in present
    ]
    ax.set_ylabel(f"largest |x1 - x1*| over a period [{du}]")
    axf.set_ylabel("frequency [Hz]")
    ax.set_xlim(lo * sx, hi * sx)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.set_title(
        f"Limit cycles against {quantity(k)} (shooting, Floquet multipliers)"
        + ("; rings: transients" if has_tr else "")
    )
    _title(fig, study, {k})
    return fig


def stability_map(
    study: Study, cea: pd.DataFrame, onsets: pd.DataFrame | None, curves: pd.DataFrame | None = None
) -> Figure:
    keys = _cea_keys(study, cea)
    yk = _onset_axis(study, keys)
    xk = [k for k in keys if k != yk][0]
    others = [k for k in keys if k not in (xk, yk)]
    mr = _max_real(cea, keys)
    mr, texts = _slice(mr, study, others, lambda k: k)
    grid = mr.pivot_table(index=yk, columns=xk, values="max_real")
    x, y, z = grid.columns.to_numpy(float), grid.index.to_numpy(float), grid.to_numpy(float)
    fig = Figure(figsize=(9, 6.8), layout="constrained")
    ax = fig.subplots()
    xlog, ylog = _is_log(x), _is_log(y)
    if curves is not None:  # the [onset_curve] section says how its plane is drawn
        xlog, ylog = study.onset_curve["x_scale"] == "log", study.onset_curve["y_scale"] == "log"
    sx = _scaled_axis(ax, "x", xk, x, xlog)
    sy = _scaled_axis(ax, "y", yk, y, ylog)
    zmax = float(np.nanmax(z)) if np.any(z > 0) else 1.0
    cmap = colormaps["viridis"].with_extremes(under=STABLE_GREY, bad="white")
    norm = Normalize(vmin=zmax * 1e-9, vmax=zmax)
    zz = np.where(z > 0, z, -1.0)  # stable points fall below vmin: grey
    mesh = ax.pcolormesh(
        _edges(x, xlog) * sx,
        _edges(y, ylog) * sy,
        np.ma.masked_invalid(np.where(np.isnan(z), np.nan, zz)),
        cmap=cmap,
        norm=norm,
        shading="flat",
        rasterized=True,
    )
    cb = fig.colorbar(mesh, ax=ax, pad=0.02)
    cb.set_label("largest real part Re(λ) [1/s]")
    ax.grid(False)
    handles = [Patch(facecolor=STABLE_GREY, edgecolor="k", lw=0.5, label="stable (Re λ ≤ 0)")]
    if onsets is not None and "axis" in onsets:
        on = onsets[(onsets["axis"] == yk) & np.isfinite(onsets["value"].to_numpy(float))]
        on, _ = _slice(on, study, others, lambda k: k)
        for direction, style in (
            ("destabilising", dict(marker="o", s=16, facecolor="white", edgecolor="k", lw=0.6)),
            ("stabilising", dict(marker="x", s=18, color="#d62728", lw=1.0)),
        ):
            o = on[on["direction"] == direction]
            if len(o):
                ax.scatter(
                    o[xk].to_numpy(float) * sx,
                    o["value"].to_numpy(float) * sy,
                    zorder=3,
                    **style,
                    label=f"onset, {direction} as {SYMBOL.get(yk, yk)} rises",
                )
        h, _ = ax.get_legend_handles_labels()
        handles += h
    if curves is not None:
        n = len(ax.get_legend_handles_labels()[0])
        _draw_curves(ax, study, curves, sx, sy)
        handles += ax.get_legend_handles_labels()[0][n:]
    # below the map and its colour bar, inside the canvas (constrained layout makes room)
    fig.legend(handles=handles, loc="outside lower center", ncol=2, frameon=False, markerscale=1.8)
    ax.set_xlim(_edges(x, xlog)[[0, -1]] * sx)
    ax.set_ylim(_edges(y, ylog)[[0, -1]] * sy)
    ax.set_title(f"Stability map over ({quantity(xk)}, {quantity(yk)})" + (f" at {', '.join(texts)}" if texts else ""))
    _title(fig, study, set(keys))
    return fig


# ---------------------------------------------------------------------------------------
# transients
# ---------------------------------------------------------------------------------------
def column(key: str) -> str:
    """The transient.parquet column of a sweep key."""
    return "init_" + key.split(".", 1)[1] if key.startswith("initial.") else key


def _transient_keys(study: Study, tr: pd.DataFrame) -> list[str]:
    return [k for k in study.sweep if column(k) in tr.columns and tr[column(k)].nunique() > 1]


def _numeric(s: pd.Series) -> bool:
    return pd.api.types.is_numeric_dtype(s)


def _xpos(ax, key: str, values: pd.Series) -> tuple[np.ndarray, float]:
    """Positions on the x axis for a sweep key (categories of a text key at 0, 1, ...)."""
    if _numeric(values):
        v = values.to_numpy(float)
        return v, _scaled_axis(ax, "x", key, v, _is_log(v))
    cats = list(dict.fromkeys(values.tolist()))
    ax.set_xticks(range(len(cats)), cats)
    ax.set_xlabel(f"{quantity(key)}")
    return np.array([cats.index(v) for v in values], float), 1.0


def _motion_legend(present) -> list[Patch]:
    return [Patch(facecolor=MOTION_COLORS.get(m, "k"), label=m) for m in squeal.MOTIONS if m in set(present)]


def _along_first_key(study: Study, tr: pd.DataFrame) -> tuple[list[str], pd.DataFrame, list[str]]:
    """The swept keys, the rows sorted along the first (in a grid, the slice at the other
    keys' chosen values) and the texts that name the slice."""
    keys = _transient_keys(study, tr)
    t = tr.sort_values(column(keys[0]))
    if study.sweep_mode != "grid":
        return keys, t, []
    t, texts = _slice(t, study, keys[1:], column)
    return keys, t, texts


def transient_summary(study: Study, tr: pd.DataFrame) -> Figure:
    keys, t, texts = _along_first_key(study, tr)
    key = keys[0]
    metrics = [(m, u) for m, u in METRICS if m in t and np.isfinite(t[m].to_numpy(float)).any()]
    n = len(metrics) + 1  # + the motion class
    ncols = 2
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(11, 2.5 * nrows + 1.3), layout="constrained")
    axes = fig.subplots(nrows, ncols, sharex=True, squeeze=False).ravel()
    for ax in axes[n:]:
        ax.remove()
    for ax in axes[max(n - ncols, 0) : n]:
        ax.xaxis.set_tick_params(labelbottom=True)
    x = None
    for ax, (m, u) in zip(axes, metrics):
        x, sx = _xpos(ax, key, t[column(key)])
        v = t[m].to_numpy(float)
        sv, du = _display_scale(u, v)
        if m == "lyapunov_max" and "lyapunov_stderr" in t:
            _exponents(ax, x * sx, t, sv)
        elif study.sample:  # n samples at each value: points, not a line through them
            ax.plot(x * sx, v * sv, "o", ms=3, alpha=0.5, color="#1f77b4")
        else:
            ax.plot(x * sx, v * sv, "o-" if len(x) <= 40 else "-", ms=4, lw=1.6, color="#1f77b4")
        ax.set_ylabel(axis_label(m, du))
        if u == "1" and m.endswith("fraction"):
            ax.set_ylim(-0.03, max(1.03 * float(np.nanmax(v)), 0.05))
    ax = axes[len(metrics)]
    x, sx = _xpos(ax, key, t[column(key)])
    mo = t["motion"].astype(str).to_numpy()
    cats = [m for m in squeal.MOTIONS if m in set(mo)] + sorted(set(mo) - set(squeal.MOTIONS))
    ax.scatter(x * sx, [cats.index(m) for m in mo], c=[MOTION_COLORS.get(m, "k") for m in mo], s=30, zorder=3)
    ax.set_yticks(range(len(cats)), cats)
    ax.set_ylim(-0.6, len(cats) - 0.4)
    ax.set_ylabel(f"{quantity('motion')} [-]")
    for a in axes[max(n - ncols, 0) : n]:
        _xpos(a, key, t[column(key)])  # the x label on the bottom panels only
    for a in axes[: max(n - ncols, 0)]:
        a.set_xlabel("")
    missing = [quantity(m) for m, _ in METRICS if m in tr and not np.isfinite(tr[m].to_numpy(float)).any()]
    extra = ", ".join(texts + ([f"not computed: {', '.join(missing)}"] if missing else []))
    _title(fig, study, set(keys), extra)
    return fig


def _exponents(ax, x: np.ndarray, t: pd.DataFrame, scale: float) -> None:
    """Each run's Lyapunov exponent with its standard error as a bar, coloured by its motion
    class; a hollow marker where the exponent is within CHAOS_SIGMAS standard errors of 0."""
    lam = t["lyapunov_max"].to_numpy(float) * scale
    se = t["lyapunov_stderr"].to_numpy(float) * scale
    colors = [MOTION_COLORS.get(str(m), "k") for m in t["motion"]]
    ax.errorbar(x, lam, yerr=np.where(np.isfinite(se), se, 0.0), fmt="none", ecolor="#999999", lw=1, zorder=2)
    ok = _resolved(t).to_numpy(bool)
    ax.scatter(x[ok], lam[ok], c=[c for c, k in zip(colors, ok) if k], s=22, zorder=3)
    ax.scatter(x[~ok], lam[~ok], facecolors="none", edgecolors=[c for c, k in zip(colors, ok) if not k], s=22, zorder=3)
    ax.axhline(0.0, color="#555555", lw=0.8, ls=":")
    ax.set_title(
        f"± 1 standard error; hollow: not {CHAOS_SIGMAS:g} standard errors above 0; colour: motion class", fontsize=9
    )


Y_LEVELS = 4096  # a 6-in axis at 120 dpi is ~600 px tall: ~7 levels a pixel


def _one_per_pixel(x: np.ndarray, y: np.ndarray, cls: np.ndarray) -> np.ndarray:
    """Indices of the points a dense scatter needs, in drawing order: of the points at one x
    value, in one of Y_LEVELS bands of y and of one class (colour), only the last drawn, the
    one on top; the figure looks the same (the markers move by less than a pixel), and the
    basin study's 600,000 Poincare maxima render in a fraction of the time."""
    keep = np.flatnonzero(np.isfinite(y))  # matplotlib draws no NaN or inf anyway
    x, y, cls = x[keep], y[keep], cls[keep]
    yr = np.ptp(y) if len(y) else 0.0
    yb = (
        np.zeros(len(y), np.int64)
        if yr == 0
        else np.minimum(((y - y.min()) / yr * Y_LEVELS).astype(np.int64), Y_LEVELS)
    )
    _, xi = np.unique(x, return_inverse=True)
    _, ci = np.unique(cls.astype(str), return_inverse=True)
    key = (xi.astype(np.int64) * (Y_LEVELS + 1) + yb) * (ci.max() + 1 if len(ci) else 1) + ci
    _, last = np.unique(key[::-1], return_index=True)
    return keep[np.sort(len(key) - 1 - last)]


def bifurcation(study: Study, tr: pd.DataFrame) -> Figure | None:
    keys, t, texts = _along_first_key(study, tr)
    key = keys[0]
    if "poincare_x1" not in t:
        return None
    pc = [np.asarray(m if m is not None else [], float) for m in t["poincare_x1"]]
    if not any(len(m) for m in pc):
        return None
    fig = Figure(figsize=(10, 6), layout="constrained")
    ax = fig.subplots()
    xv, sx = _xpos(ax, key, t[column(key)])
    px = np.concatenate([np.full(len(m), v) for v, m in zip(xv, pc)])
    py = np.concatenate(pc)
    mo = np.concatenate([np.full(len(m), str(c), dtype=object) for c, m in zip(t["motion"], pc)])
    sy, du = _display_scale("m", py)
    dense = len(px) > 2000
    keep = _one_per_pixel(px, py, mo) if dense else slice(None)
    ax.scatter(
        px[keep] * sx,
        py[keep] * sy,
        s=3 if dense else 8,
        c=[MOTION_COLORS.get(m, "k") for m in mo[keep]],
        linewidths=0,
        rasterized=dense,
    )
    ax.set_ylabel(f"x1 - x1* at its maxima (Poincaré section) [{du}]")
    ax.legend(handles=_motion_legend(mo), title="motion class", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.set_title(f"Bifurcation diagram: maxima of x1 over the analysis window against {quantity(key)}")
    _title(fig, study, set(keys), ", ".join(texts))
    return fig


def transient_maps(study: Study, tr: pd.DataFrame) -> Figure | None:
    keys = _transient_keys(study, tr)
    xk, yk = keys[0], keys[1]
    t, texts = _slice(tr, study, keys[2:], column)
    xc, yc = column(xk), column(yk)
    if not (_numeric(t[xc]) and _numeric(t[yc])):
        return None
    x = np.sort(t[xc].unique().astype(float))
    y = np.sort(t[yc].unique().astype(float))
    ix = np.searchsorted(x, t[xc].to_numpy(float))
    iy = np.searchsorted(y, t[yc].to_numpy(float))

    def grid(values) -> np.ndarray:
        g = np.full((len(y), len(x)), np.nan)
        g[iy, ix] = values
        return g

    panels = [(m, u) for m, u in MAP_METRICS if m in t and np.isfinite(t[m].to_numpy(float)).any()]
    n = len(panels) + 1
    nrows = math.ceil(n / 2)
    # two maps a row; with an odd count the motion-class map takes the whole last row
    layout = [[2 * r, 2 * r + 1] for r in range(n // 2)] + ([[n - 1, n - 1]] if n % 2 else [])
    fig = Figure(figsize=(12, 4.0 * nrows + 1.2), layout="constrained")
    mosaic = fig.subplot_mosaic(layout)
    axes = [mosaic[i] for i in range(n)]
    xlog, ylog = _is_log(x), _is_log(y)
    cells = _Cells(x, y, _edges(x, xlog), _edges(y, ylog), xlog, ylog, xk, yk)
    for ax, (m, u) in zip(axes, panels):
        _metric_map(fig, ax, cells, m, u, grid(t[m].to_numpy(float)))
        if m == "lyapunov_max" and "lyapunov_stderr" in t:
            _mark_unresolved(ax, cells, grid(~_resolved(t).to_numpy(bool) * 1.0))
    _motion_map(ax=axes[len(panels)], cells=cells, mo=t["motion"].astype(str).to_numpy(), grid=grid)
    missing = [quantity(m) for m, _ in MAP_METRICS if m in tr and not np.isfinite(tr[m].to_numpy(float)).any()]
    extra = ", ".join(texts + ([f"not computed: {', '.join(missing)}"] if missing else []))
    _title(fig, study, set(keys), extra)
    return fig


@dataclass(frozen=True)
class _Cells:
    """The grid of a two-key transient map: cell centres, edges, log axes and the keys."""

    x: np.ndarray
    y: np.ndarray
    xe: np.ndarray
    ye: np.ndarray
    xlog: bool
    ylog: bool
    xk: str
    yk: str

    def axes(self, ax) -> tuple[float, float]:
        return (
            _scaled_axis(ax, "x", self.xk, self.x, self.xlog, True),
            _scaled_axis(ax, "y", self.yk, self.y, self.ylog, True),
        )


def _resolved(t: pd.DataFrame) -> pd.Series:
    """Whether each run's Lyapunov exponent is resolved as positive (the motion rule's test:
    more than CHAOS_SIGMAS standard errors above 0)."""
    lam, se = t["lyapunov_max"].astype(float), t["lyapunov_stderr"].astype(float)
    return (lam > CHAOS_SIGMAS * se) & np.isfinite(lam)


def _metric_map(fig, ax, cells: _Cells, m: str, u: str, g: np.ndarray) -> None:
    sx, sy = cells.axes(ax)
    top = float(np.nanmax(g)) if np.isfinite(g).any() else 1.0
    norm = Normalize(0.0, max(top, 0.01)) if m.endswith("fraction") else None
    mesh = ax.pcolormesh(
        cells.xe * sx, cells.ye * sy, np.ma.masked_invalid(g), cmap="viridis", norm=norm, shading="flat"
    )
    fig.colorbar(mesh, ax=ax, pad=0.02).set_label(axis_label(m, u))
    ax.set_title(quantity(m))
    ax.grid(False)
    if g.size <= 30:  # few cells: their values written in
        for (j, i), val in np.ndenumerate(g):
            if np.isfinite(val):
                light = mesh.norm(val) < 0.6 if mesh.norm.vmax > mesh.norm.vmin else True
                ax.text(
                    cells.x[i] * sx,
                    cells.y[j] * sy,
                    f"{val:.2g}",
                    ha="center",
                    va="center",
                    fontsize=9,
                    color="white" if light else "black",
                )
    fin = g[np.isfinite(g)]
    if g.size > 30 and fin.size and np.all(fin == fin[0]):
        ax.text(
            0.5, 0.5, f"{fin[0]:.3g} at every point", transform=ax.transAxes, ha="center", va="center", color="white"
        )


def _mark_unresolved(ax, cells: _Cells, unresolved: np.ndarray) -> None:
    """Hatch the cells whose exponent is within CHAOS_SIGMAS standard errors of 0: their colour
    is not a measured positive exponent."""
    if not np.nansum(unresolved):
        return
    sx, sy = cells.axes(ax)
    ax.pcolor(
        cells.xe * sx,
        cells.ye * sy,
        np.ma.masked_where(~(unresolved > 0), unresolved),
        hatch="///",
        alpha=0.0,
        shading="flat",
    )
    ax.set_title(f"{quantity('lyapunov_max')} (hatched: within {CHAOS_SIGMAS:g} standard errors of 0)", fontsize=10)


def _motion_map(ax, cells: _Cells, mo: np.ndarray, grid) -> None:
    sx, sy = cells.axes(ax)
    cats = [m for m in squeal.MOTIONS if m in set(mo)] + sorted(set(mo) - set(squeal.MOTIONS))
    cmap = ListedColormap([MOTION_COLORS.get(c, "k") for c in cats])
    norm = BoundaryNorm(np.arange(len(cats) + 1) - 0.5, len(cats))
    ax.pcolormesh(
        cells.xe * sx,
        cells.ye * sy,
        np.ma.masked_invalid(grid([cats.index(m) for m in mo])),
        cmap=cmap,
        norm=norm,
        shading="flat",
        edgecolors="white",
        linewidth=0.3,
    )
    # the legend sits above the map, where the other panels have their titles
    ax.legend(
        handles=_motion_legend(mo),
        title="motion class",
        loc="lower center",
        bbox_to_anchor=(0.5, 1.0),
        ncol=min(len(cats), 4),
        frameon=False,
        borderaxespad=0.2,
    )
    ax.grid(False)


# ---------------------------------------------------------------------------------------
# Sampled studies
# ---------------------------------------------------------------------------------------
OUTCOME_COLORS = {"separation": "#9467bd", "stick": "#8c564b", "cea_unstable": "#e377c2", "unstable": "#e377c2"}
OUTCOME_LABELS = {
    "separation": "sustained separation (separation fraction > 0)",
    "stick": "stick (stick fraction > 0)",
    "cea_unstable": "linearly unstable (CEA)",
    "unstable": "linearly unstable (CEA)",
}


PROB_MARKERS = ("o", "s", "^", "D", "v", "P", "X")
PROB_DASHES = ("-", "--", "-.", ":")


def probability(study: Study, pr: pd.DataFrame) -> Figure | None:
    """Probability of each outcome against the first swept key (the others at one value),
    with the 95 % Wilson interval as a band: the outcomes (separation, stick, CEA) on the
    left, the motion classes on the right (transients only)."""
    keys = [k for k in study.sweep if column(k) in pr.columns and pr[column(k)].nunique() > 1]
    if not keys:
        return None
    key = keys[0]
    t = pr.sort_values(["outcome", column(key)], kind="stable")
    if study.sweep_mode == "grid":
        t, texts = _slice(t, study, keys[1:], column)
    else:
        texts = []
    t = t[t["n"] > 0]
    if t.empty:
        return None
    motions = t[t["outcome"].str.startswith("motion:")]
    present = [m for m in squeal.MOTIONS if (motions.loc[motions["outcome"] == f"motion:{m}", "count"] > 0).any()]
    fig = Figure(figsize=(12 if present else 10, 6), layout="constrained")
    axes = fig.subplots(1, 2 if present else 1, sharey=True, squeeze=False).ravel()

    def band(ax, rows, color, label, i):
        """One outcome's line; each of a panel has its own marker and dash, larger ones
        first, so that lines on one another (all at 0) stay apart to the eye."""
        x, sx = _xpos(ax, key, rows[column(key)])
        ax.fill_between(x * sx, rows["ci_low"], rows["ci_high"], color=color, alpha=0.2, linewidth=0)
        ax.plot(
            x * sx,
            rows["probability"],
            marker=PROB_MARKERS[i % len(PROB_MARKERS)],
            ms=9 - 1.5 * (i % 4),
            ls=PROB_DASHES[i % len(PROB_DASHES)],
            lw=1.6,
            color=color,
            label=label,
            zorder=3 + i,
        )

    for i, o in enumerate(("separation", "stick", "cea_unstable", "unstable")):
        rows = t[t["outcome"] == o]
        if len(rows):
            band(axes[0], rows, OUTCOME_COLORS[o], OUTCOME_LABELS[o], i)
    axes[0].set_ylabel("probability over the samples [1]")
    axes[0].set_ylim(-0.03, 1.03)
    axes[0].legend(loc="best")
    axes[0].set_title("outcomes (band: 95 % Wilson interval)")
    if present:
        for i, m in enumerate(present):
            band(axes[1], motions[motions["outcome"] == f"motion:{m}"], MOTION_COLORS.get(m, "k"), m, i)
        axes[1].legend(title="motion class", loc="best")
        axes[1].set_title("motion class")
    n = sorted(set(t["n"]))
    sm = study.sample
    what = ", ".join(sorted(k for k in sm["dists"]))
    extra = (
        f"{sm['n']} samples a point ({sm['method']}, seed {sm['seed']}) of {what}"
        + (f"; n counted {n[0]}..{n[-1]}" if len(n) > 1 else "")
        + (", " + ", ".join(texts) if texts else "")
    )
    _title(fig, study, set(keys) | set(sm["dists"]), extra)
    return fig


def time_history(study: Study, row: pd.Series) -> Figure | None:
    """A single run (no swept parameter, as Fig. 7a/b): the four DOFs' deviations from the
    equilibrium against time and the phase portrait of x1, as the paper draws them.  The
    tables hold no time series, so the run is computed again from its specification (runs are
    deterministic: the same run_id gives bit-identical results); a run whose recomputation
    does not reproduce its row (events, steps) is not drawn."""
    from ..study.schema import transient_runs

    runs = [r for r in transient_runs(study) if r.run_id == row["run_id"]]
    if not runs or row.get("status") != "ok":
        return None
    r = runs[0]
    p = squeal.Params.of(r.model)
    law = squeal.make_law(r.friction, **{k: r.model[k] for k in squeal.law_fields(r.friction)})
    res = squeal.simulate(p, law, r.spec.solver_options(), initial=r.spec.initial)
    if not res.ok or len(res.events.t) != int(row["n_events"]) or res.steps != int(row["steps"]):
        return None
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    grid = fig.add_gridspec(4, 2, width_ratios=(2.2, 1))
    t_ms = res.t * 1e3
    for i, d in enumerate(squeal.DOFS):
        ax = fig.add_subplot(grid[i, 0])
        dev = res[d] - res.x_eq[i]
        unit = squeal.STATE_UNITS[i]
        sc, du = _display_scale(unit, dev)
        ax.plot(t_ms, dev * sc, lw=0.6, color=COLORS_DOF[i])
        ax.set_ylabel(f"{d} - {d}* [{du}]")
        if i == len(squeal.DOFS) - 1:
            ax.set_xlabel("time [ms]")
        else:
            ax.tick_params(labelbottom=False)
    ax = fig.add_subplot(grid[:, 1])
    x1 = res["x1"] - res.x_eq[0]
    v1 = res.y[:, 4]
    sx, ux = _display_scale("m", x1)
    ax.plot(x1 * sx, v1, lw=0.4, color=COLORS_DOF[0])
    ax.set_xlabel(f"x1 - x1* [{ux}]")
    ax.set_ylabel("dx1/dt [m/s]")
    ax.set_title("phase portrait of x1", fontsize=STYLE["axes.titlesize"])
    _title(fig, study, set(), f"motion {row['motion']}, {int(row['n_events'])} events")
    return fig


COLORS_DOF = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")
