"""Sampling optimisers over discrete action sequences, batched over independent problems. They know nothing about models.

An objective maps action sequences (E, M, H) (int64) of E independent problems (episodes) to costs
(E, M); lower is better. Each problem draws from its own generator, so its result does not depend on
which other problems share the batch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

Objective = Callable[[torch.Tensor], torch.Tensor]


def sample_categorical(probs: torch.Tensor, n: int, generator: torch.Generator) -> torch.Tensor:
    """Draw n sequences from independent per-step categoricals: probs (H, A) -> (n, H) int64."""
    u = torch.rand(n, probs.shape[0], 1, generator=generator, dtype=probs.dtype, device=probs.device)
    cdf = probs.cumsum(-1)  # (H, A)
    return (u > cdf).sum(-1).clamp_max(probs.shape[1] - 1)


def sample_batch(probs: torch.Tensor, n: int, generators: Sequence[torch.Generator]) -> torch.Tensor:
    """``sample_categorical`` for each problem from its own generator: probs (E, H, A) -> (E, n, H)."""
    return torch.stack([sample_categorical(p, n, g) for p, g in zip(probs, generators, strict=True)])


def with_candidates(seqs: torch.Tensor, candidates: torch.Tensor | None) -> torch.Tensor:
    """Replace the first rows of each problem's sampled sequences (E, M, H) by its candidates (E, k, H), if any."""
    if candidates is None:
        return seqs
    return torch.cat([candidates.to(seqs), seqs[:, candidates.shape[1] :]], 1)


@dataclass
class OptimResult:
    best: torch.Tensor  # (E, H) best action sequence found per problem
    best_cost: torch.Tensor  # (E,) float64
    probs: torch.Tensor  # (E, H, A) final sampling distributions


def _keep_better(best: OptimResult | None, seqs: torch.Tensor, costs: torch.Tensor, probs: torch.Tensor) -> OptimResult:
    """Fold one batch of (E, M, H) sequences and (E, M) costs into the best so far (first minimum wins ties)."""
    j = torch.argmin(costs, 1)  # (E,) first index of the minimum, as a stable sort would put first
    rows = torch.arange(seqs.shape[0], device=seqs.device)
    cand, cand_cost = seqs[rows, j], costs[rows, j]
    if best is None:
        return OptimResult(cand.clone(), cand_cost.clone(), probs)
    better = cand_cost < best.best_cost
    return OptimResult(torch.where(better[:, None], cand, best.best), torch.where(better, cand_cost, best.best_cost), probs)


class CEM:
    """Cross-entropy method over a categorical distribution per time step.

    Each iteration samples ``samples`` sequences (plus any given candidates), keeps the
    ``elite_fraction`` best, and moves the distribution towards the elites' action frequencies:
    ``p <- (1 - smoothing) p + smoothing f_elite``, then floors each probability at ``prob_floor``
    so that no action is ruled out for good.
    """

    def __init__(self, samples: int, iterations: int, elite_fraction: float, smoothing: float, prob_floor: float) -> None:
        self.samples, self.iterations = samples, iterations
        self.n_elite = max(1, round(elite_fraction * samples))
        self.smoothing, self.prob_floor = smoothing, prob_floor

    def _update(self, probs: torch.Tensor, elites: torch.Tensor) -> torch.Tensor:
        """probs (E, H, A), elites (E, n_elite, H) -> smoothed, floored probs (E, H, A)."""
        freq = torch.nn.functional.one_hot(elites, probs.shape[-1]).to(probs.dtype).mean(1)  # (E, H, A)
        probs = (1 - self.smoothing) * probs + self.smoothing * freq
        probs = probs.clamp_min(self.prob_floor)
        return probs / probs.sum(-1, keepdim=True)

    def optimize(
        self, objective: Objective, probs: torch.Tensor, generators: Sequence[torch.Generator], candidates: torch.Tensor | None = None
    ) -> OptimResult:
        """Minimise ``objective`` from ``probs`` (E, H, A); ``candidates`` (E, k, H) join each problem's first draw."""
        best = None
        for i in range(self.iterations):
            seqs = sample_batch(probs, self.samples, generators)  # (E, M, H)
            if i == 0:
                seqs = with_candidates(seqs, candidates)
            costs = objective(seqs)  # (E, M)
            best = _keep_better(best, seqs, costs, probs)
            elite_idx = torch.argsort(costs, dim=1, stable=True)[:, : self.n_elite]  # (E, n_elite)
            elites = torch.gather(seqs, 1, elite_idx[..., None].expand(-1, -1, seqs.shape[2]))
            probs = self._update(probs, elites)
        assert best is not None
        best.probs = probs
        return best


class RandomShooting:
    """Uniform random sequences, keep the best over all iterations (the report's planner).

    The iterations are independent draws from one fixed distribution, so all ``samples x iterations``
    sequences are evaluated in one batch: the same search, without the per-iteration overhead.
    """

    def __init__(self, samples: int, iterations: int) -> None:
        self.samples, self.iterations = samples, iterations

    def optimize(
        self, objective: Objective, probs: torch.Tensor, generators: Sequence[torch.Generator], candidates: torch.Tensor | None = None
    ) -> OptimResult:
        uniform = torch.full_like(probs, 1.0 / probs.shape[-1])
        seqs = with_candidates(sample_batch(uniform, self.samples * self.iterations, generators), candidates)  # (E, M x it, H)
        return _keep_better(None, seqs, objective(seqs), uniform)
