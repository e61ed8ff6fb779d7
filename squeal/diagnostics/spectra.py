"""Amplitude spectra of a run's signals (Hann window, fast lengths) and their dominant frequency."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np


# ---------------------------------------------------------------------------------------
# Spectra
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Spectrum:
    frequency_hz: np.ndarray
    amplitude: np.ndarray  # single-sided amplitude (units of the signal), Hann-corrected
    resolution_hz: float  # bin spacing fs/N
    window: str = "hann"

    def dominant(self) -> float:
        return dominant_frequency(self.frequency_hz, self.amplitude)


@functools.lru_cache(maxsize=8)
def _hann(n: int) -> tuple[np.ndarray, float]:
    """The Hann window of n points and its sum (a run's nine spectra share one length)."""
    w = np.hanning(n)
    w.flags.writeable = False
    return w, float(w.sum())


@functools.lru_cache(maxsize=64)
def fast_length(n: int) -> int:
    """The largest 2^a 3^b 5^c <= n: an FFT of that length is several times faster than one
    of a length with a large prime factor (12501 = 3^3 * 463, a 0.5-s window at 50 kHz).  It
    drops at most 6.2 % of the samples above n = 1000 (2879 -> 2700), 9.7 % below
    (359 -> 324); the window's last samples are kept."""
    best, p2 = 1, 1
    while p2 <= n:
        p3 = p2
        while p3 <= n:
            p5 = p3
            while p5 <= n:
                best = max(best, p5)
                p5 *= 5
            p3 *= 3
        p2 *= 2
    return best


def spectrum(x: np.ndarray, fs: float) -> Spectrum:
    """Amplitude spectrum of x (mean removed) with a Hann window; a pure sine of amplitude A
    at a bin frequency shows as A.  Of a window whose length is not 5-smooth only its last
    `fast_length(n)` samples are used (the bins are fs over that length)."""
    return spectra([x], fs)[0]


def spectra(xs: list, fs: float) -> list[Spectrum]:
    """`spectrum` of each of several signals of one length, with one FFT call for all: each
    windowed signal is a row of one array, so the rows' transforms are those of one signal
    at a time, bit for bit (numpy's pocketfft runs the same plan row by row), the mean and
    the window taken of each as `spectrum` takes them.  The spectra share one read-only
    frequency array."""
    xs = [np.asarray(x, float) for x in xs]
    if not xs:
        return []
    if len(xs[0]) < 4:
        return [Spectrum(np.zeros(0), np.zeros(0), math.nan) for _ in xs]
    m = len(xs[0])
    assert all(len(x) == m for x in xs), "spectra: signals of one length"
    n = fast_length(m)
    w, w_sum = _hann(n)
    win = np.empty((len(xs), n))
    for k, x in enumerate(xs):
        x = x[m - n :]
        np.multiply(x - x.mean(), w, out=win[k])
    amp = 2.0 * np.abs(np.fft.rfft(win, axis=1)) / w_sum
    amp[:, 0] /= 2.0
    f = np.fft.rfftfreq(n, 1.0 / fs)
    f.flags.writeable = False
    return [Spectrum(f, a, fs / n) for a in amp]


def dominant_frequency(f: np.ndarray, amp: np.ndarray) -> float:
    """Peak frequency refined by a parabola through the log amplitudes of the three bins
    around the peak (exact for a Gaussian-like peak, within ~1 % of a bin for Hann)."""
    if len(amp) < 3 or not np.any(amp[1:] > 0):
        return math.nan
    k = 1 + int(np.argmax(amp[1:]))
    if k >= len(amp) - 1:
        return float(f[k])
    a, b, c = np.log(amp[k - 1 : k + 2] + 1e-300)
    den = a - 2 * b + c
    d = 0.5 * (a - c) / den if den != 0 else 0.0
    return float(f[k] + d * (f[1] - f[0]))
