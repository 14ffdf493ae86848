"""A study as stored: its header and events, and everything that follows without an optimizer.

Exports and `simtune study list` work on a :class:`StudyView` read straight from the file (no
replay, so they work even where the optimizer cannot be rebuilt); :class:`simtune.Study` is a
view that also holds the replayed optimizer and writes new events.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from typing import Any, cast

from simtune.errors import UnknownQueryError
from simtune.optimizers.base import Query
from simtune.storage.records import Event, StudyHeader, Trial, to_records, trials_from_events


class StudyView:
    """Read-only view of a study's header and events.

    Args:
        header: the stored header.
        events: the stored events, in order (without retracted ones).
        retracted: the retracted events, for exports.
    """

    def __init__(
        self, header: StudyHeader, events: Iterable[Event] = (), retracted: Iterable[Event] = ()
    ) -> None:
        self._header = header
        #: Events taken back with `undo` (kept in the file, skipped everywhere else).
        self.retracted: list[Event] = list(retracted)
        self._events: list[Event] = []
        self._asked: dict[int, Query] = {}
        self._finished: set[int] = set()
        for event in events:
            self._record(event)

    @property
    def name(self) -> str:
        """Study name."""
        return self._header.name

    @property
    def header(self) -> StudyHeader:
        """The stored header (method, configuration, seed, versions, budget, ...)."""
        return self._header

    @property
    def method(self) -> str:
        """Optimizer registry name."""
        return self._header.method

    @property
    def budget(self) -> int | None:
        """Real evaluations the study may use (None: unlimited)."""
        return self._header.budget

    @property
    def budget_left(self) -> int | None:
        """Real evaluations left (None: unlimited)."""
        return None if self.budget is None else max(self.budget - self.n_real, 0)

    @property
    def trials(self) -> list[Trial]:
        """Every asked query with its outcome, in ask order."""
        return trials_from_events(self._events)

    @property
    def counts(self) -> dict[str, int]:
        """Told evaluations per source."""
        return dict(Counter(trial.source for trial in self.trials if trial.state == "told"))

    @property
    def n_real(self) -> int:
        """Told real evaluations."""
        return self.counts.get("real", 0)

    @property
    def best(self) -> Trial | None:
        """Best told real evaluation in the study's direction (None before any)."""
        real = [t for t in self.trials if t.state == "told" and t.source == "real"]
        sign = -1.0 if self._header.direction == "minimize" else 1.0
        # A told trial has a value.
        return max(real, key=lambda t: sign * float(cast(float, t.value)), default=None)

    @property
    def pending(self) -> Query | None:
        """The query asked but not yet told or failed, if any."""
        open_ids = [i for i in self._asked if i not in self._finished]
        return self._asked[open_ids[-1]] if open_ids else None

    def trial(self, query_id: int) -> Trial:
        """The trial of one query id."""
        for trial in self.trials:
            if trial.id == query_id:
                return trial
        raise UnknownQueryError(f"query {query_id!r} was never asked in study {self.name!r}")

    def to_records(self) -> list[dict[str, Any]]:
        """One flat dict per trial, ready for `pandas.DataFrame(study.to_records())`."""
        return to_records(self.trials)

    def __repr__(self) -> str:
        budget = "unlimited" if self.budget is None else self.budget
        return f"{type(self).__name__}({self.name!r}, {self.method}, real {self.n_real}/{budget})"

    @property
    def _last_seq(self) -> int:
        return self._events[-1].seq if self._events else 0

    def _record(self, event: Event) -> None:
        self._events.append(event)
        if event.kind == "ask":
            self._asked[event.query_id] = event.query()
        else:
            self._finished.add(event.query_id)
