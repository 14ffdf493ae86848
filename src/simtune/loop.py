"""The optimization loop: ask → evaluate → tell, counting only real evaluations.

This is the only library code that calls an information source. The run stops exactly at
`budget` real evaluations (never overshooting); simulator evaluations are free but bounded by
`max_sim_evaluations` when given.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any

import numpy as np

from simtune.errors import EvaluationError
from simtune.optimizers.base import Optimizer, Query
from simtune.sources import InformationSource, check_value

logger = logging.getLogger(__name__)

#: Anything callable as `theta -> value` (see :class:`simtune.sources.InformationSource`).
Source = InformationSource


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


def resolve_sources(
    optimizer: Optimizer,
    real: Source,
    sim: Source | None = None,
    sims: Mapping[str, Source | tuple[Source, float]] | None = None,
) -> dict[str, Source]:
    """Map every source the optimizer may ask for to a callable, checking names and costs."""
    if sim is not None and sims is not None:
        raise ValueError("give either sim= or sims=, not both")
    given: dict[str, Source] = {"real": real}
    costs: dict[str, float] = {}
    if sim is not None:
        given["sim"] = sim
    for name, entry in (sims or {}).items():
        if isinstance(entry, tuple):
            given[name], costs[name] = entry[0], float(entry[1])
        else:
            given[name] = entry
    missing = [name for name in optimizer.sources if name not in given]
    if missing:
        raise ValueError(
            f"{type(optimizer).__name__} queries sources {missing} but no callable was given "
            f"for them (given: {sorted(given)})"
        )
    unused = [name for name in given if name not in optimizer.sources]
    if unused:
        raise ValueError(f"sources {unused} are not known to the optimizer {optimizer.sources}")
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


def optimize(
    optimizer: Optimizer,
    real: Source,
    *,
    sim: Source | None = None,
    sims: Mapping[str, Source | tuple[Source, float]] | None = None,
    budget: int,
    max_sim_evaluations: int | None = None,
    storage: str | None = None,
    study: str | None = None,
    callback: Callable[[Evaluation], None] | None = None,
    progress: bool = False,
) -> Result:
    """Run `optimizer` until `budget` real evaluations have been told.

    Args:
        optimizer: any simtune optimizer (ask/tell).
        real: the robot (or its stand-in): `theta -> value`.
        sim: a single simulator, for optimizers with one simulator named "sim".
        sims: several simulators, {name: callable} or {name: (callable, cost)}.
        budget: number of real evaluations (simulator evaluations are not counted).
        max_sim_evaluations: optional cap on simulator evaluations; when the optimizer asks for
            a simulator beyond it, the run stops early with `result.stop_reason` set.
        storage: SQLite file to persist every ask and tell in (see :mod:`simtune.storage`).
        study: study name inside `storage` (created, or resumed if it exists).
        callback: called with each `Evaluation` after it is told.
        progress: show a progress bar on stderr.

    Raises:
        EvaluationError: a source raised or returned a non-finite value; the evaluations told
            so far are in `error.result`.
    """
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 0:
        raise ValueError(f"budget must be a non-negative integer, got {budget!r}")
    sources = resolve_sources(optimizer, real, sim, sims)
    if storage is not None or study is not None:
        from simtune.storage.run import optimize_with_study

        return optimize_with_study(
            optimizer,
            sources,
            budget=budget,
            storage=storage,
            study=study,
            max_sim_evaluations=max_sim_evaluations,
            callback=callback,
            progress=progress,
        )
    result = Result(optimizer.theta, optimizer=optimizer)
    run_loop(
        ask=optimizer.ask,
        tell=optimizer.tell,
        theta=lambda: optimizer.theta,
        sources=sources,
        result=result,
        budget=budget,
        max_sim_evaluations=max_sim_evaluations,
        callback=callback,
        progress=progress,
    )
    return result


def run_loop(
    *,
    ask: Callable[[], Query],
    tell: Callable[[Query, float], None],
    sources: Mapping[str, Source],
    result: Result,
    budget: int,
    max_sim_evaluations: int | None,
    callback: Callable[[Evaluation], None] | None,
    theta: Callable[[], np.ndarray],
    progress: bool = False,
    fail: Callable[[Query, str], Any] | None = None,
) -> None:
    """The ask/evaluate/tell loop shared by in-memory and stored runs.

    `result` is extended in place. On return *and* on failure `result.theta` is set to
    `theta()` (the partial result in `error.result` carries the current θ*), and the progress
    bar over real evaluations (resumed at `result.n_real`) is closed.
    """
    bar = progress_bar(budget, progress, result.n_real)
    try:
        _loop(ask, tell, sources, result, budget, max_sim_evaluations, callback, bar, fail)
    finally:
        result.theta = theta()
        if bar is not None:
            bar.close()


def _loop(
    ask: Callable[[], Query],
    tell: Callable[[Query, float], None],
    sources: Mapping[str, Source],
    result: Result,
    budget: int,
    max_sim_evaluations: int | None,
    callback: Callable[[Evaluation], None] | None,
    bar: Any,
    fail: Callable[[Query, str], Any] | None,
) -> None:
    n_real = result.n_real
    n_sim = result.n_sim
    while n_real < budget:
        query = ask()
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
            value = check_value(sources[query.source](query.theta), where)
        except Exception as error:
            reason = f"{type(error).__name__}: {error}"
            if fail is not None:
                fail(query, reason)
            wrapped = (
                error
                if isinstance(error, EvaluationError)
                else EvaluationError(f"{where} raised {reason}")
            )
            wrapped.result = result  # type: ignore[attr-defined]
            raise wrapped from error
        tell(query, value)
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


def progress_bar(total: int, enabled: bool, done: int = 0) -> Any:
    """A tqdm bar over real evaluations (None when disabled); `done` for a resumed run."""
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=done, unit="real eval", dynamic_ncols=True, leave=True)
