"""The analyses a study can ask for, each declared once: its study-file section and keys, its
tables and figures, and, for those computed in one task per study, how its run is made from the
study, the task that computes it and its rough cost.  Adding an analysis of that kind is a module
beside onset_curve.py and orbits.py, and a line in ANALYSES below; the study schema, the plan,
the execution, the study tables and the figures read it from here.

CEA and transient runs are declared here too (their section, tables and figures); their plans
(sweep lines in chunks, runs in batches) and tasks are the pipeline's own (pipeline.study,
pipeline.compute)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Analysis:
    name: str  # as study.analyses lists it
    section: str  # its [section] in a study file
    tables: tuple[str, ...]  # the study tables it writes (pipeline.store.schemas)
    figures: tuple[str, ...]  # the figures drawn from them (pipeline.report.figures)
    keys: Mapping[str, tuple] | None = None  # its section's key -> (type, default, check, allowed)
    # one task a study: the section resolved (src, doc, analyses, friction, model) -> dict | None,
    # its run made from the study, the task computing the run's rows, their order in the study
    # table, its rough cost on one worker (s), and what the plan's summary says of it
    resolve: Callable[..., dict | None] | None = None
    make_run: Callable[[Any], Any] | None = None
    task: Callable[[Any], Any] | None = None
    order: tuple[str, ...] = ()
    cost_s: float = 0.0
    describe: Callable[[dict], str] | None = None
    # its figures, by name, from the study and its tables (None where absent): in report.figures
    draw: Callable[[Any, dict], dict] | None = None

    @property
    def whole_study(self) -> bool:
        return self.make_run is not None


def _registry() -> dict[str, Analysis]:
    from . import onset_curve, orbits

    return {
        "cea": Analysis("cea", "cea", ("cea", "onsets"), ("root-locus", "stability-map")),
        "transient": Analysis(
            "transient",
            "transient",
            ("transient", "events"),
            ("transient-summary", "bifurcation", "transient-maps", "time-history"),
        ),
        "onset_curve": onset_curve.ANALYSIS,
        "orbits": orbits.ANALYSIS,
    }


NAMES = ("cea", "transient", "onset_curve", "orbits")  # in the order tables and figures list them


def analyses() -> dict[str, Analysis]:
    """Every analysis by name (imported on first use: the study schema imports this package)."""
    if not _REGISTRY:
        _REGISTRY.update(_registry())
    return _REGISTRY


def whole_study() -> dict[str, Analysis]:
    """The analyses computed in one task per study, by name."""
    return {n: a for n, a in analyses().items() if a.whole_study}


_REGISTRY: dict[str, Analysis] = {}
