"""Planning-only rollouts: a trained model's predictions with a fraction of its operations.

A planned action runs the model (horizon x iterations) times on a few hundred rows, where torch's cost
per operation (microseconds each), not the multiply-adds, dominates: the MLP's ``step`` is ~35
operations, the NODE's ~140. A ``FusedRollout`` is built once from a trained model and does the same
arithmetic with fewer, larger operations:

* the codec's standardisation is folded into the first layer (W / std, b - W mean / std) and its
  de-standardisation into the last (std W, std b + mean); the NODE's output scale likewise;
* the actions' input columns (one-hot or index) are encoded once for the whole horizon;
* the NODE's mechanical prior is used, not re-derived: the angles' stages are the velocities' stages,
  so each RK stage evaluates only the network's two accelerations;
* predictions are written into one preallocated (N, H, 4) tensor, wrapped and clipped in place.

It is the same function up to float32 rounding (the folded weights round once where the codec rounds
twice): ``tests/test_fused.py`` checks every supported configuration against ``model.rollout``.
Models it does not cover (``fused_rollout`` returns None) plan through ``model.rollout``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from nodempc.data.codec import Codec
from nodempc.models import GRUModel, MLPModel, NODEModel, TransitionModel
from nodempc.models.base import Hidden
from nodempc.plants import acrobot

# Butcher tableaux (stage coefficients, weights) of the NODE's fused schemes.
_TABLEAUX = {
    "rk4_classic": ([[], [0.5], [0.0, 0.5], [0.0, 0.0, 1.0]], [1 / 6, 1 / 3, 1 / 3, 1 / 6]),
    "rk4": ([[], [1 / 3], [-1 / 3, 1.0], [1.0, -1.0, 1.0]], [1 / 8, 3 / 8, 3 / 8, 1 / 8]),  # torchdiffeq's 3/8 rule
}
_TRIG_ORDER = [0, 2, 1, 3, 4, 5]  # the codec's [c1, s1, c2, s2, v1, v2] columns in the order [c1, c2, s1, s2, v1, v2]


def _inputs(states: torch.Tensor, action_cols: torch.Tensor, trig: bool) -> torch.Tensor:
    """Unstandardised network inputs: state features (trig ones as [cos th, sin th, velocities], see
    ``_TRIG_ORDER``) and the action's encoded columns."""
    if not trig:
        return torch.cat([states, action_cols], 1)
    th = states[:, :2]
    return torch.cat([th.cos(), th.sin(), states[:, 2:], action_cols], 1)


def _fold_input(layer: nn.Linear, codec: Codec, extra: int, dt: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(weight^T, bias) in float64 of a Linear fed ``codec.encode(state, action[, dt])`` after ``extra`` leading
    columns, folded so that it takes ``_inputs`` (unstandardised) instead. A dt input column is constant over
    a plan at one step ``dt``: it folds into the bias."""
    w, b = layer.weight.detach().double(), layer.bias.detach().double()
    n_feat = codec.feature_dim
    if codec.dt_input:
        w_dt, w = w[:, -1], w[:, :-1]
        b = b + w_dt * (float(dt) - codec.dt_mean.double()) / codec.dt_std.double()
    w_extra, w_feat, w_act = w[:, :extra], w[:, extra : extra + n_feat], w[:, extra + n_feat :]
    w_feat = w_feat / codec.feat_std.double()
    bias = b - w_feat @ codec.feat_mean.double()
    if codec.features == "trig":
        w_feat = w_feat[:, _TRIG_ORDER]
    return torch.cat([w_extra, w_feat, w_act], 1).T, bias  # (extra + F + A, out), (out,)


class _FoldedNet:
    """An ``mlp`` network (Linear / activation pairs, a last Linear) with the codec's standardisation folded
    into its first Linear and ``y * scale + shift`` into its last (the same one when it has a single layer)."""

    def __init__(self, net: nn.Sequential, codec: Codec, extra: int = 0, scale: torch.Tensor | None = None,
                 shift: torch.Tensor | None = None, dt: float | None = None) -> None:
        linears = [m for m in net if isinstance(m, nn.Linear)]
        acts = [m for m in net if not isinstance(m, nn.Linear)]
        if not linears or len(acts) != len(linears) - 1 or len({type(a) for a in acts}) > 1:
            raise ValueError("fused rollouts need Linear / activation pairs and a last Linear")
        self.act = _functional(acts[0]) if acts else None
        layers = [(m.weight.detach().double().T, m.bias.detach().double()) for m in linears]
        layers[0] = _fold_input(linears[0], codec, extra, dt)
        if scale is not None:
            w_t, b = layers[-1]
            scale, shift = scale.double(), (torch.zeros_like(scale) if shift is None else shift).double()
            layers[-1] = (w_t * scale, b * scale + shift)
        self.layers = [(w_t.float().contiguous(), b.float()) for w_t, b in layers]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.layers) - 1
        for i, (w_t, b) in enumerate(self.layers):
            x = torch.addmm(b, x, w_t)
            if i < last:
                x = self.act(x)
        return x


def _functional(act: nn.Module) -> Callable[[torch.Tensor], torch.Tensor]:
    """The activation as a plain function (a module call costs microseconds of hooks)."""
    if isinstance(act, nn.SiLU):
        return nn.functional.silu
    if isinstance(act, nn.ReLU):
        return torch.relu
    if isinstance(act, nn.Tanh):
        return torch.tanh
    if isinstance(act, nn.ELU):
        return lambda x: nn.functional.elu(x, act.alpha)
    raise ValueError(f"no fused form of the activation {type(act).__name__}")


def _wrap_clip_(states: torch.Tensor) -> None:
    """``acrobot.wrap_and_clip`` in place on (N, 4) states (a view into the rollout's output)."""
    ang = states[:, :2]
    ang.add_(math.pi).remainder_(2 * math.pi).sub_(math.pi)
    states[:, 2:].clamp_(_VEL_LO, _VEL_HI)


_VEL_HI = torch.tensor([acrobot.MAX_VEL_1, acrobot.MAX_VEL_2])
_VEL_LO = -_VEL_HI


class FusedRollout:
    """A model's prediction step and open-loop rollout, as ``model.step`` and ``model.rollout``.

    ``step(states (K, 4), actions (K,), hidden)`` -> ``(next (K, 4), hidden)``;
    ``__call__(states (N, 4), actions (N, H), hidden)`` -> ``(N, H, 4)``.
    """

    recurrent = False

    def __init__(self, model: TransitionModel, dt: float | None = None) -> None:
        self.dt = model.dt if dt is None else float(dt)  # [s] every step predicts over it
        self.codec = model.codec
        self.trig = self.codec.features == "trig"
        self.delta = self.codec.target == "delta"
        self.wrap = self.codec.wrap_outputs
        self._action_table = self.codec.encode_action(torch.arange(acrobot.N_ACTIONS), torch.float32)  # (A, 3 or 1)

    def step(
        self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None, out: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, Hidden]:
        """Next states (K, 4) [written into ``out`` if given] and hidden state."""
        s = states.float()
        out = torch.empty_like(s) if out is None else out
        return out, self._step(s, self._action_table[actions], hidden, out)

    def _step(self, s: torch.Tensor, cols: torch.Tensor, hidden: Hidden, out: torch.Tensor) -> Hidden:
        raise NotImplementedError

    def __call__(self, states: torch.Tensor, actions: torch.Tensor, hidden: Hidden = None) -> torch.Tensor:
        n, horizon = actions.shape
        out = torch.empty(n, horizon, acrobot.STATE_DIM, dtype=torch.float32)
        cols = self._action_table[actions]  # (N, H, 3 or 1), the whole horizon at once
        s = states.float()
        for t in range(horizon):
            hidden = self._step(s, cols[:, t], hidden, out[:, t])
            s = out[:, t]
        return out

    def _decode_into(self, s: torch.Tensor, y: torch.Tensor, out: torch.Tensor) -> None:
        """The network's de-standardised output y as next states from s, into ``out``."""
        if self.delta:
            torch.add(s, y, out=out)
        else:
            out.copy_(y)
        if self.wrap:
            _wrap_clip_(out)


class FusedMLP(FusedRollout):
    def __init__(self, model: MLPModel, dt: float | None = None) -> None:
        super().__init__(model, dt)
        self.net = _FoldedNet(model.net, self.codec, scale=self.codec.target_std, shift=self.codec.target_mean, dt=self.dt)

    def _step(self, s: torch.Tensor, cols: torch.Tensor, hidden: Hidden, out: torch.Tensor) -> Hidden:
        self._decode_into(s, self.net(_inputs(s, cols, self.trig)), out)
        return None


class FusedNODE(FusedRollout):
    """One step of the model's own RK scheme (classic or 3/8) with the zero-order-hold, mechanical-prior field."""

    def __init__(self, model: NODEModel, dt: float | None = None) -> None:
        super().__init__(model, dt)
        field = model.field
        self.net = _FoldedNet(field.net, self.codec, scale=(self.codec.target_std / field.dt)[2:])
        self.a, self.b = _TABLEAUX[model.method]

    def _acc(self, th: torch.Tensor, v: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
        """The learned accelerations (N, 2) at angles th and velocities v under the action's columns."""
        return self.net(torch.cat([th.cos(), th.sin(), v, cols], 1) if self.trig else torch.cat([th, v, cols], 1))

    def _step(self, s: torch.Tensor, cols: torch.Tensor, hidden: Hidden, out: torch.Tensor) -> Hidden:
        dt = self.dt
        th, v = s[:, :2], s[:, 2:]
        vs, accs = [], []  # each stage's velocity (the angles' derivative) and acceleration
        for row in self.a:
            th_i, v_i = th, v
            for j, c in enumerate(row):
                if c:
                    th_i = torch.add(th_i, vs[j], alpha=dt * c)
                    v_i = torch.add(v_i, accs[j], alpha=dt * c)
            vs.append(v_i)
            accs.append(self._acc(th_i, v_i, cols))
        th_sum, v_sum = vs[0] * self.b[0], accs[0] * self.b[0]
        for j in range(1, len(self.b)):
            th_sum = torch.add(th_sum, vs[j], alpha=self.b[j])
            v_sum = torch.add(v_sum, accs[j], alpha=self.b[j])
        torch.add(th, th_sum, alpha=dt, out=out[:, :2])
        torch.add(v, v_sum, alpha=dt, out=out[:, 2:])
        _wrap_clip_(out)
        return None


class FusedGRU(FusedRollout):
    """The GRU cell written out (gates r, z, n as in ``torch.nn.GRU``), its input projection and the head's
    first layer folded like the MLP's, tanh as 2 sigmoid(2x) - 1 (torch's CPU tanh costs ~5x its sigmoid)."""

    recurrent = True

    def __init__(self, model: GRUModel, dt: float | None = None) -> None:
        super().__init__(model, dt)
        gru, codec = model.gru, self.codec
        self.hidden_size = model.hidden_size
        self.gates_in = _FoldedNet(nn.Sequential(_linear(gru.weight_ih_l0, gru.bias_ih_l0)), codec, dt=self.dt)  # inputs -> 3 hidden_size
        self.w_hh_t, self.b_hh = gru.weight_hh_l0.detach().T.contiguous(), gru.bias_hh_l0.detach().clone()
        self.head = _FoldedNet(model.head, codec, extra=self.hidden_size, scale=codec.target_std, shift=codec.target_mean, dt=self.dt)

    def _cell(self, inputs: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        size = self.hidden_size
        gi = self.gates_in(inputs)  # (K, 3 size): r, z, n
        gh = torch.addmm(self.b_hh, h, self.w_hh_t)
        rz = torch.sigmoid(gi[:, : 2 * size] + gh[:, : 2 * size])
        r, z = rz[:, :size], rz[:, size:]
        cand = torch.sigmoid(torch.addcmul(gi[:, 2 * size :], r, gh[:, 2 * size :]).mul_(2.0)).mul_(2.0).sub_(1.0)  # tanh
        return torch.lerp(cand, h, z)  # (1 - z) n + z h

    def filter(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The hidden state after reading observed (E, L, 4) states and (E, L) actions, as ``model.filter``."""
        h = torch.zeros(states.shape[0], self.hidden_size)
        cols = self._action_table[actions]
        for t in range(actions.shape[1]):
            h = self._cell(_inputs(states[:, t].float(), cols[:, t], self.trig), h)
        return h

    def _step(self, s: torch.Tensor, cols: torch.Tensor, hidden: Hidden, out: torch.Tensor) -> Hidden:
        h = torch.zeros(s.shape[0], self.hidden_size) if hidden is None else hidden.float()
        inputs = _inputs(s, cols, self.trig)
        h = self._cell(inputs, h)
        self._decode_into(s, self.head(torch.cat([h, inputs], 1)), out)
        return h


def _linear(weight: torch.Tensor, bias: torch.Tensor) -> nn.Linear:
    layer = nn.Linear(weight.shape[1], weight.shape[0])
    with torch.no_grad():
        layer.weight.copy_(weight)
        layer.bias.copy_(bias)
    return layer


def fused_rollout(model: TransitionModel, dt: float | None = None) -> FusedRollout | None:
    """The fused planning rollout of ``model`` at the step ``dt`` [s] (default: the model's own), or None where
    its configuration has none (plan with ``model.rollout``).

    Covered: every MLP; the NODE with the zero-order-hold, mechanical-prior field, one step of classic RK4
    or the 3/8 rule per step and wrapped outputs (the defaults); every GRU. A dt-input model's dt column
    folds into its first layer. Only on the CPU, where its point (fewer operations) holds, and only for Acrobot
    models: the other plants' models plan through ``model.rollout`` (the fused forms hold Acrobot's layout).
    """
    model.check_dt(dt)
    span = model.dt if dt is None else float(dt)
    if model.codec.feat_mean.device.type != "cpu" or model.codec.plant is not acrobot:
        return None
    if isinstance(model, MLPModel):
        return FusedMLP(model, span)
    if isinstance(model, NODEModel):
        field = getattr(model, "field", None)
        ok = (
            model.action == "zoh" and getattr(field, "mechanical_prior", False) and model.method in _TABLEAUX
            and model.step_size in (None, span) and model.codec.wrap_outputs
        )
        return FusedNODE(model, span) if ok else None
    if isinstance(model, GRUModel):
        return FusedGRU(model, span)
    return None


def true_step(states: torch.Tensor, actions: torch.Tensor, dt: float = acrobot.DT) -> torch.Tensor:
    """One exact Acrobot-v1 step (of ``dt`` [s]) of (K, 4) float64 states under (K,) actions, in NumPy (see ``true_rollout``)."""
    return torch.from_numpy(acrobot.step(states.detach().cpu().numpy().astype(np.float64), actions.detach().cpu().numpy(), dt))


def true_rollout(states: torch.Tensor, actions: torch.Tensor, dt: float = acrobot.DT) -> torch.Tensor:
    """The exact Acrobot-v1 dynamics over (N, H) actions from (N, 4) states, in float64 NumPy.

    NumPy's cost per operation on a few hundred rows is a fraction of torch's, and ``acrobot.step`` on
    arrays is Gymnasium's arithmetic in Gymnasium's order: equal to ``env.step`` to 1e-12, and bit for bit
    on nearly every row (NumPy's vectorised cos/sin can round the last bit unlike its scalar path).
    """
    s = states.detach().cpu().numpy().astype(np.float64)
    a = actions.detach().cpu().numpy()
    out = np.empty((*a.shape, acrobot.STATE_DIM))
    for t in range(a.shape[1]):
        s = acrobot.step(s, a[:, t], dt)
        out[:, t] = s
    return torch.from_numpy(out)


def prefix_tree_rollout(
    step: Callable[[torch.Tensor, torch.Tensor, Hidden], tuple[torch.Tensor, Hidden]],
    starts: torch.Tensor,
    seqs: torch.Tensor,
    hidden: Hidden = None,
    min_rows: int = 8,
    dense_fraction: float = 0.75,
) -> torch.Tensor:
    """Roll out (E, M, H) action sequences from E start states (E, 4), each state computed once per distinct prefix.

    The M sequences of a problem share its start, so at step t the rows that agree on their first t + 1
    actions agree on their state: CEM's samples concentrate, and with the default planner only ~23% of
    the (row, step) pairs are distinct prefixes (measured on a NODE swing-up). Each step runs ``step``
    on the distinct (parent, action) nodes and scatters the result to every row. Once the nodes exceed
    ``dense_fraction`` of the rows, the rest of the horizon runs row by row.

    A node's prediction is a function of its own row only (``min_rows``: fewer rows are padded, as
    ``ModelDynamics.context`` does), so a problem's result does not depend on the others in the batch,
    and the result equals the dense rollout's bit for bit (``tests/test_fused.py``). That holds at 1 or 2
    torch threads (the mpc stage's ``mpc.threads``) and layer widths that are multiples of 32 (the
    defaults): torch's vector loops end a tensor whose size is not with scalar code, and at more threads
    it splits elementwise operations of >= 32,768 elements into chunks with such ends, whose exp or cos
    can round the last bit differently, so a row's result could move with the batch there.
    ``hidden`` (E, ...) is each problem's recurrent state. Returns (E, M, H, 4) states.
    """
    e, m, horizon = seqs.shape
    n = e * m
    acts = seqs.reshape(n, horizon)
    node_of_row = torch.arange(e, device=seqs.device).repeat_interleave(m)  # before step 0: a row's problem
    node_states, node_hidden = starts, hidden
    out = None
    n_nodes = e
    for t in range(horizon):
        key = node_of_row * acrobot.N_ACTIONS + acts[:, t]  # (parent node, action) of each row
        present = torch.zeros(n_nodes * acrobot.N_ACTIONS, dtype=torch.bool, device=seqs.device)
        present[key] = True
        nodes = present.nonzero().squeeze(1)  # the distinct keys, ascending (as torch.unique, without its sort)
        inverse = (present.cumsum(0) - 1)[key]  # each row's node
        k = nodes.shape[0]
        if k > dense_fraction * n and n >= min_rows:  # little left to share: finish row by row
            s = node_states[node_of_row]
            h = None if node_hidden is None else node_hidden[node_of_row]
            for t2 in range(t, horizon):
                s, h = step(s, acts[:, t2], h)
                out = s.new_empty(n, horizon, s.shape[1]) if out is None else out
                out[:, t2] = s
            break
        parent, a = nodes // acrobot.N_ACTIONS, nodes % acrobot.N_ACTIONS
        if k < min_rows:
            pad = torch.zeros(min_rows - k, dtype=parent.dtype, device=parent.device)
            parent, a = torch.cat([parent, pad]), torch.cat([a, pad])
        nxt, nxt_hidden = step(node_states[parent], a, None if node_hidden is None else node_hidden[parent])
        if out is None:
            out = nxt.new_empty(n, horizon, nxt.shape[1])
        out[:, t] = nxt[inverse]
        node_states, node_hidden, node_of_row, n_nodes = nxt, nxt_hidden, inverse, k
    return out.reshape(e, m, horizon, -1)
