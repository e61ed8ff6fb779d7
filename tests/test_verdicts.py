"""The motion verdicts against known answers: the 0-1 test of a flow read as a map, the rule
that combines it with the Lyapunov exponent, the error of the exponent across realisations,
and `growing` only while the envelope rises."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import squeal as s
from squeal.diagnostics.lyapunov import Lyapunov
from squeal.diagnostics.motion import bounded_motion, still_rising

FIG8 = s.preset("paper-fig8")["params"]
T = np.arange(400000) / 10000.0  # 40 s at 10 kHz: 400 periods of 10 Hz


def _fig8(x2, t_end):
    return s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=t_end, output_rate=50000), initial={"x2": x2})


# ---------------------------------------------------------------------------------------
# the 0-1 test of a sampled flow, one value per oscillation
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "a, ratio",
    [(0.3, math.sqrt(2)), (0.7, math.sqrt(2)), (0.7, 1.225), (0.9, (1 + math.sqrt(5)) / 2), (1.3, math.sqrt(2))],
)
def test_two_incommensurate_tones_read_regular_on_the_flow_map(a, ratio):
    """Two tones: where their slopes are nearly equal the number of maxima per cycle varies
    and the maxima alone read chaotic (0.7 at sqrt 2: 0.97); the time-tau map catches it."""
    x = np.sin(2 * np.pi * 10 * T) + a * np.sin(2 * np.pi * 10 * ratio * T + 1.0)
    assert abs(s.chaos_01_flow(x)) < 0.05


def test_the_maxima_alone_read_the_two_tones_as_chaos():
    """The fault the time-tau map guards against: K of the maxima only."""
    x = np.sin(2 * np.pi * 10 * T) + 0.7 * np.sin(2 * np.pi * 10 * math.sqrt(2) * T + 1.0)
    assert s.chaos_01(s.poincare_maxima(x)[1]) > 0.9


def test_a_periodic_signal_and_the_logistic_map_on_the_flow_map():
    assert abs(s.chaos_01_flow(np.sin(2 * np.pi * 10 * T) + 0.5 * np.sin(2 * np.pi * 30 * T))) < 0.05
    x, out = 0.3, []
    for r in (3.97, 3.55):
        seq = np.empty(6000)
        for i in range(len(seq)):
            x = r * x * (1 - x)
            seq[i] = x
        out.append(s.chaos_01_flow(seq[1000:]))
    assert out[0] > 0.95 and abs(out[1]) < 0.05  # chaotic; period 8
    assert math.isnan(s.chaos_01_flow(np.sin(np.arange(2000) / 20.0)))  # 16 oscillations: too few


@pytest.mark.slow
def test_lorenz_reads_chaotic_on_the_flow_map_without_a_step():
    def lorenz(t, u):
        return [10 * (u[1] - u[0]), u[0] * (28 - u[2]) - u[1], u[0] * u[1] - 8 / 3 * u[2]]

    t = np.arange(2000, 30000) * 0.01  # ~75 samples a lobe oscillation: oversampled
    z = solve_ivp(lorenz, (0.0, t[-1]), [1.0, 1.0, 1.0], t_eval=t, method="DOP853", rtol=1e-9, atol=1e-9).y[2]
    assert s.chaos_01(z) < 0.3 and s.chaos_01_flow(z) > 0.95


@pytest.mark.slow
def test_the_chaotic_fig8_run_keeps_its_class_at_every_length():
    """Fig. 8 set, 123 um: chaotic over windows of 0.25, 0.5 and 1 s.  The old K, from a step
    set by the tallest spectral peak, depends on the step (measured 0.17 at 6, 0.80 at 16):
    here it must vary by more than 0.3 over steps 6-16 while chaos_01_flow stays above 0.95."""
    for t_end in (0.5, 1.0, 2.0):
        d = s.diagnose(_fig8(1.23e-4, t_end))
        assert d.motion == "chaotic" and d.chaos_01 > 0.95, (t_end, d.motion, d.chaos_01)
    r = _fig8(1.23e-4, 0.5)
    d_r = r["d_r"][int(0.5 * (len(r.t) - 1)) :]
    k = [s.chaos_01(d_r[::step]) for step in (6, 8, 10, 12, 16)]
    assert max(k) - min(k) > 0.3


def test_the_92um_run_of_the_stop_test_is_chaotic_on_the_flow_map():
    d = s.diagnose(_fig8(9.2e-5, 0.5))
    assert d.motion == "chaotic" and d.chaos_01 > 0.95


# ---------------------------------------------------------------------------------------
# the rule: chaotic, quasi-periodic or undetermined
# ---------------------------------------------------------------------------------------
def _ly(exponent, stderr, status="ok"):
    return Lyapunov(exponent, stderr, status)


@pytest.mark.parametrize(
    "ly, K, motion",
    [
        (_ly(400, 40), 0.99, "chaotic"),  # resolved, K agrees
        (_ly(400, 40), 0.05, "undetermined"),  # resolved, K says regular
        (_ly(400, 40), 0.5, "undetermined"),  # K neither
        (_ly(400, 200), 0.99, "undetermined"),  # 2 standard errors: not resolved, K says chaos
        (_ly(15, 1), 0.99, "undetermined"),  # 3.75 e-foldings over 0.25 s: not resolved
        (_ly(3, 2.5), 0.0, "quasi-periodic"),  # consistent with 0, K regular
        (_ly(15, 1), 0.0, "quasi-periodic"),  # beyond 3 errors but under 5 e-foldings: a bounded stretch
        (Lyapunov(), 0.0, "quasi-periodic"),  # not measured: K alone says regular
        (Lyapunov(), 0.99, "undetermined"),  # not measured: K alone cannot say chaos
        (_ly(math.nan, math.nan, "max_steps"), 0.0, "undetermined"),  # asked for, failed
        (_ly(5, math.nan, "too_short"), 0.0, "undetermined"),  # no error: too short to tell
        (_ly(3, 2.5), math.nan, "undetermined"),  # too few oscillations for K
    ],
)
def test_bounded_motion_rule(ly, K, motion):
    assert bounded_motion(ly, K, 0.25) == motion


def test_undetermined_is_a_listed_class():
    assert "undetermined" in s.MOTIONS
    from pipeline.report import figures, views

    assert set(figures.MOTION_COLORS) == set(s.MOTIONS)
    assert "motion:undetermined" in views.TRANSIENT_OUTCOMES


# ---------------------------------------------------------------------------------------
# the error of the exponent holds across realisations
# ---------------------------------------------------------------------------------------
def test_the_lyapunov_error_covers_the_spread_of_realisations():
    """Fig. 8 set, 123 um, 0.5 s.  Fault: one perturbation direction with its sub-window error
    (n_directions = 1), whose realisations (8 directions) spread by twice that error
    (measured 104 against 51 1/s); four directions with the combined error: 47 against 50."""
    r = _fig8(1.23e-4, 0.5)

    def spread_over_error(n_directions, n):
        ly = [s.lyapunov_exponent(r, n_directions=n_directions, seed=k) for k in range(n)]
        assert all(x.ok and len(x.realisations) == n_directions for x in ly)
        e = np.array([x.exponent for x in ly])
        return np.std(e, ddof=1) / math.sqrt(np.mean([x.stderr**2 for x in ly]))

    assert spread_over_error(1, 8) > 1.5
    assert spread_over_error(s.diagnostics.lyapunov.LYAPUNOV_DIRECTIONS, 4) < 1.25


def test_regular_run_realisations_agree():
    # Fig. 8 set, 31 um: separating but regular; every direction follows the same trajectory
    ly = s.lyapunov_exponent(_fig8(3.08e-5, 0.5))
    assert ly.ok and np.ptp(ly.realisations) < ly.stderr
    assert abs(ly.exponent) * 0.25 < s.CHAOS_EFOLDS


# ---------------------------------------------------------------------------------------
# growing: the envelope still rises at the end
# ---------------------------------------------------------------------------------------
def test_still_rising_on_envelopes():
    tb = np.linspace(0, 1, 40)
    assert still_rising(1e-6 * np.exp(10 * tb))
    saturated = np.minimum(1e-6 * np.exp(20 * tb), 1e-6 * math.exp(16))  # reaches its cycle at 0.8
    assert not still_rising(saturated)


def test_a_run_that_reached_its_orbit_is_not_growing():
    """Fig. 14b, v0 = 8, 1 s: grows from 1 um and reaches the stick-slip orbit (18.2 mm) late
    in the window: more than doubled over the second half, but no longer rising."""
    p = s.preset("paper-fig7")["params"].replace(k1=1e5, v0=8.0)
    r = s.simulate(
        p,
        s.Stribeck(0.6, 0.3, 0.1),
        s.SolverOptions(t_end=1.0, output_rate=20000, regularization="switch"),
        initial={"x1": 1e-6},
    )
    d = s.diagnose(r, lyapunov=False)
    assert d.peak["x1"] > 0.018 and d.motion != "growing"
    # it did grow: the old rule (the envelope's last tenth more than twice its mid-run value)
    # called it growing
    from squeal.transient.signals import envelope, state_scale

    env = envelope(r.t, np.sqrt(np.sum(((r.y[:, :4] - r.x_eq) / state_scale(r)[:4]) ** 2, axis=1)))[1]
    m = len(env) // 10
    assert env[-m:].max() > 2 * env[len(env) // 2 - m : len(env) // 2 + 1].max() and d.growth_rate > 0
