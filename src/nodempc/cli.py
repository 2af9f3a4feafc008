"""What every stage entry point shares: logging, params validation, clean errors and signals."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from collections.abc import Callable
from types import FrameType

from nodempc.config import Params, ParamsError, load_params
from nodempc.data import DataError
from nodempc.training import CheckpointError, DivergenceError

log = logging.getLogger("nodempc")

# Errors a user can cause and fix: reported as one line, exit status 2, no traceback.
USER_ERRORS = (ParamsError, DataError, CheckpointError, DivergenceError, FloatingPointError)


def _sigterm(signum: int, frame: FrameType | None) -> None:  # noqa: ARG001
    raise KeyboardInterrupt(f"signal {signum}")


def run_stage(name: str, main: Callable[[Params, argparse.Namespace], None], parser: argparse.ArgumentParser) -> None:
    """Parse arguments, validate params.yaml, run ``main`` and turn failures into one clear line.

    Exit status: 0 on success, 2 for a user error (bad params, bad input file, diverged model),
    130 when interrupted; anything else is a bug and keeps its traceback.
    """
    parser.add_argument("--params", default="params.yaml", help="params file (default: params.yaml)")
    args = parser.parse_args()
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
    log.info("%s done in %.1f s", name, time.perf_counter() - tic)
