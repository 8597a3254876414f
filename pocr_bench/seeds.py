"""Episode seeds: which scene each collection attempt and each evaluation episode resets to.

Every seed a simulator is reset with comes from here, so that no evaluation scene is ever a
training scene.
"""

from __future__ import annotations

from .errors import UsageError

# Seeds (training and collection) stay in 0..MAX_SEED: a collection's attempt seeds S * 100000 + j
# must fit the int64 that HDF5 attributes hold.
MAX_SEED = 10**9
# Episode seeds. Attempt j of collection seed S resets with S * SEED_STRIDE + j, j < SEED_STRIDE;
# evaluation episode i with EVAL_SEED_BASE + i, i < SEED_STRIDE: the block of collection seed
# EVAL_COLLECTION_SEED, which no collection may use, so a policy is never evaluated on a scene it
# was trained on.
SEED_STRIDE = 100_000
EVAL_SEED_BASE = 1_000_000
EVAL_COLLECTION_SEED = EVAL_SEED_BASE // SEED_STRIDE


def check_collection_seed(seed: int, name: str = "--seed") -> None:
    if not 0 <= seed <= MAX_SEED:
        raise UsageError(f"{name} = {seed}: must be in 0..{MAX_SEED}")
    if seed == EVAL_COLLECTION_SEED:
        raise UsageError(
            f"{name} = {seed}: its episodes' seeds are the evaluation's ({EVAL_SEED_BASE:,} + i), so "
            "the policies would be evaluated on the scenes they trained on; choose another seed"
        )
