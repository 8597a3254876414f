"""What fewer physics steps per keyframe would give: the arm's moves at 1x and 2x their speed.

    python benchmarks/move_speed.py [--task pick_up_cup] [--seeds 0 1 2] [--speeds 1 2]

Physics is the largest part of a run that learns nothing from pixels (`state`), and most of its
steps are the keyframe moves' ramps (the settle waits stop at their minimum). A move twice as
fast takes half the steps, but it changes every demo and every rollout, so it would be a setting
of its own, not a free cut. This measures what it would cost: for each speed factor, the
`default` preset's demos of one task are collected with the ramps' linear and angular speeds
(and their shortest move) scaled, and `state` is trained and evaluated on them for each seed,
in this process, one thread. It prints the expert's attempts per stored demo, the runs' mean
train + eval seconds and each one's final success. Nothing is written.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import pocr_bench  # noqa: E402, F401  (first: numpy and torch pick their CPU kernels as they load)

# isort: split

import torch  # noqa: E402

from pocr_bench.bench.presets import Job, resolve_preset  # noqa: E402
from pocr_bench.bench.run import ensure_demos, run_one  # noqa: E402
from pocr_bench.demos.reader import read_demo_attributes  # noqa: E402
from pocr_bench.errors import UsageError  # noqa: E402
from pocr_bench.sim import env  # noqa: E402
from pocr_bench.task.spec import load_task  # noqa: E402


def at_speed(factor: float) -> None:
    """The keyframe controller's ramps ``factor`` times as fast as the shipped ones."""
    env.LINEAR_SPEED, env.ANGULAR_SPEED = SHIPPED["linear"] * factor, SHIPPED["angular"] * factor
    env.MIN_MOVE_S = SHIPPED["shortest"] / factor


def measure(task: str, seeds: list[int], factor: float) -> dict:
    at_speed(factor)
    preset = resolve_preset("default", tasks=[task], methods=["state"], seeds=seeds)
    with tempfile.TemporaryDirectory(prefix="pocr-bench-speed-") as root:
        out = Path(root)
        demo_file = ensure_demos(task, preset, out)
        attrs, stored = read_demo_attributes(demo_file)
        rows = [run_one(preset, Job(task, "state", seed, preset.config.data.demos), out) for seed in seeds]
    return {
        "attempts per demo": attrs["attempts"] / stored,
        "train + eval s": [row["timings"]["train_eval_s"] for row in rows],
        "success": [row["final_success"] for row in rows],
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="pick_up_cup")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--speeds", type=float, nargs="+", default=[1.0, 2.0])
    args = parser.parse_args()
    if any(factor <= 0 for factor in args.speeds):
        parser.error(f"--speeds {args.speeds}: each factor must be positive")

    try:
        load_task(args.task)
    except UsageError as error:
        parser.error(str(error))

    torch.set_num_threads(1)
    print(f"state on {args.task}, the default preset's settings, seeds {args.seeds}, one thread:")
    print(
        f"  {'speed':>5s} {'attempts/demo':>13s} {'train+eval s (mean)':>19s} {'final success per seed':>24s}"
    )
    for factor in args.speeds:
        found = measure(args.task, args.seeds, factor)
        seconds = statistics.mean(found["train + eval s"])
        success = " ".join(f"{s:.2f}" for s in found["success"])
        print(
            f"  {factor:5.1f} {found['attempts per demo']:13.2f} {seconds:19.1f} {success:>24s}", flush=True
        )


if __name__ == "__main__":
    SHIPPED = {"linear": env.LINEAR_SPEED, "angular": env.ANGULAR_SPEED, "shortest": env.MIN_MOVE_S}
    main()
