"""Stage frames: Acrobot-v1's own frames of the split's episodes, the pixels study's data (docs/pixels.md).

Renders ``presets/studies.yaml``'s ``pixels.study`` ``train_episodes`` / ``test_episodes`` full-length episodes of
``data/split`` at ``size`` px (``nodempc.pixels.frames``), in worker processes (the bytes do not depend on how many),
with the true states and the env's ``terminated`` beside each frame for evaluation only.
"""

import _env  # noqa: F401

# isort: split
import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params
from nodempc.data import DataError, read_table
from nodempc.io import write_json
from nodempc.pixels import frames as F
from nodempc.tracking import timings

log = logging.getLogger("nodempc.frames")


def main(params: Params, args: argparse.Namespace) -> None:
    spec = F.read_spec(args.studies)
    sources = {"train": (args.train, spec.train_episodes, args.train_out), "test": (args.test, spec.test_episodes, args.test_out)}
    tables = {split: read_table(src) for split, (src, _, _) in sources.items()}  # every input read first
    episodes = {}
    for split, (src, n, _) in sources.items():
        try:
            episodes[split] = F.split_episodes(tables[split], n)
        except DataError as err:
            raise DataError(f"{src}: {err} ({args.studies}: pixels.study.{split}_episodes)") from None
    with tracking.stage_run("frames", params.model_dump()) as run:
        run.log_params({f"frames.{k}": v for k, v in vars(spec).items()})
        metrics: dict[str, float] = {"size": spec.size}  # counts only: the same on every rerun (times: metrics/timings/frames.json)
        seconds: dict[str, float] = {"workers": args.jobs}
        rendered = {}
        for split, (states, actions, ids) in episodes.items():
            tic = time.perf_counter()
            rendered[split] = F.frame_episodes(states, actions, ids, spec.size, workers=args.jobs)
            seconds[f"{split}_render_seconds"] = time.perf_counter() - tic
        for split, data in rendered.items():  # written together, after every frame is drawn
            F.write_frames(data, sources[split][2])
            n = data.frames.shape[0] * data.frames.shape[1]
            metrics.update({f"{split}_episodes": len(data), f"{split}_frames": n, f"{split}_terminated": int(data.terminated.sum()),
                            f"{split}_terminal_episodes": int(data.terminated.any(1).sum()), f"{split}_bytes": os.path.getsize(sources[split][2])})
            start = dict(zip(tables[split]["episode"].to_pylist(), tables[split]["start"].to_pylist(), strict=True))
            kinds = [start[int(e)] for e in data.episodes]  # where the termination head's positives come from, by start distribution
            for kind in sorted(set(kinds)):
                mine = np.array([k == kind for k in kinds])
                metrics[f"{split}_episodes_{kind}"] = int(mine.sum())
                metrics[f"{split}_terminal_episodes_{kind}"] = int(data.terminated.any(1)[mine].sum())
        frames = metrics["train_frames"] + metrics["test_frames"]
        seconds["ms_per_frame"] = 1000 * (seconds["train_render_seconds"] + seconds["test_render_seconds"]) / frames
        seconds["frames"] = frames
        timings.record("frames", seconds)
        write_json(args.metrics, metrics)
        run.log_metrics({f"frames/{k}": v for k, v in {**metrics, **seconds}.items()})
        run.log_datasets({args.train: "read", args.test: "read"})
        with tempfile.TemporaryDirectory() as tmp:  # after the outputs: a figure never stands in for a frame
            strip = Path(tmp) / "frames.png"
            montage(rendered["train"], strip)
            run.log_artifact(strip, "figures")
        log.info("rendered %d frames (%d px) in %.0f s (%.1f ms a frame, %d workers) to %s and %s", frames, spec.size,
                 seconds["train_render_seconds"] + seconds["test_render_seconds"], seconds["ms_per_frame"], args.jobs, args.train_out,
                 args.test_out)


def montage(data: F.FrameEpisodes, path: Path, rows: int = 4, cols: int = 10) -> None:
    """Every ``T // cols``-th frame of ``rows`` episodes (one with a terminal frame first, where there is one), as a PNG."""
    from PIL import Image

    terminal = data.terminated.any(1)
    picks = [*np.flatnonzero(terminal)[:1], *np.flatnonzero(~terminal)][:rows]  # a terminal episode first, where there is one
    steps = np.linspace(0, data.frames.shape[1] - 1, cols).round().astype(int)
    grid = np.concatenate([np.concatenate(list(255 - data.frames[i, steps]), 1) for i in picks], 0)
    Image.fromarray(grid.astype(np.uint8)).resize((grid.shape[1] * 2, grid.shape[0] * 2), Image.NEAREST).save(path)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--train", default="data/split/train.parquet")
    parser.add_argument("--test", default="data/split/test.parquet")
    parser.add_argument("--train-out", default="data/frames/train.parquet")
    parser.add_argument("--test-out", default="data/frames/test.parquet")
    parser.add_argument("--metrics", default="metrics/frames.json")
    parser.add_argument("--studies", default=str(F.STUDIES), help="the file of the frames' settings (pixels.study)")
    parser.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="render processes (the frames do not depend on it)")
    run_stage("frames", main, parser)
