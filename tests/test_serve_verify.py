"""`pipeline serve` refuses the catalog's write calls from other processes; recordings are
checked by content (not by their stat fields) where a user gets them: view, serve, linking
into a study folder and `pipeline verify`."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import TRANSIENT_STUDY, write_study

import pipeline
from pipeline.cli import main
from pipeline.compute.tasks import UNITS
from pipeline.store import ResultStore

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def clean_results(tmp_path_factory):
    d = tmp_path_factory.mktemp("sv")
    res = d / "results"
    assert main(["run", str(write_study(d, TRANSIENT_STUDY, "tr.toml")), "--results", str(res), "--quiet"]) == 0
    return res


@pytest.fixture
def res(clean_results, tmp_path):
    """A copy of the clean results (cp -a keeps the study's hard links into the run store)."""
    subprocess.run(["cp", "-a", str(clean_results), str(tmp_path / "results")], check=True)
    return tmp_path / "results"


def rot(path: Path, offset: int = 100) -> None:
    """A disk fault: one byte flipped, size and mtime as they were (utime back)."""
    st = path.stat()
    with open(path, "r+b") as f:
        f.seek(offset)
        b = f.read(1)
        f.seek(offset)
        f.write(bytes([b[0] ^ 0x40]))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    _stat_cache_matches(path)


def _stat_cache_matches(path: Path) -> None:
    """A fault on the medium changes no stat field at all; the write above moved ctime (and
    `cp -a` gave new inodes): the run store's stat cache is set to the file as it is now, as
    it would be after a real fault."""
    import json

    runs = path.parent.parent if path.parent.parent.name == ".runs" else path.parent.parent.parent / ".runs"
    f = runs / "recordings-verified.json"
    if not f.exists() or path.suffix != ".rrd":
        return
    seen = json.loads(f.read_text())
    st = path.stat()
    if path.stem in seen:
        seen[path.stem][1], seen[path.stem][4] = st.st_ino, st.st_ctime_ns
        f.write_text(json.dumps(seen))


def store_of(res) -> ResultStore:
    return ResultStore(res, "t-tr", UNITS)


def run_ids(store) -> list[str]:
    return [p.stem for p in store.recording_files()]


def test_the_stat_cache_alone_trusts_a_rotten_recording(res):
    """The fault as injected here passes the run store's stat check (what `run` and `show` use)."""
    store = store_of(res)
    r = run_ids(store)[0]
    rot(store.recording_path(r))
    assert r in store.runs.good_recordings([r])


def test_view_does_not_open_a_rotten_recording(res):
    """A flipped byte in the study's copy (a hard link of the run store's): view picks neither name."""
    store = store_of(res)
    r = run_ids(store)[0]
    clean = store.viewable_recording(run_ids(store)[1])
    assert clean == store.recording_path(run_ids(store)[1])
    rot(store.recording_path(r))
    assert store.viewable_recording(r) is None  # then cmd_view computes it again
    assert not store.recording_path(r).exists() and not store.runs.recording_path(r).exists()
    assert len(list((store.runs.dir / "damaged").glob(f"{r}.rrd.*"))) == 2


def test_serve_leaves_a_rotten_recording_out(res, capsys):
    store = store_of(res)
    ids = run_ids(store)
    rot(store.recording_path(ids[1]))
    served = store.intact_recordings()
    assert [p.stem for p in served] == [ids[0], ids[2]]
    assert "is damaged (checksum mismatch)" in capsys.readouterr().err


def test_linking_into_a_study_folder_checks_the_bytes(res):
    """The run store's recording rots while the study folder does not link it (a study run
    later, or a link removed): it is not linked."""
    store = store_of(res)
    ids = run_ids(store)
    store.recording_path(ids[0]).unlink()
    rot(store.runs.recording_path(ids[0]))
    linked = store.link_recordings(ids)
    assert linked == set(ids[1:])
    assert not store.recording_path(ids[0]).exists() and not store.runs.recording_path(ids[0]).exists()
    assert store.link_recordings(ids) == set(ids[1:])  # and intact ones are linked as before


def test_verify_reports_each_damaged_file(res, capsys):
    assert main(["verify", "--results", str(res)]) == 0
    store = store_of(res)
    ids = run_ids(store)
    rot(store.runs.recording_path(ids[2]))
    rot(store.runs.table_path("transient"), offset=20)
    capsys.readouterr()
    assert main(["verify", "t-tr", "--results", str(res)]) == 3
    lines = capsys.readouterr().out.splitlines()
    assert sorted(lines) == sorted(
        [
            f"damaged: {store.runs.recording_path(ids[2])} (checksum mismatch)",
            f"damaged: {store.recording_path(ids[2])} (checksum mismatch)",
            f"damaged: {store.runs.table_path('transient')} (checksum mismatch)",
        ]
    )
    assert store.runs.recording_path(ids[2]).exists()  # nothing moved without --repair
    assert main(["verify", "--results", str(res), "--repair"]) == 3
    assert not store.runs.recording_path(ids[2]).exists() and not store.recording_path(ids[2]).exists()
    assert main(["verify", "--results", str(res)]) == 0
    # the next run computes what was moved aside, and the study is whole again
    assert pipeline.run(str(store.study_toml_path), results=str(res), progress=False).exit_code == 0
    assert run_ids(store) == ids and store.runs.table_path("transient").exists()
    assert main(["verify", "--results", str(res)]) == 0


def test_verify_checks_the_study_tables(res, capsys):
    store = store_of(res)
    rot(store.table_path("events"), offset=20)
    assert main(["verify", "--results", str(res)]) == 3
    assert capsys.readouterr().out.strip() == f"damaged: {store.table_path('events')} (checksum mismatch)"


CLIENT = r"""
import json, sys, rerun as rr
url, name, secret, tabledir = sys.argv[1:]
c = rr.catalog.CatalogClient(url)
out = {}
def attempt(key, f):
    try:
        out[key] = "ok: " + repr(f())[:300]
    except Exception as e:
        out[key] = "refused: " + str(e)[:300]
attempt("create_dataset", lambda: c.create_dataset("p"))
attempt("register", lambda: c.get_dataset(name).register("file://" + secret))
import pyarrow as pa
attempt("create_table", lambda: c.create_table("t", pa.schema([("a", pa.int64())]), url="file://" + tabledir))
attempt("set_name", lambda: c.get_dataset(name).set_name("renamed"))
attempt("unregister", lambda: c.get_dataset(name).unregister(segments_to_drop=c.get_dataset(name).segment_ids()[:1],
                                                          layers_to_drop=[]))
attempt("delete", lambda: c.get_dataset(name).delete())
attempt("rows", lambda: c.get_dataset(name).reader(index="time").count())
attempt("datasets", lambda: c.dataset_names())
attempt("segments", lambda: sorted(c.get_dataset(name).segment_ids()))
print(json.dumps(out))
"""


@pytest.mark.cluster
def test_serve_refuses_writes_from_another_process(res, tmp_path):
    """Another local process calls the catalog's write methods on the served study: each is
    refused, the dataset and the file system stay as they were, reading still works."""
    secret = tmp_path / "secret.txt"
    secret.write_text("RRF2-not-a-recording: private\n")
    tabledir = tmp_path / "made-by-a-stranger"
    env = {**os.environ, "CI": "1", "PYTHONUNBUFFERED": "1"}
    srv = subprocess.Popen(
        [sys.executable, "-m", "pipeline", "serve", "t-tr", "--results", str(res)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        first = srv.stdout.readline()
        assert "(read-only)" in first, first + (srv.stderr.read() if srv.poll() is not None else "")
        url = re.search(r"rerun\+http://127\.0\.0\.1:\d+", first).group(0)
        out = subprocess.run(
            [sys.executable, "-c", CLIENT, url, "t-tr", str(secret), str(tabledir)],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        import json

        got = json.loads(out.stdout.splitlines()[-1]) if out.stdout.strip() else out.stderr
    finally:
        os.killpg(srv.pid, 15)
        srv.wait(timeout=30)
    for k in ("create_dataset", "register", "create_table", "set_name", "unregister", "delete"):
        assert got[k].startswith("refused:") and "injected error" in got[k], (k, got[k])
        assert "private" not in got[k]
    assert got["datasets"] == "ok: " + repr(["t-tr"])
    assert got["segments"] == "ok: " + repr(sorted(run_ids(store_of(res))))
    assert not tabledir.exists()
    assert got["rows"].startswith("ok: ") and int(got["rows"][4:]) > 100, got["rows"]  # reading still works


@pytest.mark.cluster
def test_serve_refuses_to_start_when_writes_cannot_be_refused(res, monkeypatch, capsys):
    """A rerun-sdk whose error hook does nothing: serve does not serve (exit 3, one line)."""
    import rerun as rr

    monkeypatch.setattr(rr.server.Server, "_inject_error", lambda self, method: None)
    assert main(["serve", "t-tr", "--results", str(res)]) == 3
    out = capsys.readouterr()
    assert "serving" not in out.out
    err = out.err.strip().splitlines()
    assert len(err) == 1 and "cannot be made to refuse writes" in err[0] and "--allow-local-writes" in err[0]


def test_every_catalog_method_is_classified():
    """A rerun-sdk with a method serving.py does not know (a new write call would stay open)."""
    import mmap

    import rerun_bindings

    from pipeline.report.serving import READ_METHODS, WRITE_METHODS

    so = next(Path(rerun_bindings.__file__).parent.glob("rerun_bindings*.so"))
    with open(so, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
        found = {x.decode() for x in re.findall(rb"rerun\.cloud\.v1alpha1\.([A-Z][A-Za-z]*)Request", m)}
    found -= {"Http", "Multipart"}  # not methods: HttpRequest, MultipartRequest messages
    assert len(found) > 30 and found == set(READ_METHODS) | set(WRITE_METHODS), found ^ (
        set(READ_METHODS) | set(WRITE_METHODS)
    )
    assert not set(READ_METHODS) & set(WRITE_METHODS)
