# nodempc pipeline parameters. Every stage validates this whole file first (see src/nodempc/config.py):
# an unknown key, a wrong type or an out-of-range value stops the run with one line naming it.
seed: 0                      # shared seed: data, split, model init and batches (train uses seed, seed+1, ...)
models:                      # transition models to train (stages train@<model>), evaluate and control with

- gru
- mlp
- node
collect:
  samples: 50000             # transitions, as the report
  episode_length: 100        # [steps] per random-action trajectory
  start: mixture             # reset | energy_bounded | box | mixture
  mixture: {reset: 0.5, energy_bounded: 0.5}   # fractions of episodes per start distribution (sum to 1)
  max_energy: 20.0           # [J] energy_bounded starts lie below this; upright rest is 19.6 J

split:
  test_fraction: 0.2         # of the episodes, held out

train:
  common:                    # shared by all models: same data, same step budget
    seeds: 1                 # models per architecture (seed, seed+1, ...); horizon metrics give mean and sd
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
    hidden:                    # 3x192: within 1.4x of 3x256 in one-step error at half its planning cost
    - 10
    - 6
    activation: relu
    optimizer:               # per-model overrides of train.common's optimizer and lr (null: shared)
    lr:
  node:
    hidden:
    - 10
    - 20
    activation: elu
    method: rk4              # classic RK4, the plant's own scheme; or a torchdiffeq solver: rk4 (its 3/8 rule), euler, dopri5, ...
    step_size:               # [s] fixed-step solvers; null = one step of dt
    rtol: 1.0e-7             # adaptive solvers only
    atol: 1.0e-9
    mechanical_prior: true   # d(angle)/dt = velocity; learn only the accelerations
    action: zoh              # zoh (action held over the step) | state (the report's 5th ODE state)
    wrap_end: true           # target next: wrap the ODE's end angles before comparing (false: the report's code)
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

mpc:
  controllers:                                                   # oracle_report: true dynamics, the report's planner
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
    method: random_shooting  # cem | random_shooting
    horizon: 50              # [steps]
    samples: 4               # sequences per iteration (chosen on the tuning episodes: benchmarks/results.md)
    iterations: 5
    elite_fraction: 0.1
    smoothing: 0.5           # weight of the elite frequencies in the update
    prob_floor: 0.02
    warm_start: false        # shift the previous distribution
    keep_best: false         # previous best plan, shifted, among the candidates
    stale_best: true         # the report's bug: the best cost never reset between steps
  cost:
    kind: report             # height | energy | hybrid | tip_energy | time | report (hybrid's energy uses the true masses)
    height_weight: 1.0
    energy_weight: 1.0
  extra_costs: []            # learned controllers and the oracle also plan with these (keys <name>@<cost> in mpc.json):
                             # tip_energy needs no masses or inertias, only link lengths and velocities
  gif: true

report:
  title: 'nodempc: learned-dynamics MPC on Acrobot-v1'
