"""params.yaml validation: every bad value fails with one line naming the key."""

import copy
import shutil
from pathlib import Path

import pytest
import yaml

from nodempc.config import Params, ParamsError, flatten, load_params, parse_params

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = yaml.safe_load((ROOT / "params.yaml").read_text())


def test_params_yaml_is_valid_and_matches_the_schema_defaults():
    assert load_params(ROOT / "params.yaml") == Params()


def test_params_yaml_spells_out_every_key():
    # `dvc exp run -S key=value` can only set keys that params.yaml already holds.
    assert set(flatten(DEFAULT)) == set(flatten(Params().model_dump()))


def test_presets_are_valid_and_end_at_the_defaults():
    from nodempc.studies import presets

    steps = presets.load(ROOT / "presets/ablation.yaml")
    for name in steps:
        parse_params(presets.apply(DEFAULT, presets.overrides(steps, name)))
    assert parse_params(presets.apply(DEFAULT, presets.overrides(steps, list(steps)[-1]))) == Params()
    assert parse_params(presets.apply(DEFAULT, presets.overrides(steps, "as-reported"))).train.node.method == "dopri5"


def _set(path: str, value):
    def apply(p):
        *parents, leaf = path.split(".")
        for key in parents:
            p = p[key]
        p[leaf] = value

    return apply


def _delete_key_add(p):
    p["train"]["mlp"]["hiden"] = [3]


BAD = [
    (_set("collect.sampels", 10), "collect.sampels: unknown key"),
    (_delete_key_add, "train.mlp.hiden: unknown key"),
    (_set("extra_section", {}), "extra_section: unknown key"),
    (_set("collect.samples", "many"), "collect.samples: Input should be a valid integer"),
    (_set("collect.samples", 0), "collect.samples: Input should be greater than 0"),
    (_set("collect.samples", -5), "collect.samples: Input should be greater than 0"),
    (_set("train.common.batch_size", 0), "train.common.batch_size"),
    (_set("train.common.lr", "1e-3"), "train.common.lr: Input should be a valid number"),
    (_set("train.common.lr", -1.0), "train.common.lr: Input should be greater than 0"),
    (_set("split.test_fraction", 1.0), "split.test_fraction: Input should be less than 1"),
    (_set("split.test_fraction", 0.0), "split.test_fraction: Input should be greater than 0"),
    (_set("models", ["gru", "transformer"]), "models.1: Input should be 'gru', 'mlp', 'node', 'latent_ode' or 'mlp_stack'"),
    (_set("models", []), "models: must name at least one model"),
    (_set("train.node.method", "rk5"), "train.node.method: Input should be"),
    (_set("mpc.cost.kind", "reward"), "mpc.cost.kind: Input should be"),
    (_set("collect.start", "uniform"), "collect.start: Input should be"),
    (_set("collect.mixture", {"reset": 0.5, "box": 0.2}), "collect.mixture: fractions must sum to 1"),
    (_set("collect.mixture", {"reset": 0.5, "gaussian": 0.5}), "collect.mixture.gaussian"),
    (_set("mpc.planner.horizon", 0), "mpc.planner.horizon: Input should be greater than 0"),
    (_set("horizon.steps", 0), "horizon.steps: Input should be greater than 0"),
    (_set("mpc.controllers", []), "mpc.controllers: must name at least one controller"),
    (_set("mpc.controllers", ["oracle", "lstm"]), "mpc.controllers.1"),
    (_set("mpc.max_steps", 501), "mpc.max_steps: Input should be less than or equal to 500"),
    (_set("train.common.device", "tpu"), "train.common.device"),
    (_set("train.common.wrap_outputs", "yes"), "train.common.wrap_outputs: Input should be a valid boolean"),
    (_set("horizon.report_steps", [1, 200]), "horizon.report_steps: must be <= horizon.steps"),
    (_set("horizon.left_box", "ignore"), "horizon.left_box: Input should be 'error' or 'report'"),
]


@pytest.mark.parametrize(("mutate", "expected"), BAD, ids=[e for _, e in BAD])
def test_bad_params_fail_with_one_line_naming_the_key(mutate, expected):
    raw = copy.deepcopy(DEFAULT)
    mutate(raw)
    with pytest.raises(ParamsError) as info:
        parse_params(raw)
    msg = str(info.value)
    assert expected in msg and "\n" not in msg and msg.startswith("params.yaml: ")


def test_controller_must_be_a_trained_model():
    raw = copy.deepcopy(DEFAULT)
    raw["models"] = ["mlp"]
    with pytest.raises(ParamsError, match=r"mpc.controllers: \['gru', 'node'\] are not trained"):
        parse_params(raw)


def test_unreadable_files(tmp_path):
    with pytest.raises(ParamsError, match="file not found"):
        load_params(tmp_path / "nope.yaml")
    (tmp_path / "bad.yaml").write_text("seed: [1,\n")
    with pytest.raises(ParamsError, match="not valid YAML"):
        load_params(tmp_path / "bad.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n")
    with pytest.raises(ParamsError, match="expected a mapping"):
        load_params(tmp_path / "list.yaml")


def test_queue_status_parsing():
    from nodempc.studies.presets import parse_queue_status

    out = """Task     Name          Created    Status     Message
4a5b1c2  as-reported   12:01 AM   Running
9f8e7d6  cost          12:01 AM   Queued
1a2b3c4  old-thing     Dec 12     Failed
5d6e7f8  cost          12:03 AM   Success
7a7a7a7  as-reported   Dec 12     Failed

Worker status: 1 active, 0 idle"""
    states = parse_queue_status(out, ["as-reported", "cost", "old-thing", "horizon"])
    assert states == {"as-reported": "Running", "cost": "Queued", "old-thing": "Failed"}  # an active task beats an older one


def test_preset_variant_command():
    from nodempc.studies import presets

    steps = presets.load(ROOT / "presets/ablation.yaml")
    name, cmd = presets.run_command(steps, "as-reported", ["--name", "as-reported-80-20", "split.test_fraction=0.2"])
    assert name == "as-reported-80-20" and cmd[:6] == ["dvc", "exp", "run", "--temp", "-n", "as-reported-80-20"]
    assert "split.test_fraction=0.2" in cmd and "split.test_fraction=0.5" not in cmd and "train.node.method=\"dopri5\"" in cmd


@pytest.mark.parametrize("override", ["seed=1", "mpc.episodes=3", "train.common.lr=0.01", "train.node.step_size=0.05", "report.title=x"])
def test_dvc_exp_run_set_changes_one_line_of_params_yaml(tmp_path, override):
    from dvc.utils.hydra import apply_overrides  # what `dvc exp run -S` calls on params.yaml

    copy = tmp_path / "params.yaml"
    shutil.copy(ROOT / "params.yaml", copy)
    apply_overrides(str(copy), [override])
    before, after = (ROOT / "params.yaml").read_text().splitlines(), copy.read_text().splitlines()
    assert len(before) == len(after)
    changed = [(a, b) for a, b in zip(before, after, strict=True) if a != b]
    assert len(changed) == 1 and changed[0][1].split("#")[0].rstrip().endswith(override.split("=")[1]), changed
