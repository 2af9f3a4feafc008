"""Open-loop prediction over a horizon: evaluation sets, rollouts and horizon metrics."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from nodempc import stats
from nodempc.data import rollout_true, sample_starts
from nodempc.models import TransitionModel
from nodempc.models.training import DivergenceError
from nodempc.plants import acrobot


@dataclass
class EvalSet:
    """Held-out true trajectories: states (N, T + 1, 4) under actions (N, T), after a true history.

    ``history_states`` (N, C, 4) and ``history_actions`` (N, C) are the C observed steps before each start,
    which a recurrent model reads before it predicts, as it does before each plan in control.
    """

    name: str
    states: np.ndarray
    actions: np.ndarray
    history_states: np.ndarray | None = None  # None: no history
    history_actions: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.states)
        if self.history_states is None:
            self.history_states = np.zeros((n, 0, acrobot.STATE_DIM))
        if self.history_actions is None:
            self.history_actions = np.zeros((n, 0), dtype=np.int64)


def _split_history(name: str, states: np.ndarray, actions: np.ndarray, history: int) -> EvalSet:
    """(N, C + T + 1, 4) states and (N, C + T) actions -> an EvalSet whose starts follow C true steps."""
    return EvalSet(name, states[:, history:], actions[:, history:], states[:, :history], actions[:, :history])


def random_action_set(name: str, kind: str, n: int, steps: int, seed: int, max_energy: float, history: int = 0) -> EvalSet:
    """``n`` fresh random-action trajectories from the start distribution ``kind``: ``history`` steps, then ``steps``."""
    rng = np.random.default_rng(seed)
    starts = sample_starts(kind, n, rng, max_energy)
    actions = rng.integers(0, acrobot.N_ACTIONS, size=(n, history + steps))
    return _split_history(name, rollout_true(starts, actions), actions, history)


def windows_of(
    name: str, trajectories: Sequence[tuple[np.ndarray, np.ndarray]], steps: int, offsets: Sequence[int], history: int = 0
) -> EvalSet:
    """Windows of ``steps`` of (states (T + 1, 4), actions (T,)) trajectories, starting ``history`` steps after each offset."""
    states, actions = [], []
    for s, a in trajectories:
        for t0 in (o for o in offsets if o + history + steps <= len(a)):
            states.append(s[t0 : t0 + history + steps + 1])
            actions.append(a[t0 : t0 + history + steps])
    if not states:
        raise ValueError(f"{name}: trajectories shorter than the history and horizon of {history} + {steps} steps")
    return _split_history(name, np.stack(states), np.stack(actions), history)


@torch.inference_mode()
def predict(model: TransitionModel, eval_set: EvalSet, device: torch.device | str = "cpu") -> np.ndarray:
    """Roll the model out open loop from each start, as it predicts in control: -> (N, T + 1, 4), the true start first.

    A recurrent model first reads the last ``model.context`` steps of the true history (as the MPC does
    before each plan); the set must hold at least that many.
    """
    c = model.context
    if c > eval_set.history_actions.shape[1]:
        raise ValueError(f"{eval_set.name}: {eval_set.history_actions.shape[1]} history steps, the model reads {c}")
    s0 = torch.as_tensor(eval_set.states[:, 0], dtype=torch.float32, device=device)
    a = torch.as_tensor(eval_set.actions, device=device)
    hist_s = torch.as_tensor(eval_set.history_states[:, eval_set.history_states.shape[1] - c :], dtype=torch.float32, device=device)
    hist_a = torch.as_tensor(eval_set.history_actions[:, eval_set.history_actions.shape[1] - c :], device=device)
    hidden = model.filter(hist_s, hist_a)
    preds = model.rollout(s0, a, hidden).double().cpu().numpy()
    return np.concatenate([eval_set.states[:, :1], preds], 1)


def angle_error(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """The larger wrapped angle error [rad] of (..., 4) states -> (...)."""
    diff = np.abs(acrobot.wrap_angle(pred[..., :2] - true[..., :2]))
    return diff.max(-1)


def valid_horizon(err: np.ndarray, threshold: float) -> np.ndarray:
    """When the error first passes ``threshold``, in steps, interpolated in time: (N, T + 1) -> (N,) floats.

    The crossing lies between the last step at or below the threshold (k - 1) and the first above it (k); it is
    placed where the straight line between their errors meets the threshold, k - 1 + (threshold - e[k-1]) /
    (e[k] - e[k-1]), in (k - 1, k]. A start that never passes scores T. (Counting the first failing step k instead
    biases every horizon by up to one step, 0.4 s at dt 0.4 s, so horizons at different steps would not compare.)
    """
    over = err[:, 1:] > threshold
    horizon = over.shape[1]
    k = over.argmax(1) + 1  # the first step above (1-based; 1 where none is, masked below)
    rows = np.arange(len(err))
    before, after = err[rows, k - 1], err[rows, k]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.clip((threshold - before) / (after - before), 0.0, 1.0)
    return np.where(over.any(1), k - 1 + np.nan_to_num(frac, nan=1.0), float(horizon))


def _outside(pred: np.ndarray) -> np.ndarray:
    """Which (N, T + 1, 4) rollout states lie outside the valid state box: (N, T + 1)."""
    return np.any(np.abs(pred) > acrobot.STATE_HIGH + 1e-6, axis=-1)


def first_exit(pred: np.ndarray) -> tuple[int, int] | None:
    """(start index, step) of the first rollout state outside the valid state box, or None: (N, T + 1, 4)."""
    outside = _outside(pred)
    if not outside.any():
        return None
    steps = np.where(outside.any(1), outside.argmax(1), outside.shape[1])
    start = int(steps.argmin())
    return start, int(steps[start])


def check_in_box(pred: np.ndarray, label: str) -> None:
    """Raise DivergenceError naming ``label``, the start and the step if a rollout left the state box."""
    exit_ = first_exit(pred)
    if exit_ is not None:
        raise DivergenceError(f"{label}: the rollout from start {exit_[0]} left the valid state box at step {exit_[1]}; "
                              "set horizon.left_box: report to measure it instead")


def horizon_metrics(pred: np.ndarray, true: np.ndarray, threshold: float, report_steps: Sequence[int]) -> dict[str, float]:
    """Medians over starts of the angle error at ``report_steps``, and the valid horizon."""
    if not np.isfinite(pred).all():
        raise FloatingPointError("rollout produced NaN or infinite states")
    err = angle_error(pred, true)  # (N, T + 1)
    out = {f"angle_err_{k}": float(np.median(err[:, k])) for k in report_steps}
    out["valid_horizon"] = float(np.median(valid_horizon(err, threshold)))
    # Wrapped and clipped models never leave the state box; unwrapped ones (the report's) may.
    out["left_box"] = float(np.mean(_outside(pred).any(1)))  # fraction of starts
    diff = pred[:, 1] - true[:, 1]
    diff[:, :2] = acrobot.wrap_angle(diff[:, :2])
    out["state_rmse_1"] = float(np.sqrt(np.mean(diff**2)))
    return out


def error_curve(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Median over starts of the angle error at each step: (T + 1,)."""
    return np.median(angle_error(pred, true), 0)


def perturbed_truth(eval_set: EvalSet, scale: float, seed: int) -> np.ndarray:
    """The exact dynamics from starts perturbed by N(0, scale^2): the chaos floor of the horizon."""
    rng = np.random.default_rng(seed)
    s0 = eval_set.states[:, 0] + scale * rng.standard_normal(eval_set.states[:, 0].shape)
    return rollout_true(acrobot.wrap_and_clip(s0), eval_set.actions)


def aggregate_seeds(per_seed: Sequence[dict[str, float]]) -> dict[str, Any]:
    """Mean over seeds of each metric, with its standard deviation as ``<metric>_std``, the number of ``seeds`` and
    ``per_seed`` ({metric: [one value per model seed]}: what a seed-level comparison needs)."""
    out: dict[str, Any] = {}
    for key in per_seed[0]:
        vals = np.array([m[key] for m in per_seed])
        out[key] = float(vals.mean())
        out[f"{key}_std"] = float(vals.std(ddof=1)) if len(vals) > 1 else 0.0
    out["seeds"] = len(per_seed)
    out["per_seed"] = {key: [float(m[key]) for m in per_seed] for key in per_seed[0]}
    return out


def compare_models(horizons: Mapping[str, Mapping[str, np.ndarray]], focus: str, *, margin_fraction: float, alpha: float,
                   resamples: int, seed: int) -> dict[str, dict[str, dict[str, Any]]]:
    """The focus model's valid horizon against each other model's, in every group (a set, or a set at a step), one family.

    Args:
        horizons: group -> model -> (S, N) valid horizons of S model seeds from the same N starts.

    Returns:
        group -> other model -> ``stats.between`` (a seed's value: its median over starts, as the metrics report; Welch
        over seeds, the bootstrap over seeds then starts, TOST within ``margin_fraction`` of the other model's horizon),
        decided with Holm's correction over every group (``stats.decide``).
    """
    out: dict[str, dict[str, dict[str, Any]]] = {}
    family = []
    for i, (group, by_model) in enumerate(horizons.items()):
        if focus not in by_model:
            continue
        for j, (other, values) in enumerate((m, v) for m, v in by_model.items() if m != focus):
            margin = margin_fraction * abs(float(np.median(values, 1).mean()))
            c = stats.between(by_model[focus], values, margin, resamples, [seed, i, j], higher_is_better=True, reduce="median")
            out.setdefault(group, {})[other] = c
            family.append(c)
    stats.decide(family, alpha)
    return out
