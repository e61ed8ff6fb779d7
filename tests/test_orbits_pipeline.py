"""The orbits analysis through the pipeline: [orbits] validation, its identity, the plan."""

import pytest

from pipeline import study as S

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
    run = S.orbits_run(st)
    assert S.orbits_run(again).run_id == run.run_id
    assert run.spec.regularization == "tanh"
    # the shooting uses [transient]: another tolerance is another computation
    p.write_text(GOOD.replace('regularization = "tanh"', 'regularization = "tanh"\nrtol = 1e-9'))
    assert S.orbits_run(S.load_study(p)).run_id != run.run_id
    # and another range too
    p.write_text(GOOD.replace("range = [0.3, 0.6]", "range = [0.3, 0.7]"))
    assert S.orbits_run(S.load_study(p)).run_id != run.run_id


def _synthetic_orbits(st):
    """Two branches: a stable one and one that loses stability at a fold."""
    import numpy as np
    import pandas as pd
    rows = []
    for b, (mus, stab, labels) in enumerate([
            (np.linspace(0.42, 0.6, 5), [True] * 5, ["hopf", "", "", "grazing", ""]),
            (np.linspace(0.45, 0.55, 4), [True, True, False, False], ["", "", "fold", ""])]):
        for i, (m, s_, lab) in enumerate(zip(mus, stab, labels)):
            rows.append({"mu": m, "branch": b, "index": i, "amplitude_x1": 1e-6 * (i + 1), "frequency_hz": 3800.0 + i,
                         "stable": s_, "label": lab})
    return pd.DataFrame(rows)


def test_the_orbits_figure_draws_stable_solid_unstable_dashed_and_marks_special_points(tmp_path):
    from pipeline import figures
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
