"""What every plant module's batched dynamics share: the array library of an input, and a per-action lookup."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch


def lib(x: Any) -> Any:
    """torch for a tensor, NumPy for anything else: the module the batched dynamics compute ``x`` with."""
    return torch if isinstance(x, torch.Tensor) else np


def per_action(values: Sequence[float], state: Any, action: Any) -> Any:
    """``values[action]`` (a torque or a force per discrete action) in ``state``'s library, dtype and device."""
    if isinstance(state, torch.Tensor):
        return torch.as_tensor(values, dtype=state.dtype, device=state.device)[action]
    return np.asarray(values, dtype=np.float64)[np.asarray(action)]
