"""The loop/source seam: layers import downward, the source rule, and the ask/tell protocol.

Oracles: the import statements of the modules themselves (parsed with `ast`), the optimizer's own
record of what it asked (`optimizer.history`), and an in-memory run of the same seed.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import simtune
from simtune import GIBO, SHCIGIBO, optimize
from simtune.loop import (
    AskTell,
    Result,
    RetryPolicy,
    RunOptions,
    check_source_names,
    run_loop,
)
from simtune.sources import CommandSource, QuerySource, Source, call_source

SRC = Path(simtune.__file__).parent
#: What sits above the loop and the sources (see the README's "Architecture").
ABOVE = ("simtune.storage", "simtune.tasks", "simtune.experiments", "simtune.plots", "simtune.cli")


def bowl(theta: np.ndarray) -> float:
    return float(-np.sum((theta - 0.3) ** 2))


def bowl_sim(theta: np.ndarray) -> float:
    return bowl(theta) + 0.1 * float(np.sin(3 * theta[0]))


def _gibo() -> GIBO:
    return GIBO(np.zeros(2), lengthscale=0.4, seed=0)


def _shci() -> SHCIGIBO:
    return SHCIGIBO(
        np.zeros(2), lengthscale=0.4, sim_lengthscale=0.4, sim_outputscale=0.2, beta=0.2, seed=0
    )


def _imported(path: Path) -> set[str]:
    """Every module an `import` statement anywhere in `path` names (function bodies too)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module is not None:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


@pytest.mark.parametrize("module", ["loop.py", "sources.py"])
def test_the_loop_and_the_sources_import_nothing_above_them(module: str) -> None:
    imported = _imported(SRC / module)
    assert "simtune.loop" in _imported(SRC / "storage" / "study.py")  # the parser sees imports
    upward = sorted(name for name in imported if name.startswith(ABOVE))
    assert upward == [], f"{module} imports {upward}"


def test_importing_the_loop_loads_no_storage() -> None:
    code = (
        "import sys, simtune.loop; "
        "print(','.join(m for m in sys.modules if m.startswith('simtune.storage')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_a_plain_callable_gets_theta_and_a_source_gets_the_query() -> None:
    thetas, queries = [], []

    class Robot:
        def evaluate(self, query):
            queries.append(query)
            return bowl(query.theta)

    def sim(theta):
        thetas.append(theta)
        return bowl_sim(theta)

    optimizer = _shci()
    result = optimize(optimizer, Robot(), sim=sim, budget=4)
    asked = [query for query, _ in optimizer.history]
    assert queries == [q for q in asked if q.source == "real"]  # the very queries asked
    assert [q.id for q in queries] == [e.id for e in result.history if e.source == "real"]
    assert len(thetas) == result.n_sim > 0
    for theta, query in zip(thetas, [q for q in asked if q.source == "sim"], strict=True):
        assert isinstance(theta, np.ndarray)
        np.testing.assert_array_equal(theta, query.theta)


def test_query_sources_and_theta_callables_run_identically() -> None:
    plain = optimize(_shci(), bowl, sim=bowl_sim, budget=4)
    wrapped = optimize(
        _shci(),
        QuerySource(lambda query: bowl(query.theta)),
        sim=QuerySource(lambda query: bowl_sim(query.theta)),
        budget=4,
    )
    assert [e.to_dict() for e in wrapped.history] == [e.to_dict() for e in plain.history]


def test_evaluate_wins_over_call_for_an_object_with_both() -> None:
    class Both:
        def __call__(self, theta):
            raise AssertionError("called with theta")

        def evaluate(self, query):
            return float(query.id)

    query = _gibo().ask()
    assert isinstance(Both(), Source)
    assert not isinstance(bowl, Source)
    assert call_source(Both(), query) == float(query.id)
    assert call_source(bowl, query) == bowl(query.theta)


def test_optimizer_and_study_implement_the_ask_tell_protocol(tmp_path: Path) -> None:
    from simtune.storage import Study

    optimizer = _gibo()
    assert isinstance(optimizer, AskTell)
    with Study.create(tmp_path / "s.sqlite3", "p", _gibo(), budget=3) as study:
        assert isinstance(study, AskTell)
        # The same loop drives either, with the same queries and values.
        stored = Result(study.theta, optimizer=study.optimizer)
        run_loop(study, {"real": bowl}, stored, RunOptions(budget=3))
    memory = Result(optimizer.theta, optimizer=optimizer)
    run_loop(optimizer, {"real": bowl}, memory, RunOptions(budget=3))
    assert [e.to_dict() for e in stored.history] == [e.to_dict() for e in memory.history]
    np.testing.assert_array_equal(stored.theta, memory.theta)


def test_a_failed_query_is_retried_in_place() -> None:
    calls = []

    def flaky(query):
        calls.append(query)
        if len(calls) in (2, 3):
            raise RuntimeError("sensor glitch")
        return bowl(query.theta)

    failures = []
    optimizer = _gibo()
    result = Result(optimizer.theta, optimizer=optimizer)
    policy = RetryPolicy(record=True, retries=2, on_failure=lambda *a: failures.append(a))
    run_loop(optimizer, {"real": QuerySource(flaky)}, result, RunOptions(budget=3), policy)
    assert result.n_real == 3
    # Recorded failures: the same point under a new id, one attempt more each time.
    assert [q.attempt for q in calls] == [0, 0, 1, 2, 0]
    assert [q.id for q in calls[1:4]] == [1, 2, 3]
    for retry in calls[2:4]:
        np.testing.assert_array_equal(retry.theta, calls[1].theta)
    assert [(q.id, reason, again) for q, reason, again in failures] == [
        (1, "RuntimeError: sensor glitch", True),
        (2, "RuntimeError: sensor glitch", True),
    ]


def test_without_recording_a_retry_evaluates_the_same_pending_query() -> None:
    calls = []

    def flaky(query):
        calls.append(query)
        if len(calls) == 1:
            raise RuntimeError("once")
        return bowl(query.theta)

    optimizer = _gibo()
    result = Result(optimizer.theta, optimizer=optimizer)
    policy = RetryPolicy(record=False, retries=1)
    run_loop(optimizer, {"real": QuerySource(flaky)}, result, RunOptions(budget=1), policy)
    assert calls[0] is calls[1]
    assert result.history[0].id == calls[0].id == 0


def test_retries_are_counted_in_a_row_and_then_the_loop_stops() -> None:
    def broken(theta):
        raise RuntimeError("e-stop")

    failures = []
    optimizer = _gibo()
    result = Result(optimizer.theta, optimizer=optimizer)
    policy = RetryPolicy(retries=1, on_failure=lambda *a: failures.append(a[2]))
    with pytest.raises(simtune.EvaluationError, match="source 'real' at query 1 raised") as info:
        run_loop(optimizer, {"real": broken}, result, RunOptions(budget=2), policy)
    assert failures == [True, False]
    assert info.value.result is result and result.n_real == 0


@pytest.mark.parametrize("retries", [-1, 1.5, True])
def test_a_bad_retry_count_is_refused(retries) -> None:
    with pytest.raises(ValueError, match="retries must be a non-negative integer"):
        RetryPolicy(retries=retries)


def test_the_source_name_check_names_the_owner_and_the_remedy() -> None:
    with pytest.raises(ValueError, match=r"queries sources \['sim'\] but no command.*; pass it"):
        check_source_names(("real", "sim"), ["real"], owner="x", what="command", hint="pass it")
    with pytest.raises(ValueError, match=r"sources \['gazebo'\] are not known.*x never queries"):
        check_source_names(("real",), ["real", "gazebo"], owner="x")
    check_source_names(("real", "sim"), ["sim", "real"], owner="x")


def test_a_command_source_sends_the_whole_query(tmp_path: Path) -> None:
    received = tmp_path / "query.json"
    script = tmp_path / "echo.py"
    body = ["import sys", f"open({str(received)!r}, 'w').write(sys.stdin.read())", "print(1.5)"]
    script.write_text("\n".join(body) + "\n", encoding="utf-8")
    command = CommandSource(f"{sys.executable} {script}")
    query = _gibo().ask()
    assert command.evaluate(query, study="pole") == 1.5
    sent = json.loads(received.read_text(encoding="utf-8"))
    assert list(sent) == ["theta", "id", "source", "update", "role", "attempt", "study"]
    assert sent == {**query.to_dict(), "study": "pole"}
    # Called with θ, it sends θ and the given keywords only (the earlier wire format).
    assert command(np.array([0.25, 0.5])) == 1.5
    assert json.loads(received.read_text(encoding="utf-8")) == {"theta": [0.25, 0.5]}
