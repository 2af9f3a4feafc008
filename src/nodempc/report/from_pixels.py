"""The report's from-pixels section: the pixels study (presets/results/pixels.json) and its figures, shown once run.

Every number is read from the study's summary; the section says where a target of the study (docs/pixels.md) is met and by how much
it falls short where it is not. Not imported by the study itself (``nodempc.report.pixels`` draws its figures), so
that the report can change without staling the study's result.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

from nodempc.provenance import is_stale
from nodempc.report.tables import ci_cell, table
from nodempc.report.tables import fmt_or_dash as _f
from nodempc.report.tables import verdict as _verdict

MODELS = ("latent_ode", "gru", "mlp_stack")
LABELS = {"latent_ode": "latent ODE", "gru": "GRU", "mlp_stack": "MLP on a frame stack"}
SUCCESS_TARGET = 0.9  # swing-ups from pixels with the best model, no true state in the planner (the study's target, docs/pixels.md)


def _label(key: str) -> str:
    model, _, cost = key.partition("@")
    return LABELS.get(model, model) + (f" ({cost})" if cost else "")


def controllers(pixels: Mapping[str, Any]) -> list[str]:
    """The controller entries of pixels.json (``<model>`` for the headline cost, ``<model>@<cost>`` else), in the file's order."""
    return [k for k, v in pixels.items() if isinstance(v, Mapping) and "success_rate" in v]


def _source(pixels: Mapping[str, Any], folder: str) -> str:
    prov = pixels.get("provenance", {})
    stale = is_stale(prov)
    state = f"**stale**: {stale}" if stale else "current"
    return (f"Source: [`presets/results/pixels.json`]({os.path.join(folder, 'pixels.json')}) (`{prov.get('entry')}` at "
            f"`{str(prov.get('commit'))[:8]}`{', uncommitted changes' if prov.get('dirty') else ''}; {state}).")


def _latency_source(latency: Mapping[str, Any] | None, bench: str) -> str:
    if not latency:
        return "not measured: `benchmarks/pixels_latency.py`"
    stale = is_stale(latency.get("provenance"))
    state = f"**stale**: {stale}" if stale else "current"
    return (f"[`benchmarks/pixels_latency.json`]({os.path.join(bench, 'pixels_latency.json')}), {latency.get('threads')} torch thread, "
            f"episodes {latency.get('episode_seeds')} of the tuning seeds; {state}")


def _hours(seconds: float | None) -> str:
    if seconds is None or math.isnan(seconds):
        return "-"
    return f"{seconds / 3600:.2f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def targets(pixels: Mapping[str, Any]) -> list[str]:
    """One bullet per target of the study (docs/pixels.md): met, or short by how much."""
    out = []
    t = pixels.get("targets", {})
    s = t.get("swing_up_from_pixels")
    if s:
        gap = "" if s["met"] else f", {SUCCESS_TARGET - s['success_rate']:.0%} short"
        out.append(f"- Swing-up from pixels in >= {SUCCESS_TARGET:.0%} of episodes with the best model, the planner knowing the "
                   f"{s['knows']} only: {_label(s['model'])} {s['success_rate']:.0%} (**{'met' if s['met'] else 'not met'}**{gap}).")
    w = t.get("whole_study")
    if w:
        cached = f"; reused from the cache: {', '.join(w['cached'])}" if w.get("cached") else ""
        limit = _hours(w.get("limit_seconds"))
        out.append(f"- The whole study in <= {limit} ({w.get('jobs', '?')} worker processes; the frames stage's render on "
                   f"{w.get('render_workers') or '?'}): {_hours(w['seconds'])} (**{'met' if w['met'] else 'not met'}**{cached}).")
    return out


def positives(frames: Mapping[str, Any]) -> str:
    """Where the termination head's positive examples come from: the training episodes that reach the line, by start
    distribution (the frames stage's counts, copied into pixels.json's ``frames.by_start``)."""
    terminal = frames.get("terminal_episodes", {})
    text = f"Its positives come from {terminal.get('train', 0)} of {frames.get('train_episodes')} training episodes"
    by = frames.get("by_start") or {}
    kinds = sorted(k.removeprefix("episodes_") for k in by if k.startswith("episodes_"))
    if not kinds:
        return text + "."
    parts = [f"{by.get(f'terminal_episodes_{k}', 0)} of the {by[f'episodes_{k}']} from `{k}` starts" for k in kinds]
    return text + ": " + ", ".join(parts) + " (`reset`: Gymnasium's own; `energy_bounded`: set in the simulator)."


def state_models(horizon: Mapping[str, Any] | None, observe: Mapping[str, Any] | None, dt: float, cap_steps: int | None) -> str:
    """The valid horizons of the models that see more than frames, for scale: the pipeline's state models by start set
    (metrics/horizon.json, steps) and the hidden-state study's from angles alone (observe.json, condition ``angles``)."""
    parts = []
    sets = ("reset", "energy_bounded")
    rows = {m: h for m, h in (horizon or {}).items() if isinstance(h, Mapping) and all(isinstance(h.get(k), Mapping) for k in sets)}
    for k in sets:
        vals = [rows[m][k]["valid_horizon"] for m in rows if "valid_horizon" in rows[m][k]]
        if vals:
            span = f"{min(vals) * dt:.1f}" + (f"-{max(vals) * dt:.1f}" if max(vals) > min(vals) else "")
            parts.append(f"{span} s from `{k}` starts")
    text = ""
    if parts:
        text = f"From the true state, the pipeline's models reach {' and '.join(parts)} (`metrics/horizon.json`"
        text += f", capped at {cap_steps * dt:.0f} s)" if cap_steps else ")"
    angles = (observe or {}).get("angles", {}).get("latent_ode", {})
    if "valid_horizon_s" in angles:
        text += (("; f" if text else "F") + f"rom the angles alone, the hidden-state study's latent ODE {angles['valid_horizon_s']:.1f} s "
                 "(`energy_bounded` starts, `observe.json`)")
    return text + "." if text else ""


def by_start_table(by_start: Mapping[str, Any] | None, horizon: Mapping[str, Any] | None, dt: float) -> list[str]:
    """The pixels models' valid horizons per start set (benchmarks/pixels_horizon.json) beside the state models' of the
    same set (metrics/horizon.json); the latent ODE against each other model per set at seed level."""
    sets = (by_start or {}).get("by_start", {})
    if not sets:
        return []
    rows = []
    for k, by in sets.items():
        vs = by.get("latent_ode", {}).get("paired_vs", {})
        cells = [f"{by[m]['valid_horizon_s']:.2f} s" + (f" ({by[m]['censored']:.0%} at the cap)" if by[m].get("censored") else "")
                 if m in by else "-" for m in MODELS]
        state = [h[k]["valid_horizon"] * dt for h in (horizon or {}).values() if isinstance(h, Mapping) and "valid_horizon" in h.get(k, {})]
        rows.append([f"`{k}`", *cells, *[_verdict(vs.get(m), "steps") for m in MODELS[1:]],
                     (f"{min(state):.1f}" + (f"-{max(state):.1f}" if max(state) > min(state) else "") + " s") if state else "-"])
    stale = is_stale(by_start.get("provenance"))
    return ["**By start set** (`benchmarks/pixels_horizon.py`: the study's own scoring split by each held-out episode's start "
            f"distribution, capped at {by_start.get('cap_s', float('nan')):g} s; {'**stale**: ' + stale if stale else 'current'}), beside the "
            "state models' horizon of the same set (`metrics/horizon.json`, the pipeline's models from the true state):", "",
            table(["start set", *[LABELS[m] for m in MODELS], *[f"latent ODE vs {LABELS[m]}" for m in MODELS[1:]], "state models"], rows), ""]


def section(pixels: Mapping[str, Any] | None, figures: str, latency: Mapping[str, Any] | None = None, bench: str = "",
            horizon: Mapping[str, Any] | None = None, observe: Mapping[str, Any] | None = None, dt: float = 0.2,
            cap_steps: int | None = None, by_start: Mapping[str, Any] | None = None) -> list[str]:
    """Markdown lines of the section (empty when the study has not been run); ``figures``: its folder (presets/results)
    relative to the report; ``latency``: benchmarks/pixels_latency.json (each controller planning one episode alone),
    at ``bench`` relative to the report; ``horizon`` (metrics/horizon.json) and ``observe`` (observe.json): the state
    and angle models' horizons beside, ``cap_steps`` the pipeline's horizon.steps; ``by_start``: benchmarks/pixels_horizon.json."""
    if not pixels:
        return []
    frames, ae, heads, sec = pixels.get("frames", {}), pixels.get("autoencoder", {}), pixels.get("heads", {}), pixels.get("seconds", {})
    study = pixels.get("provenance", {}).get("params", {}).get("study", {})
    lines = ["## From pixels: Acrobot-v1's own frames, an autoencoder, and MPC in its latent space", "",
             f"The pixels study (`make pixels`, `presets/results/pixels.json`, docs/pixels.md): {frames.get('train', 0)} training and "
             f"{frames.get('test', 0)} held-out frames ({frames.get('size')}x{frames.get('size')} grayscale, {frames.get('train_episodes')} "
             f"and {frames.get('test_episodes')} random-action episodes of the split, drawn by `render()` in the `frames` stage, "
             f"{_f(frames.get('ms_per_frame'), '.1f')} ms a frame on {frames.get('render_workers') or '?'} workers); a conv autoencoder "
             f"({ae.get('parameters', 0):,} parameters, held-out loss {_f(ae.get('best_val_loss'), '.5f')}), then the sequence models "
             f"on its frozen latents ({study.get('seeds')} seeds each). The planner sees encoded frames only.", ""]
    probe = heads.get("probe_angle_error_rad", {})
    term = heads.get("termination_test", {})
    lines += [f"**Heads.** The diagnostic angle probe's own error on held-out frames (step 0, the floor of every decoded horizon): "
              f"median {_f(probe.get('median'), '.3f')} rad, p90 {_f(probe.get('p90'), '.3f')} rad. The termination head "
              f"(the env's `terminated`) on held-out frames: recall {_f(term.get('recall'), '.2f')} of {term.get('positives', 0)} "
              f"positives, false positives {_f(term.get('false_positive_rate'), '.1%')}. {positives(frames)} "
              "V, the steps to go of a pair of "
              f"latents, by fitted Q iteration on the frames' transitions: held-out TD error {_f(heads.get('value_td_error'), '.2f')} "
              "steps.", ""]
    pred = pixels.get("prediction", {})
    models = [m for m in MODELS if m in pred]
    if models:
        steps = [k for k in pred[models[0]].get("angle_error_rad", {})]
        vs = pred.get("latent_ode", {}).get("paired_vs", {})
        rows = []
        for m in models:
            p = pred[m]
            seeds = p.get("valid_horizon_s_per_seed", [])
            spread = f" ({min(seeds):.1f}-{max(seeds):.1f})" if len(seeds) > 1 else ""
            cens = f", {p['censored']:.0%} at the cap" if p.get("censored") else ""
            rows.append([LABELS[m], f"{p['valid_horizon_s']:.1f} s{spread}{cens}", *[f"{p['angle_error_rad'][k]:.3f}" for k in steps],
                         "reference" if m == "latent_ode" else _verdict(vs.get(m), "steps", fmt="+.1f")])
        threshold = pixels.get("provenance", {}).get("params", {}).get("threshold")
        lines += [f"**Prediction**, open loop from a history of frames, decoded to angles by the probe, on the held-out episodes: "
                  f"the valid horizon (until the mean angle error passes {threshold} rad; median over starts, mean over model seeds, "
                  "(min-max of the seeds)) and the mean angle error [rad] at each step; the latent ODE against each other model over "
                  "model seeds (its valid horizon minus theirs, in steps, [95% CI], Holm over the family; \"better\": the latent ODE's "
                  "is longer):", "",
                  table(["model", "valid horizon", *[k.replace("step", "step ") for k in steps], "latent ODE vs it"], rows), ""]
        scale = state_models(horizon, observe, dt, cap_steps)
        if scale:
            lines += [f"The cap here is {pixels.get('provenance', {}).get('params', {}).get('study', {}).get('predict_steps', '?')} steps, "
                      "over held-out starts of both start sets. " + scale, ""]
        lines += by_start_table(by_start, horizon, dt)
    keys = controllers(pixels)
    if keys:
        alone = (latency or {}).get("alone", {})
        rows = []
        for k in keys:
            e = pixels[k]
            model, _, cost = k.partition("@")
            vs = "reference" if model == "latent_ode" else _verdict(e.get("paired_vs_latent_ode"), "steps")
            one = alone.get(k, {})
            rows.append([_label(k), e.get("knows", "-"), "yes" if e.get("privileged") else "no", ci_cell(e, "success_rate", ".0%"),
                         ci_cell(e, "mean_steps", ".1f"), _f(one.get("ms_per_action"), ".0f"), _f(one.get("render_ms_per_call"), ".1f"),
                         _f(e.get("ms_per_action"), ".0f"), f"{e['seeds']} x {e['episodes']}", vs])
        lines += ["**Control from pixels** on Acrobot-v1 (the mpc stage's episode seeds, every model seed; success and mean steps "
                  "[95% CI over episodes, each averaged over the model seeds]; ms/action: the planner's median time per action of one "
                  f"episode planned alone, the env's render of its frame apart ({_latency_source(latency, bench)}); batched ms: one "
                  "planning call for all of a model seed's episodes together, as the study runs them; a model against the latent "
                  "ODE of the same cost: its mean steps minus the latent ODE's, over model seeds, "
                  "[95% CI], Holm over the cost's family; \"worse\" means it needs more steps):", "",
                  table(["controller", "knows", "privileged", "success", "mean steps", "ms/action", "render ms", "batched ms",
                         "seeds x episodes", "vs the latent ODE"], rows), ""]
    if sec:
        names = [k for k in sec if k != "total"]
        total = _hours(pixels.get("targets", {}).get("whole_study", {}).get("seconds"))
        lines += [f"**Stage times** (this run, {pixels.get('jobs', '?')} worker processes; render: the `frames` stage's):", "",
                  table([*names, "total with the render"], [[*[_f(sec[k], ".0f") + (" s" if sec[k] is not None else "") for k in names], total]]), ""]
    met = targets(pixels)
    if met:
        lines += ["**Targets** (the study's, [docs/pixels.md](../docs/pixels.md)):", "", *met, ""]
    lines += ["The strip: the held-out episode whose tip height spans the widest range (the fastest, hardest to predict of the "
              "set, not a typical one), the 20 frames after a 16-frame history; rows: the true frames, the autoencoder's "
              "reconstructions, and each model's decoded open-loop prediction (model seed 0). The GIF: a swing-up from pixels "
              "by the latent ODE (model seed 0, `steps_to_go`), the real frames beside what its belief decodes to.", ""]
    for name, alt in (("pixels-prediction.png", "true, reconstructed and predicted frames"),
                      ("pixels-swing-up.gif", "a swing-up from pixels: the real frames beside the belief's")):
        lines.append(f"![{alt}]({os.path.join(figures, name)})")
    return [*lines, "", _source(pixels, figures), ""]
