"""Parameter sets of the 4-DOF disc-brake model (paper Eq. 1), in SI units.

A `Params` holds the structural parameters; the friction law is a separate object
(see `_friction.py`).  Fields may be scalars or equal-shaped numpy arrays: an array-valued
`Params` is a batch of parameter points, which is what the vectorised CEA takes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

UNITS: dict[str, str] = {
    "m_p": "kg",
    "m_d": "kg",
    "I": "kg m^2",
    "h": "m",
    "e": "m",
    "k1": "N/m",
    "k2": "N/m",
    "k3": "N/m",
    "k_r": "N m/rad",
    "k_c": "N/m",
    "c1": "N s/m",
    "c2": "N s/m",
    "c3": "N s/m",
    "c_r": "N m s/rad",
    "c_c": "N s/m",
    "l0": "m",
    "v0": "m/s",
}

DESCRIPTIONS: dict[str, str] = {
    "m_p": "pad mass",
    "m_d": "disc (modal) mass",
    "I": "pad moment of inertia about its centroid",
    "h": "pad thickness",
    "e": "contact-point offset from the pad centroid along x1 (negative: leading side)",
    "k1": "pad tangential stiffness",
    "k2": "pad normal stiffness",
    "k3": "disc normal stiffness",
    "k_r": "pad rotational stiffness",
    "k_c": "contact stiffness",
    "c1": "pad tangential damping",
    "c2": "pad normal damping",
    "c3": "disc normal damping",
    "c_r": "pad rotational damping",
    "c_c": "contact damping",
    "l0": "pre-compression of the contact spring (sets the brake force)",
    "v0": "disc sliding speed",
}


# physical ranges: a mass or inertia far below any brake part's makes the model degenerate
# (natural frequencies beyond any step size), and a value far beyond any brake's overflows the
# model's arithmetic (a stiffness of 1e308 N/m over a mass of 0.4 kg is inf), so each is
# refused, not run and failed.  The bounds are decades beyond the paper's values.
def _rule(lo: str, hi: float, unit: str):
    """(allowed, predicate) for lo (">= x" or "> x") <= hi: the text is what an error names."""
    op, x = lo.split()
    x = float(x)
    low = (lambda a: a >= x) if op == ">=" else (lambda a: a > x)
    return (f"{lo} and <= {hi:g} ({unit})", lambda a: low(a) & (a <= hi))


# field -> (lowest allowed, highest allowed)
_RANGES = {
    "m_p": (">= 1e-6", 1e6),
    "m_d": (">= 1e-6", 1e6),
    "I": (">= 1e-12", 1e6),
    "h": ("> 0", 10.0),
    "e": (">= -10", 10.0),
    "l0": ("> 0", 1.0),
    "v0": ("> 0", 1e3),
    **{k: ("> 0", 1e15) for k in ("k1", "k2", "k3", "k_r", "k_c")},
    **{k: (">= 0", 1e12) for k in ("c1", "c2", "c3", "c_r", "c_c")},
}
_RULES = {k: _rule(lo, hi, UNITS[k]) for k, (lo, hi) in _RANGES.items()}


class ParameterError(ValueError):
    """A parameter value outside its allowed range. `.field` names it."""

    def __init__(self, field: str, value: Any, allowed: str):
        self.field, self.value, self.allowed = field, value, allowed
        super().__init__(f"{field} = {value!r} is not allowed: must be {allowed}")


def check_field(name: str, value: Any, allowed: str, ok) -> None:
    a = np.asarray(value, dtype=float)
    good = np.isfinite(a) & ok(a)
    if not np.all(good):
        bad = a[~good].flat[0] if a.ndim else float(a)
        raise ParameterError(name, float(bad), f"finite and {allowed}" if allowed != "finite" else "finite")


@dataclass(frozen=True)
class Params:
    """Structural parameters of Eq. (1). SI units (see `UNITS`)."""

    m_p: Any
    m_d: Any
    I: Any  # noqa: E741 (I: the paper's pad moment of inertia)
    h: Any
    e: Any
    k1: Any
    k2: Any
    k3: Any
    k_r: Any
    k_c: Any
    c1: Any = 0.0
    c2: Any = 0.0
    c3: Any = 0.0
    c_r: Any = 0.0
    c_c: Any = 0.0
    l0: Any = 1e-4
    v0: Any = 2.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, (bool, str)) or v is None:
                raise ParameterError(f.name, v, "a number")
            allowed, ok = _RULES[f.name]
            check_field(f.name, v, allowed, ok)

    @classmethod
    def of(cls, values) -> Params:
        """The parameters among a mapping's keys (a run's model, a table row, a study's
        columns; other keys, the friction coefficients say, are ignored)."""
        return cls(**{k: values[k] for k in NAMES})

    def replace(self, **kw) -> Params:
        unknown = set(kw) - set(NAMES)
        if unknown:
            raise KeyError(f"unknown model parameter(s) {sorted(unknown)}; allowed: {', '.join(NAMES)}")
        return dataclasses.replace(self, **kw)

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def as_array(self) -> np.ndarray:
        """The 17 fields in `NAMES` order as float64 (scalars only): the compiled core's layout."""
        return np.array([float(getattr(self, n)) for n in NAMES], dtype=np.float64)

    @property
    def is_batch(self) -> bool:
        return any(np.ndim(getattr(self, n)) > 0 for n in NAMES)


NAMES: tuple[str, ...] = tuple(f.name for f in fields(Params))


def _crit(zeta: float, k: float, m: float) -> float:
    """Viscous coefficient giving damping ratio zeta for a spring k on a mass m."""
    return 2.0 * zeta * math.sqrt(k * m)


# ---------------------------------------------------------------------------------------
# Presets.  Values the paper gives are copied from it (docs/MODEL.md).
# The paper leaves open: the preload l0, all damping of the transient runs, the tanh
# steepness, initial conditions and durations.  The choices made here, in one place:
#
# * l0 = 1e-4 m (100 um pre-compression of the contact spring).  With the series stiffness
#   of each set this gives a static normal force of 0.8-1 kN, the order of a passenger-car
#   brake application.  Coulomb CEA does not depend on l0 at all (the linear system is
#   homogeneous in it); the Stribeck CEA does (through F_c*), and the transient amplitudes
#   scale with it.
# * paper-cea: all damping 0, as the paper states for Sect. 3.2.
# * paper-fig7: c1 = 0 so that the uncoupled x1 mode keeps the undamped "stable beating" of
#   Fig. 7a; c2, c3, c_r give 0.5 % of critical damping of each normal/rotational spring on
#   its own mass, so that x2, x3 and theta decay to the equilibrium as Fig. 7a's text says.
# * paper-fig8, paper-fig11: all damping 0.  Sect. 4.2 gives none, and it matters: with the
#   0.5 % of paper-fig7 the contact-loss motion of Fig. 8 dies out within 0.1 s (the linearised
#   system is stable at every mu), while undamped it goes on separating, with a broadband
#   spectrum and a positive Lyapunov exponent, as the paper shows.
# * c_c = 0 everywhere (Eq. 5 has contact damping, the paper's numbers none).
# * v0 = 2 m/s everywhere: the value of Sect. 3.2/4.3 for the Stribeck runs.
# * Friction defaults: Coulomb mu (0.5 for the CEA set, the root-locus value of Fig. 5;
#   0.4 for Fig. 7-11); Stribeck mu_s 0.6, mu_k 0.3, gamma 0.1 s/m (Sect. 3.2).
# ---------------------------------------------------------------------------------------

ZETA_TRANSIENT = 0.005


def _transient_damping(m_p, m_d, I, k2, k3, k_r) -> dict[str, float]:  # noqa: E741 (I: the paper's pad moment of inertia)
    z = ZETA_TRANSIENT
    return {"c1": 0.0, "c2": _crit(z, k2, m_p), "c3": _crit(z, k3, m_d), "c_r": _crit(z, k_r, I), "c_c": 0.0}


def _fig8(k2_ratio: float, k3_ratio: float) -> Params:
    k_c = 5e7
    m_p, m_d, I, k2, k3, k_r = 0.4, 0.5, 5e-4, k2_ratio * k_c, k3_ratio * k_c, 3e5  # noqa: E741 (I: the paper's pad moment of inertia)
    return Params(
        m_p=m_p, m_d=m_d, I=I, h=0.03, e=-0.006, k1=0.2 * k_c, k2=k2, k3=k3, k_r=k_r, k_c=k_c, l0=1e-4, v0=2.0
    )


PRESETS: dict[str, dict[str, Any]] = {
    "paper-cea": {
        "params": Params(
            m_p=0.4, m_d=0.5, I=5.1e-4, h=0.03, e=-0.006, k1=1e8, k2=1e7, k3=1e8, k_r=3e5, k_c=1e8, l0=1e-4, v0=2.0
        ),
        "coulomb": {"mu": 0.5},
        "stribeck": {"mu_s": 0.6, "mu_k": 0.3, "gamma": 0.1},
        "source": "Sect. 3.2, Fig. 4-6 (basic CEA set, all damping 0)",
    },
    "paper-fig7": {
        "params": Params(
            m_p=0.4,
            m_d=0.5,
            I=5e-4,
            h=0.015,
            e=-0.016,
            k1=1e7,
            k2=1e8,
            k3=2e8,
            k_r=2e5,
            k_c=1e7,
            l0=1e-4,
            v0=2.0,
            **_transient_damping(0.4, 0.5, 5e-4, 1e8, 2e8, 2e5),
        ),
        "coulomb": {"mu": 0.4},
        "stribeck": {"mu_s": 0.6, "mu_k": 0.3, "gamma": 0.1},
        "source": "Sect. 4.1, Fig. 7",
    },
    "paper-fig8": {
        "params": _fig8(2.0, 0.2),
        "coulomb": {"mu": 0.4},
        "stribeck": {"mu_s": 0.6, "mu_k": 0.3, "gamma": 0.1},
        "source": "Sect. 4.2, Fig. 8-9 (k1 = k3 = 0.2 k_c, k2 = 2 k_c)",
    },
    "paper-fig11": {
        "params": _fig8(0.6, 2.2),
        "coulomb": {"mu": 0.4},
        "stribeck": {"mu_s": 0.6, "mu_k": 0.3, "gamma": 0.1},
        "source": "Sect. 4.2, Fig. 11 (as Fig. 8 but k2 = 0.6 k_c, k3 = 2.2 k_c)",
    },
}


def preset(name: str) -> dict[str, Any]:
    """The preset named `name`: {'params': Params, 'coulomb': {...}, 'stribeck': {...}}."""
    try:
        return PRESETS[name]
    except KeyError:
        raise KeyError(f"unknown preset {name!r}; allowed: {', '.join(PRESETS)}") from None
