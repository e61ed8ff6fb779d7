"""Nonlinear transient simulation (paper Sect. 4): the Python face of the compiled core."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from . import _core
from ._layout import DERIVED_NAMES, DERIVED_UNITS, STATE_NAMES, STATE_UNITS
from ._linear import linearise
from ._options import REGULARIZATIONS, SolverOptions, TransientSpec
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
    options: SolverOptions = field(repr=False)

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
             initial: Mapping[str, float] | None = None, y0: np.ndarray | None = None) -> TransientResult:
    """Integrate Eq. (1)-(2) from the static equilibrium plus `initial` offsets (or from the
    absolute state `y0`).  Never raises for a numerical failure: the result carries it."""
    if p.is_batch:
        raise ValueError("simulate takes one parameter point, not a batch")
    o = options
    eq = equilibrium_state(p, law)
    x_eq = eq[:4]
    y_start = _offset(eq, initial) if y0 is None else np.asarray(y0, float).copy()
    model = _core.Model(p.as_array(), law.law_id, law.core_coeffs(),
                        _core.TANH if o.regularization == "tanh" else _core.SWITCH, float(o.epsilon))
    n_out = o.n_samples
    t_out = np.arange(n_out) / o.output_rate
    blowup = 1e4 * float(p.l0)
    control = _core.Control(float(o.rtol), float(o.atol), -1.0, int(o.max_steps), int(o.max_events), blowup)
    contact, fstate = _core.initial_modes(y_start, model)
    t0 = time.perf_counter()
    r = _core.integrate(y_start, contact, fstate, 0.0, float(o.t_end), model, control, t_out)
    wall = time.perf_counter() - t0
    sname = _core.STATUS_NAMES[r.status]
    msg = "" if r.status == _core.OK else _MESSAGES[sname].format(
        max_steps=o.max_steps, t=r.t, blowup=blowup, max_events=o.max_events)
    kinds = np.array(_core.EVENT_NAMES, dtype=object)[r.event_kind] if len(r.event_kind) else np.array([], dtype=object)
    return TransientResult(
        t=t_out[:len(r.samples)], y=r.samples, derived=r.derived, contact=r.modes[:, 0], fstate=r.modes[:, 1],
        events=Events(r.event_t, kinds, r.event_contact, r.event_friction), status=sname, message=msg,
        steps=int(r.steps), rejected=int(r.rejected), rhs_evals=int(r.rhs_evals), wall_s=wall, x_eq=x_eq,
        y0=y_start, final_state=r.y.copy(), params=p, law=law, options=o)
