"""CEA: the linear model against the paper's equations and independent computations."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import squeal as s
from squeal.transient import core as _core

BASIC = s.preset("paper-cea")["params"]


def random_params(rng, n=None):
    def u(lo, hi, log=False):
        x = rng.uniform(np.log10(lo), np.log10(hi), n) if log else rng.uniform(lo, hi, n)
        return 10**x if log else x

    return s.Params(
        m_p=u(0.1, 1),
        m_d=u(0.1, 1),
        I=u(1e-4, 1e-3),
        h=u(0.005, 0.04),
        e=u(-0.02, 0.02),
        k1=u(1e6, 1e9, True),
        k2=u(1e6, 1e9, True),
        k3=u(1e6, 1e9, True),
        k_r=u(1e4, 1e6, True),
        k_c=u(1e6, 1e9, True),
        c1=u(0, 50),
        c2=u(0, 50),
        c3=u(0, 50),
        c_r=u(0, 1e-2),
        c_c=u(0, 50),
        l0=u(1e-5, 1e-3, True),
        v0=u(0.1, 20),
    )


def paper_eq5(q, mu):
    """Eq. (5) typed in from the paper, entry by entry."""
    m_p, m_d, I, h, e = q["m_p"], q["m_d"], q["I"], q["h"], q["e"]  # noqa: E741 (I: the paper's pad moment of inertia)
    k1, k2, k3, kr, kc = q["k1"], q["k2"], q["k3"], q["k_r"], q["k_c"]
    c1, c2, c3, cr, cc, l0 = q["c1"], q["c2"], q["c3"], q["c_r"], q["c_c"], q["l0"]
    M = np.diag([m_p, m_p, m_d, I])
    C = np.array(
        [
            [c1, mu * cc, -mu * cc, mu * e * cc],
            [0, c2 + cc, -cc, e * cc],
            [0, -cc, c3 + cc, -e * cc],
            [0, e * cc + 0.5 * mu * h * cc, -e * cc - 0.5 * mu * h * cc, cr + e**2 * cc + 0.5 * mu * h * e * cc],
        ]
    )
    K = np.array(
        [
            [k1, mu * kc, -mu * kc, mu * e * kc],
            [0, k2 + kc, -kc, e * kc],
            [0, -kc, k3 + kc, -e * kc],
            [0, e * kc + 0.5 * mu * h * kc, -e * kc - 0.5 * mu * h * kc, kr + e**2 * kc + 0.5 * mu * h * e * kc],
        ]
    )
    F = np.array([mu * kc * l0, kc * l0, -kc * l0, e * kc * l0 + 0.5 * mu * h * kc * l0])
    return M, C, K, F


def test_matrices_match_eq5_for_random_points():
    rng = np.random.default_rng(1)
    P = random_params(rng, 50)
    mu = rng.uniform(0, 1, 50)
    M, C, K, F = s.coulomb_matrices(P, mu)
    for i in range(50):
        q = {n: getattr(P, n)[i] for n in s.NAMES}
        M0, C0, K0, F0 = paper_eq5(q, mu[i])
        np.testing.assert_allclose(M[i], M0, rtol=1e-14)
        np.testing.assert_allclose(C[i], C0, rtol=1e-14, atol=1e-14 * np.abs(C0).max())
        np.testing.assert_allclose(K[i], K0, rtol=1e-14, atol=1e-14 * np.abs(K0).max())
        np.testing.assert_allclose(F[i], F0, rtol=1e-14, atol=1e-14 * np.abs(F0).max())


def test_equilibrium_solves_eq6_and_nonlinear_rhs_vanishes():
    for name in s.PRESETS:
        pr = s.preset(name)
        for law in (s.Coulomb(**pr["coulomb"]), s.Stribeck(**pr["stribeck"])):
            lin = s.linearise(pr["params"], law)
            assert lin.residual < 1e-12
            assert lin.in_contact and lin.F_c > 0
            # the nonlinear Eq. (1)-(2) in the slip state is at rest there
            y = np.concatenate([lin.x_eq, np.zeros(4)])
            dy = _core.rhs_value(
                y, _core.Model(pr["params"].as_array(), law.law_id, law.core_coeffs(), _core.SWITCH, 0.0), 1, 1
            )
            acc_scale = pr["params"].k_c * pr["params"].l0 / pr["params"].m_p
            assert np.max(np.abs(dy)) < 1e-9 * acc_scale


def numerical_jacobian(p, law, reg, eps):
    """Central differences of the compiled nonlinear right-hand side at the equilibrium."""
    lin = s.linearise(p, law)
    y = np.concatenate([lin.x_eq, np.zeros(4)])
    model = _core.Model(p.as_array(), law.law_id, law.core_coeffs(), reg, eps)
    J = np.zeros((8, 8))
    for j in range(8):
        hstep = 1e-7 * (p.l0 if j < 4 else 1e-2)
        yp, ym = y.copy(), y.copy()
        yp[j] += hstep
        ym[j] -= hstep
        f = lambda z: _core.rhs_value(z, model, 1, 1)
        J[:, j] = (f(yp) - f(ym)) / (2 * hstep)
    return J


@pytest.mark.parametrize("law", [s.Coulomb(0.45), s.Stribeck(0.6, 0.3, 0.7)])
def test_jacobian_equals_linearised_nonlinear_model(law):
    # with damping everywhere so that every C* entry is exercised
    p = BASIC.replace(c1=3.0, c2=5.0, c3=7.0, c_r=1e-3, c_c=11.0, v0=1.3)
    J = s.jacobian(s.linearise(p, law))
    Jn = numerical_jacobian(p, law, 1, 0.0)  # exact (switch) model, slipping
    np.testing.assert_allclose(J, Jn, rtol=2e-6, atol=1e-6 * np.abs(J).max())


def test_stribeck_with_equal_coefficients_is_coulomb():
    rng = np.random.default_rng(2)
    P = random_params(rng, 200)
    mu = rng.uniform(0, 1, 200)
    a = s.cea(P, s.Coulomb(mu))
    b = s.cea(P, s.Stribeck(mu, mu, rng.uniform(0, 5, 200)))
    np.testing.assert_allclose(a.eig, b.eig, rtol=1e-10)


def test_frictionless_undamped_eigenvalues_are_imaginary():
    rng = np.random.default_rng(3)
    P = random_params(rng, 500)
    P = P.replace(c1=0.0, c2=0.0, c3=0.0, c_r=0.0, c_c=0.0)
    r = s.cea(P, s.Coulomb(0.0))
    assert np.all(np.abs(r.real) <= 1e-9 * np.abs(r.eig))
    assert not np.any(r.unstable)
    # and they are the square roots of the generalised eigenvalues of (K, M), symmetric here
    for i in range(0, 500, 50):
        q = {n: np.broadcast_to(getattr(P, n), (500,))[i] for n in s.NAMES}
        M, _, K, _ = paper_eq5(q, 0.0)
        w2 = np.sort(np.linalg.eigvalsh(np.diag(np.diag(M) ** -0.5) @ K @ np.diag(np.diag(M) ** -0.5)))
        np.testing.assert_allclose(np.sort(r.imag[i]) ** 2, w2, rtol=1e-9)


def test_batched_cea_equals_per_point_eigvals_of_unscaled_J():
    rng = np.random.default_rng(4)
    P = random_params(rng, 100)
    law = s.Stribeck(rng.uniform(0.3, 1, 100), rng.uniform(0, 0.3, 100), rng.uniform(0, 3, 100))
    r = s.cea(P, law)
    J = s.jacobian(r.lin)
    for i in range(100):
        ev = np.linalg.eigvals(J[i])
        mine = r.eig[i][r.eig[i].imag > 0]
        # every folded mode with positive frequency is an eigenvalue of the unscaled J
        for lam in mine:
            assert np.min(np.abs(ev - lam)) <= 1e-7 * np.abs(lam)
        assert np.isclose(r.max_real[i], ev.real.max(), atol=1e-7 * np.abs(ev).max())
        # and every eigenvalue of J with positive frequency is one of the folded modes (none lost)
        for lam in ev[ev.imag > 1e-9 * np.abs(ev)]:
            assert np.min(np.abs(mine - lam)) <= 1e-7 * np.abs(lam)


def test_coulomb_onset_of_basic_set_is_0411_and_grid_says_042():
    mus = np.round(np.arange(0.0, 0.8001, 0.01), 10)
    r = s.cea(BASIC, s.Coulomb(mus))
    assert mus[np.argmax(r.is_unstable)] == pytest.approx(0.42)
    on = s.onsets(lambda v: (BASIC, s.Coulomb(v)), mus)
    assert on[0].direction == "destabilising"
    assert round(on[0].value, 3) == 0.411
    # the coupled pair is the one near 3.8 kHz (paper: modes 1-2 of Fig. 4)
    assert 3700 < on[0].frequency_hz < 3900
    # refined by root finding: the margin changes sign within 1e-9 of the root
    for dv, unstable in ((-1e-9, False), (1e-9, True)):
        assert bool(s.cea(BASIC, s.Coulomb(on[0].value + dv)).is_unstable) is unstable


def test_x1_mode_uncoupled_in_coulomb():
    r = s.cea(BASIC, s.Coulomb(np.linspace(0, 0.8, 9)))
    f1 = np.sqrt(BASIC.k1 / BASIC.m_p) / (2 * np.pi)
    assert f1 == pytest.approx(2516.46, abs=0.01)
    assert np.all(np.min(np.abs(r.frequency_hz - f1), axis=1) < 1e-6 * f1)


def test_tracking_keeps_branches_continuous_through_coupling():
    mus = np.linspace(0.0, 0.8, 161)
    r = s.cea(BASIC, s.Coulomb(mus))
    tracked, branch = s.track(r.eig)
    # each branch moves little between neighbouring points (no label jumps) ...
    jumps = np.abs(np.diff(tracked, axis=0)).max(axis=0)
    sorted_jumps = np.abs(np.diff(r.eig, axis=0)).max(axis=0)
    assert np.all(jumps <= sorted_jumps + 1e-9)
    # ... and the branch index maps the frequency-sorted modes onto the tracked ones
    np.testing.assert_array_equal(np.take_along_axis(tracked, branch, axis=1), r.eig)
    # beyond the onset exactly two branches have merged frequencies and opposite real parts
    i = np.searchsorted(mus, 0.5)
    re = np.sort(tracked[i].real)
    assert re[-1] > 100 and re[0] < -100 and abs(re[-1] + re[0]) < 1e-6 * abs(tracked[i]).max()


def _track_reference(eig):
    """The definition of track() written out in numpy, one sweep point at a time: the
    permutation of the next point's modes nearest (sum of squared distances) to the linear
    extrapolation of the two tracked points before it."""
    import itertools

    perms = np.array(list(itertools.permutations(range(4))))
    out = np.empty_like(eig)
    out[..., 0, :] = eig[..., 0, :]
    for i in range(1, eig.shape[-2]):
        pred = out[..., 0, :] if i == 1 else 2 * out[..., i - 1, :] - out[..., i - 2, :]
        cand = eig[..., i, :][..., perms]
        d = cand - pred[..., None, :]
        best = np.argmin(np.sum(d.real**2 + d.imag**2, axis=-1), axis=-1)
        out[..., i, :] = np.take_along_axis(eig[..., i, :], perms[best], axis=-1)
    return out


def test_compiled_tracking_follows_its_definition_on_many_lines_at_once():
    """track() of lines stacked in leading axes (a 2-D map's lines, as the study tables call
    it) gives each line what the point-by-point definition gives, couplings included, and a
    NaN point (a failed eigenvalue) does not break the other lines."""
    mus = np.linspace(0.0, 0.8, 120)
    lines = np.stack(
        [s.cea(BASIC.replace(k_r=np.full_like(mus, kr)), s.Coulomb(mus)).eig for kr in np.linspace(2e4, 4e5, 12)]
    ).reshape(3, 4, 120, 4)
    lines[1, 2, 60] = np.nan
    tracked, branch = s.track(lines)
    ref = _track_reference(lines)
    np.testing.assert_array_equal(tracked[0], ref[0])
    np.testing.assert_array_equal(tracked[2], ref[2])
    np.testing.assert_array_equal(tracked[1, [0, 1, 3]], ref[1, [0, 1, 3]])
    ok = np.isfinite(lines).all(axis=-1)
    np.testing.assert_array_equal(np.take_along_axis(tracked, branch, axis=-1)[ok], lines[ok])
    assert s.track(lines[..., :0, :])[0].shape == lines[..., :0, :].shape
    # two modes crossing on a straight line run on through the crossing (sorted by value
    # they swap at it); a nearest-previous rule would bounce them back
    t = np.linspace(0.05, 0.95, 10)
    crossing = np.sort(np.stack([t, 1 - t, 5 + 0 * t, 7 + 0 * t], axis=-1), axis=-1).astype(complex)
    tracked, _ = s.track(crossing[None])
    np.testing.assert_array_equal(tracked[0], _track_reference(crossing))
    np.testing.assert_allclose(tracked[0, :, :2], np.stack([t, 1 - t], axis=-1))


def test_stribeck_depends_on_preload_and_coulomb_does_not():
    l0 = np.array([1e-5, 1e-4, 1e-3])
    pc = s.cea(BASIC.replace(l0=l0), s.Coulomb(0.5))
    np.testing.assert_allclose(pc.eig, pc.eig[[0, 0, 0]], rtol=1e-12)
    ps = s.cea(BASIC.replace(l0=l0), s.Stribeck(0.6, 0.3, 0.1))
    assert np.all(np.diff(ps.max_real) > 0)  # more normal force, more negative damping


def test_stribeck_negative_damping_sigma():
    law = s.Stribeck(0.6, 0.3, 0.1)
    lin = s.linearise(BASIC, law)
    assert lin.mu_star == pytest.approx(0.3 + 0.3 * np.exp(-0.2))
    assert lin.sigma == pytest.approx(0.1 * 0.3 * np.exp(-0.2))
    assert lin.C[0, 0] == pytest.approx(-lin.sigma * lin.F_c)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_property_random_valid_sets(seed):
    rng = np.random.default_rng(seed)
    P = random_params(rng)
    mu = float(rng.uniform(0, 1))
    r = s.cea(P, s.Coulomb(mu))
    assert r.lin.residual < 1e-10
    assert np.all(np.diff(r.frequency_hz) >= 0)
    # conjugate folding keeps the least stable mode
    ev = np.linalg.eigvals(s.jacobian(r.lin))
    assert r.max_real == pytest.approx(ev.real.max(), abs=1e-7 * np.abs(ev).max())
    # the trace of J is -sum(C_ii / M_ii): the sum of all 8 eigenvalues' real parts
    tr = -np.sum(np.diag(r.lin.C) / np.diag(r.lin.M))
    assert np.sum(ev.real) == pytest.approx(tr, abs=1e-7 * np.abs(ev).max())
