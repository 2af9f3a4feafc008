"""The report's continuous-time section: prediction at any step (metrics/horizon_dt.json) and control at
other rates (metrics/rates.json), for this run and for the irregular-samples study beside it."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

from nodempc.report.tables import table

TRAIN_DT = 0.2  # [s] Acrobot-v1's step, at which fixed-step models are trained
PLANT = "plant"


def _dts(horizon_dt: Mapping[str, Any]) -> list[str]:
    keys = {k for by_set in horizon_dt.values() for by_dt in by_set.values() for k in by_dt}
    return sorted(keys, key=float)


def _vh(d: Mapping[str, Any] | None, key: str = "valid_horizon_s") -> str:
    """A valid-horizon cell: "n/a" where the model does not answer, mean ± sd over seeds otherwise."""
    if not d or not d.get("answers"):
        return "n/a"
    if key not in d:
        return "-"
    std = d.get(f"{key}_std")
    return f"{d[key]:.2f} ± {std:.2f}" if std else f"{d[key]:.2f}"


def horizon_tables(horizon_dt: Mapping[str, Mapping[str, Mapping[str, Any]]], train_range: tuple[float, float] | None) -> list[str]:
    """Two tables per set: valid horizon [s] of each model at each query step against the exact flow (the physics, first)
    and against the plant at that step (one RK4 step of dt), random actions every step / the 0.2 s signal held; the plant's
    own row against the exact flow in the first."""
    dts = _dts(horizon_dt)
    sets = list(next(iter(horizon_dt.values())))

    def head(dt: str) -> str:
        inside = train_range is None and float(dt) == TRAIN_DT or train_range is not None and train_range[0] <= float(dt) <= train_range[1]
        return f"{dt} s" + ("" if inside else " (outside training)")

    def cells(by_dt: Mapping[str, Any], key: str) -> list[str]:
        return [f"{_vh(by_dt.get(d), key)} / {_vh(by_dt.get(d), f'{key}_held')}" if (by_dt.get(d) or {}).get("answers") else "n/a" for d in dts]

    out = []
    for set_name in sets:
        exact = [["plant (one RK4 step of dt)" if m == PLANT else m, *cells(by_set[set_name], "valid_horizon_s_exact")]
                 for m, by_set in horizon_dt.items()]
        plant = [[m, *cells(by_set[set_name], "valid_horizon_s")] for m, by_set in horizon_dt.items() if m != PLANT]
        out += [f"Set `{set_name}`, valid horizon [s] against the **exact flow** (random action every step / the 0.2 s signal held; "
                "mean ± sd over model seeds):", "", table(["model", *[head(d) for d in dts]], exact), "",
                f"Set `{set_name}`, the same predictions against the plant at each step (Gymnasium's one RK4 step of dt, which a NODE "
                "with the plant's scheme can reproduce, truncation error included):", "", table(["model", *[head(d) for d in dts]], plant), ""]
    return out


def _rate_cell(d: Mapping[str, Any] | None) -> str:
    if not d or not d.get("answers"):
        return "n/a"
    lo, hi = d["success_rate_ci95"]
    return f"{d['success_rate']:.0%} [{lo:.0%}, {hi:.0%}], {d['mean_seconds']:.2f} s"


def _paired(d: Mapping[str, Any] | None, key: str) -> str:
    """A rates.json comparison in a cell: its difference [s], the interval that carries its verdict, and the verdict."""
    if not d or key not in d:
        return "-"
    p = d[key]
    if "verdict" not in p:  # a file from before the seed-level protocol: its episode interval, unjudged
        lo, hi = p["ci95"]
        return f"{p['mean_diff_seconds']:+.2f} s [{lo:+.2f}, {hi:+.2f}] (episodes only)"
    by_seeds = p.get("replicate", "seeds") == "seeds"
    sl = p["seed_level"]
    d_, ci = (sl["mean_diff"], sl["ci95"]) if by_seeds else (p["mean_diff_seconds"], p["ci95"])
    interval = f" [{ci[0]:+.2f}, {ci[1]:+.2f}]" if ci else ""
    return f"{d_:+.2f} s{interval}: {p['verdict']}"


def ratestable(rates: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> list[str]:
    """Success [95% Wilson] and mean seconds to the line of each controller at each rate, with the paired differences."""
    keys = list(rates)
    names = list(dict.fromkeys(n for by in rates.values() for n in by))
    first = keys[0]
    rows = []
    for n in names:
        row = [n, *[_rate_cell(rates[k].get(n)) for k in keys]]
        row += [_paired(rates[k].get(n), "paired_vs_oracle") for k in keys]
        row += [_paired(rates[k].get(n), f"paired_vs_{first}s") for k in keys[1:]]
        rows.append(row)
    header = ["controller", *[f"{k} s: success, mean time" for k in keys], *[f"{k} s: vs oracle at {k} s" for k in keys],
              *[f"{k} s: vs itself at {first} s" for k in keys[1:]]]
    return [table(header, rows), ""]


def _get(horizon_dt: Mapping[str, Any], m: str, set_name: str, dt: float, key: str = "valid_horizon_s") -> float | None:
    d = horizon_dt.get(m, {}).get(set_name, {}).get(f"{dt:g}", {})
    return d.get(key) if d.get("answers") else None


def transfer_findings(horizon_dt: Mapping[str, Any], model: str = "node") -> list[str]:
    """The fixed-step NODE at other steps against its own valid horizon at 0.2 s, per set, against the exact flow."""
    out = []
    for set_name in ("energy_bounded", "swing_up"):
        for key, label in (("valid_horizon_s_exact", "random actions every step"), ("valid_horizon_s_exact_held", "the 0.2 s signal held")):
            base = _get(horizon_dt, model, set_name, TRAIN_DT, key)
            if not base:
                continue
            parts = []
            for dt in (0.1, 0.05):
                v = _get(horizon_dt, model, set_name, dt, key)
                if v is not None:
                    parts.append(f"{v:.2f} s at {dt:g} s ({v / base:.0%})")
            if parts:
                out.append(f"- `{set_name}`, {label}: {base:.2f} s at 0.2 s; " + ", ".join(parts) + ".")
    return out


def breaks_first(horizon_dt: Mapping[str, Any], seconds: float, model: str = "node") -> list[str]:
    """What fails first as the step grows: the plant's one RK4 step against the exact flow, or the model against the plant
    (neither, where both last the whole span of ``seconds``)."""
    out = []
    steps = sorted(float(d) for d in _dts(horizon_dt))
    for set_name in ("energy_bounded", "swing_up"):
        for dt in (d for d in steps if d > TRAIN_DT):
            plant = _get(horizon_dt, PLANT, set_name, dt, "valid_horizon_s_exact")
            vs_plant, vs_exact = _get(horizon_dt, model, set_name, dt), _get(horizon_dt, model, set_name, dt, "valid_horizon_s_exact")
            plant_02 = _get(horizon_dt, PLANT, set_name, TRAIN_DT, "valid_horizon_s_exact")
            if None in (plant, vs_plant, vs_exact, plant_02):
                continue
            if min(plant, vs_plant) >= seconds - 1e-9:
                first = f"neither within the {seconds:g} s span"
            elif plant < vs_plant:
                first = "the reference: the plant's own RK4 step leaves the exact flow sooner than the model leaves the plant"
            elif vs_plant < plant:
                first = "the model: it leaves the plant at that step sooner than the plant leaves the exact flow"
            else:
                first = "both at once"
            out.append(f"- `{set_name}` at {dt:g} s: the plant (one RK4 step of {dt:g} s) tracks the exact flow for {plant:.2f} s "
                       f"({plant_02:.2f} s at 0.2 s); the `{model}` tracks that plant for {vs_plant:.2f} s and the exact flow for "
                       f"{vs_exact:.2f} s. What breaks first is {first}.")
    return out


def irregular_findings(horizon_dt: Mapping[str, Any], train_range: Sequence[float]) -> list[str]:
    """The irregular study's NODE against the best dt-input baseline at each query step: against the exact flow first, the
    plant at that step beside it (where the NODE may reproduce the plant's own truncation error), and the seed-level verdict
    where the file holds one."""
    out = []
    for set_name in ("energy_bounded", "swing_up"):
        for dt in (float(d) for d in _dts(horizon_dt)):
            node, node_plant = _get(horizon_dt, "node", set_name, dt, "valid_horizon_s_exact"), _get(horizon_dt, "node", set_name, dt)
            base = {m: _get(horizon_dt, m, set_name, dt, "valid_horizon_s_exact") for m in horizon_dt if m not in ("node", PLANT)}
            base = {m: v for m, v in base.items() if v is not None}
            if node is None or not base:
                continue
            best = max(base, key=lambda m: base[m])
            outside = not train_range[0] <= dt <= train_range[1]
            ratio = node / base[best] if base[best] else float("inf")
            best_plant = _get(horizon_dt, best, set_name, dt)
            beside = (f"; against the plant at {dt:g} s: {node_plant:.2f} s and {best_plant:.2f} s, {node_plant / best_plant:.2f}x"
                      if node_plant is not None and best_plant else "")
            pair = horizon_dt["node"][set_name].get(f"{dt:g}", {}).get("paired_vs", {}).get(best)
            verdict = f"; over model seeds: {pair['verdict']}" if pair and "verdict" in pair else ""
            out.append(f"- `{set_name}` at {dt:g} s{' (outside training)' if outside else ''}: against the exact flow NODE {node:.2f} s, "
                       f"best dt-input baseline `{best}` {base[best]:.2f} s: {ratio:.2f}x{beside}{verdict}.")
    return out


def older_code(study: Mapping[str, Any]) -> str:
    """What an exported study's files were made by, where they predate the seed-level protocol (no verdicts in them)."""
    rates = study.get("rates") or {}
    judged = any("verdict" in c for by in rates.values() for r in by.values() for c in r.values() if isinstance(c, dict))
    if judged:
        return ""
    ref = study.get("source", "")
    commit = ref.split("/")[2] + ref.split("/")[3][:5] if ref.startswith("refs/exps/") and ref.count("/") >= 4 else "unknown"
    return (f"; **made by older code** (the commit `{commit}` its ref names, before the seed-level protocol and the interpolated "
            "valid horizon: its horizons count the first failing step and its paired intervals are over episodes only); rerun it "
            "with `make irregular`")


def _scheme(node: Mapping[str, Any]) -> str:
    names = {"rk4_classic": "classic RK4, the plant's scheme", "rk4": "torchdiffeq's rk4, the 3/8 rule"}
    method = names.get(node["method"], node["method"])
    if node.get("step_size"):
        return f"{method}, sub-steps of at most {node['step_size']:g} s"
    return f"one step of {method} over dt" + (", as the plant" if node["method"] == "rk4_classic" else "")


def _steps_per_rate(mpc: Mapping[str, Any]) -> str:
    """ "at 0.1 s: 30 planned steps within 1,000" for each rate of ``mpc``."""
    h, cap = mpc["planner"]["horizon"] * TRAIN_DT, mpc["max_steps"] * TRAIN_DT
    return "; ".join(f"at {r:g} s: {round(h / r)} planned steps within {round(cap / r):,}" for r in mpc["rates"])


def section(params: Mapping[str, Any], horizon_dt: Mapping[str, Any] | None, rates: Mapping[str, Any] | None, figures: str,
            study: Mapping[str, Any] | None = None, study_root: str | None = None) -> list[str]:
    """The continuous-time section; empty without this run's horizon_dt and rates metrics.

    Args:
        study: the exported irregular study, {"params", "horizon_dt", "rates", "source"} (optional).
        study_root: its folder relative to the report.
    """
    if not horizon_dt or not rates:
        return []
    h = params["horizon"]
    out = [
        "## Continuous time: one NODE queried at any step, controlling at a rate it never saw",
        "",
        f"Every model that can answer at a step dt predicts over the same {h['seconds']:g} s (stage `horizon_dt`): the NODE "
        f"integrates its field over dt ({_scheme(params['train']['node'])}); a model trained at the fixed 0.2 s step answers "
        "only there (n/a elsewhere, never composed of 0.2 s steps); one with a dt input (the irregular study) takes dt as an input. "
        "The reference that leads is the **exact flow** (RK4 with 5 ms sub-steps: the physics). Beside it, each model is also "
        "scored against Gymnasium's Acrobot-v1 with `env.unwrapped.dt = dt`, one classic RK4 step of dt: what a controller at that "
        "rate acts on, but not the physics. A NODE integrating with the plant's own scheme can reproduce that plant's truncation "
        "error, which a dt-input model must learn, so only the exact flow compares them fairly; the row *plant* scores the plant "
        "itself against the exact flow. Starts as in the horizon stage (the swing-up set: along true-dynamics swing-ups); a "
        "recurrent model reads a history at the query's step first. Valid horizon: median over starts of the time at which the "
        f"error first passes {h['threshold']} rad, the crossing interpolated in time between the last step below and the first "
        "above, so horizons at different steps compare. The NODE against each other model at 0.2 s, over model seeds: "
        "`paired_vs` in `metrics/horizon_dt.json` (`docs/statistics.md`).",
        "",
        *horizon_tables(horizon_dt, None),
        f"![valid horizon against the query step]({os.path.join(figures, 'horizon_dt/valid_horizon.png')})",
        "",
        f"![error against time at each step]({os.path.join(figures, 'horizon_dt/error.png')})",
        "",
        "The NODE trained at 0.2 s, queried at finer steps, against its own valid horizon at 0.2 s:",
        "",
        *transfer_findings(horizon_dt),
        "",
        "When the step grows:",
        "",
        *(breaks_first(horizon_dt, h["seconds"]) or ["- (no query step above 0.2 s in `horizon.dts`)"]),
        "",
        "### Control at other rates",
        "",
        f"Stage `rates`: at each step of `mpc.rates` the oracle and every model that answers there plan and act on Acrobot-v1 "
        f"with its dt set, on the same {params['mpc']['episodes']} episode seeds as stage `mpc`, every model seed. The planning "
        f"horizon stays {params['mpc']['planner']['horizon'] * TRAIN_DT:g} s and the cap {params['mpc']['max_steps'] * TRAIN_DT:g} s "
        f"({_steps_per_rate(params['mpc'])}); the cost weighs each predicted state by dt / 0.2 s, so it counts "
        "seconds. Time to the line in seconds (never reached: the cap), each episode averaged over the controller's model seeds "
        "first. The paired columns give the difference [s], its 95% interval over model seeds (over episodes for the oracle "
        "against itself) and the verdict, with Holm's correction over the file's comparisons (`docs/statistics.md`).",
        "",
        *ratestable(rates),
        f"![control at each rate]({os.path.join(figures, 'rates/summary.png')})",
        "",
    ]
    if study:
        sp = study["params"]
        lo, hi = sp["collect"]["dt_range"]
        out += [
            "### Irregular samples (study `irregular`)",
            "",
            f"`presets/studies.yaml`: the same {sp['collect']['samples']} transitions, each with its own step uniform over "
            f"[{lo:g}, {hi:g}] s (the data's `dt` column); the NODE integrates each sample over its dt (rescaled time), the MLP and "
            f"GRU take dt as an input. Source: `{study.get('source', 'unknown')}`{older_code(study)}.",
            "",
            *horizon_tables(study["horizon_dt"], (lo, hi)),
            "The NODE against the best dt-input baseline:",
            "",
            *irregular_findings(study["horizon_dt"], (lo, hi)),
            "",
        ]
        if study.get("rates"):
            out += ["Control at each rate with the irregular-data models:", "", *ratestable(study["rates"])]
        if study_root:
            out += [f"![irregular: valid horizon against the query step]({study_root}/metrics/figures/horizon_dt/valid_horizon.png)", ""]
    return out
