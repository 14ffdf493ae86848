"""The repeated attack on the study store (issue 29), as a script anyone can rerun.

    python benchmarks/attack_study.py --rounds 80 --seed 1 --json results/attack.json

Each round starts a real `simtune study run` on a d = 2 study (HCI-GIBO and S-HCI-GIBO, half
the rounds each) whose evaluator is a deterministic script that logs `start`, a `tick` every
50 ms and `end` (just before it prints its value) with its PID; every fourth query it also
leaves grandchildren behind that escaped its process group (a `setsid` sleep and a
double-forked one). The round then attacks the runner in one of these ways (chosen at
random):

    random    SIGKILL, SIGTERM, SIGHUP or SIGINT at a random moment (a tenth of them doubled
              within 50 ms), start-up and replay included
    rollout   the same signals while an evaluator runs
    printed   a signal the moment an evaluator logged `end` (it has printed its value and exits
              at once): between its value and the commit
    commit    a signal while the runner is held (SIGSTOP, `SIMTUNE_FAULT=before-tell-commit:stop`)
              after the optimizer took the value and before the tell's transaction, then SIGCONT
    paused    SIGSTOP of the runner during a rollout, its heartbeat aged past the stale limit,
              a second runner started; then SIGCONT and a signal
    tell      `study tell NAME ID VALUE` from another terminal during rollout ID, then (half the
              time) `study tell NAME ID --failed REASON`, else a signal
    stop      `simtune study stop NAME` during a rollout

After every round it checks that no evaluator (nor an escaped grandchild) is alive and that no
stored evaluation changed; at the end one uninterrupted run finishes each study, and the told
values and θ* are compared with an in-memory run of the same seed. It prints (and with --json
writes) the counts the issue asks to be 0.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import simtune
from simtune.storage import Study

X0 = [0.5, 0.5]
BOUNDS = ([0.0, 0.0], [1.0, 1.0])
HCI = {"lengthscale": 0.3, "outputscale": 1.0, "noise": 1e-4, "eta": 0.2, "alpha": 0.95}
SIM = {"sim_lengthscale": 0.3, "sim_outputscale": 0.05, "beta": 0.5}
METHODS = ("hci-gibo", "s-hci-gibo")
SIGNALS = (signal.SIGKILL, signal.SIGTERM, signal.SIGHUP, signal.SIGINT)
KINDS = {
    "random": 0.25,
    "rollout": 0.2,
    "printed": 0.15,
    "commit": 0.15,
    "paused": 0.08,
    "tell": 0.09,
    "stop": 0.08,
}
#: The sleep duration of the escaped grandchildren: unique, so they are found by command line.
ESCAPE = "987.654321"
OPERATOR = "operator e-stop (attack)"
#: Seconds of the rollouts during which another terminal acts (tell, stop, second runner).
LONG_ROLLOUT = 20.0

EVALUATOR = """
import json, math, os, subprocess, sys, time
query = json.load(sys.stdin)
log, seconds, escape = sys.argv[1], float(sys.argv[2]), sys.argv[3]

def record(event, **extra):
    line = {"event": event, "pid": os.getpid(), "study": query["study"], "id": query["id"],
            "source": query["source"], "t": time.time(), **extra}
    with open(log, "a") as handle:
        handle.write(json.dumps(line) + "\\n")

record("start", theta=query["theta"])
if query["id"] % 4 == 1:  # grandchildren that leave the process group
    subprocess.Popen(["setsid", "sleep", escape], stdin=subprocess.DEVNULL,
                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    if os.fork() == 0:
        if os.fork() == 0:
            os.setsid()
            os.execvp("sleep", ["sleep", escape])
        os._exit(0)
    os.wait()
deadline = time.monotonic() + seconds
while time.monotonic() < deadline:
    record("tick")
    time.sleep(0.05)
x, y = query["theta"]
value = -((x - 0.7) ** 2 + 2.0 * (y - 0.3) ** 2) + 0.05 * math.sin(3.0 * x)
if query["source"] != "real":
    value += 0.03 * math.cos(4.0 * y)
print(repr(value), flush=True)
record("end", value=value)  # the value is printed; the rollout is over
os._exit(0)
"""


def objective(theta: np.ndarray) -> float:
    x, y = float(theta[0]), float(theta[1])
    return -((x - 0.7) ** 2 + 2.0 * (y - 0.3) ** 2) + 0.05 * math.sin(3.0 * x)


def simulator(theta: np.ndarray) -> float:
    return objective(theta) + 0.03 * math.cos(4.0 * float(theta[1]))


def make(method: str) -> simtune.Optimizer:
    if method == "hci-gibo":
        return simtune.HCIGIBO(X0, bounds=BOUNDS, seed=3, **HCI)
    return simtune.SHCIGIBO(X0, bounds=BOUNDS, seed=3, **HCI, **SIM)


@dataclass
class Figures:
    """What the attack counts (every count but the kills and rounds should be 0)."""

    rounds: Counter[str] = field(default_factory=Counter)
    signals: Counter[str] = field(default_factory=Counter)
    doubled: int = 0
    lost_evaluations: int = 0
    duplicated_evaluations: int = 0
    rerun_after_value_printed: int = 0
    rerun_after_value_printed_by_kind: Counter[str] = field(default_factory=Counter)
    operator_failed_after_value_printed: int = 0
    concurrent_rollouts: int = 0
    evaluators_alive_after_run: int = 0
    second_runner_accepted: int = 0
    concurrent_tell_accepted: int = 0
    operator_stop_not_reaching_runner: int = 0
    runners_hung: int = 0
    unexpected_exits: list[str] = field(default_factory=list)
    equal_to_uninterrupted_run: dict[str, bool] = field(default_factory=dict)
    rollouts: int = 0
    measured_values_told_on_resume: int = 0
    spooled_values_used: int = 0
    seconds: float = 0.0
    #: Per round: the study, the attack, the signals sent and the queries that printed a value.
    round_log: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            key: dict(value) if isinstance(value, Counter) else value
            for key, value in self.__dict__.items()
        }


class Attack:
    def __init__(self, workdir: Path, rng: random.Random, rollout: float) -> None:
        self.workdir, self.rng, self.rollout = workdir, rng, rollout
        self.log = workdir / "rollouts.log"
        self.script = workdir / "evaluator.py"
        self.script.write_text(EVALUATOR)
        self.figures = Figures()
        self.stored: dict[tuple[str, int], tuple[str, float | None]] = {}
        #: The kind of round in which each rollout printed its value.
        self.printed_kind: dict[tuple[str, int], str] = {}
        self.trials: dict[str, dict[int, Any]] = {}
        self._sent: list[str] = []
        self._exits: list[Any] = []
        self._alive: list[str] = []

    # ------------------------------------------------------------------ processes
    def command(self, path: Path, name: str, rollout: float | None = None) -> list[str]:
        seconds = self.rollout if rollout is None else rollout
        evaluator = f"{sys.executable} {self.script} {self.log} {seconds} {ESCAPE}"
        command = [
            sys.executable, "-m", "simtune", "study", "run", name, "--storage", str(path),
            "--real-cmd", evaluator,
        ]  # fmt: skip
        return command + (["--sim-cmd", evaluator] if "s-hci" in name else [])

    def launch(
        self,
        path: Path,
        name: str,
        env: dict[str, str] | None = None,
        rollout: float | None = None,
    ) -> Any:
        return subprocess.Popen(
            self.command(path, name, rollout),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
            preexec_fn=_default_signals,
        )

    def cli(self, *args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "simtune", "study", *args],
            capture_output=True,
            text=True,
            timeout=120,
        )

    def records(self) -> list[dict[str, Any]]:
        if not self.log.exists():
            return []
        lines = self.log.read_text().splitlines()
        return [json.loads(line) for line in lines if line.endswith("}")]

    def wait_for_record(self, runner: Any, event: str, after: float, limit: float = 60) -> bool:
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline:
            if runner.poll() is not None:
                return False
            if any(r["event"] == event and r["t"] > after for r in self.records()):
                return True
            time.sleep(0.01)
        return False

    def signal(self, runner: Any, signum: int) -> None:
        self._count(signum)
        try:
            runner.send_signal(signum)
            if signum != signal.SIGKILL and self.rng.random() < 0.1:
                time.sleep(self.rng.uniform(0.0, 0.05))
                second = self.rng.choice(SIGNALS)
                runner.send_signal(second)
                self._count(second)
                self.figures.doubled += 1
        except ProcessLookupError:
            pass

    def _count(self, signum: int) -> None:
        name = signal.Signals(signum).name
        self.figures.signals[name] += 1
        self._sent.append(name)

    def finish(self, runner: Any, *, expected: tuple[int, ...] | None = None) -> str:
        try:
            _, stderr = runner.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            self.figures.runners_hung += 1
            self._exits.append(f"hung in state {_state(runner.pid)}")
            runner.kill()
            _, stderr = runner.communicate()
        self._exits.append(runner.returncode)
        if expected is not None and runner.returncode not in expected:
            self.figures.unexpected_exits.append(f"{runner.returncode}: {stderr.strip()[-300:]}")
        self._count_recoveries(stderr or "")
        return stderr or ""

    def _count_recoveries(self, stderr: str) -> None:
        self.figures.measured_values_told_on_resume += stderr.count("telling that value")
        self.figures.spooled_values_used += stderr.count("using that value instead")

    # ------------------------------------------------------------------ rounds
    def round(self, path: Path, name: str, kind: str) -> None:
        self.figures.rounds[kind] += 1
        self._sent, self._exits, self._alive = [], [], []
        began = time.time()
        try:
            self._round(path, name, kind)
        finally:
            self._label(kind)
            printed = [r["id"] for r in self.records() if r["event"] == "end" and r["t"] >= began]
            self.figures.round_log.append(
                {
                    "study": name,
                    "kind": kind,
                    "signals": self._sent,
                    "printed": printed,
                    "exits": self._exits,
                    "alive": self._alive,
                }
            )

    def _round(self, path: Path, name: str, kind: str) -> None:
        began = time.time()
        signum = self.rng.choice(SIGNALS)
        if kind == "commit":
            runner = self.launch(path, name, {"SIMTUNE_FAULT": "before-tell-commit:stop"})
            deadline = time.monotonic() + 90
            while _state(runner.pid) != "T" and runner.poll() is None:
                if time.monotonic() > deadline:
                    break
                time.sleep(0.005)
            self.signal(runner, signum)
            _continue(runner)
        elif kind == "random":
            runner = self.launch(path, name)
            time.sleep(self.rng.uniform(0.3, 4.0))
            self.signal(runner, signum)
        elif kind == "rollout":
            runner = self.launch(path, name)
            if self.wait_for_record(runner, "start", began):
                time.sleep(self.rng.uniform(0.0, self.rollout))
            self.signal(runner, signum)
        elif kind == "printed":
            runner = self.launch(path, name)
            self.wait_for_record(runner, "end", began)
            self.signal(runner, signum)
        elif kind == "paused":
            # Long rollouts in the rounds that act from other terminals (a CLI command takes
            # seconds to start): they land while the rollout runs.
            runner = self.launch(path, name, rollout=LONG_ROLLOUT)
            if self.wait_for_record(runner, "start", began):
                runner.send_signal(signal.SIGSTOP)
                _age_heartbeat(path, 120.0)  # as after a pause of two minutes
                second = self.launch(path, name)
                stderr = self.finish(second)
                if second.returncode != 1 or "already being run by PID" not in stderr:
                    self.figures.second_runner_accepted += 1
                runner.send_signal(signal.SIGCONT)
                time.sleep(self.rng.uniform(0.0, 1.0))
            self.signal(runner, signum)
            _continue(runner)
        elif kind == "tell":
            runner = self.launch(path, name, rollout=LONG_ROLLOUT)
            if self.wait_for_record(runner, "start", began):
                query = [r for r in self.records() if r["event"] == "start"][-1]["id"]
                told = self.cli("tell", name, str(query), "0.123", "--storage", str(path))
                if told.returncode == 0:
                    self.figures.concurrent_tell_accepted += 1
                elif "being run by PID" not in told.stderr:
                    self.figures.unexpected_exits.append(f"tell: {told.stderr.strip()[-200:]}")
                if self.rng.random() < 0.5:
                    query = [r for r in self.records() if r["event"] == "start"][-1]["id"]
                    failed = self.cli(
                        "tell", name, str(query), "--failed", OPERATOR, "--storage", str(path)
                    )
                    self._check_stopped(runner, failed)
                    return self._after(path, name)
            self.signal(runner, signum)
        else:  # stop
            runner = self.launch(path, name, rollout=LONG_ROLLOUT)
            if self.wait_for_record(runner, "start", began):
                stopped = self.cli("stop", name, "--reason", OPERATOR, "--storage", str(path))
                self._check_stopped(runner, stopped)
                return self._after(path, name)
            self.signal(runner, signum)
        self.finish(runner)
        self._after(path, name)

    def _label(self, kind: str) -> None:
        for record in self.records():
            if record["event"] == "end":
                self.printed_kind.setdefault((record["study"], record["id"]), kind)

    def _check_stopped(self, runner: Any, command: subprocess.CompletedProcess[str]) -> None:
        stderr = self.finish(runner)
        # Exit 4: the runner recorded the stop; 0: it had just finished its budget.
        if command.returncode != 0 or runner.returncode not in (0, 4):
            self.figures.operator_stop_not_reaching_runner += 1
            self.figures.unexpected_exits.append(
                f"stop {command.returncode} {command.stderr.strip()[-200:]} / runner "
                f"{runner.returncode} {stderr.strip()[-200:]}"
            )

    def _after(self, path: Path, name: str) -> None:
        """After a round: nothing of the evaluator alive, no stored evaluation changed."""
        alive = _wait_gone(str(self.script), ESCAPE)
        self.figures.evaluators_alive_after_run += len(alive)
        for pid in alive:
            self._alive.append(_cmdline(pid))
            _kill(pid)
        with Study.load(path, name) as study:
            now = {(name, t.id): (t.state, t.value) for t in study.trials if t.state != "pending"}
        for key, outcome in self.stored.items():
            if key[0] == name and now.get(key) != outcome:
                self.figures.lost_evaluations += 1
                self.figures.unexpected_exits.append(f"changed: {key} {outcome} -> {now.get(key)}")
        self.stored.update(now)

    # ------------------------------------------------------------------ figures
    def conclude(self, studies: list[tuple[Path, str, str, int]]) -> None:
        figures = self.figures
        for path, name, method, budget in studies:
            final = subprocess.run(self.command(path, name), capture_output=True, text=True)
            if final.returncode != 0:
                figures.unexpected_exits.append(f"final run {name}: {final.stderr[-300:]}")
            self._count_recoveries(final.stderr)
            self._after(path, name)
            connection = sqlite3.connect(path)
            figures.duplicated_evaluations += len(
                connection.execute(
                    "SELECT query_id FROM events WHERE kind != 'ask' AND retracted_at IS NULL "
                    "GROUP BY study_id, query_id HAVING COUNT(*) > 1"
                ).fetchall()
            )
            connection.close()
            optimizer = make(method)
            sims = {"sim": simulator} if optimizer.simulator_names else {}
            expected = simtune.optimize(optimizer, objective, budget=budget, **sims)
            with Study.load(path, name) as study:
                told = [
                    (t.source, tuple(t.theta_run.tolist()), t.value)
                    for t in study.trials
                    if t.state == "told" and t.theta_run is not None
                ]
                reference = [(e.source, tuple(e.theta.tolist()), e.value) for e in expected.history]
                figures.equal_to_uninterrupted_run[name] = told == reference and bool(
                    np.array_equal(study.theta, expected.theta)
                )
                extra = Counter(told) - Counter(reference)
                figures.duplicated_evaluations += sum(extra.values())
                self.trials[name] = {t.id: t for t in study.trials}
        self._label("final run")

    def rollout_figures(self) -> None:
        """Reruns of rollouts whose value had been printed, and rollouts that overlapped,
        over the whole log."""
        figures = self.figures
        records = self.records()
        figures.rollouts = sum(r["event"] == "start" for r in records)
        by_pid: dict[int, list[float]] = {}
        for record in records:
            by_pid.setdefault(record["pid"], []).append(record["t"])
        intervals = sorted((min(ts), max(ts)) for ts in by_pid.values())
        latest = -math.inf
        for begin, end in intervals:
            figures.concurrent_rollouts += begin < latest
            latest = max(latest, end)
        printed: dict[tuple[str, int], float] = {}
        for record in records:
            key = (record["study"], record["id"])
            if record["event"] == "end":
                printed.setdefault(key, record["t"])
            elif record["event"] == "start" and key in printed:
                figures.rerun_after_value_printed += 1
                kind = self.printed_kind.get(key, "?")
                figures.rerun_after_value_printed_by_kind[kind] += 1
        for (study, query), _ in printed.items():
            trial = self.trials.get(study, {}).get(query)
            if trial is not None and trial.state == "failed":
                if trial.reason == OPERATOR:
                    figures.operator_failed_after_value_printed += 1
                else:
                    figures.rerun_after_value_printed += 1
                    figures.rerun_after_value_printed_by_kind["failed after value"] += 1


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_bytes().rsplit(b")", 1)[1].split()[0].decode()
    except OSError:
        return "?"


def _default_signals() -> None:
    """In the runner: the signal dispositions of a terminal's process, whatever this script
    inherited (under `nohup` SIGHUP is ignored, in a background job SIGINT)."""
    for signum in (signal.SIGINT, signal.SIGHUP, signal.SIGTERM):
        signal.signal(signum, signal.SIG_DFL)


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
    except OSError:
        return f"PID {pid} (gone)"


def _continue(runner: Any) -> None:
    try:
        runner.send_signal(signal.SIGCONT)
    except ProcessLookupError:
        pass


def _age_heartbeat(path: Path, seconds: float) -> None:
    connection = sqlite3.connect(path, timeout=30)
    with connection:
        connection.execute("UPDATE leases SET heartbeat = heartbeat - ?", (seconds,))
    connection.close()


def _matching(*markers: str) -> list[int]:
    """PIDs of live (not zombie) processes whose command line holds one of `markers`."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = (entry / "stat").read_bytes().rsplit(b")", 1)[1].split()[0]
        except OSError:
            continue
        if state not in (b"Z", b"X") and any(marker in cmdline for marker in markers):
            found.append(int(entry.name))
    return found


def _wait_gone(*markers: str, grace: float = 5.0) -> list[int]:
    deadline = time.monotonic() + grace
    while True:
        alive = _matching(*markers)
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.05)


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=8, help="attack rounds (default 8)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--methods",
        nargs="+",
        default=["hci-gibo", "s-hci-gibo"],
        choices=["hci-gibo", "s-hci-gibo"],
    )
    parser.add_argument(
        "--kinds", nargs="+", default=list(KINDS), choices=list(KINDS), help="attacks to draw from"
    )
    parser.add_argument("--rollout", type=float, default=0.3, help="seconds per rollout")
    parser.add_argument("--workdir", help="keep the store and logs here (default: a temp dir)")
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args(argv)
    if not Path("/proc/self/stat").exists():
        parser.error("the attack reads process states from /proc (Linux)")
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as scratch:
        workdir = Path(args.workdir or scratch)
        workdir.mkdir(parents=True, exist_ok=True)
        attack = Attack(workdir, random.Random(args.seed), args.rollout)
        per_method = max(1, args.rounds // len(args.methods))
        studies = []
        for method in args.methods:
            path, name = workdir / f"{method}.sqlite3", f"attack-{method}"
            budget = 2 * per_method + 6
            Study.create(path, name, make(method), budget=budget).close()
            studies.append((path, name, method, budget))
        kinds, weights = args.kinds, [KINDS[kind] for kind in args.kinds]
        for path, name, _, _ in studies:
            for index in range(per_method):
                kind = attack.rng.choices(kinds, weights)[0]
                attack.round(path, name, kind)
                print(f"{name} round {index + 1}/{per_method}: {kind}", flush=True)
        attack.conclude(studies)
        attack.rollout_figures()
        attack.figures.seconds = round(time.monotonic() - started, 1)
        figures = attack.figures.to_dict()
    print(json.dumps(figures, indent=2))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(figures, indent=2) + "\n")
    zero = (
        "lost_evaluations",
        "duplicated_evaluations",
        "rerun_after_value_printed",
        "concurrent_rollouts",
        "evaluators_alive_after_run",
        "second_runner_accepted",
        "concurrent_tell_accepted",
        "operator_stop_not_reaching_runner",
        "runners_hung",
    )
    failed = [key for key in zero if figures[key]]
    same = figures["equal_to_uninterrupted_run"]
    failed += [f"{name} differs from the uninterrupted run" for name in same if not same[name]]
    if failed:
        print("NOT ZERO: " + ", ".join(failed), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
