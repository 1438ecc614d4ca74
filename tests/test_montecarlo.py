"""Statistics of the tables against scipy, and the storage guarantees."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from insim.experiments import montecarlo


def _runs(rng, n=12):
    rows = []
    for seed in range(n):
        base = rng.normal(1.0, 0.2)
        for model, shift in (("a", 0.0), ("b", 0.3)):
            rows.append({"model": model, "seed": seed, "pos_rms_m": base + shift + rng.normal(0, 0.05),
                         "diverged": False})
    return pd.DataFrame(rows)


def test_summary_is_mean_with_student_t_interval(rng):
    runs = _runs(rng)
    s = montecarlo.summary_table(runs).set_index("model")
    x = runs[runs.model == "a"].pos_rms_m.to_numpy()
    lo, hi = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert s.loc["a", "pos_rms_m_mean"] == pytest.approx(x.mean())
    assert s.loc["a", "pos_rms_m_ci95_lo"] == pytest.approx(lo)
    assert s.loc["a", "pos_rms_m_ci95_hi"] == pytest.approx(hi)


def test_compare_is_the_paired_t_test(rng):
    runs = _runs(rng)
    c = montecarlo.compare_table(runs, [("b", "a")]).iloc[0]
    a = runs[runs.model == "a"].pos_rms_m.to_numpy()
    b = runs[runs.model == "b"].pos_rms_m.to_numpy()
    assert c.mean_diff == pytest.approx(np.mean(b - a))
    assert c.p_value == pytest.approx(stats.ttest_rel(b, a).pvalue)
    assert c.p_wilcoxon == pytest.approx(stats.wilcoxon(b - a).pvalue)
    assert c.ci95_lo < 0.3 < c.ci95_hi


def test_diverged_runs_are_counted_and_left_out(rng):
    runs = _runs(rng)
    runs.loc[(runs.model == "a") & (runs.seed == 0), ["diverged", "pos_rms_m"]] = [True, 1e6]
    s = montecarlo.summary_table(runs).set_index("model")
    assert s.loc["a", "n_diverged"] == 1 and s.loc["a", "pos_rms_m_mean"] < 10
    c = montecarlo.compare_table(runs, [("b", "a")]).iloc[0]
    assert c.n_pairs == 11


def test_atomic_save_and_load(tmp_path):
    res = {"row": {"model": "m6", "seed": 0, "pos_rms_m": 0.1}, "series": {"t_s": np.arange(3.0)}}
    p = tmp_path / "runs" / "m6_run00000.npz"
    montecarlo.save_result(p, res, "abc")
    back = montecarlo.load_result(p)
    assert back["fingerprint"] == "abc" and back["row"] == res["row"]
    np.testing.assert_array_equal(back["series"]["t_s"], np.arange(3.0))
    assert [q.name for q in p.parent.iterdir()] == [p.name]
    p.write_bytes(b"garbage")
    assert montecarlo.load_result(p) is None
