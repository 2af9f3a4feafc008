"""Every study result from the code that reports it: provenance records, their staleness, and `make status`."""

import json

import pytest

from nodempc import provenance
from nodempc.studies import status
from nodempc.studies.presets import export_commit


def test_a_record_names_the_code_its_entry_imports_and_is_current_until_that_code_changes():
    rec = provenance.record("benchmarks/dqn.py", {"steps": 10})
    assert {"commit", "dirty", "code_digest", "params", "entry", "code"} <= set(rec) and rec["params"] == {"steps": 10}
    assert {"benchmarks/dqn.py", "src/nodempc/io.py", "src/nodempc/provenance.py"} <= set(rec["code"])
    assert "src/nodempc/studies/mbrl.py" not in rec["code"]  # only what it imports
    assert provenance.is_stale(rec) is None
    changed = {**rec, "code_digest": "0" * 64, "code": rec["code"][:-1]}
    assert provenance.is_stale(changed).startswith("its code changed since") and rec["code"][-1] in provenance.is_stale(changed)
    assert "no provenance" in provenance.is_stale(None) and "no provenance" in provenance.is_stale({"commit": "abc"})
    assert "unknown entry" in provenance.is_stale({**rec, "entry": "benchmarks/gone.py"})
    module = provenance.code_files("nodempc.studies.mbrl")
    assert "src/nodempc/studies/__init__.py" in module and "src/nodempc/models/fit.py" in module  # its package runs too


def test_the_pipelines_code_at_a_commit_is_read_from_git():
    head = provenance.git("rev-parse", "HEAD")
    rec = provenance.record_at(head, provenance.PIPELINE, None)
    assert rec["code"][0] == "dvc.yaml" and "stages/train.py" in rec["code"] and rec["dirty"] is None
    clean = not provenance.git("status", "--porcelain", "--", *rec["code"])
    assert (provenance.is_stale(rec) is None) == clean  # HEAD's code is the code now unless the workspace changed it
    assert provenance.record_at("0" * 40, provenance.PIPELINE, None) is None
    with pytest.raises(ValueError, match="record_at"):
        provenance.record_at(head, "benchmarks/dqn.py", None)


def test_status_lists_each_entry_current_or_stale_and_reads_export_commits(tmp_path, capsys):
    (tmp_path / "metrics").mkdir()
    (tmp_path / "metrics" / "mbrl.json").write_text(json.dumps({
        "node": {"provenance": provenance.record("nodempc.studies.mbrl", None)}, "mlp": {"rounds": []}}))
    found = {r.name: r for r in status.recorded(tmp_path)}
    assert set(found) == {"metrics/mbrl.json [node]", "metrics/mbrl.json [mlp]"}
    assert found["metrics/mbrl.json [node]"].stale is None and "no provenance" in found["metrics/mbrl.json [mlp]"].stale
    exp = tmp_path / "presets" / "results" / "old"
    exp.mkdir(parents=True)
    (exp / "SOURCE").write_text("refs/exps/12/34567890abcdef1234567890abcdef12345678/old\n")
    assert export_commit((exp / "SOURCE").read_text()) == "1234567890abcdef1234567890abcdef12345678"
    assert export_commit("workspace run of the default params at commit " + "a" * 40 + " (dvc repro)") == "a" * 40
    (only,) = status.exports(tmp_path)
    assert only.stale and "history" in only.stale  # a commit this clone does not have
    assert status.main([]) == 0 and "study results stale" in capsys.readouterr().out
