"""What a store holds: study headers, events, and the trials they add up to.

Thetas are stored as JSON lists: Python writes the shortest repr that round-trips, so a float64
read back is bit-identical to the one written. Values are SQLite REALs (IEEE doubles).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from typing import Any

import numpy as np

from simtune.optimizers.base import Query
from simtune.storage.errors import CorruptStoreError, StudyNotFoundError
from simtune.storage.schema import Connection

EVENT_KINDS = ("ask", "tell", "fail")
TRIAL_STATES = ("pending", "told", "failed")


def now() -> str:
    """The current UTC time, ISO 8601 with microseconds."""
    return datetime.now(UTC).isoformat(timespec="microseconds")


def dumps(value: Any) -> str:
    """Strict JSON (no NaN/inf), keys in insertion order."""
    return json.dumps(value, allow_nan=False, separators=(",", ":"))


@dataclass(frozen=True)
class StudyHeader:
    """The stored description of a study: everything needed to rebuild its optimizer.

    Attributes:
        study_id: row id inside the file.
        name: study name (unique in the file).
        method: optimizer registry name (`simtune.optimizers.METHODS`).
        optimizer_class: the optimizer's class name.
        config: the optimizer's full constructor configuration (`Optimizer.config()`).
        seed: the optimizer's seed.
        direction: "maximize" or "minimize".
        budget: real evaluations the study may use (None: unlimited).
        versions: simtune, torch, botorch, numpy and Python versions at creation.
        attrs: free-form user metadata (JSON).
        created_at: creation time (UTC, ISO 8601).
    """

    study_id: int
    name: str
    method: str
    optimizer_class: str
    config: dict[str, Any]
    seed: int
    direction: str
    budget: int | None
    versions: dict[str, str]
    attrs: dict[str, Any] = field(default_factory=dict)
    created_at: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable form (without the row id)."""
        return {
            "name": self.name,
            "method": self.method,
            "optimizer_class": self.optimizer_class,
            "config": self.config,
            "seed": self.seed,
            "direction": self.direction,
            "budget": self.budget,
            "versions": self.versions,
            "attrs": self.attrs,
            "created_at": self.created_at,
        }


@dataclass(frozen=True, eq=False)
class Event:
    """One stored event. `theta` is the query's (ask) or the one actually run (tell)."""

    seq: int
    kind: str
    query_id: int
    created_at: str
    theta: np.ndarray | None = None
    source: str | None = None
    update: int | None = None
    role: str | None = None
    attempt: int | None = None
    value: float | None = None
    reason: str | None = None
    #: When the event was taken back (`Study.undo`); replay and the views skip it.
    retracted_at: str | None = None

    def query(self) -> Query:
        """The query of an ask event."""
        assert self.kind == "ask" and self.theta is not None and self.source is not None
        return Query(
            self.query_id,
            self.theta,
            self.source,
            self.update or 0,
            self.role or "query",
            self.attempt or 0,
        )


@dataclass(frozen=True, eq=False)
class Trial:
    """One query of a study and its outcome.

    Attributes:
        id: query id.
        theta: `d` parameters asked for.
        source: "real" or a simulator name.
        update: policy-update index.
        role: "incumbent", "query", ...
        attempt: number of earlier failures of the same point.
        state: "pending" (asked, not told), "told" or "failed".
        value: the told value (None unless told).
        theta_run: the parameters actually run, when told (usually equal to `theta`).
        reason: why it failed (None unless failed).
        asked_at: time of the ask.
        finished_at: time of the tell or fail (None while pending).
    """

    id: int
    theta: np.ndarray
    source: str
    update: int
    role: str
    attempt: int
    state: str = "pending"
    value: float | None = None
    theta_run: np.ndarray | None = None
    reason: str | None = None
    asked_at: str = ""
    finished_at: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable form."""
        return {
            "id": self.id,
            "source": self.source,
            "update": self.update,
            "role": self.role,
            "attempt": self.attempt,
            "state": self.state,
            "value": self.value,
            "theta": self.theta.tolist(),
            "theta_run": None if self.theta_run is None else self.theta_run.tolist(),
            "reason": self.reason,
            "asked_at": self.asked_at,
            "finished_at": self.finished_at,
        }


def trials_from_events(events: Iterable[Event]) -> list[Trial]:
    """Trials in ask order, with their outcomes."""
    trials: dict[int, Trial] = {}
    for event in events:
        if event.kind == "ask":
            query = event.query()
            trials[query.id] = Trial(
                query.id,
                query.theta,
                query.source,
                query.update,
                query.role,
                query.attempt,
                asked_at=event.created_at,
            )
            continue
        if event.query_id not in trials:
            raise CorruptStoreError(
                f"event {event.seq} ({event.kind}) is about query {event.query_id}, which was "
                "never asked"
            )
        asked = trials[event.query_id]
        if event.kind == "tell":
            trials[event.query_id] = replace(
                asked,
                state="told",
                value=event.value,
                theta_run=event.theta,
                finished_at=event.created_at,
            )
        else:
            trials[event.query_id] = replace(
                asked, state="failed", reason=event.reason, finished_at=event.created_at
            )
    return list(trials.values())


def to_records(trials: Iterable[Trial]) -> list[dict[str, Any]]:
    """One flat dict per trial (`theta_0`, ..., `theta_run_0`, ...), e.g. for pandas."""
    records = []
    for trial in trials:
        record = trial.to_dict()
        theta, theta_run = record.pop("theta"), record.pop("theta_run")
        record.update({f"theta_{i}": x for i, x in enumerate(theta)})
        if theta_run is not None:
            record.update({f"theta_run_{i}": x for i, x in enumerate(theta_run)})
        records.append(record)
    return records


# ---------------------------------------------------------------------- rows
def insert_study(connection: Connection, header: StudyHeader) -> int:
    """Write a study header (inside a write transaction); returns its row id."""
    cursor = connection.execute(
        "INSERT INTO studies (name, method, optimizer_class, config, seed, direction, budget, "
        "versions, attrs, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        (
            header.name,
            header.method,
            header.optimizer_class,
            dumps(header.config),
            header.seed,
            header.direction,
            header.budget,
            dumps(header.versions),
            dumps(header.attrs),
            header.created_at,
        ),
    )
    assert cursor.lastrowid is not None
    return int(cursor.lastrowid)


def read_headers(connection: Connection, name: str | None = None) -> list[StudyHeader]:
    """All study headers in creation order (or the one named `name`, if it exists)."""
    sql = "SELECT * FROM studies" + (" WHERE name = ?" if name is not None else "")
    rows = connection.read(sql + " ORDER BY study_id", () if name is None else (name,))
    headers = []
    for row in rows:
        try:
            headers.append(
                StudyHeader(
                    row["study_id"],
                    row["name"],
                    row["method"],
                    row["optimizer_class"],
                    json.loads(row["config"]),
                    row["seed"],
                    row["direction"],
                    row["budget"],
                    json.loads(row["versions"]),
                    json.loads(row["attrs"]),
                    row["created_at"],
                )
            )
        except (json.JSONDecodeError, TypeError) as error:
            raise CorruptStoreError(
                f"study {row['name']!r} in {connection.path} has an unreadable header ({error})"
            ) from error
    return headers


def read_header(connection: Connection, name: str) -> StudyHeader:
    """The header of study `name`.

    Raises:
        StudyNotFoundError: no such study (the message lists the studies in the file).
    """
    found = read_headers(connection, name)
    if not found:
        names = [header.name for header in read_headers(connection)]
        listed = ", ".join(repr(n) for n in names) if names else "none"
        raise StudyNotFoundError(
            f"no study named {name!r} in {connection.path} (studies in it: {listed})"
        )
    return found[0]


def update_budget(connection: Connection, study_id: int, budget: int | None) -> None:
    """Change a study's budget (inside a write transaction)."""
    connection.execute("UPDATE studies SET budget = ? WHERE study_id = ?", (budget, study_id))


def read_events(
    connection: Connection, study_id: int, after: int = 0, *, retracted: bool = False
) -> list[Event]:
    """The study's events with sequence number above `after`, in order.

    Retracted events are left out unless `retracted` is True.
    """
    rows = connection.read(
        "SELECT * FROM events WHERE study_id = ? AND seq > ? ORDER BY seq", (study_id, after)
    )
    events = [_event(row, connection) for row in rows]
    return events if retracted else [event for event in events if event.retracted_at is None]


def count_retracted(connection: Connection, study_id: int) -> int:
    """How many of the study's events are retracted (changes when another process undoes)."""
    if connection.schema_version < 2:
        return 0
    rows = connection.read(
        "SELECT count(*) FROM events WHERE study_id = ? AND retracted_at IS NOT NULL", (study_id,)
    )
    return int(rows[0][0])


def last_seq(connection: Connection, study_id: int) -> int:
    """The sequence number of the study's newest event, retracted or not (0 without events)."""
    rows = connection.read("SELECT max(seq) FROM events WHERE study_id = ?", (study_id,))
    return int(rows[0][0] or 0)


def retract_events(connection: Connection, study_id: int, from_seq: int, when: str) -> int:
    """Mark every live event from `from_seq` on retracted (inside a write transaction)."""
    cursor = connection.execute(
        "UPDATE events SET retracted_at = ? WHERE study_id = ? AND seq >= ? "
        "AND retracted_at IS NULL",
        (when, study_id, from_seq),
    )
    return cursor.rowcount


def insert_event(connection: Connection, study_id: int, event: Event) -> None:
    """Append an event (inside a write transaction); `event.seq` must be the next number."""
    theta = None if event.theta is None else dumps([float(x) for x in event.theta])
    connection.execute(
        "INSERT INTO events (study_id, seq, kind, query_id, theta, source, update_index, role, "
        "attempt, value, reason, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        (
            study_id,
            event.seq,
            event.kind,
            event.query_id,
            theta,
            event.source,
            event.update,
            event.role,
            event.attempt,
            event.value,
            event.reason,
            event.created_at,
        ),
    )


def _event(row: Any, connection: Connection) -> Event:
    try:
        theta = None if row["theta"] is None else np.array(json.loads(row["theta"]), dtype=float)
        if theta is not None:
            theta.setflags(write=False)
        return Event(
            row["seq"],
            row["kind"],
            row["query_id"],
            row["created_at"],
            theta,
            row["source"],
            row["update_index"],
            row["role"],
            row["attempt"],
            row["value"],
            row["reason"],
            row["retracted_at"] if "retracted_at" in row.keys() else None,
        )
    except (json.JSONDecodeError, TypeError, ValueError) as error:
        raise CorruptStoreError(
            f"event {row['seq']} of study {row['study_id']} in {connection.path} is unreadable "
            f"({error})"
        ) from error


# ---------------------------------------------------------------------- measurements
@dataclass(frozen=True, eq=False)
class Measurement:
    """A value an evaluator returned for a pending query, stored before the optimizer update.

    The runner writes it the moment the value arrives and deletes it in the transaction that
    records the query's tell (or failure), so a runner killed during the update leaves it
    behind, and the next run tells it instead of running the rollout again.
    """

    query_id: int
    value: float
    theta: np.ndarray
    owner: str | None
    created_at: str


def insert_measurement(
    connection: Connection,
    study_id: int,
    query_id: int,
    value: float,
    theta: np.ndarray,
    owner: str | None,
) -> None:
    """Store (or replace) the measured value of a pending query (inside a write)."""
    connection.execute(
        "INSERT OR REPLACE INTO measurements (study_id, query_id, value, theta, owner, "
        "created_at) VALUES (?, ?, ?, ?, ?, ?)",
        (study_id, query_id, value, dumps([float(x) for x in theta]), owner, now()),
    )


def read_measurement(connection: Connection, study_id: int, query_id: int) -> Measurement | None:
    """The stored measured value of query `query_id`, if any (None on a pre-4 store)."""
    if connection.schema_version < 4:
        return None
    rows = connection.read(
        "SELECT * FROM measurements WHERE study_id = ? AND query_id = ?", (study_id, query_id)
    )
    if not rows:
        return None
    row = rows[0]
    try:
        theta = np.array(json.loads(row["theta"]), dtype=float)
    except (json.JSONDecodeError, TypeError, ValueError) as error:
        raise CorruptStoreError(
            f"the measured value of query {query_id} of study {study_id} in {connection.path} "
            f"is unreadable ({error})"
        ) from error
    theta.setflags(write=False)
    return Measurement(query_id, float(row["value"]), theta, row["owner"], row["created_at"])


def delete_measurements(connection: Connection, study_id: int, query_id: int | None = None) -> None:
    """Drop the measured value of query `query_id` (None: of every query) (inside a write)."""
    if connection.schema_version < 4:
        return
    if query_id is None:
        connection.execute("DELETE FROM measurements WHERE study_id = ?", (study_id,))
    else:
        connection.execute(
            "DELETE FROM measurements WHERE study_id = ? AND query_id = ?", (study_id, query_id)
        )
