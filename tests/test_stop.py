"""Early stopping ([transient] stop = "settled"): a run ends once its attractor is identified,
with the verdict the full run gets; run_ids of studies without `stop` are what they were."""

import math

import numpy as np
import pandas as pd
import pytest
from conftest import write_study

import pipeline
import squeal as s
from pipeline import study as S
from pipeline.cli import main

FIG7 = s.preset("paper-fig7")["params"]
FIG8 = s.preset("paper-fig8")["params"]


# ---------------------------------------------------------------------------------------
# identity: stop enters a run_id only when it is not "none"
# ---------------------------------------------------------------------------------------
def test_canonical_form_without_stop_is_the_one_from_before_the_field():
    # the literal canonical forms main produced before `stop` existed (commit 8c1644a)
    # (at the output rate that was the default then)
    assert s.TransientSpec(t_end=0.2, output_rate=50000.0, initial={"x2": 1e-6, "dx3": 0.0}).canonical() == {
        "t_end": 0.2,
        "output_rate": 50000.0,
        "rtol": 1e-08,
        "atol": 1e-12,
        "regularization": "tanh",
        "epsilon": 10000.0,
        "max_steps": 50000000,
        "max_events": 1000000,
        "transient_fraction": 0.5,
        "lyapunov": True,
        "initial": {"x2": 1e-06},
    }
    assert s.TransientSpec(regularization="switch", lyapunov=False, output_rate=50000.0).canonical() == {
        "t_end": 0.1,
        "output_rate": 50000.0,
        "rtol": 1e-08,
        "atol": 1e-12,
        "regularization": "switch",
        "max_steps": 50000000,
        "max_events": 1000000,
        "transient_fraction": 0.5,
        "lyapunov": False,
        "initial": {},
    }
    assert s.TransientSpec(stop="none").canonical() == s.TransientSpec().canonical()
    assert s.TransientSpec(stop="settled").canonical()["stop"] == "settled"


def test_a_study_without_stop_keeps_every_run_id(tmp_path, monkeypatch):
    from pathlib import Path

    studies = Path(__file__).resolve().parents[1] / "studies"
    # run_ids of these study files as main computed them before `stop` existed (MODEL_VERSION 3)
    before = {
        "demo.toml": ["7484224ebc7ffd9e", "65a86ac0eaab853c", "45a3c12c4a98624a", "ebf5aaf0ebf2608c"],
        "paper/fig07a-coulomb-transient.toml": ["dc0fcce41a104a75"],
    }
    # a new model version changes every run_id on purpose: the ids are compared at version 3
    monkeypatch.setattr(s, "MODEL_VERSION", "3")
    for f, ids in before.items():
        st = S.load_study(studies / f)
        assert [r.run_id for r in S.transient_runs(st)] == ids
        # the explicit default is the same run; "settled" is another run
        same = S.load_study(studies / f, ['transient.stop="none"'])
        assert [r.run_id for r in S.transient_runs(same)] == ids
        other = S.load_study(studies / f, ['transient.stop="settled"'])
        assert not set(r.run_id for r in S.transient_runs(other)) & set(ids)


def test_bad_stop_gives_one_line_error_naming_file_key_and_allowed(tmp_path, capsys):
    p = write_study(
        tmp_path,
        """
[study]
name = "st"
analyses = ["transient"]
[model]
preset = "paper-fig8"
friction = "coulomb"
[transient]
t_end = 0.01
stop = "early"
""",
        "bad.toml",
    )
    with pytest.raises(S.StudyError) as ei:
        S.load_study(p)
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith(str(p)) and "transient.stop" in msg
    assert "'none'" in msg and "'settled'" in msg, msg
    assert main(["run", str(p), "--results", str(tmp_path / "res"), "--quiet"]) == 2
    assert not (tmp_path / "res").exists()
    with pytest.raises(s.ParameterError):
        s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.01), stop="early")


# ---------------------------------------------------------------------------------------
# the criterion: equilibrium, periodic orbit, and chaos (never settles)
# ---------------------------------------------------------------------------------------
def _damped_fig8(zeta):
    return FIG8.replace(
        c1=2 * zeta * math.sqrt(FIG8.k1 * FIG8.m_p),
        c2=2 * zeta * math.sqrt(FIG8.k2 * FIG8.m_p),
        c3=2 * zeta * math.sqrt(FIG8.k3 * FIG8.m_d),
        c_r=2 * zeta * math.sqrt(FIG8.k_r * FIG8.I),
    )


@pytest.mark.parametrize("x2", [4.6e-5, 9.2e-5])
def test_a_decaying_run_stops_early_with_the_verdict_of_the_full_run(x2):
    # Fig. 8 set with 2 % damping: the pad separates 13-16 times in the first 10 ms, then the
    # motion decays to the (linearly stable) steady sliding
    p, law = _damped_fig8(0.02), s.Coulomb(0.4)
    o = s.SolverOptions(t_end=0.2, output_rate=50000)
    full = s.simulate(p, law, o, initial={"x2": x2})
    short = s.simulate(p, law, o, initial={"x2": x2}, stop="settled")
    df, ds = s.diagnose(full, lyapunov=False), s.diagnose(short, lyapunov=False)
    assert full.t_stop == 0.2 and full.settled == ""
    assert short.ok and short.settled == "equilibrium" and short.t_stop <= 0.1
    assert short.t[-1] == short.t_stop and short.options.t_end == short.t_stop  # analysed as the run it is
    assert df.motion == ds.motion == "equilibrium"
    assert df.n_separations == ds.n_separations > 10  # it did separate, early
    assert (df.separation_fraction > 0) == (ds.separation_fraction > 0) and (df.stick_fraction > 0) == (
        ds.stick_fraction > 0
    )
    # up to the stop the samples are those of the full run, to the solver's tolerance
    n = len(short.t)
    scale = np.max(np.abs(full.y[:n, :3] - full.x_eq[:3]))  # the displacements (theta barely moves here)
    assert np.max(np.abs(short.y[:, :3] - full.y[:n, :3])) < 1e-4 * scale


def test_a_linearly_unstable_point_never_settles_as_equilibrium():
    # Stribeck Fig. 7 set: unstable steady sliding; a tiny start reads "decayed" against
    # nothing, but the run must go on until it grows
    law = s.Stribeck(0.6, 0.3, 0.1)
    assert s.cea(FIG7, law).max_real > 0
    r = s.simulate(FIG7, law, s.SolverOptions(t_end=0.05, output_rate=20000), initial={"x1": 1e-8}, stop="settled")
    assert r.t_stop == 0.05 and r.settled == ""


def test_a_periodic_run_stops_with_the_frequency_of_the_full_run():
    # the stick-slip limit cycle of test_diagnostics (exact friction, ~50 Hz)
    p, law = FIG7.replace(k1=1e5, v0=0.5), s.Stribeck(0.6, 0.3, 2.0)
    o = s.SolverOptions(t_end=1.0, output_rate=5000, regularization="switch")
    full = s.simulate(p, law, o, initial={"dx1": 0.3})
    short = s.simulate(p, law, o, initial={"dx1": 0.3}, stop="settled")
    df, ds = s.diagnose(full, lyapunov=False), s.diagnose(short, lyapunov=False)
    assert short.settled == "periodic" and short.t_stop <= 0.5
    assert df.motion == ds.motion == "periodic"
    assert ds.dominant_frequency_hz == pytest.approx(df.dominant_frequency_hz, rel=1e-3)
    assert ds.dof_frequency_hz["x1"] == pytest.approx(df.dof_frequency_hz["x1"], rel=1e-3)
    assert ds.stick_fraction == pytest.approx(df.stick_fraction, abs=0.02)  # the same orbit's stick share
    # at least SETTLE_PERIODS periods in the shortened analysis window
    assert (ds.window[1] - ds.window[0]) * ds.dominant_frequency_hz >= s.transient.settle.SETTLE_PERIODS


def test_a_chaotic_run_goes_to_t_end():
    # Fig. 8 set, 92 um: separates every cycle, chaotic by both indicators
    o = s.SolverOptions(t_end=0.5, output_rate=50000)
    r = s.simulate(FIG8, s.Coulomb(0.4), o, initial={"x2": 9.2e-5}, stop="settled")
    assert r.ok and r.t_stop == 0.5 and r.settled == "" and r.t[-1] == 0.5
    assert s.diagnose(r).motion == "chaotic"


# ---------------------------------------------------------------------------------------
# end to end: the row records where the run stopped
# ---------------------------------------------------------------------------------------
def test_a_study_with_stop_settled_records_the_stop_time(tmp_path):
    text = f"""
[study]
name = "st"
analyses = ["transient"]
[model]
preset = "paper-fig8"
friction = "coulomb"
mu = 0.4
c1 = {2 * 0.02 * math.sqrt(FIG8.k1 * FIG8.m_p)}
c2 = {2 * 0.02 * math.sqrt(FIG8.k2 * FIG8.m_p)}
c3 = {2 * 0.02 * math.sqrt(FIG8.k3 * FIG8.m_d)}
c_r = {2 * 0.02 * math.sqrt(FIG8.k_r * FIG8.I)}
[sweep]
stop = ["none", "settled"]
[transient]
t_end = 0.2
lyapunov = false
initial = {{ x2 = 4.6e-5 }}
[output]
recordings = false
"""
    p = write_study(tmp_path, text, "st.toml")
    assert pipeline.run(str(p), results=str(tmp_path / "res"), progress=False).exit_code == 0
    tr = pd.read_parquet(tmp_path / "res" / "st" / "transient.parquet").set_index("stop")
    assert tr.loc["none", "t_stop_s"] == 0.2 and tr.loc["none", "t_end"] == 0.2
    assert tr.loc["settled", "t_stop_s"] <= 0.1 and tr.loc["settled", "t_end"] == 0.2
    assert tr.loc["settled", "motion"] == tr.loc["none", "motion"] == "equilibrium"
    assert tr.loc["settled", "n_separations"] == tr.loc["none", "n_separations"] > 0
    assert tr.loc["settled", "run_id"] != tr.loc["none", "run_id"]
