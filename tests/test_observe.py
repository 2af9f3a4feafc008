"""Hidden states: the observation model, the observation-history models, the estimator and control from observations."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nodempc.evaluation.belief_horizon import angle_errors, observed_test, prediction_starts
from nodempc.models.belief_training import BeliefTrainConfig, build_belief_model, observe_episodes, prediction_loss, train_belief, windows
from nodempc.observation import ObservationModel, Observed, features
from nodempc.planning.belief_mpc import BeliefMPC
from nodempc.planning.episodes import run_episodes
from nodempc.planning.optimizers import CEM
from nodempc.plants import acrobot
from nodempc.studies import presets
from nodempc.studies.observe import StudyConfig, load_config


def _episodes(n: int, steps: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Random-action trajectories of the true plant from energetic starts (velocities that matter)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        s = [rng.uniform(-0.5, 0.5, 4) * np.array([np.pi, np.pi, 4, 8])]
        a = rng.integers(0, 3, steps)
        for u in a:
            s.append(acrobot.step(s[-1][None], np.array([u]))[0])
        out.append((np.array(s), a))
    return out


def test_conditions_parse_and_bad_settings_name_their_key():
    m = ObservationModel.from_name("angles-drop0.3-noise0.02")
    assert (m.kind, m.drop, m.noise, m.dim) == ("angles", 0.3, (0.02, 0.02, 0.0, 0.0), 4)
    assert m.name == "angles-drop0.3-noise0.02" and ObservationModel.from_name("state").name == "state"
    for kwargs, key in (({"kind": "pixels"}, "observe.kind"), ({"drop": 1.0}, "observe.drop"), ({"noise": (0.0, -1.0, 0.0, 0.0)}, "observe.noise")):
        with pytest.raises(ValueError, match=key):
            ObservationModel(**kwargs)
    with pytest.raises(ValueError, match="observation condition"):
        ObservationModel.from_name("angles-dropped")


def test_observations_are_seeded_per_episode_hide_velocities_and_drop_at_the_rate():
    states = _episodes(1, 2000, 0)[0][0]
    model = ObservationModel("angles", (0.02, 0.02, 0.0, 0.0), 0.3, seed=5)
    obs, mask = model.observe(states, model.rng(11))
    again, mask2 = model.observe(states, model.rng(11))
    np.testing.assert_array_equal(obs, again)
    np.testing.assert_array_equal(mask, mask2)
    assert obs.shape == (len(states), 4) and mask[0]
    assert abs((~mask).mean() - 0.3) < 0.05 and np.isnan(obs[~mask]).all()
    err = np.abs(np.arctan2(obs[mask, 1], obs[mask, 0]) - states[mask, 0])
    assert 0.01 < np.median(np.minimum(err, 2 * np.pi - err)) < 0.03  # noise of std 0.02 rad on the angle
    clean = ObservationModel("state").observe(states, np.random.default_rng(0))[0]
    np.testing.assert_allclose(clean, features(states, "state"))
    np.testing.assert_allclose(clean[:, 4:], states[:, 2:])


class _Spy:
    """A controller of observations that records what it is handed and acts from it deterministically."""

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def reset(self, seeds):
        self.seen = []

    def observe(self, observations, actions, idx=None):
        pass

    def act(self, observations, idx=None):
        self.seen.append(np.array(observations))
        return (np.nan_to_num(observations[:, 1]) > 0).astype(np.int64) * 2  # push with the sign of sin th1


class _NaNVelocities:
    """Replaces the velocity columns of the states a controller is handed by NaN."""

    def __init__(self, inner):
        self.inner = inner

    def reset(self, seeds):
        self.inner.reset(seeds)

    def _hide(self, states):
        states = np.array(states, dtype=np.float64)
        states[:, 2:] = np.nan
        return states

    def act(self, states, idx=None):
        return self.inner.act(self._hide(states), idx)

    def observe(self, states, actions, idx=None):
        self.inner.observe(self._hide(states), actions, idx)


def test_a_controller_of_angles_never_reads_the_velocities_and_meets_the_same_draws():
    model = ObservationModel.from_name("angles-drop0.5-noise0.02", seed=3)
    spy = _Spy()
    ran = run_episodes(Observed(spy, model), [4, 5], max_steps=30)
    seen = spy.seen
    assert all(s.shape[1] == 4 for s in seen) and any(np.isnan(s).any() for s in seen)
    # the same episode with the true velocities replaced by NaN before the observation model: the same run
    hidden = run_episodes(_NaNVelocities(Observed(_Spy(), model)), [4, 5], max_steps=30)
    for a, b in zip(ran, hidden, strict=True):
        np.testing.assert_array_equal(a.actions, b.actions)
    # and the study's training data: the same arrays with the velocities NaN
    eps = _episodes(3, 40, 1)
    nan_eps = [(np.concatenate([s[:, :2], np.full_like(s[:, 2:], np.nan)], 1), a) for s, a in eps]
    x, y = (observe_episodes(e, "angles", 2, 0.5, 0.05, 0, 40) for e in (eps, nan_eps))
    for f in ("obs", "mask", "actions"):
        np.testing.assert_array_equal(getattr(x, f), getattr(y, f))


def test_the_estimator_recovers_velocities_from_angles_with_gaps_and_predicts_with_the_true_dynamics():
    eps = _episodes(6, 60, 2)
    est = build_belief_model("estimator", 4, context=8)
    for drop in (0.0, 0.4):
        model = ObservationModel("angles", drop=drop, seed=1)
        observed = observed_test(eps, model)
        starts = prediction_starts(eps, 8, 20, 10)
        err = angle_errors(est, eps, observed, starts, 8, 20)
        assert np.median(err[:, 20]) < 1e-2, drop  # 4 s ahead from a 1.6 s window of angles alone
        obs, mask = observed[0]
        t = 30
        belief = est.filter(torch.as_tensor(obs[None, t - 7 : t + 1]), torch.as_tensor(mask[None, t - 7 : t + 1]),
                            torch.as_tensor(eps[0][1][None, t - 7 : t]))
        np.testing.assert_allclose(belief[0, 2:].numpy(), eps[0][0][t, 2:], atol=1e-2)


@pytest.mark.parametrize("name", ["gru", "latent_ode", "mlp_stack"])
def test_each_observation_model_learns_to_predict_and_trains_reproducibly(name):
    eps = _episodes(24, 40, 3)
    train, val = observe_episodes(eps[:20], "angles", 2, 0.5, 0.02, 0, 40), observe_episodes(eps[20:], "angles", 1, 0.5, 0.02, 1, 40)
    cfg = BeliefTrainConfig(iterations=40, batch=16, horizon=5, eval_every=20, lr=3e-3)
    results = []
    for _ in range(2):
        torch.manual_seed(0)
        model = build_belief_model(name, 4, context=6 if name != "mlp_stack" else 3)
        w = windows(val, model.context + cfg.horizon)
        args = (torch.as_tensor(w.obs), torch.as_tensor(w.mask), torch.as_tensor(w.actions), model.context)
        with torch.no_grad():
            before = prediction_loss(model, *args).item()
        results.append(train_belief(name, model, train, val, cfg, torch.Generator().manual_seed(0)))
        with torch.no_grad():
            assert prediction_loss(model, *args).item() < 0.9 * before
    first, second = (r.model.state_dict() for r in results)
    assert all(torch.equal(first[k], second[k]) for k in first)
    model = results[0].model
    belief = model.filter(torch.as_tensor(val.obs[:3, :4]), torch.as_tensor(val.mask[:3, :4]), torch.as_tensor(val.actions[:3, :3]))
    assert model.predict(belief, torch.zeros(3, 7, dtype=torch.long)).shape == (3, 7, 4)
    assert model.reconstruct(belief).shape == (3, 4)


def test_belief_mpc_swings_up_from_angles_with_the_estimator():
    model = ObservationModel("angles", seed=0)
    controller = BeliefMPC(build_belief_model("estimator", 4, context=6), CEM(40, 2, 0.1, 0.5, 0.02), horizon=15)
    (ep,) = run_episodes(Observed(controller, model), [1000], max_steps=200)
    assert ep.terminated and ep.steps < 150


def test_the_study_reads_its_settings_and_is_no_dvc_experiment(tmp_path):
    spec = tmp_path / "studies.yaml"
    spec.write_text("observe:\n  doc: x\n  module: nodempc.studies.observe\n  study:\n    seeds: 2\n    iterationz: 5\n")
    with pytest.raises(SystemExit, match="iterationz"):
        load_config(spec)
    spec.write_text("observe:\n  doc: x\n  module: nodempc.studies.observe\n  study:\n    seeds: 2\n")
    assert load_config(spec) == StudyConfig(seeds=2)
    for bad, named in (("kinds: [pixels]", "pixels"), ("episodes: 0", "observe.study.episodes"),
                       ("control_conditions: [angles-drop]", "control_conditions"), ("kinds: [angles]", "needs models trained on 'state'")):
        spec.write_text(f"observe:\n  doc: x\n  module: nodempc.studies.observe\n  study:\n    {bad}\n")
        with pytest.raises(SystemExit, match=named):
            load_config(spec)
    with pytest.raises(KeyError, match="python -m nodempc.studies.observe"):
        presets.overrides({}, "observe", presets.load_studies(spec))


def test_the_report_section_shows_each_condition_and_says_when_its_code_changed():
    from nodempc.report import observe as report_observe

    entry = {"success_rate": 0.95, "mean_steps": 80.0, "mean_steps_ci95": [75.0, 85.0], "valid_horizon_s": 3.2,
             "valid_horizon_s_per_seed": [3.0, 3.4]}
    summary = {"angles": {m: dict(entry) for m in report_observe.CONTROLLERS},
               "angles-drop0.6-noise0.05": {"gru": {"valid_horizon_s": 1.0, "valid_horizon_s_per_seed": [1.0]}},
               "valid_horizon_vs_latent_ode": {"angles": {"gru": {"verdict": "no detectable difference", "mean_diff": 0.5}}},
               "provenance": {"entry": "src/nodempc/studies/observe.py", "commit": "0" * 40, "code_digest": "x"}}
    text = "\n".join(report_observe.section(summary, "../presets/results"))
    assert "95%, 80.0 [75.0, 85.0]" in text and "3.2 s (3.0-3.4)" in text and "angles-drop0.6-noise0.05" in text
    assert "**stale**" in text and "no detectable difference" in text
    assert report_observe.section(None, "x") == []


def test_the_registered_history_model_predicts_observations_from_a_history_with_gaps():
    import pandas as pd

    from nodempc.tracking.pyfuncs import history_example, predict_history

    torch.manual_seed(0)
    model = build_belief_model("gru", 4, context=4, hidden_size=8, head=(8,)).eval()
    states, acts = _episodes(1, 8, 0)[0]
    obs = features(states[:6], "angles")
    obs[2] = np.nan  # a dropped step
    query = pd.DataFrame({"observations": [obs.tolist()], "actions": [acts[:5].tolist()], "future_actions": [acts[5:8].tolist()]})
    out = predict_history(model, query)
    pred = np.asarray(out["observations"][0])
    assert pred.shape == (3, 4) and np.isfinite(pred).all()
    with torch.no_grad():  # the same as filtering the last 4 steps and predicting directly
        o = torch.as_tensor(obs[-4:], dtype=torch.float32)[None]
        direct = model.predict(model.filter(o, ~torch.isnan(o).any(-1), torch.as_tensor(acts[2:5])[None]), torch.as_tensor(acts[5:8])[None])
    assert np.allclose(pred, direct[0].numpy(), atol=1e-6)
    assert len(predict_history(model, history_example(4))) == 1
    for bad, match in ((query.drop(columns="actions"), "missing column"), (query.assign(actions=[[0]]), "need 5 actions"),
                       (query.assign(observations=[[o[:3] for o in obs.tolist()]]), "4 values"),
                       (query.assign(future_actions=[[3]]), "actions must be integers")):
        with pytest.raises(ValueError, match=match):
            predict_history(model, bad)
