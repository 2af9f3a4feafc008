"""The schema of params.yaml: strict, frozen pydantic models.

Every stage validates the whole file before it touches any output, so a typo anywhere fails
early with one line naming the key and what is allowed (``ParamsError``).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from nodempc.models.node import ADAPTIVE_METHODS, FIXED_STEP_METHODS
from nodempc.observation import KINDS as OBSERVATION_KINDS
from nodempc.observation import ObservationModel
from nodempc.plants.acrobot import DT, UPRIGHT_ENERGY
from nodempc.plants.settings import PlantSettings, SettingsError, merge

PosInt = Annotated[int, Field(gt=0)]
PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Fraction = Annotated[float, Field(gt=0, lt=1)]
Activation = Literal["relu", "elu", "tanh", "silu"]
Device = Literal["auto", "cpu", "cuda"]
ModelName = Literal["gru", "mlp", "node", "latent_ode", "mlp_stack"]
StartKind = Literal["reset", "energy_bounded", "box"]
OdeMethod = Literal[FIXED_STEP_METHODS + ADAPTIVE_METHODS]  # type: ignore[valid-type]
EvalSet = Literal["reset", "energy_bounded", "swing_up"]
PlantName = Literal["acrobot", "pendulum", "cartpole", "mountain_car"]  # nodempc.plants.PLANTS (tests/test_plant_pipeline.py)


def whole_steps(seconds: float, dt: float) -> bool:
    """Whether a span of ``seconds`` is a whole number (>= 1) of steps of ``dt`` (to 1e-9 of a step)."""
    n = seconds / dt
    return round(n) >= 1 and abs(n - round(n)) < 1e-9


def steps_in(seconds: float, dt: float) -> int:
    """The whole number of ``dt`` steps in ``seconds`` (see ``whole_steps``)."""
    if not whole_steps(seconds, dt):
        raise ValueError(f"{seconds:g} s is not a whole number of {dt:g} s steps")
    return round(seconds / dt)


def overlap(a: range, b: range) -> bool:
    """Whether two ranges of episode seeds share a seed."""
    return a.start < b.stop and b.start < a.stop


class ParamsError(ValueError):
    """params.yaml is missing, unreadable or invalid; the message is one line naming the key."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class CollectParams(_Strict):
    """Random-action transitions of Acrobot-v1."""

    samples: PosInt = 50_000
    episode_length: PosInt = 100  # [steps] transitions per trajectory
    start: Literal["reset", "energy_bounded", "box", "mixture"] = "mixture"
    mixture: dict[StartKind, Annotated[float, Field(ge=0, le=1)]] = {"reset": 0.5, "energy_bounded": 0.5}
    max_energy: float = 20.0  # [J] bound of energy_bounded starts; upright rest is 19.6 J
    timing: Literal["fixed", "irregular"] = "fixed"  # fixed: Acrobot-v1's 0.2 s; irregular: each transition its own step
    dt_range: list[PosFloat] = [0.05, 0.4]  # [s] irregular steps are uniform over [low, high]

    @model_validator(mode="after")
    def _mixture_sums_to_one(self) -> CollectParams:
        if len(self.dt_range) != 2 or not self.dt_range[0] < self.dt_range[1]:
            raise ValueError(f"collect.dt_range: must be [low, high] with 0 < low < high, got {self.dt_range}")
        if self.start == "mixture" and not math.isclose(sum(self.mixture.values()), 1.0, abs_tol=1e-9):
            raise ValueError(f"collect.mixture: fractions must sum to 1, got {sum(self.mixture.values()):g}")
        if self.samples < self.episode_length:
            raise ValueError("collect.samples: must be at least collect.episode_length")
        return self


class SplitParams(_Strict):
    """Train/test split by episode."""

    test_fraction: Fraction = 0.2


class CommonTrainParams(_Strict):
    """Training settings shared by every model, so that they are compared on equal terms."""

    seeds: PosInt = 5  # models trained per architecture, with seeds seed, seed+1, ...
    device: Device = "auto"
    workers: PosInt = 2  # seeds trained side by side in processes (CPU)
    iterations: PosInt = 10_000
    batch_size: PosInt = 256  # transitions per step (a GRU window of L steps counts L)
    optimizer: Literal["adam", "adamw", "rmsprop", "sgd"] = "adam"
    lr: PosFloat = 3e-3
    lr_schedule: Literal["constant", "cosine"] = "cosine"
    weight_decay: NonNegFloat = 0.0
    grad_clip: NonNegFloat = 1.0  # max gradient norm; 0 turns clipping off
    val_fraction: Fraction = 0.1  # of the training episodes, for picking the best checkpoint
    eval_every: PosInt = 500  # [iterations] validation and checkpoint interval
    log_every: PosInt = 10  # [iterations] training-loss points logged to MLflow
    rollout_steps: PosInt = 1  # K of the multi-step loss (1 = one-step loss)
    features: Literal["trig", "raw"] = "trig"
    target: Literal["delta", "next"] = "delta"
    action_input: Literal["onehot", "index"] = "onehot"
    wrap_outputs: bool = True


class _ModelParams(_Strict):
    """Per-model overrides of the shared optimiser (the report trained its GRU with SGD, the others with RMSprop)."""

    optimizer: Literal["adam", "adamw", "rmsprop", "sgd"] | None = None
    lr: PosFloat | None = None


class MLPParams(_ModelParams):
    hidden: list[PosInt] = [192, 192, 192]
    activation: Activation = "silu"


class NODEParams(_ModelParams):
    hidden: list[PosInt] = [128, 128]
    activation: Activation = "silu"
    method: OdeMethod = "rk4_classic"
    step_size: PosFloat | None = None  # [s] fixed-step solvers; None = one step per control period
    rtol: PosFloat = 1e-7
    atol: PosFloat = 1e-9
    mechanical_prior: bool = True
    action: Literal["zoh", "state"] = "zoh"
    wrap_end: bool = True  # target next: wrap the ODE's end state before comparing (false: the report's flaw)


class GRUParams(_ModelParams):
    hidden_size: PosInt = 128
    head: list[PosInt] = [128]
    activation: Activation = "silu"
    window: PosInt = 8  # [steps] length of the training windows


class LatentODEParams(_ModelParams):
    """The latent ODE of partial observation (nodempc.models.latent_ode): an ODE-RNN encoder, dz/dt = f(z, a), a decoder."""

    latent: PosInt = 32
    hidden: PosInt = 64  # the encoder's h
    field: list[PosInt] = [128, 128]  # both vector fields' hidden layers
    decoder: list[PosInt] = [128]
    activation: Activation = "silu"
    substeps: PosInt = 1  # RK4 sub-steps per 0.2 s step


class MLPStackParams(_ModelParams):
    """The MLP on a stack of the last observe.context.mlp_stack observations and actions (nodempc.models.belief.MLPStack)."""

    hidden: list[PosInt] = [256, 256]
    activation: Activation = "silu"


class TrainParams(_Strict):
    common: CommonTrainParams = CommonTrainParams()
    mlp: MLPParams = MLPParams()
    node: NODEParams = NODEParams()
    gru: GRUParams = GRUParams()  # under partial observation: the GRU over the observation history (hidden_size, head, activation)
    latent_ode: LatentODEParams = LatentODEParams()  # partial observation only
    mlp_stack: MLPStackParams = MLPStackParams()  # partial observation only


class ValueParams(_Strict):
    """Stage value: the learned steps-to-go V by fitted Q iteration (nodempc.models.value), for the ``value`` cost."""

    successors: Literal["data"] = "data"  # data: the training split's observed transitions (model-free; one V serves every controller)
    iterations: PosInt = 30_000
    batch_size: PosInt = 512
    lr: PosFloat = 1e-3
    target_every: PosInt = 250  # [iterations] between copies into the target network (one backup each)
    hidden: list[PosInt] = [128, 128]
    cap: Annotated[float, Field(gt=1, le=500)] = 500.0  # [steps] targets never exceed this
    eval_every: PosInt = 1000  # [iterations] held-out TD error (the test split)
    log_every: PosInt = 50


class HorizonParams(_Strict):
    """Open-loop prediction from held-out starts."""

    steps: PosInt = 100
    threshold: PosFloat = 0.5  # [rad] larger wrapped angle error that ends the valid horizon
    starts: PosInt = 100  # trajectories per random-start evaluation set
    sets: list[EvalSet] = ["reset", "energy_bounded", "swing_up"]
    swing_up_episodes: PosInt = 8  # true-dynamics MPC swing-ups from reset; 4 starts along each form the swing_up set
    report_steps: list[PosInt] = [1, 10, 25, 50, 100]
    # A rollout that leaves the valid state box has diverged: stop with an error naming the model, seed,
    # start and step ("error"), or only measure it as the metric left_box ("report": the report's
    # unwrapped models leave it by design).
    left_box: Literal["error", "report"] = "error"
    # Continuous time (stage horizon_dt): every model that can answer at each step dt [s] predicts over the
    # same span of ``seconds``; each must be a whole number of steps.
    dts: list[PosFloat] = [0.05, 0.1, 0.2, 0.4]  # [] switches stage horizon_dt off (it writes {})
    seconds: PosFloat = 20.0

    @model_validator(mode="after")
    def _steps_cover_report(self) -> HorizonParams:
        if not self.sets:
            raise ValueError("horizon.sets: must name at least one set")
        if len(set(self.dts)) != len(self.dts):
            raise ValueError(f"horizon.dts: each step once, got {self.dts}")
        for dt in self.dts:
            if not whole_steps(self.seconds, dt):
                raise ValueError(f"horizon.dts: horizon.seconds = {self.seconds:g} s is not a whole number of {dt:g} s steps")
        if max(self.report_steps) > self.steps:
            raise ValueError(f"horizon.report_steps: must be <= horizon.steps ({self.steps})")
        return self


class PlannerParams(_Strict):
    method: Literal["cem", "icem", "random_shooting"] = "cem"
    horizon: PosInt = 15  # [steps]
    samples: PosInt = 50  # action sequences per iteration (benchmarks/planner_grid.py chose it on the tuning episodes)
    iterations: PosInt = 3
    elite_fraction: Fraction = 0.1
    smoothing: Annotated[float, Field(ge=0, le=1)] = 0.5  # weight of the new elite frequencies
    prob_floor: Annotated[float, Field(ge=0, lt=1.0 / 3)] = 0.02
    warm_start: bool = True
    keep_best: bool = True
    stale_best: bool = False  # the report's bug: the best cost is never reset between steps
    population_decay: Annotated[float, Field(ge=1)] = 1.0  # icem: samples / decay^i draws at iteration i
    keep_elites: Annotated[float, Field(ge=0, le=1)] = 0.0  # icem: fraction of the elites kept into the next iteration and step
    stick: Annotated[float, Field(ge=0, lt=1)] = 0.0  # icem: probability that a draw repeats the previous step's action


CostKind = Literal["height", "energy", "hybrid", "tip_energy", "time", "report", "value", "shaping", "goal"]


class CostParams(_Strict):
    kind: CostKind = "hybrid"
    height_weight: NonNegFloat = 1.0
    energy_weight: NonNegFloat = 1.0


class MPCParams(_Strict):
    controllers: list[Literal["oracle", "oracle_report", "random", "estimator", "gru", "mlp", "node", "latent_ode", "mlp_stack"]] = [
        "oracle", "gru", "mlp", "node", "oracle_report", "random"
    ]
    episodes: PosInt = 20
    seed: int = 1000
    max_steps: Annotated[int, Field(gt=0, le=500)] = 500  # Acrobot-v1's own limit
    start: Literal["reset", "box"] = "reset"
    device: Device = "cpu"
    tuning_seed: int = 5000  # planner settings are tuned on episodes tuning_seed ... (benchmarks/latency.py)
    tuning_episodes: PosInt = 20
    threads: PosInt = 2  # torch intra-op threads while planning
    planner: PlannerParams = PlannerParams()
    cost: CostParams = CostParams()
    # Every learned controller and the oracle also plan with each of these costs (mpc.json keys <name>@<cost>).
    extra_costs: list[CostKind] = ["tip_energy", "value"]
    gif: bool = True
    # Control rates (stage rates): the oracle and every model that can answer at the step plan and act at each
    # dt [s] on Acrobot-v1 with its dt set; the planning horizon and the episode cap stay in seconds
    # (planner.horizon and max_steps count steps of 0.2 s), so each must be a whole number of steps.
    rates: list[PosFloat] = [0.2, 0.1]

    @model_validator(mode="after")
    def _non_empty(self) -> MPCParams:
        if not self.controllers:
            raise ValueError("mpc.controllers: must name at least one controller")
        evaluation = range(self.seed, self.seed + self.episodes)
        tuning = range(self.tuning_seed, self.tuning_seed + self.tuning_episodes)
        if overlap(evaluation, tuning):
            raise ValueError(f"mpc.tuning_seed: tuning episodes {tuning.start}..{tuning.stop - 1} overlap the evaluation "
                             f"episodes {evaluation.start}..{evaluation.stop - 1}")
        if self.cost.kind in self.extra_costs:
            raise ValueError(f"mpc.extra_costs: {self.cost.kind!r} is already mpc.cost.kind")
        if self.cost.kind == "value":
            raise ValueError("mpc.cost.kind: 'value' plans in stage mpc only (stages rates and tasks have no learned value); "
                             "list it in mpc.extra_costs")
        if len(set(self.rates)) != len(self.rates):
            raise ValueError(f"mpc.rates: each step once, got {self.rates}")
        for dt in self.rates:
            for what, seconds in (("mpc.planner.horizon", self.planner.horizon * DT), ("mpc.max_steps", self.max_steps * DT)):
                if not whole_steps(seconds, dt):
                    raise ValueError(f"mpc.rates: {what} = {seconds:g} s is not a whole number of {dt:g} s steps")
        return self


TaskName = Literal["swing_up", "tip_height", "reach", "stay_up", "low_effort", "rest"]
TIP_RANGE = 2.0  # [m] the tip's height lies in [-2, 2]: link lengths 1 + 1
RESET_TIP = -1.9  # [m] Gymnasium's reset states (angles within 0.1 rad of hanging) have the tip below this
RESET_ANGLE = 0.1  # [rad] Gymnasium's reset draws each angle uniformly within this of hanging
MAX_ENERGY_J = 1496.3  # [J] the most mechanical energy in the state box: upright, both velocities at their limits
UPRIGHT_ENERGY_J = float(UPRIGHT_ENERGY)  # [J] hanging still is its negative


class _TaskParams(_Strict):
    horizon: PosInt | None = None  # [steps] planning horizon; empty (null) = mpc.planner.horizon
    max_steps: Annotated[int, Field(gt=0, le=500)] = 500  # [steps] the episode's cap (Acrobot-v1's TimeLimit at most)


class SwingUpTask(_TaskParams):
    """The mpc stage's swing-up: mpc.cost, mpc.planner, mpc.start and mpc.max_steps, unless set here."""

    max_steps: Annotated[int, Field(gt=0, le=500)] | None = None  # empty = mpc.max_steps


class TipHeightTask(_TaskParams):
    """Get the tip above ``height`` [m]; the line does not end the episode."""

    height: float = 1.5
    height_weight: NonNegFloat = 1.0
    energy_weight: NonNegFloat = 1.0

    @model_validator(mode="after")
    def _reachable(self) -> TipHeightTask:
        if not self.height < TIP_RANGE:
            raise ValueError(f"tasks.tip_height.height: {self.height:g} m is unreachable: the tip's height lies strictly "
                             f"between -{TIP_RANGE:g} and {TIP_RANGE:g} m (two 1 m links)")
        if self.height <= RESET_TIP:
            raise ValueError(f"tasks.tip_height.height: {self.height:g} m is met at or next to Gymnasium's reset (the tip starts "
                             f"near -1.98 m): choose a height above {RESET_TIP:g} m")
        return self


class ReachTask(_TaskParams):
    """Bring the joint angles (th1, th2) within ``tolerance`` [rad] (each, wrapped) of ``target`` [rad]."""

    horizon: PosInt | None = 25  # [steps] tuning episodes: 15 (mpc.planner's) reaches 95% in 117 steps, 25 all in 66
    target: list[float] = [1.5708, 0.0]
    tolerance: PosFloat = 0.2
    distance_weight: NonNegFloat = 1.0
    energy_weight: NonNegFloat = 1.0

    @model_validator(mode="after")
    def _pair(self) -> ReachTask:
        if len(self.target) != 2 or not all(math.isfinite(x) for x in self.target):
            raise ValueError(f"tasks.reach.target: must be [th1, th2] in rad, got {self.target}")
        if self.tolerance >= math.pi:
            raise ValueError(f"tasks.reach.tolerance: {self.tolerance:g} rad >= pi is met by every configuration")
        wrapped = [abs(math.remainder(x, 2 * math.pi)) for x in self.target]
        if max(wrapped) - RESET_ANGLE <= self.tolerance:
            raise ValueError(f"tasks.reach.target: {self.target} lies within tasks.reach.tolerance ({self.tolerance:g} rad) of "
                             "Gymnasium's reset states: episodes would start at the goal")
        return self


class StayUpTask(_TaskParams):
    """Over a fixed episode of ``max_steps`` (no termination), keep the tip above the line as much of the time as possible."""

    max_steps: Annotated[int, Field(gt=0, le=500)] = 200
    success_fraction: Fraction = 0.4  # an episode succeeds when its fraction of time up reaches this
    height_weight: NonNegFloat = 1.0
    energy_weight: NonNegFloat = 1.0


class LowEffortTask(_TaskParams):
    """The swing-up with a torque penalty: ``effort_weight`` per step of |torque| = 1 N m, in units of one step's time cost."""

    effort_weight: PosFloat = 0.05


class RestTask(_TaskParams):
    """From starts of mechanical energy in ``start_energy`` [J], bring the energy within ``tolerance`` [J] of
    hanging at rest (-19.6 J), as fast as possible; the line does not end the episode."""

    tolerance: PosFloat = 2.0
    start_energy: list[float] = [0.0, 15.0]

    @model_validator(mode="after")
    def _energies(self) -> RestTask:
        lo_ok = len(self.start_energy) == 2 and self.start_energy[0] < self.start_energy[1]
        if not lo_ok:
            raise ValueError(f"tasks.rest.start_energy: must be [low, high] in J with low < high, got {self.start_energy}")
        if self.start_energy[0] < -UPRIGHT_ENERGY_J + self.tolerance:
            raise ValueError(f"tasks.rest.start_energy: {self.start_energy[0]:g} J already lies within tasks.rest.tolerance of rest "
                             f"({-UPRIGHT_ENERGY_J:g} J)")
        if self.start_energy[0] >= MAX_ENERGY_J / 2:
            raise ValueError(f"tasks.rest.start_energy: {self.start_energy[0]:g} J is out of reach of the state box's starts "
                             f"(at most {MAX_ENERGY_J:g} J, and rarely above half of it)")
        return self


class TasksParams(_Strict):
    """Stage tasks: the trained models (no retraining) and the oracle on other goals, on Acrobot-v1's episodes mpc.seed + i."""

    suite: list[TaskName] = ["swing_up", "tip_height", "reach", "stay_up", "low_effort", "rest"]  # [] switches stage tasks off ({})
    controllers: list[Literal["oracle", "random", "gru", "mlp", "node"]] = ["oracle", "gru", "mlp", "node", "random"]
    model_seeds: PosInt | None = None  # the first n seeds of each architecture (None: every trained seed, as stage mpc)
    episodes: PosInt = 20
    gif: bool = True  # a GIF per task of the NODE (the first learned controller) in figures
    swing_up: SwingUpTask = SwingUpTask()
    tip_height: TipHeightTask = TipHeightTask()
    reach: ReachTask = ReachTask()
    stay_up: StayUpTask = StayUpTask()
    low_effort: LowEffortTask = LowEffortTask()
    rest: RestTask = RestTask()

    @model_validator(mode="after")
    def _lists(self) -> TasksParams:
        if not self.suite:  # the stage is off
            return self
        for key in ("suite", "controllers"):
            values = getattr(self, key)
            if not values or len(set(values)) != len(values):
                raise ValueError(f"tasks.{key}: must name at least one, each once, got {values}")
        if "oracle" not in self.controllers:
            raise ValueError("tasks.controllers: must include oracle, the reference every learned controller is held to")
        return self


class StatsParams(_Strict):
    """How controllers and architectures are compared: ``nodempc.stats`` and docs/statistics.md."""

    alpha: Fraction = 0.05  # family-wise error rate of the verdicts: Holm over the comparisons one metrics file makes for one cost
    equivalence_margin: Fraction = 0.02  # "equivalent" by two one-sided tests within +/- this fraction of the reference's mean
    bootstrap: PosInt = 2000  # resamples of the hierarchical bootstrap (model seeds, then episodes within each)


class ContextParams(_Strict):
    """[steps] The history each observation-history model filters before a prediction or a plan (each key defaults on its own)."""

    gru: PosInt = 16
    latent_ode: PosInt = 16
    mlp_stack: PosInt = 4
    estimator: PosInt = 8  # the least-squares window of the reference


class ObserveParams(_Strict):
    """What every model and controller is shown of the plant (``nodempc.observation``; docs/hidden-state.md).

    The full state (``kind: state``, no noise, nothing dropped) is the pipeline as it always was. Anything else is
    partial observation: collect writes the observations beside the true state (kept for evaluation only), the models
    are observation-history models trained on the observations, and every controller is handed observations only.
    """

    kind: Literal[OBSERVATION_KINDS] = "state"  # type: ignore[valid-type]
    noise: list[NonNegFloat] = [0.0, 0.0, 0.0, 0.0]  # [rad, rad, rad/s, rad/s] Gaussian sensor noise, one std per state channel
    drop: Annotated[float, Field(ge=0, lt=1)] = 0.0  # probability that a step after the reset goes unobserved
    seed: Annotated[int, Field(ge=0)] = 7  # base seed of the draws: the same noise and gaps for every controller and model seed (paired)
    context: ContextParams = ContextParams()
    horizon: PosInt = 15  # [steps] predicted after each training history: at least mpc.planner.horizon
    batch_size: PosInt = 32  # training windows per step
    speed_scale: PosFloat = 40.0  # [m/s^2] the shaping cost's weight of tip speed against height (mpc.cost.kind: shaping)

    @model_validator(mode="after")
    def _four_stds(self) -> ObserveParams:
        if len(self.noise) != 4:
            raise ValueError(f"observe.noise: four stds (th1, th2, dth1, dth2), got {self.noise}")
        return self

    @property
    def partial(self) -> bool:
        """Whether the models see less than the exact full state."""
        return self.kind != "state" or self.drop > 0 or any(s > 0 for s in self.noise)

    def model(self) -> ObservationModel:
        return ObservationModel(self.kind, tuple(self.noise), self.drop, self.seed)  # type: ignore[arg-type]

    def context_of(self, name: str) -> int:
        return getattr(self.context, name)


class ReportParams(_Strict):
    title: str = "nodempc: learned-dynamics MPC on Acrobot-v1"


class PlantsParams(_Strict):
    """Another plant's settings: overrides of ``nodempc.plants.settings.DEFAULTS[<plant>]``, key by key (its
    ``PlantSettings``: data, training, planner, prediction). Acrobot's settings are the sections above: its entry stays empty."""

    acrobot: dict[str, Any] = {}
    pendulum: dict[str, Any] = {}
    cartpole: dict[str, Any] = {}
    mountain_car: dict[str, Any] = {}

    @model_validator(mode="after")
    def _check(self) -> PlantsParams:
        if self.acrobot:
            raise ValueError(f"plants.acrobot: Acrobot's settings are params.yaml's own sections (collect, train, horizon, mpc); "
                             f"leave it empty, got keys {sorted(self.acrobot)}")
        for name in ("pendulum", "cartpole", "mountain_car"):
            try:
                merge(name, getattr(self, name), f"plants.{name}")
            except SettingsError as err:
                raise ValueError(str(err)) from None
        return self


class Params(_Strict):
    seed: int = 0
    plant: PlantName = "acrobot"  # the plant every stage runs (nodempc.plants; another plant's settings: plants.<plant>)
    models: list[ModelName] = ["gru", "mlp", "node"]
    collect: CollectParams = CollectParams()
    split: SplitParams = SplitParams()
    train: TrainParams = TrainParams()
    value: ValueParams = ValueParams()
    horizon: HorizonParams = HorizonParams()
    mpc: MPCParams = MPCParams()
    tasks: TasksParams = TasksParams()
    stats: StatsParams = StatsParams()
    observe: ObserveParams = ObserveParams()
    report: ReportParams = ReportParams()
    plants: PlantsParams = PlantsParams()

    def plant_settings(self, name: str | None = None) -> PlantSettings:
        """Plant ``name``'s (default: ``plant``'s) settings: its defaults with ``plants.<name>`` (not for acrobot)."""
        name = name or self.plant
        return merge(name, getattr(self.plants, name), f"plants.{name}")

    @model_validator(mode="after")
    def _cross_checks(self) -> Params:
        if not self.models:
            raise ValueError("models: must name at least one model")
        if len(set(self.models)) != len(self.models):
            raise ValueError("models: names must be unique")
        _plant_checks(self)
        _observation_checks(self)
        checked = [("mpc.controllers", self.mpc.controllers)] + ([("tasks.controllers", self.tasks.controllers)] if self.tasks.suite else [])
        for key, controllers in checked:
            missing = [c for c in controllers if c not in ("oracle", "oracle_report", "random", "estimator") and c not in self.models]
            if missing:
                raise ValueError(f"{key}: {missing} are not trained; add them to models {list(self.models)}")
        evaluation = range(self.mpc.seed, self.mpc.seed + self.tasks.episodes)
        tuning = range(self.mpc.tuning_seed, self.mpc.tuning_seed + self.mpc.tuning_episodes)
        if overlap(evaluation, tuning):
            raise ValueError(f"tasks.episodes: episodes {evaluation.start}..{evaluation.stop - 1} overlap the tuning episodes "
                             f"{tuning.start}..{tuning.stop - 1} (mpc.tuning_seed)")
        if self.tasks.model_seeds is not None and self.tasks.model_seeds > self.train.common.seeds:
            raise ValueError(f"tasks.model_seeds: {self.tasks.model_seeds} is more than the {self.train.common.seeds} trained "
                             "(train.common.seeds)")
        return self


def _plant_checks(p: Params) -> None:
    """Another plant runs collect, split, train, horizon and mpc on its own settings (``plants.<plant>``) and goal; what
    only means something for Acrobot is an error naming its key, never silently dropped (presets/studies.yaml's entries
    pendulum, cartpole and mountain_car set it all)."""
    if p.plant == "acrobot":
        if "goal" in (p.mpc.cost.kind, *p.mpc.extra_costs):
            raise ValueError("mpc.cost.kind: 'goal' is another plant's own goal (planning/plant_goals.py); Acrobot's swing-up costs "
                             "are height, energy, hybrid, tip_energy, time, report, value")
        return
    why = f"plant {p.plant!r} is not Acrobot (presets/studies.yaml's entry {p.plant!r} sets every such key)"
    if p.observe.partial:
        raise ValueError(f"observe: partial observation runs on Acrobot only; {why}: leave observe at the full state (kind: state, "
                         "no noise, drop 0)")
    bad = [c for c in p.mpc.controllers if c not in ("oracle", *p.models)]
    if bad:
        raise ValueError(f"mpc.controllers: {bad} are Acrobot's (the report's planner, its three-torque random baseline); {why}: "
                         f"list oracle and the models {list(p.models)}")
    if "oracle" not in p.mpc.controllers:
        raise ValueError(f"mpc.controllers: every learned controller is compared with 'oracle' (the plant's own dynamics, paired); "
                         f"{why}: list it")
    if p.mpc.cost.kind != "goal":
        raise ValueError(f"mpc.cost.kind: {p.mpc.cost.kind!r} is an Acrobot swing-up cost; {why}: use 'goal', the plant's own "
                         "(planning/plant_goals.py)")
    for key, value, stage in (("mpc.extra_costs", p.mpc.extra_costs, "mpc"), ("mpc.rates", p.mpc.rates, "rates"),
                              ("horizon.dts", p.horizon.dts, "horizon_dt"), ("tasks.suite", p.tasks.suite, "tasks")):
        if value:
            raise ValueError(f"{key}: {list(value)} run on Acrobot only (stage {stage}); {why}: switch it off ({key}: [])")
    if p.mpc.start != "reset":
        raise ValueError(f"mpc.start: {p.mpc.start!r} is Acrobot's state box; {why}: episodes start from the environment's reset")
    if p.collect.timing != "fixed":
        raise ValueError(f"collect.timing: irregular steps are Acrobot's; {why}: use fixed")
    for key, device in (("train.common.device", p.train.common.device), ("mpc.device", p.mpc.device)):
        if device == "cuda":
            raise ValueError(f"{key}: another plant's models train and plan on the CPU; {why}: use cpu or auto")


def _observation_checks(p: Params) -> None:
    """What cannot run under ``observe`` is an error naming its key, never a silent fallback to the true state."""
    if not p.observe.partial:
        for key, names in (("models", p.models), ("mpc.controllers", p.mpc.controllers)):
            hidden = [n for n in names if n in ("latent_ode", "mlp_stack", "estimator")]
            if hidden:
                raise ValueError(f"{key}: {hidden} model an observation history: they run under partial observation "
                                 "(observe.kind: angles, observe.drop or observe.noise)")
        if p.mpc.cost.kind == "shaping" or "shaping" in p.mpc.extra_costs:
            raise ValueError("mpc.cost.kind: 'shaping' plans from predicted observations, under partial observation (observe)")
        return
    why = f"under partial observation (observe: {p.observe.model().name})"
    for name in p.models:
        if name == "node":
            raise ValueError(f"models: 'node' integrates the full state (its mechanical prior, train.node.mechanical_prior, needs the "
                             f"velocities); {why} use latent_ode")
        if name == "mlp":
            raise ValueError(f"models: 'mlp' reads the full state; {why} use mlp_stack, the MLP on a stack of observations")
    for name in p.mpc.controllers:
        if name in ("oracle", "oracle_report"):
            raise ValueError(f"mpc.controllers: {name!r} plans from the true state; {why} the reference is 'estimator' (the true "
                             "dynamics with a least-squares state estimate)")
    if p.mpc.cost.kind != "shaping":
        raise ValueError(f"mpc.cost.kind: {p.mpc.cost.kind!r} reads the full state; {why} use 'shaping' (tip height and speed "
                         "from predicted angles)")
    if p.mpc.extra_costs:
        raise ValueError(f"mpc.extra_costs: {list(p.mpc.extra_costs)} read the full state; {why} list none ([])")
    for key, value in (("mpc.rates", p.mpc.rates), ("horizon.dts", p.horizon.dts), ("tasks.suite", p.tasks.suite)):
        if value:
            stage = {"mpc.rates": "rates", "horizon.dts": "horizon_dt", "tasks.suite": "tasks"}[key]
            raise ValueError(f"{key}: stage {stage} plans or predicts from the full state at fixed steps; {why} switch it off ({key}: [])")
    if "swing_up" in p.horizon.sets:
        raise ValueError(f"horizon.sets: 'swing_up' starts come from the true dynamics' swing-ups; {why} use reset and energy_bounded")
    if p.collect.timing != "fixed":
        raise ValueError(f"collect.timing: the observation-history models step at Acrobot-v1's 0.2 s; {why} use fixed")
    if "estimator" not in p.mpc.controllers:
        raise ValueError(f"mpc.controllers: {why} every learned controller is compared with 'estimator', the paired reference; list it")
    if p.mpc.planner.horizon > p.observe.horizon:
        raise ValueError(f"mpc.planner.horizon: {p.mpc.planner.horizon} steps is past the {p.observe.horizon} the models are trained to "
                         f"predict (observe.horizon); {why} raise observe.horizon or shorten the plan")
    window = max(p.observe.context_of(n) for n in (*p.models, "estimator")) + p.observe.horizon
    if p.collect.episode_length < window:
        raise ValueError(f"collect.episode_length: {p.collect.episode_length} steps is shorter than a training window of {window} "
                         f"(the longest observe.context plus observe.horizon); {why} collect longer episodes")
    defaults = CommonTrainParams()
    for key, target in (("batch_size", "observe.batch_size"), ("features", "observations"), ("target", "observations"),
                        ("action_input", "one-hot actions"), ("wrap_outputs", "observations")):
        if getattr(p.train.common, key) != getattr(defaults, key):
            raise ValueError(f"train.common.{key}: a setting of the full-state models; {why} the observation-history models read "
                             f"{target}: leave it {getattr(defaults, key)!r}")
    if "gru" in p.models and p.train.gru.window != GRUParams().window:
        raise ValueError(f"train.gru.window: {why} the GRU's history is observe.context.gru; leave it {GRUParams().window}")
    costs = CostParams()
    for key in ("height_weight", "energy_weight"):
        if getattr(p.mpc.cost, key) != getattr(costs, key):
            raise ValueError(f"mpc.cost.{key}: the shaping cost weighs tip speed by observe.speed_scale; {why} leave it {getattr(costs, key)!r}")
    # The observation-history models train with Adam on a cosine schedule on the CPU (models/belief_training.py): a setting
    # they would ignore is refused rather than dropped.
    c = p.train.common
    for key, value, default in (("optimizer", c.optimizer, "adam"), ("lr_schedule", c.lr_schedule, "cosine"), ("weight_decay", c.weight_decay, 0.0),
                                ("rollout_steps", c.rollout_steps, 1)):
        if value != default:
            raise ValueError(f"train.common.{key}: the observation-history models train with Adam, a cosine schedule, no weight decay "
                             f"and their own multi-step loss (observe.horizon); {why} leave it {default!r}")
    for name in p.models:
        if getattr(p.train, name).optimizer is not None:
            raise ValueError(f"train.{name}.optimizer: {why} the observation-history models train with Adam; leave it empty")
    for key, device in (("train.common.device", c.device), ("mpc.device", p.mpc.device)):
        if device == "cuda":
            raise ValueError(f"{key}: the observation-history models train and plan on the CPU; {why} use cpu or auto")


def _format(err: ValidationError, source: str) -> str:
    first = err.errors()[0]
    key = ".".join(str(p) for p in first["loc"]) or "<root>"
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    elif first["type"] == "value_error":
        msg = msg.removeprefix("Value error, ")
        return f"{source}: {msg}"
    got = first.get("input")
    got_s = "" if isinstance(got, dict) or first["type"] == "extra_forbidden" else f" (got {got!r})"
    more = f" [+{len(err.errors()) - 1} more]" if len(err.errors()) > 1 else ""
    return f"{source}: {key}: {msg}{got_s}{more}"


def parse_params(raw: Any, source: str = "params.yaml") -> Params:
    """Validate a params mapping; raise ``ParamsError`` with one line naming the first bad key."""
    if not isinstance(raw, dict):
        raise ParamsError(f"{source}: expected a mapping of sections, got {type(raw).__name__}")
    try:
        return Params.model_validate(raw)
    except ValidationError as err:
        raise ParamsError(_format(err, source)) from None


class _Yaml12Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2's floats: ``1e-07`` is a number, as DVC (ruamel, YAML 1.2) reads it.

    ``dvc exp run -S train.node.atol=1e-9`` writes ``atol: 1e-09`` back; YAML 1.1 wants a dot in the mantissa and
    would hand the strict schema the string '1e-09'.
    """


_Yaml12Loader.yaml_implicit_resolvers = {
    k: [r for r in v if r[0] != "tag:yaml.org,2002:float"] for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Yaml12Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"),
    list("-+0123456789."),
)
# ints keep their own resolver, tried first for digits only: "3" stays an int, "3.0" and "1e-07" are floats
for _first in "-+0123456789":
    _Yaml12Loader.yaml_implicit_resolvers[_first].sort(key=lambda r: r[0] != "tag:yaml.org,2002:int")


def read_yaml(text: str) -> Any:
    """A YAML document as DVC reads params files (YAML 1.2 numbers); PyYAML's safe types otherwise."""
    return yaml.load(text, Loader=_Yaml12Loader)  # a SafeLoader subclass: no arbitrary objects


def load_params(path: str | Path = "params.yaml") -> Params:
    """Read and validate params.yaml."""
    path = Path(path)
    try:
        raw = read_yaml(path.read_text())
    except FileNotFoundError:
        raise ParamsError(f"{path}: file not found") from None
    except yaml.YAMLError as err:
        raise ParamsError(f"{path}: not valid YAML: {str(err).splitlines()[0]}") from None
    return parse_params(raw, str(path))


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}, for MLflow params."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


if __name__ == "__main__":  # `python -m nodempc.config params.yaml`: validate before `dvc repro` deletes outputs
    import sys

    try:
        load_params(sys.argv[1] if len(sys.argv) > 1 else "params.yaml")
    except ParamsError as err:
        raise SystemExit(f"error: {err}") from None
