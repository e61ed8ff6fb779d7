"""Nonlinear transient simulation (paper Sect. 4): the Python face of the compiled core."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from . import _core
from ._linear import linearise
from ._options import REGULARIZATIONS, STATE_NAMES, STATE_UNITS, SolverOptions, TransientSpec
from ._params import Params, ParameterError

DERIVED_NAMES = ("d_r", "v_r", "F_c", "F_f")
DERIVED_UNITS = ("m", "m/s", "N", "N")


@dataclass(frozen=True)
class Events:
    t: np.ndarray
    kind: np.ndarray  # str

    def of(self, kind: str) -> np.ndarray:
        return self.t[self.kind == kind]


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
    final_modes: tuple[int, int]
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


def initial_state(p: Params, law, initial: Mapping[str, float] | None = None) -> np.ndarray:
    """The static equilibrium plus offsets {state name: value}."""
    return _offset(equilibrium_state(p, law), initial)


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
    pa = p.as_array()
    lp = law.core_coeffs()
    reg = _core.TANH if o.regularization == "tanh" else _core.SWITCH
    n_out = o.n_samples
    t_out = np.arange(n_out) / o.output_rate
    blowup = 1e4 * float(p.l0)
    contact, fstate = _core.initial_modes(y_start, pa, law.law_id, lp, reg)
    t0 = time.perf_counter()
    r = _core.integrate(y_start, contact, fstate, 0.0, float(o.t_end), pa, law.law_id, lp, reg,
                        float(o.epsilon), float(o.rtol), float(o.atol), -1.0, int(o.max_steps),
                        t_out, int(o.max_events), blowup)
    wall = time.perf_counter() - t0
    (status, t_fin, y_fin, c_fin, f_fin, _h, n_acc, n_rej, n_rhs, ys, ds, ms, k_out, ev_t, ev_k, n_ev) = r
    sname = _core.STATUS_NAMES[status]
    msg = "" if status == _core.OK else _MESSAGES[sname].format(
        max_steps=o.max_steps, t=t_fin, blowup=blowup, max_events=o.max_events)
    kinds = np.array(_core.EVENT_NAMES, dtype=object)[ev_k[:n_ev]] if n_ev else np.array([], dtype=object)
    return TransientResult(
        t=t_out[:k_out], y=ys[:k_out], derived=ds[:k_out], contact=ms[:k_out, 0], fstate=ms[:k_out, 1],
        events=Events(ev_t[:n_ev].copy(), kinds), status=sname, message=msg, steps=int(n_acc),
        rejected=int(n_rej), rhs_evals=int(n_rhs), wall_s=wall, x_eq=x_eq, y0=y_start,
        final_state=y_fin.copy(), final_modes=(int(c_fin), int(f_fin)), params=p, law=law, options=o)
