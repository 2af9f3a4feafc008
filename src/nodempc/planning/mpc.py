"""Receding-horizon control of many episodes at once: dynamics adapters, the planner loop and the controllers.

The optimiser (optimizers.py) sees only an objective over action sequences; this layer owns the
horizon, the warm start and the receding execution, and turns a dynamics model and a cost into
that objective. A controller plans E episodes together, one batched rollout of (E x samples)
sequences per optimiser iteration; each episode keeps its own sampling generator, distribution,
best plan and history, so what it does never depends on which episodes share its batch.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Protocol

import numpy as np
import torch

from nodempc.models import TransitionModel
from nodempc.models.base import Hidden
from nodempc.planning.costs import CostFn
from nodempc.planning.fused import fused_rollout, prefix_tree_rollout, true_rollout, true_step
from nodempc.planning.optimizers import CEM, ICEM, RandomShooting
from nodempc.plants import acrobot

SHARE_MIN_ROWS_NUMPY = 400  # rows per plan below which the NumPy oracle rolls out densely (measured)
MIN_ROWS = 8  # smallest batch for which CPU kernels round each row as they do in any larger batch


class Dynamics(Protocol):
    """Batched prediction: one step of (K, 4) states under (K,) actions, or open loop (N, 4), (N, H) -> (N, H, 4)."""

    dtype: torch.dtype
    recurrent: bool

    def context(self, states: torch.Tensor, actions: torch.Tensor) -> Hidden: ...
    def step(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None) -> tuple[torch.Tensor, Hidden]: ...
    def rollout(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None) -> torch.Tensor: ...


class TrueDynamics:
    """The exact Acrobot-v1 dynamics (the ``oracle``): Gymnasium's float64 arithmetic in NumPy (``true_step``),
    or in torch with ``fused=False`` (the same equations, about twice the time per planned action)."""

    recurrent = False

    def __init__(self, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float64, fused: bool = True, dt: float = acrobot.DT) -> None:
        self.device, self.dtype, self.dt = torch.device(device), dtype, dt  # dt [s]: the plant's step (env.unwrapped.dt)
        self._torques = torch.tensor(acrobot.TORQUES, dtype=dtype, device=self.device)
        self.fused = fused and self.device.type == "cpu" and dtype == torch.float64
        # NumPy's cost per operation on a few hundred rows hardly depends on the rows: sharing prefixes pays
        # only in larger batches (benchmarks/results.md). Either way the oracle computes the same numbers.
        self.dense_below = SHARE_MIN_ROWS_NUMPY if self.fused else 0
        self.predictions = 0  # one-step predictions made so far (rows x steps): the planning cost's count

    def context(self, states: torch.Tensor, actions: torch.Tensor) -> Hidden:
        return None

    def step(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None) -> tuple[torch.Tensor, Hidden]:
        self.predictions += actions.numel()
        if self.fused:
            return true_step(states, actions, self.dt), None
        return acrobot.wrap_and_clip(acrobot.rk4_step(states, self._torques[actions], self.dt)), None

    def rollout(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None) -> torch.Tensor:
        self.predictions += actions.numel()
        if self.fused:
            return true_rollout(states, actions, self.dt)
        preds = []
        for t in range(actions.shape[1]):
            states = acrobot.wrap_and_clip(acrobot.rk4_step(states, self._torques[actions[:, t]], self.dt))
            preds.append(states)
        return torch.stack(preds, 1)


class PlantDynamics:
    """The exact dynamics of any plant of ``nodempc.plants`` in torch (float64): its ``step``, then its
    ``wrap_and_clip`` (Pendulum's step leaves theta unwrapped; its dynamics read it only through sin). The
    cross-plant study's ``oracle``; Acrobot's own oracle is ``TrueDynamics`` (the same arithmetic, faster)."""

    recurrent = False
    dense_below = 0

    def __init__(self, plant: ModuleType, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float64) -> None:
        self.plant, self.device, self.dtype = plant, torch.device(device), dtype
        self.predictions = 0

    def context(self, states: torch.Tensor, actions: torch.Tensor) -> Hidden:
        return None

    def step(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None) -> tuple[torch.Tensor, Hidden]:
        self.predictions += actions.numel()
        return self.plant.wrap_and_clip(self.plant.step(states, actions.to(self.dtype) if actions.is_floating_point() else actions)), None

    def rollout(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None) -> torch.Tensor:
        preds = []
        for t in range(actions.shape[1]):
            states, _ = self.step(states, actions[:, t])
            preds.append(states)
        return torch.stack(preds, 1)


class ModelDynamics:
    """A learned transition model; a recurrent one starts from the hidden state its context gives.

    With ``fused`` (the default) it plans through the model's ``FusedRollout`` (planning/fused.py) where
    one exists: the same predictions up to float32 rounding, with a fraction of the operations. The fused
    form copies the weights; ``sync`` (called by the controller before each plan) rebuilds it when the
    model's parameters have changed in place since, as an optimiser step changes them. ``dt`` [s]: the step
    every prediction spans (default: the model's own); a model that cannot answer there is refused.
    """

    dtype = torch.float32
    dense_below = 0  # prefix sharing pays at every batch size

    def __init__(self, model: TransitionModel, fused: bool = True, dt: float | None = None) -> None:
        model.check_dt(dt)
        self.dt = dt
        self.model = model.eval()
        self.recurrent = model.recurrent
        self._use_fused, self._built = fused, False
        self.fused = None
        self._versions: list[tuple[int, int]] | None = None
        self.predictions = 0  # one-step predictions made so far (rows x steps, context reading not counted)
        self.sync()

    def _param_versions(self) -> list[tuple[int, int]] | None:
        """(storage, in-place version) of every parameter and buffer; None for inference tensors, which
        keep no version counter (and cannot be changed in place outside inference mode)."""
        try:
            return [(t.data_ptr(), t._version) for t in (*self.model.parameters(), *self.model.buffers())]
        except RuntimeError:
            return None

    def sync(self) -> None:
        """Rebuild the fused form if any parameter or buffer of the model changed since it was built."""
        if not self._use_fused:
            return
        versions = self._param_versions()
        if not self._built or (versions is not None and versions != self._versions):
            self.fused, self._versions, self._built = fused_rollout(self.model, self.dt), versions, True

    def context(self, states: torch.Tensor, actions: torch.Tensor) -> Hidden:
        """Hidden states (E, ...) after reading observed (E, L, 4) states and (E, L) actions (None if memoryless).

        Batches of fewer than ``MIN_ROWS`` are padded with copies of the first episode: torch takes another
        kernel (matrix-vector) for a single row, whose rounding differs, and an episode must act the same
        alone as beside others.
        """
        if not self.recurrent:
            return None
        n = states.shape[0]
        if 0 < n < MIN_ROWS:
            pad = MIN_ROWS - n
            states = torch.cat([states, states[:1].expand(pad, *states.shape[1:])])
            actions = torch.cat([actions, actions[:1].expand(pad, *actions.shape[1:])])
        if self.fused is not None:
            return self.fused.filter(states, actions)[:n]
        return self.model.filter(states, actions, self.dt)[:n]

    def step(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None) -> tuple[torch.Tensor, Hidden]:
        self.predictions += actions.numel()
        if self.fused is not None:
            return self.fused.step(states, actions, hidden)
        return self.model.step(states, actions, hidden, self.dt)

    def rollout(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None) -> torch.Tensor:
        self.predictions += actions.numel()
        if self.fused is not None:
            return self.fused(states, actions, hidden)
        return self.model.rollout(states, actions, hidden, self.dt)


class EnsembleDynamics:
    """K memoryless models planned together (PETS' trajectory sampling, one particle per member): each
    candidate sequence is rolled out by every member from the same start, its cost is the members' mean
    cost plus ``disagreement`` times their standard deviation (a penalty on plans the members dispute)."""

    dtype = torch.float32
    recurrent = False

    def __init__(self, models: Sequence[TransitionModel], fused: bool = True, dt: float | None = None, disagreement: float = 0.0) -> None:
        if not models:
            raise ValueError("an ensemble needs at least one member")
        if any(m.recurrent for m in models):
            raise ValueError("ensembles of recurrent models are not supported: each member would need its own context")
        if disagreement < 0:
            raise ValueError(f"disagreement must be >= 0, got {disagreement}")
        self.members = [ModelDynamics(m, fused, dt) for m in models]
        self.disagreement = float(disagreement)

    def sync(self) -> None:
        for m in self.members:
            m.sync()

    @property
    def predictions(self) -> int:
        return sum(m.predictions for m in self.members)

    def context(self, states: torch.Tensor, actions: torch.Tensor) -> Hidden:
        return None

    def step(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None) -> tuple[torch.Tensor, Hidden]:
        raise TypeError("an ensemble is planned through its members (MPCController reads .members)")

    rollout = step


class MPCController:
    """Plan over ``horizon`` steps with a sampling optimiser, execute each episode's first action, replan.

    Args:
        dynamics: batched predictor of the plant.
        cost: (predicted states (N, H, 4), their action sequences (N, H)) -> (N,) costs.
        optimizer: ``CEM``, ``ICEM`` or ``RandomShooting``.
        horizon: planning horizon [steps].
        warm_start: start each plan from the episode's previous distribution shifted by one step.
        keep_best: add the episode's previous best plan (shifted) to its first batch of candidates, and the
            previous plan's kept elites (shifted), if the optimiser keeps any (``ICEM``).
        context: observed steps fed to a recurrent model before each plan.
        stale_best: reproduce the report's planner bug: the best (sequence, cost) is kept across steps
            and only replaced by a cheaper plan, although its cost was computed from an older state.
        seed: sampling seed of the one episode the controller starts with; ``reset(seeds)`` starts a batch.
        share_prefixes: predict each distinct action prefix of an episode's samples once
            (``prefix_tree_rollout``); the same predictions up to float32 rounding, ~1/4 of the model calls.
            Discrete actions only (real torques share no prefixes).
        n_actions: the plant's number of actions (a categorical optimiser's distribution); an optimiser with its
            own ``initial`` distribution (``GaussianCEM``, for a continuous action) ignores it.
    """

    def __init__(
        self,
        dynamics: Dynamics,
        cost: CostFn,
        optimizer: CEM | ICEM | RandomShooting,
        horizon: int,
        warm_start: bool = True,
        keep_best: bool = True,
        context: int = 0,
        stale_best: bool = False,
        seed: int = 0,
        device: torch.device | str = "cpu",
        share_prefixes: bool = True,
        n_actions: int = acrobot.N_ACTIONS,
    ) -> None:
        self.dynamics, self.cost, self.optimizer, self.horizon = dynamics, cost, optimizer, horizon
        self.n_actions = n_actions
        self.action_dtype = getattr(optimizer, "action_dtype", torch.int64)
        self.share_prefixes = share_prefixes
        self.warm_start, self.keep_best, self.stale_best = warm_start, keep_best, stale_best
        self.device, self._context = torch.device(device), max(context, 0)
        self.reset([seed])

    def _uniform(self, n: int, steps: int) -> torch.Tensor:
        """The optimiser's starting distribution of ``n`` episodes over ``steps`` steps: uniform categoricals (E, H, A),
        or the optimiser's own (``initial``)."""
        initial = getattr(self.optimizer, "initial", None)
        if initial is not None:
            return initial(n, steps, self.device)
        return torch.full((n, steps, self.n_actions), 1.0 / self.n_actions, dtype=torch.float64, device=self.device)

    def reset(self, seeds: Sequence[int]) -> None:
        """Start one episode per seed; each samples from its own generator seeded with it, so it replays alone."""
        n = len(seeds)
        self.generators = [torch.Generator(device=self.device).manual_seed(int(s)) for s in seeds]
        self.probs = self._uniform(n, self.horizon)  # (E, H, A)
        self.best = torch.zeros(n, self.horizon, dtype=self.action_dtype, device=self.device)  # (E, H)
        self.best_cost = torch.full((n,), float("inf"), dtype=torch.float64, device=self.device)
        self._planned = np.zeros(n, dtype=bool)  # whether an episode has a best plan yet
        self.elites: torch.Tensor | None = None  # (E, k, H) each episode's kept elites of its last plan (ICEM)
        self._history: list[deque[tuple[np.ndarray, int]]] = [deque(maxlen=self._context) for _ in range(n)]
        self._state_dim = acrobot.STATE_DIM  # (set by ``observe`` from the states it records)

    def observe(self, states: np.ndarray, actions: np.ndarray, idx: Sequence[int] | None = None) -> None:
        """Record executed (n, D) states and (n,) actions of episodes ``idx`` for a recurrent model's context."""
        if not self._context:
            return
        self._state_dim = np.shape(states)[-1]
        for i, s, a in zip(self._rows(idx, len(states)), states, actions, strict=True):
            self._history[i].append((np.asarray(s, dtype=np.float64), a.item() if isinstance(a, np.generic | np.ndarray) else a))

    def _rows(self, idx: Sequence[int] | None, n: int) -> np.ndarray:
        return np.arange(n) if idx is None else np.asarray(idx, dtype=np.int64)

    def _hidden(self, rows: np.ndarray) -> Hidden:
        """Each episode's context hidden state (n, ...), grouped by history length (all equal in lockstep runs)."""
        if not (self._context and self.dynamics.recurrent):
            return None
        lengths = np.array([len(self._history[i]) for i in rows])
        out = None
        for length in np.unique(lengths):
            sel = np.flatnonzero(lengths == length)
            hist = [self._history[rows[j]] for j in sel]
            s = np.array([[x for x, _ in h] for h in hist]).reshape(len(sel), length, self._state_dim)
            s = torch.tensor(s, dtype=self.dynamics.dtype, device=self.device)
            a = torch.tensor(np.array([[u for _, u in h] for h in hist]).reshape(len(sel), length), dtype=self.action_dtype, device=self.device)
            h = self.dynamics.context(s, a)  # (k, hidden)
            out = h.new_zeros((len(rows), *h.shape[1:])) if out is None else out
            out[torch.as_tensor(sel, device=self.device)] = h
        return out

    @torch.inference_mode()
    def act(self, states: np.ndarray, idx: Sequence[int] | None = None) -> np.ndarray:
        """Plan from observed (n, 4) ``states`` of episodes ``idx`` (default: all) and return their (n,) first actions."""
        if hasattr(self.dynamics, "sync"):
            self.dynamics.sync()  # a model trained since the last plan plans with its new weights
        rows = self._rows(idx, len(states))
        return self._plan(rows, self._objective(states, rows))

    def _objective(self, states: np.ndarray, rows: np.ndarray) -> Callable[[torch.Tensor], torch.Tensor]:
        """The (n, M, H) action sequences -> (n, M) costs of planning episodes ``rows`` from their (n, 4) ``states``."""
        x0 = torch.as_tensor(np.asarray(states), dtype=self.dynamics.dtype, device=self.device)  # (n, 4)
        hidden = self._hidden(rows)

        def costs(dynamics: Dynamics, seqs: torch.Tensor) -> torch.Tensor:
            n, m, h = seqs.shape
            # (on an accelerator the tree's per-step nonzero() would sync with the host: plan densely there)
            if self.share_prefixes and not seqs.is_floating_point() and self.device.type == "cpu" and n * m >= getattr(dynamics, "dense_below", 0):
                preds = prefix_tree_rollout(dynamics.step, x0, seqs, hidden, min_rows=MIN_ROWS).reshape(n * m, h, -1)
            else:
                starts = x0[:, None].expand(n, m, x0.shape[-1]).reshape(n * m, x0.shape[-1])
                hid = None if hidden is None else hidden[:, None].expand(n, m, *hidden.shape[1:]).reshape(n * m, *hidden.shape[1:])
                preds = dynamics.rollout(starts, seqs.reshape(n * m, h), hid)
            return self.cost(preds, seqs.reshape(n * m, h)).to(torch.float64).reshape(n, m)

        def objective(seqs: torch.Tensor) -> torch.Tensor:
            members = getattr(self.dynamics, "members", None)
            if members is None:
                return costs(self.dynamics, seqs)
            per_member = torch.stack([costs(d, seqs) for d in members])  # (K, n, m)
            spread = per_member.std(0) if len(members) > 1 else torch.zeros_like(per_member[0])
            return per_member.mean(0) + self.dynamics.disagreement * spread

        return objective

    def _plan(self, rows: np.ndarray, objective: Callable[[torch.Tensor], torch.Tensor]) -> np.ndarray:
        """One receding-horizon step of episodes ``rows``: the warm-started distribution and the kept plans (shifted)
        into the optimiser, each episode's best plan kept; returns the (n,) first actions."""
        r = torch.as_tensor(rows, device=self.device)
        probs = self.probs[r]
        probs = torch.cat([probs[:, 1:], self._uniform(len(rows), 1)], 1) if self.warm_start else self._uniform(len(rows), self.horizon)
        candidates = None
        planned = self._planned[rows]
        if self.keep_best and planned.any():
            if not planned.all():
                raise ValueError("keep_best: episodes planned together must start together (reset them in one call)")
            kept = self.best[r][:, None] if self.elites is None else torch.cat([self.best[r][:, None], self.elites[r]], 1)
            candidates = torch.cat([kept[..., 1:], kept[..., -1:]], -1)  # (n, k, H): shifted by one step
        result = self.optimizer.optimize(objective, probs, [self.generators[i] for i in rows], candidates)
        self.probs[r] = result.probs
        if result.elites is not None:
            if self.elites is None:
                self.elites = torch.zeros(len(self.generators), *result.elites.shape[1:], dtype=self.action_dtype, device=self.device)
            self.elites[r] = result.elites
        replace = torch.ones_like(result.best_cost, dtype=torch.bool)
        if self.stale_best:
            replace = result.best_cost < self.best_cost[r]
        self.best[r] = torch.where(replace[:, None], result.best, self.best[r])
        self.best_cost[r] = torch.where(replace, result.best_cost, self.best_cost[r])
        self._planned[rows] = True
        return self.best[r, 0].cpu().numpy()


class RandomController:
    """Uniformly random actions, from one seeded generator per episode."""

    def __init__(self, seed: int = 0) -> None:
        self.reset([seed])

    def reset(self, seeds: Sequence[int]) -> None:
        self.rngs = [np.random.default_rng(int(s)) for s in seeds]

    def observe(self, states: np.ndarray, actions: np.ndarray, idx: Sequence[int] | None = None) -> None:
        pass

    def act(self, states: np.ndarray, idx: Sequence[int] | None = None) -> np.ndarray:
        rows = range(len(states)) if idx is None else idx
        return np.array([int(self.rngs[i].integers(acrobot.N_ACTIONS)) for i in rows], dtype=np.int64)
