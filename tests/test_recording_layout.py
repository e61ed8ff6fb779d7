"""The run recordings' layout: no blueprint inside (the study's recordings/blueprint.rbl lays
them out), every sample read back by `read_series`."""

import numpy as np
from conftest import write_study
from rerun.chunk import RrdReader

import pipeline
import squeal as s
from pipeline.report import recording as R

FIG8 = s.preset("paper-fig8")["params"]


def test_a_recording_without_its_blueprint_reads_back_whole(tmp_path):
    res = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.02), initial={"x2": 4.6e-5})
    assert np.isin(res.events.kind, ["separation"]).any()  # the contact steps are read too
    path = tmp_path / "r.rrd"
    path.write_bytes(R.run_recording("st", "r", res, s.diagnose(res, lyapunov=False), {"k2": FIG8.k2}))
    assert RrdReader(path).blueprints() == []  # the layout is the study's file, not in each recording
    entities = {str(c.entity_path).lstrip("/") for c in RrdReader(path).stream()}
    assert R.IN_CONTACT not in entities and R.STATE_CONTACT in entities  # in_contact from the state lane
    df = R.read_series(path)
    np.testing.assert_array_equal(df["time"].to_numpy(), np.round(res.t * 1e9) * 1e-9)
    for q in R.SERIES_FIELDS:
        np.testing.assert_array_equal(df[q].to_numpy(), res[q].astype(np.float32), err_msg=q)
    # in_contact is the mode of each sample but at an event's own sample (the step is at the event time)
    ev = np.searchsorted(res.t, res.events.t)
    keep = ~np.isin(np.arange(len(res.t)), ev)
    np.testing.assert_array_equal(df["in_contact"].to_numpy()[keep], res.contact[keep])


def test_the_blueprint_file_is_written_once_per_study(tmp_path):
    study = """
[study]
name = "bp"
analyses = ["transient"]
[model]
preset = "paper-fig8"
friction = "coulomb"
mu = 0.4
[sweep]
initial = { x2 = [5e-6, 3e-5] }
[transient]
t_end = 0.01
lyapunov = false
"""
    res = tmp_path / "results"
    assert pipeline.run(str(write_study(tmp_path, study, "bp.toml")), results=str(res), progress=False).exit_code == 0
    folder = res / "bp" / "recordings"
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        ["blueprint.rbl", *(p.name for p in folder.glob("*.rrd"))]
    )
    assert len(list(folder.glob("*.rrd"))) == 2
    assert (folder / "blueprint.rbl").read_bytes() == R.run_blueprint_file()
    reader = RrdReader(folder / "blueprint.rbl")
    [bp] = reader.blueprints()
    assert len(list(reader.stream(store=bp))) >= 50  # the views, containers and their overrides
    for rec in folder.glob("*.rrd"):
        assert RrdReader(rec).blueprints() == []
    # a second study of the same runs links them and writes its own file, the same
    assert (
        pipeline.run(
            str(write_study(tmp_path, study.replace('"bp"', '"bp2"'), "bp2.toml")), results=str(res), progress=False
        ).exit_code
        == 0
    )
    assert (res / "bp2" / "recordings" / "blueprint.rbl").read_bytes() == R.run_blueprint_file()


def test_read_series_reads_a_recording_of_layout_2(tmp_path):
    """A recording of the layout before (its in_contact as a series of its own, blueprint
    inside): read_series reads the same table from it."""
    import rerun as rr

    res = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.02), initial={"x2": 4.6e-5})
    diag = s.diagnose(res, lyapunov=False)
    new = tmp_path / "new.rrd"
    new.write_bytes(R.run_recording("st", "r", res, diag, {}))
    c_t, c = R._contact_changes(res)

    def old_layout(rec):  # as layout 2 logged it
        R.log_series(rec, res)
        rec.send_columns(
            R.IN_CONTACT,
            indexes=[R._times(np.r_[c_t, res.t[-1]])],
            columns=rr.Scalars.columns(scalars=np.r_[c, c[-1]].astype(float)),
        )

    old = tmp_path / "old.rrd"
    old.write_bytes(R._record("st", "r", R._blueprint_chunks(), old_layout))
    assert RrdReader(old).blueprints() != []
    a, b = R.read_series(old), R.read_series(new)
    assert b["in_contact"].nunique() == 2  # the run separates and recontacts
    import pandas as pd

    pd.testing.assert_frame_equal(a, b)
