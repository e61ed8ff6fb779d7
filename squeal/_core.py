"""Compiled core of the nonlinear transient: Eq. (1)-(2) with the switching method.

Dormand-Prince 5(4) with Shampine's quartic dense output (the pair of scipy's RK45, same
coefficients and step-size controller), written out for the 8 states so that the whole
stepping loop, event location and output sampling run in numba without allocation.

Modes.  `contact` is 1 while the pad touches the disc (d_r > 0) and 0 when separated;
`fstate` is the friction state of the exact stick-slip model: +1 / -1 slipping with
v_r > 0 / < 0, 0 sticking (v_r = 0, friction force from the constraint, MODEL-NOTES.md).

Event functions (all functions of the state in the current mode):
  g0 = d_r                     separation (+ -> -) / recontact (- -> +)
  g1 = v_r                     slip: stick or friction reversal; tanh: reversal (recorded only)
  g2 = mu_s F_c - F_f          stick -> slip forwards
  g3 = mu_s F_c + F_f          stick -> slip backwards
Each active function has an expected sign, set when its mode is entered, so that a function
that starts a mode at (numerically) zero is not detected again.  A sign change over a step
is located on the dense output by the Illinois method to ~1e-15 s; mode-changing events cut
the step there and the integration restarts in the new mode.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# parameter layout (squeal._params.NAMES), then derived entries the core adds (`with_derived`)
M_P, M_D, I_, H, E, K1, K2, K3, K_R, K_C, C1, C2, C3, C_R, C_C, L0, V0 = range(17)
INV_MP, INV_MD, INV_I, INV_STICK = 17, 18, 19, 20
N_PARAMS = 21

# event kinds
SEPARATION, RECONTACT, STICK, SLIP, REVERSAL = 0, 1, 2, 3, 4
EVENT_NAMES = ("separation", "recontact", "stick", "slip", "reversal")

# status codes
OK, MAX_STEPS, STEP_UNDERFLOW, DIVERGED, TOO_MANY_EVENTS = 0, 1, 2, 3, 4
STATUS_NAMES = ("ok", "max_steps", "step_underflow", "diverged", "too_many_events")

# regularisation
TANH, SWITCH = 0, 1

# Dormand-Prince 5(4) (scipy.integrate RK45)
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
E1, E3, E4, E5, E6, E7 = -71 / 57600, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40
C2_, C3_, C4_, C5_ = 1 / 5, 3 / 10, 4 / 5, 8 / 9
P = np.array([
    [1, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
    [0, 0, 0, 0],
    [0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
    [0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
    [0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632],
    [0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
    [0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
])
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0


@njit(cache=True)
def with_derived(p):
    """The 17 model parameters followed by 1/m_p, 1/m_d, 1/I and 1/(1/m_p + h^2/(4I)): the
    right-hand side multiplies instead of dividing (an evaluation is a few tens of ns)."""
    if p.shape[0] >= N_PARAMS:
        return p
    q = np.empty(N_PARAMS)
    q[:17] = p[:17]
    q[INV_MP] = 1.0 / p[M_P]
    q[INV_MD] = 1.0 / p[M_D]
    q[INV_I] = 1.0 / p[I_]
    q[INV_STICK] = 1.0 / (1.0 / p[M_P] + 0.25 * p[H] * p[H] / p[I_])
    return q


@njit(cache=True, inline="always")
def fast_tanh(x):
    # tanh(x) rounds to +-1 in double precision for |x| > 19.1; the common case eps*v_r >> 1
    if x > 20.0:
        return 1.0
    if x < -20.0:
        return -1.0
    return math.tanh(x)


@njit(cache=True, inline="always")
def mu_of(law, lp, v_abs):
    if law == 0:  # Coulomb
        return lp[0]
    # Stribeck, Eq. (4)
    return lp[1] + (lp[0] - lp[1]) * math.exp(-lp[2] * v_abs)


@njit(cache=True, inline="always")
def stick_force(y, p, Fc):
    """Friction force that keeps d(v_r)/dt = 0 (MODEL-NOTES.md)."""
    num = (p[C1] * y[4] + p[K1] * y[0]) * p[INV_MP] - 0.5 * p[H] * (Fc * p[E] - p[C_R] * y[7] - p[K_R] * y[3]) * p[INV_I]
    return num * p[INV_STICK]


@njit(cache=True, inline="always")
def forces(y, p, law, lp, reg, eps, contact, fstate, clamp=True):
    """(d_r, v_r, F_c, F_f) at state y in the given mode.

    clamp=False continues the contact force smoothly past d_r = 0 when there is no contact
    damping: the integrator then sees smooth equations in each mode and the separation event
    cuts the step exactly where F_c = k_c d_r reaches zero (a clamp would put a kink inside
    the step that crosses the event and get it rejected).  With c_c > 0 the clamp is physics
    (the force can vanish while d_r > 0) and stays."""
    d_r = p[L0] + y[2] - y[1] - p[E] * y[3]
    v_r = p[V0] - y[4] - 0.5 * p[H] * y[7]
    if contact == 0:
        return d_r, v_r, 0.0, 0.0
    Fc = p[K_C] * d_r + p[C_C] * (y[6] - y[5] - p[E] * y[7])
    if Fc < 0.0:  # a contact cannot pull (nested ifs: `a and (b or c)` compiles to slow code)
        if clamp:
            Fc = 0.0
        elif p[C_C] > 0.0:
            Fc = 0.0
    if reg == TANH:
        Ff = mu_of(law, lp, abs(v_r)) * Fc * fast_tanh(eps * v_r)
    elif fstate == 0:
        Ff = stick_force(y, p, Fc)
    else:
        Ff = fstate * mu_of(law, lp, abs(v_r)) * Fc
    return d_r, v_r, Fc, Ff


@njit(cache=True, inline="always")
def rhs(y, p, law, lp, reg, eps, contact, fstate, K, r):
    """dy/dt into row r of K (rows, not slices: a slice would cost an array view per call)."""
    d_r, v_r, Fc, Ff = forces(y, p, law, lp, reg, eps, contact, fstate, False)
    K[r, 0] = y[4]
    K[r, 1] = y[5]
    K[r, 2] = y[6]
    K[r, 3] = y[7]
    K[r, 4] = (Ff - p[C1] * y[4] - p[K1] * y[0]) * p[INV_MP]
    K[r, 5] = (Fc - p[C2] * y[5] - p[K2] * y[1]) * p[INV_MP]
    K[r, 6] = (-Fc - p[C3] * y[6] - p[K3] * y[2]) * p[INV_MD]
    K[r, 7] = (Fc * p[E] + 0.5 * Ff * p[H] - p[C_R] * y[7] - p[K_R] * y[3]) * p[INV_I]


@njit(cache=True)
def rhs_value(y, p, law, lp, reg, eps, contact, fstate):
    dy = np.empty((1, 8))
    rhs(y, with_derived(p), law, lp, reg, eps, contact, fstate, dy, 0)
    return dy[0]


@njit(cache=True, inline="always")
def event_values(y, p, law, lp, reg, eps, contact, fstate, g):
    g[0] = p[L0] + y[2] - y[1] - p[E] * y[3]  # d_r
    g[1] = p[V0] - y[4] - 0.5 * p[H] * y[7]  # v_r
    if reg == SWITCH and contact == 1 and fstate == 0:  # the stick limits, only while sticking
        _, _, Fc, Ff = forces(y, p, law, lp, reg, eps, contact, fstate, False)
        mus = mu_of(law, lp, 0.0)
        g[2] = mus * Fc - Ff
        g[3] = mus * Fc + Ff
    else:
        g[2] = 1.0
        g[3] = 1.0


@njit(cache=True, inline="always")
def dense(y0, h, Q, theta, out):
    t2 = theta * theta
    t3 = t2 * theta
    t4 = t3 * theta
    for i in range(8):
        out[i] = y0[i] + h * (Q[i, 0] * theta + Q[i, 1] * t2 + Q[i, 2] * t3 + Q[i, 3] * t4)


@njit(cache=True, inline="always")
def dense_coeffs(K, Q):
    for i in range(8):
        for j in range(4):
            Q[i, j] = (K[0, i] * P[0, j] + K[2, i] * P[2, j] + K[3, i] * P[3, j]
                       + K[4, i] * P[4, j] + K[5, i] * P[5, j] + K[6, i] * P[6, j])


@njit(cache=True, inline="always")
def err_norm(y, ynew, K, h, rtol, atol):
    s = 0.0
    for i in range(8):
        e = h * (E1 * K[0, i] + E3 * K[2, i] + E4 * K[3, i] + E5 * K[4, i] + E6 * K[5, i] + E7 * K[6, i])
        sc = atol + rtol * max(abs(y[i]), abs(ynew[i]))
        s += (e / sc) ** 2
    return math.sqrt(s / 8.0)


@njit(cache=True)
def initial_modes(y, p, law, lp, reg):
    """Contact and friction state implied by a state (stick when v_r = 0 and it can hold)."""
    p = with_derived(p)
    d_r = p[L0] + y[2] - y[1] - p[E] * y[3]
    contact = 1 if d_r > 0.0 else 0
    if d_r == 0.0 and (y[6] - y[5] - p[E] * y[7]) > 0.0:
        contact = 1
    v_r = p[V0] - y[4] - 0.5 * p[H] * y[7]
    fstate = 1 if v_r > 0 else -1
    if reg == SWITCH and contact == 1 and v_r == 0.0:
        _, _, Fc, _ = forces(y, p, law, lp, reg, 0.0, 1, 1)
        Fs = stick_force(y, p, Fc)
        if abs(Fs) <= mu_of(law, lp, 0.0) * Fc:
            fstate = 0
        else:
            fstate = 1 if Fs > 0 else -1
    return contact, fstate


@njit(cache=True)
def set_expected(y, p, law, lp, reg, eps, contact, fstate, gs):
    """Expected signs of the event functions on entering a mode (0 = inactive)."""
    gs[0] = 1.0 if contact == 1 else -1.0
    gs[1] = 0.0
    gs[2] = 0.0
    gs[3] = 0.0
    if contact == 1:
        if reg == TANH:
            v_r = p[V0] - y[4] - 0.5 * p[H] * y[7]
            gs[1] = 1.0 if v_r >= 0.0 else -1.0
        elif fstate == 0:
            gs[2] = 1.0
            gs[3] = 1.0
        else:
            gs[1] = float(fstate)


@njit(cache=True)
def select_initial_step(y, K, p, law, lp, reg, eps, contact, fstate, t_span, rtol, atol):
    """Hairer, Norsett & Wanner II.4, as scipy does; f(y) is in row 0 of K, row 1 is scratch."""
    d0 = 0.0
    d1 = 0.0
    for i in range(8):
        sc = atol + abs(y[i]) * rtol
        d0 += (y[i] / sc) ** 2
        d1 += (K[0, i] / sc) ** 2
    d0 = math.sqrt(d0 / 8)
    d1 = math.sqrt(d1 / 8)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, t_span)
    y1 = np.empty(8)
    for i in range(8):
        y1[i] = y[i] + h0 * K[0, i]
    rhs(y1, p, law, lp, reg, eps, contact, fstate, K, 1)
    d2 = 0.0
    for i in range(8):
        sc = atol + abs(y[i]) * rtol
        d2 += ((K[1, i] - K[0, i]) / sc) ** 2
    d2 = math.sqrt(d2 / 8) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1 / 5)
    return min(100 * h0, h1, t_span)


@njit(cache=True, inline="always")
def store_sample(ys, ds, ms, k, y, p, law, lp, reg, eps, contact, fstate):
    """Sample k: the state, the derived quantities (physical, clamped F_c) and the modes."""
    for i in range(8):
        ys[k, i] = y[i]
    d_r, v_r, Fc, Ff = forces(y, p, law, lp, reg, eps, contact, fstate, True)
    ds[k, 0] = d_r
    ds[k, 1] = v_r
    ds[k, 2] = Fc
    ds[k, 3] = Ff
    ms[k, 0] = contact
    ms[k, 1] = fstate


@njit(cache=True, inline="always")
def dp_step(y, h, p, law, lp, reg, eps, contact, fstate, K, ytmp, ynew):
    """One Dormand-Prince step from y (K[0] = f(y)) of size h: fills K[1:7] and ynew."""
    for i in range(8):
        ytmp[i] = y[i] + h * A21 * K[0, i]
    rhs(ytmp, p, law, lp, reg, eps, contact, fstate, K, 1)
    for i in range(8):
        ytmp[i] = y[i] + h * (A31 * K[0, i] + A32 * K[1, i])
    rhs(ytmp, p, law, lp, reg, eps, contact, fstate, K, 2)
    for i in range(8):
        ytmp[i] = y[i] + h * (A41 * K[0, i] + A42 * K[1, i] + A43 * K[2, i])
    rhs(ytmp, p, law, lp, reg, eps, contact, fstate, K, 3)
    for i in range(8):
        ytmp[i] = y[i] + h * (A51 * K[0, i] + A52 * K[1, i] + A53 * K[2, i] + A54 * K[3, i])
    rhs(ytmp, p, law, lp, reg, eps, contact, fstate, K, 4)
    for i in range(8):
        ytmp[i] = y[i] + h * (A61 * K[0, i] + A62 * K[1, i] + A63 * K[2, i] + A64 * K[3, i] + A65 * K[4, i])
    rhs(ytmp, p, law, lp, reg, eps, contact, fstate, K, 5)
    for i in range(8):
        ynew[i] = y[i] + h * (B1 * K[0, i] + B3 * K[2, i] + B4 * K[3, i] + B5 * K[4, i] + B6 * K[5, i])
    rhs(ynew, p, law, lp, reg, eps, contact, fstate, K, 6)


@njit(cache=True)
def integrate(y0, contact, fstate, t0, t1, p, law, lp, reg, eps, rtol, atol, h_init, max_steps,
              t_out, max_events, blowup):
    """Integrate from t0 to t1.  Samples the state at the times t_out (ascending, within
    [t0, t1]).  Returns (status, t, y, contact, fstate, h, n_accepted, n_rejected, n_rhs,
    samples y (n, 8), derived (n, 4: d_r, v_r, F_c, F_f), sample modes (n, 2), n_samples,
    event times, event kinds, n_events)."""
    p = with_derived(p)
    n_out = t_out.shape[0]
    ys = np.empty((n_out, 8))
    ds = np.empty((n_out, 4))
    ms = np.empty((n_out, 2), dtype=np.int8)
    ev_t = np.empty(max_events)
    ev_k = np.empty(max_events, dtype=np.int8)
    n_ev = 0
    k_out = 0

    y = y0.copy()
    ynew = np.empty(8)
    ytmp = np.empty(8)
    K = np.empty((7, 8))
    Q = np.empty((8, 4))
    g_old = np.empty(4)
    g_new = np.empty(4)
    g_c = np.empty(4)
    gs = np.empty(4)

    t = t0
    rhs(y, p, law, lp, reg, eps, contact, fstate, K, 0)
    n_rhs = 1
    set_expected(y, p, law, lp, reg, eps, contact, fstate, gs)
    event_values(y, p, law, lp, reg, eps, contact, fstate, g_old)

    # samples at t0 itself
    while k_out < n_out and t_out[k_out] <= t0:
        store_sample(ys, ds, ms, k_out, y, p, law, lp, reg, eps, contact, fstate)
        k_out += 1

    if h_init > 0:
        h = min(h_init, t1 - t0)
    else:
        h = select_initial_step(y, K, p, law, lp, reg, eps, contact, fstate, t1 - t0, rtol, atol)
        n_rhs += 1
    n_acc = 0
    n_rej = 0
    status = OK
    step_rejected = False

    while t < t1:
        if n_acc + n_rej >= max_steps:
            status = MAX_STEPS
            break
        if h < 1e-14 * max(abs(t), 1e-300) or h < 1e-300:
            status = STEP_UNDERFLOW
            break
        if t + h > t1:
            h = t1 - t
        dp_step(y, h, p, law, lp, reg, eps, contact, fstate, K, ytmp, ynew)
        n_rhs += 6
        err = err_norm(y, ynew, K, h, rtol, atol)
        if not (err <= 1.0):
            if not math.isfinite(err):
                fac = MIN_FACTOR
            else:
                fac = max(MIN_FACTOR, SAFETY * err ** -0.2)
            h *= fac
            n_rej += 1
            step_rejected = True
            continue
        n_acc += 1
        if err == 0.0:
            fac = MAX_FACTOR
        else:
            fac = min(MAX_FACTOR, SAFETY * err ** -0.2)
        if step_rejected:
            fac = min(1.0, fac)
        step_rejected = False

        # --- dense output (only for steps that sample or locate an event) and events ---
        have_q = False
        event_values(ynew, p, law, lp, reg, eps, contact, fstate, g_new)
        best = -1
        best_theta = 2.0
        for k in range(4):
            if gs[k] == 0.0 or g_new[k] * gs[k] >= 0.0:
                continue
            if not have_q:
                dense_coeffs(K, Q)
                have_q = True
            # Illinois on theta in [0, 1]; f(a) has the expected sign, f(b) the other
            a = 0.0
            b = 1.0
            fa = g_old[k] if g_old[k] * gs[k] > 0.0 else gs[k] * 1e-300
            fb = g_new[k]
            side = 0
            for _ in range(100):
                c = (a * fb - b * fa) / (fb - fa)
                if not (a < c < b):
                    c = 0.5 * (a + b)
                dense(y, h, Q, c, ytmp)
                event_values(ytmp, p, law, lp, reg, eps, contact, fstate, g_c)
                fc = g_c[k]
                if fc * gs[k] < 0.0:  # crossed: c is a new b
                    b = c
                    fb = fc
                    if side == -1:
                        fa *= 0.5
                    side = -1
                elif fc * gs[k] > 0.0:
                    a = c
                    fa = fc
                    if side == 1:
                        fb *= 0.5
                    side = 1
                else:
                    b = c
                    break
                if (b - a) * h <= 4e-16 * max(1.0, abs(t)) + 1e-18:
                    break
            if b < best_theta:
                best_theta = b
                best = k

        # record-only reversal (tanh) when nothing switches before it
        if best == 1 and reg == TANH:
            if n_ev >= max_events:
                status = TOO_MANY_EVENTS
                break
            ev_t[n_ev] = t + best_theta * h
            ev_k[n_ev] = REVERSAL
            n_ev += 1
            gs[1] = -gs[1]
            best = -1
            if gs[0] * g_new[0] < 0.0:  # a contact event later in the same step
                # locate it on the next pass: retry the step boundary logic by bisection
                a = best_theta
                b = 1.0
                fa = gs[0] * 1e-300
                fb = g_new[0]
                for _ in range(200):
                    c = 0.5 * (a + b)
                    dense(y, h, Q, c, ytmp)
                    event_values(ytmp, p, law, lp, reg, eps, contact, fstate, g_c)
                    if g_c[0] * gs[0] < 0.0:
                        b = c
                    else:
                        a = c
                    if (b - a) * h <= 4e-16 * max(1.0, abs(t)) + 1e-18:
                        break
                best = 0
                best_theta = b

        t_b = t + h if best < 0 else t + best_theta * h
        if best >= 0 and best_theta >= 1.0:
            t_b = t + h
        # samples in (t, t_b]
        if k_out < n_out and t_out[k_out] <= t_b and not have_q:
            dense_coeffs(K, Q)
            have_q = True
        while k_out < n_out and t_out[k_out] <= t_b:
            th = (t_out[k_out] - t) / h
            dense(y, h, Q, th, ytmp)
            store_sample(ys, ds, ms, k_out, ytmp, p, law, lp, reg, eps, contact, fstate)
            k_out += 1

        if best < 0:
            t = t + h
            for i in range(8):
                y[i] = ynew[i]
                K[0, i] = K[6, i]
            for k in range(4):
                g_old[k] = g_new[k]
        else:
            # the state at the event from a fresh step of the cut length (5th order, not the
            # 4th-order interpolant), so that each switch adds no more than one step's error
            if t_b > t:
                dp_step(y, t_b - t, p, law, lp, reg, eps, contact, fstate, K, ytmp, ynew)
                n_rhs += 6
                for i in range(8):
                    y[i] = ynew[i]
            t = t_b
            if n_ev >= max_events:
                status = TOO_MANY_EVENTS
                break
            ev_t[n_ev] = t
            if best == 0:
                if contact == 1:
                    contact = 0
                    ev_k[n_ev] = SEPARATION
                else:
                    contact = 1
                    ev_k[n_ev] = RECONTACT
                    v_r = p[V0] - y[4] - 0.5 * p[H] * y[7]
                    fstate = 1 if v_r >= 0.0 else -1
            elif best == 1:  # exact model: v_r reached 0 while slipping
                _, _, Fc, _ = forces(y, p, law, lp, reg, eps, contact, fstate)
                Fs = stick_force(y, p, Fc)
                if abs(Fs) <= mu_of(law, lp, 0.0) * Fc:
                    fstate = 0
                    y[4] = p[V0] - 0.5 * p[H] * y[7]  # put the state on v_r = 0 exactly
                    ev_k[n_ev] = STICK
                else:
                    fstate = 1 if Fs > 0.0 else -1
                    ev_k[n_ev] = REVERSAL
            else:  # stick limit reached
                fstate = 1 if best == 2 else -1
                ev_k[n_ev] = SLIP
            n_ev += 1
            set_expected(y, p, law, lp, reg, eps, contact, fstate, gs)
            rhs(y, p, law, lp, reg, eps, contact, fstate, K, 0)
            n_rhs += 1
            event_values(y, p, law, lp, reg, eps, contact, fstate, g_old)

        # blow-up guard
        bad = False
        for i in range(8):
            if not math.isfinite(y[i]):
                bad = True
        for i in range(4):
            if abs(y[i]) > blowup:
                bad = True
        if bad:
            status = DIVERGED
            break
        h *= fac

    return (status, t, y, contact, fstate, h, n_acc, n_rej, n_rhs,
            ys, ds, ms, k_out, ev_t, ev_k, n_ev)
