"""The monodromy of a generic hybrid system: the variational flow between its events and a
saltation matrix at each (the method the compiled core uses for the brake model,
`squeal.transient.core.integrate_variational`, here with scipy's DOP853 so that it can be
checked on systems with known answers: an impacting ball, a relay, a stick-slip oscillator).

A mode has a vector field f, its Jacobian Df and its events; an event is a function g of the
state, positive in the mode, that ends it where it falls through 0.  There the state jumps
by R (the identity, an impact law, or the projection onto a sliding manifold) and the next
mode starts.  A perturbation dy- just before the event maps to dy+ = S dy- just after it, with

    S = DR + (f+ - DR f-) n^T / (n . f-),        n = grad g  (at the event, in the old mode),

so that the state transition matrix over [0, T] is the product of the smooth flows' matrices
and the S of the events between them.  A stick (the state put onto the sliding manifold,
DR a projection whose image is the manifold's tangent space, f+ along it) makes S of rank
n - 1: the multiplier the stick collapses is exactly 0.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass, field

import numpy as np

from ..transient.core import saltation as _saltation


def saltation_matrix(f_minus, f_plus, n, R=None) -> np.ndarray:
    """S = R + (f+ - R f-) n^T / (n . f-) (R: the jump's Jacobian, default the identity)."""
    f_minus = np.asarray(f_minus, float)
    R = np.eye(len(f_minus)) if R is None else np.asarray(R, float)
    return _saltation(f_minus, np.asarray(f_plus, float), np.asarray(n, float), np.ascontiguousarray(R))


@dataclass(frozen=True)
class Event:
    g: Callable[[np.ndarray], float]  # positive in the mode; the event is its fall through 0
    grad: Callable[[np.ndarray], np.ndarray]  # its gradient
    target: Callable[[np.ndarray], Hashable]  # the mode after the event, from the state at it
    reset: Callable[[np.ndarray], np.ndarray] | None = None  # the state's jump (default: none)
    reset_jac: Callable[[np.ndarray], np.ndarray] | None = None  # its Jacobian


@dataclass(frozen=True)
class Mode:
    f: Callable[[np.ndarray], np.ndarray]
    jac: Callable[[np.ndarray], np.ndarray]
    events: tuple[Event, ...] = ()


@dataclass
class HybridSystem:
    modes: dict[Hashable, Mode]
    mode_of: Callable[[np.ndarray], Hashable]  # the mode a state starts in
    rtol: float = 1e-12
    atol: float = 1e-14
    max_events: int = 1000
    log: list = field(default_factory=list)  # (time, mode entered) of the last hybrid_flow's events


def hybrid_flow(sys: HybridSystem, x0, T: float) -> tuple[np.ndarray, np.ndarray]:
    """(phi_T(x0), d phi_T / d x0): the flow of the hybrid system and its state transition
    matrix, the variational equation integrated beside the state in each mode and the
    saltation matrix applied at each event.  Raises RuntimeError on too many events."""
    from scipy.integrate import solve_ivp

    x = np.asarray(x0, float).copy()
    n = len(x)
    phi = np.eye(n)
    mode = sys.mode_of(x)
    t = 0.0
    sys.log = []
    for _ in range(sys.max_events):
        m = sys.modes[mode]

        def aug(_t, z, m=m):
            y, P = z[:n], z[n:].reshape(n, n)
            return np.r_[m.f(y), (m.jac(y) @ P).ravel()]

        evs = []
        for e in m.events:
            fn = lambda _t, z, e=e: e.g(z[:n])
            fn.terminal, fn.direction = True, -1
            evs.append(fn)
        sol = solve_ivp(aug, (t, T), np.r_[x, phi.ravel()], method="DOP853", rtol=sys.rtol, atol=sys.atol, events=evs)
        if sol.status < 0:
            raise RuntimeError(f"the integration failed at t = {sol.t[-1]:.6g}: {sol.message}")
        if sol.status == 0:  # T reached without an event
            z = sol.y[:, -1]
            return z[:n], z[n:].reshape(n, n)
        k = min((k for k, te in enumerate(sol.t_events) if len(te)), key=lambda k: sol.t_events[k][0])
        t = float(sol.t_events[k][0])
        z = sol.y_events[k][0]
        xm, phi = z[:n], z[n:].reshape(n, n)
        e = m.events[k]
        new = e.target(xm)
        xp = e.reset(xm) if e.reset is not None else xm.copy()
        R = e.reset_jac(xm) if e.reset_jac is not None else None
        phi = saltation_matrix(m.f(xm), sys.modes[new].f(xp), e.grad(xm), R) @ phi
        x, mode = xp, new
        sys.log.append((t, new))
    raise RuntimeError(f"more than {sys.max_events} events before T = {T}")
