"""Errors of the study store.

Every one names the file (and the study or value) involved, and none of them is raised after a
partial write: when a storage operation fails, the file holds exactly what it held before.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from simtune.errors import SimtuneError

if TYPE_CHECKING:
    from simtune.loop import Result


class StorageError(SimtuneError):
    """Base class of every study-store error."""


class StoreNotFoundError(StorageError, FileNotFoundError):
    """The storage file does not exist (stores are only created by `Study.create`)."""

    def __str__(self) -> str:  # FileNotFoundError would format (errno, strerror)
        return str(self.args[0]) if self.args else ""


class NotAStoreError(StorageError):
    """The file exists but is not a simtune store (another program's file or database)."""


class CorruptStoreError(StorageError):
    """The file is a simtune store whose contents are damaged or inconsistent."""


class SchemaVersionError(StorageError):
    """The store was written by a newer simtune with a schema this version cannot read."""


class StudyNotFoundError(StorageError, KeyError):
    """No study of that name exists in the store."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


class StudyExistsError(StorageError, ValueError):
    """`Study.create` was given a name that already exists in the store."""


class ConfigMismatchError(StorageError, ValueError):
    """A study is resumed with an optimizer whose configuration differs from the stored one."""


class StudyConfigError(StorageError, ValueError):
    """A study configuration file (TOML) is missing, malformed or invalid."""


class BudgetExhaustedError(StorageError):
    """The study has used its budget of real evaluations; there is nothing left to ask."""


class DatabaseLockedError(StorageError):
    """Another process held the database lock for longer than the busy timeout."""


class StorageWriteError(StorageError, OSError):
    """The operating system refused a write (disk full, permission denied, I/O error)."""

    def __str__(self) -> str:  # OSError would format (errno, strerror)
        return str(self.args[0]) if self.args else ""


class RejectedTellError(StorageError, ValueError):
    """The optimizer failed while using a told value, so the tell was rolled back unwritten."""


class StudyBusyError(StorageError):
    """Another live runner holds the study's lease (or its evaluator is still running)."""


class NothingToUndoError(StorageError, ValueError):
    """`undo` found no told value to take back."""


class StudyStoppedError(StorageError):
    """An operator stopped the run (`simtune study stop`, or `study tell --failed` while it
    ran); the runner ended the rollout and recorded its failure before raising this."""

    #: The evaluations of the run (set by `Study.optimize`).
    result: Result
