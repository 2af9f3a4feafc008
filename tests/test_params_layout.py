"""params.yaml through the path `dvc exp run -S` takes: DVC rewrites the file with ruamel
(``dvc.utils.hydra.apply_overrides``), and some layouts come out of that round trip as invalid YAML or without
their comments. Every preset and every key is run through DVC's own function on a copy, then read and validated the
way stage validate reads it, so an edit of params.yaml that breaks a preset or a user's `-S key=[]` fails here."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest
from dvc.utils.hydra import apply_overrides

from nodempc.config import load_params, parse_params, read_yaml
from nodempc.studies import presets

ROOT = Path(__file__).resolve().parents[1]
TEXT = (ROOT / "params.yaml").read_text()
DEFAULT = read_yaml(TEXT)
STEPS = presets.load(ROOT / "presets/ablation.yaml")
STUDIES = presets.load_studies(ROOT / "presets/studies.yaml")
EXPERIMENTS = [*STEPS, *(n for n, s in STUDIES.items() if "module" not in s)]  # the presets that are DVC experiments


def _leaves(d: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    for k, v in d.items():
        out += _leaves(v, f"{prefix}{k}.") if isinstance(v, dict) and v else [(f"{prefix}{k}", v)]
    return out


LEAVES = _leaves(DEFAULT)
LISTS = [k for k, v in LEAVES if isinstance(v, list)]


def _through_dvc(tmp_path: Path, sets: dict[str, Any], text: str = TEXT) -> str:
    path = tmp_path / "params.yaml"
    path.write_text(text)
    apply_overrides(str(path), [f"{k}={'null' if v is None else json.dumps(v)}" for k, v in sets.items()])
    return path.read_text()


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_every_preset_survives_dvc_s_and_validates_as_the_stages_read_it(tmp_path, name):
    sets = presets.overrides(STEPS, name, STUDIES)
    text = _through_dvc(tmp_path, sets)
    assert load_params(tmp_path / "params.yaml") == parse_params(presets.apply(DEFAULT, sets))  # the values the preset means
    assert read_yaml(text) == presets.apply(DEFAULT, sets)


def test_the_presets_runner_checks_through_dvc_before_it_starts_an_experiment(tmp_path):
    # A layout that the round trip breaks (a list key with a comment after its colon, the layout before this test)
    # is refused with one line naming the preset, before `dvc exp run` starts.
    bad = TEXT.replace("  # [s] stage horizon_dt: each model that can answer at a step predicts over horizon.seconds\n  dts:\n",
                       "  dts:                       # [s] stage horizon_dt\n")
    assert bad != TEXT
    (tmp_path / "params.yaml").write_text(bad)
    with pytest.raises(Exception, match="no longer valid YAML"):
        presets.through_dvc({"horizon.dts": []}, tmp_path / "params.yaml")
    assert presets.through_dvc({"horizon.dts": []}, ROOT / "params.yaml").horizon.dts == []


def test_a_no_op_round_trip_leaves_params_yaml_byte_identical(tmp_path):
    # DVC rewrites every value on any -S: a comment that ends a list would be dropped, a flow list turned into a block.
    assert _through_dvc(tmp_path, {"seed": DEFAULT["seed"]}) == TEXT


@pytest.mark.parametrize("key", LISTS)
def test_every_list_key_set_empty_then_back_stays_valid_and_keeps_the_rest(tmp_path, key):
    value = dict(LEAVES)[key]
    replacement = [] if value else [value[0] if value else 1]
    text = _through_dvc(tmp_path, {key: []})
    assert read_yaml(text) == presets.apply(DEFAULT, {key: []}), key
    text = _through_dvc(tmp_path, {key: value}, text)  # a second -S on the file the first one wrote
    assert read_yaml(text) == DEFAULT, key
    text = _through_dvc(tmp_path, {key: replacement or [1]}, text)
    assert read_yaml(text) == presets.apply(DEFAULT, {key: replacement or [1]}), key


def test_every_scalar_key_set_to_null_changes_only_its_own_line(tmp_path):
    # Eight keys at a time, each a line of its own (a flow mapping's keys share one): one round trip per batch.
    before = TEXT.splitlines()
    scalars = [k for k, v in LEAVES if not isinstance(v, list | dict) and v is not None and k != "collect.mixture.energy_bounded"]
    for batch in (scalars[i::len(scalars) // 8 + 1] for i in range(len(scalars) // 8 + 1)):
        after = _through_dvc(tmp_path, dict.fromkeys(batch)).splitlines()
        assert len(after) == len(before), batch
        changed = [b.split("#")[0].rstrip() for a, b in zip(before, after, strict=True) if a != b]
        assert len(changed) == len(batch) and all(c.endswith(":") or "null" in c for c in changed), (batch, changed)
        assert read_yaml("\n".join(after)) == presets.apply(DEFAULT, dict.fromkeys(batch))


def test_dvc_s_numbers_read_as_dvc_reads_them(tmp_path):
    # `-S train.node.atol=1e-9` writes `atol: 1e-09`, a float in YAML 1.2 (DVC's reading) and a string in PyYAML's 1.1.
    _through_dvc(tmp_path, {"train.node.atol": 1e-9, "train.common.lr": 1e-4, "train.common.iterations": 7})
    p = load_params(tmp_path / "params.yaml")
    assert p.train.node.atol == 1e-9 and p.train.common.lr == 1e-4 and p.train.common.iterations == 7
    assert read_yaml("a: 1e-07\nb: 3\nc: 1.0e-9\nd: x1e3\ne: .inf\n") == {"a": 1e-07, "b": 3, "c": 1e-9, "d": "x1e3", "e": float("inf")}
    assert isinstance(read_yaml("b: 3")["b"], int)


def test_the_layout_rule_is_what_makes_it_hold(tmp_path):
    # The rule the header states, shown on the failure it prevents: a commented list key set to [].
    src = "a:              # why\n- 1\n- 2\nb:\n  c: 3\n"
    path = tmp_path / "params.yaml"
    path.write_text(src)
    apply_overrides(str(path), ["a=[]"])
    with pytest.raises(Exception, match="mapping values"):
        read_yaml(path.read_text())
    path.write_text("# why\n" + src.replace("              # why", ""))
    apply_overrides(str(path), ["a=[]"])
    assert read_yaml(path.read_text()) == {"a": [], "b": {"c": 3}}
    assert copy.deepcopy(DEFAULT) == read_yaml(TEXT)



def test_make_smokes_export_lands_where_no_stage_reads_and_git_ignores():
    # An export under a stage's dep (presets/results feeds the report) would make the next `dvc repro` rerun that stage.
    import subprocess

    import yaml

    dest = STUDIES["smoke"]["export_to"]
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    deps = [d if isinstance(d, str) else next(iter(d)) for s in stages.values() for d in s.get("deps", [])]
    assert not any(dest.startswith(d.rstrip("/")) or d.startswith(dest) for d in deps), dest
    assert subprocess.run(["git", "check-ignore", "-q", f"{dest}/params.yaml"], cwd=ROOT).returncode == 0
