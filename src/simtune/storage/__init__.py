"""Persistent studies: every ask and tell of an optimizer as a committed SQLite transaction.

A store is one SQLite file holding any number of named studies. A study is resumed exactly
from the optimizer snapshot stored with its latest event (:mod:`simtune.storage.snapshot`), or,
without a usable one, by replaying its events into a fresh optimizer built from the stored
configuration and seed; a query asked before a crash is re-issued unchanged. `simtune study
verify` checks the snapshot against a full replay. See :class:`Study`.
"""

from __future__ import annotations

from simtune.errors import ReplayError
from simtune.storage.errors import (
    BudgetExhaustedError,
    ConfigMismatchError,
    CorruptStoreError,
    DatabaseLockedError,
    NotAStoreError,
    NothingToUndoError,
    RejectedTellError,
    SchemaVersionError,
    StorageError,
    StorageWriteError,
    StoreNotFoundError,
    StudyBusyError,
    StudyConfigError,
    StudyExistsError,
    StudyNotFoundError,
    StudyStoppedError,
)
from simtune.storage.records import StudyHeader, Trial
from simtune.storage.schema import APPLICATION_ID, SCHEMA_VERSION
from simtune.storage.study import Study, default_storage

__all__ = [
    "APPLICATION_ID",
    "SCHEMA_VERSION",
    "BudgetExhaustedError",
    "ConfigMismatchError",
    "CorruptStoreError",
    "DatabaseLockedError",
    "NotAStoreError",
    "NothingToUndoError",
    "RejectedTellError",
    "ReplayError",
    "SchemaVersionError",
    "StorageError",
    "StorageWriteError",
    "StoreNotFoundError",
    "Study",
    "StudyBusyError",
    "StudyConfigError",
    "StudyExistsError",
    "StudyHeader",
    "StudyNotFoundError",
    "StudyStoppedError",
    "Trial",
    "default_storage",
]
