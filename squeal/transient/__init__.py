"""Nonlinear transients (paper Sect. 4): the compiled adaptive Runge-Kutta solver with its events
(separation, recontact, stick, slip), the options of a run and what it returns."""

from .options import MAX_SAMPLES, REGULARIZATIONS, STOPS, SolverOptions, TransientSpec, checked_value, spec_fields
from .result import Events, TransientResult
from .signals import distinct_levels, envelope, growth_rate, poincare_maxima, state_scale, stuck
from .solver import equilibrium_state, simulate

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
