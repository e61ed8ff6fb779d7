"""Friction laws mu(v_r).

Each law is a frozen dataclass that gives mu(|v_r|) and its slope d mu / d|v_r| (numpy,
broadcasting over batches), the static coefficient mu(0) that bounds sticking, and the
integer id and 3-vector of coefficients that the compiled solver core reads.  A new law is
one more class here plus one branch in `_core.mu_of`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from .params import ParameterError, check_field

# The friction columns every results table carries (NaN where a law does not use one).
FRICTION_FIELDS = ("mu", "mu_s", "mu_k", "gamma")

# physical ranges (a friction coefficient far beyond any pad's overflows the model's arithmetic)
MAX_MU = 10.0
MAX_GAMMA = 1e6  # s/m


@dataclass(frozen=True)
class Coulomb:
    """Constant friction coefficient (paper Sect. 2: mu = mu_s)."""

    mu: Any
    name: ClassVar[str] = "coulomb"
    law_id: ClassVar[int] = 0

    def __post_init__(self):
        check_field("mu", self.mu, ">= 0 and <= 10", lambda a: (a >= 0) & (a <= MAX_MU))

    def mu_of(self, v_abs):
        return np.asarray(self.mu, float) + 0.0 * np.asarray(v_abs, float)

    def slope(self, v_abs):
        return 0.0 * np.asarray(v_abs, float) + 0.0 * np.asarray(self.mu, float)

    @property
    def mu_static(self):
        return self.mu

    def core_coeffs(self) -> np.ndarray:
        return np.array([float(self.mu), 0.0, 0.0])

    def columns(self) -> dict[str, Any]:
        return {"mu": self.mu, "mu_s": np.nan, "mu_k": np.nan, "gamma": np.nan}


@dataclass(frozen=True)
class Stribeck:
    """Eq. (4): mu(v) = mu_k + (mu_s - mu_k) exp(-gamma |v|)."""

    mu_s: Any
    mu_k: Any
    gamma: Any  # s/m
    name: ClassVar[str] = "stribeck"
    law_id: ClassVar[int] = 1

    def __post_init__(self):
        check_field("mu_s", self.mu_s, ">= 0 and <= 10", lambda a: (a >= 0) & (a <= MAX_MU))
        check_field("mu_k", self.mu_k, ">= 0 and <= 10", lambda a: (a >= 0) & (a <= MAX_MU))
        check_field("gamma", self.gamma, ">= 0 and <= 1e6 (s/m)", lambda a: (a >= 0) & (a <= MAX_GAMMA))
        if np.any(np.asarray(self.mu_s) < np.asarray(self.mu_k)):
            raise ParameterError("mu_s", float(np.min(self.mu_s)), f">= mu_k ({float(np.max(self.mu_k))!r})")

    def mu_of(self, v_abs):
        return self.mu_k + (self.mu_s - self.mu_k) * np.exp(-self.gamma * np.asarray(v_abs, float))

    def slope(self, v_abs):
        return -self.gamma * (self.mu_s - self.mu_k) * np.exp(-self.gamma * np.asarray(v_abs, float))

    @property
    def mu_static(self):
        return self.mu_s

    def core_coeffs(self) -> np.ndarray:
        return np.array([float(self.mu_s), float(self.mu_k), float(self.gamma)])

    def columns(self) -> dict[str, Any]:
        return {"mu": np.nan, "mu_s": self.mu_s, "mu_k": self.mu_k, "gamma": self.gamma}


LAWS = {cls.name: cls for cls in (Coulomb, Stribeck)}


def law_fields(name: str) -> tuple[str, ...]:
    return tuple(f.name for f in fields(LAWS[name]))


def make_law(name: str, **coeffs):
    """Build a law by name from its coefficients; unknown names or keys raise KeyError."""
    if name not in LAWS:
        raise KeyError(f"unknown friction law {name!r}; allowed: {', '.join(LAWS)}")
    cls = LAWS[name]
    want = law_fields(name)
    extra = set(coeffs) - set(want)
    if extra:
        raise KeyError(f"friction law {name!r} takes {', '.join(want)}, not {', '.join(sorted(extra))}")
    missing = set(want) - set(coeffs)
    if missing:
        raise KeyError(f"friction law {name!r} needs {', '.join(sorted(missing))}")
    return cls(**coeffs)


def law_of(name: str, values) -> Any:
    """The friction law `name` with its coefficients taken from a mapping (a run's model, a
    table row; other keys are ignored)."""
    return make_law(name, **{k: values[k] for k in law_fields(name)})
