"""Sweep scaling over local workers, and each method's stage costs against an earlier checkout.

    python benchmarks/sweep.py [--seeds 2]
    python benchmarks/sweep.py --stages [--before DIR] [--demos 20]

The `smoke` preset with four methods of unequal cost (`scratch` trains a CNN, `state` a small
MLP) and ``--seeds`` seeds: 8 runs by default, demos and encodings cached beforehand so that
every sweep only trains and evaluates. Measured side by side in one run:

1. one worker;
2. two workers, runs started in the sweep's order (seed by seed, longest first, a run never
   started while another run makes its encoding); goal: >= 1.8x one worker;
3. two workers, runs started as listed (the order before scheduling), for comparison;
4. the finished sweep started again: its cost as a fraction of the first (goal <= 5 %).

``--stages``: the study's costliest methods (the weight-free segmenter's slots with and without
an embedding and without screening, Scratch, VIMA) and two cheap ones, one run each on
``pick_up_cup`` at a reduced scale (``--demos`` demos, 300 steps, 5 rollouts), one worker, from
nothing but a shared demo file: each run's encoding and its training + evaluation, as its row
records them. With ``--before DIR`` (a checkout of earlier code, e.g. ``git worktree add DIR
<commit>``) the same sweep runs on that code too, alternately, ``--repeats`` times each, and the table
sets the fastest of each side's side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pocr_bench.bench import sweep  # noqa: E402
from pocr_bench.bench.presets import resolve_preset  # noqa: E402
from pocr_bench.demos.dataset import collect  # noqa: E402

METHODS = ["scratch", "pocr/gt-effnet", "effnet", "state"]
STAGE_METHODS = [
    "pocr/felzenszwalb-effnet",
    "pocr/felzenszwalb-none",
    "pocr/felzenszwalb-effnet/no-screen",
    "scratch",
    "vima/gt",
    "pocr/gt-none",
    "state",
]
HERE = Path(__file__).resolve().parent.parent


def stage_costs(tree: Path, demos_file: Path, demos: int, out: Path) -> dict[str, dict[str, float]]:
    """Each of STAGE_METHODS run once by the code in ``tree``, into a fresh ``out``: its row's
    encoding and training + evaluation seconds."""
    (out / "demos").mkdir(parents=True)
    os.symlink(demos_file, out / "demos" / demos_file.name)
    settings = [f"data.demos={demos}", "train.steps=300", "evaluation.every=300"]
    settings += ["evaluation.episodes=5", "evaluation.final_episodes=5"]
    command = [sys.executable, "-c", "from pocr_bench.cli import main; main()", "run", "--preset", "study"]
    command += ["--tasks", "pick_up_cup", "--methods", *STAGE_METHODS, "--seeds", "0", "--workers", "1"]
    command += ["--out", str(out), "--no-progress", *[f"--set={s}" for s in settings]]
    environment = os.environ | {"PYTHONPATH": str(tree)}
    subprocess.run(command, cwd=tree, env=environment, check=True, stdout=subprocess.DEVNULL)
    rows = [json.loads(p.read_text()) for p in (out / "rows").glob("*.json")]
    return {r["method"]: r["timings"] for r in rows if r.get("status") == "done"}


def print_stage_costs(before: Path | None, demos: int, repeats: int) -> None:
    root = Path(tempfile.mkdtemp(prefix="pocr-bench-stages-"))
    try:
        collect("pick_up_cup", demos, seed=0, out_dir=root / "demos", progress=False)
        demos_file = root / "demos" / "pick_up_cup.h5"
        sides = {"after": HERE} | ({"before": before.resolve()} if before else {})
        best: dict[str, dict[str, dict[str, float]]] = {}
        for attempt in range(repeats):
            for label, tree in sides.items():
                costs = stage_costs(tree, demos_file, demos, root / f"{label}{attempt}")
                for method, timings in costs.items():
                    kept = best.setdefault(label, {}).get(method)
                    total = timings["encode_s"] + timings["train_eval_s"]
                    if kept is None or total < kept["encode_s"] + kept["train_eval_s"]:
                        best[label][method] = timings
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(f"stage costs, pick_up_cup, {demos} demos, 300 steps, 5 rollouts, 1 worker (s; best of the runs):")
    header = f"  {'method':36s} {'encode':>8s} {'train+eval':>11s}"
    if before:
        header += f"   {'before: encode':>14s} {'train+eval':>11s}   {'total before/after':>18s}"
    print(header)
    for method in STAGE_METHODS:
        after = best["after"].get(method)
        if after is None:
            continue
        line = f"  {method:36s} {after['encode_s']:8.1f} {after['train_eval_s']:11.1f}"
        old = best.get("before", {}).get(method)
        if old is not None:
            ratio = (old["encode_s"] + old["train_eval_s"]) / (after["encode_s"] + after["train_eval_s"])
            line += f"   {old['encode_s']:14.1f} {old['train_eval_s']:11.1f}   {ratio:17.2f}x"
        print(line)
    for label in sides:
        summed = sum(t["encode_s"] + t["train_eval_s"] for t in best[label].values())
        print(f"  summed, {label}: {summed:.1f} s")


def sweep_seconds(out: Path, workers: int, seeds: list[int]) -> float:
    start = time.perf_counter()
    sweep.run_sweep(
        resolve_preset("smoke", methods=METHODS, seeds=seeds), out, workers=workers, progress=False
    )
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--stages", action="store_true", help="each method's stage costs instead")
    parser.add_argument("--before", type=Path, help="with --stages: a checkout of earlier code to compare")
    parser.add_argument("--demos", type=int, default=20, help="with --stages: demos per run (default 20)")
    parser.add_argument("--repeats", type=int, default=2, help="with --stages: runs per side (default 2)")
    args = parser.parse_args()
    if args.before is not None and not (args.before / "pocr_bench").is_dir():
        parser.error(f"--before {args.before}: not a checkout of this project (no pocr_bench folder in it)")
    if args.demos < 2 or args.repeats < 1:
        parser.error("--demos is at least 2 and --repeats at least 1")
    if args.stages:
        print_stage_costs(args.before, args.demos, args.repeats)
        return
    seeds = list(range(args.seeds))
    root = Path(tempfile.mkdtemp(prefix="pocr-bench-"))
    scheduled = sweep.run_order
    try:
        warm = root / "warm"
        sweep.run_sweep(resolve_preset("smoke", methods=METHODS, seeds=[99]), warm, progress=False)
        timings = {}
        for label, workers, order in (
            ("1 worker", 1, scheduled),
            ("2 workers, scheduled", 2, scheduled),
            ("2 workers, as listed", 2, lambda items, *_: items),
        ):
            out = root / label.replace(" ", "_").replace(",", "")
            shutil.copytree(warm, out, ignore=shutil.ignore_patterns("rows", "reports", "manifest.json"))
            sweep.run_order = order
            timings[label] = sweep_seconds(out, workers, seeds)
        sweep.run_order = scheduled
        again = sweep_seconds(root / "1_worker", 1, seeds)
    finally:
        sweep.run_order = scheduled
        shutil.rmtree(root, ignore_errors=True)
    runs = len(METHODS) * len(seeds)
    print(
        f"smoke sweep, {runs} runs ({', '.join(METHODS)} x {len(seeds)} seeds), demos and encodings cached:"
    )
    one = timings["1 worker"]
    for label, seconds in timings.items():
        goal = "   (goal >= 1.8x)" if label == "2 workers, scheduled" else ""
        print(f"  {label:22s}: {seconds:6.1f} s   speed-up {one / seconds:.2f}x{goal}")
    share = 100 * again / one
    print(
        f"  the same sweep again, all rows finished: {again:.2f} s = {share:.1f} % of the first (goal <= 5 %)"
    )


if __name__ == "__main__":
    main()
