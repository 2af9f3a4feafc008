"""What every task is: a cost, a success test, a start distribution, an episode length, its figures and its wording.

A ``Task`` subclass is the one place a goal is defined: its params section (a class in ``nodempc.config``,
where params.yaml's whole schema lives, so that every stage validates the file before it reads a task),
its cost over predicted states and planned actions, where episodes start and what ends them, the
per-episode figures it reports and the words the report uses for it. ``register`` adds it to ``TASKS``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import torch

from nodempc.config import MPCParams, PlannerParams
from nodempc.planning.costs import CostFn, alive_mask
from nodempc.planning.episodes import Episode, Start, Until
from nodempc.plants import acrobot

TIP_LABEL = "tip height [m]"


class Task:
    """One goal, built from its params section (``settings``, e.g. ``params.tasks.reach``) and ``params.mpc``.

    Class attributes (set by each subclass):
        name: its key in ``TASKS``, in ``tasks.suite`` and in ``metrics/tasks.json``.
        params: its params class (``config.<Name>Task``), the section ``tasks.<name>``.
        line_ends: whether Acrobot-v1's termination (the tip above the line) ends an episode; a task whose goal
            lies beyond the line or must not stop there runs the environment through it.
        figure: the key of the task's own per-episode figure beside success, steps and effort (None: none);
            its mean goes to tasks.json as ``mean_<figure>`` (``fraction_up`` keeps its name).
        merit: the per-episode figure a controller is compared with the oracle on, episode by episode
            (``paired_vs_oracle``): ``steps`` (fewer is better) or ``fraction_up`` (more is better:
            ``merit_higher_is_better``).
        score: the summary figure whose ratio to the oracle's is the report's verdict: ``success_rate`` or
            ``fraction_up``; tasks scored on ``fraction_up`` run fixed-length episodes (no steps ratio).
        trace_label: the y label of the task's figure over time (``trace``).

    Instance attributes: ``cost`` (states (M, H, 4), actions (M, H) -> (M,)), ``horizon`` [steps] of the planner,
    ``max_steps`` [steps] of an episode, ``start`` (see ``episodes.Start``), ``until`` (the goal test that ends
    an episode, None: only the line or the cap) and ``trace_goal`` (the goal's line in the trace figure).
    """

    name: ClassVar[str]
    params: ClassVar[type]
    line_ends: ClassVar[bool] = False
    figure: ClassVar[str | None] = None
    merit: ClassVar[str] = "steps"
    merit_higher_is_better: ClassVar[bool] = False
    score: ClassVar[str] = "success_rate"
    trace_label: ClassVar[str] = TIP_LABEL

    def __init__(self, settings: Any, mpc: MPCParams) -> None:
        self.settings = settings
        self.horizon: int = settings.horizon or mpc.planner.horizon
        self.max_steps: int = settings.max_steps
        self.start: Start = "reset"
        self.until: Until | None = None
        self.trace_goal: float = 1.0
        self.cost: CostFn = self.make_cost(mpc)

    def make_cost(self, mpc: MPCParams) -> CostFn:
        raise NotImplementedError

    @classmethod
    def fixed_length(cls) -> bool:
        """Whether every episode runs its whole cap: the task is scored on fraction up, with no steps to compare."""
        return cls.score == "fraction_up"

    def planner(self, base: PlannerParams) -> PlannerParams:
        return base.model_copy(update={"horizon": self.horizon})

    def trace(self, states: np.ndarray) -> np.ndarray:
        """(T, 4) states -> (T,) the task's figure over time (default: the tip's height)."""
        return acrobot.tip_height(states)

    def success(self, episode: Episode) -> float:
        """1.0 where the episode met the goal (default: it ended at ``until``)."""
        return float(episode.reached)

    def own_figure(self, episode: Episode) -> float:
        """The value of ``figure`` for one episode (tasks that set ``figure`` define it)."""
        raise NotImplementedError

    def measure(self, episode: Episode) -> dict[str, float]:
        """The figures of one episode: success, steps, effort and the task's own ``figure``."""
        out = {"steps": float(episode.steps), "effort": effort(episode.actions)}
        if self.figure is not None:
            out[self.figure] = self.own_figure(episode)
        out["success"] = self.success(episode)
        return out

    # The report's words for the task, from params.yaml as a dict (``t``: its section tasks.<name>, ``mpc``: params mpc).
    @classmethod
    def describe(cls, t: Mapping[str, Any], mpc: Mapping[str, Any]) -> tuple[str, str, str, str]:
        """(success test, start, episode, cost) in words, for the report's table of task definitions."""
        raise NotImplementedError

    @classmethod
    def figure_text(cls, d: Mapping[str, Any]) -> str:
        """The task's own figure in a tasks.json entry ``d``, in words ('' for none)."""
        return ""


TASKS: dict[str, type[Task]] = {}


def register(cls: type[Task]) -> type[Task]:
    """Add a task class to ``TASKS`` under its ``name``."""
    if cls.name in TASKS:
        raise ValueError(f"task {cls.name!r} is registered twice")
    TASKS[cls.name] = cls
    return cls


def task_class(name: str) -> type[Task]:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of {tuple(TASKS)}")
    return TASKS[name]


def build(name: str, params: Any) -> Task:
    """The task ``name`` with its settings from ``params.tasks`` (planner horizons default to mpc.planner's)."""
    return task_class(name)(getattr(params.tasks, name), params.mpc)


def effort(actions: np.ndarray) -> float:
    """Sum of |torque| [N m x steps]: the number of steps with torque -1 or +1."""
    return float(np.abs(np.asarray(acrobot.TORQUES)[np.asarray(actions, dtype=np.int64)]).sum())


def fraction_up(states: np.ndarray) -> float:
    """Share of the steps after the start whose state has the tip above the line."""
    return float(acrobot.is_terminal(np.asarray(states)[1:]).mean())


def torque_paid(states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """(M, H) |torque| of each planned action while the plan has not reached the line before it."""
    alive = alive_mask(states)
    before = torch.cat([torch.ones_like(alive[:, :1]), alive[:, :-1]], 1)  # action t acts from state t - 1
    torque = torch.as_tensor(acrobot.TORQUES, dtype=states.dtype, device=states.device)[actions].abs()
    return before * torque
