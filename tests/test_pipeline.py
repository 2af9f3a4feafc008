"""The real DVC pipeline on tiny params, in a temporary git repo, with a real MLflow store.

One `dvc repro` per session (``pipeline_repo``, conftest.py); the tests that only read its outputs share
it, and each test that runs DVC or a stage again does so in a copy of its own (``repo_copy``).
"""

import copy
import csv
import hashlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from conftest import PIXELS_PIPELINE, Repo
from mlflow.tracking import MlflowClient
from test_interrupts import default_sigint

from nodempc.config import ParamsError, load_params
from nodempc.models import macs_per_step
from nodempc.models.training import load_checkpoint
from nodempc.stats import VERDICTS, wilson_interval

MODELS = ("gru", "mlp", "node")
STAGES = {"validate", "collect", "split", "train@gru", "train@mlp", "train@node", "value", "horizon", "horizon_dt", "mpc", "rates", "tasks",
          "report"}
LOGGED = STAGES - {"validate"} | {"frames"}  # the stages that log an MLflow run (frames: the pixels pipeline's, run after)


def _json(root: Path, path: str) -> dict:
    return json.loads((root / path).read_text())


def _curve(path: Path) -> list[dict[str, float]]:
    with path.open() as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _within(lo: float, x: float, hi: float) -> bool:
    return math.isfinite(x) and lo <= x <= hi


def _positive(x: float) -> bool:
    return math.isfinite(x) and x > 0


@pytest.mark.slow
def test_collect_split_and_train_outputs(pipeline_repo):
    root, p = pipeline_repo.root, pipeline_repo.params()
    common = p["train"]["common"]
    seeds = [p["seed"] + k for k in range(common["seeds"])]
    collect, split = _json(root, "metrics/collect.json"), _json(root, "metrics/split.json")
    samples, length = p["collect"]["samples"], p["collect"]["episode_length"]
    assert collect["rows"] == samples and collect["episodes"] == samples // length
    assert sum(v for k, v in collect.items() if k.startswith("rows_")) == samples
    assert split["train_rows"] + split["test_rows"] == samples and split["test_rows"] > 0
    iterations, log_every, eval_every = common["iterations"], common["log_every"], common["eval_every"]
    for m in MODELS:
        train = _json(root, f"metrics/train/{m}.json")
        assert train["iterations"] == iterations and train["seeds"] == seeds
        assert len(train["test_mse_per_seed"]) == len(train["best_iteration"]) == len(train["best_val_loss"]) == len(seeds)
        assert all(_positive(x) for x in [train["test_mse"], *train["test_mse_per_seed"], *train["best_val_loss"], train["test_mse_reset"],
                                          train["test_mse_energy_bounded"]])
        assert set(train["best_iteration"]) <= set(range(eval_every, iterations + 1, eval_every))  # a checkpoint it validated
        assert sorted(f.name for f in (root / "data/models" / m).iterdir()) == [f"seed{k}.pt" for k in range(len(seeds))]
        model = load_checkpoint(root / "data/models" / m / "seed0.pt")[0]  # the metrics describe the saved model
        assert train["parameters"] == sum(t.numel() for t in model.parameters())
        assert train["macs_per_step"] == pytest.approx(macs_per_step(model, torch.zeros(1, 4), torch.zeros(1, dtype=torch.long)), rel=1e-5)
        timing = _json(root, f"metrics/timings/train_{m}.json")
        assert _positive(timing["train_seconds"]) and len(timing["train_seconds_per_seed"]) == len(seeds)
        loss, val = _curve(root / "metrics/train" / f"{m}_loss.csv"), _curve(root / "metrics/train" / f"{m}_val.csv")
        assert [r["iteration"] for r in loss] == list(range(log_every, iterations + 1, log_every))
        assert [r["iteration"] for r in val] == list(range(eval_every, iterations + 1, eval_every))
        for rows, column in ((loss, "loss"), (val, "val_loss")):
            assert all(set(r) == {"iteration", column, *[f"{column}_seed{k}" for k in range(len(seeds))]} for r in rows)
            assert all(_within(0, v, math.inf) for r in rows for v in r.values())
            assert all(r[column] == pytest.approx(sum(r[f"{column}_seed{k}"] for k in range(len(seeds))) / len(seeds), rel=1e-4) for r in rows)


@pytest.mark.slow
def test_frames_stage_renders_the_split_episodes_the_studies_file_names(pipeline_repo):
    from nodempc.data import read_table
    from nodempc.pixels import frames as F

    root = pipeline_repo.root
    spec = yaml.safe_load((root / "presets/studies.yaml").read_text())["pixels"]["study"]
    metrics = _json(root, "metrics/frames.json")
    for split in ("train", "test"):
        data = F.read_frames(root / f"data/frames/{split}.parquet")
        states, actions, ids = F.split_episodes(read_table(root / f"data/split/{split}.parquet"), spec[f"{split}_episodes"])
        assert data.size == spec["size"] and len(data) == spec[f"{split}_episodes"] == metrics[f"{split}_episodes"]
        assert np.array_equal(data.states, states) and np.array_equal(data.actions, actions) and np.array_equal(data.episodes, ids)
        assert metrics[f"{split}_frames"] == data.frames.shape[0] * data.frames.shape[1]
        assert np.array_equal(data.frames[0, [0, -1]], F.render_states(states[0, [0, -1]], spec["size"]))  # the env's drawing
        assert sum(metrics[f"{split}_episodes_{k}"] for k in ("reset", "energy_bounded") if f"{split}_episodes_{k}" in metrics) == len(data)
    timing = _json(root, "metrics/timings/frames.json")  # times apart from the counts: a rerun changes no DVC output
    assert timing["ms_per_frame"] > 0 and timing["frames"] == metrics["train_frames"] + metrics["test_frames"]
    assert not any("seconds" in k or "ms_" in k for k in metrics)


@pytest.mark.slow
def test_horizon_outputs(pipeline_repo):
    root, p = pipeline_repo.root, pipeline_repo.params()
    h = p["horizon"]
    horizon = _json(root, "metrics/horizon.json")
    assert set(MODELS) <= set(horizon) and {k for k in horizon if k not in MODELS} == {"exact_0.01", "exact_0.0001"}
    for name, by_set in horizon.items():
        assert set(by_set) == set(h["sets"])
        for metrics in by_set.values():
            assert _within(0, metrics["valid_horizon"], h["steps"]), (name, metrics)  # interpolated: may cross within step 1
            assert {f"angle_err_{k}" for k in h["report_steps"]} <= set(metrics)
            assert all(_within(0, v, math.pi) for k, v in metrics.items() if k.startswith("angle_err_") and not k.endswith("_std"))
            assert _within(0, metrics.get("left_box", 0.0), 1)
            if name in MODELS:
                assert metrics["seeds"] == p["train"]["common"]["seeds"] and metrics["valid_horizon_std"] >= 0
                assert len(metrics["per_seed"]["valid_horizon"]) == metrics["seeds"]  # kept for seed-level comparisons
                assert metrics["valid_horizon"] == pytest.approx(sum(metrics["per_seed"]["valid_horizon"]) / metrics["seeds"])
        if name == "node":  # the NODE against each other model at seed level, one family over the file
            for metrics in by_set.values():
                assert set(metrics["paired_vs"]) == set(MODELS) - {"node"}
                for c in metrics["paired_vs"].values():
                    assert c["verdict"] in VERDICTS and (c["seed_level"]["n"], c["seed_level"]["n_other"]) == (2, 2)
                    assert c["family"] == 2 * len(h["sets"])
    for fig in ["error.png", *[f"traj_{s}.png" for s in h["sets"]]]:
        assert (root / "metrics/figures/horizon" / fig).stat().st_size > 1000


@pytest.mark.slow
def test_continuous_time_outputs(pipeline_repo):
    """horizon_dt.json and rates.json keep their contracts; fixed-step models are n/a off 0.2 s; the rates stage at
    0.2 s reproduces stage mpc's runs."""
    root, p = pipeline_repo.root, pipeline_repo.params()
    h = p["horizon"]
    hdt = _json(root, "metrics/horizon_dt.json")
    assert set(hdt) == {*p["models"], "plant"}
    for name, by_set in hdt.items():
        assert set(by_set) == set(h["sets"])
        for by_dt in by_set.values():
            assert set(by_dt) == {f"{dt:g}" for dt in h["dts"]}
            for dt, metrics in by_dt.items():
                answers = name in ("node", "plant") or float(dt) == 0.2
                assert metrics["answers"] is answers, (name, dt)
                if answers and name != "plant":
                    assert _within(0, metrics["valid_horizon_s"], h["seconds"]) and metrics["seeds"] == p["train"]["common"]["seeds"]
                    assert ("valid_horizon_s_held" in metrics) is (float(dt) <= 0.2)
                    assert len(metrics["per_seed"]["valid_horizon_s_exact"]) == metrics["seeds"]
                    assert ("paired_vs" in metrics) is (name == "node" and float(dt) == 0.2)  # where another model answers too
    for fig in ("error.png", "valid_horizon.png"):
        assert (root / "metrics/figures/horizon_dt" / fig).stat().st_size > 1000
    rates, mpc = _json(root, "metrics/rates.json"), _json(root, "metrics/mpc.json")
    assert list(rates) == [f"{dt:g}" for dt in p["mpc"]["rates"]]
    for rate, by_name in rates.items():
        for name, r in by_name.items():
            assert r["answers"] is (name in ("oracle", "node") or float(rate) == 0.2), (rate, name)
            if r["answers"]:
                cap = p["mpc"]["max_steps"] * 0.2
                assert _within(0, r["success_rate"], 1) and _within(float(rate), r["mean_seconds"], cap + 1e-9)
                assert r["episodes"] == p["mpc"]["episodes"] and r["model_seeds"] == len(r["per_seed_success_rate"])  # each episode once
                assert [len(row) for row in r["episode_seconds"]] == [p["mpc"]["episodes"]] * r["model_seeds"]
                if name in MODELS and name != "oracle":
                    assert r["paired_vs_oracle"]["verdict"] in VERDICTS and r["paired_vs_oracle"]["seed_level"]["n"] == r["model_seeds"]
                if rate == "0.2":  # the same runs as stage mpc
                    assert r["success_rate"] == mpc[name]["success_rate"] and r["mean_steps"] == mpc[name]["mean_steps"]
    report = (root / "report/README.md").read_text()
    assert "## Continuous time" in report and "../metrics/figures/rates/summary.png" in report


@pytest.mark.slow
def test_mpc_outputs_and_report(pipeline_repo):
    root, p = pipeline_repo.root, pipeline_repo.params()
    mpc_p, seeds = p["mpc"], p["train"]["common"]["seeds"]
    episodes, max_steps = mpc_p["episodes"], mpc_p["max_steps"]
    mpc = _json(root, "metrics/mpc.json")
    assert set(mpc_p["controllers"]) <= set(mpc)
    assert {k.split("@")[0] for k in mpc} <= set(mpc_p["controllers"])  # variants are <controller>@<cost>
    for name, s in mpc.items():
        per_seed = s.get("per_seed", [None])  # learned controllers run every model seed on the same episodes
        assert s["episodes"] == episodes and s["model_seeds"] == len(per_seed), name  # each episode counted once
        assert s["outcomes"]["episode_seeds"] == list(range(mpc_p["seed"], mpc_p["seed"] + episodes))
        assert [len(row) for row in s["outcomes"]["steps"]] == [episodes] * len(per_seed)
        success = sum(map(sum, s["outcomes"]["terminated"])) / len(per_seed)
        assert s["success_rate_ci95"] == pytest.approx(list(wilson_interval(success, episodes)))
        assert _within(0, s["success_rate"], 1) and s["success_rate_ci95"][0] <= s["success_rate"] <= s["success_rate_ci95"][1] <= 1
        assert _within(1, s["mean_steps"], max_steps) and _within(1, s["median_steps"], max_steps)
        assert _within(-max_steps, s["mean_return"], 0)
        if "per_seed" in s:
            assert len(per_seed) == seeds and [d["seed"] for d in per_seed] == [p["seed"] + k for k in range(seeds)]
            for d in per_seed:
                assert d["episodes"] == episodes and _within(0, d["success_rate"], 1) and _within(1, d["mean_steps"], max_steps)
        if "paired_vs_oracle" in s:
            diff = s["paired_vs_oracle"]
            assert _within(-max_steps, diff["mean_diff_steps"], max_steps) and diff["ci95"][0] <= diff["mean_diff_steps"] <= diff["ci95"][1]
            assert diff["seed_level"]["n"] == seeds and len(diff["seed_level"]["ci95"]) == 2 and len(diff["bootstrap"]["ci95"]) == 2
            assert diff["verdict"] in VERDICTS and diff["family"] == len(MODELS) + len(MODELS) - 1  # vs the oracle, and the NODE's
        assert s["knows"] == ("reward" if name.endswith("@value") or name == "random" else "shaping" if name == "oracle_report" else
                              "physics"), name  # what each cost knows beyond the env's termination and reward
        if name in ("node", "node@tip_energy"):
            assert set(s["paired_vs"]) == {"gru", "mlp"} and all(c["verdict"] in VERDICTS for c in s["paired_vs"].values())
            assert all(c["seed_level"]["n"] == seeds and {"mean_diff_steps", "ci95", "bootstrap"} <= set(c) for c in s["paired_vs"].values())
    ms = _json(root, "metrics/timings/mpc.json")
    assert ms["oracle/ms_per_plan"] > 10 * ms["random/ms_per_plan"]  # planning takes time; random does not
    report = (root / "report/README.md").read_text()
    assert {f"{c}@value" for c in ("oracle", *MODELS)} <= set(mpc)  # every learned model and the oracle end plans with the value
    value = _json(root, "metrics/value.json")
    assert value["knows"] == "reward" and value["train_transitions"] > 0 and math.isfinite(value["heldout_td_error_steps"])
    assert (root / "data/value/value.pt").stat().st_size > 1000 and (root / "metrics/figures/mpc/value.png").stat().st_size > 1000
    for fig in ["horizon/error.png", "horizon/traj_reset.png", "mpc/tip_height.png", "mpc/summary.png", "mpc/oracle.gif"]:
        assert f"../metrics/figures/{fig}" in report and (root / "metrics/figures" / fig).stat().st_size > 1000
    assert "figures/learning_curves.png" in report and (root / "report/figures/learning_curves.png").stat().st_size > 1000


@pytest.mark.slow
def test_task_suite_outputs_reuse_the_train_stages_models(pipeline_repo):
    root, p = pipeline_repo.root, pipeline_repo.params()
    tp = p["tasks"]
    suite, mpc = _json(root, "metrics/tasks.json"), _json(root, "metrics/mpc.json")
    assert list(suite) == tp["suite"] and all(list(by) == tp["controllers"] for by in suite.values())
    for task, by in suite.items():
        for c, d in by.items():
            assert d["episodes"] == tp["episodes"] and d["model_seeds"] == (tp["model_seeds"] if c in MODELS else 1), (task, c)
            assert _within(0, d["success_rate"], 1) and d["success_rate_ci95"][0] <= d["success_rate"] <= d["success_rate_ci95"][1]
            assert _within(0, d["mean_effort"], d["mean_steps"]) and _within(0, d["share_beyond_data"], 1) and _positive(d["data_energy_p99"])
            if c != "random":
                assert _positive(d["predictions_per_action"])
            if c in MODELS:
                assert d["paired_vs_oracle"]["n"] == tp["episodes"] and _positive(d["macs_per_action"])
                assert d["paired_vs_oracle"]["verdict"] == "no detectable difference"  # one model seed: no architecture claim
        if task == "stay_up":
            assert all(_within(0, d["fraction_up"], 1) and d["mean_steps"] == tp["stay_up"]["max_steps"] for d in by.values())
    # swing_up is the mpc stage's task: on the same episodes, the same numbers
    assert tp["episodes"] == p["mpc"]["episodes"] and tp["model_seeds"] == 1
    for c in ("oracle", *MODELS):
        ref = mpc[c] if c == "oracle" else mpc[c]["per_seed"][0]
        assert (suite["swing_up"][c]["success_rate"], suite["swing_up"][c]["mean_steps"]) == (ref["success_rate"], ref["mean_steps"]), c
    # The model files it read, byte for byte, are the train stage's outputs as DVC cached them (dvc.lock -> cache).
    lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    cache = root / ".dvc" / "cache" / "files" / "md5"
    for c in MODELS:
        files = {d for by in suite.values() for d in [tuple(by[c]["model_files"].items())]}
        assert len(files) == 1  # every task read the same files
        (path, sha), = files.pop()
        assert path == f"data/models/{c}/seed0.pt"
        out = next(o for o in lock[f"train@{c}"]["outs"] if o["path"] == f"data/models/{c}")
        listing = json.loads((cache / out["md5"][:2] / out["md5"][2:]).read_text())  # the directory's manifest
        md5 = next(e["md5"] for e in listing if e["relpath"] == "seed0.pt")
        assert hashlib.sha256((cache / md5[:2] / md5[2:]).read_bytes()).hexdigest() == sha
        assert hashlib.sha256((root / path).read_bytes()).hexdigest() == sha
    report = (root / "report/README.md").read_text()
    assert "## Other tasks, same models" in report and "../metrics/figures/tasks/traces.png" in report
    assert (root / "metrics/figures/tasks/traces.png").stat().st_size > 1000
    assert all((root / f"metrics/figures/tasks/{t}.gif").stat().st_size > 1000 for t in tp["suite"])
    ms = _json(root, "metrics/timings/tasks.json")
    assert all(_positive(ms[f"{t}/oracle/ms_per_plan"]) for t in tp["suite"])


@pytest.mark.slow
def test_mlflow_store_holds_the_runs(pipeline_repo):
    p = pipeline_repo.params()
    client = MlflowClient(pipeline_repo.uri)
    runs = client.search_runs([client.get_experiment_by_name("nodempc").experiment_id], max_results=100)
    parents = [r for r in runs if r.data.tags.get("nodempc.role") == "pipeline"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    stage_runs = [r for r in runs if r.data.tags.get("nodempc.role") != "pipeline"]
    assert sorted(r.info.run_name for r in stage_runs) == sorted(LOGGED)  # one run per stage, no more
    for run in stage_runs:
        assert run.info.status == "FINISHED", run.info.run_name
        assert run.data.tags["mlflow.parentRunId"] == parents[0].info.run_id
        assert run.data.tags["nodempc.pipeline"] == parents[0].data.tags["nodempc.pipeline"]
    by_name = {r.info.run_name: r for r in stage_runs}
    train, common = by_name["train@mlp"], p["train"]["common"]
    for k in range(common["seeds"]):
        history = client.get_metric_history(train.info.run_id, f"seed{k}/train/loss")
        assert [m.step for m in history] == list(range(common["log_every"], common["iterations"] + 1, common["log_every"]))
        assert all(math.isfinite(m.value) and m.value > 0 for m in history)
    assert train.data.params["train.common.iterations"] == str(common["iterations"])
    artifacts = {a.path for a in client.list_artifacts(train.info.run_id)} | {a.path for a in client.list_artifacts(train.info.run_id, "model")}
    assert {f"model/seed{k}.pt" for k in range(common["seeds"])} | {"mlp.json"} <= artifacts
    history = client.get_metric_history(by_name["value"].info.run_id, "value/td_loss")
    assert [m.step for m in history] == list(range(p["value"]["log_every"], p["value"]["iterations"] + 1, p["value"]["log_every"]))
    mpc_art = {a.path for a in client.list_artifacts(by_name["mpc"].info.run_id, "figures")}
    assert {"figures/tip_height.png", "figures/oracle.gif"} <= mpc_art
    assert by_name["mpc"].data.metrics["mpc/oracle/episodes"] == p["mpc"]["episodes"]
    # The UI opens on the training runs; the parent run spans its stages; datasets are the Parquet files, by digest.
    exp = client.get_experiment_by_name("nodempc")
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"
    parent = client.get_run(parents[0].info.run_id)
    assert parent.info.start_time <= min(r.info.start_time for r in stage_runs)
    assert parent.info.end_time >= max(r.info.end_time for r in stage_runs)
    root = pipeline_repo.root
    md5 = {f: hashlib.md5((root / f).read_bytes()).hexdigest() for f in ("data/raw/transitions.parquet", "data/split/train.parquet",
                                                                          "data/split/test.parquet")}
    def inputs(run):  # {dataset name: (digest, context)}
        got = client.get_run(run.info.run_id).inputs.dataset_inputs
        return {d.dataset.name: (d.dataset.digest, {t.key: t.value for t in d.tags}["mlflow.data.context"]) for d in got}
    assert inputs(by_name["collect"]) == {"data/raw/transitions.parquet": (md5["data/raw/transitions.parquet"], "written")}
    assert inputs(by_name["split"]) == {"data/raw/transitions.parquet": (md5["data/raw/transitions.parquet"], "read"),
                                        "data/split/train.parquet": (md5["data/split/train.parquet"], "written"),
                                        "data/split/test.parquet": (md5["data/split/test.parquet"], "written")}
    assert inputs(by_name["train@node"]) == {"data/split/train.parquet": (md5["data/split/train.parquet"], "training"),
                                             "data/split/test.parquet": (md5["data/split/test.parquet"], "evaluation")}
    # Every seed model is a registered version; the champion is the best validation seed of the workspace run.
    for m in MODELS:
        versions = client.search_model_versions(f"name = 'nodempc-{m}'")
        assert sorted(int(v.tags["nodempc.seed"]) for v in versions) == [p["seed"] + k for k in range(common["seeds"])]
        assert {v.tags["nodempc.pipeline"] for v in versions} == {parents[0].data.tags["nodempc.pipeline"]}
        best = min(versions, key=lambda v: float(v.tags["nodempc.val_loss"]))
        assert client.get_model_version_by_alias(f"nodempc-{m}", "champion").version == best.version


def _partial_files(root: Path) -> list[Path]:
    """Temporary files or folders of an unfinished write (io.atomic_path, the train stage's model folder)."""
    return [p for d in ("data", "metrics", "report") for p in (root / d).rglob(".*") if ".tmp" in p.name]


def _write_params(repo: Repo, params: dict) -> None:
    (repo.root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))


def _status(root: Path) -> dict:
    """What `dvc status --json` prints in ``root`` ({stage: changes}; empty when up to date), from DVC's Python API in this
    process: the call the CLI makes, under the same repo lock, without a CLI start-up per question. DVC names a stage
    relative to the process's working directory (``<path>/dvc.yaml:mpc`` from elsewhere); in the repo's root, as the CLI
    runs, it is the stage's name (``mpc``)."""
    from dvc.repo import Repo as DvcRepo
    from dvc.repo import lock_repo

    with DvcRepo(str(root)) as dvc, lock_repo(dvc):
        return {name.rpartition("dvc.yaml:")[2]: changes for name, changes in dvc.status().items()}


@pytest.mark.slow
def test_interrupted_repro_leaves_no_partial_output_and_recovers(pipeline_repo, repo_copy, tmp_path):
    root = repo_copy.root
    lock = (root / "dvc.lock").read_bytes()
    params = repo_copy.params()
    # Long enough to be interrupted midway, with the seeds in worker processes.
    params["train"]["common"].update(iterations=200_000, workers=2)
    _write_params(repo_copy, params)
    log = tmp_path / "repro.log"
    with log.open("w") as f:  # Ctrl-C in a terminal: SIGINT to dvc, the stage and its worker processes
        proc = subprocess.Popen(["dvc", "repro", "-s", "train@mlp"], cwd=root, env=repo_copy.env, stdout=f, stderr=subprocess.STDOUT,
                                start_new_session=True, preexec_fn=default_sigint)
        deadline = time.monotonic() + 120
        while "training mlp seed" not in log.read_text() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(2.0)
        os.killpg(proc.pid, signal.SIGINT)
        rc = proc.wait(timeout=120)
    text = log.read_text()
    assert rc != 0, text[-2000:]
    assert "in 2 worker processes" in text and "interrupted; earlier outputs are left as they were" in text
    assert _partial_files(root) == []
    client = MlflowClient(repo_copy.uri)
    runs = client.search_runs([client.get_experiment_by_name("nodempc").experiment_id], "attributes.run_name = 'train@mlp'")
    assert [r.info.status for r in runs] == ["KILLED"]
    # DVC removed the stage's outputs before running it; the next repro puts back the same ones.
    (root / "params.yaml").write_bytes((pipeline_repo.root / "params.yaml").read_bytes())
    repo_copy.run(["dvc", "repro"])
    assert (root / "dvc.lock").read_bytes() == lock
    assert _status(root) == {}  # up to date


@pytest.mark.slow
def test_nothing_to_do_then_only_the_stages_a_param_feeds_rerun(repo_copy):
    assert "Running stage" not in repo_copy.run(["dvc", "repro"]).stdout
    original = repo_copy.params()
    for section, key, value, stages in (("mpc", "episodes", original["mpc"]["episodes"] + 1, {"mpc", "rates", "report"}),
                                        ("mpc", "rates", [0.2], {"rates", "report"}),
                                        ("horizon", "dts", [0.2], {"horizon_dt", "report"}),
                                        ("horizon", "report_steps", [1, 20], {"horizon", "report"}),
                                        ("tasks", "episodes", 3, {"tasks", "report"}),
                                        ("value", "iterations", original["value"]["iterations"] + 10, {"value"}),  # mpc follows if V changes
                                        ("mpc", "planner", {**original["mpc"]["planner"], "samples": 31},
                                         {"horizon", "horizon_dt", "mpc", "rates", "tasks", "report"})):
        params = copy.deepcopy(original)
        params[section][key] = value
        _write_params(repo_copy, params)
        if section == "mpc" and key == "episodes":  # the first change through the CLI, the others through the API it calls
            stale = json.loads(repo_copy.run(["dvc", "status", "--json"]).stdout)
            assert stale == _status(repo_copy.root)
        else:
            stale = _status(repo_copy.root)
        assert set(stale) == stages | {"validate"}, (section, key)  # validate reads all of params.yaml
    _write_params(repo_copy, original)
    studies = repo_copy.root / "presets/studies.yaml"
    spec = yaml.safe_load(studies.read_text())
    spec["pixels"]["study"]["train_episodes"] += 1  # the frames stage's params live in the studies' file
    studies.write_text(yaml.safe_dump(spec, sort_keys=False))
    assert set(_status(repo_copy.root)) == {"frames"}  # the pixels pipeline's stage, nothing of the root pipeline


@pytest.mark.slow
def test_bad_params_stop_a_stage_and_keep_outputs(repo_copy):
    before = (repo_copy.root / "metrics/collect.json").read_bytes()
    original = repo_copy.params()
    params = copy.deepcopy(original)
    params["collect"]["samples"] = -3
    _write_params(repo_copy, params)
    out = repo_copy.run([sys.executable, "stages/collect.py"], check=False)
    assert out.returncode == 2
    errors = [line for line in out.stderr.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and "collect.samples: Input should be greater than 0" in errors[0]
    assert (repo_copy.root / "metrics/collect.json").read_bytes() == before
    before = (repo_copy.root / "metrics/tasks.json").read_bytes()
    for key, value, message in (("height", 2.5, "tasks.tip_height.height: 2.5 m is unreachable"),
                                ("tolerance", 0.0, "tasks.tip_height.tolerance: unknown key")):
        params = copy.deepcopy(original)
        params["tasks"]["tip_height"][key] = value
        _write_params(repo_copy, params)
        if key == "height":  # the stage itself, end to end
            out = repo_copy.run([sys.executable, "stages/tasks.py"], check=False)
            errors = [line for line in out.stderr.splitlines() if "ERROR" in line]
            assert out.returncode == 2 and len(errors) == 1 and message in errors[0], out.stderr[-2000:]
        else:  # the same check on another key: what the stage's first step (load_params) raises, in this process
            with pytest.raises(ParamsError) as err:
                load_params(repo_copy.root / "params.yaml")
            assert message in str(err.value) and "\n" not in str(err.value)
        assert (repo_copy.root / "metrics/tasks.json").read_bytes() == before
    _write_params(repo_copy, original)
    studies = repo_copy.root / "presets/studies.yaml"
    spec = yaml.safe_load(studies.read_text())
    spec["pixels"]["study"]["train_episodes"] = 10_000  # more full-length episodes than the split holds
    studies.write_text(yaml.safe_dump(spec, sort_keys=False))
    out = repo_copy.run([sys.executable, "stages/frames.py"], check=False)
    errors = [line for line in out.stderr.splitlines() if "ERROR" in line]
    assert out.returncode == 2 and len(errors) == 1, out.stderr[-2000:]
    assert "data/split/train.parquet:" in errors[0] and "10000 asked for" in errors[0] and "pixels.study.train_episodes" in errors[0]


@pytest.mark.slow
@pytest.mark.integration  # a second whole pipeline run: in the full suite, not the quick loop
def test_force_rerun_reproduces_every_output(pipeline_repo, forced_rerun):
    """`dvc repro --force` in a copy of the session's repo (run beside the other tests: conftest.py)."""
    repo, out = forced_rerun
    assert out.stdout.count("Running stage") == len(STAGES)  # every stage ran again ...
    timings = "metrics/timings/train_mlp.json"
    assert (repo.root / timings).read_bytes() != (pipeline_repo.root / timings).read_bytes()  # ... and was timed again,
    assert (repo.root / "dvc.lock").read_bytes() == (pipeline_repo.root / "dvc.lock").read_bytes()  # yet every output hash is the same
    assert _status(repo.root) == {}  # up to date


CHAMPION_CHECK = """
import sys, numpy as np, mlflow, torch
from nodempc.tracking import registry
from nodempc.models.training import load_checkpoint
from nodempc.stats import VERDICTS, wilson_interval
from mlflow.tracking import MlflowClient
names, models = sys.argv[1].split(","), sys.argv[2]
for name in names:
    version = MlflowClient().get_model_version_by_alias(f"nodempc-{name}", "champion")
    seed = int(version.tags["nodempc.seed"])
    loaded = mlflow.pyfunc.load_model(f"models:/nodempc-{name}@champion")
    ckpt, _ = load_checkpoint(f"{models}/{name}/seed{seed}.pt")
    frame = registry.example(ckpt.recurrent, ckpt.context)
    got = loaded.predict(frame)
    s = torch.tensor(frame[["th1", "th2", "dth1", "dth2"]].to_numpy(), dtype=torch.float32)
    a = torch.tensor(frame["action"].to_numpy())
    hidden = None
    if ckpt.recurrent:
        hidden = ckpt.filter(torch.tensor(np.stack([np.array(x) for x in frame["context_states"]]), dtype=torch.float32),
                             torch.tensor(np.stack([np.array(x) for x in frame["context_actions"]])))
    with torch.no_grad():
        want = ckpt.step(s, a, hidden)[0].double().numpy()
    assert list(got.columns) == ["next_th1", "next_th2", "next_dth1", "next_dth2"], got.columns
    assert np.array_equal(got.to_numpy(), want), (got, want)
    for bad in (frame.drop(columns=["action"]), frame.assign(action=[0, 7])):
        try:
            loaded.predict(bad)
        except Exception as err:
            print("refused:", type(err).__name__, " ".join(str(err).split())[-300:])
        else:
            raise AssertionError("a wrong frame was accepted")
    print("ok", name, seed)
"""


@pytest.mark.slow
def test_each_champion_loads_by_name_in_a_fresh_process_and_predicts_as_its_checkpoint(pipeline_repo):
    out = pipeline_repo.run([sys.executable, "-c", CHAMPION_CHECK, ",".join(MODELS), str(pipeline_repo.root / "data/models")])
    for name in MODELS:
        assert re.search(rf"^ok {name} \d+$", out.stdout, re.M), out.stdout
    assert out.stdout.count("refused:") == 2 * len(MODELS)
    assert out.stdout.count("action must be an integer") == len(MODELS) and out.stdout.count("missing inputs ['action']") == len(MODELS), out.stdout


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(f.relative_to(root)): f.read_bytes() for d in ("data", "metrics", "report") for f in sorted((root / d).rglob("*")) if f.is_file()}


@pytest.mark.slow
def test_bad_params_through_plain_dvc_keep_every_output(repo_copy):
    """DVC deletes a stage's outputs before running it: stage validate, first, keeps them all."""
    before, original = _snapshot(repo_copy.root), (repo_copy.root / "params.yaml").read_bytes()
    params = repo_copy.params()
    params["mpc"]["episodes"] = -1
    _write_params(repo_copy, params)
    out = repo_copy.run(["dvc", "repro"], check=False)
    assert out.returncode != 0 and "mpc.episodes" in out.stdout + out.stderr
    assert _snapshot(repo_copy.root) == before
    (repo_copy.root / "params.yaml").write_bytes(original)
    out = repo_copy.run(["dvc", "exp", "run", "-S", "+mpc.episodez=3"], check=False)  # a new key, refused by validate
    assert out.returncode != 0 and "episodez" in out.stdout + out.stderr
    assert _snapshot(repo_copy.root) == before
    (repo_copy.root / "params.yaml").write_bytes(original)
    studies = repo_copy.root / "presets/studies.yaml"
    spec = studies.read_bytes()
    bad = yaml.safe_load(spec)
    bad["pixels"]["study"]["size"] = 20  # the frames stage's params
    studies.write_text(yaml.safe_dump(bad, sort_keys=False))
    out = repo_copy.run(["dvc", "repro", PIXELS_PIPELINE], check=False)
    assert out.returncode != 0 and "pixels.study.size: 20 px" in out.stdout + out.stderr
    assert _snapshot(repo_copy.root) == before  # its outputs persist: DVC deleted no frame before the stage refused
    studies.write_bytes(spec)
    # A Python without the project's dependencies (a shell where the venv is not active): one line saying how to run it.
    params["mpc"]["episodes"] = 3
    _write_params(repo_copy, params)
    env = {**repo_copy.env, "PATH": "/usr/bin:/bin"}
    dvc = str(Path(sys.executable).parent / "dvc")
    out = subprocess.run([dvc, "repro"], cwd=repo_copy.root, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode != 0 and _snapshot(repo_copy.root) == before
    text = out.stdout + out.stderr
    assert "lacks" in text and ". .venv/bin/activate" in text and "Traceback" not in text, text[-2000:]
