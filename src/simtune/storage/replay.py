"""Exact resume: rebuild an optimizer's state by replaying a study's stored events.

The optimizer is rebuilt from the stored configuration and seed, then each event is applied in
order: at an ask event the optimizer's `ask()` must return the stored query (same id, source,
update, role and attempt; θ within :data:`THETA_TOLERANCE`), a tell event is told with the
stored value *and the stored θ*, and a fail event is failed with the stored reason. Telling the
stored θ (not the recomputed one) keeps the model's data bit-identical to the uninterrupted run
even if a recomputation differs in the last bits, and the live path applies its own events
through the same function, so the live and the replayed object cannot drift apart.
"""

from __future__ import annotations

import importlib.metadata
import json
import logging
import platform
from typing import cast

import numpy as np

from simtune.errors import ReplayError, SimtuneError
from simtune.optimizers.base import Optimizer, Query
from simtune.storage.errors import CorruptStoreError
from simtune.storage.records import EVENT_KINDS, Event, StudyHeader
from simtune.storage.versions import readable_config

logger = logging.getLogger(__name__)

THETA_TOLERANCE = 1e-9
_VERSIONED_PACKAGES = ("torch", "botorch", "numpy", "scipy")


def installed_versions() -> dict[str, str]:
    """Versions that determine an optimizer's numerics, as recorded in a study header."""
    from simtune import __version__

    versions = {"simtune": __version__, "python": platform.python_version()}
    for package in _VERSIONED_PACKAGES:
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = "not installed"
    return versions


def rebuild_optimizer(header: StudyHeader) -> Optimizer:
    """A fresh optimizer from the stored method, configuration and seed.

    Raises:
        ReplayError: the study was written by a simtune this one does not continue
            (:mod:`simtune.storage.versions`), or its method or configuration is not one this
            simtune builds.
    """
    from simtune.optimizers import METHOD_NAMES, make_optimizer  # torch: only when called

    config = readable_config(header)
    if header.method not in METHOD_NAMES:
        raise ReplayError(
            f"study {header.name!r} uses method {header.method!r}, which this simtune does not "
            f"provide ({list(METHOD_NAMES)}). {versions_note(header)}"
        )
    try:
        return make_optimizer(header.method, **config)
    except (TypeError, ValueError) as error:
        raise ReplayError(
            f"cannot rebuild the optimizer of study {header.name!r} from its stored "
            f"configuration: {error}. {versions_note(header)}"
        ) from error


def apply_event(optimizer: Optimizer, event: Event, header: StudyHeader) -> None:
    """Apply one stored event to `optimizer`.

    Raises:
        ReplayError: the optimizer does not reproduce the stored query, or refuses the event.
        CorruptStoreError: the event is of an unknown kind.
    """
    if event.kind not in EVENT_KINDS:
        raise CorruptStoreError(
            f"study {header.name!r}: event {event.seq} has unknown kind {event.kind!r}"
        )
    if event.kind == "ask":
        _check_same(optimizer.ask(), event.query(), header)
        return
    try:
        if event.kind == "tell":
            # A tell event has a value (and `tell` refuses a missing one like any bad value).
            optimizer.tell(event.query_id, cast(float, event.value), theta=event.theta)
        else:
            optimizer.fail(event.query_id, event.reason or "")
    except (SimtuneError, ValueError, RuntimeError) as error:
        # RuntimeError: the optimizer's routine itself failed on this event. The events are
        # intact and readable without replay (`simtune study export`).
        reason = str(error)
        if len(reason) > 300:
            reason = reason[:297] + "..."
        raise ReplayError(
            f"replay of study {header.name!r} failed at event {event.seq} ({event.kind} of "
            f"query {event.query_id}): {reason}. {versions_note(header, diverged=False)} The "
            "stored events can "
            "still be read with `simtune study export`; `simtune study undo` takes back the "
            "last told value."
        ) from error


def _check_same(expected: Query, stored: Query, header: StudyHeader) -> None:
    difference = (
        float(np.max(np.abs(expected.theta - stored.theta)))
        if expected.theta.shape == stored.theta.shape
        else float("inf")
    )
    if _labels(expected) == _labels(stored) and difference <= THETA_TOLERANCE:
        if difference > 0:
            logger.debug(
                "query %d recomputed within %.3g of the stored theta", stored.id, difference
            )
        return
    raise ReplayError(
        f"replay of study {header.name!r} diverged at query {stored.id}: stored "
        f"{_describe(stored)}, but the optimizer rebuilt from the stored configuration asks "
        f"for {_describe(expected)} (largest theta difference {difference:.3g}, tolerance "
        f"{THETA_TOLERANCE:g}). {versions_note(header)}"
    )


def _labels(query: Query) -> tuple[int, str, int, str, int]:
    return (query.id, query.source, query.update, query.role, query.attempt)


def _describe(query: Query) -> str:
    theta = json.dumps(query.theta.tolist())
    if len(theta) > 120:
        theta = theta[:117] + "..."
    return (
        f"query {query.id} ({query.source}, update {query.update}, {query.role}, attempt "
        f"{query.attempt}) at theta {theta}"
    )


def versions_note(header: StudyHeader, *, diverged: bool = True) -> str:
    """Recorded vs installed versions, for the message of an error about replaying `header`.

    Only the differing versions are listed, so the message stays one readable line.
    """
    installed = installed_versions()
    recorded = header.versions
    keys = list(dict.fromkeys([*recorded, *installed]))
    differing = [key for key in keys if recorded.get(key) != installed.get(key)]
    if not differing and not diverged:
        return (
            "The recorded and installed versions are the same: the optimizer itself failed on "
            "this stored event."
        )
    if not differing:
        return (
            "The recorded and installed versions are the same, so either the stored events "
            "were edited by hand or the optimizer computes differently on this machine."
        )
    changes = ", ".join(
        f"{key} {recorded.get(key, '?')} -> {installed.get(key, '?')}" for key in differing
    )
    return f"Versions differ from the recording ({changes}); replay with the recorded versions."
