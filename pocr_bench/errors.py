"""Errors that reach the user as one line and exit status 2."""


class UsageError(Exception):
    """Bad input: the message names the problem and the fix."""
