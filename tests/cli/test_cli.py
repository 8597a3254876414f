"""The command line: a bad argument is one line and exit status 2."""

import subprocess

from ..runs import cli_command


def test_bad_run_arguments_are_one_line():
    for args, needle in [
        (["--preset", "huge"], "--preset"),
        (["--preset", "smoke", "--methods", "magic"], "unknown method 'magic'"),
        (["--preset", "smoke", "--tasks", "fly"], "unknown task 'fly'"),
        (["--preset", "smoke", "--address", "auto"], "--address auto names a Ray cluster"),
    ]:
        result = subprocess.run(
            cli_command("run", *args, "--out", "/tmp/never-written"),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode == 2 and result.stderr.count("\n") == 1 and needle in result.stderr, (
            result.stderr
        )
