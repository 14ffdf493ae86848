"""`simtune study verify`: the snapshot path checked against a full replay of the events.

The study is opened twice, from its snapshot (as every command does) and by replaying every
stored event into a fresh optimizer; the two optimizer states must be identical byte for byte
(their encoded snapshots), and so must the pending query and the queries of a few further
in-memory steps (told made-up values, never written to the file). When the snapshot could not
be used (damaged, other versions, none yet), both sides replayed and nothing was compared: the
result says so (`compared` False) instead of calling the two replays identical.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from simtune.optimizers.base import Optimizer
from simtune.storage.schema import DEFAULT_TIMEOUT
from simtune.storage.snapshot import decode, encode
from simtune.storage.study import Study

#: Most in-memory steps `verify` compares (each is a full optimizer update on both sides).
MAX_STEPS = 1000


@dataclass
class Verification:
    """What `verify` found (see the module docstring)."""

    name: str
    events: int
    note: str
    used_snapshot: bool
    snapshot_seconds: float
    replay_seconds: float
    identical: bool
    steps: int
    differences: list[str] = field(default_factory=list)
    #: Whether a restored snapshot was compared with the replay (False: both sides replayed,
    #: so `identical` is False without a difference; `note` says why).
    compared: bool = True

    def to_dict(self) -> dict[str, Any]:
        """The fields as a plain dictionary (for JSON)."""
        return dict(self.__dict__)


def verify(
    path: str | Path, name: str, *, steps: int = 3, timeout: float = DEFAULT_TIMEOUT
) -> Verification:
    """Compare the snapshot path with a full replay of study `name` (see the module docstring).

    Nothing is written to the store.
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or not 0 <= steps <= MAX_STEPS:
        raise ValueError(f"steps must be an integer from 0 to {MAX_STEPS}, got {steps!r}")
    from simtune.optimizers import METHODS  # import the optimizers (torch) before timing

    assert METHODS
    start = time.perf_counter()
    fast = Study.load(path, name, timeout=timeout)
    middle = time.perf_counter()
    try:
        slow = Study.load(path, name, timeout=timeout, snapshots=False)
        end = time.perf_counter()
        try:
            events = fast._seen_seq
            note = fast.snapshot_note
            used = note.startswith("restored")
            compared = used or events == 0  # no events: both start fresh, nothing to restore
            differences = _compare(fast.optimizer, slow.optimizer, steps)
        finally:
            slow.close()
    finally:
        fast.close()
    return Verification(
        name,
        events,
        note,
        used,
        middle - start,
        end - middle,
        compared and not differences,
        steps,
        differences,
        compared,
    )


def _compare(fast: Optimizer, slow: Optimizer, steps: int) -> list[str]:
    differences = _state_differences(fast, slow, "after the stored events")
    for step in range(steps + 1):
        if differences:
            break
        try:
            a, b = fast.ask(), slow.ask()
        except Exception as error:  # a budget-free optimizer always asks; report, never crash
            return [f"ask failed at in-memory step {step}: {type(error).__name__}: {error}"]
        if not a == b:
            return [f"next query differs at in-memory step {step}: {a} vs {b}"]
        if step == steps:
            break
        value = -float(np.sum(np.square(a.theta)))  # made-up, never stored
        fast.tell(a.id, value)
        slow.tell(b.id, value)
        differences = _state_differences(fast, slow, f"after in-memory step {step + 1}")
    return differences


def _state_differences(fast: Optimizer, slow: Optimizer, when: str) -> list[str]:
    a, b = fast.snapshot(), slow.snapshot()
    if a is None or b is None:
        return [] if a is None and b is None else [f"only one side has a state {when}"]
    encoded_a, encoded_b = encode(a), encode(b)
    if encoded_a == encoded_b:
        return []
    left, right = decode(*encoded_a), decode(*encoded_b)
    keys = [*_differing(left, right, "")]
    return [f"state differs {when} at {', '.join(keys[:5]) or 'its encoding'}"]


def _differing(a: Any, b: Any, where: str) -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        found: list[str] = []
        for key in dict.fromkeys([*a, *b]):
            found += _differing(a.get(key), b.get(key), f"{where}/{key}")
        return found
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        found = []
        for index, (x, y) in enumerate(zip(a, b, strict=True)):
            found += _differing(x, y, f"{where}[{index}]")
        return found
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        same = a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()
        return [] if same else [where]
    return [] if a == b and type(a) is type(b) else [where]
