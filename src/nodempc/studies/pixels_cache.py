"""What a run of the pixels study left in its cache, found from its summary: for the benchmarks that read its models.

Not imported by the study itself, so that a change here does not stale its result (``provenance``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nodempc.config import load_params
from nodempc.studies import pixels as study


@dataclass(frozen=True)
class StudyCache:
    """The summary of one run, its settings, params.yaml, and the key of its cached phases (``pixels.run``'s ``up``)."""

    summary: dict[str, Any]
    cfg: study.StudyConfig
    params: dict[str, Any]
    key: str

    @property
    def heads(self) -> Path:
        return study.CACHE / "heads" / f"control-{self.key}.pt"

    @property
    def latents(self) -> Path:
        return study.CACHE / "latents" / f"z-{self.key}.npz"

    def model(self, name: str, seed: int) -> Path:
        return _existing(study._model_path(self.cfg, name, seed, self.key))


def _existing(path: Path) -> Path:
    if not path.is_file():
        raise SystemExit(f"{path}: missing; run the study first (make pixels)")
    return path


def open_cache(summary: Path = study.SUMMARY, params: Path = Path("params.yaml")) -> StudyCache:
    """The cache of the run that wrote ``summary``; exits naming the first missing file."""
    data = json.loads(_existing(summary).read_text())
    key = study.digest([data["provenance"]["params"]["frames"], data["autoencoder"]["path"]])
    cache = StudyCache(data, study.load_config(), load_params(params).model_dump(mode="json"), key)
    _existing(cache.heads), _existing(cache.latents)
    return cache
