"""The recordings in the real Rerun viewer, headless (software Vulkan)."""

import os
import time

import numpy as np
import pytest
from PIL import Image

from pipeline.report.viewer import VULKAN_PACKAGES, HeadlessViewer, vulkan_available

if not vulkan_available():
    if os.environ.get("CI") not in (None, "", "0", "1"):  # CI sets CI=true: never skip there
        raise RuntimeError(f"CI needs Vulkan for the viewer tests: apt-get install {VULKAN_PACKAGES}")
    pytest.skip(f"no Vulkan driver: apt-get install {VULKAN_PACKAGES} to run the viewer tests", allow_module_level=True)


def coloured_share(png) -> float:
    """Share of pixels clearly away from the dark grey background of an empty plot."""
    a = np.asarray(Image.open(png).convert("RGB")).astype(int)
    spread = a.max(axis=2) - a.min(axis=2)  # saturated (coloured) pixels
    return float(np.mean(spread > 60))


@pytest.fixture(scope="module")
def viewer():
    with HeadlessViewer() as v:
        yield v


def test_run_recording_opens_with_the_study_blueprint(viewer, ran_studies, tmp_path):
    """A run recording holds no blueprint: the study's recordings/blueprint.rbl, opened
    with it (as `pipeline view RUN_ID` does), lays it out."""
    folder = ran_studies["results"] / "t-tr" / "recordings"
    rec = sorted(folder.glob("*.rrd"))[-1]
    viewer.client.open(str((folder / "blueprint.rbl").resolve()))
    st = viewer.open(rec)
    views = {v.name: v for v in st.views}
    for name in (
        "Displacements x1, x2, x3 [m]",
        "Pad rotation theta [rad]",
        "Relative tangential velocity v_r [m/s]",
        "Relative normal displacement d_r [m] (< 0: separated)",
        "Contact and friction force [N]",
        "Spectrum x1",
        "Phase portrait x1 (um) vs dx1/(2 pi f) (um)",
        "Events",
        "Contact and friction state",
    ):
        assert name in views, sorted(views)
    assert views["Displacements x1, x2, x3 [m]"].view_class == "TimeSeries"
    assert views["Spectrum x1"].view_class == "2D"  # a 2D plot with axes in Hz, as the phase portrait
    # every time series view draws its struct fields (float32, through component mappings)
    for name in (
        "Displacements x1, x2, x3 [m]",
        "Pad rotation theta [rad]",
        "Relative tangential velocity v_r [m/s]",
        "Relative normal displacement d_r [m] (< 0: separated)",
        "Contact and friction force [N]",
        "Phase portrait x1 (um) vs dx1/(2 pi f) (um)",
        "Spectrum x1",
    ):
        png = tmp_path / f"{views[name].view_id}.png"
        viewer.client.save_screenshot(str(png), views[name].view_id)
        assert coloured_share(png) > 0.005, name  # the plot has data drawn in it


def test_study_recording_opens_with_root_loci(viewer, ran_studies, tmp_path):
    st = viewer.open(ran_studies["results"] / "t-cea" / "study.rrd")
    assert [(v.name, v.view_class) for v in st.views] == [("Root loci", "2D")]
    png = tmp_path / "study.png"
    viewer.screenshot(png)
    assert coloured_share(png) > 0.005


def test_served_dataset_opens_with_the_study_blueprint(ran_studies, tmp_path):
    """`pipeline serve` registers the study's blueprint file as the dataset's default: the
    viewer opened on a served run lays it out with it (a fresh viewer: no blueprint of its
    own)."""
    from pipeline.report.serving import read_only_server

    folder = ran_studies["results"] / "t-tr" / "recordings"
    recs = sorted(folder.glob("*.rrd"))
    with read_only_server("t-tr", recs, None, blueprint=folder / "blueprint.rbl") as srv, HeadlessViewer() as v:
        ds = srv.client().get_dataset("t-tr")
        assert ds.default_blueprint() is not None
        v.client.open(f"{srv.url()}/dataset/{ds.id}?segment_id={recs[-1].stem}")
        deadline = time.monotonic() + 60
        names = set()
        while time.monotonic() < deadline and "Spectrum x1" not in names:
            time.sleep(1)
            names = {x.name for x in v.client.get_state().views}
        assert {"Displacements x1, x2, x3 [m]", "Spectrum x1", "Events"} <= names, sorted(names)
