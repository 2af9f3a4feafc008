"""Studies: runs of the whole pipeline under other params, as DVC experiments (``presets``: ablations and
preset studies; ``datasize``: the data-size study), and the model-based RL loop (``mbrl``). Each writes its
results under presets/results/ or metrics/; the report reads those files."""

import logging

LOG_FORMAT = "%(asctime)s %(levelname)s [{name}] %(message)s"


def logs(name: str, level: int = logging.INFO) -> logging.Logger:
    """A study's or benchmark's command logs as the stages do (``HH:MM:SS INFO [name] message`` on stderr, progress and
    ETAs from ``nodempc.parallel`` included); its results stay on stdout. Returns the logger ``nodempc.<name>``."""
    logging.basicConfig(level=level, format=LOG_FORMAT.format(name=name), datefmt="%H:%M:%S")
    return logging.getLogger(f"nodempc.{name}")
