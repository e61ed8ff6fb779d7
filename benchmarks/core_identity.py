"""Refactor check: the solver core of this tree against the core of an older commit.

    python -m benchmarks.core_identity [--old a3db653] [--quick]

Loads `squeal/_core.py` as it was at the commit `--old` (default: the last one before the
core was split into named helpers) into a scratch folder, integrates the paper's cases with
both cores and compares every output bit for bit: final state, step size, counts, samples,
derived quantities, modes, event times and kinds.  The events' contact and friction states
(new) are checked against the samples that follow them.  Then it times the two cores
alternately on the Fig. 8 contact-loss run.  Exits 1 on any difference.

This is a check of a refactoring, not a test of the physics (tests/ compares against
independent facts: scipy, `squeal.transient.reference`); it needs git and the repository's history.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import squeal
from squeal.transient import core as _core

ROOT = Path(__file__).resolve().parent.parent
OLD_REV = "a3db653"  # review: ... (the last commit with the 16-tuple core)


def load_old(rev: str, folder: Path):
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:squeal/_core.py"], check=True,
                         capture_output=True, text=True).stdout
    path = folder / "core_old.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("core_old", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def cases(quick: bool):
    """(name, params, law, solver options, initial offsets) of the paper's transients."""
    f7 = squeal.preset("paper-fig7")["params"]
    f8 = squeal.preset("paper-fig8")["params"]
    coul, strib = squeal.Coulomb(0.4), squeal.Stribeck(0.6, 0.3, 0.1)
    x1 = {"x1": 1e-6, "x2": 1e-6}
    out = []
    for reg in ("tanh", "switch"):
        o = squeal.SolverOptions(t_end=0.2, output_rate=50000, regularization=reg)
        out.append((f"fig7a-coulomb-{reg}", f7, coul, o, x1))
        o = squeal.SolverOptions(t_end=0.6, output_rate=50000, regularization=reg)
        out.append((f"fig7b-stribeck-{reg}", f7, strib, o, x1))
    x2s = [7.7e-6, 1.54e-5, 2.31e-5, 3.08e-5, 4.6e-5, 6.15e-5, 9.2e-5, 1.23e-4]
    for reg in ("tanh", "switch"):
        o = squeal.SolverOptions(t_end=0.5, output_rate=50000, regularization=reg)
        for x2 in (x2s[2::3] if quick else x2s):
            out.append((f"fig8-{reg}-x2={x2:g}", f8, coul, o, {"x2": x2}))
    o = squeal.SolverOptions(t_end=1.0, output_rate=20000, regularization="switch")
    sweeps = [("fig13-k1", "k1", [1e5, 3e5, 1e6, 3e6], {}),
              ("fig14a-gamma", "gamma", [0.001, 0.01, 0.05, 0.1, 0.3, 1.0], {"k1": 1e5}),
              ("fig14b-v0", "v0", [0.5, 1.0, 2.0, 4.0, 8.0, 12.0, 16.0, 24.0, 32.0], {"k1": 1e5})]
    for name, key, values, fixed in sweeps:
        for v in (values[::3] if quick else values):
            if key == "gamma":
                p, law = f7.replace(**fixed), squeal.Stribeck(0.6, 0.3, v)
            else:
                p, law = f7.replace(**fixed, **{key: v}), strib
            out.append((f"{name}={v:g}", p, law, o, {"x1": 1e-6}))
    return out


def run_both(old, p, law, o, initial, t_out, h_init=-1.0, y0=None):
    y = squeal.equilibrium_state(p, law)
    for k, v in initial.items():
        y[squeal.STATE_NAMES.index(k)] += v
    if y0 is not None:
        y = y0
    pa, lp = p.as_array(), law.core_coeffs()
    reg = _core.TANH if o.regularization == "tanh" else _core.SWITCH
    blowup = 1e4 * float(p.l0)
    c_old, f_old = old.initial_modes(y, pa, law.law_id, lp, reg)
    r_old = old.integrate(y, c_old, f_old, 0.0, float(o.t_end), pa, law.law_id, lp, reg, float(o.epsilon),
                          float(o.rtol), float(o.atol), h_init, int(o.max_steps), t_out, int(o.max_events), blowup)
    model = _core.Model(pa, law.law_id, lp, reg, float(o.epsilon))
    control = _core.Control(float(o.rtol), float(o.atol), h_init, int(o.max_steps), int(o.max_events), blowup)
    c_new, f_new = _core.initial_modes(y, model)
    r_new = _core.integrate(y, c_new, f_new, 0.0, float(o.t_end), model, control, t_out)
    return (c_old, f_old), r_old, (c_new, f_new), r_new


def same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind == "f":
        return bool(np.array_equal(a.view(np.int64), b.view(np.int64)))
    return bool(np.array_equal(a, b))


def compare(modes_old, r_old, modes_new, r):
    """The names of the outputs that differ (empty: bit-identical)."""
    (status, t, y, contact, fstate, h, n_acc, n_rej, n_rhs, ys, ds, ms, k_out, ev_t, ev_k, n_ev) = r_old
    pairs = {"initial modes": (np.array(modes_old), np.array(modes_new)),
             "status": (status, r.status), "t": (t, r.t), "y": (y, r.y), "contact": (contact, r.contact),
             "fstate": (fstate, r.fstate), "h": (h, r.h), "steps": (n_acc, r.steps),
             "rejected": (n_rej, r.rejected), "rhs_evals": (n_rhs, r.rhs_evals),
             "samples": (ys[:k_out], r.samples), "derived": (ds[:k_out], r.derived),
             "modes": (ms[:k_out], r.modes), "event_t": (ev_t[:n_ev], r.event_t),
             "event_kind": (ev_k[:n_ev], r.event_kind)}
    return [k for k, (a, b) in pairs.items() if not same(a, b)]


def event_states_consistent(r, t_out, reg) -> list[str]:
    """The contact state after each event is the one of the samples up to the next event; the
    friction state after a stick is 0 and after a slip or reversal the sign of v_r there."""
    bad = []
    ts = t_out[:len(r.samples)]
    nxt = np.r_[r.event_t[1:], np.inf]
    for i, (te, k, c, f) in enumerate(zip(r.event_t, r.event_kind, r.event_contact, r.event_friction)):
        j = np.flatnonzero((ts > te) & (ts < nxt[i]))
        if len(j) == 0:
            continue
        if np.any(r.modes[j, 0] != c):
            bad.append(f"event {i} ({_core.EVENT_NAMES[k]} at {te:.9f}): contact {c} but samples {set(r.modes[j, 0])}")
        if k == _core.STICK and f != 0:
            bad.append(f"event {i}: stick with friction {f}")
        if k in (_core.SLIP, _core.REVERSAL):
            vr = r.derived[j[0], 1]
            if vr != 0.0 and np.sign(vr) != f:
                bad.append(f"event {i} ({_core.EVENT_NAMES[k]} at {te:.9f}): friction {f} but v_r {vr:.3g} after it")
            if reg == _core.SWITCH and np.any(r.modes[j, 1] != f):
                bad.append(f"event {i}: friction {f} but sampled fstate {set(r.modes[j, 1])}")
    return bad


def segments(old, p, law, o, initial, n=200, dt=1e-3):
    """The Lyapunov path: no samples, a given initial step, the state carried over n segments."""
    y = squeal.equilibrium_state(p, law)
    for k, v in initial.items():
        y[squeal.STATE_NAMES.index(k)] += v
    pa, lp = p.as_array(), law.core_coeffs()
    reg = _core.TANH if o.regularization == "tanh" else _core.SWITCH
    blowup = 1e4 * float(p.l0)
    empty = np.empty(0)
    model = _core.Model(pa, law.law_id, lp, reg, float(o.epsilon))
    so = (y.copy(),) + tuple(old.initial_modes(y, pa, law.law_id, lp, reg)) + (-1.0,)
    sn = (y.copy(),) + tuple(_core.initial_modes(y, model)) + (-1.0,)
    for i in range(n):
        ta, tb = i * dt, (i + 1) * dt
        ro = old.integrate(so[0], so[1], so[2], ta, tb, pa, law.law_id, lp, reg, float(o.epsilon), float(o.rtol),
                           float(o.atol), so[3], int(o.max_steps), empty, 100_000, blowup)
        rn = _core.integrate(sn[0], sn[1], sn[2], ta, tb, model,
                             _core.Control(float(o.rtol), float(o.atol), sn[3], int(o.max_steps), 100_000, blowup), empty)
        diff = compare(so[1:3], ro, sn[1:3], rn)
        if diff:
            return f"segment {i}: {', '.join(diff)}"
        so = (ro[2].copy(), int(ro[3]), int(ro[4]), float(ro[5]))
        sn = (rn.y.copy(), int(rn.contact), int(rn.fstate), float(rn.h))
    return ""


def timing(old, repeats=5):
    """Best-of wall time of one Fig. 8 run (x2 = 3 d_r*, tanh, 0.5 s), old and new alternately."""
    p = squeal.preset("paper-fig8")["params"]
    law = squeal.Coulomb(0.4)
    o = squeal.SolverOptions(t_end=0.5, output_rate=50000)
    t_out = np.arange(int(o.t_end * o.output_rate) + 1) / o.output_rate
    y = squeal.equilibrium_state(p, law)
    y[1] += 3 * float(squeal.linearise(p, law).F_c / p.k_c)
    pa, lp = p.as_array(), law.core_coeffs()
    blowup = 1e4 * float(p.l0)
    model = _core.Model(pa, law.law_id, lp, _core.TANH, float(o.epsilon))
    control = _core.Control(float(o.rtol), float(o.atol), -1.0, int(o.max_steps), int(o.max_events), blowup)

    def run_old():
        c, f = old.initial_modes(y, pa, law.law_id, lp, _core.TANH)
        return old.integrate(y, c, f, 0.0, o.t_end, pa, law.law_id, lp, _core.TANH, float(o.epsilon), float(o.rtol),
                             float(o.atol), -1.0, int(o.max_steps), t_out, int(o.max_events), blowup)

    def run_new():
        c, f = _core.initial_modes(y, model)
        return _core.integrate(y, c, f, 0.0, o.t_end, model, control, t_out)

    run_old(), run_new()
    w_old, w_new = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = run_old()
        w_old.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        run_new()
        w_new.append(time.perf_counter() - t0)
    return min(w_old), min(w_new), int(r[6]), int(r[15])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", default=OLD_REV, help="commit whose squeal/_core.py is the reference")
    ap.add_argument("--quick", action="store_true", help="a subset of the sweeps")
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    failed = 0
    with tempfile.TemporaryDirectory() as d:
        old = load_old(a.old, Path(d))
        print(f"old core: {a.old}:squeal/_core.py; new core: {_core.__file__}")
        for name, p, law, o, initial in cases(a.quick):
            n_out = int(np.floor(o.t_end * o.output_rate + 1e-9)) + 1
            t_out = np.arange(n_out) / o.output_rate
            mo, ro, mn, rn = run_both(old, p, law, o, initial, t_out)
            diff = compare(mo, ro, mn, rn)
            ev = event_states_consistent(rn, t_out, _core.TANH if o.regularization == "tanh" else _core.SWITCH)
            kinds = np.bincount(rn.event_kind, minlength=len(_core.EVENT_NAMES))
            summary = ", ".join(f"{n} {k}" for n, k in zip(_core.EVENT_NAMES, kinds) if k)
            ok = not diff and not ev
            failed += not ok
            print(f"{'identical' if not diff else 'DIFFERS  '} {name:28s} {_core.STATUS_NAMES[rn.status]:8s} "
                  f"{rn.steps:7d} steps, {len(rn.event_t):6d} events ({summary or 'none'})"
                  + (f"  differs in: {', '.join(diff)}" if diff else ""))
            for line in ev[:5]:
                print("    event state:", line)
        for name, p, law, o, initial in [c for c in cases(True) if c[0].startswith(("fig8-tanh", "fig8-switch", "fig13"))][:3]:
            msg = segments(old, p, law, o, initial)
            failed += bool(msg)
            print(f"{'identical' if not msg else 'DIFFERS  '} {name + ' (200 segments)':28s} {msg}")
        w_old, w_new, steps, n_ev = timing(old, a.repeats)
        print(f"timing, Fig. 8 x2 = 3 d_r* tanh 0.5 s ({steps} steps, {n_ev} events), best of {a.repeats}: "
              f"old {w_old * 1e3:.2f} ms, new {w_new * 1e3:.2f} ms, new/old {w_new / w_old:.3f}")
    print("all identical" if not failed else f"{failed} case(s) differ")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
