"""The model-based RL loop: only Gymnasium's resets and the agent's actions, data that grows by what it collects."""

import numpy as np

from nodempc import acrobot
from nodempc.config import CostParams, PlannerParams
from nodempc.control import run_episodes
from nodempc.data import to_windows
from nodempc.mbrl import EpsilonGreedy, LoopConfig, episodes_table, run_loop
from nodempc.planning import RandomController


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
