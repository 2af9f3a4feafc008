"""Interval estimates for the comparisons the report draws: t intervals of means, Wilson intervals of rates.

Controllers are compared on paired episodes (every controller runs the same episode seeds): the
difference of two controllers is taken per episode seed, and its mean gets a t interval. A learned
architecture with several model seeds is first averaged over its seeds per episode seed, so the
interval reflects the episodes, not seeds counted as extra episodes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import stats as _scipy_stats


def mean_ci95(x: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """Mean and the 95% Student-t interval of the mean: (mean, low, high); a single value has a zero-width interval."""
    x = np.asarray(x, dtype=np.float64)
    m = float(x.mean())
    if len(x) < 2:
        return m, m, m
    half = float(_scipy_stats.t.ppf(0.975, len(x) - 1)) * float(x.std(ddof=1)) / np.sqrt(len(x))
    return m, m - half, m + half


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score 95% interval of a success rate."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def paired_difference(values: np.ndarray, reference: np.ndarray) -> dict[str, float | list[float] | int | bool]:
    """Mean paired difference of a controller against a reference over the same episode seeds.

    Args:
        values: (S, N) the controller's value (e.g. steps to the line) for S model seeds on N episode seeds.
        reference: (N,) the reference controller's value on the same episode seeds.

    Returns:
        ``mean_diff_steps`` (mean over episodes of the seed-averaged value minus the reference), ``ci95``
        (its 95% t interval), ``n`` (episodes) and ``tie`` (whether the interval contains 0).
    """
    values, reference = np.atleast_2d(np.asarray(values, dtype=np.float64)), np.asarray(reference, dtype=np.float64)
    if values.shape[1] != reference.shape[0]:
        raise ValueError(f"paired_difference: {values.shape[1]} episodes against {reference.shape[0]} reference episodes")
    diff = values.mean(0) - reference  # (N,)
    m, lo, hi = mean_ci95(diff)
    return {"mean_diff_steps": m, "ci95": [lo, hi], "n": int(len(diff)), "tie": bool(lo <= 0.0 <= hi)}
