"""Every command in the code blocks of the README and of docs/*.md, typed as a user types it.

Each ``sh`` block (the README's first, then each page's in name order) runs as one shell session (``set -e``,
so a failing line fails the block) from a PATH without the project's venv, in a copy of the tiny pipeline after its `dvc repro` (with the project's
README, Makefile and lock file, and the venv linked in as `make venv` would leave it). The ``python``
block runs with the venv's interpreter. The commands that run for an hour or more have stand-ins, named
in ``STAND_INS`` with the reason: a dry run of their make target (`make -n`: what it would run, and that
its venv step is satisfied) and the same work on tiny settings or up to its queueing.
"""

import json
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from conftest import ROOT, Repo, copy_repo, free_port, scenario

README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
VENV_BIN = Path(sys.executable).parent
ON_PATH = "PATH=$PWD/.venv/bin:$PATH"  # what the Makefile's targets do for their commands

STAND_INS = {
    # the suite itself, and its quick loop: what they would run (one file's tests collected, not run)
    "make test": "make -n test",
    '.venv/bin/python -m pytest -m "not integration"': '.venv/bin/python -m pytest -m "not integration" --collect-only -q tests/test_config.py',
    # hours: 50,000 box samples and a dopri5 NODE at full size; queued, not run
    "make as-reported": f"make -n as-reported && {ON_PATH} python -m nodempc.studies.presets queue as-reported",
    "python -m nodempc.studies.presets run as-reported --name as-reported-80-20 split.test_fraction=0.2":
        "python -m nodempc.studies.presets queue as-reported --name as-reported-80-20 split.test_fraction=0.2",
    # 1.5 hours: every ablation step queued and run two at a time
    "make ablation": "make -n ablation",
    # 50 minutes: 11 queued experiments; the study's sizes and budgets are listed
    "make datasize": f"make -n datasize && {ON_PATH} python -m nodempc.studies.datasize list",
    # 1.5 hours: the loop on tiny settings (one MLP seed, round 0)
    "make mbrl": f"make -n mbrl && {ON_PATH} python -m nodempc.studies.mbrl --models mlp --seeds 0 --rounds 0 --jobs 1 --out metrics/mbrl-tiny.json",
    # a server that runs until stopped: a dry run here (tests/test_sharing.py starts it for real)
    "make server &": "make -n server",
    # seconds, but a make target takes the venv's lock: the same command, beside the other blocks
    "make status": f"make -n status && {ON_PATH} python -m nodempc.studies.status",
    # a whole pipeline on another plant or under partial observation: queued here (tests/test_plant_pipeline.py and
    # tests/test_observe_pipeline.py run such presets for real)
    "python -m nodempc.studies.presets run pendulum": "python -m nodempc.studies.presets queue pendulum",
    # (the tiny params set full-state training keys that the partial-observation preset refuses: its flags only)
    "python -m nodempc.studies.presets run hidden": "python -m nodempc.studies.presets args hidden",
    "dvc exp run --temp -n cartpole -S plant=cartpole -S 'mpc.controllers=[oracle,gru,mlp,node]' -S mpc.cost.kind=goal "
    "-S 'mpc.extra_costs=[]' -S 'mpc.rates=[]' -S 'horizon.dts=[]' -S 'tasks.suite=[]' -S train.common.seeds=3":
        "dvc exp run --queue -n cartpole -S plant=cartpole -S 'mpc.controllers=[oracle,gru,mlp,node]' -S mpc.cost.kind=goal "
        "-S 'mpc.extra_costs=[]' -S 'mpc.rates=[]' -S 'horizon.dts=[]' -S 'tasks.suite=[]' -S train.common.seeds=3",
    # hours: the plants study at full size; its smoke run on one plant each, into files the report never reads
    "make plants": "make -n plants",
    "python -m nodempc.studies.plants run --quick": "python -m nodempc.studies.plants run --quick --plants pendulum --jobs 1 "
                                                    "--out data/plants/quick-pendulum.json",
    "python -m nodempc.studies.plants run --plants cartpole": "python -m nodempc.studies.plants run --quick --plants cartpole --jobs 1 "
                                                              "--out data/plants/quick-cartpole.json",
    # 75 minutes: DQN and QR-DQN for 600 env steps each (two evaluations)
    "make dqn": f"make -n dqn && {ON_PATH} python benchmarks/dqn.py --configs zoo --steps 600 --seeds 0 --workers 1 --out benchmarks/dqn-tiny.json",
}


def blocks(kind: str) -> list[str]:
    return [b for page in PAGES for b in re.findall(rf"^```{kind}\n(.*?)^```", page.read_text(), re.S | re.M)]


def commands(block: str) -> list[str]:
    """The commands of an ``sh`` block: each line without its comment (a line ending in ``\\`` goes on in the next);
    comment-only lines dropped."""
    out = []
    for line in re.sub(r"\\\n\s*", "", block).splitlines():
        cmd = re.sub(r"\s+#.*$", "", line).strip()
        if cmd and not cmd.startswith("#"):
            out.append(cmd)
    return out


def test_the_readme_has_command_blocks_and_every_stand_in_is_still_in_it():
    cmds = [c for b in blocks("sh") for c in commands(b)]
    assert "make repro" in cmds and "make test" in cmds and any(c.startswith("dvc exp run -S") for c in cmds)
    assert set(STAND_INS) <= set(cmds), set(STAND_INS) - set(cmds)
    assert blocks("python") and not blocks("bash"), "command blocks are sh (tested), others text"


def make_user_copy(pipeline_repo: Repo, tmp_path: Path) -> tuple[Repo, dict[str, str]]:
    """A copy of the tiny pipeline as a user's clone after `make repro`, and a shell environment without the venv."""
    store = Path(pipeline_repo.uri.removeprefix("sqlite:///"))
    repo = copy_repo(pipeline_repo, tmp_path, store)
    shutil.copy(store, repo.root / "mlflow.db")  # the project's default store: <repo>/mlflow.db
    for name in ("README.md", "docs", "Makefile", "requirements.lock", "benchmarks", "tests", "examples"):
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, repo.root / name, dirs_exist_ok=True, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(src, repo.root / name)
    (repo.root / ".venv").symlink_to(VENV_BIN.parent)
    stamp = VENV_BIN.parent / ".installed"
    if stamp.exists():  # `make venv` finds the venv up to date, as after an install
        old = stamp.stat().st_mtime - 10
        for name in ("requirements.lock", "pyproject.toml"):
            os.utime(repo.root / name, (old, old))
    env = {k: v for k, v in repo.env.items() if k not in ("MLFLOW_TRACKING_URI", "VIRTUAL_ENV", "PYTHONPATH")}
    env["PATH"] = "/usr/local/bin:/usr/bin:/bin"
    assert shutil.which("dvc", path=env["PATH"]) is None and shutil.which("mlflow", path=env["PATH"]) is None
    return repo, env


@pytest.fixture
def user_copy(pipeline_repo: Repo, tmp_path: Path) -> tuple[Repo, dict[str, str]]:
    return make_user_copy(pipeline_repo, tmp_path)


def _beside(commands: list[str]) -> bool:
    """Whether a block runs no DVC command and no make target but dry runs (`make -n`): it takes none of DVC's locks,
    so it runs beside the other blocks instead of after them."""
    for part in (p.split() for c in commands for p in re.split(r"&&|;|\|", c)):
        if "dvc" in part or (part[:1] == ["make"] and "-n" not in part):
            return False
    return True


@scenario
def readme_blocks(pipeline_repo: Repo, tmp_path: Path) -> dict:
    """Every block run in a user's copy (in the background: conftest.SCENARIOS): what the test asserts on."""
    repo, env = make_user_copy(pipeline_repo, tmp_path)
    ran, beside, failed = [], [], []
    for block in blocks("sh"):
        typed = [STAND_INS.get(c, c) for c in commands(block)]
        script = "\n".join(["set -e", *typed])
        if _beside(typed):
            beside.append((script, subprocess.Popen(["bash", "-c", script], cwd=repo.root, env=env, stdout=subprocess.PIPE,
                                                    stderr=subprocess.PIPE, text=True)))
        else:
            out = subprocess.run(["bash", "-c", script], cwd=repo.root, env=env, capture_output=True, text=True, timeout=900)
            if out.returncode != 0:
                failed.append(f"{script}\n--- stdout\n{out.stdout[-3000:]}\n--- stderr\n{out.stderr[-3000:]}")
        ran += commands(block)
    for script, proc in beside:
        stdout, stderr = proc.communicate(timeout=900)
        if proc.returncode != 0:
            failed.append(f"{script}\n--- stdout\n{stdout[-3000:]}\n--- stderr\n{stderr[-3000:]}")
    exps = subprocess.run([str(VENV_BIN / "dvc"), "exp", "list", "--name-only"], cwd=repo.root, env=env, capture_output=True, text=True)
    python = [subprocess.run([str(VENV_BIN / "python"), "-c", block], cwd=repo.root, env=env, capture_output=True, text=True, timeout=300)
              for block in blocks("python")]
    return {"ran": ran, "beside": len(beside), "failed": failed, "experiments": exps, "python": python}


@pytest.mark.slow
@pytest.mark.integration
def test_every_readme_command_works_as_typed(readme_blocks):
    assert not readme_blocks["failed"], "blocks failed:\n" + "\n\n".join(readme_blocks["failed"])
    assert readme_blocks["beside"], "no block ran beside the others: check _beside"
    assert "dvc exp run -S mpc.episodes=3" in readme_blocks["ran"]
    exps = readme_blocks["experiments"]
    assert exps.returncode == 0 and len(exps.stdout.split()) == 2, exps  # the two experiments of the params block
    assert readme_blocks["python"]
    for out in readme_blocks["python"]:
        assert out.returncode == 0, f"python block failed:\n{out.stderr[-3000:]}"
        assert out.stdout.count("next_th1") == 2


CHROMIUM = shutil.which("chromium")  # Debian's package (.ci/run installs it); without it the page's DOM is not read
# A fresh profile, headless, and none of the background requests that a closed network refuses.
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--virtual-time-budget=20000", "--dump-dom"]
TOGGLE = re.compile(r'<span class="[^"]*?(css-[a-z0-9]+)">(GenAI|Model training)</span>')


def _dom(url: str, profile: Path) -> str:
    out = subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", url], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def _the_page_lands_on_the_runs(printed: str, tmp_path: Path) -> None:
    """What a new browser shows: at the bare experiment, MLflow 3.18's GenAI chrome and its traces onboarding; at the
    printed address, the runs table (the pipeline run) with the sidebar's toggle on "Model training"."""
    bare = _dom(printed.split("/runs?")[0], tmp_path / "profile-bare")
    ours = _dom(printed, tmp_path / "profile-ours")
    assert "Send your first trace" in bare and "Send your first trace" not in ours
    assert re.search(r"pipeline [0-9a-f]{8}", ours)
    labels = {page: {label: cls for cls, label in TOGGLE.findall(dom)} for page, dom in (("bare", bare), ("ours", ours))}
    active = labels["bare"]["GenAI"]  # the style of the chosen label, GenAI being MLflow's default
    assert labels["ours"]["Model training"] == active and labels["ours"]["GenAI"] != active, labels


@pytest.mark.slow
@pytest.mark.integration
def test_make_ui_serves_the_pipeline_runs_and_the_registered_models(user_copy, tmp_path):
    """`make ui` (the README's), a real MLflow server on the copy's store: what its pages read, through its REST API."""
    repo, env = user_copy
    port = free_port()
    server = subprocess.Popen(["make", "ui", f"UI_PORT={port}"], cwd=repo.root, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                              text=True, start_new_session=True)
    printed = next(line for line in server.stdout if line.startswith("nodempc's training runs: ")).split(": ", 1)[1].strip()
    base = f"http://127.0.0.1:{port}/api/2.0/mlflow"

    def get(path: str, body: dict | None = None) -> dict:
        req = urllib.request.Request(base + path, data=None if body is None else json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=10) as r:
            return json.loads(r.read())

    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                exp = get("/experiments/get-by-name?experiment_name=nodempc")["experiment"]
                break
            except OSError:
                assert server.poll() is None and time.monotonic() < deadline, "mlflow ui did not start"
                time.sleep(1)
        tags = {t["key"]: t["value"] for t in exp.get("tags", [])}
        assert tags["mlflow.experimentKind"] == "custom_model_development"  # the UI opens on the training runs
        runs = get("/runs/search", {"experiment_ids": [exp["experiment_id"]], "max_results": 200})["runs"]
        parents = [r for r in runs if any(t["key"] == "nodempc.role" and t["value"] == "pipeline" for t in r["data"]["tags"])]
        children = [r for r in runs if any(t["key"] == "mlflow.parentRunId" for t in r["data"]["tags"])]
        assert len(parents) == 1 and len(children) >= 9
        assert any(r["inputs"].get("dataset_inputs") for r in children)  # the Dataset column
        models = get("/registered-models/search?max_results=10")["registered_models"]
        assert {m["name"] for m in models} == {"nodempc-gru", "nodempc-mlp", "nodempc-node"}
        assert all(any(a["alias"] == "champion" for a in m.get("aliases", [])) for m in models)
        # The address make ui prints (and the README links, on its default port) is the experiment's runs.
        assert printed == f"http://127.0.0.1:{port}/#/experiments/{exp['experiment_id']}/runs?workflowType=machine_learning"
        assert printed.replace(f":{port}/", ":5000/") in README.read_text()
        if CHROMIUM:
            _the_page_lands_on_the_runs(printed, tmp_path)
    finally:
        os.killpg(server.pid, 15)
        server.wait(timeout=30)
