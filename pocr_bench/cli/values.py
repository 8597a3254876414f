"""The command line's argument types and the arguments several commands share: each value is
checked as it is parsed, so bad input is one line and exit status 2 before any work starts."""

from __future__ import annotations

import argparse
import importlib
import shlex
from pathlib import Path

from ..errors import UsageError
from ..seeds import MAX_SEED


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line and exit status 2, as for every other bad input
        raise UsageError(f"{message} (see `{self.prog} --help`)")


def int_at_least(minimum: int, what: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}")
        return value

    return parse


positive_int = int_at_least(1, "positive")

nonnegative_int = int_at_least(0, "non-negative")


def seed_number(text: str) -> int:
    value = nonnegative_int(text)
    if value > MAX_SEED:
        raise argparse.ArgumentTypeError(f"a seed is in 0..{MAX_SEED}, got {text}")
    return value


def image_side(text: str) -> int:
    from ..config import IMAGE_SIZES  # noqa: PLC0415 (start-up: the configurations, with numba, load only to check it)

    value = positive_int(text)
    if not IMAGE_SIZES[0] <= value <= IMAGE_SIZES[1]:
        raise argparse.ArgumentTypeError(
            f"image size must be in {IMAGE_SIZES[0]}..{IMAGE_SIZES[1]}, got {value}"
        )
    return value


def port_number(text: str) -> int:
    value = positive_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"a port is in 1..65535, got {value}")
    return value


def one_of(kind: str, names):
    """A value checked against ``names()`` (a registry's or the presets'), looked up only when the
    argument is given, so that ``--help`` imports none of the parts."""

    def parse(text: str) -> str:
        choices = tuple(names())
        if text not in choices:
            raise argparse.ArgumentTypeError(
                f"unknown {kind} {text!r}: choose one of {', '.join(choices)} (`pocr-bench methods` lists them)"
            )
        return text

    return parse


def registered(registry_name: str, kind: str):
    def names():
        from .. import registry  # noqa: PLC0415 (start-up: `--help` imports no registry)

        return getattr(registry, registry_name).names()

    return one_of(kind, names)


def bench_names(module: str, attribute: str):
    """Names a bench module defines, read when a command needs them (so `--help` stays light)."""

    def names():
        return getattr(importlib.import_module(f"pocr_bench.bench.{module}"), attribute)

    return names


def run_folder_of(flag: str):
    """A finished run's folder: one that holds result rows."""

    def parse(text: str) -> str:
        if not (Path(text) / "rows").is_dir() or not any((Path(text) / "rows").glob("*.json")):
            raise argparse.ArgumentTypeError(
                f"{flag} {text}: no result rows in {text}/rows: pass the --out folder of a finished run"
            )
        return text

    return parse


run_folder = run_folder_of("--sensitivity")


def output_path(flag: str, contents: str, kind: str = "folder", subfolders: tuple = ()):
    """An output path argument (``kind`` "folder" or "file"), checked when parsed rather than
    after the work that fills it (:func:`pocr_bench.io.unwritable_reason`)."""

    def parse(text: str) -> str:
        from ..io import unwritable_reason  # noqa: PLC0415 (start-up: only a given path loads it)

        reason = unwritable_reason(text, kind, subfolders)
        if reason:
            raise argparse.ArgumentTypeError(
                f"{flag} {text} cannot hold {contents}: {reason}: choose another place"
            )
        return text

    return parse


# What a run writes in its folder, each checked before the work when it exists already.
RUN_SUBFOLDERS = ("rows", "cache", "demos", "rerun", "reports")

rerun_dir = output_path("--rerun", "the .rrd recordings")


def weights_dir_arg(command) -> None:
    command.add_argument(
        "--weights-dir",
        help="where official checkpoints live (default $POCR_WEIGHTS_DIR or ~/.cache/pocr-bench/weights)",
    )


def no_progress_arg(command) -> None:
    command.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def report_json_arg(command, what: str = "the report") -> None:
    command.add_argument(
        "--report-json",
        type=output_path("--report-json", "the report", "file"),
        help=f"also write {what} to this JSON file",
    )


def preset_arg(command, default: str, help: str) -> None:
    command.add_argument(
        "--preset", type=one_of("preset", bench_names("presets", "PRESETS")), default=default, help=help
    )


def overrides_arg(command, help: str) -> None:
    command.add_argument(
        "--set", dest="overrides", metavar="KEY=VALUE", action="append", default=[], help=help
    )


def selection_args(command, tasks: str, methods: str, seeds: str) -> None:
    command.add_argument("--tasks", nargs="+", help=tasks)
    command.add_argument("--methods", nargs="+", help=methods)
    command.add_argument("--seeds", nargs="+", type=seed_number, help=seeds)


def report_dir_arg(command, help: str) -> None:
    command.add_argument("--report-dir", type=output_path("--report-dir", "the tables"), help=help)


def rerun_episodes_arg(command, help: str) -> None:
    command.add_argument("--rerun-episodes", type=nonnegative_int, default=0, help=help)


def rerun_arg(command, help: str) -> None:
    command.add_argument("--rerun", metavar="DIR", type=rerun_dir, help=help)


def image_size_arg(command, help: str) -> None:
    command.add_argument("--image-size", type=image_side, default=128, help=help)


def print_recordings(paths, folder: str) -> None:
    megabytes = sum(p.stat().st_size for p in paths) / 1e6
    print(
        f"{len(paths)} rerun recording(s) in {folder} ({megabytes:.2f} MB); "
        f"open with `pocr-bench view {shlex.quote(str(folder))}`"
    )
