"""The CartPole-v1 system of Gymnasium, batched, in NumPy and PyTorch.

Gymnasium's ``CartPoleEnv.step`` advances one state with one explicit Euler step (its default
``kinematics_integrator = "euler"``). This module does the same arithmetic, operation by operation, for a batch
of states; ``tests/test_plants.py`` proves it matches ``env.step`` to ~1e-12.

=====  ==================================  ==========================================
index  state                               valid box (``STATE_HIGH``)
=====  ==================================  ==========================================
0      x: cart position [m]                [-4.8, 4.8] (ends past 2.4)
1      x_dot [m/s]                         [-5, 5] (unbounded in Gymnasium; chosen)
2      theta: pole angle [rad], 0 upright  [-24, 24] degrees (ends past 12)
3      theta_dot [rad/s]                   [-5, 5] (unbounded in Gymnasium; chosen)
=====  ==================================  ==========================================

Actions 0/1 push the cart with -10/+10 N. An episode terminates when ``|x| > 2.4`` or ``|theta| > 12``
degrees; the reward is 1 per step, the terminating one included, and it is truncated after 500 steps.
Gymnasium neither wraps nor clips this state. The box bounds x and theta at twice the thresholds, as
Gymnasium's observation space does, so a state one step past termination is still inside. The velocity
bounds are a choice: to stay within 12 degrees the pole cannot gain more than ~3.9 rad/s (its angular
acceleration is at most ~18 rad/s^2 over 24 degrees), and a balanced cart accelerates at most
``g tan(12 deg) ~ 2.1 m/s^2`` for long, ~4.5 m/s over the whole track.

The pole is a uniform rod of half-length ``LENGTH`` (inertia ``m l^2 / 3`` about its centre), its centre of mass
at ``(x + l sin(theta), l cos(theta))``: the equations of Florian (2005), "Correct equations for the dynamics of
the cart-pole system", without friction.

References: Barto, Sutton & Anderson (1983); ``gymnasium/envs/classic_control/cartpole.py``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from nodempc.plants._batch import lib, per_action

NAME = "cartpole"
ENV_ID = "CartPole-v1"  # the Gymnasium environment this module mirrors
ACTION_KIND = "discrete"
DT = 0.02  # [s] control period, Gymnasium's tau, one explicit Euler step
GRAVITY = 9.8  # [m/s^2]
MASS_CART = 1.0  # [kg]
MASS_POLE = 0.1  # [kg]
TOTAL_MASS = MASS_POLE + MASS_CART  # [kg]
LENGTH = 0.5  # [m] half the pole's length: pivot to its centre of mass
POLEMASS_LENGTH = MASS_POLE * LENGTH  # [kg m]
FORCE_MAG = 10.0  # [N]
FORCES = (-FORCE_MAG, FORCE_MAG)  # [N] for actions 0, 1
N_ACTIONS = 2
STATE_DIM = 4
STATE_NAMES = ("x", "x_dot", "theta", "theta_dot")
POSITIONS, VELOCITIES = (0, 2), (1, 3)  # d(x)/dt = x_dot, d(theta)/dt = theta_dot
ANGLES = ()  # theta never goes round before termination: no wrapping
MAX_EPISODE_STEPS = 500  # CartPole-v1's TimeLimit
X_THRESHOLD = 2.4  # [m]
THETA_THRESHOLD = 12 * 2 * math.pi / 360  # [rad] 12 degrees, in Gymnasium's order of operations
STATE_HIGH = np.array([2 * X_THRESHOLD, 5.0, 2 * THETA_THRESHOLD, 5.0])  # the valid state box
STATE_LOW = -STATE_HIGH
RESET_HIGH = 0.05  # reset: each coordinate uniform in [-0.05, 0.05]
REWARD_PER_STEP = 1.0
UPRIGHT_ENERGY = MASS_POLE * GRAVITY * LENGTH  # [J] pole energy at rest upright (``pole_energy``)


def accelerations(state: Any, force: Any) -> tuple[Any, Any]:
    """Gymnasium's cart and pole accelerations [m/s^2], [rad/s^2] under ``force`` [N]: two (...) arrays."""
    xp = lib(state)
    theta, theta_dot = state[..., 2], state[..., 3]
    costheta, sintheta = xp.cos(theta), xp.sin(theta)
    temp = (force + POLEMASS_LENGTH * xp.square(theta_dot) * sintheta) / TOTAL_MASS
    thetaacc = (GRAVITY * sintheta - costheta * temp) / (LENGTH * (4.0 / 3.0 - MASS_POLE * xp.square(costheta) / TOTAL_MASS))
    xacc = temp - POLEMASS_LENGTH * thetaacc * costheta / TOTAL_MASS
    return xacc, thetaacc


def step(state: Any, action: Any, dt: Any = DT) -> Any:
    """Batched ``CartPoleEnv.step`` on the internal state.

    Args:
        state: (..., 4) states [x, x_dot, theta, theta_dot].
        action: (...) integer actions in {0, 1}.
        dt: [s] the step, Gymnasium's ``env.unwrapped.tau`` (0.02): a number, or one per row.

    Returns:
        (..., 4) next states, neither wrapped nor clipped (as in Gymnasium).
    """
    xp = lib(state)
    xacc, thetaacc = accelerations(state, per_action(FORCES, state, action))
    x, x_dot, theta, theta_dot = state[..., 0], state[..., 1], state[..., 2], state[..., 3]
    # Explicit Euler: every update reads the old state.
    return xp.stack([x + dt * x_dot, x_dot + dt * xacc, theta + dt * theta_dot, theta_dot + dt * thetaacc], -1)


def wrap_and_clip(state: Any) -> Any:
    """Clip a (..., 4) state into the valid box (nothing to wrap: theta never goes round before termination)."""
    if isinstance(state, torch.Tensor):
        high = torch.as_tensor(STATE_HIGH, dtype=state.dtype, device=state.device)
        return torch.clamp(state, -high, high)
    return np.clip(np.asarray(state, dtype=np.float64), -STATE_HIGH, STATE_HIGH)


def is_terminal(state: Any) -> Any:
    """(...,) Gymnasium's termination test: the cart past 2.4 m or the pole past 12 degrees."""
    x, theta = state[..., 0], state[..., 2]
    return (x < -X_THRESHOLD) | (x > X_THRESHOLD) | (theta < -THETA_THRESHOLD) | (theta > THETA_THRESHOLD)


def reward(state: Any, action: Any) -> Any:  # noqa: ARG001 (the signature of pendulum.reward, which reads its torque)
    """(...,) Gymnasium's reward of a step from ``state``: 1 (0 only for steps after termination, which Gymnasium
    calls undefined behaviour)."""
    xp = lib(state)
    return xp.ones_like(state[..., 0]) * REWARD_PER_STEP


def energy(state: Any) -> Any:
    """Mechanical energy of cart and pole [J], zero potential at the pivot height; only the force changes it
    (its power is ``force * x_dot``)."""
    xp = lib(state)
    x_dot, theta, theta_dot = state[..., 1], state[..., 2], state[..., 3]
    kinetic = 0.5 * TOTAL_MASS * x_dot**2 + POLEMASS_LENGTH * xp.cos(theta) * x_dot * theta_dot + pole_kinetic(state)
    return kinetic + POLEMASS_LENGTH * GRAVITY * xp.cos(theta)


def pole_kinetic(state: Any) -> Any:
    """(...,) kinetic energy [J] of the pole's rotation about the pivot, ``(2/3) m l^2 theta_dot^2``."""
    return 0.5 * (4.0 / 3.0) * POLEMASS_LENGTH * LENGTH * state[..., 3] ** 2


def pole_energy(state: Any) -> Any:
    """(...,) the pole's energy [J] about the pivot as if the cart stood still: the figure of merit of balancing
    and swinging up, ``UPRIGHT_ENERGY`` at rest upright, ``-UPRIGHT_ENERGY`` hanging."""
    return pole_kinetic(state) + POLEMASS_LENGTH * GRAVITY * lib(state).cos(state[..., 2])


def state_from_observation(obs: np.ndarray) -> np.ndarray:
    """CartPole-v1's (..., 4) observation is the state cast to float32: back to float64 (float32 precision)."""
    return np.asarray(obs, dtype=np.float64)


def reset_states(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4) states drawn as ``env.reset`` draws them: uniform in [-0.05, 0.05]^4.

    With ``rng = np.random.default_rng(seed)``, the rows are the states of ``env.reset(seed=seed)`` and of the
    resets after it, draw for draw.
    """
    return rng.uniform(low=-RESET_HIGH, high=RESET_HIGH, size=(n, 4))
