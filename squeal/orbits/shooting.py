"""Periodic orbits by shooting and their Floquet multipliers, generic over a `FlowSystem`
(the method is described in the package's docstring)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

LABELS = ("", "hopf", "fold", "period_doubling", "neimark_sacker", "grazing", "stick_onset", "stick_end", "reversal")
UNIT_TOL = 1e-6  # |mu| within this of 1 counts as on the unit circle for the crossing counts


@dataclass(frozen=True)
class Orbit:
    value: float  # the continued parameter's value (SI)
    period_s: float
    state0: np.ndarray  # (n,) state on the orbit at the section / phase condition
    amplitude: np.ndarray  # largest |q_i - q_eq_i| over one period (brake: (4,) x1, x2, x3, theta)
    min_d_r: float  # smallest d_r over the period (< 0: separated somewhere); nan for a generic system
    min_abs_v_r: float  # smallest |v_r| over the period (0: sticks); nan for a generic system
    multipliers: np.ndarray  # complex Floquet multipliers, all n (the trivial one included), by modulus
    stable: bool  # every non-trivial |multiplier| < 1 - UNIT_TOL (a neutral one within the differences' resolution is not stable)
    label: str  # one of LABELS
    residual: float  # max |scaled shooting residual| after Newton
    min_v_r: float = float("nan")  # smallest signed v_r (<= 0: the sliding reverses or sticks)
    trivial_multiplier: complex = complex("nan")  # the multiplier nearest 1 (the direction along the orbit)
    n_separations: int = 0  # separation events over one period (brake)
    n_sticks: int = 0  # stick events over one period (brake, switch model)
    # the pad sticks somewhere on the orbit: a stick event (switch), or |v_r| < STICK_EPS / epsilon
    # (tanh: the creep where the regularisation holds the friction below tanh(3) = 99.5 % of mu F_c,
    # which stands for sticking)
    sticks: bool = False
    # the sticking test function: > 0 where the orbit sticks, < 0 where it does not, continuous
    # through the boundary (brake: the friction margin at the arrivals at v_r = 0, see
    # brake._stick_test); nan for a generic system
    stick_test: float = float("nan")
    # the reversal test function: > 0 where v_r never turns negative, < 0 where the slip reverses
    # somewhere on the orbit, continuous through the boundary; nan for a generic system
    reversal_test: float = float("nan")
    # located by root finding on a special point's test function between two continuation
    # steps (squeal/orbits/special.py), not a step of the continuation itself
    refined: bool = False

    @property
    def frequency_hz(self) -> float:
        return 1.0 / self.period_s

    @property
    def max_nontrivial(self) -> float:
        """Largest |multiplier| besides the trivial one."""
        return float(_nontrivial(self.multipliers).max(initial=0.0))


@dataclass
class FlowSystem:
    """A family of vector fields x' = f(x, lam) with its flow.

    flow(x0, times, lam) -> (len(times), n): the states at `times` (ascending, > 0) of the
      solution from x0 at t = 0 (for a hybrid system: with its events);
    rhs(x, lam) -> (n,): f;
    units: (n,) relative units of the state components (the scale of each is units * size);
    measure(x0, T, lam) -> dict of Orbit fields besides the shooting ones (amplitude, min_d_r,
      ...); default: the amplitude of every component about the mean over the period;
    equilibrium(lam) -> (n,) and jacobian(lam) -> (n, n): for a start at a Hopf point;
    variational(x0, T, lam) -> (n, n): the monodromy d phi_T / d x0 from the variational
      equation between the events and the saltation matrices at them (a hybrid system's exact
      one: `saltation.hybrid_flow` for a generic one, the compiled core's for the brake).
    """

    n: int
    flow: Callable[[np.ndarray, np.ndarray, float], np.ndarray]
    rhs: Callable[[np.ndarray, float], np.ndarray]
    units: np.ndarray | None = None
    measure: Callable[[np.ndarray, float, float], dict] | None = None
    equilibrium: Callable[[float], np.ndarray] | None = None
    jacobian: Callable[[float], np.ndarray] | None = None
    evaluations: int = 0  # flow evaluations so far (for the benchmarks)
    # relative accuracy of the flow (the integrator's rtol): a residual below 100 noise |x0| / s
    # counts as converged (a small orbit about a far equilibrium cannot do better)
    noise: float = 0.0
    # the largest difference steps (SI, per state component and for the parameter): where the
    # flow is steeply nonlinear on a known scale (the tanh friction's 1/epsilon in v_r)
    fd_cap: np.ndarray | None = None
    param_cap: float = np.inf
    # the monodromy matrix at each converged orbit: "central" differences (2n flows, truncation
    # O(delta^2): the trivial multiplier within ~1e-8 on a smooth orbit, ~1e-4 across a stick),
    # "forward" (n flows, about half the cost of a branch point, the multipliers to ~sqrt of the
    # flow's accuracy) or "saltation" (`variational`: exact to the integration's accuracy across
    # every event, and Newton's Jacobian from it too)
    monodromy: str = "central"
    variational: Callable[[np.ndarray, float, float], np.ndarray] | None = None

    def __post_init__(self):
        if self.monodromy not in ("central", "forward", "saltation"):
            raise ValueError(f"monodromy must be 'central', 'forward' or 'saltation', not {self.monodromy!r}")
        if self.monodromy == "saltation" and self.variational is None:
            raise ValueError("monodromy 'saltation' needs the system's variational flow")
        self.units = np.ones(self.n) if self.units is None else np.asarray(self.units, float)
        self.fd_cap = np.full(self.n, np.inf) if self.fd_cap is None else np.asarray(self.fd_cap, float)

    def states(self, x0, times, lam):
        self.evaluations += 1
        return np.asarray(self.flow(np.asarray(x0, float), np.asarray(times, float), float(lam)), float)

    def monodromy_matrix(self, x0, T, lam) -> np.ndarray:
        """d phi_T / d x0 from the variational flow with its saltation matrices (NaN where it
        fails or is unbounded, as at a grazing contact)."""
        self.evaluations += 1
        return np.asarray(self.variational(np.asarray(x0, float), float(T), float(lam)), float)

    def default_measure(self, x0, T, lam) -> dict:
        X = self.states(x0, T * np.arange(1, 401) / 400, lam)
        ref = self.equilibrium(lam) if self.equilibrium is not None else X.mean(axis=0)
        return {"amplitude": np.max(np.abs(X - ref), axis=0)}


class OrbitError(RuntimeError):
    """Newton did not converge to a periodic orbit."""


# ---------------------------------------------------------------------------------------
# shooting
# ---------------------------------------------------------------------------------------
@dataclass
class _Shot:
    x0: np.ndarray
    T: float
    lam: float
    residual: float
    J: np.ndarray  # (n + 1, n + 2) Jacobian of [G, phase] in the scaled unknowns (z, tau, s), at the solution
    iterations: int
    M: np.ndarray  # (n, n) monodromy matrix (SI), central differences
    fT: np.ndarray  # (n,) d phi_T / dT = f(phi_T(x0))
    dlam: np.ndarray  # (n,) d phi_T / d lam (SI)


class _Shooter:
    """The shooting function in scaled unknowns u = (z, tau, s): x0 = z * scale, T = tau * T_ref,
    lam = lo + s * width; lam fixed (find_orbit) or an unknown (continuation)."""

    def __init__(self, sys: FlowSystem, scale, T_ref, lo, width, delta=1e-7):
        self.sys, self.scale, self.T_ref, self.lo, self.width = sys, np.asarray(scale, float), T_ref, lo, width
        self.delta = delta

    def unpack(self, u):
        n = self.sys.n
        return u[:n] * self.scale, u[n] * self.T_ref, self.lo + u[n + 1] * self.width

    def pack(self, x0, T, lam):
        return np.r_[np.asarray(x0) / self.scale, T / self.T_ref, (lam - self.lo) / self.width]

    def phase_row(self, x_ref, lam, direction=None):
        c = (self.sys.rhs(x_ref, lam) if direction is None else np.asarray(direction, float)) * self.scale
        nc = np.linalg.norm(c)
        if not np.isfinite(nc) or nc == 0:
            raise OrbitError("the phase condition has no direction (the reference point is an equilibrium)")
        return c / nc, np.asarray(x_ref, float) / self.scale

    def residual(self, u, phase):
        n = self.sys.n
        x0, T, lam = self.unpack(u)
        xT = self.sys.states(x0, [T], lam)[0]
        c, z_ref = phase
        return np.r_[(xT - x0) / self.scale, c @ (u[:n] - z_ref)]

    def assemble(self, M, fT, dlam, phase):
        """The scaled Jacobian (n + 1, n + 2) from the physical derivatives of the flow."""
        n = self.sys.n
        J = np.zeros((n + 1, n + 2))
        J[:n, :n] = M * self.scale[None, :] / self.scale[:, None] - np.eye(n)
        J[:n, n] = fT * self.T_ref / self.scale
        J[:n, n + 1] = dlam * self.width / self.scale
        J[n, :n] = phase[0]
        return J

    def derivatives(self, x0, T, lam, central: bool, with_param: bool = True):
        """(phi_T(x0), M, f(phi_T), d phi_T / d lam): M from the variational flow (monodromy
        "saltation", for Newton too; differences where it is not finite) or by differences of the
        flow: central (the monodromy, O(delta^2), delta 1e-5 of the orbit's size or larger where
        the flow's noise relative to the size would dominate) or forward (Newton's, delta ~
        sqrt(noise)); d phi_T / d lam by forward differences, f(phi_T) by central ones in T."""
        n = self.sys.n
        zmax = float(np.max(np.abs(x0 / self.scale)))
        M = None
        if self.sys.monodromy == "saltation":
            M = self.sys.monodromy_matrix(x0, T, lam)
            if not np.all(np.isfinite(M)):
                M = None
        central = central and self.sys.monodromy != "forward"
        if central:
            delta = max(1e-5, 1e4 * self.sys.noise * zmax)
        else:
            delta = max(self.delta, np.sqrt(self.sys.noise * zmax))
        dT = self.delta * T
        X = self.sys.states(x0, [T - dT, T, T + dT], lam)
        xT = X[1]
        fT = (X[2] - X[0]) / (2 * dT)
        if M is None:
            M = self._differences(x0, T, lam, xT, delta, central)
        dlam = np.zeros(n)
        if with_param:
            hl = min(self.delta * self.width, self.sys.param_cap)
            dlam = (self.sys.states(x0, [T], lam + hl)[0] - xT) / hl
        return xT, M, fT, dlam

    def _differences(self, x0, T, lam, xT, delta, central):
        """The monodromy by central or forward differences of the flow, step delta times the scale."""
        n = self.sys.n
        M = np.empty((n, n))
        for i in range(n):
            h = min(delta * self.scale[i], self.sys.fd_cap[i])
            xp = x0.copy()
            xp[i] += h
            fp = self.sys.states(xp, [T], lam)[0]
            if central:
                xm = x0.copy()
                xm[i] -= h
                M[:, i] = (fp - self.sys.states(xm, [T], lam)[0]) / (2 * h)
            else:
                M[:, i] = (fp - xT) / h
        return M


def _newton(sh: _Shooter, u, phase, *, free_param: bool, arclength=None, tol=1e-10, max_iter=20, max_move=None, J=None):
    """Newton on [G, phase] (lam fixed) or [G, phase, t . (u - u_prev) - ds], a chord method
    on the Jacobian J given (the previous orbit's) or from forward differences, renewed by
    forward differences when an iteration does not reduce the residual tenfold.  The
    converged point's Jacobian is then taken by central differences.  Returns (u, shot)."""
    n = sh.sys.n
    u = np.asarray(u, float).copy()
    u_start = u.copy()
    fresh = False
    if J is None:
        x0, T, lam = sh.unpack(u)
        J = sh.assemble(*sh.derivatives(x0, T, lam, central=False, with_param=free_param)[1:], phase)
        fresh = True
    prev = np.inf
    res = np.inf
    for it in range(max_iter):
        G = sh.residual(u, phase)
        if not np.all(np.isfinite(G)):
            raise OrbitError("the flow failed (non-finite states) during Newton")
        res = float(np.max(np.abs(G[:n])))
        floor = 100.0 * sh.sys.noise * float(np.max(np.abs(u[:n])))
        if res <= max(tol, floor) and it > 0:
            x0, T, lam = sh.unpack(u)
            xT, M, fT, dlam = sh.derivatives(x0, T, lam, central=True, with_param=free_param)
            return u, _Shot(x0, T, lam, res, sh.assemble(M, fT, dlam, phase), it, M, fT, dlam)
        if it > 0 and res > prev / 10 and not fresh:
            x0, T, lam = sh.unpack(u)
            J = sh.assemble(*sh.derivatives(x0, T, lam, central=False, with_param=free_param)[1:], phase)
            fresh = True
        elif it > 0 and res > prev:
            raise OrbitError(f"Newton diverges (residual {prev:.3g} -> {res:.3g})")
        else:
            fresh = False
        prev = res
        if arclength is not None:
            t, u_prev, ds = arclength
            A = np.vstack([J, t])
            rhs = np.r_[G, t @ (u - u_prev) - ds]
        else:
            A = J[:, : n + 1]
            rhs = G
        try:
            du = np.linalg.solve(A, -rhs)
        except np.linalg.LinAlgError:
            raise OrbitError("singular shooting Jacobian") from None
        if arclength is None:
            du = np.r_[du, 0.0]
        u = u + du
        if max_move is not None and np.linalg.norm(u - u_start) > max_move:
            raise OrbitError("Newton left the neighbourhood of the predictor")
        if u[n] <= 0:
            raise OrbitError("the period went negative in Newton")
    raise OrbitError(f"Newton did not converge in {max_iter} iterations (residual {res:.3g})")


def _nontrivial(mult: np.ndarray) -> np.ndarray:
    if len(mult) == 0:
        return np.abs(mult)
    k = int(np.argmin(np.abs(mult - 1.0)))
    return np.abs(np.delete(mult, k))


def _floquet(M):
    mult = np.linalg.eigvals(M)
    mult = mult[np.argsort(-np.abs(mult), kind="stable")]
    k = int(np.argmin(np.abs(mult - 1.0)))
    # stable: inside the unit circle by more than the differences resolve (a neutral multiplier,
    # as at a Hopf point or in a linear regime, is not called stable)
    return mult, complex(mult[k]), bool(np.all(np.delete(np.abs(mult), k) < 1.0 - UNIT_TOL))


def _size(sys: FlowSystem, amp_full: np.ndarray) -> float:
    return float(np.max(np.abs(amp_full) / sys.units))


def _orbit(sys: FlowSystem, sh: _Shooter, shot: _Shot, label: str = "") -> tuple[Orbit, float]:
    """The Orbit of a converged shot, and the orbit's size (in the system's units)."""
    mult, triv, stable = _floquet(shot.M)
    meas = (sys.measure or sys.default_measure)(shot.x0, shot.T, shot.lam)
    size = float(meas.pop("size", np.nan))
    if not np.isfinite(size):
        size = _size(sys, meas["amplitude"])
    kw = dict(min_d_r=float("nan"), min_abs_v_r=float("nan"))
    kw.update(meas)
    return Orbit(
        value=float(shot.lam),
        period_s=float(shot.T),
        state0=shot.x0.copy(),
        multipliers=mult,
        stable=stable,
        label=label,
        residual=float(shot.residual),
        trivial_multiplier=triv,
        **kw,
    ), size


def _scale_for(sys: FlowSystem, size: float, T: float | None = None) -> np.ndarray:
    """The state scale of an orbit of this size (the system's units times the size)."""
    return sys.units * max(size, 1e-300)


def _measured_size(sys: FlowSystem, x0, T, lam) -> float:
    """The size of the motion from x0 over T (its largest deviation in the system's units)."""
    meas = (sys.measure or sys.default_measure)(np.asarray(x0, float), T, lam)
    size = float(meas.get("size", np.nan))
    return size if np.isfinite(size) else _size(sys, meas["amplitude"])


def shoot(sys: FlowSystem, x0, T, lam, *, scale=None, tol=1e-10, max_iter=30, direction=None) -> Orbit:
    """A periodic orbit of `sys` at parameter lam near (x0, T): Newton on the shooting function
    with the section through x0 across the flow.  Raises OrbitError when Newton fails."""
    x0 = np.asarray(x0, float)
    if scale is None:
        scale = _scale_for(sys, _measured_size(sys, x0, T, lam))
    sh = _Shooter(sys, scale, T, lam, 1.0)
    phase = sh.phase_row(x0, lam, direction)
    _, shot = _newton(sh, sh.pack(x0, T, lam), phase, free_param=False, tol=tol, max_iter=max_iter)
    return _orbit(sys, sh, shot)[0]
