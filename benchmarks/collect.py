"""Collection speed: each simulator's bare loop vs the harness, PyBullet vs SAPIEN, demos per minute per task.

    python benchmarks/collect.py [--task pick_up_cup] [--repeats 5] [--backend-demos 10] [--demos 5]

For one expert episode on each backend the harness (reset with its visibility check, keyframe
execution with IK, recording, keyframe discovery, rendering the stored frames, HDF5 writing) is
timed against a bare loop of the simulator's own calls over the same episode: the same joint
trajectory, the same number of physics steps and the same frames rendered. The ratio bare /
harness is the share of the harness's time that simulation and rendering need anyway (goal ≥ 0.7).

Then the same collection (task, demos, collection seed, image size) runs on each backend and
the demos per minute are printed side by side with the ratio SAPIEN / PyBullet. A collection's
start (building the simulator, and for SAPIEN the renderer's first picture: several seconds of
pipeline set-up on lavapipe) is timed apart, from a collection of one demo, so the demos per
minute are the rate of a long collection and not of a 10-demo one.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import pocr_bench  # noqa: E402, F401  (first: numpy and torch pick their CPU kernels as they load)

# isort: split

import h5py  # noqa: E402
import pybullet as pb  # noqa: E402

from pocr_bench.demos.dataset import collect, episode_arrays, run_expert_episode  # noqa: E402
from pocr_bench.registry import BACKENDS  # noqa: E402
from pocr_bench.sim.env import KeyframeEnv  # noqa: E402
from pocr_bench.task.spec import task_names  # noqa: E402


def harness_episode(env: KeyframeEnv, seed: int, out: Path) -> tuple[float, dict]:
    start = time.perf_counter()
    episode = run_expert_episode(env, seed)
    arrays = episode_arrays(env, episode)
    with h5py.File(out, "w") as f:
        for key, value in arrays.items():
            compressed = {"compression": "gzip", "compression_opts": 1} if key.startswith("obs/") else {}
            f.create_dataset(key, data=value, **compressed)
    return time.perf_counter() - start, arrays


def bare_loop(env: KeyframeEnv, seed: int, arrays: dict, backend: str) -> float:
    """The same episode with the simulator's own calls only: drive the joints along the recorded
    trajectory (one joint command per recorded frame), step the same number of times, and
    render the same frames, so the images have the same content as the harness's."""
    env.reset(seed=seed)
    step, command, render = (_pybullet_calls if backend == "pybullet" else _sapien_calls)(env)
    trajectory = arrays["dense/joint_positions"]
    rendered = set(arrays["frame_index"].tolist())
    start = time.perf_counter()
    for _ in range(int(0.1 * env.backend.sim_hz)):
        step()
    for frame, q in enumerate(trajectory):
        if frame in rendered:
            render()
        command(q)
        for _ in range(env.record_every):
            step()
    return time.perf_counter() - start


def _pybullet_calls(env):
    backend, client = env.backend, env.backend.client
    size, joints = env.camera.image_size, list(range(7)) + [9, 10]

    def render():
        pb.getCameraImage(
            size,
            size,
            backend.view_matrix,
            backend.projection_matrix,
            renderer=pb.ER_TINY_RENDERER,
            physicsClientId=client,
        )

    def command(q):
        pb.setJointMotorControlArray(
            backend.robot, joints, pb.POSITION_CONTROL, targetPositions=list(q), physicsClientId=client
        )

    return lambda: pb.stepSimulation(physicsClientId=client), command, render


def _sapien_calls(env):
    backend = env.backend
    scene, camera = backend.scene, backend.render_camera(env.camera.image_size)

    def render():
        scene.update_render()
        camera.take_picture()
        camera.get_picture("Color"), camera.get_picture("Segmentation")

    def command(q):
        for joint, target in zip(backend.joints, q):
            joint.set_drive_target(float(target))

    return scene.step, command, render


def episode_ratio(task: str, backend: str, image_size: int, repeats: int) -> tuple[float, float, float, str]:
    """Median bare and harness seconds per episode, their ratio, and what an episode holds."""
    env = KeyframeEnv(task, image_size=image_size, backend=backend)
    ratios, harness_times, bare_times = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        # One episode first, untimed: a backend's start (for SAPIEN the renderer's first picture,
        # seconds on lavapipe) is timed apart below and is not part of an episode's cost.
        bare_loop(env, 0, harness_episode(env, seed=0, out=Path(tmp) / "warm-up.h5")[1], backend)
        for r in range(repeats):
            harness, arrays = harness_episode(env, seed=r, out=Path(tmp) / f"{r}.h5")
            bare = bare_loop(env, r, arrays, backend)
            ratios.append(bare / harness)
            harness_times.append(harness)
            bare_times.append(bare)
    steps = len(arrays["dense/joint_positions"]) * env.record_every
    env.close()
    size = f"about {steps} sim steps and {len(arrays['frame_index'])} renders per episode"
    return statistics.median(bare_times), statistics.median(harness_times), statistics.median(ratios), size


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="pick_up_cup")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--demos", type=int, default=5, help="demos per task for the demos/minute table (0 skips it)"
    )
    parser.add_argument(
        "--backend-demos",
        type=int,
        default=10,
        help="demos per backend for the PyBullet / SAPIEN comparison (0 skips it)",
    )
    parser.add_argument("--image-size", type=int, default=128)
    args = parser.parse_args()
    if args.backend_demos == 1 or args.backend_demos < 0:
        parser.error("--backend-demos: 0 (skip) or at least 2 (the per-demo cost is the difference from 1)")
    if args.repeats < 1 or args.demos < 0:
        parser.error("--repeats must be at least 1 and --demos at least 0")

    print(f"task {args.task}, image {args.image_size}², median of {args.repeats} expert episodes:")
    print(f"{'backend':10s} {'bare ms':>9s} {'harness ms':>11s} {'bare/harness':>13s}   (goal >= 0.7)")
    for backend in BACKENDS.names():
        bare, harness, ratio, size = episode_ratio(args.task, backend, args.image_size, args.repeats)
        print(f"{backend:10s} {bare * 1000:9.1f} {harness * 1000:11.1f} {ratio:13.2f}   ({size})")

    if args.backend_demos:
        rates = {}
        print(
            f"\n{args.backend_demos} demos of {args.task} at {args.image_size}², collection seed 0, on each backend"
            " (a collection's start, the simulator's and renderer's set-up, is timed apart: one demo"
            " collected alone, and the per-demo cost from the difference):"
        )
        print(f"{'backend':10s} {'demos/min':>9s} {'s/demo':>7s} {'start s':>8s} {'expert success':>15s}")
        with tempfile.TemporaryDirectory() as tmp:
            for backend in BACKENDS.names():
                one, many = (
                    collect(
                        args.task,
                        count,
                        seed=0,
                        out_dir=Path(tmp) / f"{backend}-{count}",
                        image_size=args.image_size,
                        backend=backend,
                        progress=False,
                    )
                    for count in (1, args.backend_demos)
                )
                per_demo = (many.seconds - one.seconds) / max(args.backend_demos - 1, 1)
                # PyBullet's start is shorter than the spread of a demo's time: the estimate
                # can come out a few hundredths below zero, which no start is.
                start = max(one.seconds - per_demo, 0.0)
                rates[backend] = 60.0 / per_demo
                print(
                    f"{backend:10s} {rates[backend]:9.1f} {per_demo:7.2f} {start:8.1f} "
                    f"{many.successes:>7d}/{many.attempts:<7d}"
                )
        print(f"ratio sapien/pybullet (demos/min once started): {rates['sapien'] / rates['pybullet']:.2f}")

    if args.demos:
        print(f"\n{'task':32s} {'demos/min':>9s} {'expert success':>15s}")
        with tempfile.TemporaryDirectory() as tmp:
            for task in task_names():
                report = collect(
                    task, args.demos, seed=0, out_dir=tmp, image_size=args.image_size, progress=False
                )
                print(
                    f"{task:32s} {report.demos_per_minute:9.1f} {report.successes:>7d}/{report.attempts:<7d}"
                )


if __name__ == "__main__":
    main()
