"""Configuration sections that check their own fields: each range or set of choices is declared
on the field itself, and a section's other rules sit in its ``check``, so a value no run can use
fails where it is built (a preset, ``--set``, a row read back), with one line naming its key."""

from __future__ import annotations

import dataclasses
import typing

from .errors import UsageError


def ranged(default, low, high, **metadata):
    """A field whose value must lie in ``low..high``."""
    return dataclasses.field(default=default, metadata={**metadata, "range": (low, high)})


def one_of(default, *choices, **metadata):
    """A field whose value must be one of ``choices``."""
    return dataclasses.field(default=default, metadata={**metadata, "choices": choices})


class Checked:
    """Mixin for a frozen dataclass section: its fields' declared ranges and choices are checked
    on construction, then :meth:`check`; ``section`` names the keys in the messages."""

    section: typing.ClassVar[str]

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value, key = getattr(self, f.name), f"{self.section}.{f.name}"
            if "choices" in f.metadata and value not in f.metadata["choices"]:
                raise UsageError(f"{key} = {value!r}: choose one of {', '.join(f.metadata['choices'])}")
            if "range" in f.metadata:
                low, high = f.metadata["range"]
                if not low <= value <= high:
                    raise UsageError(f"{key} = {value!r}: must be in {low}..{high:,}")
        self.check()

    def check(self) -> None:
        """The section's rules beyond one field's range (none by default)."""
