"""Special points of limit-cycle branches located by root finding (squeal/orbits/special.py):
first on systems whose special points are known in closed form (a period doubling and a
Neimark-Sacker point of a constructed system, a grazing of the Hopf normal form, the fold of
Bautin's), then on the brake model against independent facts (the neutral family's grazing
amplitude from the critical eigenvector, transients either side of the stick end)."""

import math

import numpy as np
import pytest
from numba import njit

import squeal
from squeal.orbits import Continuation, FlowSystem, continue_branch, hopf_start, shoot
from squeal.orbits.brake import _periodic_min
from squeal.orbits.special import illinois
from tests.test_orbits import normal_form

W = 2.0  # rad/s
A_PD, A_NS = 0.3, 0.6  # the period doubling and the Neimark-Sacker point of the constructed system
BETA = 0.7  # the Neimark-Sacker pair's rotation per period: exp(+-i 2 pi BETA)


@njit(cache=True)
def _pd_ns_field(y, mu, out):
    """A cycle (x, y) of radius rho = sqrt(1 + mu) at w = W (1 + mu / 5); a transverse pair
    (p, q) with w' = (w/2 J + m I + d/rho [[x, y], [y, -x]]) w, which in the frame turning by
    half the cycle's phase is v' = diag(l1, l2) v, l1 = mu - A_PD, l2 = -1: after a period the
    frame has turned by pi, so the multipliers are -exp(l1 T), -exp(l2 T) (a period doubling at
    mu = A_PD); and a pair (s, c) with z' = ((mu - A_NS) I + BETA w J) z: multipliers
    exp((mu - A_NS) T +- i 2 pi BETA) (a Neimark-Sacker point at mu = A_NS)."""
    w = W * (1.0 + mu / 5.0)
    rho2 = 1.0 + mu
    x, yy, p, q, s, c = y[0], y[1], y[2], y[3], y[4], y[5]
    g = rho2 - x * x - yy * yy
    out[0] = g * x - w * yy
    out[1] = w * x + g * yy
    l1, l2 = mu - A_PD, -1.0
    m, d = 0.5 * (l1 + l2), 0.5 * (l1 - l2) / math.sqrt(rho2)
    out[2] = -0.5 * w * q + m * p + d * (x * p + yy * q)
    out[3] = 0.5 * w * p + m * q + d * (yy * p - x * q)
    a, b = mu - A_NS, BETA * w
    out[4] = a * s - b * c
    out[5] = b * s + a * c


@njit(cache=True)
def _rk4(x0, times, mu, nsteps):
    n = x0.shape[0]
    out = np.empty((times.shape[0], n))
    k1, k2, k3, k4, tmp = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for j in range(times.shape[0]):
        h = times[j] / nsteps
        y = x0.copy()
        for _ in range(nsteps):
            _pd_ns_field(y, mu, k1)
            tmp[:] = y + 0.5 * h * k1
            _pd_ns_field(tmp, mu, k2)
            tmp[:] = y + 0.5 * h * k2
            _pd_ns_field(tmp, mu, k3)
            tmp[:] = y + h * k3
            _pd_ns_field(tmp, mu, k4)
            y += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6
        out[j] = y
    return out


def pd_ns_system() -> FlowSystem:
    def rhs(x, mu):
        out = np.empty(6)
        _pd_ns_field(np.asarray(x, float), mu, out)
        return out

    return FlowSystem(n=6, flow=lambda x0, t, mu: _rk4(x0, t, mu, 1000), rhs=rhs)


def test_illinois_finds_a_transcendental_root_to_the_bracket_tolerance():
    """cos x = x at 0.7390851332151607 (the Dottie number), from the bracket [0, 1]."""
    calls = []

    def f(x):
        calls.append(x)
        return math.cos(x) - x, x

    x, width = illinois(f, 0.0, 1.0, 1.0, math.cos(1.0) - 1.0, xtol=1e-13)
    assert x == pytest.approx(0.7390851332151607, abs=1e-12) and width < 1e-13
    assert len(calls) < 15  # superlinear: plain bisection needs 40


def test_period_doubling_and_neimark_sacker_are_refined_to_their_closed_form_values():
    """The constructed system's branch (the cycle, the transverse pairs at rest) continued in mu
    over [0, 1]: exactly one refined period doubling at mu = A_PD with a multiplier at -1, one
    refined Neimark-Sacker point at mu = A_NS with a pair on the unit circle, both far
    closer than the continuation's grid."""
    s = pd_ns_system()
    T0 = 2 * np.pi / W
    first = shoot(s, [1.05, 0.02, 0, 0, 0, 0], T0, 0.0)
    br, info = continue_branch(s, first, (0.0, 1.0), Continuation(max_points=30))
    assert info.end == "boundary"
    mu = np.array([o.value for o in br])
    for lab, at in (("period_doubling", A_PD), ("neimark_sacker", A_NS)):
        (k,) = [i for i, o in enumerate(br) if o.label == lab]
        o = br[k]
        assert o.refined and o.value == pytest.approx(at, abs=1e-8)
        T = 2 * np.pi / (W * (1 + at / 5))
        assert o.period_s == pytest.approx(T, rel=1e-8)
        grid = mu[[i for i, p in enumerate(br) if not p.refined]]
        assert abs(o.value - at) < 1e-4 * np.min(np.abs(grid - at))  # far closer than the grid
        m = o.multipliers
        if lab == "period_doubling":
            assert np.min(np.abs(m + 1)) < 1e-6
        else:
            c = m[np.abs(m.imag) > 1e-3]
            assert len(c) == 2 and np.allclose(np.abs(c), 1, atol=1e-6)
            assert abs(np.angle(c[0])) == pytest.approx(2 * np.pi * (1 - BETA), abs=1e-6)
    # away from the special points, the multipliers are the closed-form ones
    o = br[len(br) // 2]
    T = 2 * np.pi / (W * (1 + o.value / 5))
    expect = [1.0, np.exp(-2 * (1 + o.value) * T), -np.exp((o.value - A_PD) * T), -np.exp(-T)]
    expect += [np.exp((o.value - A_NS) * T) * np.exp(s * 2j * np.pi * BETA) for s in (1, -1)]
    for e in expect:
        assert np.min(np.abs(o.multipliers - e)) < 1e-6


def test_grazing_of_the_hopf_normal_form_is_where_its_radius_reaches_the_threshold():
    """r' = mu r - r^3: the cycle r = sqrt(mu) reaches a wall at x = c (min over the period of
    c - x, the system's min_d_r, is 0) at mu = c^2.  The refined grazing is there to 1e-8 in
    mu and its radius is c, 1e4 times closer than the grid's nearest orbit."""
    c = 0.4
    s = normal_form("hopf")

    def measure(x0, T, mu):
        X = s.states(x0, T * np.arange(1, 401) / 400, mu)
        return {"amplitude": np.max(np.abs(X), axis=0), "min_d_r": _periodic_min(c - X[:, 0])}

    s.measure = measure
    first = shoot(s, [0.25, 0.0], 2 * np.pi / W, 0.05)
    br, _ = continue_branch(s, first, (0.05, 0.5), Continuation(max_points=40))
    (g,) = [o for o in br if o.label == "grazing"]
    assert g.refined and g.value == pytest.approx(c * c, abs=1e-8)
    assert np.hypot(*g.state0) == pytest.approx(c, abs=1e-8) and abs(g.min_d_r) < 1e-9
    grid = np.array([o.value for o in br if not o.refined])
    assert abs(g.value - c * c) < 1e-4 * np.min(np.abs(grid - c * c))  # far closer than the grid


def test_the_fold_of_the_bautin_normal_form_is_refined_to_the_closed_form_turning_point():
    """r' = mu r + r^3 - r^5: the branch mu = r^4 - r^2 turns at mu = -1/4, r^2 = 1/2."""
    s = normal_form("bautin")
    first, tq, size, _ = hopf_start(s, 0.0, 1e-3, (-0.5, 0.3))
    br, _ = continue_branch(s, first, (-0.5, 0.3), Continuation(max_points=60), tangent=tq, size0=size)
    (f,) = [o for o in br if o.label == "fold"]
    assert f.refined and f.value == pytest.approx(-0.25, abs=1e-9)
    assert np.hypot(*f.state0) ** 2 == pytest.approx(0.5, abs=1e-4)  # sqrt: mu is flat in r there


# ---------------------------------------------------------------------------------------
# the brake model
# ---------------------------------------------------------------------------------------
def damped_cea():
    """The basic CEA set with 0.5 % of critical damping on every spring (beyond-orbits-coulomb-mu)."""
    p = squeal.preset("paper-cea")["params"]
    c = lambda k, m: 2 * 0.005 * math.sqrt(k * m)
    return p.replace(c1=c(p.k1, p.m_p), c2=c(p.k2, p.m_p), c3=c(p.k3, p.m_d), c_r=c(p.k_r, p.I))


def test_the_coulomb_branch_grazes_at_the_onset_with_the_neutral_familys_amplitude():
    """Coulomb friction, in contact the model is linear: the branch rises vertically at mu_c
    through the neutral family x* + a Re(q e^(i w t)) and leaves it where min d_r reaches 0, at
    a = d_r* / abs(c . q) along the critical eigenvector q (`neutral_grazing`, x1 2.634 um).  The
    refined grazing is there: mu_c to 1e-6 and the amplitudes to 1e-4, where the first separated
    orbit of the grid (mu 0.4131, x1 2.74 um) is 2e-3 and 4 % off."""
    from squeal.orbits import continue_orbits, neutral_grazing

    p = damped_cea()
    rng = (0.3, 0.6)
    (on,) = squeal.onsets(lambda v: (p, squeal.Coulomb(np.asarray(v, float))), np.linspace(*rng, 61))
    amp = neutral_grazing(p, squeal.Coulomb(on.value))
    assert amp[0] == pytest.approx(2.634e-6, rel=2e-4)
    (br,) = continue_orbits(
        p,
        squeal.Coulomb(0.5),
        squeal.SolverOptions(regularization="tanh"),
        "mu",
        rng,
        Continuation(max_points=40),
        start="onset",
        onset_grid=61,
    ).branches
    (k,) = [i for i, o in enumerate(br) if o.label == "grazing"]
    g = br[k]
    assert g.refined and abs(g.min_d_r) < 1e-6 * amp[1]
    assert g.value == pytest.approx(on.value, abs=1e-6) and on.value == pytest.approx(0.411346, abs=1e-6)
    np.testing.assert_allclose(g.amplitude, amp, rtol=1e-4)
    assert br[k - 1].min_d_r > 0 and br[k + 1].min_d_r < 0 and br[k + 1].n_separations == 1


def stick_slip_set(**kw):
    """The Fig. 13-14 set (beyond-orbits-stribeck-v0): Fig. 7 with k1 = 1e5 N/m, Stribeck 0.6 /
    0.3 / 0.1 s/m, exact stick-slip."""
    return squeal.preset("paper-fig7")["params"].replace(k1=1e5, **kw), squeal.Stribeck(0.6, 0.3, 0.1)


def test_sticking_ends_where_the_friction_margin_at_the_arrival_vanishes_as_transients_show():
    """The stick-slip cycle continued in v0 over the end of sticking (the grid's last sticking
    orbit near v0 = 31.0): the refined stick end lies where transients started on the orbit
    stop sticking, 16 stick events in 16 periods at 31.5 and none at 31.7 (an independent run
    of the solver, no shooting), and closer: sticking at v_end - 0.02, none at v_end + 0.02."""
    from squeal.orbits import continue_orbits

    p, law = stick_slip_set(v0=30.5)
    opt = squeal.SolverOptions(regularization="switch", t_end=1.0)
    (br,) = continue_orbits(
        p, law, opt, "v0", (30.5, 32.5), Continuation(max_points=8), start="transient", initial={"x1": 0.06}
    ).branches
    ends = [o for o in br if o.label == "stick_end"]
    assert len(ends) == 1 and ends[0].refined and "stick_onset" not in [o.label for o in br]
    e = ends[0]
    assert 31.5 < e.value < 31.7 and abs(e.stick_test) < 1e-6
    periods = 16
    for v0, sticks in ((31.5, True), (31.7, False), (e.value - 0.02, True), (e.value + 0.02, False)):
        r = squeal.simulate(
            p.replace(v0=v0),
            law,
            squeal.SolverOptions(regularization="switch", t_end=2 * periods * e.period_s, output_rate=2e4),
            y0=e.state0,
        )
        assert r.ok
        late = r.events.t > periods * e.period_s  # the transient from the nearby orbit has died out
        n = int(np.sum(r.events.kind[late] == "stick"))
        assert n == (periods if sticks else 0), (v0, n)


def test_the_slip_first_reverses_where_the_smallest_arrival_margin_vanishes_as_transients_show():
    """The same cycle at low v0, where the pad starts to slip backwards after an arrival at
    v_r = 0 instead of sticking there (the grid sees min v_r < 0 from one orbit on): the refined
    reversal lies where transients started on the orbit begin to reverse, none at
    v_rev - 0.02 and one reversal a period at v_rev + 0.02.  (Just above v_rev the exact model
    chatters: a transient at v_rev + 0.005 makes 1e6 events in 5 periods, and the correctors fail
    in a band of ~1e-3 of the step there, so this one is refined to 2e-2 of the step.)"""
    from squeal.orbits import continue_orbits

    p, law = stick_slip_set(v0=7.5)
    opt = squeal.SolverOptions(regularization="switch", t_end=1.0)
    (br,) = continue_orbits(
        p, law, opt, "v0", (7.5, 8.0), Continuation(max_points=6), start="transient", initial={"x1": 0.017}
    ).branches
    (e,) = [o for o in br if o.label == "reversal"]
    assert e.refined and abs(e.reversal_test) < 1e-4 and e.sticks
    grid = np.array([o.value for o in br if not o.refined])
    assert np.min(np.abs(grid - e.value)) > 0.03
    periods = 16
    for v0, reverses in ((e.value - 0.02, False), (e.value + 0.02, True)):
        r = squeal.simulate(
            p.replace(v0=v0),
            law,
            squeal.SolverOptions(regularization="switch", t_end=2 * periods * e.period_s, output_rate=2e4),
            y0=e.state0,
        )
        assert r.ok
        late = r.events.t > periods * e.period_s
        n = int(np.sum(r.events.kind[late] == "reversal"))
        assert n == (periods if reverses else 0), (v0, n)
