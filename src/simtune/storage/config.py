"""Study configuration files (TOML) for `simtune study create`.

    [study]
    method = "s-hci-gibo"            # a name in simtune.optimizers.METHOD_NAMES
    seed = 0
    budget = 20                      # real evaluations
    x0 = [0.5, 0.5]                  # or a number together with `dimension`
    dimension = 2                    # optional with a list x0 (then checked against it)
    bounds = [[0.0, 0.0], [1.0, 1.0]]  # optional (lower, upper); numbers apply to every entry
    direction = "maximize"           # optional: "maximize" (default) or "minimize"

    [optimizer]                      # the method's configuration (keyword arguments)
    lengthscale = 0.3
    outputscale = 1.0
    noise = 1e-4
    eta = 0.2

The [optimizer] table is checked against the method's configuration class (`cls.Config`, e.g.
:class:`~simtune.optimizers.gibo.HCIGIBOConfig`) when the file is loaded, so a key the method
does not read or an invalid value is reported then, with the file's name. See
`examples/robot_study.toml`.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from simtune.optimizers import METHOD_NAMES, METHODS, Optimizer, make_optimizer
from simtune.storage.checks import MAX_DIMENSION, MAX_INTEGER
from simtune.storage.errors import StudyConfigError

STUDY_KEYS = ("method", "seed", "budget", "dimension", "x0", "bounds", "direction")
# Optimizer arguments that describe the study, so they live in [study], not [optimizer].
STUDY_ARGUMENTS = ("x0", "bounds", "seed", "direction")


@dataclass(frozen=True)
class StudyConfig:
    """A validated study configuration.

    Attributes:
        method: optimizer registry name.
        budget: real evaluations.
        config: the optimizer's configuration: x0 and the method's keywords (bounds, seed and
            direction included), validated against the method's `Config` when loaded.
        path: the file it was read from.
    """

    method: str
    budget: int
    config: dict[str, Any]
    path: Path

    def build(self) -> Optimizer:
        """A fresh optimizer of this configuration (`make_optimizer(method, **config)`).

        Raises:
            StudyConfigError: the method rejects the configuration (the message names it).
        """
        try:
            return make_optimizer(self.method, **self.config)
        except (TypeError, ValueError) as error:
            raise _invalid(self.path, self.method, error) from error


def load_study_config(
    path: str | Path,
    *,
    method: str | None = None,
    seed: int | None = None,
    budget: int | None = None,
) -> StudyConfig:
    """Read and validate a study configuration; `method`, `seed`, `budget` override the file.

    Raises:
        StudyConfigError: the file is missing, not TOML, or has a missing or invalid setting.
    """
    path = Path(path)
    try:
        document = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as error:
        raise StudyConfigError(f"configuration file {path} does not exist") from error
    except (OSError, UnicodeDecodeError) as error:
        raise StudyConfigError(f"cannot read configuration file {path}: {error}") from error
    except tomllib.TOMLDecodeError as error:
        raise StudyConfigError(f"{path} is not valid TOML: {error}") from error
    unknown_tables = sorted(set(document) - {"study", "optimizer"})
    if unknown_tables:
        raise StudyConfigError(
            f"{path}: unknown top-level entries {unknown_tables} (expected [study] and [optimizer])"
        )
    study = _table(document, "study", path)
    optimizer = _table(document, "optimizer", path)
    unknown = sorted(set(study) - set(STUDY_KEYS))
    if unknown:
        raise StudyConfigError(f"{path}: unknown [study] keys {unknown}; allowed: {STUDY_KEYS}")
    misplaced = sorted(set(optimizer) & set(STUDY_ARGUMENTS))
    if misplaced:
        raise StudyConfigError(f"{path}: set {misplaced} in [study], not in [optimizer]")

    chosen = _method(study.get("method"), method, path)
    config: dict[str, Any] = dict(optimizer)
    config["x0"] = _x0(study, path)
    if "bounds" in study:
        config["bounds"] = _bounds(study["bounds"], len(config["x0"]), path)
    if "direction" in study:
        config["direction"] = study["direction"]
    config["seed"] = _non_negative(seed if seed is not None else study.get("seed", 0), "seed", path)
    if budget is None and "budget" not in study:
        raise StudyConfigError(f"{path}: [study] needs budget = N (real evaluations)")
    total = _non_negative(budget if budget is not None else study["budget"], "budget", path)
    _check_config(chosen, config, path)
    return StudyConfig(chosen, total, config, path)


def _check_config(method: str, config: Mapping[str, Any], path: Path) -> None:
    """Refuse keys the method does not read and invalid values (its `Config`'s checks)."""
    config_class: Any = METHODS[method].Config
    names = config_class.names()
    unknown = sorted(set(config) - {"x0", *names})
    if unknown:
        allowed = [name for name in names if name not in STUDY_ARGUMENTS]
        reasons = config_class.unused()
        why = "".join(f" ({name}: {reasons[name]})" for name in unknown if name in reasons)
        raise StudyConfigError(
            f"{path}: unknown [optimizer] keys {unknown} for method {method!r}{why}; allowed: "
            f"{allowed}"
        )
    try:
        config_class(**{name: value for name, value in config.items() if name != "x0"})
    except (TypeError, ValueError) as error:
        raise _invalid(path, method, error) from error


def _invalid(path: Path, method: str, error: Exception) -> StudyConfigError:
    # A missing argument is reported by whichever base class checks it
    # ("GIBO.__init__() missing ..."); name the method the user chose instead.
    reason = re.sub(r"\b[\w.]+\.__init__\(\)", "the method", str(error))
    if "argument" in reason:
        reason += " (set it in [optimizer])"
    return StudyConfigError(f"{path}: invalid settings for method {method!r}: {reason}")


def _table(document: Mapping[str, Any], name: str, path: Path) -> dict[str, Any]:
    table = document.get(name)
    if not isinstance(table, dict):
        raise StudyConfigError(f"{path}: missing [{name}] table")
    return dict(table)


def _method(in_file: Any, given: str | None, path: Path) -> str:
    if given is not None and in_file is not None and given != in_file:
        raise StudyConfigError(
            f"{path}: [study] method is {in_file!r} but --method {given!r} was given"
        )
    method = given if given is not None else in_file
    if method is None:
        raise StudyConfigError(f"{path}: no method (set [study] method or pass --method)")
    if method not in METHOD_NAMES:
        raise StudyConfigError(
            f"{path}: unknown method {method!r}; choose from {list(METHOD_NAMES)}"
        )
    return str(method)


def _x0(study: Mapping[str, Any], path: Path) -> list[float]:
    if "x0" not in study:
        raise StudyConfigError(f"{path}: [study] needs x0 (the start parameters)")
    x0, dimension = study["x0"], study.get("dimension")
    if dimension is not None and (
        isinstance(dimension, bool)
        or not isinstance(dimension, int)
        or not 1 <= dimension <= MAX_DIMENSION
    ):
        raise StudyConfigError(
            f"{path}: dimension must be an integer from 1 to {MAX_DIMENSION}, got {dimension!r}"
        )
    if _is_number(x0):
        if dimension is None:
            raise StudyConfigError(f"{path}: x0 = {x0!r} is a number; set dimension too")
        return [_float(x0, "x0", path)] * dimension
    if not isinstance(x0, list) or not x0 or not all(_is_number(x) for x in x0):
        raise StudyConfigError(f"{path}: x0 must be a list of numbers, got {x0!r}")
    if len(x0) > MAX_DIMENSION:
        raise StudyConfigError(
            f"{path}: x0 has {len(x0)} entries; a study accepts at most {MAX_DIMENSION}"
        )
    if dimension is not None and len(x0) != dimension:
        raise StudyConfigError(f"{path}: x0 has {len(x0)} entries but dimension = {dimension}")
    return [_float(x, "x0", path) for x in x0]


def _float(value: int | float, what: str, path: Path) -> float:
    """A TOML number as a float; an integer too large for one is refused, not a traceback."""
    try:
        return float(value)
    except OverflowError as error:
        raise StudyConfigError(
            f"{path}: {what} holds the integer {str(value)[:20]}... ({len(str(value))} digits), "
            "too large for a floating-point number"
        ) from error


def _bounds(bounds: Any, dimension: int, path: Path) -> list[Any]:
    valid = (
        isinstance(bounds, list)
        and len(bounds) == 2
        and all(
            _is_number(side) or (isinstance(side, list) and all(_is_number(x) for x in side))
            for side in bounds
        )
    )
    if not valid:
        raise StudyConfigError(
            f"{path}: bounds must be [lower, upper] (numbers or lists of numbers), got {bounds!r}"
        )
    for side, values in zip(("lower", "upper"), bounds, strict=True):
        for value in values if isinstance(values, list) else [values]:
            _float(value, f"the {side} bound", path)
        if isinstance(values, list) and len(values) != dimension:
            raise StudyConfigError(
                f"{path}: the {side} bound {values!r} has {len(values)} entries but x0 has "
                f"{dimension}; give {dimension} numbers, or one number for every entry"
            )
    return list(bounds)


def _non_negative(value: Any, name: str, path: Path) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_INTEGER:
        raise StudyConfigError(
            f"{path}: {name} must be an integer from 0 to {MAX_INTEGER}, got {value!r}"
        )
    return value


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
