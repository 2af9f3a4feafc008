"""Figures of the report, in one style: labelled axes with units, legends, fixed colours per model."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from nodempc import acrobot  # noqa: E402
from nodempc.io import atomic_path  # noqa: E402

COLORS = {"true": "black", "oracle": "black", "gru": "tab:orange", "mlp": "tab:blue", "node": "tab:green", "random": "tab:gray",
          "oracle_report": "tab:brown", "exact_0.01": "tab:purple", "exact_0.0001": "tab:pink"}
STATE_LABELS = (r"$\theta_1$ [rad]", r"$\theta_2$ [rad]", r"$\dot\theta_1$ [rad/s]", r"$\dot\theta_2$ [rad/s]")
plt.rcParams.update({"figure.dpi": 100, "savefig.dpi": 100, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9})


def _color(name: str) -> str:
    return COLORS.get(name, "tab:purple")


def _save(fig: plt.Figure, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)


def loss_curves(curves: Mapping[str, Sequence[tuple[int, float]]], val_curves: Mapping[str, Sequence[tuple[int, float]]], path: str | Path) -> None:
    """Training (thin) and validation (markers) loss against iteration, log scale (the report's Fig. 7)."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for name, curve in curves.items():
        it, loss = np.array(curve).T
        ax.plot(it, loss, color=_color(name), lw=0.8, alpha=0.7, label=f"{name} train")
        if val_curves.get(name):
            vit, vloss = np.array(val_curves[name]).T
            ax.plot(vit, vloss, "o-", color=_color(name), ms=3, label=f"{name} validation")
    ax.set(yscale="log", xlabel="iteration", ylabel="loss (standardised MSE)", title="Learning curves")
    ax.legend(ncol=2, fontsize=8)
    _save(fig, path)


def trajectories(true: np.ndarray, preds: Mapping[str, np.ndarray], title: str, path: str | Path) -> None:
    """Predicted against true trajectories of the 4 states over the horizon (the report's Fig. 8)."""
    steps = np.arange(true.shape[0])
    fig, axes = plt.subplots(2, 2, figsize=(9, 5.5), sharex=True)
    for i, ax in enumerate(axes.flat):
        ax.plot(steps, true[:, i], color="black", lw=2, label="true")
        for name, pred in preds.items():
            ax.plot(steps, pred[:, i], color=_color(name), lw=1.2, ls="--", label=name)
        ax.set_ylabel(STATE_LABELS[i])
    for ax in axes[1]:
        ax.set_xlabel(f"step (dt = {acrobot.DT} s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title)
    _save(fig, path)


def error_vs_step(curves: Mapping[str, Mapping[str, np.ndarray]], threshold: float, path: str | Path) -> None:
    """Median angle error against step, one panel per evaluation set; bands span the seeds.

    Args:
        curves: {set: {model: (seeds, T + 1) median error per step}}.
    """
    fig, axes = plt.subplots(1, len(curves), figsize=(4.2 * len(curves), 3.4), squeeze=False, sharey=True)
    for ax, (set_name, by_model) in zip(axes[0], curves.items(), strict=True):
        for name, per_seed in by_model.items():
            per_seed = np.atleast_2d(per_seed)
            steps = np.arange(per_seed.shape[1])
            style = {"color": _color(name), "ls": ":" if name.startswith("exact") else "-"}
            ax.plot(steps[1:], np.median(per_seed, 0)[1:], label=name, **style)
            if per_seed.shape[0] > 1:
                ax.fill_between(steps[1:], per_seed.min(0)[1:], per_seed.max(0)[1:], color=style["color"], alpha=0.2)
        ax.axhline(threshold, color="red", lw=0.8, ls="--", label=f"{threshold} rad")
        ax.set(yscale="log", xlabel=f"prediction step (dt = {acrobot.DT} s)", title=set_name)
    axes[0, 0].set_ylabel("median larger angle error [rad]")
    axes[0, -1].legend(fontsize=7)
    _save(fig, path)


def tip_heights(tips: Mapping[str, Sequence[np.ndarray]], path: str | Path) -> None:
    """Tip height against time for each controller (thin: every episode; thick: the first)."""
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for name, runs in tips.items():
        for j, tip in enumerate(runs):
            t = np.arange(len(tip)) * acrobot.DT
            ax.plot(t, tip, color=_color(name), lw=1.6 if j == 0 else 0.5, alpha=1.0 if j == 0 else 0.35, label=name if j == 0 else None)
    ax.axhline(1.0, color="red", ls="--", lw=0.8, label="goal line")
    ax.set(xlabel="time [s]", ylabel="tip height [m]", title="Swing-up: tip height", ylim=(-2.05, 2.05))
    ax.legend(fontsize=8, ncol=3)
    _save(fig, path)


def mpc_summary(summary: Mapping[str, Mapping[str, object]], path: str | Path) -> None:
    """Success rate and mean steps to the line per controller, with 95% intervals."""
    names = list(summary)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(8, 3.2))
    x = np.arange(len(names))
    sr = np.array([summary[n]["success_rate"] for n in names], dtype=float)
    sr_ci = np.array([summary[n]["success_rate_ci95"] for n in names], dtype=float)
    ax1.bar(x, sr, color=[_color(n) for n in names], yerr=[sr - sr_ci[:, 0], sr_ci[:, 1] - sr], capsize=3, ecolor="tab:red")
    ax1.set(xticks=x, xticklabels=names, ylabel="success rate", ylim=(0, 1.05), title="Reached the line (95% Wilson interval)")
    steps = np.array([summary[n]["mean_steps"] for n in names], dtype=float)
    st_ci = np.array([summary[n]["mean_steps_ci95"] for n in names], dtype=float)
    ax2.bar(x, steps, color=[_color(n) for n in names], yerr=[steps - st_ci[:, 0], st_ci[:, 1] - steps], capsize=3, ecolor="tab:red")
    ax2.set(xticks=x, xticklabels=names, ylabel=f"steps per episode (dt = {acrobot.DT} s)", title="Steps to the line (cap = never reached)")
    for ax in (ax1, ax2):
        ax.tick_params(axis="x", labelrotation=30)
        for label in ax.get_xticklabels():
            label.set_horizontalalignment("right")
    _save(fig, path)
