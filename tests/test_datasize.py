"""The data-size study's experiments, budget rules and summary, and its report section."""

import yaml

from nodempc.config import parse_params
from nodempc.report import datasize as report_data
from nodempc.studies import datasize
from nodempc.studies.presets import apply


def test_every_experiment_gives_valid_params_with_enough_episodes_to_split():
    base = yaml.safe_load(open("params.yaml").read())
    for name, sets in datasize.experiments().items():
        p = parse_params(apply(base, sets), name)
        episodes = p.collect.samples // p.collect.episode_length
        assert episodes >= 10 and p.collect.episode_length >= p.train.gru.window + 2, name  # a GRU window fits an episode
        assert p.train.common.iterations % p.train.common.eval_every == 0 and p.mpc.rates == [] and p.mpc.extra_costs == []
    assert datasize.iterations(100) == 2000 and datasize.iterations(2000) == 4000 and datasize.iterations(50000) == 10000
    assert len(datasize.experiments()) == len(datasize.SIZES) * len(datasize.STARTS) * datasize.REPLICATES
    seeds = {(sets["collect.start"], sets["collect.samples"]): set() for sets in datasize.experiments().values()}
    for sets in datasize.experiments().values():  # each replicate of a size: its own data (seed) and one model seed
        seeds[(sets["collect.start"], sets["collect.samples"])].add(sets["seed"])
        assert sets["train.common.seeds"] == 1
    assert all(len(v) == datasize.REPLICATES for v in seeds.values())


def test_rows_say_whether_a_replicate_had_its_own_data(tmp_path):
    import json

    def export(name, seeds):
        d = tmp_path / name / "metrics"
        (d / "train").mkdir(parents=True)
        mpc = {"oracle": {"mean_steps": 66.0}, **{m: {"per_seed": [{"seed": s, "success_rate": 1.0, "mean_steps": 70.0, "episodes": 20}
                                                                   for s in seeds]} for m in ("gru", "mlp", "node")}}
        (d / "mpc.json").write_text(json.dumps(mpc))
        (d / "horizon.json").write_text(json.dumps({m: {"reset": {"valid_horizon": 9.0}} for m in ("gru", "mlp", "node")}))
        for m in ("gru", "mlp", "node"):
            (d / "train" / f"{m}.json").write_text(json.dumps({"test_mse_per_seed": [0.1] * len(seeds)}))

    export("datasize-mixture-100-r0", [0])
    export("datasize-mixture-100-r1", [1])
    export("datasize-mixture-200", [0, 1, 2])  # the older layout, read where no replicate of its size was exported
    export("datasize-mixture-100", [0, 1, 2])  # superseded by the replicates of the same size
    rows = datasize.rows(tmp_path, default=None)
    by = {(r["transitions"], r["data"]) for r in rows}
    assert by == {(100, "own"), (200, "shared")} and len(rows) == 3 * 2 + 3 * 3


def _row(n, model, seed, success, steps):
    return {"start": "mixture", "transitions": n, "model": model, "seed": seed, "success_rate": success, "mean_steps": steps,
            "oracle_mean_steps": 66.0, "valid_horizon_energy_bounded": 10.0, "valid_horizon_swing_up": 20.0}


def test_the_smallest_size_is_the_one_from_which_every_larger_size_passes():
    # The first size that passes is no threshold when a larger one fails again (issue 25's finding).
    rows = [_row(100, "node", 0, 1.0, 70.0), _row(500, "node", 0, 0.95, 90.0), _row(1000, "node", 0, 1.0, 70.0),
            _row(2000, "node", 0, 1.0, 69.0)]
    assert datasize.smallest(rows, "mixture", "node") == {"all_seeds_100pct": 1000, "steps_within_10pct": 1000}
    rows.append(_row(5000, "node", 0, 0.9, 200.0))  # the largest fails: no threshold within the sizes run
    assert datasize.smallest(rows, "mixture", "node") == {"all_seeds_100pct": None, "steps_within_10pct": None}


def test_smallest_sizes_need_every_seed():
    rows = [_row(100, "node", 0, 1.0, 90.0), _row(100, "node", 1, 0.9, 95.0),  # one seed short of 100%
            _row(500, "node", 0, 1.0, 75.0), _row(500, "node", 1, 1.0, 74.0),  # 74.5 steps: 12.9% above the oracle
            _row(1000, "node", 0, 1.0, 70.0), _row(1000, "node", 1, 1.0, 71.0)]
    assert datasize.smallest(rows, "mixture", "node") == {"all_seeds_100pct": 500, "steps_within_10pct": 1000}
    assert datasize.smallest(rows, "mixture", "mlp") == {"all_seeds_100pct": None, "steps_within_10pct": None}
    summary = {"rows": rows, "smallest": {"mixture": {"node": datasize.smallest(rows, "mixture", "node")}},
               "rules": {"episode_length": "e", "iterations": "i"}}
    text = "\n".join(report_data.section(summary, None, "../presets/results"))
    assert "| 100 | 66 st | - | - | 95% (90%-100%), 92 st, vh 10/20 |" in text
    assert "node 500 / 1,000" in text and "gru not by 1,000 / not by 1,000" in text and "every larger size run (up to 1,000)" in text
    # Recomputed at seed level from the rows (each seed's mean steps minus the oracle's 66; t over the 2 seeds; Holm over 3)
    assert "../presets/results/datasize.png" in text and "| 1,000 | - | - | +4.5 [-1.9, +10.9]: no detectable difference |" in text
    assert "**older code** (no provenance)" in text and "share one dataset among their model seeds" in text  # rows without `data`
    assert report_data.section(None, None, "x") == []
