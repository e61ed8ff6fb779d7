"""Study files: validation errors, expansion, run keys.  No Dask here."""

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from pipeline import study as S
from pipeline.cli import main


def cea_point_id(friction: str, model: dict[str, float]) -> str:
    """run_id of one CEA point from its parameters (the scalar form of `cea_run_ids`)."""
    return str(S.cea_run_ids(friction, {k: np.array([v]) for k, v in model.items()})[0])


GOOD = """
[study]
name = "t"
analyses = ["cea", "transient"]
[model]
preset = "paper-fig8"
friction = "stribeck"
mu_s = 0.6
[sweep]
mode = "grid"
k2 = [5e7, 1e8]
v0 = { start = 1.0, stop = 3.0, num = 3 }
[transient]
t_end = 0.01
initial = { x2 = 1e-6 }
"""

BAD = [
    # (replace this, with that) -> key the message must name, and a phrase of what is allowed
    ('name = "t"', 'name = "../x"', "study.name", "plain name"),
    ('analyses = ["cea", "transient"]', 'analyses = ["cea", "fft"]', "study.analyses", "'transient'"),
    ('analyses = ["cea", "transient"]', "analyses = []", "study.analyses", "non-empty"),
    ('preset = "paper-fig8"', 'preset = "paper-fig99"', "model.preset", "paper-cea"),
    ('friction = "stribeck"', 'friction = "viscous"', "model.friction", "'coulomb'"),
    ("mu_s = 0.6", "mu_z = 0.6", "model.mu_z", "unknown model parameter"),
    ("mu_s = 0.6", "mu = 0.4", "model.mu", "friction = 'coulomb'"),
    ("mu_s = 0.6", "mu_s = 0.2", "model.mu_s", ">= mu_k"),
    ("mu_s = 0.6", 'k1 = "stiff"', "model.k1", "a number"),
    ("mu_s = 0.6", "k1 = -1e7", "model.k1", "> 0"),
    ('mode = "grid"', 'mode = "random"', "sweep.mode", "'zip'"),
    ('mode = "grid"', 'mode = "zip"', "sweep", "equal lengths"),
    ("k2 = [5e7, 1e8]", "k2 = []", "sweep.k2", "empty sweep"),
    ("k2 = [5e7, 1e8]", "k2 = [5e7, -1e8]", "sweep.k2", "> 0"),
    ("k2 = [5e7, 1e8]", "kk = [5e7, 1e8]", "sweep.kk", "not sweepable"),
    ("num = 3 }", "num = 0 }", "sweep.v0.num", "integer in 1..2e+07"),
    ("num = 3 }", "num = 3, scale = 'cubic' }", "sweep.v0.scale", "'log'"),
    ("t_end = 0.01", "t_end = 0.0", "transient.t_end", "> 0"),
    ("t_end = 0.01", "t_end = 0.01\nregularization = 'smooth'", "transient.regularization", "'switch'"),
    ("t_end = 0.01", "t_end = 0.01\nrtol = '1e-8'", "transient.rtol", "[1e-16, 1)"),
    ("t_end = 0.01", "t_end = 0.01\nsolver = 'rk4'", "transient.solver", "unknown key"),
    ("initial = { x2 = 1e-6 }", "initial = { x5 = 1e-6 }", "transient.initial.x5", "a state: one of x1"),
    ("[transient]", "[transients]", "transients", "unknown section"),
    ('name = "t"', 'name = "t"\nnmae = "u"', "study.nmae", "unknown key"),
    ('name = "t"', 'name = "t', "", "not valid TOML"),
    (
        "initial = { x2 = 1e-6 }",
        'initial = { x2 = 1e-6 }\n[output]\nrecordings = "some"',
        "output.recordings",
        '"all" / "none" / "failed" / "notable" (or true / false',
    ),
    ("initial = { x2 = 1e-6 }", "initial = { x2 = 1e-6 }\n[output]\nrecordings = 1", "output.recordings", '"notable"'),
    (
        "initial = { x2 = 1e-6 }",
        "initial = { x2 = 1e-6 }\n[output]\nmax_recordings = -1",
        "output.max_recordings",
        "an integer >= 0",
    ),
    (
        "initial = { x2 = 1e-6 }",
        "initial = { x2 = 1e-6 }\n[output]\nmax_recordings = 2.5",
        "output.max_recordings",
        "an integer >= 0",
    ),
    (
        "initial = { x2 = 1e-6 }",
        "initial = { x2 = 1e-6 }\n[output]\nrecording = true",
        "output.recording",
        "allowed: recordings, max_recordings",
    ),
    # the friction law at every combination the grid runs: the first that fails is named
    (
        "k2 = [5e7, 1e8]",
        "mu_s = [0.6, 0.3, 0.2]\nmu_k = [0.25, 0.35]",
        "sweep.mu_s",
        "0.3 is not allowed: must be >= mu_k (0.35) (at mu_s = 0.3, mu_k = 0.35)",
    ),
]


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_good_study_expands():
    st = S.validate(__import__("tomllib").loads(GOOD), "g.toml")
    runs = S.transient_runs(st)
    assert len(runs) == 6
    assert [r.model["k2"] for r in runs] == [5e7, 5e7, 5e7, 1e8, 1e8, 1e8]
    assert [r.model["v0"] for r in runs] == [1.0, 2.0, 3.0] * 2
    assert all(r.spec.initial == {"x2": 1e-6} for r in runs)
    assert runs[0].model["mu_s"] == 0.6 and "mu" not in runs[0].model
    cp = S.cea_plan(st)
    assert cp.n == 6 and cp.axis == "v0" and cp.line_length == 3
    # lines run along the onset axis
    np.testing.assert_array_equal(cp.columns["v0"], [1, 2, 3, 1, 2, 3])
    np.testing.assert_array_equal(cp.line, [0, 0, 0, 1, 1, 1])


@pytest.mark.parametrize("old,new,key,allowed", BAD)
def test_malformed_study_gives_one_line_error_and_exit_2(tmp_path, capsys, old, new, key, allowed):
    assert old in GOOD
    p = write(tmp_path, GOOD.replace(old, new, 1))
    res = tmp_path / "results"
    code = main(["run", str(p), "--results", str(res)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"error: {p}: {key}" if key else f"error: {p}: "), err
    assert allowed in err, err
    assert not res.exists()  # nothing written


def test_missing_file_and_bad_set(tmp_path, capsys):
    assert main(["validate", str(tmp_path / "nope.toml")]) == 2
    assert "no such study file" in capsys.readouterr().err
    p = write(tmp_path, GOOD)
    assert main(["validate", str(p), "--set", "model.k1=-5"]) == 2
    assert "model.k1" in capsys.readouterr().err
    assert main(["validate", str(p), "--set", "nonsense"]) == 2
    assert "--set" in capsys.readouterr().err


def test_set_overrides_a_value(tmp_path):
    p = write(tmp_path, GOOD)
    st = S.load_study(p, ["model.mu_s=0.7", "transient.regularization=switch", "sweep.k2=[6e7]"])
    assert st.model["mu_s"] == 0.7 and st.transient["regularization"] == "switch" and st.sweep["k2"] == [6e7]


def test_run_ids_are_stable_and_shared_between_studies(tmp_path):
    a = S.load_study(write(tmp_path, GOOD, "a.toml"))
    other = GOOD.replace('name = "t"', 'name = "other"').replace("k2 = [5e7, 1e8]", "k2 = [1e8]")
    b = S.load_study(write(tmp_path, other, "b.toml"))
    ra = {r.run_id: r for r in S.transient_runs(a)}
    rb = {r.run_id: r for r in S.transient_runs(b)}
    assert set(rb) < set(ra)  # the same parameter points have the same keys in another study
    # the key changes when anything that changes the result changes
    c = S.load_study(write(tmp_path, GOOD, "c.toml"), ["transient.epsilon=2e4"])
    assert not set(r.run_id for r in S.transient_runs(c)) & set(ra)
    # deterministic across processes
    code = (
        f"from pipeline import study as S; st = S.load_study({str(tmp_path / 'a.toml')!r}); "
        "print(','.join(r.run_id for r in S.transient_runs(st)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out.split(",") == [r.run_id for r in S.transient_runs(a)]


def test_cea_run_ids_depend_on_the_parameters_only():
    st = S.validate(__import__("tomllib").loads(GOOD), "g.toml")
    cp = S.cea_plan(st)
    assert len(set(cp.run_id)) == cp.n  # every point its own key
    for i in range(cp.n):  # the batch key equals the key of the point computed on its own
        assert cp.run_id[i] == cea_point_id("stribeck", {k: float(v[i]) for k, v in cp.columns.items()})
    # the same point from another study with another sweep has the same key
    other = S.validate(__import__("tomllib").loads(GOOD.replace("k2 = [5e7, 1e8]", "k2 = [1e8]")), "o.toml")
    assert set(S.cea_plan(other).run_id) < set(cp.run_id)
    # -0.0 and 0.0 are one value; friction law and model version are part of the key
    m = {k: float(v[0]) for k, v in cp.columns.items()}
    assert cea_point_id("stribeck", {**m, "c1": -0.0}) == cea_point_id("stribeck", {**m, "c1": 0.0})
    assert cea_point_id("stribeck", m) != cea_point_id("stribeck", {**m, "c1": 1e-300})


def test_cea_run_ids_are_the_documented_hash_and_held_as_numpy_strings():
    """Each id is the first 16 hex digits of sha256(head + the point's float64 bytes in sorted
    key order, -0.0 as 0.0), computed here one point at a time over more points than one
    hashing block; the plan holds them as numpy strings (one buffer), not Python objects."""
    import hashlib
    import json
    import struct

    import squeal

    n = 65536 + 3  # more than one block of schema._ID_BLOCK points
    rng = np.random.default_rng(3)
    cols = {"mu": rng.uniform(0, 1, n), "e": rng.normal(size=n), "k2": np.broadcast_to(np.float64(5e7), (n,))}
    cols["c1"] = np.where(rng.random(n) < 0.5, -0.0, 0.0)
    keys = sorted(cols)
    head = json.dumps(
        {"analysis": "cea", "friction": "coulomb", "keys": keys, "v": squeal.MODEL_VERSION}, sort_keys=True
    )
    want = [
        hashlib.sha256(head.encode() + b"".join(struct.pack("<d", float(cols[k][i]) + 0.0) for k in keys)).hexdigest()[
            :16
        ]
        for i in range(n)
    ]
    ids = S.cea_run_ids("coulomb", cols)
    assert list(ids) == want
    assert len(set(want)) == n  # distinct points, distinct ids
    assert ids.dtype != object and isinstance(ids[0], str)


def test_resolved_study_round_trips(tmp_path):
    st = S.load_study(write(tmp_path, GOOD))
    p = write(tmp_path, st.resolved_toml(), "resolved.toml")
    st2 = S.load_study(p)
    assert [r.run_id for r in S.transient_runs(st2)] == [r.run_id for r in S.transient_runs(st)]
    assert list(S.cea_plan(st2).run_id) == list(S.cea_plan(st).run_id)


def test_range_values_are_the_typed_ones():
    assert S.schema._expand_values("f", "mu", {"start": 0.0, "stop": 0.8, "num": 161})[35] == 0.175
    assert S.schema._expand_values("f", "k", {"start": 1e6, "stop": 1e9, "num": 4, "scale": "log"}) == [
        1e6,
        1e7,
        1e8,
        1e9,
    ]


def test_every_shipped_study_validates():
    files = sorted(Path(__file__).resolve().parent.parent.joinpath("studies").rglob("*.toml"))
    assert files
    names = [S.load_study(f).name for f in files]
    assert len(set(names)) == len(names)


@pytest.mark.parametrize(
    "value,policy",
    [
        ("true", "all"),
        ("false", "none"),
        ('"all"', "all"),
        ('"none"', "none"),
        ('"failed"', "failed"),
        ('"notable"', "notable"),
    ],
)
def test_recordings_policy_and_its_old_spellings(value, policy):
    st = S.validate(__import__("tomllib").loads(GOOD + f"[output]\nrecordings = {value}\n"), "g.toml")
    assert st.output == {"recordings": policy, "max_recordings": None}
    # the resolved study says the policy, and reads back as itself
    again = S.validate(__import__("tomllib").loads(st.resolved_toml()), "r.toml")
    assert again.output == st.output


def test_which_runs_a_policy_records():
    from pipeline.compute.tasks import wants_recording

    quiet = {"status": "ok", "n_separations": 0, "cea_max_real": -3.0, "cea_frequency_hz": 1400.0, "motion": "periodic"}
    cases = {
        "quiet": quiet,
        "failed": {**quiet, "status": "max_steps"},
        "separated": {**quiet, "n_separations": 2},
        "unstable": {**quiet, "cea_max_real": 5.0},
        "chaotic": {**quiet, "motion": "chaotic"},
        # a real part in the eigensolver's noise is not an instability (the CEA's own rule)
        "marginal": {**quiet, "cea_max_real": 1e-9},
    }
    got = {p: sorted(k for k, row in cases.items() if wants_recording(p, row)) for p in S.RECORDING_POLICIES}
    assert got == {
        "all": sorted(cases),
        "none": [],
        "failed": ["failed"],
        "notable": ["chaotic", "failed", "separated", "unstable"],
    }


HEAVY = ("numba", "scipy", "dask", "distributed", "pandas", "pyarrow", "rerun", "matplotlib")


@pytest.mark.parametrize(
    "args, status",
    [
        (["validate", "studies/demo.toml"], 0),  # a transient study: its check linearises the model
        (["validate", "studies/paper/beyond-onset-curve-kr-mu.toml"], 0),  # an [onset_curve] section
        (["validate", "BAD"], 2),  # an unknown key: the error path
        (["validate", "MISSING.toml"], 2),  # no such file
        (["run", "--no-such-option", "studies/demo.toml"], 2),  # a bad option
    ],
)
def test_checking_a_study_loads_no_heavy_package(tmp_path, args, status):
    """`pipeline validate` and the error paths start without numba, scipy, Dask, pandas,
    pyarrow, Rerun or matplotlib (each costs a tenth of a second to seconds to import): what
    they load is read from sys.modules in a fresh interpreter, after the command ran."""
    root = Path(__file__).resolve().parent.parent
    bad = tmp_path / "bad.toml"
    bad.write_text(
        (root / "studies" / "paper" / "fig04-coulomb-mu.toml").read_text().replace("[model]", "[model]\nmuu = 0.3")
    )
    args = [str(bad) if a == "BAD" else str(tmp_path / a) if a == "MISSING.toml" else a for a in args]
    code = (
        "import sys\nfrom pipeline.cli import main\n"
        f"try:\n    rc = main({args!r})\nexcept SystemExit as e:\n    rc = e.code\n"
        f"print(rc, [m for m in {HEAVY!r} if m in sys.modules])"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root)
    rc, loaded = r.stdout.strip().splitlines()[-1].split(" ", 1)
    assert rc == str(status), r.stderr
    assert loaded == "[]", f"pipeline {' '.join(args)} imported {loaded}"


def _results_root(tmp_path: Path, root: Path) -> Path:
    """A results root holding the folder of a sampled study (Saltelli's design: drawing its
    samples needs scipy.stats.qmc) as `pipeline run` leaves it for the reading commands: the
    study as run and its manifest with one invocation."""
    import json

    src = root / "studies" / "paper" / "beyond-robustness-cea-sobol.toml"
    folder = tmp_path / "results" / "beyond-robustness-cea-sobol"
    folder.mkdir(parents=True)
    (folder / "study.toml").write_text(src.read_text())
    entry = {"started": "2026-01-01T00:00:00+00:00", "finished": "2026-01-01T00:01:00+00:00", "state": "finished"}
    entry |= {
        "done": 1,
        "cached": 0,
        "failed": 0,
        "failed_cached": 0,
        "study_hash": "0" * 16,
        "command": "pipeline run",
    }
    runs = {"total": 1, "done": 1, "skipped": 0, "failed": 0, "failed_cached": 0}
    man = {"study": folder.name, "source": str(src), **entry, "runs": runs, "history": [entry]}
    (folder / "manifest.json").write_text(json.dumps(man))
    return folder.parent


@pytest.mark.parametrize(
    "args, status, says",
    [
        # every study file of studies/ checked (sampled ones among them), every folder's state
        (["list"], 0, "beyond-robustness-cea-sobol  finished 2026-01-01T00:01:00+00:00: 1 done"),
        (["history", "beyond-robustness-cea-sobol"], 0, "study beyond-robustness-cea-sobol: 1 invocation(s)"),
        (["show", "no-such-study"], 2, "no results of that name"),  # the search by name in studies/
        (["history", "no-such-study"], 2, "no results of that name"),
    ],
)
def test_reading_the_results_root_loads_no_heavy_package(tmp_path, args, status, says):
    """`pipeline list`, `pipeline history` and a `pipeline show` of a study that does not
    exist read study files and manifests only: they start without the packages of the
    tables, the samples and the compute (the same check as for validate)."""
    root = Path(__file__).resolve().parent.parent
    args = [*args, "--results", str(_results_root(tmp_path, root))]
    code = (
        "import contextlib, io, sys\nfrom pipeline.cli import main\nout = io.StringIO()\n"
        f"with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):\n    rc = main({args!r})\n"
        f"print(repr(out.getvalue()))\nprint(rc, [m for m in {HEAVY!r} if m in sys.modules])"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root)
    *printed, last = r.stdout.strip().splitlines()
    rc, loaded = last.split(" ", 1)
    assert rc == str(status), r.stderr + r.stdout
    assert says in ast.literal_eval(printed[-1]), printed
    assert loaded == "[]", f"pipeline {' '.join(args)} imported {loaded}"
