"""Stage split: train/test split of the transitions by episode."""

import _env  # noqa: F401

# isort: split
import argparse
import logging

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params, flatten
from nodempc.data import plant_data, read_table, split_by_episode, write_table
from nodempc.io import write_json
from nodempc.plants import get_plant

log = logging.getLogger("nodempc.split")


def main(params: Params, args: argparse.Namespace) -> None:
    if params.plant != "acrobot":
        return split_plant(params, args)
    table = read_table(args.input)
    train, test = split_by_episode(table, params.split.test_fraction, params.seed)
    with tracking.stage_run("split", params.model_dump()) as run:
        run.log_params(flatten({"seed": params.seed, "split": params.split.model_dump()}))
        write_table(train, args.train)
        write_table(test, args.test)
        run.log_datasets({args.input: "read", args.train: "written", args.test: "written"})
        metrics = {"train_rows": train.num_rows, "test_rows": test.num_rows}
        write_json(args.metrics, metrics)
        run.log_metrics({f"split/{k}": v for k, v in metrics.items()})
        log.info("read %s; wrote %d train rows to %s, %d test rows to %s", args.input, train.num_rows, args.train, test.num_rows, args.test)


def split_plant(params: Params, args: argparse.Namespace) -> None:
    """Another plant: ``plants.<plant>.test_fraction`` of its episodes held out (``plant_data.split_indices``)."""
    plant, s = get_plant(params.plant), params.plant_settings()
    episodes, ids = plant_data.from_table(plant_data.read(args.input, plant), plant)
    kept, held = plant_data.split_indices(len(ids), s.test_fraction, params.seed)
    train = plant_data.to_table(episodes.subset(kept), plant, [ids[i] for i in kept])
    test = plant_data.to_table(episodes.subset(held), plant, [ids[i] for i in held])
    with tracking.stage_run("split", params.model_dump()) as run:
        run.log_params(flatten({"seed": params.seed, "plant": params.plant, f"plants.{params.plant}.test_fraction": s.test_fraction}))
        plant_data.write(train, args.train, plant)
        plant_data.write(test, args.test, plant)
        run.log_datasets({args.input: "read", args.train: "written", args.test: "written"})
        metrics = {"plant": params.plant, "train_rows": train.num_rows, "test_rows": test.num_rows, "train_episodes": len(kept),
                   "test_episodes": len(held)}
        write_json(args.metrics, metrics)
        run.log_metrics({f"split/{k}": v for k, v in metrics.items() if not isinstance(v, str)})
        log.info("%s: wrote %d train rows to %s, %d test rows to %s", params.plant, train.num_rows, args.train, test.num_rows, args.test)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--input", default="data/raw/transitions.parquet")
    parser.add_argument("--train", default="data/split/train.parquet")
    parser.add_argument("--test", default="data/split/test.parquet")
    parser.add_argument("--metrics", default="metrics/split.json")
    run_stage("split", main, parser)
