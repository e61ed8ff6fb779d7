"""The documentation: the generated reference pages are current, the site builds strictly,
the README's example runs, and the version is one number everywhere."""

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import pipeline
from pipeline.analyses import whole_study
from pipeline.cli import build_parser, main
from pipeline.store import schemas

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "docs"))
import gen_pages  # noqa: E402

sys.path.pop(0)


def test_regenerating_the_reference_pages_changes_nothing():
    stale = [p.name for p, text in gen_pages.render().items() if not p.exists() or p.read_text() != text]
    assert not stale, f"run python docs/gen_pages.py: {stale} out of date"


def test_the_check_reports_a_page_edited_by_hand(tmp_path, monkeypatch, capsys):
    """Fault: a generated page edited by hand (a copy, so the repository is not touched)."""
    out = tmp_path / "reference"
    shutil.copytree(gen_pages.OUT, out)
    monkeypatch.setattr(gen_pages, "OUT", out)
    monkeypatch.setattr(gen_pages, "DOCS", tmp_path)
    shutil.copy(ROOT / "docs" / "tables.toml", tmp_path / "tables.toml")
    assert gen_pages.main(["--check"]) == 0
    page = out / "study-files.md"
    page.write_text(page.read_text().replace("`t_end`", "`t_stop`"))
    assert gen_pages.main(["--check"]) == 1
    assert "study-files.md: out of date" in capsys.readouterr().err


def test_every_key_and_unit_column_is_described():
    docs = gen_pages.column_docs()
    for t in (*schemas.TABLES, *schemas.RUN_TABLES):
        assert t in docs, t
        assert not [k for k in schemas.KEYS.get(t, ()) if k not in gen_pages.documented_columns(t)], t
    described = set().union(*(gen_pages.documented_columns(t) for t in docs if t != "common"))
    assert not sorted(set(schemas.UNITS) - described)


def test_the_study_reference_lists_every_key_the_schema_accepts():
    from pipeline.study import schema

    text = (gen_pages.OUT / "study-files.md").read_text()
    assert not [s for s in schema.SECTIONS if f"\n## [{s}]\n" not in text]
    for section, keys in (
        ("cea", schema.CEA_KEYS),
        ("output", schema.OUTPUT_KEYS),
        ("onset_curve", whole_study()["onset_curve"].keys),
        ("orbits", whole_study()["orbits"].keys),
        ("sample", schema.SAMPLE_KEYS),
        ("transient", schema.SPEC_FIELDS),
    ):
        body = text.split(f"## [{section}]", 1)[1].split("\n## ", 1)[0]
        assert not [k for k in keys if f"| `{k}` |" not in body], section


def test_mkdocs_builds_strictly(tmp_path):
    """No broken link or anchor, no missing API reference (mkdocs --strict fails on a warning)."""
    if shutil.which("mkdocs", path=str(Path(sys.executable).parent)) is None and not os.environ.get("CI"):
        pytest.skip("mkdocs not installed (pip install -e '.[docs]')")
    r = subprocess.run(
        [
            str(Path(sys.executable).parent / "mkdocs"),
            "build",
            "--strict",
            "--quiet",
            "--site-dir",
            str(tmp_path / "site"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert (tmp_path / "site" / "api" / "squeal" / "index.html").read_text().count('id="squeal.simulate"') == 1


def test_readme_is_short_names_every_command_and_no_tracker():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    commands = next(a for a in build_parser()._actions if a.dest == "cmd").choices
    assert not [c for c in commands if f"| `pipeline {c}" not in text]
    assert not re.search(r"\bissues?\b|\bsessions?\b(?!\.py)", text, re.I)


def test_readme_example_runs(tmp_path, monkeypatch):
    """The README's Python example, its results root moved into a temporary folder."""
    text = (ROOT / "README.md").read_text()
    code = re.search(r"## From Python\n\n```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(ROOT)
    out = tmp_path / "results"
    exec(compile(code.replace('results="results"', f"results={str(out)!r}"), "README.md", "exec"), {})
    assert (out / "demo" / "transient.parquet").exists()


def test_version_is_the_projects_everywhere(capsys):
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert pipeline.__version__ == version, "reinstall: pip install -e ."
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"pipeline {version}"
    from pipeline.session import _manifest_base

    assert _manifest_base(pipeline.load_study(ROOT / "studies" / "demo.toml"))["project_version"] == version
    changelog = (ROOT / "CHANGELOG.md").read_text()
    # the newest released section (Keep a Changelog: an [Unreleased] one may come first)
    assert re.search(r"^## \[(?!Unreleased\])([^]]+)\]", changelog, re.M).group(1) == version


def test_the_figures_page_names_every_figure():
    from pipeline.report import figures

    text = (ROOT / "docs" / "figures.md").read_text()
    assert not [n for n in figures.NAMES if f"`{n}`" not in text]


def test_readme_study_file_is_a_valid_study(tmp_path):
    block = re.search(r"```toml\n(.*?)```", (ROOT / "README.md").read_text(), re.S).group(1)
    (tmp_path / "s.toml").write_text(block)
    study = pipeline.load_study(tmp_path / "s.toml")
    assert study.name == "fig04-coulomb-mu" and len(study.sweep["mu"]) == 81
