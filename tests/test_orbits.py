"""Periodic orbits, Floquet multipliers and their branches (issue 13 item 3-4): the method on
normal forms with known orbits first (supercritical Hopf, Bautin's subcritical branch with
its fold), then the brake model against independent facts (the trivial multiplier, a long
transient, the CEA onset)."""

import numpy as np
import pytest
from numba import njit

import squeal
from squeal.orbits import Continuation, FlowSystem, continue_branch, hopf_start, shoot

W = 2.0  # rad/s of the normal forms


@njit(cache=True)
def _f(x, y, mu, w, kind):
    r2 = x * x + y * y
    # r' = r g: Hopf r' = mu r - r^3; Bautin mu r + r^3 - r^5; an isola of two Hopf points mu (1 - mu) r - r^3
    if kind == 0:
        g = mu - r2
    elif kind == 1:
        g = mu + r2 - r2 * r2
    else:
        g = mu * (1 - mu) - r2
    return g * x - w * y, w * x + g * y


@njit(cache=True)
def _flow(x0, times, mu, w, kind, nsteps):
    """Classical RK4 with nsteps fixed steps to each time: smooth in x0, t and mu."""
    out = np.empty((times.shape[0], 2))
    for j in range(times.shape[0]):
        h = times[j] / nsteps
        x, y = x0[0], x0[1]
        for _ in range(nsteps):
            a1, b1 = _f(x, y, mu, w, kind)
            a2, b2 = _f(x + 0.5 * h * a1, y + 0.5 * h * b1, mu, w, kind)
            a3, b3 = _f(x + 0.5 * h * a2, y + 0.5 * h * b2, mu, w, kind)
            a4, b4 = _f(x + h * a3, y + h * b3, mu, w, kind)
            x += h * (a1 + 2 * a2 + 2 * a3 + a4) / 6
            y += h * (b1 + 2 * b2 + 2 * b3 + b4) / 6
        out[j, 0], out[j, 1] = x, y
    return out


def normal_form(kind: str, w: float = W, nsteps: int = 1000) -> FlowSystem:
    k = {"hopf": 0, "bautin": 1, "two_hopf": 2}[kind]
    a = (lambda mu: mu * (1 - mu)) if k == 2 else (lambda mu: mu)
    return FlowSystem(
        n=2,
        flow=lambda x0, t, mu: _flow(x0, t, mu, w, k, nsteps),
        rhs=lambda x, mu: np.array(_f(x[0], x[1], mu, w, k)),
        equilibrium=lambda mu: np.zeros(2),
        jacobian=lambda mu: np.array([[a(mu), -w], [w, a(mu)]]),
    )


@pytest.mark.parametrize("mu", [0.05, 0.25, 0.8])
def test_hopf_normal_form_orbit_radius_period_and_multipliers(mu):
    """r' = mu r - r^3, theta' = w: the orbit r = sqrt(mu), T = 2 pi / w, multipliers 1 and
    exp(-2 mu T) (the radial linearisation mu - 3 r^2 = -2 mu over one period)."""
    s = normal_form("hopf")
    o = shoot(s, [1.3 * np.sqrt(mu), 0.2 * np.sqrt(mu)], 1.1 * 2 * np.pi / W, mu)
    T = 2 * np.pi / W
    assert np.hypot(*o.state0) == pytest.approx(np.sqrt(mu), rel=1e-8)
    assert o.period_s == pytest.approx(T, rel=1e-9)
    assert abs(o.trivial_multiplier - 1) < 1e-6
    assert o.max_nontrivial == pytest.approx(np.exp(-2 * mu * T), rel=1e-6)
    assert o.stable and o.residual < 1e-9


def test_hopf_normal_form_branch_from_the_hopf_point():
    """The branch born at mu = 0 grows forward as r = sqrt(mu), stable throughout, its first
    orbit at the onset with vanishing amplitude."""
    s = normal_form("hopf")
    first, tq, size, _ = hopf_start(s, 0.0, 1e-3, (-0.2, 0.5))
    assert first.label == "hopf" and abs(first.value) < 1e-5 and np.hypot(*first.state0) < 1.1e-3
    br, info = continue_branch(s, first, (-0.2, 0.5), Continuation(max_points=80), tangent=tq, size0=size)
    assert info.end == "boundary"
    mu = np.array([o.value for o in br])
    r = np.array([np.hypot(*o.state0) for o in br])
    assert mu[-1] == pytest.approx(0.5) and np.all(np.diff(mu) > -1e-12)
    np.testing.assert_allclose(r[mu > 1e-3], np.sqrt(mu[mu > 1e-3]), rtol=1e-7)
    for o in br:
        if o.value > 1e-3:
            assert o.stable
            assert o.max_nontrivial == pytest.approx(np.exp(-2 * o.value * 2 * np.pi / W), rel=1e-5)
        assert abs(o.trivial_multiplier - 1) < 1e-6
    assert [o.label for o in br[1:]] == [""] * (len(br) - 1)


def test_a_branch_between_two_hopf_points_ends_at_the_second():
    """r' = mu (1 - mu) r - r^3: cycles r^2 = mu (1 - mu) for 0 < mu < 1, born at mu = 0 and
    dying at mu = 1.  The branch from the first Hopf point ends at the second (labelled hopf,
    end "hopf"), on the known curve all along, with its fold-free maximum at mu = 1/2."""
    s = normal_form("two_hopf")
    first, tq, size, _ = hopf_start(s, 0.0, 1e-2, (-0.2, 1.2))
    br, info = continue_branch(
        s, first, (-0.2, 1.2), Continuation(max_points=150), tangent=tq, size0=size, min_size=0.5 * size
    )
    assert info.end == "hopf" and br[0].label == br[-1].label == "hopf"
    assert br[-1].value == pytest.approx(1.0, abs=1e-3) and np.hypot(*br[-1].state0) < 1e-2
    for o in br:
        assert np.hypot(*o.state0) ** 2 == pytest.approx(o.value * (1 - o.value), abs=1e-8)
    assert "fold" not in [o.label for o in br]


def test_bautin_subcritical_branch_folds_at_minus_a_quarter():
    """r' = mu r + r^3 - r^5: the cycles satisfy mu = r^4 - r^2.  From mu = 0 an unstable branch
    grows backwards (mu < 0) to the fold at mu = -1/4, r^2 = 1/2, and returns stable (the radial
    multiplier exp(T (2 r^2 - 4 r^4)))."""
    s = normal_form("bautin")
    first, tq, size, _ = hopf_start(s, 0.0, 1e-3, (-0.5, 0.3))
    br, info = continue_branch(s, first, (-0.5, 0.3), Continuation(max_points=120), tangent=tq, size0=size)
    assert info.end == "boundary"
    labels = [o.label for o in br]
    assert labels[0] == "hopf" and labels.count("fold") == 1
    k = labels.index("fold")
    fold = br[k]
    assert fold.value == pytest.approx(-0.25, abs=1e-4)
    assert np.hypot(*fold.state0) ** 2 == pytest.approx(0.5, abs=1e-4)
    T = 2 * np.pi / W
    for o in br:
        r2 = np.hypot(*o.state0) ** 2
        assert o.value == pytest.approx(r2 * r2 - r2, abs=1e-8)  # on the known curve
        if abs(r2 - 0.5) > 0.02 and r2 > 1e-3:
            assert o.stable == (r2 > 0.5)
            assert o.max_nontrivial == pytest.approx(np.exp(T * (2 * r2 - 4 * r2 * r2)), rel=1e-4)
    assert all(o.value < 0 for o in br[1:k])  # backwards from the Hopf point
    assert br[-1].value == pytest.approx(0.3) and br[-1].stable


# ---------------------------------------------------------------------------------------
# the brake model: the stick-slip set of Fig. 13-14 (Fig. 7 set, k1 = 1e5 N/m, Stribeck
# 0.6 / 0.3 / 0.1 s/m), tanh friction
# ---------------------------------------------------------------------------------------
def stick_slip_set(**kw):
    return squeal.preset("paper-fig7")["params"].replace(k1=1e5, **kw), squeal.Stribeck(0.6, 0.3, 0.1)


@pytest.fixture(scope="module")
def settled_orbit():
    """The stick-slip cycle at v0 = 2 m/s (c1 = 0: the CEA is unstable at every v0), shot
    from a point of a 1 s transient."""
    from squeal.orbits import find_orbit, settled_orbit_guess

    p, law = stick_slip_set(v0=2.0)
    opt = squeal.SolverOptions(regularization="tanh")
    y, T, _ = settled_orbit_guess(p, law, opt, t_settle=1.0)
    return p, law, opt, find_orbit(p, law, opt, y, T, parameter="v0")


def test_brake_orbit_has_the_trivial_multiplier_one(settled_orbit):
    p, law, opt, o = settled_orbit
    assert o.value == 2.0 and o.residual < 1e-8
    assert abs(o.trivial_multiplier - 1) < 1e-6
    assert len(o.multipliers) == 8 and o.stable and o.max_nontrivial < 0.5
    # the orbit creeps (tanh) where the exact model sticks
    assert o.sticks and o.min_v_r > 0 and o.min_d_r > 0


def test_stable_brake_orbit_matches_a_long_transient(settled_orbit):
    """An independent transient (another start, 2 s, the default tolerances) settles to the
    orbit's amplitude and period within 1 %."""
    p, law, opt, o = settled_orbit
    r = squeal.simulate(
        p,
        law,
        squeal.SolverOptions(regularization="tanh", t_end=2.0, output_rate=50000),
        initial={"x2": 5e-6, "dx1": 0.01},
    )
    assert r.ok
    tail = slice(len(r.t) * 3 // 4, None)
    amp = np.max(np.abs(r.y[tail, :4] - r.x_eq), axis=0)
    np.testing.assert_allclose(amp, o.amplitude, rtol=1e-2)
    v = r["dx1"][tail]
    t = r.t[tail]
    down = np.nonzero((v[:-1] > 0) & (v[1:] <= 0) & (r["x1"][tail][:-1] > r.x_eq[0]))[0]
    tc = t[down] + (t[down + 1] - t[down]) * v[down] / (v[down] - v[down + 1])
    assert np.mean(np.diff(tc)) == pytest.approx(o.period_s, rel=1e-2)


def test_branch_from_the_hopf_point_starts_at_the_cea_onset():
    """With c1 = 20 N s/m the negative damping of the Stribeck slope vanishes at a v0: a Hopf
    point.  The branch starts there with vanishing amplitude and a multiplier pair at 1, and
    grows to v0 above the onset, where the equilibrium is stable: subcritical, as the first
    Lyapunov coefficient says."""
    from squeal.linear import brake_lyapunov
    from squeal.orbits import continue_orbits

    p, law = stick_slip_set(c1=20.0)
    opt = squeal.SolverOptions(regularization="tanh")
    rng = (1.0, 4.0)
    on = squeal.onsets(lambda v: (p.replace(v0=np.asarray(v, float)), law), np.linspace(*rng, 61))
    assert len(on) == 1
    vc = on[0].value
    branches = continue_orbits(
        p, law, opt, "v0", rng, Continuation(max_points=12), start="onset", onset_grid=61
    ).branches
    assert len(branches) == 1
    br = branches[0]
    first = br[0]
    d0 = float(squeal.linearise(p.replace(v0=vc), law).F_c / p.k_c)
    assert first.label == "hopf"
    assert first.value == pytest.approx(vc, rel=1e-6)
    assert np.max(first.amplitude) < 0.02 * d0  # vanishing: 1 % of the static compression
    assert first.period_s == pytest.approx(1 / on[0].frequency_hz, rel=1e-5)
    assert np.sum(np.abs(np.abs(first.multipliers) - 1) < 1e-4) == 2  # trivial and the Hopf one
    amp = np.array([o.amplitude[0] for o in br])
    assert np.all(np.diff(amp) > 0) and amp[-1] > 5 * amp[0]
    assert brake_lyapunov(p.replace(v0=vc), law).criticality == "subcritical"
    # near the Hopf point v0 - vc grows like a^2 (2.6e-9 at the first orbits), and a shooting
    # residual of 1e-10 of the orbit's size fixes v0 there only to a few 1e-9
    assert all(o.value >= vc - 1e-8 for o in br) and br[-1].value > vc + 1e-7


@pytest.mark.slow
def test_subcritical_brake_branch_folds_into_the_stable_creep_cycle():
    """The whole branch of the test above: the unstable cycle grows with v0 until the pad
    nearly sticks, folds there (a real multiplier through +1) and returns, stable and creeping,
    to low v0: between the onset and the fold the equilibrium and the large cycle coexist."""
    from squeal.orbits import continue_orbits

    p, law = stick_slip_set(c1=20.0)
    vc = squeal.onsets(lambda v: (p.replace(v0=np.asarray(v, float)), law), np.linspace(1.0, 4.0, 61))[0].value
    (br,) = continue_orbits(
        p,
        law,
        squeal.SolverOptions(regularization="tanh"),
        "v0",
        (1.0, 4.0),
        Continuation(max_points=100),
        start="onset",
        onset_grid=61,
    ).branches
    labels = [o.label for o in br]
    assert labels.count("fold") == 1 and labels.count("stick_onset") == 1
    k = labels.index("fold")
    fold = br[k]
    assert vc + 0.05 < fold.value < vc + 0.15 and fold.value == max(o.value for o in br)
    # unstable before the fold wherever the multiplier is resolved, stable after it
    assert not any(o.stable for o in br[:k] if o.max_nontrivial > 1 + 1e-3)
    assert any(o.max_nontrivial > 1 + 1e-3 for o in br[:k])
    assert all(o.stable for o in br[k + 1 :])
    assert br[-1].value == pytest.approx(1.0) and br[-1].sticks
    assert all(o.min_d_r > 0 for o in br)  # no contact loss on this branch


def test_coulomb_branch_is_vertical_at_the_onset_until_contact_loss_sets_the_amplitude():
    """The basic CEA set (Fig. 4) with 0.5 % damping on every spring (so that the onset is a
    Hopf point; undamped, the orbits below it are not isolated), Coulomb friction, tanh: in
    contact the model is linear, so the branch rises at mu_c with any amplitude (neutral
    multiplier) until min d_r reaches 0 (grazing); beyond, separation bends it to mu > mu_c,
    stable, one separation per period."""
    import math

    from squeal.orbits import continue_orbits

    p = squeal.preset("paper-cea")["params"]
    c = lambda k, m: 2 * 0.005 * math.sqrt(k * m)
    p = p.replace(c1=c(p.k1, p.m_p), c2=c(p.k2, p.m_p), c3=c(p.k3, p.m_d), c_r=c(p.k_r, p.I))
    rng = (0.3, 0.6)
    (on,) = squeal.onsets(lambda v: (p, squeal.Coulomb(np.asarray(v, float))), np.linspace(*rng, 61))
    (br,) = continue_orbits(
        p,
        squeal.Coulomb(0.5),
        squeal.SolverOptions(regularization="tanh"),
        "mu",
        rng,
        Continuation(max_points=60),
        start="onset",
        onset_grid=61,
    ).branches
    labels = [o.label for o in br]
    assert labels[0] == "hopf" and labels.count("grazing") == 1
    g = labels.index("grazing")
    before, after = br[:g], br[g + 1 :]
    assert len(before) > 5 and len(after) > 5
    assert all(abs(o.value - on.value) < 1e-7 for o in br[: g + 1])  # vertical: the linear regime
    assert all(o.min_d_r > 0 and o.n_separations == 0 for o in before)
    amp2 = [o.amplitude[1] for o in before]
    assert np.all(np.diff(amp2) > 0) and amp2[-1] > 20 * amp2[0]
    assert br[g].refined and abs(br[g].min_d_r) < 1e-12 and br[g - 1].min_d_r > 0 and br[g + 1].min_d_r < 0
    assert all(o.min_d_r < 0 and o.n_separations == 1 and o.stable for o in after)
    assert np.all(np.diff([o.value for o in br[g:]]) > 0) and br[-1].value == pytest.approx(rng[1])
    assert all(abs(o.trivial_multiplier - 1) < 1e-6 for o in br)


def test_labels_at_multiplier_crossings_grazing_and_stick_onset():
    """The special points between neighbours on fabricated orbits: a real multiplier through -1
    (period doubling), a complex pair through abs(mu) = 1 (Neimark-Sacker), min d_r through 0
    (grazing, left on the separated side when it cannot be refined), sticking beginning (stick
    onset) and ending (stick end) along the branch, each with its test function's sign change."""
    from squeal.orbits import Orbit
    from squeal.orbits.special import crossings

    def orbit(mults, min_d_r=1e-6, sticks=False):
        m = np.array([1.0] + list(mults), complex)
        return Orbit(
            value=0.0,
            period_s=1.0,
            state0=np.zeros(3),
            amplitude=np.zeros(1),
            min_d_r=min_d_r,
            min_abs_v_r=1.0,
            multipliers=m,
            stable=bool(np.all(np.abs(m[1:]) < 1)),
            label="",
            residual=0.0,
            sticks=sticks,
            stick_test=0.1 if sticks else -0.1,
        )

    def found(a, b):
        return [(lab, k, np.sign(test(a)) * np.sign(test(b))) for lab, test, k in crossings(a, b)]

    assert found(orbit([-0.9, 0.5]), orbit([-0.99, 0.5])) == []
    assert found(orbit([-0.99, 0.5]), orbit([-1.05, 0.5])) == [("period_doubling", 1, -1)]
    ns = found(orbit([0.9 * np.exp(1j), 0.9 * np.exp(-1j)]), orbit([1.1 * np.exp(1j), 1.1 * np.exp(-1j)]))
    assert ns == [("neimark_sacker", 1, -1)]
    assert found(orbit([0.5], 2e-6), orbit([0.5], 1e-7)) == []
    assert found(orbit([0.5], 1e-7), orbit([0.5], -1e-7)) == [("grazing", 1, -1)]
    assert found(orbit([0.5], -1e-7), orbit([0.5], 1e-7)) == [("grazing", 0, -1)]
    assert found(orbit([0.5]), orbit([0.5], sticks=True)) == [("stick_onset", 1, -1)]
    assert found(orbit([0.5], sticks=True), orbit([0.5])) == [("stick_end", 0, -1)]
    assert found(orbit([0.5], sticks=True), orbit([0.5], sticks=True)) == []


def test_the_undamped_coulomb_onset_is_a_coalescence_and_starts_no_branch():
    """The basic CEA set as the paper has it (all damping 0): at mu_c = 0.411 two modes merge
    (flutter), no Hopf point; below it every single-mode motion of the linear regime is
    periodic, so orbits are not isolated.  No branch, and the reason is given."""
    from squeal.orbits import continue_orbits

    p = squeal.preset("paper-cea")["params"]
    branches, infos = continue_orbits(
        p,
        squeal.Coulomb(0.5),
        squeal.SolverOptions(regularization="tanh"),
        "mu",
        (0.3, 0.6),
        Continuation(max_points=10),
        start="onset",
        onset_grid=31,
    )
    assert branches == [] and len(infos) == 1 and "coalescence" in infos[0].end and "0.411" in infos[0].end
