"""Figures of the report, in one style: labelled axes with units, legends, fixed colours per model."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from nodempc.io import atomic_path  # noqa: E402
from nodempc.plants import acrobot  # noqa: E402

COLORS = {"true": "black", "oracle": "black", "gru": "tab:orange", "mlp": "tab:blue", "node": "tab:green", "random": "tab:gray",
          "oracle_report": "tab:brown", "exact_0.01": "tab:purple", "exact_0.0001": "tab:pink"}
GOAL_HEIGHT = 1.0  # [m] Acrobot-v1 ends an episode once the tip is above this line (acrobot.is_terminal)
STATE_LABELS = (r"$\theta_1$ [rad]", r"$\theta_2$ [rad]", r"$\dot\theta_1$ [rad/s]", r"$\dot\theta_2$ [rad/s]")
plt.rcParams.update({"figure.dpi": 100, "savefig.dpi": 100, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9})


def _color(name: str) -> str:
    """A controller's colour; ``<name>@<cost>`` (the same controller under another cost) shares ``name``'s."""
    return COLORS.get(name, COLORS.get(name.partition("@")[0], "tab:purple"))


def _line_style(name: str) -> dict[str, str]:
    """Colour and line style: dashed for ``<name>@<cost>`` variants."""
    return {"color": _color(name), "ls": "--" if "@" in name else "-"}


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


def _break_at_wraps(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T,) samples of a wrapped angle -> the same with NaN inserted between samples more than pi apart."""
    jumps = np.flatnonzero(np.abs(np.diff(y)) > np.pi) + 1
    return np.insert(x.astype(float), jumps, np.nan), np.insert(y.astype(float), jumps, np.nan)


def trajectories(true: np.ndarray, preds: Mapping[str, np.ndarray], title: str, path: str | Path) -> None:
    """Predicted against true trajectories of the 4 states over the horizon (the report's Fig. 8).

    Args:
        true: (T + 1, 4) true states from one start.
        preds: {model: (T + 1, 4) its open-loop prediction}.
    """
    steps = np.arange(true.shape[0])
    fig, axes = plt.subplots(2, 2, figsize=(9, 5.5), sharex=True)
    for i, ax in enumerate(axes.flat):
        # Angles are wrapped to [-pi, pi): the line breaks where a wrap jumps, rather than crossing the panel.
        draw = (lambda y: _break_at_wraps(steps, y)) if i < 2 else (lambda y: (steps, y))
        ax.plot(*draw(true[:, i]), color="black", lw=2, label="true")
        for name, pred in preds.items():
            ax.plot(*draw(pred[:, i]), color=_color(name), lw=1.2, ls="--", label=name)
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


def _reached(tip: np.ndarray) -> bool:
    """An episode reached the line when its last tip height is above it (Acrobot-v1 ends it there)."""
    return bool(tip[-1] > GOAL_HEIGHT)


def _episode_lines(ax: plt.Axes, name: str, runs: Sequence[np.ndarray]) -> None:
    """Every episode of a controller as a thin line, fainter the more there are; one legend entry."""
    alpha = float(np.clip(3.0 / len(runs), 0.12, 0.9))
    for tip in runs:
        ax.plot(np.arange(len(tip)) * acrobot.DT, tip, lw=0.6, alpha=alpha, **_line_style(name))
    ax.plot([], [], lw=1.6, label=f"{name} ({len(runs)})", **_line_style(name))


def tip_heights(tips: Mapping[str, Sequence[np.ndarray]], path: str | Path) -> None:
    """Tip height against time of every episode of every controller.

    Left: all controllers over the whole episode. Right (when any controller reaches the line in most
    of its episodes): those controllers only, over 1.5 times their longest successful episode, where
    the swing-ups differ.

    Args:
        tips: {controller: [(T_i + 1,) tip height of episode i]}; ``<name>@<cost>`` keys are dashed.
    """
    good = {n: r for n, r in tips.items() if r and np.mean([_reached(t) for t in r]) >= 0.5}
    fig, axes = plt.subplots(1, 2 if good else 1, figsize=(12 if good else 7, 3.8), squeeze=False)
    full = axes[0, 0]
    for name, runs in tips.items():
        if runs:
            _episode_lines(full, name, runs)
    full.set(title="Swing-up: tip height, every episode")
    if good:
        zoom = axes[0, 1]
        for name, runs in good.items():
            _episode_lines(zoom, name, runs)
        longest = max(len(t) for runs in good.values() for t in runs if _reached(t)) - 1
        zoom.set(xlim=(0, 1.5 * longest * acrobot.DT), title="Controllers that reach the line in most episodes")
    for ax in axes[0]:
        ax.axhline(GOAL_HEIGHT, color="red", ls="--", lw=0.8, label="goal line")
        ax.set(xlabel="time [s]", ylabel="tip height [m]", ylim=(-2.05, 2.05))
        ax.legend(fontsize=7, ncol=2, loc="lower right")
    _save(fig, path)


def mpc_summary(summary: Mapping[str, Mapping[str, object]], path: str | Path) -> None:
    """Success rate and mean steps to the line per controller, with 95% intervals (hatched: ``<name>@<cost>``).

    Args:
        summary: {controller: metrics/mpc.json entry with success_rate, mean_steps and their ``_ci95``}.
    """
    names = list(summary)
    fig, axes = plt.subplots(1, 2, figsize=(max(8.0, 0.9 * len(names)), 3.2))
    x = np.arange(len(names))
    panels = (("success_rate", "success rate", "Reached the line (95% Wilson interval)"),
              ("mean_steps", f"steps per episode (dt = {acrobot.DT} s)", "Steps to the line (cap = never reached)"))
    for ax, (key, ylabel, title) in zip(axes, panels, strict=True):
        value = np.array([summary[n][key] for n in names], dtype=float)
        ci = np.array([summary[n][f"{key}_ci95"] for n in names], dtype=float)
        # Clipped at 0: a Wilson bound of a 100% rate can round a hair below the rate itself.
        yerr = np.clip([value - ci[:, 0], ci[:, 1] - value], 0.0, None)
        ax.bar(x, value, color=[_color(n) for n in names], yerr=yerr, capsize=3,
               ecolor="tab:red")
        for bar, name in zip(ax.patches, names, strict=True):
            bar.set_hatch("//" if "@" in name else None)
        ax.set(xticks=x, xticklabels=names, ylabel=ylabel, title=title)
        ax.tick_params(axis="x", labelrotation=30)
        for label in ax.get_xticklabels():
            label.set_horizontalalignment("right")
    axes[0].set_ylim(0, 1.05)
    _save(fig, path)


def _dt_alpha(dts: Sequence[str], key: str) -> float:
    """Line shade of a step among ``dts`` (sorted by value): the finest step palest."""
    order = sorted(dts, key=float)
    return 0.35 + 0.65 * order.index(key) / max(1, len(order) - 1)


def error_vs_time(curves: Mapping[str, Mapping[str, np.ndarray]], threshold: float, path: str | Path) -> None:
    """Median angle error against time [s] for each (model, query step dt), one panel per set (stage horizon_dt).

    Args:
        curves: {set: {"<model>@<dt>": (2, P) time and error}}; the model ``plant`` is the plant at dt
            against the exact flow (dotted).
    """
    fig, axes = plt.subplots(1, len(curves), figsize=(4.4 * len(curves), 3.6), squeeze=False, sharey=True)
    for ax, (set_name, by_key) in zip(axes[0], curves.items(), strict=True):
        dts = sorted({k.partition("@")[2] for k in by_key}, key=float)
        for key, (t, err) in by_key.items():
            name, _, dt = key.partition("@")
            ls = ":" if name == "plant" else ("-" if float(dt) == acrobot.DT else "--")
            ax.plot(t[1:], np.maximum(err[1:], 1e-12), color=_color(name) if name != "plant" else "tab:gray", ls=ls,
                    alpha=_dt_alpha(dts, dt), lw=1.0, label=f"{name} @ {dt} s")
        ax.axhline(threshold, color="red", lw=0.8, ls="--")
        ax.set(yscale="log", xlabel="time [s]", title=f"{set_name} (random action every step)")
    axes[0, 0].set_ylabel("median larger angle error [rad]")
    axes[0, -1].legend(fontsize=6, ncol=2)
    _save(fig, path)


def valid_horizon_vs_dt(results: Mapping[str, Mapping[str, Mapping[str, Mapping[str, float]]]], path: str | Path,
                        keys: Sequence[str] = ("valid_horizon_s", "valid_horizon_s_held")) -> None:
    """Valid horizon [s] against the query step dt, one panel per set, a line per model (n/a steps left out).

    Solid: random actions every step; dashed: the 0.2 s signal held. The plant row is the plant at dt
    against the exact flow (gray).
    """
    sets = list(next(iter(results.values())))
    fig, axes = plt.subplots(1, len(sets), figsize=(4.2 * len(sets), 3.4), squeeze=False, sharey=True)
    for ax, set_name in zip(axes[0], sets, strict=True):
        for name, by_set in results.items():
            by_dt = by_set[set_name]
            for key, ls in zip(keys, ("-", "--"), strict=False):
                metric = f"{key.replace('valid_horizon_s', 'valid_horizon_s_exact')}" if name == "plant" else key
                pts = sorted((float(d), m[metric]) for d, m in by_dt.items() if metric in m)
                if pts:
                    x, y = np.array(pts).T
                    ax.plot(x, y, marker="o", ms=3, ls=ls, color=_color(name) if name != "plant" else "tab:gray",
                            label=f"{name}{' (vs exact flow)' if name == 'plant' else ''}{', held 0.2 s' if ls == '--' else ''}")
        ax.axvline(acrobot.DT, color="black", lw=0.6, ls=":")
        ticks = sorted({float(d) for by_set in results.values() for d in by_set[set_name]})
        ax.set(xscale="log", xlabel="query step dt [s]", title=set_name)
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
        ax.minorticks_off()
    axes[0, 0].set_ylabel("valid horizon [s] (median over starts)")
    axes[0, -1].legend(fontsize=6)
    _save(fig, path)


def rates_summary(results: Mapping[str, Mapping[str, Mapping]], path: str | Path) -> None:
    """Success rate and mean seconds to the line of each controller at each control step (stage rates); n/a left out."""
    rates = list(results)
    names = list(dict.fromkeys(n for by in results.values() for n in by))
    fig, axes = plt.subplots(1, 2, figsize=(8.5, 3.2))
    width = 0.8 / max(1, len(rates))
    for j, rate in enumerate(rates):
        for i, name in enumerate(names):
            r = results[rate].get(name, {})
            x = i + (j - (len(rates) - 1) / 2) * width
            if not r.get("answers"):
                axes[0].text(x, 0.02, "n/a", ha="center", fontsize=6, rotation=90)
                continue
            for ax, key in zip(axes, ("success_rate", "mean_seconds"), strict=True):
                lo, hi = r[f"{key}_ci95"]
                ax.bar(x, r[key], width, color=_color(name), alpha=_dt_alpha(rates, rate), edgecolor="black", lw=0.4,
                       yerr=[[max(0.0, r[key] - lo)], [max(0.0, hi - r[key])]], capsize=2, ecolor="tab:red",
                       label=f"{rate} s" if i == 0 and ax is axes[0] else None)
    for ax, (ylabel, title) in zip(axes, (("success rate", "Reached the line (95% Wilson)"),
                                           ("seconds per episode", "Time to the line [s] (cap = never)")), strict=True):
        ax.set(xticks=np.arange(len(names)), xticklabels=names, ylabel=ylabel, title=title)
    axes[0].set_ylim(0, 1.05)
    axes[0].legend(title="control step (shade)", fontsize=7)
    _save(fig, path)


def value_vs_steps_to_go(runs: Mapping[str, Sequence[tuple[np.ndarray, np.ndarray]]], path: str | Path) -> None:
    """The learned value against the steps each episode actually took from there: one panel per controller,
    one point per visited state (``runs``: name -> [(steps to go (T,), predicted (T,)), ...]); the diagonal is exact."""
    fig, axes = plt.subplots(1, len(runs), figsize=(4.2 * len(runs), 3.8), squeeze=False)
    for ax, (name, pairs) in zip(axes[0], runs.items(), strict=True):
        actual = np.concatenate([a for a, _ in pairs]) if pairs else np.zeros(0)
        pred = np.concatenate([p for _, p in pairs]) if pairs else np.zeros(0)
        ax.scatter(actual, pred, s=3, alpha=0.3, color=_color(name.split("@")[0]))
        top = float(max(actual.max(initial=1), pred.max(initial=1)))
        ax.plot([0, top], [0, top], color="gray", lw=0.8, ls="--")
        rms = float(np.sqrt(np.mean((pred - actual) ** 2))) if len(actual) else float("nan")
        ax.set(xlabel="steps the episode still took", ylabel="learned value V [steps]", title=f"{name} (RMS {rms:.1f} steps)")
    _save(fig, path)


def task_traces(traces: Mapping[str, tuple[str, str, float, Sequence[np.ndarray]]], path: str | Path) -> None:
    """One panel per task: its figure of merit against time in every episode of one controller, and the goal.

    Args:
        traces: {task: (controller, y label, goal value, [(T_i + 1,) values of episode i])}.
    """
    n = len(traces)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, (task, (name, label, goal, runs)) in zip(axes.flat, traces.items(), strict=False):
        alpha = float(np.clip(3.0 / max(len(runs), 1), 0.15, 0.9))
        for y in runs:
            ax.plot(np.arange(len(y)) * acrobot.DT, y, lw=0.7, alpha=alpha, color=_color(name))
        ax.axhline(goal, color="red", ls="--", lw=0.8, label=f"goal {goal:g}")
        ax.set(title=f"{task}: {name}, {len(runs)} episodes", xlabel="time [s]", ylabel=label)
        ax.legend(fontsize=7, loc="best")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.tight_layout()
    _save(fig, path)


def plant_summary(summary: Mapping[str, Mapping[str, object]], plant: str, path: str | Path) -> None:
    """Another plant's controllers: success rate (its own test) and mean return, with 95% intervals."""
    names = list(summary)
    fig, axes = plt.subplots(1, 2, figsize=(max(8.0, 1.1 * len(names)), 3.2))
    x = np.arange(len(names))
    for ax, (key, ylabel) in zip(axes, (("success_rate", "success rate"), ("mean_return", "mean return")), strict=True):
        value = np.array([summary[n][key] for n in names], dtype=float)
        ci = np.array([summary[n].get(f"{key}_ci95") or [v, v] for n, v in zip(names, value, strict=True)], dtype=float)
        ax.bar(x, value, color=[_color(n) for n in names], yerr=np.clip([value - ci[:, 0], ci[:, 1] - value], 0.0, None), capsize=3,
               ecolor="tab:red")
        ax.set(xticks=x, xticklabels=names, ylabel=ylabel, title=f"{plant}: {ylabel} (95% interval)")
    axes[0].set_ylim(0, 1.05)
    _save(fig, path)


def plant_horizons(rows: Mapping[str, Mapping[str, Any]], plant: str, unit: str, path: str | Path) -> None:
    """Another plant's valid horizon per model: each model seed's median over the starts (dots), their mean (bar)."""
    names = list(rows)
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(names)), 3.2))
    for i, name in enumerate(names):
        per_seed = np.asarray(rows[name]["valid_horizon_s_per_seed"], dtype=float)
        ax.bar(i, per_seed.mean(), color=_color(name), alpha=0.6)
        ax.plot(np.full(len(per_seed), i), per_seed, "k.", ms=6)
    ax.set(xticks=np.arange(len(names)), xticklabels=names, ylabel=f"valid horizon [{unit}]",
           title=f"{plant}: open-loop prediction along the oracle's episodes")
    _save(fig, path)
