"""The default output rate keeps what the diagnostics read: the spectra's peaks (the table's
frequency columns) at the default rate are those at 50 kHz, the former default; the same
comparison at a rate too low for the model's modes (their aliases move the peaks) fails."""

import pytest

import squeal as s

FIG8 = s.preset("paper-fig8")["params"]


def peaks(x2: float, rate: float) -> dict[str, float]:
    r = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.5, output_rate=rate), initial={"x2": x2})
    d = s.diagnose(r, lyapunov=False)
    return {**d.dof_frequency_hz, "dominant": d.dominant_frequency_hz}


def largest_shift(x2: float, rate: float) -> float:
    """The largest change of a peak frequency [Hz] against 50 kHz."""
    a, b = peaks(x2, 50_000.0), peaks(x2, rate)
    return max(abs(a[k] - b[k]) for k in a)


# no separation, separating every few cycles, separating every cycle (chaotic 0-1 test)
@pytest.mark.parametrize("x2", [7.7e-6, 3.08e-5, 1.23e-4])
def test_default_rate_keeps_the_peaks_of_50_khz(x2):
    rate = s.SolverOptions().output_rate
    assert rate < 50_000.0
    # the bins are 4 Hz (0.25-s window) at both rates: the refined peaks agree to a tenth of one
    assert largest_shift(x2, rate) < 0.4


def test_the_tolerance_fails_at_a_rate_that_aliases_the_modes():
    # the paper-fig8 modes at 3.25 and 3.9 kHz are above the 3-kHz Nyquist frequency of 6 kHz:
    # theta's peak shows at 6000 - 3900 Hz
    assert largest_shift(7.7e-6, 6_000.0) > 100.0
