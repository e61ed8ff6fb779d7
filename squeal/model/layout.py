"""Index layout of the vectors the compiled core works on, in one place.

The parameter vector is `Params.as_array()`: the `Params` fields in declaration order
(`NAMES`).  Each index below is looked up by field name, so that reordering the dataclass
cannot shift them; the import fails if a field of `Params` has no slot here (the core would
not know it).  The core appends a few derived entries after the model parameters.
The state vector is (x1, x2, x3, theta) followed by their velocities; the derived columns of
a sample are (d_r, v_r, F_c, F_f).
"""

from __future__ import annotations

from .params import NAMES

#: the model parameters in the order the core (and the independent reference) unpack them
CORE_NAMES = ("m_p", "m_d", "I", "h", "e", "k1", "k2", "k3", "k_r", "k_c", "c1", "c2", "c3", "c_r", "c_c", "l0", "v0")
(M_P, M_D, INERTIA, H, OFFSET, K1, K2, K3, K_R, K_C, C1, C2, C3, C_R, C_C, L0, V0) = PARAM_INDEX = tuple(
    NAMES.index(n) for n in CORE_NAMES
)
N_MODEL = len(NAMES)
# derived entries (`_core.with_derived`): 1/m_p, 1/m_d, 1/I and 1/(1/m_p + h^2/(4I))
INV_MP, INV_MD, INV_I, INV_STICK = range(N_MODEL, N_MODEL + 4)
N_PARAMS = N_MODEL + 4

STATE_NAMES = ("x1", "x2", "x3", "theta", "dx1", "dx2", "dx3", "dtheta")
STATE_UNITS = ("m", "m", "m", "rad", "m/s", "m/s", "m/s", "rad/s")
X1, X2, X3, THETA, DX1, DX2, DX3, DTHETA = range(8)
DOFS = STATE_NAMES[:4]  # the degrees of freedom
N_STATE = len(STATE_NAMES)

DERIVED_NAMES = ("d_r", "v_r", "F_c", "F_f")
DERIVED_UNITS = ("m", "m/s", "N", "N")
D_R, V_R, F_C, F_F = range(4)

assert sorted(PARAM_INDEX) == list(range(N_MODEL)), (
    f"Params fields {NAMES} and the core's parameter layout {CORE_NAMES} differ: teach squeal/_layout.py the new field"
)
