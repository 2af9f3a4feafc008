# nodempc pipeline. Each stage: a thin script in stages/ over the library in src/nodempc/.
# A stage lists the params it reads, so changing one reruns that stage and what depends on it only.
stages:
  # The root of the graph: DVC deletes a stage's outputs before running it, so params.yaml is checked here
  # first; its output is persistent and constant, so a valid change reruns only the stages it affects.
  validate:
    cmd: python3 stages/validate.py --out data/validated
    deps:
      - stages/validate.py
      - stages/_env.py
      - src/nodempc/__init__.py
      - src/nodempc/cli.py
      - src/nodempc/config.py
      - src/nodempc/io.py
      - src/nodempc/data
      - src/nodempc/models/__init__.py
      - src/nodempc/models/base.py
      - src/nodempc/models/gru.py
      - src/nodempc/models/mlp.py
      - src/nodempc/models/node.py
      - src/nodempc/models/training.py
      - src/nodempc/observation
      - src/nodempc/plants
      - src/nodempc/tracking/__init__.py
      - src/nodempc/tracking/runs.py
      - src/nodempc/tracking/timings.py
      - params.yaml
    outs:
      - data/validated:
          persist: true

  collect:
    cmd: python3 stages/collect.py --out data/raw/transitions.parquet --metrics metrics/collect.json
    deps:
      - stages/collect.py
      - stages/_env.py
      - src/nodempc/__init__.py
      - src/nodempc/cli.py
      - src/nodempc/config.py
      - src/nodempc/io.py
      - src/nodempc/data
      - src/nodempc/models/__init__.py
      - src/nodempc/models/base.py
      - src/nodempc/models/gru.py
      - src/nodempc/models/mlp.py
      - src/nodempc/models/node.py
      - src/nodempc/models/training.py
      - src/nodempc/observation
      - src/nodempc/plants
      - src/nodempc/tracking/__init__.py
      - src/nodempc/tracking/runs.py
      - src/nodempc/tracking/timings.py
      - data/validated
    params:
      - plant
      - plants.${plant}
      - observe.kind
      - observe.noise
      - observe.drop
      - observe.seed
      - seed
      - collect
    outs:
      - data/raw/transitions.parquet
    metrics:
      - metrics/collect.json:
          cache: false

  split:
    cmd: python3 stages/split.py --input data/raw/transitions.parquet --train data/split/train.parquet
      --test data/split/test.parquet --metrics metrics/split.json
    deps:
      - stages/split.py
      - stages/_env.py
      - src/nodempc/__init__.py
      - src/nodempc/cli.py
      - src/nodempc/config.py
      - src/nodempc/io.py
      - src/nodempc/data
      - src/nodempc/models/__init__.py
      - src/nodempc/models/base.py
      - src/nodempc/models/gru.py
      - src/nodempc/models/mlp.py
      - src/nodempc/models/node.py
      - src/nodempc/models/training.py
      - src/nodempc/observation
      - src/nodempc/plants
      - src/nodempc/tracking/__init__.py
      - src/nodempc/tracking/runs.py
      - src/nodempc/tracking/timings.py
      - data/raw/transitions.parquet
    params:
      - plant
      - plants.${plant}
      - seed
      - split
    outs:
      - data/split/train.parquet
      - data/split/test.parquet
    metrics:
      - metrics/split.json:
          cache: false

  train:
    foreach: ${models}
    do:
      cmd: python3 stages/train.py --model ${item} --out data/models/${item}
        --metrics metrics/train/${item}.json --curve metrics/train/${item}_loss.csv
      deps:
        - stages/train.py
        - stages/_env.py
        - src/nodempc/__init__.py
        - src/nodempc/cli.py
        - src/nodempc/config.py
        - src/nodempc/io.py
        - src/nodempc/parallel.py
        - src/nodempc/kernels.py
        - src/nodempc/models/belief.py
        - src/nodempc/models/belief_fit.py
        - src/nodempc/models/belief_training.py
        - src/nodempc/models/estimator.py
        - src/nodempc/models/latent_ode.py
        - src/nodempc/observation
        - src/nodempc/seeding.py
        - src/nodempc/data
        - src/nodempc/models/__init__.py
        - src/nodempc/models/base.py
        - src/nodempc/models/fit.py
        - src/nodempc/models/gru.py
        - src/nodempc/models/mlp.py
        - src/nodempc/models/node.py
        - src/nodempc/models/training.py
        - src/nodempc/plants
        - src/nodempc/tracking/__init__.py
        - src/nodempc/tracking/registry.py
        - src/nodempc/tracking/runs.py
        - src/nodempc/tracking/timings.py
        - data/split/train.parquet
        - data/split/test.parquet
      params:
        - plant
        - plants.${plant}
        - seed
        - observe.kind
        - observe.noise
        - observe.drop
        - observe.seed
        - observe.context
        - observe.horizon
        - observe.batch_size
        - train.common
        - train.${item}
      outs:
        - data/models/${item}
      metrics:
        - metrics/train/${item}.json:
            cache: false
      plots:
        - metrics/train/${item}_loss.csv:
            cache: false
            x: iteration
            y: loss
            title: ${item} training loss (standardised MSE)
        - metrics/train/${item}_val.csv:
            cache: false
            x: iteration
            y: val_loss
            title: ${item} validation loss

  value:
    cmd: python3 stages/value.py --train data/split/train.parquet --test data/split/test.parquet --out data/value
      --metrics metrics/value.json --curve metrics/value_loss.csv
    deps:
      - stages/value.py
      - stages/_env.py
      - src/nodempc/__init__.py
      - src/nodempc/cli.py
      - src/nodempc/config.py
      - src/nodempc/io.py
      - src/nodempc/kernels.py
      - src/nodempc/data
      - src/nodempc/models/__init__.py
      - src/nodempc/models/base.py
      - src/nodempc/models/gru.py
      - src/nodempc/models/mlp.py
      - src/nodempc/models/node.py
      - src/nodempc/models/training.py
      - src/nodempc/models/value.py
      - src/nodempc/observation
      - src/nodempc/plants
      - src/nodempc/tracking/__init__.py
      - src/nodempc/tracking/runs.py
      - src/nodempc/tracking/timings.py
      - data/split/train.parquet
      - data/split/test.parquet
    params:
      - plant
      - observe.kind
      - observe.noise
      - observe.drop
      - seed
      - value
    outs:
      - data/value
    metrics:
      - metrics/value.json:
          cache: false
    plots:
      - metrics/value_loss.csv:
          cache: false
          x: iteration
          y: td_loss
          title: learned value, fitted Q iteration (TD loss, Huber on steps / 100)
      - metrics/value_heldout.csv:
          cache: false
          x: iteration
          y: heldout_td_error_steps
          title: learned value, held-out TD error (RMS, steps)

  horizon:
    cmd: python3 stages/horizon.py --models data/models --metrics metrics/horizon.json --figures metrics/figures/horizon
    deps:
      - stages/horizon.py
      - stages/_env.py
      - src/nodempc/__init__.py
      - src/nodempc/cli.py
      - src/nodempc/config.py
      - src/nodempc/evaluation/belief_horizon.py
      - src/nodempc/io.py
      - src/nodempc/parallel.py
      - src/nodempc/kernels.py
      - src/nodempc/models/belief.py
      - src/nodempc/models/belief_fit.py
      - src/nodempc/models/belief_training.py
      - src/nodempc/models/estimator.py
      - src/nodempc/models/latent_ode.py
      - src/nodempc/observation
      - src/nodempc/seeding.py
      - src/nodempc/stats.py
      - src/nodempc/data
      - src/nodempc/evaluation/__init__.py
      - src/nodempc/evaluation/horizon.py
      - src/nodempc/evaluation/plant_horizon.py
      - src/nodempc/models/__init__.py
      - src/nodempc/models/base.py
      - src/nodempc/models/gru.py
      - src/nodempc/models/mlp.py
      - src/nodempc/models/node.py
      - src/nodempc/models/training.py
      - src/nodempc/planning/__init__.py
      - src/nodempc/planning/costs.py
      - src/nodempc/planning/episodes.py
      - src/nodempc/planning/fused.py
      - src/nodempc/planning/mpc.py
      - src/nodempc/planning/optimizers.py
      - src/nodempc/planning/plant_control.py
      - src/nodempc/planning/plant_goals.py
      - src/nodempc/plants
      - src/nodempc/report/__init__.py
      - src/nodempc/report/plotting.py
      - src/nodempc/tracking/__init__.py
      - src/nodempc/tracking/runs.py
      - src/nodempc/tracking/timings.py
      - data/models
    params:
      - plant
      - plants.${plant}
      - observe.kind
      - observe.noise
      - observe.drop
      - observe.seed
      - observe.context
      - stats
      - seed
      - models
      - collect.max_energy
      - horizon.steps
      - horizon.threshold
      - horizon.starts
      - horizon.sets
      - horizon.swing_up_episodes
      - horizon.report_steps
      - horizon.left_box
      - mpc.planner
      - mpc.cost
    metrics:
      - metrics/horizon.json:
          cache: false
    outs:
      - metrics/figures/horizon:
          cache: false

  horizon_dt:
    cmd: python3 stages/horizon_dt.py --models data/models --metrics metrics/horizon_dt.json --figures metrics/figures/horizon_dt
    deps:
      - stages/horizon_dt.py
      - stages/_env.py
      - src/nodempc/__init__.py
      - src/nodempc/cli.py
      - src/nodempc/config.py
      - src/nodempc/io.py
      - src/nodempc/observation
      - src/nodempc/stats.py
      - src/nodempc/data
      - src/nodempc/evaluation/__init__.py
      - src/nodempc/evaluation/continuous.py
      - src/nodempc/evaluation/horizon.py
      - src/nodempc/models/__init__.py
      - src/nodempc/models/base.py
      - src/nodempc/models/gru.py
      - src/nodempc/models/mlp.py
      - src/nodempc/models/node.py
      - src/nodempc/models/training.py
      - src/nodempc/planning/__init__.py
      - src/nodempc/planning/costs.py
      - src/nodempc/planning/episodes.py
      - src/nodempc/planning/fused.py
      - src/nodempc/planning/mpc.py
      - src/nodempc/planning/optimizers.py
      - src/nodempc/plants
      - src/nodempc/report/__init__.py
      - src/nodempc/report/plotting.py
      - src/nodempc/tracking/__init__.py
      - src/nodempc/tracking/runs.py
      - src/nodempc/tracking/timings.py
      - data/models
    params:
      - stats
      - seed
      - models
      - collect.max_energy
      - horizon.dts
      - horizon.seconds
      - horizon.threshold
      - horizon.starts
      - horizon.sets
      - horizon.swing_up_episodes
      - horizon.left_box
      - mpc.planner
      - mpc.cost
    metrics:
      - metrics/horizon_dt.json:
          cache: false
    outs:
      - metrics/figures/horizon_dt:
          cache: false

  mpc:
    cmd: python3 stages/mpc.py --models data/models --metrics metrics/mpc.json --figures metrics/figures/mpc
    deps:
      - stages/mpc.py
      - stages/_env.py
      - src/nodempc/__init__.py
      - src/nodempc/cli.py
      - src/nodempc/config.py
      - src/nodempc/io.py
      - src/nodempc/parallel.py
      - src/nodempc/kernels.py
      - src/nodempc/models/belief.py
      - src/nodempc/models/belief_fit.py
      - src/nodempc/models/belief_training.py
      - src/nodempc/models/estimator.py
      - src/nodempc/models/latent_ode.py
      - src/nodempc/observation
      - src/nodempc/planning/belief_mpc.py
      - src/nodempc/seeding.py
      - src/nodempc/stats.py
      - src/nodempc/data
      - src/nodempc/models/__init__.py
      - src/nodempc/models/base.py
      - src/nodempc/models/gru.py
      - src/nodempc/models/mlp.py
      - src/nodempc/models/node.py
      - src/nodempc/models/training.py
      - src/nodempc/models/value.py
      - src/nodempc/planning/__init__.py
      - src/nodempc/planning/costs.py
      - src/nodempc/planning/episodes.py
      - src/nodempc/planning/fused.py
      - src/nodempc/planning/knowledge.py
      - src/nodempc/planning/mpc.py
      - src/nodempc/planning/optimizers.py
      - src/nodempc/planning/plant_control.py
      - src/nodempc/planning/plant_goals.py
      - src/nodempc/plants
      - src/nodempc/report/__init__.py
      - src/nodempc/report/plotting.py
      - src/nodempc/tracking/__init__.py
      - src/nodempc/tracking/runs.py
      - src/nodempc/tracking/timings.py
      - data/models
      - data/value
    params:
      - plant
      - plants.${plant}
      - observe.kind
      - observe.noise
      - observe.drop
      - observe.seed
      - observe.context
      - observe.speed_scale
      - stats
      - seed
      - models
      - mpc.controllers
      - mpc.episodes
      - mpc.seed
      - mpc.max_steps
      - mpc.start
      - mpc.device
      - mpc.threads
      - mpc.planner
      - mpc.cost
      - mpc.extra_costs
      - mpc.gif
    metrics:
      - metrics/mpc.json:
          cache: false
    outs:
      - metrics/figures/mpc:
          cache: false

  rates:
    cmd: python3 stages/rates.py --models data/models --metrics metrics/rates.json --figures metrics/figures/rates
    deps:
      - stages/rates.py
      - stages/_env.py
      - src/nodempc/__init__.py
      - src/nodempc/cli.py
      - src/nodempc/config.py
      - src/nodempc/io.py
      - src/nodempc/observation
      - src/nodempc/seeding.py
      - src/nodempc/stats.py
      - src/nodempc/data
      - src/nodempc/models/__init__.py
      - src/nodempc/models/base.py
      - src/nodempc/models/gru.py
      - src/nodempc/models/mlp.py
      - src/nodempc/models/node.py
      - src/nodempc/models/training.py
      - src/nodempc/planning/__init__.py
      - src/nodempc/planning/costs.py
      - src/nodempc/planning/episodes.py
      - src/nodempc/planning/fused.py
      - src/nodempc/planning/mpc.py
      - src/nodempc/planning/optimizers.py
      - src/nodempc/planning/rates.py
      - src/nodempc/plants
      - src/nodempc/report/__init__.py
      - src/nodempc/report/plotting.py
      - src/nodempc/tracking/__init__.py
      - src/nodempc/tracking/runs.py
      - src/nodempc/tracking/timings.py
      - data/models
    params:
      - stats
      - seed
      - models
      - mpc.controllers
      - mpc.episodes
      - mpc.seed
      - mpc.max_steps
      - mpc.start
      - mpc.device
      - mpc.threads
      - mpc.planner
      - mpc.cost
      - mpc.rates
    metrics:
      - metrics/rates.json:
          cache: false
    outs:
      - metrics/figures/rates:
          cache: false

  tasks:
    cmd: python3 stages/tasks.py --models data/models --train data/split/train.parquet --metrics metrics/tasks.json
      --figures metrics/figures/tasks
    deps:
      - stages/tasks.py
      - stages/_env.py
      - src/nodempc/__init__.py
      - src/nodempc/cli.py
      - src/nodempc/config.py
      - src/nodempc/io.py
      - src/nodempc/observation
      - src/nodempc/seeding.py
      - src/nodempc/stats.py
      - src/nodempc/data
      - src/nodempc/models/__init__.py
      - src/nodempc/models/base.py
      - src/nodempc/models/gru.py
      - src/nodempc/models/mlp.py
      - src/nodempc/models/node.py
      - src/nodempc/models/training.py
      - src/nodempc/planning/__init__.py
      - src/nodempc/planning/costs.py
      - src/nodempc/planning/episodes.py
      - src/nodempc/planning/fused.py
      - src/nodempc/planning/mpc.py
      - src/nodempc/planning/optimizers.py
      - src/nodempc/planning/tasks
      - src/nodempc/plants
      - src/nodempc/report/__init__.py
      - src/nodempc/report/plotting.py
      - src/nodempc/tracking/__init__.py
      - src/nodempc/tracking/runs.py
      - src/nodempc/tracking/timings.py
      - data/models
      - data/split/train.parquet
    params:
      - stats
      - seed
      - models
      - train.common.seeds
      - mpc.seed
      - mpc.max_steps
      - mpc.start
      - mpc.device
      - mpc.threads
      - mpc.planner
      - mpc.cost
      - tasks
    metrics:
      - metrics/tasks.json:
          cache: false
    outs:
      - metrics/figures/tasks:
          cache: false

  report:
    cmd: python3 stages/report.py --metrics metrics --out report/README.md --presets presets/results
      --presets-spec presets/ablation.yaml --mbrl metrics/mbrl.json --dqn benchmarks/dqn.json
      --pixels-latency benchmarks/pixels_latency.json --pixels-horizon benchmarks/pixels_horizon.json
    deps:
      - stages/report.py
      - stages/_env.py
      - src/nodempc/__init__.py
      - src/nodempc/cli.py
      - src/nodempc/config.py
      - src/nodempc/io.py
      - src/nodempc/parallel.py
      - src/nodempc/kernels.py
      - src/nodempc/provenance.py
      - src/nodempc/seeding.py
      - src/nodempc/stats.py
      - src/nodempc/data
      - src/nodempc/evaluation
      - src/nodempc/models
      - src/nodempc/observation
      - src/nodempc/planning
      - src/nodempc/plants
      - src/nodempc/report/__init__.py
      - src/nodempc/report/build.py
      - src/nodempc/report/continuous.py
      - src/nodempc/report/datasize.py
      - src/nodempc/report/loop.py
      - src/nodempc/report/plotting.py
      - src/nodempc/report/results.py
      - src/nodempc/report/tables.py
      - src/nodempc/report/hidden.py
      - src/nodempc/report/observe.py
      - src/nodempc/studies/observe.py
      - src/nodempc/report/from_pixels.py
      - src/nodempc/report/pixels.py
      - src/nodempc/pixels
      - src/nodempc/studies/pixels.py
      - src/nodempc/studies/pixels_pyfunc.py
      - src/nodempc/studies/pixels_cache.py
      - src/nodempc/report/from_plants.py
      - src/nodempc/studies/plants.py
      - src/nodempc/report/tasks.py
      - src/nodempc/studies/__init__.py
      - src/nodempc/studies/mbrl.py
      - src/nodempc/tracking/__init__.py
      - src/nodempc/tracking/pyfuncs.py
      - src/nodempc/tracking/registry.py
      - src/nodempc/tracking/runs.py
      - src/nodempc/tracking/timings.py
      - benchmarks/dqn.py
      - benchmarks/pixels_latency.py
      - benchmarks/pixels_horizon.py
      - stages/collect.py
      - stages/horizon.py
      - stages/horizon_dt.py
      - stages/mpc.py
      - stages/rates.py
      - stages/split.py
      - stages/tasks.py
      - stages/train.py
      - stages/validate.py
      - stages/value.py
      - presets/results
      - metrics/mbrl.json
      - benchmarks/dqn.json
      - benchmarks/pixels_latency.json
      - benchmarks/pixels_horizon.json
      - presets/ablation.yaml
      - metrics/train
      - metrics/horizon.json
      - metrics/horizon_dt.json
      - metrics/mpc.json
      - metrics/rates.json
      - metrics/tasks.json
      - metrics/figures/horizon
      - metrics/figures/horizon_dt
      - metrics/figures/mpc
      - metrics/figures/rates
      - metrics/figures/tasks
    params:
      - plant
      - plants.${plant}
      - stats
      - models
      - report
      - collect
      - split
      - train.common
      - horizon
      - mpc
      - tasks
      - observe
    outs:
      - report/README.md:
          cache: false
      - report/figures/learning_curves.png:
          cache: false
      - report/figures/mbrl.png:
          cache: false
