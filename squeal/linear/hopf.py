"""What kind of onset a Hopf point is: the first Lyapunov coefficient l1 and the criticality.

For x' = f(x) with an equilibrium x*, A = Df(x*) having a simple pair +-i omega, and the
multilinear forms B = D^2 f(x*), C = D^3 f(x*) (Kuznetsov, Elements of Applied Bifurcation
Theory, 3rd ed., Sect. 3.5 and 5.4, the invariant formula):

    l1 = Re[ <p, C(q,q,qb)> - 2 <p, B(q, A^-1 B(q,qb))> + <p, B(qb, (2 i omega - A)^-1 B(q,q))> ] / (2 omega)

with A q = i omega q, A^T p = -i omega p, <q, q> = <p, q> = 1 (<u, v> = conj(u) . v).  The
normal form is then rho' = rho (Re lambda + omega l1 rho^2 + ...) in the coordinate z of
x - x* = z q + conj(z q): l1 < 0 supercritical (a small stable cycle grows from the onset),
l1 > 0 subcritical (an unstable cycle below the onset, large motion possible before it).  Its
value depends on the units of the state (SI here); its sign does not.

The brake model in contact and sliding (v_r > 0, the state the CEA linearises about) has one
nonlinearity: the friction force F_f = mu(v_r) F_c, with v_r and F_c linear in the state.  So
B and C follow exactly from the derivatives of mu at v0: with Coulomb friction they vanish and
l1 = 0 (the motion is linear until contact loss or friction reversal, which set the amplitude
of the cycle); with Stribeck friction they do not.  The tanh regularisation multiplies mu by
tanh(eps v_r), whose derivatives at v0 are of order eps exp(-2 eps v0) (0 in double precision
for the paper's eps v0 = 2e4), so l1 is that of the exact sliding model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..model.params import Params
from .stability import jacobian, linearise

DEGENERATE_RTOL = 1e-9  # |Re c| below this share of its terms' sizes: l1 counts as 0


@dataclass(frozen=True)
class HopfCoefficient:
    l1: float  # first Lyapunov coefficient (SI state units, <q, q> = 1)
    omega: float  # rad/s
    criticality: str  # supercritical | subcritical | degenerate
    terms: tuple[complex, complex, complex]  # <p,C(q,q,qb)>, -2<p,B(q,A^-1 B(q,qb))>, <p,B(qb,(2iw-A)^-1 B(q,q))>


def critical_eigenpair(A: np.ndarray, omega: float | None = None) -> tuple[float, np.ndarray]:
    """(omega, q) of the critical pair of A: the eigenvalue with Im > 0 nearest i omega, or
    (omega None) nearest the imaginary axis relative to its size; q its eigenvector."""
    lam, V = np.linalg.eig(np.asarray(A, float))
    up = np.nonzero(lam.imag > 0)[0]
    if omega is None:
        k = up[np.argmin(np.abs(lam[up].real) / np.abs(lam[up]))]
    else:
        k = up[np.argmin(np.abs(lam[up] - 1j * omega))]
    return float(lam[k].imag), V[:, k]


def first_lyapunov(A: np.ndarray, B: Callable, C: Callable, omega: float | None = None) -> HopfCoefficient:
    """l1 at a Hopf point.  B(u, v) and C(u, v, w) are the symmetric multilinear forms (they
    must take complex vectors, without conjugation).  omega: the critical frequency [rad/s];
    default: the eigenvalue with Im > 0 nearest the imaginary axis (relative to its size)."""
    A = np.asarray(A, float)
    n = A.shape[0]
    w, q = critical_eigenpair(A, omega)
    q = q / np.linalg.norm(q)
    lt, W = np.linalg.eig(A.T)
    j = int(np.argmin(np.abs(lt + 1j * w)))  # A^T p = -i omega p
    p = W[:, j]
    p = p / np.conj(np.vdot(p, q))  # <p, q> = conj(p) . q = 1
    qb = np.conj(q)
    t1 = np.vdot(p, C(q, q, qb))
    a = np.linalg.solve(A, B(q, qb))
    t2 = -2 * np.vdot(p, B(q, a))
    b = np.linalg.solve(2j * w * np.eye(n) - A, B(q, q))
    t3 = np.vdot(p, B(qb, b))
    terms = (complex(t1), complex(t2), complex(t3))
    l1 = float((t1 + t2 + t3).real / (2 * w))
    size = sum(abs(t) for t in terms)
    if size == 0 or abs((t1 + t2 + t3).real) <= DEGENERATE_RTOL * size:
        crit = "degenerate"
    else:
        crit = "supercritical" if l1 < 0 else "subcritical"
    return HopfCoefficient(l1, w, crit, terms)


def _mu_derivatives(law, v0: float) -> tuple[float, float, float]:
    """d mu / d v_r, d2, d3 at v_r = v0 > 0 (Coulomb: 0; Stribeck: analytic)."""
    name = getattr(law, "name", "")
    if name == "coulomb":
        return 0.0, 0.0, 0.0
    if name == "stribeck":
        d = (float(law.mu_s) - float(law.mu_k)) * np.exp(-float(law.gamma) * v0)
        g = -float(law.gamma)
        return d * g, d * g * g, d * g * g * g
    raise ValueError(f"no friction derivatives for law {name!r}")


def friction_is_linear(law, v0: float) -> bool:
    """Whether the friction law is linear in the sliding speed at v0 (Coulomb: mu constant), so
    that the model's only nonlinearity at an onset is the contact's and the Hopf point is
    degenerate (l1 = 0)."""
    return not any(_mu_derivatives(law, float(v0)))


def brake_forms(p: Params, law):
    """(A, B, C) of the brake model at its steady-sliding equilibrium (state x1 x2 x3 theta and
    their velocities, SI): A the CEA's Jacobian, B and C from the friction nonlinearity."""
    lin = linearise(p, law)
    if not bool(lin.in_contact):
        raise ValueError("the static equilibrium is not in contact: no smooth Hopf analysis")
    A = jacobian(lin)
    f = {k: float(getattr(p, k)) for k in ("m_p", "I", "h", "e", "k_c", "c_c", "v0")}
    F_c = float(lin.F_c)
    m1, m2, m3 = _mu_derivatives(law, f["v0"])
    h, e = f["h"], f["e"]
    # v_r - v0 and F_c - F_c* as linear forms of the state deviation
    lv = np.array([0, 0, 0, 0, -1.0, 0, 0, -0.5 * h])
    lf = np.array([0, -f["k_c"], f["k_c"], -e * f["k_c"], 0, -f["c_c"], f["c_c"], -e * f["c_c"]])
    # how F_f enters the accelerations: x1'' gets F_f / m_p, theta'' gets F_f h / (2 I)
    bvec = np.array([0, 0, 0, 0, 1.0 / f["m_p"], 0, 0, 0.5 * h / f["I"]])

    def B(u, v):
        a, b = lv @ u, lv @ v
        return bvec * (m1 * (a * (lf @ v) + b * (lf @ u)) + m2 * F_c * a * b)

    def C(u, v, w):
        a, b, c = lv @ u, lv @ v, lv @ w
        return bvec * (m2 * (a * b * (lf @ w) + a * c * (lf @ v) + b * c * (lf @ u)) + m3 * F_c * a * b * c)

    return A, B, C


def onset_criticality(p: Params, law, frequency_hz: float | None = None, coalescence: bool | None = None):
    """(l1, criticality) of the brake model at an onset (p, law) with the critical mode's
    frequency [Hz]: at a Hopf point `brake_lyapunov`'s; at a coalescence (two modes merge: an
    undamped model, no simple Hopf point; default: decided from the linearisation, no damping
    matrix at all) 0 / degenerate when the friction is linear in the sliding speed (Coulomb),
    else NaN / not_hopf.  The vocabulary of every onset: supercritical, subcritical,
    degenerate, not_hopf."""
    if coalescence is None:
        coalescence = not np.any(np.asarray(linearise(p, law).C))
    if coalescence:
        return (0.0, "degenerate") if friction_is_linear(law, float(p.v0)) else (float("nan"), "not_hopf")
    omega = None if frequency_hz is None or not np.isfinite(frequency_hz) else 2 * np.pi * float(frequency_hz)
    r = brake_lyapunov(p, law, omega=omega)
    return r.l1, r.criticality


def brake_lyapunov(p: Params, law, omega: float | None = None) -> HopfCoefficient:
    """l1 and criticality of the brake model at a Hopf point (p, law) (pad in contact, sliding).
    A friction law without velocity dependence (Coulomb) makes the model linear: l1 = 0."""
    if not any(_mu_derivatives(law, float(p.v0))):
        return HopfCoefficient(0.0, float("nan") if omega is None else float(omega), "degenerate", (0j, 0j, 0j))
    A, B, C = brake_forms(p, law)
    return first_lyapunov(A, B, C, omega)
