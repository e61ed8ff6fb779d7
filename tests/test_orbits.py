"""Periodic orbits, Floquet multipliers and their branches (issue 13 item 3-4): the method on
normal forms with known orbits first (supercritical Hopf, Bautin's subcritical branch with
its fold), then the brake model against independent facts (the trivial multiplier, a long
transient, the CEA onset)."""

import numpy as np
import pytest
from numba import njit

import squeal
from squeal._orbits import FlowSystem, continue_branch, hopf_start, shoot

W = 2.0  # rad/s of the normal forms


@njit(cache=True)
def _f(x, y, mu, w, kind):
    r2 = x * x + y * y
    g = mu - r2 if kind == 0 else mu + r2 - r2 * r2  # r' = r g: Hopf r' = mu r - r^3; Bautin mu r + r^3 - r^5
    return g * x - w * y, w * x + g * y


@njit(cache=True)
def _flow(x0, times, mu, w, kind, nsteps):
    """Classical RK4 with nsteps fixed steps to each time: smooth in x0, t and mu."""
    out = np.empty((times.shape[0], 2))
    for j in range(times.shape[0]):
        h = times[j] / nsteps
        x, y = x0[0], x0[1]
        for _ in range(nsteps):
            a1, b1 = _f(x, y, mu, w, kind)
            a2, b2 = _f(x + 0.5 * h * a1, y + 0.5 * h * b1, mu, w, kind)
            a3, b3 = _f(x + 0.5 * h * a2, y + 0.5 * h * b2, mu, w, kind)
            a4, b4 = _f(x + h * a3, y + h * b3, mu, w, kind)
            x += h * (a1 + 2 * a2 + 2 * a3 + a4) / 6
            y += h * (b1 + 2 * b2 + 2 * b3 + b4) / 6
        out[j, 0], out[j, 1] = x, y
    return out


def normal_form(kind: str, w: float = W, nsteps: int = 2000) -> FlowSystem:
    k = 0 if kind == "hopf" else 1
    return FlowSystem(n=2, flow=lambda x0, t, mu: _flow(x0, t, mu, w, k, nsteps),
                      rhs=lambda x, mu: np.array(_f(x[0], x[1], mu, w, k)),
                      equilibrium=lambda mu: np.zeros(2), jacobian=lambda mu: np.array([[mu, -w], [w, mu]]))


@pytest.mark.parametrize("mu", [0.05, 0.25, 0.8])
def test_hopf_normal_form_orbit_radius_period_and_multipliers(mu):
    """r' = mu r - r^3, theta' = w: the orbit r = sqrt(mu), T = 2 pi / w, multipliers 1 and
    exp(-2 mu T) (the radial linearisation mu - 3 r^2 = -2 mu over one period)."""
    s = normal_form("hopf")
    o = shoot(s, [1.3 * np.sqrt(mu), 0.2 * np.sqrt(mu)], 1.1 * 2 * np.pi / W, mu)
    T = 2 * np.pi / W
    assert np.hypot(*o.state0) == pytest.approx(np.sqrt(mu), rel=1e-8)
    assert o.period_s == pytest.approx(T, rel=1e-9)
    assert abs(o.trivial_multiplier - 1) < 1e-6
    assert o.max_nontrivial == pytest.approx(np.exp(-2 * mu * T), rel=1e-6)
    assert o.stable and o.residual < 1e-9


def test_hopf_normal_form_branch_from_the_hopf_point():
    """The branch born at mu = 0 grows forward as r = sqrt(mu), stable throughout, its first
    orbit at the onset with vanishing amplitude."""
    s = normal_form("hopf")
    first, tq, size, _ = hopf_start(s, 0.0, 1e-3, (-0.2, 0.5))
    assert first.label == "hopf" and abs(first.value) < 1e-5 and np.hypot(*first.state0) < 1.1e-3
    br, info = continue_branch(s, first, (-0.2, 0.5), tangent=tq, size0=size, max_points=80)
    assert info.end == "boundary"
    mu = np.array([o.value for o in br])
    r = np.array([np.hypot(*o.state0) for o in br])
    assert mu[-1] == pytest.approx(0.5) and np.all(np.diff(mu) > -1e-12)
    np.testing.assert_allclose(r[mu > 1e-3], np.sqrt(mu[mu > 1e-3]), rtol=1e-7)
    for o in br:
        if o.value > 1e-3:
            assert o.stable
            assert o.max_nontrivial == pytest.approx(np.exp(-2 * o.value * 2 * np.pi / W), rel=1e-5)
        assert abs(o.trivial_multiplier - 1) < 1e-6
    assert [o.label for o in br[1:]] == [""] * (len(br) - 1)


def test_bautin_subcritical_branch_folds_at_minus_a_quarter():
    """r' = mu r + r^3 - r^5: the cycles satisfy mu = r^4 - r^2.  From mu = 0 an unstable branch
    grows backwards (mu < 0) to the fold at mu = -1/4, r^2 = 1/2, and returns stable (the radial
    multiplier exp(T (2 r^2 - 4 r^4)))."""
    s = normal_form("bautin")
    first, tq, size, _ = hopf_start(s, 0.0, 1e-3, (-0.5, 0.3))
    br, info = continue_branch(s, first, (-0.5, 0.3), tangent=tq, size0=size, max_points=120)
    assert info.end == "boundary"
    labels = [o.label for o in br]
    assert labels[0] == "hopf" and labels.count("fold") == 1
    k = labels.index("fold")
    fold = br[k]
    assert fold.value == pytest.approx(-0.25, abs=1e-4)
    assert np.hypot(*fold.state0) ** 2 == pytest.approx(0.5, abs=1e-4)
    T = 2 * np.pi / W
    for o in br:
        r2 = np.hypot(*o.state0) ** 2
        assert o.value == pytest.approx(r2 * r2 - r2, abs=1e-8)  # on the known curve
        if abs(r2 - 0.5) > 0.02 and r2 > 1e-3:
            assert o.stable == (r2 > 0.5)
            assert o.max_nontrivial == pytest.approx(np.exp(T * (2 * r2 - 4 * r2 * r2)), rel=1e-4)
    assert all(o.value < 0 for o in br[1:k])  # backwards from the Hopf point
    assert br[-1].value == pytest.approx(0.3) and br[-1].stable
