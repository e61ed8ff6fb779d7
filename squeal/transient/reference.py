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
    q = _unpack(p)
    lp = law.core_coeffs()
    law_id = law.law_id
    reg = 0 if regularization == "tanh" else 1
    m_p, m_d, I, h, e, k1, k2, k3, k_r, k_c, c1, c2, c3, c_r, c_c, l0, v0 = q  # noqa: E741 (I: the paper's pad moment of inertia)
    mus = float(law.mu_static)

    def d_r(s):
        return l0 + s[2] - s[1] - e * s[3]

    def v_r(s):
        return v0 - s[4] - 0.5 * h * s[7]

    def stick_F(s, Fc):
        a = (c1 * s[4] + k1 * s[0]) / m_p - 0.5 * h * (Fc * e - c_r * s[7] - k_r * s[3]) / I
        return a / (1.0 / m_p + h * h / (4.0 * I))

    def Fc_of(s):
        return max(0.0, k_c * d_r(s) + c_c * (s[6] - s[5] - e * s[7]))

    s = np.asarray(y0, float).copy()
    contact = d_r(s) > 0
    fstate = 1 if v_r(s) > 0 else -1
    t = 0.0
    ts, ys, ev_t, ev_k = [], [], [], []
    t_eval = np.asarray(t_eval if t_eval is not None else [t_end], float)
    while t < t_end and len(ev_t) < max_events:
        evs = []

        def g_contact(tt, ss, *_):
            return d_r(ss)

        g_contact.terminal = True
        g_contact.direction = -1 if contact else 1
        evs.append(g_contact)
        if contact and reg == 1 and fstate != 0:

            def g_v(tt, ss, *_):
                return v_r(ss)

            g_v.terminal = True
            g_v.direction = -fstate
            evs.append(g_v)
        if contact and reg == 1 and fstate == 0:

            def g_up(tt, ss, *_):
                fc = Fc_of(ss)
                return mus * fc - stick_F(ss, fc)

            g_up.terminal = True
            g_up.direction = -1

            def g_dn(tt, ss, *_):
                fc = Fc_of(ss)
                return mus * fc + stick_F(ss, fc)

            g_dn.terminal = True
            g_dn.direction = -1
            evs += [g_up, g_dn]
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
            args=(q, law_id, lp, reg, float(epsilon), bool(contact), int(fstate)),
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
        if k == 0:
            contact = not contact
            ev_k.append("recontact" if contact else "separation")
            if contact:
                fstate = 1 if v_r(s) >= 0 else -1
        elif fstate != 0:
            fc = Fc_of(s)
            F = stick_F(s, fc)
            if abs(F) <= mus * fc:
                fstate = 0
                s[4] = v0 - 0.5 * h * s[7]
                ev_k.append("stick")
            else:
                fstate = 1 if F > 0 else -1
                ev_k.append("reversal")
        else:
            fstate = 1 if k == 1 else -1  # g_up (index 1) fired: F_f > mu_s F_c
            ev_k.append("slip")
    return (
        np.concatenate(ts) if ts else np.array([]),
        np.concatenate(ys) if ys else np.zeros((0, 8)),
        np.array(ev_t),
        np.array(ev_k, dtype=object),
    )
