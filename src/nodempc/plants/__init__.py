"""Plants: the systems nodempc controls, each a module of batched dynamics, termination and its Gymnasium id that
satisfies ``Plant``. A plant imports nothing else of nodempc.

``acrobot`` (Acrobot-v1) is the plant of the root pipeline; ``pendulum`` (Pendulum-v1), ``cartpole`` (CartPole-v1)
and ``mountain_car`` (MountainCar-v0) are the plants of the cross-plant study (``nodempc.studies.plants``). Each
mirrors its Gymnasium environment's ``step`` to ~1e-12 (tests/test_acrobot.py, tests/test_plants.py).
"""

from __future__ import annotations

from types import ModuleType
from typing import Any, Protocol, runtime_checkable

from nodempc.plants import acrobot, cartpole, mountain_car, pendulum


@runtime_checkable
class Plant(Protocol):
    """What the data, model, planning and evaluation wings read of a plant (numpy arrays or torch tensors, batched on
    the leading axes; states are (..., STATE_DIM); actions integer indices in 0..N_ACTIONS-1 where ``ACTION_KIND`` is
    ``discrete``, real torques in [ACTION_LOW, ACTION_HIGH] where it is ``continuous``)."""

    NAME: str
    ENV_ID: str  # Gymnasium id of the real environment the episodes run on
    DT: float  # [s] control period (MountainCar's map has no physical step: 1)
    STATE_DIM: int
    STATE_NAMES: tuple[str, ...]
    ACTION_KIND: str  # discrete | continuous
    N_ACTIONS: int  # 0 for a continuous action
    POSITIONS: tuple[int, ...]  # the state's positions and their velocities, pairwise: d(POSITIONS[i])/dt = VELOCITIES[i]
    VELOCITIES: tuple[int, ...]
    ANGLES: tuple[int, ...]  # the positions that wrap at +-pi
    STATE_LOW: Any  # (STATE_DIM,) bounds of the valid state box
    STATE_HIGH: Any
    MAX_EPISODE_STEPS: int  # the environment's TimeLimit

    def step(self, state: Any, action: Any, dt: Any = ...) -> Any:
        """(..., STATE_DIM) states one control period later under ``action``, as the real environment steps."""

    def wrap_and_clip(self, state: Any) -> Any:
        """States brought back into the valid box (angles wrapped, velocities clipped)."""

    def is_terminal(self, state: Any) -> Any:
        """(...,) whether each state ends an episode."""

    def energy(self, state: Any) -> Any:
        """(...,) mechanical energy (or its analogue) of each state."""

    def state_from_observation(self, obs: Any) -> Any:
        """The state behind one observation of the real environment."""


PLANTS: dict[str, ModuleType] = {p.NAME: p for p in (acrobot, pendulum, cartpole, mountain_car)}


def get_plant(name: str) -> ModuleType:
    """The plant module registered as ``name``."""
    if name not in PLANTS:
        raise ValueError(f"unknown plant {name!r}; choose one of {sorted(PLANTS)}")
    return PLANTS[name]


__all__ = ["PLANTS", "Plant", "acrobot", "cartpole", "get_plant", "mountain_car", "pendulum"]
