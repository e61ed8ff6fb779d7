"""Nonlinear transient: analytic solutions, conservation, and scipy's solve_ivp."""

import math

import numpy as np
import pytest

import squeal as s
from squeal.transient.reference import reference_solve

FIG8 = s.preset("paper-fig8")["params"]
FIG7 = s.preset("paper-fig7")["params"]
STICKSLIP = FIG7.replace(k1=1e5, v0=0.5)  # soft tangential spring: stick-slip (Fig. 13-14)
STRIB = s.Stribeck(0.6, 0.3, 2.0)


def energy(r, p):
    y = r.y
    d_r = r["d_r"]
    return (
        0.5 * p.m_p * (y[:, 4] ** 2 + y[:, 5] ** 2)
        + 0.5 * p.m_d * y[:, 6] ** 2
        + 0.5 * p.I * y[:, 7] ** 2
        + 0.5 * (p.k1 * y[:, 0] ** 2 + p.k2 * y[:, 1] ** 2 + p.k3 * y[:, 2] ** 2 + p.k_r * y[:, 3] ** 2)
        + 0.5 * p.k_c * np.maximum(d_r, 0.0) ** 2
    )


@pytest.mark.parametrize("offset", [0.2, 4.0])  # always in contact / with contact loss
def test_energy_conserved_without_friction_and_damping(offset):
    p = FIG8.replace(c1=0.0, c2=0.0, c3=0.0, c_r=0.0, c_c=0.0)
    law = s.Coulomb(0.0)
    d_eq = s.linearise(p, law).F_c / p.k_c
    o = s.SolverOptions(t_end=0.05, output_rate=20000, rtol=1e-10, atol=1e-15)
    r = s.simulate(p, law, o, initial={"x2": offset * d_eq, "theta": 1e-4, "dx1": 0.01})
    assert r.ok
    E = energy(r, p)
    assert np.max(np.abs(E - E[0])) < 1e-7 * E[0]
    assert (np.sum(r.events.kind == "separation") > 10) == (offset > 1)


def test_recontact_time_matches_free_vibration():
    # separated from t = 0 with x2 = 2 l0, x3 = theta = 0 at rest: each DOF vibrates on its own
    # spring, d_r = l0 - 2 l0 cos(w2 t) and the pad recontacts at w2 t = pi / 3.
    p = FIG8.replace(c1=0.0, c2=0.0, c3=0.0, c_r=0.0, c_c=0.0)
    y0 = np.zeros(8)
    y0[1] = 2 * p.l0
    r = s.simulate(p, s.Coulomb(0.4), s.SolverOptions(t_end=1e-3, rtol=1e-10, atol=1e-15), y0=y0)
    w2 = math.sqrt(p.k2 / p.m_p)
    assert r.events.kind[0] == "recontact"
    assert r.events.t[0] == pytest.approx(math.pi / (3 * w2), abs=1e-12)
    # while separated the contact and friction forces are zero
    sep = r.contact == 0
    assert sep.any() and np.all(r["F_c"][sep] == 0) and np.all(r["F_f"][sep] == 0)
    assert np.all(r["d_r"][sep] <= 1e-12)


def compare_with_scipy(p, law, reg, initial, t_end, rate):
    o = s.SolverOptions(t_end=t_end, output_rate=rate, rtol=1e-10, atol=1e-15, regularization=reg)
    r = s.simulate(p, law, o, initial=initial)
    assert r.ok
    t, y, et, ek = reference_solve(p, law, r.y0, t_end, regularization=reg, rtol=1e-11, atol=1e-16, t_eval=r.t)
    mine = r.events.kind != "reversal" if reg == "tanh" else np.ones(len(r.events.t), bool)
    return r, y, et, ek, mine


def test_contact_loss_agrees_with_scipy():
    # Fig. 8 set started separated, Coulomb, tanh friction: 60 separations/recontacts
    r, y, et, ek, mine = compare_with_scipy(FIG8, s.Coulomb(0.4), "tanh", {"x2": 4.6e-5}, 0.01, 20000)
    assert len(et) > 20
    np.testing.assert_array_equal(r.events.kind[mine], ek)
    np.testing.assert_allclose(r.events.t[mine], et, rtol=0, atol=1e-9)
    # theta stays ~1e-19 here: with mu = 0.4 the moment arm e + 0.5 mu h of this set is zero
    assert np.all(np.abs(r.y - y) <= 1e-6 * np.abs(y).max(axis=0) + 1e-13)


def test_exact_stick_slip_agrees_with_scipy():
    r, y, et, ek, mine = compare_with_scipy(STICKSLIP, STRIB, "switch", {"dx1": 0.3}, 0.1, 5000)
    kinds = set(ek)
    assert {"stick", "slip"} <= kinds
    np.testing.assert_array_equal(r.events.kind, ek)
    np.testing.assert_allclose(r.events.t, et, rtol=0, atol=1e-9)
    assert np.all(np.abs(r.y - y) <= 1e-6 * np.abs(y).max(axis=0) + 1e-13)


def test_stick_phase_obeys_the_friction_cone():
    law = STRIB
    r = s.simulate(
        STICKSLIP, law, s.SolverOptions(t_end=0.2, output_rate=20000, regularization="switch"), initial={"dx1": 0.3}
    )
    stick = (r.fstate == 0) & (r.contact == 1)
    slip = (r.fstate != 0) & (r.contact == 1)
    assert stick.mean() > 0.2 and slip.mean() > 0.2
    assert np.max(np.abs(r["v_r"][stick])) < 1e-9
    assert np.all(np.abs(r["F_f"][stick]) <= law.mu_s * r["F_c"][stick] * (1 + 1e-9))
    v = r["v_r"][slip]
    np.testing.assert_allclose(r["F_f"][slip], np.sign(v) * law.mu_of(np.abs(v)) * r["F_c"][slip], rtol=1e-12)
    # events alternate stick, slip, stick, ...
    k = r.events.kind
    assert np.all(k[::2] == k[0]) and np.all(k[1::2] != k[0])


def test_tanh_large_epsilon_approaches_exact_model():
    # the regularised stick-slip cycle converges to the exact one as epsilon grows
    o = dict(t_end=0.1, output_rate=5000, rtol=1e-9)
    ex = s.simulate(STICKSLIP, STRIB, s.SolverOptions(regularization="switch", **o), initial={"dx1": 0.3})
    errs = []
    for eps in (1e2, 1e3, 1e4):
        th = s.simulate(
            STICKSLIP, STRIB, s.SolverOptions(regularization="tanh", epsilon=eps, **o), initial={"dx1": 0.3}
        )
        errs.append(np.max(np.abs(th["x1"] - ex["x1"])))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.02 * np.max(np.abs(ex["x1"] - ex.x_eq[0]))


def test_failures_are_reported_not_raised():
    r = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.01, max_steps=100), initial={"x2": 4.6e-5})
    assert r.status == "max_steps" and "max_steps" in r.message
    assert np.all(np.isfinite(r.y)) and r.t[-1] < 0.01
    y0 = np.zeros(8)
    y0[4] = 1e9  # absurd pad velocity: leaves the physical range at once
    r = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.01), y0=y0)
    assert r.status == "diverged" and "physical range" in r.message


def test_too_many_events_stops_at_the_second_event_of_a_separating_run():
    o = dict(t_end=0.005, output_rate=20000, regularization="switch")
    init = {"x2": 4.6e-5}  # Fig. 8: starts off the disc, then recontacts and separates again
    full = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(**o), initial=init)
    assert full.ok and len(full.events.t) >= 2 and "separation" in set(full.events.kind)
    r = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(max_events=1, **o), initial=init)
    assert r.status == "too_many_events" and "transient.max_events" in r.message and "more than 1 events" in r.message
    # the one event it may keep is the full run's first; it stops at the second
    assert list(r.events.kind) == [full.events.kind[0]] and r.events.t[0] == full.events.t[0]
    assert full.events.t[0] < r.t[-1] <= full.events.t[1] and len(r.t) < len(full.t)
    np.testing.assert_array_equal(r.y, full.y[: len(r.t)])


def test_step_underflow_when_the_step_cannot_move_t():
    """At t = 1e6 s the step Fig. 8 needs (about 1e-6 s) is below the resolution of t
    (1e-14 t): the core stops with step_underflow instead of looping on a t that does not move.
    (simulate starts at t = 0; the Lyapunov re-integrations start the core at later times.)"""
    from squeal.transient import core as _core

    o = s.SolverOptions(t_end=1e-3, output_rate=20000, regularization="switch")
    r0 = s.simulate(FIG8, s.Coulomb(0.4), o, initial={"x2": 4.6e-5})
    model = _core.Model(FIG8.as_array(), r0.law.law_id, r0.law.core_coeffs(), _core.SWITCH, float(o.epsilon))
    c, f = _core.initial_modes(r0.y0, model)
    for t0, want in ((0.0, "ok"), (1e6, "step_underflow")):
        ctl = _core.Control(o.rtol, o.atol, -1.0, o.max_steps, o.max_events, 1e4 * float(FIG8.l0))
        r = _core.integrate(r0.y0.copy(), c, f, t0, t0 + 1e-3, model, ctl, t0 + np.arange(21) / 20000)
        assert _core.STATUS_NAMES[r.status] == want
    assert r.t == 1e6 and r.steps == 0 and len(r.samples) == 1  # only the sample at t0 itself


def test_output_sampling_and_equilibrium_rest():
    # started at the equilibrium nothing moves
    o = s.SolverOptions(t_end=0.01, output_rate=10000)
    r = s.simulate(FIG7, s.Coulomb(0.4), o)
    assert len(r.t) == 101 and r.t[-1] == pytest.approx(0.01)
    np.testing.assert_allclose(r.y[:, :4], np.broadcast_to(r.x_eq, (101, 4)), rtol=1e-9, atol=1e-18)
    assert len(r.events.t) == 0


def test_a_given_equilibrium_is_the_one_the_run_starts_from():
    """simulate(equilibrium=) with the state equilibrium_state gives is the same run, bit for
    bit; any other state given is where it starts (the offsets added to it) and what it
    reports as x_eq, as a run from y0 = that state + offsets does."""
    from squeal.transient.solver import equilibrium_state

    law, o, init = s.Coulomb(0.4), s.SolverOptions(t_end=0.01, output_rate=20000), {"x2": 2e-5}
    eq = equilibrium_state(FIG8, law)
    a = s.simulate(FIG8, law, o, initial=init)
    b = s.simulate(FIG8, law, o, initial=init, equilibrium=eq)
    for x, y in ((a.y, b.y), (a.x_eq, b.x_eq), (a.y0, b.y0), (a.events.t, b.events.t)):
        np.testing.assert_array_equal(x, y)
    moved = eq + np.r_[1e-6, 0, 0, 0, 0, 0, 0, 0]
    c = s.simulate(FIG8, law, o, initial=init, equilibrium=moved)
    np.testing.assert_array_equal(c.y0, moved + np.r_[0, 2e-5, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(c.x_eq, moved[:4])
    np.testing.assert_array_equal(c.y, s.simulate(FIG8, law, o, y0=c.y0).y)
    assert np.array_equal(eq, equilibrium_state(FIG8, law))  # the caller's array left as it was


def test_options_validation():
    for kw, field in [
        ({"t_end": 0.0}, "t_end"),
        ({"regularization": "smooth"}, "regularization"),
        ({"epsilon": -1.0}, "epsilon"),
        ({"rtol": 2.0}, "rtol"),
    ]:
        with pytest.raises(s.ParameterError) as e:
            s.SolverOptions(**kw)
        assert e.value.field == field
    with pytest.raises(s.ParameterError, match="initial.x9"):
        s.simulate(FIG7, s.Coulomb(0.4), s.SolverOptions(t_end=0.001), initial={"x9": 1.0})


def test_tolerances_below_their_floors_are_refused_not_run():
    """atol = 1e-300 made simulate divide by zero (its error norm of a zero state overflowed);
    such tolerances are refused with the option named, and the floors themselves run."""
    import squeal as sq

    for kw, name in (({"atol": 1e-300}, "atol"), ({"atol": 1e-31}, "atol"), ({"rtol": 1e-17}, "rtol")):
        with pytest.raises(sq.ParameterError) as e:
            sq.SolverOptions(**kw)
        assert e.value.field == name
    p = sq.preset("paper-fig8")["params"]
    r = sq.simulate(
        p, sq.Coulomb(0.4), sq.SolverOptions(t_end=1e-4, rtol=1e-16, atol=1e-30, max_steps=20000), initial={"x2": 1e-6}
    )
    assert r.status in ("ok", "max_steps") and r.t[-1] <= 1e-4


@pytest.mark.slow
def test_ctrl_c_during_the_compiled_solver_is_a_clean_keyboard_interrupt(tmp_path):
    """Ctrl-C while numba's machine code runs in a main thread (pipeline record, the in-process
    path, a user's script): a KeyboardInterrupt once the call returns, never the SIGSEGV that
    an interrupt raised inside the compiled call's return gave (5 of 5 before the hold)."""
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "loop.py"
    script.write_text(
        "import sys, squeal\n"
        "p = squeal.preset('paper-fig8')['params']\n"
        "o = squeal.SolverOptions(t_end=2.0)\n"
        "squeal.simulate(p, squeal.Coulomb(0.4), squeal.SolverOptions(t_end=0.01))\n"
        "print('ready', flush=True)\n"
        "try:\n"
        "    for _ in range(1000):\n"
        "        squeal.simulate(p, squeal.Coulomb(0.4), o, initial={'x2': 4.6e-5})\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted', flush=True)\n"
        "    sys.exit(130)\n"
    )
    for delay in (0.3, 0.55, 0.8):
        proc = subprocess.Popen(
            [sys.executable, str(script)],
            stdout=subprocess.PIPE,
            text=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 130 and out.strip() == "interrupted", (delay, proc.returncode, out)
