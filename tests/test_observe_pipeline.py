"""The pipeline under partial observation (params.yaml ``observe``): what cannot run is a params error naming its key,
the data keep the true state beside the observations, training reads no state, and every stage runs on the observations."""

from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import os
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
import yaml
from conftest import ROOT, tiny_params

from nodempc import kernels
from nodempc.config import ParamsError, parse_params
from nodempc.data import DataError, collect, observation_dim, observed_trajectories, read_table, with_observations, write_table
from nodempc.data.table import NEXT_COLUMNS, SCHEMA, STATE_COLUMNS
from nodempc.models.belief_fit import fit_belief, from_trajectories
from nodempc.models.belief_training import BeliefTrainConfig
from nodempc.observation import ObservationModel
from nodempc.studies.presets import apply

DEFAULTS = yaml.safe_load((ROOT / "params.yaml").read_text())
HIDDEN = yaml.safe_load((ROOT / "presets/studies.yaml").read_text())["hidden"]["set"]


def test_what_reads_the_state_is_refused_under_partial_observation_naming_its_key():
    """Each setting of the hidden preset, left at its full-state default, is the error that names it."""
    needed = ["models", "mpc.controllers", "mpc.cost.kind", "mpc.extra_costs", "mpc.rates", "horizon.dts", "tasks.suite", "horizon.sets"]
    observe = {k: v for k, v in HIDDEN.items() if k.startswith("observe.")}
    fixed = dict(observe)
    for key in needed:
        with pytest.raises(ParamsError, match=key.replace(".", r"\.")):
            parse_params(apply(DEFAULTS, fixed))
        fixed[key] = HIDDEN[key]
    p = parse_params(apply(DEFAULTS, HIDDEN))
    assert p.observe.partial and p.observe.model().name == "angles-drop0.3"
    with pytest.raises(ParamsError, match="models: 'node' integrates the full state .*mechanical_prior"):
        parse_params(apply(DEFAULTS, {**HIDDEN, "models": ["gru", "node"]}))
    with pytest.raises(ParamsError, match=r"models: \['latent_ode'\] model an observation history"):  # and the reverse
        parse_params(apply(DEFAULTS, {"models": ["gru", "latent_ode"]}))
    with pytest.raises(ParamsError, match="observe.noise: four stds"):
        parse_params(apply(DEFAULTS, {"observe.noise": [0.0, 0.02]}))
    with pytest.raises(ParamsError, match="observe.drop"):
        parse_params(apply(DEFAULTS, {**HIDDEN, "observe.drop": 1.0}))
    assert not parse_params(DEFAULTS).observe.partial  # the default is the full state: today's pipeline
    p = parse_params(apply(DEFAULTS, {**HIDDEN, "observe.context": {"gru": 32}}))  # each context defaults on its own
    assert (p.observe.context_of("gru"), p.observe.context_of("latent_ode"), p.observe.context_of("estimator")) == (32, 16, 8)
    for over, key in (({"mpc.controllers": ["gru", "latent_ode", "mlp_stack"]}, "mpc.controllers: .*'estimator'"),
                      ({"mpc.planner.horizon": 20}, "mpc.planner.horizon: 20 steps is past the 15"),
                      ({"collect.episode_length": 30}, "collect.episode_length: 30 steps is shorter than a training window of 31"),
                      ({"train.common.batch_size": 64}, "train.common.batch_size: .*observe.batch_size"),
                      ({"train.gru.window": 4}, "train.gru.window"),
                      ({"mpc.cost.height_weight": 2.0}, "mpc.cost.height_weight")):
        with pytest.raises(ParamsError, match=key):
            parse_params(apply(DEFAULTS, {**HIDDEN, **over}))


def _same(a: pa.Table, b: pa.Table) -> bool:
    """Equal tables, NaN equal to NaN (the dropped observations)."""
    return a.schema.equals(b.schema) and all(np.array_equal(a[c].to_numpy(), b[c].to_numpy(), equal_nan=a[c].type == pa.float64())
                                             for c in a.schema.names)


def _table(seed: int = 0) -> pa.Table:
    return collect(600, 30, "mixture", {"reset": 0.5, "energy_bounded": 0.5}, 20.0, seed)


def test_the_data_keep_the_state_beside_the_observations_and_training_reads_none_of_it(tmp_path):
    plain = _table()
    assert observation_dim(plain) is None and plain.schema.equals(SCHEMA)  # the full state's table, unchanged
    obs = ObservationModel("angles", (0.02, 0.02, 0.0, 0.0), 0.3, seed=7)
    table = with_observations(plain, obs)
    write_table(table, tmp_path / "t.parquet")
    back = read_table(tmp_path / "t.parquet")
    assert _same(back, table) and observation_dim(back) == 4
    assert back.select(SCHEMA.names).equals(plain)  # the true state is there, for evaluation
    episodes = observed_trajectories(back)
    assert len(episodes) == 20 and all(m[0] for _, m, _ in episodes)  # every reset observed
    seen = np.concatenate([m[1:] for _, m, _ in episodes])
    assert 0.6 < seen.mean() < 0.8  # dropped at the rate
    assert _same(with_observations(plain, obs), table)  # seeded: the same draws again
    # Training sees no state column: with every one replaced by NaN, the same episodes and the same model.
    blind = back
    for c in (*STATE_COLUMNS, *NEXT_COLUMNS):
        blind = blind.set_column(blind.schema.get_field_index(c), c, pa.array(np.full(blind.num_rows, np.nan)))
    assert all(all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b, strict=True))
               for a, b in zip(episodes, observed_trajectories(blind), strict=True))
    cfg = BeliefTrainConfig(iterations=20, batch=8, horizon=5, eval_every=10)
    models = [fit_belief(("gru", 4, {"context": 4, "hidden_size": 8, "head": [8]}, observed_trajectories(t), 0.2, cfg, 3, 0)).model
              for t in (back, blind)]
    assert all(torch.equal(a, b) for a, b in zip(models[0].state_dict().values(), models[1].state_dict().values(), strict=True))
    # A shorter last episode is left out of training, not a cut of the others.
    short = back.filter(pa.array(~((back["episode"].to_numpy() == 19) & (back["t"].to_numpy() >= 10))))
    stacked = from_trajectories(observed_trajectories(short))
    assert stacked.obs.shape == (19, 31, 4)
    # Some observation columns without the rest, or a corrupt one (a value where the step was not observed): errors naming the file.
    pq.write_table(table.drop_columns(["next_observed"]), tmp_path / "part.parquet")
    with pytest.raises(DataError, match=r"part\.parquet: observation columns .* are not a whole set"):
        read_table(tmp_path / "part.parquet")
    bad = table.set_column(table.schema.get_field_index("obs_0"), "obs_0", pa.array(np.zeros(table.num_rows)))
    pq.write_table(bad, tmp_path / "bad.parquet")
    with pytest.raises(DataError, match=r"bad\.parquet: observation columns obs_0\.\.obs_3"):
        read_table(tmp_path / "bad.parquet")


def _stage(name: str):
    """A stage script as a module (its ``main(params, args)``), loaded by path like the README's scripts."""
    sys.path.insert(0, str(ROOT / "stages"))
    pins = {k: os.environ.get(k) for k in kernels.PINS}
    try:
        spec = importlib.util.spec_from_file_location(f"stage_{name}", ROOT / "stages" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)  # train and value call kernels.pin() on import: it sets the pins in os.environ
    finally:
        sys.path.remove(str(ROOT / "stages"))
        for k, v in pins.items():  # so that no process a later test starts inherits them (order-independent tests)
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return module


@pytest.mark.usefixtures("existing_store")
def test_every_stage_runs_on_the_observations_and_the_report_says_so(tmp_path, monkeypatch):
    """The hidden preset on tiny params, each stage's ``main`` in this process on dvc.yaml's paths (the DVC wiring itself is
    tests/test_pipeline.py's)."""
    raw = apply(tiny_params(copy.deepcopy(DEFAULTS)), {**HIDDEN, "train.common.seeds": 2, "train.common.iterations": 20,
                                                      "train.latent_ode.field": [16], "train.latent_ode.latent": 8,
                                                      "train.latent_ode.hidden": 16, "train.mlp_stack.hidden": [16],
                                                      "observe.context": {"gru": 6, "latent_ode": 6, "mlp_stack": 3, "estimator": 4},
                                                      "observe.horizon": 5,
                                                      "train.common.batch_size": 256, "train.gru.window": 8})  # tiny_params' are the full state's
    raw["mpc"].update(episodes=2, max_steps=12)
    raw["mpc"]["planner"].update(horizon=4, samples=16, iterations=2)
    raw["horizon"].update(steps=10, starts=6, report_steps=[1, 10])
    params = parse_params(raw)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "presets").mkdir()
    ns, m_, f_ = argparse.Namespace, "metrics", "metrics/figures"
    split = {"train": "data/split/train.parquet", "test": "data/split/test.parquet"}
    _stage("collect").main(params, ns(out="data/raw/transitions.parquet", metrics=f"{m_}/collect.json"))
    assert json.loads(Path(m_, "collect.json").read_text())["observe"] == "angles-drop0.3"
    _stage("split").main(params, ns(input="data/raw/transitions.parquet", metrics=f"{m_}/split.json", **split))
    train = _stage("train")
    for m in params.models:
        train.main(params, ns(model=m, out=f"data/models/{m}", metrics=f"{m_}/train/{m}.json", curve=f"{m_}/train/{m}_loss.csv", **split))
        assert sorted(p.name for p in Path("data/models", m).iterdir()) == ["seed0.pt", "seed1.pt"]
    _stage("value").main(params, ns(out="data/value", metrics=f"{m_}/value.json", curve=f"{m_}/value_loss.csv", **split))
    assert "off" in json.loads(Path(m_, "value.json").read_text())  # no V of the state it does not see
    _stage("horizon").main(params, ns(models="data/models", metrics=f"{m_}/horizon.json", figures=f"{f_}/horizon"))
    horizon = json.loads(Path(m_, "horizon.json").read_text())
    assert horizon["observe"] == "angles-drop0.3" and set(horizon["models"]) == {"gru", "latent_ode", "mlp_stack", "estimator"}
    assert horizon["models"]["latent_ode"]["energy_bounded"]["seeds"] == 2 and "paired_vs" in horizon["models"]["latent_ode"]["reset"]
    _stage("mpc").main(params, ns(models="data/models", value="data/value", metrics=f"{m_}/mpc.json", figures=f"{f_}/mpc"))
    mpc = json.loads(Path(m_, "mpc.json").read_text())
    assert list(mpc) == params.mpc.controllers and mpc["latent_ode"]["model_seeds"] == 2
    assert mpc["gru"]["knows"] == "shaping" and mpc["gru"]["paired_vs_estimator"]["seed_level"]["n"] == 2
    for stage in ("horizon_dt", "tasks"):
        _stage(stage).main(params, ns(models="data/models", train=split["train"], metrics=f"{m_}/{stage}.json", figures=f"{f_}/{stage}"))
        assert json.loads(Path(m_, f"{stage}.json").read_text()) == {}
    _stage("report").main(params, ns(metrics=m_, out="report/README.md", presets="presets", presets_spec=str(ROOT / "presets/ablation.yaml"),
                                     mbrl=str(ROOT / "metrics/mbrl.json"), dqn=str(ROOT / "benchmarks/dqn.json")))
    text = Path("report/README.md").read_text()
    assert "**Partial observation: `angles-drop0.3`**" in text and "latent ODE" in text and "true dynamics + estimator" in text
