"""Nonlinear transient simulation (paper Sect. 4): the Python face of the compiled core."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from .._interrupts import held_interrupts
from ..linear.stability import linearise
from ..model.layout import STATE_NAMES
from ..model.params import ParameterError, Params
from . import core as _core
from .options import STOPS, SolverOptions
from .result import Events, TransientResult
from .settle import integrate_until_settled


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


def simulate(
    p: Params,
    law,
    options: SolverOptions = SolverOptions(),
    *,
    initial: Mapping[str, float] | None = None,
    y0: np.ndarray | None = None,
    stop: str = "none",
    transient_fraction: float = 0.5,
    equilibrium: np.ndarray | None = None,
) -> TransientResult:
    """Integrate Eq. (1)-(2) from the static equilibrium plus `initial` offsets (or from the
    absolute state `y0`).  Never raises for a numerical failure: the result carries it.
    `equilibrium`: `equilibrium_state(p, law)` where the caller has it already (runs that
    share a parameter point; not checked, not modified), else it is solved here.

    stop = "settled" integrates in SETTLE_CHECKS segments and ends the run after the first
    one at whose end `settled` identifies the attractor (the analysis window being the last
    1 - transient_fraction of the run so far); the result is then that of a run with t_end =
    its stop time.  stop = "none" integrates in one call, as always."""
    if p.is_batch:
        raise ValueError("simulate takes one parameter point, not a batch")
    if stop not in STOPS:
        raise ParameterError("stop", stop, "one of " + ", ".join(repr(v) for v in STOPS))
    o = options
    eq = equilibrium_state(p, law) if equilibrium is None else np.array(equilibrium, float)
    x_eq = eq[:4]
    y_start = _offset(eq, initial) if y0 is None else np.asarray(y0, float).copy()
    model = _core.Model(
        p.as_array(),
        law.law_id,
        law.core_coeffs(),
        _core.TANH if o.regularization == "tanh" else _core.SWITCH,
        float(o.epsilon),
    )
    n_out = o.n_samples
    t_out = np.arange(n_out) / o.output_rate
    blowup = 1e4 * float(p.l0)
    contact, fstate = _core.initial_modes(y_start, model)
    t0 = time.perf_counter()
    if stop == "none":
        control = _core.Control(float(o.rtol), float(o.atol), -1.0, int(o.max_steps), int(o.max_events), blowup)
        with held_interrupts():
            r = _core.integrate(y_start, contact, fstate, 0.0, float(o.t_end), model, control, t_out)
        settled_as = ""
    else:
        r, settled_as = integrate_until_settled(
            p, law, o, model, y_start, contact, fstate, t_out, blowup, x_eq, transient_fraction
        )
    wall = time.perf_counter() - t0
    t_reached = float(r.t)
    sname = _core.STATUS_NAMES[r.status]
    msg = (
        ""
        if r.status == _core.OK
        else _MESSAGES[sname].format(max_steps=o.max_steps, t=t_reached, blowup=blowup, max_events=o.max_events)
    )
    kinds = np.array(_core.EVENT_NAMES, dtype=object)[r.event_kind] if len(r.event_kind) else np.array([], dtype=object)
    opts = o if not settled_as else replace(o, t_end=t_reached)
    return TransientResult(
        t=t_out[: len(r.samples)],
        y=r.samples,
        derived=r.derived,
        contact=r.modes[:, 0],
        fstate=r.modes[:, 1],
        events=Events(r.event_t, kinds, r.event_contact, r.event_friction),
        status=sname,
        message=msg,
        steps=int(r.steps),
        rejected=int(r.rejected),
        rhs_evals=int(r.rhs_evals),
        wall_s=wall,
        x_eq=x_eq,
        y0=y_start,
        final_state=r.y.copy(),
        params=p,
        law=law,
        options=opts,
        t_stop=t_reached,
        settled=settled_as,
    )
