"""The orbits analysis through the pipeline: [orbits] validation, its identity, the plan."""

import pytest

import pipeline
from pipeline import study as S
from pipeline.analyses.orbits import orbits_run

GOOD = """
[study]
name = "t-orb"
description = "limit cycles against mu"
analyses = ["orbits"]
[model]
preset = "paper-cea"
friction = "coulomb"
[transient]
regularization = "tanh"
[orbits]
parameter = "mu"
range = [0.3, 0.6]
start = "onset"
"""

BAD = [
    ('parameter = "mu"\n', "", "orbits.parameter", "missing"),
    ('parameter = "mu"', 'parameter = "k9"', "orbits.parameter", "a model parameter"),
    ('parameter = "mu"', 'parameter = "mu_s"', "orbits.parameter", "a model parameter"),  # a Stribeck field
    ("range = [0.3, 0.6]", "range = [0.6, 0.3]", "orbits.range", "lo < hi"),
    ("range = [0.3, 0.6]", "range = [0.3]", "orbits.range", "two finite numbers"),
    ("range = [0.3, 0.6]", "range = [-0.3, 0.6]", "orbits.range", ">= 0"),
    ('start = "onset"', 'start = "zero"', "orbits.start", "'onset' or 'transient'"),
    ('start = "onset"', 'start = "onset"\nmax_points = 0', "orbits.max_points", "1..10000"),
    ('start = "onset"', 'start = "onset"\nbranch = 1', "orbits.branch", "unknown key; allowed: parameter, range"),
    ('analyses = ["orbits"]', 'analyses = ["cea"]', "orbits", "no 'orbits'"),
]


@pytest.mark.parametrize("old,new,key,allowed", BAD)
def test_bad_orbits_sections_give_one_line_naming_file_key_and_allowed(tmp_path, old, new, key, allowed):
    assert old in GOOD
    p = tmp_path / "s.toml"
    p.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(S.StudyError) as e:
        S.load_study(p)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{p}: {key}: ") and allowed in msg, msg


def test_the_section_resolves_round_trips_and_its_identity_follows_the_transient_settings(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(GOOD)
    st = S.load_study(p)
    assert st.orbits == {"parameter": "mu", "range": [0.3, 0.6], "start": "onset", "max_points": 100}
    q = tmp_path / "again.toml"
    q.write_text(st.resolved_toml())
    again = S.load_study(q)
    assert again.orbits == st.orbits
    run = orbits_run(st)
    assert orbits_run(again).run_id == run.run_id
    assert run.spec.regularization == "tanh"
    # the shooting uses [transient]: another tolerance is another computation
    p.write_text(GOOD.replace('regularization = "tanh"', 'regularization = "tanh"\nrtol = 1e-9'))
    assert orbits_run(S.load_study(p)).run_id != run.run_id
    # and another range too
    p.write_text(GOOD.replace("range = [0.3, 0.6]", "range = [0.3, 0.7]"))
    assert orbits_run(S.load_study(p)).run_id != run.run_id


def _synthetic_orbits(st):
    """Two branches: a stable one and one that loses stability at a fold."""
    import numpy as np
    import pandas as pd

    rows = []
    for b, (mus, stab, labels) in enumerate(
        [
            (np.linspace(0.42, 0.6, 5), [True] * 5, ["hopf", "", "", "grazing", ""]),
            (np.linspace(0.45, 0.55, 4), [True, True, False, False], ["", "", "fold", ""]),
        ]
    ):
        for i, (m, s_, lab) in enumerate(zip(mus, stab, labels)):
            rows.append(
                {
                    "mu": m,
                    "branch": b,
                    "index": i,
                    "amplitude_x1": 1e-6 * (i + 1),
                    "frequency_hz": 3800.0 + i,
                    "stable": s_,
                    "label": lab,
                    "max_multiplier": 0.5 if s_ else 1.5,
                }
            )
    return pd.DataFrame(rows)


def test_the_orbits_figure_draws_stable_solid_unstable_dashed_and_marks_special_points(tmp_path):
    from pipeline.report import figures

    p = tmp_path / "s.toml"
    p.write_text(GOOD)
    st = S.load_study(p)
    figs = figures.make_figures(st, {"orbits": _synthetic_orbits(st)})
    assert set(figs) == {figures.ORBITS}
    ax = figs[figures.ORBITS].axes[0]
    styles = [ln.get_linestyle() for ln in ax.get_lines()]
    # branch 0: 4 solid segments; branch 1: stable-stable solid, then two touching an unstable orbit
    assert styles.count("-") == 5 and styles.count("--") == 2, styles
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    for want in ("Hopf point", "fold", "grazing (separation begins)", "stable orbit", "unstable orbit"):
        assert want in legend, legend
    assert "stick onset" not in legend  # only the labels present


DAMPED = """
[study]
name = "t-orb-run"
description = "the basic set with 0.5 % damping through its onset"
analyses = ["orbits"]
[model]
preset = "paper-cea"
friction = "coulomb"
mu = 0.5
c1 = 63.2456
c2 = 20.0
c3 = 70.7107
c_r = 0.123693
[transient]
regularization = "tanh"
[orbits]
parameter = "mu"
range = [0.3, 0.6]
start = "onset"
max_points = 60
"""


@pytest.fixture(scope="module")
def ran_orbits(tmp_path_factory):
    d = tmp_path_factory.mktemp("orb")
    p = d / "orb.toml"
    p.write_text(DAMPED)
    res = d / "results"
    return {"code": pipeline.run(str(p), results=str(res), progress=False).exit_code, "res": res, "study": p}


def test_the_branch_starts_at_the_cea_onset_and_grazes_where_min_d_r_crosses_zero(ran_orbits):
    """Through `pipeline run`: the table is squeal's continuation, its first orbit at the
    onset the CEA root finder gives (independently), vanishing; the grazing label where the
    smallest contact compression reaches 0, refined to it; every numeric column with a unit."""
    import json

    import numpy as np
    import pandas as pd
    import pyarrow.parquet as pq

    import squeal
    from pipeline.compute.tasks import UNITS

    assert ran_orbits["code"] == 0
    path = ran_orbits["res"] / "t-orb-run" / "orbits.parquet"
    o = pd.read_parquet(path).sort_values(["branch", "index"])
    assert list(o["branch"].unique()) == [0] and list(o["index"]) == list(range(len(o)))
    st = S.load_study(ran_orbits["study"])
    p = squeal.Params.of(st.model)
    onset = [
        x.value
        for x in squeal.onsets(lambda v: (p, squeal.Coulomb(np.asarray(v, float))), np.linspace(0.3, 0.6, 61))
        if x.direction == "destabilising"
    ]
    assert len(onset) == 1
    first = o.iloc[0]
    assert first["label"] == "hopf" and abs(first["mu"] - onset[0]) < 1e-6 * onset[0]
    assert first["amplitude_x2"] < 0.05 * o["amplitude_x2"].max()  # vanishing against the grazing one
    # the frequency there is the CEA's at the onset
    cea = squeal.cea(p, squeal.Coulomb(first["mu"]))
    crit = cea.eig[np.argmax(cea.eig.real)]
    assert abs(first["frequency_hz"] - abs(crit.imag) / (2 * np.pi)) < 1e-3 * first["frequency_hz"]
    g = np.flatnonzero(o["label"].to_numpy() == "grazing")
    assert len(g) == 1
    dr = o["min_d_r"].to_numpy()
    assert (dr[: g[0]] > 0).all() and dr[g[0]] <= 1e-8 and (dr[g[0] + 1 :] < 0).all()
    # the grazing is a refined row of its own (min d_r 0 on the vertical segment at the onset),
    # the only refined one
    assert o["refined"].dtype == bool and list(np.flatnonzero(o["refined"].to_numpy())) == list(g)
    assert abs(dr[g[0]]) < 1e-12 and abs(o["mu"].iloc[g[0]] - onset[0]) < 1e-6
    # the trivial multiplier is not max_multiplier; each row holds all 8 moduli, largest first
    m = np.stack(o["multipliers"].to_numpy())
    assert m.shape == (len(o), 8) and (np.diff(m, axis=1) <= 0).all()
    assert (o.loc[o["stable"], "max_multiplier"] < 1).all()
    units = json.loads(pq.read_schema(path).metadata[b"units"])
    for c in o.columns:
        if pd.api.types.is_numeric_dtype(o[c]) and o[c].dtype != bool:
            assert c in units and c in UNITS, c


def test_the_continuation_is_cached_and_the_readme_lists_its_columns(ran_orbits, capsys):
    import pyarrow.parquet as pq
    from test_tracking import _readme_columns

    from pipeline.cli import main

    assert main(["run", str(ran_orbits["study"]), "--results", str(ran_orbits["res"])]) == 0
    assert "0 done, 1 cached" in capsys.readouterr().err
    cols = pq.read_schema(ran_orbits["res"] / "t-orb-run" / "orbits.parquet").names
    listed = _readme_columns("orbits")
    missing = [c for c in cols if c not in listed and not any(p.endswith("*") and c.startswith(p[:-1]) for p in listed)]
    assert not missing, missing


@pytest.mark.cluster
def test_a_continuation_without_a_branch_fails_saying_why(tmp_path, capsys):
    """The paper's undamped basic set: its onset is a merger of two modes, no Hopf point, so
    there is no isolated orbit to continue; the run fails (exit 1) with that reason instead
    of a silent empty success, and writes no table."""
    from pipeline.cli import main

    p = tmp_path / "s.toml"
    p.write_text(GOOD.replace("range = [0.3, 0.6]", "range = [0.38, 0.45]"))
    res = tmp_path / "res"
    assert main(["run", str(p), "--results", str(res)]) == 1
    err = capsys.readouterr().err
    assert "no branch" in err and "coalescence of two modes" in err, err
    assert not (res / "t-orb" / "orbits.parquet").exists()


def test_the_orbits_id_holds_only_what_the_shooting_reads(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(GOOD)
    rid = orbits_run(S.load_study(p)).run_id
    # from the onset the start transient's duration and offsets do not enter ...
    p.write_text(
        GOOD.replace('regularization = "tanh"', 'regularization = "tanh"\nt_end = 0.3\ninitial = { x2 = 1e-6 }')
    )
    assert orbits_run(S.load_study(p)).run_id == rid
    # ... from a transient they do
    tr = GOOD.replace('start = "onset"', 'start = "transient"')
    p.write_text(tr)
    rid_t = orbits_run(S.load_study(p)).run_id
    p.write_text(tr.replace('regularization = "tanh"', 'regularization = "tanh"\nt_end = 0.3'))
    assert orbits_run(S.load_study(p)).run_id != rid_t
