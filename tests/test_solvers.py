"""The NODE's integrators: classic RK4 is the plant's own step, the fused planning step is the training step,
and the ODE's end state is compared wrapped with a wrapped next state."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn
from torchdiffeq import odeint

from nodempc.data import sample_starts
from nodempc.data.codec import Codec
from nodempc.models import build_model
from nodempc.plants import acrobot


class ExactField(nn.Module):
    """The true Acrobot vector field with the torque held, as a torchdiffeq function."""

    def __init__(self, torque: torch.Tensor):
        super().__init__()
        self.torque = torque

    def forward(self, t, y):  # noqa: ARG002
        return acrobot.dsdt(y, self.torque)


def _starts(n=64, seed=0):
    return sample_starts("energy_bounded", n, np.random.default_rng(seed), 20.0)


def test_rk4_classic_with_the_exact_field_is_gymnasiums_step():
    import nodempc.models.node  # noqa: F401  (registers rk4_classic)

    starts = _starts()
    actions = np.random.default_rng(1).integers(0, 3, len(starts))
    torque = torch.tensor(np.asarray(acrobot.TORQUES)[actions], dtype=torch.float64)
    y0 = torch.tensor(starts)
    t = torch.tensor([0.0, acrobot.DT], dtype=torch.float64)
    classic = odeint(ExactField(torque), y0, t, method="rk4_classic", options={"step_size": acrobot.DT})[-1].numpy()
    three_eighths = odeint(ExactField(torque), y0, t, method="rk4", options={"step_size": acrobot.DT})[-1].numpy()
    env = gym.make("Acrobot-v1").unwrapped
    env.reset(seed=0)
    gym_next = []
    for s, a in zip(starts, actions, strict=True):
        env.state = s.copy()
        env.step(int(a))
        gym_next.append(env.state.copy())
    gym_next = np.array(gym_next)
    np.testing.assert_allclose(acrobot.wrap_and_clip(classic), gym_next, atol=1e-12)
    # torchdiffeq's rk4 is the 3/8 rule: measurably another scheme (the reason for rk4_classic).
    err = np.abs(acrobot.wrap_angle(acrobot.wrap_and_clip(three_eighths)[:, :2] - gym_next[:, :2])).max(1)
    assert np.median(err) > 1e-5


@pytest.mark.parametrize("method", ["rk4_classic", "rk4"])
def test_fused_planning_step_is_the_training_step(method):
    torch.manual_seed(0)
    model = build_model("node", Codec(), hidden=[32, 32], method=method).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    s = torch.tensor(_starts(), dtype=torch.float32)
    a = torch.randint(0, 3, (len(s),))
    with torch.inference_mode():
        assert model._fusable()
        fused = model._fused_step(s, a)
        via_odeint = model.integrate(s, a, torch.tensor([0.0, acrobot.DT]))[-1]
    torch.testing.assert_close(fused, via_odeint, atol=1e-6, rtol=1e-6)
    # A model of the other scheme gives other numbers: the fused step follows the model's method.
    other = build_model("node", Codec(), hidden=[32, 32], method="rk4" if method == "rk4_classic" else "rk4_classic").eval()
    other.load_state_dict(model.state_dict())
    with torch.inference_mode():
        assert (other._fused_step(s, a) - fused).abs().max() > 1e-6


def test_node_with_next_target_compares_its_end_state_wrapped():
    """With ``target: next`` the data's next state is wrapped: an exact model must score zero loss on a
    transition that crosses +-pi (the report's code compared the unwrapped end state: 2 pi off)."""
    codec = Codec(features="raw", target="next", action_input="index", wrap_outputs=False)
    s = torch.tensor([[3.1, 0.0, 3.0, 0.0]], dtype=torch.float64)  # about to cross +pi
    for wrap_end, crosses_loss in ((True, 0.0), (False, (2 * np.pi) ** 2)):
        model = build_model("node", codec, hidden=[8], method="euler", mechanical_prior=True, wrap_end=wrap_end).double()
        with torch.no_grad():  # a field of zero accelerations: the end state is s + dt * velocity
            model.field.net[-1].weight.zero_()
            model.field.net[-1].bias.zero_()
        end = s.clone()
        end[:, 0] += acrobot.DT * s[:, 2]
        nxt = acrobot.wrap_and_clip(end)  # wrapped, as collected
        assert nxt[0, 0] < 0  # the transition crosses +-pi
        out, _ = model.forward_norm(s, torch.ones(1, dtype=torch.long), None)
        loss = float(((out - codec.target_norm(s, nxt)) ** 2).sum())
        assert loss == pytest.approx(crosses_loss, rel=1e-9, abs=1e-12)
