"""Stage collect: random-action transitions of Acrobot-v1 to Parquet (with what ``observe`` shows of each step, under partial observation)."""

import _env  # noqa: F401

# isort: split
import argparse
import logging
import time
from collections import Counter

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params, flatten
from nodempc.data import collect, with_observations, write_table
from nodempc.io import write_json
from nodempc.tracking import timings

log = logging.getLogger("nodempc.collect")


def main(params: Params, args: argparse.Namespace) -> None:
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


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="data/raw/transitions.parquet")
    parser.add_argument("--metrics", default="metrics/collect.json")
    run_stage("collect", main, parser)
