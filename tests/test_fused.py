"""The fused planning rollouts (planning/fused.py) predict what the models' own rollouts predict."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from nodempc.config import CostParams, PlannerParams
from nodempc.data.codec import Codec
from nodempc.models import build_model
from nodempc.planning import make_controller
from nodempc.planning.episodes import run_episodes
from nodempc.planning.fused import FusedGRU, FusedMLP, FusedNODE, fused_rollout, prefix_tree_rollout, true_rollout
from nodempc.planning.mpc import ModelDynamics, TrueDynamics
from nodempc.plants import acrobot

# One float32 step rounds differently when the codec's standardisation is folded into the weights
# (~1e-7 relative per operation). Over a short horizon the chaos of the dynamics amplifies that, so the
# test bounds the first step tightly and the whole horizon loosely.
FIRST_STEP_ATOL, HORIZON_ATOL = 2e-5, 2e-3


def _codec(features="trig", target="delta", action_input="onehot", wrap_outputs=True):
    codec = Codec(features, target, action_input, wrap_outputs)
    rng = np.random.default_rng(0)
    states = rng.uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH, size=(500, 4))
    nxt = acrobot.step(states, rng.integers(0, 3, 500))
    codec.fit(states, nxt)  # statistics far from (0, 1), so that folding them is tested
    return codec


def _model(name, codec, **arch):
    torch.manual_seed(0)
    model = build_model(name, codec, **arch)
    with torch.no_grad():  # the last layer starts near zero: make the model predict something
        for p in model.parameters():
            p.add_(0.2 * torch.randn_like(p))
    return model.eval()


def _inputs(n=64, horizon=10):
    g = torch.Generator().manual_seed(1)
    high = torch.tensor(acrobot.STATE_HIGH, dtype=torch.float32)
    return (2 * torch.rand(n, 4, generator=g) - 1) * high * 0.8, torch.randint(0, 3, (n, horizon), generator=g)


def _check(model, kind):
    fused = fused_rollout(model)
    assert isinstance(fused, kind)
    states, actions = _inputs()
    hidden = model.filter(states[:, None].expand(-1, 3, -1), actions[:, :3]) if model.recurrent else None
    with torch.inference_mode():
        ref, got = model.rollout(states, actions, hidden), fused(states, actions, hidden)
    assert got.shape == ref.shape and got.dtype == torch.float32
    np.testing.assert_allclose(got[:, 0].numpy(), ref[:, 0].numpy(), atol=FIRST_STEP_ATOL)
    np.testing.assert_allclose(got.numpy(), ref.numpy(), atol=HORIZON_ATOL)
    assert ref[:, -1].std() > 0.1  # the model moves the state: the comparison is not between two constants


@pytest.mark.parametrize(
    "codec",
    [
        dict(),
        dict(features="raw", target="next", action_input="index", wrap_outputs=False),
        dict(target="next", action_input="index"),
        dict(features="raw", wrap_outputs=False),
    ],
    ids=["default", "report-style", "next-target", "raw-delta"],
)
@pytest.mark.parametrize("activation", ["silu", "relu", "elu", "tanh"])
def test_fused_mlp_predicts_what_the_mlp_predicts(codec, activation):
    _check(_model("mlp", _codec(**codec), hidden=[32, 24], activation=activation), FusedMLP)


@pytest.mark.parametrize("method", ["rk4_classic", "rk4"])
@pytest.mark.parametrize("codec", [dict(), dict(target="next", action_input="index"), dict(features="raw")], ids=["default", "next", "raw"])
def test_fused_node_predicts_what_the_node_predicts(method, codec):
    _check(_model("node", _codec(**codec), hidden=[32, 32], method=method), FusedNODE)


@pytest.mark.parametrize("codec", [dict(), dict(features="raw", target="next", action_input="index")], ids=["default", "raw-next-index"])
@pytest.mark.parametrize("head", [[16], []], ids=["head", "linear-head"])
def test_fused_gru_predicts_what_the_gru_predicts_from_its_context(codec, head):
    _check(_model("gru", _codec(**codec), hidden_size=16, head=head, window=4), FusedGRU)


def test_networks_of_one_linear_layer_fold_both_ends():
    """The report's GRU has a single Linear head; an MLP or a NODE field may too."""
    _check(_model("mlp", _codec(), hidden=[]), FusedMLP)
    _check(_model("node", _codec(), hidden=[]), FusedNODE)


def test_models_without_a_fused_form_plan_with_their_own_rollout():
    assert fused_rollout(_model("node", _codec(), hidden=[8], method="dopri5")) is None
    assert fused_rollout(_model("node", _codec(), hidden=[8], action="state", mechanical_prior=False)) is None
    assert fused_rollout(_model("node", _codec(), hidden=[8], mechanical_prior=False)) is None
    assert fused_rollout(_model("node", _codec(wrap_outputs=False), hidden=[8])) is None
    assert fused_rollout(_model("node", _codec(), hidden=[8], method="rk4_classic", step_size=0.05)) is None
    dopri = _model("node", _codec(), hidden=[8], method="dopri5")
    ctrl = make_controller("node", PlannerParams(horizon=3, samples=8, iterations=1), CostParams(), dopri)
    assert ctrl.dynamics.fused is None


def test_numpy_oracle_is_gymnasiums_step():
    """Equal to env.step to 1e-12 and bit for bit on nearly every row (NumPy's vectorised cos/sin can
    round the last bit unlike the scalar path Gymnasium's one state takes)."""
    rng = np.random.default_rng(0)
    env = gym.make("Acrobot-v1").unwrapped
    env.reset(seed=0)
    n, horizon = 400, 5
    starts = rng.uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH, size=(n, 4))
    actions = rng.integers(0, 3, size=(n, horizon))
    got = true_rollout(torch.tensor(starts), torch.tensor(actions)).numpy()
    expected = np.empty_like(got)
    for i in range(n):
        env.state = starts[i].copy()
        for t in range(horizon):
            env.step(int(actions[i, t]))
            expected[i, t] = env.state
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    assert np.mean(np.all(got == expected, axis=(1, 2))) > 0.95


def test_fused_gru_reads_its_context_as_the_gru_does():
    model = _model("gru", _codec(), hidden_size=32, head=[32], window=5)
    states, actions = _inputs(n=24, horizon=4)
    hist = states[:, None] + 0.1 * torch.arange(4.0)[None, :, None]
    with torch.inference_mode():
        np.testing.assert_allclose(fused_rollout(model).filter(hist, actions).numpy(), model.filter(hist, actions).numpy(), atol=1e-5)


@pytest.mark.parametrize("activation", ["relu", "elu", "tanh"])
def test_fused_node_with_other_activations(activation):
    _check(_model("node", _codec(), hidden=[32, 32], activation=activation), FusedNODE)


def test_a_model_made_under_inference_mode_still_plans():
    with torch.inference_mode():
        model = _model("mlp", _codec(), hidden=[16])
    ctrl = make_controller("mlp", PlannerParams(horizon=3, samples=8, iterations=1), CostParams(), model)
    assert ctrl.dynamics.fused is not None and ctrl.act(np.zeros((1, 4))).shape == (1,)


def test_tiny_batches_share_prefixes_with_padding():
    dyn = ModelDynamics(_model("mlp", _codec(), hidden=[32]))
    starts, seqs = torch.zeros(1, 4), torch.tensor([[[0, 1, 2], [0, 1, 1], [2, 2, 2]]])
    with torch.inference_mode():
        tree = prefix_tree_rollout(dyn.step, starts, seqs)
        dense = dyn.rollout(starts.expand(9, 4), seqs[0].repeat(3, 1))[:3]  # >= 8 rows, as the tree pads to
    # MKL's float32 products round a row alike whatever the row count on the branches seen natively here, not under its
    # COMPATIBLE branch (7.6e-6 to 9.5e-6 on states of ~14), which promises nothing across row counts: float32 rounding.
    assert tree.dtype == torch.float32
    torch.testing.assert_close(tree[0], dense, atol=5e-5, rtol=0)


@pytest.mark.parametrize("name", ["oracle", "mlp", "node", "gru"])
def test_fused_and_reference_planning_act_alike(name):
    """Same samples, costs within float32 rounding: the same plans, step after step, on the real plant."""
    model = None if name == "oracle" else _model(name, _codec(), **_ARCH[name])
    planner = PlannerParams(horizon=8, samples=40, iterations=2)
    runs = [run_episodes(make_controller(name, planner, CostParams(), model, seed=0, fused=f), [7, 8], max_steps=20) for f in (True, False)]
    for fused, ref in zip(*runs, strict=True):
        agree = np.mean(fused.actions == ref.actions)
        assert agree >= 0.9, f"{name}: fused and reference planning agree on {agree:.0%} of actions"


# Widths that are multiples of 32 floats, as the defaults' (128, 192): torch's vectorised loops then have
# no scalar remainder, whose rounding of exp/cos can differ from the vector code's in the last bit.
_ARCH = {"gru": dict(hidden_size=32, head=[32], window=3), "mlp": dict(hidden=[32]), "node": dict(hidden=[32])}


@pytest.mark.parametrize("name", ["oracle", "mlp", "node", "gru"])
@pytest.mark.parametrize("fused", [True, False], ids=["fused", "reference"])
def test_prefix_tree_rollout_is_the_dense_rollout_bit_for_bit(name, fused):
    """Each distinct prefix computed once gives exactly the numbers of every row computed (fused steps and
    the oracle): a row's prediction depends on its own inputs only, and the tree feeds it the same ones."""
    dyn = TrueDynamics(fused=fused) if name == "oracle" else ModelDynamics(_model(name, _codec(), **_ARCH[name]), fused=fused)
    g = torch.Generator().manual_seed(3)
    e, m, horizon = 3, 37, 9  # 37 samples: rows of different problems do not line up with any SIMD width
    starts = ((2 * torch.rand(e, 4, generator=g) - 1) * torch.tensor(acrobot.STATE_HIGH) * 0.5).to(dyn.dtype)
    seqs = torch.multinomial(torch.tensor([0.8, 0.1, 0.1]), e * m * horizon, replacement=True, generator=g).reshape(e, m, horizon)
    with torch.inference_mode():  # as the controller plans
        hidden = dyn.context(starts[:, None].expand(-1, 2, -1), seqs[:, 0, :2]) if dyn.recurrent else None
        dense = dyn.rollout(starts.repeat_interleave(m, 0), seqs.reshape(-1, horizon), None if hidden is None else hidden.repeat_interleave(m, 0))
        tree = prefix_tree_rollout(dyn.step, starts, seqs, hidden)
    if name == "oracle":  # float64 NumPy-free torch ops row by row: the same bits at any row count on every CPU
        assert torch.equal(tree.reshape(-1, horizon, 4), dense)
    elif fused:  # float32 matrix products: row count and MKL's branch move the last bits (see the test above)
        torch.testing.assert_close(tree.reshape(-1, horizon, 4), dense, atol=5e-5, rtol=0)
    else:  # the models' own steps take cos of (K,) columns, whose vector loop's scalar end moves with K
        np.testing.assert_allclose(tree.reshape(-1, horizon, 4).numpy(), dense.numpy(), atol=1e-4)
    # and it shared: the concentrated samples have far fewer distinct prefixes than rows
    calls = []
    with torch.inference_mode():
        prefix_tree_rollout(lambda s, a, h: (calls.append(len(a)) or dyn.step(s, a, h)), starts, seqs, hidden)
    assert 8 <= calls[0] <= 9 and sum(calls) < 0.6 * e * m * horizon  # <= 3 first-step nodes per problem, padded to 8


def test_a_model_trained_after_the_controller_was_built_plans_with_its_new_weights():
    model = _model("mlp", _codec(), hidden=[32])
    ctrl = make_controller("mlp", PlannerParams(horizon=4, samples=16, iterations=1), CostParams(), model)
    states, actions = _inputs(n=16, horizon=4)
    before = ctrl.dynamics.rollout(states, actions).clone()
    with torch.no_grad():  # what an optimiser step does: change the parameters in place
        model.net[-1].bias.add_(0.5)
    ctrl.act(np.zeros((1, 4)))  # the controller syncs before it plans
    after = ctrl.dynamics.rollout(states, actions)
    with torch.inference_mode():
        np.testing.assert_allclose(after.numpy(), model.rollout(states, actions).numpy(), atol=HORIZON_ATOL)
    assert not torch.allclose(before, after)
