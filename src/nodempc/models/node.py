"""Neural ODE transition model: a learned vector field integrated over the control step."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn
from torchdiffeq import odeint

from nodempc import acrobot
from nodempc.features import Codec
from nodempc.models.base import Hidden, TransitionModel, mlp

FIXED_STEP_METHODS = ("euler", "midpoint", "rk4", "explicit_adams", "implicit_adams")
ADAPTIVE_METHODS = ("dopri5", "dopri8", "bosh3", "fehlberg2", "adaptive_heun")
ActionMode = Literal["zoh", "state"]


class VectorField(nn.Module):
    """f(y; a) for the physical state y = [th1, th2, dth1, dth2] with the action a held constant.

    With ``mechanical_prior`` the angle rates are the velocities themselves and the network only
    learns the two accelerations. Its output is scaled by ``target_std / dt`` so that a unit output
    moves the state by about one standard deviation of a step's change.
    """

    def __init__(self, codec: Codec, hidden: Sequence[int], activation: str, mechanical_prior: bool, dt: float) -> None:
        super().__init__()
        self.codec, self.mechanical_prior, self.dt = codec, mechanical_prior, dt
        self.net = mlp(codec.input_dim, hidden, 2 if mechanical_prior else acrobot.STATE_DIM, activation)
        self.actions: torch.Tensor | None = None  # (B,) set for the duration of one integration
        self.nfe = 0  # function evaluations, for the solver-cost figures

    def forward(self, t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:  # noqa: ARG002 (autonomous)
        self.nfe += 1
        out = self.net(self.codec.encode(y, self.actions))
        scale = self.codec.target_std / self.dt
        if self.mechanical_prior:
            return torch.cat([y[:, 2:], out * scale[2:]], -1)
        return out * scale


class ActionStateField(nn.Module):
    """The report's variant: the action index is a 5th ODE state with a learned derivative."""

    def __init__(self, codec: Codec, hidden: Sequence[int], activation: str, dt: float) -> None:
        super().__init__()
        self.codec, self.dt = codec, dt
        self.net = mlp(codec.input_dim, hidden, acrobot.STATE_DIM + 1, activation)
        self.nfe = 0

    def forward(self, t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:  # noqa: ARG002
        self.nfe += 1
        return self.net(self.codec.encode(y[:, :4], y[:, 4]))


class NODEModel(TransitionModel):
    """Next state = odeint(f, state, [0, dt]) with torchdiffeq, then wrapped and clipped.

    Args:
        codec: input/target encoding with its normalisation statistics.
        hidden: widths of the vector field's hidden layers.
        activation: activation of the vector field.
        method: a torchdiffeq solver; fixed-step ones take ``step_size`` (default: dt, one step).
        step_size: step of a fixed-step solver [s].
        rtol, atol: tolerances of an adaptive solver.
        mechanical_prior: d(angle)/dt = velocity exactly; learn only the accelerations.
        action: ``zoh`` holds the action constant over the step (zero-order hold); ``state`` makes it a
            5th ODE state, as the report's code did.
        dt: the control step [s].
    """

    def __init__(
        self,
        codec: Codec,
        hidden: Sequence[int] = (128, 128),
        activation: str = "silu",
        method: str = "rk4",
        step_size: float | None = None,
        rtol: float = 1e-7,
        atol: float = 1e-9,
        mechanical_prior: bool = True,
        action: ActionMode = "zoh",
        dt: float = acrobot.DT,
    ) -> None:
        super().__init__(codec)
        if method not in FIXED_STEP_METHODS + ADAPTIVE_METHODS:
            raise ValueError(f"unknown ODE method {method!r}; choose one of {FIXED_STEP_METHODS + ADAPTIVE_METHODS}")
        self.method, self.step_size, self.rtol, self.atol, self.dt, self.action = method, step_size, rtol, atol, dt, action
        if action == "zoh":
            self.field: nn.Module = VectorField(codec, hidden, activation, mechanical_prior, dt)
        else:
            self.field = ActionStateField(codec, hidden, activation, dt)

    def _options(self, span: float) -> dict:
        if self.method in FIXED_STEP_METHODS:
            return {"method": self.method, "options": {"step_size": self.step_size or span}}
        return {"method": self.method, "rtol": self.rtol, "atol": self.atol}

    def integrate(self, states: torch.Tensor, actions: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
        """Integrate from ``states`` (B, 4) under constant ``actions`` (B,) over ``times`` (T,) [s].

        Returns (T, B, 4) states at each time, not wrapped (any span, not only the training step).
        """
        if self.action == "zoh":
            self.field.actions = actions
            try:
                return odeint(self.field, states, times, **self._options(float(times[1] - times[0])))
            finally:
                self.field.actions = None
        y0 = torch.cat([states, actions.to(states.dtype)[:, None]], -1)  # (B, 5)
        return odeint(self.field, y0, times, **self._options(float(times[1] - times[0])))[..., :4]

    @property
    def _fusable(self) -> bool:
        """One rk4 step per control period, outside autograd: the fused step gives the same numbers."""
        return self.method == "rk4" and self.action == "zoh" and self.step_size in (None, self.dt) and not torch.is_grad_enabled()

    def _fused_rk4(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """torchdiffeq's rk4 step (the 3/8 rule of ``rk4_alt_step_func``) without its per-call bookkeeping.

        Planning calls the model H x iterations times per action; odeint's Python overhead per call
        was about half of the NODE's planning time. ``tests/test_models.py`` checks it against odeint.
        """
        f, dt, t = self.field, self.dt, None
        f.actions = actions
        try:
            k1 = f(t, states)
            k2 = f(t, states + dt * k1 / 3)
            k3 = f(t, states + dt * (k2 - k1 / 3))
            k4 = f(t, states + dt * (k1 - k2 + k3))
        finally:
            f.actions = None
        return states + (k1 + 3 * (k2 + k3) + k4) * dt * 0.125

    def forward_norm(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden) -> tuple[torch.Tensor, Hidden]:
        if self._fusable:
            end = self._fused_rk4(states, actions)
        else:
            times = torch.tensor([0.0, self.dt], dtype=states.dtype, device=states.device)
            end = self.integrate(states, actions, times)[-1]  # (B, 4)
        return self.codec.target_norm(states, end), None
