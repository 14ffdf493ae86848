"""Several processes on one store: one query told twice, one study shared, studies side by side,
and a long optimizer update that must not hold the file's write lock.

Each worker is a separate Python process that loads the study, reports "ready", and waits for
a go-file, so the processes really overlap.
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from study_helpers import assert_same_theta, history, make_hci, reference, told

from simtune.storage import Study

HERE = Path(__file__).parent

PRELUDE = """
import json, sys, time
from pathlib import Path
sys.path.insert(0, {here!r})
from simtune.storage import Study
from simtune.errors import AlreadyToldError
from simtune.storage.errors import BudgetExhaustedError
from robot_stub import objective
from study_helpers import evaluate, make_hci
import simtune
go = Path({go!r})
"""

TELL_ONCE = """
study = Study.load({path!r}, "s")
print("ready", flush=True)
while not go.exists():
    time.sleep(0.001)
try:
    study.tell({query_id}, {value!r})
    print(json.dumps({{"told": {value!r}}}))
except AlreadyToldError as error:
    print(json.dumps({{"refused": str(error)}}))
"""

SHARE = """
study = Study.load({path!r}, "s")
print("ready", flush=True)
while not go.exists():
    time.sleep(0.001)
told = lost = 0
while True:
    try:
        query = study.ask()
    except BudgetExhaustedError:
        break
    value = evaluate(query)
    time.sleep(0.05)
    try:
        study.tell(query, value)
        told += 1
    except AlreadyToldError:
        lost += 1
print(json.dumps({{"told": told, "lost": lost}}))
"""

SIDE_BY_SIDE = """
optimizer = make_hci(seed={seed})
print("ready", flush=True)
while not go.exists():
    time.sleep(0.001)
result = simtune.optimize(optimizer, lambda t: objective(t.tolist()), budget={budget},
                          storage={path!r}, study="trial-{seed}")
print(json.dumps({{"theta": result.theta.tolist()}}))
"""

# A tell whose optimizer update takes 3 s (the time a GP fit on hundreds of points takes): it
# touches `updating` when the update starts. The wrapper only delays the real update.
SLOW_TELL = """
study = Study.load({path!r}, {name!r})
print("ready", flush=True)
while not go.exists():
    time.sleep(0.001)
query_id = {query_id!r}
query = study.ask() if query_id is None else query_id
update = study.optimizer.tell
def slow(*args, **keywords):
    Path({updating!r}).touch()
    time.sleep(3.0)
    return update(*args, **keywords)
study.optimizer.tell = slow
try:
    study.tell(query, 1.0)
    print(json.dumps({{"told": 1.0}}))
except AlreadyToldError as error:
    print(json.dumps({{"refused": str(error)}}))
"""

# While the other process is inside its update: ask and tell (study `name`), giving up on a
# lock after 1 s.
QUICK_TELL = """
study = Study.load({path!r}, {name!r}, timeout=1.0)
print("ready", flush=True)
while not Path({updating!r}).exists():
    time.sleep(0.001)
start = time.perf_counter()
query_id = {query_id!r}
query = study.ask() if query_id is None else query_id
study.tell(query, 2.0)
print(json.dumps({{"seconds": time.perf_counter() - start}}))
"""


def test_a_long_update_in_one_study_does_not_lock_the_others_out(tmp_path):
    """A tell used to update its optimizer inside the file's write transaction, so a long
    update (a prior fit at d = 60 took more than 30 s) made every other study in the same
    file fail with DatabaseLockedError."""
    path = tmp_path / "s.sqlite3"
    updating = str(tmp_path / "updating")
    for name in ("slow", "quick"):
        Study.create(path, name, make_hci()).close()
    slow, quick = _together(
        tmp_path,
        [
            SLOW_TELL.format(path=str(path), name="slow", query_id=None, updating=updating),
            QUICK_TELL.format(path=str(path), name="quick", query_id=None, updating=updating),
        ],
    )
    assert slow == {"told": 1.0}
    assert quick["seconds"] < 2.5  # it did not wait for the 3 s update
    for name, value in (("slow", 1.0), ("quick", 2.0)):
        with Study.load(path, name, snapshots=False) as replayed, Study.load(path, name) as fast:
            assert [trial.value for trial in replayed.trials if trial.state == "told"] == [value]
            assert_same_theta(fast.theta, replayed.theta)
            assert fast.snapshot_note.startswith("restored")


def test_a_tell_overtaken_during_its_update_is_refused_and_writes_nothing(tmp_path):
    """The other process tells the same query while this one is updating: this one must see
    that the file moved on, and then refuse as if it had come second."""
    path = tmp_path / "s.sqlite3"
    updating = str(tmp_path / "updating")
    with Study.create(path, "s", make_hci()) as study:
        query = study.ask()
    slow, quick = _together(
        tmp_path,
        [
            SLOW_TELL.format(path=str(path), name="s", query_id=query.id, updating=updating),
            QUICK_TELL.format(path=str(path), name="s", query_id=query.id, updating=updating),
        ],
    )
    assert quick["seconds"] < 2.5  # told while the other process was still updating
    assert f"query {query.id} was already told" in slow["refused"]
    connection = sqlite3.connect(path)
    tells = connection.execute("SELECT query_id, value FROM events WHERE kind = 'tell'").fetchall()
    connection.close()
    assert tells == [(query.id, 2.0)]
    expected = make_hci()
    expected.tell(expected.ask().id, 2.0)
    with Study.load(path, "s") as loaded:
        assert_same_theta(loaded.theta, expected.theta)
        assert loaded.optimizer.ask().id == expected.ask().id


def test_two_processes_telling_the_same_query_one_wins_one_is_refused(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "s", make_hci()) as study:
        query = study.ask()
    outputs = _together(
        tmp_path,
        [TELL_ONCE.format(path=str(path), query_id=query.id, value=value) for value in (1.0, 2.0)],
    )
    winners = [out["told"] for out in outputs if "told" in out]
    refused = [out["refused"] for out in outputs if "refused" in out]
    assert len(winners) == 1 and len(refused) == 1, outputs
    assert f"query {query.id} was already told" in refused[0]
    connection = sqlite3.connect(path)
    tells = connection.execute("SELECT query_id, value FROM events WHERE kind = 'tell'").fetchall()
    connection.close()
    assert tells == [(query.id, winners[0])]


def test_two_processes_sharing_one_study_tell_every_query_once(tmp_path):
    budget = 10
    path = tmp_path / "s.sqlite3"
    Study.create(path, "s", make_hci(), budget=budget).close()
    outputs = _together(tmp_path, [SHARE.format(path=str(path))] * 2)
    assert sum(out["told"] for out in outputs) == budget
    assert sum(out["lost"] for out in outputs) >= 1  # they really competed for queries
    expected = reference(make_hci, budget)
    with Study.load(path, "s") as study:
        assert told(study) == history(expected)
        assert_same_theta(study.theta, expected.theta)


def test_studies_written_side_by_side_by_two_processes(tmp_path):
    budget = 8
    path = tmp_path / "trials.sqlite3"
    outputs = _together(
        tmp_path, [SIDE_BY_SIDE.format(path=str(path), seed=seed, budget=budget) for seed in (1, 2)]
    )
    for seed, out in zip((1, 2), outputs, strict=True):
        expected = reference(lambda seed=seed: make_hci(seed=seed), budget)
        assert_same_theta(out["theta"], expected.theta)
        with Study.load(path, f"trial-{seed}") as study:
            assert told(study) == history(expected)


def _together(tmp_path, bodies, timeout=180):
    """Start one process per body, release them at once, return their JSON outputs."""
    go = tmp_path / "go"
    processes = []
    for body in bodies:
        code = PRELUDE.format(here=str(HERE), go=str(go)) + textwrap.dedent(body)
        processes.append(
            subprocess.Popen(
                [sys.executable, "-c", code],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
    for process in processes:
        line = process.stdout.readline().strip()
        assert line == "ready", process.stderr.read()
    time.sleep(0.05)
    go.touch()
    outputs = []
    for process in processes:
        out, err = process.communicate(timeout=timeout)
        assert process.returncode == 0, err
        outputs.append(json.loads(out.strip().splitlines()[-1]))
    return outputs
