"""A named, persistent study: an optimizer whose every ask and tell is a committed event.

    study = Study.create("robot.sqlite3", "pole-v1", simtune.HCIGIBO(x0, ...), budget=40)
    query = study.ask()                  # written before it is returned
    study.tell(query.id, run_on_robot(query.theta))
    ...
    study = Study.load("robot.sqlite3", "pole-v1")   # any time later, in any process
    study.ask()                          # the query asked before a crash, unchanged
    result = study.optimize(run_on_robot, sim=simulate)   # or let the study run the loop

Every mutating operation is one `BEGIN IMMEDIATE` transaction that first catches up on the
events other processes appended, then validates (`Optimizer.check_tell`/`check_fail`), then
writes and commits; only then is the event applied to the in-memory optimizer, through the same
function replay uses (:func:`simtune.storage.replay.apply_event`). A tell is the exception in
order, not in outcome: it catches up and validates first, then applies the value to the
optimizer *before* taking the lock (an update can take tens of seconds, and every other study
in the file would wait), so that a value the optimizer rejects is never written; the short
transaction then checks that nobody wrote to the study meanwhile (otherwise it starts again from
the file) and writes the event with its snapshot. A rejected or failed write therefore leaves
both the file and the object unchanged, and a loaded study is in exactly the state of the object
that wrote it.

While :meth:`Study.optimize` runs the study (holding its lease), each value a source returns is
first stored as the *measurement* of its query (one short transaction, before the optimizer
update), and the tell's transaction deletes it: a runner killed during the update loses no
rollout, since the next run tells the stored measurement instead of evaluating the query again.
The run also acts on an operator's stop request (:mod:`simtune.storage.control`).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Mapping
from contextlib import nullcontext
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from simtune import loop
from simtune.errors import ReplayError, UnknownQueryError
from simtune.loop import Evaluation, Result, RetryPolicy, RunOptions
from simtune.optimizers.base import Optimizer, Query
from simtune.sources import SourceLike
from simtune.storage import faults
from simtune.storage.checks import (
    check_budget,
    check_fresh,
    check_magnitudes,
    check_matches,
    check_name,
    check_seed,
    check_start,
    checked_source,
    describe,
    normalized,
)
from simtune.storage.edit import undo_last_tell
from simtune.storage.errors import (
    BudgetExhaustedError,
    CorruptStoreError,
    RejectedTellError,
    StorageError,
    StoreNotFoundError,
    StudyBusyError,
    StudyExistsError,
    StudyNotFoundError,
    StudyStoppedError,
)
from simtune.storage.lease import Lease, StopRequested, read_lease
from simtune.storage.records import (
    Event,
    Measurement,
    StudyHeader,
    Trial,
    count_retracted,
    delete_measurements,
    insert_event,
    insert_measurement,
    insert_study,
    last_seq,
    now,
    read_events,
    read_header,
    read_headers,
    read_measurement,
    update_budget,
)
from simtune.storage.replay import apply_event, installed_versions, rebuild_optimizer
from simtune.storage.schema import DEFAULT_TIMEOUT, Connection, open_store
from simtune.storage.snapshot import insert_snapshot, load_snapshot, snapshot_row
from simtune.storage.views import StudyView

logger = logging.getLogger(__name__)

STORAGE_VARIABLE = "SIMTUNE_STORAGE"
DEFAULT_STORAGE = "simtune.sqlite3"


def default_storage() -> Path:
    """`$SIMTUNE_STORAGE`, or `simtune.sqlite3` in the current directory."""
    return Path(os.environ.get(STORAGE_VARIABLE) or DEFAULT_STORAGE)


class Study(StudyView):
    """A named study in a simtune store (see the module docstring).

    Build one with :meth:`create` (`load_if_exists=True` to resume an existing one),
    :meth:`load` or :meth:`resume`; drive it with :meth:`ask`, :meth:`tell` and :meth:`fail`
    (the :class:`simtune.loop.AskTell` protocol an optimizer implements too), or let
    :meth:`optimize` run the loop; never drive it through the optimizer. The read-only views
    (`trials`, `best`, `counts`, `pending`, ...) come from :class:`StudyView`.
    """

    def __init__(self, connection: Connection, header: StudyHeader, optimizer: Optimizer):
        super().__init__(header)
        self._connection = connection
        self._optimizer = optimizer
        self._broken: BaseException | None = None
        self._closed = False
        self._seen_seq = 0  # the last event read, retracted ones included
        self._n_retracted = 0
        self._use_snapshots = True
        self._versions = installed_versions()
        #: The lease while this object runs the study (:meth:`optimize`), else None.
        self._running: Lease | None = None
        #: How the optimizer was rebuilt on opening: from the snapshot, or by replay and why.
        self.snapshot_note = ""

    # ------------------------------------------------------------------ opening
    @classmethod
    def create(
        cls,
        path: str | Path,
        name: str,
        optimizer: Optimizer,
        *,
        budget: int | None = None,
        attrs: Mapping[str, Any] | None = None,
        timeout: float = DEFAULT_TIMEOUT,
        load_if_exists: bool = False,
    ) -> Study:
        """A new study driving `optimizer` (fresh: never asked or told); creates the file.

        Args:
            path: the store (created if it does not exist; several studies may share it).
            name: study name, unique in the file (letters, digits and `_ . : / + @ = -`).
            optimizer: a fresh optimizer of a registered method (`simtune.METHODS`).
            budget: real evaluations the study may use (None: unlimited).
            attrs: JSON-serializable metadata stored with the header (e.g. a trial index).
            timeout: seconds to wait for another process's lock.
            load_if_exists: :meth:`resume` the study instead if it already exists (`optimizer`
                must then be configured as stored; `budget` and `attrs` are not applied).

        Raises:
            StudyExistsError: `name` is already a study in the file (and not `load_if_exists`).
        """
        if load_if_exists:
            try:
                return cls.resume(path, name, optimizer, timeout=timeout)
            except (StoreNotFoundError, StudyNotFoundError):
                pass
            try:
                return cls.create(
                    path, name, optimizer, budget=budget, attrs=attrs, timeout=timeout
                )
            except StudyExistsError:  # another process created it meanwhile
                return cls.resume(path, name, optimizer, timeout=timeout)
        check_name(name)
        budget = check_budget(budget)
        check_seed(optimizer.seed)
        check_start(optimizer)
        method, config = describe(optimizer)
        check_fresh(optimizer)
        metadata = normalized(dict(attrs or {}), "attrs")
        connection = open_store(path, create=True, timeout=timeout)
        try:
            with connection.write(f"create study {name!r}"):
                existing = read_headers(connection, name)
                if existing:
                    raise StudyExistsError(
                        f"study {name!r} already exists in {connection.path} (created "
                        f"{existing[0].created_at}); use Study.load or choose another name"
                    )
                header = StudyHeader(
                    0,
                    name,
                    method,
                    type(optimizer).__name__,
                    config,
                    optimizer.seed,
                    optimizer.direction,
                    budget,
                    installed_versions(),
                    metadata,
                    now(),
                )
                header = replace(header, study_id=insert_study(connection, header))
        except BaseException:
            connection.close()
            raise
        logger.info("created study %r (%s) in %s", name, method, connection.path)
        return cls(connection, header, optimizer)

    @classmethod
    def load(
        cls,
        path: str | Path,
        name: str,
        *,
        timeout: float = DEFAULT_TIMEOUT,
        snapshots: bool = True,
    ) -> Study:
        """Open a stored study: restore its optimizer from the latest snapshot and apply the
        events after it, or (no usable snapshot, or `snapshots=False`) replay every event.

        A snapshot that does not fit (another simtune version, damage, undone events) is
        ignored with a logged warning; `snapshot_note` says which way the study was opened.

        Raises:
            StoreNotFoundError, NotAStoreError, SchemaVersionError, CorruptStoreError: the file.
            StudyNotFoundError: no study of that name in the file.
            ReplayError: the installed simtune does not reproduce the stored queries.
        """

        def start(connection: Connection, header: StudyHeader) -> Study:
            study = cls(connection, header, rebuild_optimizer(header))
            study._use_snapshots = snapshots
            if snapshots:
                study._from_snapshot()
            else:
                study.snapshot_note = "replayed (snapshots not used)"
            return study

        return cls._open(path, name, timeout, start)

    @classmethod
    def resume(
        cls, path: str | Path, name: str, optimizer: Optimizer, *, timeout: float = DEFAULT_TIMEOUT
    ) -> Study:
        """Open a stored study and replay it into `optimizer` (fresh, same configuration).

        Raises:
            ConfigMismatchError: `optimizer` differs from the stored method or configuration.
        """

        def start(connection: Connection, header: StudyHeader) -> Study:
            check_matches(header, optimizer, connection.path)
            check_fresh(optimizer)
            study = cls(connection, header, optimizer)
            study._from_snapshot(into=optimizer)
            return study

        return cls._open(path, name, timeout, start)

    @classmethod
    def _open(
        cls,
        path: str | Path,
        name: str,
        timeout: float,
        start: Callable[[Connection, StudyHeader], Study],
    ) -> Study:
        """Open study `name` of the store at `path`, build it with `start(connection, header)`
        and apply the events after its starting point; the connection is closed on any error."""
        connection = open_store(path, create=False, timeout=timeout)
        try:
            study = start(connection, read_header(connection, name))
            study.sync()
        except BaseException:
            connection.close()
            raise
        return study

    # ------------------------------------------------------------------ ask / tell
    def ask(self) -> Query:
        """The next query, recorded before it is returned.

        A query that was asked but not told (say, before a crash) is re-issued unchanged, and
        re-issuing writes nothing.

        Raises:
            BudgetExhaustedError: the budget of real evaluations is used up.
        """
        self.sync()
        reissued = self._reissued()
        if reissued is not None:
            return reissued
        with self._connection.write(f"record a new query of study {self.name!r}"):
            self.sync()
            reissued = self._reissued()
            if reissued is not None:
                return reissued
            self._check_budget_left()
            query = self._optimizer.ask()
            event = Event(
                self._next_seq,
                "ask",
                query.id,
                now(),
                query.theta,
                query.source,
                query.update,
                query.role,
                query.attempt,
            )
            insert_event(self._connection, self._header.study_id, event)
            # The optimizer already is in its state after this event (`ask` computed it).
            self._write_snapshot(event.seq, [*self._events, event])
        self._apply(event)
        logger.info("study %r: asked query %d (%s)", self.name, query.id, query.source)
        return self._asked[query.id]

    def tell(self, query: Query | int, value: float, *, theta: Any = None) -> Trial:
        """Record the value of the pending query, then let the optimizer use it.

        Args:
            query: the `Query` from `ask()` or its id.
            value: the observed objective (finite).
            theta: the parameters actually run, if they differ from the query's.

        Raises:
            AlreadyToldError, UnknownQueryError, InvalidValueError, ShapeError: bad input
                (nothing is written).
        """
        self._check_usable()
        identifier = query.id if isinstance(query, Query) else query
        while True:
            self.sync()
            pending, number, ran = self._optimizer.check_tell(identifier, value, theta=theta)
            check_magnitudes(pending.id, number, ran)
            self._check_asked(pending)
            event = Event(self._next_seq, "tell", pending.id, now(), theta=ran, value=number)
            # The optimizer takes the value before anything is written, so a value it rejects
            # never reaches the file (replay would choke on it). It does so outside the write
            # lock: an update can take tens of seconds (a GP fit on hundreds of points), and
            # every other study in the same file would wait for it.
            try:
                self._apply(event)
            except ReplayError as error:
                self._restore()
                raise RejectedTellError(
                    f"the optimizer of study {self.name!r} cannot use value {number!r} at theta "
                    f"{json.dumps(ran.tolist())} for query {pending.id} "
                    f"({_cause(error)}); nothing was written"
                ) from error
            row = self._snapshot_row(event.seq, self._events)
            faults.reached("before-tell-commit")  # the crash tests' kill point; else nothing
            try:
                with self._connection.write(
                    f"record the value of query {identifier!r} in {self.name!r}"
                ):
                    # Another process may have written to this study meanwhile (a second
                    # terminal told the same query, or undid a value): then this state is not
                    # the file's, so nothing is written and the tell starts again from the file.
                    study_id = self._header.study_id
                    self._check_writer(f"record the value of query {pending.id}")
                    raced = last_seq(self._connection, study_id) != event.seq - 1 or (
                        count_retracted(self._connection, study_id) != self._n_retracted
                    )
                    if not raced:
                        insert_event(self._connection, study_id, event)
                        delete_measurements(self._connection, study_id, pending.id)
                        if row is not None:
                            insert_snapshot(self._connection, row)
            except BaseException as error:  # not committed, but the optimizer took the value
                try:
                    self._restore()
                except BaseException:
                    self._broken = error
                raise
            if not raced:
                break
            logger.info("study %r: changed by another process during a tell; again", self.name)
            self._restore()
        logger.info("study %r: told query %d = %r", self.name, pending.id, number)
        return self.trial(pending.id)

    def fail(self, query: Query | int, reason: str = "") -> Trial:
        """Record that the pending query could not be evaluated; `ask()` then re-issues its θ.

        Raises:
            AlreadyToldError, UnknownQueryError: the id is not the pending query.
        """
        self._check_usable()
        identifier = query.id if isinstance(query, Query) else query
        with self._connection.write(f"record the failure of query {identifier!r} in {self.name!r}"):
            self.sync()
            pending = self._optimizer.check_fail(identifier)
            self._check_asked(pending)
            self._check_writer(f"record the failure of query {pending.id}")
            event = Event(self._next_seq, "fail", pending.id, now(), reason=str(reason))
            insert_event(self._connection, self._header.study_id, event)
            delete_measurements(self._connection, self._header.study_id, pending.id)
        self._apply(event)
        logger.info("study %r: query %d failed: %s", self.name, pending.id, reason)
        return self.trial(pending.id)

    def optimize(
        self,
        real: SourceLike,
        *,
        sim: SourceLike | None = None,
        sims: Mapping[str, SourceLike | tuple[SourceLike, float]] | None = None,
        budget: int | None = None,
        max_sim_evaluations: int | None = None,
        callback: Callable[[Evaluation], None] | None = None,
        progress: bool = False,
        retries: int = 0,
        on_failure: Callable[[Query, str, bool], None] | None = None,
        lease: Lease | None = None,
    ) -> Result:
        """Evaluate the study's queries until it holds `budget` real evaluations, storing each.

        The storing counterpart of :func:`simtune.loop.run_in_memory` (same sources, same loop, so
        the same queries): every ask, tell and failure is a committed event, the run holds the
        study's runner lease, and the budget counts over the whole study, so a resumed run
        stops at the same real evaluation. `result.history` holds the stored evaluations too.

        Args:
            real, sim, sims: the sources, as for `simtune.optimize`.
            budget: real evaluations of the whole study; the stored budget is set to it if it
                differs (default: the stored budget).
            max_sim_evaluations: optional cap on simulator evaluations (whole study).
            callback: called with each `Evaluation` after it is told.
            progress: show a progress bar on stderr.
            retries: failures in a row evaluated again (the same θ under a new id) before the
                run stops; every failure is stored with its reason.
            on_failure: called with (query, reason, will_retry) after each stored failure.
            lease: this study's lease, when the caller already holds it (default: hold one
                for the run).

        Raises:
            ValueError: no budget is given and the study has none.
            StudyBusyError: another live runner holds the lease.
            EvaluationError: `retries + 1` evaluations failed in a row; the evaluations told
                so far are in `error.result`, and the next run retries the failed point.
        """
        if budget is None:
            if self.budget is None:
                raise ValueError(f"study {self.name!r} has no budget; set one before running it")
            budget = self.budget
        run = RunOptions(
            budget=budget,
            max_sim_evaluations=max_sim_evaluations,
            callback=callback,
            progress=progress,
        )
        failures = RetryPolicy(record=True, retries=retries, on_failure=on_failure)
        given = loop.resolve_sources(self._optimizer, real, sim, sims)
        sources = {name: checked_source(source, name) for name, source in given.items()}
        holding = nullcontext(lease) if lease is not None else self.lease()
        with holding as held:
            self._running = held
            try:
                return self._run_leased(held, budget, sources, run, failures)
            finally:
                self._running = None

    def _run_leased(
        self,
        held: Lease,
        budget: int,
        sources: Mapping[str, Any],
        run: RunOptions,
        failures: RetryPolicy,
    ) -> Result:
        """The loop of :meth:`optimize`, while this object holds the lease `held`."""
        if self.budget != budget:
            logger.info("study %r: budget %s -> %d", self.name, self.budget, budget)
            self.set_budget(budget)
        told = [t for t in self.trials if t.state == "told"]
        # A told trial has its value and the θ run.
        history = [
            Evaluation(
                t.id,
                cast(np.ndarray, t.theta_run),
                t.source,
                cast(float, t.value),
                t.update,
                t.role,
            )
            for t in told
        ]
        result = Result(self.theta, history=history, optimizer=self._optimizer)
        driver = _Leased(self, held)
        try:
            self._tell_measured(result, run)
            loop.run_loop(driver, sources, result, run, failures)
        except StopRequested as stop:
            error = StudyStoppedError(self._record_stop(stop, driver.in_flight))
            error.result = result
            raise error from None
        return result

    def _tell_measured(self, result: Result, run: RunOptions) -> None:
        """Tell the stored measured value of the pending query, if an earlier run measured it
        and stopped before telling it (killed during the optimizer update), instead of
        running that rollout again; it joins `result` like any other evaluation."""
        pending = self.pending
        if pending is None or self._running is None:
            return
        measured = read_measurement(self._connection, self._header.study_id, pending.id)
        if measured is None:
            return
        if not np.array_equal(measured.theta, pending.theta):
            # Not this query's (it cannot be: ids are never reused while a query is pending).
            logger.warning(
                "study %r: ignoring a stored value of query %d measured at another theta",
                self.name,
                pending.id,
            )
            return
        logger.warning(
            "study %r: query %d (%s) was measured (%r, at %s) by a run that stopped before "
            "telling it; telling that value instead of running the rollout again",
            self.name,
            pending.id,
            pending.source,
            measured.value,
            measured.created_at,
        )
        self.tell(pending.id, measured.value)
        evaluation = Evaluation(
            pending.id, pending.theta, pending.source, measured.value, pending.update, pending.role
        )
        result.history.append(evaluation)
        if run.callback is not None:
            run.callback(evaluation)

    def _measure(self, query: Query | int, value: float) -> Measurement | None:
        """Store the value an evaluator returned for the pending query, before the optimizer
        update (one short transaction, fenced by the lease): a runner killed during the update
        loses no rollout, the next run tells the stored value. None if the value would be
        refused anyway (the tell then raises the specific error, storing nothing).

        Raises:
            StorageError: the value could not be stored; the message holds it, and how to tell
                it by hand.
        """
        identifier = query.id if isinstance(query, Query) else query
        try:
            pending, number, ran = self._optimizer.check_tell(identifier, value)
            check_magnitudes(pending.id, number, ran)
        except (ValueError, KeyError):
            return None
        owner = None if self._running is None else self._running.owner
        try:
            with self._connection.write(
                f"store the measured value of query {pending.id} of {self.name!r}"
            ):
                self._check_writer(f"store the measured value of query {pending.id}")
                insert_measurement(
                    self._connection, self._header.study_id, pending.id, number, ran, owner
                )
        except StudyBusyError as error:
            raise StudyBusyError(
                f"{error} (the value {number!r} of query {pending.id} was not stored)"
            ) from error
        except StorageError as error:
            raise type(error)(
                f"{error}. The value {number!r} of query {pending.id} ({pending.source}, theta "
                f"{json.dumps(ran.tolist())}) was measured but could not be stored: once the "
                f"store is writable, tell it by hand: simtune study tell {self.name} "
                f"{pending.id} --value={number!r}"
            ) from error
        return Measurement(pending.id, number, ran, owner, now())

    def _forget_measurement(self, query: Query | int) -> None:
        """Drop the stored measured value of `query` (never raises: the caller is handling
        another error, which says more)."""
        identifier = query.id if isinstance(query, Query) else query
        try:
            with self._connection.write(f"drop the measured value of query {identifier!r}"):
                self._check_writer(f"drop the measured value of query {identifier!r}")
                delete_measurements(self._connection, self._header.study_id, identifier)
        except StorageError as error:
            logger.warning("study %r: could not drop a measured value: %s", self.name, error)

    def _record_stop(self, stop: StopRequested, in_flight: Query | None) -> str:
        """Record the failure an operator's stop asked for (`in_flight`: the query whose
        rollout was ended); returns the message for :class:`StudyStoppedError`."""
        request = stop.request
        by = f"the operator's stop ({request.requested_by})"
        self.sync()
        pending = self.pending
        if in_flight is None or pending is None or pending.id != in_flight.id:
            asked = "" if request.query_id is None else f" for query {request.query_id}"
            return (
                f"study {self.name!r} stopped between rollouts on {by}{asked}: no rollout "
                f'was running, nothing was recorded ("{request.reason}"). Every result so '
                "far is stored; run again to continue"
            )
        if request.query_id is not None and request.query_id != pending.id:
            return (
                f"study {self.name!r} stopped on {by}: it named query {request.query_id}, "
                f"which had already ended; the rollout of query {pending.id} was ended and it "
                "stays pending (it is evaluated again by the next run)"
            )
        self.fail(pending.id, request.reason)
        return (
            f"study {self.name!r} stopped on {by}: the rollout of query {pending.id} "
            f"({pending.source}) was ended and recorded as failed: {request.reason}. Every "
            "result so far is stored; run again to retry the same parameters under a new id"
        )

    def set_budget(self, budget: int | None) -> None:
        """Change the number of real evaluations the study may use (None: unlimited)."""
        self._check_usable()
        budget = check_budget(budget)
        with self._connection.write(f"change the budget of {self.name!r}"):
            self._check_writer("change its budget")
            update_budget(self._connection, self._header.study_id, budget)
        self._header = replace(self._header, budget=budget)
        logger.info("study %r: budget set to %s", self.name, budget)

    def undo(self) -> Trial:
        """Take back the last told value: its event (and every later one) is kept in the file
        but marked retracted, and the optimizer is rebuilt without it, so the told query is
        pending again (tell it the right value). Returns the trial as it was told.

        Raises:
            NothingToUndoError: nothing was told yet.
            StudyBusyError: a live runner holds the study's lease.
        """
        self._check_usable()
        with self._connection.write(f"undo the last tell of study {self.name!r}"):
            self.sync()
            undone = undo_last_tell(self._connection, self._header)
        self._restore()
        with self._connection.write(f"snapshot study {self.name!r} after the undo"):
            self.sync()
            self._write_snapshot(self._seen_seq, self._events)
        logger.info("study %r: retracted the value of query %d", self.name, undone.trial.id)
        return undone.trial

    def _check_writer(self, action: str) -> None:
        """One writer per study (call inside the write transaction): while this object runs
        the study (:meth:`optimize`), the lease must still be its own (a fencing token: a
        runner that was paused and taken over never commits over the new one); otherwise no
        other live runner may hold it (a tell from a second terminal would race the rollout).

        Raises:
            StudyBusyError: nothing is written then.
        """
        holder = read_lease(self._connection, self._header.study_id)
        running = self._running
        if running is not None:
            if holder is None or holder.owner != running.owner:
                taken = "released" if holder is None else f"taken over by {holder.describe()}"
                raise StudyBusyError(
                    f"cannot {action}: the runner lease of study {self.name!r} was {taken} "
                    "while this runner held it; stopping. Nothing was written"
                )
            return
        if holder is not None and holder.stale_reason() is None:
            raise StudyBusyError(
                f"cannot {action}: study {self.name!r} in {self._connection.path} is being run "
                f"by {holder.describe()}; let it record the result, or end its rollout with "
                f"`simtune study stop {self.name}` (or `study tell {self.name} ID --failed "
                "REASON`). Nothing was written"
            )

    def lease(self) -> Lease:
        """The runner lease of this study (use as `with study.lease(): ...` while running it).

        Raises:
            StudyBusyError: on entering, if another live runner holds it.
        """
        self._check_usable()
        return Lease(self._connection, self._header.study_id, self.name)

    def sync(self) -> int:
        """Apply the events other processes appended since the last sync; returns how many.

        If another process retracted events (`undo`), the optimizer is rebuilt from the file.
        """
        self._check_usable()
        self._header = read_header(self._connection, self.name)
        study_id = self._header.study_id
        # (Nothing applied yet: nothing to take back.)
        if self._seen_seq and count_retracted(self._connection, study_id) != self._n_retracted:
            self._rebuild()
        events = read_events(self._connection, study_id, after=self._seen_seq, retracted=True)
        for event in events:
            self._apply(event)
        return len(events)

    def close(self) -> None:
        """Close the file (every event is already committed)."""
        if not self._closed:
            self._connection.close()
            self._closed = True

    def __enter__(self) -> Study:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ------------------------------------------------------------------ state
    @property
    def path(self) -> Path:
        """The store file."""
        return self._connection.path

    @property
    def optimizer(self) -> Optimizer:
        """The optimizer in its current state (read it; drive it only through the study)."""
        return self._optimizer

    @property
    def theta(self) -> np.ndarray:
        """Current best guess θ*."""
        return self._optimizer.theta

    @property
    def n_updates(self) -> int:
        """Updates completed (the update index of the next query), in :attr:`update_unit`."""
        self._check_usable()
        return self._optimizer.ask().update

    @property
    def measured(self) -> Measurement | None:
        """The value an evaluator returned for the pending query and a runner stored, but did
        not tell before it stopped (the next run tells it); None if there is none."""
        self._check_usable()
        pending = self.pending
        if pending is None:
            return None
        return read_measurement(self._connection, self._header.study_id, pending.id)

    @property
    def update_unit(self) -> str:
        """What an update of this study's method is: "policy update" or "iteration"."""
        self._check_usable()
        return type(self._optimizer).update_unit

    # ------------------------------------------------------------------ internals
    @property
    def _next_seq(self) -> int:
        return self._seen_seq + 1

    def _apply(self, event: Event) -> None:
        if event.seq != self._next_seq:
            raise CorruptStoreError(
                f"study {self.name!r} in {self.path}: event {event.seq} follows event "
                f"{self._seen_seq} (events are missing)"
            )
        if event.retracted_at is not None:  # taken back: kept in the file, not replayed
            self._seen_seq = event.seq
            self._n_retracted += 1
            return
        try:
            apply_event(self._optimizer, event, self._header)
        except BaseException as error:
            self._broken = error
            raise
        self._seen_seq = event.seq
        self._record(event)

    def _rebuild(self) -> None:
        """A fresh optimizer and empty views (restored from the snapshot if there is a usable
        one); the caller applies the rest of the file."""
        self._optimizer = rebuild_optimizer(self._header)
        self._broken = None
        self._seen_seq = 0
        self._n_retracted = 0
        StudyView.__init__(self, self._header)
        if self._use_snapshots:
            self._from_snapshot()

    def _from_snapshot(self, into: Optimizer | None = None) -> None:
        """Restore the optimizer from the stored snapshot and mark the events up to it as
        applied; without a usable snapshot, leave everything fresh (sync then replays)."""
        events = read_events(self._connection, self._header.study_id, retracted=True)
        if not events:
            self.snapshot_note = "nothing to replay (no events)"
            return
        loaded = load_snapshot(
            self._connection,
            self._header,
            events,
            rebuild_optimizer(self._header),
            self._versions,
        )
        if loaded.optimizer is None:
            self.snapshot_note = f"replayed {len(events)} events: {loaded.note}"
            quiet = loaded.note.startswith(("the study has no", "the store's schema"))
            (logger.info if quiet else logger.warning)(
                "study %r: %s; replaying its %d events instead",
                self.name,
                loaded.note,
                len(events),
            )
            return
        optimizer = loaded.optimizer
        if into is not None:  # the caller's own object (Study.resume) gets the same state
            into.restore(loaded.optimizer.snapshot() or {})
            optimizer = into
        self._optimizer = optimizer
        for event in events[: loaded.seq]:
            self._seen_seq = event.seq
            if event.retracted_at is not None:
                self._n_retracted += 1
            else:
                self._record(event)
        self.snapshot_note = f"{loaded.note}, then {len(events) - loaded.seq} later events applied"
        logger.info("study %r: %s", self.name, self.snapshot_note)

    def _write_snapshot(self, seq: int, events: list[Event]) -> None:
        """Store the optimizer state after event `seq` in the current write transaction."""
        row = self._snapshot_row(seq, events)
        if row is not None:
            insert_snapshot(self._connection, row)

    def _snapshot_row(self, seq: int, events: list[Event]) -> tuple[object, ...] | None:
        """The encoded snapshot of the optimizer state after event `seq` (None: none to store).

        A state that cannot be encoded is a bug, not a reason to lose the event: it is
        logged and the study simply has no newer snapshot (it is replayed next time).
        """
        try:
            return snapshot_row(
                self._header.study_id,
                seq,
                self._n_retracted,
                self._optimizer,
                self._versions,
                events,
            )
        except (TypeError, ValueError, NotImplementedError) as error:
            logger.warning("study %r: no snapshot after event %d (%s)", self.name, seq, error)
            return None

    def _restore(self) -> None:
        """Rebuild the optimizer from the file after it failed on an event that was not kept."""
        self._rebuild()
        self.sync()

    def _reissued(self) -> Query | None:
        return self._asked.get(self._optimizer.ask().id)

    def _check_asked(self, pending: Query) -> None:
        if pending.id not in self._asked:
            raise UnknownQueryError(
                f"query {pending.id} was never asked in study {self.name!r} (call ask() first)"
            )

    def _check_budget_left(self) -> None:
        if self.budget_left == 0:
            raise BudgetExhaustedError(
                f"study {self.name!r} has used its budget of {self.budget} real evaluations "
                f"({self.n_real} told); nothing is left to ask (raise it with set_budget)"
            )

    def _check_usable(self) -> None:
        if self._closed:
            raise StorageError(f"study {self.name!r} is closed")
        if self._broken is not None:
            raise StorageError(
                f"study {self.name!r} is out of step with {self.path} after an earlier error "
                f"({self._broken}); load it again"
            )


class _Leased:
    """A study as :meth:`Study.optimize` drives it: each ask first checks the runner lease and
    the operator's stop request, and each value is stored as a measurement before the tell."""

    def __init__(self, study: Study, lease: Lease) -> None:
        self._study, self._lease = study, lease
        #: The query being evaluated (asked, no outcome yet), else None.
        self.in_flight: Query | None = None

    @property
    def theta(self) -> np.ndarray:
        return self._study.theta

    def ask(self) -> Query:
        self._lease.check()
        self._lease.check_stop(now=True)
        self.in_flight = self._study.ask()
        return self.in_flight

    def tell(self, query: Query | int, value: float, *, theta: Any = None) -> Trial:
        # An operator who declared this rollout failed (`tell ID --failed`) while it ran wins
        # over the value it returned (a callable source cannot be interrupted; an evaluator
        # may have exited just before the request was seen). A plain `study stop` keeps a
        # finished rollout's value: the run stops before the next query instead.
        request = self._lease.stop_request(now=True)
        identifier = query.id if isinstance(query, Query) else query
        if request is not None and request.query_id == identifier:
            raise StopRequested(request)
        faults.reached("before-measurement")
        measured = self._study._measure(query, value) if theta is None else None
        try:
            trial = self._study.tell(query, value, theta=theta)
        except RejectedTellError:
            # The optimizer cannot use the value (the message has it): telling it again in the
            # next run would fail the same way, so the measurement goes.
            self._study._forget_measurement(query)
            raise
        except StudyBusyError:
            raise
        except StorageError as error:
            if measured is None:
                raise
            raise type(error)(
                f"{error}. The value {measured.value!r} of query {measured.query_id} is stored "
                "as its measurement: the next run tells it instead of running it again"
            ) from error
        self.in_flight = None
        return trial

    def fail(self, query: Query | int, reason: str = "") -> Trial:
        trial = self._study.fail(query, reason)
        self.in_flight = None
        return trial


def _cause(error: BaseException) -> str:
    """The innermost message of an optimizer failure, shortened for a one-line error."""
    while error.__cause__ is not None:
        error = error.__cause__
    text = f"{type(error).__name__}: {error}"
    return text if len(text) <= 200 else text[:197] + "..."
