"""First Lyapunov coefficient: known coefficients first (Hopf normal form, van der Pol, the
planar formula on random planar systems), then the brake model's multilinear forms against
finite differences of the independent reference right-hand side."""

import numpy as np
import pytest

import squeal
from squeal.linear.hopf import brake_forms, brake_lyapunov, first_lyapunov


def normal_form(a, b, w):
    # x' = -w y + (a x - b y)(x^2 + y^2), y' = w x + (b x + a y)(x^2 + y^2): z' = i w z + (a + i b) z |z|^2
    # with z = x + i y; in Kuznetsov's normalisation <q, q> = 1 the cubic coefficient is 2 (a + i b)
    A = np.array([[0.0, -w], [w, 0.0]])
    R = np.array([[a, -b], [b, a]])
    B = lambda u, v: np.zeros(2, complex)
    C = lambda u, v, x: 2 * ((u @ v) * (R @ x) + (u @ x) * (R @ v) + (v @ x) * (R @ u))
    return A, B, C


@pytest.mark.parametrize("a,b,w", [(-1.0, 0.0, 1.0), (0.7, -2.0, 3.0), (-0.05, 5.0, 0.2)])
def test_normal_form_gives_l1_equal_2a_over_omega(a, b, w):
    r = first_lyapunov(*normal_form(a, b, w))
    assert r.omega == pytest.approx(w)
    assert r.l1 == pytest.approx(2 * a / w, rel=1e-12)
    assert r.criticality == ("supercritical" if a < 0 else "subcritical")


def test_normal_form_in_rotated_coordinates_with_a_stable_mode_added():
    """An orthogonal change of coordinates keeps <q, q> = 1, hence l1."""
    a, b, w = -0.3, 1.1, 2.0
    A2, _, C2 = normal_form(a, b, w)
    A = np.zeros((3, 3))
    A[:2, :2] = A2
    A[2, 2] = -1.5
    Q, _ = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))
    At = Q @ A @ Q.T
    Bt = lambda u, v: np.zeros(3, complex)

    def Ct(u, v, x):  # C in the rotated coordinates: Q C2(Q^T u, ...) on the planar block
        return Q @ np.r_[C2((Q.T @ u)[:2], (Q.T @ v)[:2], (Q.T @ x)[:2]), 0.0]

    r = first_lyapunov(At, Bt, Ct)
    assert r.l1 == pytest.approx(2 * a / w, rel=1e-10)


def test_van_der_pol_l1_is_minus_a_quarter():
    # x'' + x = mu x' - x^2 x' at mu = 0: averaging gives R' = R (mu/2 - R^2/8), i.e. l1 = -1/4
    A = np.array([[0.0, 1.0], [-1.0, 0.0]])
    B = lambda u, v: np.zeros(2, complex)
    C = lambda u, v, x: np.array([0, -2 * (u[0] * v[0] * x[1] + u[0] * x[0] * v[1] + v[0] * x[0] * u[1])])
    r = first_lyapunov(A, B, C)
    assert r.l1 == pytest.approx(-0.25, rel=1e-12) and r.criticality == "supercritical"


def _planar_l1(A, F2, F3):
    """Kuznetsov's planar formula l1 = Re(i g20 g11 + w g21) / (2 w^2), with g_jk the Taylor
    coefficients of <p, F(z q + conj(z q))>, here from the quadratic and cubic parts F2, F3
    (homogeneous polynomials) by exact polarisation in z, zb."""
    lam, V = np.linalg.eig(A)
    k = int(np.argmax(lam.imag))
    w = lam[k].imag
    q = V[:, k] / np.linalg.norm(V[:, k])
    lt, W = np.linalg.eig(A.T)
    p = W[:, int(np.argmin(np.abs(lt + 1j * w)))]
    p = p / np.conj(np.vdot(p, q))
    qb = q.conj()
    # g(z, zb) = <p, F2(zq + zb qb) + F3(...)>; coefficients by sampling on the unit circle
    n = 64
    th = 2 * np.pi * np.arange(n) / n

    def coeff(F, j, k):  # coefficient of z^j zb^k of <p, F(z q + zb qb)> for |z| = 1, z = e^{i th}
        vals = np.array([np.vdot(p, F(np.exp(1j * t) * q + np.exp(-1j * t) * qb)) for t in th])
        return np.mean(vals * np.exp(-1j * (j - k) * th))

    g20 = 2 * coeff(F2, 2, 0)
    g11 = coeff(F2, 1, 1)
    g21 = 2 * coeff(F3, 2, 1)
    return float((1j * g20 * g11 + w * g21).real / (2 * w * w))


def test_general_formula_matches_the_planar_formula_on_random_planar_systems():
    rng = np.random.default_rng(7)
    for _ in range(5):
        w = rng.uniform(0.5, 3)
        T = rng.normal(size=(2, 2))
        A = T @ np.array([[0, -w], [w, 0]]) @ np.linalg.inv(T)  # non-normal, still +- i w
        Q = rng.normal(size=(2, 2, 2))
        Q = (Q + Q.transpose(0, 2, 1)) / 2  # F2_i(x) = x^T Q_i x
        Cc = rng.normal(size=(2, 2, 2, 2))
        Cc = (
            sum(Cc.transpose(0, *perm) for perm in [(1, 2, 3), (1, 3, 2), (2, 1, 3), (2, 3, 1), (3, 1, 2), (3, 2, 1)])
            / 6
        )
        F2 = lambda x, Q=Q: np.einsum("ijk,j,k->i", Q, x, x)
        F3 = lambda x, Cc=Cc: np.einsum("ijkl,j,k,l->i", Cc, x, x, x)
        B = lambda u, v, Q=Q: 2 * np.einsum("ijk,j,k->i", Q, u, v)
        C = lambda u, v, x, Cc=Cc: 6 * np.einsum("ijkl,j,k,l->i", Cc, u, v, x)
        r = first_lyapunov(A, B, C)
        assert r.l1 == pytest.approx(_planar_l1(A, F2, F3), rel=1e-9)


def test_coulomb_in_contact_is_linear_so_l1_is_zero_and_degenerate():
    p = squeal.preset("paper-fig7")["params"]
    r = brake_lyapunov(p, squeal.Coulomb(0.4))
    assert r.l1 == 0.0 and r.criticality == "degenerate"


STRIBECK_SET = squeal.preset("paper-fig7")["params"]
STRIBECK = squeal.Stribeck(0.6, 0.3, 0.1)


def test_brake_forms_match_finite_differences_of_the_reference_rhs():
    """B(u, u) and C(u, u, u) against central differences of squeal.transient.reference's own
    right-hand side (exact stick-slip model, sliding), along random directions."""
    from squeal.transient.reference import _ref_rhs, _unpack

    p, law = STRIBECK_SET.replace(v0=0.5), squeal.Stribeck(0.6, 0.3, 2.0)
    A, B, C = brake_forms(p, law)
    lin = squeal.linearise(p, law)
    s0 = np.r_[lin.x_eq, np.zeros(4)]
    q = np.array(_unpack(p))
    f = lambda s: _ref_rhs(0.0, s, q, law.law_id, law.core_coeffs(), 1, 1e4, True, 1)
    assert np.max(np.abs(f(s0))) < 1e-6 * np.max(np.abs(A @ np.r_[lin.x_eq, np.zeros(4)]))  # an equilibrium
    rng = np.random.default_rng(3)
    for _ in range(3):
        u = rng.normal(size=8) * np.r_[np.full(4, 1e-6), np.full(4, 1e-2)]
        hstep = 1.0
        d2 = (f(s0 + hstep * u) - 2 * f(s0) + f(s0 - hstep * u)) / hstep**2
        d3 = (f(s0 + 2 * hstep * u) - 2 * f(s0 + hstep * u) + 2 * f(s0 - hstep * u) - f(s0 - 2 * hstep * u)) / (
            2 * hstep**3
        )
        scale2 = np.max(np.abs(B(u, u)))
        assert scale2 > 0
        np.testing.assert_allclose(d2, B(u, u), atol=1e-4 * scale2)
        scale3 = np.max(np.abs(C(u, u, u)))
        np.testing.assert_allclose(d3, C(u, u, u), atol=2e-3 * scale3)
