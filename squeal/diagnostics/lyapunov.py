"""The largest Lyapunov exponent of a run with its standard error (Benettin: a reference and a
perturbed trajectory, renormalised periodically)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._interrupts import held_interrupts
from ..transient import core as _core
from ..transient.result import TransientResult
from ..transient.signals import state_scale

# ---------------------------------------------------------------------------------------
# Largest Lyapunov exponent (Benettin: two nearby trajectories, periodic renormalisation)
# ---------------------------------------------------------------------------------------
LYAPUNOV_BLOCKS = 8  # independent sub-windows for the standard error
# perturbation directions, each its own realisation of the pair: on a chaotic run the pair's
# shared steps differ with the direction, so the reference trajectories part after ~ln(1e8) /
# lambda and sample the attractor independently; their spread is part of the error
LYAPUNOV_DIRECTIONS = 4
# tolerances of the re-integration, at most (the defaults of a run).  The pair shares one
# step sequence (`_core.benettin_pair`), so the integration error of the difference of two
# trajectories ~1e-11 m apart is that of the linearised flow, relative to the difference, not
# rtol |y|: at rtol 1e-8 the linear runs of the Fig. 11 set read 0.0 +- 0.3 1/s.  (Integrated
# separately, each with its own steps, the two needed rtol 1e-10: at 1e-8 those runs drifted
# by 0.5-1.5 1/s.)
LYAPUNOV_RTOL, LYAPUNOV_ATOL = 1e-8, 1e-12


@dataclass(frozen=True)
class Lyapunov:
    """Largest Lyapunov exponent with its standard error, or why there is none.

    status: "ok"; "off" (not asked for); "run_failed" (the run itself did not finish);
    "too_short" (fewer than 2 renormalisations per sub-window: no error estimate);
    "degenerate" (the separation became zero or non-finite); or the solver status of a
    failed re-integration ("max_steps", "step_underflow", "diverged", "too_many_events")."""

    exponent: float = math.nan  # 1/time
    stderr: float = math.nan  # 1/time
    status: str = "off"
    message: str = ""
    t: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)  # renormalisation times
    log_stretch: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)  # cumulative log(d/d0)
    # the exponent of each perturbation direction (`lyapunov_exponent`; one for `benettin`)
    realisations: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def n_renorm(self) -> int:
        """Renormalisations done (read off `t`, which starts at t0)."""
        return max(len(self.t) - 1, 0)


def slope_with_stderr(t: np.ndarray, s: np.ndarray, n_blocks: int = LYAPUNOV_BLOCKS) -> tuple[float, float]:
    """Least-squares slope of s(t) over all points, and its standard error from the spread of
    the slopes of `n_blocks` contiguous sub-windows (std / sqrt(n_blocks)).

    The intercept is free, so a one-off jump (the separation turning into the most unstable
    direction at the start) does not bias the slope; the sub-windows' spread is the error of
    a slope whose residuals are correlated in time, which the formula of ordinary least
    squares would understate.  A bounded s(t) (no exponential separation) reads 0 within
    about one standard error: its slope is ~ range / T and the sub-windows' ~ range / (T / B)."""
    t, s = np.asarray(t, float), np.asarray(s, float)
    if len(t) < 3:
        return math.nan, math.nan
    slope = float(np.polyfit(t, s, 1)[0])
    if len(t) < 3 * n_blocks:
        return slope, math.nan
    blocks = np.array_split(np.arange(len(t)), n_blocks)
    b = np.array([np.polyfit(t[i], s[i], 1)[0] for i in blocks])
    return slope, float(np.std(b, ddof=1) / math.sqrt(n_blocks))


def benettin(
    flow: Callable[[Any, float, float], Any],
    vec: Callable[[Any], np.ndarray],
    with_vec: Callable[[Any, np.ndarray], Any],
    state0,
    t0: float,
    t1: float,
    t_renorm: float,
    d0: float,
    scale: np.ndarray,
) -> Lyapunov:
    """Largest Lyapunov exponent of the flow from state0 over [t0, t1].

    flow(state, ta, tb) advances a state (any object), or returns a str saying why it could
    not; vec(state) gives its coordinates and with_vec(state, v) a state of the same mode
    with coordinates v.  Distances are measured in coordinates divided by `scale`.  The
    cumulative log stretch S(t_i) = sum log(d_i / d0) at the renormalisation times is fitted
    by a line (`slope_with_stderr`): the exponent is its slope.  Never raises for a failed
    flow: the result says why."""
    scale = np.asarray(scale, float)
    ref = state0
    u = np.linspace(0.5, 1.5, len(scale))  # a fixed generic direction
    u /= np.linalg.norm(u)
    pert = with_vec(ref, vec(ref) + d0 * scale * u)
    ts, ss = [t0], [0.0]
    total, t = 0.0, t0
    while t < t1 - 1e-12 * max(1.0, abs(t1)):
        tn = min(t + t_renorm, t1)
        for which in ("reference", "perturbed"):
            new = flow(ref if which == "reference" else pert, t, tn)
            if isinstance(new, str):
                return Lyapunov(
                    status=new,
                    message=f"{new} on the {which} trajectory in [{t:.6g}, {tn:.6g}]",
                    t=np.array(ts),
                    log_stretch=np.array(ss),
                )
            if which == "reference":
                ref = new
            else:
                pert = new
        dv = (vec(pert) - vec(ref)) / scale
        d = float(np.linalg.norm(dv))
        if not (d > 0 and math.isfinite(d)):
            return Lyapunov(
                status="degenerate",
                message=f"separation {d!r} at t = {tn:.6g}",
                t=np.array(ts),
                log_stretch=np.array(ss),
            )
        total += math.log(d / d0)
        ts.append(tn)
        ss.append(total)
        pert = with_vec(ref, vec(ref) + dv * (d0 / d) * scale)
        t = tn
    ts, ss = np.array(ts), np.array(ss)
    lam, err = slope_with_stderr(ts, ss)
    if not math.isfinite(err):
        return Lyapunov(
            lam,
            err,
            "too_short",
            f"{len(ts) - 1} renormalisations: fewer than {3 * LYAPUNOV_BLOCKS} give no standard error",
            ts,
            ss,
        )
    return Lyapunov(lam, err, "ok", "", ts, ss)


def directions(n: int, dim: int, seed: int = 0) -> list[np.ndarray]:
    """n unit perturbation directions, the same for every run: for seed 0 the fixed generic one
    of `benettin` and n - 1 normal draws, for another seed n draws of its own."""
    u = np.linspace(0.5, 1.5, dim)
    out = [u / np.linalg.norm(u)] if seed == 0 else []
    rng = np.random.default_rng(seed + 1)
    while len(out) < n:
        v = rng.standard_normal(dim)
        out.append(v / np.linalg.norm(v))
    return out


def combined(exps: np.ndarray, errs: np.ndarray) -> tuple[float, float]:
    """The exponent of several realisations (their mean) and its standard error: the larger of
    their own sub-window error (root mean square) and the standard error of their mean from
    their spread.  On a regular run the realisations follow one trajectory and agree, so the
    spread says nothing and the error is one realisation's; on a chaotic one the spread can be
    several times the sub-window errors (Fig. 8 set, 123 um, 2 s: 185 +- 54, 315 +- 50 and
    404 +- 16 1/s from three directions)."""
    lam = float(np.mean(exps))
    rms = float(np.sqrt(np.mean(errs**2)))
    spread = float(np.std(exps, ddof=1) / math.sqrt(len(exps))) if len(exps) > 1 else 0.0
    return lam, max(rms, spread)


def lyapunov_exponent(
    res: TransientResult,
    t_start: float | None = None,
    t_renorm: float | None = None,
    d0: float = 1e-6,
    n_directions: int = LYAPUNOV_DIRECTIONS,
    seed: int = 0,
) -> Lyapunov:
    """Largest Lyapunov exponent of the brake model over [t_start, t_end] of a run, from the
    run's own state at t_start, with its standard error: the Benettin pair (`benettin`'s
    method: a perturbed trajectory d0 away, in scaled coordinates, renormalised every t_renorm)
    integrated in one compiled call (`_core.benettin_pair`) with the run's solver settings,
    tolerances at most LYAPUNOV_RTOL, LYAPUNOV_ATOL, once for each of `n_directions`
    perturbation directions (`directions` of `seed`); the exponent and its error combine them
    (`combined`), `t` and `log_stretch` are the first direction's.  A failed re-integration
    (of any direction) is a status, not an exception."""
    if not res.ok:
        return Lyapunov(status="run_failed", message=f"the run ended with status {res.status}")
    o = res.options
    p = res.params
    if t_start is None:
        t_start = 0.5 * o.t_end
    if t_renorm is None:
        # about 10 periods of the lowest pad mode, at most 1/200 of the window (enough
        # renormalisations for the sub-window error)
        f_low = math.sqrt(min(p.k1 / p.m_p, p.k_r / p.I)) / (2 * math.pi)
        t_renorm = min(10.0 / f_low, (o.t_end - t_start) / 200)
    # the state at t_start, with its modes
    k = int(np.searchsorted(res.t, t_start))
    t_start = float(res.t[k])
    t_end = float(res.t[-1])
    ts = [t_start]  # the renormalisation times
    t = t_start
    while t < t_end - 1e-12 * max(1.0, abs(t_end)):
        t = min(t + t_renorm, t_end)
        ts.append(t)
    ts = np.array(ts)
    if len(ts) < 2:  # nothing to integrate
        return Lyapunov(math.nan, math.nan, "too_short", "0 renormalisations: the window is empty", ts, np.zeros(1))
    scale = state_scale(res)
    runs = []
    for u in directions(n_directions, len(scale), seed):
        ly = _pair(res, k, ts, scale, d0, u)
        if not ly.ok:
            return ly
        runs.append(ly)
    lam, err = combined(np.array([r.exponent for r in runs]), np.array([r.stderr for r in runs]))
    return Lyapunov(lam, err, "ok", "", runs[0].t, runs[0].log_stretch, np.array([r.exponent for r in runs]))


def _pair(res: TransientResult, k: int, ts: np.ndarray, scale: np.ndarray, d0: float, u: np.ndarray) -> Lyapunov:
    """One realisation: the pair from sample k along direction u over the renormalisation times ts."""
    o, p, law = res.options, res.params, res.law
    reg = _core.TANH if o.regularization == "tanh" else _core.SWITCH
    rtol, atol = min(float(o.rtol), LYAPUNOV_RTOL), min(float(o.atol), LYAPUNOV_ATOL)
    # a segment is short: 1e5 events in one are chattering
    with held_interrupts():
        r = _core.benettin_pair(
            res.y[k].copy(),
            int(res.contact[k]),
            int(res.fstate[k]),
            ts,
            _core.Model(p.as_array(), law.law_id, law.core_coeffs(), reg, float(o.epsilon)),
            _core.Control(rtol, atol, -1.0, int(o.max_steps), min(int(o.max_events), 100_000), 1e4 * float(p.l0)),
            scale,
            float(d0),
            u,
        )
    ss = np.concatenate([[0.0], np.cumsum(r.log_stretch)])
    done = ts[: r.n + 1]
    if r.status == _core.DEGENERATE:
        return Lyapunov(
            status="degenerate", message=f"separation {r.separation!r} at t = {ts[r.n + 1]:.6g}", t=done, log_stretch=ss
        )
    if r.status != _core.OK:
        name = _core.STATUS_NAMES[r.status]
        which = ("reference trajectory", "perturbed trajectory", "reference and perturbed trajectories")[r.which]
        return Lyapunov(
            status=name, message=f"{name} on the {which} in [{ts[r.n]:.6g}, {ts[r.n + 1]:.6g}]", t=done, log_stretch=ss
        )
    lam, err = slope_with_stderr(ts, ss)
    if not math.isfinite(err):
        return Lyapunov(
            lam,
            err,
            "too_short",
            f"{len(ts) - 1} renormalisations: fewer than {3 * LYAPUNOV_BLOCKS} give no standard error",
            ts,
            ss,
        )
    return Lyapunov(lam, err, "ok", "", ts, ss, np.array([lam]))
