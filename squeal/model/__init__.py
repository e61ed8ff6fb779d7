"""The model: its parameters and presets, the friction laws, and the layout of the state."""

from .friction import FRICTION_FIELDS, LAWS, Coulomb, Stribeck, law_fields, law_of, make_law
from .layout import DERIVED_NAMES, DERIVED_UNITS, DOFS, STATE_NAMES, STATE_UNITS
from .params import DESCRIPTIONS, NAMES, PRESETS, UNITS, ParameterError, Params, preset

__all__ = [
    "FRICTION_FIELDS",
    "LAWS",
    "Coulomb",
    "Stribeck",
    "law_fields",
    "law_of",
    "make_law",
    "DERIVED_NAMES",
    "DERIVED_UNITS",
    "DOFS",
    "STATE_NAMES",
    "STATE_UNITS",
    "DESCRIPTIONS",
    "NAMES",
    "PRESETS",
    "UNITS",
    "ParameterError",
    "Params",
    "preset",
]
