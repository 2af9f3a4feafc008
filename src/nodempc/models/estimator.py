"""The reference for hidden states: the true dynamics with a least-squares state estimate (moving-horizon estimation).

What a known model buys when the state is not given. The belief is the current state x_t, the one whose flow
through the true Acrobot-v1 dynamics, run backwards through the executed actions, best explains the last
``context`` observations (the squared error of their cos/sin and, where observed, velocity channels). It is
found by Levenberg-Marquardt from a finite-difference guess (the last observed angles, velocities from the two
last observed steps), with a weak pull towards that guess so that what the window cannot tell (velocities after
one observation) stays at it. Planning then rolls the estimate out with the true dynamics: ``predict`` is the
plant's own map, no learning anywhere.
"""

from __future__ import annotations

import torch

from nodempc.models.belief import BeliefModel
from nodempc.plants import acrobot

_TORQUES = torch.tensor(acrobot.TORQUES, dtype=torch.float64)
_EPS = 1e-6  # finite-difference step of the Jacobian


def _features(states: torch.Tensor, dim: int) -> torch.Tensor:
    th1, th2 = states[..., 0], states[..., 1]
    cols = [torch.cos(th1), torch.sin(th1), torch.cos(th2), torch.sin(th2)]
    if dim == 6:
        cols += [states[..., 2], states[..., 3]]
    return torch.stack(cols, -1)


class Estimator(BeliefModel):
    """True dynamics + least-squares estimate of the current state over the last ``context`` observations.

    Args:
        obs_dim: 4 (angles) or 6 (with velocities).
        context: the estimation window [steps].
        iterations: Levenberg-Marquardt iterations.
        prior: weight of the pull towards the guess (relative to one observation channel's squared error).
    """

    def __init__(self, obs_dim: int, context: int = 8, iterations: int = 8, prior: float = 1e-3) -> None:
        super().__init__(obs_dim, context)
        self.iterations, self.prior = iterations, prior

    def _guess(self, obs: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(B, 4) the current state from the last observed angles, finite-difference velocities, flowed to the present."""
        b, length = mask.shape
        steps = torch.arange(length, device=mask.device).expand(b, -1)
        # (B,) the last observed step; in a window with none (possible mid-episode, not from a reset) the filled zeros give
        # the angles 0: the guess is hanging, and only the prior shapes the estimate
        last = torch.where(mask, steps, -1).max(1).values
        before = torch.where(mask & (steps < last[:, None]), steps, -1).max(1).values  # (B,) the one before it, or -1
        rows = torch.arange(b, device=mask.device)
        th = torch.atan2(obs[rows, last][:, [1, 3]], obs[rows, last][:, [0, 2]])  # (B, 2)
        if self.obs_dim == 6:
            vel = obs[rows, last][:, 4:6]
        else:
            prev = before.clamp_min(0)
            th_prev = torch.atan2(obs[rows, prev][:, [1, 3]], obs[rows, prev][:, [0, 2]])
            gap = ((last - before).clamp_min(1) * self.dt)[:, None]
            vel = torch.where((before >= 0)[:, None], acrobot.wrap_angle(th - th_prev) / gap, torch.zeros_like(th))
        x = torch.cat([th, vel], -1).nan_to_num()
        for t in range(length - 1):  # flow each row from its last observed step to the present
            moved = acrobot.step(x, actions[:, t])
            x = torch.where((t >= last)[:, None], moved, x)
        return x

    def _residuals(self, x: torch.Tensor, obs: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor, guess: torch.Tensor) -> torch.Tensor:
        """(B, L * D + 4) weighted residuals of current states x (B, 4), flowed backwards through the window."""
        length = mask.shape[1]
        res, state = [], x
        for t in range(length - 1, -1, -1):
            res.append(torch.where(mask[:, t, None], _features(state, self.obs_dim) - obs[:, t].nan_to_num(), torch.zeros((), dtype=x.dtype)))
            if t > 0:
                state = acrobot.rk4_step(state, _TORQUES[actions[:, t - 1]], -self.dt)
                state = torch.cat([acrobot.wrap_angle(state[:, :2]), state[:, 2:]], -1)
        delta = torch.cat([acrobot.wrap_angle(x[:, :2] - guess[:, :2]), x[:, 2:] - guess[:, 2:]], -1)
        return torch.cat([*res, self.prior**0.5 * delta], -1)

    @torch.no_grad()
    def filter(self, obs: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        obs, actions = obs.to(torch.float64), actions.long()
        actions = actions[:, -(self.context - 1) :] if self.context > 1 else actions[:, :0]
        obs, mask = obs[:, -self.context :], mask[:, -self.context :]
        b = obs.shape[0]
        guess = self._guess(obs, mask, actions)
        x, lam = guess.clone(), torch.full((b,), 1e-2, dtype=torch.float64)
        eye = torch.eye(4, dtype=torch.float64)
        r = self._residuals(x, obs, mask, actions, guess)
        cost = (r**2).sum(1)
        rep = lambda t: t.repeat(5, *([1] * (t.ndim - 1)))  # noqa: E731  (B, ...) -> (5B, ...)
        for _ in range(self.iterations):
            probe = rep(x) + torch.cat([torch.zeros(1, 4, dtype=torch.float64), _EPS * eye]).repeat_interleave(b, 0)
            rr = self._residuals(probe, rep(obs), rep(mask), rep(actions), rep(guess)).reshape(5, b, -1)
            jac = ((rr[1:] - rr[:1]) / _EPS).permute(1, 2, 0)  # (B, R, 4)
            jtj, jtr = jac.transpose(1, 2) @ jac, (jac.transpose(1, 2) @ r[..., None])[..., 0]
            step = torch.linalg.solve(jtj + lam[:, None, None] * (eye + torch.diag_embed(torch.diagonal(jtj, dim1=1, dim2=2))), -jtr)
            x_new = x + step
            r_new = self._residuals(x_new, obs, mask, actions, guess)
            cost_new = (r_new**2).sum(1)
            better = torch.isfinite(cost_new) & (cost_new < cost)
            x = torch.where(better[:, None], x_new, x)
            r = torch.where(better[:, None], r_new, r)
            cost = torch.where(better, cost_new, cost)
            lam = torch.where(better, lam / 3, lam * 10).clamp(1e-9, 1e9)
        return acrobot.wrap_and_clip(x)

    @torch.no_grad()
    def predict(self, belief: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x, outs = belief.to(torch.float64), []
        for t in range(actions.shape[1]):
            x = acrobot.step(x, actions[:, t])
            outs.append(_features(x, self.obs_dim))
        return torch.stack(outs, 1).float()

    def reconstruct(self, belief: torch.Tensor) -> torch.Tensor:
        return _features(belief.to(torch.float64), self.obs_dim).float()
