"""Progress metrics shared by the experiments: running best, levels reached, tables.

Notation:
    v_k   value of the method's guess θ* after k counted (real) evaluations, k = 0 … B
    b_k = max_{j ≤ k} v_j                         the best iterate so far (docs/deviations.md Y5)
    SA_k = b_k / f_max                            solution accuracy (synthetic)
    N(y) = min{k : level_k ≥ y}, or B if never     evaluations needed to reach level y
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def running_best(values: Sequence[float], *, maximize: bool = True) -> np.ndarray:
    """b_k = max_{j ≤ k} v_j (or the running minimum)."""
    array = np.asarray(values, dtype=np.float64)
    return np.maximum.accumulate(array) if maximize else np.minimum.accumulate(array)


def evaluations_to_reach(curve: Sequence[float], level: float, cap: int | None = None) -> int:
    """N(y): the first k with curve[k] ≥ level, or `cap` (default len(curve) − 1) if never."""
    array = np.asarray(curve, dtype=np.float64)
    hits = np.flatnonzero(array >= level)
    if hits.size:
        return int(hits[0])
    return int(len(array) - 1 if cap is None else cap)


def load_records(directory: Path) -> list[dict[str, Any]]:
    """Every result record (`*.json`, not error files) under `directory`."""
    records = []
    for path in sorted(Path(directory).rglob("*.json")):
        if path.name.endswith(".error.json"):
            continue
        with path.open() as stream:
            records.append(json.load(stream))
    return records


def write_table(rows: Sequence[Mapping[str, Any]], csv_path: Path, markdown_path: Path) -> None:
    """Write rows (dictionaries with the same keys) as CSV and as a Markdown table."""
    if not rows:
        raise ValueError("no rows to write: no results found")
    columns = list(rows[0])
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    with csv_path.open("w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    markdown_path.write_text(markdown_table(rows))


def markdown_table(rows: Sequence[Mapping[str, Any]], digits: int = 3) -> str:
    """Rows as a GitHub Markdown table (floats with `digits` decimals; None and non-finite as –)."""
    columns = list(rows[0])

    def cell(value: Any) -> str:
        if value is None:
            return "–"
        if isinstance(value, float):
            return "–" if not np.isfinite(value) else f"{value:.{digits}f}"
        return str(value)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(row[c]) for c in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"
