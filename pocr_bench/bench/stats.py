"""Interval estimates for success rates: the mean over training seeds, with a 95 % interval that
resamples both the seeds and the rollouts.

A cell of a table is one (task, method) over several training seeds, each evaluated on the same
fixed rollout seeds (the same scenes, in the same order). Its estimate is the mean of the
per-seed success rates. Its 95 % interval is a two-level percentile bootstrap:

- the training seeds are resampled within the task, by rliable's stratified bootstrap
  (Agarwal et al. 2021; ``StratifiedBootstrap``, and ``StratifiedIndependentBootstrap`` for the
  two sides of a comparison, whose seeds are independent runs);
- the rollouts are resampled within every drawn seed: one draw of the evaluation scenes per
  resample, shared by every seed and both sides, since they all saw the same scenes.

So the interval holds the spread between seeds as well as the rollouts' noise. Pooled over
tasks, the statistic is the mean over tasks of each task's mean, each task resampled on its own
(a stratum). The interval with the seeds held fixed and only the rollouts resampled is kept
beside it (``rollouts_low`` / ``rollouts_high``): :mod:`pocr_bench.bench.claims` lists where the
two disagree on a verdict.

The interquartile mean and the probability of improvement are rliable's metrics on the score
matrix of per-seed success rates (seeds × tasks), with rliable's own interval over the seeds.
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass, replace

import numpy as np

RESAMPLES = 2000
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Estimate:
    mean: float
    se: float  # standard error over seed_means: the seeds' (a pooled estimate's: the tasks'); 0 with one
    low: float  # 95 % interval, seeds and rollouts resampled
    high: float
    seeds: int
    rollouts: int  # per seed
    seed_means: tuple[float, ...] = ()
    rollouts_low: float = float("nan")  # 95 % interval, the seeds held fixed
    rollouts_high: float = float("nan")

    def percent(self) -> str:
        """'63.3 ± 2.4 [55.3, 71.3]' in %; with no standard error, '64.0 [50.0, 76.0]': one seed, or
        a pooled estimate over one task (its standard error is over the tasks)."""
        spread = f" ± {100 * self.se:.1f}" if len(self.seed_means) > 1 else ""
        return f"{100 * self.mean:.1f}{spread} [{100 * self.low:.1f}, {100 * self.high:.1f}]"


@contextlib.contextmanager
def _numpy_global_seed(seed: int):
    """rliable's bootstraps draw from NumPy's global generator: seeded here, and put back after."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


@functools.cache
def _seed_draws(counts: tuple[int, ...], stream: int) -> tuple[np.ndarray, ...]:
    """For each side with ``counts[i]`` seeds, (RESAMPLES, counts[i]) seed indices drawn with
    replacement by rliable's stratified bootstrap (sides independently); ``stream`` tells apart
    the tasks of a pooled estimate, which are resampled independently."""
    from rliable import library  # noqa: PLC0415 (start-up: rliable takes 3 s, with arch and matplotlib)

    indices = [np.arange(n)[:, None] for n in counts]
    if len(indices) == 1:
        bootstrap = library.StratifiedBootstrap(indices[0])
    else:
        bootstrap = library.StratifiedIndependentBootstrap(*indices)
    with _numpy_global_seed(1000 + stream):
        draws = [tuple(side[:, 0] for side in data) for data, _ in bootstrap.bootstrap(RESAMPLES)]
    return tuple(np.stack([d[i] for d in draws]) for i in range(len(counts)))


@functools.cache
def _rollout_weights(rollouts: int, stream: int, seed: int = -1) -> np.ndarray:
    """(RESAMPLES, rollouts): how often each evaluation scene is drawn in each resample, / rollouts;
    one draw for every seed (``seed`` -1) or a training seed's own."""
    draws = np.random.default_rng((2000, stream, seed + 1)).integers(rollouts, size=(RESAMPLES, rollouts))
    counts = np.zeros((RESAMPLES, rollouts))
    np.add.at(counts, (np.arange(RESAMPLES)[:, None], draws), 1.0)
    return counts / rollouts


def _matrix(per_seed: list) -> np.ndarray:
    """Per-seed outcomes -> (seeds, rollouts), cut to the rollouts every seed has."""
    samples = [np.asarray(s, dtype=np.float64) for s in per_seed if len(s)]
    if not samples:
        raise ValueError("no rollouts to estimate from")
    length = min(len(s) for s in samples)
    return np.stack([s[:length] for s in samples])


def _replicates(sides: list[np.ndarray], stream: int) -> tuple[np.ndarray, np.ndarray]:
    """Resamples of ``sides[0] − sides[1]`` (or of ``sides[0]`` alone), each (RESAMPLES,): with
    the seeds and the rollouts resampled (one draw of the scenes for every seed and both sides),
    and with the seeds held, each seed's rollouts resampled on their own (shared by the sides'
    seeds of the same index), as the intervals were before the seeds were resampled."""
    rollouts = min(m.shape[1] for m in sides)
    weights = _rollout_weights(rollouts, stream)
    seed_draws = _seed_draws(tuple(len(m) for m in sides), stream)
    both, held = [], []
    for matrix, draw in zip(sides, seed_draws):
        matrix = matrix[:, :rollouts]
        per_seed = weights @ matrix.T  # (RESAMPLES, seeds)
        both.append(np.take_along_axis(per_seed, draw, axis=1).mean(1))
        own = [_rollout_weights(rollouts, stream, s) @ outcomes for s, outcomes in enumerate(matrix)]
        held.append(np.mean(own, axis=0))
    if len(sides) == 1:
        return both[0], held[0]
    return both[0] - both[1], held[0] - held[1]


def _interval(replicates: np.ndarray) -> tuple[float, float]:
    tail = 100 * (1 - CONFIDENCE) / 2
    low, high = np.percentile(replicates, [tail, 100 - tail])
    return float(low), float(high)


def _estimate(means: np.ndarray, rollouts: int, both: np.ndarray, held: np.ndarray) -> Estimate:
    """From the per-seed (or per-task) means and the two kinds of resamples."""
    mean = float(means.mean())
    se = float(means.std(ddof=1) / np.sqrt(len(means))) if len(means) > 1 else 0.0
    (low, high), (rollouts_low, rollouts_high) = _interval(both), _interval(held)
    return Estimate(
        mean,
        se,
        low,
        high,
        len(means),
        rollouts,
        tuple(float(m) for m in means),
        rollouts_low,
        rollouts_high,
    )


def estimate(per_seed: list[list[float]], stream: int = 0) -> Estimate:
    """``per_seed``: for each training seed, its rollouts' outcomes (1 success, 0 failure; or a
    drop, -1..1)."""
    matrix = _matrix(per_seed)
    return _estimate(matrix.mean(1), matrix.shape[1], *_replicates([matrix], stream))


def difference(a: list[list[float]], b: list[list[float]], stream: int = 0) -> Estimate:
    """a − b: the difference of the two sides' means over their own training seeds, each side's
    seeds resampled independently and the rollouts (the same scenes) resampled jointly.
    ``seed_means`` pairs seed i of one side with seed i of the other, for the seeds' agreement."""
    sides = [_matrix(a), _matrix(b)]
    rollouts = min(m.shape[1] for m in sides)
    paired = min(len(m) for m in sides)
    means = sides[0][:paired, :rollouts].mean(1) - sides[1][:paired, :rollouts].mean(1)
    result = _estimate(means, rollouts, *_replicates(sides, stream))
    # The point estimate is the difference of the sides' means, over all of each side's seeds.
    return replace(result, mean=float(sides[0][:, :rollouts].mean() - sides[1][:, :rollouts].mean()))


def _seed_lists(outcomes: dict[int, list]) -> list[list]:
    return [outcomes[s] for s in sorted(outcomes)]


def paired_difference(a: dict[int, list[int]], b: dict[int, list[int]]) -> Estimate | None:
    """a − b over each side's training seeds (by seed: outcomes); None when a side has none."""
    if not a or not b:
        return None
    return difference(_seed_lists(a), _seed_lists(b))


def pooled_estimate(per_task: dict[str, list[list[float]]]) -> Estimate:
    """The mean over tasks of each task's mean over its training seeds; every task resampled on
    its own (seeds and rollouts, as :func:`estimate`), so each weighs the same whatever its seed
    count. ``seed_means`` are the tasks' means; ``seeds`` the (task, seed) strata."""
    return _pooled({t: [_matrix(s)] for t, s in per_task.items() if any(len(x) for x in s)})


def pooled_difference(per_task: dict[str, tuple[dict, dict]]) -> Estimate:
    """The mean over tasks of each task's a − b (:func:`difference`), tasks resampled independently."""
    return _pooled({t: [_matrix(_seed_lists(a)), _matrix(_seed_lists(b))] for t, (a, b) in per_task.items()})


def _pooled(sides_by_task: dict[str, list[np.ndarray]]) -> Estimate:
    if not sides_by_task:
        raise ValueError("no rollouts to estimate from")
    both, held, means = [], [], []
    for stream, sides in enumerate(sides_by_task.values()):
        rollouts = min(m.shape[1] for m in sides)
        task_means = [m[:, :rollouts].mean() for m in sides]
        means.append(task_means[0] - (task_means[1] if len(sides) > 1 else 0.0))
        b, h = _replicates(sides, stream)
        both.append(b)
        held.append(h)
    rollouts = min(m.shape[1] for sides in sides_by_task.values() for m in sides)
    result = _estimate(np.array(means), rollouts, np.mean(both, 0), np.mean(held, 0))
    return replace(result, seeds=sum(len(sides[0]) for sides in sides_by_task.values()))


def pooled_share_interval(strata: dict[str, list[list[bool]]]) -> tuple[float, float] | None:
    """95 % interval of a share pooled over clustered trials: hits over trials, where ``strata``
    maps each task to its training seeds' trials (each seed's list of hits, True or False). A
    two-level percentile bootstrap: each task's seeds resampled on their own by rliable's
    stratified bootstrap, then the trials of every drawn seed (a copy of a seed drawn twice
    resampled twice). Resamples that draw no trial at all are left out; None without trials."""
    rng = np.random.default_rng(4000)
    hits, trials = np.zeros(RESAMPLES), np.zeros(RESAMPLES)
    for stream, seeds in enumerate(strata.values()):
        if not seeds:
            continue
        sizes = np.array([len(s) for s in seeds])
        rates = np.array([np.mean(s) if len(s) else 0.0 for s in seeds])
        (draw,) = _seed_draws((len(seeds),), stream)
        # Drawing n trials with replacement from n hits-or-misses counts a binomial number of hits.
        hits += rng.binomial(sizes[draw], rates[draw]).sum(1)
        trials += sizes[draw].sum(1)
    drawn = trials > 0
    if not drawn.any():
        return None
    return _interval(hits[drawn] / trials[drawn])


@dataclass(frozen=True)
class Aggregates:
    """rliable's aggregate metrics of two sides' score matrices (seeds × tasks, success rates):
    each side's interquartile mean with its 95 % interval over the seeds (rliable's stratified
    bootstrap), and the probability of improvement (its point estimate: rliable computes it by
    a Mann-Whitney test per task, some 10 ms a call, too slow to resample for every claim)."""

    iqm_better: tuple[float, float, float]  # point, low, high
    iqm_worse: tuple[float, float, float]
    improvement: float  # P(better > worse) on a task, averaged over tasks

    def text(self) -> str:
        def one(value):
            return f"{100 * value[0]:.1f} [{100 * value[1]:.1f}, {100 * value[2]:.1f}]"

        return f"IQM {one(self.iqm_better)} vs {one(self.iqm_worse)}; P(improvement) {self.improvement:.2f}"


def aggregates(per_task: dict[str, tuple[dict, dict]]) -> Aggregates | None:
    """IQM of each side and the probability of improvement over the tasks given, on the seeds
    every task has on both sides; None where fewer than two such seeds remain (no interval)."""
    from rliable import metrics  # noqa: PLC0415 (start-up: as in _seed_draws)

    if not per_task:
        return None
    common = set.intersection(*({*a} & {*b} for a, b in per_task.values()))
    if len(common) < 2:
        return None
    seeds = sorted(common)
    better = np.array([[np.mean(a[s]) for a, _ in per_task.values()] for s in seeds])
    worse = np.array([[np.mean(b[s]) for _, b in per_task.values()] for s in seeds])

    return Aggregates(
        _iqm(better.tobytes(), better.shape),
        _iqm(worse.tobytes(), worse.shape),
        float(metrics.probability_of_improvement(better, worse)),
    )


IQM_RESAMPLES = 1000  # each calls SciPy's trim_mean, some 0.2 ms a call


@functools.cache
def _iqm(scores: bytes, shape: tuple[int, int]) -> tuple[float, float, float]:
    """rliable's interquartile mean of a (seeds, tasks) score matrix with its 95 % interval over
    the seeds; cached, as a method's side recurs in several claims."""
    from rliable import library, metrics  # noqa: PLC0415 (start-up: as in _seed_draws)

    matrix = np.frombuffer(scores).reshape(shape)
    with _numpy_global_seed(3000):
        point, interval = library.get_interval_estimates(
            {"side": matrix}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=IQM_RESAMPLES
        )
    return float(point["side"][0]), float(interval["side"][0][0]), float(interval["side"][1][0])
