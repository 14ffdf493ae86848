"""Information sources: anything that turns a query into a value.

The loop (:mod:`simtune.loop`) calls a source in one of two ways, decided by one rule
(:func:`call_source`):

* an object with an `evaluate` method (the :class:`Source` protocol) receives the whole
  :class:`~simtune.optimizers.base.Query` (`id`, `theta`, `source`, `update`, `role`,
  `attempt`): `source.evaluate(query)`;
* anything else is a plain callable `theta -> value` (:class:`InformationSource`) and receives
  `query.theta` only, as it always did.

`QuerySource(f)` turns a function `f(query) -> value` into a :class:`Source`.
:class:`CommandSource` runs an external program (a robot script in any language): it writes the
query as JSON to the program's stdin (and to a file whose path is in `$SIMTUNE_QUERY_FILE`), and
reads the value from the last non-empty line of its stdout (either a bare number or a JSON
object with a "value" key).
"""

from __future__ import annotations

import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import IO, TYPE_CHECKING, Any, Protocol, cast, runtime_checkable

import numpy as np

from simtune.errors import EvaluationError

if TYPE_CHECKING:
    from simtune.optimizers.base import Query


class InformationSource(Protocol):
    """A callable returning the (noisy) objective value at `theta`."""

    def __call__(self, theta: np.ndarray) -> float:
        """The value of one rollout at θ."""


@runtime_checkable
class Source(Protocol):
    """A source that receives the whole query: `evaluate(query) -> value`.

    Use it when the evaluation depends on more than θ: the query id (to name a log file), the
    role (an incumbent re-run), the update index, or the attempt after a failure.
    """

    def evaluate(self, query: Query) -> float:
        """The value of one rollout of `query`."""


#: What the loop accepts as a source: a :class:`Source`, or a callable `theta -> value`.
SourceLike = Source | InformationSource


@dataclass(frozen=True)
class QuerySource:
    """A function `f(query) -> value` as a :class:`Source` (it receives the whole `Query`)."""

    function: Callable[[Query], float]

    def evaluate(self, query: Query) -> float:
        """The wrapped function of the whole query."""
        return self.function(query)


def call_source(source: SourceLike, query: Query) -> Any:
    """Evaluate `query` with `source`: `source.evaluate(query)` if it has an `evaluate` method
    (a :class:`Source`), else `source(query.theta)` (a plain callable of θ)."""
    evaluate = getattr(source, "evaluate", None)
    if callable(evaluate):
        return evaluate(query)
    return cast(InformationSource, source)(query.theta)  # no `evaluate`: a callable of θ


def check_value(value: Any, where: str) -> float:
    """`value` as a finite float, or an `EvaluationError` naming `where`."""
    try:
        number = float(value)
    except (TypeError, ValueError) as error:
        raise EvaluationError(f"{where} returned {value!r}, which is not a number") from error
    if not math.isfinite(number):
        raise EvaluationError(f"{where} returned {number}, which is not finite")
    return number


#: Bytes of evaluator stderr kept for a failure reason (the tail; earlier output is dropped).
STDERR_TAIL = 4096
#: Bytes of evaluator stdout kept to find the value in (the tail: the value is the last line).
STDOUT_TAIL = 65536
#: Seconds to wait for the evaluator's pipes to close after it exited and its group was killed.
PIPE_GRACE = 2.0
_GUARD = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_evaluator_guard.py")
# ANSI escape sequences (CSI ... final byte, or ESC + one byte), then other control characters.
_CONTROL = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|\x1b[@-_]?|[\x00-\x08\x0b-\x1f\x7f-\x9f]")


def printable(text: str) -> str:
    """`text` without ANSI escape sequences and control characters (newlines, tabs kept)."""
    return _CONTROL.sub("", text)


def check_timeout(timeout: Any) -> float | None:
    """`timeout` as positive finite seconds (or None: no limit)."""
    if timeout is None:
        return None
    if isinstance(timeout, bool) or not isinstance(timeout, int | float):
        raise ValueError(f"timeout must be a positive number of seconds, got {timeout!r}")
    if not (0 < timeout < math.inf):
        raise ValueError(f"timeout must be a positive number of seconds, got {timeout!r}")
    return float(timeout)


class _Tail:
    """Reads a pipe to its end in a thread, keeping only the last `limit` bytes."""

    def __init__(self, stream: IO[bytes], limit: int) -> None:
        self._stream, self._limit = stream, limit
        self._data = bytearray()
        self._lock = threading.Lock()
        self.total = 0
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        fd = self._stream.fileno()
        while True:
            try:
                chunk = os.read(fd, 65536)
            except OSError:
                return
            if not chunk:
                return
            with self._lock:
                self.total += len(chunk)
                self._data += chunk
                if len(self._data) > self._limit:
                    del self._data[: len(self._data) - self._limit]

    def text(self, wait: float) -> str:
        """What was kept, decoded, after waiting up to `wait` s for the end of the pipe."""
        self._thread.join(wait)
        with self._lock:
            return self._data.decode("utf-8", errors="replace")


@dataclass
class CommandSource:
    """Evaluate by running a shell command once per query.

    The loop calls :meth:`evaluate`, so the command gets the whole query as JSON (`theta`, `id`,
    `source`, `update`, `role`, `attempt`); calling the object with θ (and keywords) sends
    `theta` and those keywords only.

    The command runs under a small guard process (:mod:`simtune._evaluator_guard`) in its own
    process group; the whole group is killed when the evaluation times out, when simtune is
    interrupted (SIGINT, SIGTERM, SIGHUP), when `interrupt` raises, when simtune dies (even by
    SIGKILL: the guard gets a parent-death signal on Linux and polls for its parent elsewhere),
    and when the command exits while background children of it still run. If the guard itself
    dies without having killed the group (the evaluator killed it), simtune kills the group.
    Output is read as a stream and only its tail is kept (:data:`STDOUT_TAIL`,
    :data:`STDERR_TAIL` bytes), so memory stays constant.

    Attributes:
        command: shell command line; `{query_file}` in it is replaced by the query file's path.
        timeout: seconds (> 0) before the command is killed and the evaluation fails.
        env: extra environment variables.
        cwd: working directory.
        on_start: called with the guard's PID once the evaluator runs (e.g. to record it).
        on_end: called (no arguments) once the evaluator and its group are gone.
        interrupt: called (no arguments) about every 50 ms while the evaluator runs; an
            exception it raises ends the evaluation (the evaluator group is killed first) and
            propagates (an operator's stop request, for example).
    """

    command: str
    timeout: float | None = None
    env: Mapping[str, str] = field(default_factory=dict)
    cwd: str | None = None
    on_start: Callable[[int], None] | None = field(default=None, repr=False, compare=False)
    on_end: Callable[[], None] | None = field(default=None, repr=False, compare=False)
    interrupt: Callable[[], None] | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.timeout = check_timeout(self.timeout)

    def evaluate(self, query: Query, *, spool: str | None = None, **context: Any) -> float:
        """Run the command on `query`: the JSON holds `theta`, `id`, `source`, `update`,
        `role`, `attempt`, then the keys of `context` (`study run` adds `study`).

        Args:
            spool: a file the guard writes the tail of the command's stdout to once the command
                exited with status 0, before the value reaches this process (`study run` reads
                it back if it was killed before it stored the value: :func:`read_spool`).
        """
        fields = {key: value for key, value in query.to_dict().items() if key != "theta"}
        return self(query.theta, spool=spool, **fields, **context)

    def __call__(self, theta: np.ndarray, *, spool: str | None = None, **context: Any) -> float:
        """Run the command on `theta`; the JSON holds `theta`, then the keys of `context`."""
        payload = {"theta": np.asarray(theta, dtype=float).tolist(), **context}
        text = json.dumps(payload)
        with tempfile.NamedTemporaryFile(
            "w", prefix=f"{QUERY_FILE_PREFIX}{os.getpid()}-", suffix=".json", delete=False
        ) as handle:
            handle.write(text)
            query_file = handle.name
        try:
            return self._run(text, query_file, spool)
        finally:
            try:
                os.unlink(query_file)
            except FileNotFoundError:  # the guard removed it
                pass

    def _run(self, text: str, query_file: str, spool: str | None) -> float:
        command = self.command.replace("{query_file}", shlex.quote(query_file))
        env = {**os.environ, **self.env, "SIMTUNE_QUERY_FILE": query_file}
        # The guard runs in its own session: neither a Ctrl-C in the terminal nor a kill of
        # simtune's process group reaches it directly; it kills the evaluator group itself,
        # and reports the group's id on a pipe of its own (so that it is known if it dies).
        report, report_end = os.pipe()
        guard_command = [sys.executable, "-I", "-S", _GUARD, str(os.getpid()), command]
        try:
            process = subprocess.Popen(
                [*guard_command, str(report_end), query_file, spool or ""],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                env=env,
                cwd=self.cwd,
                start_new_session=True,
                pass_fds=(report_end,),
            )
        except BaseException:
            os.close(report)
            raise
        finally:
            os.close(report_end)
        guard = _GuardReport(report)
        orphaned: int | None = None
        try:
            if self.on_start is not None:
                self.on_start(process.pid)
            assert process.stdout is not None and process.stderr is not None  # both PIPE
            stdout = _Tail(process.stdout, STDOUT_TAIL)
            stderr = _Tail(process.stderr, STDERR_TAIL)
            threading.Thread(target=_feed, args=(process.stdin, text), daemon=True).start()
            deadline = None if self.timeout is None else time.monotonic() + self.timeout
            while process.poll() is None:
                if deadline is not None and time.monotonic() >= deadline:
                    _stop(process)
                    raise EvaluationError(
                        f"evaluator timed out after {self.timeout} s and was killed: "
                        f"{printable(self.command)}"
                    )
                if self.interrupt is not None:
                    self.interrupt()
                try:
                    process.wait(0.05)
                except subprocess.TimeoutExpired:
                    pass
        except BaseException:
            _stop(process)
            raise
        finally:
            if process.poll() is not None:
                orphaned = guard.finish()
                if self.on_end is not None:
                    self.on_end()
            else:  # pragma: no cover - _stop always ends the guard
                guard.close()
        if orphaned is not None:
            raise EvaluationError(
                f"the evaluator's guard process (PID {process.pid}) died (status "
                f"{process.returncode}) while the evaluator ran; simtune killed the "
                f"evaluator's process group {orphaned}: {printable(self.command)}"
            )
        # The guard has killed any background child, so the pipes close now; a process that
        # left the group and keeps them open is not waited for.
        out, err = stdout.text(PIPE_GRACE), stderr.text(PIPE_GRACE)
        for stream in (process.stdout, process.stderr):
            assert stream is not None
            stream.close()
        if process.returncode != 0:
            tail = [line for line in printable(err).strip().splitlines() if line.strip()][-3:]
            raise EvaluationError(
                f"evaluator exited with status {process.returncode}: {printable(self.command)}"
                + (f" (stderr: {' | '.join(tail)})" if tail else "")
            )
        return parse_value(out, self.command)


class _GuardReport:
    """The guard's report pipe: `group PGID` when the evaluator runs, `done` once the guard has
    killed the group (see :mod:`simtune._evaluator_guard`)."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._open = True

    def finish(self) -> int | None:
        """After the guard exited: if it died without killing the evaluator's group, SIGKILL
        the group; returns its id then (None: the guard did its job)."""
        lines = self._read().split()
        self.close()
        if b"done" in lines or b"group" not in lines:
            return None
        try:
            group = int(lines[lines.index(b"group") + 1])
        except (IndexError, ValueError):
            return None
        try:
            os.killpg(group, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            return None  # the group is gone already
        return group

    def close(self) -> None:
        if self._open:
            os.close(self._fd)
            self._open = False

    def _read(self) -> bytes:
        # Only the guard held the write end (the evaluator never gets it), so it is closed.
        os.set_blocking(self._fd, False)
        chunks = []
        while True:
            try:
                chunk = os.read(self._fd, 4096)
            except BlockingIOError:
                break
            if not chunk:
                break
            chunks.append(chunk)
        return b"".join(chunks)


#: Name prefix of the temporary query files (`simtune-query-PID-...json`).
QUERY_FILE_PREFIX = "simtune-query-"


def _feed(stdin: IO[bytes] | None, text: str) -> None:
    """Write the query to the evaluator's stdin (which it may never read) and close it."""
    assert stdin is not None
    try:
        stdin.write(text.encode())
        stdin.close()
    except OSError:  # BrokenPipeError: the evaluator exited without reading it
        pass


def _stop(process: subprocess.Popen[bytes]) -> None:
    """Make the guard kill the evaluator group, and reap it (SIGKILL if it does not exit)."""
    if process.poll() is not None:
        return
    try:
        process.send_signal(signal.SIGTERM)
        process.wait(5)
    except subprocess.TimeoutExpired:  # pragma: no cover - the guard exits at once
        process.kill()
        process.wait()
    except ProcessLookupError:  # pragma: no cover - already gone
        process.wait()


def read_spool(path: str, where: str) -> float:
    """The value in a spool file the guard wrote for a command that exited with status 0
    (see :meth:`CommandSource.evaluate`), read as from its stdout.

    Raises:
        OSError: the file cannot be read.
        EvaluationError: its last line is not a usable value.
    """
    with open(path, "rb") as handle:
        text = handle.read().decode("utf-8", errors="replace")
    return parse_value(text, where)


def parse_value(stdout: str, where: str) -> float:
    """The value printed by an evaluator: its last non-empty line, a number or {"value": x}."""
    lines = [line.strip() for line in stdout.splitlines() if line.strip()]
    if not lines:
        raise EvaluationError(f"evaluator printed nothing: {printable(where)}")
    last = lines[-1]
    try:
        parsed = json.loads(last)
    except json.JSONDecodeError as error:
        raise EvaluationError(
            f"evaluator output {printable(last[:80])!r} is not a number: {printable(where)}"
        ) from error
    if isinstance(parsed, dict):
        if "value" not in parsed:
            raise EvaluationError(f"evaluator JSON has no 'value' key: {printable(last[:80])!r}")
        parsed = parsed["value"]
    if isinstance(parsed, bool) or not isinstance(parsed, int | float):
        raise EvaluationError(
            f"evaluator output {printable(last[:80])!r} is not a number: {printable(where)}"
        )
    return check_value(parsed, f"evaluator {where!r}")
