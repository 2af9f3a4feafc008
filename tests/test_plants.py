"""The batched Pendulum-v1, CartPole-v1 and MountainCar-v0 against Gymnasium's own environments."""

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from nodempc.plants import cartpole, mountain_car, pendulum

PLANTS = (pendulum, cartpole, mountain_car)
ATOL = 1e-12
# Pendulum-v1's reward with a float32 torque (its action space's dtype): Gymnasium rounds u^2 and 0.001 u^2 in float32,
# its u**2 a scalar libm pow. The batch computes u^2 through NumPy's array pow loop, which NumPy dispatches by CPU: its
# baseline loop calls libm and agrees to the bit, its AVX-512 loop (X86_V4, on AVX-512 CPUs Intel and AMD alike) rounds
# differently in ~11% of draws, by a float32 ulp of 0.001 u^2 (<= 4.7e-10 at |u| <= 2). So float32 rewards compare at
# two float32 ulps of the largest torque cost, not bit for bit; float64 states and rewards stay at ATOL.
F32_REWARD_ATOL = 2 * float(np.spacing(np.float32(0.001 * pendulum.MAX_TORQUE**2)))


@pytest.fixture(params=PLANTS, ids=lambda p: p.NAME)
def plant(request):
    return request.param


def make(plant, seed=0):
    e = gym.make(plant.ENV_ID)
    e.reset(seed=seed)
    return e


def env_step(env, plant, state, action):
    """One step of the raw env from ``state``: (next state, reward, terminated, observation)."""
    env.state = state.copy()
    if plant is cartpole:
        env.steps_beyond_terminated = None  # a fresh step, not one after termination
    act = np.array([action]) if plant is pendulum else int(action)
    obs, reward, terminated, truncated, _ = env.step(act)
    assert not truncated
    return np.array(env.state, dtype=np.float64), reward, terminated, obs


def random_states(plant, rng, n):
    """(n, STATE_DIM) states from the valid box, widened where Gymnasium's own states go beyond it."""
    if plant is pendulum:  # theta is unbounded in Gymnasium
        return np.stack([rng.uniform(-4 * np.pi, 4 * np.pi, n), rng.uniform(-8, 8, n)], -1)
    if plant is mountain_car:  # the left wall and the goal, often
        s = rng.uniform(mountain_car.STATE_LOW, mountain_car.STATE_HIGH, size=(n, 2))
        s[: n // 4, 0] = rng.uniform(-1.2, -1.1, n // 4)
        s[n // 4 : n // 2, 0] = rng.uniform(0.4, 0.6, n // 4)
        return s
    return rng.uniform(cartpole.STATE_LOW, cartpole.STATE_HIGH, size=(n, 4))


def random_actions(plant, rng, n, dtype=np.float64):
    if plant is pendulum:  # torques beyond the limits too, to see them clipped
        return rng.uniform(-3, 3, n).astype(dtype)
    return rng.integers(0, plant.N_ACTIONS, n)


def test_constants_are_the_envs(plant):
    env = make(plant)
    u = env.unwrapped
    assert gym.spec(plant.ENV_ID).max_episode_steps == plant.MAX_EPISODE_STEPS
    assert plant.ACTION_KIND == ("continuous" if plant is pendulum else "discrete")
    if plant is pendulum:
        assert (u.dt, u.g, u.m, u.l, u.max_speed, u.max_torque) == (pendulum.DT, pendulum.GRAVITY, pendulum.MASS, pendulum.LENGTH,
                                                                   pendulum.MAX_SPEED, pendulum.MAX_TORQUE)
        assert u.action_space.low[0] == pendulum.ACTION_LOW and u.action_space.high[0] == pendulum.ACTION_HIGH
        assert pendulum.N_ACTIONS == 0
    elif plant is cartpole:
        assert u.kinematics_integrator == "euler" and u.tau == cartpole.DT and u.force_mag == cartpole.FORCES[1] == -cartpole.FORCES[0]
        assert (u.gravity, u.masscart, u.masspole, u.length) == (cartpole.GRAVITY, cartpole.MASS_CART, cartpole.MASS_POLE, cartpole.LENGTH)
        assert (u.x_threshold, u.theta_threshold_radians) == (cartpole.X_THRESHOLD, cartpole.THETA_THRESHOLD)
        np.testing.assert_allclose(u.observation_space.high[[0, 2]], cartpole.STATE_HIGH[[0, 2]], rtol=1e-7)
    else:
        assert (u.min_position, u.max_position, u.max_speed) == (mountain_car.MIN_POSITION, mountain_car.MAX_POSITION, mountain_car.MAX_SPEED)
        assert (u.goal_position, u.goal_velocity, u.force, u.gravity) == (mountain_car.GOAL_POSITION, mountain_car.GOAL_VELOCITY,
                                                                         mountain_car.FORCE, mountain_car.GRAVITY)
    if plant is not pendulum:
        assert u.action_space.n == plant.N_ACTIONS == len(plant.FORCES)
    env.close()


def test_batched_step_matches_env_step(plant):
    env, rng = make(plant).unwrapped, np.random.default_rng(0)
    # Pendulum-v1's torque is float32 in its action space: Gymnasium then rounds u and 0.001 u^2 in float32.
    for dtype in (np.float64, np.float32) if plant is pendulum else (np.float64,):
        states, actions = random_states(plant, rng, 2000), random_actions(plant, rng, 2000, dtype)
        expected = [env_step(env, plant, s, a) for s, a in zip(states, actions, strict=True)]
        nxt = plant.step(states, actions)
        np.testing.assert_allclose(nxt, np.array([e[0] for e in expected]), rtol=0, atol=ATOL)
        reward_atol = F32_REWARD_ATOL if dtype is np.float32 else ATOL
        np.testing.assert_allclose(plant.reward(states, actions), [e[1] for e in expected], rtol=0, atol=reward_atol)
        terminated = np.array([e[2] for e in expected])
        np.testing.assert_array_equal(plant.is_terminal(nxt), terminated)
    if plant is cartpole:
        assert 0.1 < terminated.mean() < 0.9
    if plant is mountain_car:
        stopped = (nxt[:, 0] == mountain_car.MIN_POSITION) & (nxt[:, 1] == 0)
        assert stopped.sum() > 50 and terminated.sum() > 50  # the left wall and the goal are both exercised


def _policy(plant, rng, state, t):
    if plant is pendulum:  # pump energy, then spin: theta leaves [-pi, pi]; float32 as the action space
        return np.float32(2.0 * np.sign(state[1]) if t % 7 else rng.uniform(-2.5, 2.5))
    if plant is mountain_car:  # push along the velocity: reaches the goal
        return 2 if state[1] >= 0 else 0
    return int(rng.integers(2))


def test_trajectories_from_reset_match_env(plant):
    env, rng = make(plant, seed=1), np.random.default_rng(1)
    u = env.unwrapped
    s, ends, thetas = np.array(u.state, dtype=np.float64), 0, []
    for t in range(400):
        a = _policy(plant, rng, s, t)
        r_plant = plant.reward(s[None], np.array([a]))[0]  # from the state before the step
        s = plant.step(s[None], np.array([a]))[0]
        _, r, terminated, truncated, _ = env.step(np.array([a]) if plant is pendulum else a)
        np.testing.assert_allclose(s, np.array(u.state, dtype=np.float64), rtol=0, atol=ATOL)
        assert abs(r_plant - r) <= (F32_REWARD_ATOL if plant is pendulum else ATOL)  # the policy's torques are float32
        assert bool(plant.is_terminal(s)) == terminated
        thetas.append(s[0])
        if terminated or truncated:
            ends += int(terminated)
            env.reset()
            s = np.array(u.state, dtype=np.float64)
    if plant is pendulum:
        assert np.abs(thetas).max() > 3 * np.pi  # Gymnasium never wraps theta, nor does the plant
    else:
        assert ends >= 1
    env.close()


def test_torch_matches_numpy(plant):
    rng = np.random.default_rng(3)
    x, a = random_states(plant, rng, 1000), random_actions(plant, rng, 1000)
    xt, at = torch.tensor(x), torch.tensor(a)
    for f in (plant.step, plant.reward):
        got = f(xt, at)
        assert got.dtype == torch.float64
        np.testing.assert_allclose(got.numpy(), f(x, a), rtol=0, atol=ATOL)
    for f in (plant.wrap_and_clip, plant.energy):
        np.testing.assert_allclose(f(xt).numpy(), f(x), rtol=0, atol=ATOL)
    nxt = plant.step(x, a)
    np.testing.assert_array_equal(plant.is_terminal(torch.tensor(nxt)).numpy(), plant.is_terminal(nxt))


def test_dt_per_row_and_batch_axes(plant):
    rng = np.random.default_rng(4)
    x, a = random_states(plant, rng, 60), random_actions(plant, rng, 60)
    np.testing.assert_array_equal(plant.step(x, a, np.full(60, plant.DT)), plant.step(x, a))
    np.testing.assert_array_equal(plant.step(x.reshape(3, 20, -1), a.reshape(3, 20)).reshape(60, -1), plant.step(x, a))
    assert plant.is_terminal(x.reshape(3, 20, -1)).shape == (3, 20)


def test_energy_changes_by_the_power_of_the_action(plant):
    """Over a tiny step the energy changes at the rate force * velocity: energy and dynamics agree."""
    rng = np.random.default_rng(5)
    high = plant.STATE_HIGH * 0.9
    x = rng.uniform(-high, high, size=(200, plant.STATE_DIM))
    if plant is mountain_car:
        x[:, 0] = rng.uniform(-1.1, 0.5, 200)
    a = random_actions(plant, rng, 200)
    h = 1e-7
    rate = (plant.energy(plant.step(x, a, h)) - plant.energy(x)) / h
    if plant is pendulum:
        power = np.clip(a, -2, 2) * x[:, 1]
    elif plant is cartpole:
        power = np.asarray(cartpole.FORCES)[a] * x[:, 1]
    else:
        power = np.asarray(mountain_car.FORCES)[a] * x[:, 1]
    scale = np.abs(plant.energy(x)).max()
    np.testing.assert_allclose(rate, power, rtol=0, atol=1e-5 * max(scale, 1e-3))


def test_energy_known_answers():
    assert pendulum.energy(np.array([0.0, 0.0])) == pytest.approx(pendulum.UPRIGHT_ENERGY)
    assert pendulum.energy(np.array([np.pi, 0.0])) == pytest.approx(-pendulum.UPRIGHT_ENERGY)
    assert cartpole.pole_energy(np.zeros(4)) == pytest.approx(cartpole.UPRIGHT_ENERGY) == cartpole.energy(np.zeros(4))
    assert cartpole.energy(np.array([1.0, 2.0, 0.0, 0.0])) == pytest.approx(0.5 * cartpole.TOTAL_MASS * 4 + cartpole.UPRIGHT_ENERGY)
    assert mountain_car.energy(np.array([mountain_car.GOAL_POSITION, 0.0])) == pytest.approx(mountain_car.GOAL_ENERGY)
    env = gym.make("MountainCar-v0").unwrapped
    xs = np.linspace(-1.2, 0.6, 7)
    np.testing.assert_allclose(mountain_car.height(np.stack([xs, 0 * xs], -1)), env._height(xs), rtol=0, atol=ATOL)


def test_observation_round_trip(plant):
    env, rng = make(plant).unwrapped, np.random.default_rng(6)
    states, actions = random_states(plant, rng, 200), random_actions(plant, rng, 200)
    for s, a in zip(states, actions, strict=True):
        nxt, _, _, obs = env_step(env, plant, s, a)
        assert obs.dtype == np.float32
        back = plant.state_from_observation(obs)
        if plant is pendulum:  # theta only modulo 2 pi
            np.testing.assert_allclose(back[0], pendulum.angle_normalize(nxt[0]), atol=1e-6)
        else:
            np.testing.assert_allclose(back, nxt, rtol=1e-6, atol=1e-9)
    batch = np.stack([env_step(env, plant, s, a)[3] for s, a in zip(states[:5], actions[:5], strict=True)])
    assert plant.state_from_observation(batch).shape == (5, plant.STATE_DIM)


def test_reset_states_are_the_envs_draws(plant):
    env = make(plant, seed=7)
    u = env.unwrapped
    draws = [np.array(u.state, dtype=np.float64)]
    for _ in range(4):
        env.reset()
        draws.append(np.array(u.state, dtype=np.float64))
    np.testing.assert_array_equal(plant.reset_states(np.random.default_rng(7), 5), np.array(draws))
    many = plant.reset_states(np.random.default_rng(8), 20000)
    low, high = {pendulum: ([-np.pi, -1], [np.pi, 1]), cartpole: ([-0.05] * 4, [0.05] * 4), mountain_car: ([-0.6, 0], [-0.4, 0])}[plant]
    assert many.shape == (20000, plant.STATE_DIM) and np.all(many >= low) and np.all(many <= high)
    np.testing.assert_allclose(many.min(0), low, atol=1e-3)
    np.testing.assert_allclose(many.max(0), high, atol=1e-3)
    assert not plant.is_terminal(many).any() and np.all(plant.wrap_and_clip(many) == many)
    env.close()


def test_wrap_and_clip(plant):
    rng = np.random.default_rng(9)
    low = getattr(plant, "STATE_LOW", -plant.STATE_HIGH)
    inside = rng.uniform(low, plant.STATE_HIGH, size=(100, plant.STATE_DIM))
    np.testing.assert_allclose(plant.wrap_and_clip(inside), inside, rtol=0, atol=1e-15)
    far = inside * 10
    y = plant.wrap_and_clip(far)
    assert np.all(y >= low - 1e-12) and np.all(y <= plant.STATE_HIGH + 1e-12)
    if plant is pendulum:  # wrapping theta leaves the dynamics as they were, up to rounding
        np.testing.assert_allclose(np.cos(y[:, 0]), np.cos(far[:, 0]), atol=1e-12)
        x, a = inside * [10, 1], random_actions(plant, rng, 100)
        wrapped_first, wrapped_after = pendulum.step(pendulum.wrap_and_clip(x), a), pendulum.step(x, a)
        np.testing.assert_allclose(pendulum.angle_normalize(wrapped_first[:, 0] - wrapped_after[:, 0]), 0, atol=1e-12)
        np.testing.assert_allclose(wrapped_first[:, 1], wrapped_after[:, 1], rtol=0, atol=1e-12)
    yt = plant.wrap_and_clip(torch.tensor(far))
    np.testing.assert_allclose(yt.numpy(), y, rtol=0, atol=1e-12)


def test_pendulum_never_terminates_and_upright():
    x = np.array([[0.05, 3.0], [2 * np.pi - 0.05, 0.0], [0.2, 0.0], [np.pi, 0.0]])
    np.testing.assert_array_equal(pendulum.upright(x), [True, True, False, False])
    np.testing.assert_array_equal(pendulum.upright(torch.tensor(x), tol=0.3).numpy(), [True, True, True, False])
    assert pendulum.is_terminal(x).shape == (4,) and not pendulum.is_terminal(x).any()
    assert pendulum.is_terminal(torch.tensor(x)).dtype == torch.bool


# NumPy's dispatch targets above its x86-64 baseline, highest first; NPY_DISABLE_CPU_FEATURES=<these> runs a process
# as a CPU without them would (an unknown or absent feature is ignored).
_TARGETS = ("AVX512_SPR", "AVX512_ICL", "X86_V4", "X86_V3")


def _levels() -> list[str]:
    """The NumPy dispatch levels this CPU offers below its own: each disables one more target that is on here."""
    from numpy._core._multiarray_umath import __cpu_features__ as on

    return [" ".join(_TARGETS[: i + 1]) for i, f in enumerate(_TARGETS) if on.get(f)]


@pytest.mark.skipif(os.environ.get("NPY_DISABLE_CPU_FEATURES") is not None, reason="already one level's run")
@pytest.mark.parametrize("level", _levels() or ["none offered"])
def test_the_plant_tests_pass_at_each_numpy_cpu_level_this_cpu_offers(level):
    # Every CPU runs the suite at its own level; this runs the known-answer tests at each level below it, so an
    # AVX2 CI machine and an AVX-512 one check the same arithmetic.
    if level == "none offered":
        pytest.skip("this CPU has no NumPy dispatch target above the baseline")
    env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": level}
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__, "-k", "not numpy_cpu_level"],
                         env=env, cwd=Path(__file__).parents[1], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, f"NPY_DISABLE_CPU_FEATURES={level}:\n{out.stdout[-3000:]}"
