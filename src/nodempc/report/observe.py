"""The report's hidden-state section: the observe study (presets/results/observe.json) and its figures, shown once run."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from nodempc.observation import ObservationModel
from nodempc.provenance import is_stale
from nodempc.report.tables import table

CONTROLLERS = ("gru", "latent_ode", "mlp_stack", "estimator")
LABELS = {"gru": "GRU (dt input)", "latent_ode": "latent ODE", "mlp_stack": "MLP on a stack", "estimator": "true dynamics + estimator"}


def conditions(observe: Mapping[str, Any]) -> dict[str, Any]:
    """The condition entries of observe.json (its keys named ``<kind>[-drop<p>][-noise<std>]``), in the file's order."""
    out = {}
    for key, value in observe.items():
        try:
            ObservationModel.from_name(key)
        except ValueError:
            continue
        out[key] = value
    return out


def control_cell(d: Mapping[str, Any] | None) -> str:
    if not d or "success_rate" not in d:
        return "-"
    lo, hi = d["mean_steps_ci95"]
    return f"{d['success_rate']:.0%}, {d['mean_steps']:.1f} [{lo:.1f}, {hi:.1f}]"


def _vh_cell(d: Mapping[str, Any] | None) -> str:
    if not d or "valid_horizon_s" not in d:
        return "-"
    seeds = d.get("valid_horizon_s_per_seed", [])
    spread = f" ({min(seeds):.1f}-{max(seeds):.1f})" if len(seeds) > 1 else ""
    censored = d.get("valid_horizon_censored", 0.0)
    return f"{d['valid_horizon_s']:.1f} s{spread}" + (f", {censored:.0%} at the cap" if censored > 0 else "")


def _source(observe: Mapping[str, Any], folder: str) -> str:
    prov = observe.get("provenance", {})
    stale = is_stale(prov)
    state = f"**stale**: {stale}" if stale else "current"
    return (f"Source: [`presets/results/observe.json`]({os.path.join(folder, 'observe.json')}) (`{prov.get('entry')}` at "
            f"`{str(prov.get('commit'))[:8]}`{', uncommitted changes' if prov.get('dirty') else ''}; {state}).")


def _threshold(observe: Mapping[str, Any]) -> str:
    """The valid horizon's threshold the study ran with (params' ``horizon.threshold``, recorded in its provenance)."""
    t = observe.get("provenance", {}).get("params", {}).get("threshold")
    return f"{t:g} rad" if isinstance(t, int | float) else "params' `horizon.threshold`"


def section(observe: Mapping[str, Any] | None, figures: str) -> list[str]:
    """Markdown lines of the section (empty when the study has not been run); ``figures``: its folder (presets/results) relative
    to the report."""
    if not observe:
        return []
    cond = conditions(observe)
    control = [c for c in cond if any("success_rate" in cond[c].get(m, {}) for m in CONTROLLERS)]
    lines = ["## When the state is hidden: angles only, noisy and missing observations", "",
             "The observe study (`python -m nodempc.studies.observe run`, `presets/results/observe.json`): models that infer the "
             "state from the observation history, trained once per observation kind (every drop and noise level from the same "
             "models), against the true dynamics with a least-squares state estimate. Every controller plans with the same cost "
             "from predicted angles only (`knows: shaping`), the `state` condition too.", "",
             "**Control** (success, mean steps [95% CI over episodes, each averaged over the model seeds]):", ""]
    rows = [[c, *[control_cell(cond[c].get(m)) for m in CONTROLLERS]] for c in control]
    lines += [table(["condition", *[LABELS[m] for m in CONTROLLERS]], rows), ""]
    lines += ["**Valid horizon** of open-loop prediction from a history window, on the held-out episodes of the "
              f"`energy_bounded` starts, until the mean angle error passes {_threshold(observe)} (median over starts, mean over model seeds, "
              "(min-max of the seeds); \"at the cap\": the fraction of starts still valid at the last predicted step, whose horizon "
              "is longer than shown):", ""]
    rows = [[c, *[_vh_cell(cond[c].get(m)) for m in CONTROLLERS]] for c in cond]
    lines += [table(["condition", *[LABELS[m] for m in CONTROLLERS]], rows), ""]
    vs = observe.get("valid_horizon_vs_latent_ode", {})
    verdicts = [f"{c}: vs {o} {d['verdict']} ({d['mean_diff']:+.1f} steps)" for c, by in vs.items() for o, d in by.items()
                if "verdict" in d and "mean_diff" in d]
    if verdicts:
        lines += ["Latent ODE against the others, seed level, Holm over the table: " + "; ".join(verdicts) + ".", ""]
    for name, alt in (("observe.png", "success and steps per condition"), ("observe-belief.png", "belief against the truth")):
        lines.append(f"![{alt}]({os.path.join(figures, name)})")
    return [*lines, "", _source(observe, figures), ""]


def summary_figure(observe: Mapping[str, Any], path: Path) -> None:
    """Success rate and mean steps of each controller per control condition."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cond = conditions(observe)
    control = [c for c in cond if any("success_rate" in cond[c].get(m, {}) for m in CONTROLLERS)]
    if not control:
        return
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    width = 0.8 / len(CONTROLLERS)
    x = np.arange(len(control))
    for j, m in enumerate(CONTROLLERS):
        sr = [cond[c].get(m, {}).get("success_rate", np.nan) for c in control]
        st = [cond[c].get(m, {}).get("mean_steps", np.nan) for c in control]
        axes[0].bar(x + j * width, sr, width, label=LABELS[m])
        axes[1].bar(x + j * width, st, width, label=LABELS[m])
    for ax, title in zip(axes, ("success rate", "mean steps to the line (cap 500)"), strict=True):
        ax.set_xticks(x + 0.4 - width / 2, control, rotation=20, fontsize=8)
        ax.set_title(title)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def belief_figure(traces: Mapping[str, Mapping[str, np.ndarray]], truth: np.ndarray, condition: str, path: Path) -> None:
    """Each model's estimate of th1, th2 (reconstructed) and their velocities (one-step prediction minus reconstruction, over
    dt) along one held-out episode, against the true state; ``traces``: model -> {"angles": (T, 2), "velocities": (T, 2)}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    t = np.arange(len(truth))
    names = ("th1 [rad]", "th2 [rad]", "dth1 [rad/s]", "dth2 [rad/s]")
    for k, ax in enumerate(axes):
        ax.plot(t, truth[:, k], color="black", lw=2, label="true")
        for m, tr in traces.items():
            est = tr["angles"][:, k] if k < 2 else tr["velocities"][:, k - 2]
            ax.plot(t[: len(est)], est, lw=1, label=LABELS.get(m, m))
        ax.set_ylabel(names[k], fontsize=8)
    axes[0].legend(fontsize=7, ncol=5)
    axes[0].set_title(f"belief against the truth, one held-out episode, {condition}")
    axes[-1].set_xlabel("step (0.2 s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
