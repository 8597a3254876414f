"""Errors that reach the user as one line: bad input (exit status 2), runs lost with their
workers (1), and SIGTERM (143)."""


class UsageError(Exception):
    """Bad input: the message names the problem and the fix."""


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every ``finally`` cleans up as on Ctrl-C. Like
    ``KeyboardInterrupt`` it is no ``Exception``: libraries that catch those (rerun turns them
    into warnings while logging) let it pass."""


class RunsLost(Exception):
    """Runs whose worker processes died (killed, out of memory) before they finished; the
    message names each and says how to redo them."""
