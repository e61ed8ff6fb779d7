"""Limit cycles: periodic orbits by shooting, their Floquet multipliers, and their branches.

A periodic orbit of x' = f(x, lam) is a zero of the shooting function

    G(x0, T) = (phi_T(x0, lam) - x0) / s                       (n equations)
    c . (x0 - x_ref) / s = 0                                   (phase condition: a section)

with phi the flow, s a diagonal scaling of the state and c = f(x_ref) / s the scaled
velocity at a reference point (the previous orbit's start, so the condition is the
hyperplane through it across the flow: a Poincare section that moves with the branch).
Newton (a chord method on the previous orbit's Jacobian, renewed by forward differences of
the flow when it stalls) solves it; at the converged orbit the monodromy matrix
M = d phi_T / d x0 is taken by central differences (truncation O(delta^2)), and gives the
Floquet multipliers (its eigenvalues), the tangent of the branch and the next chord.  One
multiplier is 1 (the direction f(x0) along the orbit); the orbit is stable when all others lie
inside the unit circle by more than the differences resolve (UNIT_TOL).  No saltation
matrices: the finite differences of the flow cross the events (separation, recontact, stick,
slip) as the compiled solver locates them, which is exact while the perturbed orbits keep
the same sequence of events; at a grazing or a stick onset the flow is not differentiable
and the multipliers there are only indicative (those points are labelled).

Continuation: pseudo-arclength in u = (x0 / s, T / T_ref, (lam - lo) / (hi - lo)), with the
tangent the null vector of the (n + 1) x (n + 2) Jacobian of G, a predictor along it, a
Newton corrector on [G = 0, t . (u - u_k) = ds], and a step that grows after easy corrections
and halves after failed ones.  The state scale s is one length per orbit (its size) times
fixed physical units (for the brake: m for x1..x3, m/rad for theta via the contact lever,
and those over the orbit's angular frequency for the velocities), updated between steps,
so that a step is a fixed fraction of the orbit's size and of the parameter range.

Everything is generic over a `FlowSystem` (a flow and a vector field), so that the method is
checked on normal forms with known orbits (tests/test_orbits.py) before the brake model;
`brake_system` builds the brake's from the compiled core (`_core.integrate`, with its events).
Labels along a branch: hopf (the start at a Hopf point), fold (the parameter turns while a real
multiplier passes +1; refined to where it turns), period_doubling (a multiplier crosses -1),
neimark_sacker (a complex pair crosses |mu| = 1), grazing (min d_r reaches 0: separation begins),
stick_onset (sticking begins or ends between neighbours, marked on the sticking orbit: a stick
event, or with tanh |v_r| < 3/epsilon somewhere on the orbit).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from . import _core
from ._compile import held_interrupts
from ._hopf import critical_eigenpair
from ._friction import law_fields
from ._linear import jacobian, linearise, onsets
from ._options import SolverOptions
from ._params import NAMES, Params

LABELS = ("", "hopf", "fold", "period_doubling", "neimark_sacker", "grazing", "stick_onset")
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
    equilibrium(lam) -> (n,) and jacobian(lam) -> (n, n): for a start at a Hopf point.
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
    # O(delta^2): the trivial multiplier within ~1e-8) or "forward" (n flows, about half the cost
    # of a branch point, the multipliers to ~sqrt of the flow's accuracy)
    monodromy: str = "central"

    def __post_init__(self):
        self.units = np.ones(self.n) if self.units is None else np.asarray(self.units, float)
        self.fd_cap = np.full(self.n, np.inf) if self.fd_cap is None else np.asarray(self.fd_cap, float)

    def states(self, x0, times, lam):
        self.evaluations += 1
        return np.asarray(self.flow(np.asarray(x0, float), np.asarray(times, float), float(lam)), float)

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
        """(phi_T(x0), M, f(phi_T), d phi_T / d lam) by differences of the flow: central (the
        monodromy, O(delta^2), delta 1e-5 of the orbit's size or larger where the flow's noise
        relative to the size would dominate) or forward (Newton's, delta ~ sqrt(noise))."""
        n = self.sys.n
        zmax = float(np.max(np.abs(x0 / self.scale)))
        central = central and self.sys.monodromy == "central"
        if central:
            delta = max(1e-5, 1e4 * self.sys.noise * zmax)
        else:
            delta = max(self.delta, np.sqrt(self.sys.noise * zmax))
        dT = self.delta * T
        X = self.sys.states(x0, [T - dT, T, T + dT], lam)
        xT = X[1]
        fT = (X[2] - X[0]) / (2 * dT)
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
        dlam = np.zeros(n)
        if with_param:
            hl = min(self.delta * self.width, self.sys.param_cap)
            dlam = (self.sys.states(x0, [T], lam + hl)[0] - xT) / hl
        return xT, M, fT, dlam


def _newton(sh: _Shooter, u, phase, *, free_param: bool, arclength=None, tol=1e-10, max_iter=20,
            max_move=None, J=None):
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
    return Orbit(value=float(shot.lam), period_s=float(shot.T), state0=shot.x0.copy(), multipliers=mult,
                 stable=stable, label=label, residual=float(shot.residual), trivial_multiplier=triv, **kw), size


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


# ---------------------------------------------------------------------------------------
# continuation
# ---------------------------------------------------------------------------------------
def _null_vector(J: np.ndarray) -> np.ndarray:
    _, _, Vt = np.linalg.svd(J)
    t = Vt[-1]
    return t / np.linalg.norm(t)


def _counts(mult: np.ndarray) -> tuple[int, int, int]:
    """(real multipliers > 1, real multipliers < -1, complex pairs outside) among the non-trivial."""
    k = int(np.argmin(np.abs(mult - 1.0)))
    m = np.delete(mult, k)
    out = np.abs(m) > 1.0 + UNIT_TOL
    real = np.abs(m.imag) <= 1e-6 * np.maximum(np.abs(m), 1e-300)
    return (int(np.sum(out & real & (m.real > 0))), int(np.sum(out & real & (m.real < 0))),
            int(np.sum(out & ~real) // 2))


@dataclass
class BranchInfo:
    """Why a branch stopped, and its cost (returned by `continue_branch`)."""
    end: str  # boundary | max_points | step_failed | hopf (returned to a small orbit) | failed
    evaluations: int = 0


def continue_branch(sys: FlowSystem, start: Orbit, lam_range: tuple[float, float], *, direction: float = +1.0,
                    tangent: np.ndarray | None = None, start_label: str = "", max_points: int = 100,
                    ds: float = 0.05, ds_max: float = 0.3, ds_min: float = 1e-6, max_param_step: float | None = None,
                    size0: float | None = None, tol: float = 1e-10, min_size: float = 0.0,
                    phase_direction: np.ndarray | None = None, refine_folds: bool = True
                    ) -> tuple[list[Orbit], BranchInfo]:
    """The branch of periodic orbits through the converged `start` (included, first), by
    pseudo-arclength continuation in the parameter within lam_range, until the range ends or
    max_points.  direction +1 / -1: the sense of the parameter at the start (or, with
    `tangent` in scaled unknowns (z, tau, s), the initial tangent, as from a Hopf point).
    max_param_step: the largest parameter change per step as a fraction of the range (default
    2 / max_points).  min_size: stop when the orbit shrinks below this size (back to a Hopf point)."""
    lo, hi = float(min(lam_range)), float(max(lam_range))
    width = hi - lo
    max_param_step = 2.0 / max_points if max_param_step is None else max_param_step
    ev0 = sys.evaluations
    size = size0
    if size is None:
        size = _measured_size(sys, start.state0, start.period_s, start.value)
    scale = _scale_for(sys, size, start.period_s)
    sh = _Shooter(sys, scale, start.period_s, lo, width)
    u = sh.pack(start.state0, start.period_s, start.value)
    phase = sh.phase_row(start.state0, start.value, phase_direction)
    x_s, T_s, lam_s = sh.unpack(u)
    J = sh.assemble(*sh.derivatives(x_s, T_s, lam_s, central=True)[1:], phase)
    t = _null_vector(J)
    if tangent is not None:  # the sense of the given tangent (a Hopf start: away from the equilibrium)
        if t @ np.asarray(tangent, float) < 0:
            t = -t
    elif t[-1] * direction < 0:
        t = -t
    pts = [dataclasses.replace(start, label=start_label or start.label)]
    tangents = [t[-1]]
    end = "max_points"
    step = ds
    while len(pts) < max_points:
        # keep the parameter step within max_param_step
        step_eff = min(step, max_param_step / max(abs(t[-1]), 1e-12))
        u_pred = u + step_eff * t
        s_pred = u_pred[-1]
        at_edge = False
        if s_pred > 1.0 or s_pred < 0.0:
            edge = 1.0 if s_pred > 1.0 else 0.0
            frac = (edge - u[-1]) / (u_pred[-1] - u[-1])
            if frac * step_eff < ds_min or abs(edge - u[-1]) < 1e-12:
                end = "boundary"
                break
            step_eff *= frac
            u_pred = u + step_eff * t
            at_edge = True
        try:
            if at_edge:
                # a last point on the edge: the parameter fixed there
                row = np.zeros(len(u))
                row[-1] = 1.0
                u_new, shot = _newton(sh, u_pred, phase, free_param=True, arclength=(row, np.r_[u[:-1], 0.0], u_pred[-1]),
                                      tol=tol, max_move=max(0.5, 2 * step_eff), J=J)
            else:
                u_new, shot = _newton(sh, u_pred, phase, free_param=True, arclength=(t, u, step_eff), tol=tol,
                                      max_move=max(0.5 * step_eff, 1e-9) + 0.25 * step_eff, J=J)
        except (OrbitError, np.linalg.LinAlgError):
            step *= 0.5
            if step < ds_min:
                end = "step_failed"
                break
            continue
        orb, new_size = _orbit(sys, sh, shot)
        t_new = _null_vector(shot.J)
        if t_new @ t < 0:
            t_new = -t_new
        if t[-1] * t_new[-1] < 0 and _turns_stability(pts[-1].multipliers, orb.multipliers):
            fold = _refine_fold(sys, sh, phase, u, t, step_eff, t[-1], t_new[-1], tol, J) if refine_folds else None
            if fold is not None:
                pts.append(fold)
                tangents.append(0.0)
            elif abs(t_new[-1]) < abs(t[-1]):
                orb = dataclasses.replace(orb, label="fold")
            elif not pts[-1].label:
                pts[-1] = dataclasses.replace(pts[-1], label="fold")
        # rescale the unknowns for the next step: the state scale follows the orbit's size
        new_scale = _scale_for(sys, new_size, shot.T)
        sh_new = _Shooter(sys, new_scale, sh.T_ref, lo, width)
        t_phys = t_new.copy()
        t_phys[: sys.n] *= sh.scale / new_scale
        t_phys /= np.linalg.norm(t_phys)
        sh = sh_new
        u = sh.pack(shot.x0, shot.T, shot.lam)
        phase = sh.phase_row(shot.x0, shot.lam)
        # the Jacobian and the tangent in the new scaling (from the same differences of the flow)
        J = sh.assemble(shot.M, shot.fT, shot.dlam, phase)
        t = _null_vector(J)
        if t @ t_phys < 0:
            t = -t
        pts.append(orb)
        tangents.append(t[-1])
        if at_edge:
            end = "boundary"
            break
        if min_size > 0 and new_size < min_size:
            end = "hopf"  # shrunk back to an equilibrium: the branch ends at a Hopf point
            if not pts[-1].label:
                pts[-1] = dataclasses.replace(pts[-1], label="hopf")
            break
        if shot.iterations <= 3:
            step = min(step * 1.5, ds_max)
    return _label(pts, tangents), BranchInfo(end, sys.evaluations - ev0)


FOLD_RESOLUTION = 1e-4  # a fold's neighbours have a real multiplier this far on either side of 1


def _turns_stability(ma: np.ndarray, mb: np.ndarray) -> bool:
    """A real non-trivial multiplier passes +1 between two orbits, resolved beyond the
    differences' noise (near a Hopf point the multiplier is 1 within it, and the parameter's
    direction along the branch is noise: no fold there)."""
    def real_near_one(m):
        k = int(np.argmin(np.abs(m - 1.0)))
        m = np.delete(m, k)
        real = m[(np.abs(m.imag) <= 1e-6 * np.maximum(np.abs(m), 1e-300)) & (m.real > 0)].real
        return real
    ra, rb = real_near_one(ma), real_near_one(mb)
    out_a = int(np.sum(ra > 1 + FOLD_RESOLUTION))
    out_b = int(np.sum(rb > 1 + FOLD_RESOLUTION))
    unresolved = np.any(np.abs(ra - 1) < FOLD_RESOLUTION) or np.any(np.abs(rb - 1) < FOLD_RESOLUTION)
    return out_a != out_b and not unresolved


def _label(pts: list[Orbit], tangents: list[float]) -> list[Orbit]:
    """Labels at the special points between neighbours (a start label is kept)."""
    out = list(pts)

    def put(k, lab):
        if not out[k].label:
            out[k] = dataclasses.replace(out[k], label=lab)

    for i in range(len(pts) - 1):
        a, b = pts[i], pts[i + 1]
        ca, cb = _counts(a.multipliers), _counts(b.multipliers)
        if ca[1] != cb[1]:
            put(i + 1, "period_doubling")
        if ca[2] != cb[2]:
            put(i + 1, "neimark_sacker")
        if np.isfinite(a.min_d_r) and np.isfinite(b.min_d_r) and (a.min_d_r > 0) != (b.min_d_r > 0):
            put(i + 1 if b.min_d_r <= 0 else i, "grazing")
        if a.sticks != b.sticks:
            put(i + 1 if b.sticks else i, "stick_onset")
    return out


def _refine_fold(sys, sh, phase, u, t, step, g0, g1, tol, J, iters=12):
    """The orbit where the parameter turns between u (tangent t, parameter component g0) and
    the point at arclength `step` along t (g1, of the other sign): the Illinois method on the
    arclength sigma, each trial a corrected orbit; its tangent's parameter component -> 0."""
    a, b, fa, fb = 0.0, step, g0, g1
    side = 0
    best = None
    for _ in range(iters):
        c = (a * fb - b * fa) / (fb - fa)
        if not (a < c < b):
            c = 0.5 * (a + b)
        try:
            _, shot = _newton(sh, u + c * t, phase, free_param=True, arclength=(t, u, c), tol=tol, J=J)
        except OrbitError:
            return None
        tn = _null_vector(shot.J)
        if tn @ t < 0:
            tn = -tn
        fc = tn[-1]
        best = shot
        if abs(fc) < 1e-9:
            break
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
        if b - a < 1e-10 * step:
            break
    return _orbit(sys, sh, best, "fold")[0]


def hopf_start(sys: FlowSystem, lam_c: float, amplitude: float, lam_range, *, omega: float | None = None,
               tol: float = 1e-10) -> tuple[Orbit, np.ndarray, float, np.ndarray]:
    """The first orbit of the branch born at the Hopf point lam_c: a small orbit of `amplitude`
    (size in the system's units) along the critical eigenvector, corrected by Newton with the
    parameter free and the size fixed along the eigenvector.  Returns the orbit, the tangent
    for `continue_branch` (scaled unknowns), the scale size, and the phase direction."""
    x_eq = sys.equilibrium(lam_c)
    A = sys.jacobian(lam_c)
    w, q = critical_eigenpair(A, omega)
    # the phase of q that puts the start where the velocity is largest (a section across the flow)
    q = q / q[np.argmax(np.abs(q) / sys.units)]
    qr = q.real
    size_q = float(np.max(np.abs(q) / sys.units))
    qr = qr / size_q  # size 1 in the system's units (the orbit x_eq + a Re(q e^{i w t}) has size a)
    T = 2 * np.pi / w
    lo, hi = float(min(lam_range)), float(max(lam_range))
    scale = _scale_for(sys, amplitude, T)
    sh = _Shooter(sys, scale, T, lo, hi - lo)
    direction = (A @ qr)  # the velocity at x_eq + a qr (linear part): the section's normal
    phase = sh.phase_row(x_eq, lam_c, direction)
    u0 = sh.pack(x_eq, T, lam_c)
    tq = np.r_[qr / sh.scale * amplitude, 0.0, 0.0]
    tq /= np.linalg.norm(tq)
    # fix the projection on the eigenvector: t . (u - u_eq) = |a qr / scale|
    d = np.linalg.norm(qr / sh.scale * amplitude)
    u_pred = u0 + d * tq
    _, shot = _newton(sh, u_pred, phase, free_param=True, arclength=(tq, u0, d), tol=tol)
    orb, size = _orbit(sys, sh, shot, "hopf")
    orb = dataclasses.replace(orb, value=float(shot.lam))
    return orb, tq, size, direction


# ---------------------------------------------------------------------------------------
# the brake model
# ---------------------------------------------------------------------------------------
SHOOT_RTOL = 1e-10  # the shooting's integration tolerances (tighter of these and the options')
SHOOT_ATOL = 1e-16
MEASURE_SAMPLES = 2000  # samples per period for the amplitude, min d_r, min v_r
TANH_FD_PARAM = 1e-3  # tanh: the largest difference step of v0 (when continued), times 1/epsilon
COALESCENCE_RTOL = 1e-3  # an onset whose two nearest eigenvalues are this close (relative) is a coalescence
STICK_EPS = 3.0  # tanh: |v_r| < STICK_EPS / epsilon counts as sticking


def _point(p: Params, law, parameter: str | None, value: float):
    """(params, law) with the continued parameter set to value (a model parameter or a friction
    coefficient)."""
    if parameter is None:
        return p, law
    if parameter in NAMES:
        return p.replace(**{parameter: float(value)}), law
    if parameter in law_fields(law.name):
        return p, dataclasses.replace(law, **{parameter: float(value)})
    raise KeyError(f"{parameter!r}: not a model parameter ({', '.join(NAMES)}) nor a coefficient of the "
                   f"{law.name} law ({', '.join(law_fields(law.name))})")


def _value(p: Params, law, parameter: str | None) -> float:
    if parameter is None:
        return float("nan")
    return float(getattr(p, parameter) if parameter in NAMES else getattr(law, parameter))


def brake_system(p: Params, law, options: SolverOptions = SolverOptions(), parameter: str | None = None,
                 omega: float | None = None, rtol: float | None = None, atol: float | None = None,
                 monodromy: str = "central") -> FlowSystem:
    """The brake model (Eq. 1-2 with the compiled core and its events) as a FlowSystem in the
    continued `parameter`.  options: regularization and epsilon as in a transient, the
    tolerances tightened to SHOOT_RTOL / SHOOT_ATOL unless given.  omega [rad/s]: the angular
    frequency that makes velocities comparable with displacements in the scaling (default: the
    least stable CEA mode's)."""
    from ._transient import equilibrium_state
    rtol = min(float(options.rtol), SHOOT_RTOL) if rtol is None else float(rtol)
    atol = min(float(options.atol), SHOOT_ATOL) if atol is None else float(atol)
    reg = _core.TANH if options.regularization == "tanh" else _core.SWITCH
    eps = float(options.epsilon)
    max_events = min(int(options.max_events), 100_000)
    control = _core.Control(rtol, atol, -1.0, int(options.max_steps), max_events, 1e4 * float(p.l0))
    cache: dict[float, Any] = {}

    def model(lam):
        m = cache.get(lam)
        if m is None:
            pp, ll = _point(p, law, parameter, lam)
            m = _core.Model(pp.as_array(), ll.law_id, ll.core_coeffs(), reg, eps)
            if len(cache) > 8:
                cache.clear()
            cache[lam] = m
        return m

    def integrate(x0, times, lam):
        m = model(lam)
        c, f = _core.initial_modes(x0, m)
        with held_interrupts():
            return _core.integrate(x0, c, f, 0.0, float(times[-1]), m, control, times)

    def flow(x0, times, lam):
        r = integrate(x0, times, lam)
        if r.status != _core.OK or len(r.samples) < len(times):
            return np.full((len(times), 8), np.nan)
        return r.samples

    def rhs(x, lam):
        m = model(lam)
        c, f = _core.initial_modes(x, m)
        return _core.rhs_value(np.asarray(x, float), m, c, f)

    def equilibrium(lam):
        return equilibrium_state(*_point(p, law, parameter, lam))

    def jac(lam):
        return jacobian(linearise(*_point(p, law, parameter, lam)))

    lever = max(abs(float(p.e)), 0.5 * float(p.h))
    if omega is None:
        lam_ = np.linalg.eigvals(jac(_value(p, law, parameter)))
        omega = float(np.abs(lam_[np.argmax(lam_.real)].imag)) or float(np.max(np.abs(lam_.imag)))
    units = np.r_[1.0, 1.0, 1.0, 1.0 / lever, omega, omega, omega, omega / lever]

    def measure(x0, T, lam):
        times = T * np.arange(1, MEASURE_SAMPLES + 1) / MEASURE_SAMPLES
        r = integrate(np.asarray(x0, float), times, lam)
        eq = equilibrium(lam)
        if r.status != _core.OK or len(r.samples) < len(times):
            nan = float("nan")
            return {"amplitude": np.full(4, nan), "min_d_r": nan, "min_abs_v_r": nan, "min_v_r": nan, "size": nan}
        Y = np.vstack([x0, r.samples])
        dev = np.max(np.abs(Y - eq), axis=0)
        kinds = r.event_kind
        n_sep = int(np.sum(kinds == _core.SEPARATION))
        n_stick = int(np.sum(kinds == _core.STICK))
        n_rev = int(np.sum(kinds == _core.REVERSAL))
        d = r.derived
        min_d_r = float(d[:, 0].min())
        min_v = float(d[:, 1].min())
        min_abs_v = float(np.abs(d[:, 1]).min())
        if n_sep and min_d_r > 0:  # a separation between samples
            min_d_r = 0.0
        if (n_stick or n_rev) and min_v > 0:
            min_v = 0.0
        if n_stick:
            min_abs_v = 0.0
        sticks = n_stick > 0 if reg == _core.SWITCH else min_abs_v < STICK_EPS / eps
        return {"amplitude": dev[:4], "min_d_r": min_d_r, "min_abs_v_r": min_abs_v, "min_v_r": min_v,
                "n_separations": n_sep, "n_sticks": n_stick, "sticks": bool(sticks), "size": float(np.max(dev / units))}

    cap = np.full(8, np.inf)
    param_cap = np.inf
    if reg == _core.TANH and parameter == "v0":
        # v0 shifts v_r, which changes the friction on the scale 1/epsilon where the orbit creeps:
        # the parameter's difference step well inside it (1e-7 of the range is not, for v0 in m/s)
        param_cap = TANH_FD_PARAM / eps
    return FlowSystem(n=8, flow=flow, rhs=rhs, units=units, measure=measure, equilibrium=equilibrium, jacobian=jac,
                      noise=rtol, fd_cap=cap, param_cap=param_cap, monodromy=monodromy)


def find_orbit(p: Params, law, options: SolverOptions, guess_state, guess_period, *, parameter: str | None = None,
               tol: float = 1e-10, system: FlowSystem | None = None) -> Orbit:
    """The periodic orbit of the brake model at (p, law) near the state `guess_state` (8,) and
    period `guess_period` [s]: shooting with the compiled solver, Newton, the section through
    the guess across the flow.  `parameter` only names what Orbit.value reports.  Raises
    OrbitError when Newton fails."""
    sys = system or brake_system(p, law, options, parameter)
    lam = _value(p, law, parameter)
    o = shoot(sys, np.asarray(guess_state, float), float(guess_period), lam if parameter else 0.0, tol=tol)
    return dataclasses.replace(o, value=lam)


def settled_orbit_guess(p: Params, law, options: SolverOptions, *, t_settle: float, initial=None,
                        y0=None) -> tuple[np.ndarray, float, Any]:
    """A point on the motion a long transient settles to, and its period: the transient from
    `initial` offsets (default x1 = 1e-6 m, the paper's studies) run for t_settle; the section is
    the maximum of the position (x1..x3, theta as a length) that moves most over the last
    quarter (where its velocity changes sign from + to -, mostly in slip and in contact).  The
    period is the mean spacing of the last few sections; a period-k motion gives its base."""
    from ._transient import simulate
    n_out = 20000
    o = dataclasses.replace(options.solver_options() if hasattr(options, "solver_options") else options,
                            t_end=float(t_settle), output_rate=n_out / float(t_settle))
    r = simulate(p, law, o, initial=initial if initial is not None or y0 is not None else {"x1": 1e-6}, y0=y0)
    if not r.ok:
        raise OrbitError(f"the settling transient failed: {r.status}: {r.message}")
    tail = r.y[-n_out // 4:]
    t = r.t[-n_out // 4:]
    lever = max(abs(float(p.e)), 0.5 * float(p.h))
    w = np.r_[1.0, 1.0, 1.0, lever]
    k = int(np.argmax(np.ptp(tail[:, :4] * w, axis=0)))
    v = tail[:, 4 + k]
    idx = np.nonzero((v[:-1] > 0) & (v[1:] <= 0))[0]
    # keep the crossings near the top of the motion (a pair of local maxima per period is
    # possible; take the larger ones)
    x = tail[:, k]
    if len(idx) < 3:
        raise OrbitError("the settled transient shows fewer than 3 periods in its last quarter: "
                         "raise t_settle or the motion has no period")
    top = x[idx] > x.min() + 0.5 * np.ptp(x)
    idx = idx[top]
    if len(idx) < 3:
        raise OrbitError("the settled transient has no clear maximum per period")
    # linear interpolation of the zero of v
    tc = t[idx] + (t[idx + 1] - t[idx]) * v[idx] / (v[idx] - v[idx + 1])
    T = float(np.mean(np.diff(tc[-4:])))
    # the state at the last crossing: integrate from the sample before it to the crossing
    j = idx[-1]
    sys = brake_system(p, law, options)
    y = sys.flow(r.y[-n_out // 4 + j], np.array([tc[-1] - t[j]]), 0.0)[0] if tc[-1] > t[j] else r.y[-n_out // 4 + j]
    return y, T, r


def continue_orbits(p: Params, law, options: SolverOptions, parameter: str, range: tuple[float, float], *,
                    start: str = "onset", max_points: int = 100, t_settle: float | None = None,
                    initial=None, amplitude: float = 1e-2, onset_grid: int = 161, ds: float = 0.05,
                    ds_max: float = 0.3, max_param_step: float | None = None, tol: float = 1e-10,
                    monodromy: str = "central", return_info: bool = False):
    """Branches of periodic orbits of the brake model in `parameter` over `range` (SI).

    start="onset": one branch from each Hopf point that `squeal.onsets` finds along the
      parameter on a grid of `onset_grid` values over the range: the first orbit lies along
      the critical eigenvector with size `amplitude` times the static compression d_r*
      (label hopf), the branch goes on away from the equilibrium, both senses of the
      parameter as the branch turns, until the range ends or max_points.
    start="transient": one branch from the motion a transient settles to at range[0] (from
      `initial`, default options.initial (a TransientSpec's) or x1 = 1e-6 m, for t_settle s,
      default options.t_end), continued
      towards range[1].
    monodromy: "central" (default) or "forward" differences for the multipliers (see FlowSystem).
    A branch ends where the range ends, after max_points, where a step fails, or where its orbit
    shrinks below half the start's size (back to a Hopf point: that orbit is labelled hopf).
    A branch is a list of Orbit in order along it.  With return_info, also a list of
    BranchInfo (why each stopped, the flow evaluations) and, for a start that failed, why."""
    if start not in ("onset", "transient"):
        raise ValueError(f"start must be 'onset' or 'transient', not {start!r}")
    a, b = float(range[0]), float(range[1])
    if not a != b:
        raise ValueError("the range must have two different ends")
    branches: list[list[Orbit]] = []
    infos: list[Any] = []
    if initial is None:  # a TransientSpec's offsets (the [transient] section of a study)
        initial = dict(getattr(options, "initial", None) or {}) or None
    p0, law0 = _point(p, law, parameter, a)
    if start == "transient":
        try:
            y, T, _ = settled_orbit_guess(p0, law0, options, t_settle=float(t_settle or options.t_end), initial=initial)
            sys = brake_system(p, law, options, parameter, omega=2 * np.pi / T, monodromy=monodromy)
            first = shoot(sys, y, T, a, tol=tol)
            d0 = float(linearise(p0, law0).F_c / p0.k_c)
            br, info = continue_branch(sys, first, (a, b), direction=np.sign(b - a), max_points=max_points, ds=ds,
                                       ds_max=ds_max, max_param_step=max_param_step, tol=tol,
                                       min_size=0.5 * amplitude * d0)
            branches.append(br)
            infos.append(info)
        except OrbitError as err:
            infos.append(BranchInfo(f"failed: {err}"))
        return (branches, infos) if return_info else branches
    grid = np.linspace(a, b, onset_grid)

    def point(v):
        v = np.asarray(v, float)
        if parameter in NAMES:
            return p.replace(**{parameter: v}), law
        return p, dataclasses.replace(law, **{parameter: v})

    for on in onsets(point, grid):
        pc, lc = _point(p, law, parameter, on.value)
        lin = linearise(pc, lc)
        d0 = float(lin.F_c / pc.k_c)
        w = 2 * np.pi * on.frequency_hz
        ev = np.linalg.eigvals(jacobian(lin))
        near = np.sort(np.abs(ev - 1j * w))
        if near[1] < COALESCENCE_RTOL * w:
            # two modes merge at the onset (the undamped flutter of the Coulomb CEA set): no Hopf
            # point, and below it the linear regime's orbits form families, not isolated orbits
            infos.append(BranchInfo(f"failed at the onset {on.value:.6g}: a coalescence of two modes, not a Hopf "
                                    "point (an undamped model: its orbits are not isolated; give it damping)"))
            continue
        sys = brake_system(p, law, options, parameter, omega=w, monodromy=monodromy)
        try:
            first, tq, size, pdir = hopf_start(sys, on.value, amplitude * d0, (a, b), omega=w, tol=tol)
            br, info = continue_branch(sys, first, (a, b), tangent=tq, size0=size, start_label="hopf",
                                       max_points=max_points, ds=ds, ds_max=ds_max, max_param_step=max_param_step,
                                       tol=tol, min_size=0.5 * size)
            branches.append(br)
            infos.append(info)
        except OrbitError as err:
            infos.append(BranchInfo(f"failed at the onset {on.value:.6g}: {err}"))
    return (branches, infos) if return_info else branches
