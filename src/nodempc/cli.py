"""What every stage entry point shares: logging, params validation, clean errors and signals."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import time
from collections.abc import Callable
from types import FrameType

from nodempc.config import Params, ParamsError, load_params
from nodempc.data import DataError
from nodempc.models.training import CheckpointError, DivergenceError
from nodempc.tracking import timings

log = logging.getLogger("nodempc")

# Errors a user can cause and fix: reported as one line, exit status 2, no traceback.
USER_ERRORS = (ParamsError, DataError, CheckpointError, DivergenceError, FloatingPointError)


def _sigterm(signum: int, frame: FrameType | None) -> None:  # noqa: ARG001
    raise KeyboardInterrupt(f"signal {signum}")


def stage_name(name: str, args: argparse.Namespace) -> str:
    """The stage's name for its timings: DVC's own (``DVC_STAGE``, e.g. ``train@mlp``) when DVC runs it,
    else ``name`` with its ``{field}`` placeholders filled from the arguments (``train@{model}``)."""
    dvc_stage = os.environ.get("DVC_STAGE", "").rpartition(":")[2]  # "sub/dvc.yaml:train@mlp" -> "train@mlp"
    return dvc_stage or name.format(**vars(args))


def run_stage(name: str, main: Callable[[Params, argparse.Namespace], None], parser: argparse.ArgumentParser) -> None:
    """Parse arguments, validate params.yaml, run ``main`` and turn failures into one clear line.

    On success the stage's wall time (seconds from before the params are read until ``main`` has
    returned) is merged into its timing file, ``metrics/timings/<stage>.json`` (key
    ``timings.STAGE_SECONDS``; see ``stage_name``). Exit status: 0 on success, 2 for a user error
    (bad params, bad input file, diverged model), 130 when interrupted; anything else is a bug and
    keeps its traceback.
    """
    parser.add_argument("--params", default="params.yaml", help="params file (default: params.yaml)")
    args = parser.parse_args()
    name = stage_name(name, args)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s [" + name + "] %(message)s", datefmt="%H:%M:%S")
    signal.signal(signal.SIGTERM, _sigterm)
    tic = time.perf_counter()
    try:
        params = load_params(args.params)
        main(params, args)
    except USER_ERRORS as err:
        log.error("%s failed: %s", name, err)
        sys.exit(2)
    except KeyboardInterrupt:
        log.error("%s interrupted; earlier outputs are left as they were", name)
        sys.exit(130)
    seconds = time.perf_counter() - tic
    timings.record(name, {timings.STAGE_SECONDS: seconds})
    log.info("%s done in %.1f s", name, seconds)
