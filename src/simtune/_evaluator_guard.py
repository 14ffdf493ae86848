"""Guard process between simtune and an evaluator command; kills the evaluator with its runner.

Run by :class:`simtune.sources.CommandSource` as `python -I -S _evaluator_guard.py RUNNER_PID
COMMAND [REPORT_FD [QUERY_FILE [SPOOL]]]` (standard library only, so it starts in milliseconds
and never imports simtune). It

1. asks Linux to send it SIGTERM when its parent dies (`PR_SET_PDEATHSIG`), then checks that
   the parent is still RUNNER_PID (the runner may have died before the request took effect);
2. starts `sh -c COMMAND` in a new process group, itself with a parent-death SIGKILL, sharing
   the guard's stdin and stderr; the command's stdout passes through the guard, which forwards
   it to its own and keeps its tail (:data:`TAIL` bytes);
3. waits for the shell to exit (at once where Linux offers a pidfd), then SIGKILLs whatever is
   left in its process group (background children that would keep a rollout going or hold
   stdout open), and exits with the shell's status (dying of the same signal if the shell was
   killed); if the status is 0 it first writes the output's tail to SPOOL (atomically, and
   with the stop signals held back), so that a finished rollout's value survives a runner that
   is killed before it stored it (the next run reads it from there);
4. on SIGTERM, SIGHUP or SIGINT while the command runs, or as soon as its parent is gone
   (polled too, for systems without parent-death signals), SIGKILLs the whole evaluator group
   and exits;
5. writes `group PGID` to the file descriptor REPORT_FD before the command runs, and `done` once
   it has killed the group on any of its own ways out, so that a runner whose guard died
   without `done` (killed by the evaluator itself) kills the group instead; and removes
   QUERY_FILE on its way out (a runner killed by SIGKILL cannot).

On Linux the guard is also a child subreaper (`PR_SET_CHILD_SUBREAPER`): a descendant that left
the evaluator's process group (`setsid`, a double fork) and lost its parent is re-parented to
the guard instead of to init, so the guard still finds it (every process whose parent chain
leads to the guard, read from /proc) and SIGKILLs it with the group. Elsewhere only the group
is killed.

So a `kill -9` of `simtune study run` cannot leave a rollout running: the guard notices within
a poll interval and kills every process of the evaluator, grandchildren of the shell included.
"""

from __future__ import annotations

import ctypes
import os
import select
import signal
import subprocess
import sys
import time

PR_SET_PDEATHSIG = 1
PR_SET_CHILD_SUBREAPER = 36
POLL = 0.05
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)
#: Bytes of the command's stdout kept for SPOOL (simtune reads the value from the last line).
TAIL = 65536
#: Seconds to wait for the command's stdout to close after its group was killed.
DRAIN = 2.0


def _parent_death_signal(signum: int) -> None:
    """Ask the kernel to send `signum` when the parent dies (Linux only; no-op elsewhere)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signum, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - no prctl: the poll still works
        pass


def _become_subreaper() -> None:
    """Orphaned descendants are re-parented to this process (Linux 3.4+; no-op elsewhere)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - no prctl: the group is still killed
        pass


def _descendants(root: int) -> list[int]:
    """Every process whose parent chain leads to `root`, from /proc (empty without /proc)."""
    children: dict[int, list[int]] = {}
    try:
        entries = os.listdir("/proc")
    except OSError:
        return []
    for entry in entries:
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as stat:
                fields = stat.read()
        except OSError:  # gone meanwhile
            continue
        # "pid (comm) state ppid ...": comm may hold spaces and parentheses.
        rest = fields[fields.rfind(b")") + 1 :].split()
        if len(rest) > 1:
            children.setdefault(int(rest[1]), []).append(int(entry))
    found, queue = [], [root]
    while queue:
        for pid in children.get(queue.pop(), []):
            found.append(pid)
            queue.append(pid)
    return found


def _kill_group(pgid: int, exclude: int | None = None) -> None:
    """SIGKILL the evaluator's group, then (Linux) every remaining descendant of the guard."""
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    guard = os.getpid()
    for _ in range(20):  # a process may fork while it is being killed: repeat until none
        left = [pid for pid in _descendants(guard) if pid != exclude]
        if not left:
            return
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        for pid in left:  # reap the adopted ones (never the shell: its status is the result)
            try:
                os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:  # not our child: its own parent reaps it
                pass
        time.sleep(POLL / 5)


def _report(fd: int | None, line: str) -> None:
    """One line to the runner's report pipe (ignored if it is gone)."""
    if fd is None:
        return
    try:
        os.write(fd, line.encode() + b"\n")
    except OSError:
        pass


def _remove(path: str | None) -> None:
    if path:
        try:
            os.unlink(path)
        except OSError:
            pass


def _pidfd(pid: int) -> int | None:
    opener = getattr(os, "pidfd_open", None)
    if opener is None:
        return None
    try:
        return int(opener(pid))
    except OSError:  # kernels before 5.3
        return None


def _exited(shell: subprocess.Popen[bytes]) -> bool:
    """Whether the shell exited; where possible it is left unreaped (a zombie), so its PID,
    which is the group id, cannot be reused before the rest of the group is killed."""
    if hasattr(os, "waitid"):
        return os.waitid(os.P_PID, shell.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
    return shell.poll() is not None  # macOS: no waitid; the group id is freed a moment early


class _Output:
    """The command's stdout: forwarded to the guard's own (the runner's pipe), tail kept.

    Forwarding never blocks the guard: what the runner does not take at once (it is paused,
    say) waits in a buffer bounded like the tail (the runner keeps only the tail anyway).
    """

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.open = True
        self.tail = bytearray()
        self._pending = bytearray()
        self._forward = True
        try:
            os.set_blocking(1, False)
        except OSError:  # pragma: no cover - stdout is always simtune's pipe
            self._forward = False

    def read(self) -> None:
        try:
            chunk = os.read(self.fd, 65536)
        except BlockingIOError:
            return
        except OSError:
            chunk = b""
        if not chunk:
            self.open = False
            os.close(self.fd)
            return
        for buffer in (self.tail, self._pending):
            buffer += chunk
            if len(buffer) > TAIL:
                del buffer[: len(buffer) - TAIL]
        self.flush()

    def flush(self) -> None:
        while self._forward and self._pending:
            try:
                written = os.write(1, self._pending)
            except BlockingIOError:
                return
            except OSError:  # the runner is gone: keep only the tail
                self._forward = False
                return
            del self._pending[:written]

    @property
    def waiting(self) -> bool:
        """Output the runner has not taken yet."""
        return self._forward and bool(self._pending)

    def drain(self, timeout: float, runner: int) -> None:
        """Read to the end of the output (after the group was killed; for at most `timeout`
        seconds, in case an escaped process holds it), and forward it while the runner lives
        (however long it is paused: its value is in there)."""
        deadline = time.monotonic() + timeout
        while (self.open and time.monotonic() < deadline) or (
            self.waiting and os.getppid() == runner
        ):
            readers = [self.fd] if self.open else []
            writers = [1] if self.waiting else []
            ready = select.select(readers, writers, [], POLL)
            if ready[0]:
                self.read()
            if ready[1]:
                self.flush()
        if self.open:
            os.close(self.fd)
            self.open = False

    def save(self, path: str) -> None:
        """Write the tail to `path` atomically and durably (errors ignored: best effort)."""
        partial = f"{path}.partial"
        try:
            descriptor = os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(descriptor, bytes(self.tail))
                os.fsync(descriptor)
            finally:
                os.close(descriptor)
            os.replace(partial, path)
        except OSError:
            _remove(partial)


def main() -> int:  # noqa: C901 - one loop owns every stop and exit path of the guard
    runner, command = int(sys.argv[1]), sys.argv[2]
    report = int(sys.argv[3]) if len(sys.argv) > 3 and sys.argv[3] else None
    query_file = sys.argv[4] if len(sys.argv) > 4 and sys.argv[4] else None
    spool = sys.argv[5] if len(sys.argv) > 5 and sys.argv[5] else None
    _parent_death_signal(signal.SIGTERM)
    _become_subreaper()
    if os.getppid() != runner:  # the runner died before the request took effect
        _remove(query_file)
        return 125
    # Stop signals only set a flag (and wake the loop below through a pipe): the loop kills
    # the group while the command runs, and lets the guard finish once the command exited.
    stops: list[int] = []
    wake, waker = os.pipe()
    for descriptor in (wake, waker):
        os.set_blocking(descriptor, False)
    signal.set_wakeup_fd(waker)
    for signum in STOP_SIGNALS:
        signal.signal(signum, lambda signum, _frame: stops.append(signum))

    def in_child() -> None:  # the guard is single-threaded, so preexec_fn is safe here
        os.setpgid(0, 0)
        _parent_death_signal(signal.SIGKILL)
        if os.getppid() != guard:
            os._exit(125)
        # Reported before the command runs (preexec_fn runs before the descriptors are
        # closed), so that an evaluator which kills the guard at once still has a known group.
        _report(report, f"group {os.getpid()}")

    guard = os.getpid()
    output_end, output_start = os.pipe()
    shell = subprocess.Popen(["/bin/sh", "-c", command], preexec_fn=in_child, stdout=output_start)
    os.close(output_start)
    os.set_blocking(output_end, False)
    output = _Output(output_end)
    pidfd = _pidfd(shell.pid)
    while not _exited(shell):
        if stops or os.getppid() != runner:
            # The shell is killed directly too (it may have left its group) but reaped only
            # here, so that its status is its own: 0 means it exited on its own just before
            # the kill, having finished its rollout, whose value is then kept like any other.
            try:
                os.kill(shell.pid, signal.SIGKILL)
            except ProcessLookupError:  # pragma: no cover - unreaped, so it still exists
                pass
            _kill_group(shell.pid, exclude=shell.pid)
            if shell.wait() == 0 and spool is not None:
                output.drain(DRAIN, runner)
                output.save(spool)
            _report(report, "done")
            _remove(query_file)
            return 128 + stops[0] if stops else 125
        readers = [wake] + ([output.fd] if output.open else []) + ([pidfd] if pidfd else [])
        ready = select.select(readers, [1] if output.waiting else [], [], POLL)
        if output.open and output.fd in ready[0]:
            output.read()
        if ready[1]:
            output.flush()
        if wake in ready[0]:
            try:
                os.read(wake, 64)
            except BlockingIOError:
                pass
    _kill_group(shell.pid, exclude=shell.pid)
    output.drain(DRAIN, runner)
    status = shell.wait()
    if status == 0 and spool is not None:
        output.save(spool)
    _report(report, "done")
    _remove(query_file)
    if status < 0:
        signal.set_wakeup_fd(-1)
        for signum in STOP_SIGNALS:
            signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), -status)
        time.sleep(1)  # pragma: no cover - the signal ends the process
    return status


if __name__ == "__main__":
    sys.exit(main())
