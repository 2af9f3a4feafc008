"""MPC from pixels: each step's frame rendered by Acrobot-v1, encoded, filtered into a belief; plans scored in the latent space.

``FrameObserved`` stands between ``planning.episodes.run_episodes`` and a controller: of the plant state it is handed
it passes on only the frame Acrobot-v1's ``render()`` draws of it (``nodempc.pixels.frames``), encoded by the frozen
encoder (``LatentCodec``): the controller never receives a state, an angle or a velocity. The render's time is kept
apart (``render_seconds``), so that a plan's latency is the planner's alone.

``PixelMPC`` is ``BeliefMPC`` over the frame latents with a cost of what an agent sees:

* ``steps_to_go`` (``knows: reward``): Acrobot-v1's return is minus the steps until ``terminated``; the expected steps
  of a plan are ``sum_k A_k + A_H V(z_{H-1}, z_H)``, ``A_k`` the predicted probability of still being below the line
  after k steps (``TerminationHead`` on each predicted latent, trained on the env's signal) and V the steps still to
  go after the horizon, learned by fitted Q iteration from the data's frames and that signal alone
  (``fit_latent_value``: the state of V is the last two frame latents, since one frame shows no velocity);
* ``privileged`` (``knows: shaping + probe``): the hidden-state study's ``shaping`` cost of the angles the diagnostic
  ``AngleProbe`` reads from the predicted latents (the probe was trained on true angles: a labelled variant, never
  the headline).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from nodempc.models.value import Transitions, ValueConfig, ValueFunction, fit_value
from nodempc.pixels.frames import render_states
from nodempc.pixels.latent import AngleProbe, LatentCodec, TerminationHead
from nodempc.planning.belief_mpc import BeliefMPC, angle_shaping_cost
from nodempc.plants import acrobot

KNOWS = {"steps_to_go": "reward", "privileged": "shaping + probe"}
Cost = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (M, H, d) predicted latents, (M, d) current -> (M,)


def pair_terminal(head: TerminationHead, dim: int) -> Callable[[torch.Tensor], torch.Tensor]:
    """The termination test of a (..., 2 dim) pair of frame latents: the head's P > 1/2 on the later frame."""

    def terminal(pairs: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return head(pairs[..., dim:].float()) > 0.0

    return terminal


def latent_transitions(z: np.ndarray, actions: np.ndarray, terminated: np.ndarray) -> Transitions:
    """Fitted Q iteration's data from (E, T + 1, d) frame latents, (E, T) actions and the env's (E, T + 1) signal: the
    state at step t is (z_{t-1}, z_t), t >= 1; a step that is already terminated starts no transition."""
    e, t1, d = z.shape
    s = np.concatenate([z[:, :-2], z[:, 1:-1]], -1)  # (E, T - 1, 2d): the state at t = 1 .. T - 1
    s2 = np.concatenate([z[:, 1:-1], z[:, 2:]], -1)  # at t + 1
    a = actions[:, 1:]
    keep = ~terminated[:, 1:-1]
    s, s2, a = (torch.as_tensor(x[keep]) for x in (s, s2, a))
    succ = s[:, None].repeat(1, acrobot.N_ACTIONS, 1)
    succ[torch.arange(len(a)), a] = s2
    return Transitions(s.float(), succ.float(), torch.nn.functional.one_hot(a, acrobot.N_ACTIONS).bool())


def fit_latent_value(z: np.ndarray, actions: np.ndarray, terminated: np.ndarray, head: TerminationHead, cfg: ValueConfig,
                     val: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> Any:
    """V over pairs of frame latents by fitted Q iteration (``models.value.fit_value``, raw features): the frames'
    transitions and the termination head, nothing else."""
    d = z.shape[-1]
    return fit_value(latent_transitions(z, actions, terminated), cfg, None if val is None else latent_transitions(*val),
                     terminal=pair_terminal(head, d))


def steps_to_go(head: TerminationHead, value: ValueFunction) -> Cost:
    """The expected steps to the line of each plan (module docstring), from its predicted latents alone."""

    def cost(pred: torch.Tensor, current: torch.Tensor) -> torch.Tensor:
        p = torch.sigmoid(head(pred.float()))  # (M, H)
        alive = torch.cumprod(1.0 - p, 1)
        last = torch.cat([current[:, None], pred], 1)[:, -2:].flatten(1)  # (M, 2d): the last two latents
        return alive[:, :-1].sum(1) + alive[:, -1] * value(last.float())

    return cost


def privileged(probe: AngleProbe, speed_scale: float) -> Cost:
    """The shaping cost of the probe's angles (a privileged variant: the probe learned from true angles)."""

    def cost(pred: torch.Tensor, current: torch.Tensor) -> torch.Tensor:
        return angle_shaping_cost(probe(pred.float()), probe(current.float()), speed_scale)

    return cost


class PixelMPC(BeliefMPC):
    """``BeliefMPC`` over frame latents whose plans are scored by ``cost`` (``steps_to_go`` or ``privileged``)."""

    def __init__(self, model: Any, cost: Cost, *args: Any, **kwargs: Any) -> None:
        super().__init__(model, *args, **kwargs)
        self.cost = cost

    def reset(self, seeds: Sequence[int]) -> None:
        super().reset(seeds)
        self.beliefs: list[list[np.ndarray]] = [[] for _ in seeds]  # per episode, the latent the belief reconstructs at each step

    def _objective(self, observations: np.ndarray, rows: np.ndarray) -> Callable[[torch.Tensor], torch.Tensor]:
        for i, o in zip(rows, np.asarray(observations, dtype=np.float64), strict=True):
            self._obs[i].append(o)
        obs, mask, acts = self._window(rows)
        belief = self.model.filter(obs, mask, acts)
        current = self.model.reconstruct(belief)
        for i, c in zip(rows, current.numpy(), strict=True):
            self.beliefs[i].append(c)

        def objective(seqs: torch.Tensor) -> torch.Tensor:
            n, m, h = seqs.shape
            pred = self.model.predict(belief.repeat_interleave(m, 0), seqs.reshape(n * m, h))
            return self.cost(pred, current.repeat_interleave(m, 0)).to(torch.float64).reshape(n, m)

        return objective


class FrameObserved:
    """A controller that sees frames only (module docstring): each step, Acrobot-v1's drawing of every planned episode's
    state, encoded; ``frames`` keeps what each episode showed, ``render_seconds`` the render time of each call."""

    def __init__(self, inner: Any, codec: LatentCodec) -> None:
        self.inner, self.codec = inner, codec
        self.frames: list[list[np.ndarray]] = []
        self.render_seconds: list[list[float]] = []

    def reset(self, seeds: Sequence[int]) -> None:
        self.frames = [[] for _ in seeds]
        self.render_seconds = [[] for _ in seeds]
        self.inner.reset(seeds)

    def act(self, states: np.ndarray, idx: Sequence[int] | None = None) -> np.ndarray:
        rows = list(range(len(states)) if idx is None else idx)
        tic = time.perf_counter()
        frames = render_states(states, self.codec.autoencoder.size)
        seconds = time.perf_counter() - tic
        for i, f in zip(rows, frames, strict=True):
            self.frames[i].append(f)
            self.render_seconds[i].append(seconds)
        self._last = self.codec.encode_frames(frames)
        return self.inner.act(self._last, idx)

    def observe(self, states: np.ndarray, actions: np.ndarray, idx: Sequence[int] | None = None) -> None:
        self.inner.observe(self._last, actions, idx)


def planner_ms(episodes: Sequence[Any], render_seconds: Sequence[Sequence[float]]) -> dict[str, float]:
    """Median and p95 milliseconds of a plan, the render of the frame taken out, with the render's own median."""
    plan = np.concatenate([np.asarray(e.seconds_per_action) - np.asarray(r[: len(e.seconds_per_action)])
                           for e, r in zip(episodes, render_seconds, strict=True)])
    render = np.concatenate([np.asarray(r) for r in render_seconds])
    return {"ms_per_action": float(1000 * np.median(plan)), "ms_per_action_p95": float(1000 * np.percentile(plan, 95)),
            "render_ms_per_call": float(1000 * np.median(render))}


def value_config(**overrides: Any) -> ValueConfig:
    """The value stage's settings over raw latent-pair features."""
    return ValueConfig(**{"features": "raw", **overrides})



