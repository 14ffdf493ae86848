"""Stored snapshots: commands restore the optimizer instead of replaying, and fall back safely.

Oracles: a full replay of the same file (`Study.load(..., snapshots=False)`), compared byte for
byte through the encoded optimizer state, and the next queries of both paths; for fallbacks,
the note and the fact that the study still continues exactly as the replay does.
"""

from __future__ import annotations

import json
import logging
import shutil
import sqlite3
from pathlib import Path

import pytest
from study_helpers import drive, make_hci, make_shci, simtune_main, write_config

import simtune
from simtune.storage import SCHEMA_VERSION, ReplayError, Study
from simtune.storage.snapshot import checksum, decode, encode

V2_STORE = Path(__file__).with_name("data") / "schema_v2.sqlite3"


def state_of(study: Study) -> tuple[str, bytes]:
    snapshot = study.optimizer.snapshot()
    assert snapshot is not None
    return encode(snapshot)


def snapshot_row(path: Path) -> sqlite3.Row | None:
    connection = sqlite3.connect(path)
    connection.row_factory = sqlite3.Row
    try:
        return connection.execute("SELECT * FROM snapshots").fetchone()
    finally:
        connection.close()


def rewrite(path: Path, **columns: object) -> None:
    connection = sqlite3.connect(path)
    with connection:
        for column, value in columns.items():
            connection.execute(f"UPDATE snapshots SET {column} = ?", (value,))
    connection.close()


def same_as_replay(path: Path, name: str = "t") -> str:
    """Open the study both ways; they must agree exactly. Returns the snapshot path's note."""
    with Study.load(path, name) as fast, Study.load(path, name, snapshots=False) as slow:
        assert state_of(fast) == state_of(slow)
        assert fast.ask() == slow.ask()
        assert fast.to_records() == slow.to_records()
        assert fast.theta.tolist() == slow.theta.tolist()
        return fast.snapshot_note


@pytest.fixture(params=["hci-gibo", "s-hci-gibo"])
def store(request, tmp_path) -> Path:
    path = tmp_path / "s.sqlite3"
    make = make_hci if request.param == "hci-gibo" else make_shci
    with Study.create(path, "t", make()) as study:
        drive(study, 5)
        query = study.ask()
        study.fail(query.id, "cable came loose")
        drive(study, 3)
    return path


def test_every_command_after_the_first_restores_the_snapshot_it_wrote(store):
    row = snapshot_row(store)
    assert row is not None
    with Study.load(store, "t") as study:
        assert study.snapshot_note.startswith(f"restored from the snapshot at event {row['seq']}")
        last = study._seen_seq
    # The snapshot is written with the last tell; the ask after it is applied on top.
    assert row["seq"] == last
    assert same_as_replay(store).startswith("restored")
    # Telling through the restored path keeps both paths identical, event after event.
    for _ in range(3):
        with Study.load(store, "t") as study:
            drive(study, 1)
        assert same_as_replay(store).startswith("restored")


def test_a_snapshot_of_other_versions_is_ignored_with_a_note(store, caplog):
    row = snapshot_row(store)
    versions = {**json.loads(row["versions"]), "simtune": "0.0.1"}
    rewrite(store, versions=json.dumps(versions))
    with caplog.at_level(logging.WARNING, logger="simtune.storage.study"):
        note = same_as_replay(store)
    assert "other versions (simtune 0.0.1 -> " in note
    assert "replaying its" in caplog.text


@pytest.mark.parametrize(
    "damage",
    ["checksum", "truncated arrays", "forged history", "forged pending", "wrong format"],
)
def test_a_damaged_or_forged_snapshot_falls_back_to_replay(store, damage, caplog):
    if damage == "forged pending":  # a pending query that is stored as asked
        with Study.load(store, "t") as study:
            study.ask()
    row = snapshot_row(store)
    document, arrays = row["state"], bytes(row["arrays"])
    if damage == "checksum":
        rewrite(store, arrays=arrays[:-8] + bytes(8))
        expected = "damaged (checksum mismatch)"
    elif damage == "truncated arrays":
        arrays = arrays[:-8]
        rewrite(store, arrays=arrays, checksum=checksum(document, arrays))
        expected = "unusable (array bytes out of range)"
    elif damage in ("forged history", "forged pending"):
        # A checksum-valid snapshot that disagrees with the events (as a hand-edited or
        # hostile file could hold) is caught by the comparison with the stored events.
        state = decode(document, arrays)
        if damage == "forged history":
            state["history"]["value"][0] += 1.0
            expected = "differs from the events"
        else:
            state["pending"]["theta"][0] += 1e-3
            expected = "pending query"
        document, arrays = encode(state)
        rewrite(store, state=document, arrays=arrays, checksum=checksum(document, arrays))
    else:
        rewrite(store, format=99)
        expected = "snapshot has format 1.99"
    with caplog.at_level(logging.WARNING, logger="simtune.storage.study"):
        note = same_as_replay(store)
    assert note.startswith("replayed ") and expected in note, note
    assert expected in caplog.text


def test_undo_drops_the_snapshot_and_writes_a_new_one(store):
    with Study.load(store, "t") as study:
        undone = study.undo()
        assert study.pending.id == undone.id
    # The new snapshot is at the last (retracted) event and counts the retracted ones.
    row = snapshot_row(store)
    assert row is not None and row["n_retracted"] >= 1
    assert same_as_replay(store).startswith("restored")
    # An undo by another tool (the edit module) leaves no snapshot: the next command replays.
    from simtune.storage.edit import undo

    undo(store, "t")
    assert snapshot_row(store) is None
    assert "no snapshot yet" in same_as_replay(store)


def test_a_snapshot_is_not_used_once_events_before_it_are_retracted(store):
    row = snapshot_row(store)
    connection = sqlite3.connect(store)
    with connection:  # retract the last tell behind the store's back, keeping the snapshot
        connection.execute(
            "UPDATE events SET retracted_at = 'x' WHERE seq >= (SELECT max(seq) FROM events "
            "WHERE kind = 'tell')"
        )
    connection.close()
    assert snapshot_row(store)["seq"] == row["seq"]
    assert "were undone since" in same_as_replay(store)


def test_a_version_2_store_is_migrated_and_replayed_once(tmp_path):
    # The file format migrates by its schema version. The fixture's study was written by the
    # pre-release simtune 0.1.0, which this simtune refuses to continue (test_study_versions);
    # the copy records today's version, so that the file's migration is tested on its own. Its
    # stored configuration names every setting that changed since (commitment "exact").
    path = tmp_path / "old.sqlite3"
    shutil.copyfile(V2_STORE, path)
    connection = sqlite3.connect(path)
    with connection:
        [(text,)] = connection.execute("SELECT versions FROM studies").fetchall()
        versions = {**json.loads(text), "simtune": simtune.__version__}
        connection.execute("UPDATE studies SET versions = ?", (json.dumps(versions),))
    connection.close()
    with Study.load(path, "old") as study:
        assert "no snapshot yet" in study.snapshot_note
        assert [t.state for t in study.trials][-3:] == ["failed", "told", "pending"]
        drive(study, 1)
    connection = sqlite3.connect(path)
    version = connection.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
    connection.close()
    assert version == (str(SCHEMA_VERSION),) and SCHEMA_VERSION == 4
    assert same_as_replay(path, "old").startswith("restored")


def test_the_study_commands_and_verify(tmp_path, capsys):
    def cli(*args):
        return simtune_main(capsys, "study", *args, "--storage", path)

    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 6, "s-hci-gibo")
    assert cli("create", "t", "--config", config).returncode == 0
    with Study.load(path, "t") as study:
        drive(study, 6)
    status = cli("status", "t")
    assert status.returncode == 0, status.stderr
    assert "opened         restored from the snapshot at event" in status.stdout
    verified = cli("verify", "t", "--json")
    assert verified.returncode == 0, verified.stderr
    result = json.loads(verified.stdout)
    assert result["identical"] and result["used_snapshot"] and result["steps"] == 3
    # A forged snapshot (valid checksum, a different model) is caught by the event check;
    # one that even matches the events but holds another model is caught by verify.
    row = snapshot_row(path)
    state = decode(row["state"], bytes(row["arrays"]))
    state["own"]["model"]["train_Y"][-1] += 0.5
    state["own"]["model"]["alpha"][-1] += 0.5
    document, arrays = encode(state)
    rewrite(path, state=document, arrays=arrays, checksum=checksum(document, arrays))
    verified = cli("verify", "t")
    assert verified.returncode == 1
    assert "DIFFERENT" in verified.stdout and "/own/model/train_Y" in verified.stdout


@pytest.mark.parametrize("which", ["min", "max"])
def test_a_snapshot_is_not_used_once_the_events_before_it_were_edited(store, which):
    # A hand-edited told value must not be papered over by the snapshot: the digest of the
    # events makes the study replay the edited file, which then diverges at the next stored
    # query (an early tell), or continues from the edited value (the last tell).
    connection = sqlite3.connect(store)
    with connection:
        connection.execute(
            f"UPDATE events SET value = value + 0.25 WHERE seq = (SELECT {which}(seq) FROM "
            "events WHERE kind = 'tell')"
        )
    connection.close()
    if which == "min":
        with pytest.raises(ReplayError, match=r"diverged at query .* edited by hand"):
            Study.load(store, "t")
    else:
        assert "the events up to its snapshot (event" in same_as_replay(store)


def test_a_deeply_nested_snapshot_falls_back_to_replay_and_verify_says_it_compared_nothing(
    store, caplog
):
    """Issue 29: a checksum-valid snapshot nested 100 000 deep made `status`, `ask` and
    `verify` crash with RecursionError; like every other parse error it means replaying, and
    `verify`, whose two sides then both replayed, says it could not compare."""
    from simtune.storage.export import status
    from simtune.storage.verify import verify

    depth = 100_000
    document, arrays = '{"a":' * depth + "1" + "}" * depth, b""
    rewrite(store, state=document, arrays=arrays, checksum=checksum(document, arrays))
    result = verify(store, "t", steps=1)
    assert not result.compared and not result.identical and result.differences == []
    assert "RecursionError" in result.note
    with Study.load(store, "t") as study:
        assert status(study)["name"] == "t"  # `simtune study status` works
    with caplog.at_level(logging.WARNING, logger="simtune.storage.study"):
        note = same_as_replay(store)  # (its ask writes a new snapshot)
    assert note.startswith("replayed ") and "unusable (RecursionError" in note, note


def test_verify_still_compares_a_usable_snapshot(store):
    from simtune.storage.verify import verify

    result = verify(store, "t", steps=1)
    assert result.compared and result.identical, result
