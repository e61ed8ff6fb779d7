"""What a transient run did: spectra, the largest Lyapunov exponent, the 0-1 test for chaos, and
the motion class."""

from .chaos import REGULAR_K, chaos_01, chaos_01_flow, subsample_step
from .lyapunov import Lyapunov, benettin, lyapunov_exponent
from .motion import CHAOS_EFOLDS, CHAOS_K, CHAOS_SIGMAS, DOFS, MOTIONS, Diagnostics, diagnose, kinetic_energy_spectrum
from .spectra import Spectrum, dominant_frequency, spectrum

__all__ = [
    "chaos_01",
    "chaos_01_flow",
    "subsample_step",
    "Lyapunov",
    "benettin",
    "lyapunov_exponent",
    "CHAOS_EFOLDS",
    "CHAOS_K",
    "CHAOS_SIGMAS",
    "DOFS",
    "MOTIONS",
    "REGULAR_K",
    "Diagnostics",
    "diagnose",
    "kinetic_energy_spectrum",
    "Spectrum",
    "dominant_frequency",
    "spectrum",
]
