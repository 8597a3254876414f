"""Rollout speed: the harness's `evaluate()` against the bare loop of the same episodes.

    python benchmarks/evaluate.py [--rollouts 6] [--methods state pocr/gt-effnet ...] [--parallel 3]

For one method of each kind (the ceiling, GT slots with a frozen embedding, a flat frozen
feature, Scratch, VIMA's object crops) a policy is trained for a few steps on `smoke` demos of
pick_up_cup, then rolled out ``--rollouts`` times by `evaluate()`, the loop every run uses:
observe, represent, act, classify each step's slot errors, attribute failures. The bare loop
replays the very keyframe actions that policy took on the same seeds, with the simulation, the
rendering and the representation of every observation (the where pipeline and the frozen
encoder) but nothing else. Goal: harness >= 0.8x the bare loop's rollouts/s. One torch thread,
as every run has; both loops measured side by side, twice in alternation (the best kept).

A second table sets ``--parallel`` episodes side by side (`evaluation.parallel_episodes`: one
env each, their frames encoded in one call) against one after another, and says whether the
rollouts came out the same (their successes and their first keyframes' errors, to the bit).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import pocr_bench  # noqa: E402, F401  (first: numpy and torch pick their CPU kernels as they load)

# isort: split

import torch  # noqa: E402

from pocr_bench import make_env  # noqa: E402
from pocr_bench.bench.methods import get_method  # noqa: E402
from pocr_bench.bench.presets import Job, resolve_preset  # noqa: E402
from pocr_bench.bench.run import keyframe_budget, training_inputs, with_keyframe_budget  # noqa: E402
from pocr_bench.config import TrainConfig  # noqa: E402
from pocr_bench.learn.evaluate import evaluate, evaluation_seeds  # noqa: E402
from pocr_bench.learn.train import decode_action  # noqa: E402

METHODS = ["state", "pocr/gt-effnet", "effnet", "scratch", "vima/gt"]
TASK = "pick_up_cup"


def trained(preset, name: str, out: Path, envs: int):
    """A policy of the method after a few gradient steps, its observer and ``envs`` rollout envs."""
    method = get_method(name)
    job = Job(TASK, name, 0, preset.config.data.demos)
    inputs = training_inputs(preset, job, method, out, None)
    frames, observer, demos = inputs.frames, inputs.observer, inputs.demos
    config = preset.config
    policy, _ = frames.train(method, replace(config, train=TrainConfig(steps=20)), 0)
    task = with_keyframe_budget(TASK, keyframe_budget(demos))
    return policy.eval(), observer, [make_env(task, image_size=config.data.image_size) for _ in range(envs)]


def harness_seconds(envs, policy, observer, seeds) -> tuple[float, list, list]:
    """Seconds of `evaluate()` over the seeds in ``envs``, its outcomes (successes and first
    keyframe errors), and (with one env) the actions the policy took, in order."""
    taken = []
    act = policy.act

    def recording_act(inputs, state=None):
        out, state = act(inputs, state)
        taken.append(decode_action(out.cpu().numpy()[0]))
        return out, state

    policy.act = recording_act
    try:
        start = time.perf_counter()
        result = evaluate(envs, policy, observer, seeds)
        return time.perf_counter() - start, (result.successes, result.first_keyframe_errors), taken
    finally:
        policy.act = act


def bare_seconds(env, observer, seeds, actions) -> float:
    """The same episodes: reset, then per step represent the observation and apply the recorded
    action, until the episode ends as it did."""
    queue = list(actions)
    start = time.perf_counter()
    with torch.no_grad():
        for seed in seeds:
            obs, _ = env.reset(seed=seed)
            binding = None
            for step in range(env.task.max_keyframes):
                frames = observer([obs], [step], [env], [binding])[1]
                binding = frames[0].binding if frames[0] is not None else None
                obs, _, terminated, truncated, _ = env.step(queue.pop(0))
                if terminated or truncated:
                    break
    if queue:
        raise RuntimeError(f"the bare loop replayed {len(actions) - len(queue)} of {len(actions)} actions")
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rollouts", type=int, default=6)
    parser.add_argument("--methods", nargs="+", default=METHODS)
    parser.add_argument(
        "--parallel", type=int, default=3, help="episodes stepped side by side in the second table"
    )
    args = parser.parse_args()
    if args.rollouts < 1 or args.parallel < 1:
        parser.error("--rollouts and --parallel must be at least 1")
    torch.set_num_threads(1)
    preset = resolve_preset("smoke", tasks=[TASK], methods=args.methods, seeds=[0])
    out = Path(tempfile.mkdtemp(prefix="pocr-bench-"))
    seeds = evaluation_seeds(args.rollouts)
    side_by_side = {}  # method -> (speed ratio, same outcomes)
    print(f"rollouts of {TASK}, {args.rollouts} seeds, 1 thread: harness evaluate() vs the bare loop")
    print(f"  {'method':16s} {'harness':>13s} {'bare':>13s} {'ratio':>6s}   (goal ratio >= 0.8)")
    for name in args.methods:
        policy, observer, envs = trained(preset, name, out, args.parallel)
        harness = bare = parallel = float("inf")
        for _ in range(2):  # alternating, the best of each kept
            seconds, alone, actions = harness_seconds(envs[:1], policy, observer, seeds)
            harness = min(harness, seconds)
            bare = min(bare, bare_seconds(envs[0], observer, seeds, actions))
            seconds, together, _ = harness_seconds(envs, policy, observer, seeds)
            parallel = min(parallel, seconds)
        print(
            f"  {name:16s} {len(seeds) / harness:7.2f} roll/s {len(seeds) / bare:7.2f} roll/s "
            f"{bare / harness:6.2f}   ({len(actions)} keyframe steps)"
        )
        side_by_side[name] = (harness / parallel, together == alone)
        for env in envs:
            env.close()
    print(f"\n{args.parallel} episodes side by side (evaluation.parallel_episodes) vs one after another:")
    print(f"  {'method':16s} {'speed ratio':>11s}   same outcomes (successes, first keyframes' errors)")
    for name, (ratio, same) in side_by_side.items():
        print(f"  {name:16s} {ratio:11.2f}   {'yes' if same else 'no'}")


if __name__ == "__main__":
    main()
