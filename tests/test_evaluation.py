"""Horizon metrics and swing-up costs on hand-made inputs with known answers."""

import numpy as np
import pytest
import torch

from nodempc.evaluation.horizon import EvalSet, angle_error, check_in_box, first_exit, horizon_metrics, perturbed_truth, valid_horizon, windows_of
from nodempc.models.training import DivergenceError
from nodempc.planning.costs import energy_gap, height_gap, make_cost
from nodempc.plants import acrobot


def test_valid_horizon_known_answers():
    err = np.array([[0, 0.1, 0.2, 0.6, 0.1], [0, 0.1, 0.2, 0.3, 0.4], [0, 0.9, 0.0, 0.0, 0.0]])
    # The crossing, interpolated between the last step below and the first above: 2 + 0.3 / 0.4, never, 0.5 / 0.9.
    np.testing.assert_allclose(valid_horizon(err, 0.5), [2.75, 4, 0.5 / 0.9])
    # Sampled at half the step, the same error curve gives the same horizon in time (a first-failing-step count would not).
    t = np.linspace(0, 1, 11)
    fine, coarse = valid_horizon((t**2)[None], 0.5) * 0.1, valid_horizon((t[::2] ** 2)[None], 0.5) * 0.2
    assert abs(fine[0] - coarse[0]) < 0.02 and abs(fine[0] - np.sqrt(0.5)) < 0.01


def test_angle_error_wraps():
    pred = np.array([[np.pi - 0.01, 0.0, 0, 0]])
    true = np.array([[-np.pi + 0.01, 0.3, 0, 0]])
    assert angle_error(pred, true)[0] == pytest.approx(0.3)


def test_horizon_metrics_known_answers():
    true = np.zeros((3, 11, 4))
    pred = true.copy()
    pred[:, :, 0] = np.linspace(0, 1.0, 11)  # th1 error grows by 0.1 a step: meets 0.5 at step 5, past it from step 6
    pred[0, :, 0] += 2 * np.pi  # a full turn is no error
    m = horizon_metrics(pred, true, 0.5, [1, 10])
    assert m["valid_horizon"] == pytest.approx(5) and m["angle_err_1"] == pytest.approx(0.1) and m["angle_err_10"] == pytest.approx(1.0)
    assert m["state_rmse_1"] == pytest.approx(0.1 / 2)
    assert m["left_box"] == pytest.approx(1 / 3)  # the start carried a full turn: outside [-pi, pi]
    assert first_exit(pred) == (0, 0) and first_exit(true) is None
    pred[0] = 0.0
    pred[2, 7:, 3] = 30.0  # |dtheta2| > 9 pi from step 7 on
    assert first_exit(pred) == (2, 7)
    with pytest.raises(DivergenceError, match="model mlp seed 1 on set reset: the rollout from start 2 left the valid state box at step 7"):
        check_in_box(pred, "model mlp seed 1 on set reset")
    check_in_box(true, "fine")
    pred[1, 3, 2] = np.nan
    with pytest.raises(FloatingPointError):
        horizon_metrics(pred, true, 0.5, [1])


def test_windows_and_perturbed_truth():
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 3, size=30)
    states = np.concatenate([np.zeros((1, 4)), np.cumsum(rng.normal(size=(30, 4)), 0)])
    es = windows_of("w", [(states, actions)], 10, (0, 5, 25))
    assert es.states.shape == (2, 11, 4) and np.array_equal(es.states[1], states[5:16])
    acts = rng.integers(0, 3, size=(4, 20))
    ref = perturbed_truth(EvalSet("t", np.zeros((4, 21, 4)), acts), 1e-6, seed=0)
    assert ref.shape == (4, 21, 4) and 0 < np.abs(ref[:, 0]).max() < 1e-5
    np.testing.assert_allclose(ref[:, 1], acrobot.step(ref[:, 0], acts[:, 0]), atol=1e-12)


def test_costs_at_known_states():
    upright = torch.tensor([[[np.pi, 0.0, 0.0, 0.0]]], dtype=torch.float64)
    hanging = torch.zeros(1, 1, 4, dtype=torch.float64)
    assert float(height_gap(upright)) == pytest.approx(0.0) and float(height_gap(hanging)) == pytest.approx(1.0)
    assert float(energy_gap(upright)) == pytest.approx(0.0) and float(energy_gap(hanging)) == pytest.approx(1.0)
    two = torch.cat([hanging, hanging], 1)  # two steps hanging still
    assert float(make_cost("hybrid")(two)) == pytest.approx(2 * (1 + 1 + 1))
    assert float(make_cost("height")(two)) == pytest.approx(2.0)
    assert float(make_cost("report")(two)) == pytest.approx(2 * 9.0)  # (tip - 1)^2 with the tip at -2
    reached = torch.cat([upright, hanging], 1)  # above the line at once: absorbing, nothing more to pay
    assert float(make_cost("hybrid")(reached)) == 0.0 and float(make_cost("time")(reached)) == 0.0


def test_random_sets_start_after_a_true_history():
    from nodempc.evaluation.horizon import random_action_set

    es = random_action_set("reset", "reset", 5, 10, seed=3, max_energy=20.0, history=4)
    assert es.states.shape == (5, 11, 4) and es.history_states.shape == (5, 4, 4) and es.history_actions.shape == (5, 4)
    # The history leads into the start: one true step from the last history state under its action.
    np.testing.assert_allclose(acrobot.step(es.history_states[:, -1], es.history_actions[:, -1]), es.states[:, 0], atol=1e-12)
    assert random_action_set("reset", "reset", 5, 10, seed=3, max_energy=20.0).history_states.shape == (5, 0, 4)


def test_gru_is_evaluated_as_it_plans_warmed_on_its_context():
    """The horizon stage predicts with the GRU as the MPC does: read the last window - 1 true steps, then roll out."""
    from nodempc.data.codec import Codec
    from nodempc.evaluation.horizon import predict, random_action_set
    from nodempc.models import build_model

    torch.manual_seed(0)
    gru = build_model("gru", Codec(), hidden_size=8, head=[8], window=4).eval()
    with torch.no_grad():
        for p in gru.parameters():
            p.add_(0.5 * torch.randn_like(p))
    es = random_action_set("energy_bounded", "energy_bounded", 6, 5, seed=1, max_energy=20.0, history=5)
    pred = predict(gru, es)
    hs = torch.tensor(es.history_states[:, -3:], dtype=torch.float32)
    hidden = gru.filter(hs, torch.tensor(es.history_actions[:, -3:]))  # context = window - 1 = 3 steps
    with torch.inference_mode():
        expected = gru.rollout(torch.tensor(es.states[:, 0], dtype=torch.float32), torch.tensor(es.actions), hidden).double().numpy()
        cold = gru.rollout(torch.tensor(es.states[:, 0], dtype=torch.float32), torch.tensor(es.actions)).double().numpy()
    np.testing.assert_allclose(pred[:, 1:], expected, atol=1e-6)
    assert np.abs(pred[:, 1:] - cold).max() > 1e-4  # a zero hidden state predicts otherwise
    short = random_action_set("reset", "reset", 2, 5, seed=1, max_energy=20.0, history=2)
    with pytest.raises(ValueError, match="history steps"):
        predict(gru, short)
