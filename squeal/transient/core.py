"""Compiled core of the nonlinear transient: Eq. (1)-(2) with the switching method.

Dormand-Prince 5(4) with Shampine's quartic dense output (the pair of scipy's RK45, same
coefficients and step-size controller), written out for the 8 states so that the whole
stepping loop, event location and output sampling run in numba without allocation.

Modes.  `contact` is 1 while the pad touches the disc (d_r > 0) and 0 when separated;
`fstate` is the friction state of the exact stick-slip model: +1 / -1 slipping with
v_r > 0 / < 0, 0 sticking (v_r = 0, friction force from the constraint, docs/MODEL.md).

Event functions (all functions of the state in the current mode):
  g0 = d_r                     separation (+ -> -) / recontact (- -> +)
  g1 = v_r                     slip: stick or friction reversal; tanh: reversal (recorded only)
  g2 = mu_s F_c - F_f          stick -> slip forwards
  g3 = mu_s F_c + F_f          stick -> slip backwards
Each active function has an expected sign, set when its mode is entered, so that a function
that starts a mode at (numerically) zero is not detected again.  A sign change over a step
is located on the dense output by the Illinois method to ~1e-15 s (`locate`); mode-changing
events cut the step there and the integration restarts in the new mode (`apply_event`).

`integrate` takes the equations as one named tuple (`Model`: parameter vector in the `_layout`
order, friction law id and coefficients, regularisation, tanh steepness) and the solver
settings as another (`Control`), and returns one record (`Integration`).  The compiled helpers
take the model's fields one by one, and the work done on every step stays in `integrate`'s
loop.  Speed rule: numba increments and decrements a reference count (an atomic operation)
for every array a helper receives, inlined or not, and prunes the pair only in straight-line
code; so no helper on the hot path both takes arrays and branches beyond what the stage
evaluation always did (`d_r`, `v_r` are straight-line, `contact_force` takes scalars).
Broken, the rule made the loop 2.5x slower.  Helpers that run only on events (`locate`,
`locate_events`, `apply_event`) are exempt, and so is the variational flow of the orbits'
monodromy (`integrate_variational`: the state transition matrix beside the state, the
Jacobian of the right-hand side in every mode, a saltation matrix at every event).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from ..model.layout import (
    C1,
    C2,
    C3,
    C_C,
    C_R,
    D_R,
    DTHETA,
    DX1,
    DX2,
    DX3,
    F_C,
    F_F,
    INERTIA,
    INV_I,
    INV_MD,
    INV_MP,
    INV_STICK,
    K1,
    K2,
    K3,
    K_C,
    K_R,
    L0,
    M_D,
    M_P,
    N_MODEL,
    N_PARAMS,
    N_STATE,
    OFFSET,
    PARAM_INDEX,
    THETA,
    V0,
    V_R,
    X1,
    X2,
    X3,
    H,
)

# event kinds
SEPARATION, RECONTACT, STICK, SLIP, REVERSAL = 0, 1, 2, 3, 4
EVENT_NAMES = ("separation", "recontact", "stick", "slip", "reversal")

# status codes
OK, MAX_STEPS, STEP_UNDERFLOW, DIVERGED, TOO_MANY_EVENTS = 0, 1, 2, 3, 4
STATUS_NAMES = ("ok", "max_steps", "step_underflow", "diverged", "too_many_events")

# regularisation
TANH, SWITCH = 0, 1

#: the equations: p (parameter vector, `_layout`), law id, law coefficients, TANH | SWITCH, epsilon
Model = namedtuple("Model", "p law lp reg eps")
#: solver settings: tolerances, initial step (<= 0: choose), step and event budgets, blow-up bound
Control = namedtuple("Control", "rtol atol h_init max_steps max_events blowup")
#: what `integrate` returns: the final state and modes, the step size to go on with, the counts,
#: the samples at t_out (state, derived d_r/v_r/F_c/F_f, modes contact/fstate) and the events
#: (time, kind, and the contact and friction state after each; see `integrate`)
Integration = namedtuple(
    "Integration",
    "status t y contact fstate h steps rejected rhs_evals "
    "samples derived modes event_t event_kind event_contact event_friction",
)


@njit(cache=True)
def compiled_layout():
    """The layout indices as the (possibly cached) compiled code has them."""
    return (
        M_P,
        M_D,
        INERTIA,
        H,
        OFFSET,
        K1,
        K2,
        K3,
        K_R,
        K_C,
        C1,
        C2,
        C3,
        C_R,
        C_C,
        L0,
        V0,
        INV_MP,
        INV_MD,
        INV_I,
        INV_STICK,
        N_PARAMS,
    )


# numba's cache is keyed on this file only: a layout that changed in `_params` would be
# compiled in with its old indices
if compiled_layout() != PARAM_INDEX + (INV_MP, INV_MD, INV_I, INV_STICK, N_PARAMS):
    raise ImportError(
        "squeal/_core.py: the numba cache holds an older parameter layout; "
        "delete squeal/__pycache__/_core.*.nbi and *.nbc"
    )

# Dormand-Prince 5(4) (scipy.integrate RK45): nodes are implied by the rows of A
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
E1, E3, E4, E5, E6, E7 = -71 / 57600, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40  # error weights
P_DENSE = np.array(
    [  # Shampine's quartic interpolant, per stage
        [1, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
        [0, 0, 0, 0],
        [0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
        [0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
        [0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632],
        [0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
        [0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
    ]
)
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0


# ---------------------------------------------------------------------------------------
# the physics: Eq. (1)-(5) in the state and parameter layout of `_layout`
# ---------------------------------------------------------------------------------------
@njit(cache=True)
def with_derived(p):
    """The model parameters followed by 1/m_p, 1/m_d, 1/I and 1/(1/m_p + h^2/(4I)): the
    right-hand side multiplies instead of dividing (an evaluation is a few tens of ns)."""
    if p.shape[0] >= N_PARAMS:
        return p
    q = np.empty(N_PARAMS)
    for i in range(N_MODEL):  # a loop: a slice assignment compiles numba's shape-error formatting (~2 s)
        q[i] = p[i]
    q[INV_MP] = 1.0 / p[M_P]
    q[INV_MD] = 1.0 / p[M_D]
    q[INV_I] = 1.0 / p[INERTIA]
    q[INV_STICK] = 1.0 / (1.0 / p[M_P] + 0.25 * p[H] * p[H] / p[INERTIA])
    return q


@njit(cache=True, inline="always")
def d_r(y, p):
    """Compression of the contact spring (> 0: in contact)."""
    return p[L0] + y[X3] - y[X2] - p[OFFSET] * y[THETA]


@njit(cache=True, inline="always")
def d_r_rate(y, p):
    """d(d_r)/dt."""
    return y[DX3] - y[DX2] - p[OFFSET] * y[DTHETA]


@njit(cache=True, inline="always")
def v_r(y, p):
    """Relative sliding velocity of the disc against the pad's contact point."""
    return p[V0] - y[DX1] - 0.5 * p[H] * y[DTHETA]


@njit(cache=True, inline="always")
def onto_stick(y, p):
    """Put the state on the stick manifold v_r = 0 exactly (by the pad's tangential velocity)."""
    y[DX1] = p[V0] - 0.5 * p[H] * y[DTHETA]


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
def contact_force(k_c, c_c, dr, dr_rate, clamp):
    """F_c of Eq. (5) in contact, from d_r and its rate.  clamp=False continues it smoothly past
    d_r = 0 when there is no contact damping: the integrator then sees smooth equations in each
    mode and the separation event cuts the step exactly where F_c = k_c d_r reaches zero (a
    clamp would put a kink inside the step that crosses the event and get it rejected).  With
    c_c > 0 the clamp is physics (the force can vanish while d_r > 0) and stays.  Scalars only:
    see the module docstring."""
    Fc = k_c * dr + c_c * dr_rate
    if Fc < 0.0:  # a contact cannot pull (nested ifs: `a and (b or c)` compiles to slow code)
        if clamp:
            Fc = 0.0
        elif c_c > 0.0:
            Fc = 0.0
    return Fc


@njit(cache=True, inline="always")
def stick_force(y, p, Fc):
    """Friction force that keeps d(v_r)/dt = 0 (docs/MODEL.md)."""
    num = (p[C1] * y[DX1] + p[K1] * y[X1]) * p[INV_MP] - 0.5 * p[H] * (
        Fc * p[OFFSET] - p[C_R] * y[DTHETA] - p[K_R] * y[THETA]
    ) * p[INV_I]
    return num * p[INV_STICK]


@njit(cache=True, inline="always")
def stick_or_slip(y, p, law, lp):
    """Friction state at v_r = 0 in contact (exact model): 0, stick, when the force that holds
    v_r = 0 is inside the friction cone mu_s F_c, else the direction it slips in (+1 / -1)."""
    Fc = contact_force(p[K_C], p[C_C], d_r(y, p), d_r_rate(y, p), True)
    Fs = stick_force(y, p, Fc)
    if abs(Fs) <= mu_of(law, lp, 0.0) * Fc:
        return 0
    return 1 if Fs > 0.0 else -1


@njit(cache=True, inline="always")
def forces(y, p, law, lp, reg, eps, contact, fstate, clamp=True):
    """(d_r, v_r, F_c, F_f) at state y in the given mode (clamp: see `contact_force`)."""
    dr = d_r(y, p)
    vr = v_r(y, p)
    if contact == 0:
        return dr, vr, 0.0, 0.0
    Fc = contact_force(p[K_C], p[C_C], dr, d_r_rate(y, p), clamp)
    if reg == TANH:
        Ff = mu_of(law, lp, abs(vr)) * Fc * fast_tanh(eps * vr)
    elif fstate == 0:
        Ff = stick_force(y, p, Fc)
    else:
        Ff = fstate * mu_of(law, lp, abs(vr)) * Fc
    return dr, vr, Fc, Ff


@njit(cache=True, inline="always")
def rhs(y, p, law, lp, reg, eps, contact, fstate, ks, r):
    """dy/dt into row r of ks (rows, not slices: a slice would cost an array view per call)."""
    _, _, Fc, Ff = forces(y, p, law, lp, reg, eps, contact, fstate, False)
    ks[r, X1] = y[DX1]
    ks[r, X2] = y[DX2]
    ks[r, X3] = y[DX3]
    ks[r, THETA] = y[DTHETA]
    ks[r, DX1] = (Ff - p[C1] * y[DX1] - p[K1] * y[X1]) * p[INV_MP]
    ks[r, DX2] = (Fc - p[C2] * y[DX2] - p[K2] * y[X2]) * p[INV_MP]
    ks[r, DX3] = (-Fc - p[C3] * y[DX3] - p[K3] * y[X3]) * p[INV_MD]
    ks[r, DTHETA] = (Fc * p[OFFSET] + 0.5 * Ff * p[H] - p[C_R] * y[DTHETA] - p[K_R] * y[THETA]) * p[INV_I]


@njit(cache=True)
def rhs_value(y, model, contact, fstate):
    """dy/dt of the `Model` at y in the given mode (for tests and the linearisation checks)."""
    dy = np.empty((1, N_STATE))
    rhs(y, with_derived(model.p), model.law, model.lp, model.reg, model.eps, contact, fstate, dy, 0)
    return dy[0]


@njit(cache=True, inline="always")
def event_values(y, p, law, lp, reg, eps, contact, fstate, g):
    g[0] = d_r(y, p)
    g[1] = v_r(y, p)
    if reg == SWITCH and contact == 1 and fstate == 0:  # the stick limits, only while sticking
        _, _, Fc, Ff = forces(y, p, law, lp, reg, eps, contact, fstate, False)
        mus = mu_of(law, lp, 0.0)
        g[2] = mus * Fc - Ff
        g[3] = mus * Fc + Ff
    else:
        g[2] = 1.0
        g[3] = 1.0


# ---------------------------------------------------------------------------------------
# modes: the initial choice, the expected event signs, the transition table
# ---------------------------------------------------------------------------------------
@njit(cache=True)
def initial_modes(y, m):
    """Contact and friction state implied by a state (stick when v_r = 0 and it can hold)."""
    p = with_derived(m.p)
    dr = d_r(y, p)
    contact = 1 if dr > 0.0 else 0
    if dr == 0.0 and d_r_rate(y, p) > 0.0:
        contact = 1
    vr = v_r(y, p)
    fstate = 1 if vr > 0 else -1
    if m.reg == SWITCH and contact == 1 and vr == 0.0:
        fstate = stick_or_slip(y, p, m.law, m.lp)
    return contact, fstate


@njit(cache=True)
def set_expected(y, p, reg, contact, fstate, gs):
    """Expected signs of the event functions on entering a mode (0 = inactive)."""
    gs[0] = 1.0 if contact == 1 else -1.0
    gs[1] = 0.0
    gs[2] = 0.0
    gs[3] = 0.0
    if contact == 1:
        if reg == TANH:
            gs[1] = 1.0 if v_r(y, p) >= 0.0 else -1.0
        elif fstate == 0:
            gs[2] = 1.0
            gs[3] = 1.0
        else:
            gs[1] = float(fstate)


@njit(cache=True)
def apply_event(k, y, p, law, lp, contact, fstate):
    """The mode transition at event function k (the state y is at the event): the new
    (contact, fstate, event kind).  A stick puts y on v_r = 0 exactly."""
    if k == 0:
        if contact == 1:
            return 0, fstate, SEPARATION
        return 1, (1 if v_r(y, p) >= 0.0 else -1), RECONTACT
    if k == 1:  # exact model: v_r reached 0 while slipping
        fstate = stick_or_slip(y, p, law, lp)
        if fstate == 0:
            onto_stick(y, p)
            return contact, 0, STICK
        return contact, fstate, REVERSAL
    # stick limit reached
    return contact, (1 if k == 2 else -1), SLIP


# ---------------------------------------------------------------------------------------
# the Dormand-Prince step, its error and its dense output
# ---------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def dense(y0, h, Q, theta, out):
    t2 = theta * theta
    t3 = t2 * theta
    t4 = t3 * theta
    for i in range(N_STATE):
        out[i] = y0[i] + h * (Q[i, 0] * theta + Q[i, 1] * t2 + Q[i, 2] * t3 + Q[i, 3] * t4)


@njit(cache=True, inline="always")
def dense_coeffs(ks, Q):
    for i in range(N_STATE):
        for j in range(4):
            Q[i, j] = (
                ks[0, i] * P_DENSE[0, j]
                + ks[2, i] * P_DENSE[2, j]
                + ks[3, i] * P_DENSE[3, j]
                + ks[4, i] * P_DENSE[4, j]
                + ks[5, i] * P_DENSE[5, j]
                + ks[6, i] * P_DENSE[6, j]
            )


@njit(cache=True, inline="always")
def err_norm(y, ynew, ks, h, rtol, atol):
    s = 0.0
    for i in range(N_STATE):
        e = h * (E1 * ks[0, i] + E3 * ks[2, i] + E4 * ks[3, i] + E5 * ks[4, i] + E6 * ks[5, i] + E7 * ks[6, i])
        sc = atol + rtol * max(abs(y[i]), abs(ynew[i]))
        s += (e / sc) ** 2
    return math.sqrt(s / 8.0)


@njit(cache=True, inline="always")
def reject_factor(err):
    """Step-size factor after a rejected step (err > 1 or not finite)."""
    if not math.isfinite(err):
        return MIN_FACTOR
    return max(MIN_FACTOR, SAFETY * err**-0.2)


@njit(cache=True, inline="always")
def accept_factor(err, after_reject):
    """Step-size factor after an accepted step; no growth right after a rejection."""
    if err == 0.0:
        fac = MAX_FACTOR
    else:
        fac = min(MAX_FACTOR, SAFETY * err**-0.2)
    if after_reject:
        fac = min(1.0, fac)
    return fac


@njit(cache=True, inline="always")
def step_underflow(h, t):
    """The step no longer moves t by a resolvable amount."""
    return h < 1e-14 * max(abs(t), 1e-300) or h < 1e-300


@njit(cache=True, inline="always")
def step_status(n_acc, n_rej, max_steps, h, t):
    """OK while another step may be tried: else the step budget is spent (MAX_STEPS) or the
    step no longer moves t (STEP_UNDERFLOW).  Scalars only (the module docstring's speed rule)."""
    if n_acc + n_rej >= max_steps:
        return MAX_STEPS
    if step_underflow(h, t):
        return STEP_UNDERFLOW
    return OK


@njit(cache=True, inline="always")
def controlled(err, h, after_reject):
    """The step-size controller on a step's error norm: (True, the factor for the next step)
    when the step is accepted, (False, the smaller step to try again) when it is not."""
    if not (err <= 1.0):
        return False, h * reject_factor(err)
    return True, accept_factor(err, after_reject)


@njit(cache=True)
def cut_step(y, t, t_b, p, law, lp, reg, eps, contact, fstate, ks, ytmp, ynew):
    """The state at an event time t_b in (t, t + h] from a fresh step of the cut length (5th
    order, not the 4th-order interpolant), so that each switch adds no more than one step's
    error; returns the right-hand side evaluations it took.  Runs only at events."""
    if not t_b > t:
        return 0
    dp_step(y, t_b - t, p, law, lp, reg, eps, contact, fstate, ks, ytmp, ynew)
    for i in range(N_STATE):
        y[i] = ynew[i]
    return 6


@njit(cache=True)
def select_initial_step(y, ks, p, law, lp, reg, eps, contact, fstate, t_span, rtol, atol):
    """Hairer, Norsett & Wanner II.4, as scipy does; f(y) is in row 0 of ks, row 1 is scratch."""
    d0 = 0.0
    d1 = 0.0
    for i in range(N_STATE):
        sc = atol + abs(y[i]) * rtol
        d0 += (y[i] / sc) ** 2
        d1 += (ks[0, i] / sc) ** 2
    d0 = math.sqrt(d0 / 8)
    d1 = math.sqrt(d1 / 8)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, t_span)
    y1 = np.empty(N_STATE)
    for i in range(N_STATE):
        y1[i] = y[i] + h0 * ks[0, i]
    rhs(y1, p, law, lp, reg, eps, contact, fstate, ks, 1)
    d2 = 0.0
    for i in range(N_STATE):
        sc = atol + abs(y[i]) * rtol
        d2 += ((ks[1, i] - ks[0, i]) / sc) ** 2
    d2 = math.sqrt(d2 / 8) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1 / 5)
    return min(100 * h0, h1, t_span)


@njit(cache=True)
def dp_step(y, h, p, law, lp, reg, eps, contact, fstate, ks, ytmp, ynew):
    """One Dormand-Prince step from y (ks[0] = f(y)) of size h: fills ks[1:7] and ynew."""
    for i in range(N_STATE):
        ytmp[i] = y[i] + h * A21 * ks[0, i]
    rhs(ytmp, p, law, lp, reg, eps, contact, fstate, ks, 1)
    for i in range(N_STATE):
        ytmp[i] = y[i] + h * (A31 * ks[0, i] + A32 * ks[1, i])
    rhs(ytmp, p, law, lp, reg, eps, contact, fstate, ks, 2)
    for i in range(N_STATE):
        ytmp[i] = y[i] + h * (A41 * ks[0, i] + A42 * ks[1, i] + A43 * ks[2, i])
    rhs(ytmp, p, law, lp, reg, eps, contact, fstate, ks, 3)
    for i in range(N_STATE):
        ytmp[i] = y[i] + h * (A51 * ks[0, i] + A52 * ks[1, i] + A53 * ks[2, i] + A54 * ks[3, i])
    rhs(ytmp, p, law, lp, reg, eps, contact, fstate, ks, 4)
    for i in range(N_STATE):
        ytmp[i] = y[i] + h * (A61 * ks[0, i] + A62 * ks[1, i] + A63 * ks[2, i] + A64 * ks[3, i] + A65 * ks[4, i])
    rhs(ytmp, p, law, lp, reg, eps, contact, fstate, ks, 5)
    for i in range(N_STATE):
        ynew[i] = y[i] + h * (B1 * ks[0, i] + B3 * ks[2, i] + B4 * ks[3, i] + B5 * ks[4, i] + B6 * ks[5, i])
    rhs(ynew, p, law, lp, reg, eps, contact, fstate, ks, 6)


# ---------------------------------------------------------------------------------------
# events and samples within an accepted step
# ---------------------------------------------------------------------------------------
@njit(cache=True)
def locate(k, y, h, t, Q, p, law, lp, reg, eps, contact, fstate, g_old, g_new, gs, ytmp, g_c):
    """Where in the step [t, t + h] (as theta in [0, 1]) event function k changes sign from
    its expected sign gs[k]: the Illinois method on the dense output, to ~1e-15 s.  Returns
    the end of the final bracket, on the side of the crossing."""
    a = 0.0
    b = 1.0
    fa = g_old[k] if g_old[k] * gs[k] > 0.0 else gs[k] * 1e-300  # f(a) has the expected sign
    fb = g_new[k]
    side = 0
    for _ in range(100):
        c = (a * fb - b * fa) / (fb - fa)
        if not (a < c < b):
            c = 0.5 * (a + b)
        dense(y, h, Q, c, ytmp)
        event_values(ytmp, p, law, lp, reg, eps, contact, fstate, g_c)
        gc = g_c[k]
        if gc * gs[k] < 0.0:  # crossed: c is a new b
            b = c
            fb = gc
            if side == -1:
                fa *= 0.5
            side = -1
        elif gc * gs[k] > 0.0:
            a = c
            fa = gc
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            b = c
            break
        if (b - a) * h <= 4e-16 * max(1.0, abs(t)) + 1e-18:
            break
    return b


@njit(cache=True)
def locate_events(y, h, t, Q, p, law, lp, reg, eps, contact, fstate, g_old, g_new, gs, theta, ytmp, g_c):
    """theta[k] of each active event function that left its expected sign over the step (2.0
    for the others), from the dense output Q.  Returns the one that crosses first (the lowest
    index on a tie)."""
    best = -1
    for k in range(4):
        theta[k] = 2.0
        if gs[k] != 0.0 and g_new[k] * gs[k] < 0.0:
            theta[k] = locate(k, y, h, t, Q, p, law, lp, reg, eps, contact, fstate, g_old, g_new, gs, ytmp, g_c)
            if best < 0 or theta[k] < theta[best]:
                best = k
    return best


@njit(cache=True, inline="always")
def store_sample(ys, ds, ms, k, y, p, law, lp, reg, eps, contact, fstate):
    """Sample k: the state, the derived quantities (physical, clamped F_c) and the modes."""
    for i in range(N_STATE):
        ys[k, i] = y[i]
    dr, vr, Fc, Ff = forces(y, p, law, lp, reg, eps, contact, fstate, True)
    ds[k, D_R] = dr
    ds[k, V_R] = vr
    ds[k, F_C] = Fc
    ds[k, F_F] = Ff
    ms[k, 0] = contact
    ms[k, 1] = fstate


@njit(cache=True, inline="always")  # inlined: called with a constant kind, a call would compile once per constant
def record_event(ev_t, ev_k, ev_c, ev_f, n, t, kind, contact, friction):
    ev_t[n] = t
    ev_k[n] = kind
    ev_c[n] = contact
    ev_f[n] = friction


@njit(cache=True)
def enter_mode(y, p, law, lp, reg, eps, contact, fstate, ks, g_old, gs):
    """Entering a mode at y (the start, an event): f(y) into ks[0], the expected signs and the
    event values.  Runs only at events: a call, not inlined (compiled once for both users)."""
    set_expected(y, p, reg, contact, fstate, gs)
    rhs(y, p, law, lp, reg, eps, contact, fstate, ks, 0)
    event_values(y, p, law, lp, reg, eps, contact, fstate, g_old)


# ---------------------------------------------------------------------------------------
# the integrator
# ---------------------------------------------------------------------------------------
@njit(cache=True)
def integrate(y0, contact, fstate, t0, t1, model, control, t_out):
    """Integrate the `Model` from (y0, contact, fstate) at t0 to t1 with the `Control`
    settings, sampling the state at the times t_out (ascending, within [t0, t1]).  Returns an
    `Integration`; its events carry the contact and friction state after each event (the
    friction state: +1/-1 slipping with v_r > 0/< 0, 0 sticking; for tanh the slip direction;
    at a separation the state the pad left the disc in)."""
    # the model's fields as locals, and the per-step work written out here (module docstring)
    p, law, lp, reg, eps = with_derived(model.p), model.law, model.lp, model.reg, model.eps
    rtol, atol, max_steps, max_events, blowup = (
        control.rtol,
        control.atol,
        control.max_steps,
        control.max_events,
        control.blowup,
    )
    n_out = t_out.shape[0]
    ys, ds, ms = np.empty((n_out, N_STATE)), np.empty((n_out, 4)), np.empty((n_out, 2), dtype=np.int8)
    ev_t, ev_k = np.empty(max_events), np.empty(max_events, dtype=np.int8)
    ev_c, ev_f = np.empty(max_events, dtype=np.int8), np.empty(max_events, dtype=np.int8)
    y, ynew, ytmp = y0.copy(), np.empty(N_STATE), np.empty(N_STATE)
    ks, Q = np.empty((7, N_STATE)), np.empty((N_STATE, 4))
    g_old, g_new, g_c, gs, theta = np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4)

    t = t0
    enter_mode(y, p, law, lp, reg, eps, contact, fstate, ks, g_old, gs)
    n_rhs = 1
    k_out = 0
    while k_out < n_out and t_out[k_out] <= t0:  # samples at t0 itself
        store_sample(ys, ds, ms, k_out, y, p, law, lp, reg, eps, contact, fstate)
        k_out += 1
    if control.h_init > 0:
        h = min(control.h_init, t1 - t0)
    else:
        h = select_initial_step(y, ks, p, law, lp, reg, eps, contact, fstate, t1 - t0, rtol, atol)
        n_rhs += 1
    n_acc, n_rej, n_ev = 0, 0, 0
    status = OK
    step_rejected = False

    while t < t1:
        status = step_status(n_acc, n_rej, max_steps, h, t)
        if status != OK:
            break
        if t + h > t1:
            h = t1 - t
        dp_step(y, h, p, law, lp, reg, eps, contact, fstate, ks, ytmp, ynew)
        n_rhs += 6
        accepted, fac = controlled(err_norm(y, ynew, ks, h, rtol, atol), h, step_rejected)
        if not accepted:
            h = fac
            n_rej += 1
            step_rejected = True
            continue
        n_acc += 1
        step_rejected = False

        event_values(ynew, p, law, lp, reg, eps, contact, fstate, g_new)
        have_q = False  # the dense output is computed only for steps that locate or sample
        for k in range(4):
            if gs[k] != 0.0 and g_new[k] * gs[k] < 0.0:
                have_q = True
        best = -1
        if have_q:
            dense_coeffs(ks, Q)
            best = locate_events(y, h, t, Q, p, law, lp, reg, eps, contact, fstate, g_old, g_new, gs, theta, ytmp, g_c)
        if best == 1 and reg == TANH:  # a reversal of the tanh model is recorded, not a switch
            if n_ev >= max_events:
                status = TOO_MANY_EVENTS
                break
            gs[1] = -gs[1]
            record_event(ev_t, ev_k, ev_c, ev_f, n_ev, t + theta[1] * h, REVERSAL, contact, int(gs[1]))
            n_ev += 1
            best = 0 if theta[0] <= 1.0 else -1  # a contact event later in the same step
        t_b = t + h if (best < 0 or theta[best] >= 1.0) else t + theta[best] * h
        if k_out < n_out and t_out[k_out] <= t_b:  # the samples in (t, t_b]
            if not have_q:
                dense_coeffs(ks, Q)
            while k_out < n_out and t_out[k_out] <= t_b:
                dense(y, h, Q, (t_out[k_out] - t) / h, ytmp)
                store_sample(ys, ds, ms, k_out, ytmp, p, law, lp, reg, eps, contact, fstate)
                k_out += 1

        if best < 0:
            t = t + h
            for i in range(N_STATE):
                y[i] = ynew[i]
                ks[0, i] = ks[6, i]
            for k in range(4):
                g_old[k] = g_new[k]
        else:
            n_rhs += cut_step(y, t, t_b, p, law, lp, reg, eps, contact, fstate, ks, ytmp, ynew)
            t = t_b
            if n_ev >= max_events:
                status = TOO_MANY_EVENTS
                break
            slip = int(gs[1])  # tanh: the slip direction in contact
            contact, fstate, kind = apply_event(best, y, p, law, lp, contact, fstate)
            record_event(
                ev_t, ev_k, ev_c, ev_f, n_ev, t, kind, contact, slip if (reg == TANH and kind == SEPARATION) else fstate
            )
            n_ev += 1
            enter_mode(y, p, law, lp, reg, eps, contact, fstate, ks, g_old, gs)
            n_rhs += 1

        bad = False  # the blow-up guard, written out: it runs every step (the speed rule)
        for i in range(N_STATE):
            if not math.isfinite(y[i]):
                bad = True
        for i in range(4):
            if abs(y[i]) > blowup:
                bad = True
        if bad:
            status = DIVERGED
            break
        h *= fac

    return Integration(
        status,
        t,
        y,
        contact,
        fstate,
        h,
        n_acc,
        n_rej,
        n_rhs,
        ys[:k_out],
        ds[:k_out],
        ms[:k_out],
        ev_t[:n_ev].copy(),
        ev_k[:n_ev].copy(),
        ev_c[:n_ev].copy(),
        ev_f[:n_ev].copy(),
    )


# ---------------------------------------------------------------------------------------
# the Benettin pair: a reference and a perturbed trajectory in one call
# ---------------------------------------------------------------------------------------
#: what `benettin_pair` returns: status (a solver status, or DEGENERATE), on which trajectory
#: a failure happened (0 reference, 1 perturbed, 2 both: a shared step), the renormalisations
#: done, log(d_i / d0) of each, the last separation d, the steps and the time reached
Pair = namedtuple("Pair", "status which n log_stretch separation steps rejected t")
DEGENERATE = -1  # the separation became zero or non-finite


@njit(cache=True)
def restart(y, p, law, lp, reg, eps, contact, fstate, ks, g_old, gs):
    """`enter_mode` for the pair, which does not track the reversals of the tanh model
    (recorded only, they switch nothing)."""
    enter_mode(y, p, law, lp, reg, eps, contact, fstate, ks, g_old, gs)
    if reg == TANH:
        gs[1] = 0.0


@njit(cache=True)
def benettin_pair(y0, contact, fstate, t_renorm, model, control, scale, d0, u):
    """The Benettin pair of the largest Lyapunov exponent in one call: the reference
    trajectory from (y0, contact, fstate) at t_renorm[0] and a perturbed one started at
    y0 + d0 scale u (on the stick manifold if the reference sticks), integrated together
    with one step-size sequence (the step is accepted when both errors are within the
    tolerances) and each with its own modes and events: a step is cut at the first event of
    either.  At each t_renorm[i] (i >= 1) the separation d = |(y_b - y_a) / scale| is taken,
    log(d / d0) recorded, and the perturbed state put back at distance d0 along the
    separation, in the reference's modes.  Returns a `Pair`.

    One step sequence for both makes the integration error of their difference that of the
    linearised flow along the reference (the Runge-Kutta map of a difference is the map of
    the variational equation to first order), not the difference of two independent errors
    of size rtol |y| that would swamp a separation d0 |y|; so the pair needs no tolerances
    beyond the run's own.  `control.max_steps` bounds the pair's steps in all, max_events the
    events of either trajectory per renormalisation interval.

    The two states are stepped one after the other (two `dp_step`s), not stage by stage: an
    interleaved step (both right-hand sides of a stage together, for the processor to
    overlap) kept numba's reference counts (atomic) around every stage's right-hand side in the
    compiled loop, and ran about 3x slower than this (the module docstring's speed rule; 116
    against 36 ms on a Fig. 8 window, measured at different loads)."""
    p, law, lp, reg, eps = with_derived(model.p), model.law, model.lp, model.reg, model.eps
    rtol, atol, max_steps, max_events, blowup = (
        control.rtol,
        control.atol,
        control.max_steps,
        control.max_events,
        control.blowup,
    )
    n_seg = t_renorm.shape[0] - 1
    log_d = np.empty(max(n_seg, 0))
    ya, yb = y0.copy(), np.empty(N_STATE)
    for i in range(N_STATE):
        yb[i] = y0[i] + d0 * scale[i] * u[i]
    ca, fa, cb, fb = contact, fstate, contact, fstate
    if reg == SWITCH and fstate == 0:
        onto_stick(yb, p)
    na, nb, ta, tb = np.empty(N_STATE), np.empty(N_STATE), np.empty(N_STATE), np.empty(N_STATE)
    ksa, ksb, Qa, Qb = np.empty((7, N_STATE)), np.empty((7, N_STATE)), np.empty((N_STATE, 4)), np.empty((N_STATE, 4))
    goa, gna, gsa, tha = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    gob, gnb, gsb, thb = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    g_c = np.empty(4)
    restart(ya, p, law, lp, reg, eps, ca, fa, ksa, goa, gsa)
    restart(yb, p, law, lp, reg, eps, cb, fb, ksb, gob, gsb)
    t = t_renorm[0]
    if control.h_init > 0:
        h = control.h_init
    else:
        h = select_initial_step(ya, ksa, p, law, lp, reg, eps, ca, fa, t_renorm[n_seg] - t, rtol, atol)
    n_acc, n_rej = 0, 0
    step_rejected = False
    d = d0
    for s in range(n_seg):
        t1 = t_renorm[s + 1]
        ev_a, ev_b = 0, 0
        while t < t1:
            st = step_status(n_acc, n_rej, max_steps, h, t)
            if st != OK:
                return Pair(st, 2, s, log_d[:s], d, n_acc, n_rej, t)
            if t + h > t1:
                h = t1 - t
            dp_step(ya, h, p, law, lp, reg, eps, ca, fa, ksa, ta, na)
            dp_step(yb, h, p, law, lp, reg, eps, cb, fb, ksb, tb, nb)
            err = max(err_norm(ya, na, ksa, h, rtol, atol), err_norm(yb, nb, ksb, h, rtol, atol))
            accepted, fac = controlled(err, h, step_rejected)
            if not accepted:
                h = fac
                n_rej += 1
                step_rejected = True
                continue
            n_acc += 1
            step_rejected = False

            event_values(na, p, law, lp, reg, eps, ca, fa, gna)
            event_values(nb, p, law, lp, reg, eps, cb, fb, gnb)
            cross_a, cross_b = False, False
            for k in range(4):
                if gsa[k] != 0.0 and gna[k] * gsa[k] < 0.0:
                    cross_a = True
                if gsb[k] != 0.0 and gnb[k] * gsb[k] < 0.0:
                    cross_b = True
            if not (cross_a or cross_b):
                t = t + h
                for i in range(N_STATE):
                    ya[i] = na[i]
                    yb[i] = nb[i]
                    ksa[0, i] = ksa[6, i]
                    ksb[0, i] = ksb[6, i]
                for k in range(4):
                    goa[k] = gna[k]
                    gob[k] = gnb[k]
            else:
                best_a, best_b = -1, -1
                th_a, th_b = 2.0, 2.0
                if cross_a:
                    dense_coeffs(ksa, Qa)
                    best_a = locate_events(ya, h, t, Qa, p, law, lp, reg, eps, ca, fa, goa, gna, gsa, tha, ta, g_c)
                    th_a = tha[best_a]
                if cross_b:
                    dense_coeffs(ksb, Qb)
                    best_b = locate_events(yb, h, t, Qb, p, law, lp, reg, eps, cb, fb, gob, gnb, gsb, thb, tb, g_c)
                    th_b = thb[best_b]
                th = min(th_a, th_b)
                t_b = t + h if th >= 1.0 else t + th * h
                # both states at the first event from a fresh step of the cut length (as `integrate`)
                cut_step(ya, t, t_b, p, law, lp, reg, eps, ca, fa, ksa, ta, na)
                cut_step(yb, t, t_b, p, law, lp, reg, eps, cb, fb, ksb, tb, nb)
                t = t_b
                if th_a == th:
                    ev_a += 1
                    ca, fa, _ = apply_event(best_a, ya, p, law, lp, ca, fa)
                if th_b == th:
                    ev_b += 1
                    cb, fb, _ = apply_event(best_b, yb, p, law, lp, cb, fb)
                if ev_a > max_events or ev_b > max_events:
                    return Pair(TOO_MANY_EVENTS, 0 if ev_a > max_events else 1, s, log_d[:s], d, n_acc, n_rej, t)
                restart(ya, p, law, lp, reg, eps, ca, fa, ksa, goa, gsa)
                restart(yb, p, law, lp, reg, eps, cb, fb, ksb, gob, gsb)
            bad_a, bad_b = False, False  # the blow-up guard of `integrate`, on each
            for i in range(N_STATE):
                if not math.isfinite(ya[i]):
                    bad_a = True
                if not math.isfinite(yb[i]):
                    bad_b = True
            for i in range(4):
                if abs(ya[i]) > blowup:
                    bad_a = True
                if abs(yb[i]) > blowup:
                    bad_b = True
            if bad_a or bad_b:
                return Pair(DIVERGED, 0 if bad_a else 1, s, log_d[:s], d, n_acc, n_rej, t)
            h *= fac
        # renormalise: the perturbed state back at d0 along the separation, in the reference's modes
        d2 = 0.0
        for i in range(N_STATE):
            dv = (yb[i] - ya[i]) / scale[i]
            d2 += dv * dv
        d = math.sqrt(d2)
        if not (d > 0.0 and math.isfinite(d)):
            return Pair(DEGENERATE, 1, s, log_d[:s], d, n_acc, n_rej, t)
        log_d[s] = math.log(d / d0)
        for i in range(N_STATE):
            yb[i] = ya[i] + (yb[i] - ya[i]) / scale[i] * (d0 / d) * scale[i]
        cb, fb = ca, fa
        if reg == SWITCH and fa == 0:
            onto_stick(yb, p)
        restart(yb, p, law, lp, reg, eps, cb, fb, ksb, gob, gsb)
    return Pair(OK, 0, n_seg, log_d, d, n_acc, n_rej, t)


# ---------------------------------------------------------------------------------------
# the variational flow: the monodromy with saltation matrices at the events
# ---------------------------------------------------------------------------------------
#: what `integrate_variational` returns: status, the final time, state and modes, the state
#: transition matrix d y(t1) / d y0 (saltation matrices included), the events (their kinds),
#: and the accepted steps
Variational = namedtuple("Variational", "status t y contact fstate phi event_kind steps")
# the Dormand-Prince stage coefficients as a table (row s: a_s1 .. a_s5) and the weights
A_TAB = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0],
        [A21, 0.0, 0.0, 0.0, 0.0],
        [A31, A32, 0.0, 0.0, 0.0],
        [A41, A42, A43, 0.0, 0.0],
        [A51, A52, A53, A54, 0.0],
        [A61, A62, A63, A64, A65],
    ]
)
B_TAB = np.array([B1, 0.0, B3, B4, B5, B6])


@njit(cache=True)
def gradients(y, p, law, lp, reg, eps, contact, fstate, gdr, gvr, gfc, gff):
    """The gradients with respect to the state of d_r, v_r, F_c and F_f (as `rhs` sees them:
    F_c continued past d_r = 0 without contact damping) in the given mode, into the four (8,)
    arrays.  Runs on the variational flow only (not the transient's hot loop)."""
    for i in range(N_STATE):
        gdr[i] = 0.0
        gvr[i] = 0.0
        gfc[i] = 0.0
        gff[i] = 0.0
    gdr[X3], gdr[X2], gdr[THETA] = 1.0, -1.0, -p[OFFSET]
    gvr[DX1], gvr[DTHETA] = -1.0, -0.5 * p[H]
    if contact == 0:
        return
    dr, vr, Fc, _ = forces(y, p, law, lp, reg, eps, contact, fstate, False)
    if not (Fc == 0.0 and p[C_C] > 0.0):  # clamped at 0 (contact damping): no gradient
        gfc[X3], gfc[X2], gfc[THETA] = p[K_C], -p[K_C], -p[K_C] * p[OFFSET]
        gfc[DX3], gfc[DX2], gfc[DTHETA] = p[C_C], -p[C_C], -p[C_C] * p[OFFSET]
    if reg == SWITCH and fstate == 0:  # the stick force (`stick_force`), linear in the state
        s = p[INV_STICK]
        for i in range(N_STATE):
            gff[i] = -0.5 * p[H] * p[OFFSET] * p[INV_I] * s * gfc[i]
        gff[X1] += p[K1] * p[INV_MP] * s
        gff[DX1] += p[C1] * p[INV_MP] * s
        gff[THETA] += 0.5 * p[H] * p[K_R] * p[INV_I] * s
        gff[DTHETA] += 0.5 * p[H] * p[C_R] * p[INV_I] * s
        return
    mu = mu_of(law, lp, abs(vr))
    dmu = 0.0  # d mu / d v_r
    if law != 0:
        dmu = -(lp[0] - lp[1]) * lp[2] * math.exp(-lp[2] * abs(vr)) * (1.0 if vr >= 0.0 else -1.0)
    if reg == TANH:
        th = fast_tanh(eps * vr)
        dth = 0.0 if abs(eps * vr) > 20.0 else eps * (1.0 - th * th)
        a, b = Fc * (dmu * th + mu * dth), mu * th
    else:
        a, b = fstate * dmu * Fc, fstate * mu
    for i in range(N_STATE):
        gff[i] = a * gvr[i] + b * gfc[i]


@njit(cache=True)
def rhs_jacobian(y, p, law, lp, reg, eps, contact, fstate, J, g4):
    """The Jacobian of `rhs` (8, 8) into J at y in the given mode; g4 (4, 8) scratch for the
    gradients.  Runs on the variational flow only."""
    gradients(y, p, law, lp, reg, eps, contact, fstate, g4[0], g4[1], g4[2], g4[3])
    gfc, gff = g4[2], g4[3]
    for i in range(N_STATE):
        for j in range(N_STATE):
            J[i, j] = 0.0
    for i in range(4):
        J[i, 4 + i] = 1.0
    for j in range(N_STATE):
        J[DX1, j] = gff[j] * p[INV_MP]
        J[DX2, j] = gfc[j] * p[INV_MP]
        J[DX3, j] = -gfc[j] * p[INV_MD]
        J[DTHETA, j] = (gfc[j] * p[OFFSET] + 0.5 * p[H] * gff[j]) * p[INV_I]
    J[DX1, DX1] -= p[C1] * p[INV_MP]
    J[DX1, X1] -= p[K1] * p[INV_MP]
    J[DX2, DX2] -= p[C2] * p[INV_MP]
    J[DX2, X2] -= p[K2] * p[INV_MP]
    J[DX3, DX3] -= p[C3] * p[INV_MD]
    J[DX3, X3] -= p[K3] * p[INV_MD]
    J[DTHETA, DTHETA] -= p[C_R] * p[INV_I]
    J[DTHETA, THETA] -= p[K_R] * p[INV_I]


@njit(cache=True)
def rhs_jacobian_value(y, model, contact, fstate):
    """The Jacobian of `rhs_value` (for tests)."""
    J, g4 = np.empty((N_STATE, N_STATE)), np.empty((4, N_STATE))
    rhs_jacobian(y, with_derived(model.p), model.law, model.lp, model.reg, model.eps, contact, fstate, J, g4)
    return J


@njit(cache=True)
def saltation(f_minus, f_plus, n, R):
    """The saltation matrix S = R + (f+ - R f-) n^T / (n . f-) of an event: n the gradient of the
    event function, f- and f+ the vector fields before and after it, R the Jacobian of the
    state's jump (the identity, or the projection onto a sliding manifold).  A perturbation
    dy- just before the event time maps to dy+ = S dy- just after it (to first order)."""
    m = f_minus.shape[0]
    nf = 0.0
    for i in range(m):
        nf += n[i] * f_minus[i]
    jump = f_plus - R @ f_minus
    S = R.copy()
    for i in range(m):
        for j in range(m):
            S[i, j] += jump[i] * n[j] / nf
    return S


E_TAB = np.array([E1, 0.0, E3, E4, E5, E6, E7])


@njit(cache=True)
def var_step(y, ynew, phi, pnew, h, p, law, lp, reg, eps, contact, fstate, ks, ytmp, kp, ptmp, J, g4, rtol):
    """The state transition matrix over the Dormand-Prince step from y to ynew (its stages in
    ks, from `dp_step`) into pnew: the same Runge-Kutta map applied to dPhi/dt = Df(y(t)) Phi,
    with the stage states rebuilt from ks (the exact derivative of the step's map).  Returns
    the error norm of the embedded pair on Phi (rtol per entry, with a floor of 1e-3 of its
    column's largest entry), or 0 with rtol <= 0 (no error estimate: one Jacobian fewer)."""
    for s in range(6):
        for i in range(N_STATE):
            acc = 0.0
            for j in range(s):
                acc += A_TAB[s, j] * ks[j, i]
            ytmp[i] = y[i] + h * acc
        for i in range(N_STATE):
            for c in range(N_STATE):
                acc = 0.0
                for j in range(s):
                    acc += A_TAB[s, j] * kp[j, i, c]
                ptmp[i, c] = phi[i, c] + h * acc
        rhs_jacobian(ytmp, p, law, lp, reg, eps, contact, fstate, J, g4)
        for c in range(N_STATE):  # the positions' rows of J are [0 I]: their rates are the velocities'
            for i in range(4):
                kp[s, i, c] = ptmp[4 + i, c]
            for i in range(4, N_STATE):
                acc = 0.0
                for j in range(N_STATE):
                    acc += J[i, j] * ptmp[j, c]
                kp[s, i, c] = acc
    for i in range(N_STATE):
        for c in range(N_STATE):
            acc = 0.0
            for s in range(6):
                acc += B_TAB[s] * kp[s, i, c]
            pnew[i, c] = phi[i, c] + h * acc
    if rtol <= 0.0:
        return 0.0
    rhs_jacobian(ynew, p, law, lp, reg, eps, contact, fstate, J, g4)  # the last stage, at ynew
    err = 0.0
    for c in range(N_STATE):
        cmax = 0.0
        for i in range(N_STATE):
            cmax = max(cmax, abs(phi[i, c]), abs(pnew[i, c]))
        for i in range(N_STATE):
            k7 = pnew[4 + i, c] if i < 4 else 0.0
            if i >= 4:
                for j in range(N_STATE):
                    k7 += J[i, j] * pnew[j, c]
            e = E_TAB[6] * k7
            for s in range(6):
                e += E_TAB[s] * kp[s, i, c]
            sc = rtol * (max(abs(phi[i, c]), abs(pnew[i, c])) + 1e-3 * cmax) + 1e-300
            err += (h * e / sc) ** 2
    return math.sqrt(err / (N_STATE * N_STATE))


@njit(cache=True)
def event_saltation(k, y_minus, y_plus, p, law, lp, reg, eps, c0, f0, c1, f1, g4):
    """The saltation matrix of event function k (`event_values`) from mode (c0, f0) at y_minus
    to (c1, f1) at y_plus: a stick (f1 = 0 from a slip) projects onto v_r = 0, whose jump has
    the Jacobian R of `onto_stick`."""
    fm, fp = np.empty((1, N_STATE)), np.empty((1, N_STATE))
    rhs(y_minus, p, law, lp, reg, eps, c0, f0, fm, 0)
    rhs(y_plus, p, law, lp, reg, eps, c1, f1, fp, 0)
    gradients(y_minus, p, law, lp, reg, eps, c0, f0, g4[0], g4[1], g4[2], g4[3])
    if k == 0:
        n = g4[0].copy()
    elif k == 1:
        n = g4[1].copy()
    else:  # g2 = mu_s F_c - F_f, g3 = mu_s F_c + F_f (in stick)
        sign = -1.0 if k == 2 else 1.0
        n = mu_of(law, lp, 0.0) * g4[2] + sign * g4[3]
    R = np.eye(N_STATE)
    if reg == SWITCH and c1 == 1 and f1 == 0 and f0 != 0:  # onto_stick: dx1 = v0 - h/2 dtheta
        R[DX1, DX1] = 0.0
        R[DX1, DTHETA] = -0.5 * p[H]
    return saltation(fm[0], fp[0], n, R)


@njit(cache=True)
def integrate_variational(y0, contact, fstate, t0, t1, model, control):
    """`integrate` from (y0, contact, fstate) at t0 to t1 with the state transition matrix
    Phi = d y(t1) / d y0 beside it: the variational equation between the events, by the
    Runge-Kutta map of each step (`var_step`; the step size controls the error of Phi too, so
    that a mode the orbit does not excite is resolved as well: the steps, hence the state,
    differ from `integrate`'s within the tolerances), and at every
    mode-changing event the saltation matrix (`event_saltation`), so that Phi is the product
    of smooth flows and saltation matrices.  A stick makes it rank-deficient (the state is put
    on v_r = 0).  A tanh reversal switches nothing and has none.  Returns a `Variational`."""
    p, law, lp, reg, eps = with_derived(model.p), model.law, model.lp, model.reg, model.eps
    rtol, atol, max_steps, max_events, blowup = (
        control.rtol,
        control.atol,
        control.max_steps,
        control.max_events,
        control.blowup,
    )
    ev_k = np.empty(max_events, dtype=np.int8)
    y, ynew, ytmp, yev = y0.copy(), np.empty(N_STATE), np.empty(N_STATE), np.empty(N_STATE)
    ks, Q = np.empty((7, N_STATE)), np.empty((N_STATE, 4))
    phi, ptmp, J = np.eye(N_STATE), np.empty((N_STATE, N_STATE)), np.empty((N_STATE, N_STATE))
    pnew = np.empty((N_STATE, N_STATE))
    kp, g4, pstep = np.empty((6, N_STATE, N_STATE)), np.empty((4, N_STATE)), np.empty((N_STATE, N_STATE))
    g_old, g_new, g_c, gs, theta = np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    t = t0
    rhs(y, p, law, lp, reg, eps, contact, fstate, ks, 0)
    set_expected(y, p, reg, contact, fstate, gs)
    event_values(y, p, law, lp, reg, eps, contact, fstate, g_old)
    if control.h_init > 0:
        h = min(control.h_init, t1 - t0)
    else:
        h = select_initial_step(y, ks, p, law, lp, reg, eps, contact, fstate, t1 - t0, rtol, atol)
    n_acc, n_rej, n_ev = 0, 0, 0
    status = OK
    step_rejected = False
    while t < t1:
        status = step_status(n_acc, n_rej, max_steps, h, t)
        if status != OK:
            break
        if t + h > t1:
            h = t1 - t
        dp_step(y, h, p, law, lp, reg, eps, contact, fstate, ks, ytmp, ynew)
        err = err_norm(y, ynew, ks, h, rtol, atol)
        if err <= 1.0:  # Phi's error only for a step the state accepts
            err = max(
                err,
                var_step(y, ynew, phi, pnew, h, p, law, lp, reg, eps, contact, fstate, ks, ytmp, kp, ptmp, J, g4, rtol),
            )
        accepted, fac = controlled(err, h, step_rejected)
        if not accepted:
            h = fac
            n_rej += 1
            step_rejected = True
            continue
        n_acc += 1
        step_rejected = False
        event_values(ynew, p, law, lp, reg, eps, contact, fstate, g_new)
        best = -1
        for k in range(4):
            if gs[k] != 0.0 and g_new[k] * gs[k] < 0.0:
                best = 0
        if best == 0:
            dense_coeffs(ks, Q)
            best = locate_events(y, h, t, Q, p, law, lp, reg, eps, contact, fstate, g_old, g_new, gs, theta, ytmp, g_c)
        if best == 1 and reg == TANH:  # a reversal of the tanh model: recorded, no switch
            gs[1] = -gs[1]
            best = 0 if theta[0] <= 1.0 else -1
        t_b = t + h if (best < 0 or theta[best] >= 1.0) else t + theta[best] * h
        if best < 0:
            t = t + h
            for i in range(N_STATE):
                y[i] = ynew[i]
                ks[0, i] = ks[6, i]
                for c in range(N_STATE):
                    phi[i, c] = pnew[i, c]
            for k in range(4):
                g_old[k] = g_new[k]
        else:
            if t_b > t:  # the cut step (as `cut_step`), with its transition matrix
                hc = t_b - t
                dp_step(y, hc, p, law, lp, reg, eps, contact, fstate, ks, ytmp, ynew)
                var_step(y, ynew, phi, pnew, hc, p, law, lp, reg, eps, contact, fstate, ks, ytmp, kp, ptmp, J, g4, 0.0)
                for i in range(N_STATE):
                    y[i] = ynew[i]
                    for c in range(N_STATE):
                        phi[i, c] = pnew[i, c]
            t = t_b
            if n_ev >= max_events:
                status = TOO_MANY_EVENTS
                break
            for i in range(N_STATE):
                yev[i] = y[i]
            c0, f0 = contact, fstate
            contact, fstate, kind = apply_event(best, y, p, law, lp, contact, fstate)
            S = event_saltation(best, yev, y, p, law, lp, reg, eps, c0, f0, contact, fstate, g4)
            for i in range(N_STATE):
                for c in range(N_STATE):
                    acc = 0.0
                    for j in range(N_STATE):
                        acc += S[i, j] * phi[j, c]
                    pstep[i, c] = acc
            for i in range(N_STATE):
                for c in range(N_STATE):
                    phi[i, c] = pstep[i, c]
            ev_k[n_ev] = kind
            n_ev += 1
            set_expected(y, p, reg, contact, fstate, gs)
            rhs(y, p, law, lp, reg, eps, contact, fstate, ks, 0)
            event_values(y, p, law, lp, reg, eps, contact, fstate, g_old)
        bad = False
        for i in range(N_STATE):
            if not math.isfinite(y[i]):
                bad = True
        for i in range(4):
            if abs(y[i]) > blowup:
                bad = True
        if bad:
            status = DIVERGED
            break
        h *= fac
    return Variational(status, t, y, contact, fstate, phi, ev_k[:n_ev].copy(), n_acc)
