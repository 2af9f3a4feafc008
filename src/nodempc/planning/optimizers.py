"""Sampling optimisers over action sequences, batched over independent problems. They know nothing about models.

An objective maps action sequences (E, M, H) of E independent problems (episodes) to costs (E, M); lower is
better. The sequences are int64 action indices for the categorical optimisers (``CEM``, ``ICEM``,
``RandomShooting``) and float64 torques for ``GaussianCEM`` (a continuous action, Pendulum's). Each problem
draws from its own generator, so its result does not depend on which other problems share the batch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch

Objective = Callable[[torch.Tensor], torch.Tensor]


def sample_categorical(probs: torch.Tensor, n: int, generator: torch.Generator) -> torch.Tensor:
    """Draw n sequences from independent per-step categoricals: probs (H, A) -> (n, H) int64."""
    u = torch.rand(n, probs.shape[0], 1, generator=generator, dtype=probs.dtype, device=probs.device)
    cdf = probs.cumsum(-1)  # (H, A)
    return (u > cdf).sum(-1).clamp_max(probs.shape[1] - 1)


def sample_sticky(probs: torch.Tensor, n: int, generator: torch.Generator, stick: float) -> torch.Tensor:
    """``sample_categorical`` whose draws repeat the previous step's action with probability ``stick``: runs of one
    action, a discrete analogue of iCEM's coloured noise. probs (H, A) -> (n, H) int64 (``stick=0``: independent)."""
    draws = sample_categorical(probs, n, generator)
    if stick <= 0 or probs.shape[0] < 2:
        return draws
    keep = torch.rand(n, probs.shape[0], generator=generator, dtype=probs.dtype, device=probs.device) < stick
    keep[:, 0] = False
    steps = torch.arange(probs.shape[0], device=probs.device).expand(n, -1)
    source = torch.where(keep, 0, steps).cummax(1).values  # the last step that drew its own action
    return draws.gather(1, source)


def sample_batch(probs: torch.Tensor, n: int, generators: Sequence[torch.Generator], stick: float = 0.0) -> torch.Tensor:
    """``sample_sticky`` for each problem from its own generator: probs (E, H, A) -> (E, n, H)."""
    return torch.stack([sample_sticky(p, n, g, stick) for p, g in zip(probs, generators, strict=True)])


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
    elites: torch.Tensor | None = None  # (E, k, H) the last iteration's best sequences, for the next step (ICEM)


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


def _elites(seqs: torch.Tensor, costs: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The k cheapest (E, k, H) sequences of (E, M, H) and their (E, k) costs (stable: first index wins ties)."""
    idx = torch.argsort(costs, dim=1, stable=True)[:, :k]
    return torch.gather(seqs, 1, idx[..., None].expand(-1, -1, seqs.shape[2])), torch.gather(costs, 1, idx)


class ICEM(CEM):
    """CEM with iCEM's improvements (Pinneri et al. 2020), for categorical actions.

    * the population shrinks across iterations: ``samples / population_decay^i`` draws at iteration i
      (at least twice the elites);
    * a ``keep_elites`` fraction of the elites joins the next iteration (already scored), and is returned
      (``OptimResult.elites``) for the controller to shift into the next step's first draw;
    * the distribution's mode sequence (its shifted previous mean) is among the last iteration's candidates;
    * draws repeat the previous step's action with probability ``stick`` (``sample_sticky``).

    Elites are taken from each iteration's draws plus the kept ones, so a good sequence is never lost.
    """

    def __init__(self, samples: int, iterations: int, elite_fraction: float, smoothing: float, prob_floor: float,
                 population_decay: float = 1.0, keep_elites: float = 0.0, stick: float = 0.0) -> None:
        super().__init__(samples, iterations, elite_fraction, smoothing, prob_floor)
        if population_decay < 1:
            raise ValueError(f"population_decay must be >= 1, got {population_decay}")
        self.population_decay, self.stick = population_decay, stick
        self.n_keep = round(keep_elites * self.n_elite)

    def population(self, i: int) -> int:
        """Draws at iteration i (0-based)."""
        return max(2 * self.n_elite, round(self.samples / self.population_decay**i))

    def rollouts(self) -> int:
        """Sequences scored per plan (without the candidates): the planning cost's count."""
        return sum(self.population(i) for i in range(self.iterations))

    def optimize(
        self, objective: Objective, probs: torch.Tensor, generators: Sequence[torch.Generator], candidates: torch.Tensor | None = None
    ) -> OptimResult:
        best, kept, kept_cost = None, None, None
        for i in range(self.iterations):
            seqs = sample_batch(probs, self.population(i), generators, self.stick)  # (E, M_i, H)
            if i == 0:
                seqs = with_candidates(seqs, candidates)
            if i == self.iterations - 1:  # the mode sequence, after any candidates
                at = candidates.shape[1] if i == 0 and candidates is not None else 0
                if at < seqs.shape[1]:
                    seqs = torch.cat([seqs[:, :at], probs.argmax(-1)[:, None], seqs[:, at + 1 :]], 1)
            costs = objective(seqs)
            if kept is not None:
                seqs, costs = torch.cat([kept, seqs], 1), torch.cat([kept_cost, costs], 1)
            best = _keep_better(best, seqs, costs, probs)
            elites, elite_cost = _elites(seqs, costs, self.n_elite)
            probs = self._update(probs, elites)
            if self.n_keep:
                kept, kept_cost = elites[:, : self.n_keep], elite_cost[:, : self.n_keep]
        assert best is not None
        best.probs = probs
        best.elites = kept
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


def colored_noise(beta: float, n: int, horizon: int, generator: torch.Generator, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """(n, horizon) Gaussian noise of unit variance whose power falls as 1 / f^beta along the horizon (iCEM's
    coloured noise, Pinneri et al. 2020): beta 0 is white; beta 2 wanders slowly, as a torque held for a while does.

    Drawn in the frequency domain (amplitudes f^(-beta / 2), the lowest frequency standing in for f = 0), then
    divided by the standard deviation those amplitudes give each step (exactly: tests/test_plant_study.py).
    """
    if beta == 0 or horizon < 2:
        return torch.randn(n, horizon, generator=generator, dtype=dtype)
    f = torch.fft.rfftfreq(horizon, dtype=dtype)
    f[0] = f[1]
    amp = f ** (-beta / 2)
    real = torch.randn(n, amp.numel(), generator=generator, dtype=dtype) * amp
    imag = torch.randn(n, amp.numel(), generator=generator, dtype=dtype) * amp
    imag[:, 0] = 0.0
    real[:, 0] *= 2**0.5
    if horizon % 2 == 0:  # the Nyquist bin is real
        imag[:, -1] = 0.0
        real[:, -1] *= 2**0.5
    # Each step's variance after irfft: (2 a_0^2 + 4 sum of the complex bins' a_k^2 + 2 a_Nyquist^2) / horizon^2.
    weight = torch.full_like(amp, 4.0)
    weight[0] = 2.0
    if horizon % 2 == 0:
        weight[-1] = 2.0
    sigma = torch.sqrt((weight * amp**2).sum()) / horizon
    return torch.fft.irfft(torch.complex(real, imag), n=horizon) / sigma


class GaussianCEM:
    """The cross-entropy method over a continuous action: an independent Gaussian per time step, clipped to the
    action box [low, high]. With its defaults it is plain CEM; ``population_decay``, ``keep_elites`` and ``beta``
    (coloured noise) make it iCEM (Pinneri et al. 2020; mbrl-lib's ``ICEMOptimizer`` has the same three).

    Its distribution, as the controller warm-starts and shifts it, is an (E, H, 2) tensor of [mean, std] per step;
    ``initial`` gives the starting one (mean mid-box, std ``init_std``). Each iteration draws ``population(i)``
    sequences (plus candidates on the first), keeps the ``elite_fraction`` best, and moves mean and std towards
    theirs by ``smoothing``; the std never falls below ``min_std``. The last iteration also scores the mean.
    """

    action_dtype = torch.float64

    def __init__(self, samples: int, iterations: int, elite_fraction: float, smoothing: float, low: float, high: float,
                 init_std: float | None = None, min_std: float = 0.0, population_decay: float = 1.0, keep_elites: float = 0.0,
                 beta: float = 0.0) -> None:
        if not high > low:
            raise ValueError(f"the action box needs low < high, got [{low}, {high}]")
        if population_decay < 1:
            raise ValueError(f"population_decay must be >= 1, got {population_decay}")
        self.samples, self.iterations, self.smoothing = samples, iterations, smoothing
        self.n_elite = max(1, round(elite_fraction * samples))
        self.low, self.high = float(low), float(high)
        self.init_std = (self.high - self.low) / 2 if init_std is None else float(init_std)
        self.min_std, self.population_decay, self.beta = float(min_std), population_decay, beta
        self.n_keep = round(keep_elites * self.n_elite)

    def initial(self, n: int, steps: int, device: torch.device | str = "cpu") -> torch.Tensor:
        """(n, steps, 2) [mean, std]: the middle of the box, ``init_std``."""
        out = torch.empty(n, steps, 2, dtype=torch.float64, device=device)
        out[..., 0], out[..., 1] = (self.low + self.high) / 2, self.init_std
        return out

    def population(self, i: int) -> int:
        return max(2 * self.n_elite, round(self.samples / self.population_decay**i))

    def rollouts(self) -> int:
        """Sequences scored per plan (without the candidates)."""
        return sum(self.population(i) for i in range(self.iterations))

    def _sample(self, dist: torch.Tensor, m: int, generators: Sequence[torch.Generator]) -> torch.Tensor:
        noise = torch.stack([colored_noise(self.beta, m, dist.shape[1], g) for g in generators])  # (E, m, H)
        return (dist[:, None, :, 0] + dist[:, None, :, 1] * noise).clamp(self.low, self.high)

    def optimize(
        self, objective: Objective, dist: torch.Tensor, generators: Sequence[torch.Generator], candidates: torch.Tensor | None = None
    ) -> OptimResult:
        """Minimise ``objective`` from ``dist`` (E, H, 2); ``candidates`` (E, k, H) join each problem's first draw."""
        best, kept, kept_cost = None, None, None
        for i in range(self.iterations):
            seqs = self._sample(dist, self.population(i), generators)
            if i == 0:
                seqs = with_candidates(seqs, candidates)
            if i == self.iterations - 1:
                at = candidates.shape[1] if i == 0 and candidates is not None else 0
                if at < seqs.shape[1]:
                    seqs = torch.cat([seqs[:, :at], dist[:, None, :, 0].clamp(self.low, self.high), seqs[:, at + 1 :]], 1)
            costs = objective(seqs)
            if kept is not None:
                seqs, costs = torch.cat([kept, seqs], 1), torch.cat([kept_cost, costs], 1)
            best = _keep_better(best, seqs, costs, dist)
            elites, elite_cost = _elites(seqs, costs, self.n_elite)
            mean = (1 - self.smoothing) * dist[..., 0] + self.smoothing * elites.mean(1)
            std = (1 - self.smoothing) * dist[..., 1] + self.smoothing * (elites.std(1) if elites.shape[1] > 1 else torch.zeros_like(mean))
            dist = torch.stack([mean, std.clamp_min(self.min_std)], -1)
            if self.n_keep:
                kept, kept_cost = elites[:, : self.n_keep], elite_cost[:, : self.n_keep]
        assert best is not None
        best.probs = dist
        best.elites = kept
        return best


def make_optimizer(planner: Any) -> CEM | ICEM | RandomShooting:
    """The optimiser of params.yaml's ``mpc.planner`` (``config.PlannerParams``)."""
    if planner.method == "cem":
        return CEM(planner.samples, planner.iterations, planner.elite_fraction, planner.smoothing, planner.prob_floor)
    if planner.method == "icem":
        return ICEM(planner.samples, planner.iterations, planner.elite_fraction, planner.smoothing, planner.prob_floor,
                    planner.population_decay, planner.keep_elites, planner.stick)
    return RandomShooting(planner.samples, planner.iterations)
