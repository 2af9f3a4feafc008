"""The contract every transition model fulfils, and the pieces they share."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from nodempc.data.codec import Codec
from nodempc.plants import acrobot

Hidden = torch.Tensor | None
Step = float | torch.Tensor | None  # [s] the prediction's step: None (the model's own), one for all rows, or (B,) one per row

_ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "elu": nn.ELU, "tanh": nn.Tanh, "silu": nn.SiLU}


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, activation: str) -> nn.Sequential:
    """A plain multilayer perceptron in_dim -> hidden... -> out_dim; the last layer starts near zero."""
    if activation not in _ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; choose one of {sorted(_ACTIVATIONS)}")
    layers: list[nn.Module] = []
    dims = [in_dim, *hidden]
    for a, b in zip(dims[:-1], dims[1:], strict=True):
        layers += [nn.Linear(a, b), _ACTIVATIONS[activation]()]
    last = nn.Linear(dims[-1], out_dim)
    # A small last layer makes every model start as "no change", a sane prior for a delta target.
    nn.init.uniform_(last.weight, -1e-3, 1e-3)
    nn.init.zeros_(last.bias)
    return nn.Sequential(*layers, last)


class TransitionModel(nn.Module):
    """A learned model of the Acrobot's transition over one control step.

    Contract (all tensors on the model's device, float32):
      * ``forward_norm(states (B, 4), actions (B,), hidden)`` -> ``(out (B, 4), hidden)``: the raw
        network output in the codec's standardised target space, which the training loss compares.
      * ``step(states (B, 4), actions (B,), hidden)`` -> ``(next_states (B, 4), hidden)``: physical
        next states, wrapped and clipped into the valid box.
      * ``rollout(states (B, 4), actions (B, H))`` -> ``(B, H, 4)``: the states after each action,
        each prediction fed back as the next input.
    ``hidden`` is None for memoryless models (MLP, NODE) and the GRU's (B, hidden_size) state otherwise.

    Each takes ``dt`` [s], the step to predict over (``Step``): None is the model's own step ``self.dt``
    (Acrobot-v1's 0.2 s). A model trained at that fixed step answers only there (``answers_at``); one
    with a dt input (``codec.dt_input``) takes any step as an input, and the NODE integrates over it.
    """

    recurrent: bool = False
    continuous_time: bool = False  # integrates over any step (the NODE)
    dt: float = acrobot.DT  # [s] the step the model predicts over when not told another

    def __init__(self, codec: Codec) -> None:
        super().__init__()
        self.codec = codec
        if codec.plant is not acrobot:
            self.dt = codec.plant.DT  # (the class's dt is Acrobot-v1's: the root pipeline's irregular-data test reads it)

    def answers_at(self, dt: float) -> bool:
        """Whether the model predicts over a step of ``dt`` [s] (never composed of steps of another)."""
        return self.continuous_time or self.codec.dt_input or math.isclose(dt, self.dt, rel_tol=0.0, abs_tol=1e-12)

    def check_dt(self, dt: Step) -> None:
        """Raise ValueError if the model cannot predict over ``dt`` (a number; per-row steps need a dt input or the NODE)."""
        if dt is None:
            return
        if isinstance(dt, torch.Tensor) and dt.ndim > 0:
            if not (self.continuous_time or self.codec.dt_input):
                raise ValueError(f"{type(self).__name__} was trained at the fixed step {self.dt:g} s: it takes no per-row steps")
            return
        if not self.answers_at(float(dt)):
            raise ValueError(f"{type(self).__name__} was trained at the fixed step {self.dt:g} s and does not answer at {float(dt):g} s")

    def dt_column(self, dt: Step, states: torch.Tensor) -> torch.Tensor | None:
        """The (B,) step column of a dt-input model's inputs (None for the others)."""
        if not self.codec.dt_input:
            return None
        if dt is None:
            dt = self.dt
        if isinstance(dt, torch.Tensor) and dt.ndim > 0:
            return dt.to(states.dtype)
        return torch.full(states.shape[:1], float(dt), dtype=states.dtype, device=states.device)

    @property
    def context(self) -> int:
        """Observed (state, action) steps read by ``filter`` before a prediction, in control and evaluation alike."""
        return 0

    def initial_hidden(self, batch: int) -> Hidden:
        return None

    def forward_norm(
        self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden, dt: Step = None
    ) -> tuple[torch.Tensor, Hidden]:
        raise NotImplementedError

    def filter(self, states: torch.Tensor, actions: torch.Tensor, dt: Step = None) -> Hidden:
        """Hidden state after reading observed (B, L, 4) states and (B, L) actions (None if memoryless), at
        step ``dt`` (a number, or (B, L) one per observed step)."""
        if not self.recurrent or actions.shape[1] == 0:
            return self.initial_hidden(states.shape[0])
        hidden = self.initial_hidden(states.shape[0])
        for t in range(actions.shape[1]):
            _, hidden = self.forward_norm(states[:, t], actions[:, t], hidden, _at(dt, t))
        return hidden

    def sequence_norm(self, states: torch.Tensor, actions: torch.Tensor, dt: Step = None) -> torch.Tensor:
        """Teacher-forced outputs: (B, L, 4) true input states and (B, L) actions [(B, L) steps] -> (B, L, 4)."""
        b, length = actions.shape
        if not self.recurrent:  # memoryless: every step of every window in one batch
            flat = dt.reshape(-1) if isinstance(dt, torch.Tensor) and dt.ndim > 0 else dt
            out, _ = self.forward_norm(states.reshape(b * length, -1), actions.reshape(-1), None, flat)
            return out.reshape(b, length, -1)
        hidden, outs = self.initial_hidden(b), []
        for t in range(length):
            out, hidden = self.forward_norm(states[:, t], actions[:, t], hidden, _at(dt, t))
            outs.append(out)
        return torch.stack(outs, 1)

    def step(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None, dt: Step = None) -> tuple[torch.Tensor, Hidden]:
        out, hidden = self.forward_norm(states, actions, hidden, dt)
        return self.codec.decode(states, out), hidden

    def rollout(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None, dt: Step = None) -> torch.Tensor:
        """Open-loop prediction: (B, 4) states, (B, H) actions -> (B, H, 4); ``hidden`` as from ``filter``;
        every step over ``dt`` (None, a number or (B,))."""
        self.check_dt(dt)
        if hidden is None:
            hidden = self.initial_hidden(states.shape[0])
        preds = []
        for t in range(actions.shape[1]):
            states, hidden = self.step(states, actions[:, t], hidden, dt)
            preds.append(states)
        return torch.stack(preds, 1)  # (B, H, 4)


def _at(dt: Step, t: int) -> Step:
    """The step of column t of (B, L) per-row steps (a number or None passes through)."""
    return dt[:, t] if isinstance(dt, torch.Tensor) and dt.ndim > 1 else dt


@torch.inference_mode()
def macs_per_step(model: TransitionModel, states: torch.Tensor, actions: torch.Tensor) -> float:
    """Multiply-accumulates per sample of one ``model.step`` (its Linear and GRU layers, every solver stage).

    Counted by forward hooks on a real step from ``states`` (B, 4) under ``actions`` (B,), so an
    adaptive solver's function evaluations are counted as they happen. A machine-independent cost.
    """
    total = 0

    def linear(m: nn.Linear, inputs: tuple[torch.Tensor, ...], _out: torch.Tensor) -> None:
        nonlocal total
        total += inputs[0].numel() * m.out_features  # rows x in x out

    def gru(m: nn.GRU, inputs: tuple[torch.Tensor, ...], _out: object) -> None:
        nonlocal total
        rows = inputs[0].numel() // m.input_size  # batch x steps
        total += rows * 3 * m.hidden_size * (m.input_size + m.hidden_size)

    handles = [mod.register_forward_hook(linear) for mod in model.modules() if isinstance(mod, nn.Linear)]
    handles += [mod.register_forward_hook(gru) for mod in model.modules() if isinstance(mod, nn.GRU)]
    try:
        model.step(states, actions, model.initial_hidden(states.shape[0]))
    finally:
        for h in handles:
            h.remove()
    return total / states.shape[0]
