"""Study files: read, validate, expand into runs.  Pure and deterministic: no Dask, no files
written; the only I/O is reading the study file itself."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import stat
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import squeal
from squeal import NAMES, PRESETS, STATE_NAMES, ParameterError
from squeal.transient.options import checked_value

from ..analyses import NAMES as ANALYSES  # noqa: E402 (the names only: the registry loads on use)
from ..errors import MAX_MESSAGE, StudyError  # noqa: F401 (StudyError: part of this module's API)
from . import sampling

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")

# [transient]: the fields of squeal.TransientSpec (keys, types, defaults, allowed values)
SPEC_FIELDS = squeal.spec_fields()
_NUM = (int, float)
# limits checked before anything is expanded or allocated
MAX_CEA_POINTS = 20_000_000
MAX_TRANSIENT_RUNS = 1_000_000
# a study file is a few kB of TOML: a larger one (or a longer explicit list of values, where a
# range would do) is refused before it is parsed or converted
MAX_STUDY_BYTES = 4 << 20
MAX_LIST_VALUES = 100_000
CEA_KEYS: dict[str, tuple] = {
    "onsets": (bool, True, lambda v: True, "true or false"),
    "onset_axis": (str, None, lambda v: True, "a key of [sweep]"),
    "chunk_points": (int, 20_000, lambda v: v > 0, "an integer > 0 (at most; fewer with onsets)"),
}
# which transient runs get a recording: every one, none, the failed ones, or the notable ones
# (separated, linearly unstable, chaotic or failed); true and false mean "all" and "none"
RECORDING_POLICIES = ("all", "none", "failed", "notable")
OUTPUT_KEYS: dict[str, tuple] = {
    "recordings": (
        (bool, str),
        "all",
        lambda v: isinstance(v, bool) or v in RECORDING_POLICIES,
        " / ".join(f'"{p}"' for p in RECORDING_POLICIES) + " (or true / false: all / none)",
    ),
    "max_recordings": (int, None, lambda v: v >= 0, "an integer >= 0 (at most this many recordings per study)"),
}
# saltelli: the Saltelli design for Sobol' indices, n (d + 2) samples a point (A, B and the d
# mixed matrices, from one scrambled Sobol' sequence of 2 d dimensions)
SAMPLE_METHODS = sampling.METHODS + ("saltelli",)
# [sample]: besides these, a distribution for any model parameter and, under `initial`, any state
SAMPLE_KEYS: dict[str, tuple] = {
    "n": (
        int,
        None,
        lambda v: 1 <= v <= MAX_TRANSIENT_RUNS,
        f"an integer in 1..{MAX_TRANSIENT_RUNS:.0e} (samples per sweep point)",
    ),
    "seed": (int, 0, lambda v: 0 <= v < 2**63, "an integer in 0..2^63-1"),
    "method": (str, "random", lambda v: v in SAMPLE_METHODS, " | ".join(repr(m) for m in SAMPLE_METHODS)),
}
DIST_HINT = "a distribution: { uniform = [lo, hi] }, { normal = [mean, sd] } or { lognormal = [median, sigma_log] }"


SECTIONS = (
    "study",
    "model",
    "sweep",
    "cea",
    "transient",
    "output",
    *[a for a in ANALYSES if a not in ("cea", "transient")],
    "sample",
)


# ---------------------------------------------------------------------------------------
# The resolved study
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Study:
    name: str
    description: str
    analyses: tuple[str, ...]
    preset: str
    friction: str
    model: dict[str, float]  # every model parameter and the law's coefficients, resolved
    sweep_mode: str
    sweep: dict[str, list]  # key -> values (floats or strings)
    transient: dict[str, Any]  # every [transient] setting, resolved; initial offsets under "initial"
    # (the base TransientSpec of the study's runs, as a dict)
    cea: dict[str, Any]
    output: dict[str, Any]
    source: str
    # the resolved sections of the one-task-a-study analyses it has (pipeline.analyses), by name:
    # study.onset_curve, study.orbits read them (None for an analysis the study does not have)
    settings: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    # [sample], resolved: n, seed, method and dists (key -> sampling.Distribution; keys are
    # model parameters or initial.<state>); None for a study without sampling
    sample: dict[str, Any] | None = None
    # the --set overrides applied to the file, as KEY=VALUE (TOML values): with `source`, what
    # runs the study again (they are in the resolved values above too)
    overrides: tuple[str, ...] = dataclasses.field(default=(), compare=False)
    # the keys --unset removed from the file before the overrides (its default applies)
    unset: tuple[str, ...] = dataclasses.field(default=(), compare=False)

    def __getattr__(self, name: str):
        from ..analyses import NAMES as _ANALYSES

        if name in _ANALYSES:
            return self.__dict__.get("settings", {}).get(name)
        raise AttributeError(name)

    @property
    def n_samples(self) -> int:
        """Samples (runs) per sweep point: n, or n (d + 2) for the Saltelli design."""
        if not self.sample:
            return 1
        n = self.sample["n"]
        return n * (len(self.sample["dists"]) + 2) if self.sample["method"] == "saltelli" else n

    def resolved_toml(self) -> str:
        """The study as run (presets expanded, --set applied, defaults filled) in TOML."""
        doc = {
            "study": {"name": self.name, "description": self.description, "analyses": list(self.analyses)},
            "model": {"preset": self.preset, "friction": self.friction, **self.model},
            "sweep": {"mode": self.sweep_mode, **self.sweep},
            "cea": {k: v for k, v in self.cea.items() if v is not None},
            "transient": self.transient,
            "output": {k: v for k, v in self.output.items() if v is not None},
        }
        doc.update(self.settings)
        if self.sample:
            sm = self.sample
            doc["sample"] = {
                "n": sm["n"],
                "seed": sm["seed"],
                "method": sm["method"],
                **{k: d.as_dict() for k, d in sm["dists"].items() if not k.startswith("initial.")},
            }
            init = {k.split(".", 1)[1]: d.as_dict() for k, d in sm["dists"].items() if k.startswith("initial.")}
            if init:
                doc["sample"]["initial"] = init
        return dumps_toml(doc)


def _typecheck(src, key, value, typ, check, allowed):
    if typ is bool:
        ok = isinstance(value, bool)
    elif typ is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif typ == _NUM:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    else:
        ok = isinstance(value, typ)
    if not ok:
        raise StudyError(src, key, f"got {value!r}, expected {allowed}")
    if typ == _NUM and not np.isfinite(value):
        raise StudyError(src, key, f"got {value!r}, expected {allowed}")
    if not check(value):
        raise StudyError(src, key, f"got {value!r}, expected {allowed}")
    return float(value) if typ == _NUM else value


def _section(src, doc, name, allowed_keys=None):
    sec = doc.get(name, {})
    if not isinstance(sec, dict):
        raise StudyError(src, name, "must be a table ([" + name + "])")
    if allowed_keys is not None:
        for k in sec:
            if k not in allowed_keys:
                raise StudyError(src, f"{name}.{k}", "unknown key; allowed: " + ", ".join(allowed_keys))
    return sec


def model_keys(friction: str) -> tuple[str, ...]:
    return NAMES + squeal.law_fields(friction)


def sweepable_keys(friction: str) -> tuple[str, ...]:
    return (
        model_keys(friction)
        + tuple(k for k, f in SPEC_FIELDS.items() if f.metadata["sweepable"])
        + tuple(f"initial.{s}" for s in STATE_NAMES)
    )


def _count_values(src, key, spec) -> int:
    """How many values a sweep axis has, from its list's length or its range's num (nothing
    expanded): the study's size is checked from these before any axis is."""
    if isinstance(spec, list):
        if not spec:
            raise StudyError(src, key, "empty sweep: give at least one value")
        if len(spec) > MAX_LIST_VALUES:
            raise StudyError(
                src,
                key,
                f"a list of {len(spec)} values; at most {MAX_LIST_VALUES} "
                "(for more, a range {start, stop, num[, scale]})",
            )
        return len(spec)
    if isinstance(spec, dict):
        extra = set(spec) - {"start", "stop", "num", "scale"}
        if extra:
            raise StudyError(src, f"{key}.{sorted(extra)[0]}", "unknown key; a range has start, stop, num, scale")
        if "num" not in spec:
            raise StudyError(src, key, "a range needs start, stop and num (missing num)")
        num = spec["num"]
        if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= MAX_CEA_POINTS:
            raise StudyError(src, f"{key}.num", f"got {num!r}, expected an integer in 1..{MAX_CEA_POINTS:.0e}")
        return num
    raise StudyError(src, key, f"got {spec!r}, expected a list of values or a range {{start, stop, num[, scale]}}")


def _check_size(src, mode, counts: dict[str, int], analyses) -> None:
    """The study's sweep points against the limits, from the axes' counts."""
    if mode == "zip" and len(set(counts.values())) > 1:
        lens = ", ".join(f"{k}: {n}" for k, n in counts.items())
        raise StudyError(src, "sweep", f"zip sweeps need equal lengths ({lens})")
    pts = (next(iter(counts.values())) if mode == "zip" else math.prod(counts.values())) if counts else 1
    if "cea" in analyses and pts > MAX_CEA_POINTS:
        raise StudyError(src, "sweep", f"{pts:.4g} points; at most {MAX_CEA_POINTS:.0e} per study")
    if "transient" in analyses and pts > MAX_TRANSIENT_RUNS:
        raise StudyError(src, "sweep", f"{pts:.4g} transient runs; at most {MAX_TRANSIENT_RUNS:.0e} per study")


def _expand_values(src, key, spec) -> list:
    """The values of a sweep axis (its count checked by _count_values)."""
    if isinstance(spec, list):
        return list(spec)
    if isinstance(spec, dict):
        try:
            start, stop, num = spec["start"], spec["stop"], spec["num"]
        except KeyError as e:
            raise StudyError(src, key, f"a range needs start, stop and num (missing {e.args[0]})") from None
        for k, v in (("start", start), ("stop", stop)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise StudyError(src, f"{key}.{k}", f"got {v!r}, expected a finite number")
        scale = spec.get("scale", "linear")
        # 12 significant digits: a range gives the same values (and run_ids) as the list
        # a person would type, e.g. 0.175 rather than 0.17500000000000002
        if scale == "linear":
            return [float(f"{v:.12g}") for v in np.linspace(start, stop, num)]
        if scale == "log":
            if start <= 0 or stop <= 0:
                raise StudyError(src, key, "a log range needs start > 0 and stop > 0")
            return [float(f"{v:.12g}") for v in np.geomspace(start, stop, num)]
        raise StudyError(src, f"{key}.scale", f"got {scale!r}, expected 'linear' or 'log'")


def parse_override(src: str, text: str) -> tuple[list[str], Any]:
    """`section.key=value` of --set, the value read as TOML (a bare word is a string)."""
    if "=" not in text:
        raise StudyError(src, "--set", f"{text!r}: expected section.key=value, e.g. model.mu=0.3")
    key, val = text.split("=", 1)
    parts = [p.strip() for p in key.strip().split(".")]
    if len(parts) < 2 or not all(parts):
        raise StudyError(src, "--set", f"{key!r}: expected section.key, e.g. model.mu or transient.t_end")
    try:
        value = tomllib.loads(f"v = {val.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = val.strip()
    except RecursionError:
        raise StudyError(src, "--set", f"{key.strip()}: arrays or tables nested too deeply") from None
    return parts, value


def read_study_text(path: Path) -> str:
    """The text of a study file: a regular file (a FIFO or a device is refused without
    reading it) of at most MAX_STUDY_BYTES, UTF-8."""
    src = str(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise StudyError(src, "", "no such study file") from None
    except OSError as e:
        raise StudyError(src, "", f"cannot read: {e.strerror}") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise StudyError(src, "", "not a regular file; a study file is a TOML file")
    with os.fdopen(fd, "rb") as f:
        try:
            data = f.read(MAX_STUDY_BYTES + 1)
        except OSError as e:
            raise StudyError(src, "", f"cannot read: {e.strerror}") from None
    if len(data) > MAX_STUDY_BYTES:
        raise StudyError(
            src,
            "",
            f"larger than {MAX_STUDY_BYTES >> 20} MB; a study file is a few kB of TOML "
            "(sweep a range {start, stop, num} rather than listing values)",
        )
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise StudyError(src, "", f"not UTF-8 text (byte {e.start}); a study file is TOML, which is UTF-8") from None


def parse_toml(src: str, text: str) -> dict:
    """tomllib.loads, its errors (and a nesting too deep for it) as StudyError."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise StudyError(src, "", f"not valid TOML: {e}") from None
    except RecursionError:
        raise StudyError(src, "", "not valid TOML: arrays or tables nested too deeply") from None


def load_study(
    path: str | Path,
    set: Mapping[str, Any] | Sequence[str] = (),
    unset: Sequence[str] = (),
    *,
    check_samples: bool = True,
) -> Study:
    """The study of a file, validated: every key checked, every default resolved.  `set`
    overrides values, as a mapping {"model.mu": 0.3} or as KEY=VALUE strings (TOML values,
    what `--set` takes; a bare word is a string); `unset` removes keys of the file first
    (["sweep.mu"]: its default, or the preset's value, applies); a bad one is a StudyError
    naming the key.  `check_samples=False` checks a sampled study's [sample] section and
    sizes but draws no samples (scipy's designs cost ~0.4 s to load): the sampled values are
    then not checked against the model's rules (`pipeline list` and the search by name)."""
    overrides = [f"{k}={_toml_value(v)}" for k, v in set.items()] if isinstance(set, Mapping) else list(set)
    path = Path(path)
    src = str(path)
    doc = parse_toml(src, read_study_text(path))
    for key in unset:
        _unset(src, doc, key)
    for o in overrides:
        parts, value = parse_override(src, o)
        d = doc
        for p in parts[:-1]:
            d = d.setdefault(p, {})
            if not isinstance(d, dict):
                raise StudyError(src, "--set", f"{'.'.join(parts)}: {p} is not a table")
        d[parts[-1]] = value
    study = validate(doc, src, check_samples=check_samples)
    return dataclasses.replace(study, overrides=tuple(overrides), unset=tuple(unset))


def _unset(src: str, doc: dict, key: str) -> None:
    """Remove `section.key` (or a whole section) from a parsed study file."""
    parts = [p.strip() for p in key.split(".")]
    d = doc
    for p in parts[:-1]:
        d = d.get(p) if isinstance(d, dict) else None
    if not all(parts) or not isinstance(d, dict) or parts[-1] not in d:
        raise StudyError(src, "--unset", f"{key!r}: no such key in the file (expected section.key, e.g. sweep.mu)")
    del d[parts[-1]]


def validate(doc: dict, src: str = "<study>", check_samples: bool = True) -> Study:
    """The resolved study of a parsed study file, or StudyError naming the key (without
    `check_samples`, the sampled values are not drawn: see load_study)."""
    for k in doc:
        if k not in SECTIONS:
            raise StudyError(src, k, "unknown section; allowed: " + ", ".join(SECTIONS))
    name, desc, analyses = _study_section(src, doc)
    preset_name, friction, model = _model_section(src, doc)
    mkeys = model_keys(friction)
    transient = _transient_section(src, doc)
    cea = _defaults_section(src, doc, "cea", CEA_KEYS)
    output = _defaults_section(src, doc, "output", OUTPUT_KEYS)
    if isinstance(output["recordings"], bool):
        output["recordings"] = "all" if output["recordings"] else "none"
    mode, sweep = _sweep_section(src, doc, friction, analyses)
    bad = [k for k in sweep if k not in mkeys]
    if bad and "transient" not in analyses:
        raise StudyError(src, f"sweep.{bad[0]}", "a transient setting, but the study has no 'transient' analysis")
    ax = cea["onset_axis"]
    if ax is not None and ax not in sweep:
        raise StudyError(
            src,
            "cea.onset_axis",
            f"got {ax!r}, expected one of the swept keys: " + ", ".join(sweep) if sweep else "there is no sweep",
        )
    if ax is not None and ax not in mkeys:
        raise StudyError(src, "cea.onset_axis", f"got {ax!r}, expected a model parameter")

    from ..analyses import whole_study

    settings = {
        n: r for n, a in whole_study().items() if (r := a.resolve(src, doc, analyses, friction, model)) is not None
    }
    sample = _sample_section(src, doc, analyses, mkeys, sweep, transient) if "sample" in doc else None
    study = Study(
        name,
        desc,
        tuple(analyses),
        preset_name,
        friction,
        model,
        mode,
        sweep,
        transient,
        cea,
        output,
        src,
        settings=settings,
        sample=sample,
    )
    check_values(study, check_samples=check_samples)
    return study


def _study_section(src, doc) -> tuple[str, str, list[str]]:
    st = _section(src, doc, "study", ("name", "description", "analyses"))
    name = st.get("name")
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise StudyError(src, "study.name", f"got {name!r}, expected a plain name (letters, digits, . _ -; no path)")
    desc = st.get("description", "")
    if not isinstance(desc, str):
        raise StudyError(src, "study.description", f"got {desc!r}, expected a string")
    analyses = st.get("analyses", ["cea"])
    if (
        not isinstance(analyses, list)
        or not analyses
        or any(a not in ANALYSES for a in analyses)
        or len(set(analyses)) != len(analyses)
    ):
        raise StudyError(
            src,
            "study.analyses",
            f"got {analyses!r}, expected a non-empty list of distinct " + " / ".join(repr(a) for a in ANALYSES),
        )
    return name, desc, analyses


def _model_section(src, doc) -> tuple[str, str, dict[str, float]]:
    """The preset, the friction law and every model parameter (the preset's, then the file's)."""
    md = dict(_section(src, doc, "model"))
    preset_name = md.pop("preset", None)
    if preset_name not in PRESETS:
        raise StudyError(src, "model.preset", f"got {preset_name!r}, expected one of " + ", ".join(PRESETS))
    friction = md.pop("friction", "coulomb")
    if friction not in squeal.LAWS:
        raise StudyError(
            src, "model.friction", f"got {friction!r}, expected one of " + ", ".join(repr(k) for k in squeal.LAWS)
        )
    pr = PRESETS[preset_name]
    model = {
        **{k: float(v) for k, v in pr["params"].as_dict().items()},
        **{k: float(v) for k, v in pr[friction].items()},
    }
    mkeys = model_keys(friction)
    for k, v in md.items():
        if k not in mkeys:
            hint = ""
            other = [law for law in squeal.LAWS if law != friction and k in squeal.law_fields(law)]
            if other:
                hint = f" ({k} belongs to friction = {other[0]!r})"
            raise StudyError(src, f"model.{k}", "unknown model parameter" + hint + "; allowed: " + ", ".join(mkeys))
        model[k] = _typecheck(src, f"model.{k}", v, _NUM, lambda x: True, "a number (SI units)")
    return preset_name, friction, model


def _transient_section(src, doc) -> dict[str, Any]:
    tr_sec = dict(_section(src, doc, "transient", tuple(SPEC_FIELDS) + ("initial",)))
    init = tr_sec.pop("initial", {})
    if not isinstance(init, dict):
        raise StudyError(src, "transient.initial", f"got {init!r}, expected a table of offsets, e.g. {{ x2 = 1e-6 }}")
    return dataclasses.asdict(_spec(src, "transient", {**tr_sec, "initial": init}))


def _defaults_section(src, doc, name, keys) -> dict[str, Any]:
    sec = _section(src, doc, name, tuple(keys))
    return {
        k: (_typecheck(src, f"{name}.{k}", sec[k], typ, check, allowed) if k in sec else default)
        for k, (typ, default, check, allowed) in keys.items()
    }


def _sweep_section(src, doc, friction, analyses) -> tuple[str, dict[str, list]]:
    """The sweep's mode and key -> values (initial offsets as initial.<state>), each value
    checked; the study's size is checked first, from the axes' counts."""
    sw = dict(_section(src, doc, "sweep"))
    mode = sw.pop("mode", "grid")
    if mode not in ("grid", "zip"):
        raise StudyError(src, "sweep.mode", f"got {mode!r}, expected 'grid' or 'zip'")
    skeys = sweepable_keys(friction)
    axes = {}
    for k, spec in sw.items():
        if k == "initial" and isinstance(spec, dict) and not ({"start", "stop", "num"} & set(spec)):
            axes.update((f"initial.{s}", v) for s, v in spec.items())
        else:
            axes[k] = spec
    for kk in axes:
        if kk not in skeys:
            raise StudyError(src, f"sweep.{kk}", "not sweepable; allowed: " + ", ".join(skeys))
    _check_size(src, mode, {kk: _count_values(src, f"sweep.{kk}", spec) for kk, spec in axes.items()}, analyses)
    sweep = {}
    for kk, spec in axes.items():
        vals = _expand_values(src, f"sweep.{kk}", spec)
        for i, v in enumerate(vals):
            if kk in SPEC_FIELDS:
                try:
                    vals[i] = checked_value(SPEC_FIELDS[kk], v)
                except ParameterError as e:
                    raise StudyError(src, f"sweep.{kk}[{i}]", f"got {v!r}, expected {e.allowed}") from None
            else:
                vals[i] = _typecheck(src, f"sweep.{kk}[{i}]", v, _NUM, lambda x: True, "a number (SI units)")
        sweep[kk] = vals
    return mode, sweep


# a [lo, hi] key of an analysis's section: (type, default (None: required), check, allowed)
_RANGE = (
    list,
    None,
    lambda v: (
        len(v) == 2
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in v)
        and v[0] < v[1]
    ),
    "[lo, hi], two finite numbers with lo < hi",
)


def _keyed_section(src, doc, name, keys, analyses) -> dict[str, Any] | None:
    """An analysis's own section resolved by its key table (None when the study does not
    have that analysis; given without it, an error)."""
    sec = _section(src, doc, name, tuple(keys))
    if name not in analyses:
        if sec:
            raise StudyError(src, name, f"given, but study.analyses has no {name!r}")
        return None
    out = {}
    for k, (typ, default, check, allowed) in keys.items():
        if k not in sec:
            if default is None:
                raise StudyError(src, f"{name}.{k}", f"missing; expected {allowed}")
            out[k] = default
        else:
            out[k] = _typecheck(src, f"{name}.{k}", sec[k], typ, check, allowed)
    return out


def _parameter_range(src, key, friction, model, p, lo, hi, scale="linear") -> list[float]:
    """[lo, hi] of model parameter p, every value of it allowed (the rules are per field, so
    the ends are enough)."""
    mkeys = model_keys(friction)
    if scale == "log" and lo <= 0:
        raise StudyError(src, key, f"got {[lo, hi]!r}, expected lo > 0 on a log scale")
    vals = {n: model[n] for n in mkeys}
    vals[p] = np.array([lo, hi])
    try:
        squeal.Params.of(vals)
        squeal.make_law(friction, **{n: vals[n] for n in squeal.law_fields(friction)})
    except ParameterError as e:
        raise StudyError(src, key, f"{e.value!r} is not allowed for {p}: must be {e.allowed}") from None
    return [float(lo), float(hi)]


def _model_parameter(src, key, friction, value) -> str:
    mkeys = model_keys(friction)
    if value not in mkeys:
        raise StudyError(src, key, f"got {value!r}, expected a model parameter: " + ", ".join(mkeys))
    return value


def _distribution(src, key, spec) -> sampling.Distribution:
    if not isinstance(spec, dict) or len(spec) != 1:
        raise StudyError(src, key, f"got {spec!r}, expected {DIST_HINT}")
    ((kind, vals),) = spec.items()
    if kind not in sampling.KINDS:
        raise StudyError(src, f"{key}.{kind}", "unknown distribution; allowed: " + ", ".join(sampling.KINDS))
    if (
        not isinstance(vals, list)
        or len(vals) != 2
        or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) for v in vals)
    ):
        raise StudyError(src, f"{key}.{kind}", f"got {vals!r}, expected two finite numbers {sampling.KINDS[kind]}")
    try:
        return sampling.Distribution(kind, float(vals[0]), float(vals[1]))
    except ValueError:
        raise StudyError(src, f"{key}.{kind}", f"got {vals!r}, expected {sampling.KINDS[kind]}") from None


def _sample_section(src, doc, analyses, mkeys, sweep, transient) -> dict[str, Any]:
    sec = _section(src, doc, "sample")
    allowed = tuple(SAMPLE_KEYS) + ("initial",) + mkeys
    out, dists = {}, {}
    for k in sec:
        if k not in allowed:
            raise StudyError(
                src,
                f"sample.{k}",
                "unknown key; allowed: n, seed, method, initial or a model parameter: " + ", ".join(mkeys),
            )
    if "n" not in sec:
        raise StudyError(src, "sample.n", "missing: the number of samples per sweep point, e.g. n = 200")
    for k, (typ, default, check, what) in SAMPLE_KEYS.items():
        out[k] = _typecheck(src, f"sample.{k}", sec[k], typ, check, what) if k in sec else default
    init = sec.get("initial", {})
    if not isinstance(init, dict):
        raise StudyError(
            src,
            "sample.initial",
            f"got {init!r}, expected a table of distributions, e.g. {{ x2 = {{ uniform = [0.0, 6e-5] }} }}",
        )
    if init and "transient" not in analyses:
        raise StudyError(
            src,
            "sample.initial",
            "initial offsets are sampled for transients, but the study has no 'transient' analysis",
        )
    for st, spec in init.items():
        if st not in STATE_NAMES:
            raise StudyError(src, f"sample.initial.{st}", "not a state; allowed: " + ", ".join(STATE_NAMES))
        if st in transient["initial"]:
            raise StudyError(
                src, f"sample.initial.{st}", "also set in [transient] initial: fix it or sample it, not both"
            )
        dists[f"initial.{st}"] = _distribution(src, f"sample.initial.{st}", spec)
    for k, spec in sec.items():
        if k in mkeys:
            dists[k] = _distribution(src, f"sample.{k}", spec)
    if not dists:
        raise StudyError(
            src,
            "sample",
            "nothing to sample: give a distribution for a model parameter or "
            "under initial, e.g. k2 = { normal = [2e7, 1e6] }",
        )
    for k in dists:
        if k in sweep:
            raise StudyError(src, f"sample.{k}", f"also swept ([sweep] {k}): a key is swept or sampled, not both")
    out["dists"] = dict(sorted(dists.items()))
    return out


def sample_values(study: Study) -> dict[str, np.ndarray]:
    """The study's n samples of each sampled key (model parameter or initial.<state>), the
    same at every sweep point; rounded to 12 significant digits so that run_ids do not hang
    on the last bits of a quantile function."""
    sm = study.sample
    if not sm:
        return {}
    if sm["method"] == "saltelli":  # A, B, AB_0 .. AB_{d-1}: n rows each, keys in sorted order
        keys = sorted(sm["dists"])
        u = sampling.saltelli_design(len(keys), sm["n"], sm["seed"], "sobol").all_points()
        raw = {k: sm["dists"][k].ppf(u[:, j]) for j, k in enumerate(keys)}
    else:
        raw = sampling.sample(sm["dists"], sm["n"], sm["seed"], sm["method"])
    return {k: np.array([float(f"{x:.12g}") for x in v]) for k, v in raw.items()}


def _check_samples(study: Study) -> None:
    """Every sampled value is allowed: the structural parameters and the friction law at
    each sample (with the swept values), the initial offsets, the contact at equilibrium."""
    src = study.source
    vals = sample_values(study)
    for k, v in vals.items():
        bad = ~np.isfinite(v)
        if bad.any():
            raise StudyError(src, f"sample.{k}", f"sample {int(np.argmax(bad))} is {v[bad][0]!r}: not finite")
    n = study.n_samples
    sampled_names = [k for k in NAMES if k in vals]
    if sampled_names:
        for k in sampled_names:  # each sampled field against its rules, one sample at a time on failure
            others = {m: study.model[m] for m in NAMES if m != k}
            try:
                squeal.Params(**others, **{k: vals[k]})
            except ParameterError:
                for i, x in enumerate(vals[k]):
                    try:
                        squeal.Params(**others, **{k: float(x)})
                    except ParameterError as e:
                        raise StudyError(
                            src,
                            f"sample.{k}",
                            f"sample {i} is {x!r}: not allowed, must be {e.allowed} (narrow the distribution)",
                        ) from None
    fk = squeal.law_fields(study.friction)
    if any(k in vals for k in fk):
        for combo in combinations(study, fk):
            for i in range(n):
                coeffs = {k: float(vals[k][i]) if k in vals else combo.get(k, study.model[k]) for k in fk}
                try:
                    squeal.make_law(study.friction, **coeffs)
                except ParameterError as e:
                    at = ", ".join(f"{k} = {v!r}" for k, v in coeffs.items())
                    raise StudyError(
                        src,
                        f"sample.{e.field}" if e.field in vals else "sample",
                        f"sample {i}: {e.value!r} is not allowed: must be {e.allowed} (at {at})",
                    ) from None
    init = [k for k in vals if k.startswith("initial.")]
    if init:
        base = {k: v for k, v in study.transient.items() if k != "initial"}
        for i in range(n):
            offs = {**study.transient["initial"], **{k.split(".", 1)[1]: float(vals[k][i]) for k in init}}
            try:
                squeal.TransientSpec(**base, initial=offs)
            except ParameterError as e:
                raise StudyError(
                    src,
                    f"sample.{e.field}",
                    f"sample {i} is {e.value!r}: not allowed, must be {e.allowed} (narrow the distribution)",
                ) from None
    if "transient" in study.analyses and sampled_names:
        p = squeal.Params(**{k: vals[k] if k in vals else study.model[k] for k in NAMES})
        lin = squeal.linearise(p, squeal.make_law(study.friction, **{k: study.model[k] for k in fk}))
        out = ~np.broadcast_to(np.asarray(lin.in_contact, bool), (n,))
        if out.any():
            i = int(np.argmax(out))
            raise StudyError(
                src,
                "sample",
                f"sample {i}: the pad is not in contact at the static equilibrium "
                "(narrow the distributions or raise l0)",
            )


# ---------------------------------------------------------------------------------------
# Expansion
# ---------------------------------------------------------------------------------------
def sweep_points(study: Study) -> list[dict[str, Any]]:
    keys = list(study.sweep)
    if not keys:
        return [{}]
    if study.sweep_mode == "zip":
        return [dict(zip(keys, vals)) for vals in zip(*study.sweep.values())]
    return [dict(zip(keys, vals)) for vals in itertools.product(*study.sweep.values())]


def _model_arrays(study: Study, keys_vals: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    return {
        k: np.broadcast_to(np.asarray(keys_vals.get(k, study.model[k]), float), (n,))
        for k in model_keys(study.friction)
    }


def n_points(study: Study) -> int:
    """The number of sweep points, without expanding them."""
    if not study.sweep:
        return 1
    if study.sweep_mode == "zip":
        return len(next(iter(study.sweep.values())))
    return int(np.prod([len(v) for v in study.sweep.values()], dtype=float))


def n_cea_points(study: Study) -> int:
    """The number of points cea_plan has (the swept model parameters only), without planning."""
    mk = model_keys(study.friction)
    lens = [len(v) for k, v in study.sweep.items() if k in mk]
    pts = (lens[0] if study.sweep_mode == "zip" else math.prod(lens)) if lens else 1
    return pts * study.n_samples


def combinations(study: Study, keys) -> list[dict[str, Any]]:
    """The distinct values that `keys` take together over the points the study runs (a
    product for a grid, the zipped tuples for a zip sweep); unswept keys are left out."""
    ks = [k for k in keys if k in study.sweep]
    if not ks:
        return [{}]
    if study.sweep_mode == "zip":
        tuples = dict.fromkeys(zip(*[study.sweep[k] for k in ks]))
    else:
        tuples = itertools.product(*[study.sweep[k] for k in ks])
    return [dict(zip(ks, t)) for t in tuples]


def _spec(src: str, section: str, values: dict, swept=()) -> squeal.TransientSpec:
    """A TransientSpec from `values`; a failed check names the key (`sweep.K` where K is swept)."""
    try:
        return squeal.TransientSpec(**values)
    except ParameterError as e:
        key = e.field if e.field in SPEC_FIELDS or e.field.startswith("initial.") else e.field
        where = "sweep" if key in swept else section
        at = (
            ""
            if not swept
            else " (at "
            + ", ".join(
                f"{k} = {values[k] if k in values else values['initial'].get(k.split('.', 1)[-1])!r}" for k in swept
            )
            + ")"
        )
        raise StudyError(src, f"{where}.{key}", f"got {e.value!r}, expected {e.allowed}{at}") from None
    except TypeError as e:  # an unknown field: validate() has checked the keys, so this is a bug
        raise StudyError(src, section, str(e)) from None


def _point_spec(study: Study, pt: dict[str, Any]) -> squeal.TransientSpec:
    values = {k: v for k, v in study.transient.items() if k != "initial"}
    initial = dict(study.transient["initial"])
    for k, v in pt.items():
        if k.startswith("initial."):
            initial[k.split(".", 1)[1]] = float(v)
        elif k in SPEC_FIELDS:
            values[k] = v
    return _spec(study.source, "transient", {**values, "initial": initial}, swept=list(pt))


def check_values(study: Study, check_samples: bool = True) -> None:
    """Validate every point the study will run before any work starts: the structural
    parameters, the friction law and (for transients) one TransientSpec per distinct
    combination of the swept settings, so that every check the solver makes fails here (and,
    with `check_samples`, every sampled value)."""
    src = study.source
    pts = n_points(study)
    if "cea" in study.analyses and pts > MAX_CEA_POINTS:
        raise StudyError(src, "sweep", f"{pts:.4g} points; at most {MAX_CEA_POINTS:.0e} per study")
    if "transient" in study.analyses and pts > MAX_TRANSIENT_RUNS:
        raise StudyError(src, "sweep", f"{pts:.4g} transient runs; at most {MAX_TRANSIENT_RUNS:.0e} per study")
    if study.sample:
        total = pts * study.n_samples
        if "cea" in study.analyses and total > MAX_CEA_POINTS:
            raise StudyError(
                src,
                "sample.n",
                f"{study.n_samples} samples x {pts:.4g} sweep points = {total:.4g} "
                f"CEA points; at most {MAX_CEA_POINTS:.0e} per study",
            )
        if "transient" in study.analyses and total > MAX_TRANSIENT_RUNS:
            raise StudyError(
                src,
                "sample.n",
                f"{study.n_samples} samples x {pts:.4g} sweep points = {total:.4g} "
                f"transient runs; at most {MAX_TRANSIENT_RUNS:.0e} per study",
            )
        if check_samples:
            _check_samples(study)
    try:  # each structural parameter over all of its swept values at once (the rules are per field)
        squeal.Params(
            **{
                n: np.asarray(study.sweep.get(n, [study.model[n]]), float) if n in study.sweep else study.model[n]
                for n in NAMES
            }
        )
    except ParameterError as e:
        key = f"sweep.{e.field}" if e.field in study.sweep else f"model.{e.field}"
        raise StudyError(src, key, f"{e.value!r} is not allowed: must be {e.allowed}") from None
    # the friction law: at the coefficient combinations the study runs (a zip pairs them),
    # all at once (its rules hold elementwise), then one at a time to name the first that fails
    fk = squeal.law_fields(study.friction)
    combos = combinations(study, fk)
    if len(combos) > 1:
        try:
            squeal.make_law(study.friction, **{k: np.array([c.get(k, study.model[k]) for c in combos]) for k in fk})
            combos = []
        except (ParameterError, TypeError, ValueError):
            pass
    for combo in combos:
        coeffs = {k: combo.get(k, study.model[k]) for k in fk}
        try:
            squeal.make_law(study.friction, **coeffs)
        except ParameterError as e:
            key = f"sweep.{e.field}" if e.field in study.sweep else f"model.{e.field}"
            at = "" if not combo else " (at " + ", ".join(f"{k} = {v!r}" for k, v in combo.items()) + ")"
            raise StudyError(src, key, f"{e.value!r} is not allowed: must be {e.allowed}{at}") from None
    if "transient" in study.analyses:
        tkeys = [k for k in study.sweep if k in SPEC_FIELDS or k.startswith("initial.")]
        for combo in combinations(study, tkeys):
            _point_spec(study, combo)
    # the equilibrium must be in contact for the base point (the transient starts there)
    try:  # the [model] values themselves, also of a swept key (a --set on one lands there)
        base = squeal.Params.of(study.model)
        law = squeal.make_law(study.friction, **{k: study.model[k] for k in fk})
    except ParameterError as e:
        swept = f" (swept: set sweep.{e.field} to change its values)" if e.field in study.sweep else ""
        raise StudyError(src, f"model.{e.field}", f"{e.value!r} is not allowed: must be {e.allowed}{swept}") from None
    lin = squeal.linearise(base, law)
    if not bool(lin.in_contact):
        raise StudyError(src, "model.l0", "the pad is not in contact at the static equilibrium; raise l0")


def run_id(payload: dict) -> str:
    """Stable key of a run: a hash of its canonical, fully resolved description."""
    canon = json.dumps(payload, sort_keys=True, separators=(",", ":"), default=float)
    return hashlib.sha256(canon.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class TransientRun:
    run_id: str
    friction: str
    model: dict  # NAMES + law fields
    spec: squeal.TransientSpec  # every setting of the run
    point: int = 0  # index of its sweep point in the study
    sample: int = 0  # index of its sample at that point ([sample]; 0 without)


def transient_run(
    friction: str, model: dict[str, float], spec: squeal.TransientSpec, point: int = 0, sample: int = 0
) -> TransientRun:
    """A run and its run_id: a hash of the model version, the friction law, the model
    parameters and the canonical form of its settings (not of its point or sample: a run
    is the same run in every study that has it)."""
    rid = run_id(
        {
            "v": squeal.MODEL_VERSION,
            "analysis": "transient",
            "friction": friction,
            "model": model,
            "settings": spec.canonical(),
        }
    )
    return TransientRun(rid, friction, model, spec, point, sample)


def transient_runs(study: Study) -> list[TransientRun]:
    """The study's runs, point by point; with [sample], the n samples of each point in
    sample order (the sampled values in their usual places: model parameters, initial)."""
    mk = model_keys(study.friction)
    vals = sample_values(study)
    runs = []
    for i, pt in enumerate(sweep_points(study)):
        model = {k: float(pt.get(k, study.model[k])) for k in mk}
        spec = _point_spec(study, pt)
        if not vals:
            runs.append(transient_run(study.friction, model, spec, i))
            continue
        for s in range(study.n_samples):
            m = {**model, **{k: float(v[s]) for k, v in vals.items() if k in model}}
            init = {
                **spec.initial,
                **{k.split(".", 1)[1]: float(v[s]) for k, v in vals.items() if k.startswith("initial.")},
            }
            sp = dataclasses.replace(spec, initial=init) if init != spec.initial else spec
            runs.append(transient_run(study.friction, m, sp, i, s))
    return runs


@dataclass(frozen=True)
class CEAPlan:
    """All CEA points of a study as columns, ordered line by line (lines along `axis`)."""

    friction: str
    columns: dict[str, np.ndarray]  # model keys -> (n,)
    run_id: np.ndarray  # (n,) str (numpy StringDType: see cea_run_ids)
    line: np.ndarray  # (n,) int line index
    axis: str | None
    line_length: int
    line_id: np.ndarray  # (n_lines,) str: a hash of the axis and the run_ids of the line
    # with [sample]: the sweep point (over the swept model parameters, in sweep order) and the
    # sample of each CEA point; the whole sweep is repeated once per sample
    point: np.ndarray | None = None  # (n,) int
    sample: np.ndarray | None = None  # (n,) int

    @property
    def n(self) -> int:
        return len(self.run_id)


_CEA_PLANS: dict[str, CEAPlan] = {}  # the plans of the last few studies: a run plans its study twice


def cea_plan(study: Study) -> CEAPlan:
    """All CEA points of the study (a million points take a few seconds: hashing their
    run_ids); the same study planned again gets the same (read-only) plan."""
    key = study.resolved_toml()
    if key not in _CEA_PLANS:
        if len(_CEA_PLANS) >= 2:
            _CEA_PLANS.pop(next(iter(_CEA_PLANS)))
        _CEA_PLANS[key] = _cea_plan(study)
    return _CEA_PLANS[key]


def _cea_plan(study: Study) -> CEAPlan:
    mk = model_keys(study.friction)
    swept = {k: v for k, v in study.sweep.items() if k in mk}
    axis = study.cea["onset_axis"] or (list(swept)[-1] if swept else None)
    keys = list(swept)
    if not keys:
        cols = _model_arrays(study, {}, 1)
        L, lines = 1, np.zeros(1, int)
        point = np.zeros(1, np.int64)
    elif study.sweep_mode == "zip":
        n = len(swept[keys[0]])
        cols = _model_arrays(study, {k: np.asarray(v, float) for k, v in swept.items()}, n)
        L, lines = n, np.zeros(n, int)
        point = np.arange(n, dtype=np.int64)
    else:
        # grid with the onset axis varying fastest: each line is contiguous
        order = [k for k in keys if k != axis] + [axis]
        grids = np.meshgrid(*[np.asarray(swept[k], float) for k in order], indexing="ij")
        n = grids[0].size
        cols = _model_arrays(study, {k: g.reshape(-1) for k, g in zip(order, grids)}, n)
        L = len(swept[axis])
        lines = np.arange(n) // L
        # the index of each point in sweep order (the first key varying slowest)
        idx = np.meshgrid(*[np.arange(len(swept[k])) for k in order], indexing="ij")
        pos = {k: g.reshape(-1) for k, g in zip(order, idx)}
        point = np.ravel_multi_index([pos[k] for k in keys], [len(swept[k]) for k in keys]).astype(np.int64)
    sample = None
    vals = sample_values(study)
    if vals:  # the sweep once per sample, the sampled parameters set in each copy
        ns, n1 = study.n_samples, len(lines)
        cols = {
            k: (np.repeat(vals[k], n1) if k in vals else np.tile(np.asarray(v, float), ns)) for k, v in cols.items()
        }
        lines = (np.arange(ns)[:, None] * (lines.max() + 1) + lines[None]).reshape(-1)
        point = np.tile(point, ns)
        sample = np.repeat(np.arange(ns, dtype=np.int64), n1)
    else:
        point = None
    run_ids = cea_run_ids(study.friction, cols)
    line_ids = line_ids_of(study.friction, axis, run_ids, L)
    # a parameter the sweep does not vary stays one value broadcast (stride 0, read-only): a
    # 1e6-point map's 20 constant columns would hold 160 MB of the client through the study
    cols = {k: v if v.ndim == 1 and v.strides == (0,) else np.ascontiguousarray(v) for k, v in cols.items()}
    return CEAPlan(study.friction, cols, run_ids, lines, axis, L, line_ids, point, sample)


def line_ids_of(friction: str, axis: str | None, run_ids: np.ndarray, line_length: int) -> np.ndarray:
    """The id of each sweep line: its onsets are a result of the axis and the points on it."""
    head = json.dumps(
        {"analysis": "onsets", "axis": axis, "friction": friction, "v": squeal.MODEL_VERSION}, sort_keys=True
    ).encode()
    n_lines = len(run_ids) // line_length
    out = np.empty(n_lines, dtype=object)
    for i in range(n_lines):
        ids = "".join(run_ids[i * line_length : (i + 1) * line_length])
        out[i] = hashlib.sha256(head + ids.encode()).hexdigest()[:16]
    return out


# points hashed per block by cea_run_ids: the block's parameter bytes and digests, not all of them at once
_ID_BLOCK = 65536


def cea_run_ids(friction: str, cols: dict[str, np.ndarray]) -> np.ndarray:
    """run_id of each CEA point: a hash of the friction law, the model version and the IEEE
    bytes of its parameters in sorted-name order (-0.0 counted as 0.0): the first 16 hex
    digits of sha256(head + bytes).  As a numpy StringDType array (str elements, one buffer:
    a million ids hold 33 MB, 84 MB as an array of Python str); about a second a million."""
    keys = sorted(cols)
    n = len(next(iter(cols.values())))
    head = json.dumps(
        {"analysis": "cea", "friction": friction, "keys": keys, "v": squeal.MODEL_VERSION}, sort_keys=True
    ).encode()
    width = len(keys) * 8
    copy = hashlib.sha256(head).copy  # the head hashed once; each point goes on from there
    hexes = []
    for start in range(0, n, _ID_BLOCK):
        stop = min(start + _ID_BLOCK, n)
        vals = np.empty((stop - start, len(keys)), dtype="<f8")
        for j, k in enumerate(keys):
            vals[:, j] = np.asarray(cols[k], float)[start:stop] + 0.0
        raw, digests = memoryview(vals.reshape(-1)).cast("B"), []
        for i in range(0, len(raw), width):
            h = copy()
            h.update(raw[i : i + width])
            digests.append(h.digest())
        # the first 8 bytes of each digest in hex: hexdigest()[:16]
        first8 = np.frombuffer(b"".join(digests), np.uint8).reshape(-1, 32)[:, :8]
        hexes.append(np.frombuffer(first8.tobytes().hex().encode(), dtype="S16"))
    ids = np.concatenate(hexes) if hexes else np.empty(0, "S16")
    return ids.astype(np.dtypes.StringDType())


# ---------------------------------------------------------------------------------------
# A small TOML writer for the resolved study
# ---------------------------------------------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return repr(v) if np.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} as TOML")


def _key(k: str) -> str:
    return k if re.match(r"^[A-Za-z0-9_-]+$", k) else json.dumps(k)


def dumps_toml(doc: dict) -> str:
    out = []
    for sec, table in doc.items():
        out.append(f"[{sec}]")
        for k, v in table.items():
            out.append(f"{_key(k)} = {_toml_value(v)}")
        out.append("")
    return "\n".join(out)
