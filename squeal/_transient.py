"""Nonlinear transient simulation (paper Sect. 4): the Python face of the compiled core."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

import numpy as np

from . import _core
from ._compile import held_interrupts
from ._layout import DERIVED_NAMES, DERIVED_UNITS, STATE_NAMES, STATE_UNITS
from ._linear import linearise
from ._options import REGULARIZATIONS, STOPS, SolverOptions, TransientSpec
from ._params import Params, ParameterError


@dataclass(frozen=True)
class Events:
    """The events of a run in time order, each with the modes it leaves the model in."""
    t: np.ndarray  # (n,) s
    kind: np.ndarray  # (n,) str, one of _core.EVENT_NAMES
    contact: np.ndarray  # (n,) int8: 1 in contact after the event
    # (n,) int8: friction state after the event, +1/-1 slipping with v_r > 0/< 0, 0 sticking
    # (tanh: the slip direction); at a separation, the state the pad left the disc in
    friction: np.ndarray


@dataclass(frozen=True)
class TransientResult:
    t: np.ndarray  # (n,) s
    y: np.ndarray  # (n, 8) states, STATE_NAMES
    derived: np.ndarray  # (n, 4) d_r, v_r, F_c, F_f
    contact: np.ndarray  # (n,) int8: 1 in contact
    fstate: np.ndarray  # (n,) int8: +1/-1 slip, 0 stick (exact model)
    events: Events
    status: str
    message: str
    steps: int
    rejected: int
    rhs_evals: int
    wall_s: float
    x_eq: np.ndarray  # (4,) static equilibrium
    y0: np.ndarray
    final_state: np.ndarray
    params: Params = field(repr=False)
    law: Any = field(repr=False)
    # the options the run was integrated with; a run that stop = "settled" ended early has
    # them with t_end = the time it stopped, so that its analysis reads it as the run it is
    options: SolverOptions = field(repr=False)
    t_stop: float = float("nan")  # s: where the integration ended (t_end, earlier if it settled or failed)
    settled: str = ""  # stop = "settled": "equilibrium" or "periodic" if it stopped on that, else ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def __getitem__(self, name: str) -> np.ndarray:
        if name in STATE_NAMES:
            return self.y[:, STATE_NAMES.index(name)]
        if name in DERIVED_NAMES:
            return self.derived[:, DERIVED_NAMES.index(name)]
        raise KeyError(f"{name!r}: not one of {STATE_NAMES + DERIVED_NAMES}")


def equilibrium_state(p: Params, law) -> np.ndarray:
    """Steady sliding (x*, theta*, zero velocities) of Eq. (6), solved numerically."""
    lin = linearise(p, law)
    if not bool(lin.in_contact):
        raise ParameterError("l0", p.l0, "large enough that the pad is in contact at equilibrium")
    return np.concatenate([np.asarray(lin.x_eq, float), np.zeros(4)])


def _offset(eq: np.ndarray, initial: Mapping[str, float] | None) -> np.ndarray:
    y0 = eq.copy()
    for k, v in (initial or {}).items():
        if k not in STATE_NAMES:
            raise ParameterError(f"initial.{k}", v, "an offset of one of " + ", ".join(STATE_NAMES))
        y0[STATE_NAMES.index(k)] += float(v)
    return y0


_MESSAGES = {
    "max_steps": "too many steps (max_steps = {max_steps}); raise max_steps (transient.max_steps in a study), loosen rtol or shorten t_end",
    "step_underflow": "step size fell below the floating-point resolution of t at t = {t:.9g} s; the motion is too stiff for this epsilon/tolerance",
    "diverged": "the state left the physical range (|x| > {blowup:.3g} m or non-finite) at t = {t:.9g} s: the motion grows without bound",
    "too_many_events": "more than {max_events} events by t = {t:.9g} s (chattering); raise max_events (transient.max_events in a study) or use regularization='tanh'",
}


def simulate(p: Params, law, options: SolverOptions = SolverOptions(), *,
             initial: Mapping[str, float] | None = None, y0: np.ndarray | None = None,
             stop: str = "none", transient_fraction: float = 0.5) -> TransientResult:
    """Integrate Eq. (1)-(2) from the static equilibrium plus `initial` offsets (or from the
    absolute state `y0`).  Never raises for a numerical failure: the result carries it.

    stop = "settled" integrates in SETTLE_CHECKS segments and ends the run after the first
    one at whose end `settled` identifies the attractor (the analysis window being the last
    1 - transient_fraction of the run so far); the result is then that of a run with t_end =
    its stop time.  stop = "none" integrates in one call, as always."""
    if p.is_batch:
        raise ValueError("simulate takes one parameter point, not a batch")
    if stop not in STOPS:
        raise ParameterError("stop", stop, "one of " + ", ".join(repr(v) for v in STOPS))
    o = options
    eq = equilibrium_state(p, law)
    x_eq = eq[:4]
    y_start = _offset(eq, initial) if y0 is None else np.asarray(y0, float).copy()
    model = _core.Model(p.as_array(), law.law_id, law.core_coeffs(),
                        _core.TANH if o.regularization == "tanh" else _core.SWITCH, float(o.epsilon))
    n_out = o.n_samples
    t_out = np.arange(n_out) / o.output_rate
    blowup = 1e4 * float(p.l0)
    contact, fstate = _core.initial_modes(y_start, model)
    t0 = time.perf_counter()
    settled_as = ""
    if stop == "none":
        control = _core.Control(float(o.rtol), float(o.atol), -1.0, int(o.max_steps), int(o.max_events), blowup)
        with held_interrupts():
            r = _core.integrate(y_start, contact, fstate, 0.0, float(o.t_end), model, control, t_out)
        status, t_end_reached, y_final = r.status, float(r.t), r.y.copy()
        samples, derived, modes = r.samples, r.derived, r.modes
        ev = (r.event_t, r.event_kind, r.event_contact, r.event_friction)
        steps, rejected, rhs_evals = int(r.steps), int(r.rejected), int(r.rhs_evals)
    else:
        (status, t_end_reached, y_final, samples, derived, modes, ev, steps, rejected, rhs_evals,
         settled_as) = _integrate_until_settled(p, law, o, model, y_start, contact, fstate, t_out, blowup,
                                                x_eq, transient_fraction)
    wall = time.perf_counter() - t0
    sname = _core.STATUS_NAMES[status]
    msg = "" if status == _core.OK else _MESSAGES[sname].format(
        max_steps=o.max_steps, t=t_end_reached, blowup=blowup, max_events=o.max_events)
    ev_t, ev_k, ev_c, ev_f = ev
    kinds = np.array(_core.EVENT_NAMES, dtype=object)[ev_k] if len(ev_k) else np.array([], dtype=object)
    opts = o if not settled_as else replace(o, t_end=t_end_reached)
    return TransientResult(
        t=t_out[:len(samples)], y=samples, derived=derived, contact=modes[:, 0], fstate=modes[:, 1],
        events=Events(ev_t, kinds, ev_c, ev_f), status=sname, message=msg,
        steps=steps, rejected=rejected, rhs_evals=rhs_evals, wall_s=wall, x_eq=x_eq,
        y0=y_start, final_state=y_final, params=p, law=law, options=opts, t_stop=t_end_reached,
        settled=settled_as)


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
    Chaotic, quasi-periodic and growing motion never settles: such a run goes to t_end."""
    from ._diagnostics import distinct_levels, poincare_maxima, state_scale, stuck
    t = res.t
    n = len(t)
    if not res.ok or n < 64:
        return ""
    i0 = int(transient_fraction * (n - 1))
    sc = state_scale(res)[:4]
    # the envelope's first and last tenth as `diagnose` takes them (n // 40 samples a block,
    # 4 blocks a tenth), computed on those samples only: the check runs after every segment
    bs = n // 40
    head, tail = res.y[:4 * bs, :4], res.y[36 * bs:40 * bs, :4]
    peak_norm = lambda y: float(np.max(np.sqrt(np.sum(((y - res.x_eq[None, :]) / sc) ** 2, axis=1))))
    a_start, a_end = peak_norm(head), peak_norm(tail)
    if a_start > 0 and a_end <= SETTLE_DECAY * a_start and not np.any(res.events.t >= float(t[i0])):
        from ._linear import cea
        if not np.any(stuck(res, start=i0)) and not bool(np.any(cea(res.params, res.law).unstable)):
            return "equilibrium"
    w = res.y[i0:, :4] - res.x_eq[None, :]
    rms = np.sqrt(np.mean(w ** 2, axis=0)) / sc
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


def _integrate_until_settled(p, law, o, model, y, contact, fstate, t_out, blowup, x_eq, transient_fraction):
    """The run in SETTLE_CHECKS segments, ending at t_end or after the first segment at whose
    end `settled` says the attractor is identified.  The step budget (max_steps, max_events)
    is the whole run's; each segment starts with the step size the previous one ended with.
    The samples are those of the unsegmented run to the solver's tolerance (the last step of
    each segment is cut to its end), not bit for bit."""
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
        control = _core.Control(float(o.rtol), float(o.atol), h, max(int(o.max_steps) - steps - rejected, 0),
                                max(int(o.max_events) - n_ev, 0), blowup)
        with held_interrupts():
            r = _core.integrate(y, contact, fstate, t, t1, model, control, seg_out)
        k_new = len(r.samples)
        ys[k_done:k_done + k_new], ds[k_done:k_done + k_new], ms[k_done:k_done + k_new] = r.samples, r.derived, r.modes
        k_done += k_new
        evs.append((r.event_t, r.event_kind, r.event_contact, r.event_friction))
        n_ev += len(r.event_t)
        steps, rejected, rhs = steps + int(r.steps), rejected + int(r.rejected), rhs + int(r.rhs_evals)
        y, contact, fstate, h, t, status = r.y.copy(), int(r.contact), int(r.fstate), float(r.h), float(r.t), int(r.status)
        if status != _core.OK or last:
            break
        so_far = TransientResult(
            t=t_out[:k_done], y=ys[:k_done], derived=ds[:k_done], contact=ms[:k_done, 0], fstate=ms[:k_done, 1],
            events=Events(*(np.concatenate([e[i] for e in evs]) for i in range(4))), status="ok", message="",
            steps=steps, rejected=rejected, rhs_evals=rhs, wall_s=0.0, x_eq=x_eq, y0=ys[0], final_state=y,
            params=p, law=law, options=o)  # settled reads the regularisation, not t_end
        settled_as = settled(so_far, transient_fraction)
        if settled_as:
            break
    ev = tuple(np.concatenate([e[i] for e in evs]) for i in range(4))
    return (status, t, y, ys[:k_done], ds[:k_done], ms[:k_done], ev, steps, rejected, rhs, settled_as)
