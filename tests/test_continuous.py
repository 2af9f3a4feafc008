"""Continuous time: the plant at any step, irregular data, models that answer at any step, planning at other rates."""

import gymnasium as gym
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from nodempc import kernels
from nodempc.config import ParamsError, parse_params
from nodempc.data import DataError, collect, read_table, to_windows, write_table
from nodempc.data.codec import Codec
from nodempc.evaluation import continuous
from nodempc.models import build_model
from nodempc.models.fit import CodecConfig, fit_seeds
from nodempc.models.training import TrainConfig, load_checkpoint
from nodempc.planning import RandomController, make_controller
from nodempc.planning.costs import alive_mask, height_gap, make_cost
from nodempc.planning.episodes import run_episodes
from nodempc.planning.fused import fused_rollout
from nodempc.plants import acrobot

SMALL = {"mlp": {"hidden": [32, 32]}, "node": {"hidden": [32, 32]}, "gru": {"hidden_size": 16, "head": [16], "window": 4}}
MIX = {"reset": 0.5, "energy_bounded": 0.5}


def _states(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH, size=(n, 4)) * 0.5


@pytest.mark.parametrize("dt", [0.05, 0.1, 0.4])
def test_plant_at_another_step_is_gymnasium_with_its_dt_set(dt):
    env = gym.make("Acrobot-v1")
    env.reset(seed=0)
    env.unwrapped.dt = dt
    s = _states(5)
    for state, action in zip(s, [0, 1, 2, 1, 0], strict=True):
        env.unwrapped.state = state.copy()
        env.step(action)
        np.testing.assert_allclose(acrobot.step(state[None], np.array([action]), dt)[0], env.unwrapped.state, atol=1e-12)


def test_exact_flow_converges_and_the_one_step_plant_departs_from_it_as_the_step_grows():
    s, a = _states(64), np.random.default_rng(1).integers(0, 3, 64)
    fine = acrobot.exact_step(s, a, 0.4, substep=0.0005)
    err = np.abs(acrobot.exact_step(s, a, 0.4) - fine)[:, :2].max(1)
    assert np.median(err) < 1e-6 and err.max() < 1e-4  # the 5 ms sub-steps are converged far below the plant's error
    gap = {dt: np.median(np.abs(acrobot.step(s, a, dt) - acrobot.exact_step(s, a, dt))[:, :2].max(1)) for dt in (0.1, 0.2, 0.4)}
    assert gap[0.4] > 10 * gap[0.2] > 10 * gap[0.1] > 0  # one RK4 step's error grows ~dt^5


def test_irregular_collection_gives_each_transition_its_own_step():
    fixed = collect(600, 30, "mixture", MIX, 20.0, seed=3)
    irr = collect(600, 30, "mixture", MIX, 20.0, seed=3, timing="irregular", dt_range=(0.05, 0.4))
    assert np.all(fixed["dt"].to_numpy() == acrobot.DT)
    dts = irr["dt"].to_numpy()
    assert dts.min() >= 0.05 and dts.max() <= 0.4 and dts.std() > 0.05
    # The same starts and actions (the steps are drawn after them), each transition the plant over its own dt.
    assert fixed["action"].equals(irr["action"]) and fixed["th1"].to_numpy()[::30].tolist() == irr["th1"].to_numpy()[::30].tolist()
    states, actions, steps = to_windows(irr, 1)
    np.testing.assert_allclose(acrobot.step(states[:, 0], actions[:, 0], steps[:, 0]), states[:, 1], atol=1e-12)
    with pytest.raises(ValueError, match="timing"):
        collect(100, 10, "reset", MIX, 20.0, seed=0, timing="sometimes")


def test_a_step_column_that_is_missing_or_not_positive_is_refused(tmp_path):
    table = collect(200, 20, "reset", MIX, 20.0, seed=0)
    bad = table.set_column(table.schema.get_field_index("dt"), "dt", pa.array(np.where(np.arange(200) == 7, -0.1, 0.2)))
    pq.write_table(bad, tmp_path / "neg.parquet")
    with pytest.raises(DataError, match="'dt' holds 1 values"):
        read_table(tmp_path / "neg.parquet")
    pq.write_table(table.drop(["dt"]), tmp_path / "old.parquet")
    with pytest.raises(DataError, match=r"missing columns \['dt'\]"):
        read_table(tmp_path / "old.parquet")
    write_table(table, tmp_path / "ok.parquet")
    assert read_table(tmp_path / "ok.parquet")["dt"].to_numpy().tolist() == [0.2] * 200


@pytest.mark.parametrize(("section", "values", "key"), [
    ("horizon", {"dts": [0.3]}, "horizon.dts"),          # 20 s is not a whole number of 0.3 s steps
    ("horizon", {"dts": [0.1, 0.1]}, "horizon.dts"),
    ("horizon", {"dts": [0.0]}, "horizon.dts"),
    ("horizon", {"seconds": 0.05}, "horizon.dts"),       # shorter than one 0.1 s step
    ("mpc", {"rates": [0.07]}, "mpc.rates"),             # 3 s planning horizon / 0.07 s
    ("mpc", {"rates": [-0.1]}, "mpc.rates"),
    ("collect", {"dt_range": [0.4, 0.05]}, "collect.dt_range"),
    ("collect", {"timing": "sometimes"}, "collect.timing"),
])
def test_unsupported_steps_are_params_errors_naming_the_key(section, values, key):
    raw = {section: values}
    with pytest.raises(ParamsError, match=key.replace(".", r"\.")):
        parse_params(raw)


def _model(name: str, dt_input: bool = False, seed: int = 0):
    torch.manual_seed(seed)
    codec = Codec(dt_input=dt_input)
    table = collect(1000, 50, "mixture", MIX, 20.0, seed=0, timing="irregular" if dt_input else "fixed")
    s, _, d = to_windows(table, 1)
    codec.fit(s[:, 0], s[:, 1], d[:, 0])
    model = build_model(name, codec, **SMALL[name]).eval()
    with torch.no_grad():  # away from the near-zero initial last layer, so that outputs differ visibly
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model


def test_fixed_step_models_answer_only_at_their_step_and_the_node_at_any():
    s, a = torch.as_tensor(_states(8), dtype=torch.float32), torch.randint(0, 3, (8, 5))
    for name in ("mlp", "gru"):
        model = _model(name)
        assert model.answers_at(0.2) and not model.answers_at(0.1)
        with pytest.raises(ValueError, match="fixed step 0.2 s and does not answer at 0.1 s"):
            model.rollout(s, a, dt=0.1)
        with pytest.raises(ValueError, match="does not answer"):
            fused_rollout(model, 0.1)
        with pytest.raises(ValueError, match="does not answer"):
            make_controller(name, parse_params({}).mpc.planner, parse_params({}).mpc.cost, model, dt=0.1)
    node = _model("node")
    assert node.answers_at(0.013)
    with torch.inference_mode():
        assert not torch.allclose(node.rollout(s, a, dt=0.1), node.rollout(s, a))


def test_node_at_a_step_is_its_scheme_over_that_step_and_rows_with_own_steps_match_one_call_each():
    node = _model("node")
    s, a = torch.as_tensor(_states(12), dtype=torch.float64), torch.randint(0, 3, (12,))
    node = node.double()
    dts = torch.tensor([0.05, 0.1, 0.2, 0.4] * 3, dtype=torch.float64)
    with torch.no_grad():
        each = torch.cat([node.step(s[i : i + 1], a[i : i + 1], None, float(dts[i]))[0] for i in range(12)])
        fused_rows = node.step(s, a, None, dts)[0]
        odeint_one = node.integrate(s[:1], a[:1], torch.tensor([0.0, 0.1], dtype=torch.float64))[-1]
    torch.testing.assert_close(fused_rows, each, atol=1e-10, rtol=0)
    with torch.enable_grad():  # the training path: odeint over rescaled time
        rescaled = node.step(s, a, None, dts)[0]
    torch.testing.assert_close(rescaled, each, atol=1e-10, rtol=0)
    torch.testing.assert_close(acrobot.wrap_and_clip(odeint_one), node.step(s[:1], a[:1], None, 0.1)[0], atol=1e-10, rtol=0)


@pytest.mark.parametrize("name", ["mlp", "gru", "node"])
@pytest.mark.parametrize("dt", [0.05, 0.3])
def test_fused_planning_at_another_step_matches_the_model(name, dt):
    model = _model(name, dt_input=name != "node")
    s, a = torch.as_tensor(_states(16), dtype=torch.float32), torch.randint(0, 3, (16, 6))
    hs, ha = torch.as_tensor(_states(16 * 3, 4).reshape(16, 3, 4), dtype=torch.float32), torch.randint(0, 3, (16, 3))
    with torch.inference_mode():
        fused = fused_rollout(model, dt)
        hidden = fused.filter(hs, ha) if model.recurrent else None
        ref = model.rollout(s, a, model.filter(hs, ha, dt), dt)
        torch.testing.assert_close(fused(s, a, hidden), ref, atol=2e-5, rtol=0)
        if name != "node":  # the step is an input: another step, another prediction
            assert not torch.allclose(model.rollout(s, a, model.filter(hs, ha, 0.2), 0.2), ref, atol=1e-4)


def test_dt_input_follows_the_data_and_fixed_step_checkpoints_keep_their_keys(tmp_path, monkeypatch):
    monkeypatch.setenv(kernels.OPT_OUT, "1")  # checkpoint keys, not kernels: train here, not in a spawned pinned worker
    cfg = TrainConfig(iterations=20, eval_every=10, batch_size=32)
    for timing in ("fixed", "irregular"):
        table = collect(1000, 50, "mixture", MIX, 20.0, seed=0, timing=timing)
        for name in ("mlp", "node"):
            out = tmp_path / timing / name
            fit_seeds(name, SMALL[name], CodecConfig(), cfg, table, table, 0.2, [0], out, torch.device("cpu"), 1, progress=False)
            model, payload = load_checkpoint(out / "seed0.pt")
            takes_dt = timing == "irregular" and name == "mlp"
            assert model.codec.dt_input is takes_dt and ("dt_input" in payload["codec"]) is takes_dt
            assert ("codec.dt_mean" in payload["state_dict"]) is takes_dt


def test_costs_count_seconds_and_the_horizon_stays_in_seconds():
    p = parse_params({}).mpc
    states = torch.as_tensor(_states(6 * 30).reshape(6, 30, 4))
    for kind in ("hybrid", "height", "energy", "tip_energy", "report"):
        torch.testing.assert_close(make_cost(kind, dt=0.1)(states), 0.5 * make_cost(kind)(states))
    # time: only the running part (steps alive) halves; the final tie-break 0.5 alive(T) gap(T) keeps its weight
    tie_break = 0.5 * alive_mask(states)[:, -1] * height_gap(states[:, -1])
    torch.testing.assert_close(make_cost("time", dt=0.1)(states), 0.5 * make_cost("time")(states) + 0.5 * tie_break)
    ctrl = make_controller("oracle", p.planner, p.cost, dt=0.1)
    assert ctrl.horizon == 30 and ctrl.dynamics.dt == 0.1
    assert make_controller("oracle", p.planner, p.cost).horizon == 15


class _Hold:
    """Always torque 0: the Acrobot stays near rest and never reaches the line."""

    def reset(self, seeds):
        pass

    def observe(self, states, actions, idx=None):
        pass

    def act(self, states, idx=None):
        return np.ones(len(states), dtype=np.int64)


def test_episodes_at_another_rate_run_gymnasium_at_that_step_with_the_cap_in_steps():
    episodes = run_episodes(RandomController(0), [3, 4], max_steps=40, dt=0.1)
    for e in episodes:
        assert e.steps == 40 and e.dt == 0.1 and e.seconds == pytest.approx(4.0)
        np.testing.assert_allclose(acrobot.step(e.states[:-1], e.actions, 0.1), e.states[1:], atol=1e-10)
    # 100 s at 0.1 s is 1,000 steps: the cap replaces Acrobot-v1's 500-step TimeLimit
    (long,) = run_episodes(_Hold(), [5], max_steps=1000, dt=0.1)
    assert long.steps == 1000 and not long.terminated and long.seconds == pytest.approx(100.0)


def test_queries_hold_the_signal_and_score_in_seconds():
    pre = _states(6)
    signal = np.random.default_rng(0).integers(0, 3, size=(6, 30))
    queries = continuous.make_queries("s", pre, signal, 0.05, 1.0, 2, seed=0)
    assert [q.signal for q in queries] == ["random", "held"]
    held = queries[1]
    assert held.actions.shape == (6, 20) and held.history_actions.shape == (6, 2)
    np.testing.assert_array_equal(np.concatenate([held.history_actions, held.actions], 1), np.repeat(signal, 4, 1)[:, :22])
    np.testing.assert_allclose(acrobot.step(held.states[:, 0], held.actions[:, 0], 0.05), held.states[:, 1], atol=1e-12)
    assert continuous.held_factor(0.4) is None and continuous.held_factor(0.1) == 2
    m = continuous.query_metrics(held.states, held, 0.5, [0.5])
    assert m["valid_horizon_s"] == pytest.approx(1.0)  # the plant predicts itself over the whole second
    node = _model("node")
    pred = continuous.predict_at(node, held)
    assert pred.shape == held.states.shape and np.all(pred[:, 0] == held.states[:, 0])
    with torch.inference_mode():  # the query's step, from the query's starts: the model's own rollout at 0.05 s
        own = node.rollout(torch.as_tensor(held.states[:, 0], dtype=torch.float32), torch.as_tensor(held.actions), dt=0.05)
    np.testing.assert_allclose(pred[:, 1:], own.double().numpy(), atol=2e-5)
    assert 0 <= continuous.query_metrics(pred, held, 1e-9, [])["valid_horizon_s"] < 0.05  # crosses within its first step


def _stepped_node():
    """A small double-precision NODE with sub-steps of at most 0.1 s, its codec fitted on a little random data."""
    torch.manual_seed(0)
    codec = Codec()
    s, _, _ = to_windows(collect(500, 50, "mixture", MIX, 20.0, seed=0), 1)
    codec.fit(s[:, 0], s[:, 1])
    return build_model("node", codec, hidden=[16], step_size=0.1).double()


def test_rows_with_own_steps_and_a_step_size_do_not_depend_on_their_batch():
    node = _stepped_node()
    x, a = torch.as_tensor(_states(6), dtype=torch.float64), torch.randint(0, 3, (6,))
    dts = torch.tensor([0.05, 0.4, 0.1, 0.25, 0.05, 0.4], dtype=torch.float64)
    with torch.no_grad():
        batch = node.integrate_rows(x, a, dts)
        alone = torch.cat([node.integrate_rows(x[i : i + 1], a[i : i + 1], dts[i : i + 1]) for i in range(6)])
    # A one-row product may take another kernel than a three-row one (planning/mpc.py): float64 rounding, not bits;
    # the grouping bug this guards against was 6.5e-4 off.
    torch.testing.assert_close(batch, alone, atol=1e-12, rtol=0)
    assert node._substeps(dts).tolist() == [1, 4, 1, 3, 1, 4]


def test_a_step_size_takes_equal_substeps_whether_dt_is_one_number_or_one_per_row():
    # Before: a scalar dt went through torchdiffeq's step_size grid (0.1 + 0.1 + a short 0.05 over 0.25 s) while
    # per-row dts took three equal steps, 6.5e-4 rad apart after one step.
    node = _stepped_node()
    with torch.no_grad():
        for p in node.parameters():
            p.normal_(0, 0.3)
    x, a = torch.as_tensor(_states(8), dtype=torch.float64), torch.randint(0, 3, (8,))
    with torch.no_grad():
        by_hand = x
        for _ in range(3):  # three equal sub-steps of its scheme
            by_hand = node._fused_step(by_hand, a, 0.25 / 3)
        scalar = node.integrate(x, a, torch.tensor([0.0, 0.25], dtype=torch.float64))[-1]
        rows = node.integrate_rows(x, a, torch.full((8,), 0.25, dtype=torch.float64))
        one_step, row_steps = node.step(x, a, None, 0.25)[0], node.step(x, a, None, torch.full((8,), 0.25, dtype=torch.float64))[0]
    torch.testing.assert_close(scalar, by_hand, atol=1e-10, rtol=0)
    torch.testing.assert_close(rows, by_hand, atol=1e-10, rtol=0)
    torch.testing.assert_close(one_step, row_steps, atol=1e-10, rtol=0)
    assert node.substeps(0.25) == 3 and node.substeps(0.2) == 2 and node.substeps(float(torch.tensor(0.2))) == 2


def test_the_registry_model_of_a_dt_input_model_needs_dt_and_answers_at_it():
    import pandas as pd

    from nodempc.data.table import STATE_COLUMNS
    from nodempc.tracking.registry import predict_frame

    mlp = _model("mlp", dt_input=True)
    x = _states(4)
    frame = pd.DataFrame(x, columns=list(STATE_COLUMNS)).assign(action=[0, 1, 2, 1])
    with pytest.raises(ValueError, match="dt column"):  # before: silently predicted over 0.2 s
        predict_frame(mlp, frame)
    got = predict_frame(mlp, frame.assign(dt=0.1)).to_numpy()
    with torch.no_grad():
        want = mlp.step(torch.as_tensor(x, dtype=torch.float32), torch.tensor([0, 1, 2, 1]), None, 0.1)[0].double().numpy()
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert not np.allclose(got, predict_frame(mlp, frame.assign(dt=0.2)).to_numpy())
    fixed = _model("mlp")
    assert predict_frame(fixed, frame).shape == (4, 4)  # a fixed-step model still answers at its own step without dt
