"""The report renders every table and figure from metrics dicts, with or without preset experiments."""

import copy

import numpy as np

from nodempc import stats
from nodempc.config import Params, PlannerParams
from nodempc.report import build as report
from nodempc.report.build import findings, presets_section, render
from nodempc.report.results import paired_verdict, verdict_text


def _decided(offsets, margin=1.4, noise=0.3, replicate="seeds", higher_is_better=False):
    """A decided comparison (``stats.vs_reference``) of seeds whose mean differences to the reference are ``offsets``."""
    rng = np.random.default_rng(0)
    ref = rng.normal(68, 4, 20)
    values = ref + np.asarray(offsets, dtype=float)[:, None] + rng.normal(0, noise, (len(offsets), 20))
    values -= (values - ref).mean(1, keepdims=True) - np.asarray(offsets, dtype=float)[:, None]  # exactly the offsets
    c = stats.decide([stats.vs_reference(values, ref, margin, resamples=100, replicate=replicate, higher_is_better=higher_is_better)])[0]
    return {"mean_diff_steps": c.pop("mean_diff"), **c}


def _metrics():
    train = {m: {"parameters": 10, "test_mse": 1e-5, "test_mse_std": 1e-6, "test_mse_reset": 1e-6, "test_mse_energy_bounded": 2e-5,
                 "macs_per_step": 1000.0 * (i + 1), "best_iteration": [100]} for i, m in enumerate(("gru", "mlp", "node"))}
    h = {"valid_horizon": 40.0, "valid_horizon_std": 2.0, **{f"angle_err_{k}": 0.01 * k for k in (1, 10, 25, 50, 100)}}
    horizon = {m: {s: dict(h) for s in ("reset", "energy_bounded", "swing_up")} for m in ("gru", "mlp", "node", "exact_0.01")}
    c = {"episodes": 20, "success_rate": 1.0, "success_rate_ci95": [0.84, 1.0], "mean_steps": 68.0, "median_steps": 67.0,
         "mean_steps_ci95": [66.0, 70.0], "mean_return": -67.0, "mean_return_ci95": [-70.0, -64.0]}
    mpc = {n: dict(c) for n in ("oracle", "gru", "mlp", "node", "random")}
    mpc["node"].update(mean_steps=74.8, mean_steps_ci95=[72.0, 77.6])
    return train, horizon, mpc


def test_render_has_every_section_and_figure():
    train, horizon, mpc = _metrics()
    text = render(Params().model_dump(), train, horizon, mpc, figures="../metrics/figures")
    for needle in ("## Training", "## Open-loop prediction", "### Set `swing_up`", "## Swing-up MPC", "## Findings", "## Params",
                   "../metrics/figures/horizon/error.png", "../metrics/figures/mpc/node.gif", "figures/learning_curves.png"):
        assert needle in text
    assert "QR-DQN -69.1" in text


def test_findings_compare_with_the_oracle():
    train, horizon, mpc = _metrics()
    lines = "\n".join(findings(train, horizon, mpc, "rk4"))
    assert "+10.0% mean steps vs the oracle's 68.0" in lines  # node: 74.8 steps against 68.0 (no paired entry)
    assert "3,000 multiply-accumulates per prediction step, 1.5x the MLP's 2,000 and 3.0x the GRU's" in lines
    assert "rk4 solver evaluates the network 4 times in sequence per step" in lines
    assert "Does the NODE" not in lines  # no seed-level comparison in these files: no verdict on the architecture
    assert "longest: gru, mlp, node" in lines  # ties are named, not broken
    mpc["oracle_report"] = dict(mpc["random"], success_rate=0.4, median_steps=500.0)
    assert "reaches the line in 40% of 20 episodes within 500 median steps" in "\n".join(findings(train, horizon, mpc))


def test_presets_section_table_and_figures():
    train, horizon, mpc = _metrics()
    params = Params().model_dump()
    runs = {"as-reported": {"params": params, "horizon": horizon, "mpc": {"oracle": mpc["oracle"]}},
            "default (this run)": {"params": params, "horizon": horizon, "mpc": mpc}}
    text = "\n".join(presets_section(runs, {"as-reported": "the report's code"}, "../presets/results"))
    assert "| `as-reported` | 100% / 68.0 | - | - | - | - | - |" in text
    assert "| `default (this run)` | +0 / +0 / +0 | +0 / +0 / +0 | +0 / - / - / - | +0 / - / - / - |" in text
    assert "../presets/results/as-reported/metrics/figures/horizon/traj_reset.png" in text


def _new_format(mpc: dict) -> dict:
    """mpc.json as the mpc stage writes it with several model seeds, paired episodes and an extra cost."""
    mpc = copy.deepcopy(mpc)
    offsets = ([0.8, -0.6, 1.9, -0.4, 0.8], [2.0, 2.2, 1.9, 2.3, 2.1], [-1.5, -1.4, -1.6, -1.5, -1.5])  # none, worse, better
    for i, m in enumerate(("gru", "mlp", "node")):
        mpc[m].update(episodes=20, model_seeds=5,
                      per_seed=[{"seed": k, "success_rate": [1.0, 0.9, 0.8, 1.0, 0.8][k], "mean_steps": 66.0 + k, "episodes": 20}
                                for k in range(5)], paired_vs_oracle=_decided(offsets[i]))
    mpc["node"]["paired_vs"] = {"mlp": _decided([-3.5, -3.4, -3.6, -3.5, -3.5]), "gru": _decided([0.1, -0.1, 0.0, 0.05, -0.05])}
    for n in ("oracle", "gru", "mlp", "node"):
        mpc[f"{n}@tip_energy"] = dict(mpc[n], mean_steps=mpc[n]["mean_steps"] + 3.0)
    return mpc


def test_verdicts_read_the_seed_level_test_never_an_interval_that_contains_zero():
    none = verdict_text(_decided([0.8, -0.6, 1.9, -0.4, 0.8]), "oracle")
    assert none.startswith("no detectable difference from `oracle`: +0.5 steps [") and "over 5 model seeds (Holm p" in none
    assert none.endswith("; not shown equivalent within ±1.4 steps")
    worse = verdict_text(_decided([2.0, 2.2, 1.9, 2.3, 2.1]), "oracle")
    assert worse.startswith("worse than `oracle`: +2.1 steps [+1.9, +2.3] over 5 model seeds (Holm p")
    assert verdict_text(_decided([-1.5, -1.4, -1.6, -1.5, -1.5]), "oracle").startswith("better than `oracle`: -1.5 steps")
    assert verdict_text(_decided([0.1, -0.1, 0.0, 0.05, -0.05]), "oracle").startswith("equivalent to `oracle` within ±1.4 steps: +0.0 steps")
    assert "one model seed: no seed-level test" in verdict_text(_decided([3.0]), "oracle")
    assert "over 20 episodes" in verdict_text(_decided([3.0], replicate="episodes"), "oracle")
    older = paired_verdict({"mean_diff_steps": 0.5, "ci95": [-0.7, 1.7], "n": 20}, "oracle")  # a file from before the protocol
    assert older == "+0.5 steps [-0.7, +1.7] vs `oracle` (over episodes only: no seed-level test)"
    for text in (none, older):
        assert "tie" not in text


def test_render_shows_model_seeds_paired_differences_and_costs_side_by_side():
    train, horizon, mpc = _metrics()
    params = Params().model_dump()
    params["mpc"].update(seed=1000, episodes=20, tuning_seed=5000, tuning_episodes=20, extra_costs=["tip_energy"])
    text = render(params, train, horizon, _new_format(mpc), figures="../metrics/figures")
    assert "| gru | ? | 20 | 100% [84%, 100%] | 90% ± 10%, 68.0 ± 1.6 | 68.0 [66.0, 70.0] |" in text  # each episode once, then over seeds
    assert "no detectable difference from `oracle`: +0.5 steps" in text
    assert "worse than `oracle`: +2.1 steps" in text and "better than `oracle`: -1.5 steps" in text
    assert "no detectable difference from `oracle@tip_energy`: +0.5 steps" in text  # an @cost controller is paired with the oracle under its cost
    assert "episode seeds 1000 to 1019" in text and "episode seeds 5000 to 5019, which this evaluation never uses" in text
    assert "plant's true masses and inertias, for every controller" in text and "only the link lengths, gravity and the velocities" in text
    assert "| controller | `hybrid` | `hybrid` vs oracle | `tip_energy` | `tip_energy` vs oracle |" in text
    assert "| mlp | 100% in 68.0 steps | worse than `oracle`: +2.1 steps [+1.9, +2.3] over 5 model seeds (Holm p" in text
    assert "mpc/mlp@tip_energy.gif" not in text  # the stage draws no GIF for a cost variant
    lines = "\n".join(findings(train, horizon, _new_format(mpc)))
    assert "knows: physics`, and its model's data hold simulator-set starts); on 20 paired episodes: better than `oracle`: -1.5 steps" in lines
    assert "(the RL Zoo's QR-DQN: -69.1, knowing only the reward" in lines
    assert "- **Control, node**: success 100% of 20 episodes (5 model seeds; over seeds 90% ± 10%, mean steps 68.0 ± 1.6)" in lines
    assert "**Does the NODE control better?**" in lines and "better than `mlp`: -3.5 steps" in lines and "equivalent to `gru` within ±1.4" in lines
    assert "**Planning with `tip_energy`**" in lines and "which needs no masses or inertias" in lines
    assert "tie" not in text.replace("tip_", "").replace("ties", "")


def test_report_planner_and_random_return_come_from_their_sources(monkeypatch):
    train, horizon, mpc = _metrics()
    mpc["oracle_report"] = dict(mpc["random"], success_rate=0.4, median_steps=500.0)
    mpc["random"].update(mean_return=-321.0)
    text = render(Params().model_dump(), train, horizon, mpc, figures="f")
    assert "random shooting, 4 samples x 5 iterations of 50-step sequences, no warm start" in text
    assert "the random controller here: -321.0" in text and "-499" not in text
    monkeypatch.setattr(report, "REPORT_PLANNER", PlannerParams(method="random_shooting", horizon=30, samples=8, iterations=2,
                                                                warm_start=False, keep_best=False, stale_best=True))
    del mpc["random"]
    text = render(Params().model_dump(), train, horizon, mpc, figures="f")
    assert "random shooting, 8 samples x 2 iterations of 30-step sequences" in text and "random controller here" not in text


def test_horizon_wording_and_older_params_render():
    train, horizon, mpc = _metrics()
    params = Params().model_dump()
    for key in ("tuning_seed", "tuning_episodes", "extra_costs"):
        params["mpc"].pop(key, None)  # params of an older run
    text = render(params, train, horizon, mpc, figures="f")
    assert "the crossing interpolated between the last step below and the first above" in text and "capped at the horizon" in text
    assert "a reference (the exact dynamics from starts perturbed by N(0, e²)), not a floor" in text
    assert "which this evaluation never uses" not in text and "each learned controller plans with its seed-0 model" in text


def _continuous():
    def vh(v, held=True):
        d = {"answers": True, "valid_horizon_s": v, "valid_horizon_s_std": 0.1, "valid_horizon_s_exact": v - 1}
        return d | ({"valid_horizon_s_held": v + 0.5} if held else {})

    na = {"answers": False}
    hdt = {"mlp": {s: {"0.1": na, "0.2": vh(7.0), "0.4": na} for s in ("energy_bounded", "swing_up")},
           "node": {s: {"0.1": vh(7.6), "0.2": vh(8.0), "0.4": vh(6.0, held=False)} for s in ("energy_bounded", "swing_up")},
           "plant": {s: {k: {"answers": True, "valid_horizon_s_exact": e} for k, e in (("0.1", 14.0), ("0.2", 6.4), ("0.4", 3.2))}
                     for s in ("energy_bounded", "swing_up")}}
    def seconds(c):
        return {"mean_diff_seconds": c.pop("mean_diff_steps"), **c}

    r = {"answers": True, "success_rate": 1.0, "success_rate_ci95": [0.9, 1.0], "mean_seconds": 13.8,
         "paired_vs_oracle": seconds(_decided([0.1, -0.2, 0.4, -0.1, 0.3], margin=0.01))}
    faster = {"paired_vs_0.2s": seconds(_decided([-0.8, -0.7, -0.9, -0.8, -0.8], margin=0.01))}
    rates = {"0.2": {"oracle": r, "mlp": r, "node": r}, "0.1": {"oracle": r, "mlp": {"answers": False}, "node": r | faster}}
    return hdt, rates


def test_continuous_section_marks_na_and_states_what_breaks_first():
    from nodempc.report import continuous as report_continuous

    hdt, rates = _continuous()
    text = "\n".join(report_continuous.section(Params().model_dump(), hdt, rates, "../metrics/figures"))
    assert "| mlp | n/a | 7.00 ± 0.10 / 7.50 | n/a |" in text
    assert "6.60 s at 0.1 s (94%)" in text  # the NODE at 0.1 s against its 7.0 s at 0.2 s, both against the exact flow
    assert text.index("against the **exact flow**") < text.index("the same predictions against the plant")  # the physics leads
    assert "What breaks first is the reference" in text  # at 0.4 s the plant leaves the exact flow (3.2 s) before the NODE leaves it (6.0 s)
    capped = copy.deepcopy(hdt)
    for m in ("node", "plant"):
        capped[m]["swing_up"]["0.4"].update(valid_horizon_s=20.0, valid_horizon_s_exact=20.0)
    assert "What breaks first is neither within the 20 s span" in "\n".join(report_continuous.breaks_first(capped, 20.0))
    assert "-0.80 s [-0.89, -0.71]: better" in text and "+0.10 s [-0.22, +0.42]: no detectable difference" in text
    assert "../metrics/figures/rates/summary.png" in text and "../metrics/figures/horizon_dt/valid_horizon.png" in text
    assert report_continuous.section(Params().model_dump(), None, rates, "x") == []
    study = {"params": Params().model_dump() | {"collect": {**Params().collect.model_dump(), "timing": "irregular"}}, "horizon_dt": hdt,
             "rates": rates, "source": "refs/exps/x/irregular"}
    text = "\n".join(report_continuous.section(Params().model_dump(), hdt, rates, "f", study, "../presets/results/irregular"))
    assert "### Irregular samples" in text and ("`energy_bounded` at 0.2 s: against the exact flow NODE 7.00 s, best dt-input baseline "
                                                "`mlp` 6.00 s: 1.17x; against the plant at 0.2 s: 8.00 s and 7.00 s, 1.14x") in text
    # 0.4 s lies outside the default's training step (four tables), inside the study's 0.05-0.4 s (four more)
    assert text.count("| 0.4 s (outside training) |") == 4 and text.count("| 0.4 s |") == 4  # exact flow and plant, per set


def _task_entry(success: float, steps: float, **extra):
    return {"episodes": 20, "success_rate": success, "success_rate_ci95": [max(success - 0.1, 0), min(success + 0.1, 1)], "mean_steps": steps,
            "mean_steps_ci95": [steps - 2, steps + 2], "mean_effort": steps * 0.9, "predictions_per_action": 1000.0, **extra}


def test_task_section_holds_models_to_the_oracle_and_names_each_miss():
    from nodempc.report import tasks as report_tasks

    params = Params().model_dump()
    params["tasks"]["suite"] = ["swing_up", "stay_up", "low_effort", "rest"]
    learned = {"macs_per_action": 7e7, "paired_vs_oracle": {"figure": "steps", **_decided([1.0, -1.0, 3.0, 0.5, 1.5])}}
    suite = {
        "swing_up": {"oracle": _task_entry(1.0, 68.0), "gru": _task_entry(1.0, 80.0, **learned), "mlp": _task_entry(0.95, 70.0, **learned),
                     "node": _task_entry(0.85, 69.0, **learned), "random": _task_entry(0.0, 500.0)},
        "stay_up": {c: _task_entry(1.0, 200.0, fraction_up=f, fraction_up_ci95=[f - 0.01, f + 0.01], **(learned if c != "oracle" else {}))
                    for c, f in (("oracle", 0.5), ("gru", 0.44), ("mlp", 0.46), ("node", 0.47))},
        "low_effort": {"oracle": _task_entry(1.0, 67.0), "node": _task_entry(1.0, 67.5, **learned)},
        "rest": {"oracle": _task_entry(0.0, 500.0, mean_final_energy=-10.0), "node": _task_entry(0.0, 500.0, mean_final_energy=-11.0, **learned)},
    }
    text = "\n".join(report_tasks.section(params, suite, "../metrics/figures", None))
    # gru: 80 steps = 1.18x the oracle's; node: 85% success < 90%; gru on stay_up: 0.88 of the oracle's fraction up
    assert "Short of a target: `gru` on `swing_up`, `node` on `swing_up`, `gru` on `stay_up`." in text
    assert "| `swing_up` | mlp | 95% [85%, 100%] | 70.0 [68.0, 72.0] |" in text and "0.95, 1.03 ✓" in text
    assert "| 0.92 ✓ |" in text and "| 0.94 ✓ |" in text  # mlp's and node's fraction up over the oracle's: no steps ratio there
    assert "never succeeds on `rest`" in text and "n/a: the oracle fails" in text  # no verdict without a yardstick
    assert "| node | 85% / 100% | 69.0 / 67.5 (-2%) |" in text  # the effort trade-off, on the same episodes
    assert "../metrics/figures/tasks/traces.png" in text and "../metrics/figures/tasks/rest.gif" in text
    assert "Beyond the training data" not in text  # no entry says where its states lie
    suite["stay_up"]["oracle"]["share_beyond_data"] = 0.2
    suite["stay_up"]["node"]["paired_vs_oracle"] = {"figure": "fraction_up", **_decided([-0.03, -0.04, -0.03, -0.02, -0.03], margin=0.005,
                                                                                              higher_is_better=True)}
    text = "\n".join(report_tasks.section(params, suite, "../metrics/figures", None))
    assert "`stay_up` takes the oracle there in 20% of its states, and node does worse than it on that task" in text
    params["tasks"]["low_effort"]["max_steps"] = 300  # swing_up runs to mpc.max_steps = 500: not the same episodes
    text = "\n".join(report_tasks.section(params, suite, "../metrics/figures", None))
    assert "their effort is not compared" in text and "| node | 85% / 100%" not in text
    assert report_tasks.section(params, {}, "../metrics/figures") == []
