"""The signals of a run that the early stop and the diagnostics both read: distances scaled per
coordinate, Poincare maxima, envelopes and growth, the samples that stick."""

from __future__ import annotations

import math

import numpy as np

from .result import TransientResult

STICK_MARGIN = 0.01  # tanh model: stuck while |F_f| < (1 - margin) mu(|v_r|) F_c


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
