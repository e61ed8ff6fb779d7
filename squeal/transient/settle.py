"""stop = "settled": a run ends once its attractor is identified from the run so far."""

from __future__ import annotations

import numpy as np

from .._interrupts import held_interrupts
from . import core as _core
from .result import Events, TransientResult
from .signals import distinct_levels, poincare_maxima, state_scale, stuck

# ---------------------------------------------------------------------------------------
# stop = "settled": the attractor identified from the run so far
# ---------------------------------------------------------------------------------------
SETTLE_CHECKS = 20  # the run is tested at most this many times, at k t_end / SETTLE_CHECKS
SETTLE_DECAY = 1e-3  # equilibrium: the amplitude at the end at most this fraction of that at the start
SETTLE_REPEAT = 1e-3  # periodic: each Poincare maximum repeats within this fraction of the amplitude ...
SETTLE_PERIODS = 10  # ... over at least this many periods of the orbit, the whole analysis window long
SETTLE_MAX_PERIOD = 8  # orbits of up to this many maxima per period


def settled(res: TransientResult, transient_fraction: float = 0.5) -> str:
    """The attractor of the run so far, if it is identified: "equilibrium", "periodic" or "".

    Each rule is one under which `diagnose` of the run so far gives the class the full run
    would get, with the same separation and stick verdicts (the analysis window being the
    last 1 - transient_fraction of the run so far, as `diagnose` takes it):
    - "equilibrium": the equilibrium is linearly stable (CEA), the deviation amplitude at the
      end (envelope of the scaled norm, the last tenth) is at most SETTLE_DECAY of that at the
      start (the first tenth), as in `diagnose`, and the analysis window has no event and no
      sticking sample.  A linearly unstable point never settles here: a small growing mode
      under a decaying one would read decayed;
    - "periodic": the Poincare maxima of the most moving DOF over the whole analysis window
      repeat, for some period of k <= SETTLE_MAX_PERIOD maxima, within SETTLE_REPEAT of its
      amplitude (every one of the k phases over the window), over at least SETTLE_PERIODS
      periods, and fall in at most 8 bins of 1 % of the amplitude (`diagnose`'s periodic rule).
    Chaotic, quasi-periodic, undetermined and growing motion never settles: such a run goes to t_end."""
    t = res.t
    n = len(t)
    if not res.ok or n < 64:
        return ""
    i0 = int(transient_fraction * (n - 1))
    sc = state_scale(res)[:4]
    # the envelope's first and last tenth as `diagnose` takes them (n // 40 samples a block,
    # 4 blocks a tenth), computed on those samples only: the check runs after every segment
    bs = n // 40
    head, tail = res.y[: 4 * bs, :4], res.y[36 * bs : 40 * bs, :4]
    peak_norm = lambda y: float(np.max(np.sqrt(np.sum(((y - res.x_eq[None, :]) / sc) ** 2, axis=1))))
    a_start, a_end = peak_norm(head), peak_norm(tail)
    if a_start > 0 and a_end <= SETTLE_DECAY * a_start and not np.any(res.events.t >= float(t[i0])):
        from ..linear.stability import cea

        if not np.any(stuck(res, start=i0)) and not bool(np.any(cea(res.params, res.law).unstable)):
            return "equilibrium"
    w = res.y[i0:, :4] - res.x_eq[None, :]
    rms = np.sqrt(np.mean(w**2, axis=0)) / sc
    j = int(np.argmax(rms))
    x = w[:, j]
    amp = float(np.max(np.abs(x)))
    if not amp > 0:
        return ""
    _, v = poincare_maxima(x)
    if distinct_levels(v, 0.01 * amp) > 8:
        return ""
    for k in range(1, SETTLE_MAX_PERIOD + 1):
        reps = len(v) // k
        if reps < SETTLE_PERIODS:
            break
        phases = v[: reps * k].reshape(reps, k)
        if float(np.max(np.ptp(phases, axis=0))) <= SETTLE_REPEAT * amp:
            return "periodic"
    return ""


def integrate_until_settled(p, law, o, model, y, contact, fstate, t_out, blowup, x_eq, transient_fraction):
    """The run in SETTLE_CHECKS segments, ending at t_end or after the first segment at whose
    end `settled` says the attractor is identified.  The step budget (max_steps, max_events)
    is the whole run's; each segment starts with the step size the previous one ended with.
    The samples are those of the unsegmented run to the solver's tolerance (the last step of
    each segment is cut to its end), not bit for bit.  Returns the whole run's `Integration` and
    what it settled on ("" if it did not)."""
    n_out = len(t_out)
    ys, ds = np.empty((n_out, 8)), np.empty((n_out, 4))
    ms = np.empty((n_out, 2), dtype=np.int8)
    evs: list[tuple] = []
    steps = rejected = rhs = n_ev = 0
    h = -1.0
    k_done = 0  # samples stored
    t_end = float(o.t_end)
    bounds = [min(k * (n_out - 1) // SETTLE_CHECKS, n_out - 1) for k in range(1, SETTLE_CHECKS + 1)]
    t, status, settled_as = 0.0, _core.OK, ""
    for c, b in enumerate(bounds):
        last = c == len(bounds) - 1
        t1 = t_end if last else float(t_out[b])
        if t1 <= t and not last:
            continue
        hi = n_out if last else b + 1
        seg_out = np.ascontiguousarray(t_out[k_done:hi])
        control = _segment_control(o, h, steps + rejected, n_ev, blowup)
        with held_interrupts():
            r = _core.integrate(y, contact, fstate, t, t1, model, control, seg_out)
        k_new = len(r.samples)
        ys[k_done : k_done + k_new], ds[k_done : k_done + k_new], ms[k_done : k_done + k_new] = (
            r.samples,
            r.derived,
            r.modes,
        )
        k_done += k_new
        evs.append((r.event_t, r.event_kind, r.event_contact, r.event_friction))
        n_ev += len(r.event_t)
        steps, rejected, rhs = steps + int(r.steps), rejected + int(r.rejected), rhs + int(r.rhs_evals)
        y, contact, fstate, h, t, status = (
            r.y.copy(),
            int(r.contact),
            int(r.fstate),
            float(r.h),
            float(r.t),
            int(r.status),
        )
        if status != _core.OK or last:
            break
        counts = (steps, rejected, rhs)
        so_far = _run_so_far(p, law, o, x_eq, t_out[:k_done], ys[:k_done], ds[:k_done], ms[:k_done], evs, y, counts)
        settled_as = settled(so_far, transient_fraction)
        if settled_as:
            break
    ev = [np.concatenate([e[i] for e in evs]) for i in range(4)]
    return _core.Integration(
        status, t, y, contact, fstate, h, steps, rejected, rhs, ys[:k_done], ds[:k_done], ms[:k_done], *ev
    ), settled_as


def _segment_control(o, h: float, steps_taken: int, n_ev: int, blowup: float):
    """The core's Control of the next segment: the solver options' tolerances, the step size h
    the previous segment ended with (-1: the solver's own first step), and what is left of the
    whole run's step and event budgets."""
    return _core.Control(
        float(o.rtol),
        float(o.atol),
        h,
        max(int(o.max_steps) - steps_taken, 0),
        max(int(o.max_events) - n_ev, 0),
        blowup,
    )


def _run_so_far(p, law, o, x_eq, t, ys, ds, ms, evs: list[tuple], y, counts) -> TransientResult:
    """The run so far as the TransientResult `settled` reads: the samples t, ys, ds, ms, the
    segments' events `evs`, the state y it ended on, counts (steps, rejected, rhs_evals),
    status "ok"; settled reads the regularisation of the options `o`, not t_end."""
    steps, rejected, rhs = counts
    return TransientResult(
        t=t,
        y=ys,
        derived=ds,
        contact=ms[:, 0],
        fstate=ms[:, 1],
        events=Events(*(np.concatenate([e[i] for e in evs]) for i in range(4))),
        status="ok",
        message="",
        steps=steps,
        rejected=rejected,
        rhs_evals=rhs,
        wall_s=0.0,
        x_eq=x_eq,
        y0=ys[0],
        final_state=y,
        params=p,
        law=law,
        options=o,
    )
