# nodempc pipeline parameters. Stage validate checks this whole file before any other stage (src/nodempc/config.py):
# an unknown key, a wrong type or an out-of-range value stops the run with one line naming it, outputs untouched.
# Written in the form `dvc exp run -S` writes back (block lists, empty = null), so setting one key changes one line.
# A list's comment sits on the lines above its key, never after its colon, and never between two lists: DVC rewrites this
# file through ruamel, which joins the next key onto the line of a commented list key set to [] and drops a comment that
# ends a list (docs/pipeline.md; tests/test_params_layout.py runs every key and preset through DVC's own override).
seed: 0                      # shared seed: data, split, model init and batches (train uses seed, seed+1, ...)
plant: acrobot               # acrobot (Acrobot-v1) | pendulum (Pendulum-v1) | cartpole (CartPole-v1) | mountain_car (MountainCar-v0).
                             # Another plant runs collect, split, train, horizon and mpc on its settings (plants.<plant>) and its
                             # own goal (mpc.cost.kind: goal); the Acrobot-only stages (value, horizon_dt, rates, tasks) are off.
                             # `python -m nodempc.studies.presets run pendulum` sets it all (presets/studies.yaml; docs/plants.md)
# transition models to train (stages train@<model>), evaluate and control with
models:
- gru
- mlp
- node
collect:
  samples: 50000             # transitions, as the report
  episode_length: 1          # [steps] per random-action trajectory
  start: box                 # reset | energy_bounded | box | mixture
  mixture: {reset: 0.5, energy_bounded: 0.5}   # fractions of episodes per start distribution (sum to 1)
  max_energy: 20.0           # [J] energy_bounded starts lie below this; upright rest is 19.6 J
  timing: fixed              # fixed: every step Acrobot-v1's 0.2 s | irregular: each transition its own step (column dt)
  # [s] irregular steps are uniform over [low, high]
  dt_range:
  - 0.05
  - 0.4
split:
  test_fraction: 0.5         # of the episodes, held out

train:
  common:                    # shared by all models: same data, same step budget
    seeds: 1                 # models per architecture (seed, seed+1, ...): the replicates of every architecture claim
    device: auto             # auto | cpu | cuda
    workers: 2               # seeds trained side by side in processes (CPU); results do not depend on it
    iterations: 10000
    batch_size: 64           # transitions per step (a GRU window of L steps counts L)
    optimizer: rmsprop       # adam | adamw | rmsprop | sgd
    lr: 0.001
    lr_schedule: constant    # constant | cosine
    weight_decay: 0.0
    grad_clip: 0             # max gradient norm; 0 = off
    val_fraction: 0.1        # of training episodes, picks the best checkpoint
    eval_every: 500
    log_every: 10
    rollout_steps: 1         # K > 1: multi-step (free-running) loss over K steps
    features: raw            # trig (cos/sin, velocities) | raw
    target: next             # delta (wrapped state change) | next
    action_input: index      # onehot | index
    wrap_outputs: false      # wrap angles and clip velocities after each prediction
  mlp:
    # 3x192: within 1.4x of 3x256 in one-step error at half its planning cost
    hidden:
    - 10
    - 6
    activation: relu
    optimizer:               # per-model overrides of train.common's optimizer and lr (empty = null: shared)
    lr:
  node:
    hidden:
    - 10
    - 20
    activation: elu
    method: dopri5           # classic RK4, the plant's own scheme; or a torchdiffeq solver: rk4 (its 3/8 rule), euler, dopri5, ...
    step_size:               # [s] fixed-step solvers; empty (null) = one step of dt
    rtol: 1.0e-7             # adaptive solvers only
    atol: 1.0e-9
    mechanical_prior: false  # d(angle)/dt = velocity; learn only the accelerations
    action: state            # zoh (action held over the step) | state (the report's 5th ODE state)
    wrap_end: false          # target next: wrap the ODE's end angles before comparing (false: the report's code)
    optimizer:
    lr:
  gru:
    hidden_size: 30
    head: []
    activation: silu
    window: 1                # [steps] training windows of 8 transitions from a zero hidden state. Before each plan
                             # (MPC) and each open-loop prediction (horizon) the GRU reads the 7 = window - 1
                             # observed (state, action) pairs before the current state, then predicts from it
    optimizer: sgd
    lr:
  latent_ode:                # partial observation only (observe): ODE-RNN encoder, dz/dt = f(z, a), decoder (docs/hidden-state.md)
    latent: 32
    hidden: 64               # the encoder's hidden state
    # both vector fields' hidden layers
    field:
    - 128
    - 128
    decoder:
    - 128
    activation: silu
    substeps: 1              # RK4 sub-steps per 0.2 s step
    optimizer:
    lr:
  mlp_stack:                 # partial observation only: the MLP on the last observe.context.mlp_stack observations and actions
    hidden:
    - 256
    - 256
    activation: silu
    optimizer:
    lr:

value:                       # stage value: the learned steps-to-go V for cost `value` (src/nodempc/models/value.py)
  successors: data           # data: fitted Q iteration on the training split's own transitions: no model, no physics;
                             # one V serves every controller (the oracle's and each learned model's)
  iterations: 30000
  batch_size: 512
  lr: 1.0e-3
  target_every: 250          # [iterations] per copy into the target network: 120 backups of the undiscounted steps-to-go
  hidden:
  - 128
  - 128
  cap: 500                   # [steps] targets never exceed this (Acrobot-v1's cap)
  eval_every: 1000           # [iterations] held-out TD error on the test split
  log_every: 50

horizon:
  steps: 100                 # [steps] open-loop prediction length
  threshold: 0.5             # [rad] angle error that ends the valid horizon
  starts: 100                # starts per random-start set (reset, energy_bounded)
  sets:
  - reset
  - energy_bounded
  - swing_up
  swing_up_episodes: 8       # true-dynamics MPC swing-ups from reset; starts at steps 0, 5, 10, 15 of each
  report_steps:
  - 1
  - 10
  - 25
  - 50
  - 100
  left_box: report           # a rollout leaving the state box stops the stage (error) or is only measured (report)
  # [s] stage horizon_dt: each model that can answer at a step predicts over horizon.seconds
  dts: []
  seconds: 20.0              # [s] its span (a whole number of steps of every dt)

mpc:
  # oracle_report: true dynamics, the report's planner
  controllers:
  - oracle
  - gru
  - mlp
  - node
  - oracle_report
  - random
  episodes: 3
  seed: 1000                 # episode i resets Acrobot-v1 with seed + i (every controller and model seed: paired)
  tuning_seed: 5000          # planner settings are tuned on episodes tuning_seed + i (benchmarks/latency.py), never these
  tuning_episodes: 20
  max_steps: 100             # Acrobot-v1's own limit
  start: box                 # reset (Gymnasium's) | box (uniform over the state box, as the report)
  device: cpu
  threads: 2                 # torch threads while planning (episodes are planned together: 20 x samples rows)
  planner:
    method: random_shooting  # cem | icem | random_shooting
    horizon: 50              # [steps]
    samples: 4               # sequences per iteration: the rule of benchmarks/planner_grid.py on the tuning episodes
    iterations: 5
    elite_fraction: 0.1
    smoothing: 0.5           # weight of the elite frequencies in the update
    prob_floor: 0.02
    warm_start: false        # shift the previous distribution
    keep_best: false         # previous best plan, shifted, among the candidates
    stale_best: true         # the report's bug: the best cost never reset between steps
    population_decay: 1.0    # icem: samples / decay^i sequences at iteration i
    keep_elites: 0.0         # icem: fraction of the elites kept into the next iteration and, shifted, the next step
    stick: 0.0               # icem: probability that a sampled action repeats the previous step's (action runs)
  cost:
    kind: report             # height | energy | hybrid | tip_energy | time | report | value (hybrid's energy uses the true masses;
                             # value: steps to the line plus stage value's V at the horizon's end, knows only the reward)
    height_weight: 1.0
    energy_weight: 1.0
  # learned controllers and the oracle also plan with these (keys <name>@<cost> in mpc.json):
  # tip_energy needs no masses or inertias, only link lengths and velocities
  extra_costs: []
  gif: true
  # [s] stage rates: plan and act at each step on Acrobot-v1 with its dt set; the planning
  # horizon (planner.horizon x 0.2 s) and the cap (max_steps x 0.2 s) stay in seconds
  # ([]: stage rates runs nothing and writes {}, as the data-size study sets it)
  rates: []
tasks:                       # stage tasks: the trained models (every seed, no retraining) on other goals (src/nodempc/planning/tasks/)
  # swing_up | tip_height | reach | stay_up | low_effort | rest
  suite: []
  model_seeds:               # the first n model seeds of each architecture (empty = every trained seed, as stage mpc)
  episodes: 20
  gif: true                  # a GIF per task of the NODE
  # on Acrobot-v1's episodes mpc.seed + i, paired; tuned on mpc.tuning_seed + i
  controllers:
  - oracle
  - gru
  - mlp
  - node
  - random
  swing_up:                  # the mpc stage's task: mpc.cost, mpc.planner, mpc.start, mpc.max_steps
    horizon:                 # [steps] every task's planning horizon (empty = mpc.planner.horizon)
    max_steps:               # [steps] episode cap (empty = mpc.max_steps)
  tip_height:                # the tip above height; the line does not end the episode
    horizon:
    max_steps: 500
    height: 1.5              # [m] reachable and not met at the start: above -1.9 and below 2
    height_weight: 1.0       # cost per step until the height: 1 + w_h (h - tip) / (h + 2) + w_e |E - E_upright| / 39.2 J
    energy_weight: 1.0
  reach:                     # both joint angles within tolerance of target (each wrapped); ends there
    horizon: 25              # tuning episodes: 15 reaches 95% in 117 steps, 25 all in 66 (benchmarks/task_tuning.md)
    max_steps: 500
    # [rad] th1, th2: link 1 horizontal, link 2 straight on (tip at pivot height)
    target:
    - 1.5708
    - 0.0
    tolerance: 0.2           # [rad]
    distance_weight: 1.0     # cost per step until there: 1 + w_d distance / pi + w_e |E - E_target at rest| / 39.2 J
    energy_weight: 1.0
  stay_up:                   # a fixed episode of max_steps, no termination: the fraction of steps with the tip above the line
    horizon:
    max_steps: 200
    success_fraction: 0.4    # an episode succeeds when its fraction up reaches this
    height_weight: 1.0       # cost per step: [tip below the line] + w_h height gap + w_e energy gap (as hybrid)
    energy_weight: 1.0
  low_effort:                # the swing-up (mpc.cost) plus effort_weight x |torque| per step
    horizon:
    max_steps: 500
    effort_weight: 0.05      # tuning episodes: 0.05 swings up all, 0.07 85%, 0.1 10% (benchmarks/task_tuning.md)
  rest:                      # from energetic starts, the energy within tolerance of hanging still (-19.6 J); no termination
    horizon:
    max_steps: 500
    tolerance: 2.0           # [J]
    # [J] starts uniform over the state box with energy in [low, high]
    start_energy:
    - 0.0
    - 15.0
stats:                       # how controllers and architectures are compared (docs/statistics.md, src/nodempc/stats.py)
  alpha: 0.05                # family-wise error of the verdicts: Holm over one metrics file's comparisons under one cost
  equivalence_margin: 0.02   # "equivalent" only by two one-sided tests within +/- this fraction of the reference's mean
  bootstrap: 2000            # resamples of the hierarchical bootstrap (model seeds, then episodes within each)
observe:                     # what the models and controllers are shown of the plant (src/nodempc/observation/, docs/hidden-state.md)
  kind: state                # state: the full state, the pipeline as always | angles: cos/sin of both angles, no velocities
  # [rad, rad, rad/s, rad/s] Gaussian sensor noise, one std per state channel
  noise:
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  drop: 0.0                  # probability that a step after the reset goes unobserved (irregular gaps)
  seed: 7                    # base seed of the draws: the same noise and gaps for every controller and model seed (paired)
                             # Anything but the exact full state is partial observation: models gru, latent_ode, mlp_stack
                             # (observation histories), controllers estimator (the true dynamics with a least-squares state
                             # estimate), random and those models, mpc.cost.kind shaping, and stages value, horizon_dt, rates
                             # and tasks off (presets/studies.yaml, entry hidden, sets them all)
  context:                   # [steps] the history each model filters before a prediction or a plan
    gru: 16
    latent_ode: 16
    mlp_stack: 4
    estimator: 8
  horizon: 15                # [steps] predicted after each training history (the planner's horizon)
  batch_size: 32             # training windows per step
  speed_scale: 40.0          # [m/s^2] the shaping cost's weight of tip speed against height
report:
  title: 'nodempc: learned-dynamics MPC on Acrobot-v1'
plants:                      # another plant's settings: overrides of nodempc.plants.settings.DEFAULTS[<plant>], key by key
  acrobot: {}                # (keys: episodes, episode_length, reset_fraction, cover, iterations, planner, predict_steps,
  pendulum: {}               # test_fraction, val_fraction, batch_size, lr, window, predict_every, threshold, arch).
  cartpole: {}               # Acrobot's settings are the sections above. Of the rest, another plant's stages read only
  mountain_car: {}           # seed, models, train.common.seeds and workers, mpc.controllers, episodes, seed, threads and stats
