"""An independent reference: Eq. (1)-(2) integrated by scipy.integrate.solve_ivp with its own
event location (terminal events, restart in the new mode).  Written apart from `_core` (its
own right-hand side, its own mode logic) so that the two can check each other.  Slow; for
tests and benchmarks."""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp

from ..model.layout import CORE_NAMES
from ..model.params import Params


def _unpack(p: Params):
    """The parameters in the order `_ref_rhs` and `reference_solve` unpack them."""
    return tuple(float(getattr(p, n)) for n in CORE_NAMES)


@njit(cache=True)
def _ref_rhs(t, s, q, law, lp, reg, eps, contact, fstate):
    m_p, m_d, I, h, e, k1, k2, k3, k_r, k_c, c1, c2, c3, c_r, c_c, l0, v0 = q  # noqa: E741 (I: the paper's pad moment of inertia)
    x1, x2, x3, th, u1, u2, u3, w = s
    dr = l0 + x3 - x2 - e * th
    vr = v0 - u1 - 0.5 * h * w
    if contact:
        Fc = max(0.0, k_c * dr + c_c * (u3 - u2 - e * w))
    else:
        Fc = 0.0
    mu = lp[0] if law == 0 else lp[1] + (lp[0] - lp[1]) * np.exp(-lp[2] * abs(vr))
    if not contact:
        Ff = 0.0
    elif reg == 0:
        Ff = mu * Fc * np.tanh(eps * vr)
    elif fstate == 0:
        # d(v_r)/dt = -a1 - h/2 a_theta = 0 solved for F_f
        a = (c1 * u1 + k1 * x1) / m_p - 0.5 * h * (Fc * e - c_r * w - k_r * th) / I
        Ff = a / (1.0 / m_p + h * h / (4.0 * I))
    else:
        Ff = fstate * mu * Fc
    return np.array(
        [
            u1,
            u2,
            u3,
            w,
            (-c1 * u1 - k1 * x1 + Ff) / m_p,
            (-c2 * u2 - k2 * x2 + Fc) / m_p,
            (-c3 * u3 - k3 * x3 - Fc) / m_d,
            (-c_r * w - k_r * th + Fc * e + 0.5 * Ff * h) / I,
        ]
    )


class _Modes:
    """The mode logic of the reference: the contact gap, the slip velocity, the sticking force,
    the event functions of a mode and the mode after an event (contact, friction state +1 / -1
    slipping forwards / backwards, 0 sticking)."""

    def __init__(self, p: Params, law, reg: int):
        self.q = _unpack(p)
        self.m_p, _, self.I, self.h, self.e, self.k1, _, _, self.k_r, self.k_c = self.q[:10]
        self.c1, _, _, self.c_r, self.c_c, self.l0, self.v0 = self.q[10:]
        self.mus, self.reg = float(law.mu_static), reg

    def d_r(self, s):
        return self.l0 + s[2] - s[1] - self.e * s[3]

    def v_r(self, s):
        return self.v0 - s[4] - 0.5 * self.h * s[7]

    def Fc(self, s):
        return max(0.0, self.k_c * self.d_r(s) + self.c_c * (s[6] - s[5] - self.e * s[7]))

    def stick_F(self, s, Fc):
        """The friction force that keeps v_r = 0 (d(v_r)/dt = -a1 - h/2 a_theta = 0 solved for F_f)."""
        a = (self.c1 * s[4] + self.k1 * s[0]) / self.m_p
        a -= 0.5 * self.h * (Fc * self.e - self.c_r * s[7] - self.k_r * s[3]) / self.I
        return a / (1.0 / self.m_p + self.h * self.h / (4.0 * self.I))

    def events(self, contact: bool, fstate: int) -> list:
        """The terminal events of a mode: contact change first, then the friction state's."""

        def event(g, direction):
            g.terminal, g.direction = True, direction
            return g

        evs = [event(lambda tt, ss, *_: self.d_r(ss), -1 if contact else 1)]
        if contact and self.reg == 1 and fstate != 0:
            evs.append(event(lambda tt, ss, *_: self.v_r(ss), -fstate))
        if contact and self.reg == 1 and fstate == 0:
            evs.append(event(lambda tt, ss, *_: self.mus * self.Fc(ss) - self.stick_F(ss, self.Fc(ss)), -1))
            evs.append(event(lambda tt, ss, *_: self.mus * self.Fc(ss) + self.stick_F(ss, self.Fc(ss)), -1))
        return evs

    def after(self, k: int, s, contact: bool, fstate: int) -> tuple[bool, int, str]:
        """(contact, friction state, event kind) after event k of the mode fired at state s
        (s is changed in place where sticking pins the pad to the disc)."""
        if k == 0:
            contact = not contact
            return (
                contact,
                (1 if self.v_r(s) >= 0 else -1) if contact else fstate,
                ("recontact" if contact else "separation"),
            )
        if fstate == 0:
            return contact, 1 if k == 1 else -1, "slip"  # the first stick event: F_f > mu_s F_c
        fc = self.Fc(s)
        F = self.stick_F(s, fc)
        if abs(F) <= self.mus * fc:
            s[4] = self.v0 - 0.5 * self.h * s[7]
            return contact, 0, "stick"
        return contact, 1 if F > 0 else -1, "reversal"


def reference_solve(
    p: Params,
    law,
    y0,
    t_end,
    *,
    regularization="tanh",
    epsilon=1e4,
    rtol=1e-10,
    atol=1e-14,
    method="DOP853",
    t_eval=None,
    max_events=100000,
):
    """Returns (t_eval, y at t_eval (n, 8), event times, event kinds)."""
    reg = 0 if regularization == "tanh" else 1
    m = _Modes(p, law, reg)
    args = (m.q, law.law_id, law.core_coeffs(), reg, float(epsilon))
    s = np.asarray(y0, float).copy()
    contact, fstate = m.d_r(s) > 0, 1 if m.v_r(s) > 0 else -1
    t = 0.0
    ts, ys, ev_t, ev_k = [], [], [], []
    t_eval = np.asarray(t_eval if t_eval is not None else [t_end], float)
    while t < t_end and len(ev_t) < max_events:
        evs = m.events(contact, fstate)
        te = t_eval[(t_eval > t) & (t_eval <= t_end)] if t > 0 else t_eval[t_eval <= t_end]
        sol = solve_ivp(
            _ref_rhs,
            (t, t_end),
            s,
            method=method,
            rtol=rtol,
            atol=atol,
            events=evs,
            t_eval=te,
            args=(*args, bool(contact), int(fstate)),
        )
        if sol.status < 0:
            raise RuntimeError(sol.message)
        ts.append(sol.t)
        ys.append(np.asarray(sol.y, float).reshape(8, -1).T)
        if sol.status == 0:
            break
        # which event fired first
        k = min((i for i in range(len(evs)) if len(sol.t_events[i])), key=lambda i: sol.t_events[i][0])
        t = float(sol.t_events[k][0])
        s = sol.y_events[k][0].copy()
        ev_t.append(t)
        contact, fstate, kind = m.after(k, s, contact, fstate)
        ev_k.append(kind)
    return (
        np.concatenate(ts) if ts else np.array([]),
        np.concatenate(ys) if ys else np.zeros((0, 8)),
        np.array(ev_t),
        np.array(ev_k, dtype=object),
    )
