"""The ``pocr-bench`` command line: parse, call the library, report one line on bad input."""

from __future__ import annotations

import argparse
import errno
import json
import os
import shlex
import sys
import time

from .errors import RunsLost, Terminated, UsageError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line and exit status 2, as for every other bad input
        raise UsageError(f"{message} (see `{self.prog} --help`)")


def _int_at_least(minimum: int, what: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}")
        return value

    return parse


_positive_int = _int_at_least(1, "positive")
_nonnegative_int = _int_at_least(0, "non-negative")


def _seed(text: str) -> int:
    from .seeds import MAX_SEED

    value = _nonnegative_int(text)
    if value > MAX_SEED:
        raise argparse.ArgumentTypeError(f"a seed is in 0..{MAX_SEED}, got {text}")
    return value


def _image_size(text: str) -> int:
    from .config import IMAGE_SIZES

    value = _positive_int(text)
    if not IMAGE_SIZES[0] <= value <= IMAGE_SIZES[1]:
        raise argparse.ArgumentTypeError(
            f"image size must be in {IMAGE_SIZES[0]}..{IMAGE_SIZES[1]}, got {value}"
        )
    return value


def _port(text: str) -> int:
    value = _positive_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"a port is in 1..65535, got {value}")
    return value


def _one_of(kind: str, names):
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


def _registered(registry_name: str, kind: str):
    def names():
        from . import registry

        return getattr(registry, registry_name).names()

    return _one_of(kind, names)


def _bench_names(module: str, attribute: str):
    """Names a bench module defines, read when a command needs them (so `--help` stays light)."""

    def names():
        import importlib

        return getattr(importlib.import_module(f".bench.{module}", __package__), attribute)

    return names


def _run_folder_of(flag: str):
    """A finished run's folder: one that holds result rows."""

    def parse(text: str) -> str:
        from pathlib import Path

        if not (Path(text) / "rows").is_dir() or not any((Path(text) / "rows").glob("*.json")):
            raise argparse.ArgumentTypeError(
                f"{flag} {text}: no result rows in {text}/rows: pass the --out folder of a finished run"
            )
        return text

    return parse


_run_folder = _run_folder_of("--sensitivity")


def _output(flag: str, contents: str, kind: str = "folder", subfolders: tuple = ()):
    """An output path argument (``kind`` "folder" or "file"), checked when parsed rather than
    after the work that fills it (:func:`pocr_bench.io.unwritable_reason`)."""

    def parse(text: str) -> str:
        from .io import unwritable_reason

        reason = unwritable_reason(text, kind, subfolders)
        if reason:
            raise argparse.ArgumentTypeError(
                f"{flag} {text} cannot hold {contents}: {reason}: choose another place"
            )
        return text

    return parse


# What a run writes in its folder, each checked before the work when it exists already.
RUN_SUBFOLDERS = ("rows", "cache", "demos", "rerun", "reports")
_rerun_dir = _output("--rerun", "the .rrd recordings")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="pocr-bench",
        description="Pre-trained object-centric representations for robot manipulation, benchmarked.",
    )
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in (
        _add_tasks,
        _add_collect,
        _add_setup,
        _add_parity,
        _add_segcheck,
        _add_run,
        _add_diagnose,
        _add_methods,
        _add_view,
        _add_explain,
        _add_export,
        _add_lerobot_env,
        _add_weights,
    ):
        add(commands)
    return parser


# ---------------------------------------------------------------- arguments several commands share


def _weights_dir_arg(command) -> None:
    command.add_argument(
        "--weights-dir",
        help="where official checkpoints live (default $POCR_WEIGHTS_DIR or ~/.cache/pocr-bench/weights)",
    )


def _no_progress_arg(command) -> None:
    command.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _report_json_arg(command, what: str = "the report") -> None:
    command.add_argument(
        "--report-json",
        type=_output("--report-json", "the report", "file"),
        help=f"also write {what} to this JSON file",
    )


def _preset_arg(command, default: str, help: str) -> None:
    command.add_argument(
        "--preset", type=_one_of("preset", _bench_names("presets", "PRESETS")), default=default, help=help
    )


def _overrides_arg(command, help: str) -> None:
    command.add_argument(
        "--set", dest="overrides", metavar="KEY=VALUE", action="append", default=[], help=help
    )


def _selection_args(command, tasks: str, methods: str, seeds: str) -> None:
    command.add_argument("--tasks", nargs="+", help=tasks)
    command.add_argument("--methods", nargs="+", help=methods)
    command.add_argument("--seeds", nargs="+", type=_seed, help=seeds)


def _report_dir_arg(command, help: str) -> None:
    command.add_argument("--report-dir", type=_output("--report-dir", "the tables"), help=help)


def _rerun_episodes_arg(command, help: str) -> None:
    command.add_argument("--rerun-episodes", type=_nonnegative_int, default=0, help=help)


def _rerun_arg(command, help: str) -> None:
    command.add_argument("--rerun", metavar="DIR", type=_rerun_dir, help=help)


def _image_size_arg(command, help: str) -> None:
    command.add_argument("--image-size", type=_image_size, default=128, help=help)


# ---------------------------------------------------------------- one function per command


def _add_tasks(commands) -> None:
    tasks = commands.add_parser(
        "tasks", help="list every task with its objects, randomization and success condition"
    )
    tasks.add_argument("--json", action="store_true", help="print the list as JSON")


def _add_collect(commands) -> None:
    collect = commands.add_parser(
        "collect", help="collect scripted-expert demos for one task into an HDF5 file"
    )
    collect.add_argument(
        "--task", required=True, help="a task name from tasks/ or a path to a .toml task file"
    )
    collect.add_argument(
        "--num-demos", type=_positive_int, default=10, help="successful demos to store (default 10)"
    )
    collect.add_argument(
        "--seed",
        type=_seed,
        default=0,
        help="collection seed; attempt j resets with seed*100000+j (default 0)",
    )
    collect.add_argument(
        "--out",
        default="data/demos",
        type=_output("--out", "the demo file"),
        help="output folder; the file is <task>.h5 (default data/demos)",
    )
    _image_size_arg(collect, "camera image side in pixels (default 128)")
    collect.add_argument(
        "--backend",
        type=_registered("BACKENDS", "backend"),
        default="pybullet",
        help="simulator: pybullet (default) or sapien",
    )
    _report_json_arg(collect, "the collection report")
    _no_progress_arg(collect)
    _rerun_arg(collect, "also write one rerun recording per demo into DIR (open with `pocr-bench view DIR`)")


def _add_setup(commands) -> None:
    setup = commands.add_parser(
        "setup",
        help="install what SAPIEN needs to render without a GPU (Mesa's lavapipe) into the project cache",
    )
    setup.add_argument("--force", action="store_true", help="download and unpack the driver again")


def _add_parity(commands) -> None:
    parity = commands.add_parser(
        "parity", help="run the expert on PyBullet and SAPIEN with the same seeds and compare"
    )
    parity.add_argument("--task", required=True, help="a task name, a path to a .toml task file, or `all`")
    parity.add_argument(
        "--episodes", type=_positive_int, default=100, help="seeded episodes per task (default 100)"
    )
    _image_size_arg(parity, "camera image side for the mask comparison (default 128)")
    parity.add_argument(
        "--out",
        default="reports/parity",
        type=_output("--out", "the reports"),
        help="report folder: <task>.json, summary.json, parity.md (default reports/parity)",
    )
    _no_progress_arg(parity)


def _add_segcheck(commands) -> None:
    segcheck = commands.add_parser(
        "segcheck", help="score a segmenter's masks and slot binding against ground truth on a demo file"
    )
    segcheck.add_argument("--data", required=True, help="a demo HDF5 file written by `pocr-bench collect`")
    segcheck.add_argument(
        "--where",
        required=True,
        type=_registered("SEGMENTERS", "segmenter"),
        help="the segmenter, e.g. gt, felzenszwalb, sam (`pocr-bench methods` lists them)",
    )
    segcheck.add_argument("--max-demos", type=_positive_int, help="use only the first N demos")
    _weights_dir_arg(segcheck)
    _report_json_arg(segcheck)
    _rerun_arg(
        segcheck,
        "also write the check as one rerun recording into DIR, all demos on one step timeline "
        "(open with `pocr-bench view DIR`)",
    )


def _add_run(commands) -> None:
    run = commands.add_parser(
        "run", help="sweep tasks x methods x seeds: collect, encode, train, evaluate, report"
    )
    _preset_arg(
        run,
        "default",
        "the sweep and its configuration (default: default; `pocr-bench methods` lists the presets)",
    )
    _overrides_arg(
        run,
        "override one setting of the run configuration, e.g. --set train.learning_rate=1e-3 (repeatable; "
        "the keys are in pocr_bench/config.py)",
    )
    _selection_args(
        run,
        "override the preset's tasks",
        "override the preset's methods (`pocr-bench methods` lists them)",
        "override the preset's training seeds",
    )
    _execution_args(run)
    run.add_argument(
        "--out",
        type=_output("--out", "the run", subfolders=RUN_SUBFOLDERS),
        help="run folder with demos, caches and result rows (default runs/<preset>)",
    )
    _report_dir_arg(run, "where the tables go (default <out>/reports)")
    _weights_dir_arg(run)
    _rerun_episodes_arg(
        run,
        "record the final evaluation's first N rollouts per run as rerun recordings in <out>/rerun (default 0)",
    )
    _no_progress_arg(run)
    _report_args(run)


def _execution_args(run) -> None:
    """Where a sweep's runs execute."""
    run.add_argument(
        "--workers",
        type=_positive_int,
        default=os.cpu_count() or 1,
        help="parallel runs, one CPU thread each (default: one per CPU core)",
    )
    run.add_argument(
        "--executor",
        type=_one_of("executor", _bench_names("executors", "EXECUTORS")),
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
        "those this configuration would compute are put into --out and read back, not run again",
    )
    run.add_argument(
        "--sensitivity",
        nargs="+",
        metavar="DIR",
        type=_run_folder,
        default=[],
        help="run folders of some of the same methods under another --set; the claims are tested again "
        "with their rows in place of this run's (claims.md, 'Sensitivity to settings')",
    )


def _add_diagnose(commands) -> None:
    diagnose = commands.add_parser(
        "diagnose", help="train one method with held-out demos: losses, per-keyframe errors, rollouts"
    )
    diagnose.add_argument("--data", required=True, help="a demo HDF5 file written by `pocr-bench collect`")
    diagnose.add_argument(
        "--method", required=True, help="a method (`pocr-bench methods` lists them), e.g. pocr/gt-effnet"
    )
    diagnose.add_argument(
        "--held-out", type=_positive_int, default=10, help="last demos kept out of training (default 10)"
    )
    diagnose.add_argument(
        "--rollouts", type=_nonnegative_int, default=20, help="evaluation rollouts per task (default 20)"
    )
    diagnose.add_argument("--seed", type=_seed, default=0, help="training seed (default 0)")
    _preset_arg(diagnose, "study", "the configuration to start from (default study)")
    _overrides_arg(diagnose, "override a setting, as for `run`")
    diagnose.add_argument(
        "--cache",
        type=_output("--cache", "the encodings"),
        help="encoding cache folder, shareable with a run's <out>/cache (default: <data folder>/cache)",
    )
    _weights_dir_arg(diagnose)
    _report_json_arg(diagnose)


def _add_methods(commands) -> None:
    methods = commands.add_parser(
        "methods",
        help="list every method (where, what, location, policy, paper row, weights) and the registered parts",
    )
    _weights_dir_arg(methods)


def _add_view(commands) -> None:
    view = commands.add_parser("view", help="open rerun recordings (.rrd) in the rerun viewer")
    view.add_argument("path", help="an .rrd file or a folder of them")
    view.add_argument(
        "--web", action="store_true", help="serve the web viewer on localhost instead of opening a window"
    )
    view.add_argument(
        "--web-port", type=_port, help="the web viewer's port on 127.0.0.1 (default: a free one)"
    )
    view.add_argument(
        "--port",
        type=_port,
        help="the viewer's gRPC port on 127.0.0.1, which the web page reads the recordings from (default: a free one)",
    )


def _add_explain(commands) -> None:
    explain = commands.add_parser(
        "explain", help="replay a finished run's failed rollouts with one part swapped for its oracle"
    )
    explain.add_argument(
        "--out", required=True, type=_run_folder_of("--out"), help="the run folder (`run --out`)"
    )
    _preset_arg(explain, "default", "the run's preset")
    _selection_args(explain, "only these tasks", "only these methods", "only these seeds")
    _overrides_arg(explain, "the run's, as in `run`")
    _report_dir_arg(explain, "default <out>/reports")
    _weights_dir_arg(explain)
    _rerun_episodes_arg(
        explain, "record each run's first N failures with their replays in <out>/rerun/explain (default 0)"
    )
    _no_progress_arg(explain)
    explain.add_argument(
        "--report-only",
        action="store_true",
        help="replay nothing: write the tables from the runs already explained in --out",
    )


def _add_export(commands) -> None:
    export = commands.add_parser(
        "export", help="write a demo file as another toolkit's dataset (a LeRobotDataset, format v3.0)"
    )
    export.add_argument("data", help="a demo file written by `pocr-bench collect`")
    export.add_argument(
        "out", type=_output("OUT", "the dataset"), help="a new (or empty) folder for the dataset"
    )
    export.add_argument(
        "--format", choices=["lerobot"], default="lerobot", help="the dataset format (lerobot)"
    )
    export.add_argument(
        "--lerobot-python",
        help="the Python of an environment with LeRobot 0.4.4 (default: the one `pocr-bench lerobot-env` made)",
    )


def _add_lerobot_env(commands) -> None:
    lerobot_env = commands.add_parser(
        "lerobot-env",
        help="make an environment with LeRobot 0.4.4 for `export` (its pins conflict with ours)",
    )
    lerobot_env.add_argument(
        "folder",
        nargs="?",
        type=_output("FOLDER", "the environment"),
        help="where (default $POCR_LEROBOT_ENV or ~/.cache/pocr-bench/lerobot-env)",
    )


def _add_weights(commands) -> None:
    weights = commands.add_parser("weights", help="list, download or verify model checkpoints")
    weights.add_argument("action", choices=["list", "download", "verify"])
    weights.add_argument("name", nargs="?", help="the model to download (see `weights list`)")
    _weights_dir_arg(weights)


def _cmd_explain(args) -> int:
    from pathlib import Path

    from .bench.explain import explain, write_explain_reports
    from .bench.presets import resolve_preset

    preset = resolve_preset(args.preset, args.tasks, args.methods, args.seeds, args.overrides)
    out = Path(args.out)
    explained = explain(
        preset, out, args.weights_dir, not args.no_progress, args.rerun_episodes, args.report_only
    )
    paths = write_explain_reports(explained, Path(args.report_dir) if args.report_dir else out / "reports")
    print(paths["markdown"].read_text())
    return 0


def _cmd_export(args) -> int:
    from pathlib import Path

    from .demos.export import export_lerobot

    summary = export_lerobot(Path(args.data), Path(args.out), args.lerobot_python)
    print(
        f"{summary['episodes']} episodes, {summary['frames']} frames -> {summary['out']} "
        f"(LeRobotDataset v3.0, repo id {summary['repo_id']}; load it with "
        f"LeRobotDataset({summary['repo_id']!r}, root={summary['out']!r}))"
    )
    return 0


def _cmd_lerobot_env(args) -> int:
    from pathlib import Path

    from .demos.export import default_lerobot_environment, make_lerobot_environment

    folder = make_lerobot_environment(Path(args.folder) if args.folder else default_lerobot_environment())
    print(f"LeRobot environment in {folder}; `pocr-bench export` uses it by default")
    return 0


def _cmd_segcheck(args) -> int:
    from .bench.segcheck import format_table, run_segcheck
    from .io import write_json_atomic

    if args.rerun:
        from .demos.reader import read_demos
        from .viz.recorders import SegcheckRecorder

        attrs, _ = read_demos(args.data, 1)  # names the files and labels the objects before the check starts
        objects = {int(k): v for k, v in json.loads(attrs["objects"]).items()}
        with SegcheckRecorder(args.rerun, attrs["task"], args.where, objects) as recorder:
            report = run_segcheck(args.data, args.where, args.max_demos, args.weights_dir, recorder)
    else:
        report = run_segcheck(args.data, args.where, args.max_demos, args.weights_dir)
    print(format_table([report]))
    timing = ", ".join(f"{k} {v:.1f} ms" for k, v in report["ms_per_frame"].items())
    print(f"per frame: {timing}")
    if report["screening_fit_seconds"] is not None:
        print(
            f"screening fitted in {report['screening_fit_seconds']:.1f} s -> {report['screening_artifact']}"
        )
    if args.rerun:
        _print_recordings(recorder.written, args.rerun)
    if args.report_json:
        write_json_atomic(args.report_json, report)
    return 0


def _cmd_run(args) -> int:
    import time
    from pathlib import Path

    from .bench import loopback
    from .bench.explain import read_explanations
    from .bench.presets import resolve_preset
    from .bench.report import write_reports
    from .bench.rows import segmenters_used
    from .bench.segcheck import run_folder_checks
    from .bench.sweep import run_sweep

    start = time.perf_counter()
    preset = resolve_preset(args.preset, args.tasks, args.methods, args.seeds, args.overrides)
    if args.address and args.executor != "ray":
        raise UsageError(
            f"--address {args.address} names a Ray cluster, but the runs go to local workers: add --executor ray"
        )
    if args.executor == "ray" and not (args.address or args.report_only or loopback.inside()):
        return loopback.run_inside(args.argv)  # a private cluster gets a network of its own
    out = Path(args.out or f"runs/{args.preset}")
    # Rows but no manifest: they were copied in, or the folder was damaged (no rows: said below).
    if args.report_only and not (out / "manifest.json").is_file() and any((out / "rows").glob("*.json")):
        raise UsageError(
            f"{out} has no manifest.json: no sweep has run in it yet; run it without --report-only first"
        )
    if args.rows_from:
        from .bench.rows import seed_rows

        seeded = seed_rows(preset, out, Path(args.rows_from))
        print(f"{seeded} finished row(s) of this sweep taken from {args.rows_from}", file=sys.stderr)
    rows = run_sweep(
        preset,
        out,
        args.workers,
        args.weights_dir,
        progress=not args.no_progress,
        executor=args.executor,
        address=args.address,
        rerun_episodes=args.rerun_episodes,
        report_only=args.report_only,
    )
    from .io import read_json

    manifest = read_json(out / "manifest.json")
    binding = run_folder_checks(out, segmenters_used(rows), args.weights_dir, preset.config.compute.threads)
    sensitivity = _sensitivity_rows(args.sensitivity, rows)
    explained = read_explanations(out, rows)
    title = f"pocr-bench `{args.preset}` run"
    paths = write_reports(
        rows, args.report_dir or out / "reports", title, manifest, binding, sensitivity, explained
    )
    print(paths["markdown"].read_text())
    print(f"{len(rows)} runs in {time.perf_counter() - start:.0f} s; tables in {paths['markdown'].parent}")
    return 0


def _sensitivity_row(path) -> dict:
    """A row of another run folder, checked as a row from elsewhere."""
    from .bench.rows import row_problem
    from .errors import UsageError
    from .io import read_json

    try:
        row = read_json(path)
    except (OSError, ValueError) as error:
        raise UsageError(
            f"--sensitivity: {path} cannot be read ({error}): run that folder's sweep again"
        ) from None
    problem = row_problem(row)
    if problem:
        raise UsageError(f"--sensitivity: {path} {problem}: run that folder's sweep again")
    return row


def _sensitivity_rows(folders: list[str], rows: list[dict]) -> dict[str, list[dict]]:
    """The finished rows of each ``--sensitivity`` folder, by what sets its configuration apart
    from this run's; a folder whose rows were run under several configurations is refused."""
    from pathlib import Path

    from .bench.claims import setting_label
    from .errors import UsageError

    out = {}
    done = [r for r in rows if r.get("status") == "done"]
    for folder in folders:
        found = [_sensitivity_row(p) for p in sorted((Path(folder) / "rows").glob("*.json"))]
        found = [r for r in found if r.get("status") == "done"]
        configs = {json.dumps(r.get("config"), sort_keys=True) for r in found}
        if not found or not done:
            raise UsageError(f"--sensitivity {folder}: no finished rows to compare (here or there)")
        if len(configs) > 1:
            raise UsageError(
                f"--sensitivity {folder}: its rows were run under {len(configs)} configurations; "
                "give each setting its own folder"
            )
        out[setting_label(found, done)] = found
    return out


def _cmd_diagnose(args) -> int:
    from .bench.diagnose import diagnose
    from .bench.presets import PRESETS
    from .config import with_overrides
    from .io import write_json_atomic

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


def _weights_users() -> dict[str, list[str]]:
    """Which registered encoders and segmenters load each weights entry."""
    from .registry import ENCODERS, SEGMENTERS

    users: dict[str, list[str]] = {}
    for kind, registry in (("encoder", ENCODERS), ("segmenter", SEGMENTERS)):
        for entry in registry.entries():
            if entry.weights:
                users.setdefault(entry.weights, []).append(f"{kind} {entry.name}")
    return users


def _cmd_weights(args) -> int:
    from .what import weights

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


def _cmd_methods(args) -> int:
    from .bench.methods import all_methods
    from .bench.presets import PRESETS
    from .bench.rows import missing_weights
    from .registry import BACKENDS, ENCODERS, POLICIES, SEGMENTERS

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


def _cmd_tasks(args) -> int:
    from .task.spec import load_task, task_names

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
    from .demos.dataset import collect, report_dict
    from .io import write_json_atomic
    from .task.spec import load_task

    load_task(args.task)  # validate the task file before any simulator starts
    recorder = None
    if args.rerun:
        from .viz.recorders import DemoRecorder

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
        _print_recordings(recorder.written, args.rerun)
    if args.report_json:
        write_json_atomic(args.report_json, report_dict(report))
    return 0


def _print_recordings(paths, folder: str) -> None:
    megabytes = sum(p.stat().st_size for p in paths) / 1e6
    print(
        f"{len(paths)} rerun recording(s) in {folder} ({megabytes:.2f} MB); "
        f"open with `pocr-bench view {shlex.quote(str(folder))}`"
    )


def _cmd_view(args) -> int:
    from .viz.view import view

    return view(args.path, args.web, args.web_port, args.port)


def _cmd_setup(args) -> int:
    from .sim import vulkan
    from .where.pipeline import compile_kernels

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


def _cmd_parity(args) -> int:
    from tqdm import tqdm

    from .bench.parity import format_table, task_parity, write_reports
    from .task.spec import load_task, task_names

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


COMMANDS = {
    "methods": _cmd_methods,
    "setup": _cmd_setup,
    "parity": _cmd_parity,
    "tasks": _cmd_tasks,
    "collect": _cmd_collect,
    "segcheck": _cmd_segcheck,
    "run": _cmd_run,
    "diagnose": _cmd_diagnose,
    "view": _cmd_view,
    "explain": _cmd_explain,
    "export": _cmd_export,
    "lerobot-env": _cmd_lerobot_env,
    "weights": _cmd_weights,
}


WRITES_THE_CACHE = ("setup", "parity", "collect", "segcheck", "run", "diagnose", "explain")


def _check_the_cache() -> None:
    """The shared cache (meshes, Vulkan, screening models) is written by every command that builds
    a scene; a place that cannot take it fails now, not inside the first scene."""
    from .assets import cache_dir
    from .io import unwritable_reason

    reason = unwritable_reason(cache_dir())
    if reason:
        raise UsageError(
            f"the cache folder {cache_dir()} cannot be used: {reason}: set POCR_CACHE_DIR to a writable folder"
        )


def _terminate(signum, frame):
    raise Terminated()


def _os_error_fix(number: int | None) -> str:
    """What to do about an OS error met while working, by its kind."""
    import errno

    if number == errno.ENOENT:
        return "a file or folder it needs is missing: check the path (was it moved or deleted?)"
    if number in (errno.ENOSPC, errno.EDQUOT):
        return "free the space or choose another place"
    if number in (errno.EACCES, errno.EPERM, errno.EROFS):
        return "choose a writable place"
    return "check the path and the disk"


def main(argv: list[str] | None = None) -> int:
    import signal

    from .bench import loopback

    if os.environ.get(loopback.ENTERED) == "1" and os.getpid() == 1:
        loopback.bring_up_loopback()  # the first process of the runner's namespace: see bench/loopback.py
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        args = build_parser().parse_args(argv)
        args.argv = list(sys.argv[1:] if argv is None else argv)
        if args.command in WRITES_THE_CACHE:
            _check_the_cache()
        return COMMANDS[args.command](args)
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


if __name__ == "__main__":
    sys.exit(main())
