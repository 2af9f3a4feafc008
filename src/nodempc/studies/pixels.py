"""The pixels study: Acrobot-v1's own frames, a conv autoencoder, sequence models in its latent space, MPC from frames.

In order (each phase after the first cached under ``data/pixels/`` by a digest of its inputs, settings and code):

1. **frames**: the frames stage's output (``stages/pixels/dvc.yaml``, ``data/frames/{train,test}.parquet``):
   ``train_episodes`` / ``test_episodes`` full-length random-action episodes of the pipeline's split (half from
   Gymnasium's reset, half from ``energy_bounded`` starts set in the simulator), evenly spaced, drawn by Acrobot-v1's
   ``render()`` (``nodempc.pixels.frames``); the true states stay beside the frames for evaluation only.
2. **autoencoder** on the training frames (its checkpoint picked on held-out training episodes), then the frozen
   encoder's standardised latents of every frame (``LatentCodec``). World Models' order: the autoencoder first, the
   dynamics on its latents; no joint fine-tuning (see ``docs/pixels.md``).
3. **heads** on the training latents: the ``TerminationHead`` (the env's ``terminated``), the diagnostic
   ``AngleProbe`` (true angles) and V, the steps to go of a pair of frame latents by fitted Q iteration on the frames'
   transitions and the termination head (``pixels.control.fit_latent_value``).
4. **sequence models** (``latent_ode``, ``gru``, ``mlp_stack``: ``nodempc.models.belief`` over the latents), one per
   model seed, trained as in the hidden-state study (multi-step prediction after a history, every step observed).
5. **prediction**: open-loop prediction of the held-out episodes' latents from a history window, decoded to angles by
   the probe and scored on the true angles: the valid horizon of each model seed, the latent ODE against the others at
   seed level (``evaluation.horizon.compare_models``).
6. **control**: ``PixelMPC`` on Acrobot-v1's evaluation episodes (the mpc stage's seeds), every controller seeing the
   encoded frames only; ``steps_to_go`` (the headline: the reward and termination alone) and ``privileged`` (the
   probe's angles under the shaping cost) for every model seed; the learned controllers compared at seed level.

Settings come from ``presets/studies.yaml`` (entry ``pixels``, key ``study``), the planner from params.yaml's
``mpc.planner``, the threshold from its ``horizon`` and the statistics from its ``stats``. The summary
``presets/results/pixels.json`` records its provenance and every phase's seconds.

    python -m nodempc.studies.pixels run [--jobs 2] [--quick]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from nodempc import kernels, parallel, provenance, stats
from nodempc.data.table import DataError
from nodempc.evaluation.belief_horizon import horizon_summary, prediction_starts
from nodempc.evaluation.horizon import compare_models, valid_horizon
from nodempc.io import write_json
from nodempc.models.belief_training import BELIEF_MODELS, BeliefTrainConfig, train_belief
from nodempc.models.belief_training import Observed as ObservedData
from nodempc.models.value import ValueFunction
from nodempc.pixels import frames as F
from nodempc.pixels.autoencoder import AutoencoderConfig, ConvAutoencoder, train_autoencoder
from nodempc.pixels.control import KNOWS, FrameObserved, PixelMPC, fit_latent_value, planner_ms, privileged, steps_to_go, value_config
from nodempc.pixels.latent import AngleProbe, HeadConfig, LatentCodec, TerminationHead, sequence_model, train_probe, train_termination
from nodempc.planning.episodes import run_episodes, summarize_seeds
from nodempc.planning.optimizers import CEM
from nodempc.plants import acrobot
from nodempc.seeding import seed_everything
from nodempc.studies import logs

log = logging.getLogger(__name__)

ENTRY = "src/nodempc/studies/pixels.py"
SUMMARY = Path("presets/results/pixels.json")
CACHE = Path("data/pixels")
FRAMES = Path("data/frames")  # the frames stage's output (stages/pixels/dvc.yaml)
FRAMES_STAGE = "stages/pixels/dvc.yaml"
FRAMES_METRICS, FRAMES_TIMINGS = Path("metrics/frames.json"), Path("metrics/timings/frames.json")
WHOLE_STUDY_SECONDS = 7200  # the study's budget: render, train, evaluate and control in <= 2 hours on 2 cores
MODELS = ("latent_ode", "gru", "mlp_stack")
COSTS = ("steps_to_go", "privileged")


@dataclass(frozen=True)
class StudyConfig:
    """What the study renders, trains and evaluates (``presets/studies.yaml``'s ``pixels.study`` overrides these)."""

    size: int = 48  # [px] frames are size x size grayscale
    train_episodes: int = 400  # of the split's training episodes (full length), rendered
    test_episodes: int = 100
    latent: int = 16
    channels: tuple[int, ...] = (16, 32, 64)
    ae_iterations: int = 3000
    ae_lr: float = 3e-3
    models: tuple[str, ...] = MODELS
    seeds: int = 3
    iterations: int = 6000
    lr: float = 3e-3  # the hidden-state study's choice for its models (benchmarks/observe_lr.json)
    horizon: int = 15  # [steps] predicted after each training history
    arch: dict[str, dict[str, Any]] = field(default_factory=lambda: {"latent_ode": {"context": 16}, "gru": {"context": 16},
                                                                     "mlp_stack": {"context": 4}})
    head_iterations: int = 3000
    value_iterations: int = 30000
    predict_steps: int = 60
    predict_every: int = 5
    episodes: int = 20  # control episodes per model seed of the headline cost (the mpc stage's seeds)
    privileged_episodes: int = 10  # of the privileged variant, a diagnostic (the first of the same seeds: paired)
    costs: tuple[str, ...] = COSTS
    speed_scale: float = 40.0  # the privileged variant's shaping weight (the hidden-state study's)

    def digest(self, *keys: str) -> str:
        return digest({k: getattr(self, k) for k in keys})


def load_config(studies: Path = Path("presets/studies.yaml"), quick: bool = False) -> StudyConfig:
    spec = (yaml.safe_load(studies.read_text()) or {}).get("pixels", {}).get("study", {}) if studies.is_file() else {}
    known = set(StudyConfig.__dataclass_fields__)
    unknown = sorted(set(spec) - known)
    if unknown:
        raise SystemExit(f"{studies}: pixels.study: unknown keys {unknown}; known: {sorted(known)}")
    cfg = StudyConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()})
    check(cfg, f"{studies}: pixels.study")
    if quick:  # a smoke run: minutes; never the reported numbers
        cfg = replace(cfg, train_episodes=min(cfg.train_episodes, 40), test_episodes=min(cfg.test_episodes, 10), ae_iterations=300,
                      seeds=1, iterations=200, head_iterations=200, value_iterations=500, episodes=2, privileged_episodes=2,
                      models=tuple(cfg.models[:2]),
                      predict_steps=20)
    return cfg


def check(cfg: StudyConfig, where: str) -> None:
    """Raise SystemExit naming the first bad setting of ``cfg``."""
    if cfg.size not in F.SIZES:
        raise SystemExit(f"{where}.size: {cfg.size} px; choose one of {list(F.SIZES)}")
    if cfg.size % 2 ** len(cfg.channels):
        raise SystemExit(f"{where}.channels: {len(cfg.channels)} stride-2 stages do not divide a {cfg.size} px frame")
    bad = [m for m in cfg.models if m not in BELIEF_MODELS] or [c for c in cfg.costs if c not in COSTS]
    if bad:
        raise SystemExit(f"{where}: unknown model or cost {bad[0]!r}; models {sorted(BELIEF_MODELS)}, costs {list(COSTS)}")
    for key in ("train_episodes", "test_episodes", "latent", "ae_iterations", "seeds", "iterations", "horizon", "head_iterations",
                "value_iterations", "predict_steps", "predict_every", "episodes", "privileged_episodes"):
        if getattr(cfg, key) < 1:
            raise SystemExit(f"{where}.{key}: must be >= 1, got {getattr(cfg, key)}")


def digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


CODE = {"autoencoder": ["src/nodempc/pixels/autoencoder.py"],
        "heads": ["src/nodempc/pixels/latent.py", "src/nodempc/pixels/control.py", "src/nodempc/models/value.py"],
        "models": ["src/nodempc/models/belief.py", "src/nodempc/models/latent_ode.py", "src/nodempc/models/belief_training.py",
                   "src/nodempc/models/base.py"]}  # a cached phase is reused only while its code is unchanged


def _key(cfg: StudyConfig, phase: str, upstream: str, *keys: str) -> str:
    return digest({"up": upstream, "cfg": cfg.digest(*keys), "code": provenance.digest(CODE[phase]),
                   "kernels": kernels.PINS if kernels.pinned() else "native"})


def load_frames(cfg: StudyConfig, data: Path, quick: bool = False
                ) -> tuple[F.FrameEpisodes, F.FrameEpisodes, str, dict[str, Any], dict[str, Any]]:
    """Phase 1: the frames stage's output (``data/frames``), checked against the study's settings; a quick run takes an
    evenly spaced subset of its episodes. Returns both splits, their digest, the stage's render times (its timing file,
    where it timed these frames) and its counts of episodes and terminal episodes by start distribution."""
    got = {}
    for split, n in (("train", cfg.train_episodes), ("test", cfg.test_episodes)):
        path = data / f"{split}.parquet"
        fe = F.read_frames(path)
        if fe.size != cfg.size or (len(fe) < n if quick else len(fe) != n):
            raise SystemExit(f"{path}: {len(fe)} episodes of {fe.size} px frames, the study's settings ask for {n} of {cfg.size} px; "
                             f"the frames stage renders {F.STUDIES}'s pixels.study: `dvc repro {FRAMES_STAGE}`")
        if quick:
            keep = np.unique(np.linspace(0, len(fe) - 1, n).round().astype(int))
            fe = F.FrameEpisodes(fe.frames[keep], fe.states[keep], fe.actions[keep], fe.terminated[keep], fe.episodes[keep])
        got[split] = fe
    digests = [file_digest(data / f"{split}.parquet") for split in got]
    if quick:
        digests.append(cfg.digest("train_episodes", "test_episodes"))
    metrics = json.loads(FRAMES_METRICS.read_text()) if FRAMES_METRICS.is_file() else {}
    timing = json.loads(FRAMES_TIMINGS.read_text()) if FRAMES_TIMINGS.is_file() else {}
    mine = metrics.get("size") == cfg.size and all(metrics.get(f"{k}_episodes") == len(fe) for k, fe in got.items())
    if not (mine and timing.get("frames") == sum(fe.frames.shape[0] * fe.frames.shape[1] for fe in got.values())):
        timing = {}  # the stage timed other frames (a quick run's subset): no render time for these
    counts = {k.removeprefix("train_"): v for k, v in metrics.items() if k.startswith("train_") and "episodes_" in k} if mine else {}
    return got["train"], got["test"], digest(digests), timing, counts


def _split_val(n: int, seed: int = 0, fraction: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """(train, val) episode indices: a seeded 10% held out, the same for every phase and model seed."""
    perm = np.random.default_rng(seed).permutation(n)
    k = max(1, round(fraction * n))
    return np.sort(perm[k:]), np.sort(perm[:k])


def fit_autoencoder(cfg: StudyConfig, train: F.FrameEpisodes, frames_digest: str) -> tuple[LatentCodec, dict[str, Any]]:
    """Phase 2 (cached): the autoencoder on the training frames and the codec of its latents."""
    key = _key(cfg, "autoencoder", frames_digest, "size", "latent", "channels", "ae_iterations", "ae_lr")
    path = CACHE / "autoencoder" / f"ae-{key}.pt"
    tr, va = _split_val(len(train))
    if path.is_file():
        blob = torch.load(path, map_location="cpu", weights_only=True)
        ae = ConvAutoencoder(**blob["arch"])
        ae.load_state_dict(blob["state_dict"])
        meta = {**blob["meta"], "cached": True}
    else:
        gen = seed_everything(0)
        ae = ConvAutoencoder(cfg.size, cfg.latent, cfg.channels)
        flat = lambda idx: train.frames[idx].reshape(-1, cfg.size, cfg.size)  # noqa: E731
        r = train_autoencoder(ae, flat(tr), flat(va), AutoencoderConfig(iterations=cfg.ae_iterations, lr=cfg.ae_lr), gen)
        meta = {"best_iteration": r.best_iteration, "best_val_loss": r.best_val_loss, "train_seconds": r.seconds, "val_curve": r.val_curve}
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"arch": ae.arch, "state_dict": ae.state_dict(), "meta": meta}, path)
        meta = {**meta, "cached": False}
    codec = LatentCodec.fit(ae, train.frames[tr])
    return codec, {**meta, "path": str(path), "parameters": sum(p.numel() for p in ae.parameters())}


def fit_heads(cfg: StudyConfig, codec: LatentCodec, z: np.ndarray, train: F.FrameEpisodes, z_test: np.ndarray, test: F.FrameEpisodes,
              key: str) -> tuple[TerminationHead, AngleProbe, dict[str, Any]]:
    """Phase 3 (cached): the termination head and the probe on the training latents; their figures on the test frames."""
    path = CACHE / "heads" / f"heads-{_key(cfg, 'heads', key, 'head_iterations')}.pt"
    d = codec.dim
    head, probe = TerminationHead(d), AngleProbe(d)
    if path.is_file():
        blob = torch.load(path, map_location="cpu", weights_only=True)
        head.load_state_dict(blob["head"])
        probe.load_state_dict(blob["probe"])
        meta = {**blob["meta"], "cached": True}
    else:
        gen = seed_everything(0)
        tic = time.perf_counter()
        hc = HeadConfig(iterations=cfg.head_iterations)
        term = train_termination(head, z.reshape(-1, d), train.terminated.ravel(), hc, gen)
        train_probe(probe, z.reshape(-1, d), train.states[..., :2].reshape(-1, 2), hc, gen)
        meta = {"termination": term, "head_seconds": time.perf_counter() - tic}
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"head": head.state_dict(), "probe": probe.state_dict(), "meta": meta}, path)
    head.eval(), probe.eval()
    with torch.no_grad():
        zt = torch.as_tensor(z_test.reshape(-1, d))
        err = np.abs(acrobot.wrap_angle(probe.angles(zt).numpy() - test.states[..., :2].reshape(-1, 2)))
        p = torch.sigmoid(head(zt)).numpy() > 0.5
    truth = test.terminated.ravel()
    figures = {"probe_angle_error_rad": {"median": float(np.median(err.mean(-1))), "p90": float(np.percentile(err.mean(-1), 90))},
               "termination_test": {"positives": int(truth.sum()), "recall": float(p[truth].mean()) if truth.any() else None,
                                    "false_positive_rate": float(p[~truth].mean())}}
    return head, probe, {**meta, **figures}


def fit_value_job(args: tuple[StudyConfig, str, str, str]) -> dict[str, Any]:
    """Phase 3's V, in a worker beside the sequence models (cached at ``path``): fitted Q iteration on the training
    latents' transitions (``latents``), the termination head of ``heads`` judging the successors; the held-out TD error
    on the test latents."""
    cfg, latents, heads, path = args
    if Path(path).is_file():
        return {"cached": True, **ValueFunction.load(path).meta}
    blob = np.load(latents)
    state = torch.load(heads, map_location="cpu", weights_only=True)
    head = TerminationHead(blob["z"].shape[-1])
    head.load_state_dict(state["head"])
    vr = fit_latent_value(blob["z"], blob["actions"], blob["terminated"], head.eval(), value_config(iterations=cfg.value_iterations),
                          val=(blob["z_test"], blob["actions_test"], blob["terminated_test"]))
    meta = {"value_seconds": vr.seconds, "value_td_error": vr.val_curve[-1][1], "td_curve": vr.val_curve}
    vr.value.meta = meta
    vr.value.save(path)
    return {"cached": False, **meta}


def _model_path(cfg: StudyConfig, name: str, seed: int, key: str) -> Path:
    k = digest({"up": key, "cfg": cfg.digest("iterations", "lr", "horizon"), "arch": cfg.arch.get(name, {}),
                "code": provenance.digest(CODE["models"]), "kernels": kernels.PINS if kernels.pinned() else "native"})
    return CACHE / "models" / name / f"seed{seed}-{k}.pt"


def train_sequence(args: tuple[StudyConfig, str, int, str, str]) -> dict[str, Any]:
    """Phase 4, one (model, seed), in a worker: the latents are read back from the cache file ``latents``."""
    cfg, name, seed, key, latents = args
    path = _model_path(cfg, name, seed, key)
    if path.is_file():
        return {"model": name, "seed": seed, "path": str(path), "cached": True, **torch.load(path, weights_only=True)["meta"]}
    blob = np.load(latents)
    z, actions = blob["z"], blob["actions"]
    tr, va = _split_val(len(z))
    data = lambda idx: ObservedData(z[idx], np.ones(z[idx].shape[:2], bool), actions[idx])  # noqa: E731
    tc = BeliefTrainConfig(iterations=cfg.iterations, lr=cfg.lr, horizon=cfg.horizon, copies=1, eval_every=max(1, cfg.iterations // 12))
    gen = seed_everything(seed)
    model = sequence_model(name, z.shape[-1], **cfg.arch.get(name, {}))
    r = train_belief(f"pixels/{name}", model, data(tr), data(va), tc, gen)
    meta = {"best_iteration": r.best_iteration, "best_val_loss": r.best_val_loss, "train_seconds": r.seconds, "val_curve": r.val_curve}
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"name": name, "arch": cfg.arch.get(name, {}), "dim": int(z.shape[-1]), "state_dict": model.state_dict(), "meta": meta}, path)
    return {"model": name, "seed": seed, "path": str(path), "cached": False, **meta}


def load_sequence(path: str | Path) -> Any:
    blob = torch.load(path, map_location="cpu", weights_only=True)
    model = sequence_model(blob["name"], blob["dim"], **blob["arch"])
    model.load_state_dict(blob["state_dict"])
    return model.eval()


@torch.no_grad()
def predict_errors(model: Any, probe: AngleProbe, z: np.ndarray, actions: np.ndarray, states: np.ndarray, context: int, steps: int,
                   every: int) -> np.ndarray:
    """Phase 5: (N, steps + 1) mean wrapped angle error [rad] of the probe's angles of ``model``'s latents (column 0: the
    reconstruction at the start) from every start of the held-out episodes, the observe study's way."""
    starts = prediction_starts([(s, a) for s, a in zip(states, actions, strict=True)], context, steps, every)
    c = min(context, model.context)
    e_idx = np.array([e for e, _ in starts])
    t_idx = np.array([t for _, t in starts])
    hist = t_idx[:, None] + np.arange(-c + 1, 1)  # (N, c)
    obs = torch.as_tensor(z[e_idx[:, None], hist])
    mask = torch.ones(obs.shape[:2], dtype=torch.bool)
    acts = torch.as_tensor(actions[e_idx[:, None], hist[:, :-1]])
    fut = torch.as_tensor(actions[e_idx[:, None], t_idx[:, None] + np.arange(steps)])
    belief = model.filter(obs, mask, acts)
    pred = torch.cat([model.reconstruct(belief)[:, None], model.predict(belief, fut)], 1)
    ang = probe.angles(pred).numpy()
    truth = states[e_idx[:, None], t_idx[:, None] + np.arange(steps + 1), :2]
    return np.abs(acrobot.wrap_angle(ang - truth)).mean(-1)


_CONTROL: dict[str, Any] = {}


def _control_one(args: tuple[StudyConfig, str, int, str, str, str, dict[str, Any], list[int]]) -> dict[str, Any]:
    """Phase 6, one (model, seed, cost) in a worker: ``PixelMPC`` behind ``FrameObserved`` on the episode seeds."""
    cfg, name, seed, cost_name, model_file, heads_file, planner, episode_seeds = args
    blob = torch.load(heads_file, map_location="cpu", weights_only=True)
    codec = LatentCodec.from_state(blob)
    head, probe = TerminationHead(codec.dim), AngleProbe(codec.dim)
    head.load_state_dict(blob["head"])
    probe.load_state_dict(blob["probe"])
    value = ValueFunction.load(blob["value_path"])
    cost = steps_to_go(head.eval(), value) if cost_name == "steps_to_go" else privileged(probe.eval(), cfg.speed_scale)
    model = load_sequence(model_file)
    optimizer = CEM(planner["samples"], planner["iterations"], planner["elite_fraction"], planner["smoothing"], planner["prob_floor"])
    mpc = PixelMPC(model, cost, optimizer, planner["horizon"], planner["warm_start"], planner["keep_best"])
    controller = FrameObserved(mpc, codec)
    tic = time.perf_counter()
    eps = run_episodes(controller, episode_seeds)
    out = {"model": name, "seed": seed, "cost": cost_name, "episodes": eps, "seconds": time.perf_counter() - tic,
           **planner_ms(eps, controller.render_seconds)}
    if seed == 0:  # the first swing-up's frames and what the belief made of each (decoded), for the GIF
        best = next((i for i, e in enumerate(eps) if e.terminated), 0)
        out["frames"] = np.stack(controller.frames[best])
        out["belief_frames"] = codec.decode(torch.as_tensor(np.stack(mpc.beliefs[best])))
        out["gif_episode"] = best
    return out


def run(cfg: StudyConfig, params: dict[str, Any], jobs: int, out: Path = SUMMARY, frames: Path = FRAMES, quick: bool = False) -> dict[str, Any]:
    """Every phase (module docstring); writes the summary ``out`` and its figures beside it; returns the summary."""
    seconds: dict[str, float] = {}
    tic = time.perf_counter()
    train, test, frames_digest, stage, counts = load_frames(cfg, frames, quick)
    seconds["render"] = stage.get("train_render_seconds", float("nan")) + stage.get("test_render_seconds", float("nan"))  # the stage's
    log.info(f"frames: {train.frames.shape[0] * train.frames.shape[1]} training, {test.frames.shape[0] * test.frames.shape[1]} held out "
             f"({cfg.size}x{cfg.size}; rendered by the frames stage in {seconds['render']:.0f} s)")
    t = time.perf_counter()
    codec, ae_meta = fit_autoencoder(cfg, train, frames_digest)
    seconds["autoencoder"] = time.perf_counter() - t  # ~0 where cached (its own training time: autoencoder.train_seconds)
    log.info(f"autoencoder: held-out loss {ae_meta['best_val_loss']:.5f} ({seconds['autoencoder']:.0f} s)")
    z, z_test = codec.encode_frames(train.frames), codec.encode_frames(test.frames)
    up = digest([frames_digest, ae_meta["path"]])
    t = time.perf_counter()
    head, probe, heads_meta = fit_heads(cfg, codec, z, train, z_test, test, up)
    seconds["heads"] = time.perf_counter() - t
    log.info(f"heads: probe median angle error {heads_meta['probe_angle_error_rad']['median']:.3f} rad, termination recall "
             f"{heads_meta['termination_test']['recall']} on the held-out frames ({seconds['heads']:.0f} s)")
    latents = CACHE / "latents" / f"z-{up}.npz"
    latents.parent.mkdir(parents=True, exist_ok=True)
    np.savez(latents, z=z, actions=train.actions, terminated=train.terminated, z_test=z_test, actions_test=test.actions,
             terminated_test=test.terminated)
    heads_file = CACHE / "heads" / f"control-{up}.pt"
    value_path = CACHE / "heads" / f"value-{_key(cfg, 'heads', up, 'head_iterations', 'value_iterations')}.pt"
    torch.save({**codec.state(), "head": head.state_dict(), "probe": probe.state_dict(), "value_path": str(value_path)}, heads_file)
    t = time.perf_counter()
    with parallel.Executor(jobs, pin=True) as workers:  # training: the train stage's kernels
        value_job = workers.submit(fit_value_job, (cfg, str(latents), str(heads_file), str(value_path)))
        trained = workers.map(train_sequence, [(cfg, m, s, up, str(latents)) for m in cfg.models for s in range(cfg.seeds)],
                              desc="pixels: sequence models")
        value_meta = value_job.result()
    heads_meta.update({("value_cached" if k == "cached" else k): v for k, v in value_meta.items() if k != "td_curve"})
    log.info(f"V: held-out TD error {value_meta['value_td_error']:.2f} steps")
    seconds["sequence_models_and_value"] = time.perf_counter() - t
    log.info(f"sequence models and V: {len(trained)} models trained or cached ({seconds['sequence_models_and_value']:.0f} s)")
    t = time.perf_counter()
    context = max(int(a.get("context", 1)) for a in cfg.arch.values())
    preds = {}
    for r in trained:
        err = predict_errors(load_sequence(r["path"]), probe, z_test, test.actions, test.states, context, cfg.predict_steps, cfg.predict_every)
        preds[(r["model"], r["seed"])] = {"valid_horizon": valid_horizon(err, params["horizon"]["threshold"]),
                                          **horizon_summary(err, params["horizon"]["threshold"], acrobot.DT, (0, 1, 5, 10, 20))}
    seconds["prediction"] = time.perf_counter() - t
    t = time.perf_counter()
    mpc = params["mpc"]
    episode_seeds = {c: [mpc["seed"] + i for i in range(cfg.privileged_episodes if c == "privileged" else cfg.episodes)] for c in cfg.costs}
    files = {(r["model"], r["seed"]): r["path"] for r in trained}
    controls = parallel.map(_control_one, [(cfg, m, s, c, files[(m, s)], str(heads_file), mpc["planner"], episode_seeds[c])
                                           for c in cfg.costs for m in cfg.models for s in range(cfg.seeds)], jobs,
                            desc="pixels: control")  # planning: the native kernels, as the mpc stage's
    seconds["control"] = time.perf_counter() - t
    log.info(f"control: {len(controls)} runs ({cfg.episodes} episodes each, {cfg.privileged_episodes} privileged) "
             f"({seconds['control']:.0f} s)")
    seconds["total"] = time.perf_counter() - tic
    summary = summarize_study(cfg, params, trained, preds, controls)
    whole = seconds["total"] + seconds["render"]  # the render is the frames stage's
    cached = [f"{r['model']} seed {r['seed']}" for r in trained if r["cached"]] + [
        name for name, hit in (("autoencoder", ae_meta.get("cached")), ("heads", heads_meta.get("cached")),
                               ("value", heads_meta.get("value_cached"))) if hit]
    summary["targets"]["whole_study"] = {"seconds": whole, "limit_seconds": WHOLE_STUDY_SECONDS, "met": whole <= WHOLE_STUDY_SECONDS,
                                         "cached": cached, "jobs": jobs, "render_workers": stage.get("workers")}
    summary.update({"frames": {"size": cfg.size, "train": int(train.frames.shape[0] * train.frames.shape[1]),
                               "test": int(test.frames.shape[0] * test.frames.shape[1]), "folder": str(frames),
                               "train_episodes": len(train), "test_episodes": len(test),
                               "terminal_episodes": {"train": int(train.terminated.any(1).sum()), "test": int(test.terminated.any(1).sum())},
                               "ms_per_frame": stage.get("ms_per_frame"), "render_workers": stage.get("workers"),
                               "by_start": counts},
                    "autoencoder": {k: v for k, v in ae_meta.items() if k != "val_curve"}, "heads": heads_meta, "seconds": seconds,
                    "jobs": jobs})
    summary["provenance"] = provenance.record(ENTRY, {"study": asdict(cfg), "planner": params["mpc"]["planner"], "stats": params["stats"],
                                                      "threshold": params["horizon"]["threshold"], "frames": frames_digest})
    write_json(out, summary)
    figures = _figures(codec, test, z_test, trained, controls, out.parent, cfg)
    log_run(params, cfg, summary, ae_meta, trained, [out, *figures], [Path(ae_meta["path"]), heads_file, value_path], codec, quick)
    return summary


def log_run(params: dict[str, Any], cfg: StudyConfig, summary: dict[str, Any], ae_meta: dict[str, Any], trained: Sequence[dict[str, Any]],
            files: Sequence[Path], models: Sequence[Path], codec: LatentCodec, quick: bool = False) -> None:
    """The study in MLflow: one run (tag ``nodempc.study: pixels``, under the pipeline execution of these params) with the
    settings, every controller's figures, the summary and figures as artifacts, child runs for the autoencoder and
    each sequence model seed with their validation curves and checkpoints, and the registered models (``register``).
    A smoke run (``quick``) is tagged ``nodempc.quick`` and registers nothing."""
    from nodempc import tracking

    tags = {"nodempc.study": "pixels", **({"nodempc.quick": "true"} if quick else {})}
    with tracking.stage_run("pixels", params, run_name="pixels smoke run" if quick else "pixels study", tags=tags) as run:
        run.log_params({f"pixels.{k}": v for k, v in asdict(cfg).items()})
        for key, e in summary.items():
            if isinstance(e, dict) and "success_rate" in e:
                run.log_metrics({f"pixels/{key.replace('@', ':')}/{k}": e[k] for k in ("success_rate", "mean_steps", "ms_per_action")})
        for m, e in summary["prediction"].items():
            run.log_metrics({f"pixels/{m}/valid_horizon_s": e["valid_horizon_s"]})
        for f in files:
            run.log_artifact(f)
        for f in models:
            run.log_artifact(f, "models")
        with run.child("autoencoder", {"nodempc.model": "autoencoder"}) as child:
            for it, loss in ae_meta.get("val_curve", []):
                child.log_metrics({"pixels/ae_val_loss": loss}, step=it)
        for r in trained:
            with run.child(f"{r['model']} seed {r['seed']}", {"nodempc.model": r["model"], "nodempc.seed": str(r["seed"])}) as child:
                for it, loss in r.get("val_curve", []):
                    child.log_metrics({"pixels/val_loss": loss}, step=it)
                child.log_artifact(r["path"], "model")
        if not quick:
            register(run.run_id, codec, trained)


def register(run_id: str, codec: LatentCodec, trained: Sequence[dict[str, Any]]) -> list[str]:
    """Each sequence model seed with the autoencoder as a registered pyfunc model that takes frames
    (``nodempc.studies.pixels_pyfunc``: frames and actions in, predicted frames out), ``nodempc-pixels-<model>``; returns the versions."""
    from nodempc.studies.pixels_pyfunc import example, save_bundle
    from nodempc.tracking.pyfuncs import Entry
    from nodempc.tracking.pyfuncs import register as register_pyfuncs

    code = Path(__file__).resolve().with_name("pixels_model.py")
    entries = []
    for r in trained:
        bundle = CACHE / "bundles" / f"{Path(r['path']).stem}-{r['model']}.pt"
        bundle.parent.mkdir(parents=True, exist_ok=True)
        model = load_sequence(r["path"])
        save_bundle(bundle, codec, r["model"], torch.load(r["path"], weights_only=True)["arch"], model)
        entries.append(Entry(f"nodempc-pixels-{r['model']}", f"pixels-{r['model']}-seed{r['seed']}", code, {"bundle": str(bundle)},
                             example(codec.autoencoder.size, min(2, model.context)),
                             {"nodempc.seed": str(r["seed"]), "nodempc.model": r["model"], "nodempc.val_loss": f"{r['best_val_loss']:.6g}"}))
    return register_pyfuncs(run_id, entries)


def summarize_study(cfg: StudyConfig, params: dict[str, Any], trained: Sequence[dict[str, Any]], preds: dict[tuple[str, int], dict[str, Any]],
                    controls: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """pixels.json's controllers, ``prediction``, ``training`` and ``targets`` (the contract the report reads)."""
    st = params["stats"]
    prediction: dict[str, Any] = {}
    horizons = {}
    for m in cfg.models:
        rows = [preds[(m, s)] for s in range(cfg.seeds)]
        horizons[m] = np.stack([r["valid_horizon"] for r in rows])
        prediction[m] = {"valid_horizon_s": float(np.mean([r["valid_horizon_s"] for r in rows])),
                         "valid_horizon_s_per_seed": [r["valid_horizon_s"] for r in rows], "seeds": len(rows),
                         "censored": float(np.mean([r["censored"] for r in rows])),
                         "angle_error_rad": {k.removeprefix("angle_error_"): float(np.mean([r[k] for r in rows])) for k in rows[0]
                                             if k.startswith("angle_error_")}}
    if "latent_ode" in cfg.models and len(cfg.models) > 1:
        vs = compare_models({"held_out": horizons}, "latent_ode", margin_fraction=st["equivalence_margin"], alpha=st["alpha"],
                            resamples=st["bootstrap"], seed=0)
        prediction["latent_ode"]["paired_vs"] = vs.get("held_out", {})
    entries: dict[str, Any] = {}
    for c in cfg.costs:
        family = {}
        for m in cfg.models:
            rows = sorted((r for r in controls if r["cost"] == c and r["model"] == m), key=lambda r: r["seed"])
            e = summarize_seeds([r["episodes"] for r in rows], [r["seed"] for r in rows])
            e.update({"ms_per_action": float(np.median([r["ms_per_action"] for r in rows])),
                      "render_ms_per_call": float(np.median([r["render_ms_per_call"] for r in rows])),
                      "privileged": c == "privileged", "knows": KNOWS[c], "cost": c, "seeds": e.pop("model_seeds", len(rows)),
                      "seconds": float(sum(r["seconds"] for r in rows))})
            family[m if c == "steps_to_go" else f"{m}@{c}"] = e
        vs_latent_ode(family, st)
        entries.update(family)
    training = [{k: r[k] for k in ("model", "seed", "best_iteration", "best_val_loss", "train_seconds", "cached")} for r in trained]
    return {**entries, "prediction": prediction, "training": training, "targets": targets(entries, cfg)}


def vs_latent_ode(family: dict[str, dict[str, Any]], st: dict[str, Any]) -> None:
    """Each other model of one cost against the latent ODE on the same episodes, over model seeds on both sides
    (``stats.between``: its steps minus the latent ODE's, lower is better; TOST within the margin of the latent ODE's mean
    steps), decided together with Holm's correction (``stats.decide``); stored as ``paired_vs_latent_ode``."""
    ref = next((k for k in family if k.partition("@")[0] == "latent_ode"), None)
    if ref is None:
        return
    steps = {k: np.asarray(e["outcomes"]["steps"], dtype=np.float64) for k, e in family.items()}
    margin = st["equivalence_margin"] * abs(float(steps[ref].mean()))
    others = [k for k in family if k != ref]
    comparisons = [stats.between(steps[k], steps[ref], margin, st["bootstrap"], [0, j], higher_is_better=False) for j, k in enumerate(others)]
    stats.decide(comparisons, st["alpha"])
    for k, c in zip(others, comparisons, strict=True):
        family[k]["paired_vs_latent_ode"] = {"mean_diff_steps": c.pop("mean_diff"), **c}


def targets(entries: dict[str, Any], cfg: StudyConfig) -> dict[str, Any]:
    """The issue's targets, measured."""
    headline = {m: entries[m]["success_rate"] for m in cfg.models if m in entries}
    out: dict[str, Any] = {}
    if headline:
        best = max(headline, key=headline.get)
        out["swing_up_from_pixels"] = {"model": best, "success_rate": headline[best], "met": headline[best] >= 0.9, "knows": KNOWS["steps_to_go"]}
    return out


def _figures(codec: LatentCodec, test: F.FrameEpisodes, z_test: np.ndarray, trained: Sequence[dict[str, Any]],
             controls: Sequence[dict[str, Any]], folder: Path, cfg: StudyConfig) -> list[Path]:
    from nodempc.report.pixels import prediction_strip, swing_up_gif

    ep = int(np.argmax(np.ptp(acrobot.tip_height(test.states), axis=1)))
    first = {r["model"]: r for r in trained if r["seed"] == 0}
    context = max(int(a.get("context", 1)) for a in cfg.arch.values())
    rows = {}
    with torch.no_grad():
        for m, r in first.items():
            model = load_sequence(r["path"])
            c = min(context, model.context)
            zc = torch.as_tensor(z_test[ep : ep + 1, context - c : context])
            hist = torch.as_tensor(test.actions[ep : ep + 1, context - c : context - 1])
            belief = model.filter(zc, torch.ones(zc.shape[:2], dtype=torch.bool), hist)
            pred = model.predict(belief, torch.as_tensor(test.actions[ep : ep + 1, context - 1 : context - 1 + 20]))
            rows[m] = codec.decode(pred[0])
    truth = test.frames[ep, context : context + 20]
    recon = codec.decode(torch.as_tensor(z_test[ep, context : context + 20]))
    figures = [folder / "pixels-prediction.png"]
    prediction_strip(truth, recon, rows, figures[0])
    run = next((r for r in controls if "frames" in r and r["cost"] == "steps_to_go"), None)
    if run is not None:
        figures.append(folder / "pixels-swing-up.gif")
        swing_up_gif(run["frames"], run["belief_frames"], figures[-1])
    return figures


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m nodempc.studies.pixels", description=__doc__.split("\n")[0])
    parser.add_argument("command", choices=["run"])
    parser.add_argument("--jobs", type=int, default=2, help="processes (one torch thread each)")
    parser.add_argument("--quick", action="store_true", help="a smoke run (tiny settings) into --out")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--studies", type=Path, default=Path("presets/studies.yaml"), help="the file of the study's settings (entry pixels)")
    args = parser.parse_args(argv)
    logs("pixels")
    from nodempc.config import load_params

    params = load_params("params.yaml").model_dump(mode="json")
    cfg = load_config(args.studies, quick=args.quick)
    out = args.out or (CACHE / "quick.json" if args.quick else SUMMARY)
    try:
        summary = run(cfg, params, args.jobs, out, quick=args.quick)
    except DataError as err:
        raise SystemExit(f"pixels: {err} (the frames stage writes them: `dvc repro {FRAMES_STAGE}`)") from None
    print(json.dumps(summary["targets"], indent=1))


if __name__ == "__main__":
    kernels.pin_process()  # the autoencoder and heads train in this process: the train stage's kernels from its start
    main()
