"""Bad input and faults: each gives a specific error and leaves the stored study intact."""

from __future__ import annotations

import ctypes
import logging
import math
import os
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest
from study_helpers import drive, evaluate, make_hci, make_shci, simtune_cli, snapshot

import simtune
from simtune.errors import (
    AlreadyToldError,
    InvalidValueError,
    ReplayError,
    ShapeError,
    UnknownQueryError,
)
from simtune.storage import (
    SCHEMA_VERSION,
    ConfigMismatchError,
    CorruptStoreError,
    DatabaseLockedError,
    NotAStoreError,
    SchemaVersionError,
    StorageWriteError,
    StoreNotFoundError,
    Study,
    StudyExistsError,
    StudyNotFoundError,
)


@pytest.fixture
def store(tmp_path):
    """A store with one study ("s") of 3 told evaluations and one pending query."""
    path = tmp_path / "store.sqlite3"
    with Study.create(path, "s", make_hci(), budget=10) as study:
        drive(study, 3)
        study.ask()
    return path


@pytest.mark.parametrize(
    ("query_id", "value", "theta", "error", "message"),
    [
        (99, 1.0, None, UnknownQueryError, "query 99 was never issued .the pending query is 3"),
        (1, 1.0, None, AlreadyToldError, "query 1 was already told"),
        (3, float("nan"), None, InvalidValueError, "must be a finite real number, got nan"),
        (3, math.inf, None, InvalidValueError, "must be a finite real number, got inf"),
        (3, "fast", None, InvalidValueError, "must be a real number, got 'fast'"),
        (3, None, None, InvalidValueError, "must be a real number, got None"),
        (3, True, None, InvalidValueError, "got True"),
        (3, 1.0, [0.1, 0.2, 0.3], ShapeError, "theta must be a vector of length 2, got shape .3,"),
        (3, 1.0, [0.1, float("nan")], ValueError, "theta contains non-finite entries"),
        ("3", 1.0, None, UnknownQueryError, "query id must be an integer, got '3'"),
    ],
)
def test_bad_tell_is_refused_and_nothing_is_written(store, query_id, value, theta, error, message):
    before = snapshot(store)
    with Study.load(store, "s") as study:
        pending, trials = study.pending, study.trials
        with pytest.raises(error, match=message):
            study.tell(query_id, value, theta=theta)
        assert study.pending == pending
        assert [t.to_dict() for t in study.trials] == [t.to_dict() for t in trials]
        study.tell(pending, evaluate(pending))  # the object is still usable
    assert snapshot(store)["events"][: len(before["events"])] == before["events"]


def test_fail_of_a_told_or_unknown_query_is_refused(store):
    before = snapshot(store)
    with Study.load(store, "s") as study:
        with pytest.raises(AlreadyToldError, match=r"query 0 was already told"):
            study.fail(0, "late")
        with pytest.raises(UnknownQueryError, match=r"query 7 was never issued"):
            study.fail(7, "unknown")
    assert snapshot(store) == before


def test_tell_of_a_query_that_was_never_asked_is_refused(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "s", make_hci()) as study:
        drive(study, 1)  # the optimizer now holds query 1, but nobody asked for it
        with pytest.raises(UnknownQueryError, match=r"query 1 was never asked in study 's'"):
            study.tell(1, 0.5)


@pytest.mark.parametrize(
    ("content", "error", "message"),
    [
        (b"theta,value\n0.5,1.0\n", NotAStoreError, "is not a simtune store .not an SQLite"),
        ("foreign", NotAStoreError, "application_id 0x0 and tables: robots"),
        ("newer", SchemaVersionError, f"schema version {SCHEMA_VERSION + 1}.*upgrade simtune"),
        ("no-version", CorruptStoreError, "no readable schema_version"),
        ("truncated", CorruptStoreError, "is corrupt"),
        ("scribbled", CorruptStoreError, "is corrupt"),
    ],
)
def test_file_that_is_not_a_readable_store_is_refused(store, tmp_path, content, error, message):
    path = tmp_path / "other.sqlite3"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content == "foreign":
        connection = sqlite3.connect(path)
        connection.execute("CREATE TABLE robots (name TEXT)")
        connection.commit()
        connection.close()
    else:
        path.write_bytes(store.read_bytes())
        _damage(path, content)
    original = path.read_bytes()
    with pytest.raises(error, match=message):
        Study.load(path, "s")
    with pytest.raises(error, match=message):
        Study.create(path, "new", make_hci())
    assert path.read_bytes() == original


def test_empty_file_is_refused_by_load_but_initialized_by_create(tmp_path):
    path = tmp_path / "touched.sqlite3"
    path.write_bytes(b"")
    with pytest.raises(NotAStoreError, match=r"is not a simtune store .an empty file"):
        Study.load(path, "s")
    assert path.read_bytes() == b""
    Study.create(path, "s", make_hci()).close()
    assert Study.load(path, "s").header.name == "s"


def test_missing_file_or_study_is_reported_and_no_file_is_created(store, tmp_path):
    missing = tmp_path / "nowhere.sqlite3"
    with pytest.raises(StoreNotFoundError, match=r"no simtune store at .*does not exist"):
        Study.load(missing, "s")
    assert not missing.exists()
    with pytest.raises(StudyNotFoundError, match=r"no study named 'x' .*studies in it: 's'"):
        Study.load(store, "x")
    with pytest.raises(StudyExistsError, match=r"study 's' already exists"):
        Study.create(store, "s", make_hci())
    with pytest.raises(ValueError, match=r"study name must be"):
        Study.create(store, "two words", make_hci())
    with pytest.raises(StorageWriteError, match=r"directory .* does not exist"):
        Study.create(tmp_path / "no" / "dir.sqlite3", "s", make_hci())


def test_resume_with_a_different_configuration_is_refused(store):
    before = snapshot(store)
    with pytest.raises(ConfigMismatchError, match=r"eta: stored 0.2, given 0.3"):
        Study.resume(store, "s", make_hci(eta=0.3))
    with pytest.raises(ConfigMismatchError, match=r"seed: stored 3, given 4"):
        simtune.optimize(make_hci(seed=4), evaluate, budget=10, storage=str(store), study="s")
    with pytest.raises(ConfigMismatchError, match=r"uses hci-gibo .HCIGIBO., not s-hci-gibo"):
        Study.resume(store, "s", make_shci())
    assert snapshot(store) == before


def test_replay_that_does_not_reproduce_a_query_names_it_and_the_versions(store):
    connection = sqlite3.connect(store)
    connection.execute("UPDATE events SET theta = '[0.5, 0.51]' WHERE kind = 'ask' AND seq = 1")
    connection.commit()
    connection.close()
    with pytest.raises(
        ReplayError, match=r"diverged at query 0.*versions are the same.*edited by hand"
    ):
        Study.load(store, "s")


def test_locked_database_gives_a_clear_error_then_works_once_released(store):
    before = snapshot(store)
    holder = _hold_write_lock(store, seconds=30)
    try:
        with Study.load(store, "s", timeout=0.6) as study:
            pending = study.pending
            started = time.monotonic()
            with pytest.raises(DatabaseLockedError, match=r"database is locked.*nothing was"):
                study.tell(pending, 0.5)
            assert time.monotonic() - started < 10
            assert study.pending == pending
            assert snapshot(store) == before
            holder.kill()
            holder.wait()
            study.tell(pending, 0.5)
    finally:
        holder.kill()
        holder.wait()


def test_a_short_lock_is_waited_out(store):
    with Study.load(store, "s") as study:
        query = study.pending
        told_before = study.n_real
    holder = _hold_write_lock(store, seconds=1.0)
    try:
        assert holder.poll() is None, "the other process must hold the lock during the tell"
        with Study.load(store, "s", timeout=20) as study:
            study.tell(query, 0.5)
            # The tell could only commit once the holder had committed and exited.
            assert holder.wait(timeout=20) == 0
    finally:
        holder.wait()
    with Study.load(store, "s") as reloaded:
        assert reloaded.n_real == told_before + 1
        assert reloaded.trial(query.id).value == 0.5


def test_disk_full_leaves_file_and_object_unchanged(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "full", make_hci()) as study:
        drive(study, 1)
        raw = study._connection.raw  # the only way to make a real SQLite file 'full' as root
        pages = raw.execute("PRAGMA page_count").fetchone()[0]
        raw.execute(f"PRAGMA max_page_count = {pages}")
        with pytest.raises(StorageWriteError, match=r"is full .*nothing was written"):
            for _ in range(200):
                drive(study, 1)
        in_memory = [t.to_dict() for t in study.trials]
        pending = study.pending
        raw.execute("PRAGMA max_page_count = 1073741823")
        # Whichever write hit the limit (an ask or a tell, depending on the page layout), the
        # file holds exactly what the object holds, and the object goes on working.
        with Study.load(path, "full") as loaded:
            assert [t.to_dict() for t in loaded.trials] == in_memory
        if pending is not None:
            study.tell(pending, evaluate(pending))
        told_now = [t.to_dict() for t in study.trials]
    with Study.load(path, "full") as loaded:
        assert [t.to_dict() for t in loaded.trials] == told_now


def test_write_refused_by_the_operating_system_is_reported(store):
    before = snapshot(store)
    resource_limit = (
        "import resource, signal; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
        "resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))"
    )
    code = (
        f"{resource_limit}; import sys; from simtune.cli.main import main; "
        f"sys.exit(main(['study', 'tell', 's', '3', '0.5', '--storage', {str(store)!r}]))"
    )
    reader = sqlite3.connect(store)  # keeps the WAL index in place, so only the write fails
    try:
        reader.execute("SELECT COUNT(*) FROM events").fetchone()
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    finally:
        reader.close()
    assert out.returncode == 1
    assert "could not record the value of query 3" in out.stderr, out.stderr
    assert "I/O error" in out.stderr or "is full" in out.stderr
    assert snapshot(store) == before


def test_permission_denied_is_reported_and_reading_still_works(store):
    before = snapshot(store)
    os.chmod(store, 0o444)
    try:
        kwargs = {"preexec_fn": _drop_root_file_powers} if os.geteuid() == 0 else {}
        out = simtune_cli("study", "tell", "s", "3", "0.5", "--storage", store, **kwargs)
        assert out.returncode == 1
        assert "permission denied for" in out.stderr and "nothing was written" in out.stderr
        status = simtune_cli("study", "status", "s", "--storage", store, **kwargs)
        assert status.returncode == 0 and "real 3" in status.stdout
    finally:
        os.chmod(store, 0o644)
    assert snapshot(store) == before


def _damage(path, how):
    connection = sqlite3.connect(path)
    if how == "newer":
        connection.execute(
            "UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION + 1),)
        )
    elif how == "no-version":
        connection.execute("DELETE FROM meta WHERE key = 'schema_version'")
    connection.commit()
    connection.close()
    size = path.stat().st_size
    if how == "truncated":
        os.truncate(path, size // 2)
    elif how == "scribbled":
        with path.open("r+b") as handle:
            handle.seek(size // 2)
            handle.write(np.random.default_rng(0).bytes(size - size // 2))


def _hold_write_lock(path, seconds):
    code = (
        f"import sqlite3, sys, time; c = sqlite3.connect({str(path)!r}, isolation_level=None); "
        "c.execute('BEGIN IMMEDIATE'); print('locked', flush=True); "
        f"time.sleep({seconds}); c.execute('COMMIT')"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    return holder


def _drop_root_file_powers():
    """In the child: drop CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH, CAP_FOWNER from the bounding
    set, so after exec root obeys file permissions like any user."""
    libc = ctypes.CDLL(None, use_errno=True)
    pr_capbset_drop = 24
    for capability in (1, 2, 3):
        if libc.prctl(pr_capbset_drop, capability, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP) failed")


@pytest.mark.parametrize("recorded", [1, 2, 3])
def test_a_lowered_schema_version_is_repaired_with_a_warning(store, recorded, caplog):
    """Issue 29: a file whose recorded schema_version was lowered failed every command with
    "table snapshots already exists"; the migration now skips what the file already has."""
    with Study.load(store, "s") as study:
        before = study.to_records()
    connection = sqlite3.connect(store)
    with connection:
        connection.execute(
            "UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(recorded),)
        )
    connection.close()
    with caplog.at_level(logging.WARNING, logger="simtune.storage.schema"):
        with Study.load(store, "s") as study:
            assert study.to_records() == before
            study.tell(study.pending, evaluate(study.pending))
    assert f"records store schema version {recorded} but already has the tables" in caplog.text
    connection = sqlite3.connect(store)
    version = connection.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
    connection.close()
    assert version == (str(SCHEMA_VERSION),)
