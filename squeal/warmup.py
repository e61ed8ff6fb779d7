"""Compiling the solver ahead of use: numba compiles each function on its first call and
keeps the machine code in __pycache__ (cache=True), so one process compiles it and every
later process (a Dask worker) only loads it."""

from __future__ import annotations

import numpy as np


def _dispatchers() -> list:
    """The compiled functions a study's tasks call from Python (their callees are compiled,
    and cached, with them)."""
    from .diagnostics import chaos as _chaos
    from .linear import eig as _eig
    from .linear import stability as _linear
    from .transient import core as _core

    names = (
        "integrate",
        "benettin_pair",
        "with_derived",
        "initial_modes",
        "set_expected",
        "apply_event",
        "select_initial_step",
    )
    return (
        [getattr(_core, n) for n in names if hasattr(_core, n)]
        + [_eig.quadratic_eigvals]
        + [_chaos._translation, _linear._track_lines]
    )


def cache_is_cold() -> bool:
    """Whether some function of the solver has no up-to-date machine code in numba's cache
    (a fresh clone, or an edited source file): the next run compiles it, about a minute."""
    for d in _dispatchers():
        cf = getattr(d._cache, "_cache_file", None)
        if cf is None:
            continue
        try:
            if not cf._load_index():
                return True
        except Exception:  # an unreadable index is recompiled too
            return True
    return False


def _compile_pair() -> None:
    """Compile (or load) the Lyapunov pair with the argument types `lyapunov_exponent` gives it,
    from a state at equilibrium: no transient needed, so another process can do this while the
    first compiles the transient solver."""
    from .model.friction import Coulomb
    from .model.params import preset
    from .transient import core as _core
    from .transient.solver import equilibrium_state

    p = preset("paper-fig8")["params"]
    law = Coulomb(0.4)
    y = equilibrium_state(p, law)
    model = _core.Model(p.as_array(), law.law_id, law.core_coeffs(), _core.TANH, 1e4)
    contact, fstate = _core.initial_modes(y, model)
    u = np.linspace(0.5, 1.5, 8)
    _core.benettin_pair(
        y,
        int(contact),
        int(fstate),
        np.array([0.0, 1e-5, 2e-5]),
        model,
        _core.Control(1e-8, 1e-12, -1.0, 100_000, 100_000, 1e4 * float(p.l0)),
        np.ones(8),
        1e-6,
        u / np.linalg.norm(u),
    )


def compile_solver() -> None:
    """Compile (or load) everything a study's tasks call: a short transient with its
    Lyapunov exponent and diagnostics, and the CEA of one point and of a batch.  On a cold
    cache the Lyapunov pair (the largest function, ~60 s) compiles in a second process at the
    same time as the transient solver (~40 s) here: numba compiles in one thread, and this
    machine has two cores.  If that process fails, this one compiles it."""
    import subprocess
    import sys

    from .diagnostics.chaos import chaos_01
    from .diagnostics.motion import diagnose
    from .linear.stability import cea, track
    from .model.friction import Coulomb
    from .model.params import preset
    from .transient.options import SolverOptions
    from .transient.solver import simulate

    pair = None
    if cache_is_cold():
        pair = subprocess.Popen(
            [sys.executable, "-c", "from squeal.warmup import _compile_pair; _compile_pair()"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    try:
        p = preset("paper-fig8")["params"]
        law = Coulomb(0.4)
        res = simulate(p, law, SolverOptions(t_end=2e-3, output_rate=20_000.0), initial={"x2": 4.6e-5})
        chaos_01(np.sin(0.7 * np.arange(400.0)))  # the run above is too short for the 0-1 test
        cea(p, law)
        track(cea(preset("paper-cea")["params"], Coulomb(np.linspace(0.1, 0.5, 3))).eig)
    finally:
        if pair is not None:
            pair.wait()
    diagnose(res, transient_fraction=0.5, lyapunov=True)  # loads the pair from the cache (or compiles it)
