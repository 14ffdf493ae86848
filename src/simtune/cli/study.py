"""`simtune study ...`: create, ask, tell, status, list, run, export and report stored studies.

Exit status: 0 success, 1 error (the message says which), 2 bad command line, 3 `ask` found the
budget used up, 4 `run` was stopped by an operator (`study stop`, `study tell --failed`).
`--json` prints machine-readable output (JSON lines for `run`).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, cast

from simtune.cli.common import add_group, add_kind

EXIT_ERROR = 1
EXIT_BUDGET = 3
EXIT_STOPPED = 4
#: Reason recorded for the query in flight by `simtune study stop` without --reason.
STOP_REASON = "stopped by the operator (simtune study stop)"
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `study` subcommand and its actions."""
    actions = add_group(
        subparsers,
        "study",
        "persistent studies for real-robot tuning (ask/tell across sessions)",
        description="Every ask and tell is committed to an SQLite file, so a study survives "
        "crashes and can be driven by hand (ask/tell) or by an evaluator command (run).",
        dest="action",
    )
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--storage",
        metavar="FILE",
        help="study store (default: $SIMTUNE_STORAGE or ./simtune.sqlite3)",
    )
    common.add_argument(
        "--lock-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="seconds to wait while another process writes the store (default 30)",
    )
    common.add_argument("--json", action="store_true", help="machine-readable output")

    def action(name: str, handler: Callable[[argparse.Namespace], int], text: str) -> Any:
        return add_kind(
            actions,
            name,
            lambda args: _guarded(handler, args),
            help=text,
            description=text,
            parents=[common],
        )

    create = action("create", _create, "create a study from a TOML configuration")
    create.add_argument("name", metavar="NAME")
    create.add_argument(
        "--config",
        required=True,
        metavar="CONFIG.toml",
        help="[study] and [optimizer] tables; see examples/robot_study.toml",
    )
    from simtune.optimizers import METHOD_NAMES  # the registry's names; no torch import

    create.add_argument(
        "--method",
        choices=METHOD_NAMES,
        metavar="METHOD",
        help=f"optimizer, one of {', '.join(METHOD_NAMES)} (overrides/must match [study] method)",
    )
    create.add_argument("--seed", type=int, help="override [study] seed")
    create.add_argument("--budget", type=int, help="override [study] budget")

    ask = action("ask", _ask, "print the next query (re-issues an asked, untold one)")
    ask.add_argument("name", metavar="NAME")

    tell = action("tell", _tell, "record the value of a query (or --failed REASON)")
    tell.add_argument("name", metavar="NAME")
    tell.add_argument("query_id", type=int, metavar="QUERY_ID")
    tell.add_argument("value", nargs="?", metavar="VALUE", help="the observed value")
    tell.add_argument(
        "--value",
        dest="value_option",
        metavar="VALUE",
        help="the value, for numbers argparse takes for options: --value=-1e-05",
    )
    tell.add_argument("--failed", metavar="REASON", help="the evaluation failed (no VALUE)")
    tell.add_argument("--theta", metavar="JSON", help="the parameters actually run, if changed")
    tell.add_argument(
        "--wait",
        type=_seconds,
        default=30.0,
        metavar="S",
        help="with --failed while a runner evaluates the query: seconds to wait for it to end "
        "the rollout and record the failure (default 30)",
    )

    status = action("status", _status, "evaluations, updates, current theta, best, budget left")
    status.add_argument("name", metavar="NAME")

    action("list", _list, "the studies in the store")

    verify = action(
        "verify",
        _verify,
        "replay every event and check that the stored snapshot gives the identical state",
    )
    verify.add_argument("name", metavar="NAME")
    verify.add_argument(
        "--steps",
        type=_steps,
        default=3,
        metavar="K",
        help="also compare K further in-memory steps (made-up values, never stored; default 3, "
        "at most 1000)",
    )

    run = action("run", _run, "evaluate queries with evaluator commands until the budget")
    run.add_argument("name", metavar="NAME")
    run.add_argument("--real-cmd", required=True, metavar="CMD", help="robot evaluator command")
    run.add_argument("--sim-cmd", metavar="CMD", help="simulator command (source 'sim')")
    run.add_argument(
        "--source-cmd",
        nargs=2,
        action="append",
        default=[],
        metavar=("SOURCE", "CMD"),
        help="command of a named simulator",
    )
    run.add_argument(
        "--timeout", type=_positive_seconds, metavar="S", help="seconds per evaluation (> 0)"
    )
    run.add_argument(
        "--retries",
        type=int,
        default=0,
        metavar="K",
        help="retry a failed evaluation up to K times in a row (default 0)",
    )
    run.add_argument("--max-sim-evaluations", type=int, metavar="N")

    stop = action(
        "stop",
        _stop,
        "end the rollout of a running `study run` and stop it (the query is recorded as failed)",
    )
    stop.add_argument("name", metavar="NAME")
    stop.add_argument(
        "--reason", default=STOP_REASON, help=f"failure reason to record (default: {STOP_REASON})"
    )
    stop.add_argument(
        "--wait",
        type=_seconds,
        default=30.0,
        metavar="S",
        help="seconds to wait for the runner to act (default 30)",
    )

    unlock = action("unlock", _unlock, "clear the runner lease of a study whose runner is dead")
    unlock.add_argument("name", metavar="NAME")
    unlock.add_argument("--yes", action="store_true", help="do not ask for confirmation")
    unlock.add_argument(
        "--force",
        action="store_true",
        help="clear it even though the runner or its evaluator is a live process on this host",
    )

    undo = action("undo", _undo, "take back the last told value (kept in the file, retracted)")
    undo.add_argument("name", metavar="NAME")

    rename = action("rename", _rename, "give a study a new name")
    rename.add_argument("name", metavar="NAME")
    rename.add_argument("new_name", metavar="NEW_NAME")

    budget = action("set-budget", _set_budget, "change the number of real evaluations")
    budget.add_argument("name", metavar="NAME")
    budget.add_argument("budget", metavar="N", help="real evaluations, or 'unlimited'")

    delete = action("delete", _delete, "remove a study and all its events from the store")
    delete.add_argument("name", metavar="NAME")
    delete.add_argument("--yes", action="store_true", help="do not ask for confirmation")

    export = action("export", _export, "all trials as JSON or CSV")
    export.add_argument("name", metavar="NAME")
    export.add_argument("--format", choices=("json", "csv"), default="json")
    export.add_argument("--out", metavar="FILE", help="write here instead of stdout")

    report = action("report", _report, "progress plot, queries per update, table")
    report.add_argument("name", metavar="NAME")
    report.add_argument("--out", required=True, metavar="DIR")


# ---------------------------------------------------------------------- actions
def _create(args: argparse.Namespace) -> int:
    from simtune.storage import Study
    from simtune.storage.config import load_study_config

    config = load_study_config(args.config, method=args.method, seed=args.seed, budget=args.budget)
    optimizer = config.build()
    path = _storage(args)
    with Study.create(
        path, args.name, optimizer, budget=config.budget, timeout=args.lock_timeout
    ) as study:
        header = study.header
    if args.json:
        _print_json({"storage": str(path), **header.to_dict()})
    else:
        print(
            f"created study {header.name!r} ({header.method}, seed {header.seed}, budget "
            f"{header.budget} real evaluations) in {path}"
        )
    return 0


def _ask(args: argparse.Namespace) -> int:
    with _load(args) as study:
        query = study.ask()
        left = study.budget_left
        measured = study.measured
    if measured is not None:
        print(
            f"note: a run stopped after measuring {measured.value!r} for query {query.id}; tell "
            f"that value (simtune study tell {args.name} {query.id} --value={measured.value!r}) "
            "or run the study, which tells it, instead of repeating the rollout",
            file=sys.stderr,
        )
    if args.json:
        _print_json({"study": args.name, **query.to_dict(), "budget_left": left})
        return 0
    print(
        f"query {query.id}: source {query.source}, update {query.update} ({query.role}"
        + (f", attempt {query.attempt}" if query.attempt else "")
        + ")"
    )
    print(f"theta {json.dumps(query.theta.tolist())}")
    return 0


def _tell(args: argparse.Namespace) -> int:
    if args.value is not None and args.value_option is not None:
        raise ValueError("give VALUE or --value, not both")
    value = args.value if args.value is not None else args.value_option
    if (value is None) == (args.failed is None):
        raise ValueError("give either VALUE or --failed REASON")
    if args.failed is not None and not args.failed.strip():
        raise ValueError("--failed needs a reason (what went wrong), got an empty one")
    if value is not None:
        value = _number(value)
    theta = _theta(args.theta)
    if args.failed is not None and theta is None:
        from simtune.storage.control import request_stop

        # While a runner evaluates the query, only it may record the failure: ask it to end
        # the rollout (its evaluator group is killed) and to record the failure itself.
        asked = request_stop(
            _storage(args),
            args.name,
            args.failed,
            query_id=args.query_id,
            timeout=args.lock_timeout,
        )
        if asked is not None:
            return _stopped_runner(args, *asked, reason=args.failed)
    with _load(args) as study:
        if args.failed is not None:
            if theta is not None:
                raise ValueError("--theta goes with a VALUE, not with --failed")
            trial = study.fail(args.query_id, args.failed)
        else:
            trial = study.tell(args.query_id, value, theta=theta)
        real, budget = study.n_real, study.budget
    if args.json:
        _print_json({"study": args.name, **trial.to_dict(), "real": real, "budget": budget})
    elif trial.state == "failed":
        print(f"query {trial.id} marked failed: {trial.reason} (ask again for its retry)")
    else:
        print(f"told query {trial.id} = {trial.value!r} ({trial.source}; real {real}/{budget})")
    return 0


def _stop(args: argparse.Namespace) -> int:
    from simtune.storage.control import lease_holder, request_stop

    asked = request_stop(_storage(args), args.name, args.reason, timeout=args.lock_timeout)
    if asked is None:
        holder = lease_holder(_storage(args), args.name, timeout=args.lock_timeout)
        why = "" if holder is None else f" (its lease is stale: {holder.stale_reason()})"
        if args.json:
            _print_json({"study": args.name, "running": False, "stopped": False})
        else:
            print(f"study {args.name!r} is not being run{why}; nothing to stop")
        return 0
    return _stopped_runner(args, *asked, reason=args.reason)


def _stopped_runner(
    args: argparse.Namespace, holder: Any, query_id: int | None, *, reason: str
) -> int:
    """Wait for the runner asked to stop, and say what it did."""
    from simtune.storage.control import wait_stopped

    what = "its rollout" if query_id is None else f"the rollout of query {query_id}"
    if not args.json:
        print(
            f"asked the runner of study {args.name!r} ({holder.describe()}) to end {what} and "
            f"stop; waiting up to {args.wait:g} s",
            file=sys.stderr,
            flush=True,
        )
    outcome = wait_stopped(
        _storage(args), args.name, holder, query_id, wait=args.wait, timeout=args.lock_timeout
    )
    trial = outcome.trial
    if args.json:
        _print_json(
            {
                "study": args.name,
                "running": True,
                "stopped": outcome.stopped,
                "runner": {"pid": holder.pid, "host": holder.host},
                "query": None if trial is None else trial.to_dict(),
            }
        )
    if not outcome.stopped:
        print(
            f"simtune study {args.action}: the runner ({holder.describe()}) has not acted on the "
            f"stop within {args.wait:g} s (it may be paused, or its evaluator slow to die); the "
            "request stays in its lease and it acts on it when it next polls the store. Check "
            f"with: simtune study status {args.name}",
            file=sys.stderr,
        )
        return EXIT_ERROR
    if args.json:
        return 0
    if trial is None:
        print(f"the runner of study {args.name!r} has stopped (no query was being evaluated)")
    elif trial.state == "failed" and trial.reason == reason:
        print(
            f"the runner ended the rollout of query {trial.id} ({trial.source}) and recorded it "
            f"as failed: {reason}; it has stopped. Run the study again to retry the same "
            "parameters under a new id"
        )
    elif trial.state == "told":
        print(
            f"query {trial.id} had already been told ({trial.value!r}) when the stop reached the "
            "runner; it has stopped before the next query"
        )
    else:
        print(
            f"the runner of study {args.name!r} has stopped; query {trial.id} is "
            f"{trial.state}" + (f" ({trial.reason})" if trial.reason else "")
        )
    return 0


def _unlock(args: argparse.Namespace) -> int:
    from simtune.storage.control import lease_holder, unlock, unlock_refusal

    path = _storage(args)
    holder = lease_holder(path, args.name, timeout=args.lock_timeout)
    if holder is None:
        if args.json:
            _print_json({"study": args.name, "unlocked": False, "holder": None})
        else:
            print(f"study {args.name!r} has no runner lease; nothing to unlock")
        return 0
    refusal = unlock_refusal(holder)
    if refusal is not None and not args.force:
        raise ValueError(
            f"refusing to unlock study {args.name!r}, held by {holder.describe()}: {refusal}. "
            f"Stop it instead (simtune study stop {args.name}), or pass --force if you are sure"
        )
    what = f"the runner lease of study {args.name!r}, held by {holder.describe()}"
    stale = holder.stale_reason()
    if stale is not None:
        note = f" ({stale})"
    elif refusal is not None:
        note = f" (forced, although {refusal})"
    else:
        note = " (its heartbeat looks alive: if that runner is, it stops at its next write)"
    if not args.yes:
        if not sys.stdin.isatty():
            raise ValueError(f"refusing to clear {what} without confirmation: pass --yes")
        answer = input(f"clear {what}{note}? [y/N] ")
        if answer.strip().lower() not in ("y", "yes"):
            print("not unlocked")
            return EXIT_ERROR
    unlock(path, args.name, holder.owner, force=args.force, timeout=args.lock_timeout)
    if args.json:
        _print_json(
            {
                "study": args.name,
                "unlocked": True,
                "holder": {"pid": holder.pid, "host": holder.host, "since": holder.acquired_at},
            }
        )
    else:
        print(f"cleared {what}{note}")
    return 0


def _status(args: argparse.Namespace) -> int:
    from simtune.storage.export import status

    with _load(args) as study:
        info = status(study)
        opened = study.snapshot_note
    if args.json:
        _print_json(info)
        return 0
    told = info["evaluations"]["told"]
    best = info["best"]
    pending = info["pending"]
    print(f"study {info['name']} ({info['method']}, seed {info['seed']}, {info['direction']})")
    print(
        f"  evaluations    {_per_source(told)}; failed {_per_source(info['evaluations']['failed'])}"
    )
    unit = f"{info['update_unit']}s"
    print(f"  {unit:<14} {info['updates']}")
    print(f"  theta*         {json.dumps(info['theta'])}")
    print(
        "  best value     " + ("-" if best is None else f"{best['value']!r} (query {best['id']})")
    )
    if info["budget"] is None:
        print("  budget left    unlimited")
    else:
        print(f"  budget left    {info['budget_left']} of {info['budget']} real evaluations")
    if pending is not None:
        print(f"  pending        query {pending['id']} ({pending['source']}), asked, not told")
    measured = info.get("measured")
    if measured is not None:
        print(
            f"  measured       {measured['value']!r} for query {measured['id']} at "
            f"{measured['at']}, not told yet: the next `study run` tells it instead of running it"
        )
    for line in _robot_model_lines(info.get("robot_model")):
        print(line)
    if opened:
        print(f"  opened         {opened}")
    return 0


def _robot_model_lines(model: dict[str, Any] | None) -> list[str]:
    """`study status` lines of the robot model: factor (95 % interval) on the stated or
    fitted value of each hyperparameter, and a warning where the data contradict the prior."""
    if not model:
        return []

    def factors(entries: dict[str, dict[str, float]]) -> str:
        return ", ".join(
            f"{name} x{e['factor']:.3g} ({e['low']:.3g}-{e['high']:.3g})"
            for name, e in entries.items()
            if e["prior_sd"] > 1e-3
        )

    lines = [f"  robot model    {factors(model['factors'])} (x: on the stated/fitted value, 95 %)"]
    pairs = model.get("pairs")
    if pairs:
        lines.append(
            f"  real - sim     {pairs['count']} pairs: offset {pairs['offset']:.4g}, "
            f"{factors(pairs['factors'])}"
        )
    contradicted = list(model["contradicted"]) + list((pairs or {}).get("contradicted", []))
    if contradicted:
        lines.append(
            "  warning        the robot data contradict the prior on "
            + ", ".join(contradicted)
            + " (more than 2 prior widths from the stated or fitted value)"
        )
    return lines


def _verify(args: argparse.Namespace) -> int:
    from simtune.storage.verify import verify

    result = verify(_storage(args), args.name, steps=args.steps, timeout=args.lock_timeout)
    if args.json:
        _print_json(result.to_dict())
        return 0 if result.identical else 1
    print(f"study {result.name}: {result.events} events")
    print(f"  snapshot path  {result.snapshot_seconds:.3f} s ({result.note})")
    print(f"  full replay    {result.replay_seconds:.3f} s")
    if not result.compared:
        print(
            f"  NOT COMPARED   the snapshot could not be used ({result.note}), so both sides "
            "replayed the events and there was nothing to compare"
        )
        return 1
    if result.identical:
        print(
            f"  identical      optimizer state, next query and {result.steps} further "
            "in-memory steps"
        )
        return 0
    for difference in result.differences:
        print(f"  DIFFERENT      {difference}")
    return 1


def _list(args: argparse.Namespace) -> int:
    from simtune.storage.export import stored_studies, summary

    rows = [summary(view) for view in stored_studies(_storage(args), timeout=args.lock_timeout)]
    if args.json:
        _print_json(rows)
        return 0
    for row in rows:
        print(
            f"{row['name']}  {row['method']}  real {row['real']}/{row['budget']}  sim "
            f"{row['sim']}  failed {row['failed']}  created {row['created_at']}"
        )
    if not rows:
        print(f"no studies in {_storage(args)}")
    return 0


def _run(args: argparse.Namespace) -> int:
    from simtune.errors import EvaluationError
    from simtune.sources import printable
    from simtune.storage import StudyStoppedError
    from simtune.storage.run import run_study

    with _load(args) as study, _stop_on_signals():
        sources = _commands(args, study)
        printer = _RunPrinter(study, as_json=args.json)
        try:
            result = run_study(
                study,
                sources,
                retries=args.retries,
                max_sim_evaluations=args.max_sim_evaluations,
                on_evaluation=printer.evaluation,
                on_failure=printer.failure,
                on_start=printer.start,
            )
        except EvaluationError as error:
            printer.stop_clock()
            print(
                f"stopped: {args.retries + 1} evaluation(s) failed in a row "
                f"({printable(str(error))}). Every result so far is stored; fix the evaluator "
                "and run the same command again to retry the same parameters",
                file=sys.stderr,
            )
            return EXIT_ERROR
        except StudyStoppedError as stopped:
            printer.stop_clock()
            print(f"stopped: {stopped}", file=sys.stderr)
            return EXIT_STOPPED
        except _Signalled as stop:
            printer.stop_clock()
            print(
                f"stopped by {stop.name}: the running evaluation was killed (its process group "
                "included); every result so far is stored, and the same command resumes with "
                "the same query",
                file=sys.stderr,
            )
            return 128 + stop.signum
        printer.summary(result.theta.tolist())
    if result.stop_reason != "budget":
        print(
            f"stopped before the budget: the optimizer asks for a simulator but "
            f"--max-sim-evaluations {args.max_sim_evaluations} is used up; raise it and run the "
            "same command again to continue",
            file=sys.stderr,
        )
        return EXIT_ERROR
    return 0


class _Signalled(BaseException):
    """SIGTERM or SIGHUP arrived: unwinds `study run` like Ctrl-C (killing the evaluator)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum
        self.name = signal.Signals(signum).name


@contextmanager
def _stop_on_signals() -> Iterator[None]:
    """Turn SIGTERM and SIGHUP into :class:`_Signalled` while `study run` evaluates."""

    def handler(signum: int, _frame: object) -> None:
        raise _Signalled(signum)

    previous = {signum: signal.signal(signum, handler) for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


class _RunPrinter:
    """Progress lines of `study run`: text on stdout (failures on stderr), or JSON lines."""

    def __init__(self, study: Any, *, as_json: bool) -> None:
        self.study = study
        self.as_json = as_json
        self._started = 0.0
        self._clock: threading.Event | None = None
        self._live = not as_json and sys.stderr.isatty()

    def start(self, query: Any) -> None:
        """An evaluation starts: say which, and (on a terminal) show its elapsed time."""
        self._started = time.monotonic()
        if self.as_json:
            _print_json({"event": "start", **query.to_dict()}, indent=None)
            return
        print(
            f"query {query.id} {query.source} update {query.update} ({query.role}"
            + (f", attempt {query.attempt}" if query.attempt else "")
            + f"): evaluating theta {_summary(query.theta)}",
            flush=True,
        )
        if self._live:
            self._clock = threading.Event()
            threading.Thread(target=self._tick, args=(query.id, self._clock), daemon=True).start()

    def stop_clock(self) -> None:
        """Stop the elapsed-time display and clear its line."""
        if self._clock is not None:
            self._clock.set()
            self._clock = None
            sys.stderr.write("\r\x1b[K")
            sys.stderr.flush()

    def _tick(self, query_id: int, stop: threading.Event) -> None:
        while not stop.wait(1.0):
            elapsed = time.monotonic() - self._started
            sys.stderr.write(f"\r  query {query_id} running for {elapsed:.0f} s")
            sys.stderr.flush()

    def _elapsed(self) -> float:
        return time.monotonic() - self._started if self._started else 0.0

    def evaluation(self, evaluation: Any) -> None:
        self.stop_clock()
        real, budget = self.study.n_real, self.study.budget
        if self.as_json:
            record = {"event": "tell", **evaluation.to_dict(), "real": real}
            _print_json({**record, "seconds": round(self._elapsed(), 3)}, indent=None)
            return
        print(
            f"[real {real}/{budget}] query {evaluation.id} {evaluation.source} update "
            f"{evaluation.update}: {evaluation.value!r} ({self._elapsed():.1f} s)",
            flush=True,
        )

    def failure(self, query: Any, reason: str, retry: bool) -> None:
        self.stop_clock()
        if self.as_json:
            record = {"event": "fail", **query.to_dict(), "reason": reason, "retry": retry}
            _print_json(record, indent=None)
            return
        from simtune.sources import printable

        then = "retrying" if retry else "stopping"
        print(
            f"query {query.id} {query.source} FAILED ({then}): {printable(reason)}",
            file=sys.stderr,
        )

    def summary(self, theta: list[float]) -> None:
        study, best = self.study, self.study.best
        record = {
            "event": "summary",
            "study": study.name,
            "real": study.n_real,
            "budget": study.budget,
            "counts": study.counts,
            "theta": theta,
            "best": None if best is None else best.value,
        }
        prior = getattr(study.optimizer, "prior", None)
        if prior is not None:  # hyperparameters="simulator"
            record["prior_runs"] = prior.n
        if self.as_json:
            _print_json(record, indent=None)
            return
        print(
            f"done: {study.n_real}/{study.budget} real evaluations "
            f"({_per_source(study.counts)}); theta* {json.dumps(theta)}; best value "
            f"{record['best']!r}"
            + (
                f"; hyperparameters fitted from {prior.n} simulator runs"
                if prior is not None
                else ""
            )
        )


def _undo(args: argparse.Namespace) -> int:
    from simtune.storage.edit import undo

    undone = undo(_storage(args), args.name, timeout=args.lock_timeout)
    trial = undone.trial
    if args.json:
        _print_json({"study": args.name, "retracted": undone.retracted, **trial.to_dict()})
    else:
        later = undone.retracted - 1
        print(
            f"retracted the value {trial.value!r} of query {trial.id} ({trial.source})"
            + (f" and {later} later event(s)" if later else "")
            + f"; query {trial.id} is pending again: tell it the right value"
        )
    return 0


def _rename(args: argparse.Namespace) -> int:
    from simtune.storage.edit import rename

    rename(_storage(args), args.name, args.new_name, timeout=args.lock_timeout)
    if args.json:
        _print_json({"study": args.new_name, "renamed_from": args.name})
    else:
        print(f"renamed study {args.name!r} to {args.new_name!r}")
    return 0


def _set_budget(args: argparse.Namespace) -> int:
    from simtune.storage.edit import set_budget

    if args.budget.strip().lower() == "unlimited":
        budget = None
    elif re.fullmatch(r"\d+", args.budget.strip()):
        budget = int(args.budget)
    else:
        raise ValueError(f"N must be a non-negative integer or 'unlimited', got {args.budget!r}")
    view = set_budget(_storage(args), args.name, budget, timeout=args.lock_timeout)
    if args.json:
        _print_json({"study": args.name, "budget": view.budget, "real": view.n_real})
    else:
        shown = "unlimited" if view.budget is None else f"{view.budget} real evaluations"
        print(f"budget of study {args.name!r} set to {shown} ({view.n_real} told)")
    return 0


def _delete(args: argparse.Namespace) -> int:
    from simtune.storage.edit import delete
    from simtune.storage.export import stored_studies

    path = _storage(args)
    if not args.yes:
        [view] = stored_studies(path, args.name, timeout=args.lock_timeout)
        what = f"study {args.name!r} ({len(view.trials)} queries, {view.n_real} real told)"
        if not sys.stdin.isatty():
            raise ValueError(f"refusing to delete {what} without confirmation: pass --yes")
        answer = input(f"delete {what} from {path}? This cannot be undone [y/N] ")
        if answer.strip().lower() not in ("y", "yes"):
            print("not deleted")
            return EXIT_ERROR
    view = delete(path, args.name, timeout=args.lock_timeout)
    if args.json:
        _print_json({"study": args.name, "deleted": True, "queries": len(view.trials)})
    else:
        print(f"deleted study {args.name!r} ({len(view.trials)} queries) from {path}")
    return 0


def _export(args: argparse.Namespace) -> int:
    import io

    from simtune.storage.export import stored_studies, to_json, write_csv

    [study] = stored_studies(_storage(args), args.name, timeout=args.lock_timeout)
    stream = io.StringIO()
    if args.format == "json":
        stream.write(json.dumps(to_json(study), indent=2) + "\n")
    else:
        write_csv(study.trials, stream)
    if args.out is None:
        sys.stdout.write(stream.getvalue())
    else:
        Path(args.out).write_text(stream.getvalue(), encoding="utf-8")
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _report(args: argparse.Namespace) -> int:
    from simtune.storage.export import status
    from simtune.storage.report import write_report

    with _load(args) as study:
        written = write_report(study.trials, status(study), args.out)
    if args.json:
        _print_json([str(path) for path in written])
    else:
        print("wrote " + ", ".join(str(path) for path in written))
    return 0


# ---------------------------------------------------------------------- helpers
def _guarded(handler: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """Run an action; print library errors as one line on stderr instead of a traceback."""
    from simtune.errors import SimtuneError
    from simtune.storage.errors import BudgetExhaustedError

    try:
        return handler(args)
    except BrokenPipeError:
        # `simtune study status | head`: the reader left; stop quietly, as a shell tool does.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_ERROR
    except BudgetExhaustedError as error:
        print(f"simtune study {args.action}: {error}", file=sys.stderr)
        return EXIT_BUDGET
    except (SimtuneError, ValueError, OSError) as error:
        print(f"simtune study {args.action}: error: {error}", file=sys.stderr)
        return EXIT_ERROR


def _storage(args: argparse.Namespace) -> Path:
    from simtune.storage import default_storage

    return Path(args.storage) if args.storage else default_storage()


def _commands(args: argparse.Namespace, study: Any) -> dict[str, Any]:
    """The evaluator command of every source the study's optimizer queries."""
    from simtune.loop import check_source_names
    from simtune.sources import CommandSource

    commands = {"real": args.real_cmd, **dict(args.source_cmd)}
    if args.sim_cmd is not None:
        commands["sim"] = args.sim_cmd
    check_source_names(
        study.optimizer.sources,
        commands,
        owner=f"study {args.name!r} ({study.method})",
        what="command",
        hint="pass --sim-cmd CMD (or --source-cmd NAME CMD)",
    )
    return {name: CommandSource(cmd, timeout=args.timeout) for name, cmd in commands.items()}


def _load(args: argparse.Namespace) -> Any:
    from simtune.storage import Study

    return Study.load(_storage(args), args.name, timeout=args.lock_timeout)


def _theta(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        theta = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"--theta must be a JSON list of numbers, got {text!r}") from error
    if not isinstance(theta, list) or not all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in theta
    ):
        raise ValueError(f"--theta must be a JSON list of numbers, got {text!r}")
    try:
        return [float(x) for x in theta]
    except OverflowError as error:  # a 400-digit integer
        raise ValueError(
            f"--theta holds an integer too large for a floating-point number: {text[:60]!r}"
            + ("..." if len(text) > 60 else "")
        ) from error


_DECIMAL = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
_NON_FINITE = re.compile(r"[+-]?(nan|inf|infinity)", re.IGNORECASE)


def _number(text: str) -> float | str:
    """A VALUE as written on the command line: a plain decimal number.

    Python's float() also reads `1_0` (as 10) and other spellings nobody means for a
    measurement; those are refused. Text that is no number at all (`fast`, `nan`) is passed on
    for the store's own message.
    """
    stripped = text.strip()
    if _DECIMAL.fullmatch(stripped):
        return float(stripped)
    try:
        float(stripped)
    except ValueError:
        return text
    if _NON_FINITE.fullmatch(stripped):
        return stripped
    from simtune.errors import InvalidValueError

    raise InvalidValueError(
        f"VALUE must be a decimal number such as 0.83, -1.5e-05 or 12, got {text!r}"
    )


def _positive_seconds(text: str) -> float:
    """argparse type of `--timeout`: a positive, finite number of seconds."""
    from simtune.sources import check_timeout

    try:
        return cast(float, check_timeout(float(text)))  # None only for None
    except ValueError as error:
        raise argparse.ArgumentTypeError(
            f"must be a positive number of seconds, got {text!r}"
        ) from error


def _seconds(text: str) -> float:
    """argparse type of `--wait`: a non-negative, finite number of seconds."""
    try:
        seconds = float(text)
    except ValueError:
        seconds = float("nan")
    if not 0 <= seconds < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a non-negative number of seconds, got {text!r}")
    return seconds


def _steps(text: str) -> int:
    """argparse type of `verify --steps`: an integer from 0 to MAX_STEPS."""
    from simtune.storage.verify import MAX_STEPS

    if not re.fullmatch(r"\d+", text.strip()) or int(text) > MAX_STEPS:
        raise argparse.ArgumentTypeError(f"must be an integer from 0 to {MAX_STEPS}, got {text!r}")
    return int(text)


def _summary(theta: Any, shown: int = 4) -> str:
    """A short form of θ for progress lines: the first entries, and the dimension if cut."""
    values = [float(x) for x in theta]
    text = ", ".join(f"{x:.4g}" for x in values[:shown])
    return f"[{text}, ... ({len(values)} entries)]" if len(values) > shown else f"[{text}]"


def _per_source(numbers: dict[str, int]) -> str:
    return ", ".join(f"{source} {n}" for source, n in sorted(numbers.items())) or "none"


def _print_json(value: Any, indent: int | None = 2) -> None:
    print(json.dumps(value, indent=indent), flush=True)
