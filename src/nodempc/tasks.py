"""Tasks: other goals for the same trained models, each a cost, a success test, a start distribution and an episode length.

A model of the dynamics serves any goal written as a cost over its predictions; a model-free policy is
trained for one reward. A ``Task`` is what the planner and the plant need to pursue one goal:

=============  ===========================================  ================================  =============================
task           success                                      start                             episode
=============  ===========================================  ================================  =============================
swing_up       the tip above the line (Gymnasium's end)     mpc.start                         ends at the line, mpc.max_steps
tip_height     the tip above ``height``                     Gymnasium's reset                 ends at the height
reach          both joint angles within ``tolerance``       Gymnasium's reset                 ends there
stay_up        time up >= ``success_fraction``              Gymnasium's reset                 fixed ``max_steps``, no end
low_effort     the line, as swing_up (and its effort)       mpc.start, as swing_up            ends at the line
rest           energy within ``tolerance`` of rest          uniform, energy in a range        ends at rest
=============  ===========================================  ================================  =============================

Every episode runs on Gymnasium's Acrobot-v1 (``control.run_episodes``). A task whose goal lies beyond the
line or must not stop there runs the same environment through it (``line_ends=False``): Acrobot-v1's
step is a function of the state, and stepping on after ``terminated`` keeps its equations
(tests/test_tasks.py checks it against ``acrobot.step``). The costs, like the swing-up costs, count one
unit of time per 0.2 s step and treat the goal as absorbing (a plan pays nothing once it is met),
except stay_up's, which pays for every step below the line over the whole horizon.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from nodempc import acrobot
from nodempc.config import Params, PlannerParams
from nodempc.control import Episode, Start, Until
from nodempc.planning.costs import CostFn, alive_mask, energy_gap, height_gap, make_cost
from nodempc.stats import mean_ci95, paired_difference, wilson_interval

TASKS = ("swing_up", "tip_height", "reach", "stay_up", "low_effort", "rest")
REST_ENERGY = -acrobot.UPRIGHT_ENERGY  # [J] hanging still: all potential, none kinetic
_ENERGY_SPAN = 2 * acrobot.UPRIGHT_ENERGY  # [J] from hanging still to upright rest


@dataclass(frozen=True)
class Task:
    """One goal: what the planner minimises, where episodes start and what ends and scores them.

    ``until`` ends an episode at the goal (None: only the line, when ``line_ends``, or the cap); ``trace``
    maps (T, 4) states to the task's figure over time (its ``trace_label``, goal line at ``trace_goal``).
    """

    name: str
    cost: CostFn
    horizon: int  # [steps] planning horizon
    max_steps: int  # [steps] the episode's cap
    start: Start
    until: Until | None
    line_ends: bool
    trace: Callable[[np.ndarray], np.ndarray]
    trace_label: str
    trace_goal: float
    success_fraction: float | None = None  # stay_up: the fraction of time up that makes an episode a success

    def planner(self, base: PlannerParams) -> PlannerParams:
        return base.model_copy(update={"horizon": self.horizon})

    def measure(self, episode: Episode) -> dict[str, float]:
        """The figures of merit of one episode: success, steps, effort and the task's own (see ``FIGURES``)."""
        out = {"steps": float(episode.steps), "effort": effort(episode.actions)}
        if self.name in ("swing_up", "low_effort"):
            out["success"] = float(episode.terminated)
        elif self.name == "stay_up":
            out["fraction_up"] = fraction_up(episode.states)
            out["success"] = float(out["fraction_up"] >= self.success_fraction)
        else:
            out["success"] = float(episode.reached)
        if self.name == "tip_height":
            out["max_tip_height"] = float(acrobot.tip_height(episode.states).max())
        elif self.name == "reach":
            out["min_distance"] = float(self.trace(episode.states).min())
        elif self.name == "rest":
            out["final_energy"] = float(acrobot.energy(episode.states[-1]))
        return out


# The per-episode figures each task reports beside success, steps and effort (their means go to tasks.json).
FIGURES = {"tip_height": "max_tip_height", "reach": "min_distance", "stay_up": "fraction_up", "rest": "final_energy"}


def effort(actions: np.ndarray) -> float:
    """Sum of |torque| [N m x steps]: the number of steps with torque -1 or +1."""
    return float(np.abs(np.asarray(acrobot.TORQUES)[np.asarray(actions, dtype=np.int64)]).sum())


def fraction_up(states: np.ndarray) -> float:
    """Share of the steps after the start whose state has the tip above the line."""
    return float(acrobot.is_terminal(np.asarray(states)[1:]).mean())


def angle_distance(states: Any, target: Sequence[float]) -> Any:
    """max(|wrap(th1 - t1)|, |wrap(th2 - t2)|) [rad] of (..., 4) states from the target (t1, t2)."""
    d1 = acrobot.wrap_angle(states[..., 0] - target[0])
    d2 = acrobot.wrap_angle(states[..., 1] - target[1])
    if isinstance(states, torch.Tensor):
        return torch.maximum(d1.abs(), d2.abs())
    return np.maximum(np.abs(d1), np.abs(d2))


def potential_at(target: Sequence[float]) -> float:
    """Mechanical energy [J] of the configuration (t1, t2) at rest: the least energy that reaches it."""
    return float(acrobot.energy(np.array([target[0], target[1], 0.0, 0.0])))


START_BATCHES = 1000  # rejection-sampling batches of 256 before an energy band counts as out of reach


def energetic_start(low: float, high: float) -> Callable[[int], np.ndarray]:
    """Starts uniform over the state box, rejection-sampled to mechanical energy in [low, high] J, seeded by the episode."""

    def start(seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        for _ in range(START_BATCHES):
            cand = rng.uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH, size=(256, 4))
            e = acrobot.energy(cand)
            ok = np.flatnonzero((e >= low) & (e <= high))
            if ok.size:
                return cand[ok[0]]
        raise ValueError(f"tasks.rest.start_energy: no state of the box with energy in [{low:g}, {high:g}] J in "
                         f"{256 * START_BATCHES:,} draws (episode seed {seed}); widen the band")

    return start


def _torque_paid(states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """(M, H) |torque| of each planned action while the plan has not reached the line before it."""
    alive = alive_mask(states)
    before = torch.cat([torch.ones_like(alive[:, :1]), alive[:, :-1]], 1)  # action t acts from state t - 1
    torque = torch.as_tensor(acrobot.TORQUES, dtype=states.dtype, device=states.device)[actions].abs()
    return before * torque


def build(name: str, params: Params) -> Task:
    """The task ``name`` with its settings from ``params.tasks`` (planner horizons default to mpc.planner's)."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of {TASKS}")
    mpc, t = params.mpc, getattr(params.tasks, name)
    horizon = t.horizon or mpc.planner.horizon
    tip = acrobot.tip_height
    tip_label = "tip height [m]"
    if name == "swing_up":
        cost = make_cost(mpc.cost.kind, mpc.cost.height_weight, mpc.cost.energy_weight)
        return Task(name, cost, horizon, t.max_steps or mpc.max_steps, mpc.start, None, True, tip, tip_label, 1.0)
    if name == "low_effort":
        base = make_cost(mpc.cost.kind, mpc.cost.height_weight, mpc.cost.energy_weight)
        w = t.effort_weight

        def low_effort_cost(s: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
            return base(s) + w * _torque_paid(s, actions).sum(1)

        return Task(name, low_effort_cost, horizon, t.max_steps, mpc.start, None, True, tip, tip_label, 1.0)  # swing_up's starts
    if name == "tip_height":
        h, hw, ew = t.height, t.height_weight, t.energy_weight

        def tip_height_cost(s: torch.Tensor, _actions: torch.Tensor | None = None) -> torch.Tensor:
            height = tip(s)
            alive = alive_mask(s, height > h)
            gap = (h - height).clamp(min=0) / (h + acrobot.LINK_LENGTH_1 + acrobot.LINK_LENGTH_2)
            return (alive * (1.0 + hw * gap + ew * energy_gap(s))).sum(1)

        return Task(name, tip_height_cost, horizon, t.max_steps, "reset", lambda x: tip(x) > h, False, tip, tip_label, h)
    if name == "reach":
        target, tol, dw, ew = list(t.target), t.tolerance, t.distance_weight, t.energy_weight
        e_target = potential_at(target)

        def reach_cost(s: torch.Tensor, _actions: torch.Tensor | None = None) -> torch.Tensor:
            dist = angle_distance(s, target)
            alive = alive_mask(s, dist <= tol)
            return (alive * (1.0 + dw * dist / math.pi + ew * (acrobot.energy(s) - e_target).abs() / _ENERGY_SPAN)).sum(1)

        def dist(x: np.ndarray) -> np.ndarray:
            return angle_distance(x, target)

        return Task(name, reach_cost, horizon, t.max_steps, "reset", lambda x: dist(x) <= tol, False, dist,
                    "distance to the target angles [rad]", tol)
    if name == "stay_up":
        hw, ew = t.height_weight, t.energy_weight

        def stay_up_cost(s: torch.Tensor, _actions: torch.Tensor | None = None) -> torch.Tensor:
            return ((~acrobot.is_terminal(s)).to(s.dtype) + hw * height_gap(s) + ew * energy_gap(s)).sum(1)

        return Task(name, stay_up_cost, horizon, t.max_steps, "reset", None, False, tip, tip_label, 1.0, t.success_fraction)
    # rest
    tol = t.tolerance

    def rest_cost(s: torch.Tensor, _actions: torch.Tensor | None = None) -> torch.Tensor:
        gap = (acrobot.energy(s) - REST_ENERGY).abs()
        return (alive_mask(s, gap <= tol) * (1.0 + gap / _ENERGY_SPAN)).sum(1)

    return Task(name, rest_cost, horizon, t.max_steps, energetic_start(*t.start_energy), lambda x: np.abs(acrobot.energy(x) - REST_ENERGY) <= tol,
                False, acrobot.energy, "mechanical energy [J]", REST_ENERGY + tol)


def _summary(task: Task, rows: Sequence[dict[str, float]]) -> dict[str, Any]:
    """Statistics of the measured episodes (``Task.measure`` of each)."""
    n = len(rows)
    succ = int(sum(r["success"] for r in rows))
    out: dict[str, Any] = {"episodes": n, "success_rate": succ / n, "success_rate_ci95": list(wilson_interval(succ, n))}
    for key in ("steps", "effort", *([FIGURES[task.name]] if task.name in FIGURES else [])):
        name = key if key == "fraction_up" else f"mean_{key}"  # stay_up's contract names its figure fraction_up
        mean, lo, hi = mean_ci95([r[key] for r in rows])
        out[name], out[f"{name}_ci95"] = mean, [lo, hi]
    out["median_steps"] = float(np.median([r["steps"] for r in rows]))
    out["mean_seconds"] = out["mean_steps"] * acrobot.DT
    return out


def merit(task: Task) -> str:
    """The per-episode figure a learned controller is compared with the oracle on: steps, or stay_up's fraction up."""
    return "fraction_up" if task.name == "stay_up" else "steps"


def summarize(task: Task, by_seed: Sequence[Sequence[Episode]], seeds: Sequence[int] | None = None,
              reference: Sequence[Episode] | None = None) -> dict[str, Any]:
    """The tasks.json entry of one controller on one task.

    Pooled over every (model seed, episode) pair: episodes, success rate with its Wilson interval, mean steps
    (to the goal, or the cap), effort and the task's own figure (``FIGURES``) with 95% intervals. With model
    ``seeds``: ``per_seed`` entries; with the oracle's episodes on the same seeds as ``reference``:
    ``paired_vs_oracle`` on the task's merit (stay_up: fraction up, else steps; see ``stats.paired_difference``).
    """
    measured = [[task.measure(e) for e in eps] for eps in by_seed]  # each episode once
    out = _summary(task, [r for rows in measured for r in rows])
    if seeds is not None:
        out["per_seed"] = [{"seed": int(s), **{k: v for k, v in _summary(task, rows).items() if k in ("episodes", "success_rate", "mean_steps",
                            "fraction_up")}} for s, rows in zip(seeds, measured, strict=True)]
    if reference is not None:
        if any([e.seed for e in reference] != [e.seed for e in eps] for eps in by_seed):
            raise ValueError("tasks.summarize: the reference ran other episode seeds; a paired comparison needs the same")
        key = merit(task)
        values = np.array([[r[key] for r in rows] for rows in measured])
        pair = paired_difference(values, np.array([task.measure(e)[key] for e in reference]))
        out["paired_vs_oracle"] = {"figure": key, "mean_diff": pair.pop("mean_diff_steps"), **pair}  # of steps or fraction up
    return out
