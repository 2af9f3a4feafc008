"""Shared fixtures: a private MLflow store per test, the repo root, tiny params."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DVC_NO_ANALYTICS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


@pytest.fixture(autouse=True)
def mlflow_store(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> str:
    """Point MLflow at a temporary sqlite store so no test touches the project's mlflow.db."""
    uri = f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    return uri


def tiny_params(p: dict) -> dict:
    """Shrink default params to a pipeline that runs in well under a minute on 2 cores."""
    p["collect"].update(samples=2000, episode_length=50)
    p["train"]["common"].update(iterations=60, eval_every=30, batch_size=32)
    p["train"]["mlp"]["hidden"] = [32, 32]
    p["train"]["node"]["hidden"] = [32]
    p["train"]["gru"].update(hidden_size=16, head=[16], window=4)
    p["horizon"].update(steps=20, starts=8, swing_up_episodes=1, report_steps=[1, 10, 20])
    p["mpc"].update(episodes=2, max_steps=30)
    p["mpc"]["planner"].update(horizon=5, samples=30, iterations=2)
    return p
