"""Snapshots: an optimizer restored from `snapshot()` asks exactly what the original asks.

For every registered method (and both conventions of the GIBO family), one uninterrupted run
is the oracle: its state is captured after every event (ask, tell, fail), pushed through the
store's encoding (JSON + array bytes), restored into a fresh optimizer at *every* stop point,
and the restored optimizer is driven with the same values to the end. Its queries must be
bit-identical to the oracle's, and so must its final state. Damaged or foreign states are
refused with StateError, never half-used.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from test_contract import SETTINGS, X0, objective, simulator

from simtune.optimizers import METHODS, Optimizer
from simtune.optimizers.base import StateError
from simtune.storage.snapshot import decode, encode

# (label, method, extra settings, number of told values): every method, both conventions.
VARIANTS: list[tuple[str, str, dict[str, Any], int]] = [
    ("gibo", "gibo", {}, 12),
    ("gibo-map", "gibo", {"hyperparameters": "map", "window": 4}, 12),
    ("hci-gibo", "hci-gibo", {}, 12),
    ("hci-gibo-reference", "hci-gibo", {"convention": "reference"}, 12),
    ("s-hci-gibo", "s-hci-gibo", {}, 14),
    ("s-hci-gibo-reference", "s-hci-gibo", {"convention": "reference"}, 14),
    ("ars", "ars", {}, 12),
    ("ei-bo", "ei-bo", {}, 7),
    ("crbo", "crbo", {}, 8),
    ("turbo", "turbo", {"n_init": 3, "length_min": 0.3, "failure_tolerance": 1}, 12),
    ("turbo-ei", "turbo", {"acquisition": "ei", "n_init": 3}, 7),
    ("les", "les", {}, 5),
    ("mpd", "mpd", {}, 12),
    ("minucb", "minucb", {}, 12),
    ("la-minucb", "la-minucb", {}, 10),
    ("minucb-first-mean", "minucb", {"mean": "first"}, 12),
]


def test_every_registered_method_has_a_variant() -> None:
    assert {method for _, method, _, _ in VARIANTS} == set(METHODS)


def build(method: str, extra: dict[str, Any]) -> Optimizer:
    return METHODS[method](X0, **{**SETTINGS[method], "seed": 5, **extra})


def value(query: Any) -> float:
    return objective(query.theta) if query.source == "real" else simulator(query.theta)


def encoded(optimizer: Optimizer) -> tuple[str, bytes]:
    state = optimizer.snapshot()
    assert state is not None
    return encode(state)


def script(optimizer: Optimizer, tells: int) -> list[tuple[str, Any]]:
    """The oracle run as a list of (event, payload): every 4th query fails once, and every
    5th is told as run at a slightly different θ (a robot that clipped it)."""
    events: list[tuple[str, Any]] = []
    told = 0
    while told < tells:
        query = optimizer.ask()
        events.append(("ask", query))
        if query.id % 4 == 3 and query.attempt == 0:
            optimizer.fail(query.id, "robot fell over")
            events.append(("fail", query.id))
            continue
        theta = query.theta + 0.003 if query.id % 5 == 4 else None
        observed = value(query)
        optimizer.tell(query.id, observed, theta=theta)
        events.append(("tell", (query.id, observed, theta)))
        told += 1
    return events


def replay(optimizer: Optimizer, events: list[tuple[str, Any]]) -> None:
    for kind, payload in events:
        if kind == "ask":
            query = optimizer.ask()
            assert query == payload, f"restored optimizer asks {query}, the oracle {payload}"
        elif kind == "fail":
            optimizer.fail(payload, "robot fell over")
        else:
            identifier, observed, theta = payload
            optimizer.tell(identifier, observed, theta=theta)


@pytest.mark.parametrize(
    ("label", "method", "extra", "tells"), VARIANTS, ids=[v[0] for v in VARIANTS]
)
def test_restoring_at_every_stop_point_continues_bit_identically(label, method, extra, tells):
    oracle = build(method, extra)
    assert oracle.snapshot() is None  # nothing to capture before the first ask
    # Capture the state after every event of the oracle run.
    events: list[tuple[str, Any]] = []
    states: list[tuple[str, bytes]] = []
    for kind, payload in script(build(method, extra), tells):
        replay(oracle, [(kind, payload)])
        events.append((kind, payload))
        states.append(encoded(oracle))
    final = states[-1]
    queries = [payload for kind, payload in events if kind == "ask"]
    assert len({q.id for q in queries}) == len(queries)
    assert any(kind == "fail" for kind, _ in events)
    for stop in range(len(events)):
        restored = build(method, extra)
        restored.restore(decode(*states[stop]))
        assert encoded(restored) == states[stop], f"{label}: round trip at event {stop}"
        replay(restored, events[stop + 1 :])
        assert encoded(restored) == final, f"{label}: final state after resuming at {stop}"
        np.testing.assert_array_equal(restored.theta, oracle.theta)
        assert [q for q, _ in restored.history] == [q for q, _ in oracle.history]
        np.testing.assert_array_equal(restored.incumbent_history, oracle.incumbent_history)
    # One more query past the oracle's end: the next decision itself, not only the stored ones.
    restored = build(method, extra)
    restored.restore(decode(*states[len(states) // 2]))
    replay(restored, events[len(states) // 2 + 1 :])
    assert restored.ask() == oracle.ask()


def _state(method: str = "hci-gibo", extra: dict[str, Any] | None = None) -> dict[str, Any]:
    optimizer = build(method, extra or {})
    for _ in range(4):
        query = optimizer.ask()
        optimizer.tell(query.id, value(query))
    state = optimizer.snapshot()
    assert state is not None
    return state


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda s: s.update(format=999), "state format"),
        (lambda s: s.update(method="gibo", **{"class": "GIBO"}), "not of HCIGIBO"),
        (lambda s: s["own"].update(theta=np.zeros(3)), "theta has shape"),
        (lambda s: s["own"].update(phase="somewhere"), "routine phase"),
        (lambda s: s["own"]["model"].update(factor=np.zeros((1, 1))), "inconsistent shapes"),
        (lambda s: s["history"].update(value=np.zeros(2)), "history values"),
        (lambda s: s["own"].pop("updates"), "malformed optimizer state"),
        (lambda s: s["rng"].update(state="not a number"), "malformed optimizer state"),
        (lambda s: s["pending"].update(id=10**6), "pending query"),
        (
            lambda s: s["own"]["model"].update(
                train_source=np.full_like(s["own"]["model"]["train_source"], 7)
            ),
            "out of range",
        ),
    ],
)
def test_damaged_states_are_refused(damage, message):
    state = _state()
    damage(state)
    optimizer = build("hci-gibo", {})
    with pytest.raises(StateError, match=message):
        optimizer.restore(state)
    with pytest.raises(RuntimeError, match="unusable"):
        optimizer.ask()


def test_a_state_restores_only_into_a_fresh_optimizer():
    state = _state()
    used = build("hci-gibo", {})
    query = used.ask()
    used.tell(query.id, value(query))
    with pytest.raises(StateError, match="fresh optimizer"):
        used.restore(state)
    # Asked once but never told (how a study checks that an optimizer is fresh) is fine.
    asked = build("hci-gibo", {})
    asked.ask()
    asked.restore(state)
    reference = build("hci-gibo", {})
    reference.restore(state)
    assert asked.ask() == reference.ask()


def test_the_encoding_refuses_what_it_cannot_store_plainly():
    with pytest.raises(TypeError, match="float64, int64 or bool"):
        encode({"a": np.zeros(2, dtype=np.float32)})
    with pytest.raises(TypeError, match="cannot store"):
        encode({"a": object()})
    with pytest.raises(TypeError, match="keys"):
        encode({"$array": 1})
    document, arrays = encode({"a": np.arange(3.0)})
    with pytest.raises(ValueError, match="out of range"):
        decode(document, arrays[:-1])
    with pytest.raises(ValueError, match="bad array reference"):
        decode('{"a": {"$array": [0, "|O", [1]]}}', b"12345678")
