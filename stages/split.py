"""Stage split: train/test split of the transitions by episode."""

import _env  # noqa: F401

# isort: split
import argparse
import logging

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params, flatten
from nodempc.data import read_table, split_by_episode, write_table
from nodempc.io import write_json

log = logging.getLogger("nodempc.split")


def main(params: Params, args: argparse.Namespace) -> None:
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


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--input", default="data/raw/transitions.parquet")
    parser.add_argument("--train", default="data/split/train.parquet")
    parser.add_argument("--test", default="data/split/test.parquet")
    parser.add_argument("--metrics", default="metrics/split.json")
    run_stage("split", main, parser)
