"""The study figures (pipeline/report/figures.py): which figures a study gets, what their axes say,
that the pictures are not blank, and that study.rrd shows them in the real viewer.

The CEA tables are computed by the task function itself (no Dask); the transient tables of
the 2-parameter case are made up, so that a map cell can be checked against its row."""

import io
import os
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import LineCollection, QuadMesh
from matplotlib.colors import to_rgb
from PIL import Image

import squeal
from pipeline.cli import main
from pipeline.compute.tasks import cea_task
from pipeline.report import figures, views
from pipeline.study.schema import cea_plan, load_study, validate


def study(sweep: dict, analyses=("cea",), model=None, cea=None, name="t-fig", description="a test study"):
    doc = {
        "study": {"name": name, "description": description, "analyses": list(analyses)},
        "model": {"preset": "paper-cea", "friction": "coulomb", **(model or {})},
        "sweep": sweep,
    }
    if cea:
        doc["cea"] = cea
    return validate(doc)


def cea_tables(st) -> dict:
    """The study's tables as views.study_tables makes them (branch tracked along each line,
    line numbers), from the task's rows, without a run store."""
    cp = cea_plan(st)
    out = cea_task(st.friction, cp.columns, cp.run_id, cp.line_id, cp.axis, cp.line_length, True)
    plan = SimpleNamespace(cea=cp)
    return {"cea": views.cea_table(plan, out.cea), "onsets": views.onsets_table(plan, out.onsets), "transient": None}


def has_unit(label: str) -> bool:
    return "[" in label and label.rstrip().endswith("]") and label.index("[") > 1


def pixels(fig) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(figures.render(fig, "png", dpi=60))).convert("L"), float)


def meshes(ax):
    return [c for c in ax.collections if isinstance(c, QuadMesh)]


@pytest.fixture(scope="module")
def cea_line():
    st = study({"mu": {"start": 0.0, "stop": 0.8, "num": 41}})
    return st, cea_tables(st)


@pytest.fixture(scope="module")
def cea_grid():
    st = study(
        {"e": {"start": -0.02, "stop": 0.02, "num": 9}, "mu": {"start": 0.0, "stop": 0.8, "num": 9}},
        model={"mu": 0.5},
        cea={"onset_axis": "mu"},
    )
    return st, cea_tables(st)


def transient_grid():
    """A made-up 2-parameter transient sweep (k2 x initial x2 offset): every value is a
    function of its cell, so a map can be checked cell by cell."""
    st = validate(
        {
            "study": {"name": "t-fig-tr", "description": "separation over (k2, offset)", "analyses": ["transient"]},
            "model": {"preset": "paper-fig8", "friction": "coulomb", "mu": 0.4},
            "sweep": {"k2": [1e7, 2e7, 3e7, 4e7, 5e7], "initial": {"x2": [1.5e-5, 3e-5, 4.6e-5, 9.2e-5]}},
            "transient": {"t_end": 0.01, "lyapunov": True},
        }
    )
    rows = []
    for i, k2 in enumerate(st.sweep["k2"]):
        for j, x2 in enumerate(st.sweep["initial.x2"]):
            rows.append(
                {
                    "run_id": f"r{i}{j}",
                    "k2": k2,
                    "init_x2": x2,
                    "status": "ok",
                    "separation_fraction": 0.1 * i + 0.01 * j,
                    "stick_fraction": 0.0,
                    "lyapunov_max": float(i - j),
                    "lyapunov_stderr": 0.5,  # resolved where i - j > 1.5
                    "dominant_frequency_hz": 1000.0 + i,
                    "rms_x1": 1e-6 * (1 + j),
                    "motion": "chaotic" if i > j else "periodic",
                    "poincare_x1": [1e-6, 2e-6],
                }
            )
    return st, pd.DataFrame(rows)


# ---------------------------------------------------------------------------------------
def test_cea_along_one_parameter_draws_root_loci_from_the_stored_branches(cea_line):
    st, tabs = cea_line
    figs = figures.make_figures(st, tabs)
    assert set(figs) == {figures.ROOT_LOCUS}
    ax_re, ax_f = figs[figures.ROOT_LOCUS].axes
    assert ax_re.get_ylabel() == "real part Re(λ) [1/s]" and ax_f.get_ylabel() == "frequency Im(λ)/2π [Hz]"
    assert ax_f.get_xlabel() == "friction coefficient μ [1]"
    # one line per tracked branch, its points those of the rows with that stored branch
    lines = [ln for ln in ax_re.get_lines() if ln.get_label().startswith("branch")]
    assert len(lines) == 4
    cea = tabs["cea"]
    for b, ln in enumerate(lines):
        rows = cea[cea["branch"] == b].sort_values("mu")
        np.testing.assert_allclose(ln.get_xdata(), rows["mu"])
        re = rows["real"].to_numpy()
        re = np.where(rows["unstable"] | (re < -1e-6 * np.hypot(re, rows["imag"])), re, 0.0)
        np.testing.assert_allclose(ln.get_ydata(), re, atol=1e-9 * np.abs(re).max())
    # the two coupled branches split at the onset: one goes up, one down
    ends = sorted(ln.get_ydata()[-1] for ln in lines)
    assert ends[0] < -100 and ends[-1] > 100
    # the root-found onset is marked and labelled with its value
    texts = [t.get_text() for t in ax_re.texts]
    mu_c = float(tabs["onsets"]["value"].iloc[0])
    assert round(mu_c, 3) == 0.411 and any(f"μ_c = {mu_c:.4g}" in t for t in texts), texts


def test_cea_over_two_parameters_draws_the_stability_map_and_root_loci_at_the_base_value(cea_grid):
    st, tabs = cea_grid
    figs = figures.make_figures(st, tabs)
    assert set(figs) == {figures.ROOT_LOCUS, figures.STABILITY_MAP}
    fig = figs[figures.STABILITY_MAP]
    ax, cbar = fig.axes
    assert ax.get_xlabel() == "contact-point offset e [mm]" and ax.get_ylabel() == "friction coefficient μ [1]"
    assert cbar.get_ylabel() == "largest real part Re(λ) [1/s]"
    (mesh,) = meshes(ax)
    z = np.asarray(mesh.get_array()).reshape(9, 9)  # rows: mu, columns: e
    # the stable points fall below the colour scale (drawn grey), the unstable ones on it
    cea = tabs["cea"]
    worst = cea.groupby("run_id").agg(
        e=("e", "first"), mu=("mu", "first"), unstable=("unstable", "any"), real=("real", "max")
    )
    at = worst[np.isclose(worst["e"], -0.005) & np.isclose(worst["mu"], 0.6)].iloc[0]
    assert at["unstable"] and z[6, 3] == pytest.approx(at["real"])
    assert (z[~worst.sort_values(["mu", "e"])["unstable"].to_numpy(dtype=bool).reshape(9, 9)] < mesh.norm.vmin).all()
    assert tuple(mesh.cmap.get_under()[:3]) == pytest.approx(to_rgb(figures.STABLE_GREY))
    # the onsets (critical mu along each line of constant e) are drawn over the map
    pts = np.concatenate([c.get_offsets() for c in ax.collections if not isinstance(c, QuadMesh)])
    on = tabs["onsets"]
    assert len(pts) == len(on)
    np.testing.assert_allclose(np.sort(pts[:, 1]), np.sort(on["value"]))
    # the root loci run along e at mu = 0.5, as the paper's Fig. 5 left
    loc = figs[figures.ROOT_LOCUS]
    assert "at μ = 0.5" in loc.axes[0].get_title()
    assert loc.axes[1].get_xlabel() == "contact-point offset e [mm]"


def test_a_two_parameter_transient_sweep_gives_maps_not_a_line():
    st, tr = transient_grid()
    figs = figures.make_figures(st, {"cea": None, "onsets": None, "transient": tr})
    assert set(figs) == {figures.TRANSIENT_MAPS}
    fig = figs[figures.TRANSIENT_MAPS]
    maps = [ax for ax in fig.axes if meshes(ax) and ax.get_label() != "<colorbar>"]
    assert len(maps) == 4  # separation, stick, Lyapunov, motion class
    for ax in maps:
        assert ax.get_xlabel() == "pad normal stiffness k2 [10⁷ N/m]", ax.get_xlabel()
        assert ax.get_ylabel() == "initial x2 offset [µm]"
        assert not [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 1]
    # every cell holds its own run's value: columns are k2, rows the offsets
    sep = next(ax for ax in maps if ax.get_title() == "separation fraction")
    z = np.asarray(meshes(sep)[0].get_array()).reshape(4, 5)
    np.testing.assert_allclose(z, 0.1 * np.arange(5)[None, :] + 0.01 * np.arange(4)[:, None])
    # colour bars with units; the motion class as categorical colours with a legend
    labels = {ax.get_ylabel() for ax in fig.axes if ax not in maps}
    assert {"separation fraction [1]", "stick fraction [1]", "largest Lyapunov exponent [1/s]"} <= labels
    motion = next(ax for ax in maps if ax.get_legend() is not None)
    assert [t.get_text() for t in motion.get_legend().get_texts()] == ["periodic", "chaotic"]
    mz = np.asarray(meshes(motion)[0].get_array()).reshape(4, 5)
    assert mz[0, 4] != mz[3, 0]  # chaotic (k2 index > offset index) against periodic
    # the Lyapunov map hatches the cells whose exponent is not 3 standard errors above 0
    lya = next(ax for ax in maps if ax.get_title().startswith("largest Lyapunov exponent"))
    assert "hatched" in lya.get_title()
    (hatch,) = [c for c in lya.collections if c.get_hatch() == "///"]
    marked = ~np.ma.getmaskarray(hatch.get_array()).reshape(4, 5)
    i, j = np.meshgrid(np.arange(5), np.arange(4))
    np.testing.assert_array_equal(marked, i - j <= 1.5)


def test_a_transient_sweep_along_one_parameter_gives_the_summary_and_the_bifurcation_diagram(ran_studies):
    st = load_study(ran_studies["transient"])
    tr = pd.read_parquet(ran_studies["results"] / "t-tr" / "transient.parquet")
    figs = figures.make_figures(st, {"cea": None, "onsets": None, "transient": tr})
    assert set(figs) == {figures.TRANSIENT_SUMMARY, figures.BIFURCATION}
    summary = figs[figures.TRANSIENT_SUMMARY].axes
    ylabels = [ax.get_ylabel() for ax in summary]
    # each metric on its own axis, in its own unit (not one normalised axis)
    for want in (
        "separation fraction [1]",
        "stick fraction [1]",
        "largest Lyapunov exponent [1/s]",
        "dominant frequency [Hz]",
        "motion class [-]",
    ):
        assert want in ylabels, ylabels
    assert any(lab.startswith("RMS of x1 - x1* [") for lab in ylabels)
    assert all(has_unit(lab) for lab in ylabels)
    assert summary[-1].get_xlabel() == "initial x2 offset [µm]"
    sep = summary[ylabels.index("separation fraction [1]")].get_lines()[0]
    np.testing.assert_allclose(sep.get_xdata(), np.sort(tr["init_x2"]) * 1e6)
    # the exponents with their standard errors as bars, hollow where not resolved as positive
    lya = summary[ylabels.index("largest Lyapunov exponent [1/s]")]
    t = tr.sort_values("init_x2")
    (bars,) = [c for c in lya.collections if isinstance(c, LineCollection)]
    half = np.array([abs(seg[1, 1] - seg[0, 1]) / 2 for seg in bars.get_segments()])
    np.testing.assert_allclose(half, t["lyapunov_stderr"].fillna(0.0))
    resolved = t["lyapunov_max"] > 3 * t["lyapunov_stderr"]
    filled, hollow = [c for c in lya.collections if not isinstance(c, LineCollection)]
    assert (len(filled.get_offsets()), len(hollow.get_offsets())) == (resolved.sum(), (~resolved).sum())
    bif = figs[figures.BIFURCATION].axes[0]
    assert has_unit(bif.get_ylabel()) and bif.get_xlabel() == "initial x2 offset [µm]"
    n_max = sum(len(m) for m in tr["poincare_x1"])
    assert n_max > 0 and len(bif.collections[0].get_offsets()) == n_max


def test_figures_are_not_blank_and_every_axis_has_a_unit(cea_line, cea_grid):
    st2, tr = transient_grid()
    cases = [
        figures.make_figures(*cea_line),
        figures.make_figures(*cea_grid),
        figures.make_figures(st2, {"transient": tr}),
    ]
    for figs in cases:
        for name, fig in figs.items():
            for ax in fig.axes:
                if ax.get_ylabel():
                    assert has_unit(ax.get_ylabel()), (name, ax.get_ylabel())
                if ax.get_xlabel():
                    assert has_unit(ax.get_xlabel()), (name, ax.get_xlabel())
            assert any(ax.get_xlabel() for ax in fig.axes), name
            assert fig.get_suptitle().split("\n")[0] in ("a test study", "separation over (k2, offset)"), name
            px = pixels(fig)
            assert px.std() > 20, name  # not one flat colour
            assert 0.02 < np.mean(px < 128) < 0.8, name  # drawn, but not a black frame


def test_write_figures_writes_png_and_svg_and_drops_figures_the_study_no_longer_has(cea_line, tmp_path):
    st, tabs = cea_line
    stale = tmp_path / "bifurcation.png"
    stale.write_bytes(b"old")
    other = tmp_path / "notes.txt"
    other.write_text("kept")
    paths = figures.write_figures(st, tabs, tmp_path)
    assert sorted(p.name for p in paths) == ["root-locus.png", "root-locus.svg"]
    assert Image.open(paths[0]).size[0] >= 1000  # readable at the README's width
    assert paths[1].read_text().lstrip().startswith("<?xml")
    assert not stale.exists() and other.exists()
    assert not list(tmp_path.glob(".*.tmp"))  # written through temporary files, none left


def test_a_run_leaves_figures_and_pipeline_plot_redraws_them(ran_studies, capsys):
    res = ran_studies["results"]
    for name, want in (("t-cea", {"root-locus"}), ("t-tr", {"transient-summary", "bifurcation"})):
        d = res / name / "figures"
        assert {p.stem for p in d.glob("*.png")} == want and {p.stem for p in d.glob("*.svg")} == want
    png = res / "t-cea" / "figures" / "root-locus.png"
    png.unlink()
    assert main(["plot", str(ran_studies["cea"]), "--results", str(res)]) == 0
    assert png.exists() and str(png) in capsys.readouterr().out
    assert main(["plot", str(ran_studies["cea"]), "--results", str(res / "nowhere")]) == 2


def test_study_recording_holds_the_figures_as_images(ran_studies):
    import subprocess

    from pipeline.report.viewer import rerun_binary

    out = subprocess.run(
        [rerun_binary(), "rrd", "print", str(ran_studies["results"] / "t-cea" / "study.rrd")],
        capture_output=True,
        text=True,
        env={**os.environ, "CI": "1"},
        timeout=60,
    ).stdout
    assert "/figures/root-locus" in out and "EncodedImage" in out


@pytest.mark.cluster
def test_the_viewer_shows_the_study_figures(ran_studies, tmp_path):
    from pipeline.report.viewer import VULKAN_PACKAGES, HeadlessViewer, vulkan_available

    if not vulkan_available():
        pytest.skip(f"no Vulkan driver: apt-get install {VULKAN_PACKAGES}")
    with HeadlessViewer() as v:
        st = v.open(ran_studies["results"] / "t-tr" / "study.rrd")
        views = {x.name: x for x in st.views}
        assert set(views) == {"Transient summary", "Bifurcation diagram"}
        assert all(x.view_class == "2D" for x in views.values())
        png = tmp_path / "study.png"
        v.screenshot(png)
    a = np.asarray(Image.open(png).convert("L"), float)
    # the figures' white pages fill much of the frame (the viewer's own background is near black)
    assert np.mean(a > 230) > 0.35, np.mean(a > 230)


def test_a_single_run_gets_its_time_history_recomputed_from_its_specification(tmp_path):
    """Fig. 7a/b have no swept parameter: the figure is the run's time history, computed again
    from the run's specification; it must be the run the row describes (else no figure)."""
    from pipeline.compute import tasks
    from pipeline.study.schema import transient_runs

    p = tmp_path / "one.toml"
    p.write_text(
        '[study]\nname = "t-one"\ndescription = "one Stribeck run"\nanalyses = ["transient"]\n'
        '[model]\npreset = "paper-fig7"\nfriction = "stribeck"\n'
        "[transient]\nt_end = 0.02\noutput_rate = 20000\ninitial = { x1 = 1e-6 }\nlyapunov = false\n"
    )
    st = load_study(p)
    (run,) = transient_runs(st)
    row = pd.DataFrame([tasks.transient_task(st.name, run, False).row])
    figs = figures.make_figures(st, {"transient": row})
    assert set(figs) == {figures.TIME_HISTORY}
    fig = figs[figures.TIME_HISTORY]
    axes = fig.axes
    assert all(has_unit(ax.get_ylabel()) for ax in axes) and has_unit(axes[3].get_xlabel())
    res = squeal.simulate(
        squeal.Params.of(run.model),
        squeal.make_law("stribeck", **{k: run.model[k] for k in squeal.law_fields("stribeck")}),
        run.spec.solver_options(),
        initial=run.spec.initial,
    )
    x, y = axes[0].lines[0].get_data()
    np.testing.assert_allclose(x, res.t * 1e3)
    scale = 1e6 if "um" in axes[0].get_ylabel() or "µm" in axes[0].get_ylabel() else 1e3
    np.testing.assert_allclose(y, (res["x1"] - res.x_eq[0]) * scale, rtol=1e-12, atol=1e-18)
    assert pixels(fig).std() > 5
    # a row that this recomputation does not reproduce gets no figure
    assert figures.make_figures(st, {"transient": row.assign(steps=row["steps"] + 1)}) == {}


def test_a_dense_scatter_keeps_the_top_marker_of_each_pixel_class_and_x_in_drawing_order():
    n = figures.Y_LEVELS
    x = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    y = np.array([0.0, 0.1 / n, 1.0, 0.0, 0.0, 0.5])  # the first two in one band of y
    cls = np.array(["periodic", "periodic", "periodic", "periodic", "chaotic", "periodic"], dtype=object)
    # index 0 is drawn over by index 1 (same x, band and class); another x, another class or
    # another band is kept; the order of drawing is kept
    assert figures._one_per_pixel(x, y, cls).tolist() == [1, 2, 3, 4, 5]
    assert figures._one_per_pixel(x[:3], y[:3], cls[:3]).tolist() == [1, 2]


def test_a_non_finite_maximum_does_not_collapse_the_dense_scatter():
    """A NaN among the maxima is not drawn, and the others keep their own bands of y (with
    the range taken over all values, one NaN put every point in one band)."""
    y = np.array([0.0, 0.25, np.nan, 0.5, 1.0])
    x, cls = np.zeros(5), np.full(5, "periodic", dtype=object)
    assert figures._one_per_pixel(x, y, cls).tolist() == [0, 1, 3, 4]


def _two_figures():
    from matplotlib.figure import Figure

    figs = {}
    for name in ("a", "b"):
        fig = Figure(figsize=(2, 2))
        fig.subplots().plot([0, 1], [1, 0] if name == "a" else [0, 1])
        figs[name] = fig
    return figs, [(n, f) for n in figs for f in figures.FORMATS]


def test_figures_are_rendered_in_a_forked_process_and_in_this_one(monkeypatch):
    figs, jobs = _two_figures()
    here = os.getpid()
    calls = []
    real = figures.render
    monkeypatch.setattr(figures, "render", lambda *a, **k: calls.append(os.getpid()) or real(*a, **k))
    out = figures.render_all(jobs, figs)
    assert set(out) == set(jobs)
    assert all(out[n, "png"].startswith(b"\x89PNG") and b"<svg" in out[n, "svg"] for n in figs)
    # this process rendered every other one (the child the rest: its calls are not counted here)
    assert calls == [here] * (len(jobs) // 2)


def test_what_the_forked_renderer_does_not_hand_back_is_rendered_here(monkeypatch):
    figs, jobs = _two_figures()
    here = os.getpid()
    real = figures.render

    def render(*a, **k):
        if os.getpid() != here:
            raise RuntimeError("the child fails")
        return real(*a, **k)

    monkeypatch.setattr(figures, "render", render)
    out = figures.render_all(jobs, figs)
    assert set(out) == set(jobs) and all(out[n, "png"].startswith(b"\x89PNG") for n in figs)


def test_a_failed_fork_renders_everything_here(monkeypatch):
    figs, jobs = _two_figures()

    def no_fork():
        raise OSError(12, "Cannot allocate memory")

    monkeypatch.setattr(figures.os, "fork", no_fork)
    out = figures.render_all(jobs, figs)
    assert set(out) == set(jobs) and all(out[n, "png"].startswith(b"\x89PNG") for n in figs)


def test_a_child_that_hangs_is_given_up_on_and_its_share_rendered_here(monkeypatch):
    """A renderer child that never answers (forked while another thread held a lock) is
    killed after the wait and its figures rendered in this process: the run goes on."""
    import time

    figs, jobs = _two_figures()
    here = os.getpid()
    real = figures.render

    def render(*a, **k):
        if os.getpid() != here:
            time.sleep(3600)
        return real(*a, **k)

    monkeypatch.setattr(figures, "render", render)
    monkeypatch.setattr(figures, "CHILD_WAIT_S", 0.5)
    out = figures.render_all(jobs, figs)
    assert set(out) == set(jobs) and all(out[n, "png"].startswith(b"\x89PNG") for n in figs)
