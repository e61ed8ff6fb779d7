"""Diagnostics of a transient: spectra, Lyapunov exponent, Poincare section, motion class."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from . import _core
from ._transient import TransientResult

DOFS = ("x1", "x2", "x3", "theta")
MOTIONS = ("equilibrium", "periodic", "quasi-periodic", "chaotic", "growing", "diverged", "failed")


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


def spectrum(x: np.ndarray, fs: float) -> Spectrum:
    """Amplitude spectrum of x (mean removed) with a Hann window; a pure sine of amplitude A
    at a bin frequency shows as A."""
    x = np.asarray(x, float)
    n = len(x)
    if n < 4:
        return Spectrum(np.zeros(0), np.zeros(0), math.nan)
    w = np.hanning(n)
    X = np.fft.rfft((x - x.mean()) * w)
    amp = 2.0 * np.abs(X) / w.sum()
    amp[0] /= 2.0
    return Spectrum(np.fft.rfftfreq(n, 1.0 / fs), amp, fs / n)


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
def benettin(flow: Callable[[Any, float, float], Any], vec: Callable[[Any], np.ndarray],
             with_vec: Callable[[Any, np.ndarray], Any], state0, t0: float, t1: float,
             t_renorm: float, d0: float, scale: np.ndarray) -> tuple[float, int]:
    """Largest Lyapunov exponent of the flow from state0 over [t0, t1].

    flow(state, ta, tb) advances a state (any object); vec(state) gives its coordinates and
    with_vec(state, v) a state of the same mode with coordinates v.  Distances are measured
    in coordinates divided by `scale`.  Returns (exponent [1/time], renormalisations)."""
    scale = np.asarray(scale, float)
    ref = state0
    u = np.linspace(0.5, 1.5, len(scale))  # a fixed generic direction
    u /= np.linalg.norm(u)
    pert = with_vec(ref, vec(ref) + d0 * scale * u)
    total, n, t = 0.0, 0, t0
    while t < t1 - 1e-12 * max(1.0, abs(t1)):
        tn = min(t + t_renorm, t1)
        ref = flow(ref, t, tn)
        pert = flow(pert, t, tn)
        dv = (vec(pert) - vec(ref)) / scale
        d = float(np.linalg.norm(dv))
        if not (d > 0 and math.isfinite(d)):
            return math.nan, n
        total += math.log(d / d0)
        n += 1
        pert = with_vec(ref, vec(ref) + dv * (d0 / d) * scale)
        t = tn
    return total / (t - t0), n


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
                      d0: float = 1e-6) -> tuple[float, int]:
    """Largest Lyapunov exponent of the brake model over [t_start, t_end] of a run, from the
    run's own state at t_start (re-integrated with the run's solver settings)."""
    o = res.options
    p, law = res.params, res.law
    if t_start is None:
        t_start = 0.5 * o.t_end
    if t_renorm is None:
        # about 10 periods of the lowest pad mode, at most 1/50 of the window
        f_low = math.sqrt(min(p.k1 / p.m_p, p.k_r / p.I)) / (2 * math.pi)
        t_renorm = min(10.0 / f_low, (o.t_end - t_start) / 50)
    pa = p.as_array()
    lp = law.core_coeffs()
    reg = _core.TANH if o.regularization == "tanh" else _core.SWITCH
    empty = np.empty(0)
    blowup = 1e4 * float(p.l0)

    # the state at t_start, with its modes
    k = int(np.searchsorted(res.t, t_start))
    y_s = res.y[k].copy()
    state0 = (y_s, int(res.contact[k]), int(res.fstate[k]), -1.0)
    t_start = float(res.t[k])

    def flow(s, ta, tb):
        y, c, f, h = s
        # a segment is short: 1e5 events are ample (the event buffer is allocated per call)
        r = _core.integrate(y, c, f, ta, tb, pa, law.law_id, lp, reg, float(o.epsilon), float(o.rtol),
                            float(o.atol), h, int(o.max_steps), empty, min(int(o.max_events), 100_000), blowup)
        if r[0] != _core.OK:
            raise FloatingPointError(_core.STATUS_NAMES[r[0]])
        return (r[2].copy(), int(r[3]), int(r[4]), float(r[5]))

    def with_vec(s, v):
        y, c, f, h = s
        v = v.copy()
        if f == 0 and reg == _core.SWITCH:  # stay on the stick manifold v_r = 0
            v[4] = p.v0 - 0.5 * p.h * v[7]
        return (v, c, f, h)

    try:
        return benettin(flow, lambda s: s[0], with_vec, state0, t_start, float(res.t[-1]), t_renorm,
                        d0, state_scale(res))
    except FloatingPointError:
        return math.nan, 0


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


@dataclass(frozen=True)
class Diagnostics:
    window: tuple[float, float]
    spectra: dict[str, Spectrum] = field(repr=False)
    dominant_frequency_hz: float
    dof_frequency_hz: dict[str, float]
    lyapunov_max: float
    n_renorm: int
    motion: str
    poincare_levels: int
    n_separations: int
    separation_fraction: float
    stick_fraction: float
    rms: dict[str, float]
    peak: dict[str, float]
    growth_rate: float
    amplitude_ratio: float  # deviation amplitude at the end / at the start


def diagnose(res: TransientResult, transient_fraction: float = 0.5, lyapunov: bool = True,
             periodic_levels: int = 8) -> Diagnostics:
    """Post-transient statistics and motion class.  The analysis window is the last
    (1 - transient_fraction) of the run.  In the tanh model a sample counts as sticking when
    |v_r| < 1/epsilon (the band where tanh(eps v_r) < 0.76, friction below its sliding value);
    in the exact model when the friction state is stick."""
    t = res.t
    n = len(t)
    n_sep = int(np.sum(res.events.kind == "separation"))
    if not res.ok or n < 8:
        nan = math.nan
        return Diagnostics((nan, nan), {}, nan, {}, nan, 0, "diverged" if res.status == "diverged" else "failed",
                           0, n_sep, nan, nan, {}, {}, nan, nan)
    i0 = int(transient_fraction * (n - 1))
    tw = t[i0:]
    fs = res.options.output_rate
    dev = res.y[:, :4] - res.x_eq[None, :]
    spectra = {d: spectrum(dev[i0:, j], fs) for j, d in enumerate(DOFS)}
    dof_f = {d: s.dominant() for d, s in spectra.items()}
    # overall dominant frequency: peak of the sum of each DOF's power spectrum normalised to
    # unit total power, i.e. the frequency most present across the DOFs
    tot = sum(s.amplitude**2 / max(np.sum(s.amplitude**2), 1e-300) for s in spectra.values())
    f_dom = dominant_frequency(spectra["x1"].frequency_hz, np.sqrt(tot))
    rms = {d: float(np.sqrt(np.mean(dev[i0:, j] ** 2))) for j, d in enumerate(DOFS)}
    peak = {d: float(np.max(np.abs(dev[i0:, j]))) for j, d in enumerate(DOFS)}
    contact = res.contact[i0:]
    sep_frac = float(np.mean(contact == 0))
    if res.options.regularization == "tanh":
        stick = (contact == 1) & (np.abs(res["v_r"][i0:]) < 1.0 / res.options.epsilon)
    else:
        stick = (contact == 1) & (res.fstate[i0:] == 0)
    stick_frac = float(np.mean(stick))

    sc = state_scale(res)[:4]
    norm = np.sqrt(np.sum((dev / sc) ** 2, axis=1))
    tb, env = envelope(t, norm)
    g = growth_rate(tb, env)
    m = max(len(env) // 10, 1)
    a_start = float(np.max(env[:m]))
    a_end = float(np.max(env[-m:]))
    a_mid = float(np.max(env[len(env) // 2 - m: len(env) // 2 + 1])) if len(env) > 2 * m else a_start
    ratio = a_end / a_start if a_start > 0 else math.nan

    lam, nren = (lyapunov_exponent(res, t_start=float(tw[0])) if lyapunov else (math.nan, 0))
    T = float(tw[-1] - tw[0])
    # Poincare section of the DOF with the largest normalised motion
    j = int(np.argmax([rms[d] / sc[k] for k, d in enumerate(DOFS)]))
    xj = dev[i0:, j]
    _, vmax = poincare_maxima(xj)
    levels = distinct_levels(vmax, 0.01 * float(np.max(np.abs(xj)))) if len(vmax) else 0

    if a_end <= 1e-3 * a_start or a_end < 1e-9:
        motion = "equilibrium"
    elif a_end > 2.0 * a_mid and g > 0:
        motion = "growing"
    elif math.isfinite(lam) and lam > 5.0 / max(T, 1e-300):
        motion = "chaotic"
    elif 0 < levels <= periodic_levels:
        motion = "periodic"
    else:
        motion = "quasi-periodic"
    return Diagnostics((float(tw[0]), float(tw[-1])), spectra, f_dom, dof_f, float(lam), int(nren), motion,
                       int(levels), n_sep, sep_frac, stick_frac, rms, peak, g, ratio)
