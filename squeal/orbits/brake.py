"""The brake model's periodic orbits: its flow as a `FlowSystem`, orbits found from a settled run,
and branches continued in a model parameter."""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np

from .._interrupts import held_interrupts
from ..linear.stability import jacobian, linearise, onsets
from ..model.friction import law_fields
from ..model.params import NAMES, Params
from ..transient import core as _core
from ..transient.options import SolverOptions
from .branch import BranchInfo, Continuation, continue_branch, hopf_start
from .shooting import FlowSystem, Orbit, OrbitError, shoot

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
    raise KeyError(
        f"{parameter!r}: not a model parameter ({', '.join(NAMES)}) nor a coefficient of the "
        f"{law.name} law ({', '.join(law_fields(law.name))})"
    )


def _value(p: Params, law, parameter: str | None) -> float:
    if parameter is None:
        return float("nan")
    return float(getattr(p, parameter) if parameter in NAMES else getattr(law, parameter))


def _control(p: Params, options: SolverOptions, rtol: float | None, atol: float | None):
    """`brake_system`'s integration settings: (rtol, regularization, epsilon, the core's
    Control), the tolerances tightened to SHOOT_RTOL / SHOOT_ATOL unless given."""
    rtol = min(float(options.rtol), SHOOT_RTOL) if rtol is None else float(rtol)
    atol = min(float(options.atol), SHOOT_ATOL) if atol is None else float(atol)
    reg = _core.TANH if options.regularization == "tanh" else _core.SWITCH
    eps = float(options.epsilon)
    max_events = min(int(options.max_events), 100_000)
    control = _core.Control(rtol, atol, -1.0, int(options.max_steps), max_events, 1e4 * float(p.l0))
    return rtol, reg, eps, control


def _model_of(p: Params, law, parameter: str | None, reg: int, eps: float):
    """lam -> the core's Model at the continued parameter's value lam (a few kept: the
    shooting asks for the same value many times)."""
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

    return model


def _core_flows(model, control):
    """The compiled core's flows for a FlowSystem, each at the parameter value lam: integrate
    (the core's Integration at `times`), flow (the states at `times`, NaN where it failed),
    variational (the monodromy over T, NaN where it failed) and rhs (the vector field)."""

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

    def variational(x0, T, lam):
        m = model(lam)
        c, f = _core.initial_modes(x0, m)
        with held_interrupts():
            r = _core.integrate_variational(x0, c, f, 0.0, float(T), m, control)
        return r.phi if r.status == _core.OK else np.full((8, 8), np.nan)

    def rhs(x, lam):
        m = model(lam)
        c, f = _core.initial_modes(x, m)
        return _core.rhs_value(np.asarray(x, float), m, c, f)

    return integrate, flow, variational, rhs


def _units(p: Params, A: np.ndarray, omega: float | None) -> np.ndarray:
    """The scaling of the 8 states: displacements (theta times the lever) and velocities over
    omega [rad/s] (default: the least stable mode's of the Jacobian A)."""
    lever = max(abs(float(p.e)), 0.5 * float(p.h))
    if omega is None:
        lam_ = np.linalg.eigvals(A)
        omega = float(np.abs(lam_[np.argmax(lam_.real)].imag)) or float(np.max(np.abs(lam_.imag)))
    return np.r_[1.0, 1.0, 1.0, 1.0 / lever, omega, omega, omega, omega / lever]


def brake_system(
    p: Params,
    law,
    options: SolverOptions = SolverOptions(),
    parameter: str | None = None,
    omega: float | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    monodromy: str = "saltation",
) -> FlowSystem:
    """The brake model (Eq. 1-2 with the compiled core and its events) as a FlowSystem in the
    continued `parameter`.  options: regularization and epsilon as in a transient, the
    tolerances tightened to SHOOT_RTOL / SHOOT_ATOL unless given.  omega [rad/s]: the angular
    frequency that makes velocities comparable with displacements in the scaling (default: the
    least stable CEA mode's).  monodromy: "saltation" (the variational flow of the compiled
    core with the saltation matrices of its events), "central" or "forward" differences."""
    from ..transient.solver import equilibrium_state

    rtol, reg, eps, control = _control(p, options, rtol, atol)
    model = _model_of(p, law, parameter, reg, eps)
    integrate, flow, variational, rhs = _core_flows(model, control)

    def equilibrium(lam):
        return equilibrium_state(*_point(p, law, parameter, lam))

    def jac(lam):
        return jacobian(linearise(*_point(p, law, parameter, lam)))

    units = _units(p, jac(_value(p, law, parameter)) if omega is None else None, omega)

    def measure(x0, T, lam):
        return _measure(integrate, model(lam), equilibrium(lam), np.asarray(x0, float), T, lam, reg, eps, units)

    param_cap = np.inf
    if reg == _core.TANH and parameter == "v0":
        # v0 shifts v_r, which changes the friction on the scale 1/epsilon where the orbit creeps:
        # the parameter's difference step well inside it (1e-7 of the range is not, for v0 in m/s)
        param_cap = TANH_FD_PARAM / eps
    return FlowSystem(
        n=8,
        flow=flow,
        rhs=rhs,
        units=units,
        measure=measure,
        equilibrium=equilibrium,
        jacobian=jac,
        noise=rtol,
        fd_cap=np.full(8, np.inf),
        param_cap=param_cap,
        monodromy=monodromy,
        variational=variational,
    )


def _measure(integrate, m, eq, x0, T, lam, reg: int, eps: float, units) -> dict:
    """`brake_system`'s measure of the orbit from x0 with period T (the Model m, equilibrium
    eq): `_orbit_measures` of one period, and the test functions of sticking and of reversal
    (exact model: from the states at the arrivals at v_r = 0, integrated again to those times)."""
    times = T * np.arange(1, MEASURE_SAMPLES + 1) / MEASURE_SAMPLES
    r = integrate(x0, times, lam)
    out = _orbit_measures(r, x0, eq, len(times), reg, eps, units)
    v_scale = out.pop("amplitude_dx1", float("nan"))
    if reg == _core.SWITCH and r.status == _core.OK:
        arrivals = np.unique(r.event_t[(r.event_kind == _core.STICK) | (r.event_kind == _core.REVERSAL)])
        at = integrate(x0, arrivals, lam).samples if len(arrivals) else np.empty((0, 8))
        out["stick_test"], out["reversal_test"] = _slip_tests(_arrival_margins(at, m), out["min_v_r"], v_scale)
    elif reg == _core.TANH:  # it creeps below STICK_EPS / eps; v_r changes sign where it reverses
        out["stick_test"] = 1.0 - out["min_abs_v_r"] * eps / STICK_EPS
        out["reversal_test"] = out["min_v_r"] / v_scale
    return out


def _arrival_margins(at: np.ndarray, m) -> np.ndarray:
    """The exact model's friction margins (mu_s F_c - abs(F_stick)) / (mu_s F_c) at the arrivals
    at v_r = 0 (the states `at`, one a row, in contact): >= 0 where the pad sticks there, < 0
    where it slips on, reversed (`stick_or_slip`)."""
    pd = _core.with_derived(m.p)
    mus = _core.mu_of(m.law, m.lp, 0.0)
    out = []
    for y in at:
        fc = _core.contact_force(pd[_core.K_C], pd[_core.C_C], _core.d_r(y, pd), _core.d_r_rate(y, pd), True)
        if fc > 0:
            out.append((mus * fc - abs(_core.stick_force(y, pd, fc))) / (mus * fc))
    return np.asarray(out, float)


def _slip_tests(margins: np.ndarray, min_v_r: float, v_scale: float) -> tuple[float, float]:
    """(stick_test, reversal_test) of one period of the exact model from its arrival margins:
    the largest (> 0: it sticks somewhere) and the smallest (< 0: it reverses somewhere); with
    no arrival at v_r = 0, -+ min_v_r / v_scale (the scale: the amplitude of dx1).  Both are
    continuous through their zero: as a margin falls to 0 the sticking phase (or the backward
    slip) there shrinks to nothing."""
    if len(margins) == 0:
        v = float(min_v_r) / max(float(v_scale), 1e-300)
        return -v, v
    return float(margins.max()), float(margins.min())


def _periodic_min(y: np.ndarray) -> float:
    """The smallest value of a smooth periodic signal sampled uniformly over one period: the
    vertex of the parabola through the smallest sample and its neighbours (error O(h^4) in the
    sample spacing h, against O(h^2) for the smallest sample)."""
    k = int(np.argmin(y))
    a, b, c = y[k - 1], y[k], y[(k + 1) % len(y)]
    curv = a - 2 * b + c
    if not curv > 0:
        return float(b)
    return float(min(b, b - (c - a) ** 2 / (8 * curv)))


def _orbit_measures(r, x0, eq, n_times: int, reg: int, eps: float, units: np.ndarray) -> dict:
    """What `brake_system`'s measure reports of one period integrated from x0 (`r`, the core's
    Integration at MEASURE_SAMPLES times): the largest deviation of each DOF from the
    equilibrium `eq`, min d_r, min |v_r| and min v_r (an event between samples counts: a
    separation makes min d_r 0, a stick or reversal min v_r 0), the events, whether it sticks,
    and its size in `units`."""
    if r.status != _core.OK or len(r.samples) < n_times:
        nan = float("nan")
        return {"amplitude": np.full(4, nan), "min_d_r": nan, "min_abs_v_r": nan, "min_v_r": nan, "size": nan}
    Y = np.vstack([x0, r.samples])
    dev = np.max(np.abs(Y - eq), axis=0)
    kinds = r.event_kind
    n_sep = int(np.sum(kinds == _core.SEPARATION))
    n_stick = int(np.sum(kinds == _core.STICK))
    n_rev = int(np.sum(kinds == _core.REVERSAL))
    d = r.derived  # at T (1..n) / n: periodic, for the parabolic minima of the smooth signals
    min_d_r = _periodic_min(d[:, 0])  # d_r is C1 through the events (the velocities are continuous)
    if reg == _core.TANH:  # v_r is smooth; with exact stick-slip it has kinks (stick), so the samples
        min_v, min_abs_v = _periodic_min(d[:, 1]), max(_periodic_min(np.abs(d[:, 1])), 0.0)
    else:
        min_v, min_abs_v = float(d[:, 1].min()), float(np.abs(d[:, 1]).min())
    if n_sep and min_d_r > 0:  # a separation between samples
        min_d_r = 0.0
    if (n_stick or n_rev) and min_v > 0:
        min_v = 0.0
    if n_stick:
        min_abs_v = 0.0
    sticks = n_stick > 0 if reg == _core.SWITCH else min_abs_v < STICK_EPS / eps
    return {
        "amplitude": dev[:4],
        "min_d_r": min_d_r,
        "min_abs_v_r": min_abs_v,
        "min_v_r": min_v,
        "n_separations": n_sep,
        "n_sticks": n_stick,
        "sticks": bool(sticks),
        "size": float(np.max(dev / units)),
        "amplitude_dx1": float(dev[4]),
    }


def find_orbit(
    p: Params,
    law,
    options: SolverOptions,
    guess_state,
    guess_period,
    *,
    parameter: str | None = None,
    tol: float = 1e-10,
    system: FlowSystem | None = None,
) -> Orbit:
    """The periodic orbit of the brake model at (p, law) near the state `guess_state` (8,) and
    period `guess_period` [s]: shooting with the compiled solver, Newton, the section through
    the guess across the flow.  `parameter` only names what Orbit.value reports.  Raises
    OrbitError when Newton fails."""
    sys = system or brake_system(p, law, options, parameter)
    lam = _value(p, law, parameter)
    o = shoot(sys, np.asarray(guess_state, float), float(guess_period), lam if parameter else 0.0, tol=tol)
    return dataclasses.replace(o, value=lam)


def settled_orbit_guess(
    p: Params, law, options: SolverOptions, *, t_settle: float, initial=None, y0=None
) -> tuple[np.ndarray, float, Any]:
    """A point on the motion a long transient settles to, and its period: the transient from
    `initial` offsets (default x1 = 1e-6 m, the paper's studies) run for t_settle; the section is
    the maximum of the position (x1..x3, theta as a length) that moves most over the last
    quarter (where its velocity changes sign from + to -, mostly in slip and in contact).  The
    period is the mean spacing of the last few sections; a period-k motion gives its base."""
    from ..transient.solver import simulate

    n_out = 20000
    o = dataclasses.replace(
        options.solver_options() if hasattr(options, "solver_options") else options,
        t_end=float(t_settle),
        output_rate=n_out / float(t_settle),
    )
    r = simulate(p, law, o, initial=initial if initial is not None or y0 is not None else {"x1": 1e-6}, y0=y0)
    if not r.ok:
        raise OrbitError(f"the settling transient failed: {r.status}: {r.message}")
    tail = r.y[-n_out // 4 :]
    t = r.t[-n_out // 4 :]
    lever = max(abs(float(p.e)), 0.5 * float(p.h))
    w = np.r_[1.0, 1.0, 1.0, lever]
    k = int(np.argmax(np.ptp(tail[:, :4] * w, axis=0)))
    v = tail[:, 4 + k]
    idx = np.nonzero((v[:-1] > 0) & (v[1:] <= 0))[0]
    # keep the crossings near the top of the motion (a pair of local maxima per period is
    # possible; take the larger ones)
    x = tail[:, k]
    if len(idx) < 3:
        raise OrbitError(
            "the settled transient shows fewer than 3 periods in its last quarter: "
            "raise t_settle or the motion has no period"
        )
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


def neutral_grazing(p: Params, law, omega: float | None = None) -> np.ndarray:
    """The amplitudes (x1, x2, x3, theta: the largest deviations from the equilibrium) of the
    neutral orbit of the linearised model at (p, law) that grazes, min d_r = 0.  At an onset
    (a critical pair +-i omega; default the pair with the largest real part) the linear regime
    has the family x = x* + a Re(q e^(i omega t)) along the critical eigenvector q, and
    d_r = d_r* + a Re(c . q e^(i omega t)) with c = d(d_r)/dx (l0 + x3 - x2 - e theta):
    min d_r = d_r* - a abs(c . q) reaches 0 at a = d_r* / abs(c . q), where the amplitudes are
    a abs(q_i).  With Coulomb friction the model is linear in contact, so this is where the
    branch born at the onset leaves its vertical segment."""
    from ..linear.hopf import critical_eigenpair

    lin = linearise(p, law)
    A = jacobian(lin)
    if omega is None:
        lam = np.linalg.eigvals(A)
        lam = lam[lam.imag > 0]
        omega = float(lam[np.argmax(lam.real)].imag)
    _, q = critical_eigenpair(A, omega)
    c = np.zeros(len(q))
    c[1], c[2], c[3] = -1.0, 1.0, -float(p.e)
    d0 = float(lin.F_c / p.k_c)
    return d0 / abs(c @ q) * np.abs(q[:4])


class Branches(NamedTuple):
    """What `continue_orbits` returns: the branches (each a list of Orbit in order along it) and,
    for each start, why its branch stopped and the flow evaluations it took (a `BranchInfo`;
    for a start that failed, why)."""

    branches: list[list[Orbit]]
    infos: list[BranchInfo]


def continue_orbits(
    p: Params,
    law,
    options: SolverOptions,
    parameter: str,
    range: tuple[float, float],
    settings: Continuation = Continuation(),
    *,
    start: str = "onset",
    t_settle: float | None = None,
    initial=None,
    amplitude: float = 1e-2,
    onset_grid: int = 161,
    monodromy: str = "saltation",
) -> Branches:
    """Branches of periodic orbits of the brake model in `parameter` over `range` (SI).

    start="onset": one branch from each Hopf point that `squeal.onsets` finds along the
      parameter on a grid of `onset_grid` values over the range: the first orbit lies along
      the critical eigenvector with size `amplitude` times the static compression d_r*
      (label hopf), the branch goes on away from the equilibrium, both senses of the
      parameter as the branch turns, until the range ends or settings.max_points.
    start="transient": one branch from the motion a transient settles to at range[0] (from
      `initial`, default options.initial (a TransientSpec's) or x1 = 1e-6 m, for t_settle s,
      default options.t_end), continued
      towards range[1].
    settings: the continuation's (`Continuation`: max_points, steps, tolerance).
    monodromy: "saltation" (default: the variational flow and the events' saltation matrices),
      "central" or "forward" differences for the multipliers (see FlowSystem).
    A branch ends where the range ends, after max_points, where a step fails, or where its orbit
    shrinks below half the start's size (back to a Hopf point: that orbit is labelled hopf).
    Returns the `Branches` and why each stopped."""
    if start not in ("onset", "transient"):
        raise ValueError(f"start must be 'onset' or 'transient', not {start!r}")
    a, b = float(range[0]), float(range[1])
    if not a != b:
        raise ValueError("the range must have two different ends")
    if initial is None:  # a TransientSpec's offsets (the [transient] section of a study)
        initial = dict(getattr(options, "initial", None) or {}) or None
    p0, law0 = _point(p, law, parameter, a)  # (a KeyError for an unknown parameter)
    if start == "transient":
        t_settle = float(t_settle or options.t_end)
        return _transient_branch(
            p, law, options, parameter, (p0, law0), (a, b), settings, t_settle, initial, amplitude, monodromy
        )
    branches: list[list[Orbit]] = []
    infos: list[Any] = []
    for on in onsets(_vector_point(p, law, parameter), np.linspace(a, b, onset_grid)):
        br, info = _onset_branch(p, law, options, parameter, on, (a, b), settings, amplitude, monodromy)
        if br is not None:
            branches.append(br)
        infos.append(info)
    return Branches(branches, infos)


def _transient_branch(
    p: Params,
    law,
    options,
    parameter: str,
    start,
    ab,
    settings: Continuation,
    t_settle: float,
    initial,
    amplitude,
    monodromy,
) -> Branches:
    """`continue_orbits` from a transient: the branch through the motion a transient from
    `initial` settles to in t_settle s at ab[0] (`start`: (params, law) there), continued towards
    ab[1] until its orbit shrinks below half `amplitude` times the static compression d_r* (or a
    `failed` BranchInfo)."""
    a, b = ab
    p0, law0 = start
    try:
        y, T, _ = settled_orbit_guess(p0, law0, options, t_settle=t_settle, initial=initial)
        sys = brake_system(p, law, options, parameter, omega=2 * np.pi / T, monodromy=monodromy)
        first = shoot(sys, y, T, a, tol=settings.tol)
        d0 = float(linearise(p0, law0).F_c / p0.k_c)
        br, info = continue_branch(
            sys, first, (a, b), settings, direction=np.sign(b - a), min_size=0.5 * amplitude * d0
        )
    except OrbitError as err:
        return Branches([], [BranchInfo(f"failed: {err}")])
    return Branches([br], [info])


def _vector_point(p: Params, law, parameter: str):
    """v -> (params, law) with the continued parameter set to the array v (what `onsets` sweeps)."""

    def point(v):
        v = np.asarray(v, float)
        if parameter in NAMES:
            return p.replace(**{parameter: v}), law
        return p, dataclasses.replace(law, **{parameter: v})

    return point


def _onset_branch(p: Params, law, options, parameter: str, on, ab, settings: Continuation, amplitude, monodromy):
    """`continue_orbits` from one onset `on`: (branch, BranchInfo) of the branch born at its
    Hopf point, the first orbit of size `amplitude` times d_r* along the critical eigenvector;
    (None, why) when two modes coalesce there (no Hopf point) or the start fails."""
    pc, lc = _point(p, law, parameter, on.value)
    lin = linearise(pc, lc)
    d0 = float(lin.F_c / pc.k_c)
    w = 2 * np.pi * on.frequency_hz
    ev = np.linalg.eigvals(jacobian(lin))
    near = np.sort(np.abs(ev - 1j * w))
    if near[1] < COALESCENCE_RTOL * w:
        # two modes merge at the onset (the undamped flutter of the Coulomb CEA set): no Hopf
        # point, and below it the linear regime's orbits form families, not isolated orbits
        return None, BranchInfo(
            f"failed at the onset {on.value:.6g}: a coalescence of two modes, not a Hopf "
            "point (an undamped model: its orbits are not isolated; give it damping)"
        )
    sys = brake_system(p, law, options, parameter, omega=w, monodromy=monodromy)
    try:
        first, tq, size, pdir = hopf_start(sys, on.value, amplitude * d0, ab, omega=w, tol=settings.tol)
        return continue_branch(
            sys, first, ab, settings, tangent=tq, size0=size, start_label="hopf", min_size=0.5 * size
        )
    except OrbitError as err:
        return None, BranchInfo(f"failed at the onset {on.value:.6g}: {err}")
