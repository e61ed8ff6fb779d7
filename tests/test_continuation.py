"""Onset curves by pseudo-arclength continuation: closed-form boundaries first, then the brake
model against its own stability map and the 1-D root finder on lines the curve crosses."""

import numpy as np
import pytest

import squeal
from squeal.linear.continuation import RESIDUAL_TOL, continue_onset, continue_onsets, onset_curves


def _two_dof(K, C=None):
    def mats(x, y):
        x, y = np.asarray(x, float), np.asarray(y, float)
        n = len(x)
        M = np.broadcast_to(np.eye(2), (n, 2, 2))
        KK = np.stack([np.stack(r, -1) for r in K(x, y)], -2)
        CC = np.zeros((n, 2, 2)) if C is None else np.broadcast_to(C, (n, 2, 2))
        return M, CC, KK

    return mats


# coalescence (undamped flutter) boundary with a closed form: the eigenvalues of
# [[1 + (x - xc), 1], [(y - yc)^2 - R^2, 1 - (x - xc)]] merge where (x-xc)^2 + (y-yc)^2 = R^2
XC, YC, R = 0.5, 0.3, 0.1
CIRCLE = _two_dof(lambda x, y: [[1 + (x - XC), np.ones_like(x)], [(y - YC) ** 2 - R**2, 1 - (x - XC)]])


def test_closed_coalescence_curve_is_the_circle_with_two_turning_points():
    curves = continue_onsets(CIRCLE, [(XC, YC - R, None), (XC, YC + R, None)], (0, 1), (0, 1), ds_max=0.01)
    assert len(curves) == 1  # both onsets at x = xc lie on one closed curve
    c = curves[0]
    assert (
        c.formulation == "coalescence"
        and c.closed
        and np.array(c.starts_on_curve) == pytest.approx(np.array([[XC, YC - R], [XC, YC + R]]))
    )
    assert np.max(np.abs(np.hypot(c.x - XC, c.y - YC) - R)) < 1e-12
    assert np.all(c.residual <= RESIDUAL_TOL)
    # it goes all the way round: the angles cover the circle without a gap wider than 2 steps
    ang = np.sort(np.arctan2(c.y - YC, c.x - XC))
    assert np.max(np.diff(np.r_[ang, ang[0] + 2 * np.pi])) < 2 * 0.01 / R
    tp = np.nonzero(c.kind == "turning_point")[0]
    assert len(tp) == 2
    # at x = xc +- R (dx/ds = 0), to within one step
    assert sorted(c.x[tp] - XC) == pytest.approx([-R, R], abs=1e-3)
    assert c.y[tp] == pytest.approx([YC, YC], abs=0.01)
    # inside is unstable: a point just inside has complex eigenvalues of K
    K = CIRCLE(np.array([XC]), np.array([YC]))[2][0]
    assert np.any(np.abs(np.linalg.eigvals(K).imag) > 0)


# damped Hopf boundary with a closed form: M = I, C = c I, K = [[1, y], [-y, 1 + x]]; lambda = i w
# needs s = w^2 - i c w for an eigenvalue s = a +- i b of K, so b^2 = c^2 a:
# y_c(x) = sqrt(x^2 / 4 + c^2 (1 + x / 2))
CD = 0.1
HOPF = _two_dof(lambda x, y: [[np.ones_like(x), y], [-y, 1 + x]], C=CD * np.eye(2))


def y_hopf(x):
    return np.sqrt(x**2 / 4 + CD**2 * (1 + x / 2))


def test_hopf_curve_matches_closed_form_on_a_log_axis_to_both_edges():
    x0 = 0.5
    c = continue_onset(HOPF, (x0, y_hopf(x0)), (0.01, 2.0), (0.0, 1.0), ("log", "linear"))
    assert c.formulation == "hopf" and not c.closed
    assert np.max(np.abs(c.y - y_hopf(c.x))) < 1e-10
    assert np.all(c.residual <= RESIDUAL_TOL)
    assert c.ends == ("boundary", "boundary")
    assert c.kind[0] == "boundary" and c.kind[-1] == "boundary" and list(c.kind).count("onset") == 1
    ends = sorted([(c.x[0], c.y[0]), (c.x[-1], c.y[-1])])
    assert ends[0][0] == pytest.approx(0.01, rel=1e-12)  # the left edge, at y_c(0.01)
    assert ends[1][1] == pytest.approx(1.0, abs=1e-12)  # the top edge, at x with y_c(x) = 1
    # frequency: w^2 = a = 1 + x/2
    assert c.frequency_hz == pytest.approx(np.sqrt(1 + c.x / 2) / (2 * np.pi), rel=1e-9)
    assert not np.any(c.kind == "turning_point")  # y_c is monotonic in x


def test_second_pair_marks_where_another_pair_is_critical():
    # block 2 (eigenvalues 4 +- sqrt((x - 0.47)^2 - 0.05^2)) is merged where |x - 0.47| < 0.05,
    # a band the circle crosses four times, none at a turning point
    def mats(x, y):
        n = len(x)
        K = np.zeros((n, 4, 4))
        K[:, :2, :2] = CIRCLE(x, y)[2]
        d = x - 0.47
        K[:, 2, 2], K[:, 2, 3], K[:, 3, 2], K[:, 3, 3] = 4 + d, 1.0, -(0.05**2), 4 - d
        return np.broadcast_to(np.eye(4), (n, 4, 4)), np.zeros((n, 4, 4)), K

    c = continue_onset(mats, (XC, YC - R), (0, 1), (0, 1), ds_max=0.01)
    assert c.closed and np.all(c.residual <= RESIDUAL_TOL)
    assert np.array_equal(c.other_unstable, np.abs(c.x - 0.47) < 0.05)
    marks = c.x[c.kind == "second_pair"]
    assert len(marks) == 4
    assert np.sort(np.abs(marks - 0.47)) == pytest.approx([0.05] * 4, abs=0.01)


# ---------------------------------------------------------------------------------------
# the brake model: Fig. 5d's (k_r, mu) plane, Coulomb, basic CEA set (undamped: coalescence)
# ---------------------------------------------------------------------------------------
BASIC = squeal.preset("paper-cea")["params"]
XR, YR = (3e4, 6e5), (0.0, 0.8)


def brake_point(x, y):
    return BASIC.replace(k_r=x), squeal.make_law("coulomb", mu=y)


@pytest.fixture(scope="module")
def brake_curves():
    # seeded at the edges too: a 1.55 kHz instability enters at small k_r and large mu without
    # reaching the base k_r = 3e5 (the test on lines of constant k_r finds it if it is missed)
    return onset_curves(brake_point, 3e5, XR, YR, scale=("log", "linear"), ds_max=0.01, seed_edges=True)


def test_brake_curve_starts_at_the_fig4_onset_and_every_point_is_converged(brake_curves):
    assert len(brake_curves) >= 1
    c = brake_curves[0]
    assert c.formulation == "coalescence"
    i = int(np.nonzero(c.kind == "onset")[0][0])
    assert (c.x[i], c.y[i]) == pytest.approx((3e5, 0.411009), rel=1e-5)  # mu_c of docs/MODEL.md
    for c in brake_curves:
        assert np.all(c.residual <= RESIDUAL_TOL)
        assert np.all((c.x >= XR[0] * (1 - 1e-12)) & (c.x <= XR[1] * (1 + 1e-12)))
        assert np.all((c.y >= -1e-12) & (c.y <= YR[1] + 1e-12))


def test_brake_curve_crossings_match_the_root_finder_on_lines_of_constant_k_r(brake_curves):
    """Independent of the continuation: squeal.onsets along mu at k_r values the curve crosses."""
    from squeal.linear.continuation import _Axis, _crossings

    ax, ay = _Axis(*XR, "log"), _Axis(*YR, "linear")
    checked = 0
    for kr in np.geomspace(XR[0] * 1.01, XR[1] * 0.99, 60):
        found = squeal.onsets(
            lambda v, kr=kr: brake_point(np.full(np.shape(v), kr) if np.ndim(v) else kr, v), np.linspace(0, 0.8, 161)
        )
        cross = np.sort(np.concatenate([ay.to_v(_crossings(c, kr, ax, ay)) for c in brake_curves]))
        # every onset on the line is where a curve crosses it, and no curve crosses elsewhere
        assert len(cross) == len(found), (kr, cross, [o.value for o in found])
        for o, y in zip(sorted(found, key=lambda o: o.value), cross):
            assert y == pytest.approx(o.value, abs=1e-3)  # chord error of the polyline (step 0.01) near its tip
        checked += len(found)
    assert checked >= 10


def test_brake_curve_agrees_with_the_stability_map_of_the_plane(brake_curves):
    """Every grid cell the curve passes through has stable and unstable corners; every cell
    with mixed corners is crossed by a curve (grid of squeal.cea, 40 x 40)."""
    kr = np.geomspace(*XR, 40)
    mu = np.linspace(*YR, 41)[1:]  # mu = 0 exactly has zero real parts everywhere
    K, MU = np.meshgrid(kr, mu, indexing="ij")
    unstable = squeal.cea(BASIC.replace(k_r=K), squeal.make_law("coulomb", mu=MU)).is_unstable
    crossed = np.zeros((39, 39), bool)
    for c in brake_curves:
        assert not c.other_unstable.any()  # only one pair is ever unstable in this plane
        i = np.searchsorted(kr, c.x) - 1
        j = np.searchsorted(mu, c.y) - 1
        ok = (i >= 0) & (i < 39) & (j >= 0) & (j < 39)
        crossed[i[ok], j[ok]] = True
        # densify: a segment may pass a cell between two points
        for a in np.linspace(0, 1, 9)[1:-1]:
            xs = np.exp((1 - a) * np.log(c.x[:-1]) + a * np.log(c.x[1:]))
            ys = (1 - a) * c.y[:-1] + a * c.y[1:]
            i, j = np.searchsorted(kr, xs) - 1, np.searchsorted(mu, ys) - 1
            ok = (i >= 0) & (i < 39) & (j >= 0) & (j < 39)
            crossed[i[ok], j[ok]] = True
    corners = np.stack([unstable[:-1, :-1], unstable[1:, :-1], unstable[:-1, 1:], unstable[1:, 1:]])
    mixed = corners.any(0) & ~corners.all(0)
    assert crossed.sum() >= 20
    assert np.all(mixed[crossed]), np.argwhere(crossed & ~mixed)
    assert np.all(crossed[mixed]), np.argwhere(mixed & ~crossed)


def test_brake_onset_curve_of_200_points_takes_few_evaluations():
    """The cost of a curve counted in model evaluations, not seconds (the target was 200 points
    in about 1 s): 737 calls evaluating 2085 (k_r, mu) points gave 195 points when this was
    written; a continuation that loses its predictor or its step control needs many more."""
    calls, points = [], []

    def counted(x, y):
        calls.append(1)
        points.append(max(np.size(x), np.size(y)))
        return brake_point(x, y)

    cs = onset_curves(counted, 3e5, XR, YR, scale=("log", "linear"), ds_max=0.0055)
    n = sum(len(c) for c in cs)
    assert n >= 190
    assert len(calls) <= 6 * n and sum(points) <= 16 * n, (len(calls), sum(points), n)


# ---------------------------------------------------------------------------------------
# the brake model with a Hopf boundary: Stribeck friction against pad damping c1 = 20 N s/m
# (Fig. 7 set), plane (v0, gamma): the negative friction damping sigma F_c of falling friction
# beats c1 inside a tongue that closes at large v0 (a turning point in v0)
# ---------------------------------------------------------------------------------------
STRIBECK_SET = squeal.preset("paper-fig7")["params"].replace(c1=20.0)


def stribeck_point(x, y):
    return STRIBECK_SET.replace(v0=x), squeal.Stribeck(0.6, 0.3, y)


def test_brake_hopf_curve_agrees_with_the_root_finder_and_turns_where_the_onsets_merge():
    from squeal.linear.continuation import _Axis, _crossings

    XS, YS = (0.2, 5.0), (0.0, 20.0)
    curves = onset_curves(stribeck_point, 2.0, XS, YS, scale=("log", "linear"), seed_edges=True)
    assert len(curves) == 1  # the two onsets at v0 = 2 and the edge starts lie on one curve
    c = curves[0]
    assert c.formulation == "hopf" and np.all(c.residual <= RESIDUAL_TOL)
    assert len(c.starts_on_curve) >= 2
    ax, ay = _Axis(*XS, "log"), _Axis(*YS, "linear")
    for v0 in np.geomspace(0.21, 4.9, 12):
        found = squeal.onsets(
            lambda g, v0=v0: stribeck_point(np.full(np.shape(g), v0) if np.ndim(g) else v0, g), np.linspace(*YS, 201)
        )
        cross = np.sort(ay.to_v(_crossings(c, v0, ax, ay)))
        assert len(cross) == len(found), v0
        assert cross == pytest.approx(np.sort([o.value for o in found]), abs=2e-3)  # chord error in gamma
    tp = np.nonzero(c.kind == "turning_point")[0]
    assert len(tp) == 1
    # the turning point is the largest v0 on the curve, beyond every line with two onsets
    assert c.x[tp[0]] == pytest.approx(c.x.max(), rel=1e-3)
    assert (
        c.x.max() > 3.9
        and len(
            squeal.onsets(
                lambda g: stribeck_point(np.full(np.shape(g), c.x.max() * 1.01) if np.ndim(g) else c.x.max() * 1.01, g),
                np.linspace(*YS, 201),
            )
        )
        == 0
    )
