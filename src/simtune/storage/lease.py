"""One runner per study: an exclusive lease in the store, with a heartbeat.

`simtune study run` and `simtune.optimize(..., storage=...)` hold the lease of their study while
they evaluate. It records who holds it (a random owner id, the PID with its start time, the host
name), when, a heartbeat refreshed every :data:`HEARTBEAT_INTERVAL` seconds by a background
thread, and the PID (and start time) of the evaluator's guard process while an evaluation runs.
A second runner is refused with a message naming the holder. A lease is *stale*, and is taken
over with a logged note, when

* it was taken on this host by a process that no longer exists, or whose PID now belongs to
  another process (a different start time: the PID was reused, e.g. after a reboot), or
* on another host, its heartbeat is more than :data:`STALE_AFTER` seconds old or in the future.

On the runner's own host the PID decides, whatever the heartbeat says (a paused runner is
alive). Even a stale lease is not taken over while the evaluator it records is still alive on
this host (a rollout may still be moving the robot): the new runner refuses to start a second
one. The lease row also carries an operator's stop request (`simtune study stop`), which the
runner polls while it evaluates (:meth:`Lease.stop_request`); and `simtune study unlock` clears
a lease the user knows is dead (:func:`clear_lease`).

Leases written before the start times were recorded (store schema 3) have none; their PIDs are
then checked for existence only, as before.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from dataclasses import dataclass
from typing import Any

from simtune.storage.errors import StorageError, StudyBusyError
from simtune.storage.records import now
from simtune.storage.schema import SCHEMA_VERSION, Connection, open_store

logger = logging.getLogger(__name__)

#: Seconds between heartbeats of a running study.
HEARTBEAT_INTERVAL = 5.0
#: A lease whose heartbeat is older than this many seconds is stale (on any host).
STALE_AFTER = 60.0
#: Seconds a new runner waits for the evaluator of a dead runner to finish exiting (its guard
#: is killed with its runner, but needs a moment to stop the evaluator's process group).
EVALUATOR_EXIT_GRACE = 10.0


#: Seconds between two reads of the lease row for an operator's stop request while evaluating.
STOP_POLL_INTERVAL = 0.2


@dataclass(frozen=True)
class StopRequest:
    """An operator's request, stored in the lease row, that the runner end its rollout.

    Attributes:
        reason: recorded as the failure reason of the query in flight.
        query_id: the query the operator meant (None: whichever one runs).
        requested_by: who asked (`PID 123 on host robot-pc`).
    """

    reason: str
    query_id: int | None
    requested_by: str


class StopRequested(BaseException):
    """An operator's stop request reached the runner (raised inside it, handled by
    `Study.optimize`, which records the failure).

    A BaseException, like KeyboardInterrupt: it is no failed evaluation to retry, so it passes
    through the loop's handling of those.
    """

    def __init__(self, request: StopRequest) -> None:
        super().__init__(request.reason)
        self.request = request


@dataclass(frozen=True)
class LeaseHolder:
    """A lease row: who runs the study."""

    owner: str
    pid: int
    host: str
    acquired_at: str
    heartbeat: float
    evaluator_pid: int | None
    #: Start time of the runner's process (clock ticks after boot, /proc); None if not known.
    pid_start: int | None = None
    #: Start time of the evaluator's guard process; None if not known.
    evaluator_start: int | None = None
    #: A stop request of an operator, not yet acted on.
    stop: StopRequest | None = None

    def describe(self) -> str:
        """`PID 123 on host robot-pc since ..., last heartbeat 3 s ago`."""
        age = time.time() - self.heartbeat
        beat = f"{age:.0f} s ago" if age >= 0 else f"{-age:.0f} s in the future"
        return f"PID {self.pid} on host {self.host} since {self.acquired_at}, last heartbeat {beat}"

    def stale_reason(self) -> str | None:
        """Why this lease no longer protects a live runner (None: it does).

        On this host the runner's PID decides, before the heartbeat: a paused runner
        (`kill -STOP`, a debugger, a suspended laptop) whose heartbeat lapsed still holds the
        study, and taking it over would run its rollout a second time once it continues. On
        another host only the heartbeat can tell; one from the future (a clock set back, or
        forward on the writer) counts as stale once it is more than STALE_AFTER ahead.
        """
        if self.host == hostname():
            return _not_the_process(self.pid, self.pid_start)
        age = time.time() - self.heartbeat
        if age > STALE_AFTER:
            return f"its heartbeat is {age:.0f} s old (stale after {STALE_AFTER:g} s)"
        if age < -STALE_AFTER:
            return (
                f"its heartbeat is {-age:.0f} s in the future (this host's clock or the "
                f"runner's is wrong; stale beyond {STALE_AFTER:g} s)"
            )
        return None

    def live_evaluator(self, grace: float = 0.0) -> int | None:
        """The recorded evaluator PID if it is still running on this host after `grace` s
        (a process that now holds the PID but started at another time is not it)."""
        if self.evaluator_pid is None or self.host != hostname():
            return None
        gone = wait_gone(self.evaluator_pid, grace, self.evaluator_start)
        return None if gone else self.evaluator_pid

    def alive_here(self) -> bool:
        """Whether the runner is a live process on this host (its PID and start time)."""
        return self.host == hostname() and _not_the_process(self.pid, self.pid_start) is None


def _not_the_process(pid: int, start: int | None) -> str | None:
    """Why `pid` (started at `start`, if known) is no longer the recorded process, or None."""
    if not pid_alive(pid):
        return f"process {pid} no longer exists on this host"
    if start is not None:
        current = process_start(pid)
        if current is not None and current != start:
            return (
                f"PID {pid} now belongs to another process on this host (started at "
                f"{current} clock ticks after boot, the runner at {start}: the PID was reused)"
            )
    return None


def hostname() -> str:
    """This machine's name, as stored in leases."""
    return socket.gethostname()


def pid_alive(pid: int) -> bool:
    """Whether a process with this PID runs on this host (a zombie, which has exited, does not).

    A process whose parent died is adopted by PID 1; in a container whose PID 1 does not reap
    children it stays a zombie for good, and `kill(pid, 0)` still succeeds on it.
    """
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by another user
        return True
    return not _is_zombie(pid)


def _is_zombie(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            fields = stat.read()
    except OSError:  # no procfs (macOS) or gone meanwhile
        return False
    # "pid (comm) state ...": comm may contain spaces and parentheses, so split at the last ")".
    state = fields[fields.rfind(b")") + 1 :].split(maxsplit=1)[:1]
    return state in ([b"Z"], [b"X"])


def process_start(pid: int) -> int | None:
    """When process `pid` started, in clock ticks after boot (field 22 of /proc/PID/stat);
    None without procfs (macOS, Windows) or if the process is gone.

    A PID is reused once its process has exited (soon after a reboot, or when PIDs wrap
    around); the start time tells the process recorded in a lease from a newer one.
    """
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            fields = stat.read()
    except OSError:
        return None
    # "pid (comm) state ppid ...": after the last ")" come fields 3, 4, ...; 22 is index 19.
    rest = fields[fields.rfind(b")") + 1 :].split()
    try:
        return int(rest[19])
    except (IndexError, ValueError):
        return None


def wait_gone(pid: int, timeout: float, start: int | None = None) -> bool:
    """Wait up to `timeout` seconds for a process (started at `start`, if known) to exit;
    whether it did (a process that took over its PID does not count)."""
    deadline = time.monotonic() + timeout
    while _not_the_process(pid, start) is None:
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)
    return True


def read_lease(connection: Connection, study_id: int) -> LeaseHolder | None:
    """The study's lease row, if any."""
    if connection.schema_version < 2:
        return None
    rows = connection.read("SELECT * FROM leases WHERE study_id = ?", (study_id,))
    if not rows:
        return None
    row = rows[0]
    keys = row.keys()

    def column(name: str) -> Any:  # absent from leases written with store schema 2 or 3
        return row[name] if name in keys else None

    stop = None
    if column("stop_reason") is not None:
        stop = StopRequest(row["stop_reason"], row["stop_query"], row["stop_by"] or "?")
    return LeaseHolder(
        row["owner"],
        row["pid"],
        row["host"],
        row["acquired_at"],
        row["heartbeat"],
        row["evaluator_pid"],
        column("pid_start"),
        column("evaluator_start"),
        stop,
    )


def check_not_running(connection: Connection, study_id: int, name: str, action: str) -> None:
    """Refuse `action` while a live runner holds the study's lease (call inside a write)."""
    holder = read_lease(connection, study_id)
    if holder is not None and holder.stale_reason() is None:
        raise StudyBusyError(
            f"cannot {action}: study {name!r} in {connection.path} is being run by "
            f"{holder.describe()}; stop that run first (simtune study stop {name}). Nothing "
            "was written"
        )


def request_stop(connection: Connection, study_id: int, owner: str, request: StopRequest) -> bool:
    """Store an operator's stop request in the lease of runner `owner` (inside a write);
    False if that runner no longer holds the lease."""
    cursor = connection.execute(
        "UPDATE leases SET stop_reason = ?, stop_query = ?, stop_by = ? "
        "WHERE study_id = ? AND owner = ?",
        (request.reason, request.query_id, request.requested_by, study_id, owner),
    )
    return cursor.rowcount == 1


def clear_lease(connection: Connection, study_id: int, owner: str) -> bool:
    """Delete the lease of runner `owner` (inside a write; `simtune study unlock`); False if
    the lease is no longer that runner's (released or taken over meanwhile)."""
    cursor = connection.execute(
        "DELETE FROM leases WHERE study_id = ? AND owner = ?", (study_id, owner)
    )
    return cursor.rowcount == 1


def this_process() -> str:
    """`PID 123 on host robot-pc`: who makes a request, for messages."""
    return f"PID {os.getpid()} on host {hostname()}"


class Lease:
    """The exclusive lease of one study, held by this process while it runs the study.

    Args:
        connection: the study's connection (used from the thread that created the lease).
        study_id: the study's row id.
        name: the study's name (for messages).
    """

    def __init__(self, connection: Connection, study_id: int, name: str) -> None:
        self._connection = connection
        self._study_id = study_id
        self._name = name
        self.owner = uuid.uuid4().hex
        self.note: str | None = None
        self._stop = threading.Event()
        self._lost = threading.Event()
        self._thread: threading.Thread | None = None
        self._polled = 0.0
        self._request: StopRequest | None = None

    def acquire(self) -> Lease:
        """Take the lease (or a stale one, with a logged note).

        Raises:
            StudyBusyError: another live runner holds it, or the evaluator a previous runner
                started is still running on this host (nothing is written then).
        """
        if self._connection.schema_version < SCHEMA_VERSION:
            raise StorageError(
                f"{self._connection.path} uses an old store schema and cannot be upgraded "
                "(read-only?); a study in it cannot be run"
            )
        earlier = read_lease(self._connection, self._study_id)
        if earlier is not None and earlier.stale_reason() is not None:
            # A runner that was just killed: give its guard a moment to stop the evaluator
            # (outside the write transaction, so that nobody else waits for the lock meanwhile).
            earlier.live_evaluator(EVALUATOR_EXIT_GRACE)
        with self._connection.write(f"take the runner lease of study {self._name!r}"):
            holder = read_lease(self._connection, self._study_id)
            if holder is not None:
                reason = holder.stale_reason()
                if reason is None:
                    raise StudyBusyError(
                        f"study {self._name!r} in {self._connection.path} is already being "
                        f"run by {holder.describe()}; refusing to start a second runner (two "
                        "would evaluate the same query at the same time). Nothing was written"
                    )
                evaluator = holder.live_evaluator()
                if evaluator is not None:
                    raise StudyBusyError(
                        f"the evaluator (PID {evaluator}) started by the previous runner of "
                        f"study {self._name!r} (PID {holder.pid}) is still running; refusing to "
                        "start a second rollout. Stop it, then run again. Nothing was written"
                    )
                self.note = (
                    f"took over the runner lease of study {self._name!r} from "
                    f"{holder.describe()}: {reason}"
                )
            self._connection.execute(
                "INSERT OR REPLACE INTO leases (study_id, owner, pid, host, acquired_at, "
                "heartbeat, evaluator_pid, pid_start) VALUES (?, ?, ?, ?, ?, ?, NULL, ?)",
                (
                    self._study_id,
                    self.owner,
                    os.getpid(),
                    hostname(),
                    now(),
                    time.time(),
                    process_start(os.getpid()),
                ),
            )
        if self.note is not None:
            logger.warning("%s", self.note)
        self._thread = threading.Thread(target=self._beat, name="simtune-lease", daemon=True)
        self._thread.start()
        return self

    def set_evaluator(self, pid: int | None) -> None:
        """Record (or, with None, clear) the PID of the running evaluator in the lease.

        Clearing never raises (it runs while an interrupted evaluation unwinds); a PID left
        behind only matters while that process lives.
        """
        try:
            with self._connection.write(f"record the evaluator of study {self._name!r}"):
                start = None if pid is None else process_start(pid)
                kept = self._update(
                    "evaluator_pid = ?, evaluator_start = ?, heartbeat = ?",
                    (pid, start, time.time()),
                )
                if not kept and pid is not None:
                    # The lease is no longer this runner's: another one took it over.
                    self._lost.set()
                    self.check()
        except StorageError as error:
            if pid is not None:
                raise
            logger.warning("could not clear the evaluator of study %r: %s", self._name, error)

    def check(self) -> None:
        """Raise if the lease was taken over (another runner judged this one stale)."""
        if self._lost.is_set():
            raise StudyBusyError(
                f"the runner lease of study {self._name!r} was taken over by another process "
                f"(this runner's heartbeat lapsed for over {STALE_AFTER:g} s); stopping"
            )

    def stop_request(self, *, now: bool = False) -> StopRequest | None:
        """An operator's stop request for this runner, read from the lease row at most every
        :data:`STOP_POLL_INTERVAL` seconds (`now`: read it regardless); once seen it stays.

        A read that fails (a locked file) is retried at the next poll.
        """
        if self._request is not None:
            return self._request
        moment = time.monotonic()
        if not now and moment - self._polled < STOP_POLL_INTERVAL:
            return None
        self._polled = moment
        try:
            holder = read_lease(self._connection, self._study_id)
        except StorageError as error:
            logger.info("could not read the lease of study %r: %s", self._name, error)
            return None
        if holder is not None and holder.owner == self.owner:
            self._request = holder.stop
        return self._request

    def check_stop(self, *, now: bool = False) -> None:
        """Raise :class:`StopRequested` if an operator asked this runner to stop (polled at
        most every :data:`STOP_POLL_INTERVAL` s unless `now`)."""
        request = self.stop_request(now=now)
        if request is not None:
            raise StopRequested(request)

    def release(self) -> None:
        """Stop the heartbeat and give the lease back."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        try:
            with self._connection.write(f"release the runner lease of study {self._name!r}"):
                self._connection.execute(
                    "DELETE FROM leases WHERE study_id = ? AND owner = ?",
                    (self._study_id, self.owner),
                )
        except StorageError as error:  # a stale lease expires by itself
            logger.warning("could not release the lease of study %r: %s", self._name, error)

    def __enter__(self) -> Lease:
        return self.acquire()

    def __exit__(self, *exc_info: object) -> None:
        self.release()

    def _update(
        self,
        assignments: str,
        parameters: tuple[object, ...],
        connection: Connection | None = None,
    ) -> bool:
        cursor = (connection or self._connection).execute(
            f"UPDATE leases SET {assignments} WHERE study_id = ? AND owner = ?",
            (*parameters, self._study_id, self.owner),
        )
        return cursor.rowcount == 1

    def _beat(self) -> None:
        connection = None
        try:
            connection = open_store(self._connection.path, create=False)
            while not self._stop.wait(HEARTBEAT_INTERVAL):
                try:
                    with connection.write(f"refresh the lease of study {self._name!r}"):
                        if not self._update("heartbeat = ?", (time.time(),), connection):
                            self._lost.set()
                            return
                except StorageError as error:
                    logger.info("lease heartbeat of study %r failed: %s", self._name, error)
        except StorageError as error:
            logger.warning("no lease heartbeat for study %r: %s", self._name, error)
        finally:
            if connection is not None:
                connection.close()
