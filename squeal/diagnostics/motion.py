"""What a run did: its diagnostics (spectra, Lyapunov exponent, 0-1 test, Poincare section,
separation and sticking) and its motion class."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..model.layout import DOFS  # noqa: F401 (squeal.diagnostics.DOFS)
from ..transient.result import TransientResult
from ..transient.signals import distinct_levels, envelope, growth_rate, poincare_maxima, state_scale, stuck
from .chaos import REGULAR_K, chaos_01_flow
from .lyapunov import Lyapunov, lyapunov_exponent
from .spectra import Spectrum, dominant_frequency, spectra

# every value `diagnose` gives `motion`, in the order figures and tables list them
MOTIONS = ("equilibrium", "periodic", "quasi-periodic", "chaotic", "undetermined", "growing", "diverged", "failed")

# ---------------------------------------------------------------------------------------
# Poincare section, envelope, classification
# ---------------------------------------------------------------------------------------


MASSES = ("m_p", "m_p", "m_d", "I")  # the inertia of each DOF
CHAOS_K = 0.8  # 0-1 test: K above this reads chaotic
CHAOS_SIGMAS = 3.0  # Lyapunov exponent: positive by more than this many standard errors
CHAOS_EFOLDS = 5.0  # ... and by more than this many e-foldings of the separation over the window
GROWING_RISE = 1.1  # growing: the envelope's last tenth above its previous tenth by this factor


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


def diagnose(
    res: TransientResult, transient_fraction: float = 0.5, lyapunov: bool = True, periodic_levels: int = 8
) -> Diagnostics:
    """Post-transient statistics and motion class over the analysis window, the last
    (1 - transient_fraction) of the run.

    motion, in this order:
    - "equilibrium": the deviation amplitude at the end is below 1e-3 of that at the start,
      or below 1e-9 (scaled norm);
    - "growing": the envelope is still rising at the end of the window: its last tenth is
      more than twice its mid-run value and more than GROWING_RISE times the tenth before it
      (a run that grew and reached its orbit within the window is not growing);
    - "chaotic": both indicators agree.  The largest Lyapunov exponent is resolved: positive
      by more than CHAOS_SIGMAS standard errors and by more than CHAOS_EFOLDS / window (at
      least an e^5-fold growth of the separation over the window: a smaller exponent is not
      resolved by it, whatever its error says); and the 0-1 test of the contact gap d_r on its
      map of one value per oscillation (`chaos_01_flow`: its maxima, or its time-tau map) gives
      K > CHAOS_K;
    - "periodic": the maxima of the most moving DOF fall in at most `periodic_levels` bins of
      1 % of its amplitude;
    - "quasi-periodic": both indicators say regular: the exponent is not resolved (or was not
      measured, `lyapunov=False`: then the 0-1 test alone decides) and K < REGULAR_K;
    - "undetermined": otherwise: the indicators disagree (a resolved exponent with K <=
      CHAOS_K, or K >= REGULAR_K without one), K falls between REGULAR_K and CHAOS_K, or the
      window is too short to tell (fewer than 100 maxima for K, or a Lyapunov estimate that
      was asked for and failed or is too short for its error).
    A run that did not finish is "diverged" or "failed".
    The stick fraction is defined by `stuck`."""
    t = res.t
    n = len(t)
    n_sep = int(np.sum(res.events.kind == "separation"))
    if not res.ok or n < 8:
        return _unfinished(res, n_sep)
    i0 = int(transient_fraction * (n - 1))
    tw = t[i0:]
    dev = res.y[:, :4] - res.x_eq[None, :]
    d_r = res["d_r"][i0:]
    spectra_, dof_f, f_dom, rms, peak = _window_spectra(res, dev, d_r, i0)
    contact = res.contact[i0:]
    sep_frac = float(np.mean(contact == 0))
    stick_frac = float(np.mean(stuck(res, start=i0)))

    sc = state_scale(res)[:4]
    env, g, (a_start, a_mid, a_end) = _envelope(t, dev, sc)
    ratio = a_end / a_start if a_start > 0 else math.nan

    lya = lyapunov_exponent(res, t_start=float(tw[0])) if lyapunov else Lyapunov()
    # 0-1 test on the contact gap d_r, the coordinate of the contact nonlinearity, on its
    # map of one value per oscillation: no subsampling step to choose
    K = chaos_01_flow(d_r)
    levels = _section_levels(dev[i0:], rms, sc)

    if a_end <= 1e-3 * a_start or a_end < 1e-9:
        motion = "equilibrium"
    elif a_end > 2.0 * a_mid and g > 0 and still_rising(env):
        motion = "growing"
    elif 0 < levels <= periodic_levels and not (exponent_resolved(lya, tw[-1] - tw[0]) and K > CHAOS_K):
        motion = "periodic"
    else:
        motion = bounded_motion(lya, K, float(tw[-1] - tw[0]))
    return Diagnostics(
        (float(tw[0]), float(tw[-1])),
        spectra_,
        f_dom,
        dof_f,
        lya,
        K,
        motion,
        n_sep,
        sep_frac,
        stick_frac,
        rms,
        peak,
        g,
        ratio,
    )


def _unfinished(res: TransientResult, n_sep: int) -> Diagnostics:
    """`diagnose` of a run that did not finish (or has fewer than 8 samples): motion "diverged"
    or "failed", NaN statistics, the separations it made."""
    nan = math.nan
    return Diagnostics(
        (nan, nan),
        {},
        nan,
        {},
        Lyapunov(status="run_failed", message=res.message),
        nan,
        "diverged" if res.status == "diverged" else "failed",
        n_sep,
        nan,
        nan,
        {},
        {},
        nan,
        nan,
    )


def _window_spectra(res: TransientResult, dev: np.ndarray, d_r: np.ndarray, i0: int):
    """`diagnose`'s spectra and amplitudes of the window (the samples from i0 on; dev: the
    deviations of the DOFs from the equilibrium, d_r: the contact gap in the window):
    (each DOF's displacement spectrum, its peak frequency, the kinetic energy's peak frequency,
    each DOF's rms and peak deviation)."""
    # the nine spectra of the window (displacements, velocities, d_r) in one FFT call
    sp = spectra(
        [*(dev[i0:, j] for j in range(len(DOFS))), *(res.y[i0:, 4 + j] for j in range(len(MASSES))), d_r],
        res.options.output_rate,
    )
    spectra_ = dict(zip(DOFS, sp[: len(DOFS)]))
    dof_f = {d: s.dominant() for d, s in spectra_.items()}
    f_ke, e_ke = _energy(res, sp[len(DOFS) : len(DOFS) + len(MASSES)])
    f_dom = dominant_frequency(f_ke, np.sqrt(e_ke))
    rms = {d: float(np.sqrt(np.mean(dev[i0:, j] ** 2))) for j, d in enumerate(DOFS)}
    peak = {d: float(np.max(np.abs(dev[i0:, j]))) for j, d in enumerate(DOFS)}
    return spectra_, dof_f, f_dom, rms, peak


def _envelope(t: np.ndarray, dev: np.ndarray, sc: np.ndarray):
    """The envelope of the whole run's scaled deviation norm (dev / sc): (its block maxima, its
    growth rate, (the largest of its first tenth, of a tenth at mid-run, of its last tenth))."""
    norm = np.sqrt(np.sum((dev / sc) ** 2, axis=1))
    tb, env = envelope(t, norm)
    g = growth_rate(tb, env)
    m = max(len(env) // 10, 1)
    a_start = float(np.max(env[:m]))
    a_end = float(np.max(env[-m:]))
    a_mid = float(np.max(env[len(env) // 2 - m : len(env) // 2 + 1])) if len(env) > 2 * m else a_start
    return env, g, (a_start, a_mid, a_end)


def _section_levels(dev_w: np.ndarray, rms: dict[str, float], sc: np.ndarray) -> int:
    """The distinct levels (bins of 1 % of its amplitude) of the Poincare section's maxima of
    the DOF with the largest normalised motion (rms / sc) in the window's deviations dev_w."""
    j = int(np.argmax([rms[d] / sc[k] for k, d in enumerate(DOFS)]))
    xj = dev_w[:, j]
    _, vmax = poincare_maxima(xj)
    return distinct_levels(vmax, 0.01 * float(np.max(np.abs(xj)))) if len(vmax) else 0


def still_rising(env: np.ndarray) -> bool:
    """The envelope's last tenth (block maxima) is above GROWING_RISE times the tenth before."""
    m = max(len(env) // 10, 1)
    if len(env) < 2 * m:
        return True
    return float(np.max(env[-m:])) > GROWING_RISE * float(np.max(env[-2 * m : -m]))


def exponent_resolved(lya: Lyapunov, window: float) -> bool:
    """The Lyapunov exponent is positive by more than CHAOS_SIGMAS standard errors and gives
    more than CHAOS_EFOLDS e-foldings of the separation over the window."""
    return bool(lya.ok and lya.exponent > CHAOS_SIGMAS * lya.stderr and lya.exponent * window > CHAOS_EFOLDS)


def bounded_motion(lya: Lyapunov, K: float, window: float) -> str:
    """ "chaotic", "quasi-periodic" or "undetermined" for a bounded run that is not periodic,
    from the exponent (`exponent_resolved`; status "off" = not measured) and the 0-1 test K
    (`diagnose` gives the rule)."""
    if not math.isfinite(K) or (lyapunov_asked(lya) and not lya.ok):
        return "undetermined"  # the window is too short to tell, or the estimate failed
    resolved = exponent_resolved(lya, window)
    if resolved and K > CHAOS_K:
        return "chaotic"
    if not resolved and K < REGULAR_K:
        return "quasi-periodic"
    return "undetermined"


def lyapunov_asked(lya: Lyapunov) -> bool:
    return lya.status != "off"
