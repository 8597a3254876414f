"""The commands that check a part against ground truth or a second simulator: `segcheck`,
`parity`, `diagnose`."""

from __future__ import annotations

import json

from .values import (
    image_size_arg,
    no_progress_arg,
    nonnegative_int,
    output_path,
    overrides_arg,
    positive_int,
    preset_arg,
    print_recordings,
    registered,
    report_json_arg,
    rerun_arg,
    seed_number,
    weights_dir_arg,
)


def add_commands(commands) -> None:
    """This module's commands, each with its handler."""
    _add_segcheck(commands)
    _add_parity(commands)
    _add_diagnose(commands)


def _add_segcheck(commands) -> None:
    segcheck = commands.add_parser(
        "segcheck", help="score a segmenter's masks and slot binding against ground truth on a demo file"
    )
    segcheck.add_argument("--data", required=True, help="a demo HDF5 file written by `pocr-bench collect`")
    segcheck.add_argument(
        "--where",
        required=True,
        type=registered("SEGMENTERS", "segmenter"),
        help="the segmenter, e.g. gt, felzenszwalb, sam (`pocr-bench methods` lists them)",
    )
    segcheck.add_argument("--max-demos", type=positive_int, help="use only the first N demos")
    segcheck.add_argument(
        "--screening",
        choices=("on", "off"),
        help="screen background masks out, or not (default: as the segmenter's methods do)",
    )
    weights_dir_arg(segcheck)
    report_json_arg(segcheck)
    rerun_arg(
        segcheck,
        "also write the check as one rerun recording into DIR, all demos on one step timeline "
        "(open with `pocr-bench view DIR`)",
    )
    segcheck.set_defaults(handler=_cmd_segcheck)


def _add_parity(commands) -> None:
    parity = commands.add_parser(
        "parity", help="run the expert on PyBullet and SAPIEN with the same seeds and compare"
    )
    parity.add_argument("--task", required=True, help="a task name, a path to a .toml task file, or `all`")
    parity.add_argument(
        "--episodes", type=positive_int, default=100, help="seeded episodes per task (default 100)"
    )
    image_size_arg(parity, "camera image side for the mask comparison (default 128)")
    parity.add_argument(
        "--out",
        default="reports/parity",
        type=output_path("--out", "the reports"),
        help="report folder: <task>.json, summary.json, parity.md (default reports/parity)",
    )
    no_progress_arg(parity)
    parity.set_defaults(handler=_cmd_parity)


def _add_diagnose(commands) -> None:
    diagnose = commands.add_parser(
        "diagnose", help="train one method with held-out demos: losses, per-keyframe errors, rollouts"
    )
    diagnose.add_argument("--data", required=True, help="a demo HDF5 file written by `pocr-bench collect`")
    diagnose.add_argument(
        "--method", required=True, help="a method (`pocr-bench methods` lists them), e.g. pocr/gt-effnet"
    )
    diagnose.add_argument(
        "--held-out", type=positive_int, default=10, help="last demos kept out of training (default 10)"
    )
    diagnose.add_argument(
        "--rollouts", type=nonnegative_int, default=20, help="evaluation rollouts per task (default 20)"
    )
    diagnose.add_argument("--seed", type=seed_number, default=0, help="training seed (default 0)")
    preset_arg(diagnose, "study", "the configuration to start from (default study)")
    overrides_arg(diagnose, "override a setting, as for `run`")
    diagnose.add_argument(
        "--cache",
        type=output_path("--cache", "the encodings"),
        help="encoding cache folder, shareable with a run's <out>/cache (default: <data folder>/cache)",
    )
    weights_dir_arg(diagnose)
    report_json_arg(diagnose)
    diagnose.set_defaults(handler=_cmd_diagnose)


def _cmd_segcheck(args) -> int:
    # start-up: `--help` imports this module; a command's modules load when it runs
    from ..bench.segcheck import format_table, run_segcheck  # noqa: PLC0415
    from ..io import write_json_atomic  # noqa: PLC0415

    screening = None if args.screening is None else args.screening == "on"
    if args.rerun:
        from ..demos.reader import read_demos  # noqa: PLC0415
        from ..viz.recorders import SegcheckRecorder  # noqa: PLC0415

        attrs, _ = read_demos(args.data, 1)  # names the files and labels the objects before the check starts
        objects = {int(k): v for k, v in json.loads(attrs["objects"]).items()}
        with SegcheckRecorder(args.rerun, attrs["task"], args.where, objects) as recorder:
            report = run_segcheck(
                args.data, args.where, args.max_demos, args.weights_dir, recorder, screening=screening
            )
    else:
        report = run_segcheck(args.data, args.where, args.max_demos, args.weights_dir, screening=screening)
    print(format_table([report]))
    timing = ", ".join(f"{k} {v:.1f} ms" for k, v in report["ms_per_frame"].items())
    print(f"per frame: {timing}")
    if report["screening_fit_seconds"] is not None:
        print(
            f"screening fitted in {report['screening_fit_seconds']:.1f} s -> {report['screening_artifact']}"
        )
    if args.rerun:
        print_recordings(recorder.written, args.rerun)
    if args.report_json:
        write_json_atomic(args.report_json, report)
    return 0


def _cmd_parity(args) -> int:
    # start-up: `--help` imports this module; a command's modules load when it runs
    from tqdm import tqdm  # noqa: PLC0415

    from ..bench.parity import format_table, task_parity, write_reports  # noqa: PLC0415
    from ..task.spec import load_task, task_names  # noqa: PLC0415

    tasks = task_names() if args.task == "all" else [args.task]
    for task in tasks:
        load_task(task)  # every task file is checked before a simulator starts
    for task in tasks:
        with tqdm(
            total=args.episodes, desc=f"parity {task}", unit="episode", disable=args.no_progress, leave=False
        ) as bar:
            report = task_parity(task, args.episodes, args.image_size, progress=lambda done: bar.update(1))
        paths = write_reports(report, args.out)
        print(format_table([report]).splitlines()[-1])
    print(f"table over every task reported so far: {paths['markdown']}")
    return 0


def _cmd_diagnose(args) -> int:
    # start-up: `--help` imports this module; a command's modules load when it runs
    from ..bench.diagnose import diagnose  # noqa: PLC0415
    from ..bench.presets import PRESETS  # noqa: PLC0415
    from ..config import with_overrides  # noqa: PLC0415
    from ..io import write_json_atomic  # noqa: PLC0415

    config = with_overrides(PRESETS[args.preset].config, args.overrides)
    report = diagnose(
        args.data,
        args.method,
        config,
        args.seed,
        args.held_out,
        args.rollouts,
        cache=args.cache,
        weights_dir=args.weights_dir,
    )
    print(
        json.dumps({k: v for k, v in report.items() if k != "config"}, indent=1)
    )  # the config is long: it goes to --report-json
    if args.report_json:
        write_json_atomic(args.report_json, report)
    return 0
