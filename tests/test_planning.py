"""The planner on a known objective, the costs, the oracle's rollout and a real swing-up."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from nodempc.config import CostParams, PlannerParams
from nodempc.data.codec import Codec
from nodempc.models import build_model
from nodempc.planning import CEM, MPCController, RandomShooting, TrueDynamics, controller_variants, make_controller, make_cost
from nodempc.planning.costs import alive_mask, energy_gap, tip_energy_gap
from nodempc.planning.episodes import compare_entries, latency, run_episode, run_episodes, summarize, summarize_seeds
from nodempc.planning.optimizers import OptimResult, sample_categorical
from nodempc.plants import acrobot
from nodempc.stats import mean_ci95, wilson_interval

GENS = [torch.Generator().manual_seed(0)]


def test_cem_finds_a_known_sequence():
    target = torch.tensor([0, 2, 1, 1, 0, 2, 2, 0, 1, 2])

    def objective(seqs):  # (E, M, H): cost = number of steps that differ from the target
        return (seqs != target).sum(-1).to(torch.float64)

    probs = torch.full((1, 10, 3), 1 / 3, dtype=torch.float64)
    res = CEM(200, 8, 0.1, 0.7, 0.01).optimize(objective, probs, [torch.Generator().manual_seed(0)])
    assert torch.equal(res.best[0], target) and res.best_cost[0] == 0
    assert (res.probs[0].argmax(1) == target).all()
    rs = RandomShooting(200, 8).optimize(objective, probs, [torch.Generator().manual_seed(0)])
    assert rs.best_cost[0] > 0  # 3^10 sequences: blind sampling does not find it
    assert RandomShooting(1, 1).optimize(objective, probs, GENS, candidates=target[None, None]).best_cost[0] == 0


def test_batched_problems_do_not_depend_on_each_other():
    """Each problem of a batch draws from its own generator: alone or beside others, the same result."""
    targets = torch.tensor([[0, 2, 1, 1, 0, 2], [2, 2, 2, 0, 0, 1], [1, 0, 1, 0, 1, 0]])

    def objective(seqs):  # row e of the batch scores against target e
        return (seqs != targets[: seqs.shape[0], None]).sum(-1).to(torch.float64)

    probs = torch.full((3, 6, 3), 1 / 3, dtype=torch.float64)
    together = CEM(30, 2, 0.1, 0.5, 0.02).optimize(objective, probs, [torch.Generator().manual_seed(s) for s in (5, 6, 7)])
    alone = CEM(30, 2, 0.1, 0.5, 0.02).optimize(objective, probs[:1], [torch.Generator().manual_seed(5)])
    assert torch.equal(together.best[:1], alone.best) and torch.equal(together.probs[:1], alone.probs)
    assert not torch.equal(together.best[0], together.best[1])


def test_categorical_sampling_follows_the_probabilities():
    probs = torch.tensor([[0.7, 0.2, 0.1], [0.0, 0.0, 1.0]], dtype=torch.float64)
    draws = sample_categorical(probs, 20000, torch.Generator().manual_seed(0))
    freq = torch.stack([(draws[:, 0] == k).double().mean() for k in range(3)])
    assert torch.allclose(freq, probs[0], atol=0.02) and (draws[:, 1] == 2).all()


TARGET = np.array([2, 0, 0, 1, 2, 1, 0, 2, 2, 1, 0, 1, 2, 0, 1, 1, 2, 0, 2, 1, 0, 0, 1, 2])


class _FollowTheClock:
    """A stand-in dynamics whose best action changes with time: th1 counts the steps whose action matches
    TARGET at the absolute time carried in dth2, so the best plan from time t is TARGET[t:]. It records
    the context it is given (a stand-in recurrent model: its "hidden state" is the context's last action)."""

    dtype = torch.float64
    recurrent = True

    def __init__(self):
        self.contexts = []

    def context(self, states, actions):
        self.contexts.append((states.clone(), actions.clone()))
        return torch.zeros(states.shape[0], 1, dtype=self.dtype)

    def step(self, states, actions, hidden=None):
        match = (actions == torch.as_tensor(TARGET)[states[:, 3].long() % len(TARGET)]).to(self.dtype)
        out = states.clone()
        out[:, 0] += match
        out[:, 3] += 1
        return out, hidden

    def rollout(self, states, actions, hidden=None):
        t = states[:, 3:4].long() + torch.arange(actions.shape[1])  # (N, H) absolute times
        match = (actions == torch.as_tensor(TARGET)[t % len(TARGET)]).to(self.dtype)
        out = states[:, None, :].repeat(1, actions.shape[1], 1)
        out[..., 0] = states[:, None, 0] + match.cumsum(1)
        out[..., 3] = states[:, None, 3] + 1 + torch.arange(actions.shape[1])
        return out


def _clock_episode(ctrl, steps):
    """Run ctrl against the stand-in plant (time in dth2); returns the executed actions."""
    ctrl.reset([0])
    state, done = np.zeros((1, 4)), []
    for t in range(steps):
        a = ctrl.act(state)
        ctrl.observe(state, a)
        done.append(int(a[0]))
        state = np.array([[0.0, 0.0, 0.0, t + 1.0]])
    return done


@pytest.mark.parametrize("share", [True, False], ids=["shared-prefixes", "dense"])
def test_mpc_follows_a_plan_whose_best_action_changes_every_step(share):
    ctrl = MPCController(_FollowTheClock(), lambda s, _a: -s[:, -1, 0], CEM(200, 4, 0.1, 0.5, 0.02), horizon=6, share_prefixes=share)
    assert _clock_episode(ctrl, 12) == TARGET[:12].tolist()


class _Recorder:
    """An optimiser that records what it is given and returns a known plan."""

    def __init__(self):
        self.calls = []

    def optimize(self, objective, probs, generators, candidates=None):
        self.calls.append((probs.clone(), None if candidates is None else candidates.clone()))
        h = probs.shape[1]
        best = (torch.arange(h) + len(self.calls)) % 3  # a different plan every call
        out = torch.softmax(torch.arange(h * 3, dtype=probs.dtype).reshape(1, h, 3) * len(self.calls), -1)
        return OptimResult(best[None], torch.tensor([float(len(self.calls))], dtype=torch.float64), out)


def test_warm_start_shifts_the_distribution_and_keep_best_the_previous_plan():
    rec = _Recorder()
    ctrl = MPCController(_FollowTheClock(), lambda s, _a: -s[:, -1, 0], rec, horizon=5, warm_start=True, keep_best=True)
    actions = _clock_episode(ctrl, 3)
    (p0, c0), (p1, c1), (p2, c2) = rec.calls
    assert c0 is None and torch.allclose(p0, torch.full_like(p0, 1 / 3))  # a fresh episode: uniform, no candidate
    for k, (p, c) in enumerate([(p1, c1), (p2, c2)], start=1):
        prev_probs = torch.softmax(torch.arange(15, dtype=torch.float64).reshape(1, 5, 3) * k, -1)
        prev_best = (torch.arange(5) + k) % 3
        assert torch.equal(p[:, :-1], prev_probs[:, 1:]) and torch.allclose(p[:, -1], torch.full((1, 3), 1 / 3, dtype=torch.float64))
        assert torch.equal(c[0, 0], torch.cat([prev_best[1:], prev_best[-1:]]))  # shifted, last action repeated
    assert actions == [int((torch.arange(5)[0] + k) % 3) for k in (1, 2, 3)]  # the first action of each best plan
    cold = MPCController(_FollowTheClock(), lambda s, _a: -s[:, -1, 0], rec := _Recorder(), horizon=5, warm_start=False, keep_best=False)
    _clock_episode(cold, 2)
    assert rec.calls[1][1] is None and torch.allclose(rec.calls[1][0], torch.full((1, 5, 3), 1 / 3, dtype=torch.float64))


def test_stale_best_keeps_a_cheaper_old_plan():
    """The recorder's k-th plan starts with action k % 3 and costs k: a stale best never lets a later plan in."""
    for stale, expected in ((True, [1, 1, 1]), (False, [1, 2, 0])):
        ctrl = MPCController(_FollowTheClock(), lambda s, _a: -s[:, -1, 0], _Recorder(), horizon=4, keep_best=False, stale_best=stale)
        assert _clock_episode(ctrl, 3) == expected
        assert ctrl.best_cost[0] == (1.0 if stale else 3.0)


def test_recurrent_context_is_the_last_steps_in_order():
    dyn = _FollowTheClock()
    ctrl = MPCController(dyn, lambda s, _a: -s[:, -1, 0], CEM(20, 1, 0.1, 0.5, 0.02), horizon=3, context=2)
    actions = _clock_episode(ctrl, 4)
    states, acts = dyn.contexts[-1]  # read before the 4th plan: steps 1 and 2, oldest first
    assert states.shape == (1, 2, 4) and states[0, :, 3].tolist() == [1.0, 2.0]
    assert acts[0].tolist() == actions[1:3]
    assert [c[1].shape[1] for c in dyn.contexts] == [0, 1, 2, 2]  # the history grows to the context length


def _tiny(name):
    torch.manual_seed(0)
    model = build_model(name, Codec(), **({"hidden_size": 8, "head": [8], "window": 3} if name == "gru" else {"hidden": [16]}))
    with torch.no_grad():  # a random model that still prefers some actions: break the near-zero last layer's symmetry
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return model.eval()


@pytest.mark.parametrize("name", ["oracle", "mlp", "gru", "node"])
def test_an_episode_alone_and_in_a_batch_takes_the_same_actions(name):
    planner = PlannerParams(horizon=6, samples=37, iterations=2)  # 37: episodes' rows off any SIMD width
    ctrl = make_controller(name, planner, CostParams(), None if name == "oracle" else _tiny(name), seed=0)
    batch = run_episodes(ctrl, [1000, 1001, 1002], max_steps=25)
    alone = run_episode(ctrl, 1001, max_steps=25)
    np.testing.assert_array_equal(alone.actions, batch[1].actions)
    np.testing.assert_array_equal(alone.states, batch[1].states)
    assert not np.array_equal(batch[0].actions, batch[1].actions)


def test_finished_episodes_drop_out_of_the_batch():
    ctrl = make_controller("oracle", PlannerParams(horizon=15, samples=100, iterations=2), CostParams(), seed=0)
    short, long_ = run_episodes(ctrl, [1000, 1001], max_steps=500)[0], run_episode(ctrl, 1001, max_steps=40)
    assert short.terminated and len(short.states) == short.steps + 1 and short.steps < 500
    assert long_.steps == 40 and not long_.terminated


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
    for kind in ("height", "energy", "hybrid", "tip_energy", "report"):
        assert make_cost(kind)(torch.tensor(states)).shape == (50,)


def test_tip_energy_gap_needs_no_masses_and_knows_its_ends():
    upright, hanging = torch.tensor([[np.pi, 0.0, 0.0, 0.0]]), torch.zeros(1, 4)
    assert tip_energy_gap(upright).item() == pytest.approx(0.0, abs=1e-12) and tip_energy_gap(hanging).item() == pytest.approx(1.0)
    assert energy_gap(upright).item() == pytest.approx(0.0, abs=1e-12)
    # The tip's speed from the joint velocities: link 1 still, link 2 spinning at w -> |v| = l2 w.
    spin = torch.tensor([[0.0, 0.0, 0.0, 3.0]])
    g = acrobot.GRAVITY
    assert tip_energy_gap(spin).item() == pytest.approx(abs(g * -2 + 0.5 * 9.0 - 2 * g) / (4 * g))


def test_oracle_swings_up_on_gymnasium():
    planner = PlannerParams(horizon=20, samples=200, iterations=3)
    ctrl = make_controller("oracle", planner, CostParams(kind="hybrid"), seed=0)
    ep = run_episode(ctrl, seed=1000)
    assert ep.terminated and ep.steps < 150 and ep.ret == -(ep.steps - 1)
    assert acrobot.is_terminal(ep.states[-1])


def test_report_planner_fails_where_cem_with_the_same_dynamics_succeeds():
    ctrl = make_controller("oracle_report", PlannerParams(), CostParams(), seed=0)
    assert isinstance(ctrl.optimizer, RandomShooting) and ctrl.horizon == 50 and ctrl.stale_best
    assert isinstance(ctrl.dynamics, TrueDynamics)
    seeds = [1000, 1001, 1002]
    eps = run_episodes(ctrl, seeds, max_steps=100)
    assert not any(e.terminated for e in eps)  # as in the report: no swing-up within 100 steps
    # The same true dynamics under CEM swing up on these seeds: the planner failed, not the dynamics.
    cem = make_controller("oracle", PlannerParams(horizon=15, samples=200, iterations=3), CostParams(), seed=0)
    assert all(e.terminated for e in run_episodes(cem, seeds, max_steps=100))


def test_summary_statistics():
    rnd = make_controller("random", PlannerParams(), CostParams(), seed=0)
    eps = [run_episode(rnd, seed=s, max_steps=40) for s in range(3)]
    s = summarize(eps)
    assert s["episodes"] == 3 and s["success_rate"] == 0.0 and s["mean_steps"] == 40 and s["mean_return"] == -40
    assert not any("ms" in k for k in s)  # machine-dependent timings stay out of the DVC metrics
    t = latency(eps)
    assert 0 <= t["ms_per_plan"] <= t["ms_per_plan_p95"]
    lo, hi = wilson_interval(10, 10)
    assert 0.69 < lo < 0.73 and hi == 1.0
    m, lo, hi = mean_ci95([1.0, 2.0, 3.0])  # t interval: 2 +- 4.303 * 1 / sqrt(3)
    assert m == 2.0 and hi - m == pytest.approx(4.3027 / np.sqrt(3), rel=1e-4)


def test_a_controller_with_model_seeds_counts_each_episode_once_and_is_compared_over_seeds():
    rnd = make_controller("random", PlannerParams(), CostParams(), seed=0)
    ref = summarize(run_episodes(rnd, [0, 1, 2], max_steps=30))
    by_seed = [run_episodes(rnd, [0, 1, 2], max_steps=m) for m in (20, 24, 22)]
    s = summarize_seeds(by_seed, [0, 1, 2])
    assert s["episodes"] == 3 and s["model_seeds"] == 3 and s["mean_steps"] == 22 and [d["mean_steps"] for d in s["per_seed"]] == [20, 24, 22]
    assert s["success_rate_ci95"] == list(wilson_interval(0, 3))  # n = 3 episodes, not 9 (seed, episode) pairs
    assert s["outcomes"]["steps"] == [[20] * 3, [24] * 3, [22] * 3] and s["outcomes"]["episode_seeds"] == [0, 1, 2]
    summary = {"oracle": ref, "mlp": s}
    compare_entries(summary, ["oracle", "mlp"], "oracle", ["mlp"], "node", margin_fraction=0.02, alpha=0.05, resamples=200, seed=0)
    p = summary["mlp"]["paired_vs_oracle"]
    assert p["mean_diff_steps"] == -8 and p["ci95"] == [-8, -8] and p["n"] == 3  # over episodes: every episode -8
    assert p["seed_level"]["n"] == 3 and p["seed_level"]["ci95"][0] < -8 < p["seed_level"]["ci95"][1]  # the seeds' spread enters
    assert p["verdict"] == "better" and set(p["bootstrap"]) == {"ci95"}
    with pytest.raises(ValueError, match="other episode seeds"):
        summarize_seeds([by_seed[0], run_episodes(rnd, [5, 6, 7], max_steps=5)], [0, 1])


def test_learned_controllers_at_full_success_get_the_oracles_interval_on_the_same_episodes():
    # Pooling 3 model seeds x 20 episodes as n = 60 gave [94%, 100%] beside the oracle's [84%, 100%] on the same 20 episodes.
    from nodempc.planning.episodes import Episode

    def eps(steps):
        return [Episode(seed=1000 + i, states=np.zeros((steps + 1, 4)), actions=np.zeros(steps, dtype=int), ret=-float(steps),
                        terminated=True) for i in range(20)]

    oracle, learned = summarize(eps(60)), summarize_seeds([eps(61), eps(60), eps(62)], [0, 1, 2])
    assert learned["success_rate_ci95"] == oracle["success_rate_ci95"] == pytest.approx([0.8389, 1.0], abs=1e-4)


def test_every_learned_controller_and_the_oracle_also_plan_with_the_extra_costs():
    runs = controller_variants(["random", "mlp", "oracle"], ["mlp"], CostParams(), ["tip_energy"])
    assert [k for k, _, _ in runs] == ["oracle", "random", "mlp", "oracle@tip_energy", "mlp@tip_energy"]
    assert runs[-1][1] == "mlp" and runs[-1][2].kind == "tip_energy" and runs[0][2].kind == "hybrid"


def test_an_ensemble_of_copies_plans_as_its_member_and_disagreement_changes_plans():
    planner = PlannerParams(horizon=6, samples=37, iterations=2)
    m, other = _tiny("mlp"), _tiny("mlp")
    with torch.no_grad():
        for p in other.parameters():
            p.add_(0.3 * torch.randn_like(p))
    single = run_episodes(make_controller("mlp", planner, CostParams(), m, seed=0), [1000, 1001], max_steps=20)
    copies = run_episodes(make_controller("mlp", planner, CostParams(), [m, m, m], seed=0, disagreement=5.0), [1000, 1001], max_steps=20)
    for a, b in zip(single, copies, strict=True):  # the members agree: mean cost = the member's, spread 0
        np.testing.assert_array_equal(a.actions, b.actions)
    mixed = [run_episodes(make_controller("mlp", planner, CostParams(), [m, other], seed=0, disagreement=w), [1000], max_steps=20)[0]
             for w in (0.0, 50.0)]
    assert not np.array_equal(mixed[0].actions, mixed[1].actions)
    with pytest.raises(ValueError, match="recurrent"):
        make_controller("gru", planner, CostParams(), [_tiny("gru")])


def test_the_shaping_cost_reads_angles_alone_and_every_cost_says_what_it_knows(monkeypatch):
    from nodempc.planning import costs
    from nodempc.planning.knowledge import KNOWS, knows, shaping_cost, tip_speed

    assert set(costs.COSTS) <= set(KNOWS) and knows("random", "hybrid") == "reward" and knows("node", "hybrid") == "physics"
    assert knows("node", "shaping") == "shaping" and KNOWS["tip_energy"] == "physics"  # tip_energy uses g
    # The tip's speed from consecutive predicted positions: link 1 swinging at w rad/s with link 2 aligned moves the tip at 2 w m/s.
    w, dt = 1.0, 0.01
    th = torch.arange(5, dtype=torch.float64) * w * dt
    states = torch.stack([th, torch.zeros_like(th), torch.full_like(th, w), torch.zeros_like(th)], -1)[None]
    torch.testing.assert_close(tip_speed(states, dt), torch.full((1, 5), 2 * w, dtype=torch.float64), rtol=1e-4, atol=0)
    # No masses, no g and no joint velocities: changing them leaves the cost as it was, unlike hybrid's.
    torch.manual_seed(0)
    s = torch.randn(8, 6, 4, dtype=torch.float64)
    before, hybrid_before = shaping_cost()(s), costs.make_cost("hybrid")(s)
    monkeypatch.setattr(acrobot, "LINK_MASS_1", 3.0)
    monkeypatch.setattr(acrobot, "GRAVITY", 1.0)
    monkeypatch.setattr(acrobot, "UPRIGHT_ENERGY", 7.0)
    velocities = s.clone()
    velocities[..., 2:] = 0.0
    torch.testing.assert_close(shaping_cost()(velocities), before)
    assert not torch.allclose(costs.make_cost("hybrid")(s), hybrid_before)
    up = torch.tensor([[[np.pi, 0.0, 0.0, 0.0]] * 3], dtype=torch.float64)
    assert float(shaping_cost()(up)) == 0.0  # upright: the line is reached, nothing to pay
