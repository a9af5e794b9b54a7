"""Statistics on hand-computed values: mean/std, bootstrap CIs, IQM, stratified bootstrap, decay."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sarl.report import stats


def test_mean_std_uses_sample_std():
    m, s = stats.mean_std([1.0, 2.0, 3.0, 4.0])
    assert m == 2.5
    # sum of squared deviations = 2.25 + 0.25 + 0.25 + 2.25 = 5; / (n - 1) = 5 / 3
    assert s == pytest.approx(math.sqrt(5.0 / 3.0))
    assert stats.mean_std([1.0, 2.0, 3.0, 4.0], ddof=0)[1] == pytest.approx(math.sqrt(5.0 / 4.0))


def test_mean_std_single_seed_and_nan():
    m, s = stats.mean_std([7.0])
    assert m == 7.0 and math.isnan(s)
    m, s = stats.mean_std([1.0, float("nan"), 3.0])
    assert m == 2.0 and s == pytest.approx(math.sqrt(2.0))
    assert all(math.isnan(v) for v in stats.mean_std([]))


def test_iqm_is_trimmed_mean_of_the_middle_half():
    assert stats.iqm(np.arange(1, 9)) == 4.5  # cut 2 each side: mean(3, 4, 5, 6)
    # outliers are cut: sorted [0, 1, 2, 3, 4, 5, 6, 100] -> mean(2, 3, 4, 5)
    assert stats.iqm([100, 0, 1, 2, 3, 4, 5, 6]) == 3.5
    # a runs x tasks matrix is flattened: [[1, 10], [2, 20], [3, 30], [4, 40]] -> [1,2,3,4,10,20,30,40]
    matrix = np.array([[1, 10], [2, 20], [3, 30], [4, 40]])
    assert stats.iqm(matrix) == pytest.approx((3 + 4 + 10 + 20) / 4)
    # n = 5: int(1.25) = 1 cut each side
    assert stats.iqm([30, 60, 30, 100, 200]) == pytest.approx((30 + 60 + 100) / 3)


def test_stratified_bootstrap_resamples_within_tasks():
    # Every resample keeps two runs of each task; IQM of [0, 0, 100, 100]-like draws is always
    # 50 (the middle two are one 0 and one 100), so the CI collapses on 50. A bootstrap pooling
    # both tasks would produce draws like [0, 0, 0, 0] and a wide interval.
    point, lo, hi = stats.stratified_bootstrap_ci([[0.0, 0.0], [100.0, 100.0]], reps=500, seed=3)
    assert (point, lo, hi) == (50.0, 50.0, 50.0)


def test_stratified_bootstrap_interval_on_one_task():
    # One task, runs [0, 10]: resampled means are 0, 5, 10 with probability 1/4, 1/2, 1/4, so the
    # 2.5% and 97.5% quantiles are 0 and 10 (n=2: IQM cuts nothing).
    point, lo, hi = stats.stratified_bootstrap_ci([[0.0, 10.0]], reps=4000, seed=0)
    assert (point, lo, hi) == (5.0, 0.0, 10.0)
    # seeded: same seed, same interval
    assert stats.stratified_bootstrap_ci(
        [[1.0, 5.0, 9.0]], reps=200, seed=7
    ) == stats.stratified_bootstrap_ci([[1.0, 5.0, 9.0]], reps=200, seed=7)


def test_stratified_bootstrap_mean_statistic_and_empty():
    point, lo, hi = stats.stratified_bootstrap_ci([[2.0, 2.0], [4.0]], statistic=np.mean, reps=50)
    assert (point, lo, hi) == pytest.approx((8.0 / 3.0, 8.0 / 3.0, 8.0 / 3.0))
    assert all(math.isnan(v) for v in stats.stratified_bootstrap_ci([[], [float("nan")]]))


def test_bootstrap_mean_ci_per_frame():
    # Column 0: seeds [15, 5, 10] -> mean 10; a resample of 3 is all-5 (or all-15) with probability
    # 1/27 = 3.7% > 2.5%, so the 95% interval is exactly [5, 15].
    # Column 1: constant -> degenerate interval. Column 2: one seed missing -> mean over two.
    curves = np.array([[15.0, 4.0, 1.0], [5.0, 4.0, np.nan], [10.0, 4.0, 3.0]])
    mean, lo, hi = stats.bootstrap_mean_ci(curves, reps=4000, seed=1)
    assert mean.tolist() == [10.0, 4.0, 2.0]
    assert lo.tolist()[:2] == [5.0, 4.0] and hi.tolist()[:2] == [15.0, 4.0]
    assert lo[2] == 1.0 and hi[2] == 3.0


def test_decay_ratio_and_paired_ci():
    assert stats.decay_ratio(90.0, 50.0) == pytest.approx(40.0 / 90.0)
    assert math.isnan(stats.decay_ratio(0.0, 10.0))
    assert math.isnan(stats.decay_ratio(-5.0, 10.0))
    # unseen = half of train for every seed: every paired resample gives rho = 0.5 exactly
    rho, lo, hi = stats.decay_bootstrap_ci([10.0, 40.0, 100.0], [5.0, 20.0, 50.0], reps=300)
    assert (rho, lo, hi) == pytest.approx((0.5, 0.5, 0.5))
    # ratio of means, not mean of ratios: (30 - 15) / 30 = 0.5 although per-seed rhos are 0 and 0.75
    rho, _, _ = stats.decay_bootstrap_ci([20.0, 40.0], [20.0, 10.0], reps=10)
    assert rho == pytest.approx(0.5)
    with pytest.raises(ValueError, match="pair"):
        stats.decay_bootstrap_ci([1.0], [1.0, 2.0])
