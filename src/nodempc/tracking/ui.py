"""Where `make ui` lands a newcomer: the URL of the nodempc experiment's training runs in MLflow's UI.

MLflow 3.18 opens in its GenAI chrome unless told otherwise: the sidebar's workflow toggle defaults to
"GenAI" (kept in the browser's localStorage, ``mlflow.workflowType``) and the experiment's Overview tab
offers traces. The UI reads ``workflowType`` from the page's query first, so the printed URL opens the
runs table in the model-training chrome whatever the browser stored.

    python -m nodempc.tracking.ui --port 5000 --store mlflow.db   # prints the URL (make ui does, then starts the UI)
"""

from __future__ import annotations

import argparse
import sqlite3
from pathlib import Path

from nodempc.tracking.runs import EXPERIMENT

WORKFLOW = "machine_learning"  # MLflow's id of its "model training" workflow (the other is "genai")


def experiment_id(store: str | Path) -> str | None:
    """The id of the nodempc experiment in a sqlite store, None while the store or the experiment does not exist."""
    path = Path(store)
    if not path.is_file():
        return None
    with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
        try:
            row = db.execute("SELECT experiment_id FROM experiments WHERE name = ?", (EXPERIMENT,)).fetchone()
        except sqlite3.DatabaseError:  # not an MLflow store yet
            return None
    return None if row is None else str(row[0])


def runs_url(base: str, experiment: str | None) -> str:
    """The experiment's runs table under ``base`` (e.g. http://127.0.0.1:5000); the experiments list when there is none yet."""
    page = f"#/experiments/{experiment}/runs" if experiment is not None else "#/experiments"
    return f"{base.rstrip('/')}/{page}?workflowType={WORKFLOW}"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=5000)
    parser.add_argument("--store", default="mlflow.db", help="the sqlite file of the tracking store")
    args = parser.parse_args(argv)
    exp = experiment_id(args.store)
    print(f"nodempc's training runs: {runs_url(f'http://{args.host}:{args.port}', exp)}", flush=True)
    if exp is None:
        print(f"({args.store} holds no nodempc run yet: `make repro` logs them)", flush=True)


if __name__ == "__main__":
    main()
