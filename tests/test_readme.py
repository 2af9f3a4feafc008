"""The README's headline and docs/results.md are generated from the files that measured their numbers; a stale or edited one fails."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from nodempc.report import readme
from nodempc.tracking import timings

ROOT = Path(__file__).resolve().parents[1]
BENCH = {"single_episode": [{"controller": c, "threads": t, "ms_per_action": ms} for c, t, ms in
                            (("oracle", 1, 19.4), ("mlp", 1, 33.8), ("oracle", 2, 22.1), ("mlp", 2, 20.2))],
         "batched": [], "matmul_peak_gflops": {"1": 138.2, "2": 267.2}}


RESULTS = "docs/results.md"


def _block(text: str) -> str:
    return text[text.index(readme.BEGIN):text.index(readme.END)]


def test_the_committed_blocks_agree_with_the_committed_files():
    """Fails whenever a number in README.md's or docs/results.md's block differs from the file it comes from: run `make readme`."""
    diff = readme.check(ROOT)
    assert not diff, "a generated block is stale (run `make readme`):\n" + "\n".join(diff)


def _fresh(root: Path) -> str:
    return dict((name, render) for name, _, _, render in readme.BLOCKS)[RESULTS](readme.load_sources(root))


def _write(path: Path, data: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    """A tiny repository: every source of the block, and a README whose block was generated from them."""
    for i, m in enumerate(("gru", "mlp")):
        _write(tmp_path / f"metrics/train/{m}.json", {"test_mse": 1e-5, "test_mse_reset": 5.6e-7 * (i + 1),
                                                       "test_mse_energy_bounded": 2.6e-5, "seeds": [0, 1, 2]})
    horizon = {m: {s: {"valid_horizon": v} for s, v in (("reset", 100.0), ("energy_bounded", 30.0 + i))}
               for i, m in enumerate(("gru", "mlp", "exact_0.01"))}
    _write(tmp_path / "metrics/horizon.json", horizon)
    run = {"episodes": 20, "success_rate": 1.0, "mean_steps": 66.05, "median_steps": 64.5, "mean_return": -65.05}
    _write(tmp_path / "metrics/mpc.json", {"oracle": run, "gru": dict(run, mean_steps=67.05), "mlp": dict(run, mean_steps=67.35)})
    _write(tmp_path / "metrics/timings/mpc.json", {"oracle/ms_per_plan": 16.9, timings.STAGE_SECONDS: 384.2})
    step = tmp_path / "presets/results/as-reported"
    _write(step / "params.yaml", "mpc: {start: box, max_steps: 100, episodes: 3}\n")
    _write(step / "metrics/horizon.json", horizon)
    _write(step / "metrics/mpc.json", {"oracle": dict(run, success_rate=0.4)})
    _write(tmp_path / "presets/ablation.yaml", "as-reported: {doc: the report's code, set: {}}\n")
    (tmp_path / "benchmarks").mkdir()
    _write(tmp_path / "README.md", f"# title\n\nprose 66.05\n\n{readme.HEADLINE_BEGIN}\n{readme.HEADLINE_END}\n\n## after\n")
    _write(tmp_path / RESULTS, f"# results\n\n{readme.BEGIN}\n{readme.END}\n\n## after\n")
    assert readme.main(["--root", str(tmp_path)]) == 0
    return tmp_path


def test_an_edited_number_in_the_block_is_detected(repo):
    text = (repo / RESULTS).read_text()
    block = _block(text)
    number = re.search(r"\| `mlp` \| \d+ \| \d+% \| (\d+\.\d)", block)  # mlp's mean steps in the swing-up table
    edited = block[:number.start(1)] + "12.3" + block[number.end(1):]
    diff = readme.stale_lines(text.replace(block, edited), _fresh(repo))
    assert any(line.startswith("-") and "12.3" in line for line in diff)
    assert any(line.startswith("+") and number.group(1) in line for line in diff)


def test_a_changed_source_is_detected_and_rewritten(repo):
    mpc = json.loads((repo / "metrics/mpc.json").read_text())
    mpc["mlp"].update(mean_steps=71.25, paired_vs_oracle={"mean_diff_steps": 5.2, "ci95": [2.0, 8.4], "n": 20})
    (repo / "metrics/mpc.json").write_text(json.dumps(mpc))
    check = [sys.executable, "-m", "nodempc.report.readme", "--check", "--root", str(repo)]
    out = subprocess.run(check, capture_output=True, text=True)
    assert out.returncode == 1 and "71.2" in out.stdout
    before = {name: (repo / name).read_text() for name, *_ in readme.BLOCKS}
    assert readme.main(["--root", str(repo)]) == 0
    for name, begin, end, _ in readme.BLOCKS:  # the swing-up table is in both blocks
        after = (repo / name).read_text()
        assert "| `mlp` | 20 | 100% | 71.2 |" in after and "+5.2 steps [+2.0, +8.4] vs `oracle` (over episodes only" in after
        assert after[:after.index(begin)] == before[name][:before[name].index(begin)]  # nothing outside the block changes
        assert after[after.index(end):] == before[name][before[name].index(end):]
    assert readme.main(["--check", "--root", str(repo)]) == 0  # what the command above runs (sys.exit(main())), in this process


def test_latency_line_only_with_the_benchmark_json(repo):
    assert "Planning time per action" not in _block((repo / RESULTS).read_text())
    (repo / "benchmarks/results.json").write_text(json.dumps(BENCH))
    block = readme.render_block(readme.load_sources(repo))
    assert "1 thread: oracle 19.4 ms, mlp 33.8 ms; 2 threads: oracle 22.1 ms, mlp 20.2 ms; the control period is 200 ms." in block


def test_stage_times_come_from_the_timing_files():
    files = {"mpc": {"oracle/ms_per_plan": 17.81, timings.STAGE_SECONDS: 384.2},
             "collect": {"seconds": 0.05, timings.STAGE_SECONDS: 2.0},
             "train_mlp": {"train_seconds": 103.4, "train_seconds_per_seed": [38.1, 38.2, 27.2], timings.STAGE_SECONDS: 60.0}}
    table = "\n".join(readme.stage_times(files))
    assert table.index("`collect`") < table.index("`train_mlp`") < table.index("`mpc`")  # the pipeline's order
    assert "| `mpc` | 6.4 min | planning, ms per batched plan call: oracle 17.8 |" in table
    assert "| `train_mlp` | 60 s | training 103 s over 3 seeds (38, 38, 27 s each) |" in table
    assert "| `collect` | 2 s | seconds 0.05 |" in table and "| all of them | 7.4 min | - |" in table
    del files["collect"][timings.STAGE_SECONDS]
    table = "\n".join(readme.stage_times(files))
    assert "| `collect` | - |" in table and "all of them" not in table  # no total of an incomplete set


def test_a_readme_without_markers_is_an_error():
    with pytest.raises(ValueError, match="generated:results"):
        readme.replace_block("# no block here\n", "x")


def test_the_docs_block_links_from_docs_and_the_headline_from_the_root(repo):
    results, headline = (repo / RESULTS).read_text(), (repo / "README.md").read_text()
    assert "[`metrics/mpc.json`](../metrics/mpc.json)" in results and "](metrics/" not in _block(results)
    assert "[`metrics/mpc.json`](metrics/mpc.json)" in headline and f"]({readme.HEADLINE_FIGURE})" in headline
