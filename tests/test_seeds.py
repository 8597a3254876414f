"""Episode seeds: no evaluation scene is a training scene, and every seed fits HDF5's int64."""

import numpy as np
import pytest

from pocr_bench.demos.dataset import episode_seed
from pocr_bench.errors import UsageError
from pocr_bench.learn.evaluate import evaluation_seeds
from pocr_bench.seeds import (
    EVAL_COLLECTION_SEED,
    EVAL_SEED_BASE,
    MAX_SEED,
    SEED_STRIDE,
    check_collection_seed,
)


def test_collection_and_evaluation_seeds_are_disjoint_by_construction():
    evaluation = set(evaluation_seeds(SEED_STRIDE))
    for seed in (0, 1, 9, 11, 10**9):
        attempts = {episode_seed(seed, j) for j in (0, 1, SEED_STRIDE - 1)}
        assert not attempts & evaluation, seed
    with pytest.raises(ValueError, match="in the evaluation's seeds"):
        episode_seed(10, 0)
    with pytest.raises(ValueError, match="in the evaluation's seeds"):
        episode_seed(9, SEED_STRIDE)  # would be the first evaluation seed
    with pytest.raises(ValueError, match="at most 100000 have seeds of their own"):
        evaluation_seeds(SEED_STRIDE + 1)


def test_a_collection_seed_is_checked_against_its_range_and_the_evaluation_s_block():
    check_collection_seed(0)
    check_collection_seed(MAX_SEED)
    for seed in (-1, MAX_SEED + 1):
        with pytest.raises(UsageError, match=rf"--seed = {seed}: must be in 0\.\.{MAX_SEED}"):
            check_collection_seed(seed)
    with pytest.raises(
        UsageError, match="data.collection_seed = 10: its episodes' seeds are the evaluation's"
    ):
        check_collection_seed(EVAL_COLLECTION_SEED, "data.collection_seed")
    assert EVAL_COLLECTION_SEED * SEED_STRIDE == EVAL_SEED_BASE  # the block the evaluation resets in
    assert (MAX_SEED + 1) * SEED_STRIDE < np.iinfo(np.int64).max
