"""What a transient run returns: its samples, events, status and the settings it ran with."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..model.layout import DERIVED_NAMES, STATE_NAMES
from ..model.params import Params
from .options import SolverOptions


@dataclass(frozen=True)
class Events:
    """The events of a run in time order, each with the modes it leaves the model in."""

    t: np.ndarray  # (n,) s
    kind: np.ndarray  # (n,) str, one of _core.EVENT_NAMES
    contact: np.ndarray  # (n,) int8: 1 in contact after the event
    # (n,) int8: friction state after the event, +1/-1 slipping with v_r > 0/< 0, 0 sticking
    # (tanh: the slip direction); at a separation, the state the pad left the disc in
    friction: np.ndarray


@dataclass(frozen=True)
class TransientResult:
    t: np.ndarray  # (n,) s
    y: np.ndarray  # (n, 8) states, STATE_NAMES
    derived: np.ndarray  # (n, 4) d_r, v_r, F_c, F_f
    contact: np.ndarray  # (n,) int8: 1 in contact
    fstate: np.ndarray  # (n,) int8: +1/-1 slip, 0 stick (exact model)
    events: Events
    status: str
    message: str
    steps: int
    rejected: int
    rhs_evals: int
    wall_s: float
    x_eq: np.ndarray  # (4,) static equilibrium
    y0: np.ndarray
    final_state: np.ndarray
    params: Params = field(repr=False)
    law: Any = field(repr=False)
    # the options the run was integrated with; a run that stop = "settled" ended early has
    # them with t_end = the time it stopped, so that its analysis reads it as the run it is
    options: SolverOptions = field(repr=False)
    t_stop: float = float("nan")  # s: where the integration ended (t_end, earlier if it settled or failed)
    settled: str = ""  # stop = "settled": "equilibrium" or "periodic" if it stopped on that, else ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def __getitem__(self, name: str) -> np.ndarray:
        if name in STATE_NAMES:
            return self.y[:, STATE_NAMES.index(name)]
        if name in DERIVED_NAMES:
            return self.derived[:, DERIVED_NAMES.index(name)]
        raise KeyError(f"{name!r}: not one of {STATE_NAMES + DERIVED_NAMES}")
