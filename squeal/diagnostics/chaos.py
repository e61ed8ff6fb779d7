"""The 0-1 test for chaos (Gottwald and Melbourne), correlation method."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---------------------------------------------------------------------------------------
# 0-1 test for chaos (Gottwald and Melbourne), correlation method
# ---------------------------------------------------------------------------------------
CHAOS_ROWS = 10  # frequencies c of the 0-1 test per batch of FFTs


@njit(cache=True)
def _translation(x, c, head, tail, z):
    """z[i, n] = sum_{j <= n} x_j exp(i c_i j) (j from 1) for n < N, z[i, n] = 0 beyond (the
    zero padding of the autocorrelation's FFT, written here instead of copied by the FFT), and
    of ca[i, n + 1] = sum_{k <= n} |z[i, k]|^2 (ca[i, 0] = 0) the parts M(n) reads for
    n <= n_cut: head[i, k] = ca[i, k] for k <= n_cut and tail[i, k] = ca[i, N - n_cut + k]
    (n_cut = head.shape[1] - 1).  One pass per frequency, exp(i c j) by its recurrence renewed
    exactly every 256 samples (the rounding of the recurrence stays ~1e-14), instead of
    n_c x N complex exponentials and three cumulative sums in numpy."""
    n_c, N = len(c), len(x)
    n_cut = head.shape[1] - 1
    t0 = N - n_cut
    for i in range(n_c):
        step = complex(math.cos(c[i]), math.sin(c[i]))
        acc = 0j
        cum = 0.0
        head[i, 0] = 0.0
        if t0 == 0:
            tail[i, 0] = 0.0
        e = step
        for j in range(N):
            if j % 256 == 0:
                a = c[i] * (j + 1)
                e = complex(math.cos(a), math.sin(a))
            acc += x[j] * e
            z[i, j] = acc
            cum += acc.real * acc.real + acc.imag * acc.imag
            if j + 1 <= n_cut:
                head[i, j + 1] = cum
            if j + 1 >= t0:
                tail[i, j + 1 - t0] = cum
            e *= step
        for j in range(N, z.shape[1]):
            z[i, j] = 0j


def _next_fast(n: int) -> int:
    from scipy.fft import next_fast_len

    return next_fast_len(n)


def chaos_01(x: np.ndarray, *, n_c: int = 100, seed: int = 0, n_cut: int | None = None) -> float:
    """K of the 0-1 test for chaos of the sampled observable x: near 1 for chaotic, near 0
    for regular (periodic or quasi-periodic) dynamics.

    Correlation method (Gottwald and Melbourne, SIAM J. Appl. Dyn. Syst. 8, 2009): for each
    of `n_c` frequencies c drawn uniformly from (pi/5, 4pi/5) (away from the resonances at 0
    and pi), the translation variables p_c(n) + i q_c(n) = sum_{j<=n} x_j exp(i j c) and their
    mean-square displacement M_c(n) for n = 1 .. n_cut (N / 10) are formed; K_c is the
    correlation coefficient of M_c(n) with n (M_c grows linearly when the dynamics is chaotic
    and stays bounded when it is regular); K is the median over c, which discards the few c
    that resonate with a frequency of a regular signal.  The mean of x is removed first, so
    the oscillatory term (E x)^2 (1 - cos nc) / (1 - cos c) of the paper vanishes.  Pure
    numpy, vectorised over c; the sums over j come from cumulative sums and one FFT, so the
    cost is O(n_c N log N).  The draws of c come from `seed`: the same x gives the same K.

    x must be sampled as a map, not as an oversampled flow: if a continuous signal has
    many samples per period, consecutive samples are nearly equal, the translation variables
    move smoothly and a chaotic flow reads regular.  Subsample it first to a few samples per
    period of its dominant frequency (the practice Gottwald and Melbourne recommend for
    flows; `subsample_step`)."""
    from scipy import fft as _fft  # imported by _next_fast anyway; not at import (0.3 s)

    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    N = len(x)
    if N < 100 or not np.std(x) > 0:
        return math.nan
    x = (x - x.mean()) / x.std()
    if n_cut is None:
        n_cut = N // 10
    if not 0 < n_cut < N:
        raise ValueError(f"chaos_01: n_cut must be between 1 and N - 1 = {N - 1}, got {n_cut}")
    c = np.random.default_rng(seed).uniform(math.pi / 5, 4 * math.pi / 5, n_c)
    # the lags up to n_cut of the autocorrelation need an FFT of at least N + n_cut points
    # (no wrap-around reaches them); a 5-smooth length is as fast as a power of two
    L = _next_fast(N + n_cut + 1)
    # the cumulative sums of |z|^2 from 0 (ca, N + 1 per frequency) at the lags M(n) reads:
    # ca[:, :n_cut + 1] and ca[:, N - n_cut:]
    head = np.empty((n_c, n_cut + 1))
    tail = np.empty((n_c, n_cut + 1))
    r = np.empty((n_c, n_cut))  # sum_k Re(conj(z_k) z_{k+n}), n = 1 .. n_cut
    # CHAOS_ROWS frequencies at a time: the FFTs' arrays stay in the cache (all 100 at once
    # are 13 MB each); every row is computed as it was all at once, bit for bit.  One buffer
    # of L points per row, transformed in place by scipy.fft (the pocketfft of numpy.fft,
    # vectorised over rows: the same values, bit for bit, in ~60 % of the time); |Z|^2 goes
    # back into it as a complex array, as numpy.fft.ifft converts a real input, so the
    # inverse is the same complex transform (scipy's own real-input path rounds otherwise)
    buf = np.empty((min(CHAOS_ROWS, n_c), L), np.complex128)
    for r0 in range(0, n_c, CHAOS_ROWS):
        cc = c[r0 : r0 + CHAOS_ROWS]
        z = buf[: len(cc)]
        _translation(
            x, cc, head[r0 : r0 + CHAOS_ROWS], tail[r0 : r0 + CHAOS_ROWS], z
        )  # p + i q, zero-padded; sums of |z|^2
        Z = _fft.fft(z, axis=1, overwrite_x=True)
        P = np.abs(Z)
        P **= 2
        Z.real = P
        Z.imag = 0.0
        r[r0 : r0 + CHAOS_ROWS] = _fft.ifft(Z, axis=1, overwrite_x=True)[:, 1 : n_cut + 1].real
    n = np.arange(1, n_cut + 1)
    # M(n) = (1/(N-n)) sum_{k=0}^{N-n-1} |z_{k+n} - z_k|^2
    # (ca[:, N] - ca[:, n]) + ca[:, N - n] - 2 r, as ca itself would give it
    M = ((tail[:, n_cut][:, None] - head[:, n]) + tail[:, n_cut - n] - 2 * r) / (N - n)[None, :]
    dn = n - n.mean()
    dM = M - M.mean(axis=1, keepdims=True)
    den = np.sqrt(np.sum(dn**2) * np.sum(dM**2, axis=1))
    K = np.where(den > 0, dM @ dn / np.where(den > 0, den, 1.0), 0.0)
    return float(np.median(K))


MIN_MAXIMA = 100  # fewer maxima than this give no K (chaos_01's own minimum)
REGULAR_K = 0.2  # K below this reads regular (CHAOS_K, in motion, above which it reads chaotic)


def chaos_01_flow(x: np.ndarray, **kw) -> float:
    """K of the 0-1 test of a sampled flow, read as a map: one value per oscillation.  NaN with
    fewer than MIN_MAXIMA oscillations.

    The map is the Poincare section of the local maxima of x (dx/dt = 0, x'' < 0,
    `poincare_maxima`).  A section whose number of maxima per cycle varies (two tones of
    nearly equal slope) is not transversal: its return map of a quasi-periodic flow is an
    interval exchange, which the test reads as chaotic (sin(t) + 0.7 sin(sqrt(2) t + 1): K
    0.97).  The time-tau map at the mean oscillation period (every round(mean spacing of the
    maxima)-th sample) is a translation on the torus of any quasi-periodic flow, regular for
    every tau, but on a chaotic flow it is correlated and reads lower (Fig. 8 set, 92 um,
    0.5 s: 0.72 against 0.99 on the maxima).  So K is that of the maxima, or that of the
    time-tau map where it says regular (< REGULAR_K) and the maxima do not.

    Either map replaces the subsampling step that the tallest spectral peak used to set: with
    two nearly equal peaks it flipped between them (Fig. 8 set, 123 um, 0.5 s: a step of 6
    samples read 0.17; K against the step had no plateau: 0.35, 0.34, 0.67, 0.80, 0.78, 0.55,
    0.88 at 8, 10, 12, 16, 20, 30, 50); the maxima read 0.98-0.99 over windows of 0.25, 0.5
    and 1 s."""
    from ..transient.signals import poincare_maxima

    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    i, v = poincare_maxima(x)
    if len(v) < MIN_MAXIMA:
        return math.nan
    k_section = chaos_01(v, **kw)
    if not k_section >= REGULAR_K:  # regular on the maxima (or NaN): the time-tau map cannot change K
        return k_section
    k_tau = chaos_01(x[:: max(1, int(round(float(np.mean(np.diff(i))))))], **kw)
    return k_tau if k_tau < REGULAR_K else k_section


def subsample_step(fs: float, f_dominant: float, samples_per_period: float = 4.0) -> int:
    """Every how many samples (rate fs) to keep so that a signal of dominant frequency
    f_dominant has about `samples_per_period` samples per period (at least 1)."""
    if not (math.isfinite(f_dominant) and f_dominant > 0):
        return 1
    return max(1, int(round(fs / (samples_per_period * f_dominant))))
