"""Sampling MPC: optimisers over action sequences, swing-up costs and the receding-horizon loop."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from nodempc.config import CostParams, PlannerParams, steps_in
from nodempc.models import TransitionModel
from nodempc.planning.costs import COSTS, CostFn, Value, make_cost
from nodempc.planning.mpc import EnsembleDynamics, ModelDynamics, MPCController, RandomController, TrueDynamics
from nodempc.planning.optimizers import CEM, ICEM, RandomShooting, make_optimizer
from nodempc.plants import acrobot

# The report's MPC (its Algorithm 1 as its code ran it): random shooting, 4 candidates x 5 iterations over
# 50 steps, L2 of (tip height - 1), no warm start, and a best cost never reset between steps.
REPORT_PLANNER = PlannerParams(
    method="random_shooting", horizon=50, samples=4, iterations=5, warm_start=False, keep_best=False, stale_best=True
)
REPORT_COST = CostParams(kind="report")


def controller_variants(
    controllers: Sequence[str], models: Sequence[str], cost: CostParams, extra_costs: Sequence[str]
) -> list[tuple[str, str, CostParams]]:
    """(key, controller, cost) of every run of the mpc stage, the oracle first in each group.

    Every controller plans with ``cost`` under its own name; every learned one and the oracle also
    plan with each of ``extra_costs``, under the key ``<controller>@<cost kind>``.
    """
    order = sorted(controllers, key=lambda c: c != "oracle")  # the paired reference runs first
    out = [(c, c, cost) for c in order]
    for kind in extra_costs:
        alt = cost.model_copy(update={"kind": kind})
        out += [(f"{c}@{kind}", c, alt) for c in order if c == "oracle" or c in models]
    return out


def paired_reference(key: str) -> str:
    """The run a controller's ``paired_vs_oracle`` compares with: the oracle under the same cost (key ``<name>[@<cost>]``)."""
    cost = key.partition("@")[2]
    return f"oracle@{cost}" if cost else "oracle"


def make_controller(
    kind: str,
    planner: PlannerParams,
    cost: CostParams | CostFn,
    model: TransitionModel | Sequence[TransitionModel] | None = None,
    seed: int = 0,
    device: torch.device | str = "cpu",
    fused: bool = True,
    share_prefixes: bool | None = None,
    dt: float | None = None,
    disagreement: float = 0.0,
    value: Value | None = None,
) -> MPCController | RandomController:
    """Build a controller: ``random``, ``oracle`` (true dynamics), ``oracle_report`` (true dynamics under the
    report's planner and cost, whatever ``planner`` and ``cost`` say) or a learned ``model``'s MPC.
    ``fused=False`` plans the reference way: the models' own steps (torch's oracle) on every sample's every step.
    ``share_prefixes`` (default: as ``fused``) predicts each distinct action prefix once (planning/fused.py);
    on the fused steps and the oracle that gives the dense rollout's numbers bit for bit.

    ``dt`` [s] (default: Acrobot-v1's 0.2 s) is the step the controller plans and acts at: the plant's
    step for the oracle, the prediction step for a model (refused where it cannot answer). The planning
    horizon stays in seconds (``planner.horizon`` counts 0.2 s steps) and the cost counts time in seconds.

    ``cost`` is the swing-up cost's params or a cost function itself (a task's, nodempc.planning.tasks, at Acrobot-v1's step).

    ``model`` may be a sequence of memoryless models: an ensemble (``EnsembleDynamics``), whose plans are scored by
    the members' mean cost plus ``disagreement`` times their spread."""
    if kind == "random":
        return RandomController(seed)
    if kind == "oracle_report":
        planner, cost, kind = REPORT_PLANNER, REPORT_COST, "oracle"
    step = acrobot.DT if dt is None else float(dt)
    if kind == "oracle":
        dynamics = TrueDynamics(device, fused=fused, dt=step)
    elif isinstance(model, Sequence):
        dynamics = EnsembleDynamics([m.to(device) for m in model], fused=fused, dt=dt, disagreement=disagreement)
    elif model is not None:
        dynamics = ModelDynamics(model.to(device), fused=fused, dt=dt)
    else:
        raise ValueError(f"controller {kind!r} needs a trained model")
    opt = make_optimizer(planner)
    context = model.context if isinstance(model, TransitionModel) else 0
    if callable(cost) and step != acrobot.DT:
        raise ValueError(f"a cost function counts Acrobot-v1's {acrobot.DT} s steps; at dt = {step:g} s pass its CostParams")
    cost_fn = cost if callable(cost) else make_cost(cost.kind, cost.height_weight, cost.energy_weight, step, value)
    return MPCController(
        dynamics, cost_fn, opt, steps_in(planner.horizon * acrobot.DT, step),
        warm_start=planner.warm_start, keep_best=planner.keep_best, context=context, stale_best=planner.stale_best, seed=seed, device=device,
        share_prefixes=fused if share_prefixes is None else share_prefixes,
    )


__all__ = [
    "CEM", "COSTS", "ICEM", "REPORT_COST", "REPORT_PLANNER", "EnsembleDynamics", "MPCController", "ModelDynamics", "RandomController",
    "RandomShooting",
    "TrueDynamics", "controller_variants", "make_controller", "make_cost", "make_optimizer", "paired_reference",
]
