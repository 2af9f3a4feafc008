"""Open-loop prediction of future observations from a history window, scored against the true angles.

From start steps of held-out episodes, a model filters the ``context`` observed steps up to the start (observed
through one condition's ``ObservationModel``), then predicts the observations under the executed actions. The error
at step k is the mean over both links of the wrapped angle error of the predicted cos/sin channels against the plant's
true angles (evaluation only: no model sees them); step 0 is the belief's reconstruction of the start. The valid
horizon is ``evaluation.horizon.valid_horizon`` of that error: where it first passes the threshold.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyarrow as pa
import torch

from nodempc.evaluation.horizon import EvalSet, valid_horizon
from nodempc.models.belief import BeliefModel
from nodempc.observation import ObservationModel, angles
from nodempc.plants import acrobot


def prediction_starts(episodes: Sequence[tuple[np.ndarray, np.ndarray]], context: int, steps: int, every: int) -> list[tuple[int, int]]:
    """(episode, start step) pairs: every ``every`` steps from ``context - 1`` on, with ``steps`` true actions after each."""
    return [(e, t) for e, (_, acts) in enumerate(episodes) for t in range(context - 1, len(acts) - steps + 1, every)]


def start_kinds(table: pa.Table) -> list[str]:
    """Each episode's start distribution (``collect``'s ``start`` column), in the episode order of ``trajectories``."""
    ep, start = table["episode"].to_numpy(), table["start"].to_numpy()
    return [str(start[np.flatnonzero(ep == e)[0]]) for e in np.unique(ep)]


def observed_test(episodes: Sequence[tuple[np.ndarray, np.ndarray]], observation: ObservationModel) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each episode's (T + 1, D) observations and (T + 1,) mask under ``observation``, drawn with the episode's index as its seed."""
    return [observation.observe(states, observation.rng(e)) for e, (states, _) in enumerate(episodes)]


@torch.no_grad()
def angle_errors(model: BeliefModel, episodes: Sequence[tuple[np.ndarray, np.ndarray]], observed: Sequence[tuple[np.ndarray, np.ndarray]],
                 starts: Sequence[tuple[int, int]], context: int, steps: int, chunk: int = 2048, links: str = "mean") -> np.ndarray:
    """(N, steps + 1) angle errors [rad] of ``model`` from each start: column 0 the reconstruction, k the k-th prediction.

    Every model reads the same ``context`` steps (the longest context among the compared models), cut to its own.
    ``links``: the ``mean`` wrapped error of the two links (the observe study's), or the ``max`` (the full-state horizon
    stage's ``evaluation.horizon.angle_error``, so that ``horizon.threshold`` means the same in the pipeline's stage)."""
    if links not in ("mean", "max"):
        raise ValueError(f"links: 'mean' or 'max', got {links!r}")
    c = min(context, model.context)
    out = []
    for i in range(0, len(starts), chunk):
        part = starts[i : i + chunk]
        obs = np.stack([observed[e][0][t - c + 1 : t + 1] for e, t in part])  # (n, c, D)
        mask = np.stack([observed[e][1][t - c + 1 : t + 1] for e, t in part])
        hist = np.stack([episodes[e][1][t - c + 1 : t] for e, t in part]).reshape(len(part), c - 1)
        future = np.stack([episodes[e][1][t : t + steps] for e, t in part])  # (n, steps)
        truth = np.stack([episodes[e][0][t : t + steps + 1, :2] for e, t in part])  # (n, steps + 1, 2) true angles
        belief = model.filter(torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(mask), torch.as_tensor(hist))
        pred = torch.cat([model.reconstruct(belief)[:, None], model.predict(belief, torch.as_tensor(future))], 1).double().numpy()
        diff = np.abs(acrobot.wrap_angle(angles(pred) - truth))  # (n, steps + 1, 2)
        out.append(np.nan_to_num(diff.mean(-1) if links == "mean" else diff.max(-1), nan=np.pi))
    return np.concatenate(out)


def horizon_summary(err: np.ndarray, threshold: float, dt: float, report_steps: Sequence[int]) -> dict[str, float]:
    """Medians over starts: the valid horizon [steps and s] and the angle error at ``report_steps`` (0: the reconstruction);
    ``censored``: the fraction of starts still valid at the last predicted step (their horizon is at least that long)."""
    vh = valid_horizon(err, threshold)
    out = {"valid_horizon_steps": float(np.median(vh)), "valid_horizon_s": float(np.median(vh) * dt),
           "censored": float(np.mean(vh >= err.shape[1] - 1))}
    for k in report_steps:
        if k < err.shape[1]:
            out[f"angle_error_step{k}"] = float(np.median(err[:, k]))
    return out


@torch.no_grad()
def belief_trace(model: BeliefModel, actions: np.ndarray, obs: np.ndarray, mask: np.ndarray) -> dict[str, np.ndarray]:
    """A model's belief along one observed episode, step by step as a controller holds it: (T, 2) reconstructed angles and
    (T, 2) velocities, the wrapped change from the reconstruction to the one-step prediction under the executed action, over dt.

    actions (T,), obs (T + 1, D) and mask (T + 1,) of the episode; step t reads the last ``model.context`` steps up to t."""
    c, th, th_next = model.context, [], []
    for t in range(len(actions)):
        lo = max(0, t - c + 1)
        belief = model.filter(torch.as_tensor(obs[None, lo : t + 1], dtype=torch.float32), torch.as_tensor(mask[None, lo : t + 1]),
                              torch.as_tensor(actions[None, lo:t]))
        th.append(angles(model.reconstruct(belief).double().numpy())[0])
        th_next.append(angles(model.predict(belief, torch.as_tensor(actions[None, t : t + 1])).double().numpy())[0, 0])
    th_a, next_a = np.array(th), np.array(th_next)
    return {"angles": th_a, "velocities": acrobot.wrap_angle(next_a - th_a) / model.dt}


def observed_set(eval_set: EvalSet, observation: ObservationModel, set_index: int) -> tuple[list[tuple[np.ndarray, np.ndarray]],
                                                                                            list[tuple[np.ndarray, np.ndarray]]]:
    """An evaluation set as ``angle_errors`` reads it: each start's whole true trajectory (history, then the horizon) and
    its observations, drawn per start (``observation.rng``, seeded by the set and the start) with no step forced observed:
    a history window begins mid-episode. The start is step ``history`` of each."""
    n = len(eval_set.states)
    episodes = [(np.concatenate([eval_set.history_states[j], eval_set.states[j]]), np.concatenate([eval_set.history_actions[j], eval_set.actions[j]]))
                for j in range(n)]
    observed = [observation.observe(states, observation.rng(1_000_000 * (set_index + 1) + j), first_observed=False)
                for j, (states, _) in enumerate(episodes)]
    return episodes, observed
