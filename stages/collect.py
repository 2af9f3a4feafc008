"""Stage collect: random-action transitions of Acrobot-v1 to Parquet (with what ``observe`` shows of each step, under partial observation;
another plant's, ``plant: pendulum`` and the like: ``collect_plant``)."""

import _env  # noqa: F401

# isort: split
import argparse
import logging
import time
from collections import Counter

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params, flatten
from nodempc.data import collect, plant_data, with_observations, write_table
from nodempc.io import write_json
from nodempc.plants import get_plant
from nodempc.plants.settings import as_dict
from nodempc.tracking import timings

log = logging.getLogger("nodempc.collect")


def main(params: Params, args: argparse.Namespace) -> None:
    if params.plant != "acrobot":
        return collect_plant(params, args)
    p = params.collect
    with tracking.stage_run("collect", params.model_dump()) as run:
        run.log_params(flatten({"seed": params.seed, "collect": p.model_dump(), "observe": params.observe.model_dump()}))
        tic = time.perf_counter()
        table = collect(p.samples, p.episode_length, p.start, p.mixture, p.max_energy, params.seed, progress=True,
                        timing=p.timing, dt_range=tuple(p.dt_range))
        if params.observe.partial:  # the true state stays beside the observations, for evaluation only
            table = with_observations(table, params.observe.model())
        seconds = time.perf_counter() - tic
        write_table(table, args.out)
        run.log_datasets({args.out: "written"})
        starts = Counter(table["start"].to_pylist())
        metrics = {"rows": table.num_rows, "episodes": len(set(table["episode"].to_pylist()))}
        metrics.update({f"rows_{k}": v for k, v in sorted(starts.items())})
        dts = table["dt"].to_numpy()
        metrics.update(timing=p.timing, dt_min=float(dts.min()), dt_max=float(dts.max()), dt_mean=float(dts.mean()))
        if params.observe.partial:
            metrics.update(observe=params.observe.model().name, observed_fraction=float(table["observed"].to_numpy().mean()))
        write_json(args.metrics, metrics)
        timings.record("collect", {"seconds": seconds})
        run.log_metrics({f"collect/{k}": v for k, v in {**metrics, "seconds": seconds}.items() if not isinstance(v, str)})
        run.log_artifact(args.metrics)
        log.info("wrote %d transitions (%s) to %s in %.2f s", table.num_rows, dict(starts), args.out, seconds)


def collect_plant(params: Params, args: argparse.Namespace) -> None:
    """Another plant: ``plants.<plant>.episodes`` random-action episodes (reset and coverage-box starts) through its
    batched dynamics, each ended at its termination, in the plant's own Parquet layout (``data.plant_data``)."""
    plant, s = get_plant(params.plant), params.plant_settings()
    with tracking.stage_run("collect", params.model_dump()) as run:
        run.log_params(flatten({"seed": params.seed, "plant": params.plant, "plants": {params.plant: as_dict(s)}}))
        tic = time.perf_counter()
        episodes = plant_data.collect(plant, s, params.seed)
        table = plant_data.to_table(episodes, plant)
        seconds = time.perf_counter() - tic
        plant_data.write(table, args.out, plant)
        run.log_datasets({args.out: "written"})
        starts = Counter(table["start"].to_pylist())
        metrics = {"plant": params.plant, "rows": table.num_rows, "episodes": len(episodes.states),
                   **{f"rows_{k}": v for k, v in sorted(starts.items())},
                   "terminated_episodes": int(sum(len(a) < s.episode_length for a in episodes.actions)), "dt": plant.DT}
        write_json(args.metrics, metrics)
        timings.record("collect", {"seconds": seconds})
        run.log_metrics({f"collect/{k}": v for k, v in {**metrics, "seconds": seconds}.items() if not isinstance(v, str)})
        run.log_artifact(args.metrics)
        log.info("%s: wrote %d transitions of %d episodes (%s) to %s in %.2f s", params.plant, table.num_rows, len(episodes.states),
                 dict(starts), args.out, seconds)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="data/raw/transitions.parquet")
    parser.add_argument("--metrics", default="metrics/collect.json")
    run_stage("collect", main, parser)
