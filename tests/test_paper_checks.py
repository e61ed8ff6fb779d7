"""The paper table's checks of the sampled studies (pipeline/report/paper.py) on synthetic tables:
the verdict follows the numbers, and turns when a number is wrong."""

import numpy as np
import pandas as pd

from pipeline.report import paper
from pipeline.study import sampling

KC = 5e7


def _prob(x, key, counts, n, outcome):
    lo, hi = sampling.wilson(np.asarray(counts), np.asarray(n))
    return pd.DataFrame(
        {
            key: x,
            "point": np.arange(len(x)),
            "outcome": outcome,
            "count": counts,
            "n": n,
            "probability": np.asarray(counts) / np.asarray(n),
            "ci_low": lo,
            "ci_high": hi,
        }
    )


def _basin(counts, n=200):
    r = np.round(np.arange(1, 16) * 0.2, 2)
    return _prob(r * KC, "k2", counts, np.full(15, n), "separation"), pd.DataFrame({"k_c": [KC]})


MEASURED = [200, 190, 161, 134, 106, 84, 74, 59, 50, 48, 47, 47, 48, 47, 48]  # the study's counts


def test_basin_check_reads_a_fall_to_a_plateau_with_separation_left():
    says, verdict = paper._basin(*_basin(MEASURED))
    assert "n = 200" in says and "1.000" in says and "falls until k2/k_c = 1.8" in says
    assert verdict.startswith("the paper's alpha (2.2) is where the probability stops falling") and "24%" in verdict
    # no separation at the stiff end: the paper's sharp alpha, not this study's plateau
    sharp = MEASURED[:9] + [0] * 6
    assert paper._basin(*_basin(sharp))[1].startswith("differs")
    # too few samples a point
    assert paper._basin(*_basin([round(c * 32 / 200) for c in MEASURED], n=32))[1].startswith("differs")
    # still falling at the stiff end: no plateau near alpha
    falling = [200 - 13 * i for i in range(15)]
    assert paper._basin(*_basin(falling))[1].startswith("differs")


def _robust(p_counts, onsets, mu=None):
    mu = np.round(np.arange(41) * 0.02, 2) if mu is None else mu
    prob = _prob(mu, "mu", p_counts, np.full(len(mu), 200), "unstable")
    on = pd.DataFrame({"value": onsets, "e": -0.006, "h": 0.03, "direction": "destabilising"})
    return prob, on, pd.DataFrame({"value": [0.411009]})


def test_robustness_check_needs_zero_below_the_onset_and_no_onset_below_the_bound():
    mu = np.round(np.arange(41) * 0.02, 2)
    counts = np.where(mu < 0.41, 0, np.minimum(200, (73 + 700 * (mu - 0.42)).astype(int)))
    onsets = np.linspace(0.4001, 0.787, 193)
    says, verdict = paper._robustness(*_robust(counts, onsets))
    assert verdict.startswith("agreed") and "0 at every mu < 0.411" in says and "-2e/h = 0.400" in says
    early = counts.copy()
    early[mu == 0.40] = 3  # unstable brakes below the nominal onset
    assert paper._robustness(*_robust(early, onsets))[1].startswith("differs")
    assert paper._robustness(*_robust(counts, np.r_[onsets, 0.395]))[1].startswith("differs")


def test_sobol_check_needs_kr_and_I_on_top_and_interactions():
    names = ["k_r", "I", "k_c", "m_d", "m_p", "k3", "k2", "k1"]
    total = [0.63, 0.62, 0.46, 0.34, 0.15, 0.07, 0.001, 0.0]
    first = [0.06, 0.08, 0.06, 0.02, 0.0, -0.01, 0.001, 0.0]
    sens = pd.DataFrame({"parameter": names, "output": "max_real", "total": total, "first_order": first, "n": 1024})
    says, verdict = paper._sobol(sens)
    assert "k_r 0.63 (0.06)" in says and "sums 0.21 / 2.27" in says and verdict.startswith("the pad's rotation")
    assert paper._sobol(sens.assign(total=[0.63, 0.2, 0.46, 0.34, 0.15, 0.07, 0.001, 0.0]))[1].startswith("differs")
    assert paper._sobol(sens.assign(total=[0.63, 0.62, 0.46, 0.34, 0.15, 0.07, 0.001, 0.2]))[1].startswith("differs")


def _chaos_table(motions):
    x = np.array([8, 46, 92, 123]) * 1e-6
    return pd.DataFrame(
        {
            "init_x2": x,
            "motion": motions,
            "lyapunov_max": [0.0, 3.0, 354.0, 355.0],
            "lyapunov_stderr": [0.5, 2.5, 27.0, 38.0],
            "chaos_01": [-0.001, 0.0, 0.997, 0.98],
            "t_end": 2.0,
            "transient_fraction": 0.5,
        }
    )


def test_chaos_check_names_the_undetermined_runs_and_keeps_them_out_of_the_regular():
    says, verdict = paper._chaos(_chaos_table(["quasi-periodic", "quasi-periodic", "chaotic", "chaotic"]))
    assert "92 um: chaotic (354.0 +- 27.0 1/s, K 1.00)" in says and "over the last 1 s" in says
    assert verdict.startswith("agreed: chaotic by both indicators at 92, 123 um") and "K <= 0.00," in verdict
    assert verdict.endswith("no run where only one indicator says chaos")
    says, verdict = paper._chaos(_chaos_table(["quasi-periodic", "quasi-periodic", "chaotic", "undetermined"]))
    assert verdict.startswith("agreed: chaotic by both indicators at 92 um")
    assert "exponent <= 3 1/s" in verdict  # the undetermined 123 um run is not among the regular
    assert verdict.endswith("undetermined (the indicators disagree or cannot tell) at 123 um")
