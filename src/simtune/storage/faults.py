"""Fault injection for the crash tests and `benchmarks/attack_study.py`.

`SIMTUNE_FAULT=POINT` (or `POINT:kill`) makes the process SIGKILL itself when it reaches
`POINT`; `POINT:stop` makes it SIGSTOP itself there, so that a test can deliver any signal at
exactly that moment and then SIGCONT it. Unset (always, outside those tests) it does nothing.

Points:
    before-measurement: an evaluation returned its value to a runner (`study run`: the
        evaluator has exited, its guard has spooled its output) and nothing is stored yet.
    before-tell-commit: a tell's value was stored as a measurement (`study run`) and applied to
        the optimizer, and its transaction has not started: the window in which a kill used
        to cost a finished rollout.
"""

from __future__ import annotations

import os
import signal

VARIABLE = "SIMTUNE_FAULT"
POINTS = ("before-measurement", "before-tell-commit")
_ACTIONS = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP}


def reached(point: str) -> None:
    """Act on `$SIMTUNE_FAULT` if it names `point` (see the module docstring)."""
    spec = os.environ.get(VARIABLE)
    if not spec:
        return
    name, _, action = spec.partition(":")
    if name != point:
        return
    os.kill(os.getpid(), _ACTIONS.get(action or "kill", signal.SIGKILL))
