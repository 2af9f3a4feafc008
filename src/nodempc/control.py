"""Closed-loop episodes on Gymnasium's Acrobot-v1, their summary statistics and GIFs."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import gymnasium as gym
import numpy as np

from nodempc import acrobot
from nodempc.io import atomic_path

ENV_ID = "Acrobot-v1"


class Controller(Protocol):
    def reset(self, seed: int | None = None) -> None: ...
    def observe(self, state: np.ndarray, action: int) -> None: ...
    def act(self, state: np.ndarray) -> int: ...


@dataclass
class Episode:
    seed: int
    states: np.ndarray  # (T + 1, 4) internal states of the plant
    actions: np.ndarray  # (T,)
    ret: float  # sum of Gymnasium's rewards
    terminated: bool  # reached the line
    seconds_per_action: list[float] = field(default_factory=list)

    @property
    def steps(self) -> int:
        return len(self.actions)


def run_episode(controller: Controller, seed: int, max_steps: int = acrobot.MAX_EPISODE_STEPS, start: str = "reset") -> Episode:
    """Run one episode of Acrobot-v1 under ``controller``.

    The plant is Gymnasium's environment itself, with its TimeLimit and termination. The controller
    sees the state recovered from the observation. ``start="box"`` overwrites the reset state with a
    uniform draw over the whole state box (the report's MPC experiment), seeded by ``seed``.
    """
    env = gym.make(ENV_ID)
    try:
        obs, _ = env.reset(seed=seed)
        if start == "box":
            rng = np.random.default_rng(seed)
            env.unwrapped.state = rng.uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH)
            obs = env.unwrapped._get_ob()
        controller.reset(seed)
        states, actions, timings, ret, terminated = [env.unwrapped.state.astype(np.float64)], [], [], 0.0, False
        for _ in range(max_steps):
            state = acrobot.state_from_observation(obs)
            tic = time.perf_counter()
            action = controller.act(state)
            timings.append(time.perf_counter() - tic)
            controller.observe(state, action)
            obs, reward, terminated, truncated, _ = env.step(action)
            states.append(np.asarray(env.unwrapped.state, dtype=np.float64))
            actions.append(action)
            ret += float(reward)
            if terminated or truncated:
                break
        return Episode(seed, np.array(states), np.array(actions, dtype=np.int64), ret, bool(terminated), timings)
    finally:
        env.close()


def mean_ci95(x: np.ndarray) -> tuple[float, float, float]:
    """Mean and a normal-approximation 95% interval of the mean."""
    x = np.asarray(x, dtype=np.float64)
    m = float(x.mean())
    half = 1.96 * float(x.std(ddof=1)) / np.sqrt(len(x)) if len(x) > 1 else 0.0
    return m, m - half, m + half


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score 95% interval of a success rate."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def summarize(episodes: list[Episode]) -> dict[str, float]:
    """The mpc.json entry of one controller: what the episodes did, a function of the params alone."""
    steps = np.array([e.steps for e in episodes])
    success = np.array([e.terminated for e in episodes])
    returns = np.array([e.ret for e in episodes])
    ret_mean, ret_lo, ret_hi = mean_ci95(returns)
    sr_lo, sr_hi = wilson_interval(int(success.sum()), len(episodes))
    return {
        "episodes": len(episodes),
        "success_rate": float(success.mean()),
        "success_rate_ci95": [sr_lo, sr_hi],
        "mean_steps": float(steps.mean()),
        "median_steps": float(np.median(steps)),
        "mean_steps_ci95": list(mean_ci95(steps)[1:]),
        "mean_return": ret_mean,
        "mean_return_ci95": [ret_lo, ret_hi],
    }


def latency(episodes: list[Episode]) -> dict[str, float]:
    """Median and p95 milliseconds per planned action (not a DVC output: see nodempc.timings)."""
    ms = 1000 * np.concatenate([e.seconds_per_action for e in episodes])
    return {"ms_per_action": float(np.median(ms)), "ms_per_action_p95": float(np.percentile(ms, 95))}


def render_gif(states: np.ndarray, path: str | Path, every: int = 1, size: int = 250, fps: int = 10) -> None:
    """Render plant states with Gymnasium's own renderer (rgb_array) into a looping GIF."""
    from PIL import Image

    # pygame renders off-screen; without these it looks for a display and an audio device.
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    env = gym.make(ENV_ID, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        frames = []
        for s in states[::every]:
            env.unwrapped.state = np.asarray(s, dtype=np.float64)
            frames.append(Image.fromarray(env.render()).resize((size, size), Image.Resampling.LANCZOS).quantize(64))
    finally:
        env.close()
    with atomic_path(path) as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=int(1000 / fps) * every, loop=0)


def closed_loop_true(controller: Controller, start: np.ndarray, steps: int, seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run ``controller`` on the exact batched dynamics for ``steps``, ignoring termination.

    Returns (states (steps + 1, 4), actions (steps,)): the states a swing-up visits, and beyond.
    """
    controller.reset(seed)
    states, actions = [np.asarray(start, dtype=np.float64)], []
    for _ in range(steps):
        a = controller.act(states[-1])
        controller.observe(states[-1], a)
        states.append(acrobot.step(states[-1][None], np.array([a]))[0])
        actions.append(a)
    return np.array(states), np.array(actions, dtype=np.int64)
