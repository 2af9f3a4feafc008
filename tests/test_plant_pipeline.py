"""The plant as a param: ``plant: pendulum`` (and the others) through the root pipeline's stages, its params errors,
its Parquet layout, and the cross-plant study running the same steps to the same numbers."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import get_args

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
import yaml
from conftest import PLANT_TINY as TINY
from conftest import ROOT, _flat, _new_pipeline_repo, write_in_project_layout
from mlflow.tracking import MlflowClient

from nodempc.config import ParamsError, PlantName, parse_params, read_yaml
from nodempc.data import DataError, plant_data
from nodempc.plants import PLANTS, cartpole, pendulum
from nodempc.plants.settings import DEFAULTS
from nodempc.report.from_plants import run_report
from nodempc.studies.presets import apply, load_studies

RAW = yaml.safe_load((ROOT / "params.yaml").read_text())


def metrics_of(root, path: str) -> dict:
    return json.loads((root / "metrics" / path).read_text())


def _preset(name: str) -> dict:
    return dict(load_studies()[name]["set"])


def test_the_plant_param_names_every_registered_plant_and_defaults_to_acrobot():
    assert set(get_args(PlantName)) == set(PLANTS)
    assert RAW["plant"] == "acrobot" and parse_params(RAW).plant == "acrobot"
    assert set(RAW["plants"]) == set(PLANTS) and not any(RAW["plants"].values())  # every plant at its defaults


@pytest.mark.parametrize("plant", ["pendulum", "cartpole", "mountain_car"])
def test_each_plants_preset_gives_valid_params_with_its_settings(plant):
    p = parse_params(apply(RAW, _preset(plant)))
    assert p.plant == plant and p.plant_settings() == DEFAULTS[plant]
    assert p.train.common.seeds == 3  # as the plants study


@pytest.mark.parametrize(("overrides", "key"), [
    ({}, "mpc.controllers"),  # the Acrobot-only controllers are on by default: the preset switches them off
    ({"mpc.controllers": ["oracle", "gru", "mlp", "node", "random"]}, "mpc.controllers"),
    ({"mpc.controllers": ["gru", "mlp", "node"]}, "mpc.controllers"),
    ({"mpc.cost.kind": "hybrid"}, "mpc.cost.kind"),
    ({"mpc.extra_costs": ["tip_energy"]}, "mpc.extra_costs"),
    ({"mpc.rates": [0.2]}, "mpc.rates"),
    ({"horizon.dts": [0.2]}, "horizon.dts"),
    ({"tasks.suite": ["reach"]}, "tasks.suite"),
    ({"mpc.start": "box"}, "mpc.start"),
    ({"collect.timing": "irregular"}, "collect.timing"),
    ({"observe.kind": "angles"}, "observe"),
    ({"mpc.device": "cuda"}, "mpc.device"),
])
def test_an_acrobot_only_setting_under_another_plant_is_an_error_naming_it(overrides, key):
    base = _preset("pendulum") if overrides else {"plant": "pendulum"}
    with pytest.raises(ParamsError, match=rf"^params.yaml: {key}:.*pendulum"):
        parse_params(apply(RAW, {**base, **overrides}), "params.yaml")


@pytest.mark.parametrize(("overrides", "match"), [
    ({"plant": "pendlum"}, r"plant: Input should be 'acrobot', 'pendulum', 'cartpole' or 'mountain_car'"),
    ({"plants.cartpole": {"itrations": 5}}, r"plants.cartpole: unknown keys \['itrations'\]"),
    ({"plants.pendulum": {"cover": [1.0]}}, r"plants.pendulum.cover: 2 positive half-widths"),
    ({"plants.mountain_car": {"planner": {"horizon": 0}}}, r"plants.mountain_car.planner.horizon: must be a whole number >= 1"),
    ({"plants.pendulum": {"planner": {"prob_floor": 0.1}}}, r"plants.pendulum.planner: needs exactly"),
    ({"plants.acrobot": {"episodes": 3}}, r"plants.acrobot: Acrobot's settings are params.yaml's own sections"),
    ({"mpc.cost.kind": "goal"}, r"mpc.cost.kind: 'goal' is another plant's own goal"),
])
def test_bad_plant_params_name_the_key(overrides, match):
    with pytest.raises(ParamsError, match=match):
        parse_params(apply(RAW, overrides))


def test_a_plants_transitions_round_trip_and_bad_files_name_the_problem(tmp_path):
    s = DEFAULTS["cartpole"]
    episodes = plant_data.collect(cartpole, s.__class__(**{**s.__dict__, "episodes": 12}), 3)
    table = plant_data.to_table(episodes, cartpole)
    path = tmp_path / "t.parquet"
    plant_data.write(table, path, cartpole)
    back, ids = plant_data.from_table(plant_data.read(path, cartpole), cartpole)
    assert ids == list(range(12)) and all(np.array_equal(a, b) for a, b in zip(episodes.states, back.states, strict=True))
    assert all(np.array_equal(a, b) for a, b in zip(episodes.actions, back.actions, strict=True)) and back.starts == episodes.starts
    with pytest.raises(DataError, match="missing columns .*it holds cartpole's states: rerun collect for plant pendulum"):
        plant_data.read(path, pendulum)
    broken = table.set_column(table.schema.get_field_index("next_x"), "next_x", [np.roll(table["next_x"].to_numpy(), 1)])
    pq.write_table(broken, tmp_path / "b.parquet")
    with pytest.raises(DataError, match="is not a trajectory"):
        plant_data.read(tmp_path / "b.parquet", cartpole)
    (tmp_path / "c.parquet").write_bytes(b"not parquet")
    with pytest.raises(DataError, match="not a readable Parquet file"):
        plant_data.read(tmp_path / "c.parquet", cartpole)
    with pytest.raises(DataError, match="file not found"):
        plant_data.read(tmp_path / "none.parquet", cartpole)


@pytest.fixture(scope="module")
def pendulum_repo(tmp_path_factory):
    """The project's pipeline in a new git repo, tiny settings written into the project's own params.yaml (its layout and
    comments) by DVC's -S path, run as a user runs a plant: `python -m nodempc.studies.presets run pendulum` (a real
    `dvc exp run --temp` with the preset's list overrides, then its export), and the experiment applied to the workspace
    (from the run-cache it filled, the rest rerun) for the tests below. Two models and two seeds: quicker."""
    root = tmp_path_factory.mktemp("plant") / "repo"
    root.mkdir()
    repo = _new_pipeline_repo(root)
    write_in_project_layout(root, {f"+plants.pendulum.{k}": v for k, v in _flat(TINY).items()})  # the empty mapping lacks them: + adds
    repo.run(["git", "commit", "-qam", "tiny, in the project's layout"])
    out = repo.run(["python", "-m", "nodempc.studies.presets", "run", "pendulum", "models=[mlp,node]", "mpc.controllers=[oracle,mlp,node]",
                    "train.common.seeds=2", "mpc.episodes=2"])
    assert "pendulum: exported to presets/results/pendulum" in out.stderr, out.stderr[-2000:]  # a progress line: logged
    assert repo.run(["git", "status", "--porcelain", "params.yaml"]).stdout == ""  # --temp: the workspace as it was
    # The experiment's params in the workspace: `dvc repro` restores the cached stages from the run-cache the experiment
    # filled (collect, split, train) and reruns those with uncached metrics (horizon, mpc) on the same models.
    (root / "params.yaml").write_text((root / "presets/results/pendulum/params.yaml").read_text())
    out = repo.run(["dvc", "repro", "mpc", "horizon"])
    assert all(f"Stage '{s}' is cached" in out.stdout for s in ("collect", "split", "train@mlp", "train@node")), out.stdout[-2000:]
    repo.run(["git", "add", "-A"])
    repo.run(["git", "commit", "-qm", "pendulum"])
    return repo


@pytest.mark.integration
def test_the_pendulum_preset_runs_through_dvc_exp_run_and_exports(pendulum_repo):
    exported = pendulum_repo.root / "presets/results/pendulum"
    params = read_yaml((exported / "params.yaml").read_text())
    assert params["plant"] == "pendulum" and params["mpc"]["extra_costs"] == [] and params["horizon"]["dts"] == []
    assert params["plants"]["pendulum"]["episodes"] == 16 and (exported / "params.yaml").read_text().count("#") > 100
    mpc = json.loads((exported / "metrics/mpc.json").read_text())
    assert list(mpc) == ["oracle", "mlp", "node"] and mpc["node"]["seeds"] == 2
    again = json.loads((pendulum_repo.root / "metrics/mpc.json").read_text())  # rerun on the same models: the same episodes
    assert {c: e["outcomes"] for c, e in again.items()} == {c: e["outcomes"] for c, e in mpc.items()}


@pytest.mark.integration
def test_the_pipeline_runs_on_pendulum_and_the_study_gives_the_same_numbers(pendulum_repo, tmp_path):
    root = pendulum_repo.root
    metrics = {p.stem: json.loads(p.read_text()) for p in (root / "metrics").glob("*.json")}
    assert metrics["collect"]["plant"] == "pendulum" and metrics["collect"]["rows"] == 16 * 24
    assert pq.read_schema(root / "data/raw/transitions.parquet").names[3:5] == ["theta", "thetadot"]
    assert metrics["split"]["train_episodes"] + metrics["split"]["test_episodes"] == 16
    assert (root / "data/value/OFF").is_file() and json.loads((root / "metrics/value.json").read_text())["off"].startswith("plant: pendulum")
    mpc = metrics["mpc"]
    assert list(mpc) == ["oracle", "mlp", "node"] and {e["plant"] for e in mpc.values()} == {"pendulum"}
    assert mpc["oracle"]["knows"] == "physics" and mpc["node"]["knows"] == "reward" and mpc["node"]["seeds"] == 2
    assert set(mpc["node"]["paired_vs"]) == {"mlp"} and "paired_vs_oracle" in mpc["mlp"]
    assert all(-16.3 * 200 <= e["mean_return"] <= 0 for e in mpc.values())  # Pendulum-v1's reward lies in [-16.3, 0] per step
    horizon = metrics["horizon"]
    assert set(horizon) == {"mlp", "node"} and "paired_vs" in horizon["node"]["oracle_trajectories"]
    assert all(0 < h["oracle_trajectories"]["valid_horizon_steps"] <= 15 for h in horizon.values())
    train = {m: metrics_of(root, f"train/{m}.json") for m in ("mlp", "node")}
    report = run_report(pendulum_repo.params(), train, horizon, mpc, "../metrics/figures")
    assert report.startswith("# nodempc on Pendulum-v1 (plant: pendulum)") and "| Pendulum-v1 | oracle | physics |" in report
    runs = MlflowClient(pendulum_repo.uri).search_runs([e.experiment_id for e in MlflowClient(pendulum_repo.uri).search_experiments()])
    staged = [r for r in runs if "nodempc.stage" in r.data.tags]
    assert staged and {r.data.tags.get("nodempc.plant") for r in staged} == {"pendulum"}
    # The cross-plant study runs the same library steps: the same weights and the same returns.
    script = tmp_path / "study.py"
    script.write_text(
        "import json, sys\nfrom dataclasses import replace\nfrom pathlib import Path\nfrom nodempc.config import load_params\n"
        "from nodempc.studies import plants as study\nif __name__ == '__main__':\n"
        "    p = load_params('params.yaml')\n"
        "    cfg = replace(study.load_config(p, Path('presets/studies.yaml')), plants=('pendulum',), seeds=p.train.common.seeds,\n"
        "                  models=tuple(p.models))\n"
        "    sec = study.run_plant('pendulum', cfg, p.model_dump(mode='json'), 1, Path(sys.argv[1]))\n"
        "    print(json.dumps({m: e['outcomes']['return'] for m, e in sec['control'].items()}))\n")
    out = subprocess.run([sys.executable, str(script), str(tmp_path / "study")], cwd=root, env=pendulum_repo.env, capture_output=True,
                         text=True, timeout=600, check=True)
    returns = json.loads(out.stdout.strip().splitlines()[-1])
    for m, rows in returns.items():
        np.testing.assert_allclose(rows, mpc[m]["outcomes"]["return"], rtol=1e-5, err_msg=m)  # (mpc.json keeps 6 digits)
    for m in ("mlp", "node"):
        for k in range(2):
            a = torch.load(tmp_path / "study" / "pendulum" / m / f"seed{k}" / "seed0.pt", weights_only=False)["state_dict"]
            b = torch.load(root / "data/models" / m / f"seed{k}.pt", weights_only=False)["state_dict"]
            assert all(torch.equal(a[x], b[x]) for x in a), (m, k)


@pytest.mark.integration
def test_a_plant_settings_typo_keeps_the_outputs_and_another_plants_settings_rerun_nothing(pendulum_repo):
    root = pendulum_repo.root
    before = (root / "metrics/mpc.json").read_bytes()
    params = pendulum_repo.params()
    params["plants"]["pendulum"]["iterations"] = 0
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    out = pendulum_repo.run(["dvc", "repro"], check=False)
    assert out.returncode != 0 and "plants.pendulum.iterations: must be a whole number >= 1" in out.stdout + out.stderr
    assert (root / "metrics/mpc.json").read_bytes() == before
    pendulum_repo.run(["git", "checkout", "params.yaml"])
    params = pendulum_repo.params()
    params["plants"]["cartpole"] = {"episodes": 20}  # another plant's settings: nothing of this run reads them
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    stale = json.loads(pendulum_repo.run(["dvc", "status", "--with-deps", "--json", "mpc", "horizon"]).stdout)  # the stages the fixture ran
    assert set(stale) == {"validate"}, stale
    pendulum_repo.run(["git", "checkout", "params.yaml"])


def test_the_stages_a_plant_runs_list_its_params_and_the_others_the_plant():
    spec = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    for stage in ("collect", "split", "horizon", "mpc", "report"):
        assert {"plant", "plants.${plant}"} <= set(spec[stage]["params"]), stage
    assert {"plant", "plants.${plant}"} <= set(spec["train"]["do"]["params"])
    assert "plant" in spec["value"]["params"]  # it switches itself off for another plant
