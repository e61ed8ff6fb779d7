"""The monodromy as a product of variational flows and saltation matrices: the method on hybrid
systems with known answers (an impacting ball, a relay oscillator, a stick-slip oscillator on a
belt, a smooth normal form), then the brake model's compiled version (its Jacobian, the brake
reduced to a mass on a belt, a smooth and a separating orbit against finite differences that
keep the events, and the stick-slip orbit of beyond-orbits-stribeck-v0)."""

import numpy as np
import pytest

import squeal
from squeal.orbits import FlowSystem, shoot
from squeal.orbits.saltation import Event, HybridSystem, Mode, hybrid_flow

G = 9.81


# ---------------------------------------------------------------------------------------
# systems with known answers
# ---------------------------------------------------------------------------------------
def ball(r: float) -> HybridSystem:
    """A ball on a floor, x'' = -g, impact at x = 0 with v -> -r v."""
    fall = Mode(
        f=lambda y: np.array([y[1], -G]),
        jac=lambda y: np.array([[0.0, 1.0], [0.0, 0.0]]),
        events=(
            Event(
                g=lambda y: y[0],
                grad=lambda y: np.array([1.0, 0.0]),
                target=lambda y: "fly",
                reset=lambda y: np.array([0.0, -r * y[1]]),
                reset_jac=lambda y: np.diag([1.0, -r]),
            ),
        ),
    )
    return HybridSystem({"fly": fall}, mode_of=lambda y: "fly")


def ball_closed_form(x0, v0, T, r):
    """(x(T), v(T)) and their Jacobian in (x0, v0), one impact, by hand: s = sqrt(v0^2 + 2 g x0)
    is the impact speed, t1 = (v0 + s) / g the impact time, tau = T - t1."""
    s = np.sqrt(v0**2 + 2 * G * x0)
    t1 = (v0 + s) / G
    tau = T - t1
    xT, vT = r * s * tau - G * tau**2 / 2, r * s - G * tau
    ds = np.array([G / s, v0 / s])
    dt1 = (np.array([0.0, 1.0]) + ds) / G
    dx = r * tau * ds - (r * s - G * tau) * dt1
    dv = r * ds + G * dt1
    return np.array([xT, vT]), np.vstack([dx, dv])


@pytest.mark.parametrize("r", [1.0, 0.8])
def test_impacting_ball_transition_matrix_is_the_closed_forms(r):
    """The impact's jump (DR = diag(1, -r)) and the field's change enter S; over one impact the
    product equals the closed form's Jacobian.  r = 1 from the apex over one period is the
    periodic orbit: M = [[1, 0], [2 g / s, 1]], both multipliers 1 (a family of orbits)."""
    H = 1.3
    T = 2 * np.sqrt(2 * H / G)
    for x0, v0, t in ((H, 0.0, T), (0.7, 1.1, 0.9)):
        xT, M = hybrid_flow(ball(r), [x0, v0], t)
        ref_x, ref_M = ball_closed_form(x0, v0, t, r)
        np.testing.assert_allclose(xT, ref_x, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(M, ref_M, rtol=1e-8, atol=1e-9)
    if r == 1.0:
        _, M = hybrid_flow(ball(1.0), [H, 0.0], T)
        np.testing.assert_allclose(M, [[1, 0], [2 * G / np.sqrt(2 * G * H), 1]], atol=1e-8)


def relay(F: float) -> HybridSystem:
    """x'' + x = -F sgn(x') (dry friction on a spring, no belt): the field jumps where v = 0
    and the state crosses (|x| > F there), a Filippov crossing without sliding."""

    def mode(s):
        return Mode(
            f=lambda y: np.array([y[1], -y[0] - F * s]),
            jac=lambda y: np.array([[0.0, 1.0], [-1.0, 0.0]]),
            events=(Event(g=lambda y: s * y[1], grad=lambda y: np.array([0.0, s]), target=lambda y: -s),),
        )

    return HybridSystem({1: mode(1), -1: mode(-1)}, mode_of=lambda y: 1 if y[1] > 0 else -1)


def relay_closed_form(x0, v0, T, F):
    """From v0 > 0: u = x + F turns about 0 at unit frequency until v = 0 at t1, then x - F."""
    u0 = x0 + F
    t1 = np.arctan2(v0, u0)
    R = np.hypot(u0, v0)
    x1 = R - F  # x at the reversal
    u1 = x1 - F
    return np.array([F + u1 * np.cos(T - t1), -u1 * np.sin(T - t1)])


def test_relay_crossing_transition_matrix_is_the_closed_forms():
    F, x0, v0, T = 0.2, 0.5, 0.8, 2.0
    xT, M = hybrid_flow(relay(F), [x0, v0], T)
    np.testing.assert_allclose(xT, relay_closed_form(x0, v0, T, F), rtol=1e-10)
    h = 1e-6  # the closed form is smooth in the start while it reverses once
    ref = np.column_stack(
        [
            (relay_closed_form(*(np.r_[x0, v0] + d), T, F) - relay_closed_form(*(np.r_[x0, v0] - d), T, F)) / (2 * h)
            for d in (np.r_[h, 0.0], np.r_[0.0, h])
        ]
    )
    np.testing.assert_allclose(M, ref, rtol=1e-7, atol=1e-8)


def belt(k=1.0, m=1.0, N=1.0, mu_s=0.6, mu_k=0.3, v0=0.5) -> HybridSystem:
    """A mass on a belt (speed v0) with static / kinetic friction mu_s N / mu_k N: slip while
    v < v0, stick (v = v0) until the spring force k x reaches mu_s N."""
    slip = Mode(
        f=lambda y: np.array([y[1], (-k * y[0] + mu_k * N) / m]),
        jac=lambda y: np.array([[0.0, 1.0], [-k / m, 0.0]]),
        events=(
            Event(
                g=lambda y: v0 - y[1],
                grad=lambda y: np.array([0.0, -1.0]),
                target=lambda y: "stick",
                reset=lambda y: np.array([y[0], v0]),
                reset_jac=lambda y: np.diag([1.0, 0.0]),
            ),
        ),
    )
    stick = Mode(
        f=lambda y: np.array([y[1], 0.0]),
        jac=lambda y: np.array([[0.0, 1.0], [0.0, 0.0]]),
        events=(Event(g=lambda y: mu_s * N - k * y[0], grad=lambda y: np.array([-k, 0.0]), target=lambda y: "slip"),),
    )
    return HybridSystem({"slip": slip, "stick": stick}, mode_of=lambda y: "slip" if y[1] < v0 else "stick")


def test_stick_slip_oscillator_collapses_one_multiplier_to_zero():
    """The belt's stick-slip cycle by shooting with the saltation monodromy: the period of the
    closed form (slip (pi + 2 atan(v0 / (w u_b))) / w, stick 2 u_b / v0, u_b = (mu_s - mu_k) N /
    k) and the multipliers 1 and exactly 0 (the stick puts every nearby state on v = v0)."""
    k, m, N, mu_s, mu_k, v0 = 1.0, 1.0, 1.0, 0.6, 0.3, 0.5
    w, ub = np.sqrt(k / m), (mu_s - mu_k) * N / k
    T = (np.pi + 2 * np.arctan(v0 / (w * ub))) / w + 2 * ub / v0
    hs = belt(k, m, N, mu_s, mu_k, v0)
    # a start in the slip phase off the orbit, outside the slip-only cycles (the slip mode is a
    # centre about mu_k N / k; its cycles of radius below sqrt(u_b^2 + (v0 / w)^2) never stick)
    x0 = np.array([mu_k * N / k - 0.6, 0.0])
    sys = FlowSystem(
        n=2,
        flow=lambda x, times, lam: np.array([hybrid_flow(hs, x, t)[0] for t in times]),
        rhs=lambda x, lam: hs.modes[hs.mode_of(x)].f(x),
        monodromy="saltation",
        variational=lambda x, t, lam: hybrid_flow(hs, x, t)[1],
        noise=1e-12,
    )
    o = shoot(sys, x0, 0.9 * T, 0.0)
    assert o.period_s == pytest.approx(T, rel=1e-9)
    mult = np.sort(np.abs(o.multipliers))
    assert mult[0] < 1e-10 and abs(mult[1] - 1) < 1e-9


def test_smooth_orbit_saltation_free_monodromy_is_the_finite_difference_one():
    """One mode, no event: the product is the variational flow alone, equal to central
    differences and to the Hopf normal form's multiplier exp(-2 mu T)."""
    mu, w = 0.25, 2.0

    def f(y):
        r2 = y @ y
        return np.array([(mu - r2) * y[0] - w * y[1], w * y[0] + (mu - r2) * y[1]])

    def jac(y):
        r2 = y @ y
        a = mu - r2
        return np.array([[a - 2 * y[0] ** 2, -w - 2 * y[0] * y[1]], [w - 2 * y[0] * y[1], a - 2 * y[1] ** 2]])

    hs = HybridSystem({0: Mode(f, jac)}, mode_of=lambda y: 0)
    x0, T = np.array([np.sqrt(mu), 0.0]), 2 * np.pi / w
    _, M = hybrid_flow(hs, x0, T)
    h = 1e-6
    fd = np.column_stack(
        [(hybrid_flow(hs, x0 + d, T)[0] - hybrid_flow(hs, x0 - d, T)[0]) / (2 * h) for d in np.eye(2) * h]
    )
    np.testing.assert_allclose(M, fd, atol=1e-8)
    np.testing.assert_allclose(np.sort(np.abs(np.linalg.eigvals(M))), [np.exp(-2 * mu * T), 1.0], atol=1e-9)


# ---------------------------------------------------------------------------------------
# the brake model: the compiled variational flow (squeal.transient.core.integrate_variational)
# ---------------------------------------------------------------------------------------
def _core_model(p, law, reg, eps=1e4, h=None):
    from squeal.model.layout import H
    from squeal.transient import core

    a = p.as_array().copy()
    if h is not None:  # Params refuses h = 0; the core takes it
        a[H] = h
    return core.Model(a, law.law_id, law.core_coeffs(), reg, eps)


@pytest.mark.parametrize("reg", ["tanh", "switch"])
def test_brake_jacobian_is_the_right_hand_sides_in_every_mode(reg):
    """rhs_jacobian against central differences of rhs_value: sliding both ways, sticking,
    separated (Stribeck, contact damping on so that F_c depends on d_r's rate too)."""
    from squeal.transient import core

    p = squeal.preset("paper-fig7")["params"].replace(k1=1e5, v0=2.0, c_c=5.0, c1=3.0, c_r=0.2)
    m = _core_model(p, squeal.Stribeck(0.6, 0.3, 0.1), core.TANH if reg == "tanh" else core.SWITCH, eps=300.0)
    y = np.array([1e-4, 1e-5, 2e-5, 1e-4, 1.9, 0.01, 0.02, 10.0])  # v_r = 0.05 m/s: inside tanh's scale
    for contact, fstate in ((1, 1), (1, -1), (1, 0), (0, 1)):
        J = core.rhs_jacobian_value(y, m, contact, fstate)
        fd = np.empty((8, 8))
        for j in range(8):
            h = 1e-6 * max(abs(y[j]), 1e-6)
            d = np.zeros(8)
            d[j] = h
            fd[:, j] = (core.rhs_value(y + d, m, contact, fstate) - core.rhs_value(y - d, m, contact, fstate)) / (2 * h)
        scale = np.abs(J).max(axis=1, keepdims=True)
        assert np.abs(J - fd).max() / scale.max() < 1e-7, (contact, fstate)
        np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-7 * scale.max())


def test_brake_reduced_to_a_mass_on_a_belt_has_multipliers_one_zero_and_the_linear_modes():
    """With e = h = 0 the pad's tangential motion is a mass on a belt (normal force F_c*) and
    x2, x3 and theta are linear oscillators it does not feed back on: the stick-slip orbit's
    monodromy is block triangular, its multipliers exactly 1 and 0 (the stick) and exp(lambda T)
    of the linear modes (1 % damping), with lambda their eigenvalues."""
    import math

    from squeal.transient import core

    p = squeal.preset("paper-fig7")["params"]
    z = lambda k, m: 2 * 0.01 * math.sqrt(k * m)
    p = p.replace(k1=1e5, e=0.0, v0=1.0, c2=z(p.k2, p.m_p), c3=z(p.k3, p.m_d), c_r=z(p.k_r, p.I))
    m = _core_model(p, squeal.Stribeck(0.6, 0.3, 0.1), core.SWITCH, h=0.0)
    ctl = core.Control(1e-11, 1e-16, -1.0, 10**7, 10_000, 1.0)
    Fc = p.k_c * p.l0 / (1 + p.k_c / p.k2 + p.k_c / p.k3)
    # the slip begins where the stuck pad's spring force reaches mu_s F_c: a point of the orbit
    y_b = np.array([0.6 * Fc / p.k1, Fc / p.k2, -Fc / p.k3, 0, p.v0, 0, 0, 0.0])
    r = core.integrate(y_b, 1, 1, 0.0, 0.1, m, ctl, np.array([0.1]))
    assert list(r.event_kind[:3]) == [core.STICK, core.SLIP, core.STICK]
    T = r.event_t[1]  # back at the slip onset
    x0 = core.integrate(y_b, 1, 1, 0.0, 0.5 * r.event_t[0], m, ctl, np.array([0.5 * r.event_t[0]])).y  # mid-slip
    v = core.integrate_variational(x0, 1, 1, 0.0, T, m, ctl)
    assert v.status == core.OK and list(v.event_kind) == [core.STICK, core.SLIP]
    A = np.zeros((6, 6))  # x2, x3, theta and their rates
    A[:3, 3:] = np.eye(3)
    A[3, :2], A[3, 3] = [-(p.k2 + p.k_c) / p.m_p, p.k_c / p.m_p], -p.c2 / p.m_p
    A[4, :2], A[4, 4] = [p.k_c / p.m_d, -(p.k3 + p.k_c) / p.m_d], -p.c3 / p.m_d
    A[5, 2], A[5, 5] = -p.k_r / p.I, -p.c_r / p.I
    ref = np.r_[np.exp(np.linalg.eigvals(A) * T), 1.0, 0.0]
    mult = np.linalg.eigvals(v.phi)
    for mu in ref:  # every expected multiplier is there
        assert np.min(np.abs(mult - mu)) < 1e-8, mu
    assert np.sort(np.abs(mult))[0] < 1e-12 and np.min(np.abs(mult - 1)) < 1e-8


def _orbit_and_monodromies(p, law, opt, t_settle, initial):
    """A settled orbit, its saltation monodromy and the shooter that takes differences."""
    from squeal.orbits.brake import brake_system, find_orbit, settled_orbit_guess
    from squeal.orbits.shooting import _measured_size, _scale_for, _Shooter

    y, T, _ = settled_orbit_guess(p, law, opt, t_settle=t_settle, initial=initial)
    sys = brake_system(p, law, opt, None, omega=2 * np.pi / T)
    o = find_orbit(p, law, opt, y, T, system=sys)
    M = sys.variational(o.state0, o.period_s, 0.0)
    sh = _Shooter(sys, _scale_for(sys, _measured_size(sys, o.state0, o.period_s, 0.0)), o.period_s, 0.0, 1.0)
    xT = sys.states(o.state0, [o.period_s], 0.0)[0]

    def fd(delta):
        return sh._differences(o.state0, o.period_s, 0.0, xT, delta, True)

    return o, M, fd, sh.scale


def _scaled(M, s):
    return M * s[None, :] / s[:, None]


def test_smooth_brake_orbit_monodromy_is_the_limit_of_central_differences():
    """The creep cycle of the tanh model at v0 = 2 m/s has no event (saltation is the identity):
    central differences approach the variational monodromy as delta^2 (their truncation) down to
    1e-6 of its largest entry."""
    p, law = squeal.preset("paper-fig7")["params"].replace(k1=1e5, v0=2.0), squeal.Stribeck(0.6, 0.3, 0.1)
    o, M, fd, s = _orbit_and_monodromies(p, law, squeal.SolverOptions(regularization="tanh"), 1.0, {"x1": 1e-6})
    assert o.n_separations == 0 and o.min_v_r > 0
    errs = [np.abs(_scaled(M - fd(d), s)).max() for d in (3e-5, 1e-5, 3e-6)]
    assert errs[0] / errs[1] == pytest.approx(9.0, rel=0.2) and errs[1] / errs[2] == pytest.approx(11.1, rel=0.2)
    assert errs[2] < 1e-6 * np.abs(_scaled(M, s)).max()
    assert abs(o.trivial_multiplier - 1) < 1e-8


def test_separating_brake_orbit_monodromy_is_the_central_differences():
    """The basic set with 0.5 % damping at mu = 0.6 (tanh) separates once a period (the
    beyond-orbits-coulomb-mu branch): central differences, whose perturbed orbits keep that
    event, give the same monodromy to 1e-8 (the events' saltation matrices are the identity
    where F_c = k_c d_r vanishes at d_r = 0, but their Jacobians differ across it)."""
    import math

    p = squeal.preset("paper-cea")["params"]
    c = lambda k, m: 2 * 0.005 * math.sqrt(k * m)
    p = p.replace(c1=c(p.k1, p.m_p), c2=c(p.k2, p.m_p), c3=c(p.k3, p.m_d), c_r=c(p.k_r, p.I))
    opt = squeal.SolverOptions(regularization="tanh")
    o, M, fd, s = _orbit_and_monodromies(p, squeal.Coulomb(0.6), opt, 0.2, {"x2": 1e-6})
    assert o.n_separations == 1 and o.min_d_r < 0
    np.testing.assert_allclose(_scaled(M, s), _scaled(fd(1e-5), s), atol=1e-8)
    assert abs(o.trivial_multiplier - 1) < 1e-6


def test_stick_slip_brake_orbit_multipliers_are_exact():
    """The stick-slip cycle of beyond-orbits-stribeck-v0 at v0 = 4.1043 m/s (exact stick-slip):
    the trivial multiplier within 1e-6 of 1 and the one the stick collapses below 1e-6 (central
    differences: 0.99996 and 6e-4, their noise across the stick); the others as the differences
    read them, to their noise."""
    p, law = squeal.preset("paper-fig7")["params"].replace(k1=1e5, v0=4.1043), squeal.Stribeck(0.6, 0.3, 0.1)
    o, M, fd, s = _orbit_and_monodromies(p, law, squeal.SolverOptions(regularization="switch"), 1.0, {"x1": 1e-6})
    assert o.n_sticks == 1 and o.sticks
    mult = np.sort(np.abs(o.multipliers))
    assert abs(o.trivial_multiplier - 1) < 1e-6 and mult[0] < 1e-6
    ref = np.sort(np.abs(np.linalg.eigvals(fd(1e-5))))
    np.testing.assert_allclose(mult[1:-1], ref[1:-1], atol=1e-3)
    assert ref[0] > 1e-5 and abs(ref[-1] - 1) > 1e-6  # what the differences read
