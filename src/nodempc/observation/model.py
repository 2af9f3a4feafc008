"""What a controller is shown of the plant: the full state, or the angles alone, with sensor noise and dropped steps.

The observation model lives beside the plant (``nodempc.plants``), not inside any model: data for training and the
episodes of control pass the plant's true state through the same ``ObservationModel``, and nothing downstream of it
sees the truth (the study keeps the true state beside the observations, for evaluation only). At run time
``Observed`` wraps a controller so that it is handed observations instead of the states ``run_episodes`` recovers.
(It is a wing of its own, not ``plants/observation.py``: the ``plants`` folder is a dependency of every stage of
``dvc repro``, and the default pipeline does not read observations yet.)

=========  ==========================================================  =====
kind       channels of one observation                                  dim
=========  ==========================================================  =====
state      cos th1, sin th1, cos th2, sin th2, dth1, dth2 (Acrobot-v1's  6
           own observation layout)
angles     cos th1, sin th1, cos th2, sin th2 (no velocities)            4
=========  ==========================================================  =====

Noise is Gaussian on the state channels before the features are taken: ``noise`` holds one std per state
channel [th1, th2 in rad; dth1, dth2 in rad/s]. A dropped step is observed with probability ``1 - drop``;
its row is NaN and its mask False. The first step of an episode (the reset) is always observed, so that every
belief starts from something. Draws are seeded per episode (``seed`` and the episode's seed), so every
controller meets the same noise and the same gaps on the same episode (paired).

Condition names: ``<kind>[-drop<p>][-noise<std>]``, e.g. ``state``, ``angles``, ``angles-drop0.3``,
``angles-noise0.02`` (the std on both angles; velocities, where observed, stay clean).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

KINDS = ("state", "angles")
DIMS = {"state": 6, "angles": 4}
_NAME = re.compile(r"^(state|angles)(?:-drop([0-9.]+))?(?:-noise([0-9.]+))?$")


@dataclass(frozen=True)
class ObservationModel:
    """How plant states become observations.

    Args:
        kind: ``state`` or ``angles``.
        noise: (4,) std per state channel [rad, rad, rad/s, rad/s], added before the features.
        drop: probability in [0, 1) that a step (after the first) is not observed.
        seed: base seed of the draws; episode ``s`` draws from ``seed`` and ``s``.
    """

    kind: str = "state"
    noise: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    drop: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"observe.kind: {self.kind!r} is not one of {KINDS}")
        if len(self.noise) != 4 or any(not (s >= 0 and np.isfinite(s)) for s in self.noise):
            raise ValueError(f"observe.noise: four finite stds >= 0 (th1, th2, dth1, dth2), got {list(self.noise)}")
        if not 0.0 <= self.drop < 1.0:
            raise ValueError(f"observe.drop: a probability in [0, 1), got {self.drop}")

    @property
    def dim(self) -> int:
        return DIMS[self.kind]

    @property
    def name(self) -> str:
        """The condition's name, ``<kind>[-drop<p>][-noise<std>]`` (the angles' std)."""
        out = self.kind
        if self.drop > 0:
            out += f"-drop{self.drop:g}"
        if self.noise[0] > 0 or self.noise[1] > 0:
            out += f"-noise{max(self.noise[:2]):g}"
        return out

    @classmethod
    def from_name(cls, name: str, seed: int = 0) -> ObservationModel:
        """The model of a condition name (``angles-drop0.3-noise0.02``): noise on both angles, none on velocities."""
        m = _NAME.match(name)
        if not m:
            raise ValueError(f"observation condition {name!r}: expected <state|angles>[-drop<p>][-noise<std>]")
        std = float(m.group(3) or 0.0)
        return cls(m.group(1), (std, std, 0.0, 0.0), float(m.group(2) or 0.0), seed)

    def features(self, states: np.ndarray) -> np.ndarray:
        """Noise-free observation features of (..., 4) states: (..., dim)."""
        return features(states, self.kind)

    def rng(self, episode_seed: int) -> np.random.Generator:
        """The generator of one episode's draws (the same for every controller)."""
        return np.random.default_rng([int(self.seed), int(episode_seed)])

    def observe(self, states: np.ndarray, rng: np.random.Generator, first_observed: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Observations of a (T, 4) trajectory: (T, dim) with NaN rows where dropped, and the (T,) bool mask.

        The noise and the gaps are drawn for every step in this order, so a trajectory's draws do not depend on
        the kind; ``first_observed`` keeps step 0 (an episode's reset) observed.
        """
        states = np.asarray(states, dtype=np.float64)
        eps = rng.standard_normal(states.shape) * np.asarray(self.noise)  # (T, 4)
        kept = rng.random(states.shape[:-1]) >= self.drop  # (T,)
        if first_observed:
            kept[..., 0] = True
        obs = self.features(states + eps)
        obs[~kept] = np.nan
        return obs, kept


class ObservationStream:
    """One episode's observations at run time, step by step: each call draws that step's noise and gap."""

    def __init__(self, model: ObservationModel, episode_seed: int) -> None:
        self.model, self._rng, self._t = model, model.rng(episode_seed), 0

    def __call__(self, state: np.ndarray) -> np.ndarray:
        """(4,) plant state -> (dim,) observation, NaN where the step is dropped."""
        obs, kept = self.model.observe(np.asarray(state)[None], self._rng, first_observed=self._t == 0)
        self._t += 1
        return obs[0]


class Observed:
    """A controller that sees observations: ``run_episodes`` hands it recovered (n, 4) plant states, it passes on only
    what ``model`` shows of them, one ``ObservationStream`` per episode seed (the same draws for every controller).

    ``inner`` is any controller of observations (``nodempc.planning.belief_mpc.BeliefMPC``); it never receives a state.
    """

    def __init__(self, inner: Any, model: ObservationModel) -> None:
        self.inner, self.model = inner, model
        self.streams: list[ObservationStream] = []
        self.shown: list[list[np.ndarray]] = []  # per episode, every observation the controller was handed

    def reset(self, seeds: Sequence[int]) -> None:
        self.streams = [ObservationStream(self.model, int(s)) for s in seeds]
        self.shown = [[] for _ in seeds]
        self.inner.reset(seeds)

    def _show(self, states: np.ndarray, idx: Sequence[int] | None) -> np.ndarray:
        rows = range(len(states)) if idx is None else idx
        obs = np.stack([self.streams[i](x) for i, x in zip(rows, states, strict=True)])  # (n, dim)
        for i, o in zip(rows, obs, strict=True):
            self.shown[i].append(o)
        return obs

    def act(self, states: np.ndarray, idx: Sequence[int] | None = None) -> np.ndarray:
        self._last = self._show(states, idx)
        return self.inner.act(self._last, idx)

    def observe(self, states: np.ndarray, actions: np.ndarray, idx: Sequence[int] | None = None) -> None:
        """The executed actions, with the observations ``act`` was handed at the same step (not the states)."""
        self.inner.observe(self._last, actions, idx)


def features(states: np.ndarray, kind: str) -> np.ndarray:
    """(..., 4) states -> (..., 6) Acrobot-v1 observation layout (``state``) or its first four channels (``angles``)."""
    states = np.asarray(states, dtype=np.float64)
    th1, th2 = states[..., 0], states[..., 1]
    cols = [np.cos(th1), np.sin(th1), np.cos(th2), np.sin(th2)]
    if kind == "state":
        cols += [states[..., 2], states[..., 3]]
    return np.stack(cols, -1)


def angles(obs: np.ndarray) -> np.ndarray:
    """(..., >= 4) observations (or predictions of them) -> (..., 2) angles [th1, th2] in [-pi, pi]."""
    return np.stack([np.arctan2(obs[..., 1], obs[..., 0]), np.arctan2(obs[..., 3], obs[..., 2])], -1)
