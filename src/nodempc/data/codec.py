"""Inputs and targets of the transition models, and their normalisation.

A model never sees raw wrapped angles: ``trig`` features are the cos and sin of each of the plant's angles, then
its other coordinates (Acrobot: [cos th1, sin th1, cos th2, sin th2, dth1, dth2]), standardised with statistics of
the training set; the target is the wrapped state change over one step, standardised too. ``Codec`` holds those
statistics as buffers, so they are saved and loaded with the model's ``state_dict``. The plant (``nodempc.plants``)
says which coordinates are angles, how many actions there are, or that the action is a real torque.
"""

from __future__ import annotations

from types import ModuleType
from typing import Literal

import numpy as np
import torch
from torch import nn

from nodempc.plants import PLANTS, acrobot, get_plant

FeatureKind = Literal["trig", "raw"]
TargetKind = Literal["delta", "next"]
ActionInput = Literal["onehot", "index", "continuous"]

_MIN_STD = 1e-6  # a constant feature (e.g. cos of a fixed angle) must not divide by zero


def state_features(states: torch.Tensor, kind: FeatureKind, plant: ModuleType = acrobot) -> torch.Tensor:
    """(..., D) states -> (..., D + len(ANGLES)) trig features or (..., D) raw states."""
    if kind == "raw" or not plant.ANGLES:
        return states
    if plant is acrobot:  # the planner's hot path: slices, not index lists (the same numbers)
        th1, th2 = states[..., 0], states[..., 1]
        return torch.stack([th1.cos(), th1.sin(), th2.cos(), th2.sin(), states[..., 2], states[..., 3]], -1)
    cols = [f(states[..., i]) for i in plant.ANGLES for f in (torch.cos, torch.sin)]
    cols += [states[..., i] for i in range(plant.STATE_DIM) if i not in plant.ANGLES]
    return torch.stack(cols, -1)


def wrap_angles(states: torch.Tensor, plant: ModuleType = acrobot) -> torch.Tensor:
    """(..., D) states with the plant's angles wrapped into [-pi, pi], the other coordinates as they are."""
    if plant is acrobot:
        return torch.cat([acrobot.wrap_angle(states[..., :2]), states[..., 2:]], -1)
    if not plant.ANGLES:
        return states
    angles = list(plant.ANGLES)
    out = states.clone()
    out[..., angles] = acrobot.wrap_angle(states[..., angles])
    return out


def state_difference(a: torch.Tensor, b: torch.Tensor, plant: ModuleType = acrobot) -> torch.Tensor:
    """a - b for (..., D) states, with the angle components wrapped into [-pi, pi]."""
    return wrap_angles(a - b, plant)


class Codec(nn.Module):
    """Encodes (state, action) into network inputs and decodes network outputs into next states.

    Args:
        features: ``trig`` (cos/sin of the angles and the velocities) or ``raw`` (the state).
        target: ``delta`` (wrapped state change) or ``next`` (the next state itself).
        action_input: ``onehot`` (one column per action) or ``index`` (the action number as one column) for a
            discrete plant; ``continuous`` (the torque over its bound, one column) for a continuous one.
        wrap_outputs: wrap angles and clip velocities after each prediction.
        dt_input: the transition's step dt [s] is a last input column, standardised (a discrete-time model
            trained on irregular samples: the continuous-time MBRL literature's baseline). The NODE never
            takes it: it integrates over dt instead.
        plant: the plant's name (``nodempc.plants.PLANTS``): its state layout and its actions.
    """

    def __init__(
        self,
        features: FeatureKind = "trig",
        target: TargetKind = "delta",
        action_input: ActionInput = "onehot",
        wrap_outputs: bool = True,
        dt_input: bool = False,
        plant: str = acrobot.NAME,
    ) -> None:
        super().__init__()
        self.features, self.target, self.action_input, self.wrap_outputs = features, target, action_input, wrap_outputs
        self.dt_input, self.plant_name = dt_input, get_plant(plant).NAME  # (a name: a model must pickle)
        continuous = self.plant.ACTION_KIND == "continuous"
        if continuous != (action_input == "continuous"):
            need = "continuous" if continuous else "onehot or index"
            raise ValueError(f"action_input {action_input!r} does not fit {plant}'s {self.plant.ACTION_KIND} action: use {need}")
        dim = self.plant.STATE_DIM
        n_feat = dim + len(self.plant.ANGLES) if features == "trig" else dim
        self.register_buffer("feat_mean", torch.zeros(n_feat))
        self.register_buffer("feat_std", torch.ones(n_feat))
        self.register_buffer("target_mean", torch.zeros(dim))
        self.register_buffer("target_std", torch.ones(dim))
        if dt_input:  # (only then: the checkpoints of fixed-step models keep their keys)
            self.register_buffer("dt_mean", torch.zeros(()))
            self.register_buffer("dt_std", torch.ones(()))

    @property
    def feature_dim(self) -> int:
        return self.feat_mean.numel()

    @property
    def plant(self) -> ModuleType:
        """The plant module (``nodempc.plants``) whose states and actions this codec encodes."""
        return PLANTS[self.plant_name]

    @property
    def state_dim(self) -> int:
        return self.target_mean.numel()

    @property
    def input_dim(self) -> int:
        return self.feature_dim + (self.plant.N_ACTIONS if self.action_input == "onehot" else 1) + int(self.dt_input)

    def fit(self, states: np.ndarray, next_states: np.ndarray, dts: np.ndarray | None = None) -> None:
        """Set the normalisation statistics from training transitions (N, D) -> (N, D) over steps (N,) [s]."""
        if self.dt_input:
            if dts is None:
                raise ValueError("Codec(dt_input=True).fit needs the transitions' steps dt")
            d = torch.as_tensor(dts, dtype=torch.float64)
            self.dt_mean.copy_(d.mean())
            self.dt_std.copy_(d.std().clamp_min(_MIN_STD) if d.numel() > 1 else torch.ones(()))
        s = torch.as_tensor(states, dtype=torch.float64)
        feats = state_features(s, self.features, self.plant)
        targets = self._raw_target(s, torch.as_tensor(next_states, dtype=torch.float64))
        self.feat_mean.copy_(feats.mean(0))
        self.feat_std.copy_(feats.std(0).clamp_min(_MIN_STD))
        self.target_mean.copy_(targets.mean(0))
        self.target_std.copy_(targets.std(0).clamp_min(_MIN_STD))

    def _raw_target(self, states: torch.Tensor, next_states: torch.Tensor) -> torch.Tensor:
        return state_difference(next_states, states, self.plant) if self.target == "delta" else next_states

    def encode_state(self, states: torch.Tensor) -> torch.Tensor:
        """(B, D) states -> (B, F) standardised features."""
        return (state_features(states, self.features, self.plant) - self.feat_mean) / self.feat_std

    def encode_action(self, actions: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        """(B,) integer actions -> (B, N_ACTIONS) one-hot or (B, 1) index columns; (B,) torques -> (B, 1) torque / bound."""
        if self.action_input == "onehot":
            return nn.functional.one_hot(actions.long(), self.plant.N_ACTIONS).to(dtype)
        if self.action_input == "continuous":
            return (actions.to(dtype) / self.plant.ACTION_HIGH)[..., None]
        return actions.to(dtype)[..., None]

    def encode(self, states: torch.Tensor, actions: torch.Tensor, dt: torch.Tensor | None = None) -> torch.Tensor:
        """(B, D) states, (B,) actions [and (B,) steps dt, with ``dt_input``] -> (B, input_dim) network inputs."""
        cols = [self.encode_state(states), self.encode_action(actions, states.dtype)]
        if self.dt_input:
            if dt is None:
                raise ValueError("a model with a dt input needs the step dt of each prediction")
            cols.append(((dt.to(states.dtype) - self.dt_mean) / self.dt_std)[..., None])
        return torch.cat(cols, -1)

    def target_norm(self, states: torch.Tensor, next_states: torch.Tensor) -> torch.Tensor:
        """The standardised training target for the transition states -> next_states, (B, D)."""
        return (self._raw_target(states, next_states) - self.target_mean) / self.target_std

    def decode(self, states: torch.Tensor, out_norm: torch.Tensor) -> torch.Tensor:
        """Standardised network output (B, D) -> next states (B, D), kept inside the valid box."""
        raw = out_norm * self.target_std + self.target_mean
        nxt = states + raw if self.target == "delta" else raw
        return self.plant.wrap_and_clip(nxt) if self.wrap_outputs else nxt
