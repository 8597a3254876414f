"""The commands of tasks and demos: `tasks`, `collect`, `view`, `export`, `lerobot-env`."""

from __future__ import annotations

import json
from pathlib import Path

from .values import (
    image_size_arg,
    no_progress_arg,
    output_path,
    port_number,
    positive_int,
    print_recordings,
    registered,
    report_json_arg,
    rerun_arg,
    seed_number,
)


def add_commands(commands) -> None:
    """This module's commands, each with its handler."""
    _add_tasks(commands)
    _add_collect(commands)
    _add_view(commands)
    _add_export(commands)
    _add_lerobot_env(commands)


def _add_tasks(commands) -> None:
    tasks = commands.add_parser(
        "tasks", help="list every task with its objects, randomization and success condition"
    )
    tasks.add_argument("--json", action="store_true", help="print the list as JSON")
    tasks.set_defaults(handler=_cmd_tasks)


def _add_collect(commands) -> None:
    collect = commands.add_parser(
        "collect", help="collect scripted-expert demos for one task into an HDF5 file"
    )
    collect.add_argument(
        "--task", required=True, help="a task name from tasks/ or a path to a .toml task file"
    )
    collect.add_argument(
        "--num-demos", type=positive_int, default=10, help="successful demos to store (default 10)"
    )
    collect.add_argument(
        "--seed",
        type=seed_number,
        default=0,
        help="collection seed; attempt j resets with seed*100000+j (default 0)",
    )
    collect.add_argument(
        "--out",
        default="data/demos",
        type=output_path("--out", "the demo file"),
        help="output folder; the file is <task>.h5 (default data/demos)",
    )
    image_size_arg(collect, "camera image side in pixels (default 128)")
    collect.add_argument(
        "--backend",
        type=registered("BACKENDS", "backend"),
        default="pybullet",
        help="simulator: pybullet (default) or sapien",
    )
    report_json_arg(collect, "the collection report")
    no_progress_arg(collect)
    rerun_arg(collect, "also write one rerun recording per demo into DIR (open with `pocr-bench view DIR`)")
    collect.set_defaults(handler=_cmd_collect)


def _add_view(commands) -> None:
    view = commands.add_parser("view", help="open rerun recordings (.rrd) in the rerun viewer")
    view.add_argument("path", help="an .rrd file or a folder of them")
    view.add_argument(
        "--web", action="store_true", help="serve the web viewer on localhost instead of opening a window"
    )
    view.add_argument(
        "--web-port", type=port_number, help="the web viewer's port on 127.0.0.1 (default: a free one)"
    )
    view.add_argument(
        "--port",
        type=port_number,
        help="the viewer's gRPC port on 127.0.0.1, which the web page reads the recordings from (default: a free one)",
    )
    view.set_defaults(handler=_cmd_view)


def _add_export(commands) -> None:
    export = commands.add_parser(
        "export", help="write a demo file as another toolkit's dataset (a LeRobotDataset, format v3.0)"
    )
    export.add_argument("data", help="a demo file written by `pocr-bench collect`")
    export.add_argument(
        "out", type=output_path("OUT", "the dataset"), help="a new (or empty) folder for the dataset"
    )
    export.add_argument(
        "--format", choices=["lerobot"], default="lerobot", help="the dataset format (lerobot)"
    )
    export.add_argument(
        "--lerobot-python",
        help="the Python of an environment with LeRobot 0.4.4 (default: the one `pocr-bench lerobot-env` made)",
    )
    export.set_defaults(handler=_cmd_export)


def _add_lerobot_env(commands) -> None:
    lerobot_env = commands.add_parser(
        "lerobot-env",
        help="make an environment with LeRobot 0.4.4 for `export` (its pins conflict with ours)",
    )
    lerobot_env.add_argument(
        "folder",
        nargs="?",
        type=output_path("FOLDER", "the environment"),
        help="where (default $POCR_LEROBOT_ENV or ~/.cache/pocr-bench/lerobot-env)",
    )
    lerobot_env.set_defaults(handler=_cmd_lerobot_env)


def _cmd_tasks(args) -> int:
    # start-up: `--help` imports this module; a command's modules load when it runs
    from ..task.spec import load_task, task_names  # noqa: PLC0415

    specs = [load_task(name) for name in task_names()]
    if args.json:
        print(
            json.dumps(
                [
                    {
                        "name": s.name,
                        "description": s.description,
                        "objects": s.object_names,
                        "randomization": s.randomization,
                        "success": s.success_text,
                    }
                    for s in specs
                ],
                indent=2,
            )
        )
        return 0
    for spec in specs:
        print(f"{spec.name}" + (f"  (extends {spec.extends})" if spec.extends else ""))
        print(f"  {spec.description}")
        print(f"  objects:        {', '.join(f'{o.name} ({o.asset})' for o in spec.objects)}")
        print(f"  randomization:  {spec.randomization}")
        print(f"  success:        {spec.success_text}")
        print(f"  checked as:     {' and '.join(c.describe() for c in spec.success)}")
        print()
    return 0


def _cmd_collect(args) -> int:
    # start-up: `--help` imports this module; a command's modules load when it runs
    from ..demos.dataset import collect, report_dict  # noqa: PLC0415
    from ..io import write_json_atomic  # noqa: PLC0415
    from ..task.spec import load_task  # noqa: PLC0415

    load_task(args.task)  # validate the task file before any simulator starts
    recorder = None
    if args.rerun:
        from ..viz.recorders import DemoRecorder  # noqa: PLC0415

        recorder = DemoRecorder(args.rerun)
    try:
        report = collect(
            args.task,
            args.num_demos,
            args.seed,
            args.out,
            args.image_size,
            args.backend,
            progress=not args.no_progress,
            recorder=recorder,
        )
    except BaseException:
        if recorder is not None:
            recorder.discard()
        raise
    if recorder is not None:
        recorder.publish()
    print(
        f"{report.task}: expert success {report.successes}/{report.attempts} = {report.expert_success_rate:.1%}; "
        f"{report.demos} demos, {report.frames} stored frames, {report.mean_keyframes:.1f} keyframes per demo, "
        f"{report.seconds:.1f} s ({report.demos_per_minute:.1f} demos/min) -> {report.path}"
    )
    if recorder is not None:
        print_recordings(recorder.written, args.rerun)
    if args.report_json:
        write_json_atomic(args.report_json, report_dict(report))
    return 0


def _cmd_view(args) -> int:
    # start-up: `--help` imports this module; a command's modules load when it runs
    from ..viz.view import view  # noqa: PLC0415

    return view(args.path, args.web, args.web_port, args.port)


def _cmd_export(args) -> int:
    # start-up: `--help` imports this module; a command's modules load when it runs
    from ..demos.export import export_lerobot  # noqa: PLC0415

    summary = export_lerobot(Path(args.data), Path(args.out), args.lerobot_python)
    print(
        f"{summary['episodes']} episodes, {summary['frames']} frames -> {summary['out']} "
        f"(LeRobotDataset v3.0, repo id {summary['repo_id']}; load it with "
        f"LeRobotDataset({summary['repo_id']!r}, root={summary['out']!r}))"
    )
    return 0


def _cmd_lerobot_env(args) -> int:
    # start-up: `--help` imports this module; a command's modules load when it runs
    from ..demos.export import default_lerobot_environment, make_lerobot_environment  # noqa: PLC0415

    folder = make_lerobot_environment(Path(args.folder) if args.folder else default_lerobot_environment())
    print(f"LeRobot environment in {folder}; `pocr-bench export` uses it by default")
    return 0
