"""The README's headline and docs/results.md's results, generated from the files that measured each of their numbers.

    python -m nodempc.report.readme            # rewrite both blocks (`make readme`)
    python -m nodempc.report.readme --check    # exit 1 with a diff when a block disagrees with its sources

Each block sits between its two markers (``BLOCKS``); nothing outside them is touched. README.md holds the
headline (the swing-up table and its figure); docs/results.md holds every result, its links made relative
to docs/. Their sources, relative to the repository root: ``metrics/train/<model>.json``,
``metrics/horizon.json``, ``metrics/mpc.json``, ``metrics/timings/*.json``, ``benchmarks/results.json``
(optional: without it the latency line is left out) and the exported ablation steps
``presets/results/<step>/`` in the order of ``presets/ablation.yaml``. ``tests/test_readme.py``
regenerates them from the committed files.
"""

from __future__ import annotations

import argparse
import difflib
import json
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from nodempc.planning import paired_reference
from nodempc.planning.tasks import task_class
from nodempc.plants import acrobot
from nodempc.report.continuous import older_code
from nodempc.report.results import paired_verdict, read_metrics, read_presets, read_study
from nodempc.report.tables import table
from nodempc.tracking import timings

BEGIN = "<!-- generated:results -->"
END = "<!-- /generated:results -->"
HEADLINE_BEGIN = "<!-- generated:headline -->"
HEADLINE_END = "<!-- /generated:headline -->"
HEADLINE_FIGURE = "metrics/figures/mpc/tip_height.png"
WRITTEN = "<!-- written by `make readme` (python -m nodempc.report.readme) from the files named below; edit those, not this -->"
STAGE_ORDER = ("collect", "split", "train", "horizon", "horizon_dt", "mpc", "rates", "tasks", "report")  # dvc.yaml's order; timing files by prefix
ABLATION_CONTROLLERS = ("oracle", "gru", "mlp", "node", "oracle_report")


@dataclass
class Sources:
    """Everything the block shows, as read from its files."""

    train: dict[str, dict[str, Any]]  # {model: metrics/train/<model>.json}
    horizon: dict[str, dict[str, dict[str, Any]]]  # metrics/horizon.json
    mpc: dict[str, dict[str, Any]]  # metrics/mpc.json
    timings: dict[str, dict[str, Any]]  # {timing file stem: its values}
    bench: dict[str, Any] | None  # benchmarks/results.json, None when missing
    presets: dict[str, dict[str, Any]]  # {ablation step: {"params", "horizon", "mpc"}}, in ablation order
    docs: dict[str, str]  # {ablation step: its one-line description}
    horizon_dt: dict[str, Any] | None = None  # metrics/horizon_dt.json, None when missing
    rates: dict[str, Any] | None = None  # metrics/rates.json, None when missing
    irregular: dict[str, Any] | None = None  # the exported irregular study (presets/results/irregular)
    datasize: dict[str, Any] | None = None  # presets/results/datasize.json, None when missing
    dqn: dict[str, Any] | None = None  # benchmarks/dqn.json, None when missing
    mbrl: dict[str, Any] | None = None  # metrics/mbrl.json, None when missing
    tasks: dict[str, Any] | None = None  # metrics/tasks.json, None when missing
    observe: dict[str, Any] | None = None  # presets/results/observe.json, None when missing
    pixels: dict[str, Any] | None = None  # presets/results/pixels.json, None when missing
    pixels_latency: dict[str, Any] | None = None  # benchmarks/pixels_latency.json, None when missing


def load_sources(root: Path) -> Sources:
    """Read every source of the block under the repository root ``root``."""
    horizon = read_metrics(root / "metrics/horizon.json")
    models = [m for m in horizon if (root / "metrics/train" / f"{m}.json").is_file()]  # horizon.json's order
    bench_path = root / "benchmarks/results.json"
    spec_path = root / "presets/ablation.yaml"
    spec = yaml.safe_load(spec_path.read_text()) if spec_path.is_file() else {}
    return Sources(
        train={m: read_metrics(root / "metrics/train" / f"{m}.json") for m in models},
        horizon=horizon,
        mpc=read_metrics(root / "metrics/mpc.json"),
        timings=timings.load(root / "metrics/timings"),
        bench=json.loads(bench_path.read_text()) if bench_path.is_file() else None,
        presets=read_presets(root / "presets/results", spec),
        docs={name: step.get("doc", "") for name, step in spec.items()},
        horizon_dt=read_metrics(root / "metrics/horizon_dt.json") if (root / "metrics/horizon_dt.json").is_file() else None,
        rates=read_metrics(root / "metrics/rates.json") if (root / "metrics/rates.json").is_file() else None,
        irregular=read_study(root / "presets/results", "irregular"),
        datasize=read_metrics(root / "presets/results/datasize.json") if (root / "presets/results/datasize.json").is_file() else None,
        dqn=read_metrics(root / "benchmarks/dqn.json") if (root / "benchmarks/dqn.json").is_file() else None,
        mbrl=read_metrics(root / "metrics/mbrl.json") if (root / "metrics/mbrl.json").is_file() else None,
        tasks=read_metrics(root / "metrics/tasks.json") if (root / "metrics/tasks.json").is_file() else None,
        observe=read_metrics(root / "presets/results/observe.json") if (root / "presets/results/observe.json").is_file() else None,
        pixels=read_metrics(root / "presets/results/pixels.json") if (root / "presets/results/pixels.json").is_file() else None,
        pixels_latency=read_metrics(root / "benchmarks/pixels_latency.json") if (root / "benchmarks/pixels_latency.json").is_file() else None,
    )


def _lines(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return table(header, rows).split("\n")


def _g(x: float | None, fmt: str = ".3g") -> str:
    return "-" if x is None else format(x, fmt)


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def _stage_rank(stem: str) -> tuple[int, str]:
    ranks = [i for i, s in enumerate(STAGE_ORDER) if stem == s or stem.startswith(f"{s}_")]
    return (ranks[0] if ranks else len(STAGE_ORDER), stem)


def _inside(values: Mapping[str, Any]) -> str:
    """What a stage measured inside its wall time: training seconds, seconds per controller (or ms per plan call)."""
    parts = []
    if "train_seconds_per_seed" in values:
        per_seed = values["train_seconds_per_seed"]
        parts.append(f"training {values['train_seconds']:.0f} s over {len(per_seed)} seeds ("
                     + ", ".join(f"{s:.0f}" for s in per_seed) + " s each)")
    secs = {k.removesuffix("/seconds"): v for k, v in values.items() if k.endswith("/seconds")}
    ms = {k.removesuffix("/ms_per_plan"): v for k, v in values.items() if k.endswith("/ms_per_plan")}
    if secs:  # the mpc stage plans a controller's episodes together: its time for all of them
        parts.append("seconds per controller, all its model seeds and episodes planned together: "
                     + ", ".join(f"{c} {v:.3g}" for c, v in secs.items()))
    elif ms:
        parts.append("planning, ms per batched plan call: " + ", ".join(f"{c} {v:.3g}" for c, v in ms.items()))
    shown = (timings.STAGE_SECONDS, "train_seconds", "train_seconds_per_seed")
    parts += [f"{k} {v:.3g}" for k, v in values.items() if "/" not in k and k not in shown and isinstance(v, int | float)]
    return "; ".join(parts) or "-"


def stage_times(files: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The table of each stage's wall time (``timings.STAGE_SECONDS``) and what it measured inside it."""
    stems = sorted(files, key=_stage_rank)
    rows = [[f"`{stem}`", _duration(files[stem][timings.STAGE_SECONDS]) if timings.STAGE_SECONDS in files[stem] else "-",
             _inside(files[stem])] for stem in stems]
    walls = [files[s].get(timings.STAGE_SECONDS) for s in stems]
    if walls and None not in walls:
        rows.append(["all of them", _duration(sum(walls)), "-"])
    return _lines(["stage", "wall time", "measured inside it"], rows)


def prediction(train: Mapping[str, Mapping[str, Any]], horizon: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> list[str]:
    """One row per model (and exact-dynamics reference): one-step test MSE by start and valid horizon by set."""
    sets = list(next(iter(horizon.values()), {}))
    kinds = {k.removeprefix("test_mse_") for d in train.values() for k in d
             if k.startswith("test_mse_") and k not in ("test_mse_std", "test_mse_per_seed")}
    kinds = sorted(kinds, key=lambda k: (sets.index(k) if k in sets else len(sets), k))  # the sets' order, then the rest
    rows = [[f"`{m}`", *[_g(train.get(m, {}).get(f"test_mse_{k}"), ".1e") for k in kinds],
             *[_g(by_set.get(s, {}).get("valid_horizon")) for s in sets]] for m, by_set in horizon.items()]
    return _lines(["model", *[f"test MSE, `{k}` starts" for k in kinds], *[f"valid horizon, `{s}`" for s in sets]], rows)


def swing_up(mpc: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """One row per controller: success, mean and median steps, mean return (each episode averaged over the model seeds
    first), and the verdict against the oracle (seed level: ``results.verdict_text``)."""
    rows = [[f"`{c}`", str(d["episodes"]), f"{d['success_rate']:.0%}", f"{d['mean_steps']:.1f}", _g(d.get("median_steps")),
             f"{d['mean_return']:.1f}",
             paired_verdict(d["paired_vs_oracle"], paired_reference(c)) if "paired_vs_oracle" in d else "-"] for c, d in mpc.items()]
    return _lines(["controller", "episodes", "success", "mean steps", "median steps", "mean return",
                   "steps vs the oracle (over model seeds; [`docs/statistics.md`](docs/statistics.md))"],
                  rows)


def latency(bench: Mapping[str, Any] | None) -> list[str]:
    """The planning milliseconds per action of benchmarks/results.json, per thread count; nothing without the file."""
    if not bench or not bench.get("single_episode"):
        return []
    by_threads: dict[int, list[str]] = {}
    reference = []
    for row in bench["single_episode"]:
        if row.get("path", "default") == "reference":
            reference.append(f"{row['controller']} {row['ms_per_action']:.3g} ms")
        else:
            by_threads.setdefault(row["threads"], []).append(f"{row['controller']} {row['ms_per_action']:.3g} ms")
    per = "; ".join(f"{n} thread{'s' if n > 1 else ''}: " + ", ".join(v) for n, v in sorted(by_threads.items()))
    before = f" (the models' own steps on every sample, 1 thread: {', '.join(reference)})" if reference else ""
    return [f"Planning time per action, one episode at a time ([`benchmarks/results.json`](benchmarks/results.md)): {per}{before}; "
            f"the control period is {1000 * acrobot.DT:.0f} ms.", ""]


def continuous_time(horizon_dt: Mapping[str, Any] | None, rates: Mapping[str, Any] | None, irregular: Mapping[str, Any] | None) -> list[str]:
    """Valid horizon [s] of each model at each query step, and control at each rate; nothing without the files."""
    if not horizon_dt or not rates:
        return []
    out = []
    study = ("the irregular study (trained over its dt range" + (older_code(irregular) if irregular else "") + ")")
    for label, hdt in (("this run (trained at 0.2 s)", horizon_dt), (study, (irregular or {}).get("horizon_dt"))):
        if not hdt:
            continue
        dts = sorted({k for by_set in hdt.values() for by_dt in by_set.values() for k in by_dt}, key=float)
        key = "valid_horizon_s_exact"  # the physics leads; the plant at each step is beside it in the report
        rows = [[f"`{m}`", *[_g(by_set.get(s, {}).get(d, {}).get(key), ".2f") if by_set.get(s, {}).get(d, {}).get("answers")
                             and key in by_set.get(s, {}).get(d, {}) else "n/a" for s in ("energy_bounded", "swing_up") for d in dts]]
                for m, by_set in hdt.items()]
        out += [f"Valid horizon [s] against the exact flow at each query step, {label}, random actions every step"
                " ([`metrics/horizon_dt.json`](metrics/horizon_dt.json) or the study's export; `plant`: Gymnasium's one RK4 step of dt;"
                " n/a: the model does not answer there; against the plant itself: [`report/README.md`](report/README.md)):", "",
                *_lines(["model", *[f"`{s}` {d} s" for s in ("energy_bounded", "swing_up") for d in dts]], rows), ""]
    keys = list(rates)
    names = list(dict.fromkeys(n for by in rates.values() for n in by))

    def cell(d: Mapping[str, Any] | None) -> str:
        return f"{d['success_rate']:.0%}, {d['mean_seconds']:.2f} s" if d and d.get("answers") else "n/a"

    out += ["Swing-up at each control step ([`metrics/rates.json`](metrics/rates.json); success, mean seconds to the line):", "",
            *_lines(["controller", *[f"{k} s" for k in keys]], [[f"`{n}`", *[cell(rates[k].get(n)) for k in keys]] for n in names]), ""]
    return out


def data_efficiency(datasize: Mapping[str, Any] | None) -> list[str]:
    """The data-size study's success by size and model; nothing without the file (the model-free agents: ``model_based_loop``)."""
    out = []
    if datasize and datasize.get("rows"):
        rows = datasize["rows"]
        for start in sorted({r["start"] for r in rows}):
            sizes = sorted({r["transitions"] for r in rows if r["start"] == start})

            def cell(n: int, m: str, start: str = start) -> str:
                mine = [r for r in rows if r["start"] == start and r["transitions"] == n and r["model"] == m]
                if not mine:
                    return "-"
                return f"{sum(r['success_rate'] for r in mine) / len(mine):.0%}, {sum(r['mean_steps'] for r in mine) / len(mine):.0f}"

            oracle = {n: next(r["oracle_mean_steps"] for r in rows if r["start"] == start and r["transitions"] == n) for n in sizes}
            out += [f"Data-size study, `{start}` random data ([`presets/results/datasize.json`](presets/results/datasize.json); MPC"
                    f" success and mean steps, mean over {_seed_counts(rows, start, sizes)} on 20 episodes; the oracle's steps for scale):", "",
                    *_lines(["transitions", "oracle steps", "gru", "mlp", "node"],
                            [[f"{n:,}", f"{oracle[n]:.0f}", *[cell(n, m) for m in ("gru", "mlp", "node")]] for n in sizes]), ""]
    return out


def _seed_counts(rows: Sequence[Mapping[str, Any]], start: str, sizes: Sequence[int]) -> str:
    """'5 model seeds', or where the sizes differ '3 model seeds (5 at 50,000)': each size's count, the commonest first."""
    counts = {n: len({r["seed"] for r in rows if r["start"] == start and r["transitions"] == n}) for n in sizes}
    by_count: dict[int, list[int]] = {}
    for n, k in counts.items():
        by_count.setdefault(k, []).append(n)
    (common, _), *others = sorted(by_count.items(), key=lambda kv: (-len(kv[1]), kv[0]))
    text = f"{common} model seeds"
    if others:
        text += " (" + "; ".join(f"{k} at {', '.join(f'{n:,}' for n in ns)}" for k, ns in others) + ")"
    return text


def ablation(presets: Mapping[str, Mapping[str, Any]], docs: Mapping[str, str]) -> list[str]:
    """One row per exported ablation step: its change, valid horizons and MPC success."""
    if not presets:
        return []
    models = ("gru", "mlp", "node")

    def vh(run: Mapping[str, Any], set_name: str) -> str:
        return " / ".join(_g(run["horizon"].get(m, {}).get(set_name, {}).get("valid_horizon")) for m in models)

    def protocol(run: Mapping[str, Any]) -> str:
        m = run["params"]["mpc"]
        return f"`{m['start']}` starts, {m['max_steps']} steps, {m['episodes']} episodes"

    rows = [[f"`{name}`", docs.get(name, ""), vh(run, "reset"), vh(run, "energy_bounded"), protocol(run),
             " / ".join(_g(run["mpc"].get(c, {}).get("success_rate"), ".0%") for c in ABLATION_CONTROLLERS)]
            for name, run in presets.items()]
    who = " / ".join(models)
    return ["The ablation (`make ablation`; [`presets/results/<step>/metrics/`](presets/results/README.md), each step adding"
            " to those above it):", "",
            *_lines(["step", "change", f"valid horizon, `reset` ({who})", f"valid horizon, `energy_bounded` ({who})",
                     "MPC episodes (its params.yaml)", f"MPC success ({' / '.join(ABLATION_CONTROLLERS)})"], rows), ""]


def model_based_loop(mbrl: Mapping[str, Any] | None, dqn: Mapping[str, Any] | None) -> list[str]:
    """The loop beside the model-free agents at budgets of training transitions (the report's table, from the same helpers)."""
    if not mbrl:
        return []
    from nodempc.report import loop

    cs = loop.curves(mbrl, dqn)
    stale = [k for k, c in cs.items() if not loop.is_current(c["entry"])]
    note = (f" Made by code that has changed since, or older code: {', '.join(f'`{k}`' for k in stale)} (`make status`)." if stale else "")
    return ["Model-based RL loop beside DQN and QR-DQN ([`metrics/mbrl.json`](metrics/mbrl.json), [`benchmarks/dqn.json`](benchmarks/dqn.json);"
            " success and mean return [95% t interval over seeds] at the last evaluation within each budget of training transitions,"
            " and the transitions it was taken at; empty: the run stopped before the budget. `knows`: what the controller's cost knows"
            " beyond the env's reward: `physics` the plant's masses, `shaping` tip height and speed from the predicted angles, `reward`"
            f" nothing; the data each saw and the verdicts against the model-free agents: [`report/README.md`](report/README.md)).{note}", "",
            *_lines(loop.BUDGET_HEADER, loop.budget_rows(cs)), ""]


def task_suite(tasks: Mapping[str, Mapping[str, Mapping[str, Any]]] | None) -> list[str]:
    """Success (stay_up: fraction up) and mean steps of every controller on every task of stage tasks."""
    if not tasks:
        return []
    controllers = list(next(iter(tasks.values())))

    def cell(task: str, d: Mapping[str, Any] | None) -> str:
        if d is None:
            return ""
        if task_class(task).fixed_length():
            return f"{d['fraction_up']:.2f} up, {d['success_rate']:.0%}"
        return f"{d['success_rate']:.0%}, {d['mean_steps']:.1f}"

    rows = [[f"`{t}`", *[cell(t, by.get(c)) for c in controllers]] for t, by in tasks.items()]
    return ["Other tasks with the same models ([`metrics/tasks.json`](metrics/tasks.json), stage `tasks`; success and mean steps, "
            "`stay_up`: fraction of steps up; definitions and intervals: [`report/README.md`](report/README.md)):", "",
            *_lines(["task", *controllers], rows), ""]


def hidden_state(observe: Mapping[str, Any] | None) -> list[str]:
    """The observe study's control table: success and mean steps per condition and controller (valid horizons: the report)."""
    if not observe:
        return []
    from nodempc.report import observe as report_observe

    cond = report_observe.conditions(observe)
    names = report_observe.CONTROLLERS
    rows = [[f"`{c}`", *[report_observe.control_cell(cond[c].get(m)) for m in names]] for c in cond
            if any("success_rate" in cond[c].get(m, {}) for m in names)]
    return ["Hidden state ([`presets/results/observe.json`](presets/results/observe.json), `make observe`; success, mean steps"
            " [95% CI over episodes]; every controller plans from its belief with a cost of predicted angles only, `knows: shaping`;"
            " valid horizons and verdicts: [`report/README.md`](report/README.md)):", "",
            *_lines(["observation", *[report_observe.LABELS[m] for m in names]], rows), ""]


def from_pixels(pixels: Mapping[str, Any] | None, latency: Mapping[str, Any] | None = None) -> list[str]:
    """The pixels study's control and prediction table: one row per controller (model and cost); the planner's time per
    action of one episode planned alone from ``latency`` (benchmarks/pixels_latency.json) where it has been measured."""
    if not pixels:
        return []
    alone = (latency or {}).get("alone", {})
    rows = []
    for key, e in pixels.items():
        if not (isinstance(e, dict) and "success_rate" in e):
            continue
        model = key.partition("@")[0]
        vh = pixels.get("prediction", {}).get(model, {}).get("valid_horizon_s")
        lo, hi = e.get("success_rate_ci95") or (None, None)
        rows.append([f"`{key}`", f"`{e['knows']}`" + (" (privileged)" if e.get("privileged") else ""),
                     f"{e['success_rate']:.0%} [{_g(lo, '.0%')}, {_g(hi, '.0%')}]", _g(e["mean_steps"], ".1f"),
                     _g(alone.get(key, {}).get("ms_per_action"), ".0f"), _g(vh, ".2f"), str(e.get("seeds", "-"))])
    f = pixels.get("frames", {})
    return [f"From pixels ([`presets/results/pixels.json`](presets/results/pixels.json), `make pixels`; {f.get('size', '?')}x"
            f"{f.get('size', '?')} frames of Acrobot-v1's own render, {f.get('train', '?')} for training; success [95% CI over "
            "episodes], mean steps, planner ms per action of one episode planned alone, the render apart "
            "([`benchmarks/pixels_latency.json`](benchmarks/pixels_latency.json)), valid horizon of the probe-decoded angles;"
            " [`docs/pixels.md`](docs/pixels.md)):", "",
            *_lines(["controller", "knows", "success", "mean steps", "ms/action", "valid horizon [s]", "model seeds"], rows), ""]


def render_block(src: Sources) -> str:
    """The whole block, markers included."""
    seeds = max((len(d.get("seeds", [])) for d in src.train.values()), default=0)
    lines = [
        BEGIN,
        WRITTEN,
        "",
        f"Prediction ([`metrics/train/<model>.json`](metrics/train), [`metrics/horizon.json`](metrics/horizon.json); mean over"
        f" {seeds} model seeds): standardised one-step test MSE by start distribution, and the valid horizon [steps] of"
        " open-loop predictions by set (definitions: [`report/README.md`](report/README.md)).",
        "",
        *prediction(src.train, src.horizon),
        "",
        "Swing-up on Gymnasium's Acrobot-v1 ([`metrics/mpc.json`](metrics/mpc.json); success and steps average each episode"
        " over the model seeds first, so it counts once; the verdict against the oracle is tested over model seeds):",
        "",
        *swing_up(src.mpc),
        "",
        *continuous_time(src.horizon_dt, src.rates, src.irregular),
        *task_suite(src.tasks),
        *data_efficiency(src.datasize),
        *model_based_loop(src.mbrl, src.dqn),
        *hidden_state(src.observe),
        *from_pixels(src.pixels, src.pixels_latency),
        *latency(src.bench),
        "Wall time of the last run of each stage ([`metrics/timings/`](metrics/timings/README.md); it excludes the interpreter's"
        " start-up):",
        "",
        *stage_times(src.timings),
        "",
        *ablation(src.presets, src.docs),
        END,
    ]
    return "\n".join(lines)


def _diff(vs: Mapping[str, Any]) -> str:
    s = vs["seed_level"]
    return f"{s['mean_diff']:+.1f} [{s['ci95'][0]:+.1f}, {s['ci95'][1]:+.1f}]"


def headline_findings(src: Sources) -> list[str]:
    """Three answers and the pipeline's cost, each from the file that measured it (the report's Findings hold the rest)."""
    out = []
    mpc, horizon = src.mpc, src.horizon
    if "oracle" in mpc and "oracle_report" in mpc:
        o, r = mpc["oracle"], mpc["oracle_report"]
        out.append(f"- **What made the report fail: its planner first.** With the true dynamics, the report's own planner"
                   f" (`oracle_report`) reaches the line in {r['success_rate']:.0%} of {r['episodes']} episodes (median"
                   f" {r['median_steps']:.0f} steps), this pipeline's CEM in {o['success_rate']:.0%} (median {o['median_steps']:.0f});"
                   " its data, encodings and solver are the other ablation steps ([docs/results.md](docs/results.md)).")
    node = horizon.get("node", {})
    steps = None
    sets = []
    for name, entry in node.items():
        others = entry.get("paired_vs", {})
        capped = all(abs(horizon[m][name].get("valid_horizon_std", 1)) == 0 for m in ["node", *others] if name in horizon.get(m, {}))
        if capped:
            steps = entry.get("valid_horizon")
            sets.append(f"`{name}` not comparable (every seed of every model lasts the whole {steps:.0f}-step window)")
            continue
        vs = "; ".join(f"{v['verdict']} than `{m}` ({horizon[m][name]['valid_horizon']:.1f}), {_diff(v)}"
                       if v["verdict"] in ("better", "worse") else f"{v['verdict']} from `{m}` ({horizon[m][name]['valid_horizon']:.1f}), {_diff(v)}"
                       for m, v in others.items())
        sets.append(f"`{name}` {entry['valid_horizon']:.1f} steps: {vs}")
    if sets:
        out.append("- **Where the NODE predicts longer** (valid horizon, mean over model seeds; difference [95% interval] over model"
                   " seeds, [`metrics/horizon.json`](metrics/horizon.json)): " + "; ".join(sets) + ".")
    node_c = mpc.get("node", {}).get("paired_vs", {})
    if node_c:
        vs = "; ".join(f"{v['verdict']} {'than' if v['verdict'] in ('better', 'worse') else 'to' if v['verdict'] == 'equivalent' else 'from'}"
                       f" `{m}` ({_diff(v)} steps)" for m, v in node_c.items())
        out.append(f"- **Where nothing is detectably better: control.** The NODE's steps to the line on the same {mpc['node']['episodes']}"
                   f" episodes against each other model's: {vs} ([`metrics/mpc.json`](metrics/mpc.json)).")
    walls = [f[timings.STAGE_SECONDS] for f in src.timings.values() if timings.STAGE_SECONDS in f]
    if walls:
        out.append(f"- **What a full run costs**: the stages' last runs took {_duration(sum(walls))} in all on this project's 2-core"
                   " machine ([`metrics/timings/`](metrics/timings/README.md)); `make smoke` runs every stage on tiny params in minutes.")
    return out


def render_headline(src: Sources) -> str:
    """README.md's block, markers included: the swing-up table and the tip-height figure of its episodes."""
    return "\n".join([
        HEADLINE_BEGIN,
        WRITTEN,
        "",
        "Swing-up on Gymnasium's Acrobot-v1 ([`metrics/mpc.json`](metrics/mpc.json); success and steps average each episode"
        " over the model seeds first, so it counts once; the verdict against the oracle is tested over model seeds; every other"
        " result: [docs/results.md](docs/results.md)):",
        "",
        *swing_up(src.mpc),
        "",
        f"![tip height over time in the swing-up episodes]({HEADLINE_FIGURE})",
        "",
        "Findings:",
        "",
        *headline_findings(src),
        "",
        HEADLINE_END,
    ])


def _from_docs(block: str) -> str:
    """``block`` with its links to repository files made relative to docs/ (web links and anchors unchanged)."""
    return re.sub(r"\]\((?!https?://|#|\.\./)([^)]+)\)", r"](../\1)", block)


# Where each block lives: (file, begin marker, end marker, how it is rendered from the sources).
BLOCKS: tuple[tuple[str, str, str, Callable[[Sources], str]], ...] = (
    ("README.md", HEADLINE_BEGIN, HEADLINE_END, render_headline),
    ("docs/results.md", BEGIN, END, lambda src: _from_docs(render_block(src))),
)


def replace_block(text: str, block: str, begin: str = BEGIN, end: str = END) -> str:
    """``text`` with the part from ``begin`` to ``end`` (inclusive) replaced by ``block``."""
    start, stop = text.find(begin), text.find(end)
    if start < 0 or stop < start:
        raise ValueError(f"no {begin} ... {end} block to replace")
    return text[:start] + block + text[stop + len(end):]


def stale_lines(text: str, fresh: str, begin: str = BEGIN, end: str = END, name: str = "docs/results.md") -> list[str]:
    """A unified diff of the block in ``text`` against ``fresh`` (the one its sources give); empty when they agree."""
    current = text[text.find(begin):text.find(end) + len(end)] if begin in text and end in text else ""
    return list(difflib.unified_diff(current.splitlines(), fresh.splitlines(), name, "from the sources", lineterm=""))


def check(root: Path) -> list[str]:
    """The diff of every block under ``root`` against its sources; empty when all agree."""
    src = load_sources(root)
    return [line for name, begin, end, render in BLOCKS
            for line in stale_lines((root / name).read_text(), render(src), begin, end, name)]


def main(argv: Sequence[str] | None = None) -> int:
    """Rewrite (or with ``--check`` compare) every block; exit status 1 when a check fails."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", default=".", help="repository root: the sources are read from it and its README.md and docs/ rewritten")
    parser.add_argument("--check", action="store_true", help="compare only; print a diff and exit 1 when stale")
    args = parser.parse_args(argv)
    root = Path(args.root)
    if args.check:
        diff = check(root)
        print("\n".join(diff) if diff else "README.md and docs/results.md agree with their sources")
        return 1 if diff else 0
    src = load_sources(root)
    for name, begin, end, render in BLOCKS:
        path = root / name
        text = path.read_text()
        new = replace_block(text, render(src), begin, end)
        if new != text:
            path.write_text(new)
        print(f"{path}: block {'rewritten' if new != text else 'already up to date'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
