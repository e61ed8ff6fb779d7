"""What a new user meets: each message, hint and figure says what is true."""

import json
import shlex
from pathlib import Path

import pytest

from pipeline.cli import main

ROOT = Path(__file__).resolve().parent.parent

SMALL_CEA = """
[study]
name = "{name}"
analyses = ["cea"]
[model]
preset = "paper-cea"
friction = "coulomb"
[sweep]
mu = {{ start = 0.0, stop = 0.8, num = 9 }}
"""


def small_study(tmp_path: Path, name: str = "mine", file: str = "mine.toml", text: str = SMALL_CEA) -> Path:
    d = tmp_path / "elsewhere"
    d.mkdir(exist_ok=True)
    p = d / file
    p.write_text(text.format(name=name))
    return p


def cli(*args) -> int:
    return main([str(a) for a in args])


def run_hint(hint: str, capsys) -> int:
    """Run a printed `pipeline ...` hint as printed."""
    parts = shlex.split(hint)
    assert parts[0] == "pipeline"
    capsys.readouterr()
    return main(parts[1:])


@pytest.mark.parametrize(
    "key, study",
    [
        ("model.mu=-0.1", "fig04-coulomb-mu"),
        ("model.k3=-1e8", str(ROOT / "studies" / "paper" / "fig05f-coulomb-k3.toml")),
    ],
)
def test_a_bad_value_of_a_swept_key_is_one_line_and_exit_2(key, study, capsys):
    """Injected: a --set on a key the study sweeps (its [model] value is checked too)."""
    assert cli("validate", study, "--set", key) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key.split("=")[0] in err and "swept" in err


def _hint_after(text: str, marker: str) -> str:
    line = next(ln for ln in text.splitlines() if marker in ln)
    return line.split(marker, 1)[1].strip().strip("`").split("`")[0]


def test_hints_of_a_study_outside_studies_run_as_printed_with_their_sets(tmp_path, capsys):
    """Injected: a study file outside studies/, run with a --set; a table then damaged."""
    f = small_study(tmp_path)
    res = tmp_path / "res"
    assert cli("run", f, "--set", "model.k2=6e7", "--results", res, "--quiet") == 0
    table = res / "mine" / "cea.parquet"
    table.write_bytes(table.read_bytes()[:-40] + b"x" * 40)
    capsys.readouterr()
    assert cli("show", "mine", "--results", res) == 3
    hint = _hint_after(capsys.readouterr().err, "; ")
    assert "--set model.k2=6e7" in hint and str(f) in hint
    assert run_hint(hint, capsys) == 0
    assert cli("show", "mine", "--results", res) == 0
    man = json.loads((res / "mine" / "manifest.json").read_text())
    assert man["overrides"] == ["model.k2=6e7"]


def test_a_name_clash_says_it_replaces_another_files_results(tmp_path, capsys):
    """Injected: two study files with one [study] name run into one results root."""
    import pipeline

    a, b = small_study(tmp_path, "demo", "a.toml"), small_study(tmp_path, "demo", "b.toml")
    res = tmp_path / "res"
    pipeline.run(str(a), results=res, progress=False)
    assert "replaces" not in capsys.readouterr().err
    pipeline.run(str(a), results=res, progress=False)  # the same file again: no warning
    assert "replaces" not in capsys.readouterr().err
    pipeline.run(str(b), results=res, progress=False)
    err = capsys.readouterr().err
    assert "warning:" in err and str(a) in err and "--results" in err


TINY_TRANSIENT = """
[study]
name = "{name}"
analyses = ["transient"]
[model]
preset = "paper-fig8"
friction = "coulomb"
mu = 0.4
[sweep]
initial = {{ x2 = [5e-6, 3e-5] }}
[transient]
t_end = 0.002
output_rate = 20000
[output]
recordings = "none"
"""


def test_record_links_the_recording_and_fills_the_tables_column(tmp_path, capsys):
    """Injected: a study that records none; one run then recorded with `pipeline record`."""
    import pipeline

    f = small_study(tmp_path, "tiny", "tiny.toml", TINY_TRANSIENT)
    res = tmp_path / "res"
    pipeline.run(str(f), results=res, progress=False)
    tr = pipeline.open_results("tiny", res).transient
    assert tr["recording"].isna().all()
    rid = tr["run_id"].iloc[1]
    capsys.readouterr()
    assert cli("record", "tiny", rid, "--results", res) == 0
    printed = Path(capsys.readouterr().out.strip())
    assert printed == res / "tiny" / "recordings" / f"{rid}.rrd" and printed.is_file()
    tr = pipeline.open_results("tiny", res).transient.set_index("run_id")
    assert tr.loc[rid, "recording"] == f"recordings/{rid}.rrd" and tr["recording"].notna().sum() == 1


def test_unset_removes_a_key_and_the_resume_command_keeps_it(tmp_path, capsys):
    """Injected: a key removed by --unset (the default applies); a key the file lacks."""
    import pipeline
    from pipeline.session import run_command

    f = small_study(tmp_path)
    st = pipeline.load_study(f, unset=["sweep.mu"])
    assert not st.sweep and st.unset == ("sweep.mu",)
    assert shlex.split(run_command(st))[3:5] == ["--unset", "sweep.mu"]
    assert cli("validate", f, "--unset", "sweep.mu") == 0
    assert "1 CEA points" in capsys.readouterr().out
    assert cli("validate", f, "--unset", "sweep.nope") == 2
    err = capsys.readouterr().err
    assert "--unset" in err and "sweep.nope" in err and len(err.strip().splitlines()) == 1


def test_ctrl_c_says_how_many_finished(tmp_path, monkeypatch):
    """Injected: SIGINT after the first finished run; the message counts what finished."""
    import signal

    import pipeline
    from pipeline.compute import execute

    text = TINY_TRANSIENT.replace("[5e-6, 3e-5]", "[1e-6, 2e-6, 3e-6, 4e-6]").replace("0.002", "1.0")
    f = small_study(tmp_path, "int", "int.toml", text)
    real, calls = execute._transient_done, []

    def done(*a, **k):
        real(*a, **k)
        calls.append(1)
        if len(calls) == 1:
            signal.raise_signal(signal.SIGINT)

    monkeypatch.setattr(execute, "_transient_done", done)
    monkeypatch.setenv("PIPELINE_IN_PROCESS_MAX_S", "1000")
    with pytest.raises(pipeline.Interrupted) as e:
        pipeline.run(f, results=tmp_path / "res", progress=False)
    n = pipeline.open_results("int", tmp_path / "res").manifest["runs"]["done"]
    assert f"interrupted after {n} of the 4 CEA tasks and transient runs" in str(e.value)
    assert "4 transient runs" in str(e.value)


def test_the_plan_and_summary_count_points_and_tasks(tmp_path, capsys):
    """The demo's single CEA point: no `lines of 1 along -`; the summary says points and runs."""
    import pipeline
    from pipeline.compute.plan import make_plan
    from pipeline.store import ResultStore

    st = pipeline.load_study(str(ROOT / "studies" / "demo.toml"))
    line = make_plan(st, ResultStore(tmp_path, "demo")).summary(2).splitlines()[1]
    assert line.startswith("  cea: 1 point in 1 task;") and "along" not in line
    r = pipeline.run(small_study(tmp_path), results=tmp_path / "res", progress=False)
    assert r.summary.endswith("of 1 CEA tasks and transient runs (9 CEA points)")


def test_view_without_a_display_says_so_and_how_to_render_headless(tmp_path, capsys, monkeypatch):
    """Injected: no DISPLAY nor WAYLAND_DISPLAY; the viewer must not be started."""
    import pipeline
    from pipeline import cli as cli_mod

    pipeline.run(small_study(tmp_path), results=tmp_path / "res", progress=False)
    started = []
    monkeypatch.setattr(cli_mod.subprocess, "call", lambda cmd, env=None: started.append(cmd) or 0)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    capsys.readouterr()
    assert cli("view", "mine", "--results", tmp_path / "res") == 3 and not started
    err = capsys.readouterr().err
    assert "no display" in err and "make screenshots" in err and len(err.strip().splitlines()) == 1
    monkeypatch.setenv("DISPLAY", ":0")
    assert cli("view", "mine", "--results", tmp_path / "res") == 0 and started


def test_list_columns_hold_long_names(tmp_path, capsys):
    """Injected: a study name and a file path longer than any fixed column."""
    long = "a-study-with-a-name-much-longer-than-twenty-eight-characters"
    small_study(tmp_path, long, "x" * 50 + ".toml")
    small_study(tmp_path, "b", "b.toml")
    assert cli("list", "--studies", tmp_path / "elsewhere", "--results", tmp_path / "res") == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and len({ln.index("not run") for ln in lines}) == 1
    assert all(f" {long} " in ln or " b " in ln for ln in lines)


def test_show_sees_edits_of_the_file_it_ran_from_outside_studies(tmp_path, capsys):
    """Injected: a study file outside studies/ run with a --set, then edited (two more points)."""
    f = small_study(tmp_path)
    res = tmp_path / "res"
    assert cli("run", f, "--set", "model.k2=6e7", "--results", res, "--quiet") == 0
    capsys.readouterr()
    assert cli("show", "mine", "--results", res) == 0
    assert f"{f} (with --set model.k2=6e7) is the study as run" in capsys.readouterr().out
    f.write_text(f.read_text().replace("num = 9", "num = 11"))
    assert cli("show", "mine", "--results", res) == 0
    out = capsys.readouterr().out
    assert "differs from the study as run" in out and "would compute" in out
    hint = out.split("would compute", 1)[1].splitlines()[0].split(": ", 1)[1].strip()
    assert "--set model.k2=6e7" in hint and run_hint(hint, capsys) == 0


@pytest.fixture(scope="module")
def onset_curve_run(tmp_path_factory):
    """The onset_curve study of tests/test_onset_curve.py, run once."""
    from test_onset_curve import GOOD

    import pipeline

    d = tmp_path_factory.mktemp("oc")
    (d / "oc.toml").write_text(GOOD)
    pipeline.run(str(d / "oc.toml"), results=d / "res", progress=False)
    return d / "res"


def test_show_tells_of_the_onset_curve_table(onset_curve_run, capsys):
    assert cli("show", "t-oc", "--results", onset_curve_run) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if "onset_curve.parquet" in ln)
    assert "rows in" in line and "curve" in line


def test_history_shows_the_keys_that_changed(tmp_path, capsys):
    """Injected: the same study run twice, a --set changed between the runs."""
    f = small_study(tmp_path)
    res = tmp_path / "res"
    assert cli("run", f, "--results", res, "--quiet") == 0
    assert cli("run", f, "--set", "model.k2=6e7", "--results", res, "--quiet") == 0
    assert cli("run", f, "--set", "model.k2=6e7", "--results", res, "--quiet") == 0
    capsys.readouterr()
    assert cli("history", "mine", "--results", res) == 0
    changed = [ln.strip() for ln in capsys.readouterr().out.splitlines() if "changed:" in ln]
    assert changed[0].startswith("changed: model.k2: ") and changed[0].endswith("-> 60000000.0")
    assert changed[1] == "changed: nothing"


def _within(inner, outer, tol=1.0) -> bool:
    return (
        inner.x0 >= outer.x0 - tol
        and inner.y0 >= outer.y0 - tol
        and inner.x1 <= outer.x1 + tol
        and inner.y1 <= outer.y1 + tol
    )


def test_the_onset_curve_figure_keeps_its_scale_and_legend_on_the_canvas(onset_curve_run):
    """The study asks x_scale = "log" over a range (1.5e5..6e5) that alone would be drawn
    linear; the legend, with its long labels, must lie inside the canvas."""
    import pipeline
    from pipeline.report import figures

    res = pipeline.open_results("t-oc", onset_curve_run)
    fig = figures.make_figures(res.study, res.tables)[figures.ONSET_CURVES]
    fig.canvas.draw()
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "linear"
    canvas = fig.bbox
    legends = fig.legends + [a.get_legend() for a in fig.axes if a.get_legend()]
    assert legends and all(_within(lg.get_window_extent(), canvas) for lg in legends)
    cbar = fig.axes[1].get_window_extent()
    assert 0 <= cbar.x0 - ax.get_window_extent().x1 < 0.05 * canvas.width  # the colour bar beside the map
    labels = [t.get_text() for lg in legends for t in lg.get_texts()]
    assert any(lb.startswith("onset, destabilising") for lb in labels)


def test_transient_figure_titles_state_t_end_and_the_regularisation():
    import pipeline
    from pipeline.report.figures import _fixed

    st = pipeline.load_study(str(ROOT / "studies" / "demo.toml"))
    assert "t_end = 0.05 s, tanh (ε = 1e+04 s/m) regularisation" in _fixed(st, set())
    st = pipeline.load_study(str(ROOT / "studies" / "demo.toml"), set=['transient.regularization="switch"'])
    assert "switch regularisation" in _fixed(st, set())


def test_the_docs_name_run_ids_that_exist():
    """Every run_id the getting-started page shows is a run of the demo study."""
    import re

    import pipeline
    from pipeline.study.schema import transient_runs

    text = (ROOT / "docs" / "getting-started.md").read_text()
    ids = set(re.findall(r"\bdemo ([0-9a-f]{16})\b", text))
    assert ids and ids <= {r.run_id for r in transient_runs(pipeline.load_study(str(ROOT / "studies" / "demo.toml")))}


def test_the_docs_make_no_unmeasured_speed_claims():
    text = " ".join(p.read_text() for p in (ROOT / "docs").glob("*.md")) + (ROOT / "README.md").read_text()
    assert "well under a second" not in text and "about 3 MB" not in text and "353 tests" not in text


def test_make_demo_ends_with_the_fig4_onset_and_its_figures(tmp_path, capsys):
    """The demo target's last command shows fig04-coulomb-mu: its onsets and figure paths."""
    import pipeline

    last = [ln.strip() for ln in (ROOT / "Makefile").read_text().split("\ndemo:", 1)[1].split("\n\n")[0].splitlines()][
        -1
    ]
    assert last.split("#")[0].split() == ["$(BIN)/pipeline", "show", "fig04-coulomb-mu"]
    res = tmp_path / "res"
    pipeline.run(
        pipeline.load_study(
            ROOT / "studies" / "paper" / "fig04-coulomb-mu.toml",
            set={"sweep.mu": {"start": 0.0, "stop": 0.8, "num": 17}},
        ),
        results=res,
        progress=False,
    )
    capsys.readouterr()
    assert cli("show", "fig04-coulomb-mu", "--results", res) == 0
    out = capsys.readouterr().out.splitlines()
    assert any("critical values along mu" in ln for ln in out) and any(": mu = 0.41" in ln for ln in out)
    figs = out[-1].split("figures to open: ", 1)[1].split()
    assert figs and all(Path(f).is_file() and f.endswith(".png") for f in figs)


def test_probability_lines_at_one_value_stay_apart_by_marker_and_dash():
    """Injected: three outcomes all at probability 0 at every point (drawn on one another)."""
    import numpy as np
    import pandas as pd

    import pipeline
    from pipeline.report.figures import probability

    st = pipeline.load_study(ROOT / "studies" / "paper" / "beyond-basin-separation.toml")
    k2 = np.asarray(st.sweep["k2"], float)
    pr = pd.DataFrame(
        [
            {
                "point": i,
                "k2": v,
                "outcome": o,
                "n": 200,
                "count": 0,
                "probability": 0.0,
                "ci_low": 0.0,
                "ci_high": 0.02,
            }
            for o in ("separation", "stick", "unstable")
            for i, v in enumerate(k2)
        ]
    )
    ax = probability(st, pr).axes[0]
    lines = ax.get_lines()
    assert len(lines) == 3
    assert len({(ln.get_marker(), ln.get_linestyle()) for ln in lines}) == 3
