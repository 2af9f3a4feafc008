"""The data-size study: the whole pipeline at dataset sizes from 100 to 50,000 random transitions, as DVC experiments.

Each (start distribution, size, replicate) is one experiment ``datasize-<start>-<size>-r<k>`` of this commit: the
pipeline with ``seed: k`` (its own collected data, split and model initialisation) and one model seed per
architecture, so that a replicate is a dataset and a model, and the seed-level intervals over replicates hold the
data's variance as well as the training's. Queued and run two at a time by DVC's queue (never inside the default
``dvc repro``), then exported like the ablation (``presets/results/datasize-<start>-<size>-r<k>/``). ``rows``
flattens the exports into one row per (start, size, model, replicate). Exports of the older layout
(``datasize-<start>-<size>``: model seeds on one shared dataset) are read too, their rows marked ``data: shared``.

``presets/results/datasize.json`` records the provenance of every experiment it reads (the pipeline's code at the
commit each ran on, ``provenance.record_at``), and at its top the oldest of them.

    python -m nodempc.studies.datasize list                 # the experiments and their overrides
    python -m nodempc.studies.datasize run [JOBS] [START...]   # queue every one (of these starts), run JOBS at once (default 2), export each
    python -m nodempc.studies.datasize export               # export those that finished; write presets/results/datasize.json
    python -m nodempc.studies.datasize summary              # rewrite presets/results/datasize.json from the exports alone

Budget rules (the same for every model, as in the default):

* episode length: min(100, max(10, samples // 20)), so that even 100 transitions give 10 episodes to split
  (8 train, 2 test; the GRU's 8-step windows still fit);
* iterations: min(10,000, max(2,000, 2 x samples)), validation every iterations / 20: the default's budget
  at 5,000 transitions and above, and 2,000 (the probe's setting at 500) below 1,000; the validation
  episodes pick the checkpoint, so extra iterations on little data cannot overfit the chosen model;
* the evaluation is the default's (20 MPC episodes with each of the 3 model seeds, the horizon sets) with the
  extra cost, the continuous-time queries and the rates stage trimmed to the plant's 0.2 s.

The 50,000 mixture transitions are the default run (``metrics/``: the same budget and protocol, its model seeds on one
dataset: ``data: shared``); 50,000 reset-only transitions are not run (about 25 minutes of the study's time on 2 cores).
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from nodempc.provenance import PIPELINE, git, record_at
from nodempc.report.datasize import smallest  # the rule lives with the report that states it
from nodempc.studies import logs, presets

log = logging.getLogger(__name__)

SIZES = (100, 200, 500, 1000, 2000, 5000)  # run as experiments; 50,000 mixture transitions are the default run itself
REPLICATES = 3  # datasets (and models) per size: replicate k is the pipeline at seed k
STARTS = ("mixture", "reset")  # the default mixture of reset and energy-bounded starts; Gymnasium's reset only
DEFAULT = ("mixture", 50000, Path("metrics"))  # the default pipeline: the same data, budget and evaluation protocol
RESULTS = Path("presets/results")
SUMMARY = RESULTS / "datasize.json"
COMMON = {  # the evaluation, trimmed to what the study reads
    "mpc.extra_costs": [],
    "mpc.controllers": ["oracle", "gru", "mlp", "node", "random"],
    "mpc.rates": [],
    "horizon.dts": [0.2],
    # Two experiments at once on 2 cores: one process and one torch thread each (the results do not depend on it).
    "train.common.workers": 1,
    "mpc.threads": 1,
}


def episode_length(samples: int) -> int:
    return min(100, max(10, samples // 20))


def iterations(samples: int) -> int:
    return min(10_000, max(2_000, 2 * samples))


def name(start: str, samples: int, replicate: int | None = None) -> str:
    """``datasize-<start>-<size>-r<k>``; without a replicate, the older layout's name (model seeds on one dataset)."""
    return f"datasize-{start}-{samples}" + ("" if replicate is None else f"-r{replicate}")


def overrides(start: str, samples: int, replicate: int = 0) -> dict[str, Any]:
    """The -S overrides of one experiment (on the defaults)."""
    its = iterations(samples)
    out = {
        "seed": replicate,
        "train.common.seeds": 1,
        "collect.samples": samples,
        "collect.episode_length": episode_length(samples),
        "collect.start": start,
        "train.common.iterations": its,
        "train.common.eval_every": its // 20,
        **COMMON,
    }
    return out


def experiments(starts: tuple[str, ...] = STARTS) -> dict[str, dict[str, Any]]:
    return {name(s, n, r): overrides(s, n, r) for s in starts for n in SIZES for r in range(REPLICATES)}


def _found(results: Path, default: tuple[str, int, Path] | None) -> dict[str, tuple[str, int, Path, str]]:
    """{experiment: (start, size, metrics folder, data)}: the replicate layout where exported, else the older one."""
    found = {exp: (sets["collect.start"], sets["collect.samples"], results / exp / "metrics", "own") for exp, sets in experiments().items()
             if (results / exp / "metrics").is_dir()}
    for start in STARTS:
        for n in SIZES:
            if not any(v[0] == start and v[1] == n for v in found.values()) and (results / name(start, n) / "metrics").is_dir():
                found[name(start, n)] = (start, n, results / name(start, n) / "metrics", "shared")
    if default is not None:
        found["default"] = (*default, "shared")
    return found


def rows(results: Path = RESULTS, default: tuple[str, int, Path] | None = DEFAULT) -> list[dict[str, Any]]:
    """One row per (start, size, model, seed) of the exported experiments (and of the default run, ``default``):
    the valid horizons and MPC result of that seed; ``data``: ``own`` (a replicate's own dataset) or ``shared``
    (the model seeds of one experiment share its dataset)."""
    out = []
    for exp, (start, samples, d, data) in _found(results, default).items():
        if not ((d / "mpc.json").is_file() and (d / "horizon.json").is_file()):
            continue
        mpc, horizon = json.loads((d / "mpc.json").read_text()), json.loads((d / "horizon.json").read_text())
        oracle = mpc["oracle"]
        for model in ("gru", "mlp", "node"):
            if model not in mpc:
                continue
            train = json.loads((d / "train" / f"{model}.json").read_text())
            for k, seed in enumerate(mpc[model]["per_seed"]):
                out.append({
                    "experiment": exp, "start": start, "transitions": samples, "model": model, "data": data,
                    "seed": seed["seed"], "success_rate": seed["success_rate"], "mean_steps": seed["mean_steps"],
                    "episodes": seed["episodes"], "oracle_mean_steps": oracle["mean_steps"],
                    "test_mse": train["test_mse_per_seed"][k],
                    # horizon.json holds seed means: the per-seed horizons are not in it, so every seed row carries the mean
                    **{f"valid_horizon_{s}": horizon[model][s]["valid_horizon"] for s in horizon[model]},
                    **{f"valid_horizon_{s}_std": horizon[model][s].get("valid_horizon_std", 0.0) for s in horizon[model]},
                })
    return out


def vs_oracle(results: Path = RESULTS, default: tuple[str, int, Path] | None = DEFAULT) -> dict[str, dict[str, dict[str, Any]]]:
    """{start: {size: {model: paired_vs_oracle}}}: each model's mean steps minus the oracle's over the same episode
    seeds (its seeds averaged first), with the 95% t interval, from each experiment's mpc.json."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for start, samples, d, _ in _found(results, default).values():
        if (d / "mpc.json").is_file():
            mpc = json.loads((d / "mpc.json").read_text())
            paired = {m: mpc[m]["paired_vs_oracle"] for m in ("gru", "mlp", "node") if "paired_vs_oracle" in mpc.get(m, {})}
            out.setdefault(start, {})[str(samples)] = paired
    return {s: dict(sorted(v.items(), key=lambda kv: int(kv[0]))) for s, v in out.items()}


def provenance(results: Path = RESULTS) -> dict[str, Any]:
    """{"experiments": {name: provenance}} of every exported experiment read, and "provenance": the oldest's."""
    per = {}
    for exp, (_, _, d, _) in _found(results, None).items():
        source = (d.parent / "SOURCE").read_text() if (d.parent / "SOURCE").is_file() else ""
        commit = presets.export_commit(source)
        params = (d.parent / "params.yaml").read_text() if (d.parent / "params.yaml").is_file() else None
        per[exp] = (record_at(commit, PIPELINE, {"source": source.strip(), "overrides": _overrides_of(exp)}) if commit else None) or {
            "commit": commit, "dirty": None, "code_digest": None, "entry": PIPELINE, "params": params}
    when = {e: int(git("log", "-1", "--format=%ct", p["commit"]) or 0) if p.get("commit") else 0 for e, p in per.items()}
    oldest = min(per, key=lambda e: when[e]) if per else None
    return {"experiments": per, "provenance": per[oldest] if oldest else None}


def _overrides_of(exp: str) -> dict[str, Any] | None:
    if exp in experiments():
        return experiments()[exp]
    start, n = exp.removeprefix("datasize-").rsplit("-", 1)
    return {k: v for k, v in overrides(start, int(n)).items() if k not in ("seed", "train.common.seeds")}


def write_summary(results: Path = RESULTS) -> Path:
    """presets/results/datasize.json ({"rows": [...], "smallest": {start: {model: ...}}, "provenance", ...}) and its figure."""
    table = rows(results)
    starts = [s for s in STARTS if any(r["start"] == s for r in table)]
    summary = {"rows": table, "smallest": {s: {m: smallest(table, s, m) for m in ("gru", "mlp", "node")} for s in starts},
               "vs_oracle": vs_oracle(results),
               "rules": {"episode_length": "min(100, max(10, samples // 20))", "iterations": "min(10000, max(2000, 2 * samples))",
                         "replicates": f"{REPLICATES} per size, each the pipeline at its own seed (data and model); older exports: "
                                       "the model seeds of one dataset"},
               **provenance(results)}
    SUMMARY.write_text(json.dumps(summary, indent=1) + "\n")
    if table:
        figure(table, results / "datasize.png")
    return SUMMARY


def figure(table: list[dict[str, Any]], path: Path) -> None:
    """Energy-bounded and swing-up valid horizon and MPC success against transitions (log x), a line per model,
    its band over seeds (success: min to max of the seeds; horizon: mean +- sd), one row of panels per start."""
    import numpy as np

    from nodempc.report.plotting import _color, _save, plt

    panels = (("valid_horizon_energy_bounded", "valid horizon, energy_bounded [steps]"),
              ("valid_horizon_swing_up", "valid horizon, swing_up [steps]"), ("success_rate", "MPC success"),
              ("steps_vs_oracle", "MPC mean steps / the oracle's"))
    table = [{**r, "steps_vs_oracle": r["mean_steps"] / r["oracle_mean_steps"]} for r in table]
    starts = [s for s in STARTS if any(r["start"] == s for r in table)]
    fig, axes = plt.subplots(len(starts), len(panels), figsize=(16, 3.2 * len(starts)), squeeze=False)
    for row, start in zip(axes, starts, strict=True):
        for ax, (key, label) in zip(row, panels, strict=True):
            for model in ("gru", "mlp", "node"):
                mine = [r for r in table if r["start"] == start and r["model"] == model]
                sizes = sorted({r["transitions"] for r in mine})
                if not sizes:
                    continue
                vals = [[r[key] for r in mine if r["transitions"] == n] for n in sizes]
                mean = np.array([np.mean(v) for v in vals])
                if key in ("success_rate", "steps_vs_oracle"):
                    lo, hi = np.array([min(v) for v in vals]), np.array([max(v) for v in vals])
                else:
                    sd = np.array([next(r for r in mine if r["transitions"] == n).get(f"{key}_std", 0.0) for n in sizes])
                    lo, hi = mean - sd, mean + sd
                ax.plot(sizes, mean, "o-", ms=3, color=_color(model), label=model)
                ax.fill_between(sizes, lo, hi, color=_color(model), alpha=0.2)
            ax.set(xscale="log", xlabel="random transitions", ylabel=label, title=f"{start} data")
        row[2].set_ylim(-0.02, 1.05)
        row[3].axhline(1.1, color="red", lw=0.8, ls="--", label="oracle + 10%")
        row[3].set_yscale("log")
        row[0].legend(fontsize=7)
        row[3].legend(fontsize=7)
    _save(fig, path)


def run(jobs: int = 2, starts: tuple[str, ...] = STARTS, poll: float = 30.0) -> None:
    """Queue every experiment of ``starts`` on this commit, run ``jobs`` at once, export each that succeeded, write the summary."""
    exps = experiments(starts)
    names = list(exps)
    subprocess.run(["dvc", "exp", "remove", *names], capture_output=True, check=False)
    subprocess.run(["dvc", "queue", "remove", "--success", "--failed"], capture_output=True, check=False)
    for n in names:
        subprocess.run(["dvc", "exp", "run", "--queue", "-n", n, *presets.set_flags(exps[n])], check=True)
    subprocess.run(["dvc", "queue", "start", "-j", str(jobs)], check=True)
    tic = time.monotonic()
    while True:
        states = presets.queue_states(names)
        if not any(states.get(n) in ("Queued", "Running") for n in names):
            break
        if sum(states.get(n) == "Running" for n in names) < jobs and any(states.get(n) == "Queued" for n in names):
            subprocess.run(["dvc", "queue", "start", "-j", str(jobs)], capture_output=True, check=False)  # see presets.ablation
        log.info("%5.1f min: %s", (time.monotonic() - tic) / 60, ", ".join(f"{n.removeprefix('datasize-')} {states.get(n, '?')}" for n in names))
        time.sleep(poll)
    export_all()


def export_all() -> None:
    done = presets.queue_states(list(experiments()))
    for n in experiments():
        if done.get(n) == "Success":
            log.info("%s: exported to %s", n, presets.export(n))
    log.info("wrote %s", write_summary())


def main(argv: list[str]) -> None:
    if argv[:1] in (["-h"], ["--help"]):  # asked for: the usage, exit status 0
        print(__doc__)
        return
    logs("datasize")
    if argv[:1] == ["list"]:
        for n, sets in experiments().items():
            print(n, " ".join(presets.set_flags(sets)))
    elif argv[:1] == ["run"]:  # run [JOBS] [START...]
        run(int(argv[1]) if len(argv) > 1 else 2, tuple(argv[2:]) or STARTS)
    elif argv[:1] == ["export"]:
        export_all()
    elif argv[:1] == ["summary"]:
        log.info("wrote %s", write_summary())
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
