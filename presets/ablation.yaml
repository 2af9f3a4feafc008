# The report's own setup and the steps from it to the default params.yaml, one change at a time.
# Each step's overrides add to those of the steps before it; the last step equals the defaults.
# Run: `make as-reported` (step 0 only) or `make ablation` (every step, as queued DVC experiments).
# The NODE's solver changes (zero-order-hold, rk4) before the data and the features and targets do: on
# the trajectory data with the wrap-aware target, the report's action-as-state NODE under dopri5 at its
# default tolerances slowed from ~50 iterations per second to 22-26 s per iteration after ~1,650 of 10k
# (validation loss 2.9e2: a stiff learned field; about 60 hours in all; measured on 2026-12-14, then
# stopped); with the trig inputs and the delta target it took 20-28 s per iteration from the start.
# The cost comes before the planner fixes: under the report's cost episodes rarely end, and CEM over
# 50 steps for 500 steps x 20 episodes x 5 controllers would take about an hour on 2 cores.
as-reported:
  doc: "The report's code: uniform full-box one-step samples, raw inputs and targets, tiny nets, the report's planner"
  set:
    collect.samples: 50000
    collect.episode_length: 1
    collect.start: box
    split.test_fraction: 0.5
    train.common.seeds: 1
    train.common.features: raw
    train.common.target: next
    train.common.action_input: index
    train.common.wrap_outputs: false
    train.common.optimizer: rmsprop
    train.common.lr: 0.001
    train.common.lr_schedule: constant
    train.common.grad_clip: 0
    train.common.batch_size: 64
    train.common.iterations: 10000
    train.mlp.hidden: [10, 6]
    train.mlp.activation: relu
    train.node.hidden: [10, 20]
    train.node.activation: elu
    train.node.method: dopri5
    train.node.action: state
    train.node.mechanical_prior: false
    train.node.wrap_end: false   # the report's code compared the ODE's unwrapped end state with a wrapped next state
    train.gru.hidden_size: 30
    train.gru.head: []
    train.gru.window: 1
    train.gru.optimizer: sgd
    horizon.left_box: report     # the report's unwrapped models leave the state box: measure it, do not stop
    mpc.episodes: 3              # NODE-dopri5 plans at ~2 s per action: 3 x 100 steps take ~10 min
    mpc.start: box
    mpc.max_steps: 100
    mpc.planner.method: random_shooting
    mpc.planner.horizon: 50
    mpc.planner.samples: 4
    mpc.planner.iterations: 5
    mpc.planner.warm_start: false
    mpc.planner.keep_best: false
    mpc.planner.stale_best: true
    mpc.cost.kind: report
    mpc.extra_costs: []
    horizon.dts: []              # the stages beyond the report (horizon_dt, rates, tasks) off until the last step: with
    mpc.rates: []                # the report's NODE (dopri5, ~1.4 s a plan) its task suite alone would take hours
    tasks.suite: []
wrap-aware:
  doc: "The NODE's end state wrapped before it is compared with the wrapped next state (9-48% of targets were 2 pi off)"
  set:
    train.node.wrap_end: true
zero-order-hold:
  doc: "NODE holds the action constant over the step (torchdiffeq's rk4, the 3/8 rule), with the mechanical prior"
  set:
    train.node.action: zoh
    train.node.method: rk4
    train.node.mechanical_prior: true
data-coverage:
  doc: "Random-action trajectories from a reset / energy-bounded mixture, split 80/20 by episode"
  set:
    collect.episode_length: 100
    collect.start: mixture
    split.test_fraction: 0.2
features-targets:
  doc: "cos/sin and velocity inputs, one-hot action, standardised wrapped-delta target, wrap and clip"
  set:
    train.common.features: trig
    train.common.target: delta
    train.common.action_input: onehot
    train.common.wrap_outputs: true
    horizon.left_box: error
model-training:
  doc: "Default widths, Adam 3e-3 cosine, batch 256, gradient clipping, 5 seeds, GRU on 8-step windows"
  set:
    train.common.seeds: 5
    train.common.optimizer: adam
    train.common.lr: 0.003
    train.common.lr_schedule: cosine
    train.common.grad_clip: 1.0
    train.common.batch_size: 256
    train.mlp.hidden: [192, 192, 192]
    train.mlp.activation: silu
    train.node.hidden: [128, 128]
    train.node.activation: silu
    train.gru.hidden_size: 128
    train.gru.head: [128]
    train.gru.window: 8
    train.gru.optimizer: null
plant-scheme:
  doc: "The NODE integrates with classic RK4, the plant's own scheme, instead of torchdiffeq's 3/8 rule"
  set:
    train.node.method: rk4_classic
evaluation-protocol:
  doc: "Gymnasium's reset starts and its 500-step limit, 20 episodes"
  set:
    mpc.episodes: 20
    mpc.start: reset
    mpc.max_steps: 500
cost:
  doc: "Hybrid swing-up cost (time to the line plus height and energy gaps, absorbing at the line), with the report's planner"
  set:
    mpc.cost.kind: hybrid
planner-fixes:
  doc: "CEM (50 x 3) with warm start, the previous best kept, the best cost reset each step"
  set:
    mpc.planner.method: cem
    mpc.planner.samples: 50
    mpc.planner.iterations: 3
    mpc.planner.warm_start: true
    mpc.planner.keep_best: true
    mpc.planner.stale_best: false
horizon:
  doc: "Planning horizon 15 steps (the default); the controllers also plan with the mass-free tip-energy cost and the learned value; the stages beyond the report's study on (other time steps, rates and tasks)"
  set:
    mpc.planner.horizon: 15
    mpc.extra_costs: [tip_energy, value]
    horizon.dts: [0.05, 0.1, 0.2, 0.4]
    mpc.rates: [0.2, 0.1]
    tasks.suite: [swing_up, tip_height, reach, stay_up, low_effort, rest]
