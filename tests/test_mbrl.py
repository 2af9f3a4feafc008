"""The model-based RL loop: only Gymnasium's resets and the agent's actions, each seed its own data, the pipeline's fitting."""

import math

import numpy as np
import pytest
import torch

from nodempc.config import CostParams, PlannerParams, load_params
from nodempc.data import to_windows
from nodempc.models.fit import CodecConfig
from nodempc.models.training import TrainConfig
from nodempc.planning import RandomController
from nodempc.planning.episodes import run_episodes
from nodempc.plants import acrobot
from nodempc.report import loop as report_loop
from nodempc.studies.mbrl import (
    EpsilonGreedy,
    Fitting,
    LoopConfig,
    collect_seeds,
    episodes_table,
    fit_round,
    parse_settings,
    run_loop,
    summarize_seeds,
)

TINY = dict(initial_transitions=40, initial_episode_length=20, rounds=1, episodes_per_round=2, collect_max_steps=20, iterations_first=20,
            iterations_per_round=10, eval_episodes=2, eval_max_steps=15, val_fraction=0.3)
PLANNER = PlannerParams(horizon=4, samples=16, iterations=1)


def _fitting() -> Fitting:
    arch = {"hidden": [16], "activation": "silu"}
    return Fitting(arch, CodecConfig(), TrainConfig(batch_size=32, eval_every=5, log_every=5), 1)


class _Zero:
    def reset(self, seeds):
        pass

    def observe(self, states, actions, idx=None):
        pass

    def act(self, states, idx=None):
        return np.zeros(len(states), dtype=np.int64)


def test_episodes_become_transitions_of_the_plant_and_epsilon_explores():
    episodes = run_episodes(RandomController(0), [1, 2], max_steps=15)
    table = episodes_table(episodes, [4, 7])
    assert table.num_rows == 30 and set(table["start"].to_pylist()) == {"reset"} and set(table["episode"].to_pylist()) == {4, 7}
    s, a, dts = to_windows(table, 1)
    np.testing.assert_allclose(acrobot.step(s[:, 0], a[:, 0]), s[:, 1], atol=1e-10)
    greedy = run_episodes(EpsilonGreedy(_Zero(), 0.0, 0), [3], max_steps=30)[0]
    explored = run_episodes(EpsilonGreedy(_Zero(), 0.5, 0), [3], max_steps=30)[0]
    assert (greedy.actions == 0).all() and 5 < (explored.actions != 0).sum() < 25


def test_each_loop_seed_draws_its_own_data_apart_from_the_evaluation_and_keeps_its_validation_episodes():
    runs = [run_loop(LoopConfig(model="mlp", seed=s, **TINY), _fitting(), PLANNER, CostParams()) for s in (0, 1)]
    assert runs[0]["initial_data_digest"] != runs[1]["initial_data_digest"]
    assert not set(collect_seeds(LoopConfig(seed=0))) & set(collect_seeds(LoopConfig(seed=1)))
    params = load_params()
    reserved = set(range(params.mpc.seed, params.mpc.seed + params.mpc.episodes))
    assert not reserved & set(collect_seeds(LoopConfig(seed=0)))
    for out in runs:
        first, second = out["rounds"]
        assert first["transitions"] == 40 and 40 < second["transitions"] <= 80  # two random episodes, then two MPC episodes
        assert set(first["validation_episodes"]) <= set(second["validation_episodes"])  # assigned once, kept
        assert first["validation_episodes"] and len(first["validation_episodes"]) < 2  # at least one on each side
        assert len(second["episode_steps"]) == 2 and out["config"]["knows"] == "shaping"
        for r in out["rounds"]:
            assert 0 <= r["success_rate"] <= 1 and 1 <= r["mean_steps"] <= 15 and -15 <= r["mean_return"] <= 0
    again = run_loop(LoopConfig(model="mlp", seed=0, **TINY), _fitting(), PLANNER, CostParams())
    assert again["rounds"][1]["episode_steps"] == runs[0]["rounds"][1]["episode_steps"]  # the same seed, the same loop
    entry = summarize_seeds(runs)
    assert entry["knows"] == "shaping" and entry["seeds"] == 2 and "resets" in entry["data"]


def test_the_loop_trains_with_the_pipelines_codec_and_optimiser_params():
    params = load_params()
    fit = Fitting.from_params(params, "node")
    common = params.train.common
    assert (fit.codec.features, fit.codec.target, fit.codec.action_input, fit.codec.wrap_outputs) == (
        common.features, common.target, common.action_input, common.wrap_outputs)
    assert fit.train.lr == (params.train.node.lr or common.lr) and fit.train.batch_size == common.batch_size
    assert fit.arch["hidden"] == params.train.node.hidden and Fitting.from_params(params, "gru").gru_window == params.train.gru.window


def test_ensemble_members_are_bootstrapped_apart_and_warm_started():
    cfg = LoopConfig(model="mlp", members=2, **TINY)
    episodes = run_episodes(RandomController(0), [1, 2, 3], max_steps=20)
    fit_t, val_t = episodes_table(episodes[:2], [0, 1]), episodes_table(episodes[2:], [2])
    members, loss = fit_round(None, fit_t, val_t, _fitting(), cfg, 20, [0, 1])
    x, a = torch.zeros(3, 4), torch.tensor([0, 1, 2])
    with torch.no_grad():
        assert len(members) == 2 and not torch.equal(members[0].step(x, a)[0], members[1].step(x, a)[0]) and loss > 0
    warm, _ = fit_round(members, fit_t, val_t, _fitting(), cfg, 1, [0, 1])  # one step from the members' weights
    cold, _ = fit_round(None, fit_t, val_t, _fitting(), cfg, 1, [0, 1])
    with torch.no_grad():
        assert (warm[0].step(x, a)[0] - members[0].step(x, a)[0]).abs().max() < (cold[0].step(x, a)[0] - members[0].step(x, a)[0]).abs().max()
    assert cfg.key == "mlp_x2" and LoopConfig(model="node", rounds=0, initial_transitions=500).entry == "node@500"
    assert LoopConfig(model="node", knows="physics").key == "node-physics" and LoopConfig(model="gru").entry == "gru"


def test_settings_are_typed_and_a_physics_loop_needs_a_physics_cost():
    import argparse

    parser = argparse.ArgumentParser()
    assert parse_settings(["epsilon=0.3", "episodes_per_round=4"], parser) == {"epsilon": 0.3, "episodes_per_round": 4}
    with pytest.raises(SystemExit):
        parse_settings(["seed=3"], parser)
    with pytest.raises(ValueError, match="uses no physics"):
        run_loop(LoopConfig(model="mlp", knows="physics", **TINY), _fitting(), PLANNER, CostParams(kind="height"))


def _curve(*points, steps=None):
    return [{"transitions": n, "success_rate": sr, "mean_return": r, "mean_steps": -r, **({"episode_steps": steps(n)} if steps else {})}
            for n, sr, r in points]


def test_the_report_reads_each_seed_at_its_budget_and_leaves_a_run_cut_short_empty():
    cfg = LoopConfig().__dict__
    a = _curve((100, 0.5, -300), (450, 1.0, -85), (900, 1.0, -78), (1900, 1.0, -69))
    b = _curve((100, 0.0, -500), (600, 0.9, -90), (1100, 1.0, -79), (2100, 1.0, -70))
    assert report_loop.at_budget(a, 1000)["transitions"] == 900 and report_loop.at_budget(b, 99) is None
    assert report_loop.first_reaching(a, 0.95, -80) == 900 and report_loop.first_reaching(b, 0.95, -69) is None
    short = {**cfg, "rounds": 1}
    mbrl = {"node": {"per_seed": [{"rounds": a, "config": cfg}, {"rounds": b, "config": cfg}], "rounds": a, "knows": "shaping"},
            "node_x5": {"per_seed": [{"rounds": a[:2], "config": short}], "rounds": a[:2], "knows": "shaping"}}
    dqn = {"dqn_low": {"per_seed": [{"seed": 0, "rounds": _curve((500, 0.0, -500), (1000, 0.1, -480))}], "knows": "reward",
                       "rounds": _curve((500, 0.0, -500)), "transitions_to_95": None, "protocol": {"steps": 1000, "eval_seeds": [1000, 1019]}}}
    cs = report_loop.curves(mbrl, dqn)
    assert list(cs) == ["node", "node_x5", "dqn_low"] and cs["node"]["reach"] == [math.inf, math.inf] and cs["node_x5"]["reach"] == [450]
    assert report_loop.budget_cell(cs["node"], 1000) == "95%, -84 [-160, -8] @750"
    assert report_loop.budget_cell(cs["node_x5"], 250) == "50%, -300 @100" and report_loop.budget_cell(cs["node_x5"], 500) == ""
    assert report_loop.budget_cell(cs["dqn_low"], 1000) == "10%, -480 @1,000" and report_loop.budget_cell(cs["dqn_low"], 2000) == ""
    text = "\n".join(report_loop.section(mbrl, dqn, "figures/mbrl.png"))
    assert "| `node_x5` | shaping | 1 | 50%, -300 @100 |  |  |" in text and "**older code** (no provenance)" in text
    assert report_loop.section(None, dqn, None) == []


def test_loops_are_held_against_the_low_budget_agents_over_seeds():
    cfg = LoopConfig().__dict__
    fast = [{"rounds": _curve((500, 1.0, -80), steps=lambda _n, k=k: [80 + k, 82, 79 + k]), "config": cfg} for k in range(3)]
    slow = [{"seed": k, "rounds": _curve((500, 0.2, -400), steps=lambda _n, k=k: [400 + 5 * k, 420, 390])} for k in range(3)]
    mbrl = {"node": {"per_seed": fast, "rounds": fast[0]["rounds"], "knows": "shaping"}}
    dqn = {"dqn_low": {"per_seed": slow, "rounds": slow[0]["rounds"], "knows": "reward", "protocol": {"steps": 500}}}
    family = report_loop.versus_model_free(report_loop.curves(mbrl, dqn), 0.02, 0.05, resamples=200)
    assert [(c["budget"], c["loop"], c["peer"]) for c in family] == [(500, "node", "dqn_low")]  # 1,000 and 2,000: DQN stopped at 500
    assert family[0]["verdict"] == "better" and family[0]["seed_level"]["n"] == 3 and family[0]["seed_level"]["n_other"] == 3


def test_an_ensemble_is_compared_with_its_single_model_on_the_same_seeds_and_episodes():
    def entry(seed_steps):
        return {"per_seed": [{"config": {"seed": s}, "rounds": [{"episode_steps": steps}]} for s, steps in seed_steps.items()]}

    single = entry({0: [100, 120, 80], 1: [90, 100, 110]})
    ensemble = entry({1: [80, 90, 100], 0: [90, 110, 70]})  # 10 steps fewer on every (seed, episode), listed in another order
    p = report_loop.ensemble_vs_single(ensemble, single)
    assert p["mean_diff_steps"] == -10.0 and p["n"] == 3 and p["verdict"] == "better" and p["seed_level"]["n"] == 2
    assert report_loop.ensemble_vs_single(entry({0: [1, 2, 3]}), entry({1: [1, 2, 3]})) is None  # no common seed


def test_a_loop_that_knows_only_the_reward_learns_its_own_value_each_round():
    cfg = LoopConfig(model="mlp", knows="reward", value_iterations_first=30, value_iterations_per_round=10, **TINY)
    out = run_loop(cfg, _fitting(), PLANNER, CostParams())
    assert cfg.key == "mlp-reward" and [r["round"] for r in out["rounds"]] == [0, 1]
    assert all(np.isfinite(r["value_td_error"]) for r in out["rounds"])  # a value fitted on the loop's own transitions, each round
    assert out["initial_data_digest"] == run_loop(LoopConfig(model="mlp", **TINY), _fitting(), PLANNER, CostParams())["initial_data_digest"]
