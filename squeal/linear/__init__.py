"""The model linearised about steady sliding: complex eigenvalue analysis (CEA), mode tracking,
the onsets of instability, their first Lyapunov coefficient (sub- or supercritical), and onset
curves continued in two parameters."""

from .continuation import OnsetCurve, continue_onset, continue_onsets, onset_curves
from .hopf import (
    HopfCoefficient,
    brake_lyapunov,
    critical_eigenpair,
    first_lyapunov,
    friction_is_linear,
    onset_criticality,
)
from .stability import (
    UNSTABLE_RTOL,
    ZERO_RTOL,
    CEAResult,
    Linearisation,
    Onset,
    cea,
    coulomb_matrices,
    eigenvalues,
    fold,
    jacobian,
    linearise,
    onsets,
    track,
)

__all__ = [
    "UNSTABLE_RTOL",
    "ZERO_RTOL",
    "CEAResult",
    "Linearisation",
    "Onset",
    "cea",
    "coulomb_matrices",
    "eigenvalues",
    "fold",
    "jacobian",
    "linearise",
    "onsets",
    "track",
    "HopfCoefficient",
    "brake_lyapunov",
    "critical_eigenpair",
    "first_lyapunov",
    "friction_is_linear",
    "onset_criticality",
    "OnsetCurve",
    "continue_onset",
    "continue_onsets",
    "onset_curves",
]
