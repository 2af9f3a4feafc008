"""The plant-generic wings (codec, NODE prior, GaussianCEM, PlantDynamics, the episode runner) and the cross-plant study."""

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml
from conftest import ROOT

from nodempc.config import load_params, parse_params
from nodempc.data import plant_data
from nodempc.data.codec import Codec, state_features
from nodempc.models import build_model
from nodempc.models.training import load_checkpoint, save_checkpoint
from nodempc.planning.episodes import Episode, run_episodes, summarize_seeds
from nodempc.planning.mpc import MPCController, PlantDynamics
from nodempc.planning.optimizers import CEM, GaussianCEM, colored_noise
from nodempc.planning.plant_goals import COSTS, SUCCESS
from nodempc.plants import cartpole, mountain_car, pendulum
from nodempc.plants.settings import DEFAULTS
from nodempc.studies import plants as study

PLANTS = (pendulum, cartpole, mountain_car)


@pytest.mark.parametrize("plant", PLANTS, ids=lambda p: p.NAME)
def test_codec_layout_follows_the_plant(plant):
    action_input = "continuous" if plant.ACTION_KIND == "continuous" else "onehot"
    codec = Codec(plant=plant.NAME, action_input=action_input)
    assert codec.state_dim == plant.STATE_DIM
    assert codec.feature_dim == plant.STATE_DIM + len(plant.ANGLES)
    assert codec.input_dim == codec.feature_dim + (1 if action_input == "continuous" else plant.N_ACTIONS)
    x = torch.tensor(np.array([plant.STATE_HIGH * 0.3]), dtype=torch.float64)
    feats = state_features(x, "trig", plant)
    for k, i in enumerate(plant.ANGLES):  # cos, sin of each angle first
        assert torch.allclose(feats[0, 2 * k : 2 * k + 2], torch.stack([x[0, i].cos(), x[0, i].sin()]))
    with pytest.raises(ValueError, match="does not fit"):
        Codec(plant=plant.NAME, action_input="index" if action_input == "continuous" else "continuous")


def test_pendulum_models_take_a_real_torque_and_round_trip(tmp_path):
    codec = Codec(plant="pendulum", action_input="continuous")
    states = torch.tensor([[0.5, 1.0], [0.5, 1.0]])
    for name, arch in [("mlp", {}), ("gru", {"window": 4}), ("node", {})]:
        model = build_model(name, codec, **arch)
        assert model.dt == pendulum.DT
        torch.nn.init.normal_(list(model.parameters())[-2], std=0.1)  # the last layer starts near zero
        nxt, _ = model.step(states, torch.tensor([-2.0, 2.0]))
        assert nxt.shape == (2, 2) and not torch.equal(nxt[0], nxt[1])  # the torque is an input
        save_checkpoint(tmp_path / f"{name}.pt", name, model, arch, {})
        back, payload = load_checkpoint(tmp_path / f"{name}.pt")
        assert payload["codec"]["plant"] == "pendulum" and back.codec.plant is pendulum
        assert torch.equal(back.step(states, torch.tensor([-2.0, 2.0]))[0], nxt)


def test_node_mechanical_prior_on_cartpoles_interleaved_state():
    model = build_model("node", Codec(plant="cartpole"))
    y = torch.tensor([[0.1, 0.2, 0.03, 0.4]])
    model.field.actions = torch.tensor([1])
    rate = model.field(None, y)
    assert torch.equal(rate[0, [0, 2]], y[0, [1, 3]])  # d(x)/dt = x_dot, d(theta)/dt = theta_dot, exactly


@pytest.mark.parametrize("plant", PLANTS, ids=lambda p: p.NAME)
def test_plant_dynamics_is_the_plant(plant):
    rng = np.random.default_rng(0)
    x = rng.uniform(plant.STATE_LOW * 0.5, plant.STATE_HIGH * 0.5, size=(16, plant.STATE_DIM))
    a = rng.uniform(-2, 2, 16) if plant.ACTION_KIND == "continuous" else rng.integers(0, plant.N_ACTIONS, 16)
    out, _ = PlantDynamics(plant).step(torch.as_tensor(x), torch.as_tensor(a))
    np.testing.assert_allclose(out.numpy(), plant.wrap_and_clip(plant.step(x, a)), rtol=0, atol=1e-12)


def test_gaussian_cem_finds_a_target_inside_the_box():
    target = torch.linspace(-1.5, 1.5, 6, dtype=torch.float64)
    opt = GaussianCEM(64, 6, 0.1, 0.9, -2.0, 2.0, init_std=1.0)
    dist = opt.initial(2, 6)
    res = opt.optimize(lambda s: ((s - target) ** 2).sum(-1), dist, [torch.Generator().manual_seed(k) for k in (0, 1)])
    assert res.best.shape == (2, 6) and res.best.dtype == torch.float64
    assert float(((res.best - target) ** 2).sum(-1).max()) < 0.05
    far = GaussianCEM(16, 2, 0.25, 0.5, -1.0, 1.0).optimize(lambda s: -s.sum(-1), opt.initial(1, 3), [torch.Generator().manual_seed(0)])
    assert float(far.best.max()) <= 1.0  # draws are clipped to the box
    again = opt.optimize(lambda s: ((s - target) ** 2).sum(-1), dist, [torch.Generator().manual_seed(k) for k in (0, 1)])
    assert torch.equal(again.best, res.best)  # each problem replays from its generator


def test_colored_noise_has_unit_variance_and_red_spectrum():
    g = torch.Generator().manual_seed(0)
    white, red = colored_noise(0.0, 4000, 32, g), colored_noise(2.0, 4000, 32, g)
    assert abs(float(red.var()) - 1.0) < 0.05 and abs(float(white.var()) - 1.0) < 0.05
    lag1 = lambda x: float((x[:, 1:] * x[:, :-1]).mean() / x.var())  # noqa: E731
    assert lag1(red) > 0.7 > 0.1 > abs(lag1(white))


@pytest.mark.parametrize("plant", PLANTS, ids=lambda p: p.NAME)
def test_the_oracle_runs_the_real_environment(plant):
    """run_episodes steps the plant's Gymnasium env; its recorded states are the plant's own steps of the actions it took."""
    opt = GaussianCEM(16, 2, 0.25, 0.7, -2, 2) if plant is pendulum else CEM(16, 2, 0.25, 0.7, 0.05)
    controller = MPCController(PlantDynamics(plant), COSTS[plant.NAME], opt, 5, n_actions=max(plant.N_ACTIONS, 1))
    ep = run_episodes(controller, [3], max_steps=12, plant=plant)[0]
    assert ep.steps == 12 and ep.actions.dtype == (np.float64 if plant is pendulum else np.int64)
    replay = [ep.states[0]]
    for a in ep.actions:
        replay.append(plant.step(replay[-1], np.float32(a) if plant is pendulum else a))
    np.testing.assert_allclose(ep.states, np.array(replay), rtol=0, atol=1e-9)
    assert isinstance(SUCCESS[plant.NAME](ep), bool)
    env = gym.make(plant.ENV_ID)
    first, _ = env.reset(seed=3)
    np.testing.assert_allclose(plant.state_from_observation(first), ep.states[0], atol=1e-6)


def test_collect_is_seeded_and_ends_at_termination():
    s = DEFAULTS["cartpole"]
    a, b = plant_data.collect(cartpole, s, 0), plant_data.collect(cartpole, s, 0)
    assert all(np.array_equal(x, y) for x, y in zip(a.states, b.states, strict=True))
    for states, actions in zip(a.states, a.actions, strict=True):
        ended = cartpole.is_terminal(states[1:])
        assert len(states) == len(actions) + 1
        assert not ended[:-1].any()  # only the last state may terminate
    train, test = plant_data.split(a, 0.2, 0)
    assert len(train.states) + len(test.states) == len(a.states) and len(test.states) == round(0.2 * len(a.states))
    w = plant_data.windows(train, 8, cartpole.DT)
    assert w[0].shape[1:] == (9, 4) and w[1].shape[1] == 8


def test_config_errors_name_the_key(tmp_path):
    params = load_params(ROOT / "params.yaml")
    f = tmp_path / "studies.yaml"
    f.write_text(yaml.safe_dump({"plants": {"study": {"cartpole": {"iterations": 3}}}}))
    with pytest.raises(SystemExit, match=r"plants.study: unknown keys \['cartpole'\].*params.yaml's plants.<plant>"):
        study.load_config(params, f)
    f.write_text(yaml.safe_dump({"plants": {"study": {"plants": ["acrobot"]}}}))
    with pytest.raises(SystemExit, match="root pipeline"):
        study.load_config(params, f)
    f.write_text(yaml.safe_dump({"plants": {"study": {"seeds": 2}}}))
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    raw["plants"]["mountain_car"] = {"planner": {"horizon": 9}}
    cfg = study.load_config(parse_params(raw), f)
    assert cfg.seeds == 2 and cfg.settings["mountain_car"].planner["horizon"] == 9
    assert cfg.settings["mountain_car"].planner["samples"] == DEFAULTS["mountain_car"].planner["samples"]
    assert (cfg.episodes, cfg.episode_seed, cfg.data_seed) == (params.mpc.episodes, params.mpc.seed, params.seed)  # the pipeline's


def test_a_plants_own_success_test_counts_in_the_summary():
    def ep(seed, steps, terminated):
        return Episode(seed, np.zeros((steps + 1, 2)), np.zeros(steps, dtype=np.int64), float(steps), terminated)

    by_seed = [[ep(0, 500, False), ep(1, 20, True)], [ep(0, 500, False), ep(1, 500, False)]]
    balanced = lambda e: e.steps >= 500 and not e.terminated  # noqa: E731 (CartPole's test)
    s = summarize_seeds(by_seed, [0, 1], success=balanced)
    assert s["outcomes"]["success"] == [[True, False], [True, True]] and s["outcomes"]["terminated"] == [[False, True], [False, False]]
    assert s["success_rate"] == 0.75 and [d["success_rate"] for d in s["per_seed"]] == [0.5, 1.0]
    assert summarize_seeds(by_seed, [0, 1])["success_rate"] == 0.25  # Acrobot's: terminated


def test_the_study_trains_the_node_without_its_prior_beside_the_node(tmp_path):
    s = replace(DEFAULTS["pendulum"], episodes=12, episode_length=20, iterations=5, batch_size=16)
    train, test = plant_data.split(plant_data.collect(pendulum, s, 0), 0.2, 0)
    rows = {m: study.train_one((m, "pendulum", s, train, test, 0, 1, tmp_path / m)) for m in ("node", "node_free")}
    assert rows["node_free"]["model"] == "node_free"
    archs = {m: load_checkpoint(r["path"])[0] for m, r in rows.items()}
    assert archs["node"].field.mechanical_prior and not archs["node_free"].field.mechanical_prior
    assert study.acrobot_row.__doc__ and "node_free" not in study.PIPELINE_MODELS
