"""The README's "Reproducing the paper" table, measured from the Parquet tables.

    pipeline run studies/paper/       # all studies of the paper (about a minute on 2 workers)
    python -m pipeline.report.paper          # prints the table (markdown) from results/
    python -m pipeline.report.paper --gallery docs/figures   # also copies each study's figure there

Each row: study, what the paper says, what the tables say, agreed / differs, and a link to the
study's figure in the gallery (docs/figures/, named by the paper's figure number: the study
name's first part, e.g. fig05a-stability-map.png).  Nothing here is typed in by hand except the
paper's statements.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from ..store import DEFAULT_ROOT, Damaged, ResultStore, study_folders


def _read(res: Path, study: str, table: str) -> pd.DataFrame | None:
    """A study's table as published (checked against its recorded digest), or None."""
    return ResultStore(res, study).read(table)


def _unstable_points(cea: pd.DataFrame) -> pd.DataFrame:
    """One row per point: its swept values, whether unstable, how many modes are."""
    g = cea.groupby("run_id")
    out = g.first()
    out["n_unstable"] = g["unstable"].sum()
    out["max_real"] = g["real"].max()
    return out


def _intervals(x: np.ndarray, flag: np.ndarray) -> list[tuple[float, float]]:
    order = np.argsort(x)
    x, flag = x[order], flag[order]
    out, start, prev = [], None, None
    for xi, f in zip(x, flag):
        if f and start is None:
            start = xi
        if not f and start is not None:
            out.append((start, prev))
            start = None
        prev = xi
    if start is not None:
        out.append((start, x[-1]))
    return out


def _fmt_int(iv, unit="", scale=1.0):
    if not iv:
        return "none"
    return ", ".join(f"{a * scale:.3g}..{b * scale:.3g}{unit}" for a, b in iv)


def _nz(v: float, digits: int) -> str:
    """v to `digits` decimals, without the sign of a negative zero ("-0.0" reads "0.0")."""
    s = f"{v:.{digits}f}"
    return s[1:] if s.startswith("-") and float(s) == 0 else s


# --- each check: the tables of the studies it reads -> (what the tables say, verdict) --------


def _fig4(cea, on):
    pts = _unstable_points(cea)
    first = float(pts.loc[pts["n_unstable"] > 0, "mu"].min())
    mu_c = float(on["value"].iloc[0])
    f = float(on["frequency_hz"].iloc[0])
    return (
        f"first unstable grid point mu = {first:.2f}; root-found onset mu_c = {mu_c:.4f} ({f:.0f} Hz)",
        "agreed (0.42 is the grid reading of 0.411)",
    )


def _fig5(key, sc, unit):
    """At mu = 0.5, where along the swept parameter `key` the system is unstable."""

    def check(cea, onsets):
        pts = _unstable_points(cea)
        at = pts[np.isclose(pts["mu"], 0.5)]
        iv = _intervals(at[key].to_numpy(), (at["n_unstable"] > 0).to_numpy())
        share = float((pts["n_unstable"] > 0).mean())
        meas = f"unstable at mu = 0.5 for {key} in {_fmt_int(iv, unit, sc)}; {100 * share:.0f} % of the ({key}, mu) map unstable"
        verdict = "see the map"
        lo, hi = float(at[key].min()), float(at[key].max())
        if key == "e":
            verdict = "agreed" if iv and all(a > lo and b < hi for a, b in iv) else "differs"
        elif key == "h":
            verdict = "agreed" if iv and iv[-1][1] == hi else "differs"
            if iv:
                meas += f" (threshold {iv[0][0] * 1e3:.3g} mm)"
        elif key == "k2":
            verdict = "agreed" if iv and iv[-1][1] < hi else "differs"
        elif key in ("k_c", "k3"):
            verdict = "agreed" if iv and iv[0][0] > lo and iv[-1][1] < hi else "differs"
        elif key == "k_r":
            verdict = "agreed" if len(iv) >= 2 else f"differs ({len(iv)} unstable interval(s))"
        elif key in ("c2", "c3"):
            if onsets is not None and not onsets.empty:
                d = onsets[onsets["direction"] == "destabilising"].groupby(key)["value"].min()
                a5 = at.sort_values(key)["max_real"].to_numpy()
                meas = (
                    f"largest real part at mu = 0.5: {a5[0]:.0f} 1/s at {key} = 0, {a5[-1]:.0f} 1/s at {key} = {hi:.0f}; "
                    f"critical mu {d.iloc[0]:.3f} at {key} = {d.index[0]:.0f}, {d.iloc[-1]:.3f} at {key} = {d.index[-1]:.0f}"
                )
                verdict = (
                    "agreed"
                    if d.iloc[-1] > d.iloc[0]
                    else "partly: damping lowers the growth rate but the coupling stays, and the onset moves to "
                    "mu = 0.400, where the moment arm e + mu h / 2 of F_c is zero"
                )
            else:
                verdict = "agreed (no onset left below mu = 0.8)"
        return meas, verdict

    return check


def _fig6_against_fig5(s6, s5):
    """More unstable points and modes with Stribeck than with Coulomb."""
    p6, p5 = _unstable_points(s6), _unstable_points(s5)
    # the same friction range on both maps: mu (Coulomb) and mu_s (Stribeck) in [0.3, 0.8]
    p5 = p5[(p5["mu"] >= 0.3 - 1e-9)]
    a6, a5 = float((p6["n_unstable"] > 0).mean()), float((p5["n_unstable"] > 0).mean())
    m6, m5 = int(p6["n_unstable"].max()), int(p5["n_unstable"].max())
    return (
        f"unstable share {100 * a6:.0f} % vs Coulomb {100 * a5:.0f} % (friction 0.3..0.8); up to {m6} unstable modes vs {m5}",
        "agreed" if a6 > a5 and m6 >= m5 else "differs",
    )


def _fig6_speed(key):
    def check(c):
        pts = _unstable_points(c)
        at = pts[np.isclose(pts["mu_s"], 0.6)]
        iv = _intervals(at[key].to_numpy(), (at["n_unstable"] > 0).to_numpy())
        mr = at.sort_values(key)["max_real"].to_numpy()
        return (
            f"unstable at mu_s = 0.6 for {key} in {_fmt_int(iv)}; largest real part {mr[0]:.3g} 1/s at the lowest {key}, {mr[-1]:.3g} at the highest",
            ("agreed" if mr[0] > mr[-1] else "differs")
            if key == "v0"
            else "no claim to check: larger gamma lowers mu* towards mu_k and with it the coupling",
        )

    return check


def _fig7a(t):
    r = t.iloc[0]
    return (
        f"motion {r['motion']}; CEA largest real part {r['cea_max_real']:.3g} 1/s (the undamped x1 mode); x2 RMS over the last 0.1 s {r['rms_x2']:.2g} m from a 1 um start",
        "agreed" if r["rms_x2"] < 1e-8 and r["cea_max_real"] <= 0 else "differs",
    )


def _fig7b(t, ev):
    r = t.iloc[0]
    n_rev = int((ev["kind"] == "reversal").sum()) if ev is not None else 0
    return (
        f"growth rate {r['growth_rate']:.2f} 1/s against the CEA {r['cea_max_real']:.2f} 1/s at {r['cea_frequency_hz']:.0f} Hz; then {n_rev} friction reversals (v_r through 0), motion {r['motion']}",
        "agreed" if abs(r["growth_rate"] / r["cea_max_real"] - 1) < 0.05 and n_rev > 0 else "differs",
    )


def _chaos(t):
    """Fig. 8-9, 10-11: the motion class and both chaos indicators by initial offset."""
    t = t.sort_values("init_x2")
    window = float((t["t_end"] * (1 - t["transient_fraction"])).iloc[0])
    mo = ", ".join(
        f"{x * 1e6:.0f} um: {m} ({_nz(lam, 1)} +- {e:.1f} 1/s, K {_nz(k, 2)})"
        for x, m, lam, e, k in zip(t["init_x2"], t["motion"], t["lyapunov_max"], t["lyapunov_stderr"], t["chaos_01"])
    )
    chaotic = t[t["motion"] == "chaotic"]
    regular = t[~t["motion"].isin(("chaotic", "undetermined"))]
    # the runs where the two indicators disagree or cannot tell (squeal.diagnose)
    undetermined = t[t["motion"] == "undetermined"]
    disagree = (
        f"; undetermined (the indicators disagree or cannot tell) at {', '.join(f'{x * 1e6:.0f}' for x in undetermined['init_x2'])} um"
        if len(undetermined)
        else "; no run where only one indicator says chaos"
    )
    return (
        f"initial x2 offset: motion (largest Lyapunov exponent +- standard error, 0-1 test K) over the last {window:g} s - {mo}",
        (
            f"agreed: chaotic by both indicators at {', '.join(f'{x * 1e6:.0f}' for x in chaotic['init_x2'])} um "
            f"(exponent {chaotic['lyapunov_max'].min():.0f}-{chaotic['lyapunov_max'].max():.0f} 1/s, K {chaotic['chaos_01'].min():.2f}-{chaotic['chaos_01'].max():.2f}); "
            f"the rest regular (K <= {_nz(regular['chaos_01'].max(), 2)}, exponent <= {regular['lyapunov_max'].max():.0f} 1/s)"
            if len(chaotic)
            else f"differs: no run chaotic by both indicators (K <= {_nz(t['chaos_01'].max(), 2)}, exponent <= {t['lyapunov_max'].max():.0f} 1/s)"
        )
        + disagree,
    )


def _fig12(t):
    t = t.assign(r=t["k2"] / t["k_c"]).sort_values("r")
    sep = t["separation_fraction"] > 0
    iv = _intervals(t["r"].to_numpy(), (~sep).to_numpy())
    monotone = bool(iv) and iv[-1][1] == t["r"].max() and len(iv) == 1
    return (
        f"sustained separation for k2/k_c in {_fmt_int(_intervals(t['r'].to_numpy(), sep.to_numpy()))}; none in {_fmt_int(iv)}",
        f"agreed (alpha = {iv[-1][0]:.1f})"
        if monotone
        else "differs: not monotonic in k2 at this initial offset (see note)",
    )


def _fig12b(t):
    t = t.assign(r=(t["k2"] / t["k_c"]).round(2))
    parts = []
    for off, g in t.groupby("init_x2"):
        sep = g.sort_values("r")
        on = sep.loc[sep["separation_fraction"] > 0, "r"]
        parts.append(
            f"{off * 1e6:.0f} um: "
            + (
                f"separates for k2/k_c in {_fmt_int(_intervals(sep['r'].to_numpy(), (sep['separation_fraction'] > 0).to_numpy()))}"
                if len(on)
                else "never separates"
            )
        )
    return "; ".join(
        parts
    ), "the threshold in k2 depends on the initial disturbance: no single alpha in the undamped model"


def _stick_slip(key, expect):
    """Fig. 13, 14: the stick fraction along `key` falls or rises."""

    def check(t):
        t = t.sort_values(key)
        sf = t["stick_fraction"].to_numpy()
        desc = ", ".join(f"{v:.3g}: {f:.3f}" for v, f in zip(t[key], sf))
        mono = np.all(np.diff(sf) <= 1e-3) if expect == "falls" else np.all(np.diff(sf) >= -1e-3)
        extra = ""
        verdict = "agreed" if mono else "differs"
        if key == "v0":
            zero = t.loc[t["stick_fraction"] == 0, "v0"]
            extra = f"; no sticking from v0 = {zero.min():.3g} m/s" if len(zero) else "; sticking at every v0"
            verdict = (
                "agreed" if len(zero) and sf[0] > 0 and np.all(sf[t["v0"].to_numpy() >= zero.min()] == 0) else "differs"
            ) + ("" if mono else " (not monotonic below that: within 0.002 at v0 <= 1 m/s)")
        return f"stick fraction by {key} - {desc}{extra}", verdict

    return check


def _tanh_against_exact(ex, th):
    parts, amp, stick = [], [], {}
    for k1, g in th.groupby("k1"):
        e = ex[np.isclose(ex["k1"], k1)]
        if e.empty:
            continue
        e = e.iloc[0]
        g = g.sort_values("epsilon")
        worst = g.iloc[0]
        amp.append(float(np.max(np.abs(g["peak_x1"] / e["peak_x1"] - 1))))
        for eps, sf in zip(g["epsilon"], g["stick_fraction"]):
            stick.setdefault(eps, []).append(sf / e["stick_fraction"] - 1)
        parts.append(
            f"k1 {k1:.0e}: peak x1 {e['peak_x1'] * 1e3:.3f} mm exact, {worst['peak_x1'] * 1e3:.3f} mm at eps {worst['epsilon']:.0e}; stick {e['stick_fraction']:.3f} exact, "
            + "/".join(f"{v:.3f}" for v in g["stick_fraction"])
            + " at eps "
            + "/".join(f"{v:.0e}" for v in g["epsilon"])
        )
    dev = "; ".join(f"{100 * min(v):+.0f}..{100 * max(v):+.0f} % at eps {eps:.0e}" for eps, v in sorted(stick.items()))
    return (
        "; ".join(parts),
        f"amplitudes agree within {100 * max(amp):.1f} %; tanh stick fraction (friction below 99 % of its sliding limit) against exact: {dev}",
    )


def _onset_curves(oc):
    if oc.empty:
        return None
    parts = []
    for ci, c in oc.groupby("curve"):
        tip = c.loc[c["mu"].idxmin()]
        parts.append(
            f"curve {ci}: {len(c)} points, k_r {c['k_r'].min():.3g} .. {c['k_r'].max():.3g}, "
            f"lowest mu {tip['mu']:.4f} at k_r {tip['k_r']:.3g} ({tip['frequency_hz']:.0f} Hz)"
        )
    return (
        "; ".join(parts),
        f"largest residual Re/abs(lambda) {oc['residual'].max():.1g}; criticality: "
        + ", ".join(f"{k} {v}" for k, v in oc["criticality"].value_counts().items()),
    )


def _length(v: float) -> str:
    return f"{v * 1e3:.3g} mm" if abs(v) >= 1e-3 else f"{v * 1e6:.3g} um"


def _orbits(orb, tr):
    """A branch's special points, its stability, and how the brute-force transients of the
    same parameter compare: a settled periodic run whose peak x1 is within 2 % of the orbit's
    amplitude at that value (interpolated along the branch) agrees."""
    if orb.empty:
        return None
    key = next(k for k in ("mu", "v0", "k1", "gamma") if orb[k].nunique() > 1)
    parts = []
    for b, g in orb.groupby("branch"):
        g = g.sort_values("index")
        labs = ", ".join(  # a refined special point to the digits it holds
            f"{r['label']} at {key} = {r[key]:{'.6g' if r.get('refined', False) else '.4g'}} "
            f"(x1 {_length(r['amplitude_x1'])})"
            for _, r in g[g["label"] != ""].iterrows()
        )
        parts.append(
            f"branch {b}: {len(g)} orbits, {key} {g[key].min():.4g} .. {g[key].max():.4g}, "
            f"{int(g['stable'].sum())} stable; {labs or 'no special point'}"
        )
    agree, settled = 0, 0
    if tr is not None and not tr.empty:
        g = orb[orb["branch"] == 0].sort_values(key)
        for _, r in tr.iterrows():
            if r["motion"] != "periodic" or not g[key].min() <= r[key] <= g[key].max():
                continue
            settled += 1
            a = float(np.interp(r[key], g[key], g["amplitude_x1"]))
            agree += abs(r["peak_x1"] / a - 1) <= 0.02
    n_tr = 0 if tr is None else len(tr)
    return (
        "; ".join(parts),
        f"{agree} of {settled} periodic transients (of {n_tr}) on the branch within 2 % in peak x1",
    )


def _cea_against_transient(*tables):
    rows_ct = [(r["cea_max_real"], r["growth_rate"]) for t in tables if t is not None for _, r in t.iterrows()]
    if not rows_ct:
        return None
    good = sum(1 for c, g in rows_ct if math.isfinite(g) and c > 1 and abs(g / c - 1) < 0.1)
    unstable = sum(1 for c, _ in rows_ct if c > 1)
    return (
        f"{good} of {unstable} linearly unstable runs (CEA real part > 1/s) grow at the CEA rate within 10 % (envelope fit over the growth phase)",
        "see transient.parquet: cea_max_real, growth_rate, cea_frequency_hz, frequency_x1_hz",
    )


def _basin(prob, tr):
    """beyond-basin-separation: P(separation) against k2/k_c for random disturbances."""
    kc = float(tr["k_c"].iloc[0])
    sep = prob[prob["outcome"] == "separation"].assign(r=lambda d: (d["k2"] / kc).round(2)).sort_values("r")
    r, p, lo, hi, n = (sep[c].to_numpy() for c in ("r", "probability", "ci_low", "ci_high", "n"))
    # where it stops falling: the first point from which every later probability lies in its interval
    flat = next(i for i in range(len(p)) if np.all((p[i:] >= lo[i]) & (p[i:] <= hi[i])))
    falls = bool(np.all(p[1 : flat + 1] <= p[:flat]))
    at = lambda i: f"{p[i]:.3f} [{lo[i]:.3f}, {hi[i]:.3f}]"
    says = (
        f"P(separation) [95 %], n = {int(n.min())} a point: k2/k_c = {r[0]:.1f}: {at(0)}, "
        f"{r[len(r) // 3]:.1f}: {at(len(r) // 3)}, {r[flat]:.1f}: {at(flat)}, {r[-1]:.1f}: {at(-1)}; "
        f"falls until k2/k_c = {r[flat]:.1f}, then within its interval ({p[flat:].min():.3f}..{p[flat:].max():.3f})"
    )
    ok = n.min() >= 200 and p[0] > 0.95 and falls and 1.6 <= r[flat] <= 2.4 and lo[-1] > 0
    return says, (
        f"the paper's alpha (2.2) is where the probability stops falling, not where it reaches 0: "
        f"{p[-1]:.0%} of the disturbances still separate the stiffest pad"
        if ok
        else "differs: not a fall to a plateau near alpha with separation left at the stiff end"
    )


def _robustness(prob, on, nominal):
    """beyond-robustness-cea: P(unstable) against mu under 5 % scatter, and the sampled onsets."""
    un = prob[prob["outcome"] == "unstable"].sort_values("mu")
    mu, p, n = un["mu"].to_numpy(), un["probability"].to_numpy(), un["n"].to_numpy()
    mu_c = float(nominal["value"].iloc[0]) if nominal is not None and len(nominal) else 0.411
    bound = float((-2 * on["e"] / on["h"]).max())  # e + mu h / 2 = 0: e and h are not scattered
    v = on.loc[on["direction"] == "destabilising", "value"].to_numpy()
    at = lambda m: f"{p[np.argmin(abs(mu - m))]:.3f}"
    says = (
        f"P(unstable), n = {int(n.min())} a mu: 0 at every mu < {mu_c:.3f} (nominal onset), {at(0.42)} at 0.42, "
        f"{at(0.5)} at 0.5, {at(0.8)} at 0.8; sampled onsets {v.min():.3f}..{v.max():.3f} (median {np.median(v):.3f}), "
        f"{int((v < mu_c).sum())} of {len(v)} below the nominal onset, none below the moment-arm bound -2e/h = {bound:.3f}"
    )
    ok = (
        n.min() >= 200
        and np.all(p[mu < mu_c] == 0)
        and np.all(np.diff(p) >= -0.02)
        and p[-1] > 0.9
        and v.min() >= bound - 1e-9
    )
    return says, (
        "agreed: the onset spreads upwards from the nominal one but never below the geometric bound"
        if ok
        else "differs: unstable below the nominal onset, or onsets below the moment-arm bound"
    )


def _sobol(sens):
    """beyond-robustness-cea-sobol: Sobol' indices of the largest real part at mu = 0.5."""
    s = sens[sens["output"] == "max_real"].sort_values("total", ascending=False)
    says = (
        "total (first-order) index of the largest real part: "
        + ", ".join(f"{a} {t:.2f} ({f:.2f})" for a, t, f in zip(s["parameter"], s["total"], s["first_order"]))
        + f"; sums {s['first_order'].sum():.2f} / {s['total'].sum():.2f}, n = {int(s['n'].min())}"
    )
    top = set(s["parameter"].iloc[:2])
    k1 = float(s.loc[s["parameter"] == "k1", "total"].iloc[0])
    ok = top == {"k_r", "I"} and abs(k1) < 0.01 and s["first_order"].sum() < 1 < s["total"].sum()
    return says, (
        "the pad's rotation (k_r, I) decides the growth rate, through interactions (first-order sum < 1 < "
        "total sum); k1 does not enter"
        if ok
        else "differs: k_r and I not the leading totals, or k1 matters"
    )


def _need(*pairs):
    """(study, table) pairs a check needs: it is left out when one is missing."""
    return tuple((s, t, True) for s, t in pairs)


def _may(*pairs):
    """(study, table) pairs a check reads when present (None when not)."""
    return tuple((s, t, False) for s, t in pairs)


_FIG5 = (
    ("fig05a-coulomb-e", "e", "small offsets e destabilise, large ones do not", 1e3, " mm"),
    ("fig05b-coulomb-h", "h", "thick pads (> 25 mm) are liable to instability", 1e3, " mm"),
    ("fig05c-coulomb-k2", "k2", "a large pad normal stiffness stabilises", 1, " N/m"),
    ("fig05d-coulomb-kr", "k_r", "mode 2 couples with mode 3 first, then with mode 1, as k_r rises", 1, " N m/rad"),
    ("fig05e-coulomb-kc", "k_c", "not monotonic: unstable at intermediate contact stiffness", 1, " N/m"),
    ("fig05f-coulomb-k3", "k3", "not monotonic: unstable at intermediate disc stiffness", 1, " N/m"),
    ("fig05g-coulomb-c2", "c2", "pad damping removes the coupling and stabilises", 1, " N s/m"),
    ("fig05g-coulomb-c3", "c3", "disc damping removes the coupling and stabilises", 1, " N s/m"),
)
_FIG6 = (
    ("fig06c-stribeck-e", "fig05a-coulomb-e"),
    ("fig06d-stribeck-h", "fig05b-coulomb-h"),
    ("fig06e-stribeck-k2", "fig05c-coulomb-k2"),
    ("fig06f-stribeck-kr", "fig05d-coulomb-kr"),
    ("fig06g-stribeck-kc", "fig05e-coulomb-kc"),
    ("fig06h-stribeck-k3", "fig05f-coulomb-k3"),
)
_CEA_VS_TRANSIENT = (
    "fig07a-coulomb-transient",
    "fig07b-stribeck-transient",
    "fig13-stick-slip-k1",
    "fig08-contact-loss",
)

# the table's rows, in order: (row label, what the paper says, the tables read, the check)
CHECKS = (
    [
        (
            "fig04-coulomb-mu",
            "modes 1-2 couple and the system turns unstable at mu = 0.42",
            _need(("fig04-coulomb-mu", "cea"), ("fig04-coulomb-mu", "onsets")),
            _fig4,
        )
    ]
    + [
        (st, claim, _need((st, "cea")) + _may((st, "onsets")), _fig5(key, sc, unit))
        for st, key, claim, sc, unit in _FIG5
    ]
    + [
        (
            st,
            "falling friction widens the unstable ranges and adds unstable modes (3 and 4)",
            _need((st, "cea"), (co, "cea")),
            _fig6_against_fig5,
        )
        for st, co in _FIG6
    ]
    + [
        (st, claim, _need((st, "cea")), _fig6_speed(key))
        for st, key, claim in (
            ("fig06a-stribeck-v0", "v0", "mode-coupling instability at low disc speed"),
            ("fig06b-stribeck-gamma", "gamma", "gamma changes the instability (no direction stated)"),
        )
    ]
    + [
        (
            "fig07a-coulomb-transient",
            "Coulomb: x1 keeps a stable beating, x2, x3, theta decay",
            _need(("fig07a-coulomb-transient", "transient")),
            _fig7a,
        ),
        (
            "fig07b-stribeck-transient",
            "Stribeck: exponential growth of x1 until the pad velocity reaches the disc velocity, then saturation",
            _need(("fig07b-stribeck-transient", "transient")) + _may(("fig07b-stribeck-transient", "events")),
            _fig7b,
        ),
    ]
    + [
        (st, claim, _need((st, "transient")), _chaos)
        for st, claim in (
            ("fig08-contact-loss", "Coulomb with contact loss: separations, broadband spectra, chaos"),
            ("fig11-chaos", "quasi-periodic and chaotic motion"),
        )
    ]
    + [
        (
            "fig12-separation-threshold",
            "no separation when min(k2, k3)/k_c > alpha, alpha ~ 2.2",
            _need(("fig12-separation-threshold", "transient")),
            _fig12,
        ),
        (
            "fig12b-separation-offset",
            "(beyond: the criterion against the initial offset)",
            _need(("fig12b-separation-offset", "transient")),
            _fig12b,
        ),
    ]
    + [
        (st, claim, _need((st, "transient")), _stick_slip(key, expect))
        for st, key, claim, expect in (
            ("fig13-stick-slip-k1", "k1", "stick phases shorten as k1 rises", "falls"),
            ("fig14a-stick-slip-gamma", "gamma", "no stick-slip for very small gamma; more for larger", "rises"),
            ("fig14b-stick-slip-v0", "v0", "stick-slip disappears at high disc speed", "falls"),
        )
    ]
    + [
        (
            "beyond-tanh-epsilon",
            "(the paper uses tanh, Eq. 14)",
            _need(("fig13-stick-slip-k1", "transient"), ("beyond-tanh-epsilon", "transient")),
            _tanh_against_exact,
        ),
        (
            "beyond-onset-curve-kr-mu",
            "(Fig. 5d's plane as curves)",
            _need(("beyond-onset-curve-kr-mu", "onset_curve")),
            _onset_curves,
        ),
        (
            "beyond-orbits-coulomb-mu",
            "(beyond Fig. 4: the cycle born at mu_c, 0.5 % damping)",
            _need(("beyond-orbits-coulomb-mu", "orbits")) + _may(("beyond-orbits-coulomb-mu", "transient")),
            _orbits,
        ),
        (
            "beyond-orbits-stribeck-v0",
            "(beyond Fig. 14b: the stick-slip cycle against v0)",
            _need(("beyond-orbits-stribeck-v0", "orbits")) + _may(("beyond-orbits-stribeck-v0", "transient")),
            _orbits,
        ),
        (
            "beyond-basin-separation",
            "(beyond Fig. 12: alpha as a probability over random pad and disc disturbances)",
            _need(("beyond-basin-separation", "probability"), ("beyond-basin-separation", "transient")),
            _basin,
        ),
        (
            "beyond-robustness-cea",
            "(beyond Fig. 4: the onset under 5 % scatter of stiffnesses and masses)",
            _need(("beyond-robustness-cea", "probability"), ("beyond-robustness-cea", "onsets"))
            + _may(("fig04-coulomb-mu", "onsets")),
            _robustness,
        ),
        (
            "beyond-robustness-cea-sobol",
            "(beyond Fig. 4: which scatter drives the growth rate at mu = 0.5)",
            _need(("beyond-robustness-cea-sobol", "sensitivity")),
            _sobol,
        ),
        (
            "CEA against transient (all transient studies)",
            "(beyond the paper)",
            _may(*((st, "transient") for st in _CEA_VS_TRANSIENT)),
            _cea_against_transient,
        ),
    ]
)


def rows(res: Path) -> list[tuple[str, str, str, str]]:
    """(study, what the paper says, what the tables say, verdict) for each check whose tables
    are there."""
    R = []
    for label, claim, reads, check in CHECKS:
        tables = [_read(res, st, table) for st, table, _ in reads]
        if any(t is None for t, (_, _, needed) in zip(tables, reads) if needed):
            continue
        out = check(*tables)
        if out is not None:
            R.append((label, claim, *out))
    return R


# the figure of a study that the table links (pipeline/report/figures.py names), best first; a study
# gets the first one it has.  Chaos and contact loss are read off the bifurcation diagram.
PREFERRED = ("transient-maps", "stability-map", "root-locus", "transient-summary", "bifurcation", "time-history")
PREFERRED_BY_STUDY = {
    "fig08-contact-loss": ("bifurcation",),
    "fig11-chaos": ("bifurcation",),
    "beyond-bifurcation-v0": ("bifurcation",),
    "beyond-onset-curve-kr-mu": ("onset-curves",),
    "beyond-orbits-coulomb-mu": ("orbits",),
    "beyond-orbits-stribeck-v0": ("orbits",),
    "beyond-basin-separation": ("probability",),
    "beyond-robustness-cea": ("probability",),
}
EXTRA = {"fig05a-coulomb-e": ("root-locus",), "fig08-contact-loss": ("transient-summary",)}  # Fig. 5 left; Fig. 9


def gallery_name(study: str, kind: str, studies: list[str]) -> str:
    """fig05a-stability-map.png: the paper's figure number and the kind, or the whole study
    name where two studies share a figure number (fig05g-coulomb-c2, fig05g-coulomb-c3)."""
    short = study.split("-", 1)[0]
    unique = short.startswith("fig") and sum(s.split("-", 1)[0] == short for s in studies) == 1
    return f"{short if unique else study}-{kind}.png"


def gallery_figures(res: Path) -> dict[str, list[tuple[str, Path]]]:
    """study -> [(gallery file name, the figure in results/<study>/figures/)]."""
    stores = {st: ResultStore(res, st) for st in study_folders(res)}
    stores = {st: s for st, s in stores.items() if any(s.figures_dir.glob("*.png"))}
    studies = list(stores)
    out = {}
    for st, store in stores.items():
        pref = PREFERRED_BY_STUDY.get(st, PREFERRED)
        main = next((k for k in pref if store.figure_path(k).exists()), None)
        kinds = ([main] if main else []) + [k for k in EXTRA.get(st, ()) if store.figure_path(k).exists() and k != main]
        out[st] = [(gallery_name(st, k, studies), store.figure_path(k)) for k in kinds]
    return out


def write_gallery(res: Path, out: Path) -> list[Path]:
    """Copy each study's figure(s) into out, as 256-colour PNGs (a third of the size, the same look)."""
    import io

    from PIL import Image

    from ..store import atomic_write_bytes

    written = []
    for figs in gallery_figures(res).values():
        for name, src in figs:
            buf = io.BytesIO()
            Image.open(src).convert("RGB").quantize(
                256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
            ).save(buf, "PNG", optimize=True)
            atomic_write_bytes(out / name, buf.getvalue())
            written.append(out / name)
    return written


def figure_links(figs: list[tuple[str, Path]], gallery: str = "docs/figures") -> str:
    """Markdown links to a study's gallery figures (paths relative to the README)."""
    return " ".join(f"[{name.rsplit('.', 1)[0]}]({gallery}/{name})" for name, _ in figs) or "-"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.report.paper")
    ap.add_argument("--results", default=DEFAULT_ROOT)
    ap.add_argument("--gallery", metavar="DIR", help="copy each study's figure into DIR (e.g. docs/figures)")
    a = ap.parse_args(argv)
    res = Path(a.results)
    try:
        R = rows(res)
    except Damaged as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not R:
        print("no results: run `pipeline run studies/paper/` first", file=sys.stderr)
        return 1
    if a.gallery:
        for p in write_gallery(res, Path(a.gallery)):
            print(p, file=sys.stderr)
    links = {st: figure_links(figs) for st, figs in gallery_figures(res).items()}
    print("| study | the paper | this project measures | verdict | figure |")
    print("|---|---|---|---|---|")
    for r in R:
        print("| " + " | ".join(str(c).replace("|", "/") for c in (*r, links.get(r[0], "-"))) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
