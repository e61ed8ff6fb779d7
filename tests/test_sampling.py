"""Sampling designs (determinism, prefix reuse, distributions) and the statistics of sampled
studies (Wilson interval, Sobol' indices on the Ishigami function)."""

import math

import numpy as np
import pytest
from scipy import stats

from pipeline.study import sampling
from pipeline.study.sampling import Distribution


# the Ishigami function, a known answer for the Sobol' estimators (Saltelli et al. 2010)
def ishigami(x: np.ndarray, a: float = 7.0, b: float = 0.1) -> np.ndarray:
    """The Ishigami function of (n, 3) points in [-pi, pi]^3."""
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


def ishigami_indices(a: float = 7.0, b: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Analytic first-order and total indices of the Ishigami function (inputs uniform on
    [-pi, pi]): V1 = (1 + b pi^4 / 5)^2 / 2, V2 = a^2 / 8, V3 = 0, V13 = 8 b^2 pi^8 / 225."""
    pi4 = math.pi**4
    v1 = 0.5 * (1 + b * pi4 / 5) ** 2
    v2 = a * a / 8
    v13 = 8 * b * b * pi4 * pi4 / 225
    v = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / v, np.array([v1 + v13, v2, v13]) / v


@pytest.mark.parametrize("method", sampling.METHODS)
def test_same_seed_same_samples_other_seed_other_samples(method):
    a = sampling.unit_samples(method, 3, 64, seed=7)
    b = sampling.unit_samples(method, 3, 64, seed=7)
    c = sampling.unit_samples(method, 3, 64, seed=8)
    assert a.shape == (64, 3)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    assert (a >= 0).all() and (a < 1).all()


@pytest.mark.parametrize("method", sampling.PREFIX_METHODS)
@pytest.mark.parametrize("n_small,n_big", [(1, 5), (100, 200), (37, 1000)])
def test_raising_n_keeps_the_first_samples(method, n_small, n_big):
    small = sampling.unit_samples(method, 4, n_small, seed=3)
    big = sampling.unit_samples(method, 4, n_big, seed=3)
    assert np.array_equal(big[:n_small], small)


def test_lhs_is_stratified_for_every_n_but_has_no_prefix_property():
    for n in (10, 20):
        u = sampling.unit_samples("lhs", 2, n, seed=1)
        for j in range(2):  # one point in each of the n strata of every dimension
            assert sorted(np.floor(u[:, j] * n).astype(int)) == list(range(n))
    a, b = sampling.unit_samples("lhs", 2, 10, seed=1), sampling.unit_samples("lhs", 2, 20, seed=1)
    assert not np.allclose(b[:10], a)  # why the study format documents lhs as not reusable


def test_sobol_is_more_uniform_than_random():
    """The scrambled Sobol' design fills the cube evenly: its discrepancy is well below a
    random design's of the same size."""
    d_sobol = stats.qmc.discrepancy(sampling.unit_samples("sobol", 2, 256, seed=0))
    d_rand = np.median([stats.qmc.discrepancy(sampling.unit_samples("random", 2, 256, seed=s)) for s in range(5)])
    assert d_sobol < 0.2 * d_rand


def test_distributions_map_to_their_quantiles():
    u = np.array([0.025, 0.5, 0.975])
    assert np.allclose(Distribution("uniform", 2.0, 6.0).ppf(u), [2.1, 4.0, 5.9])
    assert np.allclose(Distribution("normal", 10.0, 2.0).ppf(u), 10.0 + 2.0 * np.array([-1.959964, 0, 1.959964]))
    assert np.allclose(
        Distribution("lognormal", 1e8, 0.1).ppf(u), 1e8 * np.exp(0.1 * np.array([-1.959964, 0, 1.959964]))
    )
    # the ends of the cube stay finite
    assert np.isfinite(Distribution("normal", 0.0, 1.0).ppf(np.array([0.0, 1.0 - 2**-53]))).all()


def test_sampled_moments_match_the_distributions():
    n = 4096
    s = sampling.sample(
        {
            "k2": Distribution("normal", 2e7, 1e6),
            "kc": Distribution("lognormal", 1e8, 0.1),
            "x2": Distribution("uniform", 0.0, 6e-5),
        },
        n,
        seed=0,
        method="sobol",
    )
    assert abs(s["k2"].mean() - 2e7) < 1e6 * 0.01 and abs(s["k2"].std() / 1e6 - 1) < 0.01
    assert abs(np.median(s["kc"]) / 1e8 - 1) < 0.005 and abs(np.log(s["kc"]).std() / 0.1 - 1) < 0.01
    assert s["x2"].min() >= 0 and s["x2"].max() <= 6e-5 and abs(s["x2"].mean() / 3e-5 - 1) < 0.005


def test_samples_do_not_depend_on_key_order():
    d1 = {"a": Distribution("uniform", 0, 1), "b": Distribution("normal", 0, 1)}
    d2 = dict(reversed(list(d1.items())))
    s1, s2 = sampling.sample(d1, 50, 4, "random"), sampling.sample(d2, 50, 4, "random")
    assert all(np.array_equal(s1[k], s2[k]) for k in d1)


@pytest.mark.parametrize(
    "kind,a,b",
    [
        ("uniform", 1.0, 1.0),
        ("uniform", 2.0, 1.0),
        ("normal", 0.0, 0.0),
        ("normal", 0.0, -1.0),
        ("lognormal", 0.0, 0.1),
        ("lognormal", 1.0, 0.0),
        ("normal", math.nan, 1.0),
        ("beta", 1.0, 2.0),
    ],
)
def test_impossible_distributions_are_refused(kind, a, b):
    with pytest.raises(ValueError):
        Distribution(kind, a, b)


# ---------------------------------------------------------------------------------------
# Wilson interval
# ---------------------------------------------------------------------------------------
def test_wilson_known_values():
    # by hand: 5/10 -> 0.5 -+ 1.96/(1 + 0.38415) sqrt(0.025 + 0.0096) = (0.2366, 0.7634);
    # 0/10 -> (0, 2 * 0.19208 / 1.38415) = (0, 0.2775); Agresti and Coull (1998): 1/20 ->
    # (0.0089, 0.2361)
    lo, hi = sampling.wilson([5, 0, 1, 10], [10, 10, 20, 10])
    assert np.allclose(lo, [0.236593, 0.0, 0.008881, 0.722467], atol=2e-6)
    assert np.allclose(hi, [0.763407, 0.277533, 0.236132, 1.0], atol=2e-6)


def test_wilson_matches_scipy_and_contains_the_proportion():
    rng = np.random.default_rng(0)
    for _ in range(50):
        n = int(rng.integers(1, 500))
        k = int(rng.integers(0, n + 1))
        ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        lo, hi = sampling.wilson(k, n)
        assert abs(lo - ci.low) < 1e-9 and abs(hi - ci.high) < 1e-9
        assert lo <= k / n <= hi


def test_wilson_covers_the_true_proportion_about_95_percent_of_the_time():
    rng = np.random.default_rng(1)
    p, n = 0.3, 200
    k = rng.binomial(n, p, size=20000)
    lo, hi = sampling.wilson(k, n)
    cover = np.mean((lo <= p) & (p <= hi))
    assert 0.935 < cover < 0.965


def test_wilson_of_no_runs_is_nan():
    lo, hi = sampling.wilson(0, 0)
    assert np.isnan(lo) and np.isnan(hi)


# ---------------------------------------------------------------------------------------
# Sobol' indices
# ---------------------------------------------------------------------------------------
def _ishigami_outputs(n, seed=0):
    des = sampling.saltelli_design(3, n, seed)
    x = -np.pi + 2 * np.pi * des.all_points()
    return des, des.split(ishigami(x))


def test_ishigami_analytic_indices():
    s1, st = ishigami_indices()
    # the values quoted in the literature (Saltelli et al. 2008, Table 4.1; Sobol' and Levitan 1999)
    assert np.allclose(s1, [0.3139, 0.4424, 0.0], atol=1e-4)
    assert np.allclose(st, [0.5576, 0.4424, 0.2437], atol=1e-4)


def test_saltelli_design_structure():
    des = sampling.saltelli_design(3, 16, seed=2)
    assert des.A.shape == des.B.shape == (16, 3) and des.AB.shape == (3, 16, 3)
    for i in range(3):
        other = [j for j in range(3) if j != i]
        assert np.array_equal(des.AB[i][:, i], des.B[:, i])
        assert np.array_equal(des.AB[i][:, other], des.A[:, other])
    assert des.all_points().shape == (16 * 5, 3)
    # prefix property of the sobol design carries over
    big = sampling.saltelli_design(3, 32, seed=2)
    assert np.array_equal(big.A[:16], des.A) and np.array_equal(big.B[:16], des.B)


def test_sobol_estimators_recover_the_ishigami_indices():
    des, (fa, fb, fab) = _ishigami_outputs(2**13)
    res = sampling.sobol_indices(fa, fb, fab, n_bootstrap=200, seed=0)
    s1, st = ishigami_indices()
    assert np.allclose(res.first_order, s1, atol=0.02), res.first_order
    assert np.allclose(res.total, st, atol=0.02), res.total
    # the bootstrap intervals are ordered and cover the analytic values
    assert (res.first_order_low <= res.first_order).all() and (res.first_order <= res.first_order_high).all()
    assert (res.first_order_low - 0.01 <= s1).all() and (s1 <= res.first_order_high + 0.01).all()
    assert (res.total_low - 0.01 <= st).all() and (st <= res.total_high + 0.01).all()
    assert res.n == 2**13


def test_sobol_estimators_converge():
    s1, st = ishigami_indices()
    err = []
    for n in (2**8, 2**14):
        _, (fa, fb, fab) = _ishigami_outputs(n, seed=1)
        r = sampling.sobol_indices(fa, fb, fab, n_bootstrap=50)
        err.append(np.abs(r.first_order - s1).max() + np.abs(r.total - st).max())
    assert err[1] < 0.3 * err[0]


def test_sobol_estimators_match_scipy():
    _, (fa, fb, fab) = _ishigami_outputs(2**10)
    ours = sampling.sobol_indices(fa, fb, fab, n_bootstrap=10)
    ref = stats.sobol_indices(func={"f_A": fa[None], "f_B": fb[None], "f_AB": fab[:, None, :]}, n=2**10)
    assert np.allclose(ours.first_order, ref.first_order, rtol=1e-10, atol=1e-12)
    assert np.allclose(ours.total, ref.total_order, rtol=1e-10, atol=1e-12)


def test_sobol_indices_of_a_constant_are_zero_and_of_an_additive_function_exact():
    des = sampling.saltelli_design(2, 256, seed=0)
    fa, fb, fab = des.split(np.full(256 * 4, 3.0))
    r = sampling.sobol_indices(fa, fb, fab, n_bootstrap=10)
    assert np.array_equal(r.first_order, [0, 0]) and np.array_equal(r.total, [0, 0])
    # f = x0 (x1 unused): S0 = ST0 = 1, S1 = ST1 = 0
    fa, fb, fab = des.split(des.all_points()[:, 0])
    r = sampling.sobol_indices(fa, fb, fab, n_bootstrap=10)
    assert abs(r.first_order[0] - 1) < 0.02 and abs(r.total[0] - 1) < 0.02
    assert abs(r.first_order[1]) < 1e-12 and abs(r.total[1]) < 1e-12
