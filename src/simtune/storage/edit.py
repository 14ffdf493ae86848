"""Everyday edits of a stored study: undo the last tell, rename, delete, change the budget.

They work on the file without replaying the study (so `undo` also rescues a study whose last
told value its optimizer cannot digest), each as one write transaction that is refused, writing
nothing, while a live runner holds the study's lease.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from simtune.storage.checks import check_budget, check_name
from simtune.storage.errors import NothingToUndoError, StorageError, StudyExistsError
from simtune.storage.lease import check_not_running
from simtune.storage.records import (
    Event,
    StudyHeader,
    Trial,
    delete_measurements,
    now,
    read_events,
    read_header,
    read_headers,
    retract_events,
    trials_from_events,
    update_budget,
)
from simtune.storage.schema import DEFAULT_TIMEOUT, Connection, open_store
from simtune.storage.snapshot import delete_snapshot
from simtune.storage.spool import remove_spools
from simtune.storage.views import StudyView


@dataclass(frozen=True)
class Undone:
    """What `undo` took back: the told trial, and how many events were retracted with it."""

    trial: Trial
    retracted: int


def undo_last_tell(connection: Connection, header: StudyHeader) -> Undone:
    """Retract the study's last live tell and every event after it (inside a write).

    The events after the last tell are the asks (and failures) of queries the optimizer derived
    from the told value, so they go too; the told query is pending again afterwards.

    Raises:
        NothingToUndoError: no told value to take back.
    """
    if connection.schema_version < 2:
        raise StorageError(f"{connection.path} uses an old store schema and cannot be written")
    check_not_running(connection, header.study_id, header.name, "undo")
    events = read_events(connection, header.study_id)
    tells = [event for event in events if event.kind == "tell"]
    if not tells:
        raise NothingToUndoError(
            f"study {header.name!r} in {connection.path} has no told value to undo"
        )
    last: Event = tells[-1]
    [trial] = [t for t in trials_from_events(events) if t.id == last.query_id]
    count = retract_events(connection, header.study_id, last.seq, now())
    # The snapshot may hold the retracted values; the study is replayed (and snapshotted) anew.
    delete_snapshot(connection, header.study_id)
    # A measured value waiting for its tell (or its evaluator's spooled output) belongs to a
    # query that is retracted now.
    delete_measurements(connection, header.study_id)
    remove_spools(connection.path, header)
    return Undone(trial, count)


def undo(path: str | Path, name: str, *, timeout: float = DEFAULT_TIMEOUT) -> Undone:
    """Take back the last told value of study `name` (see :func:`undo_last_tell`)."""
    with _opened(path, timeout) as connection:
        with connection.write(f"undo the last tell of study {name!r}"):
            return undo_last_tell(connection, read_header(connection, name))


def rename(path: str | Path, name: str, new_name: str, *, timeout: float = DEFAULT_TIMEOUT) -> None:
    """Give study `name` the name `new_name`.

    Raises:
        StudyExistsError: `new_name` is taken.
    """
    check_name(new_name)
    with _opened(path, timeout) as connection:
        with connection.write(f"rename study {name!r}"):
            header = read_header(connection, name)
            check_not_running(connection, header.study_id, name, "rename it")
            if new_name != name and read_headers(connection, new_name):
                raise StudyExistsError(
                    f"cannot rename {name!r}: a study named {new_name!r} already exists in "
                    f"{connection.path}"
                )
            connection.execute(
                "UPDATE studies SET name = ? WHERE study_id = ?", (new_name, header.study_id)
            )


def delete(path: str | Path, name: str, *, timeout: float = DEFAULT_TIMEOUT) -> StudyView:
    """Remove study `name` and all its events from the file; returns what was deleted."""
    with _opened(path, timeout) as connection:
        with connection.write(f"delete study {name!r}"):
            header = read_header(connection, name)
            check_not_running(connection, header.study_id, name, "delete it")
            view = StudyView(header, read_events(connection, header.study_id))
            if connection.schema_version >= 2:
                connection.execute("DELETE FROM leases WHERE study_id = ?", (header.study_id,))
            delete_snapshot(connection, header.study_id)
            delete_measurements(connection, header.study_id)
            connection.execute("DELETE FROM events WHERE study_id = ?", (header.study_id,))
            connection.execute("DELETE FROM studies WHERE study_id = ?", (header.study_id,))
    remove_spools(path, header)
    return view


def set_budget(
    path: str | Path, name: str, budget: int | None, *, timeout: float = DEFAULT_TIMEOUT
) -> StudyView:
    """Change the real-evaluation budget of study `name` (None: unlimited)."""
    budget = check_budget(budget)
    with _opened(path, timeout) as connection:
        with connection.write(f"change the budget of study {name!r}"):
            header = read_header(connection, name)
            check_not_running(connection, header.study_id, name, "change its budget")
            update_budget(connection, header.study_id, budget)
            header = read_header(connection, name)
            return StudyView(header, read_events(connection, header.study_id))


class _opened:
    """`with _opened(path, timeout) as connection:` an existing store, closed afterwards."""

    def __init__(self, path: str | Path, timeout: float) -> None:
        self._connection = open_store(path, create=False, timeout=timeout)

    def __enter__(self) -> Connection:
        return self._connection

    def __exit__(self, *exc_info: object) -> None:
        self._connection.close()
