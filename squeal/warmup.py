"""Compiling the solver ahead of use: numba compiles each function on its first call and
keeps the machine code in __pycache__ (cache=True), so one process compiles it and every
later process (a Dask worker) only loads it.

The compiled code comes in kernels (`KERNELS`), each compiled by calling it once with the
argument types its users give it; a study needs only some of them (`kernels_for`): a CEA
study the eigenvalues, a transient study the solver too, the Lyapunov pair only when it
computes Lyapunov exponents, an orbits study the variational flow.  `cold_kernels` says which have no machine code in the cache,
`compile_kernel` compiles one."""

from __future__ import annotations

import numpy as np


def _eig_dispatchers() -> list:
    from .linear import eig as _eig

    return [_eig.quadratic_eigvals, _eig.track_lines]


def _solver_dispatchers() -> list:
    from .transient import core as _core

    return [_core.integrate, _core.initial_modes]


def _pair_dispatchers() -> list:
    from .transient import core as _core

    return [_core.benettin_pair]


def _monodromy_dispatchers() -> list:
    from .transient import core as _core

    return [_core.integrate_variational]


def _chaos_dispatchers() -> list:
    from .diagnostics import chaos as _chaos

    return [_chaos._translation]


def _compile_eig() -> None:
    """The CEA of one point and of a batch, and the root-locus tracking."""
    from .linear.stability import cea, track
    from .model.friction import Coulomb
    from .model.params import preset

    cea(preset("paper-fig8")["params"], Coulomb(0.4))
    track(cea(preset("paper-cea")["params"], Coulomb(np.linspace(0.1, 0.5, 3))).eig)


def _compile_solver() -> None:
    """A short transient (the solver, its event location and its helpers)."""
    from .model.friction import Coulomb
    from .model.params import preset
    from .transient.options import SolverOptions
    from .transient.solver import simulate

    p = preset("paper-fig8")["params"]
    simulate(p, Coulomb(0.4), SolverOptions(t_end=2e-3, output_rate=20_000.0), initial={"x2": 4.6e-5})


def _fig8_start(dx2: float = 0.0):
    """What the compiled core takes for the Fig. 8 set (Coulomb mu = 0.4, tanh) from its
    equilibrium offset by dx2: (state, contact, friction state, Model, Control), with the
    argument types the solver's users give it."""
    from .model.friction import Coulomb
    from .model.params import preset
    from .transient import core as _core
    from .transient.solver import equilibrium_state

    p = preset("paper-fig8")["params"]
    law = Coulomb(0.4)
    y = equilibrium_state(p, law)
    y[1] += dx2
    model = _core.Model(p.as_array(), law.law_id, law.core_coeffs(), _core.TANH, 1e4)
    contact, fstate = _core.initial_modes(y, model)
    control = _core.Control(1e-8, 1e-12, -1.0, 100_000, 100_000, 1e4 * float(p.l0))
    return y, int(contact), int(fstate), model, control


def _compile_pair() -> None:
    """The Lyapunov pair with the argument types `lyapunov_exponent` gives it, from a state
    at equilibrium (no transient needed)."""
    from .transient import core as _core

    y, contact, fstate, model, control = _fig8_start()
    u = np.linspace(0.5, 1.5, 8)
    _core.benettin_pair(
        y, contact, fstate, np.array([0.0, 1e-5, 2e-5]), model, control, np.ones(8), 1e-6, u / np.linalg.norm(u)
    )


def _compile_monodromy() -> None:
    """The variational flow with its saltation matrices (the monodromy of a periodic orbit),
    over a short separating stretch of the Fig. 8 set."""
    from .transient import core as _core

    y, contact, fstate, model, control = _fig8_start(4.6e-5)
    _core.integrate_variational(y, contact, fstate, 0.0, 2e-4, model, control)


def _compile_chaos() -> None:
    """The 0-1 test for chaos (a short run is too short for it: a sine instead)."""
    from .diagnostics.chaos import chaos_01

    chaos_01(np.sin(0.7 * np.arange(400.0)))


#: name -> (what it is, the dispatchers it compiles, the call that compiles them)
KERNELS = {
    "eigenvalues": ("the CEA's eigenvalues", _eig_dispatchers, _compile_eig),
    "solver": ("the transient solver", _solver_dispatchers, _compile_solver),
    "lyapunov": ("the Lyapunov pair", _pair_dispatchers, _compile_pair),
    "chaos": ("the 0-1 test", _chaos_dispatchers, _compile_chaos),
    "monodromy": ("the variational flow and saltation matrices", _monodromy_dispatchers, _compile_monodromy),
}


def kernels_for(analyses=None, lyapunov: bool = True) -> list[str]:
    """The kernels a study of these analyses calls (every kernel for None): the CEA of its
    model point beside each transient run, the solver for transients and periodic orbits, the
    Lyapunov pair only with `lyapunov`."""
    if analyses is None:
        return list(KERNELS)
    need = {"eigenvalues"}
    if "transient" in analyses:
        need |= {"solver", "chaos"} | ({"lyapunov"} if lyapunov else set())
    if "orbits" in analyses:
        need |= {"solver", "monodromy"}
    return [k for k in KERNELS if k in need]


def _is_cold(dispatcher) -> bool:
    cf = getattr(dispatcher._cache, "_cache_file", None)
    if cf is None:
        return False
    try:
        return not cf._load_index()
    except Exception:  # an unreadable index is recompiled too
        return True


def cold_kernels(names=None) -> list[str]:
    """Those of the kernels `names` (every kernel for None) with a function that has no
    up-to-date machine code in numba's cache (a fresh clone, or an edited source file)."""
    return [k for k in (list(KERNELS) if names is None else names) if any(map(_is_cold, KERNELS[k][1]()))]


def cache_is_cold(names=None) -> bool:
    """Whether the next call of some kernel of `names` (every kernel for None) compiles it."""
    return bool(cold_kernels(names))


def compile_kernel(name: str) -> None:
    """Compile (or load from the cache) the kernel `name` of `KERNELS`."""
    KERNELS[name][2]()


def compile_solver(names=None) -> None:
    """Compile (or load) the kernels `names` (every kernel for None), in this process: the
    kernels share their helpers (the Dormand-Prince step, the event location), which are
    compiled once."""
    for name in list(KERNELS) if names is None else names:
        compile_kernel(name)


#: the kernels in two halves of about equal compile time, each half sharing its helpers
#: (the solver and the Lyapunov pair share the Dormand-Prince step)
HALVES = (("solver", "lyapunov"), ("eigenvalues", "chaos", "monodromy"))


def main(argv=None) -> int:
    """`python -m squeal.warmup [--jobs 2]`: compile every kernel into numba's cache ahead of
    use, with `--jobs 2` in two processes at once (on two cores about half the time; each
    process compiles its own copy of a helper both halves call)."""
    import argparse
    import subprocess
    import sys
    import time

    p = argparse.ArgumentParser(prog="python -m squeal.warmup", description=main.__doc__.split(":", 1)[1])
    p.add_argument("--jobs", type=int, choices=(1, 2), default=1, help="processes compiling at once")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    if a.jobs == 1:
        compile_solver()
    else:
        code = "import sys; from squeal.warmup import compile_solver; compile_solver(sys.argv[1:])"
        procs = [subprocess.Popen([sys.executable, "-c", code, *half]) for half in HALVES]
        if any(pr.wait() != 0 for pr in procs):
            return 1
    print(f"compiled {', '.join(KERNELS)} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
