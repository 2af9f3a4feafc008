"""Receding-horizon control: dynamics adapters, the planner loop and the controllers.

The optimiser (optimizers.py) sees only an objective over action sequences; this layer owns the
horizon, the warm start and the receding execution, and turns a dynamics model and a cost into
that objective.
"""

from __future__ import annotations

from collections import deque
from typing import Protocol

import numpy as np
import torch

from nodempc import acrobot
from nodempc.models import TransitionModel
from nodempc.planning.costs import CostFn
from nodempc.planning.optimizers import CEM, RandomShooting


class Dynamics(Protocol):
    """Batched open-loop prediction: (M, 4) states and (M, H) actions -> (M, H, 4) states."""

    dtype: torch.dtype

    def rollout(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor: ...


class TrueDynamics:
    """The exact Acrobot-v1 dynamics in torch (the ``oracle``)."""

    def __init__(self, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float64) -> None:
        self.device, self.dtype = torch.device(device), dtype
        self._torques = torch.tensor(acrobot.TORQUES, dtype=dtype, device=self.device)

    def rollout(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        preds = []
        for t in range(actions.shape[1]):
            states = acrobot.wrap_and_clip(acrobot.rk4_step(states, self._torques[actions[:, t]]))
            preds.append(states)
        return torch.stack(preds, 1)


class ModelDynamics:
    """A learned transition model; a recurrent one starts from the hidden state set by ``set_context``."""

    dtype = torch.float32

    def __init__(self, model: TransitionModel) -> None:
        self.model = model.eval()
        self._hidden: torch.Tensor | None = None

    def set_context(self, states: torch.Tensor, actions: torch.Tensor) -> None:
        """Read the recent observed (L, 4) states and (L,) actions into the model's hidden state."""
        self._hidden = self.model.filter(states[None], actions[None]) if self.model.recurrent else None

    def rollout(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        hidden = None if self._hidden is None else self._hidden.expand(states.shape[0], -1).contiguous()
        return self.model.rollout(states, actions, hidden)


class MPCController:
    """Plan over ``horizon`` steps with a sampling optimiser, execute the first action, replan.

    Args:
        dynamics: batched predictor of the plant.
        cost: (M, H, 4) -> (M,) cost of predicted trajectories.
        optimizer: ``CEM`` or ``RandomShooting``.
        horizon: planning horizon [steps].
        warm_start: start each plan from the previous distribution shifted by one step.
        keep_best: add the previous best plan (shifted) to the first batch of candidates.
        context: observed steps fed to a recurrent model before each plan.
        stale_best: reproduce the report's planner bug: the best (sequence, cost) is kept across steps
            and only replaced by a cheaper plan, although its cost was computed from an older state.
        seed: seed of the optimiser's sampling.
    """

    def __init__(
        self,
        dynamics: Dynamics,
        cost: CostFn,
        optimizer: CEM | RandomShooting,
        horizon: int,
        warm_start: bool = True,
        keep_best: bool = True,
        context: int = 0,
        stale_best: bool = False,
        seed: int = 0,
        device: torch.device | str = "cpu",
    ) -> None:
        self.dynamics, self.cost, self.optimizer, self.horizon = dynamics, cost, optimizer, horizon
        self.warm_start, self.keep_best, self.stale_best = warm_start, keep_best, stale_best
        self.device = torch.device(device)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self._history: deque[tuple[np.ndarray, int]] = deque(maxlen=max(context, 0))
        self._context = context
        self.reset()

    def _uniform(self, steps: int) -> torch.Tensor:
        return torch.full((steps, acrobot.N_ACTIONS), 1.0 / acrobot.N_ACTIONS, dtype=torch.float64, device=self.device)

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; with ``seed`` the sampling restarts from it, so each episode replays alone."""
        if seed is not None:
            self.generator.manual_seed(seed)
        self.probs = self._uniform(self.horizon)
        self.best: torch.Tensor | None = None
        self._best_cost = float("inf")
        self._history.clear()

    def observe(self, state: np.ndarray, action: int) -> None:
        """Record an executed (state, action) for a recurrent model's context."""
        if self._context:
            self._history.append((np.asarray(state, dtype=np.float64), int(action)))

    @torch.inference_mode()
    def act(self, state: np.ndarray) -> int:
        """Plan from the observed ``state`` (4,) and return the first action of the best plan."""
        if self._context and isinstance(self.dynamics, ModelDynamics):
            hist_s = torch.tensor(np.array([s for s, _ in self._history]).reshape(-1, 4), dtype=self.dynamics.dtype, device=self.device)
            hist_a = torch.tensor([a for _, a in self._history], dtype=torch.int64, device=self.device)
            self.dynamics.set_context(hist_s, hist_a)
        x0 = torch.as_tensor(state, dtype=self.dynamics.dtype, device=self.device)

        def objective(seqs: torch.Tensor) -> torch.Tensor:
            starts = x0.expand(seqs.shape[0], -1)  # (M, 4)
            return self.cost(self.dynamics.rollout(starts, seqs)).to(torch.float64)

        probs = torch.cat([self.probs[1:], self._uniform(1)]) if self.warm_start else self._uniform(self.horizon)
        candidates = None
        if self.keep_best and self.best is not None:
            candidates = torch.cat([self.best[1:], self.best[-1:]])[None]  # (1, H)
        result = self.optimizer.optimize(objective, probs, self.generator, candidates)
        self.probs = result.probs
        if not self.stale_best or result.best_cost < self._best_cost:
            self.best, self._best_cost = result.best, result.best_cost
        return int(self.best[0])


class RandomController:
    """Uniformly random actions, seeded."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def observe(self, state: np.ndarray, action: int) -> None:
        pass

    def act(self, state: np.ndarray) -> int:  # noqa: ARG002
        return int(self.rng.integers(acrobot.N_ACTIONS))
