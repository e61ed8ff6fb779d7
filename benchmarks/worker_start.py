"""What starting the embedded cluster costs, spawned (Dask's default) or forked workers: the
client as `pipeline run` has it (squeal and the tasks imported, the solver compiled), then
`make_client(2)`, one task on each worker that imports what a task imports, and closing.

    python benchmarks/worker_start.py spawn|fork|forkserver

(the method goes through DASK_DISTRIBUTED__WORKER__MULTIPROCESSING_METHOD, which
pipeline.compute.execute leaves as it finds it)."""
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def warm(i):
    import squeal  # noqa: F401
    import pipeline.compute.tasks  # noqa: F401
    return os.getpid()


if __name__ == "__main__":
    os.environ["DASK_DISTRIBUTED__WORKER__MULTIPROCESSING_METHOD"] = sys.argv[1]
    import squeal  # noqa: F401
    import pipeline.compute.tasks  # noqa: F401
    from pipeline.compute.execute import make_client
    t1 = time.perf_counter()
    client, _ = make_client(2, None)
    t2 = time.perf_counter()
    pids = client.gather([client.submit(warm, i, pure=False) for i in range(2)])
    t3 = time.perf_counter()
    cluster = client.cluster
    client.close()
    cluster.close()
    t4 = time.perf_counter()
    print(f"{sys.argv[1]}: start {t2 - t1:.2f} s, first tasks {t3 - t2:.2f} s, close {t4 - t3:.2f} s, "
          f"total {t4 - t1:.2f} s (workers {sorted(set(pids))}, load {os.getloadavg()[0]:.1f})")
