# nodempc: `make repro` runs the pipeline, `make test` the tests; both create .venv when missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export DVC_NO_ANALYTICS := 1
export MLFLOW_DISABLE_TELEMETRY := true
export DO_NOT_TRACK := 1

.PHONY: venv repro smoke test ui lint lock clean-venv as-reported ablation bench readme irregular datasize dqn mbrl status planners server push pull observe pixels plants

venv: $(STAMP)

# Which torch build: cpu (the default: 2.13.0+cpu, from PyTorch's CPU wheel index or a local wheel pip finds first) or
# cuda (2.13.0 as PyPI serves it: the CUDA build, with several GB of nvidia-* wheels that the lock does not pin).
TORCH ?= cpu
TORCH_REQ_cpu := torch==2.13.0+cpu
TORCH_FROM_cpu := --extra-index-url https://download.pytorch.org/whl/cpu --retries 0 --timeout 20
TORCH_REQ_cuda := torch==2.13.0
TORCH_FROM_cuda :=
ifeq ($(TORCH_REQ_$(TORCH)),)
$(error TORCH=$(TORCH): choose cpu or cuda)
endif

$(STAMP): requirements.lock pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(TORCH_FROM_$(TORCH)) "$(TORCH_REQ_$(TORCH))"
	grep -v '^torch==' requirements.lock > $(VENV)/requirements-but-torch.txt  # torch is the build chosen above
	$(BIN)/python -m pip install --quiet -r $(VENV)/requirements-but-torch.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

RUN := PATH=$(CURDIR)/$(BIN):$$PATH

# First the outputs a remote holds for this dvc.lock (REMOTE=name, default: .dvc/config's default remote), by their
# hashes: a model trained on another CPU model differs in the last digits (docs/pipeline.md), so a pulled output is
# the only way to the committed bytes, and what is pulled is not run again. Then `dvc repro` runs what is missing or
# changed. Where no remote answers, every stage runs here (each stage's last time: metrics/timings/). PULL=0: train from scratch.
PULL ?= 1
REMOTE ?=
repro: venv
ifeq ($(PULL),1)
	@$(RUN) dvc pull --allow-missing --quiet $(if $(REMOTE),--remote $(REMOTE)) \
		|| echo "make repro: no outputs pulled from $(or $(REMOTE),the default remote) (unreachable or empty): every stage runs here"
endif
	$(RUN) dvc repro

# A first try: the whole pipeline on tiny params (presets/studies.yaml, entry smoke) as a DVC experiment in a temporary
# copy (the workspace and its outputs untouched), exported to data/smoke (git-ignored, read by no stage); a few minutes.
smoke: venv
	$(RUN) python -m nodempc.studies.presets run smoke

# The report's own setup as a DVC experiment (presets/ablation.yaml, step as-reported), exported to
# presets/results/as-reported; the report then shows its figures beside this run.
as-reported: venv
	$(RUN) python -m nodempc.studies.presets run as-reported
	$(RUN) dvc repro

# Every ablation step from as-reported to the defaults, queued, two at a time; each exported to
# presets/results/, then the report shows them all (about 1.5 hours on 2 cores).
ablation: venv
	$(RUN) python -m nodempc.studies.presets ablation 2
	$(RUN) dvc repro

# Continuous time: irregular samples (presets/studies.yaml), queued and exported; the report shows it.
irregular: venv
	$(RUN) python -m nodempc.studies.presets queue irregular
	$(RUN) dvc queue start -j 1
	$(RUN) sh -c 'while dvc queue status | grep -q "irregular .*Queued"; do sleep 5; done'  # logs --follow refuses a task not yet started
	$(RUN) dvc queue logs --follow irregular > /dev/null
	$(RUN) python -m nodempc.studies.presets export irregular
	$(RUN) dvc repro

# The data-size study: the pipeline at 100 ... 50,000 random transitions (mixture and reset-only), queued two at a
# time, exported to presets/results/ with the summary presets/results/datasize.json; the report shows it.
datasize: venv
	$(RUN) python -m nodempc.studies.datasize run 2
	$(RUN) dvc repro

# The model-free peers (benchmarks/dqn.py -> benchmarks/dqn.json): DQN's low-budget settings chosen on the tuning episodes
# (~10 min), DQN and QR-DQN at them to 10k transitions (~10 min), then at the RL Zoo's settings to 100k (~55 min), 3 seeds each.
dqn: venv
	$(RUN) python benchmarks/dqn.py --tune --algos dqn
	$(RUN) python benchmarks/dqn.py --configs low
	$(RUN) python benchmarks/dqn.py --configs zoo

# The model-based RL loop (metrics/mbrl.json): its settings chosen on the tuning episodes (benchmarks/loop_tuning.py), the loop
# (NODE, MLP, GRU x 3 seeds) planning with the shaping cost and with the physics cost, 5-member ensembles over its first rounds,
# and single models against ensembles on random data alone; then the report draws them beside benchmarks/dqn.json.
mbrl: venv
	$(RUN) python benchmarks/loop_tuning.py --models node --rounds 4
	$(RUN) python -m nodempc.studies.mbrl --knows shaping physics
	$(RUN) python -m nodempc.studies.mbrl --knows reward --models node
	$(RUN) python -m nodempc.studies.mbrl --models node mlp --members 5 --rounds 3
	$(RUN) python -m nodempc.studies.mbrl --models node mlp --members 1 5 --rounds 0 --initial 500
	$(RUN) dvc repro

# The planner table (benchmarks/planners.md): costs by what they know x CEM / iCEM x horizons chosen on the tuning
# episodes, then 100 evaluation episodes beside DQN and QR-DQN (run after `make repro`: it reads data/models and data/value).
planners: venv
	$(RUN) python benchmarks/planners.py --tune --eval

# Which study results were made by code other than the code now, each with why: every result file with a provenance
# record (nodempc.studies.status.RECORDED: the loop, DQN and its tuning, the loop's tuning, the data-size, hidden-state,
# pixels and plants studies, the planner table, the pixels and CPU benchmarks) and every exported experiment under
# presets/results/.
status: venv
	$(RUN) python -m nodempc.studies.status

bench: venv
	$(RUN) python benchmarks/latency.py

# The README's results block, from metrics/, metrics/timings/, benchmarks/results.json and presets/results/
# (run after `make repro`, `make bench` or `make ablation`; tests/test_readme.py fails while it is stale).
readme: venv
	$(RUN) python -m nodempc.report.readme

test: venv
	$(RUN) python -m pytest -q

lint: venv
	$(BIN)/ruff check src stages tests benchmarks examples

UI_PORT ?= 5000
ui: venv
	$(BIN)/python -m nodempc.tracking.ui --port $(UI_PORT) --store $(CURDIR)/mlflow.db
	MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false $(BIN)/mlflow ui --host 127.0.0.1 --port $(UI_PORT) --workers 1 \
		--backend-store-uri sqlite:///$(CURDIR)/mlflow.db --default-artifact-root $(CURDIR)/mlartifacts

# A shared MLflow tracking server: a database backend, artifacts proxied through the server (--serve-artifacts).
# Point the stages at it with MLFLOW_TRACKING_URI=http://127.0.0.1:$(SERVER_PORT); for PostgreSQL, e.g.
# make server SERVER_BACKEND=postgresql://mlflow:secret@127.0.0.1:5432/mlflow
SERVER_PORT ?= 5050
SERVER_BACKEND ?= sqlite:///$(CURDIR)/mlflow-server.db
SERVER_ARTIFACTS ?= $(CURDIR)/mlartifacts-server
server: venv
	MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false $(BIN)/mlflow server --host 127.0.0.1 --port $(SERVER_PORT) --workers 2 \
		--backend-store-uri $(SERVER_BACKEND) --serve-artifacts --artifacts-destination $(SERVER_ARTIFACTS)

# DVC's default remote (.dvc/config: `shared`, a directory beside the repo; `dvc remote modify --local shared url ...`
# points one clone elsewhere, S3 or SSH URLs included): data, models and the validate stamp, by content hash.
push: venv
	$(RUN) dvc push
pull: venv
	$(RUN) dvc pull

# Re-resolve the full pinned set from pyproject.toml's dependencies and the extras the tests need (run after changing a
# range there): torch's CPU build first, so that the resolver keeps it.
lock:
	rm -rf .venv-lock && $(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install --quiet $(TORCH_FROM_cpu) "$(TORCH_REQ_cpu)"
	.venv-lock/bin/python -m pip install --quiet ".[test,baselines,server]"
	.venv-lock/bin/python -m pip freeze --exclude-editable | grep -v '^nodempc[ =@]' > requirements.lock
	rm -rf .venv-lock

clean-venv:
	rm -rf $(VENV)

# The hidden-state study (presets/studies.yaml, entry observe): observation-history models trained once per observation kind,
# evaluated at every drop and noise level, into presets/results/observe.json (about an hour on 2 cores); the report shows it.
observe: venv
	$(RUN) python -m nodempc.studies.observe run --jobs 2
	$(RUN) dvc repro report

# The pixels study (presets/studies.yaml, entry pixels): frames of the split rendered by Acrobot-v1, an autoencoder, sequence
# models in its latent space and MPC from frames, into presets/results/pixels.json (about an hour on 2 cores); the report shows it.
pixels: venv
	$(RUN) dvc repro stages/pixels/dvc.yaml
	$(RUN) python -m nodempc.studies.pixels run --jobs 2
	$(RUN) python benchmarks/pixels_latency.py
	$(RUN) python benchmarks/pixels_horizon.py
	$(RUN) dvc repro report

# The cross-plant study (presets/studies.yaml, entry plants): Pendulum-v1, CartPole-v1 and MountainCar-v0 through the same
# models, trainer and planner (3 seeds each), into presets/results/plants.json; the report shows it beside Acrobot's row.
plants: venv
	$(RUN) python -m nodempc.studies.plants run --jobs 2
	$(RUN) dvc repro report
