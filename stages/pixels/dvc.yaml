# The pixels study's data (docs/pixels.md), a pipeline of its own: `dvc repro stages/pixels/dvc.yaml` (make pixels).
# Not in the root dvc.yaml, so that `dvc repro` and every `dvc exp run` of the main pipeline leave it out: it renders
# Acrobot-v1's own frames of the main pipeline's split, as presets/studies.yaml's pixels.study says (its params).
stages:
  frames:
    wdir: ../..
    cmd: python3 stages/frames.py --train data/split/train.parquet --test data/split/test.parquet
      --train-out data/frames/train.parquet --test-out data/frames/test.parquet --metrics metrics/frames.json
    deps:
      - stages/frames.py
      - stages/_env.py
      - src/nodempc/__init__.py
      - src/nodempc/cli.py
      - src/nodempc/config.py
      - src/nodempc/io.py
      - src/nodempc/kernels.py
      - src/nodempc/parallel.py
      - src/nodempc/data
      - src/nodempc/models/__init__.py
      - src/nodempc/models/base.py
      - src/nodempc/models/gru.py
      - src/nodempc/models/mlp.py
      - src/nodempc/models/node.py
      - src/nodempc/models/training.py
      - src/nodempc/observation
      - src/nodempc/pixels/__init__.py
      - src/nodempc/pixels/frames.py
      - src/nodempc/plants
      - src/nodempc/tracking/__init__.py
      - src/nodempc/tracking/runs.py
      - src/nodempc/tracking/timings.py
      - data/split/train.parquet
      - data/split/test.parquet
    params:
      - presets/studies.yaml:
          - pixels.study.size
          - pixels.study.train_episodes
          - pixels.study.test_episodes
    outs:  # persistent: DVC keeps them while the stage runs, so a refused setting leaves the earlier frames (written atomically)
      - data/frames/train.parquet:
          persist: true
      - data/frames/test.parquet:
          persist: true
    metrics:
      - metrics/frames.json:
          cache: false
          persist: true
