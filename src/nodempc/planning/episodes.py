"""Closed-loop episodes on Gymnasium's Acrobot-v1, their summary statistics and GIFs."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from nodempc import stats
from nodempc.io import atomic_path
from nodempc.plants import acrobot
from nodempc.stats import episode_means, mean_ci95, wilson_interval

ENV_ID = acrobot.ENV_ID


class Controller(Protocol):
    """Acts for a batch of episodes: row k of ``states`` belongs to episode ``idx[k]`` of the last ``reset``."""

    def reset(self, seeds: Sequence[int]) -> None: ...
    def observe(self, states: np.ndarray, actions: np.ndarray, idx: Sequence[int] | None = None) -> None: ...
    def act(self, states: np.ndarray, idx: Sequence[int] | None = None) -> np.ndarray: ...


@dataclass
class Episode:
    seed: int
    states: np.ndarray  # (T + 1, D) internal states of the plant
    actions: np.ndarray  # (T,) action indices (int64), or torques (float64) for a continuous plant
    ret: float  # sum of Gymnasium's rewards
    terminated: bool  # reached the line (at some step, where the line does not end the episode)
    seconds_per_action: list[float] = field(default_factory=list)  # planning time of each step (shared by the batch)
    dt: float = acrobot.DT  # [s] the plant's step
    reached: bool = False  # ended by ``run_episodes``' ``until`` (a task's goal)

    @property
    def steps(self) -> int:
        return len(self.actions)

    @property
    def seconds(self) -> float:
        """Simulated time the episode ran [s]: to the line, or the cap."""
        return self.steps * self.dt


Start = str | Callable[[int], np.ndarray]  # "reset", "box", or the episode's seed -> its (4,) start state
Until = Callable[[np.ndarray], np.ndarray]  # (n, 4) plant states -> (n,) bool: the episode's goal is met


def _start(env: gym.Env, seed: int, start: Start, plant: ModuleType = acrobot) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    if start == "box":
        rng = np.random.default_rng(seed)
        env.unwrapped.state = rng.uniform(plant.STATE_LOW, plant.STATE_HIGH)
        obs = env.unwrapped._get_ob()
    elif callable(start):
        env.unwrapped.state = np.asarray(start(seed), dtype=np.float64)
        obs = env.unwrapped._get_ob()
    elif start != "reset":
        raise ValueError(f"unknown start {start!r}: reset, box or a function of the episode's seed")
    return obs


def run_episodes(
    controller: Controller, seeds: Sequence[int], max_steps: int = acrobot.MAX_EPISODE_STEPS, start: Start = "reset", dt: float = acrobot.DT,
    until: Until | None = None, line_ends: bool = True, plant: ModuleType = acrobot,
) -> list[Episode]:
    """Run one episode of Acrobot-v1 (or another ``plant``'s environment) per seed under ``controller``, all planned together.

    ``dt`` [s] sets the plant's step (``env.unwrapped.dt``, as Gymnasium documents); the TimeLimit becomes
    ``max_steps`` steps of that dt (pass the cap in steps of dt: 1,000 at 0.1 s is Acrobot-v1's 100 s).

    Each episode is its own Gymnasium environment (with its TimeLimit and termination), reset with
    its seed; at each step the controller plans every unfinished episode in one call, and finished
    ones drop out of the batch. The controller sees the state recovered from the observation.
    ``start="box"`` overwrites the reset state with a uniform draw over the whole state box (the
    report's MPC experiment), seeded by the episode's seed; a function of the seed gives the start itself.

    Another goal than the swing-up (a task, nodempc.planning.tasks): ``until`` ends an episode at the first plant
    state that meets it (``Episode.reached``), and ``line_ends=False`` runs the plant through the line:
    the same Gymnasium environment, stepped on after its ``terminated`` (Acrobot-v1's step is a function
    of the state alone, so it goes on with the same equations: tests/test_tasks.py), up to its TimeLimit.

    ``plant``: another plant of ``nodempc.plants`` runs its own environment at its own step (``dt`` is Acrobot's
    only); a continuous action goes to the environment as a (1,) float32 torque, as its action space takes it.
    """
    continuous = plant.ACTION_KIND == "continuous"
    envs = [gym.make(plant.ENV_ID, max_episode_steps=max_steps) for _ in seeds]
    if plant is acrobot:
        for env in envs:
            env.unwrapped.dt = dt
    else:
        dt = plant.DT
    try:
        obs = [_start(env, s, start, plant) for env, s in zip(envs, seeds, strict=True)]
        controller.reset(list(seeds))
        states = [[np.asarray(env.unwrapped.state, dtype=np.float64)] for env in envs]
        actions: list[list[float]] = [[] for _ in seeds]
        timings: list[list[float]] = [[] for _ in seeds]
        ret, terminated, reached = [0.0] * len(seeds), [False] * len(seeds), [False] * len(seeds)
        active = list(range(len(seeds)))
        for _ in range(max_steps):
            observed = plant.state_from_observation(np.stack([obs[i] for i in active]))  # (n, D)
            tic = time.perf_counter()
            acts = controller.act(observed, active)
            elapsed = time.perf_counter() - tic
            controller.observe(observed, acts, active)
            still = []
            for i, a in zip(active, acts, strict=True):
                act = np.array([a], dtype=np.float32) if continuous else int(a)
                obs[i], reward, line, truncated, _ = envs[i].step(act)
                terminated[i] = terminated[i] or line
                states[i].append(np.asarray(envs[i].unwrapped.state, dtype=np.float64))
                actions[i].append(float(act[0]) if continuous else act)
                timings[i].append(elapsed)
                ret[i] += float(reward)
                reached[i] = until is not None and bool(until(states[i][-1][None])[0])
                if not ((line and line_ends) or truncated or reached[i]):
                    still.append(i)
            active = still
            if not active:
                break
        adtype = np.float64 if continuous else np.int64
        return [Episode(s, np.array(states[i]), np.array(actions[i], dtype=adtype), ret[i], bool(terminated[i]), timings[i], dt, reached[i])
                for i, s in enumerate(seeds)]
    finally:
        for env in envs:
            env.close()


def run_episode(
    controller: Controller, seed: int, max_steps: int = acrobot.MAX_EPISODE_STEPS, start: Start = "reset", dt: float = acrobot.DT
) -> Episode:
    """One episode alone (``run_episodes`` with a batch of one): its timings are the real-time figure."""
    return run_episodes(controller, [seed], max_steps, start, dt)[0]


def outcomes(by_seed: Sequence[list[Episode]], model_seeds: Sequence[int] | None = None) -> dict[str, Any]:
    """Every episode's outcome, kept so that any later comparison can be made at seed level: ``episode_seeds`` (N,),
    ``model_seeds`` (S,) or None, and (S, N) ``steps``, ``terminated`` and ``return``."""
    seeds = [e.seed for e in by_seed[0]]
    if any([e.seed for e in eps] != seeds for eps in by_seed):
        raise ValueError("outcomes: the model seeds ran other episode seeds; a paired summary needs the same")
    return {"episode_seeds": seeds, "model_seeds": None if model_seeds is None else [int(k) for k in model_seeds],
            "steps": [[e.steps for e in eps] for eps in by_seed], "terminated": [[bool(e.terminated) for e in eps] for eps in by_seed],
            "return": [[e.ret for e in eps] for eps in by_seed]}


def _summary(steps: np.ndarray, success: np.ndarray, returns: np.ndarray) -> dict[str, Any]:
    """Statistics of (S, N) outcomes with each episode averaged over the S model seeds first (``stats.episode_means``):
    every interval counts each of the N episodes once."""
    steps, success, returns = episode_means(steps), episode_means(success), episode_means(returns)
    n = len(steps)
    ret_mean, ret_lo, ret_hi = mean_ci95(returns)
    sr_lo, sr_hi = wilson_interval(float(success.sum()), n)
    return {
        "episodes": n,
        "success_rate": float(success.mean()),
        "success_rate_ci95": [sr_lo, sr_hi],
        "mean_steps": float(steps.mean()),
        "median_steps": float(np.median(steps)),
        "mean_steps_ci95": list(mean_ci95(steps)[1:]),
        "mean_return": ret_mean,
        "mean_return_ci95": [ret_lo, ret_hi],
    }


def summarize(episodes: list[Episode]) -> dict[str, Any]:
    """The mpc.json entry of a controller without model seeds (the oracle, random): its statistics and ``outcomes``."""
    return summarize_seeds([episodes])


Success = Callable[[Episode], bool]  # an episode -> whether it met its plant's goal (default: ``terminated``, Acrobot's line)


def summarize_seeds(by_seed: Sequence[list[Episode]], seeds: Sequence[int] | None = None, success: Success | None = None) -> dict[str, Any]:
    """The mpc.json entry of a controller, a learned one with its model ``seeds`` on the same episode seeds.

    Each episode is averaged over the model seeds first, so ``episodes`` is the number of episode seeds and the
    Wilson and t intervals count each once (``stats``); ``model_seeds`` counts the seeds; ``per_seed`` holds each
    seed's own success rate, mean steps and return, with their standard deviations over seeds; ``outcomes`` every
    episode. Episodes that never reach the line count the steps they ran (the cap). The comparisons with the
    oracle and between architectures are added by ``compare_entries``.

    ``success``: another plant's goal (``outcomes`` then holds it as ``success``, beside ``terminated``).
    """
    out = outcomes(by_seed, seeds)
    hit = success or (lambda e: bool(e.terminated))
    if success is not None:
        out["success"] = [[bool(success(e)) for e in eps] for eps in by_seed]
    arrays = {k: np.array(out[k], dtype=np.float64) for k in ("steps", "terminated", "return", *(["success"] if success else []))}
    summary: dict[str, Any] = {**_summary(arrays["steps"], arrays["success" if success else "terminated"], arrays["return"]),
                               "model_seeds": len(by_seed)}
    if seeds is not None:
        per_seed = [{"seed": int(k), "episodes": len(eps), "success_rate": float(np.mean([hit(e) for e in eps])),
                     "mean_steps": float(np.mean([e.steps for e in eps])), "mean_return": float(np.mean([e.ret for e in eps]))}
                    for k, eps in zip(seeds, by_seed, strict=True)]
        summary["per_seed"] = per_seed
        for key in ("success_rate", "mean_steps"):
            vals = np.array([d[key] for d in per_seed])
            summary[f"{key}_seed_sd"] = float(vals.std(ddof=1)) if len(vals) > 1 else 0.0
    summary["outcomes"] = out
    return summary


def compare_entries(summary: dict[str, dict[str, Any]], keys: Sequence[str], reference: str, models: Sequence[str], focus: str, *,
                    figure: str = "steps", margin_fraction: float, alpha: float, resamples: int, seed: int,
                    key: str = "paired_vs_oracle") -> None:
    """Add ``key`` (the comparison with the reference) to each learned entry of ``keys`` and ``paired_vs`` ({other
    model: ...}) to the ``focus`` model's, as one family (``stats.compare``: seed-level tests, Holm's correction, TOST
    within the margin).

    ``keys`` are one cost's runs (``<controller>[@<cost>]``), ``reference`` the oracle's among them; ``models``
    the architectures (keys whose name before ``@`` is one are learned and compared over their model seeds).
    """
    name = {k: k.partition("@")[0] for k in keys}
    learned = [k for k in keys if name[k] in models]
    if reference not in summary or not learned:
        return
    values = {k: np.array(summary[k]["outcomes"][figure], dtype=np.float64) for k in [reference, *learned]}
    focus_key = next((k for k in learned if name[k] == focus), None)
    result = stats.compare(values, reference, focus_key, margin_fraction=margin_fraction, alpha=alpha, resamples=resamples,
                           seed=seed, seeded=set(learned))
    for k in learned:
        c = result[k]["vs_reference"]
        summary[k][key] = {"mean_diff_steps": c.pop("mean_diff"), **c}
        for other, d in result[k].get("vs", {}).items():
            summary[k].setdefault("paired_vs", {})[name[other]] = {"mean_diff_steps": d.pop("mean_diff"), **d}


def latency(episodes: list[Episode]) -> dict[str, float]:
    """Median and p95 milliseconds per planning call (not a DVC output: see nodempc.tracking.timings).

    For episodes planned together a call plans the whole batch: the real-time figure per action is that
    of an episode alone (``benchmarks/latency.py``)."""
    ms = 1000 * np.concatenate([e.seconds_per_action for e in episodes])
    return {"ms_per_plan": float(np.median(ms)), "ms_per_plan_p95": float(np.percentile(ms, 95))}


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


def closed_loop_true(
    controller: Controller, starts: np.ndarray, steps: int, seeds: Sequence[int], dt: float = acrobot.DT
) -> tuple[np.ndarray, np.ndarray]:
    """Run ``controller`` on the exact batched dynamics for ``steps`` from (E, 4) starts, ignoring termination.

    The plant steps by ``dt``; the controller must plan at the same step (``make_controller(..., dt=)``).

    Returns (states (E, steps + 1, 4), actions (E, steps)): the states swing-ups visit, and beyond.
    Episode k samples with seed ``seeds[k]``, planned together.
    """
    controller.reset(list(seeds))
    states, actions = [np.asarray(starts, dtype=np.float64)], []
    for _ in range(steps):
        a = controller.act(states[-1])
        controller.observe(states[-1], a)
        states.append(acrobot.step(states[-1], a, dt))
        actions.append(a)
    return np.stack(states, 1), np.stack(actions, 1).astype(np.int64)
