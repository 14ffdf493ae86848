"""The optimization loop: ask → evaluate → tell, counting only real evaluations.

This is the only library code that calls an information source. It drives anything that
implements the :class:`AskTell` protocol: an :class:`~simtune.optimizers.base.Optimizer` in
memory (:func:`run_in_memory`), or a stored study (`simtune.storage.Study.optimize`, which records
every ask, tell and failure). Each source receives the query as :func:`simtune.sources.call_source`
says: a :class:`~simtune.sources.Source` gets the whole `Query`, a plain callable gets θ.

The run stops exactly at `budget` real evaluations (never overshooting); simulator evaluations
are free but bounded by `max_sim_evaluations` when given. A failed evaluation is handled by the
run's :class:`RetryPolicy`: recorded with the driver's `fail` (or not), and evaluated again in
place up to `retries` times in a row.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any, Protocol, runtime_checkable

import numpy as np

from simtune.errors import EvaluationError
from simtune.optimizers.base import Optimizer, Query
from simtune.sources import SourceLike, call_source, check_value

logger = logging.getLogger(__name__)


@runtime_checkable
class AskTell(Protocol):
    """The ask/tell/fail protocol the loop drives: an `Optimizer` and a `Study` implement it.

    `ask()` returns the pending query (the same one until it is told or failed); `tell` reports
    its value (and, optionally, the θ actually run); `fail` records that it could not be
    evaluated, after which `ask()` re-issues the same point under a new id. `theta` is the
    current best guess θ*.
    """

    @property
    def theta(self) -> np.ndarray:
        """The current recommendation."""

    def ask(self) -> Query:
        """The next query."""

    def tell(self, query: Query | int, value: float, *, theta: Any = None) -> object:
        """Report a query's value."""

    def fail(self, query: Query | int, reason: str = "") -> object:
        """Report that a query's rollout failed."""


@dataclass(frozen=True, eq=False)
class Evaluation:
    """One told evaluation.

    Attributes:
        id: query id.
        theta: `d` parameters evaluated.
        source: "real" or a simulator name.
        value: observed value (in the user's direction).
        update: policy-update index.
        role: "incumbent", "query", or a baseline's label.
    """

    id: int
    theta: np.ndarray
    source: str
    value: float
    update: int
    role: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable form."""
        return {
            "id": self.id,
            "theta": self.theta.tolist(),
            "source": self.source,
            "value": self.value,
            "update": self.update,
            "role": self.role,
        }


@dataclass
class Result:
    """Outcome of :func:`optimize`.

    Attributes:
        theta: final guess θ* of the optimizer.
        history: every evaluation, in order.
        optimizer: the optimizer (its state after the run).
        stop_reason: "budget", or "max_sim_evaluations" when the simulator cap ended the run
            before the real budget was used.
    """

    theta: np.ndarray
    history: list[Evaluation] = field(default_factory=list)
    optimizer: Optimizer | None = None
    #: Why the run ended: "budget" (the real budget is used up) or "max_sim_evaluations".
    stop_reason: str = "budget"

    @property
    def counts(self) -> dict[str, int]:
        """Evaluations per source."""
        return dict(Counter(e.source for e in self.history))

    @property
    def n_real(self) -> int:
        """Real (counted) evaluations."""
        return sum(1 for e in self.history if e.source == "real")

    @property
    def n_sim(self) -> int:
        """Simulator evaluations, all simulators together."""
        return len(self.history) - self.n_real

    @property
    def best(self) -> Evaluation | None:
        """Best real evaluation in the optimizer's direction (None before any)."""
        real = [e for e in self.history if e.source == "real"]
        if not real:
            return None
        sign = -1.0 if self.optimizer is not None and self.optimizer.direction == "minimize" else 1
        return max(real, key=lambda e: sign * e.value)


def check_budget(budget: Any) -> int:
    """`budget` (real evaluations of a run) as a non-negative int, or a ValueError."""
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 0:
        raise ValueError(f"budget must be a non-negative integer, got {budget!r}")
    return budget


def check_source_names(
    needed: Sequence[str],
    given: Iterable[str],
    *,
    owner: str,
    what: str = "callable",
    hint: str = "",
) -> None:
    """Refuse sources that `owner` queries but were not given, and given ones it never queries.

    Args:
        needed: every source the optimizer may ask for (`optimizer.sources`).
        given: the names of the sources given.
        owner: who queries them, for the message (an optimizer class, a study).
        what: what a source is called in the message ("callable", "command").
        hint: appended to the message on missing sources (how to give one).
    """
    given = list(given)
    missing = [name for name in needed if name not in given]
    if missing:
        raise ValueError(
            f"{owner} queries sources {missing} but no {what} was given for them "
            f"(given: {sorted(given)})" + (f"; {hint}" if hint else "")
        )
    unused = [name for name in given if name not in needed]
    if unused:
        raise ValueError(
            f"sources {unused} are not known to the optimizer {tuple(needed)} ({owner} never "
            "queries them)"
        )


def resolve_sources(
    optimizer: Optimizer,
    real: SourceLike,
    sim: SourceLike | None = None,
    sims: Mapping[str, SourceLike | tuple[SourceLike, float]] | None = None,
    *,
    owner: str | None = None,
) -> dict[str, SourceLike]:
    """Map every source the optimizer may ask for to a source, checking names and costs.

    `owner` names the optimizer in messages (default: its class name).
    """
    if sim is not None and sims is not None:
        raise ValueError("give either sim= or sims=, not both")
    given: dict[str, SourceLike] = {"real": real}
    costs: dict[str, float] = {}
    if sim is not None:
        given["sim"] = sim
    for name, entry in (sims or {}).items():
        if isinstance(entry, tuple):
            given[name], costs[name] = entry[0], float(entry[1])
        else:
            given[name] = entry
    check_source_names(
        optimizer.sources, given, owner=owner if owner is not None else type(optimizer).__name__
    )
    if costs:
        # The optimizer's order is fixed at construction; given costs must agree with it
        # (ties are fine).
        ordered = [costs[name] for name in optimizer.simulator_names if name in costs]
        if any(later < earlier for earlier, later in pairwise(ordered)):
            raise ValueError(
                f"simulator costs {costs} disagree with the order in which the optimizer "
                f"exhausts them, {list(optimizer.simulator_names)} (set cost in its simulators=)"
            )
    return given


@dataclass(frozen=True, kw_only=True)
class RunOptions:
    """How far a run goes and what it reports: the options every loop shares.

    Attributes:
        budget: real evaluations the result holds when the loop ends (told evaluations of a
            resumed study count).
        max_sim_evaluations: optional cap on the simulator evaluations the result holds; when
            the optimizer asks for a simulator beyond it, the run stops early with
            `result.stop_reason` set.
        callback: called with each `Evaluation` after it is told.
        progress: a progress bar over real evaluations on stderr.
    """

    budget: int
    max_sim_evaluations: int | None = None
    callback: Callable[[Evaluation], None] | None = field(default=None, compare=False)
    progress: bool = False

    def __post_init__(self) -> None:
        check_budget(self.budget)
        cap = self.max_sim_evaluations
        if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or cap < 0):
            raise ValueError(f"max_sim_evaluations must be a non-negative integer, got {cap!r}")


def run_in_memory(
    optimizer: Optimizer, sources: Mapping[str, SourceLike], run: RunOptions
) -> Result:
    """Run `optimizer` in memory on resolved `sources` (:func:`resolve_sources`) as `run` says.

    This is `simtune.optimize` without `storage`/`study` (with them, `simtune.optimize` runs
    `simtune.storage.Study.optimize` on the stored study instead). A failure is not recorded:
    the failed query stays pending.

    Raises:
        EvaluationError: a source raised or returned a non-finite value; the evaluations told
            so far are in `error.result`, and the failed query is still pending.
    """
    result = Result(optimizer.theta, optimizer=optimizer)
    run_loop(optimizer, sources, result, run, RetryPolicy(record=False))
    return result


@dataclass(frozen=True)
class RetryPolicy:
    """What the loop does when a source raises or returns an unusable value.

    Attributes:
        record: tell the driver `fail(query, reason)` (a study stores the failure and the
            retry is the same point under a new id); without it the failed query stays
            pending, and `ask()` gives it again.
        retries: failures in a row that are evaluated again (the next `ask()`, in place)
            before the loop stops with an `EvaluationError`.
        on_failure: called with (query, reason, will_retry) after each failure.
    """

    record: bool = True
    retries: int = 0
    on_failure: Callable[[Query, str, bool], None] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        retries = self.retries
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise ValueError(f"retries must be a non-negative integer, got {retries!r}")


def run_loop(
    driver: AskTell,
    sources: Mapping[str, SourceLike],
    result: Result,
    run: RunOptions,
    failures: RetryPolicy | None = None,
) -> None:
    """The ask/evaluate/tell loop shared by in-memory and stored runs.

    Args:
        driver: what is asked and told (an `Optimizer`, or a study behind its lease).
        sources: {source name: source} for every source the driver asks for.
        result: extended in place; its told evaluations count toward `run.budget`.
        run: the budget, the simulator cap, the callback and the progress bar (resumed at
            `result.n_real`).
        failures: how failed evaluations are recorded and retried (default: recorded with
            `driver.fail`, not retried).

    On return *and* on failure `result.theta` is set to `driver.theta` (the partial result in
    `error.result` carries the current θ*), and the progress bar is closed.
    """
    failures = RetryPolicy() if failures is None else failures
    budget, max_sim_evaluations, callback = run.budget, run.max_sim_evaluations, run.callback
    bar = progress_bar(budget, run.progress, result.n_real)
    n_real, n_sim, in_a_row = result.n_real, result.n_sim, 0
    try:
        while n_real < budget:
            query = driver.ask()
            if query.source != "real" and max_sim_evaluations is not None:
                if n_sim >= max_sim_evaluations:
                    # The optimizer asks for a simulator next; without one it cannot go on.
                    logger.warning(
                        "stopping after %d of %d real evaluations: the optimizer asks for a "
                        "simulator and max_sim_evaluations=%d is used up",
                        n_real,
                        budget,
                        max_sim_evaluations,
                    )
                    result.stop_reason = "max_sim_evaluations"
                    break
            where = f"source {query.source!r} at query {query.id}"
            try:
                value = check_value(call_source(sources[query.source], query), where)
            except Exception as error:
                reason = f"{type(error).__name__}: {error}"
                if failures.record:
                    driver.fail(query, reason)
                in_a_row += 1
                retry = in_a_row <= failures.retries
                if failures.on_failure is not None:
                    failures.on_failure(query, reason, retry)
                if retry:
                    continue
                wrapped = (
                    error
                    if isinstance(error, EvaluationError)
                    else EvaluationError(f"{where} raised {reason}")
                )
                wrapped.result = result
                raise wrapped from error
            driver.tell(query, value)
            in_a_row = 0
            evaluation = Evaluation(
                query.id, query.theta, query.source, value, query.update, query.role
            )
            result.history.append(evaluation)
            if query.source == "real":
                n_real += 1
                if bar is not None:
                    bar.update(1)
            else:
                n_sim += 1
            if bar is not None:
                bar.set_postfix(sim=n_sim, update=query.update, refresh=False)
            if callback is not None:
                callback(evaluation)
    finally:
        result.theta = driver.theta
        if bar is not None:
            bar.close()


def progress_bar(total: int, enabled: bool, done: int = 0) -> Any:
    """A tqdm bar over real evaluations (None when disabled); `done` for a resumed run."""
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=done, unit="real eval", dynamic_ncols=True, leave=True)
