"""The onset_curve analysis through the pipeline: [onset_curve] validation, the task, the
table (units, README columns), caching, and the figure over the stability map."""

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

import pipeline
import squeal
from pipeline import study as S
from pipeline.analyses.onset_curve import onset_curve_run
from pipeline.cli import main
from pipeline.compute.tasks import UNITS
from pipeline.report import figures
from squeal.linear.continuation import RESIDUAL_TOL, _Axis, _crossings, onset_curves

GOOD = """
[study]
name = "t-oc"
description = "onset curves over (k_r, mu)"
analyses = ["cea", "onset_curve"]
[model]
preset = "paper-cea"
friction = "coulomb"
[sweep]
k_r = { start = 1.5e5, stop = 6e5, num = 15, scale = "log" }
mu = { start = 0.0, stop = 0.8, num = 17 }
[cea]
onset_axis = "mu"
[onset_curve]
x = "k_r"
y = "mu"
x_range = [1.5e5, 6e5]
y_range = [0.0, 0.8]
x_scale = "log"
"""

BAD = [
    ('x = "k_r"\n', "", "onset_curve.x", "missing"),
    ('x = "k_r"', 'x = "k9"', "onset_curve.x", "a model parameter"),
    ('y = "mu"', 'y = "k_r"', "onset_curve.y", "other than x"),
    ('y = "mu"', 'y = "mu_s"', "onset_curve.y", "a model parameter"),  # a Stribeck field in a Coulomb study
    ("x_range = [1.5e5, 6e5]", "x_range = [6e5, 1.5e5]", "onset_curve.x_range", "lo < hi"),
    ("x_range = [1.5e5, 6e5]", "x_range = [1.5e5]", "onset_curve.x_range", "two finite numbers"),
    ("x_range = [1.5e5, 6e5]", 'x_range = "wide"', "onset_curve.x_range", "two finite numbers"),
    ("x_range = [1.5e5, 6e5]", "x_range = [1e4, 1e5]", "onset_curve.x_range", "base value"),
    ("x_range = [1.5e5, 6e5]", "x_range = [-1.0, 6e5]", "onset_curve.x_range", "lo > 0 on a log scale"),
    ('x_scale = "log"', 'x_scale = "ln"', "onset_curve.x_scale", "'linear' or 'log'"),
    ("y_range = [0.0, 0.8]", "y_range = [-0.1, 0.8]", "onset_curve.y_range", ">= 0"),
    ('y = "mu"', 'y = "mu"\nstep = 0', "onset_curve.step", "(0, 0.25]"),
    ('y = "mu"', 'y = "mu"\nmax_points = 1.5', "onset_curve.max_points", "integer"),
    ('y = "mu"', 'y = "mu"\nwhat = 1', "onset_curve.what", "unknown key; allowed: x, y, x_range"),
    ('analyses = ["cea", "onset_curve"]', 'analyses = ["cea"]', "onset_curve", "no 'onset_curve'"),
]


@pytest.mark.parametrize("old,new,key,allowed", BAD)
def test_bad_onset_curve_sections_give_one_line_naming_file_key_and_allowed(tmp_path, old, new, key, allowed):
    assert old in GOOD
    p = tmp_path / "s.toml"
    p.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(S.StudyError) as e:
        S.load_study(p)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{p}: {key}: ") and allowed in msg, msg


def test_missing_section_names_the_section(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(GOOD[: GOOD.index("[onset_curve]")])
    with pytest.raises(S.StudyError, match=r"onset_curve\.x: missing"):
        S.load_study(p)


def test_the_section_resolves_with_defaults_and_round_trips(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(GOOD)
    st = S.load_study(p)
    assert st.onset_curve == {
        "x": "k_r",
        "y": "mu",
        "x_range": [1.5e5, 6e5],
        "y_range": [0.0, 0.8],
        "x_scale": "log",
        "y_scale": "linear",
        "step": 0.01,
        "max_points": 2000,
        "onset_grid": 161,
        "seed_edges": False,
    }
    q = tmp_path / "resolved.toml"
    q.write_text(st.resolved_toml().replace("[sweep]\nmode", "[sweep]\nmode", 1))
    again = S.load_study(q)
    assert again.onset_curve == st.onset_curve and again.resolved_toml() == st.resolved_toml()
    # a different setting is a different run; the same study the same run
    assert onset_curve_run(st).run_id == onset_curve_run(again).run_id
    p.write_text(GOOD.replace('y = "mu"', 'y = "mu"\nstep = 0.02'))
    assert onset_curve_run(S.load_study(p)).run_id != onset_curve_run(st).run_id


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    d = tmp_path_factory.mktemp("oc")
    p = d / "oc.toml"
    p.write_text(GOOD)
    res = d / "results"
    code = pipeline.run(str(p), results=str(res), progress=False).exit_code
    return {"code": code, "res": res, "study": p}


def test_the_table_is_the_continuation_of_the_plane(ran):
    assert ran["code"] == 0
    path = ran["res"] / "t-oc" / "onset_curve.parquet"
    oc = pd.read_parquet(path)
    # the same curves as squeal's own, point for point
    base = squeal.preset("paper-cea")["params"]
    ref = onset_curves(
        lambda x, y: (base.replace(k_r=x), squeal.make_law("coulomb", mu=y)),
        3e5,
        (1.5e5, 6e5),
        (0.0, 0.8),
        scale=("log", "linear"),
    )
    assert sorted(oc["curve"].unique()) == list(range(len(ref)))
    for ci, c in enumerate(ref):
        rows = oc[oc["curve"] == ci].sort_values("index")
        assert list(rows["index"]) == list(range(len(c)))
        np.testing.assert_allclose(rows["k_r"], c.x, rtol=1e-12)
        np.testing.assert_allclose(rows["mu"], c.y, rtol=1e-12, atol=1e-15)
        assert list(rows["kind"]) == list(c.kind)
    assert (oc["residual"] <= RESIDUAL_TOL).all()
    assert set(oc["kind"]) <= set(("onset", "regular", "turning_point", "second_pair", "boundary"))
    # unchanged parameters hold the base values; unused friction columns are NaN
    assert (oc["k1"] == 1e8).all() and oc["mu_s"].isna().all()
    # every numeric column has a unit
    units = __import__("json").loads(pq.read_schema(path).metadata[b"units"])
    for c in oc.columns:
        if pd.api.types.is_numeric_dtype(oc[c]) and oc[c].dtype != bool:
            assert c in units and c in UNITS, c


def test_the_curves_cross_each_cea_line_where_its_onset_is(ran):
    """Against the stability map the same run computed: the onsets of every k_r line."""
    oc = pd.read_parquet(ran["res"] / "t-oc" / "onset_curve.parquet")
    on = pd.read_parquet(ran["res"] / "t-oc" / "onsets.parquet")
    ax, ay = _Axis(1.5e5, 6e5, "log"), _Axis(0.0, 0.8, "linear")
    n = 0
    for kr, o in on.groupby("k_r"):
        cross = []
        for _, c in oc.groupby("curve"):
            c = c.sort_values("index")
            cc = squeal.OnsetCurve(c["k_r"].to_numpy(), c["mu"].to_numpy(), None, None, None, None, False, "", (0, 0))
            cross += list(ay.to_v(_crossings(cc, kr, ax, ay)))
        assert sorted(cross) == pytest.approx(sorted(o["value"]), abs=1e-3), kr
        n += len(o)
    assert n >= 4


def test_readme_lists_every_onset_curve_column(ran):
    from test_tracking import _readme_columns

    listed = _readme_columns("onset_curve")
    cols = pq.read_schema(ran["res"] / "t-oc" / "onset_curve.parquet").names
    assert not [c for c in cols if c not in listed]


def test_a_rerun_is_cached_and_the_figure_is_drawn_over_the_map(ran, capsys):
    figs = ran["res"] / "t-oc" / "figures"
    assert (figs / "onset-curves.png").exists() and (figs / "stability-map.png").exists()
    capsys.readouterr()
    assert main(["run", str(ran["study"]), "--results", str(ran["res"])]) == 0
    err = capsys.readouterr().err
    assert "onset_curve: k_r x mu in 1 task; cached" in err and "0 done, 2 cached" in err


def test_without_a_cea_grid_the_curves_are_drawn_alone(ran):
    st = S.validate(
        __import__("tomllib").loads(GOOD.replace('analyses = ["cea", "onset_curve"]', 'analyses = ["onset_curve"]'))
    )
    oc = pd.read_parquet(ran["res"] / "t-oc" / "onset_curve.parquet")
    out = figures.make_figures(st, {"onset_curve": oc})
    assert list(out) == [figures.ONSET_CURVES]
    ax = out[figures.ONSET_CURVES].axes[0]
    assert len(ax.lines) == oc["curve"].nunique() and ax.get_xscale() == "log"
    np.testing.assert_allclose(ax.lines[0].get_xdata(), oc[oc["curve"] == 0].sort_values("index")["k_r"])


def test_coulomb_curves_are_linear_in_contact_so_every_point_is_degenerate(ran):
    oc = pd.read_parquet(ran["res"] / "t-oc" / "onset_curve.parquet")
    assert (oc["l1"] == 0).all() and (oc["criticality"] == "degenerate").all()


def test_stribeck_hopf_curve_carries_l1_of_each_point():
    """A Hopf boundary (Stribeck against c1 on the Fig. 7 set): the task's l1 is squeal's at
    the point and frequency, and falling exponential friction (mu''' < 0: cubic negative
    damping) makes every onset subcritical."""
    import tomllib

    from pipeline.analyses.onset_curve import onset_curve_task
    from squeal.linear import brake_lyapunov

    st = S.validate(
        tomllib.loads("""
[study]
name = "t-oc-stribeck"
analyses = ["onset_curve"]
[model]
preset = "paper-fig7"
friction = "stribeck"
c1 = 20.0
[onset_curve]
x = "v0"
y = "gamma"
x_range = [0.2, 5.0]
y_range = [0.0, 20.0]
x_scale = "log"
""")
    )
    df = onset_curve_task(onset_curve_run(st))
    assert len(df) > 50 and (df["residual"] <= RESIDUAL_TOL).all()
    assert (df["criticality"] == "subcritical").all() and (df["l1"] > 0).all()
    base = squeal.preset("paper-fig7")["params"].replace(c1=20.0)
    for i in (0, len(df) // 2, len(df) - 1):
        r = df.iloc[i]
        ref = brake_lyapunov(
            base.replace(v0=r["v0"]), squeal.Stribeck(0.6, 0.3, r["gamma"]), omega=2 * np.pi * r["frequency_hz"]
        )
        assert r["l1"] == pytest.approx(ref.l1, rel=1e-12)


def test_coulomb_onsets_of_a_cea_sweep_are_degenerate(ran):
    """Every root-found onset of the 1-D sweep carries l1 and criticality: Coulomb friction is
    linear in contact, so each is degenerate (l1 = 0), the onset curves' vocabulary."""
    on = pd.read_parquet(ran["res"] / "t-oc" / "onsets.parquet")
    assert len(on) >= 4
    assert (on["l1"] == 0).all() and (on["criticality"] == "degenerate").all()


STRIBECK_ONSETS = """
[study]
name = "t-onsets-l1"
analyses = ["cea", "onset_curve"]
[model]
preset = "paper-fig7"
friction = "stribeck"
c1 = 20.0
[sweep]
v0 = { start = 1.0, stop = 4.0, num = 31 }
[cea]
onset_axis = "v0"
[onset_curve]
x = "gamma"
y = "v0"
x_range = [0.05, 0.2]
y_range = [1.0, 4.0]
"""


def test_stribeck_onset_of_a_cea_sweep_has_the_onset_curves_l1(tmp_path):
    """The Hopf point of the Fig. 7 set with c1 = 20 N s/m along v0 (subcritical on its whole
    Hopf curve, test_stribeck_hopf_curve_carries_l1_of_each_point; with k1 = 1e5 the orbit
    continuation follows its unstable cycle to a fold, tests/test_orbits.py): onsets.parquet's
    l1 is onset_curve.parquet's at the same point (the curve through gamma = 0.1 starts at the
    same root-found onset), and positive: subcritical."""
    p = tmp_path / "s.toml"
    p.write_text(STRIBECK_ONSETS)
    assert pipeline.run(str(p), results=str(tmp_path / "results"), progress=False).exit_code == 0
    on = pd.read_parquet(tmp_path / "results" / "t-onsets-l1" / "onsets.parquet")
    oc = pd.read_parquet(tmp_path / "results" / "t-onsets-l1" / "onset_curve.parquet")
    assert len(on) == 1
    o = on.iloc[0]
    assert 1.0 < o["value"] < 4.0 and o["gamma"] == 0.1
    assert o["criticality"] == "subcritical" and o["l1"] > 0
    at = oc[(oc["kind"] == "onset") & np.isclose(oc["gamma"], 0.1, rtol=1e-12)]
    assert len(at) == 1
    assert at["v0"].iloc[0] == pytest.approx(o["value"], rel=1e-8)
    assert o["l1"] == pytest.approx(at["l1"].iloc[0], rel=1e-6)
    assert at["criticality"].iloc[0] == "subcritical"
