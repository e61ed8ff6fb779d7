"""Diagnostics of a transient: spectra, Lyapunov exponent, 0-1 test for chaos, Poincare section,
motion class."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from numba import njit

from . import _core
from ._compile import held_interrupts
from ._transient import TransientResult

DOFS = ("x1", "x2", "x3", "theta")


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
        x = x[m - n:]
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


# ---------------------------------------------------------------------------------------
# Largest Lyapunov exponent (Benettin: two nearby trajectories, periodic renormalisation)
# ---------------------------------------------------------------------------------------
# every value `diagnose` gives `motion`, in the order figures and tables list them
MOTIONS = ("equilibrium", "periodic", "quasi-periodic", "chaotic", "growing", "diverged", "failed")
LYAPUNOV_BLOCKS = 8  # independent sub-windows for the standard error
# tolerances of the re-integration, at most (the defaults of a run).  The pair shares one
# step sequence (`_core.benettin_pair`), so the integration error of the difference of two
# trajectories ~1e-11 m apart is that of the linearised flow, relative to the difference, not
# rtol |y|: at rtol 1e-8 the linear runs of the Fig. 11 set read 0.0 +- 0.3 1/s.  (Integrated
# separately, each with its own steps, the two needed rtol 1e-10: at 1e-8 those runs drifted
# by 0.5-1.5 1/s.)
LYAPUNOV_RTOL, LYAPUNOV_ATOL = 1e-8, 1e-12


@dataclass(frozen=True)
class Lyapunov:
    """Largest Lyapunov exponent with its standard error, or why there is none.

    status: "ok"; "off" (not asked for); "run_failed" (the run itself did not finish);
    "too_short" (fewer than 2 renormalisations per sub-window: no error estimate);
    "degenerate" (the separation became zero or non-finite); or the solver status of a
    failed re-integration ("max_steps", "step_underflow", "diverged", "too_many_events")."""
    exponent: float = math.nan  # 1/time
    stderr: float = math.nan  # 1/time
    status: str = "off"
    message: str = ""
    t: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)  # renormalisation times
    log_stretch: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)  # cumulative log(d/d0)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def n_renorm(self) -> int:
        """Renormalisations done (read off `t`, which starts at t0)."""
        return max(len(self.t) - 1, 0)


def slope_with_stderr(t: np.ndarray, s: np.ndarray, n_blocks: int = LYAPUNOV_BLOCKS) -> tuple[float, float]:
    """Least-squares slope of s(t) over all points, and its standard error from the spread of
    the slopes of `n_blocks` contiguous sub-windows (std / sqrt(n_blocks)).

    The intercept is free, so a one-off jump (the separation turning into the most unstable
    direction at the start) does not bias the slope; the sub-windows' spread is the error of
    a slope whose residuals are correlated in time, which the formula of ordinary least
    squares would understate.  A bounded s(t) (no exponential separation) reads 0 within
    about one standard error: its slope is ~ range / T and the sub-windows' ~ range / (T / B)."""
    t, s = np.asarray(t, float), np.asarray(s, float)
    if len(t) < 3:
        return math.nan, math.nan
    slope = float(np.polyfit(t, s, 1)[0])
    if len(t) < 3 * n_blocks:
        return slope, math.nan
    blocks = np.array_split(np.arange(len(t)), n_blocks)
    b = np.array([np.polyfit(t[i], s[i], 1)[0] for i in blocks])
    return slope, float(np.std(b, ddof=1) / math.sqrt(n_blocks))


def benettin(flow: Callable[[Any, float, float], Any], vec: Callable[[Any], np.ndarray],
             with_vec: Callable[[Any, np.ndarray], Any], state0, t0: float, t1: float,
             t_renorm: float, d0: float, scale: np.ndarray) -> Lyapunov:
    """Largest Lyapunov exponent of the flow from state0 over [t0, t1].

    flow(state, ta, tb) advances a state (any object), or returns a str saying why it could
    not; vec(state) gives its coordinates and with_vec(state, v) a state of the same mode
    with coordinates v.  Distances are measured in coordinates divided by `scale`.  The
    cumulative log stretch S(t_i) = sum log(d_i / d0) at the renormalisation times is fitted
    by a line (`slope_with_stderr`): the exponent is its slope.  Never raises for a failed
    flow: the result says why."""
    scale = np.asarray(scale, float)
    ref = state0
    u = np.linspace(0.5, 1.5, len(scale))  # a fixed generic direction
    u /= np.linalg.norm(u)
    pert = with_vec(ref, vec(ref) + d0 * scale * u)
    ts, ss = [t0], [0.0]
    total, t = 0.0, t0
    while t < t1 - 1e-12 * max(1.0, abs(t1)):
        tn = min(t + t_renorm, t1)
        for which in ("reference", "perturbed"):
            new = flow(ref if which == "reference" else pert, t, tn)
            if isinstance(new, str):
                return Lyapunov(status=new, message=f"{new} on the {which} trajectory in [{t:.6g}, {tn:.6g}]",
                                t=np.array(ts), log_stretch=np.array(ss))
            if which == "reference":
                ref = new
            else:
                pert = new
        dv = (vec(pert) - vec(ref)) / scale
        d = float(np.linalg.norm(dv))
        if not (d > 0 and math.isfinite(d)):
            return Lyapunov(status="degenerate", message=f"separation {d!r} at t = {tn:.6g}",
                            t=np.array(ts), log_stretch=np.array(ss))
        total += math.log(d / d0)
        ts.append(tn)
        ss.append(total)
        pert = with_vec(ref, vec(ref) + dv * (d0 / d) * scale)
        t = tn
    ts, ss = np.array(ts), np.array(ss)
    lam, err = slope_with_stderr(ts, ss)
    if not math.isfinite(err):
        return Lyapunov(lam, err, "too_short", f"{len(ts) - 1} renormalisations: fewer than "
                        f"{3 * LYAPUNOV_BLOCKS} give no standard error", ts, ss)
    return Lyapunov(lam, err, "ok", "", ts, ss)


def state_scale(res: TransientResult) -> np.ndarray:
    """Per-coordinate scale for distances: the static contact compression for displacements
    (theta times the radius of gyration), times the highest natural circular frequency for
    velocities."""
    p = res.params
    L = float(p.l0)
    w = math.sqrt(max(p.k1, p.k2 + p.k_c, p.k3 + p.k_c) / min(p.m_p, p.m_d))
    rg = math.sqrt(p.I / p.m_p)
    pos = np.array([L, L, L, L / rg])
    return np.concatenate([pos, pos * w])


def lyapunov_exponent(res: TransientResult, t_start: float | None = None, t_renorm: float | None = None,
                      d0: float = 1e-6) -> Lyapunov:
    """Largest Lyapunov exponent of the brake model over [t_start, t_end] of a run, from the
    run's own state at t_start, with its standard error: the Benettin pair (`benettin`'s
    method: a perturbed trajectory d0 away, in scaled coordinates, renormalised every t_renorm)
    integrated in one compiled call (`_core.benettin_pair`) with the run's solver settings,
    tolerances at most LYAPUNOV_RTOL, LYAPUNOV_ATOL.  A failed re-integration is a status, not
    an exception."""
    if not res.ok:
        return Lyapunov(status="run_failed", message=f"the run ended with status {res.status}")
    o = res.options
    p, law = res.params, res.law
    if t_start is None:
        t_start = 0.5 * o.t_end
    if t_renorm is None:
        # about 10 periods of the lowest pad mode, at most 1/200 of the window (enough
        # renormalisations for the sub-window error)
        f_low = math.sqrt(min(p.k1 / p.m_p, p.k_r / p.I)) / (2 * math.pi)
        t_renorm = min(10.0 / f_low, (o.t_end - t_start) / 200)
    pa = p.as_array()
    lp = law.core_coeffs()
    reg = _core.TANH if o.regularization == "tanh" else _core.SWITCH
    blowup = 1e4 * float(p.l0)
    rtol, atol = min(float(o.rtol), LYAPUNOV_RTOL), min(float(o.atol), LYAPUNOV_ATOL)

    # the state at t_start, with its modes
    k = int(np.searchsorted(res.t, t_start))
    y_s = res.y[k].copy()
    t_start = float(res.t[k])
    t_end = float(res.t[-1])
    ts = [t_start]  # the renormalisation times
    t = t_start
    while t < t_end - 1e-12 * max(1.0, abs(t_end)):
        t = min(t + t_renorm, t_end)
        ts.append(t)
    ts = np.array(ts)
    scale = state_scale(res)
    u = np.linspace(0.5, 1.5, len(scale))  # a fixed generic direction
    u /= np.linalg.norm(u)
    if len(ts) < 2:  # nothing to integrate
        return Lyapunov(math.nan, math.nan, "too_short", "0 renormalisations: the window is empty", ts, np.zeros(1))
    # a segment is short: 1e5 events in one are chattering
    with held_interrupts():
        r = _core.benettin_pair(y_s, int(res.contact[k]), int(res.fstate[k]), ts,
                                _core.Model(pa, law.law_id, lp, reg, float(o.epsilon)),
                                _core.Control(rtol, atol, -1.0, int(o.max_steps), min(int(o.max_events), 100_000), blowup),
                                scale, float(d0), u)
    ss = np.concatenate([[0.0], np.cumsum(r.log_stretch)])
    done = ts[:r.n + 1]
    if r.status == _core.DEGENERATE:
        return Lyapunov(status="degenerate", message=f"separation {r.separation!r} at t = {ts[r.n + 1]:.6g}",
                        t=done, log_stretch=ss)
    if r.status != _core.OK:
        name = _core.STATUS_NAMES[r.status]
        which = ("reference trajectory", "perturbed trajectory", "reference and perturbed trajectories")[r.which]
        return Lyapunov(status=name, message=f"{name} on the {which} in [{ts[r.n]:.6g}, {ts[r.n + 1]:.6g}]",
                        t=done, log_stretch=ss)
    lam, err = slope_with_stderr(ts, ss)
    if not math.isfinite(err):
        return Lyapunov(lam, err, "too_short", f"{len(ts) - 1} renormalisations: fewer than "
                        f"{3 * LYAPUNOV_BLOCKS} give no standard error", ts, ss)
    return Lyapunov(lam, err, "ok", "", ts, ss)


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
    j = np.arange(1, N + 1)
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
        cc = c[r0:r0 + CHAOS_ROWS]
        z = buf[:len(cc)]
        _translation(x, cc, head[r0:r0 + CHAOS_ROWS], tail[r0:r0 + CHAOS_ROWS], z)  # p + i q, zero-padded; sums of |z|^2
        Z = _fft.fft(z, axis=1, overwrite_x=True)
        P = np.abs(Z)
        P **= 2
        Z.real = P
        Z.imag = 0.0
        r[r0:r0 + CHAOS_ROWS] = _fft.ifft(Z, axis=1, overwrite_x=True)[:, 1:n_cut + 1].real
    n = np.arange(1, n_cut + 1)
    # M(n) = (1/(N-n)) sum_{k=0}^{N-n-1} |z_{k+n} - z_k|^2
    # (ca[:, N] - ca[:, n]) + ca[:, N - n] - 2 r, as ca itself would give it
    M = ((tail[:, n_cut][:, None] - head[:, n]) + tail[:, n_cut - n] - 2 * r) / (N - n)[None, :]
    dn = n - n.mean()
    dM = M - M.mean(axis=1, keepdims=True)
    den = np.sqrt(np.sum(dn**2) * np.sum(dM**2, axis=1))
    K = np.where(den > 0, dM @ dn / np.where(den > 0, den, 1.0), 0.0)
    return float(np.median(K))


def subsample_step(fs: float, f_dominant: float, samples_per_period: float = 4.0) -> int:
    """Every how many samples (rate fs) to keep so that a signal of dominant frequency
    f_dominant has about `samples_per_period` samples per period (at least 1)."""
    if not (math.isfinite(f_dominant) and f_dominant > 0):
        return 1
    return max(1, int(round(fs / (samples_per_period * f_dominant))))


# ---------------------------------------------------------------------------------------
# Poincare section, envelope, classification
# ---------------------------------------------------------------------------------------
def poincare_maxima(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local maxima of a sampled signal (the section dx/dt = 0, x'' < 0), refined by a
    parabola through the three samples around each: (fractional sample index, value)."""
    x = np.asarray(x, float)
    i = np.nonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]))[0] + 1
    a, b, c = x[i - 1], x[i], x[i + 1]
    den = a - 2 * b + c
    d = np.where(den != 0, 0.5 * (a - c) / np.where(den != 0, den, 1.0), 0.0)
    return i + d, b - 0.25 * (a - c) * d


def distinct_levels(v: np.ndarray, width: float) -> int:
    """Number of occupied bins of the given width among the values v: 1-2 for a limit
    cycle's maxima, about 2k for period k, many for quasi-periodic or chaotic motion."""
    if len(v) == 0 or not width > 0:
        return 0
    return int(len(np.unique(np.floor(np.asarray(v) / width))))


def envelope(t: np.ndarray, x: np.ndarray, n_blocks: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Block maxima of |x| (times at block centres)."""
    n = len(x) // n_blocks
    if n < 1:
        return t, np.abs(x)
    xb = np.abs(x[: n * n_blocks]).reshape(n_blocks, n)
    tb = t[: n * n_blocks].reshape(n_blocks, n).mean(axis=1)
    return tb, xb.max(axis=1)


def growth_rate(t: np.ndarray, env: np.ndarray) -> float:
    """Least-squares slope of log(envelope) [1/s], comparable to the CEA real part: over the
    growth phase (until the envelope first reaches half its maximum) when the motion grows,
    else over the whole decay down to 1e-6 of its start."""
    env = np.asarray(env, float)
    if len(env) < 3 or not np.any(env > 0):
        return math.nan
    k = int(np.argmax(env))
    if k >= 2:  # growing first
        stop = int(np.argmax(env >= 0.5 * env[k])) + 1
        sel = np.arange(len(env)) < max(stop, 3)
    else:
        sel = np.ones(len(env), bool)
    sel &= env > 1e-6 * env.max()
    if sel.sum() < 3:
        return math.nan
    return float(np.polyfit(t[sel], np.log(env[sel]), 1)[0])


MASSES = ("m_p", "m_p", "m_d", "I")  # the inertia of each DOF
STICK_MARGIN = 0.01  # tanh model: stuck while |F_f| < (1 - margin) mu(|v_r|) F_c
CHAOS_K = 0.8  # 0-1 test: K above this reads chaotic
CHAOS_SIGMAS = 3.0  # Lyapunov exponent: positive by more than this many standard errors
CHAOS_EFOLDS = 5.0  # ... and by more than this many e-foldings of the separation over the window
SAMPLES_PER_PERIOD = 3.0  # 0-1 test: subsampling of the response


def kinetic_energy_spectrum(res: TransientResult, i0: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Kinetic-energy spectrum of the samples from i0 on: sum over the DOFs of
    0.5 m_j |V_j(f)|^2, V_j the amplitude spectrum of the DOF's velocity and m_j its mass (m_p
    for x1 and x2, m_d for x3, I for theta).  (frequency [Hz], energy [J] per bin): a DOF
    counts by the kinetic energy it carries, so one that barely moves does not decide the
    dominant frequency."""
    return _energy(res, spectra([res.y[i0:, 4 + j] for j in range(len(MASSES))], res.options.output_rate))


def _energy(res: TransientResult, velocity_spectra: list[Spectrum]) -> tuple[np.ndarray, np.ndarray]:
    p = res.params
    e = 0.0
    f = np.zeros(0)
    for sp, m in zip(velocity_spectra, MASSES):
        f = sp.frequency_hz
        e = e + 0.5 * float(getattr(p, m)) * sp.amplitude**2
    return f, np.asarray(e, float)


def stuck(res: TransientResult, margin: float = STICK_MARGIN, start: int = 0) -> np.ndarray:
    """Per sample: in contact and stuck.  Exact model: the friction state is stick.  tanh
    model (no true stick: the contact creeps at the |v_r| that makes tanh(eps v_r) carry the
    needed force): the friction force is below its sliding limit, |F_f| < (1 - margin)
    mu(|v_r|) F_c, i.e. |tanh(eps v_r)| < 1 - margin, |v_r| < atanh(1 - margin) / eps
    (2.65 / eps for the default 1 %).  Both read the share of time the friction force is
    not fully mobilised, which is what sticking means.  From sample `start` on (stuck(res)[start:])."""
    in_contact = res.contact[start:] == 1
    if res.options.regularization == "tanh":
        return in_contact & (np.abs(np.tanh(res.options.epsilon * res["v_r"][start:])) < 1.0 - margin)
    return in_contact & (res.fstate[start:] == 0)


@dataclass(frozen=True)
class Diagnostics:
    window: tuple[float, float]
    spectra: dict[str, Spectrum] = field(repr=False)
    dominant_frequency_hz: float  # peak of the kinetic-energy spectrum
    dof_frequency_hz: dict[str, float]  # peak of each DOF's displacement spectrum
    lyapunov: Lyapunov
    chaos_01: float  # K of the 0-1 test
    motion: str
    n_separations: int
    separation_fraction: float
    stick_fraction: float
    rms: dict[str, float]
    peak: dict[str, float]
    growth_rate: float
    amplitude_ratio: float  # deviation amplitude at the end / at the start

    @property
    def lyapunov_max(self) -> float:
        return self.lyapunov.exponent

    @property
    def lyapunov_stderr(self) -> float:
        return self.lyapunov.stderr


def diagnose(res: TransientResult, transient_fraction: float = 0.5, lyapunov: bool = True,
             periodic_levels: int = 8) -> Diagnostics:
    """Post-transient statistics and motion class over the analysis window, the last
    (1 - transient_fraction) of the run.

    motion, in this order:
    - "equilibrium": the deviation amplitude at the end is below 1e-3 of that at the start,
      or below 1e-9 (scaled norm);
    - "growing": the end amplitude is more than twice the mid-run one and the envelope
      grows;
    - "chaotic": both indicators agree.  The largest Lyapunov exponent is positive by more
      than CHAOS_SIGMAS standard errors and by more than CHAOS_EFOLDS / window (at least an
      e^5-fold growth of the separation over the window: a smaller exponent is not resolved
      by it, whatever its error says), and the 0-1 test of the contact gap d_r, subsampled
      to SAMPLES_PER_PERIOD samples per period of its dominant frequency, gives K > CHAOS_K.
      Without a Lyapunov estimate (off or failed) a run is never chaotic;
    - "periodic": the maxima of the most moving DOF fall in at most `periodic_levels` bins of
      1 % of its amplitude;
    - "quasi-periodic": otherwise (bounded, not periodic, not chaotic by both indicators).
    A run that did not finish is "diverged" or "failed".
    The stick fraction is defined by `stuck`."""
    t = res.t
    n = len(t)
    n_sep = int(np.sum(res.events.kind == "separation"))
    if not res.ok or n < 8:
        nan = math.nan
        return Diagnostics((nan, nan), {}, nan, {}, Lyapunov(status="run_failed", message=res.message), nan,
                           "diverged" if res.status == "diverged" else "failed", n_sep, nan, nan, {}, {}, nan, nan)
    i0 = int(transient_fraction * (n - 1))
    tw = t[i0:]
    fs = res.options.output_rate
    dev = res.y[:, :4] - res.x_eq[None, :]
    d_r = res["d_r"][i0:]
    # the nine spectra of the window (displacements, velocities, d_r) in one FFT call
    sp = spectra([*(dev[i0:, j] for j in range(len(DOFS))), *(res.y[i0:, 4 + j] for j in range(len(MASSES))), d_r], fs)
    spectra_ = dict(zip(DOFS, sp[:len(DOFS)]))
    dof_f = {d: s.dominant() for d, s in spectra_.items()}
    f_ke, e_ke = _energy(res, sp[len(DOFS):len(DOFS) + len(MASSES)])
    f_dom = dominant_frequency(f_ke, np.sqrt(e_ke))
    rms = {d: float(np.sqrt(np.mean(dev[i0:, j] ** 2))) for j, d in enumerate(DOFS)}
    peak = {d: float(np.max(np.abs(dev[i0:, j]))) for j, d in enumerate(DOFS)}
    contact = res.contact[i0:]
    sep_frac = float(np.mean(contact == 0))
    stick_frac = float(np.mean(stuck(res, start=i0)))

    sc = state_scale(res)[:4]
    norm = np.sqrt(np.sum((dev / sc) ** 2, axis=1))
    tb, env = envelope(t, norm)
    g = growth_rate(tb, env)
    m = max(len(env) // 10, 1)
    a_start = float(np.max(env[:m]))
    a_end = float(np.max(env[-m:]))
    a_mid = float(np.max(env[len(env) // 2 - m: len(env) // 2 + 1])) if len(env) > 2 * m else a_start
    ratio = a_end / a_start if a_start > 0 else math.nan

    lya = lyapunov_exponent(res, t_start=float(tw[0])) if lyapunov else Lyapunov()
    # 0-1 test on the contact gap d_r, the coordinate of the contact nonlinearity, subsampled
    # to SAMPLES_PER_PERIOD samples per period of its own dominant frequency
    K = chaos_01(d_r[::subsample_step(fs, sp[-1].dominant(), SAMPLES_PER_PERIOD)])
    # Poincare section of the DOF with the largest normalised motion
    j = int(np.argmax([rms[d] / sc[k] for k, d in enumerate(DOFS)]))
    xj = dev[i0:, j]
    _, vmax = poincare_maxima(xj)
    levels = distinct_levels(vmax, 0.01 * float(np.max(np.abs(xj)))) if len(vmax) else 0

    if a_end <= 1e-3 * a_start or a_end < 1e-9:
        motion = "equilibrium"
    elif a_end > 2.0 * a_mid and g > 0:
        motion = "growing"
    elif (lya.ok and lya.exponent > CHAOS_SIGMAS * lya.stderr and lya.exponent * (tw[-1] - tw[0]) > CHAOS_EFOLDS
          and K > CHAOS_K):
        motion = "chaotic"
    elif 0 < levels <= periodic_levels:
        motion = "periodic"
    else:
        motion = "quasi-periodic"
    return Diagnostics((float(tw[0]), float(tw[-1])), spectra_, f_dom, dof_f, lya, K, motion,
                       n_sep, sep_frac, stick_frac, rms, peak, g, ratio)
