"""The tuning scripts of the within-model benchmark, run as real subprocesses on a tiny budget."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def _run(*args: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    done = subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, env=env, timeout=600, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_tune_methods_runs_every_scale_caches_and_chooses_the_best(tmp_path: Path) -> None:
    from simtune.experiments.synthetic import TUNING_SCALES

    script = "benchmarks/tune_methods.py"
    common = ["--out", str(tmp_path), "--methods", "ars", "gibo", "--dims", "4"]
    tiny = [*common, "--functions", "2", "--budget", "6", "--workers", "2"]
    out = _run(script, *tiny)
    runs = 2 * len(TUNING_SCALES) * 2
    assert f"0 of {runs} runs cached; running {runs}" in out
    assert "4 settings x 2 held-out objectives (objective seed 1) x 6 evaluations" in out
    files = sorted(tmp_path.glob("*.json"))
    assert len(files) == runs
    # The choice is the best score recomputed from the cached curves (SA@6: the only point).
    chosen = {}
    for method in ("ars", "gibo"):
        scores = {}
        for scale in TUNING_SCALES:
            curves = [
                json.loads(f.read_text())["sa"]
                for f in files
                if f.name.startswith(f"{method}-d04-") and f"-x{scale:g}-" in f.name
            ]
            assert len(curves) == 2 and all(len(c) == 7 for c in curves)
            scores[scale] = float(np.mean([c[6] for c in curves]))
        best = max(scores.values())
        chosen[method] = min((s for s, v in scores.items() if v == best), key=lambda s: (s != 1, s))
    for method, scale in chosen.items():
        assert re.search(rf"'{method}': \{{4: {scale}\}}", out), (method, scale, out[-800:])
    # A second invocation runs nothing and prints the same choice.
    again = _run(script, *tiny)
    assert f"{runs} of {runs} runs cached; running 0" in again
    assert again.split("TUNED = {")[1] == out.split("TUNED = {")[1]


def test_tune_ars_prints_its_grid_and_the_effort() -> None:
    out = _run("benchmarks/tune_ars.py", "--dims", "4", "--functions", "1", "--budget", "6")
    assert "25 configurations x 1 held-out objectives (objective seed 1) x 6 evaluations" in out
    assert re.search(r"4: \(\d\.\d+, \d\.\d+\),", out)


def test_the_sim_to_real_rule_benchmark_runs_caches_and_tabulates(tmp_path: Path) -> None:
    """benchmarks/sim_to_real_rule.py on a tiny budget: one JSON per run with the gains, the
    simulator queries and their stop reasons; a second invocation reads the cache."""
    script = "benchmarks/sim_to_real_rule.py"
    args = ["--out", str(tmp_path), "--dims", "3", "--functions", "0", "--budget", "4"]
    out = _run(script, *args, "--variants", "hci", "beta=1", "price=0.1", "--workers", "2")
    files = sorted(p.name for p in tmp_path.glob("*.json"))
    assert files == ["beta=1-d3-f0.json", "hci-d3-f0.json", "price=0.1-d3-f0.json"]
    price = json.loads((tmp_path / "price=0.1-d3-f0.json").read_text())
    assert len(price["values"]) == 5 and price["n_sim"][-1] > 0
    assert set(price["stops"]) <= {"sim-to-real", "cap", "committed"}
    assert "| 3 | price=0.1 | 1 |" in out and "| 3 | hci | 1 |" in out
    mtimes = {p: p.stat().st_mtime_ns for p in tmp_path.glob("*.json")}
    assert _run(script, *args, "--variants", "hci", "beta=1", "price=0.1") == out
    assert {p: p.stat().st_mtime_ns for p in tmp_path.glob("*.json")} == mtimes
