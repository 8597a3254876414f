"""The scripted experts on held-out seeds, and how often a task's placement is drawn again.

    python benchmarks/experts.py [--episodes 200] [--backend pybullet] [--first-seed 100000] [TASK ...]

For every task (default: all), the expert's episode on each of ``--episodes`` seeds from
``--first-seed`` on (seeds no demo collection uses: collections start at 0): whether it succeeded,
and how many placements the reset drew and threw away before the episode's own (out of the arm's
reach, or not all in the camera's view). Prints one markdown row per task.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import pocr_bench  # noqa: E402  (first: numpy and torch pick their CPU kernels as they load)

# isort: split

from scipy.stats import binomtest  # noqa: E402

from pocr_bench.demos.expert import expert_rollout  # noqa: E402
from pocr_bench.task.spec import task_names  # noqa: E402


def expert_success(task: str, episodes: int, backend: str, first_seed: int) -> dict:
    env = pocr_bench.make_env(task, backend=backend, image_size=64)
    succeeded, redraws, failed = 0, 0, []
    start = time.perf_counter()
    for seed in range(first_seed, first_seed + episodes):
        _, success = expert_rollout(env, seed)
        succeeded += success
        redraws += env.placement_redraws
        if not success:
            failed.append(seed)
    env.close()
    return {
        "succeeded": succeeded,
        "redraws": redraws,
        "failed": failed,
        "seconds": time.perf_counter() - start,
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tasks", nargs="*", help="task names (default: every task)")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--backend", default="pybullet")
    parser.add_argument("--first-seed", type=int, default=100_000)
    args = parser.parse_args(argv)
    print(f"{args.backend}, seeds {args.first_seed}..{args.first_seed + args.episodes - 1}")
    print("| task | expert success | 95 % interval | placements drawn again per episode | failed seeds | s |")
    print("|---|---|---|---|---|---|")
    for task in args.tasks or task_names():
        result = expert_success(task, args.episodes, args.backend, args.first_seed)
        low, high = binomtest(result["succeeded"], args.episodes).proportion_ci(method="wilson")
        print(
            f"| `{task}` | {result['succeeded']}/{args.episodes} = {100 * result['succeeded'] / args.episodes:.1f} % "
            f"| [{100 * low:.1f}, {100 * high:.1f}] | {result['redraws'] / args.episodes:.2f} "
            f"| {' '.join(map(str, result['failed'][:8])) or '-'} | {result['seconds']:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
