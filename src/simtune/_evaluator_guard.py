"""Guard process between simtune and an evaluator command; kills the evaluator with its runner.

Run by :class:`simtune.sources.CommandSource` as `python -I -S _evaluator_guard.py RUNNER_PID
COMMAND [REPORT_FD [QUERY_FILE]]` (standard library only, so it starts in milliseconds and never
imports simtune). It

1. asks Linux to send it SIGTERM when its parent dies (`PR_SET_PDEATHSIG`), then checks that
   the parent is still RUNNER_PID (the runner may have died before the request took effect);
2. starts `sh -c COMMAND` in a new process group, itself with a parent-death SIGKILL, sharing
   the guard's stdin, stdout and stderr;
3. waits for the shell to exit, then SIGKILLs whatever is left in its process group (background
   children that would keep a rollout going or hold stdout open), and exits with the shell's
   status (dying of the same signal if the shell was killed);
4. on SIGTERM, SIGHUP or SIGINT, or as soon as its parent is gone (polled too, for systems
   without parent-death signals), SIGKILLs the whole evaluator group and exits;
5. writes `group PGID` to the file descriptor REPORT_FD once the shell runs, and `done` once it
   has killed the group on any of its own ways out, so that a runner whose guard died without
   `done` (killed by the evaluator itself) kills the group instead; and removes QUERY_FILE on
   its way out (a runner killed by SIGKILL cannot).

The shell's exit is noticed at once where Linux offers a pidfd (`os.pidfd_open`), so the value
reaches the runner without a poll interval's delay; the parent is still polled.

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


def _wait_a_moment(pidfd: int | None) -> None:
    """Sleep one poll interval, or less if the shell exits meanwhile (its pidfd is readable)."""
    if pidfd is None:
        time.sleep(POLL)
        return
    try:
        select.select([pidfd], [], [], POLL)
    except (OSError, ValueError):
        time.sleep(POLL)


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


def main() -> int:
    runner, command = int(sys.argv[1]), sys.argv[2]
    report = int(sys.argv[3]) if len(sys.argv) > 3 and sys.argv[3] else None
    query_file = sys.argv[4] if len(sys.argv) > 4 else None
    _parent_death_signal(signal.SIGTERM)
    _become_subreaper()
    if os.getppid() != runner:  # the runner died before the request took effect
        _remove(query_file)
        return 125
    child: list[int] = []

    def stop(signum: int, _frame: object) -> None:
        if child:
            _kill_group(child[0])
        _report(report, "done")
        _remove(query_file)
        os._exit(128 + signum)

    for signum in STOP_SIGNALS:
        signal.signal(signum, stop)

    def in_child() -> None:  # the guard is single-threaded, so preexec_fn is safe here
        os.setpgid(0, 0)
        _parent_death_signal(signal.SIGKILL)
        if os.getppid() != guard:
            os._exit(125)
        # Reported before the command runs (preexec_fn runs before the descriptors are
        # closed), so that an evaluator which kills the guard at once still has a known group.
        _report(report, f"group {os.getpid()}")

    guard = os.getpid()
    shell = subprocess.Popen(["/bin/sh", "-c", command], preexec_fn=in_child)
    child.append(shell.pid)
    pidfd = _pidfd(shell.pid)
    while not _exited(shell):
        if os.getppid() != runner:
            _kill_group(shell.pid)
            _report(report, "done")
            _remove(query_file)
            return 125
        _wait_a_moment(pidfd)
    _kill_group(shell.pid, exclude=shell.pid)
    _report(report, "done")
    _remove(query_file)
    status = shell.wait()
    if status < 0:
        for signum in STOP_SIGNALS:
            signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), -status)
        time.sleep(1)  # pragma: no cover - the signal ends the process
    return status


if __name__ == "__main__":
    sys.exit(main())
