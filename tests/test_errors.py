"""The errors that reach the user as one line: SIGTERM passes every ``except Exception``."""

import pytest

from pocr_bench.errors import RunsLost, Terminated, UsageError


def test_sigterm_passes_the_handlers_that_catch_exceptions_and_the_others_do_not():
    def swallowed(error):
        try:
            raise error
        except Exception:
            return True

    assert swallowed(UsageError("bad input")) and swallowed(RunsLost("lost"))
    with pytest.raises(Terminated):
        swallowed(Terminated())
    assert not issubclass(Terminated, Exception) and issubclass(Terminated, BaseException)
