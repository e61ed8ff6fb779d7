"""Linearisation about steady sliding and complex eigenvalue analysis (paper Sect. 3).

Everything here is vectorised: a `Params` (and friction law) whose fields are arrays of one
shape gives matrices of shape (..., 4, 4) and eigenvalues of shape (..., 4), with no Python
loop over points.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..model.params import NAMES, Params

# A mode counts as unstable when its real part exceeds this fraction of |lambda|.  An
# undamped system has exactly zero real parts below the coupling onset, but at a merge the
# eigenvalue pair is defective and a real 8x8 eigensolver returns real parts of order
# sqrt(machine eps) |lambda| ~ 1e-8 |lambda| there; 1e-6 is well above that noise and moves a
# critical value by < 1e-10 for the square-root growth of a coupling onset.
UNSTABLE_RTOL = 1e-6
# a real part within ZERO_RTOL |lambda| of 0 is 0 (the eigensolver's floor; undamped blocks give
# exact zeros).  An onset is a sign change of the largest real part against this zero, not of
# the `unstable` flag: a real part that only approaches 0 from above is no onset.
ZERO_RTOL = 1e-12


def _b(p: Params, **extra):
    """Fields of p (and any extra arrays) broadcast against each other, as float arrays."""
    names = NAMES + tuple(extra)
    vals = [getattr(p, n) for n in NAMES] + list(extra.values())
    arrs = np.broadcast_arrays(*[np.asarray(v, dtype=float) for v in vals])
    return dict(zip(names, arrs))


def _stack4(rows) -> np.ndarray:
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def friction_linearisation(p: Params, law):
    """mu* = mu(v0) and sigma = -d mu / d v_r at v0 (Eq. 10), broadcast over the batch."""
    v0 = np.asarray(p.v0, float)
    mu_star = np.asarray(law.mu_of(v0), float)
    sigma = -np.asarray(law.slope(v0), float)
    return mu_star, sigma


def coulomb_matrices(p: Params, mu) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """M, C, K, F of Eq. (5) for friction coefficient mu (pad in contact, v_r > 0)."""
    q = _b(p, mu=mu)
    mu = q["mu"]
    z = np.zeros_like(q["m_p"])
    m_p, m_d, I, h, e = q["m_p"], q["m_d"], q["I"], q["h"], q["e"]  # noqa: E741 (I: the paper's pad moment of inertia)
    kc, cc, l0 = q["k_c"], q["c_c"], q["l0"]
    M = _stack4([[m_p, z, z, z], [z, m_p, z, z], [z, z, m_d, z], [z, z, z, I]])

    def coupling(k11, k22, k33, k44, kcon):
        # The contact element acts through d_r = l0 + x3 - x2 - e*theta; rows 1 and 4 carry
        # the friction force mu*F_c, row 4 the moment F_c*e + 0.5*h*F_f.
        a = e + 0.5 * mu * h
        return _stack4(
            [
                [k11, mu * kcon, -mu * kcon, mu * e * kcon],
                [z, k22 + kcon, -kcon, e * kcon],
                [z, -kcon, k33 + kcon, -e * kcon],
                [z, a * kcon, -a * kcon, k44 + e * a * kcon],
            ]
        )

    K = coupling(q["k1"], q["k2"], q["k3"], q["k_r"], kc)
    C = coupling(q["c1"], q["c2"], q["c3"], q["c_r"], cc)
    F = np.stack([mu * kc * l0, kc * l0, -kc * l0, (e + 0.5 * mu * h) * kc * l0], axis=-1)
    return M, C, K, F


@dataclass(frozen=True)
class Linearisation:
    """The linear model about steady sliding: M y'' + C* y' + K* y = 0 (Eq. 11)."""

    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    F: np.ndarray
    x_eq: np.ndarray  # (..., 4) equilibrium x*, theta*
    F_c: np.ndarray  # static contact force k_c d_r*  [N]
    mu_star: np.ndarray
    sigma: np.ndarray  # [s/m]
    in_contact: np.ndarray  # d_r* > 0: the linearisation is valid

    @property
    def residual(self) -> np.ndarray:
        """|K* x* - F*| / |F*|: how well the equilibrium solves Eq. (6)."""
        r = np.einsum("...ij,...j->...i", self.K, self.x_eq) - self.F
        return np.linalg.norm(r, axis=-1) / np.linalg.norm(self.F, axis=-1)


def linearise(p: Params, law) -> Linearisation:
    mu_star, sigma = friction_linearisation(p, law)
    M, C, K, F = coulomb_matrices(p, mu_star)
    x_eq = np.linalg.solve(K, F[..., None])[..., 0]
    q = _b(p, sigma=sigma)
    sigma = q["sigma"]
    d_r = q["l0"] + x_eq[..., 2] - x_eq[..., 1] - q["e"] * x_eq[..., 3]
    F_c = q["k_c"] * d_r
    # Falling friction adds velocity-proportional terms (docs/MODEL.md: the paper's
    # k_c (x2* - x3* + e theta* - l0) equals -F_c*).
    sF = sigma * F_c
    hh = q["h"]
    C = C.copy()
    C[..., 0, 0] -= sF
    C[..., 0, 3] -= 0.5 * hh * sF
    C[..., 3, 0] -= 0.5 * hh * sF
    C[..., 3, 3] -= 0.25 * hh * hh * sF
    return Linearisation(
        M, C, K, F, x_eq, F_c, np.broadcast_to(mu_star, F_c.shape), np.broadcast_to(sigma, F_c.shape), d_r > 0
    )


def jacobian(lin: Linearisation) -> np.ndarray:
    """J of Eq. (13), shape (..., 8, 8)."""
    minv = 1.0 / np.diagonal(lin.M, axis1=-2, axis2=-1)
    n = minv.shape[:-1]
    J = np.zeros(n + (8, 8))
    J[..., :4, 4:] = np.eye(4)
    J[..., 4:, :4] = -minv[..., :, None] * lin.K
    J[..., 4:, 4:] = -minv[..., :, None] * lin.C
    return J


def _scaled_jacobian(lin: Linearisation) -> tuple[np.ndarray, np.ndarray]:
    """A similar, dimensionless J' = J / w0 with theta measured as a length (radius of
    gyration): the same eigenvalues divided by w0, entries of order one."""
    m = np.diagonal(lin.M, axis1=-2, axis2=-1)
    L = np.sqrt(m[..., 3] / m[..., 0])
    s = np.stack([np.ones_like(L), np.ones_like(L), np.ones_like(L), L], axis=-1)
    A = (lin.K / m[..., :, None]) * s[..., :, None] / s[..., None, :]
    B = (lin.C / m[..., :, None]) * s[..., :, None] / s[..., None, :]
    w0 = np.sqrt(np.max(np.abs(np.diagonal(A, axis1=-2, axis2=-1)), axis=-1))
    n = w0.shape
    J = np.zeros(n + (8, 8))
    J[..., :4, 4:] = np.eye(4)
    J[..., 4:, :4] = -A / (w0**2)[..., None, None]
    J[..., 4:, 4:] = -B / w0[..., None, None]
    return J, w0


def fold(eig8: np.ndarray) -> np.ndarray:
    """Fold the 8 eigenvalues of a real J into 4 modes: the upper half-plane member of each
    conjugate pair, and for real eigenvalue pairs (overdamped) the larger real part.  The
    result is sorted by ascending frequency.  max Re over the 4 equals max Re over all 8."""
    scale = np.max(np.abs(eig8), axis=-1, keepdims=True)
    im = np.where(np.abs(eig8.imag) <= 1e-12 * scale, 0.0, eig8.imag)
    lam = eig8.real + 1j * im
    # upper half-plane members first, then real eigenvalues by falling real part
    cls = np.where(im > 0, 0, np.where(im == 0, 1, 2))
    order = np.lexsort((-lam.real, cls), axis=-1)[..., :4]
    top = np.take_along_axis(lam, order, axis=-1)
    return np.take_along_axis(top, np.argsort(top.imag, axis=-1, kind="stable"), axis=-1)


def eigenvalues(lin: Linearisation) -> np.ndarray:
    """All 8 eigenvalues of J [1/s], shape (..., 8)."""
    shape = lin.M.shape[:-2]
    m = np.ascontiguousarray(np.diagonal(lin.M, axis1=-2, axis2=-1).reshape(-1, 4))
    K = np.ascontiguousarray(lin.K.reshape(-1, 4, 4))
    C = np.ascontiguousarray(lin.C.reshape(-1, 4, 4))
    from .eig import quadratic_eigvals  # compiled: numba loads with the first CEA, not with squeal

    w, ok = quadratic_eigvals(m, K, C)
    if not ok.all():  # the QR iteration stalled (rare): LAPACK for those points
        Js, w0 = _scaled_jacobian(lin)
        Js = Js.reshape(-1, 8, 8)
        w[~ok] = np.linalg.eigvals(Js[~ok]) * w0.reshape(-1)[~ok, None]
    return w.reshape(shape + (8,))


@dataclass(frozen=True)
class CEAResult:
    """Per point and mode (mode index = ascending frequency)."""

    eig: np.ndarray  # (..., 4) complex, 1/s
    lin: Linearisation

    @property
    def real(self):
        return self.eig.real

    @property
    def imag(self):
        return self.eig.imag

    @property
    def frequency_hz(self):
        return self.eig.imag / (2 * np.pi)

    @property
    def damping_ratio(self):
        a = np.abs(self.eig)
        return np.where(a > 0, -self.eig.real / np.where(a > 0, a, 1.0), 0.0)

    @property
    def unstable(self):
        return self.eig.real > UNSTABLE_RTOL * np.abs(self.eig)

    @property
    def max_real(self):
        return np.max(self.eig.real, axis=-1)

    @property
    def is_unstable(self):
        return np.any(self.unstable, axis=-1)


def cea(p: Params, law) -> CEAResult:
    """Complex eigenvalue analysis at every point of the (possibly batched) parameter set."""
    lin = linearise(p, law)
    return CEAResult(fold(eigenvalues(lin)), lin)


# ---------------------------------------------------------------------------------------
# Mode tracking along a 1-D sweep
# ---------------------------------------------------------------------------------------
_PERMS = np.array(list(itertools.permutations(range(4))))  # (24, 4)


def track(eig: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Follow the 4 branches along axis -2 (the sweep axis) of eig (..., n, 4).

    At each point the permutation of the 4 modes closest (sum of squared complex distances)
    to a linear extrapolation of the two previous points is chosen, so branches run on
    straight through frequency crossings and split continuously at a coupling.  Returns
    (tracked eigenvalues (..., n, 4) with column b = branch b, branch (..., n, 4) giving the
    branch of each frequency-sorted mode), complex128 and int64."""
    eig = np.ascontiguousarray(eig, dtype=np.complex128)
    if eig.shape[-2] == 0:
        return eig.copy(), np.zeros(eig.shape, dtype=np.int64)
    flat = eig.reshape(-1, eig.shape[-2], 4)
    from .eig import track_lines

    out, branch = np.empty_like(flat), np.empty(flat.shape, dtype=np.int64)
    track_lines(flat, _PERMS, out, branch)
    return out.reshape(eig.shape), branch.reshape(eig.shape)


# ---------------------------------------------------------------------------------------
# Onset of instability along a sweep, refined by root finding
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Onset:
    value: float  # critical value of the swept parameter
    direction: str  # "destabilising" (stable -> unstable as the value rises) or "stabilising"
    frequency_hz: float  # frequency of the mode that crosses, at the critical value
    bracket: tuple[float, float]


def _margin(res: CEAResult) -> np.ndarray:
    """max over modes of Re - ZERO_RTOL |lambda|: > 0 where some mode grows, <= 0 where every
    real part is negative or a numerical zero.  Its sign changes are the onsets."""
    return np.max(res.eig.real - ZERO_RTOL * np.abs(res.eig), axis=-1)


def onsets(point: Callable[[float], tuple[Params, Any]], values, xtol: float = 1e-12) -> list[Onset]:
    """Critical values along a 1-D sweep: where the largest real part crosses 0.  `point(v)`
    returns (params, law) at sweep value v (scalars or arrays of v); the sign of the largest
    real part (against the numerical zero ZERO_RTOL |lambda|) is read on the grid `values` and
    each change is refined with Brent's method to `xtol` (relative)."""
    values = np.asarray(values, float)
    p, law = point(values)
    margin = _margin(cea(p, law))
    out = []
    for i in np.nonzero((margin[:-1] > 0) != (margin[1:] > 0))[0]:
        a, b = values[i], values[i + 1]

        def f(v):
            pp, ll = point(np.float64(v))
            return float(_margin(cea(pp, ll)))

        from scipy.optimize import brentq  # 0.3 s to import: only onset searches pay it

        v = brentq(f, a, b, xtol=xtol * max(abs(a), abs(b), 1e-300), rtol=4 * np.finfo(float).eps, maxiter=200)
        # the crossing mode: the largest-real-part one just on the unstable side
        vu = b if margin[i + 1] > 0 else a
        pp, ll = point(np.float64(vu))
        r = cea(pp, ll)
        k = int(np.argmax(r.eig.real))
        rising = (margin[i + 1] > 0) == (b > a)
        out.append(
            Onset(
                float(v), "destabilising" if rising else "stabilising", float(r.frequency_hz[k]), (float(a), float(b))
            )
        )
    return out
