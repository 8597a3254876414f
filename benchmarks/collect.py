"""Collection speed: the bare PyBullet loop vs the harness, and demos per minute per task.

    python benchmarks/collect.py [--task pick_up_cup] [--repeats 3] [--demos 5]

For one expert episode the harness (keyframe execution with IK, recording, keyframe discovery,
rendering the stored frames, HDF5 writing) is timed against a bare loop making the same number
of ``stepSimulation`` and ``getCameraImage`` calls on the same scene. The ratio bare / harness
is the share of the harness's time spent in unavoidable simulation and rendering (goal ≥ 0.7).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import h5py
import pybullet as pb

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pocr_bench.demos.dataset import collect, episode_arrays, run_expert_episode  # noqa: E402
from pocr_bench.sim.env import KeyframeEnv  # noqa: E402
from pocr_bench.taskspec import task_names  # noqa: E402


def harness_episode(env: KeyframeEnv, seed: int, out: Path) -> tuple[float, int, int]:
    start = time.perf_counter()
    episode = run_expert_episode(env, seed)
    steps = env.sim_steps + int(0.1 * env.backend.sim_hz)  # plus the settle at reset
    arrays = episode_arrays(env, episode)
    with h5py.File(out, "w") as f:
        for key, value in arrays.items():
            f.create_dataset(key, data=value, compression="gzip" if key.startswith("obs/") else None)
    renders = len(arrays["actions"]) + 1  # stored frames + the visibility check at reset
    return time.perf_counter() - start, steps, renders


def bare_loop(env: KeyframeEnv, steps: int, renders: int) -> float:
    backend = env.backend
    size = env.camera.image_size
    start = time.perf_counter()
    for _ in range(steps):
        pb.stepSimulation(physicsClientId=backend.client)
    for _ in range(renders):
        pb.getCameraImage(size, size, backend._view, backend._proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=backend.client)
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="pick_up_cup")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--demos", type=int, default=5, help="demos per task for the demos/minute table (0 skips it)")
    parser.add_argument("--image-size", type=int, default=128)
    args = parser.parse_args()

    env = KeyframeEnv(args.task, image_size=args.image_size)
    ratios, harness_times, bare_times = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            harness, steps, renders = harness_episode(env, seed=r, out=Path(tmp) / f"{r}.h5")
            env.reset(seed=r)
            bare = bare_loop(env, steps, renders)
            ratios.append(bare / harness)
            harness_times.append(harness)
            bare_times.append(bare)
    print(f"task {args.task}, image {args.image_size}², {steps} sim steps and {renders} renders per episode")
    print(f"bare PyBullet loop  : {statistics.median(bare_times) * 1000:7.1f} ms / episode")
    print(f"harness (collect)   : {statistics.median(harness_times) * 1000:7.1f} ms / episode")
    print(f"ratio bare/harness  : {statistics.median(ratios):.2f}  (goal >= 0.7)")
    env.close()

    if args.demos:
        print(f"\n{'task':32s} {'demos/min':>9s} {'expert success':>15s}")
        with tempfile.TemporaryDirectory() as tmp:
            for task in task_names():
                report = collect(task, args.demos, seed=0, out_dir=tmp, image_size=args.image_size, progress=False)
                print(f"{task:32s} {report.demos_per_minute:9.1f} {report.successes:>7d}/{report.attempts:<7d}")


if __name__ == "__main__":
    main()
