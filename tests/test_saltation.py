"""The monodromy as a product of variational flows and saltation matrices: the method on hybrid
systems with known answers (an impacting ball, a relay oscillator, a stick-slip oscillator on a
belt, a smooth normal form), then the brake model's compiled version (its Jacobian, the brake
reduced to a mass on a belt, a smooth and a separating orbit against finite differences that
keep the events, and the stick-slip orbit of beyond-orbits-stribeck-v0)."""

import numpy as np
import pytest

import squeal
from squeal.orbits import FlowSystem, shoot
from squeal.orbits.saltation import Event, HybridSystem, Mode, hybrid_flow, saltation_matrix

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
        [(relay_closed_form(*(np.r_[x0, v0] + d), T, F) - relay_closed_form(*(np.r_[x0, v0] - d), T, F)) / (2 * h)
         for d in (np.r_[h, 0.0], np.r_[0.0, h])]
    )
    np.testing.assert_allclose(M, ref, rtol=1e-7, atol=1e-8)
    # without the saltation matrix (the variational flows alone) the product is wrong
    S = saltation_matrix([0.0, -x0 - F], [0.0, -x0 + F], [0.0, 1.0])
    assert not np.allclose(S, np.eye(2))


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
        events=(
            Event(g=lambda y: mu_s * N - k * y[0], grad=lambda y: np.array([-k, 0.0]), target=lambda y: "slip"),
        ),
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
