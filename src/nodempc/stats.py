"""The statistics of every comparison the pipeline draws (the protocol: docs/statistics.md).

* **Replicates.** A claim about an architecture is a claim about the models its training makes, so its
  replicate is one trained model (a model seed), not an episode. Episodes are paired across controllers
  by episode seed: every controller and every model seed plays the same starts.
* **A controller's summary** averages each episode over its model seeds first, so its intervals count
  each episode once (``n`` = episodes): ``episode_means`` and ``wilson_interval`` of the seed-averaged
  successes. Per-seed summaries stay beside it.
* **Against a reference on the same episodes** (a learned controller against the oracle): the paired mean
  difference of each model seed over the shared episodes, then a t interval over seeds (``n`` = seeds),
  with a hierarchical bootstrap beside it (resample seeds, then episodes within each): ``vs_reference``.
* **Two architectures** (their seeds are independent models): Welch's t interval of the difference of their
  per-seed means, with the same bootstrap on each side: ``between``.
* **Verdicts** (``decide``): "better" or "worse" only when the seed-level test rejects a zero difference
  after Holm's correction over the family of comparisons one metrics file makes for one cost;
  "equivalent" only when two one-sided tests (TOST) reject a difference beyond +/- the margin, also after
  Holm; every other case is "no detectable difference". With one model seed there is no seed-level test:
  always "no detectable difference".
"""

from __future__ import annotations

from collections.abc import Container, Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats as _scipy_stats

VERDICTS = ("better", "worse", "equivalent", "no detectable difference")
LEVEL = 0.95


def mean_ci95(x: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """Mean and the 95% Student-t interval of the mean: (mean, low, high); a single value has a zero-width interval."""
    x = np.asarray(x, dtype=np.float64)
    m = float(x.mean())
    if len(x) < 2:
        return m, m, m
    half = float(_scipy_stats.t.ppf(0.975, len(x) - 1)) * float(x.std(ddof=1)) / np.sqrt(len(x))
    return m, m - half, m + half


def wilson_interval(successes: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score 95% interval of a success rate; ``successes`` may be fractional (episodes averaged over model seeds)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(max(p * (1 - p), 0.0) / n + z**2 / (4 * n**2)) / denom
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def episode_means(values: np.ndarray) -> np.ndarray:
    """(S, N) values of S model seeds on N episodes -> (N,): each episode averaged over the seeds, so it counts once."""
    return np.atleast_2d(np.asarray(values, dtype=np.float64)).mean(0)


def _t_test(estimate: float, se: float, df: float, margin: float) -> tuple[float, list[float], float]:
    """(p of a zero difference, the 95% interval, p of TOST within +/- margin) of a t statistic's estimate."""
    if se == 0.0:  # every replicate agrees exactly
        return (0.0 if estimate != 0.0 else 1.0), [estimate, estimate], (0.0 if abs(estimate) < margin else 1.0)
    half = float(_scipy_stats.t.ppf(0.5 + LEVEL / 2, df)) * se
    p = float(2 * _scipy_stats.t.sf(abs(estimate) / se, df))
    p_tost = max(float(_scipy_stats.t.sf((estimate + margin) / se, df)), float(_scipy_stats.t.cdf((estimate - margin) / se, df)))
    return p, [estimate - half, estimate + half], p_tost


def _seed_values(values: np.ndarray, reduce: str) -> np.ndarray:
    return np.median(values, 1) if reduce == "median" else values.mean(1)


def _bootstrap(groups: Sequence[np.ndarray], signs: Sequence[float], resamples: int, rng: np.random.Generator, reduce: str) -> list[float]:
    """95% percentile interval of sum_g sign_g * mean over resampled seeds of the (reduced) resampled episodes of group g."""
    total = np.zeros(resamples)
    for values, sign in zip(groups, signs, strict=True):
        s, n = values.shape
        seeds = rng.integers(0, s, size=(resamples, s))
        episodes = rng.integers(0, n, size=(resamples, s, n))
        drawn = values[seeds[:, :, None], episodes]  # (B, S, N)
        per_seed = np.median(drawn, 2) if reduce == "median" else drawn.mean(2)
        total += sign * per_seed.mean(1)
    lo, hi = np.percentile(total, [100 * (1 - LEVEL) / 2, 100 * (1 + LEVEL) / 2])
    return [float(lo), float(hi)]


def vs_reference(values: np.ndarray, reference: np.ndarray, margin: float, resamples: int = 2000, seed: int | Sequence[int] = 0,
                 higher_is_better: bool = False, replicate: str = "seeds") -> dict[str, Any]:
    """A controller with S model seeds against a reference on the same N episodes (paired by episode seed).

    Args:
        values: (S, N) the controller's figure (e.g. steps to the line) per model seed and episode.
        reference: (N,) the reference's figure on the same episodes (the oracle: no model seeds), or (S, N) the same
            model seeds' figure elsewhere (e.g. at another control rate): then each seed is paired with itself.
        margin: the equivalence margin, in the figure's units.
        replicate: ``seeds`` (an architecture claim: the verdict tests over model seeds) or ``episodes`` (a controller
            without model seeds, such as the oracle at two rates: the verdict tests over episodes).

    Returns:
        ``mean_diff`` and ``ci95`` (over episodes of the seed-averaged difference: what these models did on these
        episodes), ``n`` (episodes), ``seed_level`` ({"n": S, "mean_diff", "ci95", "p", "p_equivalence"}: the
        architecture claim), ``bootstrap`` ({"ci95"}: seeds, then episodes within each), ``margin``, ``replicate``
        and a provisional ``verdict`` (``decide`` sets the family's).
    """
    values, reference = np.atleast_2d(np.asarray(values, dtype=np.float64)), np.asarray(reference, dtype=np.float64)
    if values.shape[1] != reference.shape[-1] or (reference.ndim == 2 and reference.shape != values.shape):
        raise ValueError(f"vs_reference: {values.shape} values against {reference.shape} reference values")
    diffs = values - reference  # (S, N)
    by_episode = episode_means(diffs)
    m, lo, hi = mean_ci95(by_episode)
    per_seed = diffs.mean(1)
    s = len(per_seed)
    seed_level: dict[str, Any] = {"n": s, "mean_diff": float(per_seed.mean()), "ci95": None, "p": None, "p_equivalence": None}
    if s >= 2:
        p, ci, p_eq = _t_test(float(per_seed.mean()), float(per_seed.std(ddof=1) / np.sqrt(s)), s - 1, margin)
        seed_level.update(ci95=ci, p=p, p_equivalence=p_eq)
    out: dict[str, Any] = {"mean_diff": m, "ci95": [lo, hi], "n": int(diffs.shape[1]), "seed_level": seed_level,
                           "bootstrap": {"ci95": _bootstrap([diffs], [1.0], resamples, np.random.default_rng(seed), "mean")},
                           "margin": float(margin), "higher_is_better": higher_is_better, "replicate": replicate}
    if replicate == "episodes":
        n = len(by_episode)
        se = float(by_episode.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0
        p, _, p_eq = _t_test(m, se, max(n - 1, 1), margin)
        out["episode_level"] = {"p": p, "p_equivalence": p_eq}
    elif replicate != "seeds":
        raise ValueError(f"vs_reference: replicate must be seeds or episodes, got {replicate!r}")
    return {**out, "verdict": _verdict(out, *_tested(out), 0.05)}


def _tested(c: dict[str, Any]) -> tuple[float | None, float | None]:
    """(p, p of equivalence) of the level that carries the comparison's verdict."""
    level = c["episode_level"] if c.get("replicate") == "episodes" else c["seed_level"]
    return level["p"], level["p_equivalence"]


def between(a: np.ndarray, b: np.ndarray, margin: float, resamples: int = 2000, seed: int | Sequence[int] = 0, higher_is_better: bool = False,
            reduce: str = "mean") -> dict[str, Any]:
    """Architecture ``a`` against architecture ``b``: (Sa, N) and (Sb, N) figures of independent model seeds on the same N
    episodes (or starts). ``reduce``: how a seed's episodes make its value (``mean``, or ``median`` for valid horizons).

    Returns the fields of ``vs_reference``: ``mean_diff`` and ``ci95`` over episodes of the seed-averaged difference,
    ``seed_level`` from Welch's t over the per-seed values (``n``: Sa, ``n_other``: Sb), ``bootstrap`` (seeds, then episodes,
    on each side).
    """
    a, b = np.atleast_2d(np.asarray(a, dtype=np.float64)), np.atleast_2d(np.asarray(b, dtype=np.float64))
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"between: {a.shape[1]} episodes against {b.shape[1]}")
    m, lo, hi = mean_ci95(episode_means(a) - episode_means(b))
    va, vb = _seed_values(a, reduce), _seed_values(b, reduce)
    est = float(va.mean() - vb.mean())
    seed_level: dict[str, Any] = {"n": len(va), "n_other": len(vb), "mean_diff": est, "ci95": None, "p": None, "p_equivalence": None}
    if len(va) >= 2 and len(vb) >= 2:
        qa, qb = va.var(ddof=1) / len(va), vb.var(ddof=1) / len(vb)
        se = float(np.sqrt(qa + qb))
        df = (qa + qb) ** 2 / (qa**2 / (len(va) - 1) + qb**2 / (len(vb) - 1)) if se > 0 else 1.0
        p, ci, p_eq = _t_test(est, se, df, margin)
        seed_level.update(ci95=ci, p=p, p_equivalence=p_eq, df=float(df))
    boot = _bootstrap([a, b], [1.0, -1.0], resamples, np.random.default_rng(seed), reduce)
    out = {"mean_diff": m, "ci95": [lo, hi], "n": int(a.shape[1]), "seed_level": seed_level, "bootstrap": {"ci95": boot},
           "margin": float(margin), "higher_is_better": higher_is_better, "replicate": "seeds"}
    return {**out, "verdict": _verdict(out, *_tested(out), 0.05)}


def holm(pvalues: Sequence[float | None]) -> list[float | None]:
    """Holm's step-down adjusted p-values (family-wise error); None stays None and is not counted in the family."""
    idx = [i for i, p in enumerate(pvalues) if p is not None]
    order = sorted(idx, key=lambda i: pvalues[i])  # type: ignore[arg-type, return-value]
    out: list[float | None] = [None] * len(pvalues)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(order) - rank) * float(pvalues[i])))  # type: ignore[arg-type]
        out[i] = running
    return out


def _verdict(c: dict[str, Any], p: float | None, p_equivalence: float | None, alpha: float) -> str:
    if p is not None and p < alpha:
        lower = (c["episode_level" if c.get("replicate") == "episodes" else "seed_level"].get("mean_diff", c["mean_diff"])) < 0
        return "better" if lower != c["higher_is_better"] else "worse"
    if p_equivalence is not None and p_equivalence < alpha:
        return "equivalent"
    return "no detectable difference"


def decide(family: Iterable[dict[str, Any]], alpha: float = 0.05) -> list[dict[str, Any]]:
    """Set each comparison's ``verdict`` (one of ``VERDICTS``) with Holm's correction over the ``family``, in place.

    Adds ``p_holm`` and ``p_equivalence_holm`` to the tested level (``seed_level``, or ``episode_level`` for a controller
    without model seeds) and ``family`` (its size) and ``alpha`` to each comparison.
    """
    family = list(family)
    tested = [_tested(c) for c in family]
    p = holm([t[0] for t in tested])
    p_eq = holm([t[1] for t in tested])
    for c, pi, qi in zip(family, p, p_eq, strict=True):
        level = c["episode_level"] if c.get("replicate") == "episodes" else c["seed_level"]
        level["p_holm"], level["p_equivalence_holm"] = pi, qi
        c["family"], c["alpha"] = len(family), alpha
        c["verdict"] = _verdict(c, pi, qi, alpha)
    return family


def compare(values: Mapping[str, np.ndarray], reference: str, focus: str | None = None, *, margin_fraction: float, alpha: float = 0.05,
            resamples: int = 2000, seed: int = 0, higher_is_better: bool = False, seeded: Container[str] = ()) -> dict[str, dict[str, Any]]:
    """Every comparison of one family (one metrics file, one cost), decided together (``decide``).

    Args:
        values: name -> (S, N) figure per model seed and episode; every name on the same N episodes (paired).
        reference: the name every other is held to (``vs_reference``); its figure must have one row.
        focus: the architecture compared with each other one in ``seeded`` (``between``), or None.
        margin_fraction: the equivalence margin as a fraction of the reference's mean figure.
        seeded: names whose rows are model seeds (architecture claims, tested over seeds); the others over episodes.

    Returns:
        name -> {"vs_reference": comparison} for every other name, with ``"vs": {other: comparison}`` for the focus.
    """
    ref = np.atleast_2d(np.asarray(values[reference], dtype=np.float64))
    if ref.shape[0] != 1:
        raise ValueError(f"compare: the reference {reference!r} has {ref.shape[0]} rows; it must have one (no model seeds)")
    margin = margin_fraction * abs(float(ref.mean()))
    out: dict[str, dict[str, Any]] = {}
    family: list[dict[str, Any]] = []
    for i, (name, v) in enumerate(values.items()):
        if name == reference:
            continue
        c = vs_reference(v, ref[0], margin, resamples, [seed, i], higher_is_better, "seeds" if name in seeded else "episodes")
        out[name] = {"vs_reference": c}
        family.append(c)
    if focus is not None and focus in seeded:
        out[focus]["vs"] = {}
        for j, other in enumerate(n for n in values if n in seeded and n != focus):
            c = between(values[focus], values[other], margin, resamples, [seed, 1000 + j], higher_is_better)
            out[focus]["vs"][other] = c
            family.append(c)
    decide(family, alpha)
    return out
