"""Spool files: a finished rollout's output, kept until `study run` has stored its value.

Between an evaluator's exit and the commit of its value as a measurement, the value exists only
in the runner's memory; a runner killed in those milliseconds would lose a finished rollout.
So the evaluator's guard writes the tail of the command's stdout to a spool file in the
temporary directory once the command exited with status 0 (before the runner has even read
it), and a later run of the study that finds the file for its pending query reads the value
from it instead of running the rollout again (:class:`simtune.storage.run.run_study`).

A spool file is named after the store, the study and the query (id, source and θ), so it can
only stand for that query while it is pending; the run removes the study's spool files of
earlier queries before each rollout and all of them when it ends, and `undo` and `delete`
remove them too (a query made pending again by `undo` must not get its old value back).
"""

from __future__ import annotations

import hashlib
import tempfile
from pathlib import Path

import numpy as np

from simtune.optimizers.base import Query
from simtune.storage.records import StudyHeader

PREFIX = "simtune-value-"


def _study_key(path: str | Path, header: StudyHeader) -> str:
    text = f"{Path(path).resolve()}|{header.study_id}|{header.created_at}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def spool_path(path: str | Path, header: StudyHeader, query: Query) -> Path:
    """The spool file of `query` of the study `header` in the store at `path`."""
    digest = hashlib.sha256(f"{query.id}|{query.source}|".encode())
    digest.update(np.asarray(query.theta, dtype="<f8").tobytes())
    name = f"{PREFIX}{_study_key(path, header)}-{query.id}-{digest.hexdigest()[:16]}.out"
    return Path(tempfile.gettempdir()) / name


def remove_spools(path: str | Path, header: StudyHeader) -> list[Path]:
    """Remove every spool file of the study (and half-written ones); returns those removed."""
    prefix = f"{PREFIX}{_study_key(path, header)}-"
    folder = Path(tempfile.gettempdir())
    removed: list[Path] = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    for entry in entries:
        if entry.name.startswith(prefix):
            try:
                entry.unlink()
                removed.append(entry)
            except OSError:
                continue
    return removed
