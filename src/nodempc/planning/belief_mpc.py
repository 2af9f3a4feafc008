"""Receding-horizon control from observations: each plan starts from the model's belief, the cost reads predicted angles.

``BeliefMPC`` is ``MPCController`` for a model that takes an observation history (``nodempc.models.belief``): the
same receding-horizon step (``MPCController._plan``: warm start, kept plans, per-episode generators), with an objective
of its own. It keeps each episode's history of observations (NaN rows where dropped) and actions, filters the last
``model.context`` steps into a belief before every plan, and scores the optimiser's (E, M, H) action sequences by the
observations the model predicts from that belief.

The cost knows the angles only (``angle_shaping_cost``, ``knows: shaping``): the ``shaping`` cost of the model-based loop
(``planning.knowledge``), the tip's height from the predicted angles and its speed from successive predicted tip positions. The same cost plans the
``state`` condition too, so that hiding the velocities is not confounded with changing the cost.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from nodempc.models.belief import BeliefModel
from nodempc.planning.knowledge import shaping_cost
from nodempc.planning.mpc import MPCController
from nodempc.planning.optimizers import CEM, ICEM, RandomShooting

KNOWS = "shaping"
SPEED_SCALE = 40.0  # [m/s^2] the shaping weight the model-based loop chose on the tuning episodes (benchmarks/loop_tuning.py)


def angle_shaping_cost(pred: torch.Tensor, current: torch.Tensor, speed_scale: float = SPEED_SCALE) -> torch.Tensor:
    """``planning.knowledge.shaping_cost`` of predicted observations: (M, H, D) predictions, (M, D) the belief's current
    observation -> (M,). Only the predicted angles are read (atan2 of the cos/sin channels); the tip's speed comes from
    successive predicted tip positions, the first from the current one. The current step adds the same term to every
    plan of an episode, so it changes no ranking."""
    obs = torch.cat([current[:, None], pred], 1)  # (M, H + 1, D)
    th = torch.stack([torch.atan2(obs[..., 1], obs[..., 0]), torch.atan2(obs[..., 3], obs[..., 2])], -1)
    states = torch.cat([th, torch.zeros_like(th)], -1)  # (M, H + 1, 4): the cost reads the angles alone
    return shaping_cost(speed_scale=speed_scale)(states)


class BeliefMPC(MPCController):
    """Plan from each episode's belief over ``horizon`` steps with a sampling optimiser; execute the first action; replan.

    Args:
        model: an observation-history model (or the ``Estimator`` reference), in eval mode.
        optimizer: ``CEM``, ``ICEM`` or ``RandomShooting``.
        horizon: planning horizon [steps].
        warm_start, keep_best, stale_best: as ``MPCController``'s.
        seed: the sampling seed of the one episode it starts with; ``reset(seeds)`` starts a batch.
        speed_scale: the shaping cost's weight of tip speed against height.
    """

    def __init__(self, model: BeliefModel, optimizer: CEM | ICEM | RandomShooting, horizon: int, warm_start: bool = True,
                 keep_best: bool = True, seed: int = 0, speed_scale: float = SPEED_SCALE, stale_best: bool = False) -> None:
        self.model, self.speed_scale = model.eval(), speed_scale
        super().__init__(model, self._unused_cost, optimizer, horizon, warm_start, keep_best, stale_best=stale_best, seed=seed)

    @staticmethod
    def _unused_cost(*_: torch.Tensor) -> torch.Tensor:
        raise TypeError("BeliefMPC scores predicted observations with angle_shaping_cost, not a state cost")

    def reset(self, seeds: Sequence[int]) -> None:
        super().reset(seeds)
        self._obs: list[list[np.ndarray]] = [[] for _ in seeds]
        self._actions: list[list[int]] = [[] for _ in seeds]

    def observe(self, observations: np.ndarray, actions: np.ndarray, idx: Sequence[int] | None = None) -> None:
        """Record the executed (n,) actions of episodes ``idx`` (their observations were recorded by ``act``)."""
        for i, a in zip(self._rows(idx, len(actions)), actions, strict=True):
            self._actions[i].append(int(a))

    def _window(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The last ``context`` steps of each episode: obs (n, L, D), mask (n, L), actions (n, L - 1); episodes planned
        together are in lockstep, so their histories have the same length."""
        c = self.model.context
        lengths = {len(self._obs[i]) for i in rows}
        if len(lengths) != 1:
            raise ValueError("BeliefMPC: episodes planned together must start together (reset them in one call)")
        obs = np.stack([np.stack(self._obs[i][-c:]) for i in rows])  # (n, L, D)
        length = obs.shape[1]
        acts = np.array([self._actions[i][len(self._actions[i]) - (length - 1):] if length > 1 else [] for i in rows], dtype=np.int64)
        acts = acts.reshape(len(rows), length - 1)
        return torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(~np.isnan(obs).any(-1)), torch.as_tensor(acts)

    @torch.inference_mode()
    def act(self, observations: np.ndarray, idx: Sequence[int] | None = None) -> np.ndarray:
        """Plan from (n, D) observations (NaN rows: dropped) of episodes ``idx`` (default: all); return their (n,) first actions."""
        rows = self._rows(idx, len(observations))
        return self._plan(rows, self._objective(observations, rows))

    def _objective(self, observations: np.ndarray, rows: np.ndarray) -> Callable[[torch.Tensor], torch.Tensor]:
        for i, o in zip(rows, np.asarray(observations, dtype=np.float64), strict=True):
            self._obs[i].append(o)
        obs, mask, acts = self._window(rows)
        belief = self.model.filter(obs, mask, acts)  # (n, Z)
        current = self.model.reconstruct(belief)  # (n, D)

        def objective(seqs: torch.Tensor) -> torch.Tensor:
            n, m, h = seqs.shape
            pred = self.model.predict(belief.repeat_interleave(m, 0), seqs.reshape(n * m, h))
            return angle_shaping_cost(pred.float(), current.float().repeat_interleave(m, 0), self.speed_scale).to(torch.float64).reshape(n, m)

        return objective
