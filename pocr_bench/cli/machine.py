"""The commands of the machine and its parts: `setup`, `methods`, `weights`."""

from __future__ import annotations

import sys
import time

from ..errors import UsageError
from .values import weights_dir_arg


def add_commands(commands) -> None:
    """This module's commands, each with its handler."""
    _add_setup(commands)
    _add_methods(commands)
    _add_weights(commands)


def _add_setup(commands) -> None:
    setup = commands.add_parser(
        "setup",
        help="install what SAPIEN needs to render without a GPU (Mesa's lavapipe) into the project cache",
    )
    setup.add_argument("--force", action="store_true", help="download and unpack the driver again")
    setup.set_defaults(handler=_cmd_setup)


def _add_methods(commands) -> None:
    methods = commands.add_parser(
        "methods",
        help="list every method (where, what, location, policy, paper row, weights) and the registered parts",
    )
    weights_dir_arg(methods)
    methods.set_defaults(handler=_cmd_methods)


def _add_weights(commands) -> None:
    weights = commands.add_parser("weights", help="list, download or verify model checkpoints")
    weights.add_argument("action", choices=["list", "download", "verify"])
    weights.add_argument("name", nargs="?", help="the model to download (see `weights list`)")
    weights_dir_arg(weights)
    weights.set_defaults(handler=_cmd_weights)


def _cmd_setup(args) -> int:
    # start-up: `--help` imports this module; a command's modules load when it runs
    from ..sim import vulkan  # noqa: PLC0415
    from ..where.pipeline import compile_kernels  # noqa: PLC0415

    if vulkan.vendor_driver_present():
        print("a GPU vendor's Vulkan driver is installed: SAPIEN renders with it")
    icd = vulkan.install_lavapipe(force=args.force)
    print(f"Mesa lavapipe (software Vulkan) ready for machines without a GPU: {icd}")
    print(f"ManiSkill asset folder: {vulkan.asset_dir()}")
    start = time.perf_counter()
    compile_kernels()
    print(
        f"where-pipeline kernels compiled or loaded from numba's cache in {time.perf_counter() - start:.1f} s"
    )
    return 0


def _cmd_methods(args) -> int:
    # start-up: `--help` imports this module; a command's modules load when it runs
    from ..bench.methods import all_methods  # noqa: PLC0415
    from ..bench.presets import PRESETS  # noqa: PLC0415
    from ..bench.rows import missing_weights  # noqa: PLC0415
    from ..registry import BACKENDS, ENCODERS, POLICIES, SEGMENTERS  # noqa: PLC0415

    print(
        f"{'method':36s} {'repr.':6s} {'where':13s} {'what':9s} {'location':9s} "
        f"{'policy':15s} {'weights':26s} paper row"
    )
    for method in all_methods().values():
        slots = method.kind.has_slots
        missing = missing_weights(method, args.weights_dir)
        needed = ", ".join(method.weights()) or "none needed"
        state = f"{needed} ({'missing' if missing else 'present'})" if method.weights() else needed
        print(
            f"{method.name:36s} {method.representation:6s} {method.where if slots else '-':13s} {method.what:9s} "
            f"{method.location if slots else '-':9s} {method.policy:15s} {state:26s} {method.paper_row or '-'}"
        )
    print()
    for title, registry, describe in (
        ("encoders", ENCODERS, lambda e: f"{e.output_dim}-d, checkpoint {e.weights or 'none'}"),
        (
            "segmenters",
            SEGMENTERS,
            lambda e: (
                f"checkpoint {e.weights or 'none'}, {'screened' if e.proposes_background else 'not screened'} "
                "by default"
            ),
        ),
        ("policies", POLICIES, lambda e: "inputs " + ", ".join(e.inputs)),
    ):
        print(f"{title}: " + "; ".join(f"{e.name} ({describe(e)})" for e in registry.entries()))
    print(f"backends: {', '.join(BACKENDS.names())}")
    print(f"presets: {', '.join(PRESETS)}")
    return 0


def _weights_users() -> dict[str, list[str]]:
    """Which registered encoders and segmenters load each weights entry."""
    # start-up: `--help` imports this module; a command's modules load when it runs
    from ..registry import ENCODERS, SEGMENTERS  # noqa: PLC0415

    users: dict[str, list[str]] = {}
    for kind, registry in (("encoder", ENCODERS), ("segmenter", SEGMENTERS)):
        for entry in registry.entries():
            if entry.weights:
                users.setdefault(entry.weights, []).append(f"{kind} {entry.name}")
    return users


def _cmd_weights(args) -> int:
    # start-up: `--help` imports this module; a command's modules load when it runs
    from ..what import weights  # noqa: PLC0415

    root = weights.weights_dir(args.weights_dir)
    if args.action == "download":
        if not args.name:
            raise UsageError("`weights download` needs a model name (see `pocr-bench weights list`)")
        print(f"{args.name}: saved to {weights.download(args.name, root)}")
        return 0
    rows = weights.status(root) if args.action == "list" else weights.verify(root)
    print(f"weights folder: {root}")
    users = _weights_users() if args.action == "list" else {}
    for row in rows:
        print(
            f"  {row['name']:14s} {'present' if row['present'] else 'missing':8s} {row['checksum']:26s} {row['path']}"
        )
        if row["name"] in users:
            print(f"  {'':14s} used by: {', '.join(users[row['name']])}")
        if not row["present"]:
            print(f"  {'':14s} get it: {row['how']}")
    failed = [row for row in rows if row.get("ok") is False]
    for row in failed:  # a wrong checkpoint is bad input: one line each, exit status 2
        print(f"pocr-bench: error: {row['name']} {row['file']}: {row['problem']}", file=sys.stderr)
    return 2 if failed else 0
