"""Rerun recordings: one per transient run, one per study.  The only module that imports
rerun's logging API.  Recordings are built in memory (a binary stream) and returned as
bytes, so that workers never write files; the store writes them.

Entity paths are the constants below; the blueprints use the same constants.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import rerun as rr
import rerun.blueprint as rrb
import rerun.blueprint.encodings  # noqa: F401  (rrb.encodings: component mappings)
import rerun_bindings
from rerun.chunk import Chunk, ChunkStore, LazyChunkStream, RrdReader

import squeal

# --- run recordings ---------------------------------------------------------------------
# the layout of a run's recording is numbered by store.RECORDING_FORMAT: bump it when entity
# paths or components here change
TIMELINE = "time"
SERIES = "series"  # one row per recorded sample (RECORDED_RATE): SAMPLES with the fields SERIES_FIELDS
SERIES_FIELDS = (*squeal.DOFS, *squeal.DERIVED_NAMES)  # x1, x2, x3 [m], theta [rad], d_r [m], v_r [m/s], F_c, F_f [N]
SAMPLES = "squeal:samples"  # the component: a struct of float32 fields, one per series
# the series' rate [Hz]: at least this, every k-th sample of the run's output (recorded_stride;
# the default 25 kHz: every second sample).  The presets' highest linear mode is 3.9 kHz, so
# 12.5 kHz has 3.2 samples a period of it and its Nyquist frequency is 1.6x it; the analyses
# (tables, spectra) and the phase portrait read every output sample
RECORDED_RATE = 12_500.0
# 1 in contact, 0 separated, as a series: layout 2 and before (read_series reads it); from
# layout 3 on the same steps are read off STATE_CONTACT (no view showed this entity)
IN_CONTACT = "contact/in_contact"
STATE = "state"  # the state lanes below it, and the events' text-log entries in their rows (log_state)
STATE_CONTACT = f"{STATE}/contact"  # StateChange: contact / separated, from t = 0 and at each contact event
STATE_FRICTION = f"{STATE}/friction"  # StateChange: slip+ / slip- / stick (exact model)
# a TextLog entry at each event time: layout 4 and before; from layout 5 on in the row of the
# state lane the event changes (STATE_CONTACT: separation, recontact; STATE_FRICTION: the others)
EVENTS = "events"
SPECTRUM = {d: f"spectrum/{d}" for d in squeal.DOFS}  # 2D plot: amplitude against frequency [Hz]
PHASE = "phase/x1"  # 2D plot: x1 - x1* [um] against dx1 / (2 pi f) [um]
PROPERTIES = "params"  # recording property with the run's parameters and run_id
# every run recording's application id, so that one blueprint (BLUEPRINT_FILE, beside the
# recordings: a study links runs first computed by other studies) lays out all of them; the
# study is the `study` property
RUN_APPLICATION_ID = "squeal"
BLUEPRINT_FILE = "blueprint.rbl"  # run_blueprint() as a file, recordings/blueprint.rbl of a study

# --- study recordings -------------------------------------------------------------------
FIGURES = "figures"  # figures/<name>: the study's figures (pipeline/report/figures.py) as PNG images
# sampled studies: probability/<outcome> (motion:<class> as probability/motion/<class>) holds
# probability.parquet's rows along the first swept key as AnyValues (x, probability, ci_low,
# ci_high, count, n; the key's name in the entity's `key`), PROBABILITY_PLOT draws them with
# their 95 % interval as a band
PROBABILITY = "probability"
PROBABILITY_PLOT = "plots/probability"
STUDY_LOG = "study"  # TextLog: the study's name and description


def _rgba(r: int, g: int, b: int) -> int:
    """An opaque colour packed as 0xRRGGBBAA: rerun converts a packed int at once, where a
    tuple costs ~0.2 ms of numpy guessing per log call."""
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


COLORS = [
    _rgba(31, 119, 180),
    _rgba(255, 127, 14),
    _rgba(44, 160, 44),
    _rgba(214, 39, 40),
    _rgba(148, 103, 189),
    _rgba(140, 86, 75),
]
AXIS_COLOR = _rgba(160, 160, 160)


def _stream(app_id: str, recording_id: str, blueprint) -> tuple[rr.RecordingStream, Any]:
    """A recording into memory with its blueprint (an rrb.Blueprint, or the ChunkStore of one
    from _blueprint_chunks) as the default and active one, or none (None: a run recording,
    whose blueprint is the file beside it).  First frees the streams of the recordings made
    before (see _free_finished)."""
    _free_finished()
    rec = rr.RecordingStream(app_id, recording_id=recording_id)
    stream = rec.binary_stream()
    if blueprint is None:
        return rec, stream
    # what rec.send_blueprint does (rerun 0.41's sinks.send_blueprint), with the blueprint's
    # chunks made once instead of logging its 55 entities again, and the blueprint stream
    # closed after
    with _blueprint_storage(app_id, blueprint) as storage:
        rerun_bindings.send_blueprint(storage, True, True, recording=rec.to_native())
    return rec, stream


def _free_finished() -> None:
    """Frees the recording streams no longer referenced (their batcher and sink threads and
    buffers).  rerun 0.41 moves a dropped RecordingStream to a list of orphans that only
    rr.init empties (rerun_bindings.flush_and_cleanup_orphaned_recordings), so a worker that
    makes recordings with RecordingStream kept every one of them: 2.2 MB and 4 threads a
    recorded run.  Safe beside a recording in progress: only streams that Python no longer
    holds are freed.  In a process forked while the parent held a stream, rerun refuses
    (it cannot flush the parent's streams): nothing is freed there, the recordings are made
    as before (the recordings free theirs at once, so a forked worker inherits none)."""
    global _CANNOT_FREE
    if _CANNOT_FREE:
        return
    try:
        rerun_bindings.flush_and_cleanup_orphaned_recordings()
    except RuntimeError:  # "Fork detected during flush"
        _CANNOT_FREE = True


_CANNOT_FREE = False


def _record(app_id: str, recording_id: str, blueprint, log) -> bytes:
    """The .rrd bytes of a recording with `blueprint` (as _stream) that `log(rec)` fills;
    its streams are freed before it returns."""
    rec, stream = _stream(app_id, recording_id, blueprint)
    log(rec)
    data = _finish(rec, stream)
    del rec, stream
    _free_finished()
    return data


@contextlib.contextmanager
def _blueprint_storage(app_id: str, blueprint):
    """The memory storage of a blueprint stream holding `blueprint` (an rrb.Blueprint, or a
    ChunkStore of one), as rerun's create_in_memory_blueprint makes it.  The stream is
    disconnected after: its memory sink holds the stream, which would otherwise never be
    freed."""
    bp = rr.RecordingStream._from_native(
        rerun_bindings.new_blueprint(
            application_id=app_id, make_default=False, make_thread_default=False, default_enabled=True
        )
    )
    try:
        if isinstance(blueprint, ChunkStore):
            bp.send_chunks(blueprint)
        else:
            bp.set_time("blueprint", sequence=0)
            blueprint.to_blueprint()._log_to_stream(bp)
        yield bp.memory_recording().storage
    finally:
        bp.disconnect()


_RUN_BLUEPRINT: list[ChunkStore] = []


def _blueprint_chunks() -> ChunkStore:
    """The chunks of run_blueprint(), built once per process: every run recording has the
    same blueprint, and sending its chunks costs half of logging it (4 of 8 ms).  Chunks
    take the identity (application id) of the stream they are sent to."""
    if not _RUN_BLUEPRINT:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "run.rbl"
            path.write_bytes(run_blueprint_file())
            reader = RrdReader(path)
            _RUN_BLUEPRINT.append(ChunkStore.from_chunks(list(reader.stream(store=reader.blueprints()[0]))))
    return _RUN_BLUEPRINT[0]


@functools.lru_cache(maxsize=1)
def run_blueprint_file() -> bytes:
    """run_blueprint() as the bytes of a blueprint file (.rbl) of the application
    RUN_APPLICATION_ID: the viewer opened on it and on run recordings lays them out with it, a
    served dataset takes it as its default blueprint.  One per study folder
    (recordings/BLUEPRINT_FILE) instead of its 55 entities in every recording."""
    # rrb.Blueprint.save, not the blueprint stream's bytes (_blueprint_storage): a file without
    # the activation that save() writes opens beside a recording with the viewer's default views
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / BLUEPRINT_FILE
        run_blueprint().save(RUN_APPLICATION_ID, str(path))
        return path.read_bytes()


def write_blueprint_file(folder: str | Path) -> Path:
    """folder/BLUEPRINT_FILE holding run_blueprint_file(), written (atomically) when it is
    missing or holds another layout; its path."""
    from ..store.atomic import atomic_write

    path = Path(folder) / BLUEPRINT_FILE
    data = run_blueprint_file()
    if not (path.is_file() and path.read_bytes() == data):
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, data)
    return path


def _finish(rec, stream) -> bytes:
    """The recording's bytes; its stream is disconnected (and freed once the caller drops it)."""
    rec.flush()
    data = stream.read()
    rec.disconnect()
    return bytes(data)


class _Batch:
    """A component's Arrow values with its descriptor: what RecordingStream.log takes (a list
    of them is an entity's components), Chunk.from_columns (as a column) and _Chunks.log,
    without an archetype's conversion of its fields (~0.2 ms a 2D plot with the list of strips)."""

    __slots__ = ("array", "descriptor")

    def __init__(self, descriptor, array: pa.Array) -> None:
        self.descriptor, self.array = descriptor, array

    def component_descriptor(self):
        return self.descriptor

    def as_arrow_array(self) -> pa.Array:
        return self.array


class _Chunks:
    """A run recording made as chunks in memory (rerun.chunk) and written as one .rrd at the
    end, instead of through a RecordingStream: no batcher or sink threads, no stream to set
    up and free, no log_time / log_tick timelines, and the recording name and start time in
    one chunk (a stream sends the start time on its own).  It takes the calls of a
    RecordingStream that the log_* functions make (send_columns, log at the time set or
    static, send_property, send_recording_name), so that they log to either."""

    def __init__(self) -> None:
        self.chunks: list[Chunk] = []
        self._at: np.ndarray | None = None  # the time set (set_time), as duration[ns]

    def set_time(self, timeline: str, *, duration: float) -> None:
        if timeline != TIMELINE:
            raise ValueError(f"a run recording has the timeline {TIMELINE!r} only, not {timeline!r}")
        self._at = np.array([round(duration * 1e9)], "timedelta64[ns]")

    def reset_time(self) -> None:
        self._at = None

    def send_columns(self, path: str, indexes, columns) -> None:
        self.chunks.append(Chunk.from_columns(path, indexes, columns))

    def log(self, path: str, *entities, static: bool = False) -> None:
        """One row holding every component of `entities` (archetypes, or lists of _Batch as
        RecordingStream.log takes them), at the time set (static without one or with
        `static`)."""
        cols = []
        for e in entities:
            for b in e.as_component_batches() if hasattr(e, "as_component_batches") else e:
                a = b.as_arrow_array()
                cols.append(
                    _Batch(b.component_descriptor(), pa.ListArray.from_arrays(pa.array([0, len(a)], pa.int32()), a))
                )
        at = [] if static or self._at is None else [rr.TimeColumn(TIMELINE, duration=self._at)]
        self.chunks.append(Chunk.from_columns(path, at, cols))

    def send_property(self, name: str, values) -> None:
        self.chunks.append(Chunk.from_property(name, values))

    def send_recording_name(self, name: str) -> None:
        """The name and the start time (now), as a stream sends them, in one chunk."""
        info = rr.archetypes.RecordingInfo
        one = pa.array([0, 1], pa.int32())
        cols = [
            _Batch(info.descriptor_name(), pa.ListArray.from_arrays(one, pa.array([name], pa.string()))),
            _Batch(info.descriptor_start_time(), pa.ListArray.from_arrays(one, pa.array([time.time_ns()], pa.int64()))),
        ]
        self.chunks.append(Chunk.from_columns("/__properties", [], cols))

    def rrd(self, app_id: str, recording_id: str) -> bytes:
        """The chunks as the bytes of an .rrd of recording `recording_id` of `app_id`: rerun
        writes .rrd files only, so into a file in memory (Linux: memfd; elsewhere a temporary
        directory, which costs ~0.35 ms of CPU more to make and remove)."""
        stream = LazyChunkStream.from_iter(self.chunks)
        if hasattr(os, "memfd_create") and os.path.isdir("/proc/self/fd"):
            fd = os.memfd_create("squeal-rrd", os.MFD_CLOEXEC)
            try:
                stream.write_rrd(f"/proc/self/fd/{fd}", application_id=app_id, recording_id=recording_id)
                size = os.fstat(fd).st_size
                return os.pread(fd, size, 0)
            finally:
                os.close(fd)
        with tempfile.TemporaryDirectory(prefix="squeal-rrd-") as d:
            path = Path(d) / "r.rrd"
            stream.write_rrd(path, application_id=app_id, recording_id=recording_id)
            return path.read_bytes()


# ---------------------------------------------------------------------------------------
# 2D plots with axes (Rerun plots series only against a timeline)
# ---------------------------------------------------------------------------------------
W, H = 1000.0, 600.0
# the part of the canvas a run's 2D view shows (x range, y range; y down): the W x H plot with
# room for its ticks, axis labels and legend, framed as the viewer framed a plot of six
# entities by itself (one entity a plot, _Plot, frames it tighter and clips the legend)
PLOT_BOUNDS = ([-450.0, W + 450.0], [-100.0, H + 100.0])


def _nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return np.array([lo])
    step = 10 ** math.floor(math.log10((hi - lo) / n))
    for m in (1, 2, 5, 10):
        if (hi - lo) / (m * step) <= n:
            step *= m
            break
    return np.arange(math.ceil(lo / step) * step, hi + 0.5 * step, step)


def _fmt(v: float) -> str:
    return f"{v:.4g}"


@functools.lru_cache(maxsize=64)
def _style(kind: str, color: int, radius: float):
    """The colour and radius of a Points2D or LineStrips2D as an archetype of those two fields
    alone, converted to Arrow once per process (a log call converts every field it is given:
    ~30 us of a ~95 us log).  Logged beside an archetype of the data fields, the entity gets
    the same components as from one archetype of all of them."""
    return getattr(rr, kind).from_fields(colors=color, radii=radius)


def _points(pts, labels=None, color: int = 0, radius: float = 1.0) -> tuple:
    """Points2D(pts, labels=labels, colors=color, radii=radius) as the two archetypes to log."""
    return rr.Points2D.from_fields(positions=pts, labels=labels), _style("Points2D", color, radius)


class _Plot:
    """One 2D plot as one entity: its lines (curves and frame) one LineStrips2D, its points
    (legend, ticks, axis labels) one Points2D with their texts, each strip and point with its
    own colour and radius, logged in one call: one chunk a plot instead of six (a chunk costs
    ~85 us and ~3 kB of the file whatever it holds).  The views' bounds are set in the
    blueprint (PLOT_BOUNDS), so that the viewer frames the plot as it did its six entities."""

    def __init__(self) -> None:
        self.strips: list[np.ndarray] = []
        self.strip_style: list[tuple[int, float]] = []
        self.points: list[np.ndarray] = []
        self.labels: list[str] = []
        self.point_style: list[tuple[int, float]] = []

    def lines(self, strips: list, color: int, radius: float) -> None:
        self.strips += strips
        self.strip_style += [(color, radius)] * len(strips)

    def texts(self, pts, labels: list[str], color: int, radius: float) -> None:
        pts = np.asarray(pts, float).reshape(-1, 2)
        self.points.append(pts)
        self.labels += labels
        self.point_style += [(color, radius)] * len(pts)

    def log(self, rec, path: str) -> None:
        """The plot as one log call of Arrow arrays of rerun's own types made here (rerun
        converts a list of numpy strips point array by point array, and every field of an
        archetype: ~0.2 ms a plot)."""

        def style(s):
            return pa.array([c for c, _ in s], pa.uint32()), pa.array([r for _, r in s], pa.float32())

        sc, sr = style(self.strip_style)
        pc_, pr = style(self.point_style)
        values = (
            _strips_array(self.strips),
            sc,
            sr,
            _vec2_array(np.concatenate(self.points)),
            pa.array(self.labels, pa.string()),
            pc_,
            pr,
        )
        rec.log(path, [_Batch(d, v) for d, v in zip(_plot_descriptors(), values)], static=True)


@functools.cache
def _plot_descriptors() -> tuple:
    """The components of a _Plot, in the order of its log call's values."""
    L, P = rr.LineStrips2D, rr.Points2D
    return (
        L.descriptor_strips(),
        L.descriptor_colors(),
        L.descriptor_radii(),
        P.descriptor_positions(),
        P.descriptor_labels(),
        P.descriptor_colors(),
        P.descriptor_radii(),
    )


_VEC2 = rr.components.Position2DBatch._ARROW_DATATYPE  # fixed_size_list<float32 not null>[2]
_STRIPS = rr.components.LineStrip2DBatch._ARROW_DATATYPE  # list<that, not null>


def _vec2_array(pts: np.ndarray) -> pa.Array:
    """n x 2 points as an Arrow array of rerun's 2D vectors (float32)."""
    flat = pa.array(np.ascontiguousarray(pts, np.float32).ravel())
    return pa.FixedSizeListArray.from_arrays(flat, type=_VEC2)


def _strips_array(strips: list[np.ndarray]) -> pa.Array:
    """Line strips (each n x 2) as one Arrow array of rerun's LineStrip2D."""
    offsets = np.zeros(len(strips) + 1, np.int32)
    np.cumsum([len(x) for x in strips], out=offsets[1:])
    pts = np.concatenate(strips) if strips else np.zeros((0, 2))
    return pa.ListArray.from_arrays(pa.array(offsets), _vec2_array(pts), type=_STRIPS)


def _segments(pts: np.ndarray) -> list[np.ndarray]:
    """A curve's canvas points as line strips, broken where a value is missing (a finite value
    maps to a finite point but for overflow, so the canvas points are checked, as the values
    were)."""
    good = np.isfinite(pts[:, 0]) & np.isfinite(pts[:, 1])
    if good.all():
        return [pts] if len(pts) > 1 else []
    segs = np.split(pts, np.nonzero(~good)[0])
    segs = [s[np.all(np.isfinite(s), axis=1)] for s in segs]
    return [s for s in segs if len(s) > 1]


def _limits(xs: list[np.ndarray], ys: list[np.ndarray]) -> tuple[float, float, float, float]:
    """The data range a plot's canvas spans (x0, x1, y0, y1): the finite values' extremes, a
    degenerate range widened, y padded by 5 %."""
    allx = np.concatenate([x[np.isfinite(x)] for x in xs] or [np.zeros(1)])
    ally = np.concatenate([y[np.isfinite(y)] for y in ys] or [np.zeros(1)])
    if allx.size == 0:
        allx = np.zeros(1)
    if ally.size == 0:
        ally = np.zeros(1)
    x0, x1 = float(allx.min()), float(allx.max())
    y0, y1 = float(ally.min()), float(ally.max())
    if x1 <= x0:
        x0, x1 = x0 - 0.5 * (abs(x0) + 1), x1 + 0.5 * (abs(x1) + 1)
    if y1 <= y0:
        y0, y1 = y0 - 0.5 * (abs(y0) + 1e-30), y1 + 0.5 * (abs(y1) + 1e-30)
    pad = 0.05 * (y1 - y0)
    return x0, x1, y0 - pad, y1 + pad


def plot2d(rec, path: str, curves: list[tuple], xlabel: str, ylabel: str, xlog: bool = False) -> None:
    """Curves (x, y, name[, label]) drawn in a 2D view on a W x H canvas with a frame, ticks
    and labels in data units (x to the right, y up), all of it the one entity `path`
    (_Plot); a curve's legend entry is its label (else its name)."""
    xs = [np.asarray(c[0], float) for c in curves]
    ys = [np.asarray(c[1], float) for c in curves]
    if xlog:
        xs = [np.log10(np.where(x > 0, x, np.nan)) for x in xs]
    x0, x1, y0, y1 = _limits(xs, ys)
    X, Y = _canvas(x0, x1, y0, y1)
    plot = _Plot()
    for k, (x, y, label) in enumerate(zip(xs, ys, [c[-1] for c in curves])):
        pts = np.empty((len(x), 2))
        pts[:, 0] = X(x)
        pts[:, 1] = Y(y)
        color = COLORS[k % len(COLORS)]
        plot.lines(_segments(pts), color, 1.5)
        plot.texts([[W + 20, 20 + 25 * k]], [label], color, 3.0)
    frame, ticks = _axis_parts(x0, x1, y0, y1, xlabel, ylabel, xlog)
    plot.lines(frame, AXIS_COLOR, 0.8)
    for pts, labels, radius in ticks:
        plot.texts(pts, labels, AXIS_COLOR, radius)
    plot.log(rec, path)


def _canvas(x0, x1, y0, y1):
    """Data -> canvas coordinates of a W x H plot (x to the right, y up): the one mapping the
    curves and their axes share."""

    def X(v):
        return (np.asarray(v) - x0) / (x1 - x0) * W

    def Y(v):
        return H - (np.asarray(v) - y0) / (y1 - y0) * H

    return X, Y


def _axis_parts(x0, x1, y0, y1, xlabel, ylabel, xlog=False) -> tuple[list[np.ndarray], list[tuple]]:
    """A plot's frame (line strips: the box, and y = 0 when in range) and its texts as
    (points, labels, radius): the x ticks, the y ticks, the two axis labels."""
    X, Y = _canvas(x0, x1, y0, y1)
    xt = _nice_ticks(x0, x1)
    yt = _nice_ticks(y0, y1)
    frame = [np.array([[0, 0], [W, 0], [W, H], [0, H], [0, 0]], float)]
    if y0 < 0 < y1:
        frame.append(np.array([[0, Y(0.0)], [W, Y(0.0)]], float))
    xl = [("1e" + _fmt(v)) if xlog else _fmt(v) for v in xt]
    return frame, [
        (np.c_[X(xt), np.full(len(xt), H + 15)], xl, 1.0),
        (np.c_[np.full(len(yt), -10.0), Y(yt)], [_fmt(v) for v in yt], 1.0),
        (np.array([[W / 2, H + 45], [-10, -25]], float), [xlabel, ylabel], 0.5),
    ]


def _axes(rec, path, x0, x1, y0, y1, xlabel, ylabel, xlog=False):
    """The frame and texts of _axis_parts as four entities under path/axes (the study's
    probability plot)."""
    frame, (xticks, yticks, labels) = _axis_parts(x0, x1, y0, y1, xlabel, ylabel, xlog)
    rec.log(
        f"{path}/axes/frame",
        rr.LineStrips2D.from_fields(strips=frame),
        _style("LineStrips2D", AXIS_COLOR, 0.8),
        static=True,
    )
    for name, (pts, text, radius) in zip(("xticks", "yticks", "labels"), (xticks, yticks, labels)):
        rec.log(f"{path}/axes/{name}", *_points(pts, text, AXIS_COLOR, radius), static=True)


# ---------------------------------------------------------------------------------------
# Run recording: one log function per entity subtree; run_recording only orchestrates
# ---------------------------------------------------------------------------------------
def _lines(fields: list[str], colors: list | None = None) -> list:
    """One SeriesLines visualizer per struct field of SAMPLES (the viewer plots float32 fields
    of a struct through a component mapping), each with its name and colour."""
    return [
        rr.SeriesLines(names=f, colors=c, widths=1.0).visualizer(
            mappings=[
                rrb.encodings.VisualizerComponentMapping(
                    target="Scalars:scalars", source_kind="SourceComponent", source_component=SAMPLES, selector=f".{f}"
                )
            ]
        )
        for f, c in zip(fields, colors or COLORS)
    ]


def _series_view(name: str, fields: list[str], colors: list | None = None) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(
        name=name, origin=f"/{SERIES}", contents=[f"/{SERIES}"], overrides={f"/{SERIES}": _lines(fields, colors)}
    )


def _events_view() -> rrb.TextLogView:
    """The events (the text-log entries of the state lanes, log_state): time, level and kind;
    no entity path column (the lane's, which the kind names), so the time column has the room
    to show each event's time."""
    E = rrb.encodings
    kinds = (E.TextLogColumnKind.LogLevel, E.TextLogColumnKind.Body, E.TextLogColumnKind.EntityPath)
    return rrb.TextLogView(
        name="Events",
        origin=f"/{STATE}",
        columns=rrb.archetypes.TextLogColumns(
            text_log_columns=[E.TextLogColumn(k, visible=k != E.TextLogColumnKind.EntityPath) for k in kinds]
        ),
    )


def _plot_view(name: str, path: str) -> rrb.Spatial2DView:
    """The 2D view of a plot2d entity, showing PLOT_BOUNDS of its canvas."""
    x, y = PLOT_BOUNDS
    return rrb.Spatial2DView(name=name, origin=f"/{path}", visual_bounds=rrb.VisualBounds2D(x_range=x, y_range=y))


def run_blueprint() -> rrb.Blueprint:
    """The layout of every run recording (the same for all runs: a run is its recording id)."""
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                _series_view("Displacements x1, x2, x3 [m]", ["x1", "x2", "x3"]),
                _series_view("Pad rotation theta [rad]", ["theta"], [COLORS[3]]),
            ),
            rrb.Horizontal(
                _series_view("Relative normal displacement d_r [m] (< 0: separated)", ["d_r"]),
                _series_view("Relative tangential velocity v_r [m/s]", ["v_r"], [COLORS[1]]),
                _series_view("Contact and friction force [N]", ["F_c", "F_f"], COLORS[2:4]),
            ),
            rrb.Horizontal(
                rrb.Tabs(*[_plot_view(f"Spectrum {d}", SPECTRUM[d]) for d in squeal.DOFS]),
                _plot_view("Phase portrait x1 (um) vs dx1/(2 pi f) (um)", PHASE),
                rrb.Vertical(
                    rrb.StateTimelineView(name="Contact and friction state", origin=f"/{STATE}"),
                    _events_view(),
                ),
            ),
            row_shares=[2, 2, 3],
        ),
        collapse_panels=True,
    )


def envelope(n: int, columns: int, y: np.ndarray) -> np.ndarray:
    """Sorted indices of the first, last, smallest and largest of y[0:n] in each of `columns`
    equal bins (the M4 reduction: a line through them draws the same pixels as a line through
    every point on a plot at most `columns` pixels wide); all of 0..n-1 when that is not fewer.
    For 2D plots, which the viewer draws point by point (it averages time series per pixel)."""
    if n <= 4 * columns:
        return np.arange(n)
    m = -(-n // columns)  # samples per bin; the last bin is padded with its last sample
    k = -(-n // m)
    b = np.concatenate([y[:n], np.full(k * m - n, y[n - 1])]).reshape(k, m)
    base = np.arange(k) * m
    i = np.stack([base, base + m - 1, base + np.argmin(b, axis=1), base + np.argmax(b, axis=1)], axis=1)
    # a NaN sample counts as an extreme, so gaps stay; each bin's four sorted, the bins in
    # order: sorted overall, so dropping repeats is np.unique without its sort
    i = np.sort(np.minimum(i, n - 1), axis=1).ravel()
    return i[np.r_[True, i[1:] != i[:-1]]]


def _times(t_s) -> rr.TimeColumn:
    """The `time` timeline at t_s [s], each rounded to the nearest nanosecond (rerun's own
    conversion truncates: 0.785 s would land at 784999999 ns)."""
    return rr.TimeColumn(TIMELINE, duration=np.round(np.asarray(t_s, float) * 1e9).astype("timedelta64[ns]"))


def _samples(rec, path: str, t: rr.TimeColumn, names, values) -> None:
    """Series that share the `time` timeline, in one entity: one row per sample holding a
    struct with one float32 field per series, in one columnar call.  A chunk has one row id,
    one time and one list offset per row whatever its components hold (13 bytes a row after
    the .rrd's LZ4), so the eight series share one entity: 45 bytes a sample instead of 59
    for two entities of four.  float32 keeps each value to a relative 2**-24 (6e-8): below a
    pixel unless a series swings by less than about 1e-4 of its offset (a run decaying onto a
    static x1*, zoomed in at the end, shows float32 steps; the Parquet tables keep float64).
    Not float16: its 2**-11 is visible on a quiet run (x1 of the Fig. 8 set without
    separation: 6e-3 of its range, v_r 1.4e-2), it flushes a rotation of 1e-19 rad to 0,
    and the field types must be the same in every recording of a study, or a served
    dataset drops the segments that differ.

    Every sample, not an envelope: the viewer averages the samples under each pixel, so an
    envelope changes the plot of the whole run as well as the zoomed-in detail.  `values`:
    one array per series (columns of the solver's arrays, cast one by one)."""
    values = list(values)
    f32 = np.empty((len(values), len(values[0]) if values else 0), np.float32)
    for k, c in enumerate(values):
        f32[k] = c  # cast while copying each (strided) column once; the rows go to Arrow as they are
    struct = pa.StructArray.from_arrays([pa.array(r) for r in f32], names=list(names))
    archetype, component = SAMPLES.split(":")
    rec.send_columns(path, indexes=[t], columns=rr.DynamicArchetype.columns(archetype, components={component: struct}))


class _AtStart:
    """A recording that logs what `plot2d` logs as static at t = 0 instead: a dataframe read
    repeats static data in every row (a 2D plot of 10^4 points times 10^4 rows), while the
    views show the latest data at the time cursor, which is never before t = 0."""

    def __init__(self, rec):
        self._rec = rec

    def log(self, path, *components, static: bool = False):
        self._rec.log(path, *components)


def _plot_at_start(rec, *args, **kwargs) -> None:
    rec.set_time(TIMELINE, duration=0.0)
    plot2d(_AtStart(rec), *args, **kwargs)
    rec.reset_time()


def log_properties(rec, study_name: str, run_id: str, properties: dict[str, Any]) -> None:
    """`params`: run_id, study and every parameter and summary value that is set."""
    props = {k: v for k, v in properties.items() if v is not None and not (isinstance(v, float) and math.isnan(v))}
    rec.send_property(PROPERTIES, rr.AnyValues(run_id=run_id, study=study_name, **props))


def recorded_stride(output_rate: float) -> int:
    """k: the series record every k-th sample of a run's output, the largest k whose rate
    output_rate / k is at least RECORDED_RATE (1 at output rates below 2 RECORDED_RATE)."""
    return max(1, int(output_rate / RECORDED_RATE + 1e-9))


def recorded_samples(res: squeal.TransientResult) -> np.ndarray:
    """Indices of the output samples the series record: every recorded_stride-th from t = 0,
    and the last (the run's end, or where it stopped)."""
    n = len(res.t)
    i = np.arange(0, n, recorded_stride(res.options.output_rate))
    return i if not n or i[-1] == n - 1 else np.r_[i, n - 1]


def log_series(rec, res: squeal.TransientResult) -> None:
    """`series`: the four DOFs and d_r, v_r, F_c, F_f against time (the fields SERIES_FIELDS
    of SAMPLES) at the samples recorded_samples picks, each the solver's own value."""
    n = len(squeal.DOFS)
    i = recorded_samples(res)
    y, derived = res.y[i], res.derived[i]
    _samples(rec, SERIES, _times(res.t[i]), SERIES_FIELDS, [*y[:, :n].T, *derived.T])


def _kinds(res: squeal.TransientResult) -> pa.Array:
    return pa.array(res.events.kind, pa.string())


def _contact_events(res: squeal.TransientResult, kinds: pa.Array | None = None) -> np.ndarray:
    return np.asarray(pc.is_in(_kinds(res) if kinds is None else kinds, pa.array(["separation", "recontact"])))


def _contact_changes(res: squeal.TransientResult, kinds: pa.Array | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Times (t = 0 and each contact event) and whether the pad is in contact from then on;
    `kinds`: the events' kinds as Arrow (`_kinds`), when the caller has them already."""
    kinds = _kinds(res) if kinds is None else kinds
    is_c = _contact_events(res, kinds)
    recontact = np.asarray(pc.equal(kinds, "recontact"))[is_c]
    return np.r_[0.0, np.asarray(res.events.t, float)[is_c]], np.r_[bool(res.contact[0]), recontact]


def _pick(names: list[str], index: np.ndarray) -> pa.Array:
    """names[index] as an Arrow string array (state and level names per event, without a
    Python string per event)."""
    return pa.array(names, pa.string()).take(pa.array(np.asarray(index, np.int32)))


def log_state(rec, res: squeal.TransientResult, kinds: pa.Array | None = None) -> None:
    """`state/contact` and `state/friction`: state lanes from t = 0 and at the exact event
    times (the friction state after an event as the solver returns it with the event), each
    event's text-log entry (its kind; separation and stick as warnings) in the row of the
    lane it changes, which the Events view (origin `state`) shows by time.  A row id, a time
    and a list offset an event instead of two of each (layout 4 and before: an `events`
    entity of its own; ~11 bytes of the file a contact event), and one chunk less.  The row
    at t = 0 has no entry, a lane without events no text-log column (a served dataset drops
    a column that one of its recordings holds only nulls in, from all of them).  The time
    is the row's own, which the Events view shows in its time column."""
    kinds = _kinds(res) if kinds is None else kinds
    is_c = _contact_events(res, kinds)
    warn = np.asarray(pc.is_in(kinds, pa.array(["separation", "stick"])))
    c_t, c = _contact_changes(res, kinds)
    f_t, f_s = _friction_states(res, ~is_c)
    lanes = (
        (STATE_CONTACT, c_t, _pick(["separated", "contact"], c), is_c),
        (STATE_FRICTION, f_t, _pick(["slip-", "stick", "slip+"], f_s + 1), ~is_c),
    )
    for path, t, states, mine in lanes:
        columns = [_Batch(rr.StateChange.descriptor_state(), _unit_lists(states))]
        if mine.any():
            columns += [
                _Batch(rr.TextLog.descriptor_text(), _after_start(kinds.filter(pa.array(mine)))),
                _Batch(rr.TextLog.descriptor_level(), _after_start(_pick(["INFO", "WARN"], warn[mine]))),
            ]
        rec.send_columns(path, indexes=[_times(t)], columns=columns)


def _unit_lists(values: pa.Array) -> pa.Array:
    """values as a column of one value a row."""
    return pa.ListArray.from_arrays(pa.array(np.arange(len(values) + 1, dtype=np.int32)), values)


def _after_start(values: pa.Array) -> pa.Array:
    """values as a column of one value a row after a first row without one (null: no entry),
    the row of a lane at t = 0."""
    n = len(values)
    offsets = pa.array(np.r_[0, np.arange(n + 1)].astype(np.int32))
    return pa.ListArray.from_arrays(offsets, values, mask=pa.array(np.r_[True, np.zeros(n, bool)]))


def _friction_states(res: squeal.TransientResult, friction_events: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Friction state (1 slip+, -1 slip-, 0 stick) at t = 0 and after each friction event
    (the mask `friction_events`), as the solver reports it with the event."""
    exact = res.options.regularization == "switch"
    first = int(res.fstate[0]) if exact else (1 if res["v_r"][0] >= 0 else -1)
    after = np.asarray(res.events.friction[friction_events], np.int64)
    return np.r_[0.0, np.asarray(res.events.t, float)[friction_events]], np.r_[first, after]


SPECTRUM_COLUMNS = 500  # a spectrum's envelope: its bins, 2 units of the W-wide canvas each (log_spectrum)


def log_spectrum(rec, diag: squeal.Diagnostics) -> None:
    """`spectrum/<d>`: amplitude spectra over the analysis window, up to 4x the highest
    dominant DOF frequency (at least 2 kHz), as 2D plots in Hz (not bar charts: their tensor
    is a dense union, which a dataframe read cannot convert), reduced to their envelope
    over SPECTRUM_COLUMNS bins (more than 4 frequencies a bin: a 0.5-s run's 3126 become at
    most 2000; 1000 bins until layout 4) so that every peak stays; the tables keep every
    frequency."""
    fd = [f for f in diag.dof_frequency_hz.values() if math.isfinite(f)]
    fmax = max(2000.0, 4.0 * max(fd)) if fd else math.inf
    for d in squeal.DOFS:
        sp = diag.spectra.get(d)
        if sp is None or len(sp.frequency_hz) == 0:
            continue
        n = int(np.searchsorted(sp.frequency_hz, fmax, side="right"))
        i = envelope(n, SPECTRUM_COLUMNS, sp.amplitude)
        unit = "rad" if d == "theta" else "m"
        _plot_at_start(
            rec,
            SPECTRUM[d],
            [(sp.frequency_hz[i], sp.amplitude[i], "amplitude", f"{d} amplitude")],
            "frequency [Hz]",
            f"amplitude of {d} [{unit}]",
        )


def log_phase(rec, res: squeal.TransientResult, diag: squeal.Diagnostics) -> None:
    """`phase/x1`: x1 - x1* against dx1 / (2 pi f) over the analysis window, in um: every
    output sample (a 2D line costs 8 bytes a point, no row; at the recorded rate a cycle of
    the x1 mode would be drawn as a polygon of ~10 sides)."""
    i0 = int(np.searchsorted(res.t, diag.window[0])) if math.isfinite(diag.window[0]) else 0
    x = (res.y[i0:, 0] - res.x_eq[0]) * 1e6
    f = diag.dof_frequency_hz.get("x1", math.nan)
    w = 2 * math.pi * f if math.isfinite(f) and f > 0 else 1.0
    v = res.y[i0:, 4] / w * 1e6
    _plot_at_start(rec, PHASE, [(x, v, "x1")], "x1 - x1* [um]", f"dx1 / (2 pi {f:.4g} Hz) [um]")


def run_recording(
    study_name: str, run_id: str, res: squeal.TransientResult, diag: squeal.Diagnostics, properties: dict[str, Any]
) -> bytes:
    """The recording of one transient run, as .rrd bytes (recording id = run_id, application
    id RUN_APPLICATION_ID, the study in the `study` property), without a blueprint: the
    blueprint is run_blueprint_file(), beside the recordings."""

    rec = _Chunks()
    rec.send_recording_name(run_id)
    log_properties(rec, study_name, run_id, properties)
    log_series(rec, res)
    kinds = _kinds(res)  # the events' kinds as Arrow, once (0.7 ms for 12,000 events)
    log_state(rec, res, kinds)
    log_spectrum(rec, diag)
    log_phase(rec, res, diag)
    return rec.rrd(RUN_APPLICATION_ID, run_id)


# ---------------------------------------------------------------------------------------
# Study recording
# ---------------------------------------------------------------------------------------
def figure_path(name: str) -> str:
    return f"{FIGURES}/{name}"


FIGURE_TITLES = {
    "root-locus": "Root loci",
    "stability-map": "Stability map",
    "transient-summary": "Transient summary",
    "bifurcation": "Bifurcation diagram",
    "transient-maps": "Transient maps",
}


def probability_entity(outcome: str) -> str:
    return f"{PROBABILITY}/" + outcome.replace(":", "/")


def log_probability(rec, key: str, curves: dict[str, dict[str, np.ndarray]], xlog: bool = False) -> None:
    """Each outcome's probability along the swept `key` as its own entity (the numbers), and
    the plotted ones (the outcomes that are not motion classes) in one 2D plot: the
    probability as a line with points, its 95 % interval as a band (outline and a bar at each
    point), y from 0 to 1."""
    for o, c in curves.items():
        rec.log(
            probability_entity(o),
            rr.AnyValues(key=key, outcome=o, **{k: np.asarray(v) for k, v in c.items()}),
            static=True,
        )
    shown = {o: c for o, c in curves.items() if not o.startswith("motion:")}
    if not shown:
        return
    xs = [np.asarray(c["x"], float) for c in shown.values()]
    if xlog:
        xs = [np.log10(np.where(x > 0, x, np.nan)) for x in xs]
    allx = np.concatenate([x[np.isfinite(x)] for x in xs])
    x0, x1 = (float(allx.min()), float(allx.max())) if allx.size else (0.0, 1.0)
    if x1 <= x0:
        x0, x1 = x0 - 0.5 * (abs(x0) + 1), x1 + 0.5 * (abs(x1) + 1)
    y0, y1 = -0.03, 1.03
    X, Y = _canvas(x0, x1, y0, y1)
    for k, ((o, c), x) in enumerate(zip(shown.items(), xs)):
        color = COLORS[k % len(COLORS)]
        p, lo, hi = (np.asarray(c[f], float) for f in ("probability", "ci_low", "ci_high"))
        good = np.isfinite(x) & np.isfinite(p)
        line = np.c_[X(x[good]), Y(p[good])]
        outline = np.r_[np.c_[X(x[good]), Y(lo[good])], np.c_[X(x[good]), Y(hi[good])][::-1]]
        bars = [np.array([[X(a), Y(b)], [X(a), Y(t)]]) for a, b, t in zip(x[good], lo[good], hi[good])]
        path = f"{PROBABILITY_PLOT}/{o}"
        rec.log(
            f"{path}/band",
            rr.LineStrips2D([np.r_[outline, outline[:1]]] + bars, colors=(color & 0xFFFFFF00) | 110, radii=1.0),
            static=True,
        )
        rec.log(f"{path}/probability", rr.LineStrips2D([line], colors=color, radii=1.5), static=True)
        rec.log(f"{path}/points", rr.Points2D(line, colors=color, radii=3.0), static=True)
        rec.log(
            f"{path}/label",
            rr.Points2D([[W + 20, 20 + 25 * k]], labels=f"P({o}), 95 % band", colors=color, radii=3.0),
            static=True,
        )
    _axes(rec, PROBABILITY_PLOT, x0, x1, y0, y1, key, "probability over the samples [1]", xlog)


def study_blueprint(names: list[str], probability: bool = False) -> rrb.Blueprint:
    """One 2D view per figure, side by side, filling the viewer (panels collapsed); a sampled
    study adds its probability plot."""
    views = [rrb.Spatial2DView(name=FIGURE_TITLES.get(n, n), origin=f"/{figure_path(n)}") for n in names]
    if probability:
        views.append(rrb.Spatial2DView(name="Probability (95 % band)", origin=f"/{PROBABILITY_PLOT}"))
    if not views:
        views = [rrb.TextLogView(name="Study", origin=f"/{STUDY_LOG}")]
    # everything is static: no time panel
    return rrb.Blueprint(
        rrb.Horizontal(*views) if len(views) <= 2 else rrb.Grid(*views),
        rrb.TimePanel(state="hidden"),
        collapse_panels=True,
    )


def study_recording(
    study_name: str,
    figures: dict[str, bytes],
    description: str = "",
    probability: tuple[str, dict[str, dict[str, np.ndarray]], bool] | None = None,
) -> bytes:
    """The study's figures (name -> PNG bytes, in the order given) as images, one view each;
    with `probability` (the swept key, outcome -> its curve, whether x is logarithmic) each
    outcome's probability as its own entity and a plot of them (`log_probability`)."""
    names = list(figures)

    def log(rec):
        rec.send_recording_name(f"{study_name} (study)")
        rec.send_property(PROPERTIES, rr.AnyValues(study=study_name, figures=", ".join(names)))
        rec.log(
            STUDY_LOG,
            rr.TextLog(f"study {study_name}: {description}" if description else f"study {study_name}"),
            static=True,
        )
        for name, png in figures.items():
            rec.log(figure_path(name), rr.EncodedImage(contents=png, media_type="image/png"), static=True)
        if probability is not None:
            log_probability(rec, *probability)

    return _record(study_name, f"{study_name}-study", study_blueprint(names, probability is not None), log)


# ---------------------------------------------------------------------------------------
# reading a run's recording back
# ---------------------------------------------------------------------------------------
def read_series(path: str | Path):
    """A run recording's samples as a tidy table: `time` [s], the eight series (x1, x2, x3,
    theta, d_r, v_r, F_c, F_f; SI units, float32 as recorded) and `in_contact` (1 in contact,
    0 separated, the step function the recording holds, at each sample: its `state/contact`
    lane, or the `contact/in_contact` series of a recording of layout 2).  Read straight from
    the file (rerun's RrdReader), no server."""
    import pandas as pd

    series, contact, lane = [], [], []
    for chunk in RrdReader(path).stream():
        ent = str(chunk.entity_path).lstrip("/")
        if ent not in (SERIES, IN_CONTACT, STATE_CONTACT):
            continue
        rb = chunk.to_record_batch()
        names = rb.schema.names
        if TIMELINE not in names:
            continue  # the entity's static style
        t = pc.cast(rb.column(names.index(TIMELINE)), pa.int64()).to_numpy(zero_copy_only=False) * 1e-9
        if ent == SERIES:
            v = pc.list_flatten(rb.column(names.index(SAMPLES)))
            series.append(
                pd.DataFrame({"time": t, **{f: v.field(f).to_numpy(zero_copy_only=False) for f in SERIES_FIELDS}})
            )
        elif ent == IN_CONTACT:
            v = pc.list_flatten(rb.column(names.index("Scalars:scalars"))).to_numpy(zero_copy_only=False)
            contact.append(pd.DataFrame({"time": t, "in_contact": v}))
        else:
            v = pc.list_flatten(rb.column(names.index("StateChange:state")))
            lane.append(pd.DataFrame({"time": t, "in_contact": np.asarray(pc.equal(v, "contact"), float)}))
    if not series:
        raise ValueError(f"{path}: no {SERIES!r} entity: not a run recording of this layout")
    df = pd.concat(series, ignore_index=True).sort_values("time", kind="stable").reset_index(drop=True)
    contact = contact or lane
    if contact:
        c = pd.concat(contact, ignore_index=True).sort_values("time", kind="stable")
        c = c.drop_duplicates("time", keep="last")
        df = pd.merge_asof(df, c, on="time", direction="backward")
        df["in_contact"] = df["in_contact"].astype("Int8")
    return df
