"""The Pendulum-v1 system of Gymnasium, batched, in NumPy and PyTorch.

Gymnasium's ``PendulumEnv.step`` advances one state with one semi-implicit Euler step. This module does the same
arithmetic, operation by operation, for a batch of states; ``tests/test_plants.py`` proves it matches ``env.step``
to ~1e-12.

=====  ===============================  ===============================
index  state                            range after a step
=====  ===============================  ===============================
0      theta: angle [rad], 0 upright    unbounded (Gymnasium never wraps it)
1      thetadot [rad/s]                 clipped to [-8, 8]
=====  ===============================  ===============================

The action is continuous: a torque [N m], clipped to [-2, 2] before it acts. There is no termination; the
episode is truncated after 200 steps. The reward of a step is ``-(angle_normalize(theta)^2 + 0.1 thetadot^2
+ 0.001 u^2)`` of the state *before* the step and the clipped torque.

The pole is a uniform rod (inertia ``m l^2 / 3`` about the pivot, centre of mass at ``l / 2``), hence the
``3 g / (2 l)`` of the equations of motion.

Reference: ``gymnasium/envs/classic_control/pendulum.py``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from nodempc.plants._batch import lib

NAME = "pendulum"
ENV_ID = "Pendulum-v1"  # the Gymnasium environment this module mirrors
ACTION_KIND = "continuous"
DT = 0.05  # [s] control period, one semi-implicit Euler step
GRAVITY = 10.0  # [m/s^2] Pendulum-v1's default g
MASS = 1.0  # [kg]
LENGTH = 1.0  # [m]
MAX_SPEED = 8  # [rad/s] (an int in Gymnasium too)
MAX_TORQUE = 2.0  # [N m]
ACTION_LOW, ACTION_HIGH = -MAX_TORQUE, MAX_TORQUE  # [N m] the torque box
N_ACTIONS = 0  # continuous: no action indices
STATE_DIM = 2
STATE_NAMES = ("theta", "thetadot")
POSITIONS, VELOCITIES = (0,), (1,)
ANGLES = (0,)
MAX_EPISODE_STEPS = 200  # Pendulum-v1's TimeLimit
# Gymnasium's theta is unbounded; the valid box takes it modulo 2 pi into [-pi, pi] (where resets start).
STATE_HIGH = np.array([np.pi, float(MAX_SPEED)])
STATE_LOW = -STATE_HIGH
RESET_HIGH = np.array([np.pi, 1.0])  # reset: uniform in [-RESET_HIGH, RESET_HIGH] (Gymnasium's DEFAULT_X, DEFAULT_Y)
UPRIGHT_ENERGY = MASS * GRAVITY * LENGTH / 2  # [J] at rest upright: the swing-up target

# The two gains of Gymnasium's step, folded exactly as Python evaluates ``3 * g / (2 * l) * sin(th)`` left to right.
_GRAVITY_GAIN = 3 * GRAVITY / (2 * LENGTH)  # [1/s^2]
_TORQUE_GAIN = 3.0 / (MASS * LENGTH**2)  # [1/(kg m^2)]


def _as_torque(state: Any, torque: Any) -> Any:
    """The torque clipped to [-2, 2] as Gymnasium clips it, keeping its dtype: a float32 torque stays float32
    (NumPy 2 and torch both promote a Python float weakly), so its products are rounded as the env rounds them."""
    if isinstance(state, torch.Tensor):
        if not isinstance(torque, torch.Tensor):
            torque = torch.as_tensor(torque, dtype=state.dtype, device=state.device)
        return torque.clamp(-MAX_TORQUE, MAX_TORQUE)
    return np.clip(np.asarray(torque), -MAX_TORQUE, MAX_TORQUE)


def _square(x: Any) -> Any:
    """``x ** 2`` rounded as Gymnasium's NumPy scalars round it, where NumPy lets it: their ``**`` calls libm ``pow``,
    which is 1 ulp off ``x * x`` (what an array's ``** 2`` computes) in ~0.1% of cases; a float32 torque's ``0.001 u^2``
    is then 2e-10 off. An exponent array takes NumPy's ``pow`` loop, whose baseline and AVX2 builds call libm and agree to
    the bit; on an AVX-512 CPU (NumPy's X86_V4 loop) float32 squares still differ from libm's by an ulp in ~11% of
    draws (tests/test_plants.py compares float32 rewards at float32 rounding). Torch has no such loop (its vectorised
    pow is further off): it squares."""
    if isinstance(x, torch.Tensor):
        return x**2
    x = np.asarray(x)
    return np.power(x, np.full_like(x, 2))


def angle_normalize(x: Any) -> Any:
    """Gymnasium's ``angle_normalize``: ``((x + pi) % (2 pi)) - pi``, in [-pi, pi)."""
    return ((x + np.pi) % (2 * np.pi)) - np.pi


def step(state: Any, torque: Any, dt: Any = DT) -> Any:
    """Batched ``PendulumEnv.step`` on the internal state.

    Args:
        state: (..., 2) states [theta, thetadot].
        torque: (...) torques [N m], clipped to [-2, 2]; its dtype is kept (see ``_as_torque``).
        dt: [s] the step, Gymnasium's ``env.unwrapped.dt`` (0.05): a number, or one per row.

    Returns:
        (..., 2) next states, float64 for float64 states; theta is not wrapped, as in Gymnasium.
    """
    xp = lib(state)
    u = _as_torque(state, torque)
    th, thdot = state[..., 0], state[..., 1]
    newthdot = thdot + (_GRAVITY_GAIN * xp.sin(th) + _TORQUE_GAIN * u) * dt
    newthdot = xp.clip(newthdot, -MAX_SPEED, MAX_SPEED)
    newth = th + newthdot * dt
    return xp.stack([newth, newthdot], -1)


def reward(state: Any, torque: Any) -> Any:
    """(...,) Gymnasium's reward of the step from ``state`` (before the step) under ``torque`` (clipped)."""
    u = _as_torque(state, torque)
    th, thdot = state[..., 0], state[..., 1]
    costs = _square(angle_normalize(th)) + 0.1 * _square(thdot) + 0.001 * _square(u)
    return -costs


def wrap_and_clip(state: Any) -> Any:
    """Map a (..., 2) state into the valid box: theta by ``angle_normalize``, thetadot clipped to [-8, 8].

    The dynamics and the reward read theta only through sin and ``angle_normalize``, so this changes the next
    states only by rounding (~1e-15); ``step`` itself does not wrap, to stay bit for bit with Gymnasium.
    """
    xp = lib(state)
    th = angle_normalize(state[..., 0])
    thdot = xp.clip(state[..., 1], -MAX_SPEED, MAX_SPEED)
    return xp.stack([th, thdot], -1)


def is_terminal(state: Any) -> Any:
    """(...,) all False: Pendulum-v1 never terminates (it is truncated at 200 steps)."""
    if isinstance(state, torch.Tensor):
        return torch.zeros(state.shape[:-1], dtype=torch.bool, device=state.device)
    return np.zeros(np.shape(state)[:-1], dtype=bool)


def upright(state: Any, tol: float = 0.1) -> Any:
    """(...,) whether the pendulum points up within ``tol`` [rad]: ``|angle_normalize(theta)| < tol``."""
    return abs(angle_normalize(state[..., 0])) < tol


def energy(state: Any) -> Any:
    """Mechanical energy [J], zero potential at the pivot: ``m l^2 thetadot^2 / 6 + m g (l / 2) cos(theta)``;
    upright rest is ``UPRIGHT_ENERGY``, hanging rest ``-UPRIGHT_ENERGY``."""
    xp = lib(state)
    th, thdot = state[..., 0], state[..., 1]
    return 0.5 * (MASS * LENGTH**2 / 3) * thdot**2 + MASS * GRAVITY * (LENGTH / 2) * xp.cos(th)


def state_from_observation(obs: np.ndarray) -> np.ndarray:
    """Recover [theta, thetadot] from Pendulum-v1's (..., 3) observation [cos, sin, thetadot] (float32).

    Theta comes back in [-pi, pi]: the observation holds it only modulo 2 pi.
    """
    obs = np.asarray(obs, dtype=np.float64)
    return np.stack([np.arctan2(obs[..., 1], obs[..., 0]), obs[..., 2]], -1)


def reset_states(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 2) states drawn as ``env.reset`` draws them: uniform in [-pi, pi] x [-1, 1].

    With ``rng = np.random.default_rng(seed)``, the rows are the states of ``env.reset(seed=seed)`` and of the
    resets after it, draw for draw (Gymnasium seeds a PCG64 the same way).
    """
    return rng.uniform(low=-RESET_HIGH, high=RESET_HIGH, size=(n, 2))
