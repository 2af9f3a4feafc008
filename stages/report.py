"""Stage report: report/README.md with every table and figure of the pipeline."""

import _env  # noqa: F401

# isort: split
import argparse
import csv
import logging
import os
from pathlib import Path

import yaml

from nodempc import tracking
from nodempc.cli import run_stage
from nodempc.config import Params
from nodempc.io import write_text
from nodempc.plants.acrobot import DT
from nodempc.report import continuous as report_continuous
from nodempc.report import datasize as report_data
from nodempc.report import from_pixels as report_pixels
from nodempc.report import from_plants as report_plants
from nodempc.report import hidden as report_hidden
from nodempc.report import loop as report_loop
from nodempc.report import observe as report_observe
from nodempc.report import plotting
from nodempc.report import tasks as report_tasks
from nodempc.report.build import presets_section, render
from nodempc.report.results import read_metrics, read_presets, read_study

log = logging.getLogger("nodempc.report")


def _curve(path: Path, column: str) -> list[tuple[int, float]]:
    with path.open() as f:
        return [(int(r["iteration"]), float(r[column])) for r in csv.DictReader(f)]


def main(params: Params, args: argparse.Namespace) -> None:
    metrics, out = Path(args.metrics), Path(args.out)
    train = {m: read_metrics(metrics / "train" / f"{m}.json") for m in params.models}
    curves = {m: _curve(metrics / "train" / f"{m}_loss.csv", "loss") for m in params.models}
    vals = {m: _curve(metrics / "train" / f"{m}_val.csv", "val_loss") for m in params.models}
    with tracking.stage_run("report", params.model_dump()) as run:
        plotting.loss_curves(curves, vals, out.parent / "figures" / "learning_curves.png")
        horizon, mpc = read_metrics(metrics / "horizon.json"), read_metrics(metrics / "mpc.json")
        loop_fig = "figures/mbrl.png"
        mbrl, dqn = read_metrics(args.mbrl), read_metrics(args.dqn)  # committed results of runs outside the pipeline
        report_loop.figure(report_loop.curves(mbrl, dqn), out.parent / loop_fig)
        if params.plant != "acrobot":  # the run's own report: the Acrobot sections and studies belong to the default's
            write_text(out, report_plants.run_report(params.model_dump(), train, horizon, mpc, os.path.relpath(metrics / "figures", out.parent)))
            for path in (out, out.parent / "figures" / "learning_curves.png", out.parent / loop_fig):
                run.log_artifact(path, None if path == out else "figures")
            log.info("read %s; wrote %s (plant %s)", metrics, out, params.plant)
            return
        if params.observe.partial:  # the run's own report: the full-state sections and studies belong to the default's
            write_text(out, report_hidden.render(params.model_dump(), train, horizon, mpc, os.path.relpath(metrics / "figures", out.parent)))
            for path in (out, out.parent / "figures" / "learning_curves.png", out.parent / loop_fig):
                run.log_artifact(path, None if path == out else "figures")
            log.info("read %s; wrote %s (partial observation)", metrics, out)
            return
        steps = yaml.safe_load(Path(args.presets_spec).read_text())
        runs = read_presets(args.presets, steps)  # exported preset experiments, in ablation order
        section = []
        if runs:
            runs["default (this run)"] = {"params": params.model_dump(), "horizon": horizon, "mpc": mpc}
            section = presets_section(runs, {n: s["doc"] for n, s in steps.items()}, os.path.relpath(args.presets, out.parent))
        figures = os.path.relpath(metrics / "figures", out.parent)
        study = read_study(args.presets, "irregular")
        continuous = report_continuous.section(
            params.model_dump(), read_metrics(metrics / "horizon_dt.json"), read_metrics(metrics / "rates.json"), figures,
            study, os.path.relpath(Path(args.presets) / "irregular", out.parent))
        datasize = Path(args.presets) / "datasize.json"
        data = report_data.section(read_metrics(datasize) if datasize.is_file() else None, dqn,
                                   os.path.relpath(args.presets, out.parent), mbrl, loop_fig, params.stats.model_dump())
        suite = report_tasks.section(params.model_dump(), read_metrics(metrics / "tasks.json"), figures, dqn)
        observe = Path(args.presets) / "observe.json"  # the hidden-state study's (python -m nodempc.studies.observe run)
        hidden = report_observe.section(read_metrics(observe) if observe.is_file() else None, os.path.relpath(args.presets, out.parent))
        pixels = Path(args.presets) / "pixels.json"  # the pixels study's (make pixels)
        latency = Path(args.pixels_latency)  # its controllers' planning time, one episode alone (benchmarks/pixels_latency.py)
        by_start = Path(args.pixels_horizon)  # its valid horizons by start set (benchmarks/pixels_horizon.py)
        from_pixels = report_pixels.section(read_metrics(pixels) if pixels.is_file() else None, os.path.relpath(args.presets, out.parent),
                                            read_metrics(latency) if latency.is_file() else None, os.path.relpath(latency.parent, out.parent),
                                            {m: horizon[m] for m in params.models if m in horizon},
                                            read_metrics(observe) if observe.is_file() else None, DT, params.horizon.steps,
                                            read_metrics(by_start) if by_start.is_file() else None)
        plants = Path(args.presets) / "plants.json"  # the cross-plant study's (make plants)
        more_plants = report_plants.section(read_metrics(plants) if plants.is_file() else None, os.path.relpath(args.presets, out.parent))
        text = render(params.model_dump(), train, horizon, mpc, figures=figures, presets=section,
                      continuous=[*continuous, *suite, *data, *hidden, *from_pixels, *more_plants])
        write_text(out, text)
        run.log_artifact(out)
        run.log_artifact(out.parent / "figures" / "learning_curves.png", "figures")
        run.log_artifact(out.parent / loop_fig, "figures")
        log.info("read %s; wrote %s", metrics, out)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--metrics", default="metrics")
    parser.add_argument("--out", default="report/README.md")
    parser.add_argument("--presets", default="presets/results", help="exported preset experiments")
    parser.add_argument("--presets-spec", default="presets/ablation.yaml")
    parser.add_argument("--mbrl", default="metrics/mbrl.json", help="the model-based RL loop's results (python -m nodempc.studies.mbrl)")
    parser.add_argument("--pixels-horizon", default="benchmarks/pixels_horizon.json", help="the pixels models' horizons by start set")
    parser.add_argument("--pixels-latency", default="benchmarks/pixels_latency.json", help="the pixels controllers' planning time alone")
    parser.add_argument("--dqn", default="benchmarks/dqn.json", help="the model-free peers' (python benchmarks/dqn.py)")
    run_stage("report", main, parser)
