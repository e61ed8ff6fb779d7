"""Hostile input: symbolic links planted in the results root, study files that are not files,
are huge or nest deeply, sweeps too large to expand, values that overflow the model.  Each is
refused in one line with a non-zero exit and nothing outside the results root is touched."""

import os
import shutil
import threading
from pathlib import Path

import pytest
from conftest import CEA_STUDY, TRANSIENT_STUDY, write_study

import pipeline
from pipeline.cli import main
from pipeline.store import ResultStore, UnsafePath


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def _snapshot(folder: Path) -> dict:
    """Every file under `folder` (not following links) with its bytes."""
    return {
        str(p.relative_to(folder)): (
            p.read_bytes() if p.is_file() and not p.is_symlink() else os.readlink(p) if p.is_symlink() else None
        )
        for p in sorted(folder.rglob("*"))
    }


@pytest.fixture(scope="module")
def cea_run(tmp_path_factory):
    """The small CEA study run once (in this process); tests copy its results root."""
    d = tmp_path_factory.mktemp("cea")
    st = write_study(d, CEA_STUDY, "cea.toml")
    assert pipeline.run(str(st), results=str(d / "res"), progress=False).exit_code == 0
    return d / "res"


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, symlinks=True)
    return dst


def test_a_linked_lock_file_is_refused_and_its_target_kept(tmp_path, cea_run, capsys):
    """results/<study>/.lock replaced by a link to a file outside: plot and run refuse, the
    file keeps its bytes (open(.lock, "a+") then truncate() emptied it)."""
    res = _copy(cea_run, tmp_path / "res")
    target = tmp_path / "precious.txt"
    target.write_text("keep me\n")
    lock = res / "t-cea" / ".lock"
    lock.unlink(missing_ok=True)
    lock.symlink_to(target)
    capsys.readouterr()
    assert main(["plot", "t-cea", "--results", str(res)]) == 2
    assert "symbolic link" in _one_line(capsys)
    st = write_study(tmp_path, CEA_STUDY, "cea.toml")
    assert main(["run", str(st), "--results", str(res), "--quiet", "--force"]) == 2
    assert "symbolic link" in _one_line(capsys)
    assert target.read_text() == "keep me\n"


def test_a_linked_recordings_folder_is_refused_and_its_target_kept(tmp_path, capsys):
    """results/<study>/recordings replaced by a link to a folder outside: the run refuses
    before it removes the folder's files or links recordings into it."""
    res = tmp_path / "res"
    st = write_study(tmp_path, TRANSIENT_STUDY.replace("t_end = 0.01", "t_end = 0.002"), "tr.toml")
    assert pipeline.run(str(st), results=str(res), progress=False).exit_code == 0
    rec = res / "t-tr" / "recordings"
    assert len(list(rec.glob("*.rrd"))) == 3  # the study's own (hard) links to the run store
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "mine.rrd").write_bytes(b"not the tool's")
    (outside / "notes.txt").write_text("keep")
    before = _snapshot(outside)
    shutil.rmtree(rec)
    rec.symlink_to(outside, target_is_directory=True)
    capsys.readouterr()
    assert main(["run", str(st), "--results", str(res), "--quiet"]) == 2
    assert "recordings is a symbolic link" in _one_line(capsys)
    assert _snapshot(outside) == before
    # link_recordings checks for itself too (it removes files in the folder)
    with pytest.raises(UnsafePath):
        ResultStore(res, "t-tr").link_recordings([])
    assert _snapshot(outside) == before


def test_a_linked_study_or_figures_folder_is_refused(tmp_path, cea_run, capsys):
    """results/<study> or its figures/ as links to a folder outside: plot writes nothing there."""
    for linked in ("t-cea/figures", "t-cea"):
        res = _copy(cea_run, tmp_path / linked.replace("/", "-") / "res")
        outside = res.parent / "outside"
        shutil.move(res / linked, outside)
        (res / linked).symlink_to(outside, target_is_directory=True)
        before = _snapshot(outside)
        capsys.readouterr()
        assert main(["plot", "t-cea", "--results", str(res)]) == 2
        assert "symbolic link" in _one_line(capsys)
        assert _snapshot(outside) == before


def test_a_study_name_outside_the_results_root_is_refused(tmp_path, cea_run, capsys):
    """`pipeline plot ../outside/x` on a folder that looks like a study's: refused, unchanged
    (it drew its figures there)."""
    res = _copy(cea_run, tmp_path / "res")
    outside = tmp_path / "outside" / "x"
    shutil.copytree(res / "t-cea", outside)
    shutil.rmtree(outside / "figures", ignore_errors=True)
    (outside / "study.rrd").unlink(missing_ok=True)
    before = _snapshot(outside.parent)
    for name in ("../outside/x", str(outside), "t-cea/../../outside/x"):
        capsys.readouterr()
        assert main(["plot", name, "--results", str(res)]) == 2
        assert "not a study name" in _one_line(capsys)
    assert _snapshot(outside.parent) == before
    with pytest.raises(ValueError):
        ResultStore(res, "../outside/x")
    # a study file is still taken for its name
    capsys.readouterr()
    assert main(["plot", str(write_study(tmp_path, CEA_STUDY, "cea.toml")), "--results", str(res)]) == 0


# ---------------------------------------------------------------------------------------
# Study files
# ---------------------------------------------------------------------------------------
def _validate(capsys, *args) -> str:
    capsys.readouterr()
    assert main(["validate", *map(str, args)]) == 2
    return _one_line(capsys)


def test_a_study_file_that_is_not_a_regular_file_is_refused_unread(tmp_path, capsys):
    """A FIFO (validate hung on it), /dev/zero (read until MemoryError), a folder."""
    fifo = tmp_path / "study.toml"
    os.mkfifo(fifo)
    done = []
    t = threading.Thread(target=lambda: done.append(_validate(capsys, fifo)), daemon=True)
    t.start()
    t.join(60)
    if t.is_alive():  # unblock the reader so the test ends
        with open(fifo, "w"):
            pass
        t.join(10)
        pytest.fail("validate blocked on a FIFO")
    assert "not a regular file" in done[0] and str(fifo) in done[0]
    assert "not a regular file" in _validate(capsys, "/dev/zero")
    assert "not a regular file" in _validate(capsys, tmp_path)


def test_a_huge_or_deeply_nested_study_file_is_one_line(tmp_path, capsys):
    big = tmp_path / "big.toml"
    big.write_text(CEA_STUDY + "# " + "x" * (5 << 20) + "\n")
    assert "larger than 4 MB" in _validate(capsys, big)
    deep = write_study(
        tmp_path,
        CEA_STUDY.replace('description = "', "description = " + "[" * 5000 + "]" * 5000 + '\nx = "'),
        "deep.toml",
    )
    assert "nested too deeply" in _validate(capsys, deep)
    assert "nested too deeply" in _validate(
        capsys, write_study(tmp_path, CEA_STUDY, "cea.toml"), "--set", "sweep.mu=" + "[" * 5000 + "]" * 5000
    )


def test_a_study_too_large_is_refused_before_its_sweep_is_expanded(tmp_path, capsys, monkeypatch):
    """A 2e7-run range took 263 s and 1.2 GB to refuse: it was expanded first.  Nothing may
    expand it now: np.linspace, np.geomspace and the expansion itself fail the test (the refusal
    is a product of counts)."""
    import numpy as np

    from pipeline.study import schema

    monkeypatch.setattr(np, "linspace", lambda *a, **k: pytest.fail("a sweep was expanded"))
    monkeypatch.setattr(np, "geomspace", lambda *a, **k: pytest.fail("a sweep was expanded"))
    monkeypatch.setattr(schema, "_expand_values", lambda *a, **k: pytest.fail("a sweep was expanded"))
    x2 = "initial = { x2 = [5e-6, 3e-5, 4.6e-5] }"
    for sweep, phrase in (
        ("mu = { start = 0.1, stop = 0.5, num = 20000000 }", "2e+07 transient runs"),
        (
            "mu = { start = 0.1, stop = 0.5, num = 2000 }\nk2 = { start = 1e7, stop = 2e7, num = 1000 }",
            "2e+06 transient runs",
        ),
    ):
        st = write_study(tmp_path, TRANSIENT_STUDY.replace(x2, sweep), "big.toml")
        line = _validate(capsys, st)
        assert phrase in line and "sweep" in line, line
    # --set goes through the same check (3 offsets x 2e7)
    st = write_study(tmp_path, TRANSIENT_STUDY, "tr.toml")
    assert "6e+07 transient runs" in _validate(capsys, st, "--set", "sweep.mu={start=0.1, stop=0.5, num=20000000}")
    # a CEA grid of two 1e4-point axes (1e8 points)
    st = write_study(
        tmp_path,
        CEA_STUDY.replace("num = 41 }", "num = 10000 }\nk2 = { start = 1e7, stop = 2e7, num = 10000 }"),
        "cea.toml",
    )
    assert "1e+08 points" in _validate(capsys, st)


def test_a_long_explicit_list_is_refused_by_its_length(tmp_path, capsys):
    st = write_study(
        tmp_path,
        CEA_STUDY.replace("mu = { start = 0.0, stop = 0.8, num = 41 }", "mu = [" + ",".join(["0.5"] * 200_001) + "]"),
        "list.toml",
    )
    line = _validate(capsys, st)
    assert "sweep.mu" in line and "200001 values; at most 100000" in line and len(line) < 400


@pytest.mark.parametrize(
    "old,new,key,allowed",
    [
        ("[model]", "[model]\nk2 = 1e308", "model.k2", "<= 1e+15 (N/m)"),
        ("[model]", "[model]\nm_p = 1e300", "model.m_p", "<= 1e+06 (kg)"),
        ("stop = 0.8", "stop = 1e300", "sweep.mu", "<= 10"),
        ("[sweep]", "[sweep]\nk_c = [1e8, 1e308]", "sweep.k_c", "<= 1e+15 (N/m)"),
    ],
)
def test_a_value_that_overflows_the_model_is_refused_at_validation(tmp_path, capsys, old, new, key, allowed):
    """k2 = 1e308 validated, then every CEA chunk failed with ZeroDivisionError (k2 / m_p is
    inf in the eigenvalue kernel)."""
    line = _validate(capsys, write_study(tmp_path, CEA_STUDY.replace(old, new), "ovf.toml"))
    assert key in line and allowed in line, line


def test_a_set_value_that_overflows_the_model_is_refused(tmp_path, capsys):
    line = _validate(capsys, write_study(tmp_path, CEA_STUDY, "cea.toml"), "--set", "model.k2=1e308")
    assert "model.k2" in line and "<= 1e+15 (N/m)" in line, line
