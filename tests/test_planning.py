"""The planner on a known objective, the costs, the oracle's rollout and a real swing-up."""

import gymnasium as gym
import numpy as np
import torch

from nodempc import acrobot
from nodempc.config import CostParams, PlannerParams
from nodempc.control import latency, run_episode, summarize, wilson_interval
from nodempc.planning import CEM, MPCController, RandomShooting, TrueDynamics, make_controller, make_cost
from nodempc.planning.costs import alive_mask
from nodempc.planning.optimizers import sample_categorical


def test_cem_finds_a_known_sequence():
    target = torch.tensor([0, 2, 1, 1, 0, 2, 2, 0, 1, 2])

    def objective(seqs):  # cost = number of steps that differ from the target
        return (seqs != target).sum(1).to(torch.float64)

    probs = torch.full((10, 3), 1 / 3, dtype=torch.float64)
    res = CEM(200, 8, 0.1, 0.7, 0.01).optimize(objective, probs, torch.Generator().manual_seed(0))
    assert torch.equal(res.best, target) and res.best_cost == 0
    assert (res.probs.argmax(1) == target).all()
    rs = RandomShooting(200, 8).optimize(objective, probs, torch.Generator().manual_seed(0))
    assert rs.best_cost > 0  # 3^10 sequences: blind sampling does not find it
    assert RandomShooting(1, 1).optimize(objective, probs, torch.Generator(), candidates=target[None]).best_cost == 0


def test_categorical_sampling_follows_the_probabilities():
    probs = torch.tensor([[0.7, 0.2, 0.1], [0.0, 0.0, 1.0]], dtype=torch.float64)
    draws = sample_categorical(probs, 20000, torch.Generator().manual_seed(0))
    freq = torch.stack([(draws[:, 0] == k).double().mean() for k in range(3)])
    assert torch.allclose(freq, probs[0], atol=0.02) and (draws[:, 1] == 2).all()


class _PreferAction:
    """A tiny stand-in dynamics: each action moves th1 by a fixed amount, so the best plan is known."""

    dtype = torch.float32

    def rollout(self, states, actions):
        moves = torch.tensor([-0.1, 0.0, 0.1])[actions]  # (M, H)
        out = states[:, None, :].repeat(1, actions.shape[1], 1)
        out[..., 0] = states[:, None, 0] + moves.cumsum(1)
        return out


def test_mpc_with_stand_in_model_prefers_the_right_action():
    ctrl = MPCController(_PreferAction(), lambda s: -s[..., 0].sum(1), CEM(100, 3, 0.1, 0.5, 0.02), horizon=8)
    assert [ctrl.act(np.zeros(4)) for _ in range(5)] == [2] * 5


def test_oracle_rollout_matches_gymnasium():
    rng = np.random.default_rng(0)
    env = gym.make("Acrobot-v1").unwrapped
    env.reset(seed=0)
    start = rng.uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH)
    actions = rng.integers(0, 3, size=15)
    env.state = start.copy()
    expected = []
    for a in actions:
        env.step(int(a))
        expected.append(env.state.copy())
    got = TrueDynamics().rollout(torch.tensor(start)[None], torch.tensor(actions)[None])[0]
    np.testing.assert_allclose(got.numpy(), np.array(expected), atol=1e-12)


def test_costs_agree_with_gymnasium_termination():
    env = gym.make("Acrobot-v1").unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    states = rng.uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH, size=(50, 6, 4))
    alive = alive_mask(torch.tensor(states)).numpy()
    for i in range(50):
        done = False
        for t in range(6):
            env.state = states[i, t]
            done = done or env._terminal()
            assert alive[i, t] == (not done)
    time_cost = make_cost("time")(torch.tensor(states)).numpy()
    assert np.all(np.floor(time_cost) == alive.sum(1))  # the tie-break stays below one step
    for kind in ("height", "energy", "hybrid", "report"):
        assert make_cost(kind)(torch.tensor(states)).shape == (50,)


def test_oracle_swings_up_on_gymnasium():
    planner = PlannerParams(horizon=20, samples=200, iterations=3)
    ctrl = make_controller("oracle", planner, CostParams(kind="hybrid"), seed=0)
    ep = run_episode(ctrl, seed=1000)
    assert ep.terminated and ep.steps < 150 and ep.ret == -(ep.steps - 1)
    assert acrobot.is_terminal(ep.states[-1])


def test_report_planner_fails_with_true_dynamics():
    ctrl = make_controller("oracle_report", PlannerParams(), CostParams(), seed=0)
    assert isinstance(ctrl.optimizer, RandomShooting) and ctrl.horizon == 50 and ctrl.stale_best
    eps = [run_episode(ctrl, seed=1000 + s, max_steps=100) for s in range(3)]
    assert not any(e.terminated for e in eps)  # as in the report: no swing-up within 100 steps


def test_summary_statistics():
    rnd = make_controller("random", PlannerParams(), CostParams(), seed=0)
    eps = [run_episode(rnd, seed=s, max_steps=40) for s in range(3)]
    s = summarize(eps)
    assert s["episodes"] == 3 and s["success_rate"] == 0.0 and s["mean_steps"] == 40 and s["mean_return"] == -40
    assert not any("ms" in k for k in s)  # machine-dependent timings stay out of the DVC metrics
    t = latency(eps)
    assert 0 <= t["ms_per_action"] <= t["ms_per_action_p95"]
    lo, hi = wilson_interval(10, 10)
    assert 0.69 < lo < 0.73 and hi == 1.0
