"""The SQLite file behind a study store: identification, schema, transactions, error mapping.

A simtune store is an SQLite database whose header carries `PRAGMA application_id` =
:data:`APPLICATION_ID` and whose `meta` table holds the `schema_version`. Tables (version 4):

    meta(key, value)                          schema_version, created_by
    studies(study_id, name UNIQUE, method, optimizer_class, config JSON, seed, direction,
            budget, versions JSON, attrs JSON, created_at)
    events(study_id, seq, kind, query_id, theta JSON, source, update_index, role, attempt,
           value, reason, created_at, retracted_at)   PRIMARY KEY (study_id, seq)
    leases(study_id, owner, pid, host, acquired_at, heartbeat, evaluator_pid, pid_start,
           evaluator_start, stop_reason, stop_query, stop_by)
                                              the runner of a study (one at a time), and an
                                              operator's request that it stop
    measurements(study_id, query_id, value, theta JSON, owner, created_at)
                                              a value an evaluator returned, stored before
                                              the optimizer update (the runner tells it)
    snapshots(study_id PRIMARY KEY, seq, n_retracted, events_digest, encoding, format,
              versions JSON, state JSON, arrays BLOB, checksum, created_at)
                                              the optimizer state after event `seq`
                                              (simtune.storage.snapshot; a cache of replay)

`kind` is "ask" (the query: theta, source, update_index, role, attempt), "tell" (value and the
theta actually run) or "fail" (reason). Partial unique indexes make "one ask and at most one
outcome per query id" a property of the file, not only of the code that writes it. An event
with `retracted_at` set was taken back (`simtune study undo`): it stays in the file but replay
and every view skip it.

Version 1 files (no `retracted_at`, no `leases`), version 2 files (no `snapshots`) and version
3 files (no `measurements`, no start times in leases) are migrated to version 4 when opened; an
old file that cannot be written (read-only) is still read (and replayed if it has no
snapshots). A migration skips what the file already has, so a file whose recorded version was
lowered by hand is repaired (with a warning) instead of failing on "table already exists".

The database runs in WAL mode with `synchronous=FULL` (a committed event survives a power cut);
every write is one `BEGIN IMMEDIATE` transaction.
"""

from __future__ import annotations

import logging
import os
import re
import sqlite3
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar
from urllib.parse import quote

from simtune.storage.errors import (
    CorruptStoreError,
    DatabaseLockedError,
    NotAStoreError,
    SchemaVersionError,
    StorageError,
    StorageWriteError,
    StoreNotFoundError,
)

logger = logging.getLogger(__name__)

APPLICATION_ID = 0x534D544E  # "SMTN"
SCHEMA_VERSION = 4
DEFAULT_TIMEOUT = 30.0
LOCK_ATTEMPTS = 3

_TABLES = """
CREATE TABLE meta (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
) STRICT;
CREATE TABLE studies (
    study_id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    method TEXT NOT NULL,
    optimizer_class TEXT NOT NULL,
    config TEXT NOT NULL,
    seed INTEGER NOT NULL,
    direction TEXT NOT NULL,
    budget INTEGER CHECK (budget IS NULL OR budget >= 0),
    versions TEXT NOT NULL,
    attrs TEXT NOT NULL,
    created_at TEXT NOT NULL
) STRICT;
CREATE TABLE events (
    study_id INTEGER NOT NULL REFERENCES studies (study_id),
    seq INTEGER NOT NULL CHECK (seq >= 1),
    kind TEXT NOT NULL CHECK (kind IN ('ask', 'tell', 'fail')),
    query_id INTEGER NOT NULL,
    theta TEXT,
    source TEXT,
    update_index INTEGER,
    role TEXT,
    attempt INTEGER,
    value REAL,
    reason TEXT,
    created_at TEXT NOT NULL,
    PRIMARY KEY (study_id, seq),
    CHECK (kind != 'ask' OR (theta IS NOT NULL AND source IS NOT NULL)),
    CHECK (kind != 'tell' OR (theta IS NOT NULL AND value IS NOT NULL)),
    CHECK (kind != 'fail' OR reason IS NOT NULL)
) STRICT;
CREATE UNIQUE INDEX events_one_ask ON events (study_id, query_id) WHERE kind = 'ask';
CREATE UNIQUE INDEX events_one_outcome ON events (study_id, query_id) WHERE kind != 'ask';
"""
# Version 1 -> 2: retractions (undo) and runner leases.
_MIGRATION_2 = """
ALTER TABLE events ADD COLUMN retracted_at TEXT;
DROP INDEX events_one_ask;
DROP INDEX events_one_outcome;
CREATE UNIQUE INDEX events_one_ask ON events (study_id, query_id)
    WHERE kind = 'ask' AND retracted_at IS NULL;
CREATE UNIQUE INDEX events_one_outcome ON events (study_id, query_id)
    WHERE kind != 'ask' AND retracted_at IS NULL;
CREATE TABLE leases (
    study_id INTEGER PRIMARY KEY REFERENCES studies (study_id) ON DELETE CASCADE,
    owner TEXT NOT NULL,
    pid INTEGER NOT NULL,
    host TEXT NOT NULL,
    acquired_at TEXT NOT NULL,
    heartbeat REAL NOT NULL,
    evaluator_pid INTEGER
) STRICT;
"""

# Version 2 -> 3: optimizer snapshots (simtune.storage.snapshot), the latest one per study.
_MIGRATION_3 = """
CREATE TABLE snapshots (
    study_id INTEGER PRIMARY KEY REFERENCES studies (study_id) ON DELETE CASCADE,
    seq INTEGER NOT NULL CHECK (seq >= 1),
    n_retracted INTEGER NOT NULL,
    events_digest TEXT NOT NULL,
    encoding INTEGER NOT NULL,
    format INTEGER NOT NULL,
    versions TEXT NOT NULL,
    state TEXT NOT NULL,
    arrays BLOB NOT NULL,
    checksum TEXT NOT NULL,
    created_at TEXT NOT NULL
) STRICT;
"""
# Version 3 -> 4: process start times in leases (a reused PID is not the runner), an operator's
# stop request, and measured values stored before the optimizer update (no lost rollouts).
_MIGRATION_4 = """
ALTER TABLE leases ADD COLUMN pid_start INTEGER;
ALTER TABLE leases ADD COLUMN evaluator_start INTEGER;
ALTER TABLE leases ADD COLUMN stop_reason TEXT;
ALTER TABLE leases ADD COLUMN stop_query INTEGER;
ALTER TABLE leases ADD COLUMN stop_by TEXT;
CREATE TABLE measurements (
    study_id INTEGER NOT NULL REFERENCES studies (study_id) ON DELETE CASCADE,
    query_id INTEGER NOT NULL,
    value REAL NOT NULL,
    theta TEXT NOT NULL,
    owner TEXT,
    created_at TEXT NOT NULL,
    PRIMARY KEY (study_id, query_id)
) STRICT;
"""
_MIGRATIONS = {2: _MIGRATION_2, 3: _MIGRATION_3, 4: _MIGRATION_4}
_ADD_COLUMN = re.compile(r"ALTER TABLE (\w+) ADD COLUMN (\w+)")
_CREATE = re.compile(r"CREATE (?:UNIQUE )?(TABLE|INDEX) (\w+)")

T = TypeVar("T")


def open_store(path: str | Path, *, create: bool, timeout: float = DEFAULT_TIMEOUT) -> Connection:
    """Open (and with `create`, initialize) a simtune store.

    Args:
        path: the SQLite file.
        create: create and initialize the file if it does not exist or is empty.
        timeout: seconds to wait for another process's lock, in total.

    Raises:
        StoreNotFoundError: the file does not exist and `create` is False.
        NotAStoreError: the file is not SQLite, or another program's database.
        SchemaVersionError: the store was written with a newer schema.
        CorruptStoreError: the store fails SQLite's integrity check.
        StorageWriteError: the file cannot be opened or initialized (permissions, disk full).
    """
    path = Path(path)
    if path.is_dir():
        raise NotAStoreError(f"{path} is a directory, not a simtune store")
    if path.exists() and not path.is_file():
        raise NotAStoreError(
            f"{path} is not a regular file (a device, pipe or socket), so it cannot be a "
            "simtune store"
        )
    if not create and not path.exists():
        raise StoreNotFoundError(
            f"no simtune store at {path}: the file does not exist (create a study first)"
        )
    if create and not path.parent.is_dir():
        raise StorageWriteError(f"cannot create {path}: directory {path.parent} does not exist")
    if not (timeout > 0):
        raise ValueError(f"timeout must be positive, got {timeout!r}")
    try:
        return _connect(path, "rwc" if create else "rw", timeout, create)
    except StorageWriteError:
        if create or not _unwritable_but_complete(path):
            raise
    # A store in a read-only folder or file system: WAL mode would need to create the -shm
    # file next to it. With no -wal file, every committed event is in the main file, which
    # nobody can change meanwhile (a writer would need the -wal file), so read it as is.
    logger.info("%s is in a read-only location; opening it read-only", path)
    return _connect(path, "ro&immutable=1", timeout, create=False, read_only=True)


def _connect(
    path: Path, mode: str, timeout: float, create: bool, *, read_only: bool = False
) -> Connection:
    uri = f"file:{quote(str(path.resolve()))}?mode={mode}"
    try:
        raw = sqlite3.connect(uri, uri=True, timeout=timeout / LOCK_ATTEMPTS, isolation_level=None)
    except sqlite3.Error as error:
        raise translate(error, path, "open the store") from error
    connection = Connection(raw, path, timeout)
    connection.read_only = read_only
    try:
        _identify(connection, create)
    except BaseException:
        raw.close()
        raise
    return connection


def _unwritable_but_complete(path: Path) -> bool:
    """The store cannot be opened for writing, and holds no write-ahead log to replay."""
    wal = Path(f"{path}-wal")
    if wal.exists() and wal.stat().st_size > 0:
        return False
    return not os.access(path.parent, os.W_OK) or not os.access(path, os.W_OK)


class Connection:
    """An SQLite connection to one store, with lock retries and storage-error translation."""

    def __init__(self, raw: sqlite3.Connection, path: Path, timeout: float) -> None:
        raw.row_factory = sqlite3.Row
        self.raw = raw
        self.path = path
        self.timeout = timeout
        #: The file's schema version (below SCHEMA_VERSION only for a read-only old file).
        self.schema_version = SCHEMA_VERSION
        #: Opened read-only (a store in a read-only location); every write is refused.
        self.read_only = False
        self._action = "write"

    def read(self, sql: str, parameters: tuple[object, ...] = ()) -> list[sqlite3.Row]:
        """All rows of a query, retried while another process holds a lock."""
        return self._retrying(
            lambda: self.raw.execute(sql, parameters).fetchall(), "read the store"
        )

    def execute(self, sql: str, parameters: tuple[object, ...] = ()) -> sqlite3.Cursor:
        """Run a statement inside the current transaction (errors translated)."""
        try:
            return self.raw.execute(sql, parameters)
        except sqlite3.Error as error:
            raise translate(error, self.path, self._action) from error

    @contextmanager
    def write(self, action: str) -> Iterator[Connection]:
        """One `BEGIN IMMEDIATE` ... `COMMIT` transaction; rolled back on any exception.

        Args:
            action: what the transaction does, for error messages ("tell query 3").
        """
        if self.read_only:
            raise StorageWriteError(
                f"could not {action}: {self.path} is in a read-only folder or file system, so "
                "it was opened read-only; nothing was written"
            )
        self._retrying(lambda: self.raw.execute("BEGIN IMMEDIATE"), action)
        self._action = action
        try:
            yield self
            self.raw.execute("COMMIT")
        except BaseException as error:
            self._rollback()
            if isinstance(error, sqlite3.Error):
                raise translate(error, self.path, action) from error
            raise
        finally:
            self._action = "write"

    def close(self) -> None:
        """Close the connection (uncommitted work is discarded)."""
        self.raw.close()

    def _rollback(self) -> None:
        if not self.raw.in_transaction:  # SQLite already rolled back (disk full, I/O error)
            return
        try:
            self.raw.execute("ROLLBACK")
        except sqlite3.Error:
            logger.warning("rollback failed on %s; SQLite discards the transaction", self.path)

    def _retrying(self, operation: Callable[[], T], action: str) -> T:
        # sqlite's busy handler waits up to timeout/LOCK_ATTEMPTS per attempt; some lock
        # conflicts (WAL recovery, checkpoints) return SQLITE_BUSY at once, hence the loop.
        for attempt in range(1, LOCK_ATTEMPTS + 1):
            try:
                return operation()
            except sqlite3.Error as error:
                if not _is_busy(error):
                    raise translate(error, self.path, action) from error
                logger.info("%s is locked (attempt %d/%d)", self.path, attempt, LOCK_ATTEMPTS)
                time.sleep(0.05 * attempt)
        raise DatabaseLockedError(
            f"database is locked: could not {action} in {self.path} because another process "
            f"held its lock for more than {self.timeout:g} s ({LOCK_ATTEMPTS} attempts); "
            "nothing was written. Retry, or give a longer timeout"
        )


def translate(error: sqlite3.Error, path: Path, action: str) -> StorageError:
    """A specific storage error for an SQLite error raised while doing `action`."""
    name = getattr(error, "sqlite_errorname", "") or ""
    detail = f"{error} [{name}]" if name else str(error)
    if _is_busy(error):
        return DatabaseLockedError(f"database is locked: could not {action} in {path} ({detail})")
    if name == "SQLITE_FULL":
        return StorageWriteError(
            f"could not {action}: the disk holding {path} is full ({detail}); nothing was "
            "written, free some space and retry"
        )
    if name.startswith(("SQLITE_READONLY", "SQLITE_PERM", "SQLITE_AUTH", "SQLITE_CANTOPEN")):
        return StorageWriteError(
            f"could not {action}: permission denied for {path} or its directory ({detail}); "
            "nothing was written, check that you may write both"
        )
    if name.startswith("SQLITE_IOERR"):
        return StorageWriteError(
            f"could not {action}: I/O error on {path} ({detail}); nothing was written (disk "
            "full, quota or a failing disk?)"
        )
    if name.startswith("SQLITE_NOTADB"):
        return NotAStoreError(f"{path} is not a simtune store (not an SQLite database)")
    if name.startswith("SQLITE_CORRUPT"):
        return CorruptStoreError(f"simtune store {path} is corrupt ({detail})")
    return StorageError(f"could not {action} in {path}: {detail}")


def _is_busy(error: sqlite3.Error) -> bool:
    name = getattr(error, "sqlite_errorname", "") or ""
    return name.startswith(("SQLITE_BUSY", "SQLITE_LOCKED"))


def _identify(connection: Connection, create: bool) -> None:
    """Check that the file is a readable simtune store; initialize an empty file if asked."""
    path = connection.path
    application_id, tables = _header_snapshot(connection)
    if application_id == APPLICATION_ID:
        version = _check_version(connection)
        if connection.read_only:
            connection.schema_version = version
            return
        _configure(connection)
        if version < SCHEMA_VERSION:
            _migrate(connection, version)
        return
    if application_id != 0 or tables:
        listed = ", ".join(tables) or "none"
        raise NotAStoreError(
            f"{path} is not a simtune store (an SQLite database with application_id "
            f"{application_id:#x} and tables: {listed})"
        )
    if not create:
        raise NotAStoreError(f"{path} is not a simtune store (an empty file)")
    _configure(connection)
    with connection.write("initialize the store"):
        # Another process may have initialized the file since we looked.
        if _application_id(connection) == APPLICATION_ID:
            return
        for statement in (_TABLES + "".join(_MIGRATIONS.values())).split(";"):
            if statement.strip():
                connection.execute(statement)
        connection.execute(f"PRAGMA application_id = {APPLICATION_ID}")
        from simtune import __version__

        connection.execute(
            "INSERT INTO meta (key, value) VALUES ('schema_version', ?), ('created_by', ?)",
            (str(SCHEMA_VERSION), f"simtune {__version__}"),
        )
    logger.info("initialized simtune store %s (schema version %d)", path, SCHEMA_VERSION)


def _header_snapshot(connection: Connection) -> tuple[int, list[str]]:
    """application_id and table names read in one snapshot.

    Two separate reads could straddle another process's initializing commit and see its tables
    but not yet its application_id, which would look like a foreign database.
    """

    def read() -> tuple[int, list[str]]:
        connection.raw.execute("BEGIN")
        try:
            return _application_id(connection), _table_names(connection)
        finally:
            if connection.raw.in_transaction:
                connection.raw.execute("COMMIT")

    return connection._retrying(read, "read the store header")


def _application_id(connection: Connection) -> int:
    return int(connection.read("PRAGMA application_id")[0][0])


def _table_names(connection: Connection) -> list[str]:
    rows = connection.read("SELECT name FROM sqlite_schema WHERE type = 'table' ORDER BY name")
    return [row[0] for row in rows]


def _migrate(connection: Connection, version: int) -> None:
    """Upgrade an older store in place (one transaction); read-only files keep their version."""
    try:
        with connection.write(f"upgrade the store from schema version {version}"):
            current = int(
                connection.read("SELECT value FROM meta WHERE key = 'schema_version'")[0][0]
            )
            skipped: list[str] = []
            if current < SCHEMA_VERSION:
                for target in range(current + 1, SCHEMA_VERSION + 1):
                    for statement in _MIGRATIONS[target].split(";"):
                        if statement.strip() and not _already_done(connection, statement):
                            connection.execute(statement)
                        elif statement.strip():
                            skipped.append(statement.strip().splitlines()[0].rstrip(" ("))
                connection.execute(
                    "UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION),)
                )
    except StorageWriteError as error:
        logger.info(
            "%s stays at schema version %d (read-only: %s)", connection.path, version, error
        )
        connection.schema_version = version
        return
    if skipped:
        # The meta table says an older version than the tables are: someone lowered it (or
        # restored it from an old copy). The tables decide; the recorded version is repaired.
        logger.warning(
            "%s records store schema version %d but already has the tables of a later one "
            "(%s); its recorded version was corrected to %d",
            connection.path,
            version,
            "; ".join(skipped[:4]) + ("; ..." if len(skipped) > 4 else ""),
            SCHEMA_VERSION,
        )
        return
    logger.info(
        "upgraded %s from schema version %d to %d", connection.path, version, SCHEMA_VERSION
    )


def _already_done(connection: Connection, statement: str) -> bool:
    """Whether the file already has what a migration statement adds (a column, a table or an
    index); a DROP is never skipped (the CREATE after it restores the object)."""
    added = _ADD_COLUMN.search(statement)
    if added is not None:
        table, column = added.groups()
        columns = [row[1] for row in connection.read(f"PRAGMA table_info({table})")]
        return column in columns
    created = _CREATE.search(statement)
    if created is not None:
        kind, name = created.groups()
        rows = connection.read(
            "SELECT 1 FROM sqlite_schema WHERE type = ? AND name = ?", (kind.lower(), name)
        )
        return bool(rows)
    return False


def _check_version(connection: Connection) -> int:
    path = connection.path
    try:
        rows = connection.read("SELECT value FROM meta WHERE key = 'schema_version'")
        version = int(rows[0][0])
    except (StorageError, IndexError, ValueError, TypeError) as error:
        raise CorruptStoreError(
            f"simtune store {path} has no readable schema_version in its meta table ({error})"
        ) from error
    if version > SCHEMA_VERSION:
        raise SchemaVersionError(
            f"{path} was written with store schema version {version}, but this simtune reads "
            f"versions up to {SCHEMA_VERSION}: upgrade simtune to open it"
        )
    if version < 1:
        raise CorruptStoreError(f"simtune store {path} has an invalid schema version {version}")
    problems = [row[0] for row in connection.read("PRAGMA quick_check")]
    if problems != ["ok"]:
        raise CorruptStoreError(
            f"simtune store {path} is corrupt (integrity check: {'; '.join(problems[:3])})"
        )
    return version


def _configure(connection: Connection) -> None:
    mode = connection.read("PRAGMA journal_mode = WAL")[0][0]
    if mode != "wal":
        logger.warning("%s could not switch to WAL mode (journal mode %s)", connection.path, mode)
    connection.read("PRAGMA synchronous = FULL")
    connection.read("PRAGMA foreign_keys = ON")
