"""Special points of a branch of periodic orbits, located by root finding between two steps.

Each special point is a zero of a scalar test function of the orbit that is continuous along the
branch and changes sign there:

    grazing          min d_r                                   (the orbit touches d_r = 0)
    stick_onset/end  Orbit.stick_test (> 0 sticks)             (brake: the friction margin)
    reversal         Orbit.reversal_test (< 0 reverses)        (the slip turns backwards)
    period_doubling  |m| - 1 of the real negative multiplier nearest -1
    neimark_sacker   |m| - 1 of the complex multiplier nearest the unit circle
    fold             the parameter's component of the branch's tangent, d(lam)/ds

Between two consecutive orbits of the continuation, u_a (with the tangent t) and u_b, whose
test values differ in sign, the orbit at arclength sigma along t is the corrector's solution
of [G = 0, t . (u - u_a) = sigma]; the Illinois method on sigma in (0, t . (u_b - u_a)) narrows
the bracket to XTOL in the scaled unknowns (in which the orbit's size and the parameter range
are 1), each trial a corrected orbit with its multipliers and measures.  Where the correctors
fail in a narrow band about the zero (at the reversal boundary of the exact stick-slip model the
flow chatters, too many events in a period), the trial nearest the zero outside it is taken if
the bracket has closed to FAILED_XTOL of the step.  The result is an extra
orbit of the branch, between its neighbours, flagged `refined`.  Where a corrector fails, or a
test is not finite on both sides (a pair that leaves the real axis between the two), the label
goes on the neighbour as the crossing counts place it, unrefined.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from .shooting import UNIT_TOL, Orbit, OrbitError, _newton, _orbit

XTOL = 1e-9  # the refined bracket in arclength (scaled unknowns)
MAX_ITER = 40
MAX_FAILED = 24  # trials whose corrector fails, per special point
# the bracket a refinement must close to: XTOL, or this fraction of the step where correctors fail
# in a band about the zero (the exact model's flow chatters where an arrival's margin is 0)
FAILED_XTOL = 2e-2
REAL_TOL = 1e-6  # a multiplier with abs(imag) below this fraction of its modulus is real


def _nontrivial(mult: np.ndarray) -> np.ndarray:
    mult = np.asarray(mult, complex)
    return np.delete(mult, int(np.argmin(np.abs(mult - 1.0))))


def _is_real(m: np.ndarray) -> np.ndarray:
    return np.abs(m.imag) <= REAL_TOL * np.maximum(np.abs(m), 1e-300)


def counts(mult: np.ndarray) -> tuple[int, int, int]:
    """(real multipliers > 1, real multipliers < -1, complex pairs outside) among the non-trivial."""
    m = _nontrivial(mult)
    out = np.abs(m) > 1.0 + UNIT_TOL
    real = _is_real(m)
    return (
        int(np.sum(out & real & (m.real > 0))),
        int(np.sum(out & real & (m.real < 0))),
        int(np.sum(out & ~real) // 2),
    )


def period_doubling_test(o: Orbit) -> float:
    """|m| - 1 of the real negative non-trivial multiplier nearest -1 (nan if there is none)."""
    m = _nontrivial(o.multipliers)
    neg = m[_is_real(m) & (m.real < 0)].real
    return float(-neg[np.argmin(np.abs(neg + 1.0))] - 1.0) if len(neg) else float("nan")


def neimark_sacker_test(o: Orbit) -> float:
    """|m| - 1 of the complex non-trivial multiplier nearest the unit circle (nan if none)."""
    m = _nontrivial(o.multipliers)
    c = np.abs(m[~_is_real(m)])
    return float(c[np.argmin(np.abs(c - 1.0))] - 1.0) if len(c) else float("nan")


def grazing_test(o: Orbit) -> float:
    return float(o.min_d_r)


def stick_test(o: Orbit) -> float:
    return float(o.stick_test)


def reversal_test(o: Orbit) -> float:
    return float(o.reversal_test)


def crossings(a: Orbit, b: Orbit) -> list[tuple[str, Callable[[Orbit], float], int]]:
    """The special points between neighbouring orbits a and b (fold apart): (label, its test
    function, the neighbour that carries the label when it is not refined: 0 a, 1 b)."""
    out = []
    ca, cb = counts(a.multipliers), counts(b.multipliers)
    if ca[1] != cb[1]:
        out.append(("period_doubling", period_doubling_test, 1))
    if ca[2] != cb[2]:
        out.append(("neimark_sacker", neimark_sacker_test, 1))
    if np.isfinite(a.min_d_r) and np.isfinite(b.min_d_r) and (a.min_d_r > 0) != (b.min_d_r > 0):
        out.append(("grazing", grazing_test, 1 if b.min_d_r <= 0 else 0))  # unrefined: the separated one
    if a.sticks != b.sticks:
        out.append(("stick_onset" if b.sticks else "stick_end", stick_test, 1 if b.sticks else 0))
    ra, rb = a.reversal_test, b.reversal_test
    if np.isfinite(ra) and np.isfinite(rb) and (ra < 0) != (rb < 0):
        out.append(("reversal", reversal_test, 1 if rb < 0 else 0))  # unrefined: the reversing one
    return out


def illinois(
    f, a: float, b: float, fa: float, fb: float, xtol: float = XTOL, max_iter: int = MAX_ITER, ftol=0.0, errors=()
):
    """A zero of f on [a, b], f(a) = fa and f(b) = fb of opposite signs, by the Illinois method
    (regula falsi halving the value kept at a stale end, superlinear): f(x) -> (value, payload).
    A trial that raises one of `errors` is replaced by one beside it, on either side in turn and
    further with every failure of the search (1e-3, 2e-3, 4e-3, ... of the bracket; the bracket
    stands), at most MAX_FAILED times.  Returns
    (the payload of the successful trial with the smallest abs(value), the bracket's width):
    the width is below xtol when the bracket closes; the payload None if no trial succeeded."""
    best, best_f, side, failed = None, np.inf, 0, 0
    c = c_fail = None
    for _ in range(max_iter):
        c = (a * fb - b * fa) / (fb - fa) if c is None else c
        if not (a < c < b):
            c = 0.5 * (a + b)
        try:
            fc, payload = f(c)
        except errors:
            failed += 1
            if failed > MAX_FAILED:
                break
            c_fail = c if c_fail is None else c_fail
            c = c_fail + (-1) ** failed * 1e-3 * 2 ** (failed // 2) * (b - a)  # further each failure
            continue
        c_fail = None
        if abs(fc) < best_f:
            best, best_f = payload, abs(fc)
        if abs(fc) <= ftol:
            return best, 0.0
        if (fc > 0) == (fa > 0):
            a, fa = c, fc
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            b, fb = c, fc
            if side == -1:
                fa *= 0.5
            side = -1
        c = None
        if b - a < xtol:
            break
    return best, b - a


def corrected(sh, phase, u, t, sigma: float, tol: float, J):
    """The orbit of the branch at arclength sigma along t from u (the corrector's shot)."""
    return _newton(sh, u + sigma * t, phase, free_param=True, arclength=(t, u, sigma), tol=tol, J=J)[1]


def refine(sys, sh, phase, u, t, sigma_b: float, test, ga: float, gb: float, tol: float, J):
    """(sigma, Orbit) where `test` changes sign between u (sigma 0, value ga) and the orbit at
    arclength sigma_b along t (gb), the orbit flagged refined: the trial nearest the zero, within
    XTOL when the bracket closes, or within FAILED_XTOL * sigma_b when correctors fail about the
    zero; None when it does not close that far."""

    def f(sigma):
        orb = _orbit(sys, sh, corrected(sh, phase, u, t, sigma, tol, J))[0]
        g = test(orb)
        if not np.isfinite(g):
            raise OrbitError("the test function is not finite")
        return g, (sigma, orb)

    out, width = illinois(f, 0.0, sigma_b, ga, gb, errors=(OrbitError, np.linalg.LinAlgError))
    if out is None or width > max(XTOL, FAILED_XTOL * sigma_b):
        return None
    return out[0], dataclasses.replace(out[1], refined=True)


def special_points(sys, sh, phase, u, t, sigma_b: float, a: Orbit, b: Orbit, tol: float, J):
    """The special points between the orbit a (at u, tangent t) and the next step b (at
    arclength sigma_b): ([(sigma, refined labelled Orbit)], [(label, 0 | 1)] the labels left
    for a or b where the refinement was not possible)."""
    found, left = [], []
    for label, test, k in crossings(a, b):
        ga, gb = test(a), test(b)
        r = None
        if np.isfinite(ga) and np.isfinite(gb) and (ga > 0) != (gb > 0) and sigma_b > 0:
            r = refine(sys, sh, phase, u, t, sigma_b, test, ga, gb, tol, J)
        if r is None:
            left.append((label, k))
        else:
            found.append((r[0], dataclasses.replace(r[1], label=label)))
    return found, left
