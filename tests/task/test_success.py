"""The success conditions: each one a task file can name is implemented, once."""

from pocr_bench.task.spec import CONDITIONS
from pocr_bench.task.success import CONDITION_FUNCTIONS


def test_vocabulary_is_implemented_once():
    assert set(CONDITIONS) == set(CONDITION_FUNCTIONS)
