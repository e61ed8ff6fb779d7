"""Nonlinear transients (paper Sect. 4): the compiled adaptive Runge-Kutta solver with its events
(separation, recontact, stick, slip), the options of a run and what it returns."""

from typing import TYPE_CHECKING

from .options import MAX_SAMPLES, REGULARIZATIONS, STOPS, SolverOptions, TransientSpec, checked_value, spec_fields
from .result import Events, TransientResult
from .signals import distinct_levels, envelope, growth_rate, poincare_maxima, state_scale, stuck

if TYPE_CHECKING:  # loaded on first use (`__getattr__`): the solver is compiled with numba
    from .solver import equilibrium_state, simulate


def __getattr__(name: str):
    if name in ("equilibrium_state", "simulate"):
        from . import solver

        return getattr(solver, name)
    raise AttributeError(f"module 'squeal.transient' has no attribute {name!r}")


__all__ = [
    "MAX_SAMPLES",
    "REGULARIZATIONS",
    "STOPS",
    "SolverOptions",
    "TransientSpec",
    "checked_value",
    "spec_fields",
    "Events",
    "TransientResult",
    "distinct_levels",
    "envelope",
    "growth_rate",
    "poincare_maxima",
    "state_scale",
    "stuck",
    "equilibrium_state",
    "simulate",
]
