"""Diagnostics against known systems: Lorenz, pure tones, the linear limit of the brake."""

import dataclasses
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
    ly = s.benettin(flow, lambda u: u, lambda u, v: v, u0, 0.0, 400.0, 0.5, 1e-8, np.ones(3))
    assert ly.status == "ok" and ly.n_renorm == 800
    assert ly.exponent == pytest.approx(0.906, abs=0.03)
    # the standard error is small against the exponent and covers the known value
    assert 0 < ly.stderr < 0.05 and abs(ly.exponent - 0.906) < 3 * ly.stderr + 0.01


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
    r = s.simulate(p, law, s.SolverOptions(t_end=1.0, output_rate=20000, rtol=1e-9), initial={"x1": 1e-7, "x2": 1e-7})
    d = s.diagnose(r)
    assert c.max_real < 0
    # the mean of four perturbation directions (-10.39, -10.33, -10.37, -11.48: the last has
    # more of the fast-decaying modes to lose first), -10.64 +- 6.9 against -10.00
    assert d.lyapunov_max == pytest.approx(c.max_real, rel=0.1)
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
    r = s.simulate(p, law, s.SolverOptions(t_end=1.0, output_rate=5000, regularization="switch"), initial={"dx1": 0.3})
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
    assert d.lyapunov.status == "run_failed"


def test_poincare_levels_count_periods():
    t = np.linspace(0, 1, 200001)
    one = np.sin(2 * np.pi * 50 * t)
    two = np.sin(2 * np.pi * 50 * t) + 0.5 * np.sin(2 * np.pi * 25 * t)
    qp = np.sin(2 * np.pi * 50 * t) + 0.5 * np.sin(2 * np.pi * 50 * math.sqrt(2) / 3 * t)
    lv = [s.transient.distinct_levels(s.poincare_maxima(x)[1], 0.01 * np.abs(x).max()) for x in (one, two, qp)]
    assert lv[0] <= 2 and lv[1] <= 4 and lv[2] > 8


# ---------------------------------------------------------------------------------------
# Lyapunov exponent with its error; 0-1 test for chaos; motion decided by both
# ---------------------------------------------------------------------------------------
FIG8 = s.preset("paper-fig8")["params"]


def test_linear_undamped_run_has_zero_exponent_within_its_error():
    # stiff pad and soft disc (k2 = 4e8, k3 = 4e7): never separates, slides with Coulomb
    # friction, no damping: a linear, undamped system whose exponent is 0.  The old
    # estimate, log stretch over the window, read 22.8 1/s here.
    p = FIG8.replace(k2=4e8, k3=4e7)
    r = s.simulate(p, s.Coulomb(0.4), s.SolverOptions(t_end=0.1, output_rate=50000), initial={"x2": 1e-5})
    d = s.diagnose(r)
    assert d.n_separations == 0 and s.cea(p, s.Coulomb(0.4)).max_real == 0
    ly = d.lyapunov
    assert ly.status == "ok" and ly.n_renorm >= 100
    assert abs(ly.exponent) < 2 * ly.stderr
    assert ly.stderr < 20  # the error is not so large that it says nothing
    assert d.chaos_01 < 0.2 and d.motion != "chaotic"


def test_linear_fig11_run_reads_zero_at_the_lyapunov_tolerances():
    # Fig. 11 set, 22 um: never separates; at the run's rtol 1e-8 the re-integration read
    # 0.92 +- 0.09 1/s, an integration error of the two trajectories' difference, not chaos
    r = s.simulate(
        s.preset("paper-fig11")["params"],
        s.Coulomb(0.4),
        s.SolverOptions(t_end=2.0, output_rate=50000),
        initial={"x2": 2.2e-5},
    )
    ly = s.lyapunov_exponent(r)
    assert not np.any(r.events.kind == "separation")
    assert abs(ly.exponent) < 2 * ly.stderr and ly.stderr < 1


def test_contact_loss_run_is_chaotic_by_both_indicators():
    # Fig. 8 set, 92 um initial offset: separates every cycle
    r = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.5, output_rate=50000), initial={"x2": 9.2e-5})
    d = s.diagnose(r)
    # 413 +- 34 1/s over the last 0.25 s (four directions: 377, 418, 400, 458; the local
    # stretch rate of a separating contact varies from cycle to cycle): positive well beyond
    # the 3 standard errors of the verdict.  K 0.99 on the maxima of d_r; from the old step
    # (the tallest spectral peak) 0.23 on an AVX-512/FMA machine
    assert d.lyapunov.exponent > 5 * d.lyapunov.stderr > 0
    assert d.chaos_01 > 0.8 and d.motion == "chaotic"


def test_lyapunov_failure_is_a_status():
    # too few steps for a segment of the re-integration: the run itself finished
    p = FIG7.replace(c1=2 * 0.002 * math.sqrt(FIG7.k1 * FIG7.m_p))
    r = s.simulate(p, s.Coulomb(0.4), s.SolverOptions(t_end=0.05, output_rate=20000), initial={"x1": 1e-7})
    r = dataclasses.replace(r, options=dataclasses.replace(r.options, max_steps=3))
    ly = s.lyapunov_exponent(r)
    assert ly.status == "max_steps" and math.isnan(ly.exponent) and "reference" in ly.message
    d = s.diagnose(r)
    assert d.lyapunov.status == "max_steps" and d.motion != "chaotic"


def _logistic(r, n=5000, x=0.3):
    out = np.empty(n + 1000)
    for i in range(len(out)):
        x = r * x * (1 - x)
        out[i] = x
    return out[1000:]


def test_01_test_on_the_logistic_map():
    assert s.chaos_01(_logistic(3.97)) > 0.95  # chaotic
    assert abs(s.chaos_01(_logistic(3.55))) < 0.05  # period 8


def test_01_test_on_two_incommensurate_tones_is_regular():
    t = np.arange(40000) / 1000.0
    x = np.sin(2 * np.pi * 10 * t) + 0.7 * np.sin(2 * np.pi * 10 * math.sqrt(2) * t + 1.0)
    step = s.subsample_step(1000.0, 10.0, 3)
    assert abs(s.chaos_01(x[::step])) < 0.05


@pytest.mark.slow
def test_01_test_on_lorenz_needs_subsampling():
    args = (10.0, 28.0, 8.0 / 3.0)
    dt = 0.01
    t = np.arange(2000, 30000) * dt
    z = solve_ivp(lorenz, (0.0, t[-1]), [1.0, 1.0, 1.0], t_eval=t, method="DOP853", rtol=1e-9, atol=1e-9, args=args).y[
        2
    ]
    f = s.spectrum(z, 1 / dt).dominant()  # the lobe oscillation, ~1.3 per time unit
    assert 1.0 < f < 1.6
    assert s.chaos_01(z[:: s.subsample_step(1 / dt, f, 3)]) > 0.9
    # oversampled (~75 samples per period) the same chaotic flow reads regular
    assert s.chaos_01(z) < 0.3


# ---------------------------------------------------------------------------------------
# Dominant frequency by kinetic energy; one stick fraction for both friction models
# ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_dominant_frequency_is_that_of_the_dof_carrying_the_energy_and_stick_fractions_agree():
    # Fig. 7 set, k1 = 3e5, exact stick-slip: x1 moves ~0.5 mm at ~136 Hz, x2 ~10 nm at kHz
    p = FIG7.replace(k1=3e5, v0=0.5)
    law = s.Stribeck(0.6, 0.3, 0.1)
    o = s.SolverOptions(t_end=1.0, output_rate=20000, regularization="switch")
    d = s.diagnose(s.simulate(p, law, o, initial={"x1": 1e-6}), lyapunov=False)
    assert d.rms["x1"] > 1e-4 and d.rms["x2"] < 1e-7
    assert d.dof_frequency_hz["x1"] == pytest.approx(136, abs=3) and d.dof_frequency_hz["x2"] > 1000
    assert d.dominant_frequency_hz == pytest.approx(d.dof_frequency_hz["x1"], abs=d.spectra["x1"].resolution_hz)
    # the tanh model's stick fraction (friction force below its sliding limit) reads the
    # exact model's share of stick time: the old |v_r| < 1/eps read 0 here
    rt = s.simulate(p, law, dataclasses.replace(o, regularization="tanh", epsilon=1e4), initial={"x1": 1e-6})
    dt = s.diagnose(rt, lyapunov=False)
    assert d.stick_fraction > 0.1
    assert dt.stick_fraction == pytest.approx(d.stick_fraction, rel=0.05)


# ---------------------------------------------------------------------------------------
# The compiled Benettin pair against the generic Benettin of two separately integrated
# trajectories (the implementation before the pair, at its tolerances rtol 1e-10, atol 1e-14)
# ---------------------------------------------------------------------------------------
def _separate_trajectories(r, rtol=1e-10, atol=1e-14):
    """The Lyapunov exponent of run r by `benettin` over the last half, each segment of the
    reference and the perturbed trajectory a call of the integrator of its own."""
    from squeal.transient import core as _core
    from squeal.transient.signals import state_scale

    o, p, law = r.options, r.params, r.law
    t_start = 0.5 * o.t_end
    f_low = math.sqrt(min(p.k1 / p.m_p, p.k_r / p.I)) / (2 * math.pi)
    t_renorm = min(10.0 / f_low, (o.t_end - t_start) / 200)
    pa, lp = p.as_array(), law.core_coeffs()
    reg = _core.TANH if o.regularization == "tanh" else _core.SWITCH
    model = _core.Model(pa, law.law_id, lp, reg, float(o.epsilon))
    k = int(np.searchsorted(r.t, t_start))

    def flow(st, ta, tb):
        y, c, f, h = st
        out = _core.integrate(
            y,
            c,
            f,
            ta,
            tb,
            model,
            _core.Control(min(o.rtol, rtol), min(o.atol, atol), h, o.max_steps, 100_000, 1e4 * p.l0),
            np.empty(0),
        )
        return (
            _core.STATUS_NAMES[out.status] if out.status else (out.y.copy(), int(out.contact), int(out.fstate), out.h)
        )

    def with_vec(st, v):
        v = v.copy()
        if st[2] == 0 and reg == _core.SWITCH:
            _core.onto_stick(v, pa)
        return (v,) + st[1:]

    return s.benettin(
        flow,
        lambda st: st[0],
        with_vec,
        (r.y[k].copy(), int(r.contact[k]), int(r.fstate[k]), -1.0),
        float(r.t[k]),
        float(r.t[-1]),
        t_renorm,
        1e-6,
        state_scale(r),
    )


def test_pair_matches_separate_trajectories_on_regular_runs():
    # a periodic stick-slip cycle (exponent ~0), a separating Fig. 8 run (switch model: its
    # events move the trajectories apart) and a decaying linear run: the pair, at the run's
    # tolerances, reads what two trajectories integrated apart at rtol 1e-10 read, to a small
    # fraction of the standard error (measured: 0.00, 0.03 and 0.00 of it).  The decaying run
    # reads the CEA's decay rate: test_decaying_run_has_the_cea_rate_and_frequency
    c1 = 2 * 0.002 * math.sqrt(FIG7.k1 * FIG7.m_p)
    cases = [
        (
            FIG7.replace(k1=1e5, v0=0.5),
            s.Stribeck(0.6, 0.3, 2.0),
            s.SolverOptions(t_end=1.0, output_rate=5000, regularization="switch"),
            {"dx1": 0.3},
        ),
        (FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.5, output_rate=50000, regularization="switch"), {"x2": 1.54e-5}),
        (
            FIG7.replace(c1=c1),
            s.Coulomb(0.4),
            s.SolverOptions(t_end=1.0, output_rate=20000, rtol=1e-9),
            {"x1": 1e-7, "x2": 1e-7},
        ),
    ]
    for p, law, o, init in cases:
        r = s.simulate(p, law, o, initial=init)
        new, old = s.lyapunov_exponent(r, n_directions=1), _separate_trajectories(r)  # one direction, the same
        assert new.status == old.status == "ok" and new.n_renorm == old.n_renorm
        assert abs(new.exponent - old.exponent) < 0.1 * old.stderr
        assert new.stderr == pytest.approx(old.stderr, rel=0.05)
        np.testing.assert_array_equal(new.t, old.t)


def test_pair_on_the_chaotic_run_agrees_with_separate_trajectories_within_their_spread():
    # Fig. 8, 92 um: chaotic.  The pair's reference, integrated at rtol 1e-8, is after ~60 ms
    # (ln 1e8 / 300 1/s) another realisation of the attractor than the separate trajectories'
    # at 1e-10, so the exponents over the last 0.25 s differ by the spread of that finite-time
    # estimate, not by rounding: the separate trajectories alone read 313 +- 48, 441 +- 40 and
    # 369 +- 35 1/s at rtol 1e-10, 3e-11 and 1e-11; the pair reads 382 +- 45 (1.4 of the
    # standard error above the first)
    r = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.5, output_rate=50000), initial={"x2": 9.2e-5})
    new, old = s.lyapunov_exponent(r, n_directions=1), _separate_trajectories(r)
    assert new.status == old.status == "ok"
    assert new.exponent > 5 * new.stderr and old.exponent > 5 * old.stderr
    assert abs(new.exponent - old.exponent) < 2 * math.hypot(new.stderr, old.stderr)


def test_pair_failures_name_the_trajectory():
    # a separating run, one event allowed per renormalisation interval of 5 ms (several cycles)
    r = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.04, output_rate=50000), initial={"x2": 3e-5})
    assert np.sum(r.events.kind == "separation") > 4
    ly = s.lyapunov_exponent(
        dataclasses.replace(r, options=dataclasses.replace(r.options, max_events=1)), t_renorm=0.005
    )
    assert ly.status == "too_many_events" and "trajectory in [" in ly.message and math.isnan(ly.exponent)
    assert ly.n_renorm < 4 and len(ly.log_stretch) == len(ly.t)
    assert s.lyapunov_exponent(r, t_start=float(r.t[-1])).status == "too_short"  # an empty window


def test_the_fast_length_is_the_largest_5_smooth_number_not_above_n():
    from squeal.diagnostics.spectra import fast_length

    def smooth(m):
        for q in (2, 3, 5):
            while m % q == 0:
                m //= q
        return m == 1

    for n in (4, 7, 100, 359, 1250, 2879, 12501, 65537):
        f = fast_length(n)
        assert f <= n and smooth(f) and not any(smooth(m) for m in range(f + 1, n + 1)), n


def test_the_0_1_test_autocorrelation_has_no_wrap_around():
    """chaos_01 takes sum_k Re(conj(z_k) z_{k+n}) for n <= n_cut from one FFT of a fast length
    >= N + n_cut + 1: K equals the one from the direct sums to 1e-10 (an FFT two points too
    short wraps the largest lags around and moves this K by 7e-6)."""
    import math

    rng = np.random.default_rng(3)
    x = np.cumsum(rng.standard_normal(600)) * 0.1 + np.sin(0.9 * np.arange(600))
    # 7 frequencies: one short batch; 23: two full batches of CHAOS_ROWS and a short one that
    # reuses the FFT buffer (its padding must be zero again)
    for n_c, seed in ((7, 5), (23, 2)):
        K = s.chaos_01(x, n_c=n_c, seed=seed)
        # the same estimator, every sum written out
        y = (x - x.mean()) / x.std()
        N, n_cut = len(y), len(y) // 10
        c = np.random.default_rng(seed).uniform(math.pi / 5, 4 * math.pi / 5, n_c)
        Ks = []
        for ci in c:
            z = np.cumsum(y * np.exp(1j * ci * np.arange(1, N + 1)))
            n = np.arange(1, n_cut + 1)
            M = np.array([np.mean(np.abs(z[k:] - z[:-k]) ** 2) for k in n])
            Ks.append(np.corrcoef(n, M)[0, 1])
        assert K == pytest.approx(float(np.median(Ks)), abs=1e-10), n_c


def test_spectra_of_several_signals_are_each_signals_spectrum_bit_for_bit():
    """diagnose takes its nine spectra from one FFT call (`spectra`): each must be the
    spectrum of its signal alone, computed as `spectrum` did it before, bit for bit (the
    rows' tables depend on it), on strided columns like the solver's."""
    from squeal.diagnostics.spectra import _hann, fast_length, spectra

    rng = np.random.default_rng(4)
    y = rng.standard_normal((12501, 5)) + np.sin(0.3 * np.arange(12501))[:, None]
    got = spectra([y[:, j] for j in range(5)], 50000.0)
    for j, sp in enumerate(got):
        x = y[:, j][12501 - fast_length(12501) :]
        w, w_sum = _hann(len(x))
        amp = 2.0 * np.abs(np.fft.rfft((x - x.mean()) * w)) / w_sum
        amp[0] /= 2.0
        assert np.array_equal(sp.amplitude, amp) and np.array_equal(
            sp.frequency_hz, np.fft.rfftfreq(len(x), 1 / 50000.0)
        )
        assert np.array_equal(s.spectrum(y[:, j], 50000.0).amplitude, amp)
