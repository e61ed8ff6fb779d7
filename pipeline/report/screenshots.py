"""`make screenshots`: a run recording and a study recording (the root loci and stability map
of Fig. 5a as figure images) rendered by the real Rerun viewer (headless, software Vulkan)
into docs/, for the README.

    python -m pipeline.report.screenshots [--results DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..cli import main as pipeline
from ..store import DEFAULT_ROOT, ResultStore
from .recording import BLUEPRINT_FILE
from .viewer import VULKAN_PACKAGES, HeadlessViewer, vulkan_available

ROOT = Path(__file__).resolve().parents[2]  # the checkout (this file is pipeline/report/screenshots.py)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.report.screenshots")
    ap.add_argument("--results", default=DEFAULT_ROOT)
    ap.add_argument("--out", default=str(ROOT / "docs"))
    a = ap.parse_args(argv)
    if not vulkan_available():
        print(f"error: the viewer needs Vulkan: apt-get install {VULKAN_PACKAGES}", file=sys.stderr)
        return 2
    res = Path(a.results)
    for study in ("studies/demo.toml", "studies/paper/fig05a-coulomb-e.toml"):
        code = pipeline(["run", str(ROOT / study), "--results", str(res), "--quiet"])
        if code not in (0, 1):
            return code
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    demo = ResultStore(res, "demo")
    tr = demo.read("transient", columns=["run_id", "n_separations"])
    sep = tr.sort_values("n_separations").iloc[-1]["run_id"]  # the run that separates most
    # (recording, its layout when it holds none: the run recordings' blueprint file beside them)
    shots = [
        (demo.recording_path(sep), demo.recordings_dir / BLUEPRINT_FILE, out / "run.png"),
        (ResultStore(res, "fig05a-coulomb-e").study_recording_path, None, out / "study.png"),
    ]
    with HeadlessViewer() as v:
        for rrd, blueprint, png in shots:
            if blueprint is not None:
                v.client.open(str(Path(blueprint).resolve()))
            v.open(rrd)
            time.sleep(2.0)  # let the connection notice fade
            v.screenshot(png)
            print(f"{png}  <-  {rrd}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
