"""The pixels study's valid horizons by start set: like for like with the state models' (``metrics/horizon.json``).

The study (``python -m nodempc.studies.pixels run``) scores open-loop prediction over all its held-out episodes, half from
Gymnasium's reset and half from ``energy_bounded`` starts, while the horizon stage reports each start set apart. This
splits the study's own scoring (``studies.pixels.predict_errors``: the same starts, steps and threshold) by the start
distribution of each held-out episode (the split's ``start`` column), for every model seed, and compares the latent ODE
with each other model per set at seed level (``evaluation.horizon.compare_models``, Holm over the sets). Run after the
study (it loads its cached models, probe and latents from ``data/pixels/``):

    .venv/bin/python benchmarks/pixels_horizon.py [--out benchmarks/pixels_horizon.json]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from nodempc import provenance
from nodempc.data import read_table
from nodempc.evaluation.belief_horizon import start_kinds
from nodempc.evaluation.horizon import compare_models, valid_horizon
from nodempc.io import write_json
from nodempc.pixels import frames as F
from nodempc.pixels.latent import AngleProbe, LatentCodec
from nodempc.plants import acrobot
from nodempc.studies import pixels as study
from nodempc.studies.pixels_cache import open_cache

ENTRY = "benchmarks/pixels_horizon.py"
OUT = Path("benchmarks/pixels_horizon.json")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--summary", type=Path, default=study.SUMMARY, help="the study's summary (its settings and cache keys)")
    parser.add_argument("--split", type=Path, default=Path("data/split/test.parquet"), help="the held-out episodes' start distributions")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cache = open_cache(args.summary)
    params, summary, cfg = cache.params, cache.summary, cache.cfg
    heads = torch.load(cache.heads, map_location="cpu", weights_only=True)
    probe = AngleProbe(LatentCodec.from_state(heads).dim)  # the latent size the probe was trained on, from its own checkpoint
    probe.load_state_dict(heads["probe"])
    probe.eval()
    z_test = np.load(cache.latents)["z_test"]
    test = F.read_frames(study.FRAMES / "test.parquet")
    table = read_table(args.split)
    start = dict(zip(np.unique(table["episode"].to_numpy()).tolist(), start_kinds(table), strict=True))
    context = max(int(a.get("context", 1)) for a in cfg.arch.values())
    starts = study.prediction_starts([(s, a) for s, a in zip(test.states, test.actions, strict=True)], context, cfg.predict_steps,
                                     cfg.predict_every)
    kinds = np.array([start[int(test.episodes[e])] for e, _ in starts])
    threshold = params["horizon"]["threshold"]
    horizons: dict[str, dict[str, np.ndarray]] = {k: {} for k in sorted(set(kinds))}
    with torch.no_grad():
        for name in cfg.models:
            rows = []
            for seed in range(cfg.seeds):
                model = study.load_sequence(cache.model(name, seed))
                err = study.predict_errors(model, probe, z_test, test.actions, test.states, context, cfg.predict_steps, cfg.predict_every)
                rows.append(valid_horizon(err, threshold))
            vh = np.stack(rows)  # (S, N starts)
            for k in horizons:
                horizons[k][name] = vh[:, kinds == k]
    st = params["stats"]
    vs = compare_models(horizons, "latent_ode", margin_fraction=st["equivalence_margin"], alpha=st["alpha"], resamples=st["bootstrap"],
                        seed=0) if "latent_ode" in cfg.models and len(cfg.models) > 1 else {}
    cap = cfg.predict_steps
    out = {k: {name: {"valid_horizon_s": float(np.median(v, 1).mean() * acrobot.DT),
                      "valid_horizon_s_per_seed": [float(x * acrobot.DT) for x in np.median(v, 1)],
                      "censored": float(np.mean(v >= cap)), "starts": int(v.shape[1]), "seeds": int(v.shape[0])}
               for name, v in by.items()} for k, by in horizons.items()}
    for k, others in vs.items():
        out[k]["latent_ode"]["paired_vs"] = others
    record = {"by_start": out, "cap_s": cap * acrobot.DT, "threshold": threshold, "study_commit": summary.get("provenance", {}).get("commit"),
              "provenance": provenance.record(ENTRY, {"study": cfg.__dict__, "threshold": threshold, "stats": st})}
    write_json(args.out, record)
    for k, by in out.items():
        print(k, {name: round(e["valid_horizon_s"], 2) for name, e in by.items()},
              {o: d["verdict"] for o, d in by["latent_ode"].get("paired_vs", {}).items()})


if __name__ == "__main__":
    main()
