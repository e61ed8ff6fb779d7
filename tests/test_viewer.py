"""The recordings in the real Rerun viewer, headless (software Vulkan)."""

import os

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


def test_run_recording_opens_with_its_blueprint(viewer, ran_studies, tmp_path):
    rec = sorted((ran_studies["results"] / "t-tr" / "recordings").glob("*.rrd"))[-1]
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
