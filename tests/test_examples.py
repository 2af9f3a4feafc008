"""The single-file examples run end to end at their smoke size (examples/)."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import ROOT


def test_swing_up_example_runs_and_pairs_the_oracle_and_the_node(tmp_path):
    # About 15 s on 2 cores, most of it importing torch and planning the NODE's two capped episodes.
    out = tmp_path / "summary.json"
    done = subprocess.run([sys.executable, str(ROOT / "examples/swing_up.py"), "--tiny", "--out", str(out)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads(out.read_text())
    oracle, node = summary["controllers"]["oracle"], summary["controllers"]["node"]
    for entry in (oracle, node):
        assert 0.0 <= entry["success_rate"] <= 1.0 and entry["episodes"] == 2 and entry["knows"]
    assert oracle["outcomes"]["episode_seeds"] == node["outcomes"]["episode_seeds"] == summary["episode_seeds"]  # paired
    assert oracle["success_rate"] > 0, "the oracle (true dynamics) should swing up even at the smoke size"
    assert summary["samples"] == 1000 and summary["test_mse"] > 0
    for line in ("data:", "model:", "oracle (knows", "node (knows", "paired on episode seeds"):
        assert line in done.stdout, done.stdout
