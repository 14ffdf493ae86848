"""An operator's control over a running study: stop its runner, clear a dead runner's lease.

`simtune study stop NAME` (and `simtune study tell NAME ID --failed REASON` while a runner
evaluates query ID) stores a stop request in the runner's lease row (:func:`request_stop`); the
runner polls it while its evaluator runs (every :data:`~simtune.storage.lease.STOP_POLL_INTERVAL`
seconds) and before each query, ends the rollout (its evaluator group is killed), records the
failure with the operator's reason itself, and stops; :func:`wait_stopped` waits for that.

`simtune study unlock NAME` deletes the lease of a runner the user knows is dead
(:func:`unlock`), and refuses while that runner, or the evaluator it records, is a live
process on this host (unless forced).

Both work on the file without replaying the study.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from simtune.storage.edit import _opened
from simtune.storage.errors import StorageError, StudyBusyError
from simtune.storage.lease import (
    LeaseHolder,
    StopRequest,
    clear_lease,
    read_lease,
    this_process,
)
from simtune.storage.lease import request_stop as store_request
from simtune.storage.records import Trial, read_events, read_header, trials_from_events
from simtune.storage.schema import DEFAULT_TIMEOUT, SCHEMA_VERSION, Connection


@dataclass(frozen=True)
class StopOutcome:
    """What a stop request led to, once the runner acted on it (or the wait ran out).

    Attributes:
        holder: the runner that was asked.
        query_id: the query being evaluated when it was asked (None: none was pending).
        stopped: the runner gave its lease back (it acted on the request and ended).
        trial: the query's trial afterwards (its state and reason tell what the runner
            recorded; None without a query).
    """

    holder: LeaseHolder
    query_id: int | None
    stopped: bool
    trial: Trial | None


def request_stop(
    path: str | Path,
    name: str,
    reason: str,
    *,
    query_id: int | None = None,
    timeout: float = DEFAULT_TIMEOUT,
) -> tuple[LeaseHolder, int | None] | None:
    """Ask the live runner of study `name` to end its rollout and stop, recording the query in
    flight as failed with `reason`; returns (the runner asked, the pending query id), or None
    if no live runner holds the study (nothing is written then).

    Args:
        query_id: the query the operator means (`tell ID --failed`); refused unless it is the
            one being evaluated.

    Raises:
        ValueError: an empty reason, or `query_id` is not the query being evaluated.
    """
    if not reason.strip():
        raise ValueError("a stop needs a reason (what went wrong), got an empty one")
    with _opened(path, timeout) as connection:
        with connection.write(f"ask the runner of study {name!r} to stop"):
            header = read_header(connection, name)
            holder = read_lease(connection, header.study_id)
            if holder is None or holder.stale_reason() is not None:
                return None
            pending = _pending(connection, header.study_id)
            if query_id is not None and (pending is None or pending.id != query_id):
                running = "no query" if pending is None else f"query {pending.id}"
                raise ValueError(
                    f"query {query_id} is not the query the runner of study {name!r} "
                    f"({holder.describe()}) is evaluating ({running} is); nothing was written"
                )
            request = StopRequest(reason, query_id, this_process())
            if not store_request(connection, header.study_id, holder.owner, request):
                return None  # pragma: no cover - read in the same transaction
    return holder, None if pending is None else pending.id


def wait_stopped(
    path: str | Path,
    name: str,
    holder: LeaseHolder,
    query_id: int | None,
    *,
    wait: float,
    timeout: float = DEFAULT_TIMEOUT,
) -> StopOutcome:
    """Wait up to `wait` seconds for runner `holder` to act on a stop request (it gives its
    lease back once it has recorded the failure); returns what the file shows then."""
    deadline = time.monotonic() + wait
    with _opened(path, timeout) as connection:
        study_id = read_header(connection, name).study_id
        while True:
            current = read_lease(connection, study_id)
            stopped = current is None or current.owner != holder.owner
            if stopped or time.monotonic() >= deadline:
                break
            time.sleep(0.1)
        trial = None
        if query_id is not None:
            trials = trials_from_events(read_events(connection, study_id))
            trial = next((t for t in trials if t.id == query_id), None)
    return StopOutcome(holder, query_id, stopped, trial)


def lease_holder(
    path: str | Path, name: str, *, timeout: float = DEFAULT_TIMEOUT
) -> LeaseHolder | None:
    """The lease row of study `name` (None: nobody holds it)."""
    with _opened(path, timeout) as connection:
        return read_lease(connection, read_header(connection, name).study_id)


def unlock(
    path: str | Path,
    name: str,
    owner: str,
    *,
    force: bool = False,
    timeout: float = DEFAULT_TIMEOUT,
) -> LeaseHolder:
    """Delete the lease of study `name` held by `owner` (the holder the user confirmed);
    returns it.

    Raises:
        StudyBusyError: the holder, or the evaluator it records, is a live process on this
            host (and not `force`): stop it instead (`simtune study stop`).
        StorageError: nobody holds the lease, or another runner holds it now.
    """
    with _opened(path, timeout) as connection:
        if connection.schema_version < SCHEMA_VERSION:
            raise StorageError(f"{connection.path} uses an old store schema and cannot be written")
        with connection.write(f"clear the runner lease of study {name!r}"):
            header = read_header(connection, name)
            holder = read_lease(connection, header.study_id)
            if holder is None:
                raise StorageError(f"study {name!r} in {connection.path} has no lease to clear")
            if holder.owner != owner:
                raise StorageError(
                    f"the lease of study {name!r} changed meanwhile (now {holder.describe()}); "
                    "nothing was cleared"
                )
            if not force:
                refusal = unlock_refusal(holder)
                if refusal is not None:
                    raise StudyBusyError(
                        f"refusing to unlock study {name!r}: {refusal}. Stop it instead "
                        f"(simtune study stop {name}), or pass --force if you are sure. "
                        "Nothing was cleared"
                    )
            clear_lease(connection, header.study_id, holder.owner)
    return holder


def unlock_refusal(holder: LeaseHolder) -> str | None:
    """Why the lease of `holder` must not be cleared without force (None: it may be)."""
    if holder.alive_here():
        return f"its runner, PID {holder.pid}, is a live process on this host"
    evaluator = holder.live_evaluator()
    if evaluator is not None:
        return f"the evaluator it started (PID {evaluator}) is still running on this host"
    return None


def _pending(connection: Connection, study_id: int) -> Trial | None:
    trials = trials_from_events(read_events(connection, study_id))
    return next((t for t in trials if t.state == "pending"), None)
