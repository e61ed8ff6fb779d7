"""Workers that do not grow, a lost scheduler that ends the run in one line, and the small
run-time items around them (the time left, a figure that cannot be written).  Each test
injects the fault and compares with a clean run."""

import gc

import psutil

from pipeline import recording, study as S, tasks

from conftest import TRANSIENT_STUDY, write_study


def _run_result(tmp_path):
    """A short run of the transient test study, solved and diagnosed once."""
    import squeal
    st = S.load_study(write_study(tmp_path, TRANSIENT_STUDY.replace("t_end = 0.01", "t_end = 0.005"), "tr.toml"))
    run = S.transient_runs(st)[0]
    s = run.spec
    p = squeal.Params(**{k: run.model[k] for k in squeal.NAMES})
    res = squeal.simulate(p, tasks._law(run.friction, run.model), s.solver_options(), initial=s.initial)
    diag = squeal.diagnose(res, transient_fraction=s.transient_fraction, lyapunov=s.lyapunov)
    return st, run, res, diag


def test_a_process_making_hundreds_of_recordings_does_not_grow(tmp_path):
    """300 run recordings made one after the other in one process, as a worker's tasks make
    them (recording.run_recording): the process's memory and thread count stay flat.  rerun
    0.41 keeps every dropped RecordingStream in a list of orphans, and a blueprint stream's
    memory sink keeps that stream alive: before the fix the 300 recordings added 660 MB
    and 1200 threads (2.2 MB and 4 threads each; 770 MB through tasks.transient_task); now
    1 MB and none."""
    st, run, res, diag = _run_result(tmp_path)
    props = {"mu": 0.4}
    for i in range(20):  # warm-up: the blueprint's chunks, the style cache, allocator pools
        recording.run_recording(st.name, f"warm-{i}", res, diag, props)
    gc.collect()
    me = psutil.Process()
    rss0, threads0 = me.memory_info().rss, me.num_threads()
    for i in range(300):
        data = recording.run_recording(st.name, f"run-{i}", res, diag, props)
    gc.collect()
    grown = (me.memory_info().rss - rss0) / 2 ** 20
    assert len(data) > 100_000  # a whole recording each time, not an empty stream
    assert me.num_threads() - threads0 <= 2, me.num_threads() - threads0
    assert grown < 30, f"{grown:.0f} MB over 300 recordings"
