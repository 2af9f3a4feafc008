"""Each plant's data, training, planning and prediction settings beyond Acrobot: one place for their defaults.

Acrobot's settings are params.yaml's own sections (collect, train, horizon, mpc). Another plant's pipeline
(``plant: pendulum`` in params.yaml, or the cross-plant study) starts from ``DEFAULTS[plant]`` and applies the overrides
of params.yaml's ``plants.<plant>``; ``merge`` validates them and names a bad key. Nothing here reads torch.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from nodempc.plants import get_plant


@dataclass(frozen=True)
class PlantSettings:
    """One plant's settings (params.yaml's ``plants.<plant>`` overrides them key by key)."""

    episodes: int  # random-action episodes collected (training and held-out)
    episode_length: int  # [steps] at most (an episode ends at termination)
    reset_fraction: float  # of the episodes from env.reset's distribution; the others uniform over the coverage box
    cover: tuple[float, ...]  # (STATE_DIM,) half-widths of the coverage box, centred on ``centre`` (zero but MountainCar's valley)
    iterations: int
    planner: dict[str, Any]  # horizon, samples, iterations, elite_fraction, smoothing, prob_floor (discrete) or init_std, min_std, beta
    predict_steps: int  # [steps] of open-loop prediction from each start
    test_fraction: float = 0.2
    val_fraction: float = 0.1
    batch_size: int = 256
    lr: float = 3e-3
    window: int = 8  # the GRU's training window; it reads window - 1 observed steps before each plan and prediction
    predict_every: int = 10  # [steps] between prediction starts along each oracle episode
    predict_episodes: int = 20  # the oracle's episodes predicted along: seeds predict_seed + i (mpc's evaluation episodes)
    predict_seed: int = 1000
    threshold: float = 0.08  # of each position's range: the valid horizon's error bound
    arch: dict[str, dict[str, Any]] = field(default_factory=lambda: {
        "gru": {"hidden_size": 64, "head": [64]}, "mlp": {"hidden": [128, 128]}, "node": {"hidden": [128, 128]}})


_DISCRETE = {"samples": 50, "iterations": 3, "elite_fraction": 0.2, "smoothing": 0.7, "prob_floor": 0.02}
# Planner settings chosen with the oracle on tuning episodes 5000-5009, never the evaluation's (docs/plants.md).
DEFAULTS: dict[str, PlantSettings] = {
    "pendulum": PlantSettings(episodes=250, episode_length=40, reset_fraction=0.5, cover=(np.pi, 8.0), iterations=4000,
                              planner={"horizon": 30, "samples": 100, "iterations": 4, "elite_fraction": 0.1, "smoothing": 0.8,
                                       "init_std": 1.0, "min_std": 0.05, "beta": 0.0},
                              predict_steps=100),
    "cartpole": PlantSettings(episodes=1000, episode_length=50, reset_fraction=0.5, cover=(2.0, 1.5, 0.2, 1.5), iterations=4000,
                              planner={"horizon": 20, **_DISCRETE}, predict_steps=100),
    "mountain_car": PlantSettings(episodes=250, episode_length=100, reset_fraction=0.3, cover=(0.9, 0.07), iterations=4000,
                                  planner={"horizon": 40, **_DISCRETE}, predict_steps=100),
}
CENTRE = {"pendulum": 0.0, "cartpole": 0.0, "mountain_car": -0.3}  # the coverage box's first coordinate's centre (the valley)
MODELS = ("gru", "mlp", "node")


class SettingsError(ValueError):
    """A plant's settings that cannot run, naming the key."""


def check(name: str, s: PlantSettings, at: str) -> None:
    """Raise ``SettingsError`` naming the first key of ``s`` (at ``at``) that cannot run on plant ``name``."""
    plant = get_plant(name)
    for k in ("episodes", "episode_length", "iterations", "predict_steps", "batch_size", "window", "predict_every", "predict_episodes"):
        if not isinstance(getattr(s, k), int) or isinstance(getattr(s, k), bool) or getattr(s, k) < 1:
            raise SettingsError(f"{at}.{k}: must be a whole number >= 1, got {getattr(s, k)!r}")
    for k in ("reset_fraction", "test_fraction", "val_fraction"):
        v = getattr(s, k)
        if not isinstance(v, int | float) or not 0 <= v < 1 or (k != "reset_fraction" and v == 0):
            raise SettingsError(f"{at}.{k}: must lie in {'[0' if k == 'reset_fraction' else '(0'}, 1), got {v!r}")
    if len(s.cover) != plant.STATE_DIM or any(not isinstance(c, int | float) or c <= 0 for c in s.cover):
        raise SettingsError(f"{at}.cover: {plant.STATE_DIM} positive half-widths ({', '.join(plant.STATE_NAMES)}), got {list(s.cover)}")
    if not isinstance(s.predict_seed, int) or s.predict_seed < 0:
        raise SettingsError(f"{at}.predict_seed: must be a whole number >= 0, got {s.predict_seed!r}")
    if not 0 < s.threshold <= 1:
        raise SettingsError(f"{at}.threshold: must lie in (0, 1] (a fraction of each position's range), got {s.threshold!r}")
    if not s.lr > 0:
        raise SettingsError(f"{at}.lr: must be positive, got {s.lr!r}")
    need = {"horizon", "samples", "iterations", "elite_fraction", "smoothing"}
    need |= {"init_std", "min_std", "beta"} if plant.ACTION_KIND == "continuous" else {"prob_floor"}
    if set(s.planner) != need:
        raise SettingsError(f"{at}.planner: needs exactly {sorted(need)}, got {sorted(s.planner)}")
    for k in ("horizon", "samples", "iterations"):
        if not isinstance(s.planner[k], int) or s.planner[k] < 1:
            raise SettingsError(f"{at}.planner.{k}: must be a whole number >= 1, got {s.planner[k]!r}")
    if not 0 < s.planner["elite_fraction"] <= 1 or not 0 <= s.planner["smoothing"] <= 1:
        raise SettingsError(f"{at}.planner: elite_fraction must lie in (0, 1] and smoothing in [0, 1]")
    bad = sorted(set(s.arch) - set(MODELS))
    if bad:
        raise SettingsError(f"{at}.arch: unknown models {bad}; choose from {list(MODELS)}")
    if s.episode_length < s.window:
        raise SettingsError(f"{at}.episode_length: {s.episode_length} is shorter than the GRU's window {s.window}")


def merge(name: str, overrides: dict[str, Any] | None, at: str) -> PlantSettings:
    """``DEFAULTS[name]`` with ``overrides`` (``planner`` and ``arch`` merged key by key), checked; unknown keys are an
    error naming them."""
    if name not in DEFAULTS:
        raise SettingsError(f"{at}: {name!r} has no settings here; choose from {sorted(DEFAULTS)} (acrobot's are params.yaml's sections)")
    over = dict(overrides or {})
    known = {f.name for f in fields(PlantSettings)}
    bad = sorted(set(over) - known)
    if bad:
        raise SettingsError(f"{at}: unknown keys {bad}; known: {sorted(known)}")
    base = DEFAULTS[name]
    merged: dict[str, Any] = {}
    for k, v in over.items():
        if k in ("planner", "arch"):
            if not isinstance(v, dict):
                raise SettingsError(f"{at}.{k}: must be a mapping, got {v!r}")
            merged[k] = {**getattr(base, k), **v}
        else:
            merged[k] = tuple(v) if isinstance(v, list) else v
    s = replace(base, **merged)
    check(name, s, at)
    return s


def as_dict(s: PlantSettings) -> dict[str, Any]:
    """Plain data (lists, floats) of ``s``, for JSON and MLflow."""
    out = {}
    for f in fields(PlantSettings):
        v = getattr(s, f.name)
        out[f.name] = [float(c) for c in v] if f.name == "cover" else v
    return out
