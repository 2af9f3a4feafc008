"""Transition models: shapes, encodings, the NODE integrator, training and checkpoints."""

import numpy as np
import pytest
import torch
from torch import nn

from nodempc.data import collect, to_windows
from nodempc.data.codec import Codec
from nodempc.models import MODELS, build_model, macs_per_step
from nodempc.models.node import NODEModel
from nodempc.models.training import (
    CheckpointError,
    DivergenceError,
    TrainConfig,
    evaluate_loss,
    load_checkpoint,
    save_checkpoint,
    train_model,
)
from nodempc.plants import acrobot

SMALL = {"mlp": {"hidden": [32, 32]}, "node": {"hidden": [32, 32]}, "gru": {"hidden_size": 16, "head": [16], "window": 4}}


@pytest.fixture(scope="module")
def data():
    table = collect(3000, 50, "mixture", {"reset": 0.5, "energy_bounded": 0.5}, 20.0, seed=0)
    one = to_windows(table, 1)
    return table, one


def _codec(one, **kw):
    codec = Codec(**kw)
    codec.fit(one[0][:, 0], one[0][:, 1])
    return codec


def _states(n: int, seed: int = 0) -> torch.Tensor:
    """(n, 4) states uniform over the valid box."""
    return torch.as_tensor(acrobot.STATE_HIGH * (2 * np.random.default_rng(seed).random((n, 4)) - 1), dtype=torch.float32)


def _perturbed(name, one, scale=0.3, seed=0, **arch):
    """A model whose weights are moved off their near-zero start, so that inputs and hidden state matter."""
    torch.manual_seed(seed)
    model = build_model(name, _codec(one), **{**SMALL[name], **arch})
    with torch.no_grad():
        for p in model.parameters():
            p.add_(scale * torch.randn_like(p))
    return model


def _stepped(model, states, actions, hidden):
    """What ``rollout`` promises: ``step`` after ``step``, each prediction (and hidden state) fed back."""
    preds = []
    for t in range(actions.shape[1]):
        states, hidden = model.step(states, actions[:, t], hidden)
        preds.append(states)
    return torch.stack(preds, 1)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_rollout_is_repeated_step_and_stays_in_the_box(name, data):
    _, one = data
    model = _perturbed(name, one)
    s, a = _states(7), torch.randint(0, 3, (7, 12), generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():  # as while planning
        roll = model.rollout(s, a)
        expected = _stepped(model, s, a, model.initial_hidden(7))
    assert roll.shape == (7, 12, 4)
    torch.testing.assert_close(roll, expected, rtol=0, atol=1e-6)
    assert (roll[:, 1:] - roll[:, :-1]).abs().amax((1, 2)).min() > 1e-3  # the states move: feeding back is tested
    with torch.no_grad():  # a big random output must still land in the valid box
        for p in model.parameters():
            p.normal_(0, 3.0)
        roll = model.rollout(s, a)
    assert torch.isfinite(roll).all()
    assert (roll.abs() <= torch.as_tensor(acrobot.STATE_HIGH, dtype=torch.float32) + 1e-5).all()


def test_gru_rollout_carries_the_hidden_state_it_is_given(data):
    table, one = data
    model = _perturbed("gru", one)
    states, actions = (torch.as_tensor(x) for x in to_windows(table, 4)[:2])
    history_s, history_a = states[:9, :3].float(), actions[:9, :3]  # (9, 3, 4), (9, 3): observed steps
    s, a = states[:9, 3].float(), torch.randint(0, 3, (9, 10), generator=torch.Generator().manual_seed(1))
    with torch.inference_mode():
        hidden = model.filter(history_s, history_a)  # (9, hidden_size)
        zeros = model.initial_hidden(9)
        from_history, from_zeros = model.rollout(s, a, hidden), model.rollout(s, a)
        expected = _stepped(model, s, a, hidden)
        expected_zeros = _stepped(model, s, a, zeros)
    assert hidden.shape == zeros.shape == (9, 16) and torch.equal(zeros, torch.zeros(9, 16))
    assert (hidden - zeros).abs().max() > 1e-2
    torch.testing.assert_close(from_history, expected, rtol=0, atol=1e-6)
    torch.testing.assert_close(from_zeros, expected_zeros, rtol=0, atol=1e-6)
    assert (from_history - from_zeros).abs().max() > 1e-3  # the given hidden state changes the prediction


def test_codec_round_trip(data):
    _, one = data
    codec = _codec(one)
    s = torch.as_tensor(one[0][:200, 0], dtype=torch.float32)
    n = torch.as_tensor(one[0][:200, 1], dtype=torch.float32)
    back = codec.decode(s, codec.target_norm(s, n))
    diff = back - n
    diff[:, :2] = acrobot.wrap_angle(diff[:, :2])
    assert diff.abs().max() < 1e-5
    t = codec.target_norm(torch.as_tensor(one[0][:, 0]), torch.as_tensor(one[0][:, 1]))
    assert torch.allclose(t.mean(0), torch.zeros(4, dtype=t.dtype), atol=1e-6) and torch.allclose(t.std(0), torch.ones(4, dtype=t.dtype), atol=1e-3)


class _Linear(nn.Module):
    """dy/dt = A y, a rotation plus decay with the known solution expm(A t) y0."""

    def __init__(self):
        super().__init__()
        self.A = torch.tensor([[-0.1, 1.0, 0, 0], [-1.0, -0.1, 0, 0], [0, 0, -0.5, 0], [0, 0, 0, 0.2]], dtype=torch.float64)
        self.actions = None
        self.nfe = 0

    def forward(self, t, y):  # noqa: ARG002
        return y @ self.A.T


@pytest.mark.parametrize(("method", "kw", "tol"), [("rk4", {"step_size": 0.01}, 1e-9), ("dopri5", {"rtol": 1e-9, "atol": 1e-11}, 1e-8)])
def test_node_integrator_known_solution(method, kw, tol):
    model = NODEModel(Codec(), hidden=[4], method=method, **kw)
    model.field = _Linear()
    y0 = torch.tensor([[1.0, 0.0, 2.0, -1.0]], dtype=torch.float64)
    times = torch.tensor([0.0, 0.5, 2.0], dtype=torch.float64)
    got = model.integrate(y0, torch.zeros(1, dtype=torch.long), times)  # (T, 1, 4)
    for i, t in enumerate(times):
        exact = torch.linalg.matrix_exp(model.field.A * t) @ y0[0]
        assert torch.allclose(got[i, 0], exact, atol=tol, rtol=0)


def _fit(name, data, seed=0, iterations=300, **cfg):
    table, one = data
    length = SMALL[name].get("window", 1)
    windows = to_windows(table, length)
    torch.manual_seed(seed)
    model = build_model(name, _codec(one), **SMALL[name])
    res = train_model(name, model, windows, windows, TrainConfig(iterations=iterations, eval_every=100, **cfg),
                      torch.Generator().manual_seed(seed), torch.device("cpu"), progress=False)
    return res, windows


@pytest.mark.parametrize("name", sorted(MODELS))
def test_brief_training_beats_no_change(name, data):
    res, windows = _fit(name, data)
    s, a = torch.as_tensor(windows[0], dtype=torch.float32), torch.as_tensor(windows[1])
    loss = evaluate_loss(res.model, s, a, free_run=False)
    codec = res.model.codec
    no_change = float(torch.mean(((torch.zeros(4) - codec.target_mean) / codec.target_std - codec.target_norm(s[:, :-1], s[:, 1:])) ** 2))
    assert loss < 0.5 * no_change
    assert res.curve[-1][1] < res.curve[0][1]


def test_seeded_training_is_deterministic(data):
    a, _ = _fit("mlp", data, seed=5, iterations=50)
    b, _ = _fit("mlp", data, seed=5, iterations=50)
    for (ka, va), (kb, vb) in zip(a.model.state_dict().items(), b.model.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb)
    c, _ = _fit("mlp", data, seed=6, iterations=50)
    assert not torch.equal(c.model.net[0].weight, a.model.net[0].weight)


def test_divergence_is_reported(data):
    with pytest.raises(DivergenceError, match=r"model 'mlp' diverged at iteration \d+"):
        _fit("mlp", data, iterations=200, lr=1e6, grad_clip=0.0, optimizer="sgd")


def test_checkpoint_round_trip_and_errors(data, tmp_path):
    res, windows = _fit("node", data, iterations=20)
    save_checkpoint(tmp_path / "m.pt", "node", res.model, SMALL["node"], {"seed": 0})
    loaded, payload = load_checkpoint(tmp_path / "m.pt")
    s = torch.as_tensor(windows[0][:5, 0], dtype=torch.float32)
    a = torch.as_tensor(windows[1][:5])
    assert torch.equal(loaded.rollout(s, a), res.model.rollout(s, a)) and payload["meta"]["seed"] == 0
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "none.pt")
    (tmp_path / "bad.pt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="not a readable model file"):
        load_checkpoint(tmp_path / "bad.pt")
    payload["arch"] = {"hidden": [64, 64]}  # weights of another configuration
    torch.save(payload, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="does not match its recorded configuration"):
        load_checkpoint(tmp_path / "other.pt")


@pytest.mark.parametrize("method", ["rk4_classic", "rk4"])  # the schemes with a fused step
def test_planning_step_equals_the_training_step(method, data):
    """Outside autograd (planning) the NODE takes a fused step; with autograd (training) it goes through odeint."""
    _, one = data
    model = _perturbed("node", one, method=method)
    s, a = _states(64), torch.randint(0, 3, (64,), generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        planning, _ = model.step(s, a)
    training, _ = model.step(s, a)
    assert training.requires_grad  # went through odeint with autograd on
    torch.testing.assert_close(planning, training.detach(), rtol=0, atol=1e-5)


def test_seeds_in_worker_processes_match_serial_training(data, tmp_path):
    from nodempc.data import split_by_episode
    from nodempc.models.fit import CodecConfig, fit_seeds

    table, _ = data
    train, test = split_by_episode(table, 0.2, seed=0)
    cfg = TrainConfig(iterations=40, eval_every=20, batch_size=16)
    runs = {}
    for workers in (1, 2):
        runs[workers] = fit_seeds("mlp", SMALL["mlp"], CodecConfig(), cfg, train, test, 0.2, [3, 4], tmp_path / str(workers),
                                  torch.device("cpu"), 1, workers=workers, progress=False)
    for serial, parallel in zip(runs[1], runs[2], strict=True):
        assert serial.seed == parallel.seed and serial.test_mse == parallel.test_mse
        assert set(serial.test_mse) == {"all", "reset", "energy_bounded"}
        a, b = load_checkpoint(serial.path)[0], load_checkpoint(parallel.path)[0]
        assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True))
    assert runs[1][0].test_mse != runs[1][1].test_mse  # the two seeds differ


def _linear_macs(dims: list[int]) -> int:
    """in x out of each Linear layer of a perceptron with these widths."""
    return sum(a * b for a, b in zip(dims[:-1], dims[1:], strict=True))


# Evaluations of the vector field per solver step.
FIELD_EVALS = {"rk4_classic": 4, "rk4": 4, "midpoint": 2, "euler": 1}


def test_macs_per_step_count_every_layer_and_solver_stage(data):
    _, one = data
    codec = _codec(one)
    assert codec.input_dim == 9  # cos/sin of both angles, both velocities, the one-hot action
    s, a = _states(5), torch.tensor([0, 1, 2, 1, 0])
    mlp = build_model("mlp", codec, hidden=[32, 32])
    assert macs_per_step(mlp, s, a) == _linear_macs([9, 32, 32, 4])
    gru = build_model("gru", codec, hidden_size=16, head=[16], window=4)
    assert macs_per_step(gru, s, a) == 3 * 16 * (9 + 16) + _linear_macs([16 + 9, 16, 4])  # 3 gates; head reads [h, x]
    field = _linear_macs([9, 32, 32, 2])  # one evaluation; the mechanical prior leaves 2 outputs to learn
    for method, evals in FIELD_EVALS.items():
        node = build_model("node", codec, hidden=[32, 32], method=method)
        assert macs_per_step(node, s, a) == evals * field, method
    two_steps = build_model("node", codec, hidden=[32, 32], method="midpoint", step_size=acrobot.DT / 2)
    assert macs_per_step(two_steps, s, a) == 2 * 2 * field
    adaptive = _perturbed("node", one, method="dopri5", hidden=[32, 32])  # moved off "no change": several steps
    adaptive.field.nfe = 0
    macs = macs_per_step(adaptive, s, a)
    assert adaptive.field.nfe > 4 and macs == adaptive.field.nfe * field
