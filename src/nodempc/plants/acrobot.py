"""The Acrobot-v1 system of Gymnasium, batched, in NumPy and PyTorch.

Gymnasium's ``AcrobotEnv.step`` integrates one state at a time with a Python RK4
loop. This module implements the same "book" dynamics for a batch of states, so
that data collection and the true-dynamics planner (``oracle``) run vectorised.
``tests/test_acrobot.py`` proves it matches ``env.step`` to ~1e-12.

=====  ==========================  ============================
index  state                       range after a step
=====  ==========================  ============================
0      th1: angle of link 1 [rad]  wrapped to [-pi, pi]
1      th2: angle of link 2 [rad]  wrapped to [-pi, pi]
2      dth1 [rad/s]                clipped to [-4 pi, 4 pi]
3      dth2 [rad/s]                clipped to [-9 pi, 9 pi]
=====  ==========================  ============================

Actions 0/1/2 apply torque -1/0/+1 [N m] at the joint between the links. An
episode terminates when the tip rises above the line one link length above the
pivot: ``-cos(th1) - cos(th1 + th2) > 1``.

References: Sutton & Barto (1998), *Reinforcement Learning: An Introduction*;
``gymnasium/envs/classic_control/acrobot.py``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from nodempc.plants._batch import lib, per_action

NAME = "acrobot"
ENV_ID = "Acrobot-v1"  # the Gymnasium environment this module mirrors
DT = 0.2  # [s] control period, one RK4 step
LINK_LENGTH_1 = 1.0  # [m]
LINK_LENGTH_2 = 1.0  # [m]
LINK_MASS_1 = 1.0  # [kg]
LINK_MASS_2 = 1.0  # [kg]
LINK_COM_POS_1 = 0.5  # [m] pivot to centre of mass of link 1
LINK_COM_POS_2 = 0.5  # [m] joint to centre of mass of link 2
LINK_MOI = 1.0  # [kg m^2] moment of inertia of each link
GRAVITY = 9.8  # [m/s^2]
MAX_VEL_1 = 4 * np.pi  # [rad/s]
MAX_VEL_2 = 9 * np.pi  # [rad/s]
TORQUES = (-1.0, 0.0, 1.0)  # [N m] for actions 0, 1, 2
N_ACTIONS = 3
STATE_DIM = 4
STATE_NAMES = ("th1", "th2", "dth1", "dth2")
ACTION_KIND = "discrete"
# The state's layout, read by the codec and the NODE's mechanical prior: d(position)/dt = velocity, pairwise.
POSITIONS, VELOCITIES = (0, 1), (2, 3)
ANGLES = (0, 1)  # positions that wrap at +-pi (cos/sin features, wrapped differences)
MAX_EPISODE_STEPS = 500  # Acrobot-v1's TimeLimit
STATE_HIGH = np.array([np.pi, np.pi, MAX_VEL_1, MAX_VEL_2])  # the valid state box
STATE_LOW = -STATE_HIGH
# Mechanical energy at rest upright (th1 = pi, th2 = 0): the swing-up target.
UPRIGHT_ENERGY = GRAVITY * (LINK_MASS_1 * LINK_COM_POS_1 + LINK_MASS_2 * (LINK_LENGTH_1 + LINK_COM_POS_2))  # [J]

_TWO_PI = 2 * np.pi


def dsdt(state: Any, torque: Any) -> Any:
    """Time derivative of the state, Gymnasium's "book" equations.

    Args:
        state: (..., 4) array or tensor [th1, th2, dth1, dth2].
        torque: (...) torque [N m], broadcastable to ``state[..., 0]``.

    Returns:
        (..., 4) derivative [dth1, dth2, ddth1, ddth2], same type as ``state``.
    """
    xp = lib(state)
    m1, m2, l1 = LINK_MASS_1, LINK_MASS_2, LINK_LENGTH_1
    lc1, lc2, i1, i2, g = LINK_COM_POS_1, LINK_COM_POS_2, LINK_MOI, LINK_MOI, GRAVITY
    th1, th2, dth1, dth2 = state[..., 0], state[..., 1], state[..., 2], state[..., 3]
    cos_th2, sin_th2 = xp.cos(th2), xp.sin(th2)
    d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cos_th2) + i1 + i2
    d2 = m2 * (lc2**2 + l1 * lc2 * cos_th2) + i2
    phi2 = m2 * lc2 * g * xp.cos(th1 + th2 - np.pi / 2.0)
    phi1 = (
        -m2 * l1 * lc2 * dth2**2 * sin_th2
        - 2 * m2 * l1 * lc2 * dth2 * dth1 * sin_th2
        + (m1 * lc1 + m2 * l1) * g * xp.cos(th1 - np.pi / 2)
        + phi2
    )
    ddth2 = (torque + d2 / d1 * phi1 - m2 * l1 * lc2 * dth1**2 * sin_th2 - phi2) / (
        m2 * lc2**2 + i2 - d2**2 / d1
    )
    ddth1 = -(d2 * ddth2 + phi1) / d1
    return xp.stack([dth1, dth2, ddth1, ddth2], -1)


_FAR = 16 * np.pi  # [rad] beyond this, wrap with one remainder


def wrap_angle(x: Any) -> Any:
    """Wrap angles into [-pi, pi] exactly as Gymnasium's ``wrap`` does (repeated +-2 pi)."""
    if isinstance(x, torch.Tensor):
        # One remainder is exact enough for models; rollouts never need the loop.
        return torch.remainder(x + np.pi, _TWO_PI) - np.pi
    x = np.array(x, dtype=np.float64, copy=True)
    # Far outside (a diverged rollout reaches 1e11 rad; inf never ends the loop): one remainder first,
    # or the loop below would take |x| / 2 pi rounds. States of the plant never get here.
    far = ~(np.abs(x) <= _FAR)
    with np.errstate(invalid="ignore"):  # inf -> nan
        x[far] = np.remainder(x[far] + np.pi, _TWO_PI) - np.pi
    while True:
        high, low = x > np.pi, x < -np.pi
        if not (high.any() or low.any()):
            return x
        x[high] -= _TWO_PI
        x[low] += _TWO_PI


def wrap_and_clip(state: Any) -> Any:
    """Map a (..., 4) state into the valid box: wrap angles, clip velocities."""
    if isinstance(state, torch.Tensor):
        th = wrap_angle(state[..., :2])
        dth1 = state[..., 2].clamp(-MAX_VEL_1, MAX_VEL_1)
        dth2 = state[..., 3].clamp(-MAX_VEL_2, MAX_VEL_2)
        return torch.cat([th, dth1[..., None], dth2[..., None]], -1)
    out = np.array(state, dtype=np.float64, copy=True)
    out[..., :2] = wrap_angle(out[..., :2])
    out[..., 2] = np.clip(out[..., 2], -MAX_VEL_1, MAX_VEL_1)
    out[..., 3] = np.clip(out[..., 3], -MAX_VEL_2, MAX_VEL_2)
    return out


def rk4_step(state: Any, torque: Any, dt: Any = DT) -> Any:
    """One classic RK4 step of ``dsdt`` with the torque held constant (no wrapping).

    ``dt`` [s] is a number or one step per row (an array or tensor broadcastable to ``state[..., 0]``).
    """
    if not isinstance(dt, int | float):
        dt = dt[..., None]
    half = dt / 2.0
    k1 = dsdt(state, torque)
    k2 = dsdt(state + half * k1, torque)
    k3 = dsdt(state + half * k2, torque)
    k4 = dsdt(state + dt * k3, torque)
    return state + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def step(state: Any, action: Any, dt: Any = DT) -> Any:
    """Batched ``AcrobotEnv.step`` on the internal state.

    Args:
        state: (B, 4) states.
        action: (B,) integer actions in {0, 1, 2}.
        dt: [s] the step, Gymnasium's ``env.unwrapped.dt`` (0.2 in Acrobot-v1): a number, or (B,) one per row.

    Returns:
        (B, 4) next states, wrapped and clipped as Gymnasium does.
    """
    return wrap_and_clip(rk4_step(state, per_action(TORQUES, state, action), dt))


EXACT_SUBSTEP = 0.005  # [s] RK4 sub-step of the exact flow: over the state box ~1e-7 rad per 0.2 s step (median; 1e-5 at worst)
# against 0.5 ms sub-steps, where the plant's one step is ~3e-4 rad off (tests/test_continuous.py)


def exact_step(state: Any, action: Any, dt: float = DT, substep: float = EXACT_SUBSTEP) -> Any:
    """The exact flow over ``dt`` [s] (RK4 sub-steps of at most ``substep``), then wrapped and clipped as the plant is.

    The plant integrates one RK4 step of its whole ``dt``: at 0.2 s it is ~3e-4 rad off this flow, and
    the gap grows as dt^5 per step. This is the physics the plant approximates.
    """
    n = max(1, math.ceil(dt / substep - 1e-9))
    torque, h = per_action(TORQUES, state, action), dt / n
    for _ in range(n):
        state = rk4_step(state, torque, h)
    return wrap_and_clip(state)


def tip_height(state: Any) -> Any:
    """Height of the tip above the pivot [m]: ``-cos(th1) - cos(th1 + th2)``, in [-2, 2]."""
    xp = lib(state)
    th1, th2 = state[..., 0], state[..., 1]
    return -LINK_LENGTH_1 * xp.cos(th1) - LINK_LENGTH_2 * xp.cos(th1 + th2)


def is_terminal(state: Any) -> Any:
    """Gymnasium's termination test: the tip is above the line at height 1 m."""
    return tip_height(state) > 1.0


def energy(state: Any) -> Any:
    """Mechanical energy [J] with zero potential at the pivot height; upright rest is ``UPRIGHT_ENERGY``."""
    xp = lib(state)
    th1, th2, dth1, dth2 = state[..., 0], state[..., 1], state[..., 2], state[..., 3]
    m1, m2, l1, lc1, lc2 = LINK_MASS_1, LINK_MASS_2, LINK_LENGTH_1, LINK_COM_POS_1, LINK_COM_POS_2
    cos_th2 = xp.cos(th2)
    m11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cos_th2) + 2 * LINK_MOI
    m12 = m2 * (lc2**2 + l1 * lc2 * cos_th2) + LINK_MOI
    m22 = m2 * lc2**2 + LINK_MOI
    kinetic = 0.5 * (m11 * dth1**2 + 2 * m12 * dth1 * dth2 + m22 * dth2**2)
    potential = -GRAVITY * (m1 * lc1 * xp.cos(th1) + m2 * (l1 * xp.cos(th1) + lc2 * xp.cos(th1 + th2)))
    return kinetic + potential


def state_from_observation(obs: np.ndarray) -> np.ndarray:
    """Recover [th1, th2, dth1, dth2] from Acrobot-v1's (..., 6) observation."""
    obs = np.asarray(obs, dtype=np.float64)
    th1 = np.arctan2(obs[..., 1], obs[..., 0])
    th2 = np.arctan2(obs[..., 3], obs[..., 2])
    return np.stack([th1, th2, obs[..., 4], obs[..., 5]], -1)
