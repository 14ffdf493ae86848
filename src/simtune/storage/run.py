"""Running a stored study: `simtune.optimize(..., storage=, study=)` and `simtune study run`.

Both are thin layers over :meth:`simtune.storage.Study.optimize`, the storing loop (which is
:func:`simtune.loop.run_loop` driving the study through the ask/tell/fail protocol), so a stored
run makes exactly the calls an in-memory run makes, and both count the budget over the whole
study: a resumed run continues where the stored events end and stops at the same real
evaluation.
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path

from simtune import loop
from simtune.errors import EvaluationError
from simtune.loop import Evaluation, Result, check_source_names
from simtune.optimizers.base import Optimizer, Query
from simtune.sources import QUERY_FILE_PREFIX, CommandSource, SourceLike, read_spool
from simtune.storage.checks import check_range
from simtune.storage.errors import StudyStoppedError
from simtune.storage.lease import pid_alive
from simtune.storage.records import StudyHeader
from simtune.storage.spool import remove_spools, spool_path
from simtune.storage.study import Study, default_storage

logger = logging.getLogger(__name__)


def optimize(
    optimizer: Optimizer,
    real: SourceLike,
    *,
    sim: SourceLike | None = None,
    sims: Mapping[str, SourceLike | tuple[SourceLike, float]] | None = None,
    budget: int,
    max_sim_evaluations: int | None = None,
    storage: str | Path | None = None,
    study: str | None = None,
    callback: Callable[[Evaluation], None] | None = None,
    progress: bool = False,
) -> Result:
    """Run `optimizer` until `budget` real evaluations have been told (`simtune.optimize`).

    Without `storage` and `study` this is the in-memory :func:`simtune.loop.run_in_memory`. With
    them, every ask and tell is persisted in study `study` of `storage`: the study is created
    if absent (with `budget`) and resumed if present (the stored events are replayed into
    `optimizer`, which must be fresh and configured exactly as stored), then
    :meth:`Study.optimize` runs until the study holds `budget` real evaluations (the stored
    budget is set to `budget` if it differs). `result.history` holds the stored evaluations
    too.

    Args:
        optimizer: any simtune optimizer (ask/tell).
        real: the robot (or its stand-in): a callable `theta -> value`, or a
            :class:`~simtune.sources.Source` (`evaluate(query) -> value`).
        sim: a single simulator, for optimizers with one simulator named "sim".
        sims: several simulators, {name: source} or {name: (source, cost)}.
        budget: number of real evaluations (simulator evaluations are not counted).
        max_sim_evaluations: optional cap on simulator evaluations; when the optimizer asks for
            a simulator beyond it, the run stops early with `result.stop_reason` set.
        storage: SQLite file to persist every ask and tell in (see :mod:`simtune.storage`).
        study: study name inside `storage` (created, or resumed if it exists).
        callback: called with each `Evaluation` after it is told.
        progress: show a progress bar on stderr.

    Raises:
        ValueError: `storage` without `study`.
        ConfigMismatchError: the stored study was created with another configuration.
        EvaluationError: a source raised or returned an unusable value; the evaluations told
            so far are in `error.result` (a stored run also stores the failure, and the next
            run retries it).
    """
    # Refuse bad arguments before a study is created for them.
    run = loop.RunOptions(
        budget=budget,
        max_sim_evaluations=max_sim_evaluations,
        callback=callback,
        progress=progress,
    )
    sources = loop.resolve_sources(optimizer, real, sim, sims)
    if storage is None and study is None:
        return loop.run_in_memory(optimizer, sources, run)
    if study is None:
        raise ValueError("optimize(storage=...) needs study=NAME, the study's name in the file")
    path = default_storage() if storage is None else storage
    with Study.create(path, study, optimizer, budget=budget, load_if_exists=True) as stored:
        return stored.optimize(
            real,
            sim=sim,
            sims=sims,
            budget=budget,
            max_sim_evaluations=max_sim_evaluations,
            callback=callback,
            progress=progress,
        )


def run_study(
    study: Study,
    commands: Mapping[str, CommandSource],
    *,
    retries: int = 0,
    max_sim_evaluations: int | None = None,
    on_evaluation: Callable[[Evaluation], None] | None = None,
    on_failure: Callable[[Query, str, bool], None] | None = None,
    on_start: Callable[[Query], None] | None = None,
) -> Result:
    """Evaluate a study's queries with external commands until its budget is used.

    Each command receives the query as JSON (`theta`, `id`, `source`, `update`, `role`,
    `attempt`, `study`) on stdin and in `$SIMTUNE_QUERY_FILE`, and prints the value. A failed
    evaluation (crash, non-zero exit, timeout, unparsable or non-finite output) is stored with
    its reason and retried with the same θ under a new id, up to `retries` times in a row. The
    PID of the running evaluator is recorded in the study's lease, and an operator's stop
    request (`simtune study stop`) read from the lease ends the rollout (the evaluator group is
    killed) and the run, with the failure recorded (:class:`StudyStoppedError`). Query files
    left in the temporary directory by killed runners are removed first. The guard writes a
    finished rollout's output to a spool file (:mod:`simtune.storage.spool`) before this
    process reads it, so a run killed before it stored the value leaves it there, and the next
    run takes the value from it instead of running the rollout again.

    Args:
        study: an open study with a budget.
        commands: {source name: command} for "real" and every simulator of the optimizer
            (commands of other sources are ignored).
        retries: consecutive failures tolerated before stopping.
        max_sim_evaluations: optional cap on simulator evaluations (whole study).
        on_evaluation: called after each told evaluation.
        on_failure: called with (query, reason, will_retry) after each stored failure.
        on_start: called with the query just before its evaluator starts.

    Raises:
        EvaluationError: `retries + 1` evaluations failed in a row (every failure is stored).
        StudyStoppedError: an operator stopped the run.
    """
    if study.budget is None:
        raise ValueError(f"study {study.name!r} has no budget; set one before running it")
    loop.RetryPolicy(retries=retries)  # refuse a bad count before taking the lease
    needed = study.optimizer.sources
    used = {name: command for name, command in commands.items() if name in needed}
    check_source_names(needed, used, owner=f"study {study.name!r} ({study.method})", what="command")
    with study.lease() as lease:
        for path in remove_stale_query_files():
            logger.info("removed %s, the query file of a runner that is gone", path)
        sources = {
            name: _StudyCommand(
                replace(
                    command,
                    on_start=lease.set_evaluator,
                    on_end=lambda: lease.set_evaluator(None),
                    interrupt=lease.check_stop,
                ),
                study.name,
                on_start,
                study.path,
                study.header,
            )
            for name, command in used.items()
        }
        try:
            result = study.optimize(
                sources.pop("real"),
                sims=sources,
                max_sim_evaluations=max_sim_evaluations,
                callback=on_evaluation,
                retries=retries,
                on_failure=on_failure,
                lease=lease,
            )
        except (EvaluationError, StudyStoppedError):
            remove_spools(study.path, study.header)  # the last query's failure is recorded
            raise
        remove_spools(study.path, study.header)
        return result


def remove_stale_query_files(directory: str | None = None) -> list[str]:
    """Remove the query files left in the temporary directory by runners that are gone
    (their PID, part of the name, no longer runs); returns the paths removed.

    The guard removes its query file itself when its runner is killed; this catches the rest
    (a guard killed too, or a runner killed before its guard started).
    """
    folder = directory or tempfile.gettempdir()
    removed: list[str] = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        if not (name.startswith(QUERY_FILE_PREFIX) and name.endswith(".json")):
            continue
        pid_text = name[len(QUERY_FILE_PREFIX) :].split("-", 1)[0]
        if not pid_text.isdigit() or pid_alive(int(pid_text)):
            continue
        path = os.path.join(folder, name)
        try:
            if os.stat(path).st_uid == os.getuid():
                os.unlink(path)
                removed.append(path)
        except OSError:
            continue
    return removed


@dataclass(frozen=True)
class _StudyCommand:
    """An evaluator command of `study run`: announces the query, adds the study's name to the
    JSON it sends, and refuses values a study cannot use."""

    command: CommandSource
    study: str
    on_start: Callable[[Query], None] | None
    store: Path
    header: StudyHeader

    def evaluate(self, query: Query) -> float:
        where = f"evaluator {self.command.command!r}"
        spool = spool_path(self.store, self.header, query)
        if spool.exists():
            try:
                value = read_spool(str(spool), f"the saved output of {where}")
            except OSError as error:
                logger.warning("could not read %s (%s); running the rollout", spool, error)
            else:
                logger.warning(
                    "study %r: the evaluator of query %d (%s) had finished, printing %r, when "
                    "the previous runner stopped; using that value instead of running it again",
                    self.study,
                    query.id,
                    query.source,
                    value,
                )
                return check_range(value, where)
        remove_spools(self.store, self.header)  # earlier queries': their outcomes are stored
        if self.on_start is not None:
            self.on_start(query)
        value = self.command.evaluate(query, study=self.study, spool=str(spool))
        return check_range(value, where)
