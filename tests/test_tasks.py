"""Tasks (src/nodempc/planning/tasks/): the plant through the line, goals that end episodes, task costs, params errors, summaries."""

import copy

import numpy as np
import pytest
import torch

from nodempc.config import ParamsError, parse_params
from nodempc.planning import PlannerParams, make_controller, make_cost, tasks
from nodempc.planning.costs import alive_mask
from nodempc.planning.episodes import run_episodes
from nodempc.planning.tasks import summary
from nodempc.plants import acrobot

SMALL = PlannerParams(horizon=6, samples=30, iterations=2)


def _params(**tasks_over):
    raw = {"tasks": copy.deepcopy(tasks_over)}
    return parse_params(raw)


class Scripted:
    """Plays a fixed action sequence per episode (no planning)."""

    def __init__(self, actions):
        self.actions, self.t = np.asarray(actions), {}

    def reset(self, seeds):
        self.t = {i: 0 for i in range(len(seeds))}

    def observe(self, states, actions, idx=None):
        pass

    def act(self, states, idx=None):
        rows = range(len(states)) if idx is None else idx
        out = []
        for i in rows:
            out.append(int(self.actions[self.t[i] % len(self.actions)]))
            self.t[i] += 1
        return np.array(out)


def test_the_plant_runs_through_the_line_with_gymnasiums_own_equations():
    """Stepping Acrobot-v1 on after ``terminated`` (line_ends=False) follows acrobot.step, which equals env.step."""
    pump = [2] * 4 + [0] * 4  # a bang-bang pump that passes the line from energetic starts
    start = tasks.energetic_start(15.0, 25.0)
    eps = run_episodes(Scripted(pump), [3, 4, 5], max_steps=120, start=start, line_ends=False)
    assert any(e.terminated for e in eps)  # some passed the line ...
    for e in eps:
        assert e.steps == 120  # ... and every episode ran to its cap
        assert np.allclose(e.states[0], start(e.seed))
        np.testing.assert_allclose(acrobot.step(e.states[:-1], e.actions), e.states[1:], rtol=0, atol=1e-12)  # step by step
    crossed = [e for e in eps if e.terminated]
    first_up = [int(np.argmax(acrobot.is_terminal(e.states))) for e in crossed]
    assert all(k < e.steps for k, e in zip(first_up, crossed, strict=True))
    # The same episode with the line ending it stops there: the first state above the line is its last.
    ended = run_episodes(Scripted(pump), [crossed[0].seed], max_steps=120, start=start)[0]
    assert ended.terminated and ended.steps == first_up[0]
    np.testing.assert_array_equal(ended.states, crossed[0].states[: ended.steps + 1])


def test_until_ends_each_episode_at_its_first_state_meeting_the_goal():
    goal = lambda x: acrobot.tip_height(x) > -1.7  # noqa: E731
    eps = run_episodes(Scripted([2] * 5 + [0] * 5), [0, 1, 2], max_steps=200, until=goal, line_ends=False)  # pumps to ~-1.5 m
    for e in eps:
        assert e.reached and goal(e.states[-1:])[0] and not goal(e.states[1:-1]).any()
    capped = run_episodes(Scripted([1]), [0], max_steps=7, until=goal, line_ends=False)[0]
    assert not capped.reached and capped.steps == 7  # no torque from rest: never there, the cap ends it


def test_swing_up_is_the_mpc_stages_task():
    p = parse_params({})
    task = tasks.build("swing_up", p)
    s = torch.rand(5, 7, 4, dtype=torch.float64) * 4 - 2
    torch.testing.assert_close(task.cost(s, torch.zeros(5, 7, dtype=torch.long)), make_cost("hybrid")(s))
    assert (task.horizon, task.max_steps, task.start, task.until, task.line_ends) == (15, 500, "reset", None, True)
    box = parse_params({"mpc": {"start": "box"}})
    assert tasks.build("swing_up", box).start == tasks.build("low_effort", box).start == "box"  # the same episodes


def test_low_effort_charges_torque_until_the_line():
    task = tasks.build("low_effort", _params(low_effort={"effort_weight": 0.5}))
    base = make_cost("hybrid")
    s = torch.zeros(3, 4, 4, dtype=torch.float64)  # hanging: never at the line
    a = torch.tensor([[1, 1, 1, 1], [0, 1, 2, 1], [0, 2, 0, 2]])  # 0, 2 and 4 steps of torque
    torch.testing.assert_close(task.cost(s, a) - base(s), torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64))
    up = s.clone()
    up[:, 1:, 0] = np.pi  # the second action reaches the line: the first two are paid, none after
    torch.testing.assert_close(task.cost(up, a) - base(up), torch.tensor([0.0, 0.5, 1.0], dtype=torch.float64))


def test_goal_costs_are_absorbing_and_stay_up_is_not():
    p = parse_params({})
    s = torch.zeros(1, 6, 4, dtype=torch.float64)
    s[0, 3:, 0] = np.pi  # upright from step 3: tip at 2 m, every goal above met
    a = torch.ones(1, 6, dtype=torch.long)
    tip = tasks.build("tip_height", p)
    assert float(tip.cost(s, a)) > 0
    assert alive_mask(s, acrobot.tip_height(s) > 1.5)[0].tolist() == [1, 1, 1, 0, 0, 0]
    after = s.clone()
    after[0, 4:, 0] = 0.0  # back down after the goal: a plan pays nothing once it is met
    assert float(tip.cost(after, a)) == float(tip.cost(s, a)) == pytest.approx(float(tip.cost(s[:, :3], a[:, :3])))
    longer = s.clone()
    longer[0, 3, 0] = 0.0  # one more step below: costs more
    assert float(tip.cost(longer, a)) > float(tip.cost(s, a))
    stay = tasks.build("stay_up", p)
    down_again = s.clone()
    down_again[0, 5, 0] = 0.0  # up at steps 3 and 4, hanging again at 5: that step is paid, as every step below the line
    below = float(stay.cost(torch.zeros(1, 1, 4, dtype=torch.float64), a[:, :1]))
    assert below > 1.0 and float(stay.cost(s, a)) == pytest.approx(3 * below + 3 * float(stay.cost(s[:, 3:4], a[:, :1])))
    assert float(stay.cost(down_again, a)) == pytest.approx(float(stay.cost(s, a)) + below - float(stay.cost(s[:, 3:4], a[:, :1])))
    rest = tasks.build("rest", p)
    assert float(rest.cost(torch.zeros(1, 6, 4, dtype=torch.float64), a)) == 0.0  # hanging still: already at rest
    reach = tasks.build("reach", p)
    at = torch.zeros(1, 6, 4, dtype=torch.float64)
    at[..., 0] = 1.5708
    assert float(reach.cost(at, a)) == 0.0


def test_an_energy_band_no_start_reaches_is_an_error_not_a_hang(monkeypatch):
    monkeypatch.setattr(tasks.rest, "START_BATCHES", 3)
    with pytest.raises(ValueError, match=r"tasks\.rest\.start_energy: no state"):
        tasks.energetic_start(740.0, 740.001)(0)


def test_energetic_starts_lie_in_their_energy_range_and_replay_by_seed():
    start = tasks.energetic_start(0.0, 15.0)
    states = np.stack([start(s) for s in range(50)])
    e = acrobot.energy(states)
    assert ((e >= 0.0) & (e <= 15.0)).all() and np.abs(states).max(0).tolist() <= acrobot.STATE_HIGH.tolist()
    np.testing.assert_array_equal(start(7), start(7))
    assert not np.array_equal(start(7), start(8))


@pytest.mark.parametrize(("over", "key"), [
    ({"suite": ["swing_up", "fly"]}, "tasks.suite.1"),
    ({"controllers": ["oracle", "node", "oracle"]}, "tasks.controllers"),  # each once ([] suite: the stage is off, tests/test_observe_pipeline.py)
    ({"suite": ["rest", "rest"]}, "tasks.suite"),
    ({"tip_height": {"height": 2.0}}, "tasks.tip_height.height"),
    ({"tip_height": {"height": -2.5}}, "tasks.tip_height.height"),
    ({"tip_height": {"height": -1.95}}, "tasks.tip_height.height"),  # met where Gymnasium's reset starts
    ({"reach": {"target": [0.1, 0.0]}}, "tasks.reach.target"),  # likewise
    ({"rest": {"start_energy": [1000.0, 1200.0]}}, "tasks.rest.start_energy"),  # beyond what the box's starts reach
    ({"controllers": ["node", "random"]}, "tasks.controllers"),  # no oracle to hold the models to
    ({"episodes": 4001}, "tasks.episodes"),  # seeds 1000..5000 would reach the tuning episodes (5000 on)
    ({"reach": {"tolerance": 0.0}}, "tasks.reach.tolerance"),
    ({"reach": {"tolerance": -0.1}}, "tasks.reach.tolerance"),
    ({"reach": {"target": [1.0]}}, "tasks.reach.target"),
    ({"rest": {"tolerance": 0}}, "tasks.rest.tolerance"),
    ({"rest": {"start_energy": [5.0, 1.0]}}, "tasks.rest.start_energy"),
    ({"rest": {"start_energy": [-19.0, 1.0]}}, "tasks.rest.start_energy"),
    ({"stay_up": {"success_fraction": 1.0}}, "tasks.stay_up.success_fraction"),
    ({"stay_up": {"max_steps": 501}}, "tasks.stay_up.max_steps"),
    ({"low_effort": {"effort_weight": 0}}, "tasks.low_effort.effort_weight"),
    ({"reach": {"tolerence": 0.1}}, "tasks.reach.tolerence"),
    ({"model_seeds": 6}, "tasks.model_seeds"),  # more than the 5 trained (train.common.seeds)
    ({"model_seeds": 0}, "tasks.model_seeds"),
])
def test_bad_task_settings_are_params_errors_naming_the_key(over, key):
    with pytest.raises(ParamsError, match=key.replace(".", r"\.")):
        _params(**over)


def test_task_controllers_must_be_trained():
    with pytest.raises(ParamsError, match=r"tasks\.controllers"):
        parse_params({"models": ["mlp"], "mpc": {"controllers": ["oracle", "mlp"]}})


def test_the_oracle_meets_each_goal_and_the_summary_reads_it():
    """A short real run of every task (small planner, few episodes): summaries agree with the episodes they count."""
    p = parse_params({"tasks": {"reach": {"horizon": 10}}})
    for name in tasks.TASKS:
        task = tasks.build(name, p)
        seeds = [5000, 5001]
        eps = run_episodes(make_controller("oracle", task.planner(SMALL), task.cost, seed=5000), seeds, min(task.max_steps, 200),
                           task.start, until=task.until, line_ends=task.line_ends)
        rand = run_episodes(make_controller("random", SMALL, task.cost, seed=5000), seeds, min(task.max_steps, 200), task.start,
                            until=task.until, line_ends=task.line_ends)
        s = tasks.summarize(task, [rand, rand], [0, 1])  # two "model seeds" on the same episodes
        ref = tasks.summarize(task, [eps])
        entries = {"oracle": ref, "mlp": s}
        summary.compare(task, entries, ["mlp"], "node", margin_fraction=0.02, alpha=0.05, resamples=50, seed=0)
        measured = [task.measure(e) for e in eps]
        assert ref["success_rate"] == np.mean([m["success"] for m in measured])
        assert ref["mean_effort"] == pytest.approx(np.mean([np.sum(e.actions != 1) for e in eps]))
        assert s["paired_vs_oracle"]["figure"] == task.merit and s["per_seed"][0]["episodes"] == 2 and s["episodes"] == 2
        assert s["paired_vs_oracle"]["seed_level"]["n"] == 2 and s["outcomes"][task.merit][0] == [m[task.merit] for m in map(task.measure, rand)]
        if name == "stay_up":
            assert all(e.steps == task.max_steps for e in eps) and ref["fraction_up"] >= 0.3
            assert ref["success_rate"] == np.mean([m["fraction_up"] >= task.settings.success_fraction for m in measured])
        else:
            assert ref["success_rate"] == 1.0, name  # the oracle solves every task, even with a small planner
            if name == "rest":
                assert all(abs(acrobot.energy(e.states[-1]) - tasks.REST_ENERGY) <= 2.0 for e in eps)
        if name in ("tip_height", "reach", "rest"):
            assert all(e.reached for e in eps)


def test_unknown_task_and_cost_functions_at_another_step_are_refused():
    with pytest.raises(ValueError, match="unknown task"):
        tasks.build("fly", parse_params({}))
    task = tasks.build("rest", parse_params({}))
    with pytest.raises(ValueError, match="CostParams"):
        make_controller("oracle", SMALL, task.cost, dt=0.1)
