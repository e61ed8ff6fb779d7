"""Onset curves in two parameters: pseudo-arclength continuation of the stability boundary.

A point (x, y) is on an onset curve when the critical pair of eigenvalues of
M q'' + C q' + K q = 0 sits on the imaginary axis.  Two defining functions, both smooth and
crossed transversally (Newton converges quadratically on them):

* damped systems (C != 0), a Hopf boundary: g = Re(lambda_c) / |lambda_c| of the tracked
  critical eigenvalue;
* undamped systems (C == 0, the paper's Coulomb CEA set), a coalescence (flutter) boundary:
  there Re(lambda) is exactly 0 on the stable side and grows like a square root on the
  unstable side, so Re/|lambda| has no usable derivative.  The two eigenvalues s1, s2 of
  M^-1 K (s = -lambda^2) that merge have a smooth symmetric function, the normalised squared
  difference h = (s1 - s2)^2 / (s1 + s2)^2: > 0 while they are real (stable, Re lambda = 0),
  < 0 once they are a complex pair (unstable, Re lambda / |lambda| ~ sqrt(-h) / 2).
  The defining function is g = -h.  A converged point is put on the stable side of h = 0
  (by at most a few 1e-14 in scaled units) so that its pair is real and Re(lambda) is 0:
  on the unstable side a |h| of 1e-16 would already give Re/|lambda| = 5e-9.

The continuation runs in scaled coordinates u in [0, 1]^2 (linear or log per axis), with a
predictor along the tangent, a Newton corrector on [g = 0, tangent . (u - u_k) = ds] with
forward-difference gradients (one batched evaluation of 3 points per iteration), and a step
that grows after easy corrections and halves after failed ones.  `residual` of each point is
|Re lambda| / |lambda| of the critical pair there, as the eigensolver gives it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .stability import linearise, onsets

RESIDUAL_TOL = 1e-9  # |Re lambda| / |lambda| of the critical pair at every curve point
KINDS = ("onset", "regular", "turning_point", "second_pair", "boundary", "closed")

Matrices = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


@dataclass
class OnsetCurve:
    """One continued curve, its points in order along it (index 0 at one end)."""

    x: np.ndarray
    y: np.ndarray
    frequency_hz: np.ndarray
    residual: np.ndarray
    kind: np.ndarray  # object array of KINDS
    other_unstable: np.ndarray  # bool: another pair is unstable here (the curve is then no boundary of stability)
    closed: bool
    formulation: str  # "hopf" or "coalescence"
    start: tuple[float, float]
    ends: tuple[str, str] = ("", "")  # why each end stopped: boundary, closed, step_failed, max_points
    starts_on_curve: list[float] = field(default_factory=list)  # every onset at the base x lying on this curve

    def __len__(self):
        return len(self.x)


class _Axis:
    def __init__(self, lo: float, hi: float, scale: str):
        if scale not in ("linear", "log"):
            raise ValueError(f"scale must be linear or log, not {scale!r}")
        if scale == "log" and (lo <= 0 or hi <= 0):
            raise ValueError("a log axis needs a positive range")
        self.log = scale == "log"
        self.a, self.b = (np.log(lo), np.log(hi)) if self.log else (lo, hi)

    def to_u(self, v):
        v = np.asarray(v, float)
        return ((np.log(v) if self.log else v) - self.a) / (self.b - self.a)

    def to_v(self, u):
        w = self.a + np.asarray(u, float) * (self.b - self.a)
        return np.exp(w) if self.log else w


class _Problem:
    """The defining function on scaled coordinates, with the critical pair tracked."""

    def __init__(self, matrices: Matrices, ax: _Axis, ay: _Axis):
        self.matrices, self.ax, self.ay = matrices, ax, ay
        self.ref = None  # tracking reference: (S, D) of the pair, or lambda/w0 of the mode
        self.formulation = None

    def _mats(self, U):
        U = np.atleast_2d(U)
        M, C, K = self.matrices(self.ax.to_v(U[:, 0]), self.ay.to_v(U[:, 1]))
        n = U.shape[0]
        M, C, K = (np.broadcast_to(np.asarray(a, float), (n,) + np.shape(a)[-2:]) for a in (M, C, K))
        Minv = np.linalg.inv(M)
        return Minv @ K, Minv @ C

    def setup(self, u, freq_hz: float | None):
        A, B = self._mats(u)
        self.formulation = "coalescence" if not np.any(B) else "hopf"
        if self.formulation == "coalescence":
            s = np.linalg.eigvals(A[0])
            best = None
            for i in range(len(s)):
                for j in range(i + 1, len(s)):
                    S, D = s[i] + s[j], (s[i] - s[j]) ** 2
                    cost = abs(D) / abs(S) ** 2
                    if freq_hz is not None and freq_hz > 0:
                        cost += abs(np.sqrt(abs(S) / 2) / (2 * np.pi) - freq_hz) / freq_hz
                    if best is None or cost < best[0]:
                        best = (cost, S, D)
            self.ref = (best[1], best[2])
        else:
            lam, w0 = self._eig_hopf(A, B)
            lam = lam[0]
            up = lam[lam.imag >= 0]
            cost = np.abs(up.real) / np.abs(up)
            if freq_hz is not None and freq_hz > 0:
                cost = cost + np.abs(up.imag * w0[0] / (2 * np.pi) - freq_hz) / freq_hz
            self.ref = up[np.argmin(cost)]

    @staticmethod
    def _eig_hopf(A, B):
        n = A.shape[-1]
        w0 = np.sqrt(np.max(np.abs(np.diagonal(A, axis1=-2, axis2=-1)), axis=-1))
        J = np.zeros(A.shape[:-2] + (2 * n, 2 * n))
        J[..., :n, n:] = np.eye(n)
        J[..., n:, :n] = -A / (w0**2)[:, None, None]
        J[..., n:, n:] = -B / w0[:, None, None]
        return np.linalg.eigvals(J), w0

    def evaluate(self, U, ref=None):
        """g, residual, frequency [Hz], other-unstable flag, new reference, at each row of U."""
        ref = self.ref if ref is None else ref
        A, B = self._mats(U)
        n = A.shape[0]
        g, res, fr, other, refs = (np.empty(n), np.empty(n), np.empty(n), np.empty(n, bool), [])
        if self.formulation == "coalescence":
            s_all = np.linalg.eigvals(A)
            S0, D0 = ref
            for k in range(n):
                s = s_all[k]
                best = None
                m = len(s)
                for i in range(m):
                    for j in range(i + 1, m):
                        S, D = s[i] + s[j], (s[i] - s[j]) ** 2
                        cost = abs(S - S0) / abs(S0) + abs(D - D0) / abs(S0) ** 2
                        if best is None or cost < best[0]:
                            best = (cost, i, j, S, D)
                _, i, j, S, D = best
                h = (D / S**2).real
                g[k] = -h
                lam = np.sqrt(-np.array([s[i], s[j]], complex))  # principal root: Re >= 0
                res[k] = np.max(np.abs(lam.real) / np.abs(lam))
                fr[k] = np.sqrt(abs(S.real) / 2) / (2 * np.pi)
                rest = np.delete(s, [i, j])
                lam_o = np.sqrt(-rest.astype(complex))
                other[k] = bool(np.any(np.abs(lam_o.real) > 1e-9 * np.abs(lam_o)))
                refs.append((S, D))
        else:
            lam_all, w0 = self._eig_hopf(A, B)
            for k in range(n):
                lam = lam_all[k]
                up = lam[lam.imag >= 0]
                i = int(np.argmin(np.abs(up - ref)))
                c = up[i]
                g[k] = c.real / abs(c)
                res[k] = abs(g[k])
                fr[k] = c.imag * w0[k] / (2 * np.pi)
                rest = np.delete(up, i)
                other[k] = bool(np.any(rest.real > 1e-9 * np.abs(rest)))
                refs.append(c)
        return g, res, fr, other, refs

    def g_grad(self, u, eps=1e-7):
        U = np.array([u, u + [eps, 0.0], u + [0.0, eps]])
        g, res, fr, other, refs = self.evaluate(U)
        return g[0], np.array([(g[1] - g[0]) / eps, (g[2] - g[0]) / eps]), res[0], fr[0], other[0], refs[0]


def _tangent(grad, prev=None):
    t = np.array([-grad[1], grad[0]])
    t /= np.linalg.norm(t)
    if prev is not None and t @ prev < 0:
        t = -t
    return t


def _inside(u, tol=0.0):
    return bool(np.all(u >= -tol) and np.all(u <= 1 + tol))


@dataclass
class _Pt:
    u: np.ndarray
    t: np.ndarray
    res: float
    freq: float
    other: bool
    ref: object
    kind: str = "regular"


class _Continuer:
    def __init__(self, prob: _Problem, gtol: float, ds0: float, ds_max: float, ds_min: float, max_points: int):
        self.p, self.gtol, self.ds0, self.ds_max, self.ds_min = prob, gtol, ds0, ds_max, ds_min
        self.max_points = max_points

    def _polish(self, u, g, grad, res, fr, other, ref):
        """On a coalescence boundary put the point on the stable (real-pair) side of h = 0."""
        if self.p.formulation != "coalescence":
            return u, res, fr, other, ref
        step = 1e-14
        for _ in range(12):
            if res <= RESIDUAL_TOL and g <= 0:
                break
            u = u - (g + step) * grad / (grad @ grad)
            gg, rr, ff, oo, refs = self.p.evaluate(u[None, :], ref)
            g, res, fr, other, ref = gg[0], rr[0], ff[0], oo[0], refs[0]
            step *= 4
        return u, res, fr, other, ref

    def correct(self, u_pred, t_prev, u_prev, ds, ref, fixed: int | None = None, fixed_val=None):
        """Newton on [g, arclength] (or [g, u[fixed] - fixed_val]); None when it fails."""
        old = self.p.ref
        self.p.ref = ref
        try:
            v = u_pred.copy()
            for it in range(10):
                # one batched evaluation per iteration: g and its gradient at v; the point is
                # accepted on the values measured there, never on a predicted g
                g, grad, res, fr, other, r = self.p.g_grad(v)
                if not np.all(np.isfinite(grad)) or not np.isfinite(g):
                    return None
                if abs(g) <= self.gtol and it > 0:
                    v, res, fr, other, r = self._polish(v, g, grad, res, fr, other, r)
                    if res > RESIDUAL_TOL:
                        return None
                    return _Pt(v, _tangent(grad, t_prev), res, fr, other, r), it
                if fixed is None:
                    row2, f2 = t_prev, t_prev @ (v - u_prev) - ds
                else:
                    row2 = np.eye(2)[fixed]
                    f2 = v[fixed] - fixed_val
                Jm = np.array([grad, row2])
                if abs(np.linalg.det(Jm)) < 1e-300:
                    return None
                delta = np.linalg.solve(Jm, -np.array([g, f2]))
                v = v + delta
                if np.linalg.norm(v - u_pred) > max(0.5 * abs(ds), 1e-6) and fixed is None:
                    return None
            return None
        finally:
            self.p.ref = old

    def branch(self, start: _Pt, direction: float, stop_near: np.ndarray | None):
        """Points from start (excluded) in one direction, and why it stopped."""
        pts = []
        cur = _Pt(start.u, direction * start.t, start.res, start.freq, start.other, start.ref)
        ds = self.ds0
        travelled = 0.0
        while len(pts) < self.max_points:
            u_pred = cur.u + ds * cur.t
            if not _inside(u_pred):
                # the last point before the edge: hit the edge exactly
                k = int(np.argmax(np.maximum(u_pred - 1, -u_pred)))
                edge = 1.0 if u_pred[k] > 1 else 0.0
                frac = (edge - cur.u[k]) / (u_pred[k] - cur.u[k])
                if frac * ds < self.ds_min:
                    return pts, "boundary"
                guess = cur.u + frac * ds * cur.t
                out = self.correct(guess, cur.t, cur.u, frac * ds, cur.ref, fixed=k, fixed_val=edge)
                if out is not None and _inside(out[0].u, 1e-12):
                    pt = out[0]
                    pt.kind = "boundary"
                    pts.append(pt)
                    return pts, "boundary"
                ds *= 0.5
                if ds < self.ds_min:
                    return pts, "boundary"
                continue
            out = self.correct(u_pred, cur.t, cur.u, ds, cur.ref)
            if out is None:
                ds *= 0.5
                if ds < self.ds_min:
                    return pts, "step_failed"
                continue
            pt, iters = out
            travelled += np.linalg.norm(pt.u - cur.u)
            if stop_near is not None and travelled > 4 * self.ds_max:
                # closed: the segment cur -> pt passes the start point
                a, b = cur.u, pt.u
                w = b - a
                s = np.clip((stop_near - a) @ w / (w @ w), 0.0, 1.0)
                if np.linalg.norm(a + s * w - stop_near) < 1e-6 or np.linalg.norm(b - stop_near) < 0.5 * ds:
                    return pts, "closed"
            pts.append(pt)
            cur = pt
            if iters <= 2:
                ds = min(ds * 1.5, self.ds_max)
        return pts, "max_points"


def continue_onset(
    matrices: Matrices,
    start: tuple[float, float],
    x_range,
    y_range,
    scale: tuple[str, str] = ("linear", "linear"),
    frequency_hz: float | None = None,
    ds_max: float = 0.01,
    max_points: int = 2000,
) -> OnsetCurve:
    """The onset curve through `start` = (x, y), both directions, within x_range by y_range.
    `matrices(x, y)` gives M, C, K (arrays (n, dof, dof) for arrays x, y of length n)."""
    ax, ay = _Axis(*x_range, scale[0]), _Axis(*y_range, scale[1])
    prob = _Problem(matrices, ax, ay)
    u0 = np.array([float(ax.to_u(start[0])), float(ay.to_u(start[1]))])
    prob.setup(u0, frequency_hz)
    gtol = 1e-13 if prob.formulation == "coalescence" else 1e-12
    cont = _Continuer(prob, gtol, ds0=ds_max / 4, ds_max=ds_max, ds_min=1e-7, max_points=max_points)
    # the start point itself, refined along y at the base x
    g, grad, res, fr, other, r = prob.g_grad(u0)
    # (along x instead for a start on the bottom or top edge, so that it stays on the edge)
    k = 1 if u0[1] in (0.0, 1.0) else 0
    out = cont.correct(u0, np.eye(2)[1 - k], u0, 0.0, prob.ref, fixed=k, fixed_val=u0[k])
    if out is None:
        raise RuntimeError(f"no onset-curve point near the start {start}")
    p0 = out[0]
    p0.t = _tangent(grad)
    p0.kind = "onset"
    fwd, why_f = cont.branch(p0, +1.0, p0.u)
    if why_f == "closed":
        bwd, why_b = [], "closed"
    else:
        bwd, why_b = cont.branch(p0, -1.0, None)
    pts = bwd[::-1] + [p0] + fwd
    # turning points: dx/ds changes sign between neighbours (ds along the curve's order)
    U = np.array([p.u for p in pts])
    T = np.array([p.t for p in pts])
    # orient the stored tangents along the curve's order
    T[: len(bwd)] *= -1
    kinds = np.array([p.kind for p in pts], dtype=object)
    for i in range(len(pts) - 1):
        if np.sign(T[i, 0]) != np.sign(T[i + 1, 0]) and T[i, 0] != 0:
            k = i if abs(T[i, 0]) <= abs(T[i + 1, 0]) else i + 1
            if kinds[k] == "regular":
                kinds[k] = "turning_point"
    other = np.array([p.other for p in pts], bool)
    for i in range(len(pts) - 1):
        if other[i] != other[i + 1]:
            k = i + 1 if other[i + 1] else i  # the point with the second pair on the unstable side of 0
            if kinds[k] == "regular":
                kinds[k] = "second_pair"
    closed = why_f == "closed"
    return OnsetCurve(
        x=ax.to_v(U[:, 0]),
        y=ay.to_v(U[:, 1]),
        frequency_hz=np.array([p.freq for p in pts]),
        residual=np.array([p.res for p in pts]),
        kind=kinds,
        other_unstable=other,
        closed=closed,
        formulation=prob.formulation,
        start=(float(ax.to_v(p0.u[0])), float(ay.to_v(p0.u[1]))),
        ends=(why_b, why_f),
    )


def _crossings(curve: OnsetCurve, x0: float, ax: _Axis, ay: _Axis) -> np.ndarray:
    """Scaled y where the curve's polyline crosses x = x0."""
    ux, uy, u0 = ax.to_u(curve.x), ay.to_u(curve.y), float(ax.to_u(x0))
    d = ux - u0
    out = list(uy[d == 0])
    for i in np.nonzero(d[:-1] * d[1:] < 0)[0]:
        s = d[i] / (d[i] - d[i + 1])
        out.append(uy[i] + s * (uy[i + 1] - uy[i]))
    if curve.closed and d[-1] * d[0] < 0:
        s = d[-1] / (d[-1] - d[0])
        out.append(uy[-1] + s * (uy[0] - uy[-1]))
    return np.array(out)


def _distance(curve: OnsetCurve, u: np.ndarray, ax: _Axis, ay: _Axis) -> float:
    """Scaled distance from u to the curve's polyline."""
    P = np.stack([ax.to_u(curve.x), ay.to_u(curve.y)], -1)
    if len(P) == 1:
        return float(np.linalg.norm(P[0] - u))
    a, w = P[:-1], P[1:] - P[:-1]
    s = np.clip(np.einsum("ij,ij->i", u - a, w) / np.maximum(np.einsum("ij,ij->i", w, w), 1e-300), 0, 1)
    return float(np.min(np.linalg.norm(a + s[:, None] * w - u, axis=-1)))


def continue_onsets(
    matrices: Matrices,
    starts,
    x_range,
    y_range,
    scale: tuple[str, str] = ("linear", "linear"),
    ds_max: float = 0.01,
    max_points: int = 2000,
) -> list[OnsetCurve]:
    """One curve per distinct onset: `starts` are (x, y, frequency_hz or None).  An onset
    that an earlier curve already passes through (within ds_max / 4 of its polyline in scaled
    units, well above the chord error, at the same frequency within 0.1 %) adds no curve."""
    ax, ay = _Axis(*x_range, scale[0]), _Axis(*y_range, scale[1])
    curves: list[OnsetCurve] = []
    for x, y, f in starts:
        u = np.array([float(ax.to_u(x)), float(ay.to_u(y))])
        hit = next(
            (
                c
                for c in curves
                if _distance(c, u, ax, ay) < ds_max / 4
                and (f is None or np.min(np.abs(c.frequency_hz - f)) <= 1e-3 * abs(f))
            ),
            None,
        )
        if hit is not None:
            hit.starts_on_curve.append((float(x), float(y)))
            continue
        c = continue_onset(matrices, (x, y), x_range, y_range, scale, f, ds_max, max_points)
        c.starts_on_curve.append((float(x), float(y)))
        curves.append(c)
    return curves


def onset_curves(
    point: Callable,
    x0: float,
    x_range,
    y_range,
    y_values=None,
    scale: tuple[str, str] = ("linear", "linear"),
    ds_max: float = 0.01,
    max_points: int = 2000,
    seed_edges: bool = False,
) -> list[OnsetCurve]:
    """Onset curves of the brake model in the (x, y) plane.  `point(x, y)` returns (Params,
    law) for arrays (or scalars) x, y.  The starts are the onsets `squeal.onsets` finds along
    y at x = x0 on the grid y_values (default 161 points over y_range); with seed_edges also
    those along x on the bottom and top edges and along y on the left and right ones, so that a
    curve that enters the plane from an edge and never reaches x0 is found too (a closed curve
    that meets none of these lines is not)."""
    if y_values is None:
        y_values = np.linspace(y_range[0], y_range[1], 161)
    starts = []
    for xs in [x0] + (list(x_range) if seed_edges else []):
        found = onsets(
            lambda v, xs=xs: point(np.full(np.shape(v), xs, float) if np.ndim(v) else np.float64(xs), v), y_values
        )
        starts += [(float(xs), o.value, o.frequency_hz) for o in found]
    if seed_edges:  # onsets along x on the bottom and top edges
        x_values = (np.geomspace if scale[0] == "log" else np.linspace)(x_range[0], x_range[1], 161)
        for ys in y_range:
            found = onsets(
                lambda v, ys=ys: point(v, np.full(np.shape(v), ys, float) if np.ndim(v) else np.float64(ys)), x_values
            )
            starts += [(o.value, float(ys), o.frequency_hz) for o in found]

    def matrices(x, y):
        lin = linearise(*point(np.asarray(x, float), np.asarray(y, float)))
        return lin.M, lin.C, lin.K

    return continue_onsets(matrices, starts, x_range, y_range, scale, ds_max, max_points)
