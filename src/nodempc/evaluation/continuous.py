"""Continuous time: open-loop prediction at any step dt, against the plant at that step and the exact flow.

A model trained at Acrobot-v1's 0.2 s answers only there; a NODE integrates its field over any dt, and
a model with a dt input (trained on irregular samples) takes dt as an input. Every query spans the same
seconds, so valid horizons compare across steps in seconds.

Two references at each dt:

* ``plant``: Gymnasium's Acrobot-v1 with ``env.unwrapped.dt = dt``, one classic RK4 step of dt
  (``acrobot.step``): what a controller at that rate acts on, and the reference of the valid horizon;
* ``exact``: the exact flow over each step (RK4 sub-steps of 5 ms, ``acrobot.exact_step``): the
  physics. At 0.2 s the plant's step is ~3e-4 rad off it; the gap grows as dt^5 per step.

Two action signals per set: ``random``, one uniform action per step of dt (what control at that rate
sees), and ``held``, a 0.2 s signal held over 0.2 / dt steps (n/a where 0.2 s is not a whole number of
steps): at every dt the same input, a pure check of the integrator.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from nodempc.data import rollout_true
from nodempc.evaluation.horizon import angle_error, valid_horizon
from nodempc.models import TransitionModel
from nodempc.plants import acrobot

SIGNALS = ("random", "held")
CURVE_POINTS = 200  # error-against-time curves are kept at most this many points (every k-th step)


@dataclass
class Query:
    """One set at one step: the plant's states (N, T + 1, 4) from each start under actions (N, T), the exact
    flow from the same starts, and the C observed steps (at dt) before each start for a recurrent model."""

    set_name: str
    dt: float
    signal: str
    states: np.ndarray
    exact: np.ndarray
    actions: np.ndarray
    history_states: np.ndarray
    history_actions: np.ndarray


def held_factor(dt: float) -> int | None:
    """How many steps of dt a 0.2 s action spans, or None if not a whole number (or dt > 0.2 s)."""
    k = acrobot.DT / dt
    return round(k) if round(k) >= 1 and abs(k - round(k)) < 1e-9 else None


def signal_steps(seconds: float, history: int, dts: Sequence[float]) -> int:
    """0.2 s steps a held signal needs to cover ``seconds`` after ``history`` steps at any of ``dts``."""
    return int(np.ceil((seconds + history * max(dts)) / acrobot.DT - 1e-9)) + 1


def make_queries(
    set_name: str, pre_starts: np.ndarray, signal: np.ndarray, dt: float, seconds: float, history: int, seed: int
) -> list[Query]:
    """The ``random`` and (where it exists) ``held`` queries of one set at step ``dt``.

    Args:
        pre_starts: (N, 4) states; the plant runs ``history`` steps of dt from each before the start
            (under the signal the query uses), so a recurrent model reads a true history at dt.
        signal: (N, S) actions every 0.2 s (random ones, or a swing-up's), for the ``held`` query.
        seed: of the ``random`` actions; the same for every dt of a set only in distribution.
    """
    from nodempc.config import steps_in  # (config imports the models; this module is imported by stages)

    n, steps = len(pre_starts), steps_in(seconds, dt)
    rng = np.random.default_rng([seed, round(dt * 1e6)])
    signals = {"random": rng.integers(0, acrobot.N_ACTIONS, size=(n, history + steps))}
    k = held_factor(dt)
    if k is not None:
        held = np.repeat(signal, k, axis=1)
        if held.shape[1] < history + steps:
            raise ValueError(f"{set_name}: the 0.2 s signal covers {held.shape[1]} steps of {dt:g} s, not {history + steps}")
        signals["held"] = held[:, : history + steps]
    out = []
    for name, actions in signals.items():
        full = rollout_true(pre_starts, actions, dt=dt)  # (N, C + T + 1, 4)
        states, acts = full[:, history:], actions[:, history:]
        exact = rollout_true(states[:, 0], acts, dt=dt, exact=True)
        out.append(Query(set_name, dt, name, states, exact, acts, full[:, :history], actions[:, :history]))
    return out


@torch.inference_mode()
def predict_at(model: TransitionModel, query: Query) -> np.ndarray:
    """The model's open-loop prediction at the query's step: (N, T + 1, 4), the start first (as ``evaluation.predict``)."""
    from nodempc.planning.fused import fused_rollout  # planning imports config, which imports the models

    c = model.context
    if c > query.history_actions.shape[1]:
        raise ValueError(f"{query.set_name}: {query.history_actions.shape[1]} history steps, the model reads {c}")
    s0 = torch.as_tensor(query.states[:, 0], dtype=torch.float32)
    a = torch.as_tensor(query.actions)
    hs = torch.as_tensor(query.history_states[:, query.history_states.shape[1] - c :], dtype=torch.float32)
    ha = torch.as_tensor(query.history_actions[:, query.history_actions.shape[1] - c :])
    fused = fused_rollout(model, query.dt)  # the planning form where one exists: the same function, faster
    if fused is not None:
        hidden = fused.filter(hs, ha) if model.recurrent else None
        preds = fused(s0, a, hidden)
    else:
        preds = model.rollout(s0, a, model.filter(hs, ha, query.dt), query.dt)
    return np.concatenate([query.states[:, :1], preds.double().numpy()], 1)


def valid_horizons_exact(pred: np.ndarray, query: Query, threshold: float) -> np.ndarray:
    """(N,) valid horizons [s] of a prediction against the exact flow, one per start (the crossing interpolated in time)."""
    return valid_horizon(angle_error(pred, query.exact), threshold) * query.dt


def query_metrics(pred: np.ndarray, query: Query, threshold: float, report_seconds: Sequence[float]) -> dict[str, float]:
    """Medians over starts: valid horizon [s] against the exact flow (the physics, ``valid_horizon_s_exact``) and against
    the plant at the query's step (``valid_horizon_s``); angle error at ``report_seconds`` (those that are a whole number
    of steps). The crossing is interpolated in time (``horizon.valid_horizon``), so horizons at different dt compare."""
    if not np.isfinite(pred).all():
        raise FloatingPointError("rollout produced NaN or infinite states")
    err, err_exact = angle_error(pred, query.states), angle_error(pred, query.exact)
    out = {
        "valid_horizon_s": float(np.median(valid_horizon(err, threshold))) * query.dt,
        "valid_horizon_s_exact": float(np.median(valid_horizon(err_exact, threshold))) * query.dt,
    }
    for sec, k in _report_steps(report_seconds, query):
        out[f"angle_err_{sec:g}s"] = float(np.median(err[:, k]))
    out["state_rmse_1"] = float(np.sqrt(np.mean(_state_diff(pred[:, 1], query.states[:, 1]) ** 2)))
    return out


def plant_metrics(query: Query, threshold: float, report_seconds: Sequence[float]) -> dict[str, float]:
    """The plant at the query's step scored against the exact flow: ``valid_horizon_s_exact`` and the angle errors."""
    err = angle_error(query.states, query.exact)
    out = {"valid_horizon_s_exact": float(np.median(valid_horizon(err, threshold))) * query.dt}
    for sec, k in _report_steps(report_seconds, query):
        out[f"angle_err_{sec:g}s_exact"] = float(np.median(err[:, k]))
    return out


def _report_steps(report_seconds: Sequence[float], query: Query) -> list[tuple[float, int]]:
    """(seconds, step) of each report time that is a whole number of the query's steps within its span."""
    from nodempc.config import whole_steps

    return [(sec, round(sec / query.dt)) for sec in report_seconds
            if whole_steps(sec, query.dt) and round(sec / query.dt) < query.states.shape[1]]


def _state_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = a - b
    d[..., :2] = acrobot.wrap_angle(d[..., :2])
    return d


def error_curve(pred: np.ndarray, true: np.ndarray, dt: float) -> np.ndarray:
    """(2, P) time [s] and median angle error of (N, T + 1, 4) rollouts, thinned to at most ``CURVE_POINTS``."""
    err = np.median(angle_error(pred, true), 0)
    every = max(1, len(err) // CURVE_POINTS)
    idx = np.arange(0, len(err), every)
    return np.stack([idx * dt, err[idx]])


def signal_keys(metrics: Mapping[str, float], signal: str) -> dict[str, float]:
    """A signal's metrics under the names of horizon_dt.json: the ``random`` signal's as they are, others suffixed."""
    return dict(metrics) if signal == "random" else {f"{k}_{signal}": v for k, v in metrics.items()}
