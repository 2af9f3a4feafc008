"""Plants: the systems nodempc controls, each a module of batched dynamics, energy, termination and its
Gymnasium id that satisfies ``Plant``. A plant imports nothing else of nodempc.

Today there is one, ``acrobot`` (Gymnasium's Acrobot-v1). Another plant is a module beside it that
provides the same names, registered in ``PLANTS``.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any, Protocol, runtime_checkable

from nodempc.plants import acrobot


@runtime_checkable
class Plant(Protocol):
    """What the data, planning and evaluation wings read of a plant (numpy arrays or torch tensors, batched on the
    leading axes; states are (..., STATE_DIM), actions integer indices in 0..N_ACTIONS-1)."""

    NAME: str
    ENV_ID: str  # Gymnasium id of the real environment the episodes run on
    DT: float  # [s] control period
    STATE_DIM: int
    N_ACTIONS: int
    STATE_HIGH: Any  # (STATE_DIM,) bound of the valid state box

    def step(self, state: Any, action: Any, dt: Any = ...) -> Any:
        """(..., STATE_DIM) states one control period later under ``action``, as the real environment steps."""

    def wrap_and_clip(self, state: Any) -> Any:
        """States brought back into the valid box (angles wrapped, velocities clipped)."""

    def is_terminal(self, state: Any) -> Any:
        """(...,) whether each state ends an episode."""

    def energy(self, state: Any) -> Any:
        """(...,) mechanical energy [J] of each state."""

    def state_from_observation(self, obs: Any) -> Any:
        """The state behind one observation of the real environment."""


PLANTS: dict[str, ModuleType] = {acrobot.NAME: acrobot}


def get_plant(name: str) -> ModuleType:
    """The plant module registered as ``name``."""
    if name not in PLANTS:
        raise ValueError(f"unknown plant {name!r}; choose one of {sorted(PLANTS)}")
    return PLANTS[name]


__all__ = ["PLANTS", "Plant", "acrobot", "get_plant"]
