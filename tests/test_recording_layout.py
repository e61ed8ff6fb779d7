"""The run recordings' layout: no blueprint inside (the study's recordings/blueprint.rbl lays
them out), every recorded sample read back by `read_series`, the series at a rate the
model's modes do not alias at, each 2D plot one entity, and the bytes a simulated second."""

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
    # at the default 25 kHz the series record every second sample, from t = 0 to the end
    i = np.arange(0, len(res.t), 2)
    assert res.options.output_rate == 25_000.0 and (len(res.t) - 1) % 2 == 0
    np.testing.assert_array_equal(df["time"].to_numpy(), np.round(res.t[i] * 1e9) * 1e-9)
    for q in R.SERIES_FIELDS:
        np.testing.assert_array_equal(df[q].to_numpy(), res[q][i].astype(np.float32), err_msg=q)
    # in_contact is the mode of each sample but at an event's own sample (the step is at the event time)
    ev = np.searchsorted(res.t, res.events.t)
    keep = ~np.isin(i, ev)
    np.testing.assert_array_equal(df["in_contact"].to_numpy()[keep], res.contact[i][keep])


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


def test_the_recorded_rate_is_above_twice_every_presets_highest_mode():
    """The series record every k-th output sample (the largest k keeping RECORDED_RATE): its
    Nyquist frequency is above the highest linear mode of every preset (CEA eigenvalues, each
    preset with its own Coulomb coefficient and with mu = 0), so no mode aliases in them."""
    highest = max(
        float(np.max(s.cea(p["params"], law).frequency_hz))
        for p in s.PRESETS.values()
        for law in (s.Coulomb(p["coulomb"]["mu"]), s.Coulomb(0.0))
    )
    assert 3.5e3 < highest < 4.5e3  # the 3.9-kHz mode docs/recordings.md names
    assert R.RECORDED_RATE / 2 > 1.5 * highest
    assert [R.recorded_stride(r) for r in (10_000.0, 20_000.0, 25_000.0, 37_500.0, 50_000.0)] == [1, 1, 2, 3, 4]
    for rate in (20_000.0, 25_000.0, 50_000.0, 60_000.0):
        assert R.RECORDED_RATE <= rate / R.recorded_stride(rate) < 2 * R.RECORDED_RATE


def test_the_recorded_series_keep_the_spectral_peaks():
    """The recorded samples (every second one at 25 kHz) of a run separating every cycle show
    each DOF's spectral peak where all the output samples show it (no alias of the 3.25- and
    3.9-kHz modes), and are the solver's values at their instants; the last sample is kept
    when the stride does not end on it."""
    res = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.2), initial={"x2": 1.23e-4})
    i = R.recorded_samples(res)
    assert i[0] == 0 and i[-1] == len(res.t) - 1 and np.all(np.diff(i) == 2)
    rate = 25_000.0 / R.recorded_stride(25_000.0)
    half = len(res.t) // 2
    for d in s.DOFS:
        x = res[d][half:]
        full = np.fft.rfftfreq(len(x), 1 / 25_000.0)[1 + np.argmax(np.abs(np.fft.rfft(x - x.mean()))[1:])]
        xr = res[d][i[i >= half]]
        rec = np.fft.rfftfreq(len(xr), 1 / rate)[1 + np.argmax(np.abs(np.fft.rfft(xr - xr.mean()))[1:])]
        assert abs(full - rec) <= rate / len(xr), d
    odd = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.01004), initial={"x2": 1.23e-4})
    j = R.recorded_samples(odd)
    assert len(odd.t) % 2 == 0 and j[-1] == len(odd.t) - 1 and j[-1] - j[-2] == 1


def test_each_2d_plot_is_one_entity_and_the_file_stays_small(tmp_path):
    """The five 2D plots are one entity each (lines and texts, each with its own colour and
    radius), so a recording's part that does not grow with the run is small; a 2-s run of the
    Fig. 8 set separating every few cycles (12,000 events) stays within 1 MB a simulated s."""
    res = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=2.0), initial={"x2": 3.08e-5})
    assert len(res.events.t) > 10_000
    path = tmp_path / "r.rrd"
    data = R.run_recording("st", "r", res, s.diagnose(res, lyapunov=False), {"k2": FIG8.k2})
    assert len(data) / 2.0 <= 1.0e6
    path.write_bytes(data)
    chunks = {}
    for c in RrdReader(path).stream():
        chunks.setdefault(str(c.entity_path).lstrip("/"), []).append(c)
    plots = [*R.SPECTRUM.values(), R.PHASE]
    assert not [e for e in chunks if any(e.startswith(p + "/") for p in plots)]  # nothing below a plot
    for p in plots:
        [c] = chunks[p]
        rb = c.to_record_batch()
        strips = rb.column(rb.schema.names.index("LineStrips2D:strips"))[0].as_py()
        colors = rb.column(rb.schema.names.index("LineStrips2D:colors"))[0].as_py()
        labels = rb.column(rb.schema.names.index("Points2D:labels"))[0].as_py()
        radii = rb.column(rb.schema.names.index("Points2D:radii"))[0].as_py()
        assert len(colors) == len(strips) >= 2 and colors[0] == R.COLORS[0] and colors[-1] == R.AXIS_COLOR
        assert len(radii) == len(labels) and labels[0] in ("x1", f"{p.split('/')[-1]} amplitude")
        assert labels[-2:] in (["x1 - x1* [um]", labels[-1]], ["frequency [Hz]", labels[-1]])
    # an event's text is its kind, in the row of the lane it changes (none at t = 0); its time
    # is the row's (the Events view shows the time column); no `events` entity (layout 4)
    assert R.EVENTS not in chunks
    rows = []
    for lane in (R.STATE_CONTACT, R.STATE_FRICTION):
        [c] = chunks[lane]
        rb = c.to_record_batch()
        t = rb.column(rb.schema.names.index(R.TIMELINE)).cast("int64").to_numpy()
        if len(t) == 1:  # no event changed this lane: no text-log column
            assert "TextLog:text" not in rb.schema.names
            continue
        text = rb.column(rb.schema.names.index("TextLog:text")).to_pylist()
        level = rb.column(rb.schema.names.index("TextLog:level")).to_pylist()
        assert t[0] == 0 and text[0] is None and level[0] is None
        rows += [(a, b[0], v[0]) for a, b, v in zip(t[1:], text[1:], level[1:])]
    rows.sort()
    assert [k for _, k, _ in rows] == list(res.events.kind)
    np.testing.assert_array_equal([a for a, _, _ in rows], np.round(res.events.t * 1e9).astype(np.int64))
    assert all((v == "WARN") == (k in ("separation", "stick")) for _, k, v in rows)
    small = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.01), initial={"x2": 3.08e-5})
    assert len(R.run_recording("st", "r", small, s.diagnose(small, lyapunov=False), {})) < 80_000


def test_a_recording_is_one_chunk_an_entity_as_a_stream_would_log_it(tmp_path):
    """run_recording makes its chunks itself and writes them once (no RecordingStream): one
    chunk an entity, the recording's name and start time one chunk of `/__properties`, no
    log_time timeline; every entity and component holds what the same log functions log
    through a RecordingStream."""
    res = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.02), initial={"x2": 4.6e-5})
    diag = s.diagnose(res, lyapunov=False)
    props = {"k2": FIG8.k2, "motion": "periodic"}
    new = tmp_path / "new.rrd"
    new.write_bytes(R.run_recording("st", "r", res, diag, props))
    chunks = list(RrdReader(new).stream())
    paths = [str(c.entity_path) for c in chunks]
    assert len(paths) == len(set(paths)) == 10  # the 2D plots, series, lanes (with the events), name, properties
    [info] = [c for c in chunks if str(c.entity_path) == "/__properties"]
    assert {"RecordingInfo:name", "RecordingInfo:start_time"} <= set(info.to_record_batch().schema.names)
    assert [c.timeline_names for c in chunks if c.timeline_names and c.timeline_names != [R.TIMELINE]] == []

    def logged(rec):
        rec.send_recording_name("r")
        R.log_properties(rec, "st", "r", props)
        R.log_series(rec, res)
        R.log_state(rec, res)
        R.log_spectrum(rec, diag)
        R.log_phase(rec, res, diag)

    old = tmp_path / "old.rrd"
    old.write_bytes(R._record(R.RUN_APPLICATION_ID, "r", None, logged))

    def content(path):
        out = {}
        for c in RrdReader(path).stream():
            rb = c.to_record_batch()
            for name, col in zip(rb.schema.names, rb.columns):
                if name not in ("log_time", "log_tick", "RecordingInfo:start_time") and not name.startswith("rerun."):
                    out[(str(c.entity_path), name)] = (str(col.type), col.to_pylist())
        return out

    a, b = content(old), content(new)
    assert sorted(a) == sorted(b) and len(a) > 40
    for k in a:
        assert a[k] == b[k], k


def test_a_long_spectrum_is_its_envelope_over_spectrum_columns(tmp_path):
    """A spectrum of more frequencies (to 4x the highest dominant one) than 4 SPECTRUM_COLUMNS,
    as a 0.5-s run's, is recorded as its M4 envelope over SPECTRUM_COLUMNS bins (500: at most
    2000 points), which keeps the peak and both ends."""
    res = s.simulate(FIG8, s.Coulomb(0.4), s.SolverOptions(t_end=0.5), initial={"x2": 3.08e-5})
    diag = s.diagnose(res, lyapunov=False)
    path = tmp_path / "r.rrd"
    path.write_bytes(R.run_recording("st", "r", res, diag, {}))
    fmax = max(2000.0, 4.0 * max(f for f in diag.dof_frequency_hz.values() if np.isfinite(f)))
    for c in RrdReader(path).stream():
        d = str(c.entity_path).removeprefix("/spectrum/")
        if d not in s.DOFS:
            continue
        rb = c.to_record_batch()
        curve = np.array(rb.column(rb.schema.names.index("LineStrips2D:strips"))[0].as_py()[0])
        sp = diag.spectra[d]
        n = int(np.searchsorted(sp.frequency_hz, fmax, side="right"))
        assert n > 2000  # 3126 frequencies: all of them kept at 1000 columns
        i = R.envelope(n, R.SPECTRUM_COLUMNS, sp.amplitude)
        assert len(curve) == len(i) <= 2000  # 4 points a bin at most
        assert i[0] == 0 and i[-1] == n - 1 and np.argmax(sp.amplitude[:n]) in i
        # the curve's highest point (smallest canvas y) is the peak, its x the peak's frequency
        k = np.argmin(curve[:, 1])
        assert sp.amplitude[i[k]] == sp.amplitude[:n].max()
