"""Where a big map's end phase goes: `pipeline run STUDY` in this process with the end-phase
stages timed, each with the client's peak RSS inside it (VmHWM, reset before the stage by
/proc/self/clear_refs) and its RSS after, and Arrow's allocated bytes after.

    python benchmarks/end_phase.py STUDY.toml RESULTS [pipeline run options]
    python benchmarks/end_phase.py /tmp/map.toml /tmp/res-map --workers 2
    cd OTHER_CHECKOUT && python /path/to/benchmarks/end_phase.py ...   (that checkout's code)

(tracemalloc does not see Arrow's allocations; VmHWM does.)  The stages nest (flush inside
run_plan, cea_table inside publish): a stage's peak is over its whole span."""
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path.cwd()))

import pyarrow as pa  # noqa: E402

from pipeline import cli

from pipeline import store

from pipeline.report import views# noqa: E402

T0 = time.perf_counter()


def _status() -> tuple[float, float]:
    s = Path("/proc/self/status").read_text()
    mib = lambda k: int(re.search(rf"{k}:\s+(\d+)", s).group(1)) / 1024
    return mib("VmHWM"), mib("VmRSS")


def _reset_peak() -> None:
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def timed(owner, name: str, label: str | None = None):
    f = getattr(owner, name, None)
    if f is None:  # an older checkout without this stage
        return

    def wrapper(*a, **k):
        _reset_peak()
        t = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            hwm, rss = _status()
            print(f"[end_phase] {label or name:<22} at {t - T0:6.1f} s: {time.perf_counter() - t:6.2f} s, "
                  f"peak {hwm:6.0f} MiB, after {rss:6.0f} MiB, arrow {pa.total_allocated_bytes() / 2**20:6.0f} MiB",
                  file=sys.stderr, flush=True)
    setattr(owner, name, wrapper)


if __name__ == "__main__":  # the workers are spawned: they import this file again
    import pipeline.compute.execute as execute  # noqa: E402

    import pipeline.compute.plan as plan_mod
    timed(plan_mod, "make_plan")
    timed(execute, "make_client")
    timed(execute, "run_plan")
    timed(store.RunStore, "flush", "RunStore.flush")
    timed(views, "cea_table")
    timed(views, "cea_stream")
    timed(views, "publish", "views.publish")
    timed(store.ResultStore, "publish", "ResultStore.publish")
    timed(views, "to_pandas_once")
    timed(views, "figure_frame")
    timed(cli, "_plot", "figures")
    sys.exit(cli.main(["run", *sys.argv[1:2], "--results", *sys.argv[2:3], "--quiet", *sys.argv[3:]]))
