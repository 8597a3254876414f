"""The commands of a sweep: `run` (tasks x methods x seeds, then the tables) and `explain`
(a finished run's failures replayed with one part swapped for its oracle)."""

from __future__ import annotations

import os
import time
from pathlib import Path

from ..bench import loopback
from ..errors import UsageError
from .values import (
    RUN_SUBFOLDERS,
    bench_names,
    no_progress_arg,
    one_of,
    output_path,
    overrides_arg,
    positive_int,
    preset_arg,
    report_dir_arg,
    rerun_episodes_arg,
    run_folder,
    run_folder_of,
    selection_args,
    weights_dir_arg,
)


def add_commands(commands) -> None:
    """This module's commands, each with its handler."""
    _add_run(commands)
    _add_explain(commands)


def _add_run(commands) -> None:
    run = commands.add_parser(
        "run", help="sweep tasks x methods x seeds: collect, encode, train, evaluate, report"
    )
    preset_arg(
        run,
        "default",
        "the sweep and its configuration (default: default; `pocr-bench methods` lists the presets)",
    )
    overrides_arg(
        run,
        "override one setting of the run configuration, e.g. --set train.learning_rate=1e-3 (repeatable; "
        "the keys are in pocr_bench/config.py)",
    )
    selection_args(
        run,
        "override the preset's tasks",
        "override the preset's methods (`pocr-bench methods` lists them)",
        "override the preset's training seeds",
    )
    run.add_argument(
        "--demo-counts",
        nargs="+",
        type=positive_int,
        metavar="N",
        help="run the preset's demo-count ablation at these counts only (e.g. 10: the ends of its "
        "gain from 10 demos first); the main count's runs stay in",
    )
    _execution_args(run)
    run.add_argument(
        "--out",
        type=output_path("--out", "the run", subfolders=RUN_SUBFOLDERS),
        help="run folder with demos, caches and result rows (default runs/<preset>)",
    )
    report_dir_arg(run, "where the tables go (default <out>/reports)")
    weights_dir_arg(run)
    rerun_episodes_arg(
        run,
        "record the final evaluation's first N rollouts per run as rerun recordings in <out>/rerun (default 0)",
    )
    no_progress_arg(run)
    _report_args(run)
    run.set_defaults(handler=_cmd_run)


def _add_explain(commands) -> None:
    explain = commands.add_parser(
        "explain", help="replay a finished run's failed rollouts with one part swapped for its oracle"
    )
    explain.add_argument(
        "--out", required=True, type=run_folder_of("--out"), help="the run folder (`run --out`)"
    )
    preset_arg(explain, "default", "the run's preset")
    selection_args(explain, "only these tasks", "only these methods", "only these seeds")
    overrides_arg(explain, "the run's, as in `run`")
    report_dir_arg(explain, "default <out>/reports")
    weights_dir_arg(explain)
    rerun_episodes_arg(
        explain, "record each run's first N failures with their replays in <out>/rerun/explain (default 0)"
    )
    no_progress_arg(explain)
    explain.add_argument(
        "--report-only",
        action="store_true",
        help="replay nothing: write the tables from the runs already explained in --out",
    )
    explain.set_defaults(handler=_cmd_explain)


def _execution_args(run) -> None:
    """Where a sweep's runs execute."""
    run.add_argument(
        "--workers",
        type=positive_int,
        default=os.cpu_count() or 1,
        help="parallel runs, one CPU thread each (default: one per CPU core)",
    )
    run.add_argument(
        "--executor",
        type=one_of("executor", bench_names("executors", "EXECUTORS")),
        default="local",
        help="local worker processes (default), or a Ray cluster (ray)",
    )
    run.add_argument(
        "--address",
        help="with --executor ray: the cluster to join, e.g. 'auto' (default: start a private local one)",
    )


def _report_args(run) -> None:
    """What a sweep's tables are made from."""
    run.add_argument(
        "--report-only",
        action="store_true",
        help="run nothing: write the tables from the runs already finished in --out",
    )
    run.add_argument(
        "--rows-from",
        metavar="ROWS_JSON",
        help="start from the finished rows of a committed report (its rows.json, e.g. reports/study/rows.json): "
        "those this configuration would compute are put into --out and read back, not run again; the "
        "report's record of this sweep's wall time and its explained failures (manifest.json, "
        "explain.json beside it) come with them",
    )
    run.add_argument(
        "--sensitivity",
        nargs="+",
        metavar="DIR",
        type=run_folder,
        default=[],
        help="run folders of some of the same methods under another --set; the claims are tested again "
        "with their rows in place of this run's (claims.md, 'Sensitivity to settings')",
    )


def _cmd_run(args) -> int:
    from ..bench.presets import resolve_preset  # noqa: PLC0415 (start-up: loads when the command runs)

    preset = resolve_preset(
        args.preset, args.tasks, args.methods, args.seeds, args.overrides, args.demo_counts
    )
    if args.address and args.executor != "ray":
        raise UsageError(
            f"--address {args.address} names a Ray cluster, but the runs go to local workers: add --executor ray"
        )
    if args.executor == "ray" and not (args.address or args.report_only or loopback.inside()):
        return loopback.run_inside(args.argv)  # a private cluster gets a network of its own
    # start-up: bad values above are refused before the sweep's modules (pandas, h5py) load
    from ..bench.study import run_study  # noqa: PLC0415

    start = time.perf_counter()
    out = Path(args.out or f"runs/{args.preset}")
    rows, paths = run_study(
        preset,
        f"pocr-bench `{args.preset}` run",
        out,
        workers=args.workers,
        weights_dir=args.weights_dir,
        progress=not args.no_progress,
        executor=args.executor,
        address=args.address,
        rerun_episodes=args.rerun_episodes,
        report_only=args.report_only,
        rows_from=args.rows_from,
        sensitivity=args.sensitivity,
        report_dir=Path(args.report_dir) if args.report_dir else None,
    )
    print(paths["markdown"].read_text())
    print(f"{len(rows)} runs in {time.perf_counter() - start:.0f} s; tables in {paths['markdown'].parent}")
    return 0


def _cmd_explain(args) -> int:
    # start-up: `--help` imports this module; a command's modules load when it runs
    from ..bench.explain import explain, write_explain_reports  # noqa: PLC0415
    from ..bench.presets import resolve_preset  # noqa: PLC0415

    preset = resolve_preset(args.preset, args.tasks, args.methods, args.seeds, args.overrides)
    out = Path(args.out)
    explained = explain(
        preset, out, args.weights_dir, not args.no_progress, args.rerun_episodes, args.report_only
    )
    paths = write_explain_reports(explained, Path(args.report_dir) if args.report_dir else out / "reports")
    print(paths["markdown"].read_text())
    return 0
