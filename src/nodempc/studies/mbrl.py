"""The model-based RL loop: what an agent on Acrobot-v1 has, rounds of train, act, add the data, evaluate.

Each loop seed draws its own data. Start from ``initial_transitions`` random-action transitions in episodes from
Gymnasium's reset (the agent ends each after ``initial_episode_length`` steps), whose reset seeds, like every
collection episode's, come from the loop seed (``collect_seeds``: disjoint from the evaluation and tuning episodes).
Each round:

1. train the model through the pipeline's own fitting code (``models.fit.fit_seeds``, with ``train.common``'s codec and
   optimiser params and the model's architecture), on every transition so far, warm-started from the last round's
   weights (the codec's normalisation statistics are refitted to the data). The validation episodes that pick the
   best checkpoint are assigned once, as each episode arrives (``val_fraction``), and kept across rounds;
2. evaluate it: MPC on ``eval_episodes`` Acrobot-v1 episodes from ``eval_seed`` (the mpc stage's evaluation episodes,
   as ``benchmarks/dqn.py``; ``benchmarks/loop_tuning.py`` sets the tuning ones), which never collect data;
3. run ``episodes_per_round`` MPC episodes with epsilon-random exploration, each ended at ``collect_max_steps``,
   and add every transition. Evaluation steps are not training transitions and are not counted.

What the loop knows (``knows``): ``shaping`` (the default) plans with ``planning.knowledge.shaping_cost``, the
tip's height and speed from the predicted angles, no masses or g; ``physics`` with ``mpc.cost`` (``hybrid``: the
mechanical energy with the plant's true masses and inertias), a labelled variant (key ``<controller>-physics``);
``reward`` with the steps to the line plus a value the loop learns from its own transitions each round (fitted Q
iteration, ``nodempc.models.value``, warm-started round to round; key ``<controller>-reward``). All use the env's
termination test on the predicted angles; none sees simulator-set starts.

Ensembles (``--members K``): K members of one architecture, each trained on its own bootstrap resample of the
windows (its own initialisation and batches), warm-started member by member; planned with trajectory sampling over
the members (``EnsembleDynamics``: a plan's cost is the members' mean cost, plus ``--disagreement`` times their
spread). Their key is ``<model>_x<K>``.

    python -m nodempc.studies.mbrl                     # NODE, MLP, GRU, seeds 0-2, 8 rounds, shaping, two loops at a time
    python -m nodempc.studies.mbrl --knows physics     # the same with the physics cost
    python -m nodempc.studies.mbrl --knows reward --models node   # the NODE knowing only the reward (its own learned value)
    python -m nodempc.studies.mbrl --models node mlp --members 5 --rounds 3
    python -m nodempc.studies.mbrl --models node mlp --members 1 5 --rounds 0 --initial 500   # random data alone: <controller>@500
    make mbrl                                  # all of them, then the report

The output file is updated by key: controllers run now replace their entries, others are kept; each entry records
its ``provenance`` (``nodempc.provenance``). With ``--rounds 0`` (random data alone, no loop) a controller's key is
``<controller>@<initial transitions>``. MLflow: one run per (controller, seed), ``mbrl@<controller> seed <s>``, its
rounds as steps of its metrics and as child runs ``round <r>``; the runs of one invocation share ``nodempc.study``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import torch

from nodempc import parallel
from nodempc.config import CostParams, Params, PlannerParams
from nodempc.data import NEXT_COLUMNS, SCHEMA, STATE_COLUMNS
from nodempc.models import TransitionModel
from nodempc.models.fit import CodecConfig, fit_seeds
from nodempc.models.training import TrainConfig
from nodempc.models.value import ValueConfig, ValueFunction, fit_value, transitions_from_table
from nodempc.planning import RandomController, make_controller
from nodempc.planning.costs import CostFn, value_cost
from nodempc.planning.episodes import Episode, run_episodes, summarize
from nodempc.planning.knowledge import knows, shaping_cost
from nodempc.plants import acrobot
from nodempc.studies import logs

log = logging.getLogger(__name__)

COLLECT_STRIDE = 100_000  # loop seed s collects from reset seeds collect_seed + s * COLLECT_STRIDE + i


@dataclass(frozen=True)
class LoopConfig:
    model: str = "node"
    seed: int = 0
    knows: Literal["shaping", "physics", "reward"] = "shaping"
    speed_scale: float = 10.0  # the shaping cost's weight of tip speed against height [m/s^2] (benchmarks/loop_tuning.py)
    initial_transitions: int = 100
    initial_episode_length: int = 25
    rounds: int = 8
    episodes_per_round: int = 2
    collect_max_steps: int = 200
    epsilon: float = 0.1
    val_fraction: float = 0.2  # of episodes, assigned as each arrives and kept: they pick the best checkpoint
    iterations_first: int = 2000
    iterations_per_round: int = 1000
    eval_episodes: int = 20
    eval_seed: int = 1000
    eval_max_steps: int = acrobot.MAX_EPISODE_STEPS
    collect_seed: int = 20_000
    members: int = 1  # > 1: an ensemble of bootstrapped members
    disagreement: float = 0.0  # weight of the members' cost spread in an ensemble's plans
    value_iterations_first: int = 4000  # knows reward: fitted Q iterations of the value on round 0's data
    value_iterations_per_round: int = 2000  # ... and on each later round's, warm-started

    @property
    def key(self) -> str:
        """The controller's name: the model, ``<model>_x<K>`` for an ensemble, ``-<knows>`` unless it knows ``shaping``."""
        name = self.model if self.members == 1 else f"{self.model}_x{self.members}"
        return name if self.knows == "shaping" else f"{name}-{self.knows}"

    @property
    def entry(self) -> str:
        """Its entry in ``mbrl.json``: the key, or ``<key>@<initial transitions>`` for random data alone (no rounds)."""
        return f"{self.key}@{self.initial_transitions}" if self.rounds == 0 else self.key


def collect_seeds(cfg: LoopConfig) -> range:
    """The reset seeds this loop seed collects from (initial episodes first, then the rounds' episodes)."""
    start = cfg.collect_seed + cfg.seed * COLLECT_STRIDE
    return range(start, start + COLLECT_STRIDE)


class EpsilonGreedy:
    """A controller whose action is replaced, with probability ``epsilon``, by a uniform one (per-episode generators)."""

    def __init__(self, inner: Any, epsilon: float, seed: int) -> None:
        self.inner, self.epsilon, self.seed = inner, epsilon, seed

    def reset(self, seeds: Sequence[int]) -> None:
        self.inner.reset(seeds)
        self.rngs = [np.random.default_rng([self.seed, int(s)]) for s in seeds]

    def observe(self, states: np.ndarray, actions: np.ndarray, idx: Sequence[int] | None = None) -> None:
        self.inner.observe(states, actions, idx)

    def act(self, states: np.ndarray, idx: Sequence[int] | None = None) -> np.ndarray:
        actions = np.array(self.inner.act(states, idx))
        for k, i in enumerate(range(len(states)) if idx is None else idx):
            if self.rngs[i].random() < self.epsilon:
                actions[k] = self.rngs[i].integers(acrobot.N_ACTIONS)
        return actions


def episodes_table(episodes: Sequence[Episode], ids: Sequence[int] | None = None) -> pa.Table:
    """The transitions of Acrobot-v1 episodes in the pipeline's Parquet layout (episode ids ``ids``, default 0..; start ``reset``)."""
    cols: dict[str, list] = {f.name: [] for f in SCHEMA}
    for k, e in zip(range(len(episodes)) if ids is None else ids, episodes, strict=True):
        n = e.steps
        cols["episode"] += [k] * n
        cols["t"] += list(range(n))
        cols["start"] += ["reset"] * n
        for i, c in enumerate(STATE_COLUMNS):
            cols[c] += e.states[:-1, i].tolist()
        for i, c in enumerate(NEXT_COLUMNS):
            cols[c] += e.states[1:, i].tolist()
        cols["action"] += e.actions.tolist()
        cols["dt"] += [e.dt] * n
    return pa.table({k: pa.array(v, type=SCHEMA.field(k).type) for k, v in cols.items()}, schema=SCHEMA)


def data_digest(episodes: Sequence[Episode]) -> str:
    """sha256 of the episodes' states and actions (two loops with the same data share it)."""
    h = hashlib.sha256()
    for e in episodes:
        h.update(np.ascontiguousarray(e.states, dtype=np.float64).tobytes() + np.ascontiguousarray(e.actions, dtype=np.int64).tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class Fitting:
    """How the loop trains: the pipeline's codec, optimiser and architecture params (``train``), iterations its own."""

    arch: dict[str, Any]
    codec: CodecConfig
    train: TrainConfig
    gru_window: int

    @classmethod
    def from_params(cls, params: Params, model: str) -> Fitting:
        common, own = params.train.common, getattr(params.train, model)
        arch = own.model_dump(exclude={"optimizer", "lr"})
        overrides = {k: getattr(own, k) for k in ("optimizer", "lr") if getattr(own, k) is not None}
        fields = TrainConfig.__dataclass_fields__
        train = TrainConfig(**{**{k: v for k, v in common.model_dump().items() if k in fields}, **overrides})
        codec = CodecConfig(common.features, common.target, common.action_input, common.wrap_outputs)
        return cls(arch, codec, train, arch["window"] if model == "gru" else 1)


def fit_round(previous: list[TransitionModel] | None, fit_table: pa.Table, val_table: pa.Table, fitting: Fitting, cfg: LoopConfig,
              iterations: int, seeds: list[int]) -> tuple[list[TransitionModel], float]:
    """The round's model(s) by ``fit_seeds``: one per seed (ensemble members train on bootstrap resamples), member k
    warm-started from the last round's member k; returns them and their mean best validation loss."""
    train = replace(fitting.train, iterations=iterations, eval_every=max(1, iterations // 10))
    init = None if previous is None else [m.state_dict() for m in previous]
    with tempfile.TemporaryDirectory(prefix="mbrl-") as tmp:
        results = fit_seeds(cfg.model, fitting.arch, fitting.codec, train, fit_table, None, 0.0, seeds, tmp, torch.device("cpu"),
                            fitting.gru_window, progress=False, val_table=val_table, init=init, resample=cfg.members > 1)
    return [r.result.model.eval() for r in results], float(np.mean([r.result.best_val_loss for r in results]))


def planning_cost(cfg: LoopConfig, physics: CostParams, value: ValueFunction | None = None) -> CostParams | CostFn:
    """The cost the loop plans with: the shaping cost, the pipeline's physics cost (``mpc.cost``), or the steps to the
    line plus the loop's own learned value (``knows: reward``)."""
    if cfg.knows == "reward":
        if value is None:
            raise ValueError("knows reward plans with the loop's learned value; none given")
        return value_cost(value)
    return shaping_cost(speed_scale=cfg.speed_scale) if cfg.knows == "shaping" else physics


def fit_loop_value(previous: ValueFunction | None, fit_table: pa.Table, val_table: pa.Table, cfg: LoopConfig, r: int) -> tuple[ValueFunction, float]:
    """The round's value by fitted Q iteration on the loop's own transitions (``knows: reward``), warm-started from the
    last round's; returns it and its held-out TD error on the validation episodes [steps]."""
    iterations = cfg.value_iterations_first if previous is None else cfg.value_iterations_per_round
    vcfg = ValueConfig(iterations=iterations, batch_size=256, eval_every=iterations, seed=cfg.seed * 10_000 + r)
    result = fit_value(transitions_from_table(fit_table), vcfg, transitions_from_table(val_table), init=previous)
    return result.value, result.val_curve[-1][1]


def run_loop(cfg: LoopConfig, fitting: Fitting, planner: PlannerParams, physics: CostParams,
             on_round: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run the loop; returns {"rounds": [{"round", "transitions", "success_rate", "mean_return", "mean_steps", "val_loss",
    "seconds", "episode_steps" (each evaluation episode's, in seed order), "validation_episodes"}], "transitions_to_95",
    "initial_data_digest", "collect_seeds" (first, last), "config"}."""
    if cfg.knows == "physics" and knows("node", physics.kind) != "physics":
        raise ValueError(f"knows physics plans with mpc.cost, and {physics.kind!r} uses no physics")
    eval_seeds = list(range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes))
    seeds_iter = iter(collect_seeds(cfg))
    n_init = math.ceil(cfg.initial_transitions / cfg.initial_episode_length)
    data = run_episodes(RandomController(cfg.seed), [next(seeds_iter) for _ in range(n_init)], cfg.initial_episode_length)
    digest = data_digest(data)
    split_rng = np.random.default_rng([cfg.seed, 1])
    is_val = [bool(split_rng.random() < cfg.val_fraction) for _ in data]
    if not any(is_val):  # at least one validation episode and one training episode
        is_val[-1] = True
    if all(is_val):
        is_val[0] = False
    models: list[TransitionModel] | None = None
    value: ValueFunction | None = None
    value_error = None
    rounds = []

    def controller(seed: int) -> Any:
        plan = models[0] if cfg.members == 1 else models
        return make_controller(cfg.model, planner, planning_cost(cfg, physics, value), plan, seed=seed, disagreement=cfg.disagreement)

    for r in range(cfg.rounds + 1):
        tic = time.perf_counter()
        iterations = cfg.iterations_first if r == 0 else cfg.iterations_per_round
        ids = list(range(len(data)))
        fit_ids, val_ids = [i for i in ids if not is_val[i]], [i for i in ids if is_val[i]]
        fit_table = episodes_table([data[i] for i in fit_ids], fit_ids)
        val_table = episodes_table([data[i] for i in val_ids], val_ids)
        members = [cfg.seed * 10_000 + r * 100 + k for k in range(cfg.members)]
        models, val_loss = fit_round(models, fit_table, val_table, fitting, cfg, iterations, members)
        if cfg.knows == "reward":
            value, value_error = fit_loop_value(value, fit_table, val_table, cfg, r)
        episodes = run_episodes(controller(cfg.eval_seed), eval_seeds, cfg.eval_max_steps)
        ev = summarize(episodes)
        rounds.append({"round": r, "transitions": int(sum(e.steps for e in data)), "success_rate": ev["success_rate"],
                       "mean_return": ev["mean_return"], "mean_steps": ev["mean_steps"], "val_loss": val_loss,
                       "seconds": time.perf_counter() - tic, "episode_steps": [int(e.steps) for e in episodes],
                       "validation_episodes": val_ids, **({"value_td_error": value_error} if cfg.knows == "reward" else {})})
        if on_round:
            on_round(rounds[-1])
        if r == cfg.rounds:
            break
        explore = EpsilonGreedy(controller(collect_seeds(cfg)[0] + r), cfg.epsilon, cfg.seed)
        new = run_episodes(explore, [next(seeds_iter) for _ in range(cfg.episodes_per_round)], cfg.collect_max_steps)
        data += new
        is_val += [bool(split_rng.random() < cfg.val_fraction) for _ in new]
    first = next((x["transitions"] for x in rounds if x["success_rate"] >= 0.95), None)
    used = collect_seeds(cfg)
    return {"rounds": rounds, "transitions_to_95": first, "initial_data_digest": digest,
            "collect_seeds": [used[0], used[0] + len(data) - 1], "config": asdict(cfg)}


def _job(job: tuple[LoopConfig, int, str]) -> dict[str, Any]:
    """One (controller, seed) loop in its own MLflow run, rounds as child runs."""
    from nodempc import tracking
    from nodempc.config import load_params

    cfg, threads, study = job
    torch.set_num_threads(threads)
    params = load_params()
    tags = {"nodempc.model": cfg.model, "nodempc.controller": cfg.key, "nodempc.seed": str(cfg.seed), "nodempc.knows": cfg.knows,
            "nodempc.study": study}
    with tracking.stage_run("mbrl", params.model_dump(), run_name=f"mbrl@{cfg.key} seed {cfg.seed}", tags=tags) as run:
        run.log_params({f"loop.{k}": v for k, v in asdict(cfg).items()})

        def record(r: dict[str, Any]) -> None:
            metrics = {f"mbrl/{k}": v for k, v in r.items() if k not in ("round", "episode_steps", "validation_episodes")}
            run.log_metrics(metrics, step=r["round"])
            run.flush()
            with run.child(f"round {r['round']}", {"nodempc.round": str(r["round"])}) as child:
                child.log_params({"transitions": r["transitions"]})
                child.log_metrics(metrics)
            log.info("%s seed %d round %d: %d transitions, success %.0f%%, return %.1f, %.0f s", cfg.key, cfg.seed, r["round"],
                     r["transitions"], 100 * r["success_rate"], r["mean_return"], r["seconds"])

        return run_loop(cfg, Fitting.from_params(params, cfg.model), params.mpc.planner, params.mpc.cost, record)


def summarize_seeds(per_seed: list[dict[str, Any]]) -> dict[str, Any]:
    """The contract's entry of one controller: rounds averaged over seeds (round by round), transitions_to_95, what it knows."""
    keys = ("transitions", "success_rate", "mean_return", "mean_steps")
    rounds = [{k: float(np.mean([x[k] for x in rs])) for k in keys} for rs in zip(*(s["rounds"] for s in per_seed), strict=True)]
    cfg = per_seed[0]["config"]
    return {"rounds": rounds, "transitions_to_95": next((x["transitions"] for x in rounds if x["success_rate"] >= 0.95), None),
            "knows": cfg["knows"], "seeds": len(per_seed),
            "data": f"{cfg['initial_transitions']} random transitions from Acrobot-v1's resets, then its own episodes (no simulator-set starts)",
            "per_seed": per_seed}


def main(argv: Sequence[str] | None = None) -> None:
    from nodempc.config import load_params
    from nodempc.provenance import record

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+", default=["node", "mlp", "gru"], choices=["node", "mlp", "gru"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--knows", nargs="+", default=["shaping"], choices=["shaping", "physics", "reward"])
    parser.add_argument("--rounds", type=int, default=LoopConfig.rounds)
    parser.add_argument("--members", type=int, nargs="+", default=[1], help="ensemble sizes to run (1: the single model)")
    parser.add_argument("--disagreement", type=float, default=0.0)
    parser.add_argument("--initial", type=int, nargs="+", default=[LoopConfig.initial_transitions],
                        help="random transitions to start from; several with --rounds 0 measure random data alone")
    parser.add_argument("--eval", choices=["evaluation", "tuning"], default="evaluation",
                        help="the mpc stage's evaluation episodes, or its tuning ones (benchmarks/loop_tuning.py)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="other LoopConfig fields (epsilon=0.2 ...)")
    parser.add_argument("--untuned", action="store_true", help=f"start from LoopConfig's defaults, not {TUNING_FILE}'s choice")
    parser.add_argument("--jobs", type=int, default=2, help="loops run at once, in processes (threads: mpc.threads / jobs each)")
    parser.add_argument("--out", default="metrics/mbrl.json")
    args = parser.parse_args(argv)
    if args.rounds < 0 or args.jobs < 1 or min(args.members) < 1 or min(args.initial) < 1 or args.disagreement < 0:
        parser.error("--rounds >= 0, --jobs >= 1, --members >= 1, --initial >= 1 and --disagreement >= 0")
    if len(args.initial) > 1 and args.rounds:
        parser.error("several --initial sizes measure random data alone: use --rounds 0")
    logs("mbrl")
    params = load_params()
    mpc = params.mpc
    eval_seed, eval_n = (mpc.seed, mpc.episodes) if args.eval == "evaluation" else (mpc.tuning_seed, mpc.tuning_episodes)
    base = LoopConfig(rounds=args.rounds, eval_seed=eval_seed, eval_episodes=eval_n, disagreement=args.disagreement,
                      **({} if args.untuned else tuned_settings()))
    base = replace(base, **parse_settings(args.set, parser))
    jobs: list[LoopConfig] = []
    for name in args.models:
        for k in args.members:
            if k > 1 and name == "gru":
                parser.error("ensembles of recurrent models are not supported (--members > 1 with gru)")
            for n0 in args.initial:
                for label in args.knows:
                    jobs += [replace(base, model=name, seed=seed, members=k, initial_transitions=n0, knows=label) for seed in args.seeds]
    reserved = set(range(mpc.seed, mpc.seed + mpc.episodes)) | set(range(mpc.tuning_seed, mpc.tuning_seed + mpc.tuning_episodes))
    for cfg in jobs:
        if reserved & set(collect_seeds(cfg)):
            parser.error(f"loop seed {cfg.seed} would collect from evaluation or tuning episodes: change LoopConfig.collect_seed")
    threads = max(1, mpc.threads // args.jobs)
    study = f"mbrl-{time.strftime('%Y%m%dT%H%M%S')}"
    code = record("nodempc.studies.mbrl", None)  # the code as it starts
    work = [(cfg, threads, study) for cfg in jobs]
    results = parallel.map(_job, work, args.jobs, pin=True, threads=threads, desc="mbrl loops")  # the train stage's kernels
    out_path = Path(args.out)
    out: dict[str, Any] = json.loads(out_path.read_text()) if out_path.exists() else {}
    groups: dict[str, list[dict[str, Any]]] = {}
    for cfg, res in zip(jobs, results, strict=True):
        groups.setdefault(cfg.entry, []).append(res)
    for key, per_seed in groups.items():
        settings = {k: v for k, v in per_seed[0]["config"].items() if k != "seed"}
        out[key] = {**summarize_seeds(per_seed), "provenance": {**code, "params": {
            "loop": settings, "seeds": [r["config"]["seed"] for r in per_seed], "planner": mpc.planner.model_dump(),
            "physics_cost": mpc.cost.model_dump(), "train": params.train.model_dump(), "study": study}}}
    from nodempc.io import write_json

    write_json(out_path, dict(sorted(out.items())))
    log.info("wrote %s (%s)", args.out, ", ".join(groups))


TUNING_FILE = Path("benchmarks/loop_tuning.json")
TUNED = ("speed_scale", "epsilon", "episodes_per_round", "collect_max_steps")


def tuned_settings(path: Path = TUNING_FILE) -> dict[str, Any]:
    """The loop settings ``benchmarks/loop_tuning.py`` chose on the tuning episodes ({} before it has run)."""
    if not path.is_file():
        return {}
    chosen = json.loads(path.read_text()).get("chosen", {})
    return {k: chosen[k] for k in TUNED if k in chosen}


def parse_settings(pairs: Sequence[str], parser: argparse.ArgumentParser) -> dict[str, Any]:
    """``KEY=VALUE`` pairs of LoopConfig fields, typed like the field's default."""
    fields = LoopConfig.__dataclass_fields__
    out: dict[str, Any] = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        if key not in fields or key in ("model", "seed", "knows", "members", "rounds", "initial_transitions"):
            parser.error(f"--set {pair!r}: not a settable LoopConfig field ({', '.join(TUNED)}, ...)")
        out[key] = type(getattr(LoopConfig, key))(value)
    return out


if __name__ == "__main__":
    from nodempc import kernels

    kernels.pin_process()  # the loop trains in this process with --jobs 1: the train stage's kernels from its start
    main()
