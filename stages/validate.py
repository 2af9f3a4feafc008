"""Stage validate: the whole params.yaml, checked before any other stage runs.

DVC deletes a stage's outputs before it runs the stage's command, so a stage cannot keep its outputs by
refusing bad params itself. This stage is the root of the graph (collect depends on its output, every
other stage on collect's), so DVC stops here, before deleting anything else. Its output is persistent
(never deleted) and constant: a params change reruns this stage and then only the stages whose own
params or inputs changed.
"""

import _env  # noqa: F401

# isort: split
import argparse
import logging

from nodempc.cli import run_stage
from nodempc.config import Params
from nodempc.io import write_text

log = logging.getLogger("nodempc.validate")
VALID = "params.yaml passed nodempc.config validation\n"  # constant: downstream stages see no change


def main(params: Params, args: argparse.Namespace) -> None:
    write_text(args.out, VALID)
    log.info("params valid (%d models, %d MPC episodes)", len(params.models), params.mpc.episodes)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="data/validated")
    run_stage("validate", main, parser)
