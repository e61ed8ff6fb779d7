"""Sampled studies ([sample]): validation, expansion (points and samples, prefix reuse of
run_ids), and probability.parquet / cea_statistics.parquet from a real run."""

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from conftest import write_study

from pipeline import study as S
from pipeline.cli import main
from pipeline.report import views
from pipeline.study import sampling

GOOD = """
[study]
name = "ts"
analyses = ["cea", "transient"]
[model]
preset = "paper-fig8"
friction = "coulomb"
mu = 0.4
[sweep]
k2 = [5e7, 1e8]
[transient]
t_end = 0.01
[sample]
n = 8
seed = 3
method = "sobol"
initial = { x2 = { uniform = [0.0, 3e-5] }, dx3 = { normal = [0.0, 0.01] } }
k_c = { lognormal = [1e8, 0.1] }
"""

BAD = [
    # (replace this, with that) -> key the message must name, and a phrase of what is allowed
    ("n = 8", "", "sample.n", "missing"),
    ("n = 8", "n = 0", "sample.n", "integer in 1.."),
    ("n = 8", "n = 2.5", "sample.n", "integer in 1.."),
    ("seed = 3", "seed = -1", "sample.seed", "0..2^63-1"),
    ('method = "sobol"', 'method = "halton"', "sample.method", "'lhs'"),
    ("seed = 3", "seed = 3\nk9 = { uniform = [1, 2] }", "sample.k9", "unknown key"),
    ("k_c = { lognormal = [1e8, 0.1] }", "k_c = { beta = [1, 2] }", "sample.k_c.beta", "unknown distribution"),
    ("k_c = { lognormal = [1e8, 0.1] }", "k_c = 1e8", "sample.k_c", "a distribution"),
    ("k_c = { lognormal = [1e8, 0.1] }", "k_c = { uniform = [2e8, 1e8] }", "sample.k_c.uniform", "lo < hi"),
    ("k_c = { lognormal = [1e8, 0.1] }", "k_c = { uniform = [1e8] }", "sample.k_c.uniform", "two finite numbers"),
    ("k_c = { lognormal = [1e8, 0.1] }", "k_c = { normal = [1e8, 0] }", "sample.k_c.normal", "sd > 0"),
    ("k_c = { lognormal = [1e8, 0.1] }", "k_c = { lognormal = [-1e8, 0.1] }", "sample.k_c.lognormal", "median > 0"),
    (
        "k_c = { lognormal = [1e8, 0.1] }",
        "k_c = { normal = [1e8, 1e9] }",
        "sample.k_c",
        "narrow the distribution",
    ),  # negative k_c
    ("k_c = { lognormal = [1e8, 0.1] }", "k2 = { normal = [5e7, 1e6] }", "sample.k2", "not both"),  # also swept
    ("x2 = { uniform = [0.0, 3e-5] }", "x9 = { uniform = [0.0, 3e-5] }", "sample.initial.x9", "not a state"),
    ("x2 = { uniform = [0.0, 3e-5] }", "x2 = { uniform = [0.0, 0.5] }", "sample.initial.x2", "at most 0.1 m"),
    ("t_end = 0.01", "t_end = 0.01\ninitial = { x2 = 1e-6 }", "sample.initial.x2", "not both"),
    ('analyses = ["cea", "transient"]', 'analyses = ["cea"]', "sample.initial", "no 'transient'"),
    ("n = 8", "n = 600000", "sample.n", "at most 1e+06"),
    ("[sample]", "[sampel]", "sampel", "unknown section"),
]


@pytest.mark.parametrize("old,new,key,allowed", BAD)
def test_a_check_without_samples_finds_every_fault_but_a_drawn_value(tmp_path, old, new, key, allowed):
    """load_study(check_samples=False), what `pipeline list` and the search by name use:
    the same error for every fault of the section, its sizes included, without drawing a
    sample; only a drawn value outside the model's rules passes (validate and run find it)."""
    p = write_study(tmp_path, GOOD.replace(old, new, 1), "s.toml")
    with pytest.raises(S.StudyError) as full:
        S.load_study(p)
    if allowed in ("narrow the distribution", "at most 0.1 m"):  # a value drawn: k_c < 0, x2 > 0.1 m
        light = S.load_study(p, check_samples=False)
        assert light.sample["n"] == 8 and len(light.sample["dists"]) == 3
    else:
        with pytest.raises(S.StudyError) as ei:
            S.load_study(p, check_samples=False)
        assert str(ei.value) == str(full.value)


def test_a_check_without_samples_resolves_the_same_study(tmp_path):
    """The study and its sizes are those of the full check (only the draws are left out)."""
    p = write_study(tmp_path, GOOD, "s.toml")
    full, light = S.load_study(p), S.load_study(p, check_samples=False)
    assert light == full and light.resolved_toml() == full.resolved_toml()
    assert (S.n_cea_points(light), S.n_points(light) * light.n_samples) == (16, 16)


@pytest.mark.parametrize("old,new,key,allowed", BAD)
def test_bad_sample_section_gives_one_line_error_and_exit_2(tmp_path, capsys, old, new, key, allowed):
    text = GOOD.replace(old, new, 1)
    assert text != GOOD
    p = write_study(tmp_path, text, "s.toml")
    with pytest.raises(S.StudyError) as ei:
        S.load_study(p)
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith(str(p)), msg
    assert key in msg and allowed in msg, msg
    assert main(["run", str(p), "--results", str(tmp_path / "res"), "--quiet"]) == 2
    assert not (tmp_path / "res").exists()


def _load(tmp_path, text=GOOD, name="s.toml"):
    return S.load_study(write_study(tmp_path, text, name))


def test_every_point_gets_the_same_n_samples(tmp_path):
    st = _load(tmp_path)
    runs = S.transient_runs(st)
    assert len(runs) == 2 * 8
    assert [(r.point, r.sample) for r in runs] == [(p, s) for p in range(2) for s in range(8)]
    vals = S.sample_values(st)
    for r in runs:
        assert r.model["k2"] == [5e7, 1e8][r.point]
        assert r.model["k_c"] == vals["k_c"][r.sample]
        assert r.spec.initial["x2"] == vals["initial.x2"][r.sample]
        assert r.spec.initial["dx3"] == vals["initial.dx3"][r.sample]
    assert len({r.run_id for r in runs}) == 16
    # the values are those of the design, in [lo, hi], rounded to 12 digits
    raw = sampling.sample(st.sample["dists"], 8, 3, "sobol")
    assert np.allclose(vals["initial.x2"], raw["initial.x2"], rtol=1e-11, atol=0)
    assert (vals["initial.x2"] >= 0).all() and (vals["initial.x2"] <= 3e-5).all()


def test_same_seed_same_runs_and_raising_n_reuses_the_first_runs(tmp_path):
    a = [r.run_id for r in S.transient_runs(_load(tmp_path))]
    assert a == [r.run_id for r in S.transient_runs(_load(tmp_path, name="again.toml"))]
    other = [r.run_id for r in S.transient_runs(_load(tmp_path, GOOD.replace("seed = 3", "seed = 4"), "o.toml"))]
    assert not set(a) & set(other)
    for method in ("sobol", "random"):
        small = _load(tmp_path, GOOD.replace('"sobol"', f'"{method}"'), "m8.toml")
        big = _load(tmp_path, GOOD.replace('"sobol"', f'"{method}"').replace("n = 8", "n = 20"), "m20.toml")
        ids_small = {(r.point, r.sample): r.run_id for r in S.transient_runs(small)}
        ids_big = {(r.point, r.sample): r.run_id for r in S.transient_runs(big)}
        assert all(ids_big[k] == v for k, v in ids_small.items()), method
    # lhs: no prefix property, documented
    small = _load(tmp_path, GOOD.replace('"sobol"', '"lhs"'), "l8.toml")
    big = _load(tmp_path, GOOD.replace('"sobol"', '"lhs"').replace("n = 8", "n = 20"), "l20.toml")
    assert not {r.run_id for r in S.transient_runs(small)} & {r.run_id for r in S.transient_runs(big)}


def test_key_order_in_the_file_does_not_change_the_samples(tmp_path):
    swapped = GOOD.replace(
        "initial = { x2 = { uniform = [0.0, 3e-5] }, dx3 = { normal = [0.0, 0.01] } }",
        "initial = { dx3 = { normal = [0.0, 0.01] }, x2 = { uniform = [0.0, 3e-5] } }",
    )
    assert swapped != GOOD
    a = [r.run_id for r in S.transient_runs(_load(tmp_path))]
    assert a == [r.run_id for r in S.transient_runs(_load(tmp_path, swapped, "sw.toml"))]


def test_resolved_sampled_study_round_trips(tmp_path):
    st = _load(tmp_path)
    again = S.validate(__import__("tomllib").loads(st.resolved_toml()), "resolved")
    assert again.sample == st.sample
    assert [r.run_id for r in S.transient_runs(again)] == [r.run_id for r in S.transient_runs(st)]


def test_sampled_cea_plan_knows_point_and_sample(tmp_path):
    text = """
    [study]
    name = "tc"
    [model]
    preset = "paper-cea"
    [sweep]
    mu = [0.2, 0.5, 0.7]
    k2 = [1e7, 2e7]
    [cea]
    onset_axis = "mu"
    [sample]
    n = 5
    method = "random"
    k_c = { lognormal = [1e8, 0.1] }
    h = { uniform = [0.02, 0.04] }
    """
    st = _load(tmp_path, text, "c.toml")
    cp = S.cea_plan(st)
    pts = S.sweep_points(st)  # mu slowest, k2 fastest; the plan runs lines along mu
    vals = S.sample_values(st)
    assert cp.n == 6 * 5 and len(cp.line_id) == 2 * 5 and cp.line_length == 3
    for i in range(cp.n):
        pt, s = pts[cp.point[i]], cp.sample[i]
        assert cp.columns["mu"][i] == pt["mu"] and cp.columns["k2"][i] == pt["k2"]
        assert cp.columns["k_c"][i] == vals["k_c"][s] and cp.columns["h"][i] == vals["h"][s]
    for li in range(len(cp.line_id)):  # a line holds one sample and one k2, mu rising
        sl = slice(li * 3, li * 3 + 3)
        assert len(set(cp.sample[sl])) == 1 and len(set(cp.columns["k2"][sl])) == 1
        assert list(cp.columns["mu"][sl]) == [0.2, 0.5, 0.7]
    assert sorted(set(zip(cp.point, cp.sample))) == [(p, s) for p in range(6) for s in range(5)]


def test_transient_outcomes_count_the_samples_of_each_point(tmp_path):
    st = _load(tmp_path, GOOD.replace("n = 8", "n = 4"), "o.toml")
    from pipeline.compute.plan import Plan

    plan = Plan(st, None, runs=S.transient_runs(st))
    rows = []
    for r in plan.runs:  # made-up results: point 0 separates in 3 of 4 runs, point 1 in 1 (one run failed)
        failed = r.point == 1 and r.sample == 3
        sep = [[0.1, 0.2, 0.0, 0.3], [0.0, 0.5, 0.0, np.nan]][r.point][r.sample]
        rows.append(
            {
                "run_id": r.run_id,
                "separation_fraction": sep,
                "stick_fraction": np.nan if failed else 0.2,
                "cea_max_real": [10.0, -1.0][r.point],
                "cea_frequency_hz": 1000.0,
                "motion": "failed" if failed else ("chaotic" if sep > 0 else "equilibrium"),
                "lyapunov_status": "run_failed" if failed else ["ok", "off"][r.point],
            }
        )
    prob = views.probability_table(plan, pd.DataFrame(rows), None)
    get = lambda p, o: prob[(prob["point"] == p) & (prob["outcome"] == o)].iloc[0]
    assert list(prob.columns[:1]) == ["k2"] and list(prob["k2"].unique()) == [5e7, 1e8]
    assert (get(0, "separation")["count"], get(0, "separation")["n"]) == (3, 4)
    assert (get(1, "separation")["count"], get(1, "separation")["n"]) == (1, 3)  # the failed run has no fraction
    assert get(0, "separation")["probability"] == 0.75
    lo, hi = sampling.wilson(3, 4)
    assert get(0, "separation")["ci_low"] == lo and get(0, "separation")["ci_high"] == hi
    assert get(0, "stick")["count"] == 4 and get(1, "stick")["n"] == 3
    assert get(0, "cea_unstable")["probability"] == 1.0 and get(1, "cea_unstable")["probability"] == 0.0
    assert get(1, "motion:failed")["count"] == 1 and get(1, "motion:failed")["n"] == 4
    assert get(0, "motion:chaotic")["count"] == 3 and get(0, "motion:equilibrium")["count"] == 1
    assert get(0, "motion:periodic")["count"] == 0
    # point 1 has no Lyapunov exponent (lyapunov = false but its failed run): chaos is not
    # measured there, so it has no probability instead of 0 (the failed run is not chaotic)
    assert (get(1, "motion:chaotic")["n"], get(1, "motion:chaotic")["count"]) == (1, 0)
    assert get(1, "motion:equilibrium")["n"] == 4
    assert set(prob["outcome"]) == set(views.TRANSIENT_OUTCOMES)
    assert len(prob) == 2 * len(views.TRANSIENT_OUTCOMES)


# ---------------------------------------------------------------------------------------
# A real run: a sampled CEA and a sampled transient study
# ---------------------------------------------------------------------------------------
CEA_SAMPLED = """
[study]
name = "ts-cea"
analyses = ["cea"]
[model]
preset = "paper-cea"
[sweep]
mu = { start = 0.3, stop = 0.7, num = 5 }
[sample]
n = 40
seed = 1
method = "sobol"
k2 = { normal = [1e7, 1e6] }
k_c = { lognormal = [1e8, 0.1] }
"""

TR_SAMPLED = """
[study]
name = "ts-tr"
analyses = ["transient"]
[model]
preset = "paper-fig8"
mu = 0.4
[sweep]
k2 = [5e7, 1e8]
[transient]
t_end = 0.01
output_rate = 20000
lyapunov = false
[output]
recordings = false
[sample]
n = 4
seed = 2
initial = { x2 = { uniform = [0.0, 4.6e-5] } }
"""


SALTELLI = """
[study]
name = "ts-sal"
analyses = ["cea"]
[model]
preset = "paper-cea"
[sweep]
mu = [0.5, 0.6]
[sample]
n = 64
seed = 5
method = "saltelli"
k_r = { normal = [3e5, 1.5e4] }
e = { uniform = [-0.007, -0.005] }
v0 = { uniform = [1.0, 3.0] }
"""


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    d = tmp_path_factory.mktemp("sampled")
    res = d / "results"
    codes = [
        main(["run", str(write_study(d, CEA_SAMPLED, "c.toml")), "--results", str(res), "--quiet"]),
        main(["run", str(write_study(d, TR_SAMPLED, "t.toml")), "--results", str(res), "--quiet"]),
        main(["run", str(write_study(d, SALTELLI, "s.toml")), "--results", str(res), "--quiet"]),
    ]
    assert codes == [0, 0, 0]
    return res


def test_sampled_cea_probability_and_statistics_match_the_eigenvalues(ran):
    cea = pd.read_parquet(ran / "ts-cea" / "cea.parquet")
    assert {"point", "sample"} <= set(cea.columns) and cea["run_id"].nunique() == 5 * 40
    per = cea.groupby("run_id").agg(
        point=("point", "first"), mu=("mu", "first"), mx=("real", "max"), unstable=("unstable", "any")
    )
    prob = pd.read_parquet(ran / "ts-cea" / "probability.parquet")
    assert list(prob.columns) == ["mu", "point", "outcome", "count", "n", "probability", "ci_low", "ci_high"]
    assert list(prob["outcome"].unique()) == ["unstable"] and list(prob["point"]) == list(range(5))
    for _, row in prob.iterrows():
        g = per[per["point"] == row["point"]]
        assert row["n"] == 40 and row["count"] == g["unstable"].sum() and g["mu"].iloc[0] == row["mu"]
        assert row["ci_low"] <= row["probability"] <= row["ci_high"]
    assert prob["probability"].iloc[0] < prob["probability"].iloc[-1]  # more unstable at larger mu
    stats = pd.read_parquet(ran / "ts-cea" / "cea_statistics.parquet")
    for _, row in stats.iterrows():
        v = per.loc[per["point"] == row["point"], "mx"].to_numpy()
        assert row["n"] == 40
        assert np.isclose(row["max_real_mean"], v.mean()) and np.isclose(row["max_real_q50"], np.median(v))
        assert np.isclose(row["max_real_q95"], np.quantile(v, 0.95))


def test_sampled_transient_rows_carry_point_and_sample(ran):
    tr = pd.read_parquet(ran / "ts-tr" / "transient.parquet")
    assert len(tr) == 8 and sorted(zip(tr["point"], tr["sample"])) == [(p, s) for p in range(2) for s in range(4)]
    # the same 4 offsets at both points
    assert sorted(tr.loc[tr["point"] == 0, "init_x2"]) == sorted(tr.loc[tr["point"] == 1, "init_x2"])
    prob = pd.read_parquet(ran / "ts-tr" / "probability.parquet")
    assert len(prob) == 2 * len(views.TRANSIENT_OUTCOMES)
    for p in range(2):
        rows = tr[tr["point"] == p]
        sep = prob[(prob["point"] == p) & (prob["outcome"] == "separation")].iloc[0]
        assert sep["count"] == (rows["separation_fraction"] > 0).sum() and sep["k2"] == [5e7, 1e8][p]
        motions = prob[(prob["point"] == p) & prob["outcome"].str.startswith("motion:")]
        chaotic = motions["outcome"] == "motion:chaotic"  # lyapunov = false: not measured
        assert motions["count"].sum() == 4 and (motions.loc[~chaotic, "n"] == 4).all()
        assert motions.loc[chaotic, "n"].tolist() == [0] and np.isnan(motions.loc[chaotic, "probability"]).all()


def test_show_says_chaos_was_not_measured_without_the_exponent(ran, capsys):
    """lyapunov = false: `show` printed P(motion:chaotic) = 0.000 [0.000, 0.029] before."""
    assert main(["show", "ts-tr", "--results", str(ran)]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "P(motion:chaotic)" in ln]
    assert lines and all(ln.endswith("P(motion:chaotic) = not measured") for ln in lines)


def test_sampled_tables_have_units_and_are_in_the_readme(ran):
    from test_tracking import _readme_columns

    for study, tables in (
        ("ts-cea", ("cea", "probability", "cea_statistics")),
        ("ts-tr", ("transient", "probability")),
        ("ts-sal", ("sensitivity",)),
    ):
        for t in tables:
            p = ran / study / f"{t}.parquet"
            df = pd.read_parquet(p)
            units = json.loads(pq.read_schema(p).metadata[b"units"])
            numeric = [c for c in df.columns if pd.api.types.is_numeric_dtype(df[c]) and df[c].dtype != bool]
            assert not [c for c in numeric if c not in units], (study, t)
            listed = _readme_columns(t)
            missing = [
                c
                for c in df.columns
                if c not in listed and not any(q.endswith("*") and c.startswith(q[:-1]) for q in listed)
            ]
            assert not missing, (study, t, missing)


def test_probability_figure_draws_each_outcome_with_its_wilson_band(tmp_path):
    from matplotlib.collections import PolyCollection

    from pipeline.report import figures

    st = _load(
        tmp_path,
        GOOD.replace('analyses = ["cea", "transient"]', 'analyses = ["transient"]').replace(
            "k2 = [5e7, 1e8]", "k2 = [5e7, 1e8, 1.5e8]"
        ),
        "f.toml",
    )
    from pipeline.compute.plan import Plan

    plan = Plan(st, None, runs=S.transient_runs(st))
    rng = np.random.default_rng(0)
    rows = [
        {
            "run_id": r.run_id,
            "separation_fraction": float(rng.random() < 0.3 * r.point),
            "stick_fraction": 0.1,
            "cea_max_real": 1.0,
            "cea_frequency_hz": 1e3,
            "motion": ["periodic", "chaotic"][int(rng.random() < 0.5)],
        }
        for r in plan.runs
    ]
    prob = views.probability_table(plan, pd.DataFrame(rows), None)
    fig = figures.make_figures(st, {"probability": prob, "transient": None, "cea": None})[figures.PROBABILITY]
    left, right = fig.axes[:2]
    sep = prob[prob["outcome"] == "separation"].sort_values("k2")
    line = next(ln for ln in left.get_lines() if "separation" in ln.get_label())
    assert np.allclose(line.get_ydata(), sep["probability"])
    band = [c for c in left.collections if isinstance(c, PolyCollection)][0]
    ys = band.get_paths()[0].vertices[:, 1]
    assert np.isclose(ys.min(), sep["ci_low"].min()) and np.isclose(ys.max(), sep["ci_high"].max())
    assert {ln.get_label() for ln in right.get_lines()} == {"periodic", "chaotic"}
    assert "[" in left.get_ylabel() and "[" in left.get_xlabel()


def test_a_sampled_run_draws_the_probability_figure(ran):
    for study in ("ts-cea", "ts-tr"):
        assert (ran / study / "figures" / "probability.png").exists(), study
    assert (ran / "ts-tr" / "figures" / "transient-summary.png").exists()


def test_saltelli_samples_are_the_design_blocks(tmp_path):
    st = _load(tmp_path, SALTELLI, "sal.toml")
    assert st.n_samples == 64 * (3 + 2)
    v = S.sample_values(st)
    keys = sorted(st.sample["dists"])  # e, k_r, v0
    blk = lambda k, b: v[k][b * 64 : (b + 1) * 64]  # block 0 = A, 1 = B, 2 + i = AB_i
    for i, ki in enumerate(keys):
        for k in keys:
            assert np.array_equal(blk(k, 2 + i), blk(k, 1) if k == ki else blk(k, 0)), (ki, k)
    cp = S.cea_plan(st)
    assert cp.n == 2 * 5 * 64 and cp.sample.max() == 5 * 64 - 1


def test_saltelli_study_gives_sobol_indices_of_the_growth_rate(ran):
    cea = pd.read_parquet(ran / "ts-sal" / "cea.parquet")
    sens = pd.read_parquet(ran / "ts-sal" / "sensitivity.parquet")
    assert len(sens) == 2 * 3 and set(sens["output"]) == {"max_real"} and (sens["n"] == 64).all()
    assert list(sens.columns[:2]) == ["mu", "point"]
    mx = cea.groupby(["point", "sample"])["real"].max()
    for p in range(2):
        f = mx.loc[p].reindex(range(5 * 64)).to_numpy()
        ref = sampling.sobol_indices(f[:64], f[64:128], f[128:].reshape(3, 64), n_bootstrap=views.N_BOOTSTRAP, seed=0)
        rows = sens[sens["point"] == p].set_index("parameter").loc[["e", "k_r", "v0"]]
        assert np.allclose(rows["first_order"], ref.first_order) and np.allclose(rows["total_high"], ref.total_high)
        # v0 does not enter the Coulomb CEA: its mixed matrix gives A's outputs, total index 0 exactly
        assert rows.loc["v0", "total"] == 0.0 and abs(rows.loc["v0", "first_order"]) < 0.05
        assert rows.loc["k_r", "total"] > 0.3  # the rotational stiffness drives the coupling
        assert (rows["total_low"] <= rows["total"] + 1e-12).all() and (
            rows["total"] <= rows["total_high"] + 1e-12
        ).all()
    # the probabilities of a Saltelli study count its independent A and B blocks only
    prob = pd.read_parquet(ran / "ts-sal" / "probability.parquet")
    assert (prob["n"] == 128).all()


def _read_static(rrd, contents):
    """The static columns of `contents` in a recording, read back through a local server
    (rerun-sdk 0.41: rr.server.Server and its dataset reader, index None for static data)."""
    import rerun as rr

    with rr.server.Server(host="127.0.0.1", datasets={"s": [str(rrd)]}) as srv:
        client = srv.client()  # held: the reader's query runs inside the client
        return client.get_dataset("s").filter_contents(contents).reader(index=None).to_pandas()


@pytest.mark.cluster
@pytest.mark.parametrize("study,key,outcome", [("ts-tr", "k2", "separation"), ("ts-cea", "mu", "unstable")])
def test_study_recording_holds_each_probability_with_its_interval(ran, study, key, outcome):
    prob = pd.read_parquet(ran / study / "probability.parquet")
    df = _read_static(ran / study / "study.rrd", ["/probability/**", "/plots/probability/**"])
    assert len(df) == 1
    row = df.iloc[0]
    outcomes = prob["outcome"].unique()
    for o in outcomes:  # every outcome is its own entity, with the table's numbers
        ent = "/probability/" + o.replace(":", "/")
        mine = prob[prob["outcome"] == o].sort_values(key)
        assert row[f"{ent}:key"][0] == key and row[f"{ent}:outcome"][0] == o
        np.testing.assert_array_equal(row[f"{ent}:x"], mine[key].to_numpy())
        for c in ("probability", "ci_low", "ci_high", "count", "n"):
            np.testing.assert_array_equal(row[f"{ent}:{c}"], mine[c].to_numpy(), err_msg=f"{ent} {c}")
        lo, p, hi = (np.asarray(row[f"{ent}:{c}"]) for c in ("ci_low", "probability", "ci_high"))
        n = np.asarray(row[f"{ent}:n"])
        assert np.array_equal(np.isnan(p), n == 0)  # no probability where not measured
        assert np.all(lo[n > 0] <= p[n > 0]) and np.all(p[n > 0] <= hi[n > 0])
    # the plot: for each outcome that is not a motion class, a line through its points and a
    # band of one outline and one bar per point
    plotted = sorted(
        {c.split("/")[3].split(":")[0] for c in df.columns if c.startswith("/plots/probability/")} - {"axes"}
    )
    assert plotted == sorted(o for o in outcomes if not o.startswith("motion:"))
    n_pts = prob[prob["outcome"] == outcome][key].nunique()
    band = row[f"/plots/probability/{outcome}/band:LineStrips2D:strips"]
    assert len(band) == 1 + n_pts
    line_rgba = int(row[f"/plots/probability/{outcome}/probability:LineStrips2D:colors"][0])
    band_rgba = int(row[f"/plots/probability/{outcome}/band:LineStrips2D:colors"][0])
    assert (
        band_rgba >> 8 == line_rgba >> 8 and band_rgba & 0xFF == 110 and line_rgba & 0xFF == 255
    )  # the band: the line's colour, translucent
    assert len(row[f"/plots/probability/{outcome}/points:Points2D:positions"]) == n_pts
