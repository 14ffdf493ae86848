"""Snapshots: the optimizer state stored with the events, so a command need not replay them.

A snapshot is :meth:`simtune.optimizers.Optimizer.snapshot` written as two columns: a JSON document
in which every numpy array is replaced by a reference ``{"$array": [offset, dtype, shape]}``,
and one BLOB holding the arrays' little-endian bytes back to back. Nothing in it is executable:
decoding is `json.loads` plus `numpy.frombuffer` for three whitelisted dtypes, so a foreign or
hostile file can at worst fail to decode. A SHA-256 checksum over both columns catches damage.

A study keeps its latest snapshot only (one row per study), written in the transaction of the
event after which it was taken. It is used only when everything matches: the snapshot format,
the simtune (and torch, numpy, scipy, botorch, python) versions that wrote it, the checksum,
the number of retracted events up to it and a digest of the live events up to it (an edited
event is replayed, so its divergence is reported as before), and, after decoding, the stored
events themselves (the told values, θ and ids of its history, and the pending query).
Otherwise the study is replayed from its events, with a note saying why. The checksum and
digest catch damage and edits, not a deliberately forged snapshot with matching digests;
`simtune study verify` catches that (it compares the state with a full replay).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from simtune.optimizers.base import STATE_FORMAT, Optimizer, StateError
from simtune.storage.records import Event, StudyHeader, dumps, now
from simtune.storage.schema import Connection

logger = logging.getLogger(__name__)

#: Version of the on-disk encoding below (independent of the optimizers' STATE_FORMAT).
ENCODING = 1
_DTYPES = {"<f8": np.float64, "<i8": np.int64, "|b1": np.bool_}
_ARRAY = "$array"


def encode(state: Mapping[str, Any]) -> tuple[str, bytes]:
    """`(document, arrays)` for a state of plain data and numpy arrays."""
    chunks: list[bytes] = []
    offset = 0

    def convert(value: Any) -> Any:
        nonlocal offset
        if isinstance(value, np.ndarray):
            dtype = value.dtype.newbyteorder("<") if value.dtype.byteorder == ">" else value.dtype
            code = np.dtype(dtype).str
            if code not in _DTYPES:
                raise TypeError(f"snapshot arrays must be float64, int64 or bool, got {code}")
            data = np.ascontiguousarray(value, dtype=code).tobytes()
            reference = {_ARRAY: [offset, code, list(value.shape)]}
            chunks.append(data)
            offset += len(data)
            return reference
        if isinstance(value, Mapping):
            if any(not isinstance(key, str) or key.startswith("$") for key in value):
                raise TypeError(f"snapshot keys must be strings not starting with $: {list(value)}")
            return {key: convert(item) for key, item in value.items()}
        if isinstance(value, list | tuple):
            return [convert(item) for item in value]
        if isinstance(value, bool) or value is None or isinstance(value, str | int):
            return value
        if isinstance(value, float):
            return value
        if isinstance(value, np.generic):
            return value.item()
        raise TypeError(f"cannot store a {type(value).__name__} in a snapshot")

    document = json.dumps(convert(dict(state)), separators=(",", ":"))
    return document, b"".join(chunks)


def decode(document: str, arrays: bytes) -> dict[str, Any]:
    """Inverse of :func:`encode`.

    Raises:
        ValueError: malformed document, unknown dtype, or array bytes out of range.
    """
    size = len(arrays)

    def convert(value: Any) -> Any:
        if isinstance(value, dict):
            if _ARRAY in value:
                if len(value) != 1:
                    raise ValueError("an array reference has extra keys")
                offset, code, shape = value[_ARRAY]
                if code not in _DTYPES or not isinstance(offset, int) or offset < 0:
                    raise ValueError(f"bad array reference {value[_ARRAY]!r}")
                if not isinstance(shape, list) or any(
                    isinstance(n, bool) or not isinstance(n, int) or n < 0 for n in shape
                ):
                    raise ValueError(f"bad array shape {shape!r}")
                count = math.prod(shape)
                length = count * np.dtype(code).itemsize
                if offset + length > size:
                    raise ValueError("array bytes out of range")
                array = np.frombuffer(arrays, dtype=code, count=count, offset=offset)
                return array.reshape(shape).astype(_DTYPES[code], copy=True)
            return {key: convert(item) for key, item in value.items()}
        if isinstance(value, list):
            return [convert(item) for item in value]
        return value

    state = json.loads(document)
    if not isinstance(state, dict):
        raise ValueError("a snapshot document must be a JSON object")
    return convert(state)


def checksum(document: str, arrays: bytes) -> str:
    """The SHA-256 of a snapshot's JSON document and its array bytes (hex)."""
    digest = hashlib.sha256()
    digest.update(document.encode("utf-8"))
    digest.update(b"\0")
    digest.update(arrays)
    return digest.hexdigest()


@dataclass(frozen=True)
class Loaded:
    """The outcome of looking for a usable snapshot."""

    optimizer: Optimizer | None
    seq: int
    note: str


def events_digest(events: Iterable[Event]) -> str:
    """SHA-256 over what replay reads of the live events (timestamps left out)."""
    digest = hashlib.sha256()
    for event in events:
        value = None if event.value is None else float(event.value)
        digest.update(
            f"{event.seq}|{event.kind}|{event.query_id}|{event.source!r}|{event.update!r}|"
            f"{event.role!r}|{event.attempt!r}|{value!r}|{event.reason!r}|".encode()
        )
        if event.theta is not None:
            digest.update(np.asarray(event.theta, dtype="<f8").tobytes())
        digest.update(b"\n")
    return digest.hexdigest()


def snapshot_row(
    study_id: int,
    seq: int,
    n_retracted: int,
    optimizer: Optimizer,
    versions: Mapping[str, str],
    events: Iterable[Event],
) -> tuple[object, ...] | None:
    """The `snapshots` row of the optimizer's state after event `seq`, encoded without
    touching the file (so that a caller can encode before it takes the write lock); None if
    the optimizer has no state to store.

    `events` are the study's live events up to `seq`; their digest ties the snapshot to them,
    so that an edited event file is replayed (and its divergence reported), not papered over.
    """
    state = optimizer.snapshot()
    if state is None:
        return None
    document, arrays = encode(state)
    return (
        study_id,
        seq,
        n_retracted,
        events_digest(events),
        ENCODING,
        STATE_FORMAT,
        dumps(dict(versions)),
        document,
        arrays,
        checksum(document, arrays),
        now(),
    )


def insert_snapshot(connection: Connection, row: tuple[object, ...]) -> bool:
    """Store a row from :func:`snapshot_row` (inside a write); False on a pre-snapshot file."""
    if connection.schema_version < 3:
        return False
    connection.execute(
        "INSERT OR REPLACE INTO snapshots (study_id, seq, n_retracted, events_digest, encoding, "
        "format, versions, state, arrays, checksum, created_at) "
        "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        row,
    )
    return True


def delete_snapshot(connection: Connection, study_id: int) -> None:
    """Drop the study's snapshot (inside a write), e.g. when its events are retracted."""
    if connection.schema_version >= 3:
        connection.execute("DELETE FROM snapshots WHERE study_id = ?", (study_id,))


def load_snapshot(
    connection: Connection,
    header: StudyHeader,
    events: list[Event],
    fresh: Optimizer,
    versions: Mapping[str, str],
) -> Loaded:
    """The optimizer restored from the study's snapshot, checked against `events` (all of the
    study's events, retracted ones included), or `Loaded(None, 0, reason)`."""
    if connection.schema_version < 3:
        return Loaded(None, 0, "the store's schema predates snapshots")
    rows = connection.read("SELECT * FROM snapshots WHERE study_id = ?", (header.study_id,))
    if not rows:
        return Loaded(None, 0, "the study has no snapshot yet")
    row = rows[0]
    seq = row["seq"]
    try:
        if row["encoding"] != ENCODING or row["format"] != STATE_FORMAT:
            return Loaded(
                None,
                0,
                f"its snapshot has format {row['encoding']}.{row['format']}, this simtune "
                f"reads {ENCODING}.{STATE_FORMAT}",
            )
        written = json.loads(row["versions"])
        if written != dict(versions):
            keys = list(dict.fromkeys([*written, *versions]))
            changes = ", ".join(
                f"{key} {written.get(key, '?')} -> {versions.get(key, '?')}"
                for key in keys
                if written.get(key) != versions.get(key)
            )
            return Loaded(None, 0, f"its snapshot was written by other versions ({changes})")
        document, arrays = row["state"], bytes(row["arrays"])
        if checksum(document, arrays) != row["checksum"]:
            return Loaded(None, 0, f"its snapshot at event {seq} is damaged (checksum mismatch)")
        if not isinstance(seq, int) or not 1 <= seq <= len(events) or events[seq - 1].seq != seq:
            return Loaded(None, 0, f"its snapshot refers to event {seq}, which is not stored")
        upto = events[:seq]
        retracted = sum(event.retracted_at is not None for event in upto)
        if retracted != row["n_retracted"]:
            return Loaded(None, 0, f"events up to its snapshot (event {seq}) were undone since")
        live = [event for event in upto if event.retracted_at is None]
        if events_digest(live) != row["events_digest"]:
            return Loaded(None, 0, f"the events up to its snapshot (event {seq}) were changed")
        fresh.restore(decode(document, arrays))
        _check_against_events(fresh, live)
    except Exception as error:
        # A snapshot is a cache of replay: whatever goes wrong reading it (a malformed or
        # deeply nested document's RecursionError, an IndexError, an optimizer's own error on
        # a state it did not write) means replaying instead, never a failing command.
        expected = isinstance(error, StateError | ValueError | TypeError | KeyError)
        text = str(error) if expected else f"{type(error).__name__}: {error}"
        text = text if len(text) <= 200 else text[:197] + "..."
        return Loaded(None, 0, f"its snapshot at event {seq} is unusable ({text})")
    return Loaded(fresh, seq, f"restored from the snapshot at event {seq}")


def _check_against_events(optimizer: Optimizer, events: list[Event]) -> None:
    """The restored history and pending query are exactly those of the stored events."""
    asked = {event.query_id: event for event in events if event.kind == "ask"}
    tells = [event for event in events if event.kind == "tell"]
    fails = {event.query_id for event in events if event.kind == "fail"}
    history = optimizer.history
    if len(history) != len(tells):
        raise StateError(f"it holds {len(history)} told values, the events {len(tells)}")
    for (query, value), tell in zip(history, tells, strict=True):
        ask = asked.get(tell.query_id)
        if (
            query.id != tell.query_id
            or ask is None
            or (query.source, query.update, query.role, query.attempt)
            != (ask.source, ask.update, ask.role, ask.attempt)
            or value != tell.value
            or tell.theta is None
            or not np.array_equal(query.theta, tell.theta)
        ):
            raise StateError(f"its told value of query {tell.query_id} differs from the events")
    finished = set(optimizer._finished_ids)
    if finished != {tell.query_id for tell in tells} | fails:
        raise StateError("its finished queries differ from the events")
    pending = optimizer.ask()
    if pending.id in asked and not pending == asked[pending.id].query():
        raise StateError(f"its pending query {pending.id} differs from the stored ask")
    issued = max([*asked, *finished], default=-1)
    if pending.id < issued:
        raise StateError(f"its pending query {pending.id} is older than the stored query {issued}")
