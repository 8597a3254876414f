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
    if all(np.all(s == s[0]) for s in samples):
        low = high = mean  # no variation within any seed: every resample gives the same mean
    else:
        from scipy.stats import bootstrap

        result = bootstrap(
            samples,
            _mean_of_means,
            n_resamples=RESAMPLES,
            confidence_level=CONFIDENCE,
            method="percentile",
            vectorized=True,
            rng=np.random.default_rng(0),
        )
        low, high = float(result.confidence_interval.low), float(result.confidence_interval.high)
    return Estimate(
        mean, se, low, high, len(samples), min(len(s) for s in samples), tuple(float(m) for m in means)
    )


def paired_difference(a: dict[int, list[int]], b: dict[int, list[int]]) -> Estimate | None:
    """a − b over the training seeds both have, rollout by rollout (the same evaluation seeds);
    None when they share no seed."""
    shared = sorted(set(a) & set(b))
    pairs = [(np.asarray(a[s], float), np.asarray(b[s], float)) for s in shared]
    pairs = [(x[: len(y)], y[: len(x)]) for x, y in pairs]  # the common prefix of the same rollout seeds
    if not pairs:
        return None
    return estimate([x - y for x, y in pairs])
