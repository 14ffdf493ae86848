"""Which stored studies this simtune continues: decided by the library version in the header.

Oracles: the fixtures written by the pre-release simtune 0.1.0 (schema versions 1 and 2), the
header of a study written now, and PEP 440's order of versions.
"""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import pytest
from study_helpers import drive, make_hci

import simtune
from simtune.cli.main import main
from simtune.errors import ReplayError
from simtune.storage import SCHEMA_VERSION, Study
from simtune.storage.export import stored_studies, to_json
from simtune.storage.versions import OLDEST_READABLE, version_key

DATA = Path(__file__).with_name("data")
V1_STORE = DATA / "schema_v1.sqlite3"  # simtune 0.1.0, schema 1: 3 told, 1 failed, 1 pending
REFUSAL = (
    r"study 'old' was written by simtune 0\.1\.0; this simtune \(.+\) continues only studies "
    r"written by simtune 0\.2\.0\.dev0 or later"
)


def set_version(path: Path, version: str | None) -> None:
    """Write `version` as the simtune version in every study header (None: remove it)."""
    connection = sqlite3.connect(path)
    with connection:
        for study_id, text in connection.execute("SELECT study_id, versions FROM studies"):
            versions = json.loads(text)
            versions.pop("simtune")
            if version is not None:
                versions["simtune"] = version
            connection.execute(
                "UPDATE studies SET versions = ? WHERE study_id = ?",
                (json.dumps(versions), study_id),
            )
    connection.close()


@pytest.fixture
def old_store(tmp_path: Path) -> Path:
    path = tmp_path / "old.sqlite3"
    shutil.copyfile(V1_STORE, path)
    return path


def test_a_new_study_records_the_library_version(tmp_path: Path) -> None:
    with Study.create(tmp_path / "s.sqlite3", "t", make_hci()) as study:
        assert study.header.versions["simtune"] == simtune.__version__
    assert version_key(simtune.__version__) >= version_key(OLDEST_READABLE)


def test_a_study_of_the_pre_release_is_refused_naming_its_version(old_store: Path) -> None:
    with pytest.raises(ReplayError, match=REFUSAL) as refused:
        Study.load(old_store, "old")
    assert "simtune study export old" in str(refused.value)
    # Resuming with an optimizer of the stored configuration is refused just the same.
    [study] = stored_studies(old_store, "old")
    optimizer = simtune.HCIGIBO(**study.header.config)
    with pytest.raises(ReplayError, match=REFUSAL):
        Study.resume(old_store, "old", optimizer)


def test_the_refused_study_is_still_readable_and_its_file_migrated(old_store: Path) -> None:
    with pytest.raises(ReplayError):
        Study.load(old_store, "old")
    # The file format is migrated by its schema version; the trials need no optimizer.
    connection = sqlite3.connect(old_store)
    version = connection.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
    connection.close()
    assert version == (str(SCHEMA_VERSION),)
    document = to_json(stored_studies(old_store, "old")[0])
    assert [t["state"] for t in document["trials"]] == [
        "told",
        "told",
        "told",
        "failed",
        "pending",
    ]


def test_the_command_line_refuses_it_with_the_message(old_store: Path, capsys) -> None:
    assert main(["study", "status", "old", "--storage", str(old_store)]) != 0
    error = capsys.readouterr().err
    assert "written by simtune 0.1.0" in error and "simtune study export old" in error
    assert main(["study", "export", "old", "--storage", str(old_store)]) == 0
    assert json.loads(capsys.readouterr().out)["study"]["name"] == "old"


@pytest.mark.parametrize(
    ("version", "continues"),
    [
        ("0.1.0", False),
        ("0.1.9", False),
        (None, False),  # no version recorded
        ("not a version", False),
        (OLDEST_READABLE, True),
        (simtune.__version__, True),
        ("0.2.0", True),
        ("1.0.0+local", True),
    ],
)
def test_the_recorded_version_alone_decides(tmp_path: Path, version, continues) -> None:
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "t", make_hci()) as study:
        drive(study, 2)
    set_version(path, version)
    if continues:
        with Study.load(path, "t") as study:  # the same configuration, read as stored
            assert study.n_real == 2
    else:
        shown = "an unknown simtune version" if version is None else f"simtune {version}"
        with pytest.raises(ReplayError, match=f"written by {shown};"):
            Study.load(path, "t")


def test_versions_sort_as_pep_440() -> None:
    ordered = ["0.1.0", "0.2.0.dev0", "0.2.0.dev3", "0.2.0a1", "0.2.0rc1", "0.2.0", "0.2.1"]
    keys = [version_key(version) for version in ordered]
    assert all(key is not None for key in keys)
    assert keys == sorted(keys) and len(set(keys)) == len(keys)  # type: ignore[type-var]
    assert version_key("0.2.0+cpu") == version_key("0.2.0")
    assert version_key("0.2") is None and version_key("latest") is None
