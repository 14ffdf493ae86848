"""What a study accepts: names, budgets, optimizers it can store and rebuild exactly, values."""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from simtune.errors import EvaluationError, InvalidValueError, OutOfBoundsError, ShapeError
from simtune.optimizers.base import Optimizer, Query
from simtune.sources import QuerySource, Source, SourceLike, call_source, check_value
from simtune.storage.errors import ConfigMismatchError
from simtune.storage.records import StudyHeader, dumps
from simtune.storage.versions import readable_config

_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.:/+@=-]{0,199}")


def check_name(name: str) -> None:
    """Refuse a study name that is empty, too long or awkward on a command line."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValueError(
            f"study name must be 1-200 letters, digits or '_.:/+@=-' (not starting with a "
            f"symbol), got {name!r}"
        )


#: Largest budget or seed a store holds (SQLite integers are signed 64-bit).
MAX_INTEGER = 2**63 - 1


def check_budget(budget: int | None) -> int | None:
    """`budget` as an int (None: unlimited); refuses negative, huge or non-integer values."""
    if budget is None:
        return None
    if (
        isinstance(budget, bool)
        or not isinstance(budget, int | np.integer)
        or not 0 <= budget <= MAX_INTEGER
    ):
        raise ValueError(
            f"budget must be an integer from 0 to {MAX_INTEGER} or None, got {budget!r}"
        )
    return int(budget)


def check_seed(seed: int) -> int:
    """`seed` if a store can hold it (0 to 2**63 - 1)."""
    if not 0 <= seed <= MAX_INTEGER:
        raise ValueError(f"seed must be an integer from 0 to {MAX_INTEGER}, got {seed!r}")
    return seed


def normalized(value: Any, what: str) -> Any:
    """`value` after a JSON round trip (what the store will hand back)."""
    try:
        return json.loads(dumps(value))
    except (TypeError, ValueError) as error:
        raise ValueError(f"{what} must be JSON-serializable without NaN/inf: {error}") from error


def describe(optimizer: Optimizer) -> tuple[str, dict[str, Any]]:
    """(method, JSON configuration) of an optimizer a study can store and rebuild exactly."""
    cls = type(optimizer)
    from simtune.optimizers import METHODS, make_optimizer  # torch: only here

    if METHODS.get(cls.method) is not cls:
        raise ValueError(
            f"{cls.__name__} is not a registered optimizer (simtune.optimizers.METHODS has "
            f"{list(METHODS)}); a study rebuilds its optimizer by method name"
        )
    config = normalized(optimizer.config(), f"the configuration of {cls.__name__}")
    rebuilt = normalized(make_optimizer(cls.method, **config).config(), "the rebuilt configuration")
    if rebuilt != config:
        keys = sorted(key for key in config if rebuilt.get(key) != config[key])
        raise ValueError(
            f"make_optimizer({cls.method!r}, **config()) does not reproduce the configuration "
            f"of {cls.__name__} (differs in {keys}), so the study could not be resumed exactly"
        )
    return cls.method, config


def check_fresh(optimizer: Optimizer) -> None:
    """Refuse an optimizer that was already asked or told (a study replays from scratch)."""
    if optimizer.history or optimizer.ask().id != 0:
        raise ValueError(
            f"{type(optimizer).__name__} has already been asked or told "
            f"({len(optimizer.history)} evaluations); a study needs a fresh optimizer"
        )


def check_matches(header: StudyHeader, optimizer: Optimizer, path: Path) -> None:
    """Refuse to resume a study with an optimizer of another method or configuration, or one
    written by a simtune this one does not continue (:mod:`simtune.storage.versions`)."""
    readable_config(header)
    cls = type(optimizer)
    if cls.method != header.method:
        raise ConfigMismatchError(
            f"study {header.name!r} in {path} uses {header.method} ({header.optimizer_class}), "
            f"not {cls.method} ({cls.__name__}); refusing to resume it with this optimizer"
        )
    given = normalized(optimizer.config(), f"the configuration of {cls.__name__}")
    stored = header.config
    differences = [
        f"{key}: stored {_shown(stored, key)}, given {_shown(given, key)}"
        for key in sorted(set(stored) | set(given))
        if key not in stored or key not in given or stored[key] != given[key]
    ]
    if differences:
        raise ConfigMismatchError(
            f"study {header.name!r} in {path} was created with a different configuration; "
            f"refusing to resume it with this optimizer ({'; '.join(differences)}). Pass the "
            "stored configuration or use another study name"
        )


def _shown(config: Mapping[str, Any], key: str) -> str:
    return repr(config[key]) if key in config else "(absent)"


#: Largest |value| a study accepts. The models square values and differences of values
#: (likelihoods, standardization, acquisition terms); below 1e100 such products stay below
#: 1e200, far from the float64 overflow at 1.8e308 even summed over many evaluations, while
#: 1e308 overflows at the first square (measured: replay fails with a non-finite mean).
MAX_ABS_VALUE = 1e100
#: Largest |θ entry| a study accepts. Kernels square θ distances scaled by the lengthscale;
#: 1e155 already overflows and breaks the Cholesky factorization (measured). Some methods fail
#: far below this limit; those failures are caught by telling the optimizer before the event
#: is committed (see `Study.tell`).
MAX_ABS_THETA = 1e100


#: Most parameters a study accepts. GIBO's models hold `d x d` and `n d x n d` matrices; at
#: 10 000 parameters a single `d x d` float64 matrix is 800 MB already, so a larger dimension
#: is a mistake in the configuration (100 000 000 used to end in a MemoryError traceback).
MAX_DIMENSION = 10_000


def check_start(optimizer: Optimizer) -> None:
    """Refuse a study whose every tell would be refused: more than :data:`MAX_DIMENSION`
    parameters, or a start point or bound beyond the θ range a tell accepts.

    Raises:
        ShapeError: too many parameters.
        OutOfBoundsError: an entry of x0 or of the bounds beyond +-:data:`MAX_ABS_THETA`.
    """
    x0 = np.asarray(optimizer.x0, dtype=float)
    if x0.size > MAX_DIMENSION:
        raise ShapeError(
            f"a study accepts at most {MAX_DIMENSION} parameters, got {x0.size}; nothing was "
            "created"
        )
    named = [("x0", x0)]
    if optimizer.bounds is not None:
        named += [("lower bound", optimizer.bounds[0]), ("upper bound", optimizer.bounds[1])]
    for what, array in named:
        too_large = np.flatnonzero(~(np.abs(np.asarray(array, dtype=float)) <= MAX_ABS_THETA))
        if too_large.size:
            raise OutOfBoundsError(
                f"{what} has entries beyond +-{MAX_ABS_THETA:g} at indices "
                f"{too_large[:10].tolist()} ({np.asarray(array)[too_large[:10]].tolist()}): "
                "every tell of such a study would be refused (larger parameters overflow the "
                "model's float64 arithmetic); rescale the parameters. Nothing was created"
            )


def check_magnitudes(query_id: int, value: float, theta: Any) -> None:
    """Refuse a value or θ whose size would overflow the model's float64 arithmetic.

    Raises:
        InvalidValueError: |value| > :data:`MAX_ABS_VALUE`.
        OutOfBoundsError: an entry of θ has magnitude above :data:`MAX_ABS_THETA`.
    """
    if abs(value) > MAX_ABS_VALUE:
        raise InvalidValueError(
            f"value for query {query_id} is {value!r}, beyond the accepted range "
            f"[-{MAX_ABS_VALUE:g}, {MAX_ABS_VALUE:g}] (larger magnitudes overflow the model's "
            "float64 arithmetic); rescale the objective. Nothing was written"
        )
    array = np.asarray(theta, dtype=float)
    too_large = np.flatnonzero(np.abs(array) > MAX_ABS_THETA)
    if too_large.size:
        raise OutOfBoundsError(
            f"theta for query {query_id} has entries beyond +-{MAX_ABS_THETA:g} at indices "
            f"{too_large.tolist()} ({array[too_large].tolist()}); such parameters overflow the "
            "model's float64 arithmetic. Nothing was written"
        )


def check_range(value: float, where: str) -> float:
    """`value`, or an `EvaluationError` (a stored failure) if a study could not use it."""
    if abs(value) > MAX_ABS_VALUE:
        raise EvaluationError(
            f"{where} returned {value!r}, beyond the accepted range +-{MAX_ABS_VALUE:g} "
            "(larger magnitudes overflow the model's float64 arithmetic; rescale the objective)"
        )
    return value


def checked_source(source: SourceLike, name: str) -> Source:
    """`source` returning only values a study accepts (others raise `EvaluationError`)."""
    where = f"source {name!r}"

    def evaluate(query: Query) -> float:
        return check_range(check_value(call_source(source, query), where), where)

    return QuerySource(evaluate)
