"""The report's robust statistics (``report/robust.py``) against hand-computed cases and
known distributions, the per-step scale against sums / steps, and the new files of a report
on a real (tiny) sweep."""

import time

import numpy as np
import pytest
from scipy import stats
from test_report import read_csv, swept_store

from dualctrl_sim.experiments.report import robust, write_report
from dualctrl_sim.experiments.report.base import load_sweeps
from dualctrl_sim.experiments.report.scores import POOLED, ROBUST_CSV
from dualctrl_sim.experiments.store import ResultsStore

SPEC = """
[sweep]
name = "tiny"
description = "two planners, two noise levels, steps differing between them"
seed = 5
trials = 4
planners = ["mpc-oracle", "mpc"]
paper_figure = "noise"

[[conditions]]
name = "quiet"
process_noise = 0.005
steps = 4

[[conditions]]
name = "noisy"
process_noise = 0.03
steps = 6
"""

# -- the interquartile mean ----------------------------------------------------------------


def test_iqm_of_a_hand_case_is_the_mean_of_its_middle_half():
    # 8 values: the lowest two and the highest two are trimmed, whatever their size
    values = np.array([-1000.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 1e6])
    assert robust.iqm(values) == pytest.approx((2 + 3 + 4 + 5) / 4)
    assert robust.iqm(np.array([[1.0, 2, 3, 4], [0, 0, 10, 10]]), axis=1) == pytest.approx(
        [2.5, 5.0]
    )


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7, 10, 101])
def test_iqm_cuts_as_scipy_trim_mean(n):
    values = np.random.default_rng(n).standard_t(2, (3, n))
    assert robust.iqm(values, axis=1) == pytest.approx(stats.trim_mean(values, 0.25, axis=1))
    assert robust.iqm(values[0]) == pytest.approx(stats.trim_mean(values[0], 0.25))


def test_iqm_of_known_distributions():
    rng = np.random.default_rng(0)
    assert robust.iqm(rng.normal(3.0, 2.0, 200_000)) == pytest.approx(3.0, abs=0.02)
    # uniform on [0, 1]: the middle half is uniform on [1/4, 3/4], mean 1/2
    assert robust.iqm(rng.uniform(0.0, 1.0, 200_000)) == pytest.approx(0.5, abs=0.003)
    # exponential(1): the mean of the middle half, from its quantiles, far below the mean's 1
    q1, q3 = np.log(4 / 3), np.log(4)
    truth = (stats.expon.expect(lambda x: x, lb=q1, ub=q3)) / 0.5
    assert robust.iqm(rng.exponential(1.0, 400_000)) == pytest.approx(truth, abs=0.01)


def test_bootstrap_interval_covers_the_truth_and_shrinks_with_n():
    rng = np.random.default_rng(1)
    widths, covered = [], 0
    for n in (50, 200, 800):
        width = 0.0
        for _ in range(10):  # a mean over samples, so that one sample's luck does not decide
            value, low, high = robust.iqm_interval(rng.normal(0.0, 1.0, n))
            assert low < value < high
            width += (high - low) / 10
        widths.append(width)
    # like 1 / sqrt(n): each fourfold n about halves the width
    assert widths[0] > widths[1] > widths[2]
    assert 2.8 < widths[0] / widths[2] < 5.7
    # coverage over repeated samples of a known distribution: about 95%
    for _ in range(100):
        _, low, high = robust.iqm_interval(rng.normal(0.0, 1.0, 60), rng=rng)
        covered += low <= 0.0 <= high
    assert 88 <= covered <= 100


def test_stratified_resamples_keep_each_stratum_and_its_size():
    strata = np.array([2, 0, 2, 1, 0, 2, 2])
    picks = robust.resample_indices(strata, resamples=500)
    assert picks.shape == (500, strata.size)
    assert np.array_equal(strata[picks], np.broadcast_to(strata, picks.shape))
    # every value of a stratum is drawn, none from elsewhere
    assert set(np.unique(picks[:, strata == 2])) == {0, 2, 5, 6}
    # a stratum of one value is drawn as itself in every resample
    assert np.all(picks[:, 3] == 3)


def test_stratified_bootstrap_ignores_the_spread_between_strata():
    # two conditions far apart: resampled whole, the pooled IQM would swing with how many
    # of each a resample drew; stratified, every resample keeps 50 of each
    rng = np.random.default_rng(2)
    values = np.concatenate([rng.normal(0, 1, 50), rng.normal(100, 1, 50)])
    strata = np.repeat([0, 1], 50)
    _, low, high = robust.iqm_interval(values, strata)
    _, plain_low, plain_high = robust.iqm_interval(values)
    assert high - low < 0.25 * (plain_high - plain_low)


def test_bootstrap_iqms_are_those_of_the_resamples():
    # the interval comes from counts of draws, not from sorting each resample: it must be
    # the percentile interval of trim_mean over the very same resamples
    rng = np.random.default_rng(8)
    values = np.round(rng.standard_t(2, 91), 1)  # heavy tails and ties
    strata = rng.integers(0, 4, 91)
    picks = robust.resample_indices(strata, resamples=300, rng=11)
    means = stats.trim_mean(values[picks], 0.25, axis=1)
    _, low, high = robust.iqm_interval(values, strata, resamples=300, rng=11)
    assert (low, high) == pytest.approx(tuple(np.percentile(means, [2.5, 97.5])), abs=1e-12)


def test_kept_and_fresh_resamples_are_the_same(monkeypatch):
    values = np.random.default_rng(9).normal(size=64)
    kept = robust.iqm_interval(values, rng=5)
    monkeypatch.setattr(robust, "CACHED_DRAWS", 0)  # every matrix drawn afresh
    assert robust.iqm_interval(values, rng=5) == kept


def test_bootstrap_is_seeded():
    values = np.random.default_rng(3).normal(size=40)
    assert robust.iqm_interval(values) == robust.iqm_interval(values)
    assert robust.iqm_interval(values) != robust.iqm_interval(values, rng=1)


def test_empty_input_is_nan():
    assert all(np.isnan(robust.iqm_interval(np.array([]))))
    assert all(np.isnan(robust.probability_of_improvement(np.array([]), np.array([]))))


# -- the probability of improvement ----------------------------------------------------------


def test_probability_of_improvement_of_a_paired_hand_case_with_ties():
    x = np.array([5.0, 3.0, 2.0, 7.0, 1.0])
    y = np.array([4.0, 3.0, 6.0, 7.0, 0.0])
    # wins on trials 0 and 4, ties on 1 and 3 (1/2 each), a loss on 2: (2 + 1) / 5
    p, low, high = robust.probability_of_improvement(x, y)
    assert p == pytest.approx(0.6)
    assert 0.0 <= low <= p <= high <= 1.0
    # paired, not all pairs: sorting x would change an unpaired P but changes this one
    assert robust.probability_of_improvement(np.sort(x), y)[0] == pytest.approx(0.2)
    # its complement
    assert robust.probability_of_improvement(y, x)[0] == pytest.approx(0.4)


def test_pooled_probability_is_the_mean_of_the_conditions():
    x = np.array([1.0, 1.0, 1.0, 1.0, 0.0, 0.0])
    y = np.zeros(6)
    strata = np.array([0, 0, 0, 0, 1, 1])  # P = 1 in the first, 1/2 (ties) in the second
    p, low, high = robust.probability_of_improvement(x, y, strata)
    assert p == pytest.approx(0.75)  # not the pooled 5/6
    assert low == high == pytest.approx(0.75)  # no resample can change either condition


def test_probability_interval_of_a_known_shift():
    # x - y ~ N(0.5, 1) per pair: P(x > y) = Phi(0.5)
    rng = np.random.default_rng(4)
    y = rng.normal(0, 1, 2000)
    x = y + rng.normal(0.5, 1.0, 2000)
    _, low, high = robust.probability_of_improvement(x, y)
    assert low < stats.norm.cdf(0.5) < high and high - low < 0.05


# -- performance profiles --------------------------------------------------------------------


def test_performance_profile_of_a_hand_case():
    values = np.array([3.0, 1.0, 2.0, 2.0])
    profile = robust.performance_profile(values, np.array([0.0, 1.0, 1.5, 2.0, 3.0]))
    assert profile == pytest.approx([1.0, 0.75, 0.75, 0.25, 0.0])  # strictly above


def test_profile_band_brackets_the_profile():
    rng = np.random.default_rng(5)
    values = rng.normal(0, 1, 300)
    grid = np.linspace(-2, 2, 41)
    profile, low, high = robust.profile_band(values, grid, np.repeat([0, 1, 2], 100))
    assert profile == pytest.approx(1 - stats.norm.cdf(grid), abs=0.1)
    assert np.all(low <= profile + 1e-12) and np.all(profile <= high + 1e-12)
    assert np.all(np.diff(profile) <= 0)
    # the band from counts times indicators equals the one from each resample's profile
    strata = np.repeat([0, 1, 2], 100)
    picks = robust.resample_indices(strata, resamples=40, rng=7)
    direct = [robust.performance_profile(values[row], grid) for row in picks]
    _, low, high = robust.profile_band(values, grid, strata, resamples=40, rng=7)
    assert low == pytest.approx(np.percentile(direct, 2.5, axis=0), abs=1e-12)
    assert high == pytest.approx(np.percentile(direct, 97.5, axis=0), abs=1e-12)


def test_bootstrap_is_vectorised():
    values = np.random.default_rng(6).normal(size=200)
    start = time.perf_counter()
    for _ in range(50):  # 50 groups of a large report
        robust.iqm_interval(values)
        robust.probability_of_improvement(values, values[::-1])
    assert time.perf_counter() - start < 2.0


# -- the report ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    """A real results store: a tiny sweep whose conditions differ in their steps."""
    return swept_store(tmp_path_factory.mktemp("store"), SPEC, 16)


@pytest.fixture(scope="module")
def report(store_path, tmp_path_factory):
    return write_report(store_path, tmp_path_factory.mktemp("report"))


def test_per_step_scale_is_the_sum_over_the_scenario_steps(store_path):
    with ResultsStore(store_path, create=False) as store:
        (sweep,) = load_sweeps(store)
    steps = {c["name"]: c["scenario"]["steps"] for c in sweep.spec["conditions"]}
    assert steps == {"quiet": 4, "noisy": 6}
    for i, row in enumerate(sweep.rows):
        assert sweep.per_step[i] == pytest.approx(row["total_reward"] / steps[row["condition"]])
        assert sweep.per_step[i] == pytest.approx(row["rewards"].mean())


def test_report_writes_the_robust_table_and_profiles(report, store_path):
    assert report["robust"].name == "robust.csv"
    assert report["profile_tiny"].read_bytes().startswith(b"\x89PNG")
    rows = read_csv(report["robust"])
    assert list(rows[0]) == list(ROBUST_CSV)
    assert {(r["condition"], r["planner"]) for r in rows} == {
        (c, p) for c in ("quiet", "noisy", POOLED) for p in ("mpc-oracle", "mpc")
    }
    with ResultsStore(store_path, create=False) as store:
        episodes = store.episodes()
    for row in rows:
        if row["condition"] == POOLED:
            continue
        key = (row["condition"], row["planner"])
        mine = [e for e in episodes if (e["condition"], e["planner"]) == key]
        totals = np.array([e["total_reward"] for e in mine])
        assert int(row["n"]) == 4
        assert float(row["iqm"]) == pytest.approx(stats.trim_mean(totals, 0.25))
        assert float(row["iqm_low"]) <= float(row["iqm"]) <= float(row["iqm_high"])
        steps = 4 if row["condition"] == "quiet" else 6
        assert float(row["iqm_per_step"]) == pytest.approx(float(row["iqm"]) / steps)
        if row["planner"] == "mpc":
            assert row["p_improve_vs_mpc"] == "" and row["paired_trials"] == "0"
        else:
            base = {e["trial"]: e["total_reward"] for e in episodes
                    if (e["condition"], e["planner"]) == (row["condition"], "mpc")}  # fmt: skip
            expected = np.mean([robust.wins(e["total_reward"], base[e["trial"]]) for e in mine])
            assert float(row["p_improve_vs_mpc"]) == pytest.approx(expected)
            assert row["paired_trials"] == "4"
    text = report["report"].read_text()
    assert "### tiny: robust statistics" in text and "](profile_tiny.png)" in text
    assert "P(J_p > J_mpc)" in text and "robust.csv" in text
    # the paper's figure sweeps another field: its own panel, our per-step scale
    assert "a panel of their own with the same y axis" in text and "mpc per step" in text


def test_report_regenerates_the_same_statistics(report, store_path, tmp_path):
    again = write_report(store_path, tmp_path / "again")
    assert again["robust"].read_bytes() == report["robust"].read_bytes()
