"""The learned terminal value (fitted Q iteration), the cost that ends plans with it, and the iCEM sampler."""

import numpy as np
import pytest
import torch

from nodempc.config import CostParams, ParamsError, PlannerParams, parse_params
from nodempc.models.training import CheckpointError
from nodempc.models.value import (
    QNetwork,
    Transitions,
    ValueConfig,
    ValueFunction,
    fit_value,
    transitions_from_model,
    transitions_from_table,
)
from nodempc.planning import ICEM, make_controller
from nodempc.planning.costs import make_cost
from nodempc.planning.episodes import run_episodes
from nodempc.planning.knowledge import knows
from nodempc.planning.optimizers import CEM, sample_sticky
from nodempc.plants import acrobot

STEP = 0.1  # the toy chain's move per action


def _chain(n: int = 400, seed: int = 0) -> Transitions:
    """x in [0, 1); actions move it by -STEP, 0, +STEP; it ends beyond 1. Optimal steps-to-go: floor((1 - x) / STEP) + 1."""
    x = torch.rand(n, 1, generator=torch.Generator().manual_seed(seed))
    moves = torch.tensor([-STEP, 0.0, STEP])
    succ = (x[:, None] + moves[None, :, None]).clamp_min(0.0)
    return Transitions(x, succ, torch.ones(n, 3, dtype=torch.bool))


def _chain_end(states: torch.Tensor) -> torch.Tensor:
    return states[..., 0] > 1.0


def test_fitted_q_iteration_learns_the_steps_to_go_of_a_known_chain():
    cfg = ValueConfig(iterations=1500, batch_size=128, lr=3e-3, target_every=50, hidden=(64, 64), scale=10.0, features="raw", eval_every=500)
    result = fit_value(_chain(), cfg, _chain(200, seed=1), terminal=_chain_end)
    grid = torch.linspace(0.02, 0.98, 49)[:, None]
    exact = torch.floor((1 - grid[:, 0]) / STEP) + 1
    err = (result.value(grid) - exact).abs()
    assert float(err.mean()) < 0.5 and float(err.max()) < 2.0  # a staircase of 1..10 steps, fitted within half a step
    assert result.val_curve and result.curve and all(np.isfinite(v) for _, v in result.curve)


def test_transitions_from_data_know_the_action_taken_and_drop_starts_above_the_line():
    import pyarrow as pa

    rows = {"th1": [0.0, np.pi], "th2": [0.0, 0.0], "dth1": [0.0, 0.0], "dth2": [0.0, 0.0], "action": [2, 0],
            "next_th1": [0.1, np.pi], "next_th2": [0.0, 0.0], "next_dth1": [0.5, 0.0], "next_dth2": [0.0, 0.0]}
    t = transitions_from_table(pa.table(rows))
    assert len(t) == 1  # the start with the tip straight up is no sample of the value
    assert t.mask.tolist() == [[False, False, True]] and torch.allclose(t.successors[0, 2], torch.tensor([0.1, 0.0, 0.5, 0.0]))
    m = transitions_from_model(torch.zeros(3, 4), lambda s, a: s + a[:, None].float())
    assert m.mask.all() and torch.equal(m.successors[0, :, 0], torch.tensor([0.0, 1.0, 2.0]))


def test_a_value_checkpoint_round_trips_and_a_bad_one_is_named(tmp_path):
    v = ValueFunction(QNetwork(hidden=(8,)), {"knows": "reward"})
    v.save(tmp_path / "v.pt")
    back = ValueFunction.load(tmp_path / "v.pt")
    s = torch.randn(5, 4, dtype=torch.float64)
    assert torch.equal(back(s), v(s)) and back(s).dtype == torch.float64 and back.meta == {"knows": "reward"}
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.pt"):
        ValueFunction.load(tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="stage value"):
        ValueFunction.load(tmp_path / "missing.pt")


def test_the_value_cost_counts_steps_to_the_line_then_the_value_and_knows_only_the_reward():
    cost = make_cost("value", value=lambda s: torch.full(s.shape[:1], 7.0, dtype=s.dtype))
    down, up = torch.zeros(4, 4, dtype=torch.float64), torch.tensor([np.pi, 0.0, 0.0, 0.0], dtype=torch.float64)
    crossing = down.clone()
    crossing[2:] = up  # above the line from the third predicted state on
    c = cost(torch.stack([down, crossing]))
    assert c.tolist() == [4 + 7.0, 3.0]  # 4 steps then V; crossing at the third step costs 3
    assert knows("oracle", "value") == "reward" and knows("node", "hybrid") == "physics"
    with pytest.raises(ValueError, match="learned value"):
        make_cost("value")
    with pytest.raises(ValueError, match="0.2 s"):
        make_cost("value", dt=0.1, value=lambda s: s[:, 0])


def test_sticky_sampling_makes_runs_and_zero_stick_is_the_plain_categorical():
    probs = torch.full((12, 3), 1 / 3, dtype=torch.float64)
    runs = sample_sticky(probs, 500, torch.Generator().manual_seed(0), stick=0.9)
    changes = (runs[:, 1:] != runs[:, :-1]).double().mean()
    assert 0.03 < float(changes) < 0.1  # a change needs no stick (0.1) and a new action (2/3)
    plain = sample_sticky(probs, 50, torch.Generator().manual_seed(3), stick=0.0)
    from nodempc.planning.optimizers import sample_categorical

    assert torch.equal(plain, sample_categorical(probs, 50, torch.Generator().manual_seed(3)))


def test_icem_shrinks_its_population_keeps_elites_and_finds_a_known_sequence():
    target = torch.tensor([0, 2, 1, 1, 0, 2, 2, 0, 1, 2])
    seen = []

    def objective(seqs):
        seen.append(seqs.shape[1])
        return (seqs != target).sum(-1).to(torch.float64)

    opt = ICEM(200, 6, 0.1, 0.7, 0.01, population_decay=1.5, keep_elites=0.5, stick=0.2)
    probs = torch.full((1, 10, 3), 1 / 3, dtype=torch.float64)
    res = opt.optimize(objective, probs, [torch.Generator().manual_seed(0)])
    assert seen == [opt.population(i) for i in range(6)] and seen[0] == 200 and seen[-1] == 40 == 2 * opt.n_elite
    assert opt.rollouts() == sum(seen)
    assert torch.equal(res.best[0], target) and res.elites.shape == (1, 10, 10)
    assert (res.elites == target).all(-1).any()  # the best is among the elites handed to the next step
    with pytest.raises(ValueError, match="population_decay"):
        ICEM(10, 2, 0.1, 0.5, 0.02, population_decay=0.5)
    # the defaults (no decay, no kept elites, no stickiness) draw what CEM draws, plus the mode at the end
    gen = [torch.Generator().manual_seed(1)]
    assert ICEM(50, 1, 0.1, 0.5, 0.02).optimize(objective, probs, gen).best_cost <= CEM(50, 1, 0.1, 0.5, 0.02).optimize(
        objective, probs, [torch.Generator().manual_seed(1)]).best_cost


def test_icem_controller_carries_its_elites_to_the_next_step_and_swings_up_with_the_true_dynamics():
    planner = PlannerParams(method="icem", horizon=15, samples=60, iterations=3, population_decay=1.5, keep_elites=0.3, stick=0.3)
    ctrl = make_controller("oracle", planner, CostParams(), seed=7)
    ep = run_episodes(ctrl, [7], 300)[0]
    assert ep.terminated and ctrl.elites is not None and ctrl.elites.shape == (1, 2, 15)


def test_params_take_the_sampler_and_the_value_and_refuse_what_cannot_run():
    import yaml

    raw = yaml.safe_load(open("params.yaml"))
    raw["mpc"]["planner"].update(method="icem", population_decay=1.3)
    assert parse_params(raw).mpc.planner.method == "icem"
    for section, key, bad, msg in [("planner", "population_decay", 0.9, "population_decay"), ("cost", "kind", "value", "extra_costs")]:
        r = yaml.safe_load(open("params.yaml"))
        r["mpc"][section][key] = bad
        if key == "kind":
            r["mpc"]["extra_costs"] = ["tip_energy"]
        with pytest.raises(ParamsError, match=msg):
            parse_params(r)
    assert acrobot.DT == 0.2


def _planners():
    import importlib.util
    import sys

    from conftest import ROOT

    spec = importlib.util.spec_from_file_location("planners", ROOT / "benchmarks/planners.py")
    mod = sys.modules["planners"] = importlib.util.module_from_spec(spec)  # a script, not a package: load it by path
    spec.loader.exec_module(mod)
    return mod


def test_the_planner_table_picks_full_success_then_fewest_steps_and_the_best_within_the_latency_budget():
    planners = _planners()
    row = lambda h, sr, steps, ms: {"controller": "node", "cost": "value", "knows": "reward", "sampler": "cem", "horizon": h,  # noqa: E731
                                    "success_rate": sr, "mean_steps": steps, "ms_per_action": ms, "seconds": 1.0}
    rows = [row(5, 1.0, 80.0, 5.0), row(15, 0.95, 60.0, 15.0), row(25, 1.0, 64.0, 40.0), row(40, 1.0, 66.0, 70.0)]
    chosen = planners.choose(rows)["node@value"]
    assert chosen["best"]["horizon"] == 25  # every episode first, then the fewest steps
    assert chosen["fast"]["horizon"] == 5  # the best of those within FAST_MS: 95% loses to 100%
    seeds, steps = planners.peer_steps({"dqn_low": {"protocol": {"eval_seeds": [1000, 1002]},
                                                    "per_seed": [{"rounds": [{"episode_steps": [70, 80, 90]}]}] * 2}}, "dqn_low")
    assert seeds == [1000, 1001, 1002] and steps.shape == (2, 3)
    text = planners.markdown({"tuning": rows, "provenance": {"commit": "abcdef123", "dirty": False}})
    assert "| node | `value` (reward) | cem | 25 | 100% | 64.0 | 40.0 |" in text
