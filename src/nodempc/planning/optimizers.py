"""Sampling optimisers over discrete action sequences. They know nothing about models.

An objective maps a batch of action sequences (M, H) (int64) to costs (M,); lower is better.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

Objective = Callable[[torch.Tensor], torch.Tensor]


def sample_categorical(probs: torch.Tensor, n: int, generator: torch.Generator) -> torch.Tensor:
    """Draw n sequences from independent per-step categoricals: probs (H, A) -> (n, H) int64."""
    u = torch.rand(n, probs.shape[0], 1, generator=generator, dtype=probs.dtype, device=probs.device)
    cdf = probs.cumsum(-1)  # (H, A)
    return (u > cdf).sum(-1).clamp_max(probs.shape[1] - 1)


def with_candidates(seqs: torch.Tensor, candidates: torch.Tensor | None) -> torch.Tensor:
    """Replace the first rows of sampled sequences (M, H) by given candidates (k, H), if any."""
    if candidates is None:
        return seqs
    return torch.cat([candidates.to(seqs), seqs[candidates.shape[0] :]], 0)


@dataclass
class OptimResult:
    best: torch.Tensor  # (H,) best action sequence found
    best_cost: float
    probs: torch.Tensor  # (H, A) final sampling distribution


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
        freq = torch.nn.functional.one_hot(elites, probs.shape[1]).to(probs.dtype).mean(0)  # (H, A)
        probs = (1 - self.smoothing) * probs + self.smoothing * freq
        probs = probs.clamp_min(self.prob_floor)
        return probs / probs.sum(-1, keepdim=True)

    def optimize(
        self, objective: Objective, probs: torch.Tensor, generator: torch.Generator, candidates: torch.Tensor | None = None
    ) -> OptimResult:
        """Minimise ``objective`` starting from ``probs`` (H, A); ``candidates`` (k, H) join the first draw."""
        best, best_cost = None, float("inf")
        for i in range(self.iterations):
            seqs = sample_categorical(probs, self.samples, generator)  # (M, H)
            if i == 0:
                seqs = with_candidates(seqs, candidates)
            costs = objective(seqs)  # (M,)
            order = torch.argsort(costs, stable=True)
            if float(costs[order[0]]) < best_cost:
                best, best_cost = seqs[order[0]].clone(), float(costs[order[0]])
            probs = self._update(probs, seqs[order[: self.n_elite]])
        assert best is not None
        return OptimResult(best, best_cost, probs)


class RandomShooting:
    """Uniform random sequences, keep the best over all iterations (the report's planner).

    The iterations are independent draws from one fixed distribution, so all ``samples x iterations``
    sequences are evaluated in one batch: the same search, without the per-iteration overhead.
    """

    def __init__(self, samples: int, iterations: int) -> None:
        self.samples, self.iterations = samples, iterations

    def optimize(
        self, objective: Objective, probs: torch.Tensor, generator: torch.Generator, candidates: torch.Tensor | None = None
    ) -> OptimResult:
        uniform = torch.full_like(probs, 1.0 / probs.shape[1])
        seqs = with_candidates(sample_categorical(uniform, self.samples * self.iterations, generator), candidates)  # (M x it, H)
        costs = objective(seqs)
        j = int(torch.argmin(costs))
        return OptimResult(seqs[j].clone(), float(costs[j]), uniform)
