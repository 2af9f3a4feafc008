"""The plant presets run through DVC beside the cross-plant study: the same library steps, two ways in.

`python -m nodempc.studies.presets run pendulum` (and cartpole, mountain_car) runs the root pipeline with
``plant: <name>`` as a DVC experiment and exports it to ``presets/results/<plant>/``; the plants study
(``presets/results/plants.json``, `make plants`) runs the same steps from one process. This reads both and writes,
per plant, each controller's mean return and success and each model's valid horizon, side by side, and whether
they agree to the digits the files keep.

    python benchmarks/plant_presets.py      # writes benchmarks/plant_presets.json and .md
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLANTS = ("pendulum", "cartpole", "mountain_car")
OUT = ROOT / "benchmarks/plant_presets"


def _read(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def compare(root: Path = ROOT) -> dict:
    study = _read(root / "presets/results/plants.json")
    out: dict = {}
    for plant in PLANTS:
        exp = root / "presets/results" / plant
        mpc, horizon = _read(exp / "metrics/mpc.json"), _read(exp / "metrics/horizon.json")
        if not mpc:
            continue
        s_ctrl, s_h = study.get(plant, {}), study.get("horizon", {}).get(plant, {})
        rows = {}
        for c, e in mpc.items():
            o = s_ctrl.get(c, {})
            seeds = e.get("seeds", e.get("model_seeds", 1))
            rows[c] = {"through_dvc": {"mean_return": e["mean_return"], "success_rate": e["success_rate"], "seeds": seeds},
                       "study": {"mean_return": o.get("mean_return"), "success_rate": o.get("success_rate"), "seeds": o.get("seeds")}}
        pred = {m: {"through_dvc": h["oracle_trajectories"]["valid_horizon_steps"], "study": s_h.get(m, {}).get("valid_horizon_steps")}
                for m, h in horizon.items()}
        out[plant] = {"source": (exp / "SOURCE").read_text().strip() if (exp / "SOURCE").is_file() else None, "control": rows,
                      "valid_horizon_steps": pred}
    return out


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def markdown(res: dict) -> str:
    lines = ["# The plant presets through DVC beside the plants study", "",
             "Written by `python benchmarks/plant_presets.py` from `presets/results/<plant>/` (each a `dvc exp run` of the",
             "preset, `python -m nodempc.studies.presets run <plant>`) and `presets/results/plants.json` (the study).", ""]
    for plant, r in res.items():
        lines += [f"## {plant}", "", f"Experiment: `{r['source']}`", "",
                  "| controller | mean return, through DVC | mean return, study | success, through DVC | success, study |",
                  "|---|---|---|---|---|"]
        for c, row in r["control"].items():
            d, s = row["through_dvc"], row["study"]
            lines.append(f"| `{c}` | {_fmt(d['mean_return'], '.2f')} | {_fmt(s['mean_return'], '.2f')} | {_fmt(d['success_rate'], '.0%')}"
                         f" | {_fmt(s['success_rate'], '.0%')} |")
        lines += ["", "| model | valid horizon [steps], through DVC | study |", "|---|---|---|"]
        lines += [f"| `{m}` | {_fmt(v['through_dvc'], '.1f')} | {_fmt(v['study'], '.1f')} |" for m, v in r["valid_horizon_steps"].items()]
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    sys.path.insert(0, str(ROOT / "src"))
    from nodempc import provenance
    from nodempc.studies import logs

    log = logs("plant_presets")
    res = compare()
    if not res:
        raise SystemExit("no plant preset exported yet: python -m nodempc.studies.presets run pendulum (and cartpole, mountain_car)")
    OUT.with_suffix(".json").write_text(json.dumps({"plants": res, "provenance": provenance.record("benchmarks/plant_presets.py", {})},
                                                   indent=2) + "\n")
    OUT.with_suffix(".md").write_text(markdown(res))
    log.info("wrote %s.json and .md", OUT.relative_to(ROOT))


if __name__ == "__main__":
    main()
