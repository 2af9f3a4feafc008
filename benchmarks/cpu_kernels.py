"""What the CPU kernel pins cost and what they change: the train stage under each kernel setting.

Trains each architecture (default widths, ``--iterations`` steps, one seed, one worker) through
``stages/train.py`` under each setting of the table below, ``--repeats`` times in alternation, and
writes ``benchmarks/cpu_kernels.json`` and ``.md``: the SHA-256 of each checkpoint (do two settings give
the same weights?) and the median training seconds (``train_seconds`` of the stage's timing).

    python benchmarks/cpu_kernels.py --split data/split --iterations 1000 --repeats 3

``pinned`` is what every nodempc process runs with (``nodempc.kernels``): torch's AVX2 kernels and MKL's
COMPATIBLE branch. ``native`` is torch's and MKL's own choice for this CPU (``NODEMPC_NATIVE_KERNELS=1``).
The other rows change one of the two, to show which switch moves the bytes on this machine.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = {
    "pinned": {},
    "native": {"NODEMPC_NATIVE_KERNELS": "1"},
    "native, torch kernels default (no vector code)": {"NODEMPC_NATIVE_KERNELS": "1", "ATEN_CPU_CAPABILITY": "default"},
    "native, MKL COMPATIBLE only": {"NODEMPC_NATIVE_KERNELS": "1", "MKL_CBWR": "COMPATIBLE"},
}


def _cpu() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []:
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def _train(model: str, params: Path, split: Path, out: Path, env: dict[str, str]) -> tuple[str, float]:
    run_env = {**os.environ, **env, "MLFLOW_TRACKING_URI": f"sqlite:///{out / 'mlflow.db'}", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(ROOT / "stages/train.py"), "--model", model, "--out", str(out / model), "--params", str(params),
           "--train", str(split / "train.parquet"), "--test", str(split / "test.parquet"), "--metrics", str(out / f"{model}.json"),
           "--curve", str(out / f"{model}_loss.csv")]
    done = subprocess.run(cmd, cwd=out, env=run_env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{model} under {env}: {done.stderr[-2000:]}")
    digest = hashlib.sha256((out / model / "seed0.pt").read_bytes()).hexdigest()
    seconds = json.loads((out / "metrics/timings" / f"train_{model}.json").read_text())["train_seconds"]
    return digest, float(seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--split", type=Path, default=ROOT / "data/split", help="folder holding train.parquet and test.parquet")
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks/cpu_kernels.json")
    args = parser.parse_args()
    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["train"]["common"].update(iterations=args.iterations, seeds=1, workers=1, eval_every=args.iterations)
    results: dict[str, dict[str, dict]] = {s: {} for s in SETTINGS}
    with tempfile.TemporaryDirectory() as tmp:
        params = Path(tmp) / "params.yaml"
        params.write_text(yaml.safe_dump(p, sort_keys=False))
        for rep in range(args.repeats):
            for k, (setting, env) in enumerate(SETTINGS.items()):
                for model in p["models"]:
                    out = Path(tmp) / f"{rep}-{k}-{model}"
                    out.mkdir()
                    digest, seconds = _train(model, params, args.split.resolve(), out, env)
                    entry = results[setting].setdefault(model, {"sha256": digest, "seconds": []})
                    if entry["sha256"] != digest:
                        raise SystemExit(f"{setting} {model}: two runs of one setting gave different weights")
                    entry["seconds"].append(seconds)
    for by_model in results.values():
        for entry in by_model.values():
            entry["median_seconds"] = statistics.median(entry["seconds"])
    report = {"cpu": _cpu(), "iterations": args.iterations, "repeats": args.repeats, "settings": SETTINGS, "results": results}
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    pinned = results["pinned"]
    lines = [f"# CPU kernel pins: cost and effect ({report['cpu']})", "", f"`python benchmarks/cpu_kernels.py --iterations {args.iterations} "
             f"--repeats {args.repeats}`: the train stage at default widths, one seed, {args.iterations} iterations, medians of "
             f"{args.repeats} runs in alternation; 'same bytes' compares each checkpoint with the pinned one.", "",
             "| setting | " + " | ".join(f"{m} [s]" for m in p["models"]) + " | same bytes as pinned |", "|---|" + "---|" * (len(p["models"]) + 1)]
    for setting, by_model in results.items():
        same = ", ".join(m for m in p["models"] if by_model[m]["sha256"] == pinned[m]["sha256"]) or "none"
        lines.append(f"| {setting} | " + " | ".join(f"{by_model[m]['median_seconds']:.1f}" for m in p["models"]) + f" | {same} |")
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
