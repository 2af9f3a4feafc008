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
