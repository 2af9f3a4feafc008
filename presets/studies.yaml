# Stand-alone experiments: each one's overrides apply to the default params.yaml alone (not cumulative,
# unlike presets/ablation.yaml). Run: `python -m nodempc.studies.presets queue NAME` (then `dvc queue start`) or
# `python -m nodempc.studies.presets run NAME` (in a temporary copy), and `python -m nodempc.studies.presets export NAME`.
irregular:
  doc: "Irregular samples: every transition its own step, uniform over 0.05-0.4 s; the NODE integrates each over its dt, the MLP and GRU take dt as an input. Queried from 0.025 to 0.5 s (inside and outside the training range), controlling at 0.2 and 0.1 s"
  set:
    collect.timing: irregular
    collect.dt_range: [0.05, 0.4]
    horizon.dts: [0.025, 0.05, 0.1, 0.2, 0.4, 0.5]
    mpc.rates: [0.2, 0.1]
    tasks.model_seeds: 1   # the study reports horizon_dt and rates; its task suite runs the seed-0 models only
hidden:
  doc: "The pipeline under partial observation: the angles alone with 30% of the steps dropped; the observation-history models (GRU, latent ODE, MLP on a stack) trained on the observations the collect stage wrote, the true dynamics with a least-squares estimate as the reference, every controller planning from predicted angles (shaping); the full-state stages switched off"
  set:
    observe.kind: angles
    observe.drop: 0.3
    models: [gru, latent_ode, mlp_stack]
    mpc.controllers: [estimator, gru, latent_ode, mlp_stack, random]
    mpc.cost.kind: shaping
    mpc.extra_costs: []
    mpc.rates: []
    horizon.dts: []
    horizon.sets: [reset, energy_bounded]
    tasks.suite: []
    train.common.seeds: 3
    train.common.iterations: 6000
observe:
  doc: "Hidden state: angles only, noisy and missing observations. GRU (dt input), latent ODE (ODE-RNN encoder) and an MLP on a stack of observations, trained once per observation kind (3 seeds), against the true dynamics with a least-squares estimate; prediction at 0/30/60% dropped x 0/0.02/0.05 rad noise, MPC under state, angles, drop 0.3 and 0.6, noise 0.02"
  module: nodempc.studies.observe   # not a DVC experiment: `python -m nodempc.studies.observe run` (make observe)
  study:                            # overrides of nodempc.studies.observe.StudyConfig
    seeds: 3
    iterations: 6000
pixels:
  doc: "From pixels: Acrobot-v1's own frames (48x48 grayscale), a conv autoencoder, the latent ODE, GRU and frame-stack MLP over its latents (3 seeds), prediction decoded through an angle probe, and MPC from frames with the steps to go of a termination head and a latent V (reward and termination only) beside a privileged probe-angle variant"
  module: nodempc.studies.pixels    # not a DVC experiment: `python -m nodempc.studies.pixels run` (make pixels)
  study:                            # overrides of nodempc.studies.pixels.StudyConfig
    size: 48
    train_episodes: 400             # the frames stage renders these (its DVC params): dvc repro stages/pixels/dvc.yaml
    test_episodes: 100
    seeds: 3
pendulum:
  doc: "Pendulum-v1 through the root pipeline (plant: pendulum): collect, split, train (GRU, MLP, NODE with the mechanical prior; 3 seeds), the valid horizon along the oracle's episodes and MPC on the real environment with the plant's own goal, on its settings (params.yaml plants.pendulum); the Acrobot-only stages off. The plants study runs the same steps for every plant at once"
  set:
    plant: pendulum
    mpc.controllers: [oracle, gru, mlp, node]
    mpc.cost.kind: goal
    mpc.extra_costs: []
    mpc.rates: []
    horizon.dts: []
    tasks.suite: []
    train.common.seeds: 3
cartpole:
  doc: "CartPole-v1 through the root pipeline (plant: cartpole): collect, split, train (GRU, MLP, NODE with the mechanical prior; 3 seeds), the valid horizon along the oracle's episodes and MPC on the real environment with the plant's own goal, on its settings (params.yaml plants.cartpole); the Acrobot-only stages off. The plants study runs the same steps for every plant at once"
  set:
    plant: cartpole
    mpc.controllers: [oracle, gru, mlp, node]
    mpc.cost.kind: goal
    mpc.extra_costs: []
    mpc.rates: []
    horizon.dts: []
    tasks.suite: []
    train.common.seeds: 3
mountain_car:
  doc: "MountainCar-v0 through the root pipeline (plant: mountain_car): collect, split, train (GRU, MLP, NODE with the mechanical prior; 3 seeds), the valid horizon along the oracle's episodes and MPC on the real environment with the plant's own goal, on its settings (params.yaml plants.mountain_car); the Acrobot-only stages off. The plants study runs the same steps for every plant at once"
  set:
    plant: mountain_car
    mpc.controllers: [oracle, gru, mlp, node]
    mpc.cost.kind: goal
    mpc.extra_costs: []
    mpc.rates: []
    horizon.dts: []
    tasks.suite: []
    train.common.seeds: 3
plants:
  doc: "More plants: Pendulum-v1 (continuous torque, GaussianCEM), CartPole-v1 and MountainCar-v0 through the pipeline's collect, split, train (GRU, MLP, NODE with the mechanical prior; 3 seeds), MPC on the real environments (oracle and every model seed, paired episodes) and the valid horizon along the oracle's trajectories; Acrobot's row is the root pipeline's own"
  module: nodempc.studies.plants    # not a DVC experiment: `python -m nodempc.studies.plants run` (make plants)
  study:                            # overrides of nodempc.studies.plants.StudyConfig (plants, models, seeds, episodes, episode_seed,
                                    # data_seed); a plant's settings are params.yaml's plants.<plant>, as the pipeline's
    seeds: 3
smoke:
  doc: "A first try: the whole pipeline on tiny params (2,000 transitions, 2 seeds of small models, 60 iterations, 2 short MPC episodes) in a temporary copy, in a few minutes on 2 cores; its numbers mean nothing, its run shows every stage, figure and MLflow run. `make smoke`"
  export_to: data/smoke     # git-ignored, and no stage reads it (presets/results is the report's input)
  set:
    collect.samples: 2000
    collect.episode_length: 50
    train.common.seeds: 2
    train.common.iterations: 60
    train.common.eval_every: 30
    train.common.batch_size: 32
    train.mlp.hidden: [32, 32]
    train.node.hidden: [32]
    train.gru.hidden_size: 16
    train.gru.head: [16]
    train.gru.window: 4
    value.iterations: 200
    value.eval_every: 100
    value.target_every: 20
    value.hidden: [16]
    horizon.steps: 20
    horizon.starts: 8
    horizon.swing_up_episodes: 1
    horizon.report_steps: [1, 10, 20]
    horizon.seconds: 2.0
    horizon.dts: [0.1, 0.2, 0.4]
    mpc.episodes: 2
    mpc.max_steps: 30
    mpc.threads: 1
    mpc.planner.horizon: 5
    mpc.planner.samples: 30
    mpc.planner.iterations: 2
    mpc.rates: [0.2]
    tasks.episodes: 2
    tasks.model_seeds: 1
    tasks.tip_height.max_steps: 30
    tasks.reach.max_steps: 30
    tasks.reach.horizon: 5
    tasks.stay_up.max_steps: 30
    tasks.low_effort.max_steps: 30
    tasks.rest.max_steps: 30
