"""Ask/tell machinery shared by every optimizer.

An optimizer is written as a generator *routine* that yields a :class:`Query` whenever it needs
an evaluation and receives the :class:`Observation` back, so the algorithm reads top to bottom
like the paper's pseudocode while the caller stays in control of every evaluation:

    def _routine(self):
        while True:
            observation = yield self._query(self.theta, "real", role="incumbent")
            ...

`ask()` returns the pending query (the same one until it is told, so a query asked before a
crash is re-issued unchanged); `tell()` validates everything *before* the routine sees the value,
so a rejected tell leaves the optimizer exactly as it was. Internally every routine maximizes:
with `direction="minimize"` the told values are negated on the way in.
"""

from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from collections.abc import Generator, Mapping
from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any, ClassVar, Self

import numpy as np

from simtune.errors import (
    AlreadyToldError,
    InvalidValueError,
    OutOfBoundsError,
    ShapeError,
    UnknownQueryError,
)
from simtune.threads import decision_threads

DIRECTIONS = ("maximize", "minimize")


@dataclass(frozen=True, eq=False)
class Query:
    """One evaluation the optimizer asks for.

    Attributes:
        id: unique, increasing integer id.
        theta: `d` float64 parameters to evaluate (a read-only array).
        source: information source, "real" or a simulator name.
        update: index of the policy update this query belongs to (0-based).
        role: "incumbent" (the current guess θ*), "query" (a design point) or a baseline's own
            label such as "perturbation" or "sample".
        attempt: 0 for the first issue of this point, k after k failures.
    """

    id: int
    theta: np.ndarray
    source: str = "real"
    update: int = 0
    role: str = "query"
    attempt: int = 0

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Query):
            return NotImplemented
        return (
            self.id == other.id
            and self.source == other.source
            and self.update == other.update
            and self.role == other.role
            and self.attempt == other.attempt
            and np.array_equal(self.theta, other.theta)
        )

    def __hash__(self) -> int:
        return hash((self.id, self.source, self.update, self.role))

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable form."""
        return {
            "id": self.id,
            "theta": self.theta.tolist(),
            "source": self.source,
            "update": self.update,
            "role": self.role,
            "attempt": self.attempt,
        }


@dataclass(frozen=True)
class Observation:
    """A told query: the query, the value in the routine's maximize convention, the θ run."""

    query: Query
    value: float
    theta: np.ndarray = field(repr=False)


Routine = Generator[Query, Observation, None]


def as_vector(value: Any, dim: int | None, name: str) -> np.ndarray:
    """`value` as a finite float64 vector of length `dim` (any length if `dim` is None)."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    array = np.array(value, dtype=np.float64).reshape(-1) if np.ndim(value) <= 1 else None
    if array is None or (dim is not None and array.shape[0] != dim):
        shape = np.shape(value)
        raise ShapeError(f"{name} must be a vector of length {dim}, got shape {shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite entries: {array.tolist()}")
    return array


def check_bounds(bounds: Any, dim: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Validated `(lower, upper)` pair of `d` vectors, or None."""
    if bounds is None:
        return None
    try:
        lower, upper = bounds
    except (TypeError, ValueError) as error:
        raise ShapeError(f"bounds must be a (lower, upper) pair, got {bounds!r}") from error
    lower = as_vector(lower, None, "lower bound")
    upper = as_vector(upper, None, "upper bound")
    if lower.shape[0] == 1:
        lower = np.full(dim, lower[0])
    if upper.shape[0] == 1:
        upper = np.full(dim, upper[0])
    if lower.shape[0] != dim or upper.shape[0] != dim:
        raise ShapeError(
            f"bounds must have {dim} entries each, got {lower.shape} and {upper.shape}"
        )
    if np.any(lower >= upper):
        bad = np.flatnonzero(lower >= upper).tolist()
        raise ValueError(f"lower bound must be below upper bound; violated at indices {bad}")
    return lower, upper


def jsonable(value: Any) -> Any:
    """Configuration value converted to plain JSON types (arrays to lists)."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if hasattr(value, "to_dict"):
        return value.to_dict()
    return value


def check_direction(direction: Any) -> None:
    """Refuse a `direction` other than "maximize" or "minimize"."""
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")


def check_seed(seed: Any) -> None:
    """Refuse a seed that is not a non-negative integer."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")


@dataclass(frozen=True, kw_only=True)
class OptimizerConfig:
    """Base of the per-method configurations: a frozen dataclass of the keyword arguments.

    A subclass lists a method's keyword arguments (everything but `x0`) as fields, with the
    constructor's defaults, and refuses invalid values in `__post_init__`, so a configuration
    that exists is one the method accepts (up to checks that need `x0`, such as shapes).

    A configuration holds only what its method reads: a subclass that inherits a keyword its
    method never uses redeclares it with :func:`unused`, which takes it out of the constructor
    (and out of `config()`), and a call that passes it is refused with the reason.
    """

    def arguments(self) -> dict[str, Any]:
        """The keyword arguments, by name in field order (what `config()` stores after x0)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.init}

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The keyword arguments this configuration holds, in order."""
        return tuple(f.name for f in fields(cls) if f.init)

    @classmethod
    def unused(cls) -> dict[str, str]:
        """The inherited keywords this method does not read (refused), with the reason."""
        return {f.name: f.metadata[UNUSED] for f in fields(cls) if UNUSED in f.metadata}

    @classmethod
    def signature(cls) -> inspect.Signature:
        """The constructor signature of a method with this configuration: `(x0, *, fields)`."""
        parameters = [inspect.Parameter("x0", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
        for f in fields(cls):
            if not f.init:
                continue
            default = inspect.Parameter.empty if f.default is MISSING else f.default
            parameters.append(
                inspect.Parameter(
                    f.name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=f.type
                )
            )
        return inspect.Signature(parameters, return_annotation=None)

    @classmethod
    def of_keywords(cls, caller: str, keywords: Mapping[str, Any], method: str = "") -> Self:
        """The configuration of constructor `keywords`, refused as Python refuses a bad call.

        Args:
            caller: the constructor called (a class name), named in messages.
            keywords: the keyword arguments (x0 excluded).
            method: its registry name, also named in messages ("": none).

        Raises:
            TypeError: For a keyword that is not a field (or one the method does not read: the
                message gives the reason), or a missing required one; the message names the
                keyword, the method and the keywords it takes.
        """
        names = cls.names()
        unknown = [name for name in keywords if name not in names]
        taker = f"method {method!r}" if method else "it"
        if unknown:
            reasons = cls.unused()
            why = "".join(f" ({name}: {reasons[name]})" for name in unknown if name in reasons)
            raise TypeError(
                f"{caller}() got unexpected keyword arguments {unknown}{why}; {taker} takes x0 "
                f"and {list(names)}"
            )
        required = [
            f.name
            for f in fields(cls)
            if f.init and f.default is MISSING and f.default_factory is MISSING
        ]
        missing = [name for name in required if name not in keywords]
        if missing:
            raise TypeError(f"{caller}() missing required keyword arguments {missing}")
        return cls(**keywords)


UNUSED = "simtune.unused"


def unused(default: Any, reason: str) -> Any:
    """A field of a parent configuration that this method does not read (`reason`: why).

    Redeclaring an inherited field as `name: type = unused(default, "...")` keeps its place and
    value for the parent's code but removes it from the constructor, the signature and the
    stored configuration; passing it is a `TypeError` that gives `reason`.
    """
    return field(default=default, init=False, repr=False, compare=False, metadata={UNUSED: reason})


class Optimizer(ABC):
    """Base class: validation, ids, the pending query, and the routine driver.

    A method declares its keyword arguments once, as the fields of its configuration class
    (`Config`, a frozen :class:`OptimizerConfig`); the constructor `cls(x0, **config)` makes
    the configuration from them (refusing a keyword the method does not read) and calls
    `_start(x0, config)`, which a method implements: it calls `_setup(...)` (this class's
    state, which keeps `config`: what a study stores and replays), then sets up its own state.
    `inspect.signature(cls)` (and so `help(cls)`) shows the keywords with their defaults,
    generated from `Config`. A method also implements `_routine()` and the `theta` property.
    By registry name, :func:`simtune.optimizers.make_optimizer` calls the constructor.
    """

    method: ClassVar[str] = ""
    #: What `Query.update` counts: "policy update" (a step of θ*, after several queries: the
    #: GIBO family, ARS) or "iteration" (one model fit and one query: the GP baselines).
    update_unit: ClassVar[str] = "policy update"
    #: The method's configuration class (None: the method has none yet).
    Config: ClassVar[type[OptimizerConfig] | None] = None
    #: Sources this optimizer may ask for, besides "real".
    simulator_names: tuple[str, ...] = ()
    #: What `inspect.signature(cls)` shows (set by `__init_subclass__`; declared for typing).
    __signature__: ClassVar[inspect.Signature | None]
    #: The validated configuration (a `type(self).Config`; a method declares it narrower).
    _config: OptimizerConfig

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        # The constructor's signature is the configuration's fields (None: a class with its own
        # `__init__`, or without configuration, is inspected as written).
        own_init = "__init__" in cls.__dict__
        cls.__signature__ = None if own_init or cls.Config is None else cls.Config.signature()

    def __init__(self, x0: Any, **config: Any) -> None:
        """The optimizer of start point `x0` and the keyword arguments of `type(self).Config`."""
        config_class = type(self).Config
        if config_class is None:
            raise TypeError(f"{type(self).__name__} has no configuration class (Config)")
        name = type(self).__name__
        self._start(x0, config_class.of_keywords(name, config, type(self).method))

    def _start(self, x0: Any, config: OptimizerConfig) -> None:
        """Set the optimizer up from `x0` and its validated `config` (`_setup` first).

        `config` is always a `type(self).Config` (`__init__` makes it), so an override keeps
        this signature and reads `self._config`, declared with its own configuration class.
        """
        raise NotImplementedError(f"{type(self).__name__} does not implement _start")

    def _setup(self, x0: Any, config: OptimizerConfig) -> None:
        """The state every optimizer has: x0, its `bounds`, `direction` and `seed` (fields of
        `config`, where the method has them), ids, and `config` itself (with x0 as given: what
        `config()` returns)."""
        bounds = getattr(config, "bounds", None)
        direction = getattr(config, "direction", "maximize")
        seed = getattr(config, "seed", 0)
        self.x0 = as_vector(x0, None, "x0")
        self.dim = self.x0.shape[0]
        self.bounds = check_bounds(bounds, self.dim)
        if self.bounds is not None:
            lower, upper = self.bounds
            outside = np.flatnonzero((self.x0 < lower) | (self.x0 > upper))
            if outside.size:
                raise OutOfBoundsError(
                    f"x0 lies outside the bounds at indices {outside.tolist()}: "
                    f"x0 = {self.x0[outside].tolist()}, lower = {lower[outside].tolist()}, "
                    f"upper = {upper[outside].tolist()}"
                )
        check_direction(direction)
        self.direction = direction
        self._sign = 1.0 if direction == "maximize" else -1.0
        check_seed(seed)
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self._x0_given = x0
        self._config = config
        self._next_id = 0
        self._pending: Query | None = None
        self._finished_ids: dict[int, str] = {}
        self._routine_state: Routine | None = None
        self._broken: str | None = None
        self.history: list[tuple[Query, float]] = []
        #: θ* after each told query, aligned with `history` (replay rebuilds it too).
        self.incumbent_history: list[np.ndarray] = []

    # ------------------------------------------------------------------ public API
    def ask(self) -> Query:
        """The next query; the same one until it is told (or failed)."""
        if self._broken is not None:
            raise RuntimeError(f"{type(self).__name__} is unusable after an error: {self._broken}")
        if self._pending is None:
            if self._routine_state is None:
                self._routine_state = self._routine()
                with decision_threads():
                    self._pending = next(self._routine_state)
            else:  # pragma: no cover - tell() always leaves a pending query
                raise RuntimeError("optimizer routine is exhausted")
        return self._pending

    def tell(self, query: Query | int, value: float, *, theta: Any = None) -> None:
        """Report the value of a pending query.

        Args:
            query: the `Query` from `ask()` or its id.
            value: the observed objective (in the user's direction).
            theta: the parameters actually run, if they differ from the query's (for example a
                robot that clipped them); defaults to the query's theta.

        Raises:
            AlreadyToldError: the id was already told or failed.
            UnknownQueryError: the id is not the pending query.
            InvalidValueError: the value is not a finite real number.
            ShapeError: `theta` has the wrong length.
        """
        pending, number, ran = self.check_tell(query, value, theta=theta)
        observation = Observation(pending, self._sign * number, ran)
        self.history.append((pending if theta is None else replace(pending, theta=ran), number))
        self._finished_ids[pending.id] = "told"
        self._pending = None
        assert self._routine_state is not None
        try:
            with decision_threads():
                self._pending = self._routine_state.send(observation)
            self.incumbent_history.append(self.theta)
        except Exception as error:
            # A generator that raised is finished: refuse further use instead of failing later.
            self._broken = f"{type(error).__name__}: {error}"
            raise RuntimeError(
                f"{type(self).__name__} failed while processing query {pending.id} "
                f"({self._broken}); this optimizer can no longer be used. Rebuild it "
                "(e.g. reload its study) to continue."
            ) from error

    def check_tell(
        self, query: Query | int, value: float, *, theta: Any = None
    ) -> tuple[Query, float, np.ndarray]:
        """Validate a tell without changing anything; returns (pending query, value, θ run).

        Raises the same errors as `tell`. Storage back ends call it before writing an event.
        """
        pending = self._check_pending(query)
        number = _finite_value(value, pending.id)
        ran = pending.theta if theta is None else as_vector(theta, self.dim, "theta")
        ran.setflags(write=False)
        return pending, number, ran

    def check_fail(self, query: Query | int) -> Query:
        """Validate a fail without changing anything; returns the pending query."""
        return self._check_pending(query)

    def fail(self, query: Query | int, reason: str = "") -> Query:
        """Mark a pending query failed; the same point is re-issued under a new id.

        The optimizer's state is unchanged (a failed evaluation carries no information), so the
        retry is the query the routine would ask anyway. Returns the new pending query.
        """
        pending = self._check_pending(query)
        self._finished_ids[pending.id] = f"failed: {reason}" if reason else "failed"
        self._pending = replace(pending, id=self._take_id(), attempt=pending.attempt + 1)
        return self._pending

    @property
    @abstractmethod
    def theta(self) -> np.ndarray:
        """Current best guess θ* (a copy)."""

    def config(self) -> dict[str, Any]:
        """The configuration as plain JSON types: x0 and every keyword argument, as given.

        What a study stores; `make_optimizer(self.method, **self.config())` (or
        `type(self)(**self.config())`) builds a fresh optimizer with the same configuration.
        """
        arguments = {"x0": self._x0_given, **self._config.arguments()}
        return {key: jsonable(value) for key, value in arguments.items()}

    @property
    def sources(self) -> tuple[str, ...]:
        """All sources this optimizer may query: "real" and its simulators."""
        return ("real", *self.simulator_names)

    # ------------------------------------------------------------------ snapshots
    def snapshot(self) -> dict[str, Any] | None:
        """Everything needed to continue exactly from here, as plain data.

        The result holds only dicts (string keys), lists, strings, numbers, booleans, None
        and numpy arrays (float64, int64 or bool), so a store can write it without pickle. A
        fresh optimizer built from the same `config()` and given this state with
        :meth:`restore` asks exactly the queries this one would ask next. None when there is
        nothing to capture yet (never asked) or the optimizer is broken.
        """
        if self._broken is not None or self._pending is None or self._routine_state is None:
            return None
        told = [query for query, _ in self.history]
        rng = self.rng.bit_generator.state
        if rng.get("bit_generator") != "PCG64":  # pragma: no cover - default_rng is PCG64
            return None
        return {
            "format": STATE_FORMAT,
            "method": self.method,
            "class": type(self).__name__,
            "rng": {
                "state": str(rng["state"]["state"]),
                "inc": str(rng["state"]["inc"]),
                "has_uint32": int(rng["has_uint32"]),
                "uinteger": int(rng["uinteger"]),
            },
            "next_id": self._next_id,
            "pending": _query_state(self._pending),
            "finished": [[key, value] for key, value in self._finished_ids.items()],
            "history": {
                "id": np.array([q.id for q in told], dtype=np.int64),
                "theta": _stack([q.theta for q in told], self.dim),
                "source": [q.source for q in told],
                "update": np.array([q.update for q in told], dtype=np.int64),
                "role": [q.role for q in told],
                "attempt": np.array([q.attempt for q in told], dtype=np.int64),
                "value": np.array([value for _, value in self.history], dtype=np.float64),
            },
            "incumbents": _stack(self.incumbent_history, self.dim),
            "own": self._state(),
        }

    def restore(self, state: Mapping[str, Any]) -> None:
        """Put this fresh optimizer into the state a :meth:`snapshot` captured.

        Raises:
            StateError: the state is not one of this optimizer (another method or class, a
                different format, missing or malformed entries); the optimizer is then unusable.
        """
        # A first ask (as `check_fresh` of a study makes) is fine: everything it changed is
        # replaced below, the routine included.
        if self.history or self._finished_ids or self._broken is not None:
            raise StateError("restore() needs a fresh optimizer (never told, failed or broken)")
        try:
            if state.get("format") != STATE_FORMAT:
                raise StateError(
                    f"state format {state.get('format')!r} is not this simtune's ({STATE_FORMAT})"
                )
            if state.get("method") != self.method or state.get("class") != type(self).__name__:
                raise StateError(
                    f"the state is of {state.get('class')!r} ({state.get('method')!r}), not of "
                    f"{type(self).__name__} ({self.method!r})"
                )
            rng = state["rng"]
            self.rng.bit_generator.state = {
                "bit_generator": "PCG64",
                "state": {"state": int(rng["state"]), "inc": int(rng["inc"])},
                "has_uint32": int(rng["has_uint32"]),
                "uinteger": int(rng["uinteger"]),
            }
            self._next_id = _integer(state["next_id"], "next_id")
            pending = _query_from_state(state["pending"], self.dim)
            self._finished_ids = {
                _integer(key, "finished id"): str(value) for key, value in state["finished"]
            }
            told = state["history"]
            n = len(told["source"])
            ids = _array(told["id"], (n,), "history ids", np.int64)
            thetas = _array(told["theta"], (n, self.dim), "history theta")
            updates = _array(told["update"], (n,), "history updates", np.int64)
            attempts = _array(told["attempt"], (n,), "history attempts", np.int64)
            values = _array(told["value"], (n,), "history values")
            if len(told["role"]) != n:
                raise StateError("history roles and sources differ in length")
            queries = []
            for k in range(n):
                theta = thetas[k].copy()
                theta.setflags(write=False)
                queries.append(
                    Query(
                        int(ids[k]),
                        theta,
                        str(told["source"][k]),
                        int(updates[k]),
                        str(told["role"][k]),
                        int(attempts[k]),
                    )
                )
            self.history = list(zip(queries, [float(v) for v in values], strict=True))
            incumbents = _array(state["incumbents"], (n, self.dim), "incumbents")
            self.incumbent_history = [row.copy() for row in incumbents]
            if pending.id >= self._next_id or pending.id in self._finished_ids:
                raise StateError(f"pending query {pending.id} is inconsistent with the ids")
            self._load_state(state["own"])
            routine = self._resume(pending)
            with decision_threads():
                first = next(routine)
            if first is not pending:  # pragma: no cover - _resume yields the pending query first
                raise StateError("the restored routine does not re-issue the pending query")
        except StateError:
            self._broken = "restore from a snapshot failed"
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as error:
            self._broken = "restore from a snapshot failed"
            raise StateError(
                f"malformed optimizer state ({type(error).__name__}: {error})"
            ) from error
        self._routine_state = routine
        self._pending = pending

    def _state(self) -> dict[str, Any]:
        """The subclass's own state, including where its routine stands (see :meth:`snapshot`)."""
        raise NotImplementedError(f"{type(self).__name__} does not support snapshots")

    def _load_state(self, state: Mapping[str, Any]) -> None:
        """Inverse of :meth:`_state` on a fresh optimizer (raise StateError on bad input)."""
        raise NotImplementedError(f"{type(self).__name__} does not support snapshots")

    def _resume(self, pending: Query) -> Routine:
        """The rest of the routine from the restored position: yields `pending` first."""
        raise NotImplementedError(f"{type(self).__name__} does not support snapshots")

    # ------------------------------------------------------------------ for subclasses
    @abstractmethod
    def _routine(self) -> Routine:
        """The algorithm, yielding queries and receiving observations."""

    def _query(
        self, theta: Any, source: str = "real", *, update: int = 0, role: str = "query"
    ) -> Query:
        """A new query with the next id (θ is copied and made read-only)."""
        array = np.array(theta, dtype=np.float64).reshape(-1)
        array.setflags(write=False)
        return Query(self._take_id(), array, source, update, role)

    # ------------------------------------------------------------------ internals
    def _take_id(self) -> int:
        identifier = self._next_id
        self._next_id += 1
        return identifier

    def _check_pending(self, query: Query | int) -> Query:
        identifier = query.id if isinstance(query, Query) else query
        if isinstance(identifier, bool) or not isinstance(identifier, int | np.integer):
            raise UnknownQueryError(f"query id must be an integer, got {identifier!r}")
        identifier = int(identifier)
        if identifier in self._finished_ids:
            raise AlreadyToldError(
                f"query {identifier} was already {self._finished_ids[identifier]}; "
                "each query is told exactly once"
            )
        if self._broken is not None:
            raise RuntimeError(f"{type(self).__name__} is unusable after an error: {self._broken}")
        pending = self._pending
        if pending is None or identifier != pending.id:
            hint = f"the pending query is {pending.id}" if pending else "no query is pending"
            raise UnknownQueryError(f"query {identifier} was never issued ({hint}; call ask())")
        return pending


class StateError(ValueError):
    """An optimizer state (snapshot) that does not fit the optimizer it is restored into."""


#: Version of the layout of :meth:`Optimizer.snapshot`; bump it whenever any optimizer's state
#: changes, so that an older snapshot is refused (and the study replays) instead of misread.
STATE_FORMAT = 1


def _query_state(query: Query) -> dict[str, Any]:
    return {
        "id": query.id,
        "theta": np.array(query.theta, dtype=np.float64),
        "source": query.source,
        "update": query.update,
        "role": query.role,
        "attempt": query.attempt,
    }


def _query_from_state(state: Mapping[str, Any], dim: int) -> Query:
    theta = _array(state["theta"], (dim,), "query theta").copy()
    theta.setflags(write=False)
    return Query(
        _integer(state["id"], "query id"),
        theta,
        str(state["source"]),
        _integer(state["update"], "query update"),
        str(state["role"]),
        _integer(state["attempt"], "query attempt"),
    )


def _stack(rows: list[np.ndarray], dim: int) -> np.ndarray:
    if not rows:
        return np.zeros((0, dim), dtype=np.float64)
    return np.stack([np.asarray(row, dtype=np.float64) for row in rows])


def _integer(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise StateError(f"{name} must be an integer, got {value!r}")
    return int(value)


def _array(
    value: Any, shape: tuple[int, ...] | None, name: str, dtype: Any = np.float64
) -> np.ndarray:
    """`value` checked to be a numpy array of `dtype` and `shape` (None: any shape)."""
    if not isinstance(value, np.ndarray) or value.dtype != np.dtype(dtype):
        raise StateError(f"{name} must be a {np.dtype(dtype)} array, got {type(value).__name__}")
    if shape is not None and value.shape != shape:
        raise StateError(f"{name} has shape {value.shape}, expected {shape}")
    return value


def _finite_value(value: Any, identifier: int) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError) as error:
        raise InvalidValueError(
            f"value for query {identifier} must be a real number, got {value!r}"
        ) from error
    if isinstance(value, bool) or not math.isfinite(number):
        raise InvalidValueError(
            f"value for query {identifier} must be a finite real number, got {value!r}"
        )
    return number
