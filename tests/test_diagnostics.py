"""Diagnostics against known systems: Lorenz, pure tones, the linear limit of the brake."""

import math

import numpy as np
import pytest
from numba import njit
from scipy.integrate import solve_ivp

import squeal as s

FIG7 = s.preset("paper-fig7")["params"]


@njit(cache=True)
def lorenz(t, u, sigma, rho, beta):
    return np.array([sigma * (u[1] - u[0]), u[0] * (rho - u[2]) - u[1], u[0] * u[1] - beta * u[2]])


@pytest.mark.slow
def test_lyapunov_of_lorenz_is_0906():
    args = (10.0, 28.0, 8.0 / 3.0)

    def flow(u, ta, tb):
        return solve_ivp(lorenz, (ta, tb), u, method="DOP853", rtol=1e-10, atol=1e-12, args=args).y[:, -1]

    u0 = flow(np.array([1.0, 1.0, 1.0]), 0.0, 20.0)  # onto the attractor
    lam, n = s.benettin(flow, lambda u: u, lambda u, v: v, u0, 0.0, 400.0, 0.5, 1e-8, np.ones(3))
    assert n == 800
    assert lam == pytest.approx(0.906, abs=0.03)


def test_spectrum_of_a_tone():
    fs, T = 10000.0, 1.0
    t = np.arange(int(fs * T)) / fs
    x = 3e-6 * np.sin(2 * np.pi * 1234.0 * t) + 1e-7 * np.sin(2 * np.pi * 300.0 * t)
    sp = s.spectrum(x, fs)
    assert sp.resolution_hz == pytest.approx(1.0)
    assert sp.dominant() == pytest.approx(1234.0, abs=0.01)
    assert sp.amplitude.max() == pytest.approx(3e-6, rel=1e-3)
    # off-bin tone: the parabolic refinement beats the bin spacing
    x = np.sin(2 * np.pi * 1234.37 * t)
    assert s.spectrum(x, fs).dominant() == pytest.approx(1234.37, abs=0.1)


def test_decaying_run_has_the_cea_rate_and_frequency():
    # in contact, sliding, small motion: the nonlinear model is the linear one, so the largest
    # Lyapunov exponent is the largest CEA real part and the spectrum peaks at CEA frequencies
    p = FIG7.replace(c1=2 * 0.002 * math.sqrt(FIG7.k1 * FIG7.m_p))
    law = s.Coulomb(0.4)
    c = s.cea(p, law)
    r = s.simulate(p, law, s.SolverOptions(t_end=1.0, output_rate=20000, rtol=1e-9),
                   initial={"x1": 1e-7, "x2": 1e-7})
    d = s.diagnose(r)
    assert c.max_real < 0
    assert d.lyapunov_max == pytest.approx(c.max_real, rel=0.05)
    assert d.growth_rate == pytest.approx(c.max_real, rel=0.1)
    assert np.min(np.abs(c.frequency_hz - d.dof_frequency_hz["x1"])) < 2 * d.spectra["x1"].resolution_hz
    assert d.n_separations == 0 and d.separation_fraction == 0 and d.stick_fraction == 0


def test_unstable_stribeck_run_grows_at_the_cea_rate():
    law = s.Stribeck(0.6, 0.3, 0.1)
    c = s.cea(FIG7, law)
    assert c.max_real > 0
    r = s.simulate(FIG7, law, s.SolverOptions(t_end=0.2, output_rate=20000), initial={"x1": 1e-8})
    d = s.diagnose(r, lyapunov=False)
    assert d.motion == "growing"
    assert d.growth_rate == pytest.approx(c.max_real, rel=0.1)
    f_unstable = c.frequency_hz[np.argmax(c.real)]
    assert d.dominant_frequency_hz == pytest.approx(f_unstable, abs=2 * d.spectra["x1"].resolution_hz)


def test_stick_slip_limit_cycle_is_periodic_with_zero_exponent():
    p = FIG7.replace(k1=1e5, v0=0.5)
    law = s.Stribeck(0.6, 0.3, 2.0)
    r = s.simulate(p, law, s.SolverOptions(t_end=1.0, output_rate=5000, regularization="switch"),
                   initial={"dx1": 0.3})
    d = s.diagnose(r)
    assert d.motion == "periodic"
    assert abs(d.lyapunov_max) < 5.0 / (d.window[1] - d.window[0])
    assert 0.2 < d.stick_fraction < 0.8
    # the stick-slip period is longer than the free period of the pad on k1 (sticking phases)
    f_free = math.sqrt(p.k1 / p.m_p) / (2 * math.pi)
    assert d.dof_frequency_hz["x1"] < f_free


def test_equilibrium_class_and_failed_run():
    p = FIG7.replace(c1=2 * 0.05 * math.sqrt(FIG7.k1 * FIG7.m_p))
    r = s.simulate(p, s.Coulomb(0.4), s.SolverOptions(t_end=0.2, output_rate=20000), initial={"x2": 1e-6})
    assert s.diagnose(r, lyapunov=False).motion == "equilibrium"
    r = s.simulate(p, s.Coulomb(0.4), s.SolverOptions(t_end=0.2, max_steps=50), initial={"x2": 1e-6})
    d = s.diagnose(r)
    assert d.motion == "failed" and math.isnan(d.lyapunov_max)


def test_poincare_levels_count_periods():
    t = np.linspace(0, 1, 200001)
    one = np.sin(2 * np.pi * 50 * t)
    two = np.sin(2 * np.pi * 50 * t) + 0.5 * np.sin(2 * np.pi * 25 * t)
    qp = np.sin(2 * np.pi * 50 * t) + 0.5 * np.sin(2 * np.pi * 50 * math.sqrt(2) / 3 * t)
    lv = [s._diagnostics.distinct_levels(s.poincare_maxima(x)[1], 0.01 * np.abs(x).max()) for x in (one, two, qp)]
    assert lv[0] <= 2 and lv[1] <= 4 and lv[2] > 8
