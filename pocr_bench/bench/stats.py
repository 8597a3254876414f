"""Interval estimates for success rates: mean ± s.e. over seeds, and stratified-bootstrap CIs.

A cell of a table is one (task, method) over several training seeds, each evaluated on the same
fixed rollout seeds. Its estimate is the mean of the per-seed success rates. The 95 % CI comes
from ``scipy.stats.bootstrap`` with one sample per training seed: each seed's rollouts are
resampled within that seed (the seeds are the strata, as in rliable's stratified bootstrap),
percentile method. The interval is the rollouts' noise within the seeds; the standard error is
the spread between seeds, which with 3 seeds can be the larger of the two, so a verdict also
asks every seed to agree (:mod:`pocr_bench.bench.claims`). Comparisons are paired: two methods saw the
same rollout seeds, so the difference is taken rollout by rollout within each training seed,
then bootstrapped the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RESAMPLES = 4000
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Estimate:
    mean: float
    se: float  # standard error over seeds (0 with one seed)
    low: float  # 95 % CI
    high: float
    seeds: int
    rollouts: int  # per seed
    seed_means: tuple[float, ...] = ()

    def percent(self) -> str:
        """'63.3 ± 2.4 [55.3, 71.3]' in %; one seed has no standard error: '64.0 [50.0, 76.0]'."""
        spread = f" ± {100 * self.se:.1f}" if self.seeds > 1 else ""
        return f"{100 * self.mean:.1f}{spread} [{100 * self.low:.1f}, {100 * self.high:.1f}]"


def _mean_of_means(*samples, axis=-1):
    return np.mean([np.mean(s, axis=axis) for s in samples], axis=0)


def estimate(per_seed: list[list[float]]) -> Estimate:
    """``per_seed``: for each training seed, its rollouts' outcomes (1 success, 0 failure; for a
    paired difference, -1..1)."""
    samples = [np.asarray(s, dtype=np.float64) for s in per_seed if len(s)]
    if not samples:
        raise ValueError("no rollouts to estimate from")
    means = np.array([s.mean() for s in samples])
    mean = float(means.mean())
    se = float(means.std(ddof=1) / np.sqrt(len(means))) if len(means) > 1 else 0.0
    low, high = _interval(samples, _mean_of_means, mean)
    return Estimate(
        mean, se, low, high, len(samples), min(len(s) for s in samples), tuple(float(m) for m in means)
    )


def _interval(samples: list[np.ndarray], statistic, mean: float) -> tuple[float, float]:
    """The 95 % percentile interval of ``statistic`` under resampling every sample (stratum)
    within itself, seeded; none when no stratum varies (every resample gives ``mean``)."""
    if all(np.all(s == s[0]) for s in samples):
        return mean, mean
    from scipy.stats import bootstrap

    result = bootstrap(
        samples,
        statistic,
        n_resamples=RESAMPLES,
        confidence_level=CONFIDENCE,
        method="percentile",
        vectorized=True,
        rng=np.random.default_rng(0),
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def paired_outcomes(a: dict[int, list[int]], b: dict[int, list[int]]) -> list[np.ndarray]:
    """a − b rollout by rollout for each training seed both have (the common prefix of the same
    evaluation seeds); empty when they share no seed."""
    pairs = [(np.asarray(a[s], float), np.asarray(b[s], float)) for s in sorted(set(a) & set(b))]
    return [x[: len(y)] - y[: len(x)] for x, y in pairs]


def paired_difference(a: dict[int, list[int]], b: dict[int, list[int]]) -> Estimate | None:
    """a − b over the training seeds both have, rollout by rollout (the same evaluation seeds);
    None when they share no seed."""
    differences = paired_outcomes(a, b)
    return estimate(differences) if differences else None


def pooled_estimate(per_task: dict[str, list[list[float]]]) -> Estimate:
    """The mean over tasks of each task's mean over its training seeds, with a 95 % CI from the
    stratified bootstrap: every (task, training seed) is a stratum whose rollouts are resampled
    within it, as :func:`estimate` does for one task. Each task weighs the same whatever its seed
    count. ``seed_means`` are the tasks' means; ``seeds`` the strata."""
    tasks = [t for t, seeds in per_task.items() if any(len(s) for s in seeds)]
    if not tasks:
        raise ValueError("no rollouts to estimate from")
    samples, owner = [], []
    for i, task in enumerate(tasks):
        for outcomes in per_task[task]:
            if len(outcomes):
                samples.append(np.asarray(outcomes, dtype=np.float64))
                owner.append(i)
    owner = np.array(owner)

    def statistic(*resampled, axis=-1):
        means = np.stack([np.mean(s, axis=axis) for s in resampled])  # (strata, ...)
        return np.mean([means[owner == i].mean(axis=0) for i in range(len(tasks))], axis=0)

    task_means = tuple(
        float(np.mean([s.mean() for s, o in zip(samples, owner) if o == i])) for i in range(len(tasks))
    )
    mean = float(np.mean(task_means))
    se = float(np.std(task_means, ddof=1) / np.sqrt(len(tasks))) if len(tasks) > 1 else 0.0
    low, high = _interval(samples, statistic, mean)
    return Estimate(mean, se, low, high, len(samples), min(len(s) for s in samples), task_means)
