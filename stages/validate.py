"""Stage validate: the whole params.yaml, and the frames stage's settings, checked before any other stage runs.

DVC deletes a stage's outputs before it runs the stage's command, so a stage cannot keep its outputs by
refusing bad params itself. This stage is the root of the graph (collect depends on its output, every
other stage on collect's), so DVC stops here, before deleting anything else. Its output is persistent
(never deleted) and constant: a params change reruns this stage and then only the stages whose own
params or inputs changed. The frames stage's params live in presets/studies.yaml (``pixels.study``): checked here
too, so that a bad frame size deletes no frames either.
"""

import _env  # noqa: F401

# isort: split
import argparse
import logging

from nodempc.cli import run_stage
from nodempc.config import Params
from nodempc.io import write_text
from nodempc.pixels.frames import STUDIES, read_spec

log = logging.getLogger("nodempc.validate")
VALID = "params.yaml passed nodempc.config validation\n"  # constant: downstream stages see no change


def main(params: Params, args: argparse.Namespace) -> None:
    spec = read_spec(args.studies)
    write_text(args.out, VALID)
    log.info("params valid (%d models, %d MPC episodes); frames %d px", len(params.models), params.mpc.episodes, spec.size)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="data/validated")
    parser.add_argument("--studies", default=str(STUDIES), help="the frames stage's settings (pixels.study)")
    run_stage("validate", main, parser)
