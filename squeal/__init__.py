"""squeal: physics of the 4-DOF disc-brake squeal model (pure computation, no I/O).

Sub-packages, each one concept: `squeal.model` (parameters, presets, friction laws),
`squeal.linear` (linearisation, CEA, onsets, onset curves), `squeal.transient` (the compiled
solver and its results), `squeal.diagnostics` (spectra, Lyapunov exponent, 0-1 test, motion
class), `squeal.orbits` (periodic orbits, Floquet multipliers, branches).  The names most
studies need are re-exported here."""

from typing import TYPE_CHECKING

MODEL_VERSION = "6"  # bump when a change alters any computed result (part of every run_id)
# 5: the 0-1 test on one value per oscillation of d_r (its maxima, or the time-tau map where
#    that says regular) instead of a step from the tallest spectral peak; the motion class
#    "undetermined" where the exponent and K disagree; "growing" only while the envelope
#    still rises; the Lyapunov exponent the mean of 4 perturbation directions, its error the
#    larger of their sub-window error and their spread
# 4: the Lyapunov exponent from the Benettin pair stepped together (values within their stderr);
#    spectra over the last 5-smooth number of samples of the window (frequencies move ~1e-5)

from .model import (  # noqa: E402
    DERIVED_NAMES,
    DERIVED_UNITS,
    DESCRIPTIONS,
    DOFS,
    FRICTION_FIELDS,
    LAWS,
    NAMES,
    PRESETS,
    STATE_NAMES,
    STATE_UNITS,
    UNITS,
    Coulomb,
    ParameterError,
    Params,
    Stribeck,
    law_fields,
    law_of,
    make_law,
    preset,
)
from .transient import (  # noqa: E402
    MAX_SAMPLES,
    REGULARIZATIONS,
    Events,
    SolverOptions,
    TransientResult,
    TransientSpec,
    envelope,
    growth_rate,
    poincare_maxima,
    spec_fields,
    stuck,
)
from .warmup import cache_is_cold, compile_solver  # noqa: E402

# the rest loads on first use (`__getattr__`): the eigenvalues, the solver and the diagnostics
# are compiled with numba and need scipy, which a command that only reads a study file does
# not import (`pipeline validate` starts in a fraction of a second)
_LAZY = {
    ".diagnostics": (
        "CHAOS_EFOLDS",
        "CHAOS_K",
        "CHAOS_SIGMAS",
        "MOTIONS",
        "REGULAR_K",
        "Diagnostics",
        "Lyapunov",
        "Spectrum",
        "benettin",
        "chaos_01",
        "chaos_01_flow",
        "diagnose",
        "dominant_frequency",
        "kinetic_energy_spectrum",
        "lyapunov_exponent",
        "spectrum",
        "subsample_step",
    ),
    ".linear": (
        "UNSTABLE_RTOL",
        "ZERO_RTOL",
        "CEAResult",
        "HopfCoefficient",
        "Linearisation",
        "Onset",
        "OnsetCurve",
        "brake_lyapunov",
        "cea",
        "coulomb_matrices",
        "eigenvalues",
        "fold",
        "jacobian",
        "linearise",
        "onset_curves",
        "onsets",
        "track",
    ),
    ".orbits": (
        "Branches",
        "BranchInfo",
        "Continuation",
        "FlowSystem",
        "Orbit",
        "OrbitError",
        "brake_system",
        "continue_branch",
        "continue_orbits",
        "find_orbit",
        "hopf_start",
        "shoot",
        "ORBIT_LABELS",
    ),
    ".transient": (
        "equilibrium_state",
        "simulate",
    ),
}
_WHERE = {name: mod for mod, names in _LAZY.items() for name in names}

if TYPE_CHECKING:  # the same names for readers and tools (the API reference)
    from .diagnostics import (
        CHAOS_EFOLDS,
        CHAOS_K,
        CHAOS_SIGMAS,
        MOTIONS,
        REGULAR_K,
        Diagnostics,
        Lyapunov,
        Spectrum,
        benettin,
        chaos_01,
        chaos_01_flow,
        diagnose,
        dominant_frequency,
        kinetic_energy_spectrum,
        lyapunov_exponent,
        spectrum,
        subsample_step,
    )
    from .linear import (
        UNSTABLE_RTOL,
        ZERO_RTOL,
        CEAResult,
        HopfCoefficient,
        Linearisation,
        Onset,
        OnsetCurve,
        brake_lyapunov,
        cea,
        coulomb_matrices,
        eigenvalues,
        fold,
        jacobian,
        linearise,
        onset_curves,
        onsets,
        track,
    )
    from .orbits import LABELS as ORBIT_LABELS
    from .orbits import (
        Branches,
        BranchInfo,
        Continuation,
        FlowSystem,
        Orbit,
        OrbitError,
        brake_system,
        continue_branch,
        continue_orbits,
        find_orbit,
        hopf_start,
        shoot,
    )
    from .transient import (
        equilibrium_state,
        simulate,
    )


def __getattr__(name: str):
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'squeal' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(mod, __name__), "LABELS" if name == "ORBIT_LABELS" else name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))


__all__ = [
    "MODEL_VERSION",
    "CHAOS_EFOLDS",
    "CHAOS_K",
    "CHAOS_SIGMAS",
    "DOFS",
    "MOTIONS",
    "REGULAR_K",
    "Diagnostics",
    "Lyapunov",
    "Spectrum",
    "benettin",
    "chaos_01",
    "chaos_01_flow",
    "diagnose",
    "dominant_frequency",
    "kinetic_energy_spectrum",
    "lyapunov_exponent",
    "spectrum",
    "subsample_step",
    "UNSTABLE_RTOL",
    "ZERO_RTOL",
    "CEAResult",
    "HopfCoefficient",
    "Linearisation",
    "Onset",
    "OnsetCurve",
    "brake_lyapunov",
    "cea",
    "coulomb_matrices",
    "eigenvalues",
    "fold",
    "jacobian",
    "linearise",
    "onset_curves",
    "onsets",
    "track",
    "DERIVED_NAMES",
    "DERIVED_UNITS",
    "DESCRIPTIONS",
    "FRICTION_FIELDS",
    "LAWS",
    "NAMES",
    "PRESETS",
    "STATE_NAMES",
    "STATE_UNITS",
    "UNITS",
    "Coulomb",
    "ParameterError",
    "Params",
    "Stribeck",
    "law_fields",
    "law_of",
    "make_law",
    "preset",
    "ORBIT_LABELS",
    "BranchInfo",
    "Branches",
    "Continuation",
    "FlowSystem",
    "Orbit",
    "OrbitError",
    "brake_system",
    "continue_branch",
    "continue_orbits",
    "find_orbit",
    "hopf_start",
    "shoot",
    "MAX_SAMPLES",
    "REGULARIZATIONS",
    "Events",
    "SolverOptions",
    "TransientResult",
    "TransientSpec",
    "envelope",
    "equilibrium_state",
    "growth_rate",
    "poincare_maxima",
    "simulate",
    "spec_fields",
    "stuck",
    "cache_is_cold",
    "compile_solver",
]
