"""The settings of a transient run, in one place.

`SolverOptions` are what the integrator needs; `TransientSpec` adds what the analysis of the
run needs (initial offsets, the analysis window, the Lyapunov exponent).  Every field carries
its unit, what is allowed and a check in its metadata, so that the study format (the keys of
`[transient]`, their types, defaults and allowed values), the validation of a study and the
solver all read the same definition.  Constructing one checks every field and every limit
the solver would hit, and raises `ParameterError` naming the field.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from ..model.layout import STATE_NAMES
from ..model.params import ParameterError

REGULARIZATIONS = ("tanh", "switch")
# when a run ends: at t_end, or once its attractor is identified ("settled": the amplitude fell
# 1000x, or the Poincare maxima repeat; see squeal._transient.settled)
STOPS = ("none", "settled")
MAX_SAMPLES = 50_000_000  # samples a run may keep (t_end * output_rate): ~5 GB of states


def _opt(default, kind: type, unit: str, allowed: str, check: Callable[[Any], bool], sweepable: bool = True):
    return field(
        default=default,
        metadata={"kind": kind, "unit": unit, "allowed": allowed, "check": check, "sweepable": sweepable},
    )


def _pos(v):
    return v > 0


@dataclass(frozen=True)
class SolverOptions:
    """Options of the compiled integrator (`simulate`)."""

    t_end: float = _opt(0.1, float, "s", "a duration in s > 0", _pos)
    # 25 kHz: the presets' highest linear mode is 3.9 kHz (paper-fig8, paper-fig11; the pad or
    # disc alone when separated: at most 3.2 kHz), so the Nyquist frequency 12.5 kHz is 3.2x it
    # and a period of the dominant mode (0.8-1.6 kHz in the paper's runs) has 16-31 samples;
    # the spectra's peaks and the motion classes are those of 50 kHz (tests/test_output_rate.py)
    output_rate: float = _opt(25_000.0, float, "Hz", "a rate in Hz > 0", _pos)
    # floors: rtol below double precision means nothing, and an atol below 1e-30 makes the
    # error norm of a zero state overflow (simulate divided by zero at atol = 1e-300)
    rtol: float = _opt(1e-8, float, "1", "a number in [1e-16, 1)", lambda v: 1e-16 <= v < 1)
    atol: float = _opt(1e-12, float, "(unit of each state)", "a number >= 1e-30", lambda v: v >= 1e-30)
    regularization: str = _opt(
        "tanh", str, "", "one of " + ", ".join(repr(r) for r in REGULARIZATIONS), lambda v: v in REGULARIZATIONS
    )
    epsilon: float = _opt(1e4, float, "s/m", "a steepness in s/m > 0", _pos)
    max_steps: int = _opt(50_000_000, int, "1", "an integer > 0", _pos, sweepable=False)
    max_events: int = _opt(1_000_000, int, "1", "an integer > 0", _pos, sweepable=False)

    def __post_init__(self):
        for f in fields(self):
            if "kind" in f.metadata:
                object.__setattr__(self, f.name, checked_value(f, getattr(self, f.name)))
        if self.t_end * self.output_rate > MAX_SAMPLES:
            raise ParameterError(
                "output_rate",
                self.output_rate,
                f"at most {MAX_SAMPLES / self.t_end:.4g} Hz for t_end = {self.t_end:g} s "
                f"(t_end * output_rate <= {MAX_SAMPLES:.0e} samples a run)",
            )

    @property
    def n_samples(self) -> int:
        return int(math.floor(self.t_end * self.output_rate + 1e-9)) + 1

    def solver_options(self) -> SolverOptions:
        return SolverOptions(**{f.name: getattr(self, f.name) for f in fields(SolverOptions)})


# the largest initial offsets accepted: orders of magnitude beyond any brake's vibration (a
# static compression is ~1e-5 m, a sliding speed a few m/s); larger ones only make every run fail
MAX_OFFSET = {
    "x1": (0.1, "m"),
    "x2": (0.1, "m"),
    "x3": (0.1, "m"),
    "theta": (1.0, "rad"),
    "dx1": (1e3, "m/s"),
    "dx2": (1e3, "m/s"),
    "dx3": (1e3, "m/s"),
    "dtheta": (1e5, "rad/s"),
}


@dataclass(frozen=True)
class TransientSpec(SolverOptions):
    """Everything that defines a transient run besides the model: the `[transient]` section
    of a study, resolved for one run."""

    transient_fraction: float = _opt(0.5, float, "1", "a fraction in [0, 1)", lambda v: 0 <= v < 1)
    lyapunov: bool = _opt(True, bool, "", "true or false", lambda v: True, sweepable=False)
    initial: Mapping[str, float] = field(default_factory=dict, metadata={"unit": "SI (per state)"})
    stop: str = _opt("none", str, "", "one of " + ", ".join(repr(v) for v in STOPS), lambda v: v in STOPS)

    def __post_init__(self):
        super().__post_init__()
        init = {}
        for k, v in dict(self.initial).items():
            if k not in STATE_NAMES:
                raise ParameterError(f"initial.{k}", k, "a state: one of " + ", ".join(STATE_NAMES))
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"initial.{k}", v, "a finite number (offset from the equilibrium, SI)")
            lim, unit = MAX_OFFSET[k]
            if abs(v) > lim:
                raise ParameterError(
                    f"initial.{k}", v, f"at most {lim:g} {unit} in magnitude (far beyond a brake's motion)"
                )
            init[k] = float(v)
        object.__setattr__(self, "initial", dict(sorted(init.items())))

    def canonical(self) -> dict[str, Any]:
        """The run's identity: every setting that can change its result, in a fixed form.
        epsilon does not enter with regularization = "switch" (it has no effect there), nor do
        zero offsets, nor stop at its default "none" (so the run_ids of runs from before the
        field existed stay what they were)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "initial"}
        if self.regularization == "switch":
            out.pop("epsilon")
        if self.stop == "none":
            out.pop("stop")
        out["initial"] = {k: v for k, v in self.initial.items() if v != 0.0}
        return out


def spec_fields(cls=TransientSpec) -> dict[str, Any]:
    """name -> dataclass field of every scalar setting (what `[transient]` accepts besides `initial`)."""
    return {f.name: f for f in fields(cls) if "kind" in f.metadata}


def checked_value(f, v):
    kind, allowed = f.metadata["kind"], f.metadata["allowed"]
    if kind is bool:
        ok = isinstance(v, bool)
    elif kind is int:
        ok = isinstance(v, int) and not isinstance(v, bool)
    elif kind is float:
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    else:
        ok = isinstance(v, kind)
    if not ok or not f.metadata["check"](v):
        raise ParameterError(f.name, v, allowed)
    return float(v) if kind is float else v
