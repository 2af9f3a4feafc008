"""The MountainCar-v0 system of Gymnasium, batched, in NumPy and PyTorch.

Gymnasium's ``MountainCarEnv.step`` advances one state with one semi-implicit Euler step of the map
``v += (a - 1) force - gravity cos(3 x)``, with its clips and its left wall. This module does the same arithmetic,
operation by operation, for a batch of states; ``tests/test_plants.py`` proves it matches ``env.step`` to ~1e-12.

=====  ==================================  ===========================
index  state                               range after a step
=====  ==================================  ===========================
0      position [-]                        clipped to [-1.2, 0.6]
1      velocity [1/step]                   clipped to [-0.07, 0.07]
=====  ==================================  ===========================

Actions 0/1/2 push left / not at all / right. The car stops dead at the left wall: a step that ends at
position -1.2 with negative velocity sets the velocity to 0. An episode terminates at the goal,
``position >= 0.5 and velocity >= 0``; the reward is -1 per step, and it is truncated after 200 steps.

The map has no clock: one step is its time unit (``DT = 1``), so the units of position and velocity are the
env's own. Its potential is ``gravity / 3 sin(3 x)`` per unit mass (the force is ``-gravity cos(3 x)``); the
rendered hill, ``height``, is another curve, ``0.45 sin(3 x) + 0.55``.

References: Moore (1990), *Efficient Memory-based Learning for Robot Control*;
``gymnasium/envs/classic_control/mountain_car.py``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from nodempc.plants._batch import lib, per_action

NAME = "mountain_car"
ENV_ID = "MountainCar-v0"  # the Gymnasium environment this module mirrors
ACTION_KIND = "discrete"
DT = 1.0  # [step] the map's own time unit
MIN_POSITION = -1.2
MAX_POSITION = 0.6
MAX_SPEED = 0.07  # [1/step]
GOAL_POSITION = 0.5
GOAL_VELOCITY = 0  # MountainCar-v0's default goal_velocity
FORCE = 0.001  # [1/step^2] per unit of push
GRAVITY = 0.0025  # [1/step^2]
# (a - 1) * FORCE for actions 0, 1, 2: exact, as Gymnasium's product is (the negation and the products by 0 and 1).
FORCES = (-FORCE, 0.0, FORCE)
N_ACTIONS = 3
STATE_DIM = 2
STATE_NAMES = ("position", "velocity")
POSITIONS, VELOCITIES = (0,), (1,)
ANGLES = ()
MAX_EPISODE_STEPS = 200  # MountainCar-v0's TimeLimit
# The valid box is not symmetric: position in [STATE_LOW[0], STATE_HIGH[0]].
STATE_LOW = np.array([MIN_POSITION, -MAX_SPEED])
STATE_HIGH = np.array([MAX_POSITION, MAX_SPEED])
RESET_LOW, RESET_HIGH = -0.6, -0.4  # reset: position uniform in [-0.6, -0.4], velocity 0
REWARD_PER_STEP = -1.0
GOAL_ENERGY = GRAVITY / 3 * np.sin(3 * GOAL_POSITION)  # ``energy`` at rest at the goal


def step(state: Any, action: Any, dt: Any = DT) -> Any:
    """Batched ``MountainCarEnv.step`` on the internal state.

    Args:
        state: (..., 2) states [position, velocity].
        action: (...) integer actions in {0, 1, 2}.
        dt: [step] the step, 1 in Gymnasium (a number, or one per row): velocity and position change by ``dt``
            times their rates, then are clipped as in Gymnasium.

    Returns:
        (..., 2) next states, clipped, with the left wall's stop.
    """
    xp = lib(state)
    position, velocity = state[..., 0], state[..., 1]
    # Gymnasium adds the push and the gravity first, then adds the sum to the velocity.
    velocity = velocity + dt * (per_action(FORCES, state, action) + xp.cos(3 * position) * (-GRAVITY))
    velocity = xp.clip(velocity, -MAX_SPEED, MAX_SPEED)
    position = position + dt * velocity
    position = xp.clip(position, MIN_POSITION, MAX_POSITION)
    velocity = xp.where((position == MIN_POSITION) & (velocity < 0), xp.zeros_like(velocity), velocity)
    return xp.stack([position, velocity], -1)


def wrap_and_clip(state: Any) -> Any:
    """Clip a (..., 2) state into the valid box [-1.2, 0.6] x [-0.07, 0.07] (the left wall's stop is ``step``'s)."""
    if isinstance(state, torch.Tensor):
        low = torch.as_tensor(STATE_LOW, dtype=state.dtype, device=state.device)
        high = torch.as_tensor(STATE_HIGH, dtype=state.dtype, device=state.device)
        return torch.clamp(state, low, high)
    return np.clip(np.asarray(state, dtype=np.float64), STATE_LOW, STATE_HIGH)


def is_terminal(state: Any) -> Any:
    """(...,) Gymnasium's termination test: at the goal, ``position >= 0.5 and velocity >= 0``."""
    return (state[..., 0] >= GOAL_POSITION) & (state[..., 1] >= GOAL_VELOCITY)


def reward(state: Any, action: Any) -> Any:  # noqa: ARG001 (the signature of pendulum.reward, which reads its torque)
    """(...,) Gymnasium's reward of a step from ``state``: -1, always."""
    return lib(state).ones_like(state[..., 0]) * REWARD_PER_STEP


def energy(state: Any) -> Any:
    """(...,) energy per unit mass in the map's units, ``velocity^2 / 2 + gravity / 3 sin(3 position)``: without
    a push, only the discretisation and the clips change it. At rest at the goal it is ``GOAL_ENERGY``."""
    xp = lib(state)
    position, velocity = state[..., 0], state[..., 1]
    return 0.5 * velocity**2 + GRAVITY / 3 * xp.sin(3 * position)


def height(state: Any) -> Any:
    """(...,) height of the car on the rendered hill, Gymnasium's ``_height``: ``sin(3 x) 0.45 + 0.55``."""
    return lib(state).sin(3 * state[..., 0]) * 0.45 + 0.55


def state_from_observation(obs: np.ndarray) -> np.ndarray:
    """MountainCar-v0's (..., 2) observation is the state cast to float32: back to float64 (float32 precision)."""
    return np.asarray(obs, dtype=np.float64)


def reset_states(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 2) states drawn as ``env.reset`` draws them: position uniform in [-0.6, -0.4], velocity 0.

    With ``rng = np.random.default_rng(seed)``, the rows are the states of ``env.reset(seed=seed)`` and of the
    resets after it, draw for draw.
    """
    position = rng.uniform(low=RESET_LOW, high=RESET_HIGH, size=n)  # (n,)
    return np.stack([position, np.zeros(n)], -1)
