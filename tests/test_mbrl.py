"""The model-based RL loop: only Gymnasium's resets and the agent's actions, data that grows by what it collects."""

import numpy as np
import torch

from nodempc.config import CostParams, PlannerParams
from nodempc.data import to_windows
from nodempc.planning import RandomController
from nodempc.planning.episodes import run_episodes
from nodempc.plants import acrobot
from nodempc.report import datasize as report_data
from nodempc.studies.mbrl import EpsilonGreedy, LoopConfig, episodes_table, fit_members, run_loop


class _Zero:
    def reset(self, seeds):
        pass

    def observe(self, states, actions, idx=None):
        pass

    def act(self, states, idx=None):
        return np.zeros(len(states), dtype=np.int64)


def test_episodes_become_transitions_of_the_plant_and_epsilon_explores():
    episodes = run_episodes(RandomController(0), [1, 2], max_steps=15)
    table = episodes_table(episodes)
    assert table.num_rows == 30 and set(table["start"].to_pylist()) == {"reset"}
    s, a, dts = to_windows(table, 1)
    np.testing.assert_allclose(acrobot.step(s[:, 0], a[:, 0]), s[:, 1], atol=1e-10)
    greedy = run_episodes(EpsilonGreedy(_Zero(), 0.0, 0), [3], max_steps=30)[0]
    explored = run_episodes(EpsilonGreedy(_Zero(), 0.5, 0), [3], max_steps=30)[0]
    assert (greedy.actions == 0).all() and 5 < (explored.actions != 0).sum() < 25


def test_the_loop_counts_only_the_transitions_it_collects():
    cfg = LoopConfig(model="mlp", initial_transitions=40, initial_episode_length=20, rounds=1, episodes_per_round=1,
                     collect_max_steps=20, iterations_first=20, iterations_per_round=10, batch_size=32, eval_episodes=2, eval_max_steps=15)
    planner = PlannerParams(horizon=4, samples=16, iterations=1)
    out = run_loop(cfg, {"hidden": [16]}, planner, CostParams())
    first, second = out["rounds"]
    assert first["transitions"] == 40 and 40 < second["transitions"] <= 60  # two random episodes, then one MPC episode
    for r in out["rounds"]:
        assert 0 <= r["success_rate"] <= 1 and 1 <= r["mean_steps"] <= 15 and -15 <= r["mean_return"] <= 0


def test_ensemble_members_are_bootstrapped_apart_and_the_loop_plans_with_them():
    cfg = LoopConfig(model="mlp", members=2, initial_transitions=40, initial_episode_length=20, rounds=1, episodes_per_round=1,
                     collect_max_steps=20, iterations_first=20, iterations_per_round=10, batch_size=32, eval_episodes=2, eval_max_steps=15)
    table = episodes_table(run_episodes(RandomController(0), [1, 2, 3], max_steps=20))
    members, loss = fit_members(None, table, {"hidden": [16]}, cfg, 20, 0)
    x = torch.zeros(3, 4)
    a = torch.tensor([0, 1, 2])
    with torch.no_grad():
        assert len(members) == 2 and not torch.equal(members[0].step(x, a)[0], members[1].step(x, a)[0]) and loss > 0
    out = run_loop(cfg, {"hidden": [16]}, PlannerParams(horizon=4, samples=16, iterations=1), CostParams())
    assert LoopConfig(model="node", rounds=0, initial_transitions=500).entry == "node@500" and LoopConfig(model="gru").entry == "gru"
    assert cfg.key == "mlp_x2" and cfg.entry == "mlp_x2" and [r["transitions"] for r in out["rounds"]][0] == 40 and out["config"]["members"] == 2


def test_the_report_reads_each_seed_at_its_budget_and_its_first_target():
    def curve(*points):
        return [{"transitions": n, "success_rate": sr, "mean_return": r, "mean_steps": -r} for n, sr, r in points]

    a = curve((100, 0.5, -300), (450, 1.0, -85), (900, 1.0, -78), (1900, 1.0, -69))
    b = curve((100, 0.0, -500), (600, 0.9, -90), (1100, 1.0, -79), (2100, 1.0, -70))
    assert report_data.at_budget(a, 1000)["transitions"] == 900 and report_data.at_budget(b, 99) is None
    assert report_data.first_reaching(a, 0.95, -80) == 900 and report_data.first_reaching(b, 0.95, -80) == 1100
    assert report_data.first_reaching(b, 0.95, -69) is None
    mbrl = {"node": {"per_seed": [{"rounds": a, "config": LoopConfig().__dict__}, {"rounds": b, "config": LoopConfig().__dict__}],
                     "rounds": a}}
    dqn = {"dqn": {"per_seed": [{"seed": 0, "rounds": curve((500, 0.0, -500), (1000, 0.1, -480), (2000, 0.2, -450))}],
                   "rounds": curve((500, 0.0, -500)), "transitions_to_95": None, "protocol": {"eval_seeds": [1000, 1019]}}}
    text = "\n".join(report_data.mbrl_section(mbrl, dqn, "figures/mbrl.png"))
    assert "| node | 2 | 50%, -292.5 (at 275) | 95%, -84.0 (at 750) | 100%, -74.0 (at 1,500) | 900 / 1,100 | 1,900 / 2,100 |" in text
    assert "| dqn | 1 | 0%, -500.0 (at 500) | 10%, -480.0 (at 1,000) | 20%, -450.0 (at 2,000) | never | never |" in text
    assert list(report_data.loop_curves(mbrl, dqn)) == ["node", "dqn"] and report_data.mbrl_section(None, dqn, None) == []


def test_an_ensemble_is_compared_with_its_single_model_on_the_same_seeds_and_episodes():
    def entry(seed_steps):
        return {"per_seed": [{"config": {"seed": s}, "rounds": [{"episode_steps": steps}]} for s, steps in seed_steps.items()]}

    single = entry({0: [100, 120, 80], 1: [90, 100, 110]})
    ensemble = entry({1: [80, 90, 100], 0: [90, 110, 70]})  # 10 steps fewer on every (seed, episode), listed in another order
    p = report_data.ensemble_vs_single(ensemble, single)
    assert p["mean_diff_steps"] == -10.0 and p["n"] == 3 and p["verdict"] == "better" and p["seed_level"]["n"] == 2
    assert report_data.ensemble_vs_single(entry({0: [1, 2, 3]}), entry({1: [1, 2, 3]})) is None  # no common seed
