"""Configuration sections that check their own fields: one line naming the key of a bad value."""

import dataclasses

import pytest

from pocr_bench.errors import UsageError
from pocr_bench.fields import Checked, one_of, ranged


@dataclasses.dataclass(frozen=True)
class _Section(Checked):
    section = "demo"
    steps: int = ranged(10, 1, 100_000)
    mode: str = one_of("fast", "fast", "exact")
    low: int = 0

    def check(self):
        if self.low > self.steps:
            raise UsageError(f"{self.section}.low = {self.low}: above demo.steps")


def test_a_field_s_declared_range_and_choices_are_checked_where_the_section_is_built():
    assert _Section().steps == 10 and _Section(mode="exact").mode == "exact"
    assert dataclasses.fields(_Section)[0].metadata["range"] == (1, 100_000)
    with pytest.raises(UsageError, match=r"^demo\.steps = 0: must be in 1\.\.100,000$"):
        _Section(steps=0)
    with pytest.raises(UsageError, match=r"^demo\.mode = 'slow': choose one of fast, exact$"):
        _Section(mode="slow")


def test_a_section_s_own_rule_runs_after_its_fields_are_checked():
    with pytest.raises(UsageError, match="demo.low = 20: above demo.steps"):
        _Section(low=20)
    with pytest.raises(UsageError, match="demo.steps = -1"):  # the field first, then the rule
        _Section(steps=-1, low=20)
