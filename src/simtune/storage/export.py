"""Study contents as plain data: JSON and CSV exports, the status summary, per-update tables.

Exports and summaries read the stored events only (no replay), so they work even where the
optimizer cannot be rebuilt; only :func:`status` needs the replayed study (for θ* and the
update count). Floats are written with `repr`, which round-trips exactly.
"""

from __future__ import annotations

import csv
from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO, Any

from simtune.storage.records import (
    TRIAL_STATES,
    Trial,
    read_events,
    read_header,
    read_headers,
    to_records,
)
from simtune.storage.schema import DEFAULT_TIMEOUT, SCHEMA_VERSION, open_store
from simtune.storage.study import Study
from simtune.storage.views import StudyView

EXPORT_FORMAT = "simtune-study"


def stored_studies(
    path: str | Path, name: str | None = None, *, timeout: float = DEFAULT_TIMEOUT
) -> list[StudyView]:
    """Every study in a store (or study `name`) as read from the file, without replaying."""
    connection = open_store(path, create=False, timeout=timeout)
    try:
        headers = [read_header(connection, name)] if name is not None else read_headers(connection)
        views = []
        for header in headers:
            events = read_events(connection, header.study_id, retracted=True)
            live = [event for event in events if event.retracted_at is None]
            taken_back = [event for event in events if event.retracted_at is not None]
            views.append(StudyView(header, live, taken_back))
        return views
    finally:
        connection.close()


def to_json(study: StudyView) -> dict[str, Any]:
    """The whole study as one JSON-serializable document."""
    return {
        "format": EXPORT_FORMAT,
        "schema_version": SCHEMA_VERSION,
        "study": study.header.to_dict(),
        "trials": [trial.to_dict() for trial in study.trials],
        "retracted": [
            {
                "seq": event.seq,
                "kind": event.kind,
                "query_id": event.query_id,
                "value": event.value,
                "reason": event.reason,
                "created_at": event.created_at,
                "retracted_at": event.retracted_at,
            }
            for event in study.retracted
        ],
    }


def write_csv(trials: Sequence[Trial], stream: IO[str]) -> None:
    """Write one CSV row per trial (columns as in :func:`to_records`)."""
    dim = trials[0].theta.shape[0] if trials else 0
    columns = [
        "id",
        "source",
        "update",
        "role",
        "attempt",
        "state",
        "value",
        "reason",
        "asked_at",
        "finished_at",
        *(f"theta_{i}" for i in range(dim)),
        *(f"theta_run_{i}" for i in range(dim)),
    ]
    writer = csv.DictWriter(stream, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for record in to_records(trials):
        writer.writerow({key: _cell(value) for key, value in record.items()})


def counts(trials: Iterable[Trial]) -> dict[str, dict[str, int]]:
    """{state: {source: number}} over the trials."""
    table: dict[str, Counter[str]] = {state: Counter() for state in TRIAL_STATES}
    for trial in trials:
        table[trial.state][trial.source] += 1
    return {state: dict(sorted(numbers.items())) for state, numbers in table.items()}


def status(study: Study) -> dict[str, Any]:
    """What `simtune study status` shows: counts, updates, θ*, best value, budget left."""
    best, pending, measured = study.best, study.pending, study.measured
    return {
        "name": study.name,
        "path": str(study.path),
        "method": study.method,
        "seed": study.header.seed,
        "direction": study.header.direction,
        "created_at": study.header.created_at,
        "budget": study.budget,
        "budget_left": study.budget_left,
        "evaluations": counts(study.trials),
        # What an update is depends on the method (Optimizer.update_unit); "policy_updates"
        # is kept for the methods whose updates are policy updates (None for the others).
        "updates": study.n_updates,
        "update_unit": study.update_unit,
        "policy_updates": study.n_updates if study.update_unit == "policy update" else None,
        "theta": study.theta.tolist(),
        "best": None
        if best is None
        else {"id": best.id, "value": best.value, "theta": best.theta.tolist()},
        "pending": None if pending is None else pending.to_dict(),
        # A value a runner stored for the pending query but did not tell before it stopped.
        "measured": None
        if measured is None
        else {"id": measured.query_id, "value": measured.value, "at": measured.created_at},
        "versions": study.header.versions,
        # GIBO family: the hyperparameter posterior of the robot model (issue 27).
        "robot_model": robot_model(study.optimizer),
    }


def robot_model(optimizer: Any) -> dict[str, Any] | None:
    """The optimizer's `robot_model()` where it has one (None otherwise, or before any data)."""
    method = getattr(optimizer, "robot_model", None)
    if method is None or not getattr(getattr(optimizer, "model", None), "n", 0):
        return None
    return method()


def summary(study: StudyView) -> dict[str, Any]:
    """One line of `simtune study list` (no replay needed)."""
    numbers = counts(study.trials)
    real = numbers["told"].get("real", 0)
    return {
        "name": study.name,
        "method": study.method,
        "created_at": study.header.created_at,
        "budget": study.budget,
        "real": real,
        "sim": sum(numbers["told"].values()) - real,
        "failed": sum(numbers["failed"].values()),
        "pending": bool(numbers["pending"]),
    }


def update_table(trials: Sequence[Trial]) -> list[dict[str, Any]]:
    """Per policy update: θ at its start, the incumbent's value, told queries per source."""
    rows: dict[int, dict[str, Any]] = {}
    for trial in trials:
        row = rows.setdefault(
            trial.update,
            {
                "update": trial.update,
                "theta": None,
                "value": None,
                "real": 0,
                "sim": 0,
                "failed": 0,
            },
        )
        if trial.role == "incumbent" and row["theta"] is None:
            row["theta"] = trial.theta.tolist()
        if trial.state == "failed":
            row["failed"] += 1
        elif trial.state == "told":
            row["real" if trial.source == "real" else "sim"] += 1
            if trial.role == "incumbent":
                row["value"] = trial.value
    return [rows[key] for key in sorted(rows)]


def _cell(value: Any) -> Any:
    return repr(value) if isinstance(value, float) else value
