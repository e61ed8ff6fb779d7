"""squeal: physics of the 4-DOF disc-brake squeal model (pure computation, no I/O)."""

from ._friction import FRICTION_FIELDS, LAWS, Coulomb, Stribeck, law_fields, make_law
from ._linear import (UNSTABLE_RTOL, ZERO_RTOL, CEAResult, Linearisation, Onset, cea, coulomb_matrices,
                      eigenvalues, fold, jacobian, linearise, onsets, track)
from ._params import DESCRIPTIONS, NAMES, PRESETS, UNITS, ParameterError, Params, preset

MODEL_VERSION = "4"  # bump when a change alters any computed result (part of every run_id)
# 4: the Lyapunov exponent from the Benettin pair stepped together (values within their stderr);
#    spectra over the last 5-smooth number of samples of the window (frequencies move ~1e-5)
from ._options import MAX_SAMPLES, spec_fields
from ._compile import cache_is_cold, compile_solver
from ._transient import (DERIVED_NAMES, DERIVED_UNITS, REGULARIZATIONS, STATE_NAMES, STATE_UNITS,
                         Events, SolverOptions, TransientResult, TransientSpec, equilibrium_state, simulate)
from ._diagnostics import (CHAOS_EFOLDS, CHAOS_K, CHAOS_SIGMAS, DOFS, MOTIONS, Diagnostics, Lyapunov, Spectrum, benettin,
                           chaos_01, diagnose, dominant_frequency, envelope, growth_rate, kinetic_energy_spectrum,
                           lyapunov_exponent, poincare_maxima, spectrum, stuck, subsample_step)
from ._orbits import (LABELS as ORBIT_LABELS, BranchInfo, FlowSystem, Orbit, OrbitError, brake_system, continue_branch,
                      continue_orbits, find_orbit, hopf_start, shoot)
