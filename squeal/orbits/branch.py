"""Continuation of a branch of periodic orbits (pseudo-arclength) and its special points."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..linear.hopf import critical_eigenpair
from .shooting import FlowSystem, Orbit, OrbitError, _measured_size, _newton, _orbit, _scale_for, _Shooter
from .special import corrected, illinois, special_points


def _null_vector(J: np.ndarray) -> np.ndarray:
    _, _, Vt = np.linalg.svd(J)
    t = Vt[-1]
    return t / np.linalg.norm(t)


@dataclass
class BranchInfo:
    """Why a branch stopped, and its cost (returned by `continue_branch`)."""

    end: str  # boundary | max_points | step_failed | hopf (returned to a small orbit) | failed
    evaluations: int = 0


@dataclass(frozen=True)
class Continuation:
    """Settings of a pseudo-arclength continuation: at most `max_points` steps' orbits (the
    refined special points between them come on top); the step in
    the scaled unknowns starts at `ds`, grows (x1.5 after an easy correction) up to `ds_max` and
    halves after a failed one down to `ds_min`; the parameter moves at most `max_param_step` of
    the range per step (default 2 / max_points); Newton converges to `tol`; folds are refined to
    where the parameter turns unless `refine_folds` is off."""

    max_points: int = 100
    ds: float = 0.05
    ds_max: float = 0.3
    ds_min: float = 1e-6
    max_param_step: float | None = None
    tol: float = 1e-10
    refine_folds: bool = True

    @property
    def param_step(self) -> float:
        return 2.0 / self.max_points if self.max_param_step is None else self.max_param_step


def continue_branch(
    sys: FlowSystem,
    start: Orbit,
    lam_range: tuple[float, float],
    settings: Continuation = Continuation(),
    *,
    direction: float = +1.0,
    tangent: np.ndarray | None = None,
    start_label: str = "",
    size0: float | None = None,
    min_size: float = 0.0,
    phase_direction: np.ndarray | None = None,
) -> tuple[list[Orbit], BranchInfo]:
    """The branch of periodic orbits through the converged `start` (included, first), by
    pseudo-arclength continuation in the parameter within lam_range, until the range ends or
    settings.max_points.  direction +1 / -1: the sense of the parameter at the start (or, with
    `tangent` in scaled unknowns (z, tau, s), the initial tangent, as from a Hopf point).
    min_size: stop when the orbit shrinks below this size (back to a Hopf point)."""
    cs = settings
    lo, hi = float(min(lam_range)), float(max(lam_range))
    ev0 = sys.evaluations
    size = _measured_size(sys, start.state0, start.period_s, start.value) if size0 is None else size0
    sh = _Shooter(sys, _scale_for(sys, size, start.period_s), start.period_s, lo, hi - lo)
    u = sh.pack(start.state0, start.period_s, start.value)
    phase = sh.phase_row(start.state0, start.value, phase_direction)
    J = sh.assemble(*sh.derivatives(*sh.unpack(u), central=True)[1:], phase)
    t = _null_vector(J)
    if (t @ np.asarray(tangent, float) < 0) if tangent is not None else (t[-1] * direction < 0):
        t = -t  # the sense asked for (a Hopf start: away from the equilibrium)
    pts = [dataclasses.replace(start, label=start_label or start.label)]
    end = "max_points"
    step = cs.ds
    steps = 1  # the orbits of the continuation's steps (the refined special points come on top)
    while steps < cs.max_points:
        pred = _predict(u, t, min(step, cs.param_step / max(abs(t[-1]), 1e-12)), cs.ds_min)
        if pred is None:
            end = "boundary"
            break
        u_pred, step_eff, at_edge = pred
        try:
            shot = _correct(sh, u, u_pred, t, step_eff, phase, at_edge, cs.tol, J)
        except (OrbitError, np.linalg.LinAlgError):
            step *= 0.5
            if step < cs.ds_min:
                end = "step_failed"
                break
            continue
        orb, new_size = _orbit(sys, sh, shot)
        t_new = _null_vector(shot.J)
        if t_new @ t < 0:
            t_new = -t_new
        orb = _step_specials(sys, sh, phase, u, t, shot, t_new, pts, orb, cs, J)
        sh, u, phase, J, t = _rescaled(sys, sh, shot, new_size, t_new)
        pts.append(orb)
        steps += 1
        if at_edge:
            end = "boundary"
            break
        if min_size > 0 and new_size < min_size:
            end = "hopf"  # shrunk back to an equilibrium: the branch ends at a Hopf point
            if not pts[-1].label:
                pts[-1] = dataclasses.replace(pts[-1], label="hopf")
            break
        if shot.iterations <= 3:
            step = min(step * 1.5, cs.ds_max)
    return pts, BranchInfo(end, sys.evaluations - ev0)


def _step_specials(sys, sh, phase, u, t, shot, t_new, pts, orb, cs, J):
    """The special points between the last orbit of `pts` (at u, tangent t) and the step's
    `orb` (the corrected `shot`, tangent t_new): the refined ones appended to pts in order of
    arclength, the others' labels put on a neighbour; returns orb (labelled if so)."""
    sigma_b = float(t @ (sh.pack(shot.x0, shot.T, shot.lam) - u))
    found, left = special_points(sys, sh, phase, u, t, sigma_b, pts[-1], orb, cs.tol, J)
    if t[-1] * t_new[-1] < 0 and _turns_stability(pts[-1].multipliers, orb.multipliers):
        fold = _refine_fold(sys, sh, phase, u, t, sigma_b, t[-1], t_new[-1], cs.tol, J) if cs.refine_folds else None
        if fold is not None:
            found.append(fold)
        else:
            left.append(("fold", 1 if abs(t_new[-1]) < abs(t[-1]) else 0))
    for label, k in left:
        if k == 0 and not pts[-1].label:
            pts[-1] = dataclasses.replace(pts[-1], label=label)
        elif k == 1 and not orb.label:
            orb = dataclasses.replace(orb, label=label)
    pts.extend(o for _, o in sorted(found, key=lambda f: f[0]))
    return orb


def _predict(u, t, step_eff, ds_min):
    """The predictor u + step t, cut to the edge of the parameter range (scaled to [0, 1]) if it
    crosses it: (u_pred, step, at_edge), or None when the branch is at the edge already."""
    u_pred = u + step_eff * t
    s_pred = u_pred[-1]
    if 0.0 <= s_pred <= 1.0:
        return u_pred, step_eff, False
    edge = 1.0 if s_pred > 1.0 else 0.0
    frac = (edge - u[-1]) / (u_pred[-1] - u[-1])
    if frac * step_eff < ds_min or abs(edge - u[-1]) < 1e-12:
        return None
    step_eff *= frac
    return u + step_eff * t, step_eff, True


def _correct(sh, u, u_pred, t, step_eff, phase, at_edge, tol, J):
    """Newton on [G = 0, arclength] from the predictor; on the edge, the parameter fixed there."""
    if at_edge:
        row = np.zeros(len(u))
        row[-1] = 1.0
        return _newton(
            sh,
            u_pred,
            phase,
            free_param=True,
            arclength=(row, np.r_[u[:-1], 0.0], u_pred[-1]),
            tol=tol,
            max_move=max(0.5, 2 * step_eff),
            J=J,
        )[1]
    return _newton(
        sh,
        u_pred,
        phase,
        free_param=True,
        arclength=(t, u, step_eff),
        tol=tol,
        max_move=max(0.5 * step_eff, 1e-9) + 0.25 * step_eff,
        J=J,
    )[1]


def _rescaled(sys, sh, shot, new_size, t_new):
    """The unknowns rescaled for the next step (the state scale follows the orbit's size): the
    new shooter, the packed orbit, its phase row, and the Jacobian and tangent in the new
    scaling (from the same differences of the flow)."""
    new_scale = _scale_for(sys, new_size, shot.T)
    t_phys = t_new.copy()
    t_phys[: sys.n] *= sh.scale / new_scale
    t_phys /= np.linalg.norm(t_phys)
    sh = _Shooter(sys, new_scale, sh.T_ref, sh.lo, sh.width)
    u = sh.pack(shot.x0, shot.T, shot.lam)
    phase = sh.phase_row(shot.x0, shot.lam)
    J = sh.assemble(shot.M, shot.fT, shot.dlam, phase)
    t = _null_vector(J)
    if t @ t_phys < 0:
        t = -t
    return sh, u, phase, J, t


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


def _refine_fold(sys, sh, phase, u, t, step, g0, g1, tol, J):
    """(sigma, Orbit) where the parameter turns between u (tangent t, parameter component g0)
    and the orbit at arclength `step` along t (g1, of the other sign): the Illinois method on
    the arclength sigma, each trial a corrected orbit, its tangent's parameter component -> 0;
    None when a corrector fails."""

    def f(sigma):
        shot = corrected(sh, phase, u, t, sigma, tol, J)
        tn = _null_vector(shot.J)
        return float(tn[-1] if tn @ t >= 0 else -tn[-1]), (sigma, shot)

    try:
        out, _ = illinois(f, 0.0, step, g0, g1, xtol=1e-10 * step, max_iter=12, ftol=1e-9)
    except OrbitError:
        return None
    return out[0], dataclasses.replace(_orbit(sys, sh, out[1], "fold")[0], refined=True)


def hopf_start(
    sys: FlowSystem, lam_c: float, amplitude: float, lam_range, *, omega: float | None = None, tol: float = 1e-10
) -> tuple[Orbit, np.ndarray, float, np.ndarray]:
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
    direction = A @ qr  # the velocity at x_eq + a qr (linear part): the section's normal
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
