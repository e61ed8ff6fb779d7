"""The paper's headline numbers and qualitative claims, as properties of the study tables
(the shipped study files, run through `pipeline run`)."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main
from pipeline.report.paper import _unstable_points, rows

STUDIES = Path(__file__).resolve().parent.parent / "studies" / "paper"
SUBSET = [
    "fig04-coulomb-mu",
    "fig05c-coulomb-k2",
    "fig06e-stribeck-k2",
    "fig12-separation-threshold",
    "fig13-stick-slip-k1",
    "fig14b-stick-slip-v0",
]

# six paper studies, two of them big enough for the embedded cluster; the module fixture alone
# takes minutes on a loaded 2-core machine
pytestmark = [pytest.mark.slow, pytest.mark.cluster, pytest.mark.timeout(3600)]


@pytest.fixture(scope="module")
def res(tmp_path_factory):
    d = tmp_path_factory.mktemp("paper")
    sub = d / "studies"
    sub.mkdir()
    for name in SUBSET:
        (sub / f"{name}.toml").write_text(
            (STUDIES / f"{name}.toml").read_text().replace("recordings = true", "recordings = false")
        )
    assert main(["run", str(sub), "--results", str(d / "results"), "--quiet"]) == 0
    return d / "results"


def table(res, study, name):
    return pd.read_parquet(res / study / f"{name}.parquet")


def test_fig4_onset_0411_and_grid_042(res):
    on = table(res, "fig04-coulomb-mu", "onsets")
    assert len(on) == 1 and round(float(on["value"][0]), 3) == 0.411
    pts = _unstable_points(table(res, "fig04-coulomb-mu", "cea"))
    assert pts.loc[pts["n_unstable"] > 0, "mu"].min() == pytest.approx(0.42)


def test_stribeck_has_more_unstable_points_and_modes_than_coulomb(res):
    c = _unstable_points(table(res, "fig05c-coulomb-k2", "cea"))
    s = _unstable_points(table(res, "fig06e-stribeck-k2", "cea"))
    c = c[c["mu"] >= 0.3 - 1e-9]  # the same friction range: mu and mu_s in [0.3, 0.8]
    assert (s["n_unstable"] > 0).mean() > (c["n_unstable"] > 0).mean()
    assert s["n_unstable"].max() > c["n_unstable"].max()


def test_separation_window_in_k2(res):
    # measured, not the paper's monotonic criterion: below k2/k_c = 1.4 separation is sustained
    # and shrinks as k2 rises; it is absent over a window; it returns above (see the README)
    t = table(res, "fig12-separation-threshold", "transient")
    t = t.assign(r=(t["k2"] / t["k_c"]).round(2)).sort_values("r").set_index("r")
    low = t.loc[:1.3, "separation_fraction"].to_numpy()
    assert np.all(low > 0) and np.all(np.diff(low) < 0)
    assert np.all(t.loc[1.4:2.0, "separation_fraction"] == 0)
    assert np.all(t.loc[1.4:2.0, "n_separations"] == 0)


def test_stick_fraction_falls_with_k1_and_with_v0(res):
    t = table(res, "fig13-stick-slip-k1", "transient").sort_values("k1")
    assert np.all(np.diff(t["stick_fraction"].to_numpy()) < 0) and (t["status"] == "ok").all()
    t = table(res, "fig14b-stick-slip-v0", "transient").sort_values("v0")
    sf = t["stick_fraction"].to_numpy()
    assert sf[0] > 0.1 and np.all(sf[t["v0"].to_numpy() >= 12] == 0)
    assert sf[-1] < sf[0]


def test_readme_table_rows_come_from_the_tables(res):
    r = {row[0]: row for row in rows(res)}
    assert "mu_c = 0.4110" in r["fig04-coulomb-mu"][2]
    assert r["fig13-stick-slip-k1"][3] == "agreed"
