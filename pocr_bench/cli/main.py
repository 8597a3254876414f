"""The ``pocr-bench`` command line: parse, call the library, report one line on bad input.

Each command's arguments and its call live together, in the module of its kind: ``data`` (tasks
and demos), ``checks`` (segcheck, parity, diagnose), ``study`` (run, explain) and ``machine``
(setup, methods, weights); ``values`` holds the argument types they share.
"""

from __future__ import annotations

import argparse
import errno
import os
import signal
import sys

from ..bench import loopback
from ..errors import RunsLost, Terminated, UsageError
from . import checks, data, machine, study
from .values import Parser


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="pocr-bench",
        description="Pre-trained object-centric representations for robot manipulation, benchmarked.",
    )
    commands = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for kind in (data, machine, checks, study):
        kind.add_commands(commands)
    return parser


WRITES_THE_CACHE = ("setup", "parity", "collect", "segcheck", "run", "diagnose", "explain")


def _check_the_cache() -> None:
    """The shared cache (meshes, Vulkan, screening models) is written by every command that builds
    a scene; a place that cannot take it fails now, not inside the first scene."""
    # start-up: only the commands that write the cache load these (the assets: trimesh)
    from ..assets import cache_dir  # noqa: PLC0415
    from ..io import unwritable_reason  # noqa: PLC0415

    reason = unwritable_reason(cache_dir())
    if reason:
        raise UsageError(
            f"the cache folder {cache_dir()} cannot be used: {reason}: set POCR_CACHE_DIR to a writable folder"
        )


def _terminate(signum, frame):
    raise Terminated()


def _os_error_fix(number: int | None) -> str:
    """What to do about an OS error met while working, by its kind."""
    if number == errno.ENOENT:
        return "a file or folder it needs is missing: check the path (was it moved or deleted?)"
    if number in (errno.ENOSPC, errno.EDQUOT):
        return "free the space or choose another place"
    if number in (errno.EACCES, errno.EPERM, errno.EROFS):
        return "choose a writable place"
    return "check the path and the disk"


def main(argv: list[str] | None = None) -> int:

    if os.environ.get(loopback.ENTERED) == "1" and os.getpid() == 1:
        loopback.bring_up_loopback()  # the first process of the runner's namespace: see bench/loopback.py
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        args = build_parser().parse_args(argv)
        args.argv = list(sys.argv[1:] if argv is None else argv)
        if args.command in WRITES_THE_CACHE:
            _check_the_cache()
        return args.handler(args)
    except Terminated:
        print("pocr-bench: terminated", file=sys.stderr)
        return 143
    except UsageError as error:
        print(f"pocr-bench: error: {error}", file=sys.stderr)
        return 2
    except RunsLost as error:
        print(f"pocr-bench: error: {error}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # output piped into a pager or head that closed early
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("pocr-bench: interrupted", file=sys.stderr)
        return 130
    except OSError as error:  # a full disk, a read-only folder, ... met while working
        where = f"{error.filename}: " if error.filename else ""
        name = errno.errorcode.get(error.errno, "") if error.errno else ""
        print(
            f"pocr-bench: error: {where}{error.strerror or error}{f' ({name})' if name else ''}: "
            f"{_os_error_fix(error.errno)}, then run the command again",
            file=sys.stderr,
        )
        return 2
    finally:
        signal.signal(signal.SIGTERM, previous)
