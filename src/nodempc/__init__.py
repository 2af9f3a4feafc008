"""nodempc: learned-dynamics model predictive control on Gymnasium's Acrobot-v1 and three more classic-control plants.

The public surface, what a user may import from ``nodempc`` itself (``__all__``; examples/swing_up.py uses it top to
bottom). Each name is imported on first use, so ``import nodempc`` stays light (no torch, no MLflow) and an entry
point can still pin the kernels before torch is imported (``nodempc.kernels``):

- params: ``Params`` (the schema of params.yaml), ``parse_params`` (a dict, defaults filled in), ``load_params`` (a file);
- plants: ``PLANTS``, ``get_plant``;
- data: ``collect`` (random-action Acrobot transitions as a pyarrow table), ``split_by_episode``, ``read_table``;
- models: ``MODELS``, ``build_model``, ``fit_seeds`` (the train stage's training, one model per seed),
  ``CodecConfig``, ``TrainConfig``, ``load_checkpoint``;
- control: ``make_controller`` (the oracle, a random policy or a learned model's MPC), ``run_episodes`` (on
  Gymnasium's Acrobot-v1), ``summarize``;
- running: ``kernels`` (the CPU kernel pins of training), ``parallel`` (the one executor of every pool).

Everything else is reachable by its module path and may change between versions.
"""

from __future__ import annotations

import importlib
from typing import Any

_PUBLIC = {
    "Params": "nodempc.config", "parse_params": "nodempc.config", "load_params": "nodempc.config",
    "PLANTS": "nodempc.plants", "get_plant": "nodempc.plants",
    "collect": "nodempc.data", "split_by_episode": "nodempc.data", "read_table": "nodempc.data",
    "MODELS": "nodempc.models", "build_model": "nodempc.models",
    "fit_seeds": "nodempc.models.fit", "CodecConfig": "nodempc.models.fit",
    "TrainConfig": "nodempc.models.training", "load_checkpoint": "nodempc.models.training",
    "make_controller": "nodempc.planning", "run_episodes": "nodempc.planning.episodes", "summarize": "nodempc.planning.episodes",
}
_MODULES = ("kernels", "parallel")
__all__ = sorted([*_PUBLIC, *_MODULES])


def __getattr__(name: str) -> Any:
    if name in _PUBLIC:
        value = getattr(importlib.import_module(_PUBLIC[name]), name)
    elif name in _MODULES:
        value = importlib.import_module(f"nodempc.{name}")
    else:
        raise AttributeError(f"module 'nodempc' has no attribute {name!r}")
    globals()[name] = value  # once: later lookups find it here
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
