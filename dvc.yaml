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
      - src/nodempc/config.py
      - params.yaml
    outs:
      - data/validated:
          persist: true

  collect:
    cmd: python3 stages/collect.py --out data/raw/transitions.parquet --metrics metrics/collect.json
    deps:
      - data/validated
      - stages/collect.py
      - src/nodempc/acrobot.py
      - src/nodempc/data.py
    params:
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
      - src/nodempc/data.py
      - data/raw/transitions.parquet
    params:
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
        - src/nodempc/acrobot.py
        - src/nodempc/data.py
        - src/nodempc/features.py
        - src/nodempc/fit.py
        - src/nodempc/seeding.py
        - src/nodempc/training.py
        - src/nodempc/models
        - data/split/train.parquet
        - data/split/test.parquet
      params:
        - seed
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

  horizon:
    cmd: python3 stages/horizon.py --models data/models --metrics metrics/horizon.json --figures metrics/figures/horizon
    deps:
      - stages/horizon.py
      - src/nodempc/acrobot.py
      - src/nodempc/data.py
      - src/nodempc/evaluation.py
      - src/nodempc/features.py
      - src/nodempc/models
      - src/nodempc/training.py
      - src/nodempc/planning
      - src/nodempc/control.py
      - src/nodempc/plotting.py
      - data/models
    params:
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
      - src/nodempc/acrobot.py
      - src/nodempc/continuous.py
      - src/nodempc/data.py
      - src/nodempc/evaluation.py
      - src/nodempc/features.py
      - src/nodempc/models
      - src/nodempc/training.py
      - src/nodempc/planning
      - src/nodempc/control.py
      - src/nodempc/plotting.py
      - data/models
    params:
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
      - src/nodempc/acrobot.py
      - src/nodempc/features.py
      - src/nodempc/models
      - src/nodempc/training.py
      - src/nodempc/planning
      - src/nodempc/control.py
      - src/nodempc/stats.py
      - src/nodempc/plotting.py
      - data/models
    params:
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
      - src/nodempc/acrobot.py
      - src/nodempc/features.py
      - src/nodempc/models
      - src/nodempc/training.py
      - src/nodempc/planning
      - src/nodempc/control.py
      - src/nodempc/stats.py
      - src/nodempc/plotting.py
      - data/models
    params:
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
      - src/nodempc/tasks.py
      - src/nodempc/acrobot.py
      - src/nodempc/features.py
      - src/nodempc/models
      - src/nodempc/training.py
      - src/nodempc/planning
      - src/nodempc/control.py
      - src/nodempc/stats.py
      - src/nodempc/plotting.py
      - src/nodempc/data.py
      - data/models
      - data/split/train.parquet
    params:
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
    deps:
      - stages/report.py
      - presets/results
      - metrics/mbrl.json
      - benchmarks/dqn.json
      - presets/ablation.yaml
      - src/nodempc/report.py
      - src/nodempc/report_continuous.py
      - src/nodempc/report_data.py
      - src/nodempc/report_tasks.py
      - src/nodempc/results.py
      - src/nodempc/planning
      - src/nodempc/plotting.py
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
      - models
      - report
      - collect
      - split
      - train.common
      - horizon
      - mpc
      - tasks
    outs:
      - report/README.md:
          cache: false
      - report/figures/learning_curves.png:
          cache: false
      - report/figures/mbrl.png:
          cache: false
