"""Interval estimates: the mean over seeds, the interval resampling seeds and rollouts, and
the one resampling rollouts alone."""

import numpy as np
import pytest

from pocr_bench.bench import stats
from pocr_bench.bench.stats import estimate, paired_difference, pooled_estimate


def test_estimate_is_the_mean_of_seed_means_with_its_standard_error():
    result = estimate([[1] * 8 + [0] * 2, [1] * 6 + [0] * 4, [1] * 7 + [0] * 3])
    assert result.mean == pytest.approx(0.7) and result.se == pytest.approx(
        np.std([0.8, 0.6, 0.7], ddof=1) / np.sqrt(3)
    )
    assert result.low < 0.7 < result.high and result.seeds == 3 and result.rollouts == 10
    assert result.percent().startswith("70.0 ± 5.8 [")


def test_more_rollouts_narrow_the_interval_and_constant_outcomes_have_none():
    rng = np.random.default_rng(0)
    few = estimate([rng.integers(0, 2, 10) for _ in range(3)])
    many = estimate([rng.integers(0, 2, 200) for _ in range(3)])
    assert many.high - many.low < few.high - few.low
    assert estimate([[1] * 5, [1] * 5]).low == estimate([[1] * 5, [1] * 5]).high == 1.0


def test_the_bootstrap_is_seeded():
    data = [[1, 0, 1, 1, 0], [0, 0, 1, 0, 1]]
    assert estimate(data) == estimate(data)


def test_a_difference_is_of_the_sides_means_over_their_own_seeds():
    a = {0: [1, 1, 1, 1], 1: [1, 1, 0, 1], 2: [1, 1, 1, 1]}
    b = {0: [0, 1, 0, 1], 1: [0, 1, 0, 1]}
    difference = paired_difference(a, b)
    assert difference.mean == pytest.approx(11 / 12 - 0.5)
    assert difference.seed_means == pytest.approx((0.5, 0.25))  # seed i against seed i, for agreement
    assert paired_difference(a, {}) is None


def test_the_interval_holds_the_seeds_spread_and_the_rollouts_alone_do_not():
    """Three seeds at 90, 50 and 10 %: the rollouts alone give a narrow interval around 50 %;
    resampling the seeds as well spans most of 10..90."""
    spread = [[1] * 45 + [0] * 5, [1] * 25 + [0] * 25, [1] * 5 + [0] * 45]
    result = estimate(spread)
    assert result.mean == pytest.approx(0.5)
    assert result.rollouts_high - result.rollouts_low < 0.2
    assert result.low < 0.25 and result.high > 0.75
    # Three seeds with the same outcomes on the same scenes know no more of the scenes than one
    # seed does: the scenes are drawn once for all seeds.
    agreeing, one = estimate([[1] * 25 + [0] * 25] * 3), estimate([[1] * 25 + [0] * 25])
    assert (agreeing.low, agreeing.high) == pytest.approx((one.low, one.high))
    assert agreeing.rollouts_high - agreeing.rollouts_low < one.high - one.low


def test_the_same_rows_give_the_same_intervals_and_leave_numpy_s_generator_alone():
    stats._seed_draws.cache_clear()  # else an earlier test's draws are reused and rliable never draws
    data = [[1, 0, 1, 1, 0], [0, 0, 1, 0, 1]]
    np.random.seed(7)
    before = np.random.random()
    np.random.seed(7)
    first = estimate(data)
    assert np.random.random() == before  # rliable's draws from the global generator are put back
    assert estimate(data) == first


def test_the_pooled_estimate_weighs_tasks_equally_and_on_one_task_is_the_task_s():
    rng = np.random.default_rng(0)
    one = [rng.integers(0, 2, 50) for _ in range(3)]
    alone, pooled = estimate(one), pooled_estimate({"a": one})
    assert (pooled.mean, pooled.low, pooled.high) == pytest.approx((alone.mean, alone.low, alone.high))
    # A task with one seed weighs as much as a task with three.
    mixed = pooled_estimate({"a": [[1] * 10] * 3, "b": [[0] * 10]})
    assert mixed.mean == pytest.approx(0.5) and mixed.seed_means == (1.0, 0.0)
    # More tasks of the same noise narrow the interval.
    many = pooled_estimate({t: [rng.integers(0, 2, 50) for _ in range(3)] for t in "abcdefg"})
    assert many.high - many.low < pooled.high - pooled.low


def test_a_pooled_share_pools_the_trials_of_every_task_and_seed_drawn():
    assert stats.pooled_share_interval({}) is None
    assert stats.pooled_share_interval({"close_box": [[], []]}) is None
    # A task whose seeds all fix every trial and one whose seeds fix none, each resampled on its
    # own: every resample pools 60 hits of 120 trials, never another task's seeds.
    low, high = stats.pooled_share_interval({"a": [[True] * 20] * 3, "b": [[False] * 20] * 3})
    assert low == high == 0.5
    # Seeds with no trials weigh nothing; the same strata give the same interval.
    strata = {"a": [[True, False, True], []], "b": [[False, False, True, True]]}
    assert stats.pooled_share_interval(strata) == stats.pooled_share_interval(strata)
    low, high = stats.pooled_share_interval(strata)
    assert 0.0 <= low < 4 / 7 < high <= 1.0


def test_a_pooled_estimate_has_a_standard_error_over_its_tasks_and_none_over_one():
    seeds = [[1] * 8 + [0] * 2, [1] * 6 + [0] * 4, [1] * 7 + [0] * 3]
    one = pooled_estimate({"a": seeds})
    assert one.seeds == 3 and one.se == 0.0
    assert "±" not in one.percent()  # not '± 0.0': one task has no spread over tasks
    two = pooled_estimate({"a": seeds, "b": [[1] * 10] * 3})
    assert two.se == pytest.approx(np.std([0.7, 1.0], ddof=1) / np.sqrt(2))
    assert two.percent().startswith("85.0 ± 15.0 [")
