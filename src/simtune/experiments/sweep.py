"""A resumable sweep of independent jobs, each writing one result file atomically.

Jobs are plain dictionaries handed to a top-level function (so process pools and Dask workers can
import it). A job's result is written to a temporary name and renamed into place, so a killed
sweep leaves only complete files; rerunning the same command skips them and retries failures.

Executors: in-process (`workers=1`), a local process pool (`workers>1`, spawn context so no
OpenMP state is forked), or a Dask distributed cluster (`dask_scheduler="tcp://host:port"`).
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import time
import traceback
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

ERROR_SUFFIX = ".error.json"


def write_json_atomic(path: Path, payload: Mapping[str, Any]) -> None:
    """Write `payload` as JSON to `path` via a temporary file in the same directory + rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "w") as stream:
            json.dump(payload, stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise


@dataclass
class SweepSummary:
    """Counts of a sweep run."""

    total: int
    skipped: int
    done: int = 0
    failed: int = 0
    seconds: float = 0.0
    failures: list[str] = field(default_factory=list)


def execute(
    runner: Callable[[dict[str, Any]], dict[str, Any]],
    job: dict[str, Any],
    path: str,
) -> dict[str, Any]:
    """Run one job and write its result (or its error) file; returns a status dictionary.

    Never raises for a failing job: the traceback goes to `<path minus .json>.error.json`.
    """
    import torch
    from threadpoolctl import threadpool_limits

    # Several jobs share a few cores: one thread each avoids oversubscription. BLAS too, for the
    # whole job (not only inside decisions): a multi-threaded BLAS sums in another order, so
    # with OPENBLAS_NUM_THREADS unset a job's numbers differed from the same job's under
    # OPENBLAS_NUM_THREADS=1 by ~1e-13, enough for two runs of a GP method to part at a
    # near-tie. With one thread everywhere a job's result does not depend on the environment.
    torch.set_num_threads(1)
    target = Path(path)
    error_path = target.with_name(target.name.removesuffix(".json") + ERROR_SUFFIX)
    start, cpu_start = time.perf_counter(), time.process_time()
    try:
        with threadpool_limits(limits=1):
            record = runner(job)
        record["wall_time"] = time.perf_counter() - start
        # CPU seconds of the worker process: what the job costs on any machine, however loaded
        # (exact for the local pool, one job per process at a time).
        record["cpu_seconds"] = time.process_time() - cpu_start
        write_json_atomic(target, record)
        if error_path.exists():
            error_path.unlink()
        return {"status": "ok", "path": path, "seconds": record["wall_time"]}
    except Exception as error:
        write_json_atomic(
            error_path,
            {
                "job": job,
                "error": f"{type(error).__name__}: {error}",
                "traceback": traceback.format_exc(),
            },
        )
        return {
            "status": "error",
            "path": path,
            "error": f"{type(error).__name__}: {error}",
            "seconds": time.perf_counter() - start,
        }


def _check_same_job(
    job: Mapping[str, Any],
    path: Path,
    canonical: Callable[[Mapping[str, Any]], Mapping[str, Any]] | None = None,
) -> None:
    """Refuse to count a result file that was written for a different job (comparing the stored
    job after `canonical`, if given)."""
    try:
        stored = json.loads(path.read_text()).get("job")
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"{path} exists but is not a readable result file: {error}") from error
    if canonical is not None and isinstance(stored, dict):
        try:
            stored = dict(canonical(stored))
        except ValueError as error:
            raise ValueError(f"{path} holds an unreadable job: {error}") from error
    if stored != dict(job):
        differences = {
            key: (stored.get(key) if isinstance(stored, dict) else None, job.get(key))
            for key in sorted(set(job) | set(stored or {}))
            if not isinstance(stored, dict) or stored.get(key) != job.get(key)
        }
        raise ValueError(
            f"{path} holds the result of another configuration (stored vs planned: "
            f"{differences}); use another output directory or delete it"
        )


def run_sweep(
    runner: Callable[[dict[str, Any]], dict[str, Any]],
    jobs: Iterable[tuple[dict[str, Any], Path]],
    *,
    workers: int = 1,
    dask_scheduler: str | None = None,
    progress: bool = True,
    canonical: Callable[[Mapping[str, Any]], Mapping[str, Any]] | None = None,
) -> SweepSummary:
    """Run every job whose result file does not exist yet.

    Args:
        runner: top-level function `job -> result record` (must be importable by workers).
        jobs: (job, result path) pairs.
        workers: local processes (1 runs in this process).
        dask_scheduler: address of a Dask scheduler; overrides `workers`.
        progress: show a progress bar (jobs done, failures, ETA) on stderr.
        canonical: maps the job stored in an existing result file to today's form before it is
            compared with the planned one (e.g. a renamed field), so that files written by an
            earlier version still count as finished.
    """
    jobs = list(jobs)
    for job, path in jobs:
        if path.exists():
            _check_same_job(job, path, canonical)
    pending = [(job, path) for job, path in jobs if not path.exists()]
    summary = SweepSummary(total=len(jobs), skipped=len(jobs) - len(pending))
    start = time.perf_counter()
    bar = _bar(len(pending), progress)

    def record(status: dict[str, Any]) -> None:
        if status["status"] == "ok":
            summary.done += 1
        else:
            summary.failed += 1
            summary.failures.append(f"{status['path']}: {status['error']}")
            logger.warning("job failed: %s: %s", status["path"], status["error"])
        if bar is not None:
            bar.update(1)
            bar.set_postfix(failed=summary.failed, refresh=False)

    try:
        if not pending:
            pass
        elif dask_scheduler is not None:
            _run_dask(runner, pending, dask_scheduler, record)
        elif workers > 1:
            with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
                futures = [pool.submit(execute, runner, job, str(path)) for job, path in pending]
                for future in as_completed(futures):
                    record(future.result())
        else:
            for job, path in pending:
                record(execute(runner, job, str(path)))
    finally:
        if bar is not None:
            bar.close()
    summary.seconds = time.perf_counter() - start
    return summary


def _run_dask(
    runner: Callable[[dict[str, Any]], dict[str, Any]],
    pending: list[tuple[dict[str, Any], Path]],
    address: str,
    record: Callable[[dict[str, Any]], None],
) -> None:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError as error:  # pragma: no cover - depends on the install
        raise RuntimeError(
            "--dask-scheduler needs dask[distributed]: pip install 'simtune[dask]'"
        ) from error
    with Client(address) as client:
        futures = client.map(
            execute,
            [runner] * len(pending),
            [job for job, _ in pending],
            [str(path) for _, path in pending],
            pure=False,
        )
        for future in dask_completed(futures):
            record(future.result())


def _bar(total: int, enabled: bool) -> Any:
    if not enabled or total == 0:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="job", dynamic_ncols=True)
