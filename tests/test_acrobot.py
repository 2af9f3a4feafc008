"""The batched dynamics against Gymnasium's own Acrobot-v1."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from nodempc.plants import acrobot


@pytest.fixture
def env():
    e = gym.make("Acrobot-v1")
    e.reset(seed=0)
    yield e.unwrapped
    e.close()


def test_batched_step_matches_env_step(env):
    rng = np.random.default_rng(0)
    states = rng.uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH, size=(300, 4))
    actions = rng.integers(0, 3, size=300)
    expected = []
    for s, a in zip(states, actions, strict=True):
        env.state = s.copy()
        env.step(int(a))
        expected.append(env.state.copy())
    np.testing.assert_allclose(acrobot.step(states, actions), np.array(expected), rtol=0, atol=1e-12)


def test_trajectory_matches_env_from_reset(env):
    rng = np.random.default_rng(1)
    s = env.state.astype(np.float64)
    for _ in range(200):
        a = int(rng.integers(3))
        s = acrobot.step(s[None], np.array([a]))[0]
        env.step(a)
        np.testing.assert_allclose(s, env.state, rtol=0, atol=1e-12)


def test_torch_matches_numpy():
    rng = np.random.default_rng(2)
    x = rng.uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH, size=(500, 4))
    a = rng.integers(0, 3, size=500)
    got = acrobot.step(torch.tensor(x), torch.tensor(a)).numpy()
    np.testing.assert_allclose(got, acrobot.step(x, a), rtol=0, atol=1e-12)


def test_termination_matches_env(env):
    rng = np.random.default_rng(3)
    for s in rng.uniform(-acrobot.STATE_HIGH, acrobot.STATE_HIGH, size=(200, 4)):
        env.state = s
        assert bool(acrobot.is_terminal(s)) == env._terminal()


def test_energy_and_observation():
    assert acrobot.energy(np.zeros(4)) == pytest.approx(-acrobot.UPRIGHT_ENERGY)
    assert acrobot.energy(np.array([np.pi, 0, 0, 0])) == pytest.approx(acrobot.UPRIGHT_ENERGY)
    s = np.array([0.3, -2.0, 1.0, -3.0])
    obs = np.array([np.cos(0.3), np.sin(0.3), np.cos(-2.0), np.sin(-2.0), 1.0, -3.0], dtype=np.float32)
    np.testing.assert_allclose(acrobot.state_from_observation(obs), s, atol=1e-6)


def test_wrap_and_clip_keep_states_valid():
    x = np.array([[7.0, -9.5, 100.0, -100.0]])
    y = acrobot.wrap_and_clip(x)
    assert np.all(np.abs(y) <= acrobot.STATE_HIGH + 1e-12)
    np.testing.assert_allclose(np.cos(y[0, :2]), np.cos(x[0, :2]))
    yt = acrobot.wrap_and_clip(torch.tensor(x))
    np.testing.assert_allclose(yt.numpy(), y, atol=1e-12)


def test_wrap_angle_of_a_diverged_rollout_is_quick_and_valid():
    x = np.array([1e11, -3e12, 7 * np.pi + 0.1, np.inf, np.nan])
    w = acrobot.wrap_angle(x)  # the plain +-2 pi loop would take 1e11 rounds (and never end for inf)
    assert np.all(np.abs(w[:3]) <= np.pi) and np.isnan(w[3:]).all()
    np.testing.assert_allclose(np.cos(w[:3]), np.cos(x[:3]), atol=1e-4)
    assert w[2] == pytest.approx(-np.pi + 0.1)
