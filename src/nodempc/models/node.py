"""Neural ODE transition model: a learned vector field integrated over the control step."""

from __future__ import annotations

import importlib
import math
from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn
from torchdiffeq import odeint
from torchdiffeq._impl.rk_common import rk4_step_func
from torchdiffeq._impl.solvers import FixedGridODESolver

from nodempc.data.codec import Codec, wrap_angles
from nodempc.models.base import Hidden, Step, TransitionModel, mlp


class ClassicRK4(FixedGridODESolver):
    """Classic RK4 (weights 1/6, 2/6, 2/6, 1/6), the scheme of Gymnasium's ``AcrobotEnv.step``.

    torchdiffeq's own ``rk4`` is the 3/8 rule (``rk4_alt_step_func``): with the exact Acrobot field, one
    3/8 step of 0.2 s is ~2.4e-4 rad off the plant's step, the order of a good model's one-step error,
    so a field trained through it partly learns the difference of the schemes. ``tests/test_solvers.py``
    proves this solver with the exact field equals Gymnasium's step to ~1e-12.
    """

    order = 4

    def _step_func(self, func, t0, dt, t1, y0):  # noqa: ANN001, ANN202 (torchdiffeq's signature)
        f0 = func(t0, y0)
        return rk4_step_func(func, t0, dt, t1, y0, f0=f0), f0


# Registered beside torchdiffeq's solvers, so odeint(method="rk4_classic") works as for its own.
# (The package attribute torchdiffeq._impl.odeint is the function; the module holds SOLVERS.)
importlib.import_module("torchdiffeq._impl.odeint").SOLVERS.setdefault("rk4_classic", ClassicRK4)

FIXED_STEP_METHODS = ("rk4_classic", "euler", "midpoint", "rk4", "explicit_adams", "implicit_adams")
FUSED_METHODS = ("rk4_classic", "rk4")  # one step per control period has a fused form (``_fused_step``)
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
        plant = codec.plant
        self.positions, self.velocities = list(plant.POSITIONS), list(plant.VELOCITIES)
        # Positions first, then their velocities in the same order (Acrobot, Pendulum, MountainCar): slices suffice.
        self.split = len(self.positions) if self.positions + self.velocities == list(range(plant.STATE_DIM)) else None
        self.net = mlp(codec.input_dim, hidden, len(self.velocities) if mechanical_prior else codec.state_dim, activation)
        self.actions: torch.Tensor | None = None  # (B,) set for the duration of one integration
        self.nfe = 0  # function evaluations, for the solver-cost figures

    def forward(self, t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:  # noqa: ARG002 (autonomous)
        self.nfe += 1
        out = self.net(self.codec.encode(y, self.actions))
        scale = self.codec.target_std / self.dt
        if not self.mechanical_prior:
            return out * scale
        if self.split is not None:
            n = self.split
            return torch.cat([y[:, n:], out * scale[n:]], -1)
        rate = torch.empty_like(y)  # (CartPole's interleaved [x, x_dot, theta, theta_dot])
        rate[:, self.positions] = y[:, self.velocities]
        rate[:, self.velocities] = out * scale[self.velocities]
        return rate


class ActionStateField(nn.Module):
    """The report's variant: the action index is a 5th ODE state with a learned derivative."""

    def __init__(self, codec: Codec, hidden: Sequence[int], activation: str, dt: float) -> None:
        super().__init__()
        self.codec, self.dt = codec, dt
        self.net = mlp(codec.input_dim, hidden, codec.state_dim + 1, activation)
        self.nfe = 0

    def forward(self, t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:  # noqa: ARG002
        self.nfe += 1
        return self.net(self.codec.encode(y[:, :-1], y[:, -1]))


class _TimeScaled(nn.Module):
    """g(s, y) = dt_b f(y) over s in [0, 1]: the flow of f over each row's own step dt_b in one odeint call
    (torchdiffeq takes one time grid per call)."""

    def __init__(self, field: nn.Module, dts: torch.Tensor) -> None:
        super().__init__()
        self.field, self.dts = field, dts[:, None]

    def forward(self, t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return self.field(t, y) * self.dts


class NODEModel(TransitionModel):
    """Next state = odeint(f, state, [0, dt]) with torchdiffeq, then wrapped and clipped.

    The field is a time derivative in physical units, so the model answers at any step dt (``step(...,
    dt=)``): one step of its scheme over dt (or sub-steps of ``step_size``), as Gymnasium's plant with its
    ``dt`` set takes one RK4 step of it. Rows with their own steps (irregular data) integrate in one call
    by rescaling time (``_TimeScaled``).

    Args:
        codec: input/target encoding with its normalisation statistics.
        hidden: widths of the vector field's hidden layers.
        activation: activation of the vector field.
        method: ``rk4_classic`` (the plant's scheme, registered beside torchdiffeq's) or a torchdiffeq solver
            (its ``rk4`` is the 3/8 rule); fixed-step ones take ``step_size`` (default: dt, one step).
        step_size: step of a fixed-step solver [s].
        rtol, atol: tolerances of an adaptive solver.
        mechanical_prior: d(angle)/dt = velocity exactly; learn only the accelerations.
        action: ``zoh`` holds the action constant over the step (zero-order hold); ``state`` makes it a
            5th ODE state, as the report's code did.
        dt: the control step [s] (default: the plant's).
        wrap_end: with ``target: next``, wrap the end state's angles before comparing it with the data's
            (wrapped) next state. Without it, ~9% of energy-bounded transitions that cross +-pi get targets
            2 pi off, as in the report's own code (the ``as-reported`` preset keeps that flaw).
    """

    continuous_time = True

    def __init__(
        self,
        codec: Codec,
        hidden: Sequence[int] = (128, 128),
        activation: str = "silu",
        method: str = "rk4_classic",
        step_size: float | None = None,
        rtol: float = 1e-7,
        atol: float = 1e-9,
        mechanical_prior: bool = True,
        action: ActionMode = "zoh",
        dt: float | None = None,
        wrap_end: bool = True,
    ) -> None:
        super().__init__(codec)
        dt = codec.plant.DT if dt is None else dt
        if method not in FIXED_STEP_METHODS + ADAPTIVE_METHODS:
            raise ValueError(f"unknown ODE method {method!r}; choose one of {FIXED_STEP_METHODS + ADAPTIVE_METHODS}")
        self.method, self.step_size, self.rtol, self.atol, self.dt, self.action = method, step_size, rtol, atol, dt, action
        self.wrap_end = wrap_end
        if action == "zoh":
            self.field: nn.Module = VectorField(codec, hidden, activation, mechanical_prior, dt)
        else:
            self.field = ActionStateField(codec, hidden, activation, dt)

    def substeps(self, span: float) -> int:
        """How many equal sub-steps a fixed-step solver takes over ``span`` [s]: one without ``step_size``, else
        ceil(span / step_size). The one rule of every path (a scalar step, one step per row, a time grid)."""
        if self.step_size is None or self.method not in FIXED_STEP_METHODS:
            return 1
        return max(1, math.ceil(span / self.step_size - 1e-6))  # to 1e-6 of a step: spans read from float32 times

    def _options(self, times: torch.Tensor, substeps: Sequence[int]) -> dict:
        """odeint's arguments over ``times``: a fixed-step solver steps a grid of ``substeps[i]`` equal sub-steps on each
        interval (torchdiffeq's own ``step_size`` grid ends each span with a shorter step); an adaptive one its tolerances."""
        if self.method not in FIXED_STEP_METHODS:
            return {"method": self.method, "rtol": self.rtol, "atol": self.atol}
        pieces = [times[:1]]
        for i, n in enumerate(substeps):
            t0, t1 = times[i], times[i + 1]
            piece = t0 + (t1 - t0) * torch.arange(1, n + 1, dtype=times.dtype, device=times.device) / n
            piece[-1] = t1  # exactly the requested time, so odeint returns the grid's own state there
            pieces.append(piece)
        grid = torch.cat(pieces)
        return {"method": self.method, "options": {"grid_constructor": lambda func, y0, t: grid}}  # noqa: ARG005

    def _substeps(self, dts: torch.Tensor) -> torch.Tensor:
        """(B,) sub-steps of each row's step (``substeps`` of each)."""
        if self.step_size is None or self.method not in FIXED_STEP_METHODS:
            return torch.ones(dts.shape, dtype=torch.long, device=dts.device)
        return torch.tensor([self.substeps(float(d)) for d in dts.tolist()], dtype=torch.long, device=dts.device)

    def integrate_rows(self, states: torch.Tensor, actions: torch.Tensor, dts: torch.Tensor) -> torch.Tensor:
        """The end states (B, 4) after each row's own step ``dts`` (B,) [s] under constant ``actions`` (B,), not wrapped.

        One odeint call over rescaled time per number of sub-steps, so that a row's result never depends on
        the other rows of its batch (with ``step_size`` set, a 0.05 s row takes one sub-step beside a 0.4 s one).
        """
        n_sub = self._substeps(dts)
        if bool((n_sub == n_sub[0]).all()):
            return self._integrate_rescaled(states, actions, dts, int(n_sub[0]))
        out = torch.empty_like(states)
        for n in torch.unique(n_sub).tolist():
            rows = n_sub == n
            out[rows] = self._integrate_rescaled(states[rows], actions[rows], dts[rows], n)
        return out

    def _integrate_rescaled(self, states: torch.Tensor, actions: torch.Tensor, dts: torch.Tensor, substeps: int) -> torch.Tensor:
        times = torch.tensor([0.0, 1.0], dtype=states.dtype, device=states.device)
        options = self._options(times, [substeps])
        if self.action == "zoh":
            self.field.actions = actions
            try:
                return odeint(_TimeScaled(self.field, dts.to(states.dtype)), states, times, **options)[-1]
            finally:
                self.field.actions = None
        y0 = torch.cat([states, actions.to(states.dtype)[:, None]], -1)
        return odeint(_TimeScaled(self.field, dts.to(states.dtype)), y0, times, **options)[-1, :, :-1]

    def integrate(self, states: torch.Tensor, actions: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
        """Integrate from ``states`` (B, 4) under constant ``actions`` (B,) over ``times`` (T,) [s].

        Returns (T, B, 4) states at each time, not wrapped (any span, not only the training step).
        """
        if self.action == "zoh":
            self.field.actions = actions
            try:
                return odeint(self.field, states, times, **self._grid_options(times))
            finally:
                self.field.actions = None
        y0 = torch.cat([states, actions.to(states.dtype)[:, None]], -1)  # (B, 5)
        return odeint(self.field, y0, times, **self._grid_options(times))[..., :-1]

    def _grid_options(self, times: torch.Tensor) -> dict:
        return self._options(times, [self.substeps(float(t1 - t0)) for t0, t1 in zip(times[:-1], times[1:], strict=True)])

    def _fusable(self, dt: float | None = None) -> bool:
        """One rk4-type step per step dt, outside autograd: the fused step gives the same numbers."""
        dt = self.dt if dt is None else dt
        return self.method in FUSED_METHODS and self.action == "zoh" and self.step_size in (None, dt) and not torch.is_grad_enabled()

    def _fused_step(self, states: torch.Tensor, actions: torch.Tensor, dt: float | torch.Tensor | None = None) -> torch.Tensor:
        """One step of the model's own scheme (classic RK4 or torchdiffeq's 3/8 rule) without odeint's bookkeeping.

        Planning calls the model H x iterations times per action; odeint's Python overhead per call
        was about half of the NODE's planning time. ``tests/test_solvers.py`` checks it against odeint.
        ``dt``: the step [s] (default: the model's), or (B, 1) one per row.
        """
        f, t = self.field, None
        dt = self.dt if dt is None else dt
        f.actions = actions
        try:
            k1 = f(t, states)
            if self.method == "rk4_classic":
                k2 = f(t, states + (0.5 * dt) * k1)
                k3 = f(t, states + (0.5 * dt) * k2)
                k4 = f(t, states + dt * k3)
                return states + (k1 + 2 * (k2 + k3) + k4) * (dt / 6.0)
            k2 = f(t, states + dt * k1 / 3)
            k3 = f(t, states + dt * (k2 - k1 / 3))
            k4 = f(t, states + dt * (k1 - k2 + k3))
            return states + (k1 + 3 * (k2 + k3) + k4) * dt * 0.125
        finally:
            f.actions = None

    def forward_norm(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden, dt: Step = None) -> tuple[torch.Tensor, Hidden]:
        if isinstance(dt, torch.Tensor) and dt.ndim > 0:  # one step per row
            if self._fusable(None) and self.step_size is None:
                end = self._fused_step(states, actions, dt.to(states.dtype)[:, None])
            else:
                end = self.integrate_rows(states, actions, dt)
        else:
            span = self.dt if dt is None else float(dt)
            if self._fusable(span):
                end = self._fused_step(states, actions, span)
            else:
                times = torch.tensor([0.0, span], dtype=states.dtype, device=states.device)
                end = self.integrate(states, actions, times)[-1]  # (B, 4)
        if self.wrap_end and self.codec.target == "next":
            # The data's next state is wrapped; the ODE's end state is not. (With a delta target the
            # codec already wraps the difference.)
            end = wrap_angles(end, self.codec.plant)
        return self.codec.target_norm(states, end), None
